"""The allocation's cost: the estimated flight time from a vehicle to a target along the shortest path
around the known obstacles, plus a switching cost and a crowding cost from the peers' positions.

    c[i, j] = L(p_i, t_j) / cruise_speed_mps                                 flight time (PathPlanner)
            + switching_cost_s   if vehicle i holds a target and j is another one
            + crowd_cost_s * sum over peers k != i not holding j of max(0, 1 - |p_k - t_j| / crowd_radius_m)

The switching term is the hysteresis on the assignment itself: a vehicle already flying to a target
keeps it unless another is better by more than that. The crowding term is where the distances between
the vehicles (the peer tracks) enter: a target with another vehicle hovering or passing close to it (for
its own target) is dearer, so the allocation spreads the swarm; the vehicle holding j is left out, it is
j's competitor and the auction settles that. Unreachable pairs cost inf. Seconds throughout.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from edge.core.allocation.paths import AllocationError, PathPlanner

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class CostParams:
    cruise_speed_mps: float = 3.0
    switching_cost_s: float = 5.0
    crowd_radius_m: float = 6.0
    crowd_cost_s: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cruise_speed_mps) and self.cruise_speed_mps > 0):
            raise AllocationError(f"CostParams.cruise_speed_mps must be > 0, got {self.cruise_speed_mps!r}")
        for name in ("switching_cost_s", "crowd_radius_m", "crowd_cost_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise AllocationError(f"CostParams.{name} must be a finite number >= 0, got {v!r}")


class CostModel:
    """Cost matrices over one world's obstacles (see the module docstring)."""

    def __init__(self, planner: PathPlanner, params: CostParams | None = None) -> None:
        self.planner = planner
        self.params = params or CostParams()

    def matrix(
        self,
        vehicles_ne_m: npt.ArrayLike,
        targets_ne_m: npt.ArrayLike,
        holding: Sequence[int | None] | None = None,
    ) -> FloatArray:
        """(N, M) costs in seconds; `holding[i]` the column vehicle i holds now (None: none)."""
        v = np.asarray(vehicles_ne_m, dtype=np.float64).reshape(-1, 2)
        t = np.asarray(targets_ne_m, dtype=np.float64).reshape(-1, 2)
        n, m = v.shape[0], t.shape[0]
        p = self.params
        c = self.planner.lengths(v, t) / p.cruise_speed_mps
        held = list(holding) if holding is not None else [None] * n
        if len(held) != n:
            raise AllocationError(f"holding has {len(held)} entries for {n} vehicles")
        for i, h in enumerate(held):
            if h is not None:
                c[i, np.arange(m) != h] += p.switching_cost_s
        if p.crowd_cost_s > 0 and p.crowd_radius_m > 0 and n > 1 and m:
            near = np.maximum(0.0, 1.0 - np.linalg.norm(v[:, None] - t[None], axis=2) / p.crowd_radius_m)
            for k, h in enumerate(held):
                if h is not None:
                    near[k, h] = 0.0  # the vehicle holding j is j's competitor, not a crowd
            crowd = near.sum(axis=0)[None, :] - near  # peers k != i
            c += p.crowd_cost_s * crowd
        return np.asarray(c, dtype=np.float64)

    def rows(
        self,
        positions_ne_m: Mapping[int, tuple[float, float]],
        targets_ne_m: Mapping[int, tuple[float, float]],
        holding: Mapping[int, int] | None = None,
    ) -> dict[int, dict[int, float]]:
        """{vehicle id: {target id: cost}} for the vehicles and targets given by id: a daemon's own row
        (its own position) and its view of its peers' (their tracked positions) in one call."""
        vids, tids = sorted(positions_ne_m), sorted(targets_ne_m)
        col = {t: k for k, t in enumerate(tids)}
        held = [col.get((holding or {}).get(v, -1)) for v in vids]
        c = self.matrix(
            [positions_ne_m[v] for v in vids] or np.zeros((0, 2)),
            [targets_ne_m[t] for t in tids] or np.zeros((0, 2)),
            held,
        )
        return {v: {t: float(c[a, b]) for b, t in enumerate(tids)} for a, v in enumerate(vids)}
