"""Pedestrians in a bubble around the ego (``pedestrian_radius_m``).

The striping model costs about 1 ms per step per few hundred persons, and beyond ~120 m the
camera cannot see them, so persons are simulated only near the ego. The bubble is kept at the
steady-state density of the configured rate: cells entering it are filled at once with persons
part-way through their walks, new walks start in the ring outside ``pedestrian_clearance_m``,
and persons leaving it are removed. Walks of at most ``pedestrian_max_walk_m`` on sidewalks,
footways and crossings come from ``findIntermodalRoute`` (~3 ms a call), pooled per cell and
reused.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Iterator
from typing import Any

import numpy as np

from semdrive.world.draws import draw_weighted
from semdrive.world.traffic_net import AREA_CELL_M, TrafficNet
from semdrive.world.traffic_settings import TrafficSettings

log = logging.getLogger(__name__)

WALKS_PER_CELL = 6  # routed walks kept per 200 m cell and reused (routing is costly)
WALK_SPEED_MPS = 1.2  # to turn the mean walk length into the mean walk time
NO_AREA_RETRY_S = 5.0  # with no walkable area nearby, look again this much later


class Pedestrians:
    """Inserts persons around the bubble's centre and removes those far from it."""

    def __init__(
        self,
        ls: Any,
        net: TrafficNet,
        settings: TrafficSettings,
        seed: int,
        ids: Iterator[int],
    ) -> None:
        """``ls``: the libsumo module; ``ids``: the id counter shared with the other inserts."""
        self.ls = ls
        self.net = net
        self.settings = settings
        self.rng = random.Random(f"{seed}:pedestrians")
        self.ids = ids
        #: Centre of the bubble: where the ego will start, then where it is.
        self.centre_xy = (math.nan, math.nan)
        self.rate_per_s = 0.0  # depends on the walkable area in the bubble
        self.density_per_km2 = 0.0  # steady-state persons per km² of walkable cells
        self.active_cells: set[int] = set()
        self.walk_pool: dict[int, list[list[str]]] = {}
        self.next_departure_t = math.inf
        self.inserted = 0

    def fill(self) -> None:
        """Measure the steady-state density (departure rate × mean walk time), fill the
        bubble with it and schedule the first departure."""
        if self.net.walkable:
            everywhere = np.arange(len(self.net.walkable))
            sample = [w for w in (self._route_walk(everywhere) for _ in range(20)) if w]
            per_s_km2 = self.settings.pedestrians_per_hour_per_km2 / 3600.0
            self.density_per_km2 = per_s_km2 * self._mean_walk_s(sample)
            self.refresh_bubble()
        self.next_departure_t = self._next_gap()

    def refresh_bubble(self) -> None:
        """Follow the bubble's centre: walkable 200 m cells that newly enter the bubble are
        filled at once with the steady-state density (persons part-way through their walk);
        the departure rate follows the walkable area in the bubble."""
        cells = self.net.walk_cell_xy
        bx, by = self.centre_xy
        if len(cells) == 0 or math.isnan(bx):
            return
        d_sq = (cells[:, 0] - bx) ** 2 + (cells[:, 1] - by) ** 2
        active = set(np.flatnonzero(d_sq < self.settings.pedestrian_radius_m**2).tolist())
        new_cells = sorted(active - self.active_cells)
        self.active_cells = active
        cell_km2 = (AREA_CELL_M / 1000.0) ** 2
        per_s_km2 = self.settings.pedestrians_per_hour_per_km2 / 3600.0
        self.rate_per_s = per_s_km2 * len(active) * cell_km2
        expected = self.density_per_km2 * cell_km2
        for cell in new_cells:
            if len(self.net.walk_starts_in_cell[cell]) == 0:
                continue
            n = int(expected) + (self.rng.random() < expected - int(expected))
            for _ in range(n):
                walk = self._walk_from_cell(cell)
                if walk:  # part-way through: the rest of its walk is a random share
                    keep = max(1, math.ceil(self.rng.random() * len(walk)))
                    self._add(walk[:keep])

    def spawn_due(self, now: float) -> None:
        """Start the walks due up to ``now``."""
        while self.next_departure_t <= now:
            walk = self._walk_in_ring()
            if walk:
                self._add(walk)
            self.next_departure_t += self._next_gap()

    def remove_far(self) -> None:
        """Remove the persons who left the bubble (with a 100 m margin)."""
        ls = self.ls
        bx, by = self.centre_xy
        limit_sq = (self.settings.pedestrian_radius_m + 100.0) ** 2
        for pid in ls.person.getIDList():
            x, y = ls.person.getPosition(pid)
            if (x - bx) ** 2 + (y - by) ** 2 > limit_sq:
                ls.person.remove(pid)

    def _next_gap(self) -> float:
        if self.rate_per_s > 0:
            return self.rng.expovariate(self.rate_per_s)
        return NO_AREA_RETRY_S  # the ego moves: there may be walkable area later

    def _walk_in_ring(self) -> list[str] | None:
        """A walk that starts in the ring [pedestrian_clearance_m, pedestrian_radius_m]
        around the centre (start cell drawn by walkable length; see ``_walk_from_cell``)."""
        net = self.net
        s = self.settings
        bx, by = self.centre_xy
        if len(net.walkable) == 0 or math.isnan(bx):
            return None
        d = np.hypot(net.walk_mid[:, 0] - bx, net.walk_mid[:, 1] - by)
        starts = np.flatnonzero((d > s.pedestrian_clearance_m) & (d < s.pedestrian_radius_m))
        if len(starts) == 0:
            return None
        pick = draw_weighted(self.rng, np.cumsum(net.walk_len[starts]))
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
        return pool[self.rng.randrange(len(pool))] if pool else None

    def _route_walk(self, starts: np.ndarray) -> list[str] | None:
        """A routed walk of at most ``pedestrian_max_walk_m`` (straight line) from one of
        the walkable edges ``starts`` (indices)."""
        rng = self.rng
        net = self.net
        if len(starts) == 0:
            return None
        cum = np.cumsum(net.walk_len[starts])
        for _ in range(4):
            i = int(starts[draw_weighted(rng, cum)])
            a = net.walkable[i]
            ax, ay = net.walk_mid[i]
            d_a = np.hypot(net.walk_mid[:, 0] - ax, net.walk_mid[:, 1] - ay)
            ends = np.flatnonzero((d_a > 50.0) & (d_a < self.settings.pedestrian_max_walk_m))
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

    def _mean_walk_s(self, walks: list[list[str]]) -> float:
        lengths = [sum(self.net.edge_length.get(e, 0.0) for e in walk) for walk in walks]
        return float(np.mean(lengths)) / WALK_SPEED_MPS if lengths else 0.0

    def _add(self, edges: list[str]) -> None:
        pid = f"p{next(self.ids)}"
        rng = self.rng
        # (sidewalk lanes can be a bit shorter than their edge)
        first_m = 0.9 * self.net.edge_length.get(edges[0], 1.0)
        last_m = 0.9 * self.net.edge_length.get(edges[-1], 1.0)
        try:
            self.ls.person.add(pid, edges[0], rng.uniform(0.0, first_m), typeID="bg_person")
            self.ls.person.appendWalkingStage(pid, edges, rng.uniform(0.1, last_m))
            self.inserted += 1
        except self.ls.TraCIException as exc:
            log.debug("could not insert %s: %s", pid, exc)
