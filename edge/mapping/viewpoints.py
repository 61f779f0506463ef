"""Viewpoints from which the depth camera sees a frontier cluster (FUEL's viewpoint sampling).

A viewpoint at the frontier cluster itself is a poor one for a forward camera with a narrow vertical
field: at 3 m of flight height and +-29 deg the floor and the ceiling are in view only from 5.4 m away,
so the vehicle reached the cluster and saw little of it. Here each cluster gets candidate positions on
rings round its centroid (`radii_m` x `directions`, at the flight height, on known free cells at least
`clearance_m` from anything occupied) and, at each, yaws facing the centroid and `yaw_offsets_rad`
beside it. A candidate's gain is the number of the cluster's cells (a subsample of at most
`max_cells`, scaled back to the cluster's size) that the camera would see from it: in front of the
camera within its horizontal and vertical fields and its range, and on a line of sight that crosses
no occupied cell of the current map (unknown cells do not occlude: optimistic, as in FUEL). The best
candidate is the one of highest gain; among those within `keep_fraction` of it, the one nearest the
vehicle (travel cost), else the one nearest the centroid.

Bad input never raises: an empty cluster, a pose or a cell with NaN or inf, or a position outside the
grid give a gain of 0 and no viewpoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from edge.mapping.occupancy import FREE, OCCUPIED, FloatArray
from edge.mapping.scans import DepthCamera


@dataclass(frozen=True, slots=True)
class ViewpointParams:
    radii_m: tuple[float, ...] = (2.0, 4.0, 6.0)
    directions: int = 8
    yaw_offsets_rad: tuple[float, ...] = (0.0, math.radians(-25.0), math.radians(25.0))
    clearance_m: float = 1.2
    max_cells: int = 24
    keep_fraction: float = 0.8
    range_fraction: float = 0.95
    """Cells count as in range up to this fraction of the camera's max_m (its edge is noisy)."""


@dataclass(frozen=True, slots=True)
class Viewpoint:
    pos_ned_m: tuple[float, float, float]
    yaw_rad: float
    gain_cells: int


class GridGeometry:
    """The label grid's geometry and the known-free cells with clearance at one flight height."""

    def __init__(
        self,
        labels: NDArray[np.int8],
        lo_ned_m: FloatArray,
        grid_m: float,
        flight_z_ned_m: float,
        clearance_m: float,
    ) -> None:
        self.labels = labels
        self.lo = np.asarray(lo_ned_m, dtype=np.float64)
        self.grid_m = float(grid_m)
        self.shape = np.asarray(labels.shape, dtype=np.int64)
        self.flight_z = float(flight_z_ned_m)
        self.occupied = labels == OCCUPIED
        k = math.floor((flight_z_ned_m - self.lo[2]) / grid_m) if math.isfinite(flight_z_ned_m) else -1
        self.layer = k if 0 <= k < labels.shape[2] else None
        self.standable: NDArray[np.bool_] | None = None
        self._occupied_sat: NDArray[np.int32] | None = None
        if self.layer is not None:
            k0, k1 = max(0, self.layer - 1), min(labels.shape[2], self.layer + 2)
            occ = np.any(self.occupied[:, :, k0:k1], axis=2)
            r = max(0, math.ceil(clearance_m / grid_m))
            if r > 0 and occ.any():
                yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
                disk = (xx * xx + yy * yy) * grid_m * grid_m <= clearance_m**2 + 1e-9
                occ = ndimage.binary_dilation(occ, structure=disk)
            self.standable = (labels[:, :, self.layer] == FREE) & ~occ

    def occupied_in_boxes(self, lo: NDArray[np.int64], hi: NDArray[np.int64]) -> NDArray[np.int64]:
        """(M, 3) lo x (M, 3) hi (indices, hi exclusive, inside the grid) -> the occupied cells in each
        box (a summed-area table of the occupied cells, built on first use)."""
        if self._occupied_sat is None:
            sat = np.zeros(tuple(int(n) + 1 for n in self.shape), dtype=np.int32)
            sat[1:, 1:, 1:] = self.occupied.cumsum(0, dtype=np.int32).cumsum(1).cumsum(2)
            self._occupied_sat = sat
        return box_sums(self._occupied_sat, lo, hi)

    def can_stand(self, ne_m: FloatArray) -> NDArray[np.bool_]:
        """(N, 2) north/east -> known free with clearance at the flight height (False outside)."""
        out = np.zeros(ne_m.shape[0], dtype=bool)
        if self.standable is None or ne_m.shape[0] == 0:
            return out
        idx = np.floor((ne_m - self.lo[:2]) / self.grid_m)
        ok = np.all(np.isfinite(idx), axis=1)
        ok &= np.all(idx >= 0, axis=1) & np.all(idx < self.shape[:2], axis=1)
        ii = idx[ok].astype(np.int64)
        out[ok] = self.standable[ii[:, 0], ii[:, 1]]
        return out


