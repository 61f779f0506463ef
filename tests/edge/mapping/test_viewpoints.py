"""Camera viewpoints of frontier clusters: what the depth camera would see from a candidate pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from edge.mapping import frontiers as fr
from edge.mapping import viewpoints as vp
from edge.mapping.frontiers import Frontier, LabelGrid, find_frontiers, order_frontiers
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, MissionBox
from edge.mapping.scans import DepthCamera
from edge.mapping.viewpoints import GridGeometry, best_viewpoint, visible_cells

G = 0.4
CAMERA = DepthCamera(hfov_rad=math.radians(87.0), vfov_rad=math.radians(58.0), max_m=8.0)
Z = -3.0  # the flight height, NED
LO = np.array([0.0, 0.0, -6.0])  # the grid's corner: z spans -6 .. 0


def _room() -> np.ndarray:
    """20 x 20 x 6 m of known free space (0.4 m cells, z from -6 to 0)."""
    return np.full((50, 50, 15), FREE, dtype=np.int8)


def _geom_room(labels: np.ndarray) -> GridGeometry:
    return GridGeometry(labels, LO, G, Z, clearance_m=0.8)


def _cluster(n: float, e: float, z: float = Z) -> np.ndarray:
    """A small patch of cells round (n, e, z), 0.4 m apart."""
    return np.array(
        [(n + a * G, e + b * G, z + c * G) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    )


def test_a_cluster_in_the_frustum_is_seen_and_one_behind_a_wall_is_not() -> None:
    labels = _room()
    geom = _geom_room(labels)
    pos = np.array([2.0, 10.0, Z])
    cells = _cluster(8.0, 10.0)  # 6 m north, dead ahead at yaw 0
    assert visible_cells(geom, pos, 0.0, cells, CAMERA).all()
    assert not visible_cells(geom, pos, math.pi, cells, CAMERA).any()  # looking away
    walled = labels.copy()
    walled[12, :, :] = OCCUPIED  # a wall across at n = 4.8-5.2 m
    assert not visible_cells(_geom_room(walled), pos, 0.0, cells, CAMERA).any()
    far = _cluster(12.0, 10.0)  # 10 m: beyond the camera's 8 m
    assert not visible_cells(geom, pos, 0.0, far, CAMERA).any()
    floor_near = _cluster(3.0, 10.0, -0.4)  # 1 m ahead, 2.6 m below: out of the +-29 deg field
    assert not visible_cells(geom, pos, 0.0, floor_near, CAMERA).any()


def test_the_best_viewpoint_faces_the_cluster_and_a_cluster_walled_in_gets_none() -> None:
    labels = _room()
    cells = _cluster(10.0, 10.0, -0.6)  # on the floor: seen only from far enough away
    vp = best_viewpoint(_geom_room(labels), cells, CAMERA, vehicle_ned_m=np.array([2.0, 10.0, Z]))
    assert vp is not None and vp.gain_cells == cells.shape[0]
    d = math.dist(vp.pos_ned_m[:2], (10.0, 10.0))
    assert d >= 2.4 / math.tan(math.radians(29.0)) - 0.5  # set back to where the floor is in view
    facing = math.atan2(10.0 - vp.pos_ned_m[1], 10.0 - vp.pos_ned_m[0])
    assert abs((vp.yaw_rad - facing + math.pi) % (2 * math.pi) - math.pi) <= math.radians(26.0)
    assert vp.pos_ned_m[2] == Z
    boxed = labels.copy()
    boxed[22:29, 22:29, :] = OCCUPIED  # a closed box round the cluster, 1.2 m thick walls
    boxed[23:28, 23:28, :] = UNKNOWN
    assert best_viewpoint(_geom_room(boxed), _cluster(10.2, 10.2), CAMERA) is None


def test_bad_inputs_get_no_gain_and_never_raise() -> None:
    geom = _geom_room(_room())
    cells = _cluster(8.0, 10.0)
    assert best_viewpoint(geom, np.zeros((0, 3)), CAMERA) is None  # an empty cluster
    assert best_viewpoint(geom, np.zeros((4, 2)), CAMERA) is None  # malformed
    assert best_viewpoint(geom, np.full((3, 3), np.nan), CAMERA) is None
    nan_pose = np.array([np.nan, 10.0, Z])
    assert not visible_cells(geom, nan_pose, 0.0, cells, CAMERA).any()
    assert not visible_cells(geom, np.array([2.0, 10.0, Z]), math.nan, cells, CAMERA).any()
    assert not visible_cells(geom, np.array([2.0, math.inf, Z]), 0.0, cells, CAMERA).any()
    assert visible_cells(geom, np.array([2.0, 10.0, Z]), 0.0, np.zeros((0, 3)), CAMERA).shape == (0,)
    with_nan = np.vstack([cells, [[np.nan, 1.0, Z]]])
    seen = visible_cells(geom, np.array([2.0, 10.0, Z]), 0.0, with_nan, CAMERA)
    assert seen[:-1].all() and not seen[-1]
    # a vehicle position of NaN: the viewpoint is still chosen (nearest the cluster instead)
    assert best_viewpoint(geom, cells, CAMERA, vehicle_ned_m=np.array([np.nan, 0.0, 0.0])) is not None
    # a flight height outside the grid: no viewpoint anywhere
    outside = GridGeometry(_room(), LO, G, 5.0, clearance_m=0.8)
    assert best_viewpoint(outside, cells, CAMERA) is None
    assert GridGeometry(_room(), LO, G, math.nan, clearance_m=0.8).layer is None


def test_frontiers_with_a_camera_get_a_set_back_viewpoint_and_a_yaw() -> None:
    box = MissionBox((0.0, 0.0, -6.0), (20.0, 20.0, 0.0))
    grid = LabelGrid(box, G)
    grid.labels[:] = UNKNOWN
    grid.labels[:25, :, :] = FREE  # the south half known free; its north face is a frontier wall
    plain = find_frontiers(grid, flight_band_ned_m=(Z, Z))
    seen = find_frontiers(
        grid, flight_band_ned_m=(Z, Z), camera=CAMERA, vehicle_ned_m=np.array([2.0, 10.0, Z])
    )
    assert len(plain) == len(seen) > 0
    assert all(f.yaw_rad is None for f in plain)
    with_yaw = [f for f in seen if f.yaw_rad is not None]
    assert with_yaw and all(f.gain_cells > 0 for f in with_yaw)
    for f in with_yaw:  # behind the frontier (south of n = 10), facing north-ish
        assert f.viewpoint_ned_m[0] < 10.0 and f.viewpoint_ned_m[2] == Z
        assert f.yaw_rad is not None and abs(f.yaw_rad) < math.radians(90.0)


def test_the_tours_gain_exponent_trades_length_for_gain_and_a_bad_one_falls_back() -> None:
    here = np.array([0.0, 0.0, Z])
    small_near = Frontier(10, (0.0, 3.0, Z), (0.0, 3.0, Z), 4)
    big_beyond = Frontier(10, (0.0, 6.0, Z), (0.0, 6.0, Z), 400)
    small_west = Frontier(10, (0.0, -4.0, Z), (0.0, -4.0, Z), 4)
    fronts = [small_near, big_beyond, small_west]
    # length over sqrt(gain): the big one first, past the small one on the way (0.3 + 1.5 + 3.5)
    assert order_frontiers(fronts, here, "tour", 0.5) == [big_beyond, small_near, small_west]
    # length only (FUEL's tour): in the order they lie, 3 + 3 + 10 m
    assert order_frontiers(fronts, here, "tour", 0.0) == [small_near, big_beyond, small_west]
    for bad in (math.nan, -1.0, math.inf):  # the default's order, no error
        assert order_frontiers(fronts, here, "tour", bad) == [big_beyond, small_near, small_west]


def _random_map(seed: int) -> LabelGrid:
    """A 20 x 20 x 6 m grid: known free, unknown blobs (frontiers round them), occupied pillars and
    slabs (lines of sight blocked, candidates without room to stand)."""
    rng = np.random.default_rng(seed)
    grid = LabelGrid(MissionBox((0.0, 0.0, -6.0), (20.0, 20.0, 0.0)), G)
    grid.labels[:] = FREE
    for _ in range(12):
        lo = rng.integers(0, [45, 45, 12])
        grid.labels[tuple(slice(a, a + s) for a, s in zip(lo, rng.integers(3, [12, 12, 8]), strict=True))] = (
            UNKNOWN
        )
    for _ in range(10):
        lo = rng.integers(0, [48, 48, 0], endpoint=True)
        size = rng.integers(1, [4, 4, 15], endpoint=True)
        grid.labels[tuple(slice(a, a + s) for a, s in zip(lo, size, strict=True))] = OCCUPIED
    return grid


def _score_alone(
    geom: GridGeometry, cells_ned_m: np.ndarray, camera: DepthCamera
) -> vp.ScoredCandidates | None:
    """The reference `score_clusters` is held to: one cluster, every candidate against every cell in
    dense (candidate, cell) arrays, every line of sight in range traced."""
    p = vp.ViewpointParams()
    q = vp._prepare(geom, cells_ned_m, p)
    if q is None:
        return None
    cells, total, centroid, ne_all = q.cells, q.total, q.centroid, q.ne_all
    ne = ne_all[geom.can_stand(ne_all)]
    if ne.shape[0] == 0:  # nowhere to stand: no candidate
        return vp.ScoredCandidates(
            np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0), centroid[:2], total, 0
        )
    pos = np.column_stack([ne, np.full(ne.shape[0], geom.flight_z)])
    facing = np.arctan2(centroid[1] - pos[:, 1], centroid[0] - pos[:, 0])
    offsets = np.asarray(p.yaw_offsets_rad or (0.0,), dtype=np.float64)
    dz = cells[None, :, 2] - pos[:, None, 2]
    h = np.hypot(cells[None, :, 0] - pos[:, None, 0], cells[None, :, 1] - pos[:, None, 1])
    half_v = 0.5 * camera.vfov_rad + abs(camera.pitch_down_rad)
    todo = (h <= p.range_fraction * camera.max_m) & (np.abs(dz) <= h * math.tan(min(half_v, 1.5)))
    sight = vp._line_of_sight(geom, pos, cells, todo)
    best_gain = np.zeros(pos.shape[0], dtype=np.int64)
    best_yaw = facing.copy()
    for off in offsets:
        yaws = facing + off
        gain = (vp._in_view(pos, yaws, cells, camera, p) & sight).sum(axis=1)
        better = gain > best_gain
        best_gain = np.where(better, gain, best_gain)
        best_yaw = np.where(better, yaws, best_yaw)
    return vp.ScoredCandidates(pos, best_gain, best_yaw, centroid[:2], total, cells.shape[0])


def test_all_clusters_scored_at_once_equal_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """find_frontiers scores every cluster in one batch (score_clusters, fields of view first, box-free
    lines of sight untraced): the same viewpoints, yaws and gains, bit for bit, as scoring each cluster
    alone densely (_score_alone), and the unknown neighbours found at once as cluster by cluster with
    np.unique(axis=0)."""
    for seed, group in ((1, vp.PAIRS_PER_GROUP), (2, 500), (3, 1)):  # one group, a few, one a cluster
        monkeypatch.setattr(vp, "PAIRS_PER_GROUP", group)
        grid = _random_map(seed)
        here = np.array([10.0, 10.0, Z])
        fronts = find_frontiers(grid, flight_band_ned_m=(Z, Z), camera=CAMERA, vehicle_ned_m=here)
        assert len(fronts) > 10 and sum(f.yaw_rad is not None for f in fronts) > 5
        geom = GridGeometry(grid.labels, grid.lo, grid.grid_m, Z, vp.ViewpointParams().clearance_m)
        mask = fr.frontier_mask(grid.labels)
        labelled, _ = ndimage.label(mask, structure=np.ones((3, 3, 3), dtype=bool))
        parts = [
            part
            for label, slc in enumerate(ndimage.find_objects(labelled), start=1)
            if slc is not None and np.sum(labelled[slc] == label) >= 8
            for part in fr._split(np.argwhere(labelled[slc] == label) + np.array([s.start for s in slc]), 200)
        ]
        nears = fr._unknown_next_to_each(grid, parts)
        clusters = [grid.point_of(n) for n in nears]
        clusters.append(np.full((4, 3), np.nan))  # bad input among them: None, the others unchanged
        batch = vp.score_clusters(geom, clusters, CAMERA)
        assert batch[-1] is None
        for cells, near, got, cl in zip(parts, nears, batch, clusters, strict=False):
            nb = (cells[:, None, :] + fr._SIX[None, :, :]).reshape(-1, 3)
            nb = nb[np.all(nb >= 0, axis=1) & np.all(nb < np.asarray(grid.shape), axis=1)]
            nb = nb[grid.labels[nb[:, 0], nb[:, 1], nb[:, 2]] == UNKNOWN]
            assert np.array_equal(near, np.unique(nb, axis=0) if nb.shape[0] else cells)
            alone = _score_alone(geom, cl, CAMERA)
            assert got is not None and alone is not None
            for name in ("pos", "gain", "yaw", "centroid_ne"):
                assert np.array_equal(getattr(got, name), getattr(alone, name)), name
            assert (got.total, got.sampled) == (alone.total, alone.sampled)
        expected = [
            (int(c.shape[0]), vp.select_viewpoint(_score_alone(geom, cl, CAMERA), vehicle_ned_m=here))
            for c, cl in zip(parts, clusters, strict=False)
        ]
        seen = {
            (f.cells, f.viewpoint_ned_m, f.yaw_rad, f.gain_cells) for f in fronts if f.yaw_rad is not None
        }
        want = {(n, v.pos_ned_m, v.yaw_rad, v.gain_cells) for n, v in expected if v is not None}
        assert seen == want
