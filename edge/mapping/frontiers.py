"""Frontiers of the occupancy map, clustered, each with a viewpoint, and an order to visit them in.

The octree answers point queries; frontier search over it cell by cell is slow (71-95 ms for a 16 x 16 x 6
m box), so the map is mirrored into a dense label grid over the mission box (`LabelGrid`, int8 at
`grid_m`, usually twice the map's resolution), refreshed only where scans landed since the last refresh.
A grid cell takes the label of the map at its centre.

- Frontier cell: a free cell with at least one unknown 6-neighbour inside the box.
- Cluster: 26-connected frontier cells (`scipy.ndimage.label`); clusters smaller than `min_cluster_cells`
  are noise and left out, larger than `max_cluster_cells` are halved across their principal axis until
  they are not.
- Viewpoint: the cluster's cell nearest its centroid, lifted or lowered into the flight band.
- Gain: unknown cells within `gain_radius_m` of the viewpoint (a box sum over the unknown mask).
- With a depth camera given (and a flight band), the viewpoint is instead the one of
  `edge.mapping.viewpoints` that sees the most of the cluster (set back from it, with a yaw), and the
  gain is the cluster's cells in its view; a cluster no candidate sees keeps the cell viewpoint, gain 0.
- Order: `nearest` visits the viewpoint nearest the vehicle next; `tour` (the FUEL-like global tour)
  orders all viewpoints by a nearest-neighbour tour from the vehicle improved by 2-opt, and the cost of a
  leg is its length divided by the gain at its end, so big unexplored regions come first when near.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from edge.mapping.occupancy import (
    FREE,
    UNKNOWN,
    FloatArray,
    MapError,
    MissionBox,
    OccupancyMap,
    with_face_neighbours,
)
from edge.mapping.scans import DepthCamera
from edge.mapping.viewpoints import (
    GridGeometry,
    ScoredCandidates,
    ViewpointParams,
    score_clusters,
    select_viewpoint,
)


@dataclass(frozen=True, slots=True)
class Frontier:
    """One cluster of frontier cells."""

    cells: int
    centroid_ned_m: tuple[float, float, float]
    viewpoint_ned_m: tuple[float, float, float]
    gain_cells: int
    yaw_rad: float | None = None
    """The camera's heading at the viewpoint (with a camera's viewpoints, `edge.mapping.viewpoints`);
    None: any."""


class LabelGrid:
    """A dense int8 copy of the map's labels over the mission box at `grid_m`."""

    def __init__(self, box: MissionBox, grid_m: float) -> None:
        if not (math.isfinite(grid_m) and grid_m > 0.0):
            raise MapError(f"grid_m = {grid_m}: must be a positive distance")
        self.box = box
        self.grid_m = grid_m
        self.lo = np.asarray(box.min_ned_m, dtype=np.float64)
        self.shape = tuple(max(1, math.ceil(s / grid_m)) for s in box.size_m)
        self.labels: NDArray[np.int8] = np.full(self.shape, UNKNOWN, dtype=np.int8)

    def centres(self, lo_idx: NDArray[np.int64], hi_idx: NDArray[np.int64]) -> FloatArray:
        axes = [self.lo[k] + (np.arange(lo_idx[k], hi_idx[k]) + 0.5) * self.grid_m for k in range(3)]
        grid = np.meshgrid(*axes, indexing="ij")
        return np.stack(grid, axis=-1).reshape(-1, 3)

    def index_of(self, point: FloatArray) -> NDArray[np.int64]:
        idx = np.floor((np.asarray(point) - self.lo) / self.grid_m).astype(np.int64)
        clipped: NDArray[np.int64] = np.clip(idx, 0, np.asarray(self.shape) - 1)
        return clipped

    def refresh(
        self, omap: OccupancyMap, lo_ned_m: FloatArray | None = None, hi_ned_m: FloatArray | None = None
    ) -> int:
        """Re-read the map's labels in [lo, hi] (the whole box when not given); returns the cells read."""
        shape = np.asarray(self.shape, dtype=np.int64)
        lo = np.zeros(3, np.int64) if lo_ned_m is None else self.index_of(lo_ned_m)
        hi = shape if hi_ned_m is None else self.index_of(hi_ned_m) + 1
        if np.any(hi <= lo):
            return 0
        pts = self.centres(lo, hi)
        sub = omap.labels(pts).astype(np.int8).reshape(tuple(int(x) for x in hi - lo))
        self.labels[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = sub
        return int(pts.shape[0])

    def refresh_cells(self, omap: OccupancyMap, points: FloatArray) -> int:
        """Re-read the map's labels in the grid cells holding these (N, 3) points (a peer's diff: its
        cells, not their box, which spans the peer's whole sweep); returns the cells read."""
        if len(points) == 0:
            return 0
        idx = self.index_of(points).reshape(-1, 3)
        linear = np.unique(np.ravel_multi_index((idx[:, 0], idx[:, 1], idx[:, 2]), self.shape))
        cells = np.stack(np.unravel_index(linear, self.shape), axis=-1)
        self.labels.reshape(-1)[linear] = omap.labels(self.point_of(cells)).astype(np.int8)
        return int(linear.size)

    def point_of(self, idx: NDArray[np.int64]) -> FloatArray:
        out: FloatArray = self.lo + (idx.astype(np.float64) + 0.5) * self.grid_m
        return out


def frontier_mask(labels: NDArray[np.int8]) -> NDArray[np.bool_]:
    """Free cells with an unknown 6-neighbour inside the grid (a free cell is not unknown itself)."""
    mask: NDArray[np.bool_] = (labels == FREE) & with_face_neighbours(labels == UNKNOWN)
    return mask


def find_frontiers(
    grid: LabelGrid,
    *,
    min_cluster_cells: int = 8,
    max_cluster_cells: int = 200,
    gain_radius_m: float = 4.0,
    flight_band_ned_m: tuple[float, float] | None = None,
    camera: DepthCamera | None = None,
    viewpoint_params: ViewpointParams | None = None,
    vehicle_ned_m: FloatArray | None = None,
) -> list[Frontier]:
    """The frontier clusters of the grid, largest first (ties by position, so the order is reproducible).

    `flight_band_ned_m` = (z_top, z_bottom) clamps viewpoints into the heights the vehicle flies at.
    `camera` (with a band): camera viewpoints (module docstring), the one nearest `vehicle_ned_m` among
    the best (all clusters scored at once: `edge.mapping.viewpoints.score_clusters`).
    """
    mask = frontier_mask(grid.labels)
    labelled, count = ndimage.label(mask, structure=np.ones((3, 3, 3), dtype=bool))
    if count == 0:
        return []
    geom: GridGeometry | None = None
    vparams = viewpoint_params or ViewpointParams()
    if camera is not None and flight_band_ned_m is not None:
        z = 0.5 * (flight_band_ned_m[0] + flight_band_ned_m[1])
        geom = GridGeometry(grid.labels, grid.lo, grid.grid_m, z, vparams.clearance_m)
    gain_field: FloatArray | None = None  # with a camera, the gain is what it sees instead
    if geom is None:
        unknown = (grid.labels == UNKNOWN).astype(np.float32)
        r_cells = max(1, round(gain_radius_m / grid.grid_m))
        gain_field = (
            ndimage.uniform_filter(unknown, size=2 * r_cells + 1, mode="constant") * (2 * r_cells + 1) ** 3
        )
    parts: list[NDArray[np.int64]] = []
    for label, slc in enumerate(ndimage.find_objects(labelled), start=1):
        if slc is None:
            continue
        local = np.argwhere(labelled[slc] == label)
        if local.shape[0] < min_cluster_cells:
            continue
        parts.extend(_split(local + np.array([s.start for s in slc]), max_cluster_cells))
    scored: list[ScoredCandidates | None] = [None] * len(parts)
    if geom is not None and camera is not None:
        nears = _unknown_next_to_each(grid, parts)
        scored = score_clusters(geom, [grid.point_of(near) for near in nears], camera, vparams)
    frontiers: list[Frontier] = []
    for cells, sc in zip(parts, scored, strict=True):
        pts = grid.point_of(cells)
        centroid = pts.mean(axis=0)
        nearest = cells[int(np.argmin(np.linalg.norm(pts - centroid, axis=1)))]
        view = grid.point_of(nearest)
        if flight_band_ned_m is not None:
            view[2] = float(np.clip(view[2], flight_band_ned_m[0], flight_band_ned_m[1]))
        gain = 0 if gain_field is None else round(float(gain_field[tuple(nearest)]))
        yaw: float | None = None
        if geom is not None:
            vp = select_viewpoint(sc, vparams, vehicle_ned_m)
            if vp is None:
                gain = 0
            else:
                view, yaw, gain = np.asarray(vp.pos_ned_m), vp.yaw_rad, vp.gain_cells
        frontiers.append(
            Frontier(
                cells=int(cells.shape[0]),
                centroid_ned_m=_tuple3(centroid),
                viewpoint_ned_m=_tuple3(view),
                gain_cells=gain,
                yaw_rad=yaw,
            )
        )
    frontiers.sort(key=lambda f: (-f.cells, f.viewpoint_ned_m))
    return frontiers


_SIX = np.array([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], dtype=np.int64)


def _unknown_next_to_each(grid: LabelGrid, parts: list[NDArray[np.int64]]) -> list[NDArray[np.int64]]:
    """The unknown 6-neighbours of each cluster's cells (what seeing the frontier reveals), each once, in
    row order (np.unique(nb, axis=0)'s, cluster by cluster); a cluster's own cells when it has none. One
    unique over (cluster, linear index) keys for all clusters at once."""
    if not parts:
        return []
    shape = np.asarray(grid.shape)
    cells = np.concatenate(parts)
    owner = np.repeat(np.arange(len(parts)), [c.shape[0] for c in parts])
    nb = (cells[:, None, :] + _SIX[None, :, :]).reshape(-1, 3)
    who = np.repeat(owner, _SIX.shape[0])
    ok = np.all(nb >= 0, axis=1) & np.all(nb < shape, axis=1)
    nb, who = nb[ok], who[ok]
    unknown = grid.labels[nb[:, 0], nb[:, 1], nb[:, 2]] == UNKNOWN
    nb, who = nb[unknown], who[unknown]
    size = int(np.prod(shape))
    keys = np.unique(who * size + np.ravel_multi_index((nb[:, 0], nb[:, 1], nb[:, 2]), grid.shape))
    owners, linear = np.divmod(keys, size)
    found = np.stack(np.unravel_index(linear, grid.shape), axis=-1).astype(np.int64)
    bounds = np.searchsorted(owners, np.arange(len(parts) + 1))
    out = []
    for i, part in enumerate(parts):
        mine = found[bounds[i] : bounds[i + 1]]
        out.append(mine if mine.shape[0] else part)
    return out


def _split(cells: NDArray[np.int64], max_cells: int) -> list[NDArray[np.int64]]:
    """Halve a cluster across its principal axis until every part has at most `max_cells` (as FUEL
    splits large frontier clusters, so a viewpoint is near the cells it is for)."""
    if cells.shape[0] <= max_cells:
        return [cells]
    centred = cells - cells.mean(axis=0)
    _, _, vt = np.linalg.svd(centred.astype(np.float64), full_matrices=False)
    side = centred @ vt[0] <= 0.0
    if side.all() or not side.any():
        return [cells]
    return _split(cells[side], max_cells) + _split(cells[~side], max_cells)


def order_frontiers(
    frontiers: list[Frontier], from_ned_m: FloatArray, strategy: str = "tour", gain_exponent: float = 0.5
) -> list[Frontier]:
    """The order to visit frontiers in: `nearest` (the nearest first) or `tour` (see the module docstring;
    a leg costs its length over the gain at its end to `gain_exponent`: 0 is FUEL's tour, length only)."""
    if strategy not in ("nearest", "tour"):
        raise MapError(f"frontier order {strategy!r}: must be 'nearest' or 'tour'")
    if len(frontiers) <= 1:
        return list(frontiers)
    here = np.asarray(from_ned_m, dtype=np.float64)
    views = np.array([f.viewpoint_ned_m for f in frontiers])
    if strategy == "nearest":
        order = np.argsort(np.linalg.norm(views - here, axis=1), kind="stable")
        return [frontiers[int(i)] for i in order]
    gains = np.array([max(1, f.gain_cells) for f in frontiers], dtype=np.float64)
    points = np.vstack([here, views])
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    # leg cost: length / sqrt(gain at its end), so a big unknown region is worth a longer leg
    exponent = gain_exponent if math.isfinite(gain_exponent) and gain_exponent >= 0.0 else 0.5
    cost = dist / np.power(np.concatenate([[1.0], gains]), exponent)[None, :]
    tour = _nearest_neighbour_tour(cost)
    tour = _two_opt(tour, cost)
    return [frontiers[i - 1] for i in tour[1:]]


def _nearest_neighbour_tour(cost: FloatArray) -> list[int]:
    n = cost.shape[0]
    tour = [0]
    left = set(range(1, n))
    while left:
        last = tour[-1]
        nxt = min(left, key=lambda j: (cost[last, j], j))
        tour.append(nxt)
        left.remove(nxt)
    return tour


def _two_opt(tour: list[int], cost: FloatArray, max_passes: int = 20) -> list[int]:
    """2-opt on an open path that starts at tour[0] (the vehicle), which stays first.

    First improvement, in the order i = 1.., k = i + 1.. (the segment tour[i..k] reversed), scanning on
    after each move; passes until one improves nothing. The legs are not symmetric (a leg's cost is divided
    by the gain at its end), so a reversal changes the legs inside the segment too; every candidate's
    change is read from prefix sums of the forward and the backward legs, all (i, k) of a tour at once, so
    a move costs O(n^2) numpy work instead of O(n^3) Python (80 frontiers: 434 ms of a control tick
    before).

    delta(i, k) = c[t(i-1), t(k)] + B(i..k) + c[t(i), t(k+1)] - c[t(i-1), t(i)] - F(i..k) - c[t(k), t(k+1)]

    (F, B: the legs inside the segment forwards and backwards; the last two terms of each side absent
    when k is the last stop).
    """
    n = len(tour)
    if n < 3:
        return list(tour)
    m = cost.shape[0]
    padded = np.zeros((m + 1, m + 1))  # a leg to "after the last stop" (index m) costs nothing
    padded[:m, :m] = cost
    i_idx = np.arange(n)[:, None]
    k_idx = np.arange(n)[None, :]
    candidate = (i_idx >= 1) & (k_idx > i_idx)
    best = np.array(tour, dtype=np.int64)
    for _ in range(max_passes):
        improved = False
        start = 0  # the flat index (i * n + k) the scan has reached in this pass
        while True:
            t_next = np.append(best, m)  # t(k + 1), m past the end
            fwd = np.cumsum(np.concatenate([[0.0], cost[best[:-1], best[1:]]]))
            bwd = np.cumsum(np.concatenate([[0.0], cost[best[1:], best[:-1]]]))
            prev = best[np.maximum(i_idx - 1, 0)]
            old = (
                padded[prev, best[i_idx]] + (fwd[k_idx] - fwd[i_idx]) + padded[best[k_idx], t_next[k_idx + 1]]
            )
            new = (
                padded[prev, best[k_idx]] + (bwd[k_idx] - bwd[i_idx]) + padded[best[i_idx], t_next[k_idx + 1]]
            )
            better = np.flatnonzero((candidate & (new - old < -1e-9)).ravel()[start:])
            if better.size == 0:
                break
            flat = start + int(better[0])
            i, k = divmod(flat, n)
            best[i : k + 1] = best[i : k + 1][::-1].copy()
            improved = True
            start = flat + 1
        if not improved:
            break
    return [int(v) for v in best]


def _tuple3(v: FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
