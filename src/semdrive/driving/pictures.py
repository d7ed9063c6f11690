"""Pictures of closed-loop drives: a bird's-eye plot per chapter (the driver's path against
the recorded human's, with its infractions and interventions marked), a grid of drivers on one
chapter for the report, and an MP4 of what the model saw and did.

The plots read the ``semdrive drive`` stage's tables: ``steps.parquet`` (one row per 0.1 s:
``x_m``, ``y_m``, ``speed_mps``, ``human_x_m``, ``human_y_m``, ``route_progress_m``, ...) and
``events.parquet`` (``x_m``, ``y_m``, ``kind``), both cut to one chapter by the caller.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

import cv2
import matplotlib.pyplot as plt  # headless: matplotlib picks the Agg backend itself
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from semdrive.io import atomic_path

#: Marker, colour and legend label per event kind, in the legend's order.
EVENT_STYLES: dict[str, tuple[str, str, str]] = {
    "intervention": ("X", "#d62728", "intervention"),
    "collision_vehicle": ("*", "#000000", "collision (vehicle)"),
    "collision_pedestrian": ("P", "#e81cff", "collision (pedestrian)"),
    "red_light": ("s", "#ff7f0e", "red light run"),
    "lane_departure": ("^", "#17becf", "lane departure"),
    "off_road": ("v", "#8c564b", "off road"),
}
_OTHER_STYLE = ("o", "#7f7f7f")
SPEED_CMAP = "viridis"


def _event_counts(events: pd.DataFrame) -> dict[str, int]:
    """Events per kind: every kind of ``EVENT_STYLES`` (zero where none), then others."""
    counts = events["kind"].value_counts() if "kind" in events else pd.Series(dtype=int)
    out = {kind: int(counts.get(kind, 0)) for kind in EVENT_STYLES}
    out.update({str(k): int(v) for k, v in counts.items() if k not in EVENT_STYLES})
    return out


def chapter_summary(steps: pd.DataFrame, events: pd.DataFrame, lines: int = 1) -> str:
    """A chapter's counts on one line (or ``lines`` lines, for narrow panels), so a plot
    says how the drive went without a table."""
    counts = _event_counts(events)
    parts = []
    if {"route_progress_m", "route_length_m"} <= set(steps.columns) and len(steps):
        length_m = float(steps["route_length_m"].max())
        if length_m > 0:
            parts.append(f"{100 * float(steps['route_progress_m'].max()) / length_m:.0f}% of route")
    parts += [
        f"{counts['intervention']} interventions",
        f"{counts['collision_vehicle']}+{counts['collision_pedestrian']} collisions (veh+ped)",
        f"{counts['red_light']} red lights",
        f"{counts['lane_departure']} lane dep.",
        f"{counts['off_road']} off-road",
    ]
    per_line = math.ceil(len(parts) / max(lines, 1))
    return "\n".join(" · ".join(parts[k : k + per_line]) for k in range(0, len(parts), per_line))


def _limits(frames: Sequence[pd.DataFrame]) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits (m) around every path of the panels, with a 5 % margin: panels of one
    chapter show the same ground."""
    xs, ys = [], []
    for steps in frames:
        for x, y in (("x_m", "y_m"), ("human_x_m", "human_y_m")):
            if {x, y} <= set(steps.columns):
                xs.append(steps[x].dropna().to_numpy(dtype=float))
                ys.append(steps[y].dropna().to_numpy(dtype=float))
    x_all, y_all = np.concatenate([*xs, np.empty(0)]), np.concatenate([*ys, np.empty(0)])
    if not x_all.size:  # no steps in any panel
        x_all, y_all = np.zeros(1), np.zeros(1)
    span = max(float(np.ptp(x_all)), float(np.ptp(y_all)), 10.0)
    centre = ((x_all.min() + x_all.max()) / 2, (y_all.min() + y_all.max()) / 2)
    half = 0.55 * span
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


def _speed_norm(steps: Sequence[pd.DataFrame]) -> Normalize:
    """One speed scale (km/h) for all panels, so colours compare across drivers."""
    top = max((float(s["speed_mps"].max()) * 3.6 for s in steps if len(s)), default=0.0)
    return Normalize(0.0, top if math.isfinite(top) and top > 0 else 1.0)


