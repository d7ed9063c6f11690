"""The ego in SUMO: its errand route, its curve-speed cap, unblocking and re-insertion.

- **Errands, never arriving**: the route is extended whenever less than ``EXTEND_AHEAD_M`` is
  left: a walk through the net's strongly connected core that turns at
  ``ego_turn_probability`` of the junctions where it can, never turns around (the net has no
  turnarounds, and no walk adds up to a U-turn through a junction cluster's short edges) and
  avoids edges it drove recently.
- **Human curve and turn speeds**: SUMO drives edges at their speed limit whatever their
  curvature, so the ego's speed is capped (``vehicle.setMaxSpeed``) with the speed plan of
  :mod:`semdrive.world.ego_speed` along its whole route, junction-internal lanes included.
- **Never vanishing**: when the ego waits ``ego_unblock_after_s`` without a red light ahead,
  the stopped vehicles that block it are removed (and later it is rerouted); should it still
  disappear, it is re-inserted where it was and a warning is logged.
"""

from __future__ import annotations

import itertools
import logging
import math
import random
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semdrive.world.draws import draw_weighted
from semdrive.world.ego_speed import (
    NO_SPEED_CAP_MPS,
    CurveSpeedPlan,
    DriverProfile,
    HumanDriving,
    route_geometry,
)
from semdrive.world.sumo_terms import EGO_ID, bumper_to_centre, heading_of, signal_char
from semdrive.world.traffic_net import TrafficNet
from semdrive.world.traffic_settings import TrafficSettings

log = logging.getLogger(__name__)

EXTEND_AHEAD_M = 800.0  # extend the ego's route when less than this is left
MIN_EXTENSION_M = 500.0  # a route extension is at least this long
FIRST_ROUTE_M = 1500.0  # the route the ego departs on is at least this long
RECENT_EDGES = 30  # the ego's route avoids edges it drove this recently
UTURN_LOOKBACK_M = 30.0  # no route turns by more than MAX_TURN_DEG within this distance
INSERT_ATTEMPTS = 20


@dataclass(frozen=True, slots=True)
class EgoReading:
    """The ego's subscribed variables at one step (position: the vehicle's centre)."""

    x: float
    y: float
    heading_rad: float
    speed_mps: float
    road_id: str  # junction-internal edges start with ':'
    lane_id: str
    lane_index: int
    lane_pos_m: float
    route_index: int
    waiting_s: float

    @property
    def on_junction(self) -> bool:
        return self.road_id.startswith(":")


