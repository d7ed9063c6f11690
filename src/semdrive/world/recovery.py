"""Recovery streams: a training route's chapters driven again with steering noise, labelled
with the command that brings the car back (DART, Laskey et al. 2017).

Every recorded frame is on the driven path with the path's own heading, so nothing in the
training data shows a model what to do once it is off the path, and a model that drives in
closed loop leaves the lane within seconds. A recovery stream re-drives a chapter of a
training route at the human's pace (each frame's projection on the path at the human's
station of that frame, so the recorded traffic and signals stay in step) while an
Ornstein-Uhlenbeck noise on the steering wheel pushes the car off the path. The label of
each frame is the noise-free command at that pose: the human's own steering-wheel angle
there (the path's curvature ahead, as the CAN derives it) plus a pure-pursuit correction
(Coulter 1992) of the lateral offset and heading error; on the path it is exactly the
human's command. Noise pauses while the car is beyond ``max_offset_m`` or
``max_heading_error_deg``, so the correction alone brings it back from there.

The simulate stage renders the stream's frames with the route's recorded traffic and writes
it as a route of its own (``<route>_recovery``, :data:`semdrive.recording.schema.RECOVERY_SUFFIX`)
that flows through every later stage as a training route; held-out chapters are never rolled
out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from semdrive.config import known_values
from semdrive.sensors.can import CanConfig, curvature_for_wheel_deg, wheel_deg_for_curvature
from semdrive.world.path import SmoothPath
from semdrive.world.probes import held_out

#: Metres of path, behind and ahead of the last match, searched for the nearest point: by
#: distance, not by samples (a car standing at a light puts hundreds of samples in one place).
PROJECTION_WINDOW_M = (-20.0, 60.0)


@dataclass(frozen=True)
class RecoverySettings:
    """Which chapters are re-driven and how hard the noise pushes (``world.recovery``)."""

    chapters_every: int = 2  # every n-th training chapter of a route (1: all of them)
    # Noise and correction: on a synthetic 10 m/s route these give lateral offsets up to
    # about 1.8 m (95th percentile 1.6 m) and heading errors of 5 deg at the 95th percentile;
    # on the embedded world's routes, largest offsets 1.7-2.1 m in the city and 2.2-3.3 m on
    # rural roads at 70-90 km/h (the same wheel noise bends a faster car's path more).
    wheel_noise_deg: float = 45.0  # stationary std of the steering-wheel noise
    noise_time_constant_s: float = 1.0  # its correlation time
    max_offset_m: float = 1.6  # beyond this lateral offset the noise pauses ...
    max_heading_error_deg: float = 4.0  # ... and beyond this heading error
    lookahead_s: float = 1.5  # the correction's look-ahead per m/s of speed
    lookahead_min_m: float = 8.0
    lookahead_max_m: float = 25.0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> RecoverySettings | None:
        """From ``world.recovery``; None (no streams) when the section is absent or null."""
        if cfg is None:
            return None
        values = known_values(cls, cfg, "world.recovery")
        settings = cls(**{k: type(getattr(cls, k))(v) for k, v in values.items()})
        if settings.chapters_every < 1:
            raise ValueError(
                f"world.recovery.chapters_every must be >= 1, not {settings.chapters_every}"
            )
        return settings

    def chapters(
        self, route: str, chapters: Sequence[int], splits: Mapping[str, Sequence[str]] | None
    ) -> list[int]:
        """The chapters of ``route`` to re-drive: every ``chapters_every``-th of its training
        chapters (``splits``: ``pipeline.splits``; a held-out chapter is never re-driven)."""
        held = held_out(splits)
        training = sorted(c for c in chapters if route not in held and f"{route}:{c}" not in held)
        return training[:: self.chapters_every]


@dataclass(frozen=True)
class RecoveryDrive:
    """One re-driven chapter, per frame: the pose, the executed curvature (noise included),
    the labelled command (steering-wheel degrees, no sensor noise yet), and the car's
    distance from the path."""

    x: np.ndarray
    y: np.ndarray
    heading_rad: np.ndarray
    curvature_1pm: np.ndarray
    command_wheel_deg: np.ndarray
    offset_m: np.ndarray  # signed, + = left of the path
    heading_error_rad: np.ndarray

    @classmethod
    def concatenate(cls, drives: list[RecoveryDrive]) -> RecoveryDrive:
        """One stream of several chapters' drives, in order."""
        return cls(*(np.concatenate([getattr(d, f.name) for d in drives]) for f in fields(cls)))

    def figures(self) -> dict[str, float]:
        """How far the noise pushed the car: the 95th percentile and the largest lateral offset
        and heading error."""
        offset, error = np.abs(self.offset_m), np.degrees(np.abs(self.heading_error_rad))
        return {
            "offset_m_p95": round(float(np.percentile(offset, 95)), 2),
            "offset_m_max": round(float(offset.max()), 2),
            "heading_error_deg_p95": round(float(np.percentile(error, 95)), 2),
            "heading_error_deg_max": round(float(error.max()), 2),
        }

    def as_path(self, distance_m: np.ndarray) -> SmoothPath:
        """The drive as a path the camera can render along (the human's stations)."""
        return SmoothPath(distance_m, self.x, self.y, self.heading_rad, self.curvature_1pm)


