"""Viterbi decoding with outlier skips and chain restarts, on stacked transition costs.

Kept apart from the HMM model (:mod:`semdrive.maps.matching`), which only fills the cost arrays:
``em`` (rows, K) is the emission cost of each row's K candidates, and ``tr`` (rows, lags * K + 1,
K) the cost of reaching candidate j of a row from each stacked predecessor. Block b of the stacked
axis holds the candidates of the row ``lags - b`` rows back (oldest first; reaching back L rows
skips L - 1 rows as outliers), and the last entry is a *restart*: the chain breaks, carried by the
previous row's best score plus ``break_penalty``. Costs are negative log-likelihoods (nats).
"""

from __future__ import annotations

import numpy as np


def viterbi_forward(
    em: np.ndarray, tr: np.ndarray, lags: int, break_penalty: float
) -> tuple[np.ndarray, np.ndarray]:
    """Best cost of every (row, candidate) and the stacked predecessor index it came from.

    ``score`` has ``lags`` leading rows of inf, so that every lag of an early row reads a row.
    """
    T, K = em.shape
    score = np.full((T + lags, K), np.inf)
    back = np.full((T, K), -1, dtype=np.int64)
    buf = np.empty(lags * K + 1)
    if T:
        score[lags] = em[0]
    ar = np.arange(K)
    for i in range(1, T):
        r = i + lags
        buf[:-1] = score[r - lags : r].ravel()
        buf[-1] = score[r - 1].min() + break_penalty
        c = buf[:, None] + tr[i]
        j = c.argmin(axis=0)
        score[r] = c[j, ar] + em[i]
        back[i] = j
    return score, back


def viterbi_backtrack(
    score: np.ndarray, back: np.ndarray, lags: int
) -> tuple[np.ndarray, np.ndarray]:
    """Chosen candidate of each row (-1 = skipped as an outlier) and the chain each row is in
    (chains are numbered from 0 in time order; a restart begins the next)."""
    T, K = back.shape
    state = np.full(T, -1, dtype=np.int64)
    chain_starts: list[int] = []
    i = T - 1
    j = int(np.argmin(score[T - 1 + lags])) if T else 0
    while i >= 0:
        state[i] = j
        bj = int(back[i, j])
        if i == 0 or bj == lags * K:
            chain_starts.append(i)
            i -= 1
            if i >= 0:
                j = int(np.argmin(score[i + lags]))
            continue
        i -= lags - bj // K
        j = bj % K
    chain_starts.reverse()
    chain_of = np.full(T, -1, dtype=np.int64)
    bounds = [*chain_starts, T]
    for c in range(len(chain_starts)):
        chain_of[bounds[c] : bounds[c + 1]] = c
    return state, chain_of