class EgoController:
    """Drives the ego through SUMO for one route: inserts it, keeps its route long, applies
    its driver profile and curve-speed plan, and gets it moving again when it is stuck."""

    def __init__(
        self,
        ls: Any,
        net: TrafficNet,
        settings: TrafficSettings,
        profiles: Mapping[str, DriverProfile],
        human: HumanDriving,
        first_profile: int,
        seed: int,
        ids: Iterator[int],
        route_name: str,
        net_path: Path,
    ) -> None:
        """``first_profile``: index of the first chapter's driver profile (they cycle);
        ``ids``: the id counter shared with the other inserts; ``route_name`` and
        ``net_path`` name the run in log and error messages."""
        self.ls = ls
        self.tc = ls.constants
        self.net = net
        self.settings = settings
        self.profiles = profiles
        self.profile_names = list(profiles)
        self.first_profile = first_profile
        self.human = human
        self.rng = random.Random(f"{seed}:ego")
        self.ids = ids
        self.route_name = route_name
        self.net_path = net_path
        self.route: list[str] = []
        self.route_cum: list[float] = []  # distance along the route at each edge's start
        self.current_type = ""
        self.length_m = 4.5
        self.xy = (math.nan, math.nan)  # last observed centre
        self.last_edge, self.last_pos_m = "", 0.0  # last observed place on a normal edge
        self.speed_cap = NO_SPEED_CAP_MPS
        self.plan: CurveSpeedPlan | None = None
        self.plan_base = 0  # route index of the plan's first edge
        self.plan_profile = ""
        self.plan_front_m = 0.0  # the ego's front bumper along the plan
        self.last_unblock_t = -1e9
        self.unblocks = 0
        self.reroutes = 0
        self.reinsertions = 0
        self.blockers_removed = 0

    def profile_of(self, chapter: int) -> str:
        """The driver profile of a chapter (profiles cycle from the route's first one)."""
        return self.profile_names[(self.first_profile + chapter) % len(self.profile_names)]

    # ---- departure and re-insertion --------------------------------------------------------

    def plan_route(self) -> list[str]:
        """A random start edge with a long route (chosen before the warm-up, so that the
        pedestrians can be put around the place where the ego will start)."""
        for _ in range(20):
            start = self.net.ego_edges[draw_weighted(self.rng, self.net.ego_weights)]
            route = self._extension(start, min_m=FIRST_ROUTE_M)
            if route:
                return route
        raise RuntimeError(f"{self.net_path}: no route of {FIRST_ROUTE_M:.0f} m found for the ego")

    def depart(self, chapter: int, planned: list[str]) -> None:
        """Insert the ego after the warm-up and measure it (for its centre)."""
        self.insert(chapter, planned)
        self.length_m = self.ls.vehicle.getLength(EGO_ID)

    def insert(self, chapter: int, planned: list[str] | None = None) -> None:
        """Put the ego on its planned route (or a new one); retries until it is in."""
        self.current_type = f"ego_{self.profile_of(chapter)}"
        for attempt in range(INSERT_ATTEMPTS):
            route = planned if (planned and attempt == 0) else self.plan_route()
            route_id = self._add_route(route)
            if self._try_depart(route_id, route, depart_pos="random_free", wait_s=10.0):
                return
            log.info(
                "%s: ego could not depart on %s (attempt %d)", self.route_name, route[0], attempt
            )
        raise RuntimeError(f"{self.net_path}: the ego could not be inserted anywhere")

    def observe(self, chapter: int) -> EgoReading:
        """The ego's state this step; should it have vanished, it is re-inserted first."""
        reading = self._read()
        if reading is None:
            self._reinsert(chapter)
            reading = self._read()
            if reading is None:
                raise RuntimeError(f"{self.route_name}: the ego is gone after re-insertion")
        return reading

    def switch_profile(self, chapter: int) -> None:
        """A new chapter: drive with its driver profile (its own plan follows at the next
        normal edge)."""
        self.current_type = f"ego_{self.profile_of(chapter)}"
        self.ls.vehicle.setType(EGO_ID, self.current_type)
        self.speed_cap = -1.0  # force the curve cap to be re-applied

    def _read(self) -> EgoReading | None:
        tc = self.tc
        r = self.ls.vehicle.getSubscriptionResults(EGO_ID)
        if not r:
            return None
        fx, fy = r[tc.VAR_POSITION]
        heading = heading_of(r[tc.VAR_ANGLE])
        x, y = bumper_to_centre(fx, fy, heading, self.length_m)
        reading = EgoReading(
            x=x,
            y=y,
            heading_rad=heading,
            speed_mps=r[tc.VAR_SPEED],
            road_id=r[tc.VAR_ROAD_ID],
            lane_id=r[tc.VAR_LANE_ID],
            lane_index=r[tc.VAR_LANE_INDEX],
            lane_pos_m=r[tc.VAR_LANEPOSITION],
            route_index=r[tc.VAR_ROUTE_INDEX],
            waiting_s=r[tc.VAR_WAITING_TIME],
        )
        self.xy = (x, y)
        if not reading.on_junction:
            self.last_edge, self.last_pos_m = reading.road_id, reading.lane_pos_m
        return reading

    def _reinsert(self, chapter: int) -> None:
        """Fallback when the ego disappeared anyway: put it back where it was (logged)."""
        self.reinsertions += 1
        log.warning(
            "%s: ego vanished at t=%.1f on %s; re-inserting",
            self.route_name,
            self.ls.simulation.getTime(),
            self.last_edge,
        )
        route = self._extension(self.last_edge) if self.last_edge in self.net.bbox else None
        if route:
            route_id = self._add_route(route)
            depart_pos = f"{max(0.0, self.last_pos_m):.2f}"
            try:
                if self._try_depart(route_id, route, depart_pos, wait_s=5.0):
                    return
            except self.ls.TraCIException:
                pass
        self.insert(chapter)

    def _add_route(self, route: list[str]) -> str:
        """Register ``route`` in SUMO under a fresh id (the vehicle is added separately)."""
        route_id = f"ego_route_{next(self.ids)}"
        self.ls.route.add(route_id, route)
        return route_id

    def _try_depart(self, route_id: str, route: list[str], depart_pos: str, wait_s: float) -> bool:
        """Add the ego on ``route`` from standstill (its curve-speed plan starts with it) and
        step until it has departed (then subscribe to it) or ``wait_s`` has passed (then take
        it out again)."""
        ls = self.ls
        ls.vehicle.add(
            EGO_ID,
            route_id,
            typeID=self.current_type,
            depart="now",
            departLane="best",
            departPos=depart_pos,
            departSpeed="0",
        )
        for _ in range(round(wait_s / self.settings.step_s)):
            ls.simulationStep()
            if EGO_ID in ls.simulation.getDepartedIDList():
                self._set_route(route)
                self._subscribe()
                return True
        ls.vehicle.remove(EGO_ID)  # could not get in (blocked start)
        ls.simulationStep()
        return False

    def _subscribe(self) -> None:
        """One variable subscription for the ego, context subscriptions (vehicles, persons)
        around it: the per-step reads cost almost nothing."""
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
        for domain in (tc.CMD_GET_VEHICLE_VARIABLE, tc.CMD_GET_PERSON_VARIABLE):
            ls.vehicle.subscribeContext(
                EGO_ID, domain, radius_m, [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_TYPE]
            )

    # ---- the route -------------------------------------------------------------------------

    def maybe_extend_route(self, reading: EgoReading) -> None:
        """Extend the route when less than EXTEND_AHEAD_M of it is left (it never ends)."""
        if reading.on_junction or not self.route:
            return
        route_index, road_id = reading.route_index, reading.road_id
        if route_index >= len(self.route) or self.route[route_index] != road_id:
            self._set_route(self._sumo_route())  # out of sync: SUMO's route is the truth
            if route_index >= len(self.route) or self.route[route_index] != road_id:
                return
        remaining_m = self.route_cum[-1] - self.route_cum[route_index] - reading.lane_pos_m
        if remaining_m >= EXTEND_AHEAD_M:
            return
        extension = self._extension(self.route[-1])
        if not extension:  # a new route from here instead
            log.info("%s: no route extension from %s", self.route_name, self.route[-1])
            self.reroute(road_id)
            return
        new_route = self.route[route_index:] + extension[1:]
        try:
            self.ls.vehicle.setRoute(EGO_ID, new_route)
        except self.ls.TraCIException as exc:
            log.info("%s: route extension refused: %s", self.route_name, exc)
            return
        self._set_route(self._sumo_route())

    def reroute(self, road_id: str) -> None:
        """A fresh route from where the ego is (used when it has been stuck for long)."""
        if road_id.startswith(":"):
            return
        extension = self._extension(road_id)
        if extension:
            try:
                self.ls.vehicle.setRoute(EGO_ID, extension)
                self._set_route(self._sumo_route())
                self.reroutes += 1
            except self.ls.TraCIException as exc:
                log.info("%s: reroute refused: %s", self.route_name, exc)

    def _sumo_route(self) -> list[str]:
        # SUMO keeps the edges already driven in front of a replaced route (the route index
        # stays valid), so the route is read back rather than assumed
        return list(self.ls.vehicle.getRoute(EGO_ID))

    def _set_route(self, edges: list[str]) -> None:
        if edges != self.route:
            self.plan = None  # a new route: a new curve-speed plan
        self.route = edges
        self.route_cum = list(
            itertools.accumulate((self.net.edge_length.get(e, 0.0) for e in edges), initial=0.0)
        )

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
        rng = self.rng
        route, length = [from_edge], 0.0
        recent = [*self.route[-RECENT_EDGES:], from_edge]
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
        edges = [*self.route, *route[1:]] if self.route[-1:] == route[:1] else route
        behind = 0.0
        for eid in reversed(edges):
            behind += self.net.edge_length.get(eid, 0.0)
            if behind >= UTURN_LOOKBACK_M:
                return self.net.end_heading[eid]
        return self.net.end_heading[edges[0]]

    # ---- speed and unblocking --------------------------------------------------------------

    def update_speed_cap(self, chapter: int, reading: EgoReading) -> None:
        """Cap the ego's speed with its curve-speed plan (see :mod:`semdrive.world.ego_speed`).

        The plan covers the route from the edge the ego was on when it was made; it is made
        again when the route or the driver profile changes. On a junction-internal lane the
        position along the plan is dead-reckoned from the speed (the internal lanes of one
        connection have positions of their own)."""
        profile = self.profile_of(chapter)
        route_index = reading.route_index
        if self.plan is None or self.plan_profile != profile:
            if reading.on_junction:
                return  # wait for the next normal edge (a route is never replaced on a junction)
            edges = self.route[route_index:]
            if not edges or edges[0] != reading.road_id:
                return
            geometry = route_geometry(self.net.sumolib_net, edges)
            self.plan = CurveSpeedPlan(geometry, self.profiles[profile].curve, self.human)
            self.plan_base, self.plan_profile = route_index, profile
        k = route_index - self.plan_base
        starts = self.plan.geometry.edge_start_m
        if reading.on_junction or not 0 <= k < len(starts):
            self.plan_front_m += reading.speed_mps * self.settings.step_s
        else:
            self.plan_front_m = float(starts[k]) + reading.lane_pos_m
        cap = self.plan.allowed_mps(self.plan_front_m - self.length_m)
        if abs(cap - self.speed_cap) > 0.1 or (cap >= NO_SPEED_CAP_MPS) != (
            self.speed_cap >= NO_SPEED_CAP_MPS
        ):
            self.ls.vehicle.setMaxSpeed(EGO_ID, cap)
            self.speed_cap = cap

    def unblock(self, reading: EgoReading, next_tls: tuple | None, nearby: dict) -> None:
        """Remove what keeps the ego from moving when that is not a red light.

        ``next_tls``: SUMO's next traffic light ahead (id, link, distance, state);
        ``nearby``: the context subscription results around the ego."""
        now = self.ls.simulation.getTime()
        s = self.settings
        waiting_s = reading.waiting_s
        if waiting_s < s.ego_unblock_after_s or now - self.last_unblock_t < 10.0:
            return
        red_ahead = next_tls is not None and next_tls[2] < 60.0 and signal_char(next_tls[3]) != "g"
        if red_ahead and waiting_s < 3.0 * s.ego_unblock_after_s:
            return
        self.last_unblock_t = now
        removed = self._blockers(reading, nearby)
        for vid in removed:
            self.ls.vehicle.remove(vid)
        self.unblocks += 1
        self.blockers_removed += len(removed)
        log.info(
            "%s: ego waited %.0f s at t=%.1f on %s; removed %s",
            self.route_name,
            waiting_s,
            now,
            reading.road_id,
            removed,
        )
        if waiting_s > 3.0 * s.ego_unblock_after_s or not removed:
            self.reroute(reading.road_id)

    def _blockers(self, reading: EgoReading, nearby: dict) -> list[str]:
        """The stopped leader within 60 m, else the stopped background vehicles within 30 m."""
        ls, tc = self.ls, self.tc
        leader = ls.vehicle.getLeader(EGO_ID, 60.0)
        if leader and leader[0] and ls.vehicle.getSpeed(leader[0]) < 0.5:
            return [leader[0]]
        removed = []
        for vid, values in nearby.items():
            if vid == EGO_ID or not vid.startswith("v"):  # background vehicles only
                continue
            x, y = values[tc.VAR_POSITION]
            if math.hypot(x - reading.x, y - reading.y) < 30.0 and ls.vehicle.getSpeed(vid) < 0.5:
                removed.append(vid)
        return removed
