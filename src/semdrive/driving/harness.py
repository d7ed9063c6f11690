"""One closed-loop drive of one test chapter: the recording's world, the driver at the wheel.

The world is the recording's own (:class:`~semdrive.world.traffic.Simulation` with the route's
seeds): it runs with the recorded ego to the chapter's start, so traffic, pedestrians and
lights are exactly what the human met there. Then the driver takes over, in the human's pose
and speed, on the human's route:

- a model's predicted steering-wheel angle and speed become motion through the bicycle model
  (:mod:`semdrive.driving.vehicle`), applied in SUMO with ``moveToXY`` in free placement (the ego
  can leave its lane) and ``setSpeed`` (so that background traffic and lights react to it);
- the human replay moves the ego along the recorded poses; SUMO's own driver is let loose;
- a command driver (:mod:`semdrive.driving.drivers`: stand-still, the training mean, the
  human's CAN replayed by place) gives a steering-wheel angle and speed each step, which move
  the car through the same bicycle model as a model's.

Every 0.1 s the detectors log collisions (footprints that overlap; SUMO's own lane-based
reports are logged beside them as a diagnostic), red lights, lane departures, time off the
road, time standing with nothing to wait for, and the progress along the human's path. An
intervention (off the road, off the route or stuck for longer than the thresholds) puts the
ego back on the human's path where it had got to, is counted, and the drive goes on (the
human's route given to SUMO again). The drive ends when the route is completed or after the
human's time times ``time_allowance``.
"""

from __future__ import annotations

import logging
import math
import pickle
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from semdrive.config import known_values
from semdrive.driving.camera_view import CameraView
from semdrive.driving.chapters import TestChapter
from semdrive.driving.drivers import CommandView
from semdrive.driving.infractions import (
    CollisionDetector,
    EpisodeCounter,
    LaneMap,
    RedLightDetector,
)
from semdrive.driving.interventions import PathCursor, SafetyDriver
from semdrive.driving.route_view import GpsReceiver, GpsRouteCursor, RouteView
from semdrive.driving.vehicle import (
    VehicleConfig,
    VehicleState,
    curvature_of_steering,
    steering_for_curvature,
    step,
)
from semdrive.layout import DataLayout
from semdrive.maps.matching import MapMatcher
from semdrive.maps.render import gps_track_heading
from semdrive.maps.roadmap import RoadMap
from semdrive.maps.stages import read_free_flow
from semdrive.recording.reader import list_routes, route_info
from semdrive.sensors.camera import CameraRenderer
from semdrive.world.network import net_to_lonlat
from semdrive.world.sumo_terms import EGO_ID, signal_char
from semdrive.world.traffic import Simulation
from semdrive.world.traffic_net import TrafficNet

log = logging.getLogger(__name__)

#: The human log's columns the loop reads per step (as numpy arrays: no pandas per step).
HUMAN_COLUMNS = ("x_m", "y_m", "heading_rad", "speed_mps", "steering_deg", "speed_kmh")
#: Where, along the human's path, the route counts as completed (m before its end).
COMPLETION_MARGIN_M = 2.0
SUMO_REFERENCE_TYPE = "sumo_reference"


#: The keys of conf/drive.yaml's ``drive:`` that the stage reads, not the harness.
DRIVE_STAGE_KEYS = (
    "out_root", "chapters", "clusters_file", "workers", "max_chapter_s", "torch_threads",
    "score", "plots", "video_frames", "fault_injection",
)  # fmt: skip


@dataclass(frozen=True)
class DriveSettings:
    """The ``drive:`` thresholds of conf/drive.yaml (see there)."""

    time_allowance: float = 1.25
    perceive_every_n_steps: int = 1
    lane_departure_m: float = 1.2
    lane_departure_min_s: float = 1.0
    off_route_m: float = 3.5
    off_route_min_s: float = 2.0
    off_road_min_s: float = 1.0
    stuck_speed_mps: float = 0.5
    stuck_s: float = 12.0
    ahead_clear_m: float = 20.0
    tomtom_lag_s: float = 1.2
    route_source: str = "truth"
    gps_window_fixes: int = 20
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> DriveSettings:
        """From conf/drive.yaml's ``drive:`` section; its other keys (``DRIVE_STAGE_KEYS``:
        what the stage reads) pass, every other key is refused."""
        values = known_values(cls, cfg, "drive", also=DRIVE_STAGE_KEYS)
        values["vehicle"] = VehicleConfig.from_config(cfg.get("vehicle"))
        if values.get("route_source", "truth") not in ("truth", "gps"):
            raise ValueError(
                f"drive.route_source must be truth or gps, not {values['route_source']!r}"
            )
        return cls(**values)


