"""Background vehicle demand: a seeded Poisson stream of trips inserted through libsumo.

The rate is the configured density times the area the road network covers (200 m grid cells
that contain a drivable lane, so a countryside ring is not credited with the empty fields
inside it). Trips are at most ``vehicle_max_trip_m`` long (straight line; so the number of
vehicles stays bounded on large maps), routed with ``simulation.findRoute`` and inserted with
``vehicle.add``. At t = 0 the network is filled with trips already under way (random start
along their route). Departures keep ``spawn_clearance_m`` away from the ego, so cars do not
pop up in front of the camera.
"""

from __future__ import annotations

import itertools
import logging
import math
import random
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

from semdrive.world.draws import draw_weighted
from semdrive.world.sumo_terms import EGO_ID, VEHICLE_CLASSES
from semdrive.world.traffic_net import TrafficNet
from semdrive.world.traffic_settings import TrafficSettings

log = logging.getLogger(__name__)

#: Where the ego is before it has been inserted: no spawn clearance to keep.
NO_EGO = (math.nan, math.nan)


class Trip(NamedTuple):
    """A routed background trip."""

    kind: str  # a key of VEHICLE_CLASSES
    edges: list[str]
    travel_time_s: float  # free flow


class Demand:
    """Inserts the background vehicles and removes those stuck in gridlock."""

    def __init__(
        self,
        ls: Any,
        net: TrafficNet,
        settings: TrafficSettings,
        seed: int,
        ids: Iterator[int],
    ) -> None:
        """``ls``: the libsumo module; ``ids``: the id counter shared by every inserted
        object (vehicle, person, ego route), so that ids do not depend on which inserts it."""
        self.ls = ls
        self.net = net
        self.settings = settings
        self.rng = random.Random(f"{seed}:vehicles")
        self.ids = ids
        self.rate_per_s = settings.vehicles_per_hour_per_km2 * net.drive_area_km2 / 3600.0
        self.kinds = [k for k, w in settings.vehicle_mix if w > 0]
        self.kind_weights = list(itertools.accumulate(w for _, w in settings.vehicle_mix if w > 0))
        self.next_departure_t = math.inf
        self.inserted = 0
        self.removed = 0

    def fill(self) -> int:
        """Insert trips already under way at t = 0, so traffic is near steady state after
        warm-up, and schedule the first departure. Returns how many trips were started."""
        trips = [t for t in (self._trip(NO_EGO) for _ in range(30)) if t]
        # free-flow time × 1.5 for signals, queues and junctions
        mean_trip_s = 1.5 * float(np.mean([t.travel_time_s for t in trips])) if trips else 0.0
        n_vehicles = round(self.rate_per_s * mean_trip_s)
        for i in range(n_vehicles):
            trip = trips[i] if i < len(trips) else self._trip(NO_EGO)
            if trip:  # under way: starts somewhere along its route
                start = self.rng.randrange(max(1, len(trip.edges) - 1))
                self._add(trip.kind, trip.edges[start:])
        self.next_departure_t = (
            self.rng.expovariate(self.rate_per_s) if self.rate_per_s > 0 else math.inf
        )
        return n_vehicles

    def spawn_due(self, now: float, ego_xy: tuple[float, float]) -> None:
        """Insert the departures of the Poisson stream up to ``now``."""
        while self.next_departure_t <= now:
            trip = self._trip(ego_xy)
            if trip:
                self._add(trip.kind, trip.edges)
            self.next_departure_t += self.rng.expovariate(self.rate_per_s)

    def remove_stuck(self) -> None:
        """Gridlock breaker (SUMO's teleporting is off so that the ego is never teleported)."""
        ls = self.ls
        limit_s = self.settings.background_max_wait_s
        for vid in ls.vehicle.getIDList():
            if vid != EGO_ID and ls.vehicle.getWaitingTime(vid) > limit_s:
                ls.vehicle.remove(vid)
                self.removed += 1

    def _trip(self, ego_xy: tuple[float, float]) -> Trip | None:
        """A random background trip of at most ``vehicle_max_trip_m`` straight line (trips of
        a few km, as in a town or a rural district, keep the number of vehicles bounded on
        large maps) that departs ``spawn_clearance_m`` away from the ego."""
        rng = self.rng
        net = self.net
        s = self.settings
        kind = self.kinds[draw_weighted(rng, self.kind_weights)]
        vclass = VEHICLE_CLASSES[kind]
        edges = net.drivable[vclass]
        if not edges:
            return None
        mids = net.drive_mid[vclass]
        ex, ey = ego_xy
        for _ in range(8):
            i = draw_weighted(rng, net.drive_weights[vclass])
            a = edges[i]
            if not math.isnan(ex) and net.near(a, ex, ey, s.spawn_clearance_m):
                continue
            d = np.hypot(mids[:, 0] - mids[i, 0], mids[:, 1] - mids[i, 1])
            ends = np.flatnonzero((d > 150.0) & (d < s.vehicle_max_trip_m))
            if len(ends) == 0:
                continue
            j = int(ends[draw_weighted(rng, np.cumsum(net.drive_len[vclass][ends]))])
            try:
                route = self.ls.simulation.findRoute(a, edges[j], vType=f"bg_{kind}")
            except self.ls.TraCIException:
                continue
            max_route_m = 2.0 * s.vehicle_max_trip_m  # no detours round a ring
            if route.edges and 200.0 <= route.length <= max_route_m:
                return Trip(kind, list(route.edges), route.travelTime)
        return None

    def _add(self, kind: str, edges: list[str]) -> None:
        vid = f"v{next(self.ids)}"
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
            self.inserted += 1
        except self.ls.TraCIException as exc:
            log.debug("could not insert %s: %s", vid, exc)