def _project(path: SmoothPath, x: float, y: float, near_m: float) -> tuple[float, float]:
    """(station m, signed offset m) of the nearest point of the path's polyline to (x, y)
    among the segments within :data:`PROJECTION_WINDOW_M` of the station ``near_m``."""
    behind, ahead = PROJECTION_WINDOW_M
    lo = max(int(np.searchsorted(path.distance_m, near_m + behind, side="right")) - 1, 0)
    hi = min(int(np.searchsorted(path.distance_m, near_m + ahead)) + 1, len(path.x) - 1)
    hi = max(hi, min(lo + 1, len(path.x) - 1))
    ax, ay = path.x[lo:hi], path.y[lo:hi]
    dx, dy = path.x[lo + 1 : hi + 1] - ax, path.y[lo + 1 : hi + 1] - ay
    length2 = np.maximum(dx * dx + dy * dy, 1e-12)
    t = np.clip(((x - ax) * dx + (y - ay) * dy) / length2, 0.0, 1.0)
    px, py = ax + t * dx, ay + t * dy
    best = int(np.argmin((x - px) ** 2 + (y - py) ** 2))
    j = lo + best
    station = path.distance_m[j] + t[best] * (path.distance_m[j + 1] - path.distance_m[j])
    heading = path.heading_rad[j] + t[best] * (path.heading_rad[j + 1] - path.heading_rad[j])
    offset = -(x - px[best]) * math.sin(heading) + (y - py[best]) * math.cos(heading)
    return float(station), float(offset)


def drive_chapter(
    path: SmoothPath,
    rows: np.ndarray,
    speed_mps: np.ndarray,
    rate_hz: float,
    settings: RecoverySettings,
    can: CanConfig,
    rng: np.random.Generator,
) -> RecoveryDrive:
    """Re-drive the consecutive frames ``rows`` of ``path`` (one chapter) from the path's
    pose at the first, with noise (see the module docstring)."""
    rows = np.asarray(rows, dtype=np.int64)
    n, dt = len(rows), 1.0 / rate_hz
    lead = round(can.lag_s * rate_hz)  # the car follows the wheel this many frames later
    decay = math.exp(-dt / settings.noise_time_constant_s)
    kick = settings.wheel_noise_deg * math.sqrt(1.0 - decay * decay)
    max_heading = math.radians(settings.max_heading_error_deg)
    out = {k: np.zeros(n) for k in ("x", "y", "heading", "kappa", "command", "offset", "error")}
    x, y, heading = float(path.x[rows[0]]), float(path.y[rows[0]]), float(path.heading_rad[rows[0]])
    station, noise_deg = float(path.distance_m[rows[0]]), 0.0
    commanded: list[float] = []  # curvature commanded per frame (the car follows it `lead` later)
    for i, row in enumerate(rows):
        station, offset = _project(path, x, y, station)
        path_heading = float(np.interp(station, path.distance_m, path.heading_rad))
        error = math.remainder(heading - path_heading, math.tau)
        v = float(speed_mps[row])
        ahead = min(
            max(settings.lookahead_min_m, settings.lookahead_s * v), settings.lookahead_max_m
        )
        human = float(np.interp(station + v * can.lag_s, path.distance_m, path.curvature_1pm))
        command = human - 2.0 * (offset + ahead * math.sin(error)) / ahead**2
        commanded.append(command)
        noise_deg = decay * noise_deg + kick * float(rng.standard_normal())
        far = abs(offset) > settings.max_offset_m or abs(error) > max_heading
        noise = (
            0.0
            if far
            else float(curvature_for_wheel_deg(noise_deg, can.wheelbase_m, can.steering_ratio))
        )
        followed = commanded[i - lead] if i >= lead else float(path.curvature_1pm[rows[0] + i])
        kappa = followed + noise
        out["x"][i], out["y"][i], out["heading"][i] = x, y, heading
        out["kappa"][i], out["command"][i] = kappa, command
        out["offset"][i], out["error"][i] = offset, error
        if i + 1 < n:  # to the human's next station along the path, along this curvature's arc
            # (an angled car covers more ground per metre of path; never backwards)
            to_go = float(path.distance_m[rows[i + 1]]) - station
            ds = max(to_go, 0.0) / max(math.cos(error), 0.5)
            turn = kappa * ds
            x += ds * math.cos(heading + 0.5 * turn)
            y += ds * math.sin(heading + 0.5 * turn)
            heading += turn
    return RecoveryDrive(
        out["x"], out["y"], out["heading"], out["kappa"],
        wheel_deg_for_curvature(out["command"], can.wheelbase_m, can.steering_ratio),
        out["offset"], out["error"],
    )  # fmt: skip
