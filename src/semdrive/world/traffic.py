"""Traffic of one route: libsumo in-process, background vehicles and pedestrians, and the ego
vehicle driven by human driver profiles. Yields one :class:`WorldFrame` per 0.1 s step.

Why it is built this way:

- **libsumo, one instance per process** (a libsumo limitation). The caller runs each route in
  its own spawned process; :func:`simulate_route` refuses to start a second instance.
- **Demand is inserted through libsumo** (no randomTrips/duarouter subprocesses or files):
  background trips are drawn from a seeded Poisson process whose rate is the configured
  density times the area the road network covers (200 m grid cells that contain a drivable
  lane, so a countryside ring is not credited with the empty fields inside it), are at most
  ``vehicle_max_trip_m`` long (straight line; so the number of vehicles stays bounded on
  large maps), routed with ``simulation.findRoute`` and inserted with ``vehicle.add``. At
  t = 0 the network is filled with trips already under way (random start along their
  route), so the warm-up only has to settle the queues. Departures are kept
  ``spawn_clearance_m`` away from the ego, so cars do not pop up in front of the camera.
- **Pedestrians live in a bubble around the ego** (``pedestrian_radius_m``): the striping
  model costs about 1 ms per step per few hundred persons, and beyond ~120 m the camera
  cannot see them. The bubble is kept at the steady-state density of the configured rate
  (cells entering it are filled at once with persons part-way through their walks; new
  walks start in the ring outside ``pedestrian_clearance_m``); persons leaving it are
  removed. Walks of at most ``pedestrian_max_walk_m`` on sidewalks, footways and crossings
  come from ``findIntermodalRoute`` (~3 ms a call), pooled per cell and reused.
  Both vehicles and pedestrians keep flowing for the whole route.
- **The ego never vanishes**: SUMO's teleporting is off (``--time-to-teleport -1``);
  background vehicles that wait longer than ``background_max_wait_s`` are removed (gridlock
  breaker), and when the ego itself waits ``ego_unblock_after_s`` without a red light
  ahead, the stopped vehicles that block it are removed (and later it is rerouted). Its route
  is extended whenever less than ``EXTEND_AHEAD_M`` is left, so it never arrives: a walk
  through the net's strongly connected core that turns at ``ego_turn_probability`` of the
  junctions where it can (someone on errands), never turns around (the net has no
  turnarounds, and no walk adds up to a U-turn through a junction cluster's short edges) and
  avoids edges it drove recently. Collisions only warn. Should it still disappear, it is re-inserted
  where it was and a warning is logged.
- **Human curve and turn speeds**: SUMO drives edges at their speed limit whatever their
  curvature, and junction turns at netconvert's turn-speed limit. The ego therefore caps its
  speed (``vehicle.setMaxSpeed``) with a speed plan along its whole route, junction-internal
  lanes included, that keeps its lateral acceleration within its profile's budget and brakes
  into curves at its profile's curve deceleration (:mod:`semdrive.world.ego_speed`).
- **Driver profiles** (``driver_profiles.<name>``: ``sumo`` vType attributes, the lateral
  budget and the curve deceleration) switch per chapter (``chapter = floor(t / chapter_s)``),
  cycling from a route-specific offset.
- **Per-step cost** is kept low with subscriptions: one variable subscription for the ego,
  context subscriptions (vehicles, persons) around it, and signal states only for the few
  traffic lights near it. Measured (CPU time, SUMO + this module, 900 s routes of the
  embedded world): about 1.5 ms per step on Helsinki, 1.3 ms on the countryside.
- Optional ``traffic:`` keys beyond the world configs: see :class:`TrafficSettings`.

Positions in the frames are SUMO net coordinates of the *centre* of each vehicle (SUMO's
own position is the middle of the front bumper) and of each person.
"""

from __future__ import annotations

import bisect
import itertools
import logging
import math
import random
import re
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from semdrive.world.ego_speed import (
    NO_SPEED_CAP_MPS,
    CurveSpeedPlan,
    DriverProfile,
    HumanDriving,
    driver_profiles,
    route_geometry,
)
from semdrive.world.network import osm_way_id_of_edge
from semdrive.world.osm_sources import MapSource
from semdrive.world.state import AgentState, WorldFrame

log = logging.getLogger(__name__)

EGO_ID = "ego"
EXTEND_AHEAD_M = 800.0  # extend the ego's route when less than this is left
MIN_EXTENSION_M = 500.0  # a route extension is at least this long
RECENT_EDGES = 30  # the ego's route avoids edges it drove this recently
UTURN_LOOKBACK_M = 30.0  # no route turns by more than MAX_TURN_DEG within this distance
MAX_TURN_DEG = 135.0
AREA_CELL_M = 200.0  # grid cell used to measure the area a network covers
WALKS_PER_CELL = 6  # routed walks kept per 200 m cell and reused (routing is costly)

# Background vehicle classes (SUMO vClass) and the kind reported to the camera.
VEHICLE_CLASSES = {"car": "passenger", "truck": "truck", "bus": "bus", "motorcycle": "motorcycle"}
_KIND_OF_VCLASS = {
    "passenger": "car",
    "private": "car",
    "taxi": "car",
    "evehicle": "car",
    "emergency": "car",
    "authority": "car",
    "delivery": "truck",
    "truck": "truck",
    "trailer": "truck",
    "bus": "bus",
    "coach": "bus",
    "motorcycle": "motorcycle",
    "moped": "motorcycle",
    "bicycle": "bicycle",
    "pedestrian": "person",
}
# Plausible body colours (cars: the usual Nordic mix, buses: HSL blue/white, persons: clothes).
_PALETTES = {
    "car": [
        (235, 235, 235),
        (20, 20, 22),
        (160, 163, 168),
        (95, 98, 104),
        (30, 60, 130),
        (150, 20, 25),
        (25, 70, 45),
        (190, 175, 145),
        (110, 30, 40),
        (200, 200, 205),
    ],
    "truck": [(230, 230, 230), (200, 30, 30), (40, 80, 160), (230, 180, 30), (70, 70, 70)],
    "bus": [(0, 122, 201), (240, 240, 240), (0, 100, 170)],
    "motorcycle": [(20, 20, 20), (180, 20, 20), (230, 120, 20), (40, 40, 150)],
    "bicycle": [(20, 20, 20), (40, 120, 40), (200, 200, 200)],
    "person": [
        (40, 40, 45),
        (30, 45, 90),
        (120, 30, 30),
        (150, 130, 100),
        (60, 90, 60),
        (200, 200, 200),
        (170, 80, 20),
    ],
}

