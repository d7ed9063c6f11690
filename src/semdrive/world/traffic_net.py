"""The SUMO net as the traffic simulation needs it, read with sumolib and indexed once per
route: edge lengths and shapes, where each vehicle class can depart, the walkable 200 m cells,
the ego's strongly connected core with its turn options, and the traffic lights."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from semdrive.world.sumo_terms import VEHICLE_CLASSES

AREA_CELL_M = 200.0  # grid cell used to measure the area a network covers
MAX_TURN_DEG = 135.0  # a turn by more than this counts as a U-turn


class TrafficNet:
    """What the simulation needs to know about the net, precomputed once."""

    def __init__(self, net_path: Path) -> None:
        import sumolib

        net = sumolib.net.readNet(str(net_path), withPrograms=False, withInternal=True)
        self.sumolib_net = net
        ego_candidates, drive_cells, walk_cells, walk_mid = self._read_edges(net)
        self._index_ego_graph(net, ego_candidates)
        self.drive_area_km2 = len(drive_cells) * (AREA_CELL_M / 1000.0) ** 2
        self.walk_area_km2 = len(walk_cells) * (AREA_CELL_M / 1000.0) ** 2
        self._index_walk_cells(walk_cells, walk_mid)
        self._index_departures()
        self._index_traffic_lights(net)

    def _read_edges(
        self, net: Any
    ) -> tuple[list[str], set[tuple[int, int]], set[tuple[int, int]], list[tuple[float, float]]]:
        """Per normal edge: length, bounding box, car lane shape, the vehicle classes and
        pedestrians it takes. Returns (edges the ego may aim at, drivable cells, walkable
        cells, midpoint of each walkable edge)."""
        self.edge_length: dict[str, float] = {}
        self.edge_lane_shape: dict[str, list[tuple[float, float]]] = {}
        self.drivable: dict[str, list[str]] = {vc: [] for vc in VEHICLE_CLASSES.values()}
        self.walkable: list[str] = []
        self.bbox: dict[str, tuple[float, float, float, float]] = {}
        ego_candidates: list[str] = []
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
            self.bbox[eid] = (min(xs), min(ys), max(xs), max(ys))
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
                ego_candidates.append(eid)
        return ego_candidates, drive_cells, walk_cells, walk_mid

    def _index_ego_graph(self, net: Any, candidates: list[str]) -> None:
        """The ego's start edges, their draw weights, edge headings and turn options."""
        # the ego only ever aims at edges from which every other such edge can be reached
        # (largest strongly connected part of the car network), so it never gets stuck at the
        # border of an extract
        core = _largest_strong_component(net)
        self.ego_edges = [e for e in candidates if e in core]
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
        self.ego_weights = list(itertools.accumulate(self.edge_length[e] for e in self.ego_edges))

    def _index_walk_cells(
        self, walk_cells: set[tuple[int, int]], walk_mid: list[tuple[float, float]]
    ) -> None:
        """Walkable edges as arrays, and which of them start in each walkable cell."""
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

    def _index_departures(self) -> None:
        """Per vehicle class: draw weights (length), midpoints and lengths of its edges."""
        self.drive_weights = {
            vc: list(itertools.accumulate(self.edge_length[e] for e in edges))
            for vc, edges in self.drivable.items()
        }
        self.drive_mid = {
            vc: np.asarray([self.edge_centre(e) for e in edges], dtype=float).reshape(-1, 2)
            for vc, edges in self.drivable.items()
        }
        self.drive_len = {
            vc: np.asarray([self.edge_length[e] for e in edges], dtype=float)
            for vc, edges in self.drivable.items()
        }

    def _index_traffic_lights(self, net: Any) -> None:
        """Ids and positions (mean of their stop lines) of the traffic lights."""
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

    def edge_centre(self, edge_id: str) -> tuple[float, float]:
        """The centre of the edge's bounding box."""
        x0, y0, x1, y1 = self.bbox[edge_id]
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))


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


def _cells(shape: list[tuple[float, float]], cells: set[tuple[int, int]]) -> None:
    """Add the grid cells a polyline passes through (sampled every ~20 m) to ``cells``."""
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