def _draw_chapter(
    axes: Axes, steps: pd.DataFrame, events: pd.DataFrame, norm: Normalize
) -> LineCollection | None:
    """The human's path grey, the driver's coloured by speed, start and events marked."""
    if {"human_x_m", "human_y_m"} <= set(steps.columns):
        human = steps[["human_x_m", "human_y_m"]].dropna()
        axes.plot(human["human_x_m"], human["human_y_m"], color="0.65", lw=3, alpha=0.8, zorder=1)
    line = None
    if len(steps) > 1:
        xy = steps[["x_m", "y_m"]].to_numpy(dtype=float)
        speed_kmh = steps["speed_mps"].to_numpy(dtype=float) * 3.6
        segments = np.stack([xy[:-1], xy[1:]], axis=1)
        line = LineCollection(segments, cmap=SPEED_CMAP, norm=norm, linewidths=1.6, zorder=2)
        line.set_array(speed_kmh[:-1])
        axes.add_collection(line)
    if len(steps):
        axes.plot(steps["x_m"].iloc[0], steps["y_m"].iloc[0], "o", ms=9, mfc="white",
                  mec="green", mew=2, zorder=4)  # fmt: skip
    else:
        axes.text(0.5, 0.5, "no steps", ha="center", transform=axes.transAxes)
    for kind, rows in events.groupby("kind") if len(events) else ():
        marker, colour = EVENT_STYLES.get(str(kind), (*_OTHER_STYLE, ""))[:2]
        axes.scatter(rows["x_m"], rows["y_m"], marker=marker, s=70, c=colour, edgecolors="white",
                     linewidths=0.6, zorder=5)  # fmt: skip
    axes.set_aspect("equal", adjustable="datalim")
    axes.autoscale_view()
    axes.set_xlabel("x (m)")
    axes.set_ylabel("y (m)")
    axes.grid(alpha=0.3)
    return line


def _legend_handles(events: Sequence[pd.DataFrame]) -> list[Line2D]:
    """Legend entries for the paths, the start and every event kind with its total count."""
    counts: dict[str, int] = {}
    for frame in events:
        for kind, n in _event_counts(frame).items():
            counts[kind] = counts.get(kind, 0) + n
    handles = [
        Line2D([], [], color="0.65", lw=3, label="human (recorded)"),
        Line2D([], [], color=plt.get_cmap(SPEED_CMAP)(0.6), lw=1.6, label="driver"),
        Line2D([], [], marker="o", ls="", ms=8, mfc="white", mec="green", mew=2, label="start"),
    ]
    for kind, n in counts.items():
        marker, colour, label = EVENT_STYLES.get(kind, (*_OTHER_STYLE, kind))
        handles.append(
            Line2D([], [], marker=marker, ls="", ms=8, color=colour, label=f"{label} ({n})")
        )
    return handles


def _save(figure: Figure, out_path: Path | str) -> Path:
    out_path = Path(out_path)
    with atomic_path(out_path) as tmp:
        figure.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    return out_path


def plot_chapter(
    steps: pd.DataFrame, events: pd.DataFrame, out_path: Path | str, title: str
) -> Path:
    """Bird's-eye plot of one driver on one chapter (SUMO net metres, equal aspect)."""
    figure, axes = plt.subplots(figsize=(8, 7))
    norm = _speed_norm([steps])
    line = _draw_chapter(axes, steps, events, norm)
    if line is not None:
        figure.colorbar(line, ax=axes, shrink=0.7, label="driver speed (km/h)")
    axes.legend(handles=_legend_handles([events]), fontsize=7, loc="best")
    axes.set_title(f"{title}\n{chapter_summary(steps, events)}", fontsize=9)
    return _save(figure, out_path)


