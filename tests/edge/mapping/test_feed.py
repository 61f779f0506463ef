"""The core feeding the map: each OBSTACLE_DISTANCE scan with the newest downward range and the tick's
fused pose goes to the map runner, and the mission sees the newest MapView; the stepped runner is
reproducible on the core's clock, the threaded one gives the same map; nothing raises into the tick."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymap3d

from edge.core.estimation.altitude import isa_pressure_pa
from edge.core.missions.base import MissionOutput, MissionView
from edge.core.pipeline import Core, CoreConfig
from edge.core.types import (
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    GpsFix,
    ObstacleScan,
    RangeReading,
)
from edge.mapping.builder import MapBuilder, MapView, MapWorker
from edge.mapping.config import DepthCameraConfig, MappingConfig
from edge.mapping.feed import MapFeed, SteppedMap, start_map_feed
from edge.mapping.occupancy import FREE, OCCUPIED, UNKNOWN, ScanBatch
from edge.mapping.scans import DepthFrame
from edge.service.config import parse_config
from tests.edge.service.configs import MINIMAL

MS = 1_000_000
ANGLES = tuple(math.radians(a) for a in range(-60, 61, 15))
# The label grid (0.4 m) has cell centres at z = -2.0, the flight height.
MAPPING = MappingConfig((-10.0, -10.0, -4.2), (10.0, 10.0, 0.2), view_period_s=0.5, snapshot_period_s=1.0)


class Watching:
    """A mission that hovers and keeps every map view it was shown (what the core hands a mission)."""

    def __init__(self) -> None:
        self.views: list[MapView | None] = []

    def step(self, view: MissionView) -> MissionOutput:
        self.views.append(view.map_view)
        return MissionOutput("hover")


def _core(feed: MapFeed | None) -> tuple[Core, CoreConfig, Watching]:
    cfg = parse_config(MINIMAL)
    cc = cfg.core_config()
    mission = Watching()
    return Core(cc, mission, feed), cc, mission


def _own(c: Core, cc: CoreConfig, t: int, ned: tuple[float, float, float], yaw: float = 0.0) -> None:
    o = cc.origin
    lat, lon, alt = pymap3d.ned2geodetic(*ned, o.lat_deg, o.lon_deg, o.alt_msl_m)
    c.handle(GpsFix(t, lat, lon, alt, 5, 16, 0.12, 0.22, (0.0, 0.0, 0.0)))
    c.handle(AutopilotPosition(t, ned, (0.0, 0.0, 0.0)))
    c.handle(BaroReading(t, isa_pressure_pa(alt), 20.0))
    c.handle(AttitudeReading(t, (0.0, 0.0, yaw), (0.0, 0.0, 0.0)))


def _wall_scan(t: int, north_m: float, yaw: float) -> ObstacleScan:
    """Rays from (0, 0) at `yaw` against a wall at north = north_m (8.0: no return within 8 m, as the
    MAVLink link decodes OBSTACLE_DISTANCE's max_distance + 1)."""
    dists: list[float | None] = []
    for a in ANGLES:
        c = math.cos(yaw + a)
        d = north_m / c if c > 1e-6 else math.inf
        dists.append(d if d < 8.0 else 8.0)
    return ObstacleScan(t, ANGLES, tuple(dists), 8.0)


def _fly(c: Core, cc: CoreConfig, seconds: float = 4.0, *, bad: bool = False) -> None:
    """Hover at 2 m over the origin, turning, at 10 Hz; a wall 5 m to the north."""
    for k in range(round(seconds * 10)):
        t = k * 100 * MS
        yaw = 0.05 * k
        _own(c, cc, t, (0.0, 0.0, -2.0), yaw)
        c.handle(RangeReading(t, 2.0, 0.2, 4.0, "mavlink"))
        scan = _wall_scan(t, 5.0, yaw)
        if bad and k % 3 == 0:
            scan = ObstacleScan(t, ANGLES, (math.nan, -1.0, math.inf, *scan.distances_m[3:]), 8.0)
        c.handle(scan)
        c.tick(t)


def test_the_core_feeds_scans_at_its_pose_and_the_mission_sees_the_map() -> None:
    feed = start_map_feed(MAPPING, threaded=False)
    c, cc, mission = _core(feed)
    _fly(c, cc)
    views = [v for v in mission.views if v is not None]
    assert views, "the mission never saw a map view"
    assert mission.views[0] is None or mission.views[0].t_ns == 0  # none before the first scan went in
    last = views[-1]
    assert len({v.t_ns for v in views}) >= 6  # a new view every 0.5 s of the core's clock
    # The wall is occupied where the forward ray hit it, the space before it free, behind it unknown;
    # the ground below the vehicle (the downward range) is occupied.
    assert last.label_at(np.array([5.1, 0.0, -2.0])) == OCCUPIED
    assert last.label_at(np.array([2.5, 0.0, -2.0])) == FREE
    assert last.label_at(np.array([8.0, 0.0, -2.0])) == UNKNOWN
    assert last.stats.inserted_batches == 36  # the view of 3.5 s; every scan went in by the end
    final = feed.close()
    assert final is not None and final.stats.inserted_batches == feed.counters.batches == 40
    assert feed.counters.no_pose <= 2  # the first ticks, before the estimate is healthy


def test_the_stepped_map_is_reproducible_and_the_threaded_map_agrees() -> None:
    def labels(threaded: bool) -> np.ndarray:
        # A queue for every batch: a map thread starved by a loaded machine then drops none.
        feed = start_map_feed(dataclasses.replace(MAPPING, queue_size=64), threaded=threaded)
        c, cc, _ = _core(feed)
        _fly(c, cc)
        view = feed.close()
        assert view is not None and feed.runner.dropped == 0
        return np.asarray(view.labels)

    a, b, threaded = labels(False), labels(False), labels(True)
    assert np.array_equal(a, b)
    assert np.array_equal(a, threaded)
    assert np.sum(a == OCCUPIED) > 0 and np.sum(a == FREE) > 0


def test_bad_rays_and_frames_are_counted_never_raised() -> None:
    cam = dataclasses.replace(MAPPING, depth=DepthCameraConfig(width_px=8, height_px=6))
    feed = start_map_feed(cam, threaded=False)
    c, cc, mission = _core(feed)
    feed.on_depth(DepthFrame(0, 8, 5, np.ones(40, np.float32)))  # truncated: 8 x 5 for an 8 x 6 camera
    _fly(c, cc, 2.0, bad=True)
    depth = np.full(48, 3.0, np.float32)
    depth[:5] = (np.nan, np.inf, -1.0, 0.0, 9.0)
    feed.on_depth(DepthFrame(2000 * MS, 8, 6, depth))
    _own(c, cc, 2000 * MS, (0.0, 0.0, -2.0))
    c.tick(2000 * MS)
    s = feed.counters.scan
    assert s.rays_invalid == 3 * 7  # three bad rays in every third of 20 scans
    assert s.depth_frames == 2 and s.depth_frames_dropped == 1 and s.depth_pixels_invalid == 3
    assert mission.views[-1] is not None


class _Failing(SteppedMap):
    """A runner whose map raises on insert (a bug or a broken binding)."""

    def __init__(self) -> None:
        super().__init__(MapBuilder(MAPPING.map_config()))

    def submit(self, t_ns: int, batch: ScanBatch) -> None:
        super().submit(t_ns, ScanBatch(batch.origin_ned_m, batch.hits, batch.misses, batch.reach_m))
        if self.error is None:
            self.error = RuntimeError("octree exploded")


def test_a_map_that_fails_is_reported_and_the_core_flies_on() -> None:
    feed = MapFeed(_Failing())
    c, cc, mission = _core(feed)
    _fly(c, cc, 1.0)
    assert feed.health() == "map stopped: RuntimeError: octree exploded"
    assert len(mission.views) == 10  # every tick ran


def test_a_map_thread_that_raises_is_reported_in_its_health() -> None:
    worker = MapWorker(MapBuilder(MAPPING.map_config()), view_period_s=0.05)
    feed = MapFeed(worker)
    worker.submit(0, ScanBatch((0.0, 0.0, -2.0), np.zeros((0, 3)), np.zeros((0, 3)), 8.0))
    # A batch whose points are not numbers: the bindings raise in the map's thread, not in the core's.
    words = np.array([["a", "b", "c"]], dtype=object)
    worker.submit(1, ScanBatch((0.0, 0.0, -2.0), words, np.zeros((0, 3)), 8.0))
    feed.close()
    assert feed.health().startswith("map stopped: ")