class DriveWorld:
    """The per-map parts a drive needs, each loaded on first use and kept for the process's
    next chapters (the reference drivers need neither the camera nor the road map)."""

    def __init__(self, data: DataLayout, map_name: str, world_cfg: Mapping[str, Any]) -> None:
        self.data, self.map_name, self.world_cfg = data, map_name, world_cfg
        self.net_path, self.scene_path, self.osm_path = map_files(data, map_name)

    @cached_property
    def camera(self) -> CameraRenderer:
        with self.scene_path.open("rb") as handle:
            scene = pickle.load(handle)
        return CameraRenderer.from_config(scene, self.world_cfg["sensors"]["camera"])

    @cached_property
    def traffic_net(self) -> TrafficNet:
        """The net as the simulation reads it (one sumolib parse per map and process, shared
        by every chapter's :class:`Simulation` and by :attr:`lane_map`)."""
        return TrafficNet(self.net_path)

    @cached_property
    def lane_map(self) -> LaneMap:
        return LaneMap(self.traffic_net.sumolib_net)

    @cached_property
    def road_map(self) -> RoadMap:
        return RoadMap.from_osm(self.osm_path)

    @cached_property
    def matcher(self) -> MapMatcher:
        return MapMatcher(self.road_map)

    @cached_property
    def free_flow(self) -> Mapping[int, float] | None:
        return read_free_flow(self.data.maps / f"{self.map_name}.freeflow.csv")

    @cached_property
    def net_to_lonlat(self) -> Callable[..., tuple[np.ndarray, np.ndarray]]:
        return net_to_lonlat(self.net_path)


def map_files(data: DataLayout, map_name: str) -> tuple[Path, Path, Path]:
    """(SUMO net, camera scene, OSM file) of a map under a world's folders."""
    for route_dir in list_routes(data.recordings):
        info = route_info(route_dir)
        if info["map"] == map_name:
            osm = (route_dir.parent / info["map_file"]).resolve()
            return data.world / f"{map_name}.net.xml", data.world / f"{map_name}.scene.pkl", osm
    raise ValueError(f"no recorded route uses the map {map_name!r}")