def plot_chapters_grid(
    drivers: Mapping[str, tuple[pd.DataFrame, pd.DataFrame]], out_path: Path | str, title: str
) -> Path:
    """One panel per driver (its steps and events of the same chapter), one shared speed
    scale and legend: the report's picture of how the drivers differ on one route."""
    n = max(len(drivers), 1)
    columns = min(n, 3)
    rows = math.ceil(n / columns)
    figure, grid = plt.subplots(
        rows, columns, figsize=(4.6 * columns + 1, 4.8 * rows + 0.8), squeeze=False,
        layout="constrained",
    )  # fmt: skip
    panels = grid.ravel()
    norm = _speed_norm([steps for steps, _ in drivers.values()])
    x_lim, y_lim = _limits([steps for steps, _ in drivers.values()])
    for axes, (name, (steps, events)) in zip(panels, drivers.items(), strict=False):
        _draw_chapter(axes, steps, events, norm)
        axes.set_xlim(*x_lim)
        axes.set_ylim(*y_lim)
        axes.set_aspect("equal", adjustable="box")
        axes.set_title(f"{name}\n{chapter_summary(steps, events, lines=2)}", fontsize=8)
    for axes in panels[len(drivers) :]:
        axes.set_axis_off()
    mappable = plt.cm.ScalarMappable(norm=norm, cmap=SPEED_CMAP)
    figure.colorbar(mappable, ax=list(panels), shrink=0.6, label="driver speed (km/h)")
    handles = _legend_handles([events for _, events in drivers.values()])
    figure.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5),
                  fontsize=8)  # fmt: skip
    figure.suptitle(title, fontsize=10)
    return _save(figure, out_path)


