"""The swarm's partitioned search: each vehicle sweeps its own strip of the search area, lawnmower fashion.

The area (a north/east rectangle, metres in the local frame) is cut into `count` strips of equal width
across its longer side, one per vehicle in roster order (`index` 0 .. count - 1, the position of the
vehicle's id in the sorted roster), so that the vehicles search disjoint ground and together all of it
without talking. Within its strip a vehicle flies lanes along the longer side, `lane_spacing_m` apart
(at most the width of ground its camera sees well: 10 m for the forward target camera at 6 m, where the
detector finds a 1 m target up to 14 m ahead), alternating direction (a boustrophedon), the first lane
started from the strip's end nearest `start_ne_m`. The first and last lanes sit half a spacing inside the
strip's edges, so neighbouring strips' lanes are a spacing apart too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

NE = tuple[float, float]


class SearchPatternError(ValueError):
    """A search area or partition is wrong; the message names the value."""


@dataclass(frozen=True, slots=True)
class SearchArea:
    """The rectangle to search, in the local frame (metres)."""

    n_min_m: float
    n_max_m: float
    e_min_m: float
    e_max_m: float

    def __post_init__(self) -> None:
        for name in ("n_min_m", "n_max_m", "e_min_m", "e_max_m"):
            if not math.isfinite(getattr(self, name)):
                raise SearchPatternError(f"search area {name} must be finite, got {getattr(self, name)!r}")
        if not (self.n_max_m > self.n_min_m and self.e_max_m > self.e_min_m):
            raise SearchPatternError(
                f"search area ({self.n_min_m:g}..{self.n_max_m:g} n, {self.e_min_m:g}..{self.e_max_m:g} e) "
                "must have n_max_m > n_min_m and e_max_m > e_min_m"
            )

    def contains(self, ne: NE, margin_m: float = 0.0) -> bool:
        return (
            self.n_min_m - margin_m <= ne[0] <= self.n_max_m + margin_m
            and self.e_min_m - margin_m <= ne[1] <= self.e_max_m + margin_m
        )


def strip(area: SearchArea, index: int, count: int) -> SearchArea:
    """Vehicle `index`'s strip of `count` equal strips cut across the area's longer side."""
    if count < 1:
        raise SearchPatternError(f"search partition count must be >= 1, got {count}")
    if not 0 <= index < count:
        raise SearchPatternError(f"search partition index {index} outside 0..{count - 1}")
    a = area
    if a.e_max_m - a.e_min_m >= a.n_max_m - a.n_min_m:
        w = (a.e_max_m - a.e_min_m) / count
        return SearchArea(a.n_min_m, a.n_max_m, a.e_min_m + index * w, a.e_min_m + (index + 1) * w)
    w = (a.n_max_m - a.n_min_m) / count
    return SearchArea(a.n_min_m + index * w, a.n_min_m + (index + 1) * w, a.e_min_m, a.e_max_m)


def lawnmower(area: SearchArea, strip_area: SearchArea, lane_spacing_m: float, start_ne_m: NE) -> list[NE]:
    """The waypoints (north, east) of a boustrophedon over strip_area, lanes along area's longer side."""
    if not (lane_spacing_m > 0 and math.isfinite(lane_spacing_m)):
        raise SearchPatternError(f"search lane_spacing_m must be a positive number, got {lane_spacing_m!r}")
    if not all(math.isfinite(x) for x in start_ne_m):
        raise SearchPatternError(f"search start_ne_m must be finite, got {start_ne_m!r}")
    s = strip_area
    lanes_along_n = area.e_max_m - area.e_min_m >= area.n_max_m - area.n_min_m
    # Lanes are lines of constant e (along n) when strips are cut across e, else lines of constant n.
    lo, hi = (s.e_min_m, s.e_max_m) if lanes_along_n else (s.n_min_m, s.n_max_m)
    a0, a1 = (s.n_min_m, s.n_max_m) if lanes_along_n else (s.e_min_m, s.e_max_m)
    lanes = max(1, math.ceil((hi - lo) / lane_spacing_m - 1e-9))
    step = (hi - lo) / lanes
    across = [lo + (j + 0.5) * step for j in range(lanes)]
    start_across, start_along = (start_ne_m[1], start_ne_m[0]) if lanes_along_n else start_ne_m
    if abs(start_across - across[-1]) < abs(start_across - across[0]):
        across.reverse()
    forward = abs(start_along - a0) <= abs(start_along - a1)
    points: list[NE] = []
    for x in across:
        ends = (a0, a1) if forward else (a1, a0)
        for y in ends:
            points.append((y, x) if lanes_along_n else (x, y))
        forward = not forward
    return points


def search_waypoints(
    area: SearchArea, index: int, count: int, lane_spacing_m: float, start_ne_m: NE
) -> list[NE]:
    """Vehicle `index` of `count`'s search: the lawnmower over its strip of the area."""
    return lawnmower(area, strip(area, index, count), lane_spacing_m, start_ne_m)


def roster_index(vehicle_id: int, roster: Sequence[int]) -> int:
    """The vehicle's position in the sorted roster (its strip); every daemon computes the same."""
    ids = sorted(set(roster))
    if vehicle_id not in ids:
        raise SearchPatternError(f"vehicle {vehicle_id} is not in the roster {ids}")
    return ids.index(vehicle_id)
