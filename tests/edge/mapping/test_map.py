"""The occupancy map, its sensor batches, frontiers and the builder, through their public interfaces."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np
import pytest

from edge.core.types import ObstacleScan, RangeReading
from edge.mapping.builder import MapBuilder, MapWorker
from edge.mapping.frontiers import (
    LabelGrid,
    _nearest_neighbour_tour,
    _two_opt,
    find_frontiers,
    frontier_mask,
    order_frontiers,
)
from edge.mapping.occupancy import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MapConfig,
    MapError,
    MissionBox,
    OccupancyMap,
    ScanBatch,
    min_pool_bytes,
)
from edge.mapping.scans import DepthCamera, DepthFrame, Pose, ScanCounters, depth_batch, ray_batch

BOX = MissionBox((0.0, 0.0, -4.0), (20.0, 20.0, 0.0))


def _config(**kw: float) -> MapConfig:
    return MapConfig(box=BOX, **kw)  # type: ignore[arg-type]


def _wall_scan(pose: Pose, wall_n_m: float) -> ObstacleScan:
    """Nine rays over +-60 deg; the forward ones hit a wall at north = wall_n_m, the others see nothing
    (8.0: the sensor's max_m, as OBSTACLE_DISTANCE's max_distance + 1 decodes)."""
    angles = tuple(math.radians(a) for a in range(-60, 61, 15))
    dists: list[float | None] = []
    for a in angles:
        d = (wall_n_m - pose.pos_ned_m[0]) / math.cos(a)
        dists.append(d if d < 8.0 else 8.0)
    return ObstacleScan(t_ns=0, angles_rad=angles, distances_m=tuple(dists), max_m=8.0)


def test_rays_mark_the_wall_occupied_and_the_space_before_it_free() -> None:
    omap = OccupancyMap(_config())
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    counters = ScanCounters()
    batch = ray_batch(_wall_scan(pose, 10.0), None, pose, counters)
    assert omap.insert(batch)
    labels = omap.labels(np.array([[10.05, 10.05, -2.1], [7.0, 10.05, -2.1], [15.0, 10.0, -2.0]]))
    assert labels.tolist() == [OCCUPIED, FREE, UNKNOWN]
    assert counters.rays == 9 and counters.rays_invalid == 0


def test_the_rays_stay_level_when_the_airframe_pitches_and_the_downward_range_tilts() -> None:
    # pitched 10 deg nose down and rolled 5 deg (accelerating): the wall 5 m ahead is still at the
    # flight height, not 0.9 m below it; the downward range is a slant along the body's z
    pose = Pose((5.0, 10.0, -2.1), (math.radians(5.0), math.radians(-10.0), 0.0))
    scan = ObstacleScan(t_ns=0, angles_rad=(0.0, math.pi / 2), distances_m=(5.0, 8.0), max_m=8.0)
    down = RangeReading(t_ns=0, distance_m=2.0, min_m=0.2, max_m=4.0, source="mavlink")
    batch = ray_batch(scan, down, pose, ScanCounters())
    assert batch.hits[0] == pytest.approx([10.0, 10.0, -2.1])
    assert batch.misses[0] == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)  # east, level
    tilted = Pose(pose.pos_ned_m, pose.euler_rad).rotation() @ np.array([0.0, 0.0, 2.0])
    assert batch.hits[1] == pytest.approx(np.asarray(pose.pos_ned_m) + tilted)


def test_a_ray_with_no_return_clears_to_its_reach_and_marks_nothing() -> None:
    omap = OccupancyMap(_config())
    pose = Pose((2.0, 10.0, -2.1), (0.0, 0.0, math.pi / 2))  # facing east
    scan = ObstacleScan(t_ns=0, angles_rad=(0.0,), distances_m=(6.0,), max_m=6.0)  # at max_m: no return
    omap.insert(ray_batch(scan, None, pose, ScanCounters()))
    east = np.array([[2.05, 10.0 + d, -2.1] for d in (1.0, 5.0, 6.5, 7.0)])
    assert omap.labels(east).tolist() == [FREE, FREE, UNKNOWN, UNKNOWN]
    assert omap.refresh_stats().occupied_leaves == 0


def test_a_ray_or_a_depth_pixel_without_a_reading_clears_nothing() -> None:
    # A ray with no reading (None: OBSTACLE_DISTANCE below its min_distance) and a depth pixel of 0 (the
    # camera's "no data") say nothing about the space along them: before, both were cleared to the reach
    # and a 1 % pixel dropout carved free cells through the warehouse's shelves, which the planner flew
    pose = Pose((2.0, 10.0, -2.1), (0.0, 0.0, math.pi / 2))  # facing east
    counters = ScanCounters()
    scan = ObstacleScan(t_ns=0, angles_rad=(0.0,), distances_m=(None,), max_m=6.0)
    rays = ray_batch(scan, None, pose, counters)
    assert rays.size == 0 and counters.rays_invalid == 1
    camera = DepthCamera(width_px=8, height_px=6, max_m=6.0)
    frame = DepthFrame(0, 8, 6, np.zeros((6, 8), dtype=np.float32))
    pixels = depth_batch(frame, camera, pose, counters)
    assert pixels is not None and pixels.size == 0 and counters.depth_pixels_invalid == 0
    beyond = depth_batch(DepthFrame(0, 8, 6, np.full((6, 8), 6.0, np.float32)), camera, pose, counters)
    assert beyond is not None and beyond.misses.shape[0] == 48 and beyond.hits.shape[0] == 0
    omap = OccupancyMap(_config())
    omap.insert(rays)
    omap.insert(pixels)
    assert omap.labels(np.array([[2.05, 13.0, -2.1]])).tolist() == [UNKNOWN]


def test_bad_ray_distances_are_counted_and_left_out() -> None:
    pose = Pose((2.0, 2.0, -2.1), (0.0, 0.0, 0.0))
    scan = ObstacleScan(t_ns=0, angles_rad=(0.0, 0.1, 0.2), distances_m=(math.nan, -1.0, 3.0), max_m=8.0)
    counters = ScanCounters()
    batch = ray_batch(scan, RangeReading(0, math.inf, 0.2, 4.0, "mavlink"), pose, counters)
    assert counters.rays_invalid == 3 and batch.hits.shape == (1, 3) and batch.misses.shape == (0, 3)


def test_the_downward_range_marks_the_ground() -> None:
    omap = OccupancyMap(_config())
    pose = Pose((5.0, 5.0, -2.1), (0.0, 0.0, 0.0))
    down = RangeReading(t_ns=0, distance_m=2.0, min_m=0.2, max_m=4.0, source="mavlink")
    omap.insert(ray_batch(None, down, pose, ScanCounters()))
    assert omap.labels(np.array([[5.05, 5.05, -0.05], [5.05, 5.05, -1.0]])).tolist() == [OCCUPIED, FREE]


def _depth_of_wall(camera: DepthCamera, distance_m: float) -> np.ndarray:
    """A depth image of a wall facing a level, forward camera at `distance_m`: constant z-depth."""
    return np.full((camera.height_px, camera.width_px), distance_m, dtype=np.float32)


def test_a_depth_frame_maps_the_wall_in_front_of_the_camera() -> None:
    camera = DepthCamera(width_px=16, height_px=12, max_m=8.0)
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    frame = DepthFrame(0, 16, 12, _depth_of_wall(camera, 4.05))
    counters = ScanCounters()
    batch = depth_batch(frame, camera, pose, counters)
    assert batch is not None and batch.hits.shape[0] == 16 * 12
    np.testing.assert_allclose(batch.hits[:, 0], 9.05, atol=1e-9)  # every hit on the plane north = 9.05
    omap = OccupancyMap(_config())
    omap.insert(batch)
    assert (omap.labels(batch.hits) == OCCUPIED).all()
    assert omap.labels(np.array([[7.0, 10.05, -2.1]])).tolist() == [FREE]


def test_depth_frames_with_bad_pixels_or_the_wrong_size_are_counted_never_raised() -> None:
    camera = DepthCamera(width_px=8, height_px=6)
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    counters = ScanCounters()
    depth = _depth_of_wall(camera, 3.0)
    depth[0, 0], depth[1, 1], depth[2, 2] = np.nan, np.inf, -2.0
    batch = depth_batch(DepthFrame(0, 8, 6, depth), camera, pose, counters)
    assert batch is not None and counters.depth_pixels_invalid == 3 and batch.size == 8 * 6 - 3
    truncated = DepthFrame(0, 8, 6, depth.reshape(-1)[:40])
    assert depth_batch(truncated, camera, pose, counters) is None
    assert depth_batch(DepthFrame(0, 4, 6, depth[:, :4]), camera, pose, counters) is None
    assert counters.depth_frames == 3 and counters.depth_frames_dropped == 2


def test_frontiers_lie_between_the_known_and_the_unknown_and_order_by_strategy() -> None:
    labels = np.full((10, 10, 1), UNKNOWN, dtype=np.int8)
    labels[:4, :, 0] = FREE  # a free strip along the south; its northern edge faces unknown space
    mask = frontier_mask(labels)
    assert mask[3].all() and not mask[:3].any() and not mask[4:].any()
    box = MissionBox((0.0, 0.0, -1.0), (10.0, 10.0, 0.0))
    grid = LabelGrid(box, 1.0)
    grid.labels[:] = labels
    grid.labels[:4, 4, 0] = 1  # an occupied post splits the frontier row into two clusters
    fronts = find_frontiers(grid, min_cluster_cells=2, gain_radius_m=2.0)
    assert len(fronts) == 2 and all(f.viewpoint_ned_m[0] == 3.5 for f in fronts)
    here = np.array([3.5, 9.0, -0.5])
    nearest = order_frontiers(fronts, here, "nearest")
    assert nearest[0].viewpoint_ned_m[1] > 5.0
    assert {f.viewpoint_ned_m for f in order_frontiers(fronts, here, "tour")} == {
        f.viewpoint_ned_m for f in fronts
    }
    with pytest.raises(MapError, match="'spiral'"):
        order_frontiers(fronts, here, "spiral")


def _two_opt_by_whole_paths(tour: list[int], cost: np.ndarray, max_passes: int = 20) -> list[int]:
    """The 2-opt as first written: every candidate tour built and its whole path summed."""

    def path(t: list[int]) -> float:
        return float(sum(cost[a, b] for a, b in itertools.pairwise(t)))

    best, best_cost = list(tour), path(tour)
    for _ in range(max_passes):
        improved = False
        for i in range(1, len(best) - 1):
            for k in range(i + 1, len(best)):
                cand = best[:i] + best[i : k + 1][::-1] + best[k + 1 :]
                if path(cand) < best_cost - 1e-9:
                    best, best_cost, improved = cand, path(cand), True
        if not improved:
            break
    return best


def test_the_tours_2_opt_moves_as_the_whole_path_version_does() -> None:
    # The tour's 2-opt reads each reversal's change from prefix sums (the legs are not symmetric: a leg is
    # divided by the gain at its end); on random frontier fields it makes the same moves, in the same
    # order, as building and summing every candidate path.
    rng = np.random.default_rng(7)
    for trial in range(120):
        n = int(rng.integers(1, 22))
        points = rng.uniform(0.0, 40.0, (n + 1, 3))
        gains = rng.integers(1, 200, n + 1).astype(np.float64)
        gains[0] = 1.0
        cost = np.linalg.norm(points[:, None] - points[None], axis=-1) / np.power(gains, trial % 3 / 2)
        start = _nearest_neighbour_tour(cost)
        assert _two_opt(start, cost) == _two_opt_by_whole_paths(start, cost)


def test_the_builder_refreshes_only_where_rays_landed_and_misses_no_change() -> None:
    # The view re-reads the grid in two boxes, the level rays' thin slab and the rest (depth frustum,
    # downward range), not the box of the rays' reach round the origin: the grid must still equal a
    # full re-read of the map after every view, and the slab must stay thin.
    builder = MapBuilder(_config(), flight_band_ned_m=(-2.1, -2.1))
    camera = DepthCamera(width_px=16, height_px=12, max_m=6.0)
    angles = tuple(k * math.pi / 8 for k in range(-4, 5))
    full = LabelGrid(BOX, builder.grid.grid_m)
    rng = np.random.default_rng(2)
    for k in range(6):
        pose = Pose((4.0 + 1.8 * k, 6.0 + k, -2.1), (0.0, 0.05, 0.8 * k))
        dists = tuple(float(d) for d in rng.uniform(1.0, 12.0, len(angles)))
        scan = ObstacleScan(0, angles, tuple(min(d, 10.0) for d in dists), 10.0)
        down = RangeReading(0, 2.1, 0.2, 4.0, "mavlink")
        builder.insert(ray_batch(scan, down, pose, ScanCounters()))
        depth = rng.uniform(0.5, 7.0, (12, 16)).astype(np.float32)
        batch = depth_batch(DepthFrame(0, 16, 12, depth), camera, pose, ScanCounters())
        assert batch is not None
        builder.insert(batch)
        if k == 0:
            lo, hi = builder._flat_lo, builder._flat_hi
            assert lo is not None and hi is not None and hi[2] - lo[2] <= 4 * 0.2 + 1e-9  # +-2 cells
        if k % 2 == 1:
            view = builder.view(k)
            full.refresh(builder.map)
            assert np.array_equal(view.labels, full.labels)


def test_the_builder_finds_frontiers_where_scans_landed() -> None:
    builder = MapBuilder(_config(), flight_band_ned_m=(-3.0, -1.0))
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    camera = DepthCamera(width_px=32, height_px=24, max_m=6.0)
    frame = DepthFrame(0, 32, 24, np.full((24, 32), 6.0, dtype=np.float32))  # nothing within reach
    batch = depth_batch(frame, camera, pose, ScanCounters())
    assert batch is not None
    builder.insert(batch)
    view = builder.view(1_000_000_000, full_stats=True)
    assert view.frontiers and view.stats.free_leaves > 0 and view.stats.occupied_leaves == 0
    assert view.label_at(np.array([7.0, 10.0, -2.0])) == FREE
    assert view.label_at(np.array([-5.0, 0.0, 0.0])) == UNKNOWN  # outside the box
    assert all(-3.0 <= f.viewpoint_ned_m[2] <= -1.0 for f in view.frontiers)
    assert 0.0 < view.known_fraction() < 0.2 and view.cpu_s > 0.0


def test_the_worker_builds_off_the_callers_thread_and_drops_the_oldest_when_full() -> None:
    builder = MapBuilder(_config())
    worker = MapWorker(builder, view_period_s=0.05, queue_size=2)
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    for i in range(50):
        worker.submit(i, ray_batch(_wall_scan(pose, 10.0), None, pose, ScanCounters()))
    view = worker.close()
    assert worker.error is None and view is not None
    assert view.stats.occupied_leaves > 0
    assert worker.dropped + view.stats.inserted_batches == 50


def test_the_worker_publishes_no_view_and_takes_no_snapshot_before_its_first_batch() -> None:
    # A daemon slow to start (a tight CPU quota): the worker's view period passes several times before
    # the first scan. Before, it published a view, and the flight log got a snapshot, stamped t = 0.
    snapshots: list[int] = []
    worker = MapWorker(
        MapBuilder(_config()), view_period_s=0.02, on_publish=lambda _b, v: snapshots.append(v.t_ns)
    )
    time.sleep(0.15)
    assert worker.view() is None and snapshots == []
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    worker.submit(7_000_000_000, ray_batch(_wall_scan(pose, 10.0), None, pose, ScanCounters()))
    time.sleep(0.1)
    view = worker.close()
    assert view is not None and view.t_ns == 7_000_000_000
    assert snapshots and set(snapshots) == {7_000_000_000}


def test_a_worker_closed_before_any_batch_has_no_view() -> None:
    worker = MapWorker(MapBuilder(_config()), view_period_s=0.02)
    time.sleep(0.05)
    assert worker.close() is None and worker.error is None


def test_the_pool_compresses_then_refuses_and_says_so() -> None:
    box = MissionBox((0.0, 0.0, -2.0), (4.0, 4.0, 0.0))
    omap = OccupancyMap(MapConfig(box=box, resolution_m=0.1, pool_bytes=6 * min_pool_bytes(box, 0.1)))
    rng = np.random.default_rng(3)
    refused = False
    for _ in range(200):
        hits = rng.uniform((0.0, 0.0, -2.0), (4.0, 4.0, 0.0), size=(50, 3))
        refused |= not omap.insert(ScanBatch((2.0, 2.0, -1.0), hits, np.zeros((0, 3)), 8.0))
    assert refused and omap.stats.pool_full and 1 <= omap.stats.compressions < omap.stats.inserted_batches
    assert omap.stats.memory_bytes > 0 and any("pool full" in e for e in omap.stats.events)
    assert omap.labels(np.array([[2.0, 2.0, -1.0]])).shape == (1,)  # queries still answer


def test_a_pool_too_small_for_the_box_is_refused_at_load() -> None:
    with pytest.raises(MapError, match="pool_bytes = 1000: too small for the mission box"):
        MapConfig(box=BOX, pool_bytes=1000)
    with pytest.raises(MapError, match="mission box: N"):
        MissionBox((0.0, 0.0, 0.0), (0.0, 5.0, 1.0))


def test_a_map_file_round_trips_and_a_corrupted_one_is_refused(tmp_path: Path) -> None:
    omap = OccupancyMap(_config())
    pose = Pose((5.0, 10.0, -2.1), (0.0, 0.0, 0.0))
    omap.insert(ray_batch(_wall_scan(pose, 10.0), None, pose, ScanCounters()))
    path = tmp_path / "map.ot"
    omap.write(path)
    back = OccupancyMap.read(path, _config())
    probe = np.array([[10.05, 10.05, -2.1], [7.0, 10.05, -2.1], [15.0, 10.0, -2.0]])
    assert back.labels(probe).tolist() == omap.labels(probe).tolist()
    data = path.read_bytes()
    (tmp_path / "cut.ot").write_bytes(data[: len(data) - 7])
    with pytest.raises(MapError, match=r"cut\.ot: truncated or corrupted"):
        OccupancyMap.read(tmp_path / "cut.ot", _config())
    (tmp_path / "junk.ot").write_bytes(b"junk")
    with pytest.raises(MapError, match=r"junk\.ot: not an OctoMap \.ot file"):
        OccupancyMap.read(tmp_path / "junk.ot", _config())
    with pytest.raises(MapError, match=r"resolution 0\.2 m, the config says 0\.5 m"):
        OccupancyMap.read(path, _config(resolution_m=0.5))
    with pytest.raises(MapError, match="no such map file"):
        OccupancyMap.read(tmp_path / "missing.ot", _config())
    assert omap.to_bytes() == data