def count_frames(path: Path | str) -> int:
    """Frames that OpenCV reads back from a video: whether a written file is whole."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return 0
        frames = 0
        while capture.grab():
            frames += 1
        return frames
    finally:
        capture.release()


class DriveVideo:
    """An MP4 (OpenCV ``mp4v``, 10 fps) of a drive: per frame the camera image scaled up,
    the route render beside it, and bars of the predicted, human and applied steering and
    speed below. Written to a temporary file beside ``path`` and renamed into place when the
    ``with`` block ends without error (removed on error), so a killed drive leaves no broken
    video. Where this OpenCV build cannot write ``mp4v``, it falls back to MJPG in an
    ``.avi`` (``self.path`` then ends in ``.avi``). Frames after ``max_frames`` are ignored:
    a few hundred frames keep the file small."""

    SOURCES = (("predicted", (230, 120, 30)), ("human", (60, 200, 60)), ("applied", (70, 150, 255)))

    def __init__(
        self,
        path: Path | str,
        fps: float = 10.0,
        scale: int = 3,
        max_frames: int = 300,
        max_steering_deg: float = 360.0,
        max_speed_kmh: float = 120.0,
    ) -> None:
        self.path = Path(path)
        self.fps, self.scale, self.max_frames = fps, scale, max_frames
        self.max_steering_deg, self.max_speed_kmh = max_steering_deg, max_speed_kmh
        self.frames = 0
        self._writer: cv2.VideoWriter | None = None
        self._tmp: Path | None = None
        self._size: tuple[int, int] | None = None  # (width, height) of the video

    def __enter__(self) -> DriveVideo:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._writer is not None:
            self._writer.release()
        if self._tmp is None:
            return
        if exc_type is None and self.frames:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)

    def _open(self, width: int, height: int) -> None:
        """The writer, made at the first frame (its size fixes the video's)."""
        for fourcc, suffix in (("mp4v", self.path.suffix or ".mp4"), ("MJPG", ".avi")):
            target = self.path.with_suffix(suffix)
            # OpenCV picks the container from the name's suffix: keep it on the temp file
            fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=suffix, dir=target.parent)
            os.close(fd)
            code = cv2.VideoWriter_fourcc(*fourcc)
            writer = cv2.VideoWriter(tmp, code, self.fps, (width, height))
            if writer.isOpened():
                self._writer, self._tmp, self.path = writer, Path(tmp), target
                return
            writer.release()
            Path(tmp).unlink(missing_ok=True)
        raise RuntimeError(f"OpenCV can write neither mp4v nor MJPG video to {self.path.parent}")

    def add(
        self,
        camera_rgb: np.ndarray,
        render_rgb: np.ndarray | None,
        time_s: float,
        predicted: tuple[float, float] | None,
        human: tuple[float, float] | None,
        applied: tuple[float, float],
    ) -> bool:
        """Append one frame; tuples are (steering-wheel deg, speed km/h). Returns False (and
        writes nothing) once ``max_frames`` frames are in the video."""
        if self.frames >= self.max_frames:
            return False
        frame = self.compose(camera_rgb, render_rgb, time_s, predicted, human, applied)
        if self._writer is None:
            self._open(frame.shape[1], frame.shape[0])
        assert self._writer is not None
        self._writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        self.frames += 1
        return True

    def compose(
        self,
        camera_rgb: np.ndarray,
        render_rgb: np.ndarray | None,
        time_s: float,
        predicted: tuple[float, float] | None,
        human: tuple[float, float] | None,
        applied: tuple[float, float],
    ) -> np.ndarray:
        """One RGB frame: camera x ``scale`` | render (letterboxed square) over the bars."""
        height, width = camera_rgb.shape[:2]
        if self._size is None:  # even sizes: some codecs need them
            cam_w, cam_h = 2 * ((width * self.scale + 1) // 2), 2 * ((height * self.scale + 1) // 2)
            self._size = (cam_w + cam_h, cam_h + 120)
        total_w, total_h = self._size
        cam_h = total_h - 120
        cam_w = total_w - cam_h
        frame = np.zeros((total_h, total_w, 3), np.uint8)
        camera = np.ascontiguousarray(camera_rgb[..., :3])
        frame[:cam_h, :cam_w] = cv2.resize(camera, (cam_w, cam_h), interpolation=cv2.INTER_LINEAR)
        if render_rgb is not None:
            r_h, r_w = render_rgb.shape[:2]
            fit = min(cam_h / r_h, cam_h / r_w)
            new_w, new_h = max(1, round(r_w * fit)), max(1, round(r_h * fit))
            small = cv2.resize(np.ascontiguousarray(render_rgb[..., :3]), (new_w, new_h))
            top, left = (cam_h - new_h) // 2, cam_w + (cam_h - new_w) // 2
            frame[top : top + new_h, left : left + new_w] = small
        else:
            cv2.putText(frame, "no render", (cam_w + 10, cam_h // 2), cv2.FONT_HERSHEY_SIMPLEX,
                        0.6, (160, 160, 160), 1, cv2.LINE_AA)  # fmt: skip
        cv2.putText(frame, f"t = {time_s:6.1f} s", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (255, 255, 255), 2, cv2.LINE_AA)  # fmt: skip
        self._bars(frame, cam_h, {"predicted": predicted, "human": human, "applied": applied})
        return frame

    def _bars(
        self, frame: np.ndarray, top: int, values: dict[str, tuple[float, float] | None]
    ) -> None:
        """Steering bars (from the centre, +- ``max_steering_deg``) on the left half, speed
        bars (from 0 to ``max_speed_kmh``) on the right, one row per source."""
        width = frame.shape[1]
        half = width // 2
        font, white = cv2.FONT_HERSHEY_SIMPLEX, (255, 255, 255)
        cv2.putText(frame, f"steering wheel (deg, +-{self.max_steering_deg:.0f})", (8, top + 18),
                    font, 0.45, white, 1, cv2.LINE_AA)  # fmt: skip
        cv2.putText(frame, f"speed (km/h, 0-{self.max_speed_kmh:.0f})", (half + 8, top + 18),
                    font, 0.45, white, 1, cv2.LINE_AA)  # fmt: skip
        for row, (name, colour) in enumerate(self.SOURCES):
            y = top + 40 + 28 * row
            value = values[name]
            for k, (x0, x1) in enumerate(((90, half - 70), (half + 90, width - 70))):
                cv2.putText(frame, name, (x0 - 82, y + 5), font, 0.42, colour, 1, cv2.LINE_AA)
                cv2.rectangle(frame, (x0, y - 8), (x1, y + 8), (70, 70, 70), 1)
                if value is None or not math.isfinite(value[k]):  # e.g. after the human's log
                    cv2.putText(frame, "n/a", (x1 + 6, y + 5), font, 0.42, white, 1, cv2.LINE_AA)
                    continue
                if k == 0:  # steering: from the centre
                    centre = (x0 + x1) // 2
                    share = np.clip(value[0] / self.max_steering_deg, -1.0, 1.0)
                    end = round(centre + share * (x1 - x0) / 2)
                    cv2.rectangle(frame, (min(centre, end), y - 6), (max(centre, end), y + 6),
                                  colour, -1)  # fmt: skip
                    cv2.line(frame, (centre, y - 9), (centre, y + 9), white, 1)
                else:
                    share = np.clip(value[1] / self.max_speed_kmh, 0.0, 1.0)
                    end = round(x0 + share * (x1 - x0))
                    cv2.rectangle(frame, (x0, y - 6), (max(x0, end), y + 6), colour, -1)
                cv2.putText(frame, f"{value[k]:.0f}", (x1 + 6, y + 5), font, 0.42, white, 1,
                            cv2.LINE_AA)  # fmt: skip
