"""Traffic of one route: libsumo in-process, background vehicles and pedestrians, and the ego
vehicle driven by human driver profiles. Yields one :class:`WorldFrame` per 0.1 s step.

This module runs the simulation loop and extracts the frames; the traffic itself is made by
three collaborators the simulation owns, each with its own seeded random stream:

- :class:`~semdrive.world.demand.Demand`: background trips, a Poisson process inserted
  through libsumo (no randomTrips/duarouter subprocesses or files); at t = 0 the network is
  filled with trips already under way, so the warm-up only has to settle the queues.
- :class:`~semdrive.world.pedestrians.Pedestrians`: persons in a bubble around the ego.
- :class:`~semdrive.world.ego_controller.EgoController`: the ego's errand route, its
  curve-speed cap, unblocking and re-insertion.

Both vehicles and pedestrians keep flowing for the whole route.

Why it is built this way:

- **libsumo, one instance per process** (a libsumo limitation). The caller runs each route in
  its own spawned process; :func:`simulate_route` refuses to start a second instance.
- **The ego never vanishes**: SUMO's teleporting is off (``--time-to-teleport -1``);
  background vehicles that wait longer than ``background_max_wait_s`` are removed (gridlock
  breaker) and the ego controller unblocks the ego. Collisions only warn.
- **Driver profiles** (``driver_profiles.<name>``: ``sumo`` vType attributes, the lateral
  budget and the curve deceleration) switch per chapter (``chapter = floor(t / chapter_s)``),
  cycling from a route-specific offset.
- **Per-step cost** is kept low with subscriptions: one variable subscription for the ego,
  context subscriptions (vehicles, persons) around it, and signal states only for the few
  traffic lights near it. Measured (CPU time, SUMO + this module, 900 s routes of the
  embedded world): about 1.5 ms per step on Helsinki, 1.3 ms on the countryside.
- Optional ``traffic:`` keys beyond the world configs: see :class:`TrafficSettings`.
- **Reproducible bit for bit** for a seed: the order of the libsumo calls and of the random
  draws is part of the output (insertion order, ids and colours follow from it).

Positions in the frames are SUMO net coordinates of the *centre* of each vehicle (SUMO's
own position is the middle of the front bumper) and of each person.
"""

from __future__ import annotations

import itertools
import logging
import re
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from semdrive.sensors.palettes import agent_colour
from semdrive.world.demand import Demand
from semdrive.world.ego_controller import EgoController, EgoReading
from semdrive.world.ego_speed import DriverProfile, HumanDriving, driver_profiles
from semdrive.world.network import osm_way_id_of_edge
from semdrive.world.osm_sources import MapSource
from semdrive.world.pedestrians import Pedestrians
from semdrive.world.state import AgentState, WorldFrame
from semdrive.world.sumo_terms import (
    EGO_ID,
    KIND_OF_VCLASS,
    VEHICLE_CLASSES,
    bumper_to_centre,
    heading_of,
    signal_char,
)
from semdrive.world.traffic_net import TrafficNet
from semdrive.world.traffic_settings import TrafficSettings

log = logging.getLogger(__name__)

#: Edge data (mean speed per edge and minute) the simulator writes for the free-flow probe table.
EDGE_DATA_FILE = "edgedata.xml"


def _plain(obj: Any) -> Any:
    """OmegaConf containers -> plain Python (so Hydra configs can be passed in directly)."""
    if hasattr(obj, "_metadata") and hasattr(obj, "_get_node"):
        from omegaconf import OmegaConf

        return OmegaConf.to_container(obj, resolve=True)
    return obj


def count_red_light_crossings(frames: Iterable[WorldFrame]) -> int:
    """How often the ego passed a stop line while its signal was red.

    A stop line is passed when the distance to the next signal was below 3 m in one frame and
    in the next frame that signal is gone (no signal ahead, or the next one is further away).
    """
    count = 0
    prev: WorldFrame | None = None
    for frame in frames:
        if (
            prev is not None
            and prev.next_signal_state == "r"
            and prev.next_signal_distance_m is not None
            and prev.next_signal_distance_m < 3.0
        ):
            gone = (
                frame.next_signal_distance_m is None
                or frame.next_signal_distance_m > prev.next_signal_distance_m + 1.0
            )
            if gone:
                count += 1
        prev = frame
    return count


