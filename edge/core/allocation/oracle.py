"""The centralised answers the decentralised auction is checked against, and its warm start.

- `hungarian`: the optimum (scipy's `linear_sum_assignment`), rectangular N != M, unreachable pairs
  (inf cost) never assigned, M = 0 or N = 0 an empty assignment.
- `sequential_greedy`: the cheapest remaining pair first; a fully connected consensus-based auction
  (CBAA) ends in exactly this assignment, so it is the greedy baseline.
- `equilibrium_prices`: prices under which every vehicle of an optimal assignment prefers its own target
  (the assignment problem's dual, by longest paths on the assignment's exchange graph): the auction
  started from them and from the optimum's claims is already at its end.

Costs are in seconds (flight time plus penalties), one row a vehicle, one column a target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

FloatArray = npt.NDArray[np.float64]
UNASSIGNED = -1


@dataclass(frozen=True, slots=True)
class Assignment:
    """`target_of[i]` the column given to row i (UNASSIGNED: none); `total_cost` the sum over pairs."""

    target_of: tuple[int, ...]
    total_cost: float

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        return tuple((i, j) for i, j in enumerate(self.target_of) if j != UNASSIGNED)


def _matrix(cost: npt.ArrayLike) -> FloatArray:
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2:
        raise ValueError(f"a cost matrix is 2-D (vehicles x targets), got shape {c.shape}")
    if np.isnan(c).any() or (c < 0).any():
        raise ValueError("a cost matrix holds non-negative seconds or inf, not NaN or negative values")
    return c


def total_cost(cost: npt.ArrayLike, target_of: tuple[int, ...]) -> float:
    c = _matrix(cost)
    return float(sum(c[i, j] for i, j in enumerate(target_of) if j != UNASSIGNED))


def hungarian(cost: npt.ArrayLike) -> Assignment:
    """The minimum-cost assignment of at most one target a vehicle and one vehicle a target, as many pairs
    as possible (min(N, M) when every pair is reachable); inf marks an unreachable pair."""
    c = _matrix(cost)
    n, m = c.shape
    if n == 0 or m == 0:
        return Assignment((UNASSIGNED,) * n, 0.0)
    finite = np.isfinite(c)
    # Unreachable pairs cost more than any whole assignment of reachable ones, so they are taken only
    # where nothing else is possible, and then dropped.
    big = (float(c[finite].sum()) + 1.0) * 2.0 if finite.any() else 1.0
    rows, cols = linear_sum_assignment(np.where(finite, c, big))
    target_of = [UNASSIGNED] * n
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if finite[i, j]:
            target_of[i] = j
    t = tuple(target_of)
    return Assignment(t, total_cost(c, t))


def sequential_greedy(cost: npt.ArrayLike) -> Assignment:
    """Repeatedly the cheapest pair whose vehicle and target are both free (ties: lowest row, column)."""
    c = _matrix(cost)
    n, m = c.shape
    target_of = [UNASSIGNED] * n
    if n and m:
        order = np.lexsort((np.tile(np.arange(m), n), np.repeat(np.arange(n), m), c.ravel()))
        used_rows: set[int] = set()
        used_cols: set[int] = set()
        for k in order.tolist():
            i, j = divmod(k, m)
            if not math.isfinite(c[i, j]) or len(used_rows) == min(n, m):
                break
            if i not in used_rows and j not in used_cols:
                target_of[i] = j
                used_rows.add(i)
                used_cols.add(j)
    t = tuple(target_of)
    return Assignment(t, total_cost(c, t))


def equilibrium_prices(values: npt.ArrayLike, target_of: tuple[int, ...]) -> FloatArray:
    """Prices p >= 0 (one a target) with v[i, t(i)] - p[t(i)] >= v[i, j] - p[j] for every assigned row i
    and every j, for an optimal assignment t of the values v (maximised; -inf: not allowed).

    A row left unassigned (more vehicles than targets) must not want any target either: p[j] >= v[i, j]
    (its reservation value is 0). They are the least such prices: the longest paths from those floors
    over the edges t(i) -> j of weight v[i, j] - v[i, t(i)], by Bellman-Ford (an optimal t has no
    positive cycle, so M relaxations suffice; a non-optimal t stops there)."""
    v = np.asarray(values, dtype=np.float64)
    n, m = v.shape
    p = np.zeros(m)
    free = [i for i in range(n) if target_of[i] == UNASSIGNED]
    if free and m:
        floors = v[free].max(axis=0)
        p = np.maximum(p, np.where(np.isfinite(floors), floors, 0.0))
    rows = [i for i in range(n) if target_of[i] != UNASSIGNED]
    if not rows or m == 0:
        return p
    own = np.array([target_of[i] for i in rows])
    gain = v[rows] - v[rows, own][:, None]  # (R, M): what row i gains by moving from t(i) to j
    gain[~np.isfinite(gain)] = -math.inf
    for _ in range(m + 1):
        new = np.maximum(p, np.max(p[own][:, None] + gain, axis=0))
        if np.array_equal(new, p):
            break
        p = new
    return p
