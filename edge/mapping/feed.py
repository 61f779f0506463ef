"""The core's side of the map: each tick's sensor readings and fused pose into a map runner, views back.

`MapFeed` is what `edge.core.pipeline.Core` holds (optional): it keeps the newest downward range and
depth frame, and at each tick that follows an OBSTACLE_DISTANCE scan it turns the scan, that range (when
under `RANGE_MAX_AGE_NS` old) and the tick's pose (position from the core's estimate, attitude from the
last AttitudeReading) into one `ScanBatch`; a pending depth frame becomes a second one. Both go to a
runner's `submit(t_ns, batch)`, and the runner's newest `view()` is what the core puts in
`MissionView.map_view`.

Two runners, one interface (`MapRunner`): `edge.mapping.builder.MapWorker`, the map in its own thread
(the daemon), and `SteppedMap`, the same `MapBuilder` called synchronously and viewed on the core's own
clock (the lockstep bench and tests: a run is reproducible). Nothing here raises into the control loop:
a batch that cannot be built, a runner that raised, is counted, logged once, and reported in
`MapFeed.health()`.

Map sharing. A runner built with a `DiffExchange` (`edge.mapping.diffs`; `start_map_feed(..., share=True)`
when the daemon has a `[swarm]`) takes the vehicle's diffs every `[mapping] diff_period_s` where the map is
written, and fuses the peers' diffs handed to `submit_diff` there too (never in the core's tick);
`take_diffs(t_ns)` gives the messages to send. `edge.service.mapservice` moves them to and from the link.

Snapshots. `Snapshotter` takes the map as `.ot` bytes (probabilities kept) with its statistics every
`period_s` of view time, in the runner's thread (the tree is not read while it is written); the daemon
drains `MapFeed.snapshots()` into the flight log. `MapFeed.close()` takes a last one and writes the
configured map file atomically.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Final, Protocol

from edge.core.types import AttitudeReading, ObstacleScan, RangeReading
from edge.mapping.builder import FrontierSettings, MapBuilder, MapView, MapWorker
from edge.mapping.config import MappingConfig
from edge.mapping.diffs import DiffExchange, MapDiff
from edge.mapping.occupancy import MapStats, OccupancyMap, ScanBatch
from edge.mapping.scans import DepthCamera, DepthFrame, Pose, ScanCounters, depth_batch, ray_batch

log = logging.getLogger(__name__)

NS: Final = 1_000_000_000
#: A downward range older than this at a scan's tick is not put into the map with it.
RANGE_MAX_AGE_NS: Final = NS // 2


class MapRunner(Protocol):
    """What `MapFeed` needs of the map's runner (`MapWorker` or `SteppedMap`)."""

    dropped: int
    error: Exception | None
    exchange: DiffExchange | None

    def submit(self, t_ns: int, batch: ScanBatch) -> None: ...

    def submit_diff(self, t_ns: int, diff: MapDiff) -> None: ...

    def take_diffs(self, t_ns: int) -> list[MapDiff]: ...

    def view(self) -> MapView | None: ...

    def close(self, timeout_s: float = 5.0) -> MapView | None: ...

    @property
    def builder(self) -> MapBuilder: ...

    @property
    def running(self) -> bool: ...


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """The map at `t_ns`: its `.ot` bytes (OctoMap's full format) and statistics, for the flight log."""

    t_ns: int
    ot: bytes
    stats: MapStats
    cpu_s: float
    final: bool = False


class Snapshotter:
    """Takes a `MapSnapshot` every `period_s` of view time; thread-safe queue of what was taken."""

    def __init__(self, period_s: float) -> None:
        self._period_ns = round(period_s * NS)
        self._next_ns: int | None = None
        self._taken: deque[MapSnapshot] = deque(maxlen=64)
        self._lock = threading.Lock()

    def on_publish(self, builder: MapBuilder, view: MapView) -> None:
        """The runner's hook after each view (in the runner's thread)."""
        due = self._next_ns
        if due is not None and view.t_ns < due:
            return
        self._next_ns = view.t_ns + self._period_ns
        self.take(builder, view.t_ns, view.cpu_s)

    def take(self, builder: MapBuilder, t_ns: int, cpu_s: float, *, final: bool = False) -> MapSnapshot:
        stats = builder.map.refresh_stats()
        snap = MapSnapshot(
            t_ns, builder.map.to_bytes(), replace(stats, events=list(stats.events)), cpu_s, final
        )
        with self._lock:
            self._taken.append(snap)
        return snap

    def drain(self) -> list[MapSnapshot]:
        with self._lock:
            out = list(self._taken)
            self._taken.clear()
        return out


