"""The "map" benchmark: the occupancy map's CPU share in the daemon, against the aim of 10 % of one core.

What runs is the daemon's own map path: `edge.mapping.feed.start_map_feed(..., threaded=True)` (the
`MapWorker` thread: one batched insert per scan and per depth frame, a `MapView` with the label grid and
the frontiers every `view_period_s`, a `.ot` snapshot every `snapshot_period_s`), fed in REAL TIME by the
main thread at the daemon's sensor rates: nine rays over +-60 deg and the downward range at 10 Hz, a
64 x 48 depth frame at 5 Hz (rendered by `hil.sim.depth.DepthRenderer`, seeded noise) along a lap of the
warehouse at 3 m height and 1.5 m/s (a rounded rectangle 4 m inside the walls, yawing along the path).
The sensor rendering is the bench's work, not the daemon's, and is done ahead of time so the main
thread only submits. Measured: the map thread's CPU time (`MapView.cpu_s`, thread CPU clock) over the
flight's wall time, the batches its queue dropped, the pool use at the end.
"""

from __future__ import annotations

import math
import os
import time
from typing import TYPE_CHECKING

import numpy as np

from edge.core.types import AttitudeReading, ObstacleScan, RangeReading
from edge.mapping.config import DepthCameraConfig, MappingConfig
from edge.mapping.feed import start_map_feed
from edge.mapping.scans import Pose
from hil.sim.depth import DepthNoise, DepthRenderer
from hil.sim.world import builtin_world

if TYPE_CHECKING:
    from hil.benchmarks import Row

NS = 1_000_000_000
RAYS_RAD = tuple(math.radians(a) for a in range(-60, 61, 15))
HEIGHT_M = 3.0
SPEED_MPS = 1.5


def _lap(t_s: float, n0: float, e0: float, n1: float, e1: float) -> tuple[float, float, float]:
    """(north, east, yaw) at t_s along the rectangle's perimeter at SPEED_MPS, heading along it."""
    legs = ((n0, e0, n1, e0), (n1, e0, n1, e1), (n1, e1, n0, e1), (n0, e1, n0, e0))
    lengths = [math.hypot(b - a, d - c) for a, c, b, d in legs]
    s = (t_s * SPEED_MPS) % sum(lengths)
    for (a, c, b, d), length in zip(legs, lengths, strict=True):
        if s <= length:
            f = s / length
            return a + f * (b - a), c + f * (d - c), math.atan2(d - c, b - a)
        s -= length
    return n0, e0, 0.0  # pragma: no cover - s is within the perimeter


def bench_map(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    rows: list[Row] = []
    for view_period_s, stride_px in ((1.0, 1), (2.0, 1), (1.0, 2)):
        rows.extend(_flight(quick, view_period_s, stride_px, Row))
    return rows


def _flight(quick: bool, view_period_s: float, stride_px: int, row: type[Row]) -> list[Row]:
    world = builtin_world("warehouse")
    a = world.arena
    config = MappingConfig(
        box_min_ned_m=(a.n_min_m, a.e_min_m, -a.ceiling_m),
        box_max_ned_m=(a.n_max_m, a.e_max_m, 0.0),
        view_period_s=view_period_s,
        depth=DepthCameraConfig(stride_px=stride_px),
    )
    feed = start_map_feed(config, threaded=True)
    camera = feed.camera
    assert camera is not None
    renderer = DepthRenderer(world, camera, DepthNoise(), seed=1)
    rng = np.random.default_rng(1)
    seconds = 20.0 if quick else 60.0
    lap = (a.n_min_m + 4.0, a.e_min_m + 4.0, a.n_max_m - 4.0, a.e_max_m - 4.0)
    # Sensors rendered ahead (the bench's work): (t_ns, scan, down, depth frame or None, pose).
    stream = []
    for k in range(round(seconds * 10)):
        t_s = k / 10.0
        n, e, yaw = _lap(t_s, *lap)
        t_ns = round(t_s * NS)
        pose = Pose((n, e, -HEIGHT_M), (0.0, 0.0, yaw))
        dists = world.ray_distances(n, e, -HEIGHT_M, [yaw + r for r in RAYS_RAD], 8.0)
        noisy = tuple(8.0 if d >= 8.0 else max(0.0, d + float(rng.normal(0.0, 0.02))) for d in dists)
        scan = ObstacleScan(t_ns, RAYS_RAD, noisy, 8.0)
        down = RangeReading(t_ns, HEIGHT_M + float(rng.normal(0.0, 0.01)), 0.2, 4.0, "mavlink")
        frame = renderer.render(t_ns, pose) if k % 2 == 0 else None
        stream.append((t_ns, scan, down, frame, pose))
    load = os.getloadavg()[0]
    start = time.monotonic()
    cpu0, main0 = time.process_time(), time.thread_time()
    for t_ns, scan, down, frame, pose in stream:
        # As the core does at a tick: the scan, the range, a depth frame, at the tick's pose.
        delay = start + t_ns / NS - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        feed.on_range(down)
        feed.on_scan(scan)
        if frame is not None:
            feed.on_depth(frame)
        feed.step(t_ns, pose.pos_ned_m, AttitudeReading(t_ns, pose.euler_rad, (0.0, 0.0, 0.0)))
    wall_s = time.monotonic() - start
    view = feed.close()
    # Every thread but this one is the map's: its inserts, views and snapshots.
    thread_cpu_s = (time.process_time() - cpu0) - (time.thread_time() - main0)
    assert view is not None
    c = feed.counters
    return [
        row(
            f"map thread CPU in the daemon ({seconds:.0f} s of warehouse flight in real time: 9 rays + "
            f"range at 10 Hz, 64 x 48 depth at 5 Hz (pixel stride {stride_px}), views every "
            f"{view_period_s:g} s, snapshots every 10 s; load average {load:.1f} on {os.cpu_count()} cores)",
            f"{100 * thread_cpu_s / wall_s:.1f} % of one core ({thread_cpu_s:.2f} s CPU over {wall_s:.1f} s; "
            f"inserts and views alone {100 * view.cpu_s / wall_s:.1f} %; {c.batches} batches, "
            f"{feed.runner.dropped} dropped)",
            "the aim",
            "<= 10 % of one core",
        ),
        row(
            "map memory at the end of that flight",
            f"{view.stats.memory_bytes / 1e6:.2f} MB of a {config.pool_bytes / 1e6:.1f} MB pool "
            f"({view.stats.free_leaves} free, {view.stats.occupied_leaves} occupied leaves, "
            f"{view.stats.known_volume_m3:.0f} m^3 known)",
            "the pool",
            "within the pool",
        ),
    ]
