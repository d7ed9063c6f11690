"""The ``semdrive`` command: one subcommand per pipeline stage or tool.

Stage subcommands take Hydra overrides (``semdrive simulate world=tiny``);
the stand-alone map tools take the flags fixed in docs/DESIGN.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence

from semdrive.config import load_config, to_dict
from semdrive.errors import reported_as_one_line
from semdrive.layout import DataLayout

log = logging.getLogger("semdrive")


def _simulate(args: argparse.Namespace) -> int:
    cfg = load_config("simulate", args.overrides)
    if cfg.world.get("source") == "drive360":  # the user's own recordings: import them
        from semdrive.recording.importer import import_drive360

        summary = import_drive360(to_dict(cfg.world), cfg.out_dir)
    else:
        from semdrive.world.simulate import simulate_world

        summary = simulate_world(to_dict(cfg.world), cfg.out_dir, workers=int(cfg.workers))
    print(json.dumps({k: v for k, v in summary.items() if k != "routes"}, indent=2))
    return 0


def _drive(args: argparse.Namespace) -> int:
    from semdrive.driving.stage import drive_stage

    metrics = drive_stage(load_config("drive", args.overrides, resolve=False))
    print(json.dumps({"driver": metrics["driver"], **metrics["total"]}, indent=2))
    return 0


def _world_report(args: argparse.Namespace) -> int:
    from semdrive.world.plausibility import plausibility_report

    cfg = to_dict(load_config("world_report", args.overrides))
    report = plausibility_report(args.out_dir, cfg["human_limits"], cfg["definitions"])
    print(json.dumps(report, indent=2))
    for check in report["human_checks"]:
        if not check["pass"]:
            log.warning("human limit missed: %s", check)
    return 0 if report["human_checks_passed"] else 1


def _matching(args: argparse.Namespace) -> int:
    from semdrive.maps.matching import MatcherConfig
    from semdrive.maps.stages import match_recordings

    cfg = to_dict(load_config("matching", args.overrides))
    data = DataLayout(cfg["paths"]["data_dir"])
    summary = match_recordings(data.recordings, data.matched, MatcherConfig(**cfg["matcher"]))
    print(
        json.dumps(
            {"fixes": summary["fixes"], "routes": len(summary["routes"]), "rows": summary["rows"]}
        )
    )
    return 0


def _features(args: argparse.Namespace) -> int:
    from semdrive.maps.stages import annotate_recordings

    cfg = to_dict(load_config("features", args.overrides))
    data = DataLayout(cfg["paths"]["data_dir"])
    free_flow = {p.name.removesuffix(".freeflow.csv"): p for p in data.maps.glob("*.freeflow.csv")}
    summary = annotate_recordings(
        data.recordings,
        data.matched,
        data.annotated,
        render_size_px=int(cfg["render_size_px"]),
        free_flow_by_map=free_flow,
    )
    print(json.dumps({"rows": summary["rows"], "routes": len(summary["routes"])}))
    return 0


def _segmentation(args: argparse.Namespace) -> int:
    from semdrive.perception.train_segmentation import train_segmentation

    metrics = train_segmentation(load_config("segmentation", args.overrides))
    print(json.dumps({s: metrics[s]["mean_iou"] for s in ("val", "test") if s in metrics}))
    return 0


def _perception(args: argparse.Namespace) -> int:
    from semdrive.perception.cache import perception_stage

    info = perception_stage(to_dict(load_config("perception", args.overrides)))
    print(json.dumps({k: info[k] for k in ("frames", "skipped", "seconds", "frames_per_s")}))
    return 0


def _shards(args: argparse.Namespace) -> int:
    from semdrive.dataset.shards import shards_stage

    stats = shards_stage(to_dict(load_config("shards", args.overrides)))
    print(json.dumps({"samples": stats["samples"], "subset_samples": stats["subset_samples"]}))
    return 0


def _samples(args: argparse.Namespace) -> int:
    from semdrive.dataset.index import samples_stage

    info = samples_stage(to_dict(load_config("samples", args.overrides)))
    print(json.dumps({"samples": info["samples"], "write_s": info["write_s"]}))
    return 0


def _clusters(args: argparse.Namespace) -> int:
    from semdrive.evaluation.run import fit_clusters

    print(json.dumps(fit_clusters(load_config("clusters", args.overrides))))
    return 0


def _fit(args: argparse.Namespace) -> int:
    from semdrive.evaluation.fit import fit_experiment

    # the overrides stay unresolved: train.yaml and evaluate.yaml resolve them
    results = fit_experiment(load_config("fit", args.overrides, resolve=False))
    print(json.dumps({name: r["metrics"]["S"] for name, r in results.items()}))
    return 0


def _baseline(args: argparse.Namespace) -> int:
    from semdrive.evaluation.baseline import run_baseline

    print(json.dumps(run_baseline(load_config("baseline", args.overrides)).get("S", {})))
    return 0


def _ablation(args: argparse.Namespace) -> int:
    from semdrive.evaluation.ablation import run_ablation

    print(json.dumps(run_ablation(load_config("ablation", args.overrides))["ranking_text"]))
    return 0


def _report(args: argparse.Namespace) -> int:
    from semdrive.evaluation.report import build_report

    print(json.dumps(build_report(load_config("report", args.overrides))["written"]))
    return 0


def _annotate(args: argparse.Namespace) -> int:
    from semdrive.maps.annotate import annotate_csv

    annotate_csv(args.map, args.gps, args.out, args.renders)
    return 0


def _match(args: argparse.Namespace) -> int:
    from semdrive.maps.trace_csv import match_csv

    for path, counts in match_csv(args.map, args.gps, args.out).items():
        print(json.dumps({"out": str(path), "rows": counts}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semdrive", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    simulate = sub.add_parser("simulate", help="generate the embedded world's recordings")
    simulate.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. world=tiny")
    simulate.set_defaults(run=_simulate)

    report = sub.add_parser(
        "world-report",
        help="plausibility of a simulated world against its ground truth and human limits",
    )
    report.add_argument("out_dir", help="the simulate stage's out_dir, e.g. data/embedded")
    report.add_argument(
        "overrides", nargs="*", help="Hydra overrides of conf/world_report.yaml (human limits)"
    )
    report.set_defaults(run=_world_report)

    for name, run, text in (
        ("matching", _matching, "stage: map-match every recorded route (conf/matching.yaml)"),
        ("features", _features, "stage: here* features and renders (conf/features.yaml)"),
        ("segmentation", _segmentation, "stage: the segmentation network (conf/segmentation.yaml)"),
        ("perception", _perception, "stage: frozen perception per frame (conf/perception.yaml)"),
        ("shards", _shards, "stage: WebDataset shards of sequence samples (conf/shards.yaml)"),
        ("samples", _samples, "stage: the shards' samples as arrays (conf/samples.yaml)"),
        ("clusters", _clusters, "stage: human drivelet clusters for H (conf/clusters.yaml)"),
        ("fit", _fit, "stage: train and evaluate an experiment's seeds (conf/fit.yaml)"),
        ("ablation", _ablation, "stage: feature-group ablation (conf/ablation.yaml)"),
        ("baseline", _baseline, "stage: the non-neural gradient-boosting row (conf/baseline.yaml)"),
        ("drive", _drive, "stage: closed-loop drives of the test chapters (conf/drive.yaml)"),
        ("report", _report, "stage: Table II and figures (conf/report.yaml)"),
    ):
        stage = sub.add_parser(name, help=text)
        stage.add_argument(
            "overrides", nargs="*", help="Hydra overrides, e.g. paths.data_dir=data/tiny"
        )
        stage.set_defaults(run=run)

    annotate = sub.add_parser("annotate", help="map-match a trace and add the here* features")
    annotate.add_argument("--map", required=True, help="OSM map (.osm.pbf or .osm)")
    annotate.add_argument("--gps", required=True, help="trace CSV (time, lat, lon) or a folder")
    annotate.add_argument("--out", required=True, help="annotated CSV, or a folder for a folder")
    annotate.add_argument("--renders", default=None, help="folder for HERE/TomTom-like renders")
    annotate.set_defaults(run=_annotate)

    match = sub.add_parser("match", help="HMM map matching of GPS traces to OSM roads")
    match.add_argument("--map", required=True, help="OSM map (.osm.pbf or .osm)")
    match.add_argument("--gps", required=True, help="trace CSV (time, lat, lon) or a folder")
    match.add_argument("--out", required=True, help="matched CSV, or a folder for a folder")
    match.set_defaults(run=_match)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    try:
        with reported_as_one_line():
            return int(args.run(args))
    except SystemExit as stop:
        return int(stop.code or 0)


if __name__ == "__main__":
    sys.exit(main())
