"""Paths through the map at one flight height: A* on the map view's grid, and a look-ahead point on it.

The plane is the grid's horizontal layer band that a vehicle at the flight height sweeps (its height +-
`half_height_m`). A cell is blocked when any cell of that band above it is occupied, dilated by the
clearance (the vehicle's radius and a margin). Unknown cells may be crossed (the sensors look ahead of
the vehicle and the path is planned again every second) at `unknown_cost` times the length, so known
free space is preferred. 8-connected moves; the heuristic is the octile distance, admissible for these
costs since every cost factor is >= 1.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from edge.mapping.builder import MapView
from edge.mapping.occupancy import OCCUPIED, UNKNOWN, MapError

_MOVES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


@dataclass(frozen=True, slots=True)
class PlanParams:
    clearance_m: float = 0.6
    half_height_m: float = 0.4
    unknown_cost: float = 1.5
    max_expansions: int = 60_000
    unknown_near_occupied_m: float = 0.0
    """Unknown cells within this of an occupied one are blocked as if occupied (before the clearance):
    the unseen rest of an obstacle whose face was seen, such as a shelf's end round which a path would
    cut the corner; 0: unknown cells are never blocked."""

    def __post_init__(self) -> None:
        if not (
            self.clearance_m >= 0.0
            and self.half_height_m >= 0.0
            and self.unknown_cost >= 1.0
            and self.unknown_near_occupied_m >= 0.0
        ):
            raise MapError(
                f"plan params: clearance_m {self.clearance_m} >= 0, half_height_m {self.half_height_m} >= 0, "
                f"unknown_cost {self.unknown_cost} >= 1, unknown_near_occupied_m "
                f"{self.unknown_near_occupied_m} >= 0 expected"
            )


@dataclass(frozen=True, slots=True)
class FlightPlane:
    """The blocked and unknown masks of one flight height, in the view's (north, east) cells."""

    blocked: NDArray[np.bool_]
    unknown: NDArray[np.bool_]
    lo_ne_m: tuple[float, float]
    cell_m: float

    def cell(self, ne_m: tuple[float, float]) -> tuple[int, int] | None:
        i = math.floor((ne_m[0] - self.lo_ne_m[0]) / self.cell_m)
        j = math.floor((ne_m[1] - self.lo_ne_m[1]) / self.cell_m)
        if 0 <= i < self.blocked.shape[0] and 0 <= j < self.blocked.shape[1]:
            return (i, j)
        return None

    def centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        return (
            self.lo_ne_m[0] + (cell[0] + 0.5) * self.cell_m,
            self.lo_ne_m[1] + (cell[1] + 0.5) * self.cell_m,
        )

    def is_blocked(self, ne_m: tuple[float, float]) -> bool:
        c = self.cell(ne_m)
        return c is None or bool(self.blocked[c])

    def nearest_free(self, ne_m: tuple[float, float], radius_m: float) -> tuple[float, float] | None:
        """The centre of the unblocked cell nearest `ne_m` within `radius_m` (the point itself when it is
        free), or None."""
        if not self.is_blocked(ne_m):
            return ne_m
        r = math.ceil(radius_m / self.cell_m)
        c = self.cell(ne_m)
        if c is None:
            return None
        i0, i1 = max(0, c[0] - r), min(self.blocked.shape[0], c[0] + r + 1)
        j0, j1 = max(0, c[1] - r), min(self.blocked.shape[1], c[1] + r + 1)
        free = np.argwhere(~self.blocked[i0:i1, j0:j1]) + np.array([i0, j0])
        if free.shape[0] == 0:
            return None
        centres = np.asarray(self.lo_ne_m) + (free + 0.5) * self.cell_m
        d = np.linalg.norm(centres - np.asarray(ne_m), axis=1)
        k = int(np.argmin(d))
        if d[k] > radius_m:
            return None
        return (float(centres[k, 0]), float(centres[k, 1]))

    def line_clear(self, a_ne_m: tuple[float, float], b_ne_m: tuple[float, float]) -> bool:
        """No blocked cell on the segment (sampled at a quarter cell)."""
        length = math.hypot(b_ne_m[0] - a_ne_m[0], b_ne_m[1] - a_ne_m[1])
        steps = max(1, math.ceil(length / (0.25 * self.cell_m)))
        for k in range(steps + 1):
            f = k / steps
            p = (a_ne_m[0] + f * (b_ne_m[0] - a_ne_m[0]), a_ne_m[1] + f * (b_ne_m[1] - a_ne_m[1]))
            if self.is_blocked(p):
                return False
        return True


