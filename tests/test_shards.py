"""Sequence samples and WebDataset shards, on small recordings the tests write."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from semdrive.dataset.datamodule import ShardDataModule
from semdrive.dataset.samples import SampleSpec, sample_index, subset_membership
from semdrive.dataset.shards import SplitSpec, select_training_rows, write_shards

SUBSETS = {
    "S": "True",
    "A": "(hereSignal < 40 or herePedestrian < 40) and hereSpeedLimit <= 50",
    "B": "hereCurvature > 0.01 and hereSpeedLimit == 80 and hereIntersection > 100",
    "C": "hereIntersection < 20",
}


def _route(root: Path, route: str, chapters: int = 2, frames: int = 60) -> pd.DataFrame:
    """A route table with images on disk: steering = chapter*1000 + frame, speed = frame."""
    rows = []
    rng = np.random.default_rng(len(route))
    for chapter in range(chapters):
        for frame in range(frames):
            camera = f"{route}/cameraFront/image/{chapter}/img{frame:05d}.jpg"
            render = f"{route}/here/image/{chapter}/img{frame:05d}.png"
            for rel in (camera, render):
                path = root / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                image = rng.integers(0, 255, (18, 32, 3), dtype=np.uint8)
                cv2.imwrite(str(path), image)
            rows.append(
                {
                    "route": route,
                    "chapter": chapter,
                    "frame": frame,
                    "time": frame / 10,
                    "cameraFront": camera,
                    "here": render,
                    "canSteering": chapter * 1000.0 + frame,
                    "canSpeed": float(frame),
                    "hereSignal": 30.0 if frame < 20 else np.nan,
                    "hereSpeedLimit": 50.0,
                    "hereIntersection": 10.0 if frame % 2 else np.nan,
                    "image_ok": True,
                }
            )
    return pd.DataFrame(rows)


SPEC = SampleSpec(history=3, stride=2, renders=("here",))


def test_samples_never_cross_a_chapter_and_targets_are_ten_rows_later(tmp_path: Path) -> None:
    table = _route(tmp_path, "r1")
    positions = sample_index(table, SPEC)
    # history 3 with stride 2 needs 4 rows back; the 3 s drivelet needs 30 rows ahead
    assert len(positions) == 2 * (60 - 4 - 30)
    from semdrive.dataset.samples import SampleAssembler

    assembler = SampleAssembler(table, SPEC, tmp_path, tmp_path, SUBSETS)
    for t in positions:
        target = assembler.target(t)
        assert target[0, 0] == table.canSteering[t + 10]  # t+1 s is the recorded value 10 rows on
        assert target[2, 1] == table.canSpeed[t + 30]
        history = assembler.history_rows(t)
        assert table.chapter[history].nunique() == 1 and table.chapter[t + 30] == table.chapter[t]


def test_gaps_and_bad_images_are_skipped_and_counted(tmp_path: Path) -> None:
    from semdrive.dataset.samples import IndexReport

    table = _route(tmp_path, "r1", chapters=1).drop(index=40).reset_index(drop=True)
    table.loc[5, "image_ok"] = False
    report = IndexReport()
    positions = sample_index(table, SPEC, report)
    assert report.skipped["with missing frames"] > 0
    assert report.skipped["with a missing or corrupt image"] > 0
    assert report.samples == len(positions) == report.candidates - sum(report.skipped.values())


def test_subsets_read_nan_distance_as_far() -> None:
    table = pd.DataFrame(
        {
            "hereSignal": [30.0, np.nan],
            "herePedestrian": [np.nan, np.nan],
            "hereSpeedLimit": [50.0, 80.0],
            "hereCurvature": [0.0, 0.02],
            "hereIntersection": [10.0, np.nan],
        }
    )
    member = subset_membership(table, SUBSETS)
    assert member.S.all()
    assert member.A.tolist() == [True, False]
    assert member.B.tolist() == [False, True]  # no intersection within 250 m counts as > 100
    assert member.C.tolist() == [True, False]


def _write(tmp_path: Path, out: str, **kw) -> dict:
    tables = [_route(tmp_path / "rec", r) for r in ("r1", "r2", "r3")]
    return write_shards(
        tables,
        tmp_path / out,
        recordings_root=tmp_path / "rec",
        renders_root=tmp_path / "rec",
        spec=SPEC,
        splits=SplitSpec(val=("r2",), test=("r3",)),
        subsets=SUBSETS,
        samples_per_shard=20,
        **kw,
    )


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*.tar"))
    }


def test_shards_split_by_route_and_are_byte_identical_on_rerun(tmp_path: Path) -> None:
    stats = _write(tmp_path, "a")
    assert stats["splits"] == {"train": ["r1"], "val": ["r2"], "test": ["r3"]}
    assert stats["samples"] == {"train": 52, "val": 52, "test": 52}
    assert stats["subset_samples"]["test"]["S"] == 52
    assert stats["normalisation"]["speed_kmh"]["mean"] > 0
    _write(tmp_path, "b")
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b") != {}


def test_an_interrupted_stage_leaves_no_output(tmp_path: Path, monkeypatch) -> None:
    from semdrive.dataset import samples

    calls = {"n": 0}
    original = samples.SampleAssembler.assemble

    def dying(self, t):
        calls["n"] += 1
        if calls["n"] > 30:
            raise KeyboardInterrupt
        return original(self, t)

    monkeypatch.setattr(samples.SampleAssembler, "assemble", dying)
    with pytest.raises(KeyboardInterrupt):
        _write(tmp_path, "out")
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_training_selection_thins_plain_driving(tmp_path: Path) -> None:
    table = _route(tmp_path, "r1", chapters=1, frames=200)
    member = subset_membership(table, SUBSETS)
    positions = np.arange(len(table))
    kept = select_training_rows(member, positions, {"A": 1.0, "other": 0.25}, seed=0)
    in_a = member.A.to_numpy()
    assert set(np.flatnonzero(in_a)) <= set(kept)
    assert 0.1 < np.isin(np.flatnonzero(~in_a), kept).mean() < 0.4


def test_datamodule_batches_and_skips_a_truncated_shard(tmp_path: Path, caplog) -> None:
    _write(tmp_path, "shards")
    module = ShardDataModule(
        str(tmp_path / "shards"), batch_size=4, renders=("here",), train_batches_per_epoch=3
    )
    batch = module.on_after_batch_transfer(next(iter(module.train_dataloader())), 0)
    assert batch["camera"].shape == (4, 3, 3, 18, 32)
    assert batch["camera"].dtype == torch.float32 and 0 <= batch["camera"].min() <= 1
    assert batch["here"].shape == (4, 3, 3, 18, 32)
    assert batch["features"].shape[:2] == (4, 3) and batch["target"].shape == (4, 3, 2)
    assert sum(1 for _ in module.train_dataloader()) == 3  # the stated epoch length
    keys = [
        [m["frame"] for b in module._loader("train", True, e) for m in b["meta"]] for e in (0, 0, 1)
    ]
    assert keys[0] == keys[1] != keys[2]  # seeded per epoch: same epoch, same samples
    test = list(module.test_dataloader())
    assert sum(len(b["meta"]) for b in test) == 52
    first = (tmp_path / "shards/test/shard-000000.tar").read_bytes()
    (tmp_path / "shards/test/shard-000000.tar").write_bytes(first[: len(first) // 2])
    test = list(module.test_dataloader())
    assert 0 < sum(len(b["meta"]) for b in test) < 52
    assert module.skips.skipped >= 1
    meta = test[0]["meta"][0]
    assert meta["route"] == "r3" and "S" in meta["subsets"]
    json.dumps(meta)


def test_the_sample_index_holds_the_shards_samples(tmp_path: Path) -> None:
    from semdrive.dataset.index import write_index
    from semdrive.dataset.shards import plan_samples

    tables = [_route(tmp_path, "city_00"), _route(tmp_path, "city_01")]
    arguments = dict(
        recordings_root=tmp_path, renders_root=tmp_path, spec=SPEC,
        splits=SplitSpec(val=("city_01:0",), test=("city_01:1",)), subsets=SUBSETS,
        training_selection={"other": 0.5}, seed=3,
    )  # fmt: skip
    write_shards(tables, tmp_path / "shards", samples_per_shard=7, **arguments)
    info = write_index(
        plan_samples(tables, **arguments), tmp_path / "samples", spec=SPEC,
        every_n_frames={"train": 2, "val": 2, "test": 4}, render_size=16,
    )  # fmt: skip
    assert info["samples"]["test"] > 0
    kwargs = dict(batch_size=4, camera=False, render_size=(16, 16), renders=("here",))
    steps = dict(train_every_n_frames=2, val_every_n_frames=2, test_every_n_frames=4)
    fast = ShardDataModule(tmp_path / "shards", samples_dir=tmp_path / "samples", **kwargs, **steps)
    slow = ShardDataModule(tmp_path / "shards", **kwargs, **steps)
    assert (
        fast.uses_index("test", 4) and fast.uses_index("val", 4) and not slow.uses_index("test", 4)
    )
    assert not fast.uses_index("test", 2)  # a finer step than the index holds: the shards
    from semdrive.dataset.index import SampleIndex

    assert info["renders"] == ["here"]  # a render the index lacks is read from the shards
    assert not SampleIndex.usable(tmp_path / "samples", "test", 4, 16, ("tomtom",))
    for split in ("train", "val", "test"):
        every = steps[f"{split}_every_n_frames"]

        def by_key(dm: ShardDataModule, split: str = split, every: int = every) -> dict:
            out = {}
            for batch in dm.split_dataloader(split, every):
                for i, meta in enumerate(batch["meta"]):
                    key = (meta["route"], meta["chapter"], meta["frame"])
                    out[key] = {k: batch[k][i] for k in ("features", "target", "here")} | {
                        "meta": meta
                    }
            return out

        indexed, sharded = by_key(fast), by_key(slow)
        assert indexed.keys() == sharded.keys() and indexed
        for key, sample in indexed.items():
            reference = sharded[key]
            assert sample["meta"] == reference["meta"]
            torch.testing.assert_close(sample["features"], reference["features"])
            torch.testing.assert_close(sample["target"], reference["target"])
            # the index holds the render of step t, the shards all K
            assert torch.equal(sample["here"][-1], reference["here"][-1])