class SteppedMap:
    """A `MapBuilder` called synchronously: `submit` inserts at once; a view every `view_period_s` of the
    submitted batches' `t_ns` (the sim clock). Never raises: the first error stops the map (`error`).
    With an `exchange`, a peer's diff is fused at once and `take_diffs(t_ns)` takes the vehicle's own
    when one is due at `t_ns`."""

    def __init__(
        self,
        builder: MapBuilder,
        *,
        view_period_s: float = 1.0,
        on_publish: Snapshotter | None = None,
        exchange: DiffExchange | None = None,
    ) -> None:
        self._builder = builder
        self.exchange = exchange
        self._period_ns = round(view_period_s * NS)
        self._next_view_ns: int | None = None
        self._view: MapView | None = None
        self._last_t_ns = 0
        self._snapshotter = on_publish
        self.dropped = 0
        self.error: Exception | None = None

    def submit(self, t_ns: int, batch: ScanBatch) -> None:
        if self.error is not None:
            self.dropped += 1
            return
        try:
            if self._builder.insert(batch) and self.exchange is not None:
                self.exchange.on_insert(batch)
            self._last_t_ns = t_ns
            if self._next_view_ns is None or t_ns >= self._next_view_ns:
                self._next_view_ns = t_ns + self._period_ns
                self._publish(t_ns)
        except Exception as exc:  # the map must never take the core down; the error is reported
            self.error = exc

    def submit_diff(self, t_ns: int, diff: MapDiff) -> None:
        if self.exchange is None or self.error is not None:
            return
        try:
            self.exchange.fuse(diff, self._builder)
        except Exception as exc:  # the bindings raised: as for a batch
            self.error = exc

    def take_diffs(self, t_ns: int) -> list[MapDiff]:
        ex = self.exchange
        if ex is None or self.error is not None or not ex.due(t_ns):
            return []
        return ex.take(self._builder.map)

    def view(self) -> MapView | None:
        return self._view

    def close(self, timeout_s: float = 5.0) -> MapView | None:
        if self.error is None:
            try:
                self._publish(self._last_t_ns, full_stats=True)
            except Exception as exc:
                self.error = exc
        return self._view

    @property
    def builder(self) -> MapBuilder:
        return self._builder

    @property
    def running(self) -> bool:
        return False

    def _publish(self, t_ns: int, *, full_stats: bool = False) -> None:
        self._view = self._builder.view(t_ns, full_stats=full_stats)
        if self._snapshotter is not None:
            self._snapshotter.on_publish(self._builder, self._view)


@dataclass(slots=True)
class FeedCounters:
    """What the feed did, cumulative (with the scans' own `ScanCounters`)."""

    scans: int = 0
    batches: int = 0
    no_pose: int = 0  # a scan or frame at a tick without a healthy estimate or an attitude
    depth_without_camera: int = 0
    errors: int = 0  # a batch that could not be built (logged once)
    scan: ScanCounters = field(default_factory=ScanCounters)