def box_sums(sat: NDArray[np.int32], lo: NDArray[np.int64], hi: NDArray[np.int64]) -> NDArray[np.int64]:
    """Sums over boxes [lo, hi) ((M, 3) indices) from a summed-area table padded by one at the front:
    inclusion-exclusion over each box's eight corners."""
    total = np.zeros(lo.shape[0], dtype=np.int64)
    for corner in range(8):
        pick = [hi[:, a] if corner >> a & 1 else lo[:, a] for a in range(3)]
        sign = 1 if (3 - bin(corner).count("1")) % 2 == 0 else -1
        total += sign * sat[pick[0], pick[1], pick[2]]
    return total


def visible_cells(
    geom: GridGeometry,
    pos_ned_m: FloatArray,
    yaw_rad: float,
    cells_ned_m: FloatArray,
    camera: DepthCamera,
    params: ViewpointParams | None = None,
) -> NDArray[np.bool_]:
    """Which of the cells (N, 3) the camera at `pos_ned_m` with `yaw_rad` (level, pitched down by its
    mount) sees: in its fields of view, in range, no occupied cell on the line of sight. Bad input
    (NaN or inf in the pose, a malformed cell array): none seen."""
    p = params or ViewpointParams()
    cells = np.asarray(cells_ned_m, dtype=np.float64)
    if cells.ndim != 2 or cells.shape[1] != 3 or cells.shape[0] == 0:
        return np.zeros(cells.shape[0] if cells.ndim == 2 else 0, dtype=bool)
    pos = np.asarray(pos_ned_m, dtype=np.float64)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)) or not math.isfinite(yaw_rad):
        return np.zeros(cells.shape[0], dtype=bool)
    seen = _in_view(pos[None, :], np.array([yaw_rad]), cells, camera, p)
    out: NDArray[np.bool_] = (seen & _line_of_sight(geom, pos[None, :], cells, seen))[0]
    return out


def _in_view(
    pos: FloatArray, yaws: FloatArray, cells: FloatArray, camera: DepthCamera, p: ViewpointParams
) -> NDArray[np.bool_]:
    """(P, 3) positions with (P,) yaws x (N, 3) cells -> (P, N) in the camera's fields and range."""
    return _in_fields(cells[None, :, :] - pos[:, None, :], yaws[:, None], camera, p)


def _in_view_pairs(
    pos: FloatArray, yaws: FloatArray, cells: FloatArray, camera: DepthCamera, p: ViewpointParams
) -> NDArray[np.bool_]:
    """`_in_view` pair by pair: (M, 3) positions with (M,) yaws and (M, 3) cells -> (M,)."""
    return _in_fields(cells - pos, yaws, camera, p)


