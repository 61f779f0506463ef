"""Building the map off the control path, and the compact view of it the core sees.

`MapBuilder` owns the `OccupancyMap` and its `LabelGrid`: it inserts batches, refreshes the grid where they
landed, finds the frontiers and hands out an immutable `MapView` (labels, frontiers, statistics). It is
synchronous: the lockstep bench calls it at the map rate on the simulated clock, so a run is
reproducible. `MapWorker` runs one in its own thread for the daemon: `submit` never blocks the control
loop (a full queue drops its oldest batch, counted), and `view()` returns the newest finished view. With
a `DiffExchange` (`edge.mapping.diffs`: the swarm's map sharing) the thread also fuses the peers' diffs
handed to `submit_diff` (an inbox of their own, `DIFF_INBOX` deep, read before each batch: a map thread
behind its batches drops its oldest batch, never a peer's diff, whose cells are not sent again) and takes
the vehicle's own every `period_s` of the batches' clock, which `take_diffs` hands to the sending thread.

The bindings hold the GIL while they insert (a 64 x 48 depth frame takes about 7 ms), so a thread keeps
the map's work out of the control tick's own time but not out of the interpreter; `MapView.cpu_s` counts
the builder's thread CPU so the daemon's health and the benchmark report it against the 10 % aim.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Final

import numpy as np
from numpy.typing import NDArray

from edge.mapping.frontiers import Frontier, LabelGrid, find_frontiers
from edge.mapping.occupancy import UNKNOWN, FloatArray, MapConfig, MapStats, OccupancyMap, ScanBatch
from edge.mapping.scans import DepthCamera
from edge.mapping.viewpoints import ViewpointParams

if TYPE_CHECKING:
    from edge.mapping.diffs import DiffExchange, MapDiff

#: Peers' diffs waiting for the map thread; beyond it a new one is dropped (counted: "inbox full").
DIFF_INBOX: Final = 256


@dataclass(frozen=True, slots=True)
class MapView:
    """What the core sees of the map at one moment. `labels` is a read-only copy of the grid."""

    t_ns: int
    labels: NDArray[np.int8]
    grid_lo_ned_m: tuple[float, float, float]
    grid_m: float
    frontiers: tuple[Frontier, ...]
    stats: MapStats
    cpu_s: float

    def label_at(self, point_ned_m: FloatArray) -> int:
        """-1 unknown, 0 free, 1 occupied at a point (unknown outside the box)."""
        idx = np.floor((np.asarray(point_ned_m) - np.asarray(self.grid_lo_ned_m)) / self.grid_m).astype(int)
        if np.any(idx < 0) or np.any(idx >= np.asarray(self.labels.shape)):
            return UNKNOWN
        return int(self.labels[tuple(idx)])

    def known_fraction(self) -> float:
        return float(np.mean(self.labels != UNKNOWN))


@dataclass(frozen=True, slots=True)
class FrontierSettings:
    """How a map places its frontier viewpoints for the mission that flies on it (`MapBuilder`'s
    `flight_band_ned_m`, `viewpoint_camera`, `viewpoint_params`). The exploration mission's are
    `edge.core.missions.exploration.exploration_frontiers`: the daemon's map (`edge.mapping.feed.
    start_map_feed`, from its config) and the benches' maps are all built from them by `builder`."""

    flight_band_ned_m: tuple[float, float] | None = None
    viewpoint_camera: DepthCamera | None = None
    viewpoint_params: ViewpointParams | None = None

    def builder(self, config: MapConfig) -> MapBuilder:
        """A `MapBuilder` of `config` whose frontiers are placed so."""
        return MapBuilder(
            config,
            flight_band_ned_m=self.flight_band_ned_m,
            viewpoint_camera=self.viewpoint_camera,
            viewpoint_params=self.viewpoint_params,
        )


class MapBuilder:
    """The synchronous map pipeline; see the module docstring."""

    def __init__(
        self,
        config: MapConfig,
        *,
        grid_m: float | None = None,
        min_cluster_cells: int = 8,
        gain_radius_m: float = 4.0,
        flight_band_ned_m: tuple[float, float] | None = None,
        viewpoint_camera: DepthCamera | None = None,
        viewpoint_params: ViewpointParams | None = None,
    ) -> None:
        """`viewpoint_camera` (with a flight band): frontier viewpoints from which that camera sees the
        cluster (`edge.mapping.viewpoints`), the nearest the newest scan's origin among the best."""
        self.map = OccupancyMap(config)
        self.grid = LabelGrid(config.box, grid_m if grid_m is not None else 2.0 * config.resolution_m)
        self._min_cluster = min_cluster_cells
        self._gain_radius = gain_radius_m
        self._band = flight_band_ned_m
        self._vp_camera = viewpoint_camera
        self._vp_params = viewpoint_params
        self._origin: FloatArray | None = None
        self._dirty_lo: FloatArray | None = None
        self._dirty_hi: FloatArray | None = None
        self._flat_lo: FloatArray | None = None
        self._flat_hi: FloatArray | None = None
        self._peer_points: list[FloatArray] = []
        self._margin = config.resolution_m
        self._cpu_s = 0.0

    @property
    def frontier_settings(self) -> FrontierSettings:
        """How this map places its frontier viewpoints."""
        return FrontierSettings(self._band, self._vp_camera, self._vp_params)

    def insert(self, batch: ScanBatch) -> bool:
        """Fuse one batch and remember where it landed (for the next `view`).

        Where it landed is the box of its rays (origin to each end point, a miss's at the reach) and a
        map cell of margin, in two parts: the rays level with the origin (the horizontal rangers: a 40 m
        wide but one-cell thin slab) and the others (the depth frustum, the downward range). One box of
        both was most of the mission box at every view (20 m rangers): the grid's refresh read 150 k
        cells a second, 11 % of a core."""
        start = time.thread_time()
        ok = self.map.insert(batch)
        if ok and batch.size:
            origin = np.asarray(batch.origin_ned_m, dtype=np.float64)
            self._origin = origin
            ends = np.vstack([batch.hits, origin + batch.misses * batch.reach_m])
            flat = np.abs(ends[:, 2] - origin[2]) <= self._margin
            for part, is_flat in ((ends[flat], True), (ends[~flat], False)):
                if part.shape[0]:
                    lo = np.minimum(origin, part.min(axis=0)) - self._margin
                    hi = np.maximum(origin, part.max(axis=0)) + self._margin
                    self._touch(lo, hi, is_flat)
        self._cpu_s += time.thread_time() - start
        return ok

    def _touch(self, lo: FloatArray, hi: FloatArray, flat: bool = False) -> None:
        if flat:
            self._flat_lo = lo if self._flat_lo is None else np.minimum(self._flat_lo, lo)
            self._flat_hi = hi if self._flat_hi is None else np.maximum(self._flat_hi, hi)
        else:
            self._dirty_lo = lo if self._dirty_lo is None else np.minimum(self._dirty_lo, lo)
            self._dirty_hi = hi if self._dirty_hi is None else np.maximum(self._dirty_hi, hi)

    def insert_cells(self, points: FloatArray, occupied: NDArray[np.bool_]) -> bool:
        """Fuse one hit or miss per point (a peer's map diff) and mark where (for the next `view`: the
        grid cells of the points, not their box)."""
        start = time.thread_time()
        ok = self.map.update_cells(points, occupied)
        if ok and len(points):
            self._peer_points.append(np.asarray(points, dtype=np.float64))
        self._cpu_s += time.thread_time() - start
        return ok

    def view(self, t_ns: int, *, full_stats: bool = False) -> MapView:
        """Refresh the grid where the map changed, find the frontiers, and snapshot it all.

        `full_stats` also recounts leaves and known volume (a walk of every leaf: at the log rate)."""
        start = time.thread_time()
        if self._dirty_lo is not None and self._dirty_hi is not None:
            self.grid.refresh(self.map, self._dirty_lo, self._dirty_hi)
            self._dirty_lo = self._dirty_hi = None
        if self._flat_lo is not None and self._flat_hi is not None:
            self.grid.refresh(self.map, self._flat_lo, self._flat_hi)
            self._flat_lo = self._flat_hi = None
        if self._peer_points:
            self.grid.refresh_cells(self.map, np.vstack(self._peer_points))
            self._peer_points = []
        frontiers = find_frontiers(
            self.grid,
            min_cluster_cells=self._min_cluster,
            gain_radius_m=self._gain_radius,
            flight_band_ned_m=self._band,
            camera=self._vp_camera,
            viewpoint_params=self._vp_params,
            vehicle_ned_m=self._origin,
        )
        stats = self.map.refresh_stats() if full_stats else self.map.stats
        labels = self.grid.labels.copy()
        labels.flags.writeable = False
        self._cpu_s += time.thread_time() - start
        return MapView(
            t_ns=t_ns,
            labels=labels,
            grid_lo_ned_m=(float(self.grid.lo[0]), float(self.grid.lo[1]), float(self.grid.lo[2])),
            grid_m=self.grid.grid_m,
            frontiers=tuple(frontiers),
            stats=replace(stats, events=list(stats.events)),
            cpu_s=self._cpu_s,
        )


class MapWorker:
    """A `MapBuilder` in its own thread; `submit` never blocks, `view` is the newest finished view."""

    def __init__(
        self,
        builder: MapBuilder,
        *,
        view_period_s: float = 1.0,
        queue_size: int = 32,
        on_publish: Callable[[MapBuilder, MapView], None] | None = None,
        exchange: DiffExchange | None = None,
    ) -> None:
        """`on_publish(builder, view)` runs in the worker's thread after each view (the flight log's
        snapshots are taken there: the tree must not be read while the thread inserts)."""
        self._builder = builder
        self._on_publish = on_publish
        self.exchange = exchange
        self._queue: queue.Queue[tuple[int, ScanBatch | None] | None] = queue.Queue(maxsize=queue_size)
        self._inbox: deque[MapDiff] = deque()
        self._period_s = view_period_s
        self._view: MapView | None = None
        self._lock = threading.Lock()
        self.dropped = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="edge-map", daemon=True)
        self._thread.start()

    def submit(self, t_ns: int, batch: ScanBatch) -> None:
        self._put(t_ns, batch)

    def submit_diff(self, t_ns: int, diff: MapDiff) -> None:
        """A peer's diff, fused in the map's thread (ignored when there is no exchange)."""
        if self.exchange is None:
            return
        if len(self._inbox) >= DIFF_INBOX:
            self.exchange.drop("inbox full")
            return
        self._inbox.append(diff)
        with contextlib.suppress(queue.Full):  # wakes the thread; a full queue: it is awake
            self._queue.put_nowait((t_ns, None))

    def take_diffs(self, t_ns: int) -> list[MapDiff]:
        """The vehicle's own diffs the thread took since the last call, split into messages."""
        return self.exchange.drain() if self.exchange is not None else []

    def _put(self, t_ns: int, batch: ScanBatch) -> None:
        try:
            self._queue.put_nowait((t_ns, batch))
        except queue.Full:
            # The thread may empty the queue between the two calls: only a batch taken out is dropped.
            try:
                old = self._queue.get_nowait()
                if old is not None and old[1] is not None:  # not a wake-up for the inbox
                    self.dropped += 1
            except queue.Empty:
                pass
            self._queue.put_nowait((t_ns, batch))

    def view(self) -> MapView | None:
        with self._lock:
            return self._view

    def close(self, timeout_s: float = 5.0) -> MapView | None:
        """Finish what is queued, publish a last view and stop the thread."""
        self._queue.put(None)
        self._thread.join(timeout_s)
        return self.view()

    @property
    def builder(self) -> MapBuilder:
        return self._builder

    @property
    def running(self) -> bool:
        """The thread is still alive (after `close`: it did not finish within the timeout)."""
        return self._thread.is_alive()

    def _run(self) -> None:
        # No view before the first batch: a view is stamped with its newest batch's time, and before one
        # there is none (a daemon slow to start, in a tight CPU quota, published a view and the flight log
        # a snapshot at t = 0, 14 hours before every other record).
        last_view = time.monotonic()
        last_t: int | None = None
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self._period_s)
                except queue.Empty:
                    if last_t is None:
                        continue
                    item = (last_t, None)
                if item is None:
                    break
                last_t, batch = item
                ex = self.exchange
                self._fuse_inbox()
                if batch is not None and self._builder.insert(batch) and ex is not None:
                    ex.on_insert(batch)
                if ex is not None and ex.due(last_t):
                    ex.post(ex.take(self._builder.map))
                if time.monotonic() - last_view >= self._period_s:
                    self._publish(last_t)
                    last_view = time.monotonic()
            self._fuse_inbox()
            if last_t is not None:
                self._publish(last_t, full_stats=True)
        except Exception as exc:  # the map must never take the daemon down; the error is reported
            self.error = exc

    def _fuse_inbox(self) -> None:
        ex = self.exchange
        if ex is not None:
            while self._inbox:
                ex.fuse(self._inbox.popleft(), self._builder)

    def _publish(self, t_ns: int, *, full_stats: bool = False) -> None:
        view = self._builder.view(t_ns, full_stats=full_stats)
        with self._lock:
            self._view = view
        if self._on_publish is not None:
            self._on_publish(self._builder, view)
