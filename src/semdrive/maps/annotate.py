"""Annotate GPS recordings with the ``here*`` map features and the visual map renders.

Two entry points:

* :func:`annotate_csv` is the ``semdrive annotate`` contract of docs/DESIGN.md: match a trace
  CSV (or a folder of them, map loaded once), add the matched columns (as ``semdrive match``), the
  ``here*`` columns and, with ``renders_dir``, one HERE-style and one TomTom-like PNG per row
  (``<renders_dir>/here/imgNNNNN.png``, ``.../tomtom/imgNNNNN.png``, NNNNN = row number; with a
  folder of traces, one sub-folder per trace) whose paths, relative to ``renders_dir``, go into
  the ``here`` and ``tomtom`` columns.
* :func:`annotate_recording` is what the pipeline's features stage calls per embedded route: the
  matcher's result for the route's rows in, the route's rows with the ``here*`` columns and the
  render paths out, renders in the Drive360 layout
  ``<route>/here/image/<chapter>/imgNNNNN.png`` (and ``tomtom``) under ``renders_root``.

Rows the matcher could not place get NaN features (counted in ``frame.attrs["unmatched_rows"]``
and logged); their HERE-style render falls back to the raw GPS fix without a route, so every row
has an image. Every file is written atomically (render folders are built in a temporary folder
and renamed into place; CSVs through a temporary file).
"""

from __future__ import annotations

import logging
import os
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from semdrive.io import atomic_dir, write_csv
from semdrive.maps.features import (
    FEATURE_COLUMNS,
    FeatureConfig,
    FeatureExtractor,
    format_heading_list,
    read_roundabout_way_ids,
)
from semdrive.maps.match_result import MatchResult, RowMatch
from semdrive.maps.matching import MapMatcher, MatcherConfig
from semdrive.maps.render import (
    HERE_STYLE,
    TOMTOM_STYLE,
    MapRenderer,
    RenderConfig,
    RenderPlan,
    encode_png,
    plan_renders,
    render_here,
    render_tomtom,
)
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.route import RouteTrack
from semdrive.maps.trace_csv import (
    naming_file,
    read_trace_csv,
    trace_arrays,
    trace_files,
    with_matched_columns,
)
from semdrive.recording.writer import image_path

log = logging.getLogger(__name__)

#: Default delay of the TomTom-like render behind the cameras (s); the paper only says the phone
#: app was "not always synchronized precisely", a second or so.
TOMTOM_LAG_S = 1.2


