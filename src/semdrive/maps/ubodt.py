"""Upper-bounded origin-destination table (UBODT) of a road map, the idea of FMM.

Yang & Gidofalvi (2018), "Fast map matching, an algorithm integrating hidden Markov model with
precomputation": the shortest paths between all node pairs closer than a bound are computed once
per road map, so the HMM's route distances become table lookups instead of per-step Dijkstra.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.csgraph import dijkstra

from semdrive.maps.roadmap import RoadMap

_EMPTY_KEY = np.int64(-1)
_HASH_MULT_INT = 0x9E3779B97F4A7C15
_HASH_MULT = np.uint64(_HASH_MULT_INT)
_MASK64 = (1 << 64) - 1


class Ubodt:
    """Upper-bounded origin-destination table: every node pair whose shortest path is <= delta.

    Built once per road map by bounded Dijkstra from every node (scipy, in chunks). Entries live in
    an open-addressing hash table keyed by ``src * n_nodes + dst`` holding the distance (m) and the
    predecessor of ``dst`` on the path (to rebuild routes). Lookups are vectorised.
    """

    def __init__(self, road_map: RoadMap, delta_m: float) -> None:
        self.n_nodes = road_map.n_nodes
        self.delta_m = float(delta_m)
        graph = road_map.graph
        # scipy returns dense (sources x nodes) rows: about 16 MB of them at a time
        chunk_nodes = max(1, min(512, 1_000_000 // max(self.n_nodes, 1)))
        keys_l, dist_l, pred_l = [], [], []
        for lo in range(0, self.n_nodes, chunk_nodes):
            src = np.arange(lo, min(lo + chunk_nodes, self.n_nodes))
            d, p = dijkstra(
                graph, directed=True, indices=src, limit=self.delta_m, return_predecessors=True
            )
            r, c = np.nonzero(np.isfinite(d))
            keys_l.append(src[r].astype(np.int64) * self.n_nodes + c)
            dist_l.append(d[r, c].astype(np.float32))
            pred_l.append(p[r, c].astype(np.int32))
        keys = np.concatenate(keys_l)
        self.n_entries = int(keys.size)
        bits = max(4, math.ceil(math.log2(max(2 * keys.size, 16))))
        self._bits = np.uint64(64 - bits)
        self._mask = (1 << bits) - 1
        self._keys = np.full(1 << bits, _EMPTY_KEY, dtype=np.int64)
        self._dist = np.zeros(1 << bits, dtype=np.float32)
        self._pred = np.zeros(1 << bits, dtype=np.int32)
        self._insert(keys, np.concatenate(dist_l), np.concatenate(pred_l))

    @property
    def nbytes(self) -> int:
        return int(self._keys.nbytes + self._dist.nbytes + self._pred.nbytes)

    def _hash(self, keys: np.ndarray) -> np.ndarray:
        return ((keys.astype(np.uint64) * _HASH_MULT) >> self._bits).astype(np.int64)

    def _insert(self, keys: np.ndarray, dist: np.ndarray, pred: np.ndarray) -> None:
        slot = self._hash(keys)
        pending = np.arange(keys.size)
        while pending.size:
            s = slot[pending]
            empty = self._keys[s] == _EMPTY_KEY
            cand, cs = pending[empty], s[empty]
            _, first = np.unique(cs, return_index=True)
            win = cand[first]
            self._keys[cs[first]] = keys[win]
            self._dist[cs[first]] = dist[win]
            self._pred[cs[first]] = pred[win]
            won = np.zeros(keys.size, dtype=bool)
            won[win] = True
            pending = pending[~won[pending]]
            slot[pending] = (slot[pending] + 1) & self._mask

    def _find(self, keys: np.ndarray) -> np.ndarray:
        """Slot of each key, -1 where absent."""
        slot = self._hash(keys)
        res = np.full(keys.size, -1, dtype=np.int64)
        active = np.arange(keys.size)
        while active.size:
            s = slot[active]
            k = self._keys[s]
            hit = k == keys[active]
            res[active[hit]] = s[hit]
            go_on = ~hit & (k != _EMPTY_KEY)
            active = active[go_on]
            slot[active] = (s[go_on] + 1) & self._mask
        return res

    def lookup_one(self, src: int, dst: int) -> tuple[float, int]:
        """Scalar :meth:`lookup` in plain Python (for route rebuilding, one pair at a time)."""
        key = src * self.n_nodes + dst
        slot = ((key * _HASH_MULT_INT) & _MASK64) >> int(self._bits)
        keys = self._keys
        while True:
            k = int(keys[slot])
            if k == key:
                return float(self._dist[slot]), int(self._pred[slot])
            if k == -1:
                return math.inf, -1
            slot = (slot + 1) & self._mask

    def lookup(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shortest distance (m, inf beyond delta) and predecessor of ``dst`` (-1 if none)."""
        src = np.asarray(src, dtype=np.int64)
        dst = np.asarray(dst, dtype=np.int64)
        slot = self._find(src * self.n_nodes + dst)
        hit = slot >= 0
        dist = np.full(src.shape, np.inf)
        pred = np.full(src.shape, -1, dtype=np.int64)
        dist[hit] = self._dist[slot[hit]]
        pred[hit] = self._pred[slot[hit]]
        return dist, pred