def _in_fields(d: FloatArray, yaws: FloatArray, camera: DepthCamera, p: ViewpointParams) -> NDArray[np.bool_]:
    """Offsets d (..., 3) from the camera to cells, seen with yaws broadcasting over d's leading axes ->
    whether each cell is in the camera's fields and range."""
    cy, sy = np.cos(yaws), np.sin(yaws)
    fwd_h = d[..., 0] * cy + d[..., 1] * sy
    right = -d[..., 0] * sy + d[..., 1] * cy
    down = d[..., 2]
    cp, sp = math.cos(camera.pitch_down_rad), math.sin(camera.pitch_down_rad)
    depth = fwd_h * cp + down * sp  # along the optical axis
    down_cam = -fwd_h * sp + down * cp
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = depth > 1e-6
        ok &= depth <= p.range_fraction * camera.max_m
        ok &= np.abs(right) <= depth * math.tan(camera.hfov_rad / 2.0)
        ok &= np.abs(down_cam) <= depth * math.tan(camera.vfov_rad / 2.0)
        ok &= np.all(np.isfinite(d), axis=-1)
    out: NDArray[np.bool_] = ok
    return out


def _line_of_sight(
    geom: GridGeometry, pos: FloatArray, cells: FloatArray, todo: NDArray[np.bool_] | None = None
) -> NDArray[np.bool_]:
    """(P, 3) x (N, 3) -> (P, N): no occupied grid cell strictly between (the last cell's worth of the
    segment, the target's own cell and its face, is left out). Only the pairs of `todo` are traced
    (the others read False)."""
    clear = np.zeros((pos.shape[0], cells.shape[0]), dtype=bool)
    pi, ci = np.nonzero(np.ones_like(clear) if todo is None else todo)
    if pi.size == 0:
        return clear
    clear[pi, ci] = _clear_pairs(geom, pos[pi], cells[ci])
    return clear


def _clear_pairs(geom: GridGeometry, a: FloatArray, b: FloatArray) -> NDArray[np.bool_]:
    """(M, 3) from x (M, 3) to -> (M,): `_line_of_sight` pair by pair (samples a cell apart from `a`)."""
    d = b - a
    length = np.linalg.norm(d, axis=1)
    good = np.isfinite(length) & np.all(np.isfinite(a), axis=1)
    step = geom.grid_m
    length = np.where(good, length, 0.0)
    counts = np.maximum(0, np.ceil((length - geom.grid_m) / step).astype(np.int64))
    pair = np.repeat(np.arange(a.shape[0]), counts)
    first = np.cumsum(counts) - counts
    k = np.arange(pair.size) - first[pair] + 1
    f = k * step / np.maximum(length[pair], 1e-9)
    pts = a[pair] + f[:, None] * d[pair]
    idx = np.floor((pts - geom.lo) / geom.grid_m).astype(np.int64)
    in_grid = np.all(idx >= 0, axis=1) & np.all(idx < geom.shape, axis=1)
    idx = idx[in_grid]
    hit = np.zeros(a.shape[0], dtype=bool)
    occ = geom.occupied[idx[:, 0], idx[:, 1], idx[:, 2]]
    hit[pair[in_grid][occ]] = True
    out: NDArray[np.bool_] = good & ~hit
    return out


@dataclass(frozen=True, slots=True)
class ScoredCandidates:
    """A cluster's standable candidates (`pos`, (P, 3)) with their best gain and yaw, its centroid, and
    its cell count before (`total`) and after (`sampled`) the subsample (`score_clusters`)."""

    pos: FloatArray
    gain: NDArray[np.int64]
    yaw: FloatArray
    centroid_ne: FloatArray
    total: int
    sampled: int


#: `score_clusters` works through the clusters in groups of at most this many (candidate, cell) pairs
#: (each pair's line of sight is some 10-20 samples: the temporaries of a group stay a few MB).
PAIRS_PER_GROUP: Final = 16384


@dataclass(slots=True)
class _Prepared:
    """One cluster's (subsampled) cells, centroid and ring of candidate places."""

    cells: FloatArray
    total: int
    centroid: FloatArray
    ne_all: FloatArray