@dataclass
class DriveLog:
    steps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    video: list[dict[str, Any]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    def event(self, chapter: TestChapter, t: float, x: float, y: float, kind: str, detail: str):
        self.events.append(
            {"route": chapter.route, "chapter": chapter.chapter, "time_s": round(t, 3),
             "x_m": x, "y_m": y, "kind": kind, "detail": detail}
        )  # fmt: skip


ROUTE_MATCH_M = 10.0  # the ego is put on its route's lanes when one is this close


class _Ego:
    """The ego in SUMO under the harness's hands."""

    def __init__(self, ls: Any, length_m: float) -> None:
        self.ls = ls
        self.length_m = length_m

    def place(self, state: VehicleState, keep_speed: bool = True) -> None:
        """Put the ego's centre at the state's pose at its speed; without ``keep_speed`` SUMO's
        own driver takes over again from there.

        SUMO places the ego on a lane of its route within ``ROUTE_MATCH_M`` (keepRoute=1),
        else on any lane (keepRoute=2, which replaces the route). Free placement everywhere
        put a car crossing a junction cluster onto an internal lane of another turn, driving
        against it, and libsumo then crashed in its next step (a segmentation fault, measured
        2026-12-21 on helsinki_03:1, deterministic; with route placement the chapter drives
        through)."""
        half = 0.5 * self.length_m
        fx = state.x_m + half * math.cos(state.heading_rad)
        fy = state.y_m + half * math.sin(state.heading_rad)
        angle = (90.0 - math.degrees(state.heading_rad)) % 360.0
        try:
            self.ls.vehicle.moveToXY(
                EGO_ID, "", -1, fx, fy, angle, keepRoute=1, matchThreshold=ROUTE_MATCH_M
            )
        except self.ls.TraCIException:  # off its route: anywhere
            self.ls.vehicle.moveToXY(EGO_ID, "", -1, fx, fy, angle, keepRoute=2)
        self.ls.vehicle.setSpeed(EGO_ID, max(0.0, state.speed_mps) if keep_speed else -1.0)

    def follow_route(self, edges: tuple[str, ...]) -> None:
        """Give SUMO the human's remaining route (its signals and lanes ahead)."""
        road = self.ls.vehicle.getRoadID(EGO_ID)
        if road not in edges:
            return
        try:
            self.ls.vehicle.setRoute(EGO_ID, list(edges[edges.index(road) :]))
        except self.ls.TraCIException as exc:
            log.info("route of the human not accepted from %s: %s", road, exc)


def _hand_over(sim: Simulation, route: tuple[str, ...], mode: str) -> _Ego:
    """The driver takes the ego: SUMO stops driving it (model, replay) or drives it with its
    default passenger type, without the human profile's speed caps (sumo)."""
    ls = sim.ls
    ego = _Ego(ls, float(ls.vehicle.getLength(EGO_ID)))
    if mode == "sumo":
        if SUMO_REFERENCE_TYPE not in ls.vehicletype.getIDList():
            ls.vehicletype.copy("DEFAULT_VEHTYPE", SUMO_REFERENCE_TYPE)
        ls.vehicle.setType(EGO_ID, SUMO_REFERENCE_TYPE)
        ls.vehicle.setMaxSpeed(EGO_ID, 70.0)
    else:
        ls.vehicle.setSpeedMode(EGO_ID, 0)
        ls.vehicle.setLaneChangeMode(EGO_ID, 0)
    ego.follow_route(route)
    return ego


def run_to_start(sim: Simulation, chapter: TestChapter) -> Any:
    """Run the recording's world (its ego driven as recorded) to the chapter's first frame;
    return the suspended frame generator (closed by the caller)."""
    frames = sim.frames()
    first = round(chapter.start_s / sim.settings.step_s)
    for frame in frames:
        if round(frame.time_s / sim.settings.step_s) >= first:
            return frames
    raise RuntimeError(f"{chapter.key}: the simulation ended before the chapter's start")


@dataclass
class _Detectors:
    """The per-chapter infraction and intervention detectors."""

    collisions: CollisionDetector  # footprints: the collisions that count
    sumo_reports: CollisionDetector  # SUMO's lane-based reports: a diagnostic only
    red_light: RedLightDetector
    lane_departure: EpisodeCounter
    off_road: EpisodeCounter

    @classmethod
    def new(cls, s: DriveSettings, ego_length_m: float) -> _Detectors:
        return cls(
            CollisionDetector(ego_length_m=ego_length_m),
            CollisionDetector(ego_length_m=ego_length_m),
            RedLightDetector(),
            EpisodeCounter(s.lane_departure_min_s),
            EpisodeCounter(s.off_road_min_s),
        )


class ChapterDrive:
    """One driver on one chapter (see the module docstring); :meth:`run` returns its log."""

    def __init__(
        self,
        sim: Simulation,
        chapter: TestChapter,
        driver: Any,
        world: DriveWorld,
        settings: DriveSettings,
        camera: CameraView | None,
        route: RouteView | None,
        video_frames: int = 0,
    ) -> None:
        self.sim, self.ls = sim, sim.ls
        self.chapter, self.driver, self.world, self.s = chapter, driver, world, settings
        self.camera, self.route = camera, route
        self.video_frames = video_frames
        self.dt = float(sim.settings.step_s)
        human = chapter.human
        self.human = human
        self.h = {c: human[c].to_numpy() for c in HUMAN_COLUMNS}  # per-step look-ups, no pandas
        self.n_human = len(human)
        self.human_xy = human[["x_m", "y_m"]].to_numpy()
        # the human's progress along its own path per row: its speed at the ego's place
        self.human_s_m = np.r_[0.0, np.cumsum(np.hypot(*np.diff(self.human_xy, axis=0).T))]
        self.cursor = PathCursor(self.human_xy)
        self.safety = SafetyDriver(settings, human, self.cursor)
        self.route_edges = world.lane_map.connected_route(chapter.sumo_edges)
        self.route_lanes = world.lane_map.route_lanes(self.route_edges)
        self.route_s: float | None = None
        self.fixes: list[tuple[float, float, float]] = []  # GPS fix x, y and route s per step
        self.gps = GpsReceiver(
            human[["gps_dx_m", "gps_dy_m"]].to_numpy(), human["gps_new_fix"].to_numpy(),
            self._net_to_road,
        )  # fmt: skip
        self.gps_route = (
            GpsRouteCursor(world.matcher, route, settings.gps_window_fixes)
            if route is not None and settings.route_source == "gps"
            else None
        )
        self.log = DriveLog()
        self.interventions = 0

    # ---- the loop ---------------------------------------------------------------------------

    def run(self, step_hook: Callable[[int], None] | None = None) -> DriveLog:
        """Drive the chapter; ``step_hook(k)``, where given, is called before each step ``k``
        (the stage's fault-injection test hook)."""
        state = self._human_state(0)
        mode = self.driver.mode
        ego = _hand_over(self.sim, self.route_edges, mode)
        self.ego_length_m = ego.length_m
        self.detectors = _Detectors.new(self.s, ego.length_m)
        first = round(self.chapter.start_s / self.dt)
        n_steps = round(self.chapter.duration_s * self.s.time_allowance / self.dt)
        prediction: np.ndarray | None = None
        self.just_reset = False
        started = time.perf_counter()
        for k in range(n_steps):
            if step_hook is not None:
                step_hook(k)
            t = k * self.dt
            if mode == "sumo":
                state = self._sumo_state(state)
            world = self._observe_world(state)
            progress = self._detect(t, state, world, prediction)
            if progress >= self.cursor.length_m:
                break
            if mode == "replay" and k + 1 >= self.n_human:
                break
            reset = self._intervention(t, state, world)
            self.just_reset = reset is not None
            if reset is not None:
                state, prediction = reset, None  # no stale prediction after a reset
            else:  # the state of the next step
                state, prediction = self._decide(k, t, state, world, prediction)
            if mode != "sumo" or reset is not None:  # SUMO's driver too is put back
                ego.place(state, keep_speed=mode != "sumo")
            if reset is not None:
                ego.follow_route(self.route_edges)  # the human's route again from there
            self.sim.follow_ego(state.x_m, state.y_m)
            self.sim.advance(first + k + 1)
            if EGO_ID in self.ls.simulation.getArrivedIDList():
                # placed off the human's route, the ego's route is the one edge it is on, and
                # SUMO removes it at that edge's end; any further query on it would be on a
                # vehicle SUMO has freed (the closed loop's libsumo crash): the chapter ends
                why = "SUMO removed the ego: it arrived at the end of its route"
                self.log.event(self.chapter, t, state.x_m, state.y_m, "ego_removed", why)
                break
        self.log.seconds["drive_s"] = time.perf_counter() - started
        self.log.seconds["simulated_s"] = round(k * self.dt, 3)
        return self.log

    def _sumo_state(self, previous: VehicleState) -> VehicleState:
        """SUMO's driver's state; its steering-wheel angle from the path's curvature (yaw
        change per metre driven), as ``sensors.can`` derives the recorded angle."""
        reading = self.sim.ego.observe(self.chapter.chapter)
        accel = (reading.speed_mps - previous.speed_mps) / self.dt
        travel_m = reading.speed_mps * self.dt
        turn = math.remainder(reading.heading_rad - previous.heading_rad, math.tau)
        steering = (
            float(steering_for_curvature(turn / travel_m, self.s.vehicle))
            if travel_m > 0.05
            else previous.steering_wheel_deg
        )
        return VehicleState(
            reading.x, reading.y, reading.heading_rad, reading.speed_mps, steering, accel
        )

    def _observe_world(self, state: VehicleState) -> dict[str, Any]:
        """Agents (by id), signal states and the next signal around the ego."""
        ls, reader = self.ls, self.sim.reader
        nearby = ls.vehicle.getContextSubscriptionResults(EGO_ID) or {}
        agents = reader.agents_by_id(nearby, state.x_m, state.y_m)
        tls = ls.vehicle.getNextTLS(EGO_ID)
        nxt = tls[0] if tls else None
        colliders = set()
        for c in ls.simulation.getCollisions():
            if c.collider == EGO_ID or c.victim == EGO_ID:
                colliders.add(c.victim if c.collider == EGO_ID else c.collider)
        return {
            "agents": agents,
            "signals": reader.signal_states(state.x_m, state.y_m, refresh=True),
            "next_signal": (nxt[2], signal_char(nxt[3])) if nxt else (None, None),
            "colliders": colliders,
        }

    # ---- detectors --------------------------------------------------------------------------

    def _human_row(self, t: float) -> int | None:
        """The human's log row at drive time ``t``, or None after its end."""
        k = round(t / self.dt)
        return k if k < self.n_human else None

    def _human_state(self, k: int, accel_mps2: float = 0.0) -> VehicleState:
        h = self.h
        return VehicleState(
            float(h["x_m"][k]), float(h["y_m"][k]), float(h["heading_rad"][k]),
            float(h["speed_mps"][k]), float(h["steering_deg"][k]), accel_mps2,
        )  # fmt: skip

    def _detect(
        self, t: float, state: VehicleState, world: dict[str, Any], prediction: np.ndarray | None
    ) -> float:
        """Log the step and its events; return the progress along the human's path."""
        d, ch = self.detectors, self.chapter
        x, y = state.x_m, state.y_m
        progress, _ = self.cursor.locate(x, y)
        if progress >= self.cursor.length_m - COMPLETION_MARGIN_M:
            progress = self.cursor.length_m  # the route's end is reached
        lane_offset = self.lane_offset_m = self.route_lanes.offset_m(x, y)
        off_road = self.world.lane_map.off_road(x, y)
        hits = d.collisions.update(x, y, state.heading_rad, world["agents"], time_s=t)
        for aid, kind in hits:
            self.log.event(ch, t, x, y, f"collision_{kind}", self._contact(aid, state, world))
        for aid, _ in d.sumo_reports.reported(world["colliders"], world["agents"], time_s=t):
            self.log.event(ch, t, x, y, "sumo_collision_report", self._contact(aid, state, world))
        distance, signal = world["next_signal"]
        if d.red_light.update(signal, distance):
            self.log.event(ch, t, x, y, "red_light", "")
        if d.lane_departure.update(lane_offset > self.s.lane_departure_m, t):
            self.log.event(ch, t, x, y, "lane_departure", f"{lane_offset:.2f} m")
        self.off_road_fired = d.off_road.update(off_road, t)
        if self.off_road_fired:
            self.log.event(ch, t, x, y, "off_road", "")
        row = self._human_row(t)
        h = self.h
        nan = float("nan")
        self.log.steps.append(
            {
                "route": ch.route, "chapter": ch.chapter, "time_s": round(t, 3),
                "x_m": x, "y_m": y, "heading_rad": state.heading_rad,
                "speed_mps": state.speed_mps, "accel_mps2": state.accel_mps2,
                "steering_wheel_deg": state.steering_wheel_deg,
                "curvature_1pm": curvature_of_steering(state.steering_wheel_deg, self.s.vehicle),
                "predicted_steering_deg": nan if prediction is None else prediction[0, 0],
                "predicted_speed_kmh": nan if prediction is None else prediction[0, 1],
                "human_x_m": nan if row is None else h["x_m"][row],
                "human_y_m": nan if row is None else h["y_m"][row],
                "human_steering_deg": nan if row is None else h["steering_deg"][row],
                "human_speed_kmh": nan if row is None else h["speed_kmh"][row],
                "human_speed_here_kmh": float(np.interp(progress, self.human_s_m, h["speed_kmh"])),
                "route_progress_m": progress, "route_length_m": self.cursor.length_m,
                "lane_offset_m": lane_offset,
                "speed_limit_kmh": self.route_lanes.speed_limit_mps(x, y) * 3.6,
                "off_road": off_road,
                "next_signal_state": signal or "", "interventions": self.interventions,
                "reset": self.just_reset, "idle": False,
            }
        )  # fmt: skip
        return progress

    @staticmethod
    def _contact(agent_id: str, state: VehicleState, world: dict[str, Any]) -> str:
        """A contact's detail: who, whether SUMO reported it too, where it was."""
        source = "sumo" if agent_id in world["colliders"] else "footprint"
        agent = world["agents"].get(agent_id)
        if agent is None:
            return f"{agent_id} ({source})"
        c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
        dx, dy = agent.x - state.x_m, agent.y - state.y_m
        return (
            f"{agent_id} ({source}, {agent.kind} at {dx * c + dy * s:+.1f} m ahead, "
            f"{-dx * s + dy * c:+.1f} m left)"
        )

    def _ahead_clear(self, state: VehicleState, world: dict[str, Any]) -> bool:
        """No red or amber light and no road user close ahead: standing is not waiting."""
        distance, signal = world["next_signal"]
        if signal in ("r", "y") and distance is not None and distance < 60.0:
            return False
        c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
        for agent in world["agents"].values():
            dx, dy = agent.x - state.x_m, agent.y - state.y_m
            along, across = dx * c + dy * s, -dx * s + dy * c
            if 0.0 < along < self.s.ahead_clear_m and abs(across) < 2.5:
                return False
        return True

    def _intervention(
        self, t: float, state: VehicleState, world: dict[str, Any]
    ) -> VehicleState | None:
        """The safety driver's reset (see :class:`SafetyDriver`), logged and counted."""
        standing = state.speed_mps < self.s.stuck_speed_mps
        reason = self.safety.check(
            t,
            off_road=self.off_road_fired,
            route_offset_m=self.lane_offset_m,
            standing=standing,
            excused=standing and not self._ahead_clear(state, world),
        )
        self.log.steps[-1]["idle"] = self.safety.stuck.idle  # the step _detect just logged
        if not reason:
            return None
        if reason == "off_route":
            why = f"{self.lane_offset_m:.1f} m from the route's lanes"
            self.log.event(self.chapter, t, state.x_m, state.y_m, "off_route", why)
        self.interventions += 1
        self.log.event(self.chapter, t, state.x_m, state.y_m, "intervention", reason)
        self.route_s, self.fixes = None, []
        self.gps.reset()
        if self.gps_route is not None:
            self.gps_route.reset()
        if self.camera is not None:
            self.camera.reset_motion()
        if hasattr(self.driver, "reset"):
            self.driver.reset()
        return self.safety.reset()

    # ---- the driver -------------------------------------------------------------------------

    def _decide(
        self,
        k: int,
        t: float,
        state: VehicleState,
        world: dict[str, Any],
        prediction: np.ndarray | None,
    ) -> tuple[VehicleState, np.ndarray | None]:
        """The ego's state at the next step: the human's recorded one (replay, and a model's
        first steps while its history fills), or the model's command through the vehicle."""
        driver = self.driver
        self.t = t
        if driver.mode == "model" and k % self.s.perceive_every_n_steps:
            if self.camera is not None and "flow" in driver.camera_keys:
                self._camera_frame(state, world, perceive=False)  # the flow's previous frame
        elif driver.mode == "model":
            inputs, frame = self._perceive(state, world)
            driver.push(inputs)
            if driver.ready:
                prediction = driver.predict()
            if len(self.log.video) < self.video_frames:
                self.log.video.append(self._video_frame(t, state, frame, inputs, prediction))
        if driver.mode == "command":  # this step's command, applied at once
            view = CommandView(
                t, self.dt, state, self.cursor, self.human_s_m, self.h, world["agents"],
                world["next_signal"], self.route_lanes.speed_limit_mps(state.x_m, state.y_m),
                self.ego_length_m,
            )  # fmt: skip
            steering_deg, speed_kmh = driver.command(view)
            return step(state, steering_deg, speed_kmh / 3.6, self.dt, self.s.vehicle), None
        if driver.mode == "replay" or prediction is None:
            j = min(k + 1, self.n_human - 1)
            accel = (float(self.h["speed_mps"][j]) - state.speed_mps) / self.dt
            return self._human_state(j, accel), prediction
        # the model's command at t, applied at once as the command drivers' (within the wheel's
        # rate and a human's acceleration: semdrive.driving.vehicle.step)
        steering_deg, speed_kmh = float(prediction[0, 0]), float(prediction[0, 1])
        return step(state, steering_deg, speed_kmh / 3.6, self.dt, self.s.vehicle), prediction

    def _perceive(self, state: VehicleState, world: dict[str, Any]) -> tuple[dict, Any]:
        """The model's inputs of this step: camera keys and route keys."""
        inputs: dict[str, np.ndarray] = {}
        frame = None
        if self.camera is not None:
            frame = self._camera_frame(state, world, perceive=True)
            inputs.update(frame.inputs)
        if self.route is not None:
            inputs.update(self._route_inputs(state))
        return inputs, frame

    def _camera_frame(self, state: VehicleState, world: dict[str, Any], perceive: bool) -> Any:
        return self.camera.observe(
            state.x_m, state.y_m, state.heading_rad, list(world["agents"].values()),
            world["signals"], perceive=perceive,
        )  # fmt: skip

    def _net_to_road(self, x_m: float, y_m: float) -> tuple[float, float, float, float]:
        """Net metres -> (road-map x, y, lat, lon)."""
        lon, lat = self.world.net_to_lonlat(x_m, y_m)
        rx, ry = self.world.road_map.to_xy(float(lat), float(lon))
        return float(rx), float(ry), float(lat), float(lon)

    def _route_inputs(self, state: VehicleState) -> dict[str, np.ndarray]:
        """The semantic map vector and renders at the ego's place on its route: located from
        its true pose (``route_source: truth``) or from its GPS through the map matcher
        (``gps``)."""
        route, keys = self.route, self.driver.route_keys
        row = min(round(self.t / self.dt), self.n_human - 1)
        fix = self.gps.read(row, state.x_m, state.y_m)
        if self.gps_route is not None:
            self.route_s = self.gps_route.update(self.t, fix.lat, fix.lon, fix.new, state.speed_mps)
        if self.gps_route is None or self.route_s is None:
            rx, ry, _, _ = self._net_to_road(state.x_m, state.y_m)
            self.route_s, _ = route.locate(rx, ry, self.route_s)
        self.fixes.append((fix.x_m, fix.y_m, float(self.route_s)))
        out: dict[str, np.ndarray] = {}
        if "features" in keys:
            out["features"] = route.features_at(self.route_s).astype(np.float32)
        if "here" in keys:
            out["here"] = route.here(self.route_s).transpose(2, 0, 1).copy()
        if "tomtom" in keys:
            out["tomtom"] = self._tomtom(route).transpose(2, 0, 1).copy()
        return out

    def _tomtom(self, route: RouteView) -> np.ndarray:
        """The phone app's view: the held GPS fix of ``tomtom_lag_s`` ago, rotated by the GPS
        track's heading, the route split where the car was then."""
        lag = round(self.s.tomtom_lag_s / (self.dt * self.s.perceive_every_n_steps))
        recent = np.asarray(self.fixes[-(lag + 30) :])
        j = max(0, len(recent) - 1 - lag)
        heading = float(gps_track_heading(recent[: j + 1, 0], recent[: j + 1, 1])[-1])
        if not math.isfinite(heading):  # no move between fixes yet (a start, a reset): the
            heading = float(route.path.heading_at(recent[j, 2]))  # route's direction
        return route.tomtom(recent[j, 0], recent[j, 1], heading, recent[j, 2])

    def _no_camera(self) -> np.ndarray:
        """A black camera panel for the video of a model without a camera."""
        camera = self.world.camera
        return np.zeros((camera.height, camera.width, 3), np.uint8)

    def _video_frame(
        self, t: float, state: VehicleState, frame: Any, inputs: dict, prediction: np.ndarray | None
    ) -> dict[str, Any]:
        row = self._human_row(t)
        h = self.h
        render = inputs.get("here", inputs.get("tomtom"))
        return {
            "time_s": t,
            "camera_rgb": self._no_camera() if frame is None else frame.rgb,
            "render_rgb": None if render is None else render.transpose(1, 2, 0),
            "predicted": None if prediction is None else (prediction[0, 0], prediction[0, 1]),
            "human": None if row is None else (h["steering_deg"][row], h["speed_kmh"][row]),
            "applied": (state.steering_wheel_deg, state.speed_mps * 3.6),
        }