@dataclass(frozen=True)
class AnnotateConfig:
    """Options shared by both entry points."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    tomtom_lag_s: float = TOMTOM_LAG_S
    png_compression: int = 1


class Annotator:
    """The per-road-map parts (feature extractor, renderers), built once and reused."""

    def __init__(self, road_map: RoadMap, config: AnnotateConfig | None = None) -> None:
        self.road_map = road_map
        self.config = config or AnnotateConfig()
        src = road_map.source_path
        self._roundabouts = (
            read_roundabout_way_ids(src)
            if self.config.features.roundabouts and src and os.path.isfile(src)
            else np.zeros(0, dtype=np.int64)
        )
        self._extractor = FeatureExtractor(road_map, self.config.features, None, self._roundabouts)
        self.here_renderer = MapRenderer(road_map, self.config.render, HERE_STYLE)
        self.tomtom_renderer = MapRenderer(road_map, self.config.render, TOMTOM_STYLE)

    def extractor(self, free_flow_kmh_by_way: Mapping[int, float] | None) -> FeatureExtractor:
        if not free_flow_kmh_by_way:
            return self._extractor
        return FeatureExtractor(
            self.road_map, self.config.features, free_flow_kmh_by_way, self._roundabouts
        )

    def features(
        self, track: RouteTrack, free_flow_kmh_by_way: Mapping[int, float] | None = None
    ) -> pd.DataFrame:
        return self.extractor(free_flow_kmh_by_way).compute(track)

    def plan(
        self,
        track: RouteTrack,
        time_s: np.ndarray,
        lat: np.ndarray,
        lon: np.ndarray,
        chapter: np.ndarray | None = None,
    ) -> RenderPlan:
        gx, gy = self.road_map.to_xy(lat, lon)
        return plan_renders(track, time_s, gx, gy, chapter=chapter, lag_s=self.config.tomtom_lag_s)

    def write_renders(
        self, plan: RenderPlan, here_dir: Path, tomtom_dir: Path, names: list[str]
    ) -> None:
        """Render every row of a plan into ``here_dir/name`` and ``tomtom_dir/name``, each folder
        atomically (it appears complete or not at all)."""
        n = self.config.render.size_px
        buf = np.empty((n, n, 3), dtype=np.uint8)
        level = self.config.png_compression
        for folder, draw, renderer in (
            (here_dir, render_here, self.here_renderer),
            (tomtom_dir, render_tomtom, self.tomtom_renderer),
        ):
            with atomic_dir(folder) as tmp:
                made: set[Path] = set()
                for row, name in enumerate(names):
                    target = tmp / name
                    if target.parent not in made:
                        target.parent.mkdir(parents=True, exist_ok=True)
                        made.add(target.parent)
                    target.write_bytes(encode_png(draw(renderer, plan, row, buf), level))


_ANNOTATORS: weakref.WeakKeyDictionary[RoadMap, dict[AnnotateConfig, Annotator]] = (
    weakref.WeakKeyDictionary()
)


def annotator_for(road_map: RoadMap, config: AnnotateConfig | None = None) -> Annotator:
    """A cached :class:`Annotator` per road map and config (the pipeline calls per route)."""
    config = config or AnnotateConfig()
    per_map = _ANNOTATORS.setdefault(road_map, {})
    if config not in per_map:
        per_map[config] = Annotator(road_map, config)
    return per_map[config]


def _track_of(
    matched: MatchResult | tuple[MatchResult, RowMatch] | RouteTrack, time_s: np.ndarray
) -> tuple[RouteTrack, RowMatch | None]:
    if isinstance(matched, RouteTrack):
        return matched, None
    if isinstance(matched, tuple):
        result, rows = matched
    else:
        result, rows = matched, matched.interpolate(time_s)
    if len(rows) != time_s.size:
        raise ValueError(f"the match has {len(rows)} rows, the recording {time_s.size}")
    return RouteTrack.from_match(result, rows), rows


def _with_features(frame: pd.DataFrame, features: pd.DataFrame) -> pd.DataFrame:
    out = frame.drop(columns=[c for c in FEATURE_COLUMNS if c in frame.columns]).reset_index(
        drop=True
    )
    feats = features.reset_index(drop=True)
    return pd.concat([out, feats], axis=1)


def _count_unmatched(track: RouteTrack, what: str) -> int:
    unmatched = int(np.count_nonzero(~track.placed))
    if unmatched:
        log.info("%s: %d of %d rows unmatched (NaN features)", what, unmatched, len(track))
    return unmatched


def annotate_recording(
    roadmap: RoadMap,
    recording: pd.DataFrame,
    matched: MatchResult | tuple[MatchResult, RowMatch] | RouteTrack,
    renders_root: str | os.PathLike[str] | None,
    route: str,
    free_flow_kmh_by_way: Mapping[int, float] | None = None,
    *,
    config: AnnotateConfig | None = None,
) -> pd.DataFrame:
    """The ``here*`` columns and the two renders of one embedded route.

    ``recording`` has the route's rows (``time, chapter, frame, gpsLatitude, gpsLongitude``, ...);
    ``matched`` is the matcher's result for them: a :class:`MatchResult` (interpolated here to
    the rows' times), the ``(MatchResult, RowMatch)`` pair of ``match_held_fixes`` or a ready
    :class:`RouteTrack`. ``free_flow_kmh_by_way`` is the probe table (OSM way id -> km/h). With
    ``renders_root`` None no image is drawn and the ``here``/``tomtom`` columns are left out.
    Returns the recording with the ``here*`` columns (replacing any), ``here`` and ``tomtom``.
    """
    ann = annotator_for(roadmap, config)
    t = pd.to_numeric(recording["time"], errors="coerce").to_numpy(np.float64)
    track, _ = _track_of(matched, t)
    out = _with_features(recording, ann.features(track, free_flow_kmh_by_way))
    out.attrs["unmatched_rows"] = _count_unmatched(track, route)
    if renders_root is None:
        return out
    chapter = out["chapter"].to_numpy(np.int64)
    frame_no = out["frame"].to_numpy(np.int64)
    plan = ann.plan(
        track,
        t,
        pd.to_numeric(out["gpsLatitude"], errors="coerce").to_numpy(np.float64),
        pd.to_numeric(out["gpsLongitude"], errors="coerce").to_numpy(np.float64),
        chapter,
    )
    root = Path(renders_root)
    rel = {
        sensor: [
            image_path(route, sensor, int(c), int(f), "png")
            for c, f in zip(chapter, frame_no, strict=True)
        ]
        for sensor in ("here", "tomtom")
    }
    prefix = f"{route}/here/"
    names = [p[len(prefix) :] for p in rel["here"]]  # image/<chapter>/imgNNNNN.png
    ann.write_renders(plan, root / route / "here", root / route / "tomtom", names)
    out["here"] = rel["here"]
    out["tomtom"] = rel["tomtom"]
    return out


def annotate_frame(
    annotator: Annotator,
    matcher: MapMatcher,
    frame: pd.DataFrame,
    renders_dir: Path | None = None,
    renders_prefix: str = "",
) -> pd.DataFrame:
    """Match one trace table and add the matched, ``here*`` and (optionally) render columns."""
    t, lat, lon = trace_arrays(frame)
    result, rows = matcher.match_held_fixes(t, lat, lon)
    track = RouteTrack.from_match(result, rows)
    out = with_matched_columns(frame, rows)
    counts = rows.status_counts()
    out = _with_features(out, annotator.features(track))
    out.attrs["match_status_counts"] = counts
    out.attrs["unmatched_rows"] = _count_unmatched(track, renders_prefix or "trace")
    if renders_dir is not None:
        chapter = out["chapter"].to_numpy() if "chapter" in out.columns else None
        plan = annotator.plan(track, t, lat, lon, chapter)
        names = [f"img{i:05d}.png" for i in range(len(out))]
        sub = Path(renders_prefix) if renders_prefix else Path()
        annotator.write_renders(
            plan, renders_dir / sub / "here", renders_dir / sub / "tomtom", names
        )
        out["here"] = [(sub / "here" / n).as_posix() for n in names]
        out["tomtom"] = [(sub / "tomtom" / n).as_posix() for n in names]
    return out


def to_csv_frame(frame: pd.DataFrame) -> pd.DataFrame:
    """Text form of the list column (``[-90.0, 12.5]``) for writing a CSV."""
    out = frame.copy()
    if "hereSegmentOthersHeading" in out.columns:
        out["hereSegmentOthersHeading"] = [
            format_heading_list(v) if isinstance(v, tuple | list) else "[]"
            for v in out["hereSegmentOthersHeading"]
        ]
    return out


def annotate_csv(
    map_path: str | os.PathLike[str],
    gps_path: str | os.PathLike[str],
    out_path: str | os.PathLike[str],
    renders_dir: str | os.PathLike[str] | None = None,
    *,
    matcher_config: MatcherConfig | None = None,
    config: AnnotateConfig | None = None,
) -> list[Path]:
    """The ``semdrive annotate`` contract: annotate one trace CSV, or every ``*.csv`` of a folder
    (then ``out_path`` is a folder receiving one CSV per input under the same name, and renders go
    to ``renders_dir/<input stem>/``). The map, matcher and renderers are built once. Returns the
    written CSV paths."""
    pairs = trace_files(gps_path, out_path)
    folder = Path(gps_path).is_dir()
    road_map = RoadMap.from_osm(map_path)
    matcher = MapMatcher(road_map, matcher_config)
    annotator = Annotator(road_map, config)
    renders = Path(renders_dir) if renders_dir is not None else None
    for src, dst in pairs:
        with naming_file(src):
            trace = read_trace_csv(src)
            frame = annotate_frame(annotator, matcher, trace, renders, src.stem if folder else "")
        write_csv(to_csv_frame(frame), dst)
        log.info("annotated %s -> %s: rows %s", src, dst, frame.attrs["match_status_counts"])
    return [dst for _, dst in pairs]