def _prepare(geom: GridGeometry, cells_ned_m: FloatArray, p: ViewpointParams) -> _Prepared | None:
    cells = np.asarray(cells_ned_m, dtype=np.float64)
    if cells.ndim != 2 or cells.shape[1] != 3 or cells.shape[0] == 0 or geom.layer is None:
        return None
    cells = cells[np.all(np.isfinite(cells), axis=1)]
    if cells.shape[0] == 0:
        return None
    total = cells.shape[0]
    if total > p.max_cells:  # an even subsample, reproducible
        cells = cells[np.linspace(0, total - 1, p.max_cells).round().astype(np.int64)]
    centroid = cells.mean(axis=0)
    ne_all = np.vstack([centroid[None, :2] + _ring(p), centroid[None, :2]])
    return _Prepared(cells, total, centroid, ne_all)


def _ring(p: ViewpointParams) -> FloatArray:
    angles = np.arange(p.directions) * (2.0 * math.pi / max(1, p.directions))
    return np.array([(r * math.cos(a), r * math.sin(a)) for r in p.radii_m for a in angles])


def score_clusters(
    geom: GridGeometry,
    clusters: list[FloatArray],
    camera: DepthCamera,
    params: ViewpointParams | None = None,
) -> list[ScoredCandidates | None]:
    """Every standable candidate's best gain and yaw for each cluster (module docstring; no candidate
    where none can stand; None for bad input or no flight layer), all clusters at once: the rings'
    standing checks in one call, then, group by group (`PAIRS_PER_GROUP`), the fields of view of every
    (candidate, cell) pair for every yaw and the lines of sight of the pairs some yaw has in view (a
    pair no yaw sees adds no gain whatever its line of sight). The same values as one by one."""
    p = params or ViewpointParams()
    prepared = [_prepare(geom, c, p) for c in clusters]
    out: list[ScoredCandidates | None] = [None] * len(clusters)
    live = [i for i, q in enumerate(prepared) if q is not None]
    if not live:
        return out
    stands = geom.can_stand(np.concatenate([prepared[i].ne_all for i in live]))  # type: ignore[union-attr]
    offsets = np.asarray(p.yaw_offsets_rad or (0.0,), dtype=np.float64)
    group: list[tuple[int, _Prepared, NDArray[np.bool_]]] = []
    pairs = 0
    at = 0
    for i in live:
        q = prepared[i]
        assert q is not None
        stand = stands[at : at + q.ne_all.shape[0]]
        at += q.ne_all.shape[0]
        n_pairs = int(stand.sum()) * q.cells.shape[0]
        if group and pairs + n_pairs > PAIRS_PER_GROUP:
            _score_group(geom, group, camera, p, offsets, out)
            group, pairs = [], 0
        group.append((i, q, stand))
        pairs += n_pairs
    _score_group(geom, group, camera, p, offsets, out)
    return out


