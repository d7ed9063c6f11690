"""Infractions of a closed-loop drive, detected step by step: collisions, leaving the route's
lanes or the road, running red lights, and conditions that must last a while to count.

Geometry is SUMO net coordinates (metres); footprints are oriented rectangles around the
centre of a road user. The lane geometry comes from the SUMO net (sumolib) and is indexed once
in shapely STRtrees, so a query per 0.1 s step costs well under a millisecond.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely import LineString, Point, Polygon, STRtree

from semdrive.world.state import AgentState
from semdrive.world.traffic import count_red_light_crossings

_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
_TIME_EPS_S = 1e-6  # float slack when comparing step times


def _corners(
    x_m: np.ndarray,
    y_m: np.ndarray,
    heading_rad: np.ndarray,
    length_m: np.ndarray,
    width_m: np.ndarray,
) -> np.ndarray:
    """(n, 4, 2) corners of oriented rectangles (length along the heading)."""
    along = length_m[:, None] * _CORNERS[:, 0]
    across = width_m[:, None] * _CORNERS[:, 1]
    cos, sin = np.cos(heading_rad)[:, None], np.sin(heading_rad)[:, None]
    xs = x_m[:, None] + along * cos - across * sin
    ys = y_m[:, None] + along * sin + across * cos
    return np.stack([xs, ys], axis=-1)


def footprint(
    x_m: float, y_m: float, heading_rad: float, length_m: float, width_m: float
) -> Polygon:
    """The ground rectangle of a road user centred at (x, y), its length along the heading."""
    cos, sin = math.cos(heading_rad), math.sin(heading_rad)
    return Polygon(
        [
            (
                x_m + a * length_m * cos - b * width_m * sin,
                y_m + a * length_m * sin + b * width_m * cos,
            )
            for a, b in _CORNERS
        ]
    )


def _collision_kind(agent: AgentState | None) -> str:
    return "pedestrian" if agent is not None and agent.kind == "person" else "vehicle"


class CollisionDetector:
    """New contacts of the ego with other road users: footprints (the simulator's own sizes)
    that overlap (:meth:`update`), or contacts someone else reports (:meth:`reported`: SUMO's
    lane-based collisions, kept as a diagnostic). One contact counts once, however many steps
    it lasts; the same agent counts again only after it has been apart from the ego for
    ``separation_s``."""

    def __init__(
        self, ego_length_m: float = 4.5, ego_width_m: float = 1.8, separation_s: float = 2.0
    ) -> None:
        self.ego_length_m = ego_length_m
        self.ego_width_m = ego_width_m
        self.separation_s = separation_s
        self._last_contact_s: dict[str, float] = {}  # agent id -> last step it touched the ego

    def _touching(
        self, x_m: float, y_m: float, heading_rad: float, agents: Mapping[str, AgentState]
    ) -> list[str]:
        """Ids of the agents whose footprint intersects the ego's."""
        if not agents:
            return []
        ids = list(agents)
        states = list(agents.values())
        xs = np.array([a.x for a in states])
        ys = np.array([a.y for a in states])
        lengths = np.array([a.length_m for a in states])
        widths = np.array([a.width_m for a in states])
        # only agents whose bounding circles meet can touch: skip building the others' polygons
        reach_m = 0.5 * (
            np.hypot(lengths, widths) + math.hypot(self.ego_length_m, self.ego_width_m)
        )
        near = np.flatnonzero(np.hypot(xs - x_m, ys - y_m) <= reach_m)
        if near.size == 0:
            return []
        headings = np.array([states[i].heading_rad for i in near])
        polygons = shapely.polygons(
            _corners(xs[near], ys[near], headings, lengths[near], widths[near])
        )
        ego = footprint(x_m, y_m, heading_rad, self.ego_length_m, self.ego_width_m)
        hits = shapely.intersects(ego, polygons)
        return [ids[i] for i in near[hits]]

    def update(
        self,
        x_m: float,
        y_m: float,
        heading_rad: float,
        agents: Mapping[str, AgentState],
        *,
        time_s: float,
    ) -> list[tuple[str, str]]:
        """New collisions at this step (footprints) as (agent_id, "vehicle" | "pedestrian")."""
        return self.reported(self._touching(x_m, y_m, heading_rad, agents), agents, time_s=time_s)

    def reported(
        self, agent_ids: Iterable[str], agents: Mapping[str, AgentState], *, time_s: float
    ) -> list[tuple[str, str]]:
        """The new ones among contacts with ``agent_ids`` at this step, as in :meth:`update`."""
        new: list[tuple[str, str]] = []
        for agent_id in dict.fromkeys(agent_ids):
            last_s = self._last_contact_s.get(agent_id)
            if last_s is None or time_s - last_s >= self.separation_s - _TIME_EPS_S:
                new.append((agent_id, _collision_kind(agents.get(agent_id))))
            self._last_contact_s[agent_id] = time_s
        return new


@dataclass(frozen=True)
class _Lanes:
    """Centre lines of some lanes with their ids, widths and speed limits, in an STRtree."""

    ids: tuple[str, ...]
    width_m: np.ndarray
    speed_mps: np.ndarray
    tree: STRtree

    @classmethod
    def of(cls, lanes: Sequence[Any]) -> _Lanes:
        lanes = [ln for ln in lanes if len(ln.getShape()) >= 2]
        if not lanes:
            raise ValueError("no lanes with a shape")
        return cls(
            ids=tuple(ln.getID() for ln in lanes),
            width_m=np.array([ln.getWidth() for ln in lanes], dtype=float),
            speed_mps=np.array([ln.getSpeed() for ln in lanes], dtype=float),
            tree=STRtree([LineString(ln.getShape()) for ln in lanes]),
        )

    def nearest(self, x_m: float, y_m: float) -> tuple[int, float]:
        """(index, distance_m) of the lane centre line nearest to the point."""
        index, distance = self.tree.query_nearest(Point(x_m, y_m), return_distance=True)
        return int(index[0]), float(distance[0])


class RouteLanes:
    """The lanes a planned route may use: how far the ego is from them, and their limit."""

    def __init__(self, lanes: Sequence[Any]) -> None:
        self._lanes = _Lanes.of(lanes)

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return self._lanes.ids

    def offset_m(self, x_m: float, y_m: float) -> float:
        """Distance from the point to the nearest centre line of the route's lanes."""
        return self._lanes.nearest(x_m, y_m)[1]

    def speed_limit_mps(self, x_m: float, y_m: float) -> float:
        """Speed limit of the route lane nearest to the point."""
        return float(self._lanes.speed_mps[self._lanes.nearest(x_m, y_m)[0]])


def _via_lanes(connection: Any, net: Any) -> list[Any]:
    """The junction-internal lanes of a connection, following internal junctions (a via lane
    that itself continues via another internal lane)."""
    lanes: list[Any] = []
    via_id = connection.getViaLaneID()
    while via_id and len(lanes) < 8:
        lane = net.getLane(via_id)
        lanes.append(lane)
        onward = [c.getViaLaneID() for c in lane.getOutgoing() if c.getViaLaneID()]
        via_id = onward[0] if onward else ""
    return lanes


class LaneMap:
    """The drivable lanes and junction areas of a SUMO net, indexed for per-step queries."""

    def __init__(self, net: Any) -> None:
        self.net = net
        car_lanes = [
            lane
            for edge in net.getEdges(withInternal=True)
            if edge.getFunction() in ("", "internal")
            for lane in edge.getLanes()
            if lane.allows("passenger")
        ]
        self._drivable = _Lanes.of(car_lanes)
        junctions = []
        for node in net.getNodes():
            shape = node.getShape()
            if len(shape) < 3:
                continue
            polygon = shapely.make_valid(Polygon(shape))
            if polygon.area > 0.01:
                junctions.append(polygon)
        self._junctions = STRtree(junctions)

    @classmethod
    def from_net(cls, net_path: str | Path) -> LaneMap:
        import sumolib

        return cls(sumolib.net.readNet(str(net_path), withInternal=True))

    def route_lanes(self, edge_ids: Sequence[str]) -> RouteLanes:
        """Lanes of a route (its normal edges in driving order): every car lane of those edges
        and the junction-internal lanes of the car connections between consecutive ones."""
        if not edge_ids:
            raise ValueError("empty route")
        edges = [self.net.getEdge(eid) for eid in self.connected_route(edge_ids)]
        lanes = [lane for edge in edges for lane in edge.getLanes() if lane.allows("passenger")]
        for edge, following in itertools.pairwise(edges):
            for connection in edge.getOutgoing().get(following, []):
                if connection.getFromLane().allows("passenger") and connection.getToLane().allows(
                    "passenger"
                ):
                    lanes.extend(_via_lanes(connection, self.net))
        return RouteLanes(list({lane.getID(): lane for lane in lanes}.values()))

    def connected_route(self, edge_ids: Sequence[str]) -> tuple[str, ...]:
        """The route with the edges a 10 Hz log can miss filled in: an edge shorter than a
        step's travel never shows up, so two logged edges that do not connect are joined by
        the shortest path between them (sumolib's Dijkstra)."""
        route = [edge_ids[0]]
        for previous, following in itertools.pairwise(edge_ids):
            a, b = self.net.getEdge(previous), self.net.getEdge(following)
            if b not in a.getOutgoing():
                path, _ = self.net.getShortestPath(a, b, vClass="passenger")
                if path:
                    route.extend(e.getID() for e in path[1:-1])
            route.append(following)
        return tuple(route)

    def off_road(self, x_m: float, y_m: float, margin_m: float = 0.5) -> bool:
        """Whether the point lies beyond the nearest drivable lane (half its width plus
        ``margin_m`` from its centre line) and outside every junction area."""
        index, distance_m = self._drivable.nearest(x_m, y_m)
        if distance_m <= 0.5 * self._drivable.width_m[index] + margin_m:
            return False
        return self._junctions.query(Point(x_m, y_m), predicate="intersects").size == 0


class EpisodeCounter:
    """Counts episodes of a condition that must hold for ``min_duration_s`` to matter (a lane
    departure, time off the road, a car that does not move), and the total time it held."""

    def __init__(self, min_duration_s: float) -> None:
        self.min_duration_s = min_duration_s
        self._start_s: float | None = None  # start of the current episode
        self._fired = False
        self._last: tuple[float, bool] | None = None  # previous (time_s, active)
        self._active_s = 0.0

    @property
    def active_s(self) -> float:
        """Total time the condition held (each interval counts when it started active)."""
        return self._active_s

    def update(self, active: bool, time_s: float) -> bool:
        """True exactly once per episode, when it has lasted ``min_duration_s``."""
        if self._last is not None and self._last[1]:
            self._active_s += time_s - self._last[0]
        self._last = (time_s, active)
        if not active:
            self._start_s, self._fired = None, False
            return False
        if self._start_s is None:
            self._start_s = time_s
        if not self._fired and time_s - self._start_s >= self.min_duration_s - _TIME_EPS_S:
            self._fired = True
            return True
        return False


@dataclass(frozen=True)
class SignalRecord:
    """What ``count_red_light_crossings`` reads of a frame: the next signal on the route."""

    next_signal_state: str | None
    next_signal_distance_m: float | None


class RedLightDetector:
    """Red lights run, step by step, by the rule of ``world.traffic.count_red_light_crossings``
    (the same rule that counts them in the recorded drives)."""

    def __init__(self) -> None:
        self._previous: SignalRecord | None = None

    def update(self, next_signal_state: str | None, next_signal_distance_m: float | None) -> bool:
        """True when the ego has just passed a stop line on red."""
        record = SignalRecord(next_signal_state, next_signal_distance_m)
        previous, self._previous = self._previous, record
        if previous is None:
            return False
        return count_red_light_crossings([previous, record]) > 0  # type: ignore[list-item]