def profile_offset(route_spec: Mapping[str, Any], n_profiles: int) -> int:
    """Index of the driver profile of a route's first chapter: ``profile_offset`` from the
    route spec, else the trailing number of its name (``helsinki_02`` -> 2), else a hash."""
    if "profile_offset" in route_spec:
        return int(route_spec["profile_offset"]) % n_profiles
    match = re.search(r"(\d+)$", str(route_spec.get("name", "")))
    if match:
        return int(match.group(1)) % n_profiles
    return zlib.crc32(str(route_spec.get("name", "")).encode()) % n_profiles


def edge_data_path(map_source: MapSource, route_name: str) -> Path:
    """Where a route's SUMO edge data (probe traffic speeds) is written."""
    return Path(map_source.work_dir) / "runs" / route_name / EDGE_DATA_FILE


def _write_vtypes(
    path: Path, profiles: Mapping[str, DriverProfile], edge_data: Path | None = None
) -> None:
    """Background and ego vehicle types; SUMO fills the vClass defaults (size, speed).

    With ``edge_data`` SUMO also records every edge's mean speed per 10 s (probe data; fine
    enough that the minutes of held-out chapters can be left out, `world.probes`)."""
    lines = ["<additional>"]
    if edge_data is not None:
        lines.append(
            f'    <edgeData id="probe" file={quoteattr(str(edge_data.resolve()))} period="10"'
            ' excludeEmpty="true"/>'
        )
    for kind, vclass in VEHICLE_CLASSES.items():
        lines.append(f'    <vType id="bg_{kind}" vClass="{vclass}" speedDev="0.1"/>')
    lines.append('    <vType id="bg_person" vClass="pedestrian" speedDev="0.15"/>')
    for name, profile in profiles.items():
        attr_text = " ".join(f"{k}={quoteattr(str(v))}" for k, v in profile.sumo.items())
        lines.append(f'    <vType id="ego_{name}" vClass="passenger" speedDev="0" {attr_text}/>')
    lines.append("</additional>")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


class FrameReader:
    """What a frame reports around the ego besides the ego itself: the agents near it, the
    signal states near it and its speed limit, with the SUMO look-ups that never change
    (vehicle types, lane speed limits, colours) cached."""

    def __init__(self, ls: Any, net: TrafficNet, settings: TrafficSettings) -> None:
        self.ls = ls
        self.tc = ls.constants
        self.net = net
        self.settings = settings
        self.type_info: dict[str, tuple[str, float, float, float]] = {}
        self.colours: dict[str, tuple[int, int, int]] = {}
        self.lane_speed: dict[str, float] = {}
        self.last_speed_limit = 13.89
        self.near_tls: list[str] = []

    def agents(self, nearby: dict, ex: float, ey: float) -> list[AgentState]:
        """Vehicles and persons within ``agent_radius_m`` of the ego centre."""
        return list(self.agents_by_id(nearby, ex, ey).values())

    def agents_by_id(self, nearby: dict, ex: float, ey: float) -> dict[str, AgentState]:
        """:meth:`agents` by SUMO id, in the same order."""
        tc = self.tc
        radius_sq = self.settings.agent_radius_m**2
        out: dict[str, AgentState] = {}
        for aid, values in nearby.items():
            if aid == EGO_ID:
                continue
            kind, length_m, width_m, height_m = self._type(values[tc.VAR_TYPE])
            heading = heading_of(values[tc.VAR_ANGLE])
            x, y = values[tc.VAR_POSITION]
            if kind != "person":  # SUMO reports the front bumper; use the centre
                x, y = bumper_to_centre(x, y, heading, length_m)
            if (x - ex) ** 2 + (y - ey) ** 2 > radius_sq:
                continue
            colour = self._colour(aid, kind)
            out[aid] = AgentState(kind, x, y, heading, length_m, width_m, height_m, colour)
        return out

    def signal_states(self, ex: float, ey: float, refresh: bool) -> dict[str, str]:
        """States of the traffic lights within ``signal_radius_m`` (the set is refreshed
        every few steps; the ego moves only metres in between)."""
        net = self.net
        if not net.tls_ids:
            return {}
        if refresh:
            d_sq = (net.tls_xy[:, 0] - ex) ** 2 + (net.tls_xy[:, 1] - ey) ** 2
            near = np.flatnonzero(d_sq < self.settings.signal_radius_m**2).tolist()
            self.near_tls = [net.tls_ids[i] for i in near]
        get = self.ls.trafficlight.getRedYellowGreenState
        return {tl: get(tl) for tl in self.near_tls}

    def speed_limit(self, lane_id: str) -> float:
        if lane_id.startswith(":"):
            return self.last_speed_limit  # on a junction: the limit of the road it came from
        limit = self.lane_speed.get(lane_id)
        if limit is None:
            limit = self.ls.lane.getMaxSpeed(lane_id)
            self.lane_speed[lane_id] = limit
        self.last_speed_limit = limit
        return limit

    def _type(self, type_id: str) -> tuple[str, float, float, float]:
        """(kind, length, width, height) of a vehicle type."""
        info = self.type_info.get(type_id)
        if info is None:
            vt = self.ls.vehicletype
            kind = KIND_OF_VCLASS.get(vt.getVehicleClass(type_id), "car")
            info = (kind, vt.getLength(type_id), vt.getWidth(type_id), vt.getHeight(type_id))
            self.type_info[type_id] = info
        return info

    def _colour(self, agent_id: str, kind: str) -> tuple[int, int, int]:
        colour = self.colours.get(agent_id)
        if colour is None:
            colour = agent_colour(agent_id, kind)
            self.colours[agent_id] = colour
        return colour