def _score_group(
    geom: GridGeometry,
    group: list[tuple[int, _Prepared, NDArray[np.bool_]]],
    camera: DepthCamera,
    p: ViewpointParams,
    offsets: FloatArray,
    out: list[ScoredCandidates | None],
) -> None:
    poss, facings, pair_pos, pair_cell, cells_all, n_pos = [], [], [], [], [], 0
    n_cells = 0
    for _, q, stand in group:
        ne = q.ne_all[stand]
        pos = np.column_stack([ne, np.full(ne.shape[0], geom.flight_z)])
        poss.append(pos)
        facings.append(np.arctan2(q.centroid[1] - pos[:, 1], q.centroid[0] - pos[:, 0]))
        n = q.cells.shape[0]
        pair_pos.append(np.repeat(np.arange(n_pos, n_pos + pos.shape[0]), n))
        pair_cell.append(np.tile(np.arange(n_cells, n_cells + n), pos.shape[0]))
        cells_all.append(q.cells)
        n_pos += pos.shape[0]
        n_cells += n
    pos_all = np.concatenate(poss)
    facing = np.concatenate(facings)
    pi, ci = np.concatenate(pair_pos), np.concatenate(pair_cell)
    a, b = pos_all[pi], np.concatenate(cells_all)[ci]
    dz = b[:, 2] - a[:, 2]
    h = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    half_v = 0.5 * camera.vfov_rad + abs(camera.pitch_down_rad)
    todo = (h <= p.range_fraction * camera.max_m) & (np.abs(dz) <= h * math.tan(min(half_v, 1.5)))
    views = [_in_view_pairs(a, (facing + off)[pi], b, camera, p) for off in offsets]
    trace = np.flatnonzero(todo & np.logical_or.reduce(views))
    sight = np.zeros(pi.size, dtype=bool)
    # a pair whose box of cells holds no occupied one is clear (every sample lies in that box); only
    # the others are traced
    lo_idx, hi_idx = (
        np.floor((a[trace] - geom.lo) / geom.grid_m),
        np.floor((b[trace] - geom.lo) / geom.grid_m),
    )
    lo_i = np.clip(np.minimum(lo_idx, hi_idx), 0, geom.shape).astype(np.int64)
    hi_i = np.clip(np.maximum(lo_idx, hi_idx) + 1, 0, geom.shape).astype(np.int64)
    empty = geom.occupied_in_boxes(lo_i, hi_i) == 0
    sight[trace[empty]] = np.all(np.isfinite(a[trace[empty]]), axis=1) & np.all(
        np.isfinite(b[trace[empty]]), axis=1
    )
    busy = trace[~empty]
    sight[busy] = _clear_pairs(geom, a[busy], b[busy])
    best_gain = np.zeros(n_pos, dtype=np.int64)
    best_yaw = facing.copy()
    for off, view in zip(offsets, views, strict=True):
        gain = np.bincount(pi[view & sight], minlength=n_pos).astype(np.int64)
        better = gain > best_gain
        best_gain = np.where(better, gain, best_gain)
        best_yaw = np.where(better, facing + off, best_yaw)
    at = 0
    for (i, q, _), pos in zip(group, poss, strict=True):
        k = slice(at, at + pos.shape[0])
        at += pos.shape[0]
        sampled = q.cells.shape[0] if pos.shape[0] else 0
        out[i] = ScoredCandidates(pos, best_gain[k], best_yaw[k], q.centroid[:2], q.total, sampled)


def select_viewpoint(
    scored: ScoredCandidates | None,
    params: ViewpointParams | None = None,
    vehicle_ned_m: FloatArray | None = None,
) -> Viewpoint | None:
    """Among the candidates within `keep_fraction` of the best gain, the one nearest the vehicle (else
    the centroid); None when none sees any of the cluster."""
    if scored is None or scored.gain.size == 0:
        return None
    p = params or ViewpointParams()
    top = int(scored.gain.max())
    if top <= 0:
        return None
    keep = np.flatnonzero(scored.gain >= p.keep_fraction * top)
    ref = scored.centroid_ne
    if vehicle_ned_m is not None:
        v = np.asarray(vehicle_ned_m, dtype=np.float64)
        if v.shape[0] >= 2 and np.all(np.isfinite(v[:2])):
            ref = v[:2]
    pos = scored.pos
    k = int(keep[np.argmin(np.linalg.norm(pos[keep, :2] - ref, axis=1))])
    yaw = (float(scored.yaw[k]) + math.pi) % (2.0 * math.pi) - math.pi
    scaled = round(int(scored.gain[k]) * scored.total / scored.sampled)
    return Viewpoint((float(pos[k, 0]), float(pos[k, 1]), float(pos[k, 2])), yaw, int(scaled))


def best_viewpoint(
    geom: GridGeometry,
    cells_ned_m: FloatArray,
    camera: DepthCamera,
    params: ViewpointParams | None = None,
    vehicle_ned_m: FloatArray | None = None,
) -> Viewpoint | None:
    """The candidate with the most of the cluster in view (module docstring), or None (no candidate
    sees any of it, or bad input)."""
    return select_viewpoint(score_clusters(geom, [cells_ned_m], camera, params)[0], params, vehicle_ned_m)