def flight_plane(view: MapView, down_m: float, params: PlanParams) -> FlightPlane:
    labels = view.labels
    g = view.grid_m
    z0 = view.grid_lo_ned_m[2]
    k_lo = max(0, math.floor((down_m - params.half_height_m - z0) / g))
    k_hi = min(labels.shape[2], math.floor((down_m + params.half_height_m - z0) / g) + 1)
    if k_hi <= k_lo:
        raise MapError(f"flight height {-down_m:g} m is outside the map's box")
    band = labels[:, :, k_lo:k_hi]
    occupied = np.any(band == OCCUPIED, axis=2)
    unknown = np.all(band == UNKNOWN, axis=2)
    if params.unknown_near_occupied_m > 0.0 and occupied.any():
        near = ndimage.binary_dilation(occupied, structure=_disk(params.unknown_near_occupied_m, g))
        occupied = occupied | (near & unknown)
    if params.clearance_m > 0.0:
        occupied = ndimage.binary_dilation(occupied, structure=_disk(params.clearance_m, g))
    return FlightPlane(
        blocked=occupied,
        unknown=unknown,
        lo_ne_m=(view.grid_lo_ned_m[0], view.grid_lo_ned_m[1]),
        cell_m=g,
    )


def _disk(radius_m: float, cell_m: float) -> NDArray[np.bool_]:
    """The cells within `radius_m` of a cell's centre (a dilation's structure)."""
    r = math.ceil(radius_m / cell_m)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    out: NDArray[np.bool_] = (xx * xx + yy * yy) * cell_m * cell_m <= radius_m**2 + 1e-9
    return out


def plan_path(
    plane: FlightPlane, start_ne_m: tuple[float, float], goal_ne_m: tuple[float, float], params: PlanParams
) -> list[tuple[float, float]] | None:
    """A* from start to goal; the path's cell centres (start and goal themselves at its ends), or None.

    A start inside a blocked cell (the clearance grew round the vehicle) may leave it by the cheapest way
    out: blocked cells cost 20x until the first free one."""
    start = plane.cell(start_ne_m)
    goal = plane.cell(goal_ne_m)
    if start is None or goal is None or plane.blocked[goal]:
        return None
    escaping = bool(plane.blocked[start])
    open_heap: list[tuple[float, float, tuple[int, int]]] = [(0.0, 0.0, start)]
    came: dict[tuple[int, int], tuple[int, int]] = {}
    best: dict[tuple[int, int], float] = {start: 0.0}
    shape = plane.blocked.shape
    expansions = 0
    while open_heap:
        _, g_cost, cell = heapq.heappop(open_heap)
        if cell == goal:
            return _walk_back(plane, came, cell, start_ne_m, goal_ne_m)
        if g_cost > best.get(cell, math.inf):
            continue
        expansions += 1
        if expansions > params.max_expansions:
            return None
        for di, dj in _MOVES:
            nxt = (cell[0] + di, cell[1] + dj)
            if not (0 <= nxt[0] < shape[0] and 0 <= nxt[1] < shape[1]):
                continue
            step = math.sqrt(2.0) if di and dj else 1.0
            if plane.blocked[nxt]:
                if not (escaping and plane.blocked[cell]):
                    continue
                step *= 20.0
            elif plane.unknown[nxt]:
                step *= params.unknown_cost
            cost = g_cost + step
            if cost < best.get(nxt, math.inf):
                best[nxt] = cost
                came[nxt] = cell
                dx, dy = abs(goal[0] - nxt[0]), abs(goal[1] - nxt[1])
                h = (dx + dy) + (math.sqrt(2.0) - 2.0) * min(dx, dy)
                heapq.heappush(open_heap, (cost + h, cost, nxt))
    return None


def _walk_back(
    plane: FlightPlane,
    came: dict[tuple[int, int], tuple[int, int]],
    cell: tuple[int, int],
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
) -> list[tuple[float, float]]:
    cells = [cell]
    while cells[-1] in came:
        cells.append(came[cells[-1]])
    cells.reverse()
    points = [plane.centre(c) for c in cells[1:-1]]
    return [start_ne_m, *points, goal_ne_m]


def path_length_m(path: list[tuple[float, float]]) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path))


def look_ahead(
    plane: FlightPlane, path: list[tuple[float, float]], here_ne_m: tuple[float, float], reach_m: float
) -> tuple[float, float]:
    """The furthest path point within `reach_m` of here that a straight, unblocked line reaches."""
    nearest = min(
        range(len(path)), key=lambda k: math.hypot(path[k][0] - here_ne_m[0], path[k][1] - here_ne_m[1])
    )
    target = path[min(nearest + 1, len(path) - 1)]  # the next cell: A* moves between neighbours
    for k in range(nearest + 2, len(path)):
        p = path[k]
        if math.hypot(p[0] - here_ne_m[0], p[1] - here_ne_m[1]) > reach_m:
            break
        if plane.line_clear(here_ne_m, p):
            target = p
    return target