_SIGNAL_STATE = {
    "G": "g",
    "g": "g",
    "y": "y",
    "Y": "y",
    "r": "r",
    "R": "r",
    "u": "r",
    "s": "r",  # green right-turn arrow: stop first, like red
    "o": "g",  # off, blinking: no signal to obey
    "O": "g",
}


@dataclass(frozen=True)
class TrafficSettings:
    """The ``traffic:`` section of a world config. The first five keys are in the world
    configs; the others are optional (defaults here) and may be added there."""

    step_s: float = 0.1
    warmup_s: float = 60.0  # background traffic runs this long before the ego departs
    vehicles_per_hour_per_km2: float = 600.0  # departures per hour per km² of road cells
    pedestrians_per_hour_per_km2: float = 1500.0  # same, per km² of walkable cells
    lanechange_duration_s: float = 3.0  # SUMO --lanechange.duration (continuous changes)
    # shares of background vehicle kinds
    vehicle_mix: tuple[tuple[str, float], ...] = (
        ("car", 0.86),
        ("truck", 0.05),
        ("bus", 0.04),
        ("motorcycle", 0.05),
    )
    vehicle_max_trip_m: float = 3000.0  # straight-line length of background trips (max)
    pedestrian_max_walk_m: float = 600.0  # straight-line length of walks (max)
    pedestrian_radius_m: float = 350.0  # pedestrians are simulated this close to the ego
    pedestrian_clearance_m: float = 60.0  # new walks start at least this far from the ego
    pedestrian_model: str = "striping"  # SUMO --pedestrian.model
    agent_radius_m: float = 120.0  # agents reported in a frame
    signal_radius_m: float = 150.0  # traffic lights reported in a frame
    spawn_clearance_m: float = 150.0  # no vehicle departs this close to the ego
    ego_turn_probability: float = 0.3  # the ego turns at a junction where it can (errands)
    ego_unblock_after_s: float = 45.0  # ego standing this long (no red light): unblock it
    background_max_wait_s: float = 180.0  # background vehicles standing longer: removed

    @classmethod
    def from_config(cls, traffic: Mapping[str, Any]) -> TrafficSettings:
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(traffic) - known
        if unknown:
            raise ValueError(f"unknown traffic settings: {sorted(unknown)}")
        values = dict(traffic)
        if "vehicle_mix" in values:
            mix = dict(values["vehicle_mix"])
            bad = set(mix) - set(VEHICLE_CLASSES)
            if bad:
                raise ValueError(f"vehicle_mix: unknown kinds {sorted(bad)}")
            values["vehicle_mix"] = tuple((k, float(v)) for k, v in mix.items())
        for key in known - {"vehicle_mix", "pedestrian_model"}:
            if key in values:
                values[key] = float(values[key])
        settings = cls(**values)
        if settings.step_s <= 0 or settings.warmup_s < 0:
            raise ValueError("traffic: step_s must be > 0 and warmup_s >= 0")
        return settings


def _plain(obj: Any) -> Any:
    """OmegaConf containers -> plain Python (so Hydra configs can be passed in directly)."""
    if hasattr(obj, "_metadata") and hasattr(obj, "_get_node"):
        from omegaconf import OmegaConf

        return OmegaConf.to_container(obj, resolve=True)
    return obj


def agent_colour(agent_id: str, kind: str) -> tuple[int, int, int]:
    """A colour that stays the same for an agent over the whole route (and across runs)."""
    palette = _PALETTES.get(kind, _PALETTES["car"])
    return palette[zlib.crc32(agent_id.encode("utf-8")) % len(palette)]


def signal_char(state: str) -> str:
    """SUMO link state character -> 'r' | 'y' | 'g'."""
    return _SIGNAL_STATE.get(state, "r")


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


# --------------------------------------------------------------------------------------------
# Static network data (sumolib, read once per route)


class _Network:
    """What the simulation needs to know about the net, precomputed once."""

    def __init__(self, net_path: Path) -> None:
        import sumolib

        net = sumolib.net.readNet(str(net_path), withPrograms=False, withInternal=True)
        self.sumolib_net = net
        self.edge_length: dict[str, float] = {}
        self.edge_lane_shape: dict[str, list[tuple[float, float]]] = {}
        self.drivable: dict[str, list[str]] = {vc: [] for vc in VEHICLE_CLASSES.values()}
        self.walkable: list[str] = []
        ego_edges: list[str] = []
        bboxes: dict[str, tuple[float, float, float, float]] = {}
        drive_cells: set[tuple[int, int]] = set()
        walk_cells: set[tuple[int, int]] = set()
        walk_mid: list[tuple[float, float]] = []
        for edge in net.getEdges():
            if edge.getFunction():  # internal, crossing, walkingarea
                continue
            eid = edge.getID()
            length_m = edge.getLength()
            self.edge_length[eid] = length_m
            shape = edge.getShape()
            xs = [p[0] for p in shape]
            ys = [p[1] for p in shape]
            bboxes[eid] = (min(xs), min(ys), max(xs), max(ys))
            car_lanes = [ln for ln in edge.getLanes() if ln.allows("passenger")]
            if car_lanes:
                self.edge_lane_shape[eid] = car_lanes[0].getShape()
            any_drivable = False
            for vclass in VEHICLE_CLASSES.values():
                if edge.allows(vclass) and length_m >= 10.0:
                    self.drivable[vclass].append(eid)
                    any_drivable = True
            if edge.allows("pedestrian") and length_m >= 5.0:
                self.walkable.append(eid)
                walk_mid.append(_along(shape, 0.5))
                _cells(shape, walk_cells)
            if any_drivable:
                _cells(shape, drive_cells)
            if car_lanes and length_m >= 20.0 and not _dead_end(edge):
                ego_edges.append(eid)
        # the ego only ever aims at edges from which every other such edge can be reached
        # (largest strongly connected part of the car network), so it never gets stuck at the
        # border of an extract
        core = _largest_strong_component(net)
        self.ego_edges = [e for e in ego_edges if e in core]
        # directions at the start and end of each car edge (rad), for the U-turn rule
        self.start_heading: dict[str, float] = {}
        self.end_heading: dict[str, float] = {}
        for eid, shape in self.edge_lane_shape.items():
            (ax, ay), (bx, by) = shape[0], shape[1]
            self.start_heading[eid] = math.atan2(by - ay, bx - ax)
            (ax, ay), (bx, by) = shape[-2], shape[-1]
            self.end_heading[eid] = math.atan2(by - ay, bx - ax)
        # where the ego can go from each core edge: (following the road, turning)
        self.ego_next: dict[str, tuple[list[str], list[str]]] = {
            eid: _car_successors_by_kind(net.getEdge(eid), core) for eid in core
        }
        self.drive_area_km2 = len(drive_cells) * (AREA_CELL_M / 1000.0) ** 2
        self.walk_area_km2 = len(walk_cells) * (AREA_CELL_M / 1000.0) ** 2
        self.bbox = bboxes
        self.walk_mid = np.asarray(walk_mid, dtype=float).reshape(-1, 2)
        self.walk_len = np.asarray([self.edge_length[e] for e in self.walkable], dtype=float)
        cell_keys = sorted(walk_cells)
        self.walk_cell_xy = (np.asarray(cell_keys, dtype=float).reshape(-1, 2) + 0.5) * AREA_CELL_M
        cell_index = {key: i for i, key in enumerate(cell_keys)}
        starts_in_cell: list[list[int]] = [[] for _ in cell_keys]
        self.walk_cell_of: list[int] = []  # cell index of each walkable edge (-1: none)
        for i, (x, y) in enumerate(walk_mid):
            key = (math.floor(x / AREA_CELL_M), math.floor(y / AREA_CELL_M))
            self.walk_cell_of.append(cell_index.get(key, -1))
            if key in cell_index:
                starts_in_cell[cell_index[key]].append(i)
        self.walk_starts_in_cell = [np.asarray(v, dtype=int) for v in starts_in_cell]
        self.drive_weights = {
            vc: list(itertools.accumulate(self.edge_length[e] for e in edges))
            for vc, edges in self.drivable.items()
        }
        self.drive_mid = {
            vc: np.asarray([_midpoint(bboxes[e]) for e in edges], dtype=float).reshape(-1, 2)
            for vc, edges in self.drivable.items()
        }
        self.drive_len = {
            vc: np.asarray([self.edge_length[e] for e in edges], dtype=float)
            for vc, edges in self.drivable.items()
        }
        self.ego_weights = list(itertools.accumulate(self.edge_length[e] for e in self.ego_edges))
        self.tls_ids: list[str] = []
        tls_xy = []
        for tls in net.getTrafficLights():
            stop_lines = [conn[0].getShape()[-1] for conn in tls.getConnections()]
            if stop_lines:
                self.tls_ids.append(tls.getID())
                tls_xy.append(np.mean(np.asarray(stop_lines, dtype=float), axis=0))
        self.tls_xy = np.asarray(tls_xy, dtype=float).reshape(-1, 2)

    def reverses(self, heading_rad: float, edge_id: str) -> bool:
        """Whether entering ``edge_id`` turns by more than MAX_TURN_DEG from ``heading_rad``."""
        turn = math.remainder(self.start_heading[edge_id] - heading_rad, math.tau)
        return abs(turn) > math.radians(MAX_TURN_DEG)

    def near(self, edge_id: str, x: float, y: float, clearance_m: float) -> bool:
        """Whether the edge's bounding box comes within ``clearance_m`` of (x, y)."""
        x0, y0, x1, y1 = self.bbox[edge_id]
        return (x0 - clearance_m <= x <= x1 + clearance_m) and (
            y0 - clearance_m <= y <= y1 + clearance_m
        )