class Simulation:
    """One libsumo run: steps SUMO, lets the demand, the pedestrians and the ego controller
    act at their intervals, and extracts the frames. The recordings use it via
    :func:`simulate_route`; the closed-loop harness (``semdrive.driving``) runs the same world
    to a chapter's start with :meth:`frames`, then steps it with :meth:`advance` while a model
    drives the ego."""

    def __init__(
        self,
        map_source: MapSource,
        route_spec: Mapping[str, Any],
        world_cfg: Mapping[str, Any],
        seed: int,
        sumo_options: Sequence[str] = (),
        net: TrafficNet | None = None,
    ) -> None:
        """``sumo_options``: further SUMO options (the closed loop's collision detection;
        none for the recordings). ``net``: the map's :class:`TrafficNet` where the caller
        already read it (the closed loop keeps one per map and process; it is never
        modified), else it is read from the map source's net."""
        import libsumo

        self.ls = libsumo
        self.route_name = str(route_spec.get("name", "route"))
        self.duration_s = float(route_spec["duration_s"])
        self.chapter_s = float(route_spec.get("chapter_s", self.duration_s))
        if self.duration_s <= 0 or self.chapter_s <= 0:
            raise ValueError("route: duration_s and chapter_s must be > 0")
        self.settings = TrafficSettings.from_config(world_cfg.get("traffic", {}) or {})
        self.steps_per_s = round(1.0 / self.settings.step_s)
        self.profiles = driver_profiles(world_cfg.get("driver_profiles"))
        human = HumanDriving.from_config(world_cfg.get("human_driving"))
        first_profile = profile_offset(route_spec, len(self.profiles))
        self.seed = int(seed)
        self.net_path = Path(map_source.net_path)
        if not self.net_path.exists():
            raise FileNotFoundError(f"SUMO net not found: {self.net_path}")
        self.run_dir = Path(map_source.work_dir) / "runs" / self.route_name
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.net = TrafficNet(self.net_path) if net is None else net
        if not self.net.ego_edges:
            raise ValueError(f"{self.net_path}: the net has no drivable edges for the ego")
        ids = itertools.count()  # one counter: vehicle, person and ego route ids never clash
        s, net = self.settings, self.net
        self.demand = Demand(libsumo, net, s, self.seed, ids)
        self.pedestrians = Pedestrians(libsumo, net, s, self.seed, ids)
        self.ego = EgoController(
            libsumo,
            net,
            s,
            self.profiles,
            human,
            first_profile=first_profile,
            seed=self.seed,
            ids=ids,
            route_name=self.route_name,
            net_path=self.net_path,
        )
        self.reader = FrameReader(libsumo, net, s)
        self.sumo_options = list(sumo_options)
        self.started = False

    # ---- SUMO ------------------------------------------------------------------------------

    def start(self) -> None:
        ls = self.ls
        if ls.simulation.isLoaded():
            raise RuntimeError(
                "a libsumo simulation is already running in this process; "
                "run each route in its own process"
            )
        vtypes = self.run_dir / "vtypes.add.xml"
        _write_vtypes(vtypes, self.profiles, self.run_dir / EDGE_DATA_FILE)
        s = self.settings
        cmd = [
            "sumo",
            "--net-file", str(self.net_path),
            "--additional-files", str(vtypes),
            "--step-length", f"{s.step_s}",
            "--seed", str(self.seed % 2**31),
            "--lanechange.duration", f"{s.lanechange_duration_s}",
            "--pedestrian.model", s.pedestrian_model,
            "--time-to-teleport", "-1",
            "--collision.action", "warn",
            "--intermodal-collision.action", "warn",
            "--max-depart-delay", "20",
            "--ignore-route-errors", "true",
            "--no-step-log", "true",
            "--duration-log.disable", "true",
            "--no-warnings", "true",
            "--error-log", str(self.run_dir / "sumo.log"),
            *self.sumo_options,
        ]  # fmt: skip
        try:
            ls.start(cmd)
            self.started = True
        except Exception as exc:
            raise RuntimeError(
                f"SUMO could not load {self.net_path}: {exc} (see {self.run_dir / 'sumo.log'})"
            ) from exc

    def close(self) -> None:
        if not self.started:  # never close a simulation that another caller started
            return
        self.started = False
        try:
            if self.ls.simulation.isLoaded():
                self.ls.close()
        except Exception:  # closing must never hide the real error
            log.exception("closing libsumo failed")

    def now(self) -> float:
        return self.ls.simulation.getTime()

    def _guarded(self, task: Callable[..., None], *args: Any) -> None:
        """Run a housekeeping task; a refusal by SUMO is logged, never fatal mid-route."""
        try:
            task(*args)
        except self.ls.TraCIException as exc:
            log.warning(
                "%s: %s failed at t=%.1f: %s", self.route_name, task.__name__, self.now(), exc
            )

    # ---- the loop --------------------------------------------------------------------------

    def frames(self) -> Iterator[WorldFrame]:
        s = self.settings
        self.start()
        self._prepare()
        chapter = 0
        for i in range(round(self.duration_s / s.step_s)):
            t = i * s.step_s
            if i > 0:
                new_chapter = int(t / self.chapter_s + 1e-9)
                if new_chapter != chapter:
                    chapter = new_chapter
                    self.ego.switch_profile(chapter)
                self.advance(i)
            yield self._observe(i, t, chapter)
        log.info("%s: done; %s", self.route_name, self._stats())

    def _prepare(self) -> None:
        """Plan the ego's start, fill the network with traffic under way, warm it up and
        insert the ego."""
        planned = self.ego.plan_route()
        # the pedestrians are put around the place where the ego will start
        self.pedestrians.centre_xy = self.net.edge_centre(planned[0])
        n_vehicles = self.demand.fill()
        self.pedestrians.fill()
        log.info(
            "%s: %.2f km² drivable, %.2f km² walkable; %.2f vehicles/s, %.2f persons/s "
            "(around the ego); initial fill %d vehicles, %d persons",
            self.route_name,
            self.net.drive_area_km2,
            self.net.walk_area_km2,
            self.demand.rate_per_s,
            self.pedestrians.rate_per_s,
            n_vehicles,
            self.pedestrians.inserted,
        )
        s = self.settings
        for step in range(round(s.warmup_s / s.step_s)):
            self._spawn_due(self.now())
            self.ls.simulationStep()
            if step % (5 * self.steps_per_s) == 0:
                self.demand.remove_stuck()
        self.ego.depart(0, planned)

    def _spawn_due(self, now: float) -> None:
        """Insert the vehicles and persons due (vehicles keep clear of the ego)."""
        self.demand.spawn_due(now, self.ego.xy)
        self.pedestrians.spawn_due(now)

    def follow_ego(self, x_m: float, y_m: float) -> None:
        """Where the ego is when someone else moves it (the closed loop): the pedestrians'
        bubble and the vehicles' spawn clearance follow it there, as they follow the recorded
        ego through :meth:`frames`."""
        self.ego.xy = (x_m, y_m)
        self.pedestrians.centre_xy = (x_m, y_m)

    def advance(self, i: int) -> None:
        """One step of SUMO to step ``i``, with the demand's housekeeping around it."""
        self._guarded(self._spawn_due, self.now())
        self.ls.simulationStep()
        if i % (5 * self.steps_per_s) == 0:
            self._guarded(self.demand.remove_stuck)
        if i % (2 * self.steps_per_s) == 0:
            self._guarded(self.pedestrians.remove_far)
            self._guarded(self.pedestrians.refresh_bubble)

    def _observe(self, i: int, t: float, chapter: int) -> WorldFrame:
        """Read the ego and its surroundings at step ``i``, let the ego controller act on
        them and return the frame."""
        ls = self.ls
        ego = self.ego
        reading = ego.observe(chapter)
        self.pedestrians.centre_xy = (reading.x, reading.y)
        tls = ls.vehicle.getNextTLS(EGO_ID)
        next_tls = tls[0] if tls else None
        # both context subscriptions (vehicles, persons) land in one dict
        nearby = ls.vehicle.getContextSubscriptionResults(EGO_ID)
        if i % self.steps_per_s == 0:
            self._guarded(ego.maybe_extend_route, reading)
            self._guarded(ego.unblock, reading, next_tls, nearby)
        self._guarded(ego.update_speed_cap, chapter, reading)
        return self._frame(t, chapter, reading, next_tls, nearby, refresh_signals=i % 5 == 0)

    def _frame(
        self,
        t: float,
        chapter: int,
        reading: EgoReading,
        next_tls: tuple | None,
        nearby: dict,
        refresh_signals: bool,
    ) -> WorldFrame:
        reader = self.reader
        lon, lat = self.ls.simulation.convertGeo(reading.x, reading.y)
        return WorldFrame(
            time_s=round(t, 6),
            chapter=chapter,
            driver_profile=self.ego.profile_of(chapter),
            ego_x=reading.x,
            ego_y=reading.y,
            ego_heading_rad=reading.heading_rad,
            ego_speed_mps=reading.speed_mps,
            ego_lat=lat,
            ego_lon=lon,
            ego_edge=reading.road_id,
            ego_lane_index=reading.lane_index,
            ego_speed_limit_mps=reader.speed_limit(reading.lane_id),
            osm_way_id=osm_way_id_of_edge(reading.road_id),
            next_signal_distance_m=next_tls[2] if next_tls else None,
            next_signal_state=signal_char(next_tls[3]) if next_tls else None,
            agents=reader.agents(nearby, reading.x, reading.y),
            signal_states=reader.signal_states(reading.x, reading.y, refresh=refresh_signals),
        )

    def _stats(self) -> dict[str, int]:
        """What the collaborators did, for the end-of-route log line."""
        return {
            "vehicles_inserted": self.demand.inserted,
            "persons_inserted": self.pedestrians.inserted,
            "background_removed": self.demand.removed + self.ego.blockers_removed,
            "ego_unblocks": self.ego.unblocks,
            "ego_reroutes": self.ego.reroutes,
            "ego_reinsertions": self.ego.reinsertions,
        }


def simulate_route(
    map_source: MapSource,
    route_spec: Mapping[str, Any],
    world_cfg: Mapping[str, Any],
    seed: int,
) -> Iterator[WorldFrame]:
    """Simulate one route and yield one frame per step for ``route_spec['duration_s']``.

    ``route_spec``: ``name``, ``duration_s``, ``chapter_s`` (optional ``profile_offset``).
    ``world_cfg``: the world config (``traffic``, ``driver_profiles``); Hydra/OmegaConf
    containers are accepted. Deterministic for a seed. Uses libsumo in this process (one
    simulation per process); SUMO is closed when the generator finishes or is closed.
    """
    sim = Simulation(map_source, _plain(route_spec), _plain(world_cfg), seed)
    try:
        yield from sim.frames()
    finally:
        sim.close()
