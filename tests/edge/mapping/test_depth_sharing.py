"""The daemon's map thread with a depth camera and map sharing together: the diffs taken after depth
frames carry every cell the frames changed (a peer's fresh map learns them all, each with its label
but for cells told occupied and later free, which it fuses as evidence), read
from the cells along the frustum's rays in calls of at most `LABEL_CHUNK` cells (the bound on how long a
diff holds the interpreter lock at a time), not from the box of the rays."""

from __future__ import annotations

import math

import numpy as np

from edge.core.types import AttitudeReading
from edge.mapping.builder import MapBuilder, MapWorker
from edge.mapping.diffs import LABEL_CHUNK, DiffExchange, DiffGrid, MapDiff, batch_box, decode_runs, ray_cells
from edge.mapping.feed import MapFeed
from edge.mapping.occupancy import UNKNOWN, MapConfig, MissionBox, OccupancyMap
from edge.mapping.scans import DepthCamera, DepthFrame, Pose, ScanCounters, depth_batch

BOX = MissionBox((-6.0, -6.0, -4.0), (6.0, 6.0, 0.0))
RES = 0.2
S = 1_000_000_000
CAMERA = DepthCamera(width_px=32, height_px=24, max_m=6.0)
WALL_N_M = 4.0


def depth_frame(t_ns: int, pose: Pose, camera: DepthCamera = CAMERA) -> DepthFrame:
    """What `camera` sees at `pose` of a wall at north = 4 m and the ground (z = 0): depth along the
    optical axis, the camera's no-return value beyond its reach."""
    rot = pose.rotation() @ camera.camera_to_body()
    dirs = camera.pixel_rays_camera().reshape(-1, 3) @ rot.T  # the axis component is 1: depth scales them
    o = np.asarray(pose.pos_ned_m)
    with np.errstate(divide="ignore"):
        to_wall = np.where(dirs[:, 0] > 0, (WALL_N_M - o[0]) / dirs[:, 0], np.inf)
        to_ground = np.where(dirs[:, 2] > 0, -o[2] / dirs[:, 2], np.inf)
    depth = np.minimum(to_wall, to_ground)
    depth[depth >= camera.max_m] = camera.max_m + 1.0
    return DepthFrame(t_ns, camera.width_px, camera.height_px, depth.astype(np.float32))


def _poses() -> list[tuple[int, Pose]]:
    """3 s at 5 Hz: 2 m up, creeping north and turning 0.5 rad/s (the frusta overlap and sweep)."""
    out = []
    for k in range(15):
        t = k * 0.2
        out.append(
            (round(t * S), Pose((-1.0 + 0.2 * t, 0.5 * math.sin(t), -2.0), (0.0, 0.05, 0.5 * t - 0.7)))
        )
    return out


def _all_labels(omap: OccupancyMap, grid: DiffGrid) -> np.ndarray:
    return omap.labels(grid.centres_of(np.arange(grid.size)))


def test_diffs_after_depth_frames_teach_a_peer_every_cell_reading_the_rays_cells_in_chunks() -> None:
    config = MapConfig(box=BOX, resolution_m=RES, pool_bytes=8 << 20)
    builder = MapBuilder(config)
    exchange = DiffExchange(BOX, RES, 1.0)
    reads: list[int] = []  # the cells of each read of the map while a diff is taken
    labels, take = builder.map.labels, exchange.take
    in_diff = [False]

    def counted(points: np.ndarray) -> np.ndarray:
        if in_diff[0]:
            reads.append(len(points))
        return labels(points)

    def taking(omap: OccupancyMap) -> list[MapDiff]:
        in_diff[0] = True
        try:
            return take(omap)
        finally:
            in_diff[0] = False

    builder.map.labels = counted  # type: ignore[method-assign]
    exchange.take = taking  # type: ignore[method-assign]
    feed = MapFeed(MapWorker(builder, view_period_s=0.05, exchange=exchange), camera=CAMERA)
    for t_ns, pose in _poses():
        feed.on_depth(depth_frame(t_ns, pose))
        feed.step(t_ns, pose.pos_ned_m, AttitudeReading(t_ns, pose.euler_rad, (0.0, 0.0, 0.0)))
    feed.close()
    assert feed.runner.error is None and feed.runner.dropped == 0 and feed.counters.batches == 15
    messages = exchange.drain()
    assert exchange.stats().diffs == 2  # at 1 s and 2 s of the frames' clock
    messages += exchange.take(builder.map)  # what the last second changed
    builder.map.labels = labels  # type: ignore[method-assign]

    peer = MapBuilder(config)
    peer_exchange = DiffExchange(BOX, RES, 1.0)
    for m in messages:
        assert peer_exchange.fuse(m, peer) > 0
    grid = exchange.differ.grid
    own, learnt = _all_labels(builder.map, grid), _all_labels(peer.map, grid)
    known = own != UNKNOWN
    assert known.sum() > 5000 and (own == 1).sum() > 300  # the wall and the ground, and the free space
    assert np.array_equal(learnt != UNKNOWN, known)  # every cell the frames changed, and no other
    # with its label, but for a cell told occupied in one diff and free in a later one: the peer fuses
    # both as evidence, and one miss does not clear one hit (`edge.mapping.diffs`, how it is fused)
    told: dict[int, set[int]] = {}
    for m in messages:
        for cell, value in zip(*(a.tolist() for a in decode_runs(m)), strict=True):
            told.setdefault(cell, set()).add(value)
    for cell in np.flatnonzero(learnt != own).tolist():
        assert told[cell] == {0, 1}, cell
    assert (learnt != own).sum() < 0.05 * known.sum()

    # the bound on the interpreter lock: no read of more than LABEL_CHUNK cells; and the diffs read at
    # most the cells along the frames' rays (each frame's, summed), and fewer than the box of each diff's
    # frames' rays (what a diff of depth frames read before) would have been (diffs at 1 s, 2 s, the end)
    counters = ScanCounters()
    along = boxed = 0
    poses = _poses()
    for group in (poses[:6], poses[6:11], poses[11:]):
        lo = np.full(3, np.inf)
        hi = -lo
        for t_ns, pose in group:
            batch = depth_batch(depth_frame(t_ns, pose), CAMERA, pose, counters)
            assert batch is not None
            cells = ray_cells(batch, grid)
            assert cells is not None
            along += cells.size
            b_lo, b_hi = batch_box(batch)
            lo, hi = np.minimum(lo, b_lo - RES), np.maximum(hi, b_hi + RES)
        boxed += int(np.prod(grid.index_of(hi) - grid.index_of(lo) + 1))
    assert reads and max(reads) <= LABEL_CHUNK
    assert exchange.differ.cells_read == sum(reads) <= along
    assert exchange.differ.cells_read < 0.7 * boxed  # 48.5 k of 79 k here (the box clips the frusta)