def _along(shape: list[tuple[float, float]], fraction: float) -> tuple[float, float]:
    """The point at ``fraction`` of a polyline's length."""
    lengths = [math.dist(a, b) for a, b in itertools.pairwise(shape)]
    target = fraction * sum(lengths)
    for (a, b), length in zip(itertools.pairwise(shape), lengths, strict=True):
        if target <= length and length > 0:
            t = target / length
            return (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        target -= length
    return shape[-1]


def _midpoint(bbox: tuple[float, float, float, float]) -> tuple[float, float]:
    return (0.5 * (bbox[0] + bbox[2]), 0.5 * (bbox[1] + bbox[3]))


def _cells(shape: list[tuple[float, float]], cells: set[tuple[int, int]]) -> None:
    for (ax, ay), (bx, by) in itertools.pairwise(shape):
        n = max(1, int(math.hypot(bx - ax, by - ay) / 20.0))
        for i in range(n + 1):
            x = ax + (bx - ax) * i / n
            y = ay + (by - ay) * i / n
            cells.add((math.floor(x / AREA_CELL_M), math.floor(y / AREA_CELL_M)))


def _car_connections(edge: Any) -> Iterator[tuple[str, str]]:
    """(target edge id, SUMO direction) of each lane-level car connection out of ``edge``."""
    for target, connections in edge.getOutgoing().items():
        for c in connections:
            if c.getFromLane().allows("passenger") and c.getToLane().allows("passenger"):
                yield target.getID(), c.getDirection()


def _car_successors(edge: Any) -> list[str]:
    """Edges a car can drive onto from ``edge`` (lane-level connections for cars)."""
    return list(dict.fromkeys(target for target, _ in _car_connections(edge)))


def _car_successors_by_kind(edge: Any, allowed: set[str]) -> tuple[list[str], list[str]]:
    """(follow, turn): the car successors of ``edge`` within ``allowed`` that go straight or
    bend with the road, and those that turn left or right (sorted: deterministic)."""
    follow, turn = set(), set()
    for target, direction in _car_connections(edge):
        if target in allowed:
            (turn if direction in ("l", "r") else follow).add(target)
    return sorted(follow - turn), sorted(turn)


def _largest_strong_component(net: Any) -> set[str]:
    """Edge ids of the largest strongly connected component of the car network
    (iterative Tarjan: no recursion limit on big nets)."""
    succ = {
        e.getID(): _car_successors(e)
        for e in net.getEdges()
        if not e.getFunction() and e.allows("passenger")
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    best: set[str] = set()
    counter = 0
    for root in succ:
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            node, i = work.pop()
            if i == 0:
                index[node] = low[node] = counter
                counter += 1
                stack.append(node)
                on_stack.add(node)
            children = [c for c in succ[node] if c in succ]
            if i < len(children):
                work.append((node, i + 1))
                child = children[i]
                if child not in index:
                    work.append((child, 0))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            for child in children:
                if child in on_stack:
                    low[node] = min(low[node], low[child])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > len(best):
                    best = component
    return best


def _dead_end(edge: Any) -> bool:
    """An edge from whose end a car can only turn back (or go nowhere)."""
    back = edge.getFromNode()
    for out in edge.getOutgoing():
        if out.getToNode() is not back and out.allows("passenger"):
            return False
    return True


# --------------------------------------------------------------------------------------------
# The simulation


#: Edge data (mean speed per edge and minute) the simulator writes for the free-flow probe table.
EDGE_DATA_FILE = "edgedata.xml"


def edge_data_path(map_source: MapSource, route_name: str) -> Path:
    """Where a route's SUMO edge data (probe traffic speeds) is written."""
    return Path(map_source.work_dir) / "runs" / route_name / EDGE_DATA_FILE


def _write_vtypes(
    path: Path, profiles: Mapping[str, DriverProfile], edge_data: Path | None = None
) -> None:
    """Background and ego vehicle types; SUMO fills the vClass defaults (size, speed).

    With ``edge_data`` SUMO also records every edge's mean speed per minute (probe data)."""
    lines = ["<additional>"]
    if edge_data is not None:
        lines.append(
            f'    <edgeData id="probe" file={quoteattr(str(edge_data.resolve()))} period="60"'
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


def _choose(rng: random.Random, items: list[str], cum_weights: list[float]) -> str:
    return items[bisect.bisect_left(cum_weights, rng.random() * cum_weights[-1])]


class _Simulation:
    """One libsumo run: demand, the ego and the frames. Used only via simulate_route."""

    def __init__(
        self,
        map_source: MapSource,
        route_spec: Mapping[str, Any],
        world_cfg: Mapping[str, Any],
        seed: int,
    ) -> None:
        import libsumo

        self.ls = libsumo
        self.tc = libsumo.constants
        self.route_name = str(route_spec.get("name", "route"))
        self.duration_s = float(route_spec["duration_s"])
        self.chapter_s = float(route_spec.get("chapter_s", self.duration_s))
        if self.duration_s <= 0 or self.chapter_s <= 0:
            raise ValueError("route: duration_s and chapter_s must be > 0")
        self.settings = TrafficSettings.from_config(world_cfg.get("traffic", {}) or {})
        self.profiles = driver_profiles(world_cfg.get("driver_profiles"))
        self.human = HumanDriving.from_config(world_cfg.get("human_driving"))
        self.profile_names = list(self.profiles)
        self.offset = profile_offset(route_spec, len(self.profile_names))
        self.seed = int(seed)
        self.net_path = Path(map_source.net_path)
        if not self.net_path.exists():
            raise FileNotFoundError(f"SUMO net not found: {self.net_path}")
        self.run_dir = Path(map_source.work_dir) / "runs" / self.route_name
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.net = _Network(self.net_path)
        if not self.net.ego_edges:
            raise ValueError(f"{self.net_path}: the net has no drivable edges for the ego")
        self.rng_ego = random.Random(f"{self.seed}:ego")
        self.rng_veh = random.Random(f"{self.seed}:vehicles")
        self.rng_ped = random.Random(f"{self.seed}:pedestrians")
        s = self.settings
        self.vehicle_rate_per_s = s.vehicles_per_hour_per_km2 * self.net.drive_area_km2 / 3600.0
        self.ped_rate_per_s = 0.0  # depends on the walkable area around the ego, see below
        self.ped_density_per_km2 = 0.0  # steady-state persons per km² of walkable cells
        self.bubble_xy = (math.nan, math.nan)
        self.active_cells: set[int] = set()
        self.walk_pool: dict[int, list[list[str]]] = {}
        self.mix_kinds = [k for k, w in s.vehicle_mix if w > 0]
        self.mix_cum = list(itertools.accumulate(w for _, w in s.vehicle_mix if w > 0))
        self.counter = itertools.count()
        self.type_info: dict[str, tuple[str, float, float, float]] = {}
        self.colours: dict[str, tuple[int, int, int]] = {}
        self.lane_speed: dict[str, float] = {}
        self.stats = {
            "vehicles_inserted": 0,
            "persons_inserted": 0,
            "background_removed": 0,
            "ego_unblocks": 0,
            "ego_reroutes": 0,
            "ego_reinsertions": 0,
        }
        self.ego_xy = (math.nan, math.nan)
        self.ego_route: list[str] = []
        self.ego_route_cum: list[float] = []
        self.current_type = ""
        self.speed_cap = NO_SPEED_CAP_MPS
        self.plan: CurveSpeedPlan | None = None
        self.plan_base = 0  # route index of the plan's first edge
        self.plan_profile = ""
        self.plan_front_m = 0.0  # the ego's front bumper along the plan
        self.ego_length_m = 4.5
        self.last_unblock_t = -1e9
        self.last_speed_limit = 13.89
        self.started = False
        self.near_tls: list[str] = []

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

    # ---- demand ----------------------------------------------------------------------------

    def _vehicle_trip(self) -> tuple[str, list[str], float] | None:
        """(kind, route edges, free-flow travel time) of a random background trip of at most
        ``vehicle_max_trip_m`` straight line (trips of a few km, as in a town or a rural
        district, keep the number of vehicles bounded on large maps)."""
        rng = self.rng_veh
        net = self.net
        kind = self.mix_kinds[bisect.bisect_left(self.mix_cum, rng.random() * self.mix_cum[-1])]
        vclass = VEHICLE_CLASSES[kind]
        edges = net.drivable[vclass]
        if not edges:
            return None
        mids = net.drive_mid[vclass]
        ex, ey = self.ego_xy
        for _ in range(8):
            i = bisect.bisect_left(
                net.drive_weights[vclass], rng.random() * net.drive_weights[vclass][-1]
            )
            a = edges[i]
            if not math.isnan(ex) and net.near(a, ex, ey, self.settings.spawn_clearance_m):
                continue
            d = np.hypot(mids[:, 0] - mids[i, 0], mids[:, 1] - mids[i, 1])
            ends = np.flatnonzero((d > 150.0) & (d < self.settings.vehicle_max_trip_m))
            if len(ends) == 0:
                continue
            cum = np.cumsum(net.drive_len[vclass][ends])
            j = int(ends[min(int(np.searchsorted(cum, rng.random() * cum[-1])), len(cum) - 1)])
            try:
                route = self.ls.simulation.findRoute(a, edges[j], vType=f"bg_{kind}")
            except self.ls.TraCIException:
                continue
            max_route_m = 2.0 * self.settings.vehicle_max_trip_m  # no detours round a ring
            if route.edges and 200.0 <= route.length <= max_route_m:
                return kind, list(route.edges), route.travelTime
        return None

    def _add_vehicle(self, kind: str, edges: list[str]) -> None:
        vid = f"v{next(self.counter)}"
        try:
            self.ls.route.add(f"r_{vid}", edges)
            self.ls.vehicle.add(
                vid,
                f"r_{vid}",
                typeID=f"bg_{kind}",
                depart="now",
                departLane="best",
                departPos="random_free",
                departSpeed="max",
            )
            self.stats["vehicles_inserted"] += 1
        except self.ls.TraCIException as exc:
            log.debug("could not insert %s: %s", vid, exc)

    def refresh_pedestrian_area(self) -> None:
        """Pedestrians live only within ``pedestrian_radius_m`` of the ego (a moving bubble;
        beyond it the camera cannot see them and simulating them would cost most of the step
        time). Walkable 200 m cells that newly enter the bubble are filled at once with the
        steady-state density (departure rate × mean walk time, persons part-way through their
        walk); the departure rate follows the walkable area in the bubble."""
        cells = self.net.walk_cell_xy
        bx, by = self.bubble_xy
        if len(cells) == 0 or math.isnan(bx):
            return
        d_sq = (cells[:, 0] - bx) ** 2 + (cells[:, 1] - by) ** 2
        active = set(np.flatnonzero(d_sq < self.settings.pedestrian_radius_m**2).tolist())
        new_cells = sorted(active - self.active_cells)
        self.active_cells = active
        cell_km2 = (AREA_CELL_M / 1000.0) ** 2
        per_s_km2 = self.settings.pedestrians_per_hour_per_km2 / 3600.0
        self.ped_rate_per_s = per_s_km2 * len(active) * cell_km2
        expected = self.ped_density_per_km2 * cell_km2
        for cell in new_cells:
            if len(self.net.walk_starts_in_cell[cell]) == 0:
                continue
            n = int(expected) + (self.rng_ped.random() < expected - int(expected))
            for _ in range(n):
                walk = self._walk_from_cell(cell)
                if walk:  # part-way through: the rest of its walk is a random share
                    keep = max(1, math.ceil(self.rng_ped.random() * len(walk)))
                    self._add_person(walk[:keep])

    def _walk(self) -> list[str] | None:
        """A walk that starts in the ring [pedestrian_clearance_m, pedestrian_radius_m]
        around the ego (start cell drawn by walkable length; see ``_walk_from_cell``)."""
        net = self.net
        s = self.settings
        bx, by = self.bubble_xy
        if len(net.walkable) == 0 or math.isnan(bx):
            return None
        d = np.hypot(net.walk_mid[:, 0] - bx, net.walk_mid[:, 1] - by)
        starts = np.flatnonzero((d > s.pedestrian_clearance_m) & (d < s.pedestrian_radius_m))
        if len(starts) == 0:
            return None
        cum = np.cumsum(net.walk_len[starts])
        pick = min(int(np.searchsorted(cum, self.rng_ped.random() * cum[-1])), len(cum) - 1)
        cell = net.walk_cell_of[int(starts[pick])]
        return self._walk_from_cell(cell) if cell >= 0 else None

    def _walk_from_cell(self, cell: int) -> list[str] | None:
        """A walk from a 200 m cell. Pedestrian routing costs ~3 ms a call on Helsinki, so
        each cell keeps a pool of up to WALKS_PER_CELL routed walks that later pedestrians
        reuse (a different person, start time and positions on the first and last edge)."""
        pool = self.walk_pool.setdefault(cell, [])
        if len(pool) < WALKS_PER_CELL:
            walk = self._route_walk(self.net.walk_starts_in_cell[cell])
            if walk:
                pool.append(walk)
                return walk
        return pool[self.rng_ped.randrange(len(pool))] if pool else None

    def _route_walk(self, starts: np.ndarray) -> list[str] | None:
        """A routed walk of at most ``pedestrian_max_walk_m`` (straight line) from one of
        the walkable edges ``starts`` (indices)."""
        rng = self.rng_ped
        net = self.net
        s = self.settings
        if len(starts) == 0:
            return None
        cum = np.cumsum(net.walk_len[starts])
        for _ in range(4):
            i = int(starts[min(int(np.searchsorted(cum, rng.random() * cum[-1])), len(cum) - 1)])
            a = net.walkable[i]
            ax, ay = net.walk_mid[i]
            d_a = np.hypot(net.walk_mid[:, 0] - ax, net.walk_mid[:, 1] - ay)
            ends = np.flatnonzero((d_a > 50.0) & (d_a < s.pedestrian_max_walk_m))
            if len(ends) == 0:
                continue
            b = net.walkable[int(ends[rng.randrange(len(ends))])]
            try:
                stages = self.ls.simulation.findIntermodalRoute(a, b)
            except self.ls.TraCIException:
                continue
            edges = [e for stage in stages for e in stage.edges]
            if edges and all(not e.startswith(":") for e in edges):
                return edges
        return None

    def remove_far_persons(self) -> None:
        """Pedestrians are only simulated around the ego (see ``_walk``)."""
        ls = self.ls
        bx, by = self.bubble_xy
        limit_sq = (self.settings.pedestrian_radius_m + 100.0) ** 2
        for pid in ls.person.getIDList():
            x, y = ls.person.getPosition(pid)
            if (x - bx) ** 2 + (y - by) ** 2 > limit_sq:
                ls.person.remove(pid)

    def _add_person(self, edges: list[str]) -> None:
        pid = f"p{next(self.counter)}"
        rng = self.rng_ped
        # (sidewalk lanes can be a bit shorter than their edge)
        first_m = 0.9 * self.net.edge_length.get(edges[0], 1.0)
        last_m = 0.9 * self.net.edge_length.get(edges[-1], 1.0)
        try:
            self.ls.person.add(pid, edges[0], rng.uniform(0.0, first_m), typeID="bg_person")
            self.ls.person.appendWalkingStage(pid, edges, rng.uniform(0.1, last_m))
            self.stats["persons_inserted"] += 1
        except self.ls.TraCIException as exc:
            log.debug("could not insert %s: %s", pid, exc)

    def _mean_trip_s(self, sample: list[list[str]], speed_mps: float) -> float:
        lengths = [sum(self.net.edge_length.get(e, 0.0) for e in r) for r in sample]
        return float(np.mean(lengths)) / speed_mps if lengths else 0.0

    def initial_fill(self) -> None:
        """Trips already under way at t = 0, so traffic is near steady state after warm-up."""
        trips = [t for t in (self._vehicle_trip() for _ in range(30)) if t]
        # free-flow time × 1.5 for signals, queues and junctions
        mean_vehicle_trip_s = 1.5 * float(np.mean([t[2] for t in trips])) if trips else 0.0
        n_vehicles = round(self.vehicle_rate_per_s * mean_vehicle_trip_s)
        for i in range(n_vehicles):
            trip = trips[i] if i < len(trips) else self._vehicle_trip()
            if trip:  # under way: starts somewhere along its route
                kind, edges, _ = trip
                start = self.rng_veh.randrange(max(1, len(edges) - 1))
                self._add_vehicle(kind, edges[start:])
        if self.net.walkable:
            everywhere = np.arange(len(self.net.walkable))
            sample = [w for w in (self._route_walk(everywhere) for _ in range(20)) if w]
            mean_walk_s = self._mean_trip_s(sample, speed_mps=1.2)
            per_s_km2 = self.settings.pedestrians_per_hour_per_km2 / 3600.0
            self.ped_density_per_km2 = per_s_km2 * mean_walk_s
            self.refresh_pedestrian_area()
        self.next_vehicle_t = (
            self.rng_veh.expovariate(self.vehicle_rate_per_s)
            if self.vehicle_rate_per_s > 0
            else math.inf
        )
        self.next_person_t = self._next_person_gap()
        log.info(
            "%s: %.2f km² drivable, %.2f km² walkable; %.2f vehicles/s, %.2f persons/s "
            "(around the ego); initial fill %d vehicles, %d persons",
            self.route_name,
            self.net.drive_area_km2,
            self.net.walk_area_km2,
            self.vehicle_rate_per_s,
            self.ped_rate_per_s,
            n_vehicles,
            self.stats["persons_inserted"],
        )

    def spawn_due(self, now: float) -> None:
        while self.next_vehicle_t <= now:
            trip = self._vehicle_trip()
            if trip:
                self._add_vehicle(trip[0], trip[1])
            self.next_vehicle_t += self.rng_veh.expovariate(self.vehicle_rate_per_s)
        while self.next_person_t <= now:
            walk = self._walk()
            if walk:
                self._add_person(walk)
            self.next_person_t += self._next_person_gap()

    def _next_person_gap(self) -> float:
        # with no walkable area nearby, look again in a few seconds (the ego moves)
        return self.rng_ped.expovariate(self.ped_rate_per_s) if self.ped_rate_per_s > 0 else 5.0

    def remove_stuck_background(self) -> None:
        """Gridlock breaker (SUMO's teleporting is off so that the ego is never teleported)."""
        ls = self.ls
        limit_s = self.settings.background_max_wait_s
        for vid in ls.vehicle.getIDList():
            if vid != EGO_ID and ls.vehicle.getWaitingTime(vid) > limit_s:
                ls.vehicle.remove(vid)
                self.stats["background_removed"] += 1

    # ---- ego -------------------------------------------------------------------------------

    def profile_of(self, chapter: int) -> str:
        return self.profile_names[(self.offset + chapter) % len(self.profile_names)]

    def _extension(self, from_edge: str, min_m: float = MIN_EXTENSION_M) -> list[str] | None:
        """A route of at least ``min_m`` from ``from_edge`` (``from_edge`` first): the ego
        drives like someone on errands in town, turning at a junction with probability
        ``ego_turn_probability`` where it can turn and following the road otherwise, and not
        coming back to an edge it drove in its last ``RECENT_EDGES`` edges when it can avoid
        it (no circling round a block). Only edges of the strongly connected core are used,
        so the walk never runs into a dead end."""
        net = self.net
        if from_edge not in net.ego_next:
            return None
        rng = self.rng_ego
        route, length = [from_edge], 0.0
        recent = [*self.ego_route[-RECENT_EDGES:], from_edge]
        while length < min_m:
            follow, turns = self._walk_options(route, recent)
            if turns and (not follow or rng.random() < self.settings.ego_turn_probability):
                nxt = turns[rng.randrange(len(turns))]
            elif follow:
                nxt = follow[rng.randrange(len(follow))]
            else:
                return None
            route.append(nxt)
            recent = [*recent[-RECENT_EDGES:], nxt]
            length += net.edge_length.get(nxt, 0.0)
        return route

    def _walk_options(self, route: list[str], recent: list[str]) -> tuple[list[str], list[str]]:
        """(follow, turn) successors of the route's last edge: preferably neither a U-turn
        nor an edge driven recently, else no U-turn, else any."""
        follow, turns = self.net.ego_next[route[-1]]
        back = self._heading_behind(route)

        def no_uturn(edge: str) -> bool:
            return not self.net.reverses(back, edge)

        for keep in (lambda e: no_uturn(e) and e not in recent, no_uturn):
            kept = [e for e in follow if keep(e)], [e for e in turns if keep(e)]
            if kept[0] or kept[1]:
                return kept
        return follow, turns

    def _heading_behind(self, route: list[str]) -> float:
        """The ego's heading ``UTURN_LOOKBACK_M`` back along the route (or on the last
        edge, if it is that long): a junction cluster's short edges must not add up to a
        U-turn."""
        edges = [*self.ego_route, *route[1:]] if self.ego_route[-1:] == route[:1] else route
        behind = 0.0
        for eid in reversed(edges):
            behind += self.net.edge_length.get(eid, 0.0)
            if behind >= UTURN_LOOKBACK_M:
                return self.net.end_heading[eid]
        return self.net.end_heading[edges[0]]

    def _sumo_route(self) -> list[str]:
        # SUMO keeps the edges already driven in front of a replaced route (the route index
        # stays valid), so the route is read back rather than assumed
        return list(self.ls.vehicle.getRoute(EGO_ID))

    def _set_ego_route(self, edges: list[str]) -> None:
        if edges != self.ego_route:
            self.plan = None  # a new route: a new curve-speed plan
        self.ego_route = edges
        self.ego_route_cum = list(
            itertools.accumulate((self.net.edge_length.get(e, 0.0) for e in edges), initial=0.0)
        )

    def plan_ego(self) -> list[str]:
        """A random start edge with a long route (chosen before the warm-up, so that the
        pedestrians can be put around the place where the ego will start)."""
        for _ in range(20):
            start = _choose(self.rng_ego, self.net.ego_edges, self.net.ego_weights)
            route = self._extension(start, min_m=1500.0)
            if route:
                self.bubble_xy = _midpoint(self.net.bbox[start])
                return route
        raise RuntimeError(f"{self.net_path}: no route of 1.5 km found for the ego")

    def insert_ego(self, chapter: int, planned: list[str] | None = None) -> None:
        """Put the ego on its planned route (or a new one); retries until it is in."""
        ls = self.ls
        self.current_type = f"ego_{self.profile_of(chapter)}"
        for attempt in range(20):
            route = planned if (planned and attempt == 0) else self.plan_ego()
            start = route[0]
            route_id = f"ego_route_{next(self.counter)}"
            ls.route.add(route_id, route)
            ls.vehicle.add(
                EGO_ID,
                route_id,
                typeID=self.current_type,
                depart="now",
                departLane="best",
                departPos="random_free",
                departSpeed="0",  # from standstill: its curve-speed plan starts with it
            )
            for _ in range(round(10.0 / self.settings.step_s)):
                ls.simulationStep()
                if EGO_ID in ls.simulation.getDepartedIDList():
                    self._set_ego_route(route)
                    self._subscribe_ego()
                    return
            ls.vehicle.remove(EGO_ID)  # could not get in (blocked start): try elsewhere
            ls.simulationStep()
            log.info("%s: ego could not depart on %s (attempt %d)", self.route_name, start, attempt)
        raise RuntimeError(f"{self.net_path}: the ego could not be inserted anywhere")

    def _subscribe_ego(self) -> None:
        ls, tc = self.ls, self.tc
        ls.vehicle.subscribe(
            EGO_ID,
            [
                tc.VAR_POSITION,
                tc.VAR_ANGLE,
                tc.VAR_SPEED,
                tc.VAR_ROAD_ID,
                tc.VAR_LANE_ID,
                tc.VAR_LANE_INDEX,
                tc.VAR_LANEPOSITION,
                tc.VAR_ROUTE_INDEX,
                tc.VAR_WAITING_TIME,
            ],
        )
        radius_m = self.settings.agent_radius_m + 10.0
        ls.vehicle.subscribeContext(
            EGO_ID,
            tc.CMD_GET_VEHICLE_VARIABLE,
            radius_m,
            [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_TYPE],
        )
        ls.vehicle.subscribeContext(
            EGO_ID,
            tc.CMD_GET_PERSON_VARIABLE,
            radius_m,
            [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_TYPE],
        )

    def reinsert_ego(self, chapter: int, last_edge: str, last_pos_m: float) -> None:
        """Fallback when the ego disappeared anyway: put it back where it was (logged)."""
        ls = self.ls
        self.stats["ego_reinsertions"] += 1
        log.warning(
            "%s: ego vanished at t=%.1f on %s; re-inserting", self.route_name, self.now(), last_edge
        )
        route = self._extension(last_edge) if last_edge in self.net.bbox else None
        if route:
            route_id = f"ego_route_{next(self.counter)}"
            ls.route.add(route_id, route)
            try:
                ls.vehicle.add(
                    EGO_ID,
                    route_id,
                    typeID=self.current_type,
                    depart="now",
                    departLane="best",
                    departPos=f"{max(0.0, last_pos_m):.2f}",
                    departSpeed="0",
                )
                for _ in range(round(5.0 / self.settings.step_s)):
                    ls.simulationStep()
                    if EGO_ID in ls.simulation.getDepartedIDList():
                        self._set_ego_route(route)
                        self._subscribe_ego()
                        return
                ls.vehicle.remove(EGO_ID)
                ls.simulationStep()
            except self.ls.TraCIException:
                pass
        self.insert_ego(chapter)

    def maybe_extend_route(self, road_id: str, route_index: int, lane_pos_m: float) -> None:
        if road_id.startswith(":") or not self.ego_route:
            return
        if route_index >= len(self.ego_route) or self.ego_route[route_index] != road_id:
            self._set_ego_route(self._sumo_route())  # out of sync: SUMO's route is the truth
            if route_index >= len(self.ego_route) or self.ego_route[route_index] != road_id:
                return
        remaining_m = self.ego_route_cum[-1] - self.ego_route_cum[route_index] - lane_pos_m
        if remaining_m >= EXTEND_AHEAD_M:
            return
        extension = self._extension(self.ego_route[-1])
        if not extension:  # a new route from here instead
            log.info("%s: no route extension from %s", self.route_name, self.ego_route[-1])
            self.reroute_ego(road_id)
            return
        new_route = self.ego_route[route_index:] + extension[1:]
        try:
            self.ls.vehicle.setRoute(EGO_ID, new_route)
        except self.ls.TraCIException as exc:
            log.info("%s: route extension refused: %s", self.route_name, exc)
            return
        self._set_ego_route(self._sumo_route())

    def reroute_ego(self, road_id: str) -> None:
        """A fresh route from where the ego is (used when it has been stuck for long)."""
        if road_id.startswith(":"):
            return
        extension = self._extension(road_id)
        if extension:
            try:
                self.ls.vehicle.setRoute(EGO_ID, extension)
                self._set_ego_route(self._sumo_route())
                self.stats["ego_reroutes"] += 1
            except self.ls.TraCIException as exc:
                log.info("%s: reroute refused: %s", self.route_name, exc)

    def update_speed_cap(
        self, chapter: int, road_id: str, route_index: int, lane_pos_m: float, speed_mps: float
    ) -> None:
        """Cap the ego's speed with its curve-speed plan (see :mod:`semdrive.world.ego_speed`).

        The plan covers the route from the edge the ego was on when it was made; it is made
        again when the route or the driver profile changes. On a junction-internal lane the
        position along the plan is dead-reckoned from the speed (the internal lanes of one
        connection have positions of their own)."""
        profile = self.profile_of(chapter)
        on_junction = road_id.startswith(":")
        if self.plan is None or self.plan_profile != profile:
            if on_junction:
                return  # wait for the next normal edge (a route is never replaced on a junction)
            edges = self.ego_route[route_index:]
            if not edges or edges[0] != road_id:
                return
            geometry = route_geometry(self.net.sumolib_net, edges)
            self.plan = CurveSpeedPlan(geometry, self.profiles[profile].curve, self.human)
            self.plan_base, self.plan_profile = route_index, profile
        k = route_index - self.plan_base
        starts = self.plan.geometry.edge_start_m
        if on_junction or not 0 <= k < len(starts):
            self.plan_front_m += speed_mps * self.settings.step_s
        else:
            self.plan_front_m = float(starts[k]) + lane_pos_m
        cap = self.plan.allowed_mps(self.plan_front_m - self.ego_length_m)
        if abs(cap - self.speed_cap) > 0.1 or (cap >= NO_SPEED_CAP_MPS) != (
            self.speed_cap >= NO_SPEED_CAP_MPS
        ):
            self.ls.vehicle.setMaxSpeed(EGO_ID, cap)
            self.speed_cap = cap

    def unblock_ego(
        self, waiting_s: float, next_tls: tuple | None, road_id: str, agents_raw: dict
    ) -> None:
        """Remove what keeps the ego from moving when that is not a red light."""
        now = self.now()
        s = self.settings
        if waiting_s < s.ego_unblock_after_s or now - self.last_unblock_t < 10.0:
            return
        red_ahead = next_tls is not None and next_tls[2] < 60.0 and signal_char(next_tls[3]) != "g"
        if red_ahead and waiting_s < 3.0 * s.ego_unblock_after_s:
            return
        ls, tc = self.ls, self.tc
        self.last_unblock_t = now
        removed = []
        leader = ls.vehicle.getLeader(EGO_ID, 60.0)
        if leader and leader[0] and ls.vehicle.getSpeed(leader[0]) < 0.5:
            removed.append(leader[0])
        else:
            ex, ey = self.ego_xy
            for vid, values in agents_raw.items():
                if vid == EGO_ID or not vid.startswith("v"):  # background vehicles only
                    continue
                x, y = values[tc.VAR_POSITION]
                if math.hypot(x - ex, y - ey) < 30.0 and ls.vehicle.getSpeed(vid) < 0.5:
                    removed.append(vid)
        for vid in removed:
            ls.vehicle.remove(vid)
        self.stats["ego_unblocks"] += 1
        self.stats["background_removed"] += len(removed)
        log.info(
            "%s: ego waited %.0f s at t=%.1f on %s; removed %s",
            self.route_name,
            waiting_s,
            now,
            road_id,
            removed,
        )
        if waiting_s > 3.0 * s.ego_unblock_after_s or not removed:
            self.reroute_ego(road_id)

    # ---- frames ----------------------------------------------------------------------------

    def _type(self, type_id: str) -> tuple[str, float, float, float]:
        info = self.type_info.get(type_id)
        if info is None:
            vt = self.ls.vehicletype
            kind = _KIND_OF_VCLASS.get(vt.getVehicleClass(type_id), "car")
            info = (kind, vt.getLength(type_id), vt.getWidth(type_id), vt.getHeight(type_id))
            self.type_info[type_id] = info
        return info

    def _colour(self, agent_id: str, kind: str) -> tuple[int, int, int]:
        colour = self.colours.get(agent_id)
        if colour is None:
            colour = agent_colour(agent_id, kind)
            self.colours[agent_id] = colour
        return colour

    def agents(self, nearby: dict, ex: float, ey: float) -> list[AgentState]:
        """Vehicles and persons within ``agent_radius_m`` of the ego centre."""
        tc = self.tc
        radius_sq = self.settings.agent_radius_m**2
        out: list[AgentState] = []
        for aid, values in nearby.items():
            if aid == EGO_ID:
                continue
            kind, length_m, width_m, height_m = self._type(values[tc.VAR_TYPE])
            heading = math.radians(90.0 - values[tc.VAR_ANGLE])
            x, y = values[tc.VAR_POSITION]
            if kind != "person":  # SUMO reports the front bumper; use the centre
                x -= 0.5 * length_m * math.cos(heading)
                y -= 0.5 * length_m * math.sin(heading)
            if (x - ex) ** 2 + (y - ey) ** 2 > radius_sq:
                continue
            colour = self._colour(aid, kind)
            out.append(AgentState(kind, x, y, heading, length_m, width_m, height_m, colour))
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

    def _guarded(self, task: Any, *args: Any) -> None:
        """Run a housekeeping task; a refusal by SUMO is logged, never fatal mid-route."""
        try:
            task(*args)
        except self.ls.TraCIException as exc:
            log.warning(
                "%s: %s failed at t=%.1f: %s", self.route_name, task.__name__, self.now(), exc
            )

    def frames(self) -> Iterator[WorldFrame]:
        ls, tc = self.ls, self.tc
        s = self.settings
        self.start()
        chapter = 0
        self.current_type = f"ego_{self.profile_of(chapter)}"
        planned = self.plan_ego()
        self.initial_fill()
        steps_per_s = round(1.0 / s.step_s)
        warmup_steps = round(s.warmup_s / s.step_s)
        for step in range(warmup_steps):
            self.spawn_due(self.now())
            ls.simulationStep()
            if step % (5 * steps_per_s) == 0:
                self.remove_stuck_background()
        self.insert_ego(chapter, planned)
        ego_length_m = self.ego_length_m = ls.vehicle.getLength(EGO_ID)
        n_frames = round(self.duration_s / s.step_s)
        last_edge, last_pos = "", 0.0
        for i in range(n_frames):
            t = i * s.step_s
            new_chapter = int(t / self.chapter_s + 1e-9)
            if i > 0:
                if new_chapter != chapter:
                    chapter = new_chapter
                    self.current_type = f"ego_{self.profile_of(chapter)}"
                    ls.vehicle.setType(EGO_ID, self.current_type)
                    self.speed_cap = -1.0  # force the curve cap to be re-applied
                    # (the new profile gets a plan of its own at the next normal edge)
                self._guarded(self.spawn_due, self.now())
                ls.simulationStep()
                if i % (5 * steps_per_s) == 0:
                    self._guarded(self.remove_stuck_background)
                if i % (2 * steps_per_s) == 0:
                    self._guarded(self.remove_far_persons)
                    self._guarded(self.refresh_pedestrian_area)
            r = ls.vehicle.getSubscriptionResults(EGO_ID)
            if not r:
                self.reinsert_ego(chapter, last_edge, last_pos)
                r = ls.vehicle.getSubscriptionResults(EGO_ID)
            fx, fy = r[tc.VAR_POSITION]
            angle = r[tc.VAR_ANGLE]
            heading = math.radians(90.0 - angle)
            ex = fx - 0.5 * ego_length_m * math.cos(heading)
            ey = fy - 0.5 * ego_length_m * math.sin(heading)
            self.ego_xy = (ex, ey)
            self.bubble_xy = (ex, ey)
            road_id = r[tc.VAR_ROAD_ID]
            lane_id = r[tc.VAR_LANE_ID]
            lane_pos = r[tc.VAR_LANEPOSITION]
            route_index = r[tc.VAR_ROUTE_INDEX]
            if not road_id.startswith(":"):
                last_edge, last_pos = road_id, lane_pos
            tls = ls.vehicle.getNextTLS(EGO_ID)
            next_tls = tls[0] if tls else None
            # both context subscriptions (vehicles, persons) land in one dict
            nearby = ls.vehicle.getContextSubscriptionResults(EGO_ID)
            if i % steps_per_s == 0:
                self._guarded(self.maybe_extend_route, road_id, route_index, lane_pos)
                waiting_s = r[tc.VAR_WAITING_TIME]
                self._guarded(self.unblock_ego, waiting_s, next_tls, road_id, nearby)
            self._guarded(
                self.update_speed_cap, chapter, road_id, route_index, lane_pos, r[tc.VAR_SPEED]
            )
            lon, lat = ls.simulation.convertGeo(ex, ey)
            yield WorldFrame(
                time_s=round(t, 6),
                chapter=chapter,
                driver_profile=self.profile_of(chapter),
                ego_x=ex,
                ego_y=ey,
                ego_heading_rad=heading,
                ego_speed_mps=r[tc.VAR_SPEED],
                ego_lat=lat,
                ego_lon=lon,
                ego_edge=road_id,
                ego_lane_index=r[tc.VAR_LANE_INDEX],
                ego_speed_limit_mps=self.speed_limit(lane_id),
                osm_way_id=osm_way_id_of_edge(road_id),
                next_signal_distance_m=next_tls[2] if next_tls else None,
                next_signal_state=signal_char(next_tls[3]) if next_tls else None,
                agents=self.agents(nearby, ex, ey),
                signal_states=self.signal_states(ex, ey, refresh=i % 5 == 0),
            )
        log.info("%s: done; %s", self.route_name, self.stats)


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
    sim = _Simulation(map_source, _plain(route_spec), _plain(world_cfg), seed)
    try:
        yield from sim.frames()
    finally:
        sim.close()