class MapFeed:
    """Sensor readings and the core's pose into a `MapRunner`; see the module docstring."""

    def __init__(
        self,
        runner: MapRunner,
        *,
        camera: DepthCamera | None = None,
        snapshotter: Snapshotter | None = None,
        map_file: Path | None = None,
    ) -> None:
        self.runner = runner
        self.camera = camera
        self.snapshotter = snapshotter
        self.map_file = map_file
        self.counters = FeedCounters()
        self.final_view: MapView | None = None
        self._scan: ObstacleScan | None = None
        self._down: RangeReading | None = None
        self._depth: DepthFrame | None = None
        self._logged_error = False
        self._closed = False

    # ------------------------------------------------------------------ inputs (the core's handlers)
    def on_scan(self, scan: ObstacleScan) -> None:
        self._scan = scan

    def on_range(self, r: RangeReading) -> None:
        self._down = r

    def on_depth(self, frame: DepthFrame) -> None:
        """A depth frame (the newest one waiting is kept: the map takes at most one a tick)."""
        if self.camera is None:
            self.counters.depth_without_camera += 1
            return
        self._depth = frame

    # ------------------------------------------------------------------ the tick
    def step(
        self,
        t_ns: int,
        pos_ned_m: tuple[float, float, float] | None,
        attitude: AttitudeReading | None,
    ) -> MapView | None:
        """Submit what arrived since the last tick at this tick's pose; the runner's newest view."""
        scan, frame = self._scan, self._depth
        if (scan is not None or frame is not None) and not self._closed:
            self._scan = self._depth = None
            try:
                self._submit(t_ns, scan, frame, pos_ned_m, attitude)
            except Exception:
                self.counters.errors += 1
                if not self._logged_error:
                    self._logged_error = True
                    log.exception("map: a batch could not be built; the map goes on without it")
        return self.view()

    def _submit(
        self,
        t_ns: int,
        scan: ObstacleScan | None,
        frame: DepthFrame | None,
        pos_ned_m: tuple[float, float, float] | None,
        attitude: AttitudeReading | None,
    ) -> None:
        if pos_ned_m is None or attitude is None or not all(map(math.isfinite, pos_ned_m)):
            self.counters.no_pose += (scan is not None) + (frame is not None)
            return
        pose = Pose(pos_ned_m, attitude.euler_rad)
        c = self.counters
        if scan is not None:
            c.scans += 1
            down = self._down
            if down is not None and not (0 <= t_ns - down.t_ns <= RANGE_MAX_AGE_NS):
                down = None
            self.runner.submit(t_ns, ray_batch(scan, down, pose, c.scan))
            c.batches += 1
        if frame is not None and self.camera is not None:
            batch = depth_batch(frame, self.camera, pose, c.scan)
            if batch is not None:
                self.runner.submit(t_ns, batch)
                c.batches += 1

    def view(self) -> MapView | None:
        return self.runner.view()

    # ------------------------------------------------------------------ health, log, end
    def health(self) -> str:
        """'' while the map is well, else what is wrong (for the daemon's status line and log)."""
        err = self.runner.error
        if err is not None:
            return f"map stopped: {type(err).__name__}: {err}"
        view = self.view()
        if view is not None and view.stats.pool_full:
            return "map pool full: further updates refused"
        return ""

    def snapshots(self) -> list[MapSnapshot]:
        return self.snapshotter.drain() if self.snapshotter is not None else []

    def close(self) -> MapView | None:
        """Stop the runner, take the last snapshot and write the map file (atomically). Never raises."""
        if self._closed:
            return self.final_view
        self._closed = True
        view = self.runner.close()
        self.final_view = view
        if self.runner.running:
            log.error("map: the map thread did not finish; no final snapshot or map file")
            return view
        builder = self.runner.builder
        try:
            # No view: no batch ever reached the map, and a snapshot would have no time to be stamped with.
            if self.snapshotter is not None and view is not None:
                self.snapshotter.take(builder, view.t_ns, view.cpu_s, final=True)
            if self.map_file is not None:
                builder.map.write(self.map_file)
                log.info("map written to %s", self.map_file)
        except Exception:
            log.exception("map: the final snapshot or map file could not be written")
        return view


def start_map_feed(
    config: MappingConfig,
    *,
    threaded: bool,
    share: bool = False,
    frontiers: FrontierSettings | None = None,
) -> MapFeed:
    """The map of a `[mapping]` section: in a thread (`MapWorker`, the daemon) or stepped on the core's
    clock (`SteppedMap`, the lockstep bench). A `prior_map_file` is loaded first (MapError if bad).
    `share` (a swarm) with `[mapping] share_diffs`: the runner has a `DiffExchange` (module docstring).
    `frontiers`: where the map's frontier viewpoints go (the mission's: `edge.service.config.EdgeConfig.
    map_frontiers`, as the benches build theirs); None: anywhere in the box, no yaw."""
    map_config = config.map_config()
    builder = (frontiers or FrontierSettings()).builder(map_config)
    if config.prior_map_file is not None:
        builder.map = OccupancyMap.read(config.prior_map_file, map_config)
        builder.grid.refresh(builder.map)
    snapshotter = Snapshotter(config.snapshot_period_s)
    exchange = (
        DiffExchange(
            config.box,
            config.resolution_m,
            config.diff_period_s,
            refresh_bytes_per_s=config.diff_refresh_bytes_per_s,
        )
        if share and config.share_diffs
        else None
    )
    runner: MapRunner
    if threaded:
        runner = MapWorker(
            builder,
            view_period_s=config.view_period_s,
            queue_size=config.queue_size,
            on_publish=snapshotter.on_publish,
            exchange=exchange,
        )
    else:
        runner = SteppedMap(
            builder, view_period_s=config.view_period_s, on_publish=snapshotter, exchange=exchange
        )
    camera = config.depth.camera() if config.depth is not None else None
    return MapFeed(runner, camera=camera, snapshotter=snapshotter, map_file=config.map_file)
