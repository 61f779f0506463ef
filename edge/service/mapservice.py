"""The daemon's side of the occupancy map: depth frames in, snapshots to the flight log, health in the log.

The core feeds the map itself (`edge.mapping.feed.MapFeed`: each OBSTACLE_DISTANCE scan, the newest
downward range and the tick's pose); `MapService` does what needs the daemon's I/O, once a tick after the
core's tick and never raising:

- a `DepthSource` (the depth camera's driver) is polled without waiting; its frame goes to the feed,
  which puts it into the map at the next tick's pose. The bench does not serve its depth camera to the
  process-mode daemon yet, so no source is built from the config: one is handed to the daemon;
- the map's snapshots (`.ot` bytes and statistics, every `[mapping] snapshot_period_s`) go to the flight
  log on `/edge/map/octomap` (MapSnapshot.msg);
- a change of the map's health (its thread stopped on an error, the pool full) is logged once;
- at the end, the map thread is stopped, the last snapshot logged (final = true) and the map file written
  (atomically), with the map's CPU time over the flight.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Protocol

from edge.service.bagcodec import MapSnapshotSample

if TYPE_CHECKING:
    from edge.mapping.feed import MapFeed, MapSnapshot
    from edge.mapping.scans import DepthFrame
    from edge.service.logsink import FlightLogSink

log = logging.getLogger(__name__)

NS = 1_000_000_000


class DepthSource(Protocol):
    """A depth camera's frames, polled without waiting (None: no new frame since the last poll)."""

    def poll(self) -> DepthFrame | None: ...

    def close(self) -> None: ...


class MapService:
    """See the module docstring."""

    def __init__(self, feed: MapFeed, depth: DepthSource | None = None) -> None:
        self.feed = feed
        self.depth = depth
        self.snapshots_logged = 0
        self.depth_errors = 0
        self._health = ""
        self._started_ns: int | None = None
        self._last_ns = 0

    def poll(self, now: int, flight_log: FlightLogSink | None) -> None:
        """After a core tick: a depth frame to the feed, snapshots to the log, health changes logged."""
        if self._started_ns is None:
            self._started_ns = now
        self._last_ns = now
        if self.depth is not None:
            try:
                frame = self.depth.poll()
            except Exception:
                self.depth_errors += 1
                if self.depth_errors == 1:
                    log.exception("map: the depth source raised; the map goes on without depth frames")
                frame = None
            if frame is not None:
                self.feed.on_depth(frame)
        self._log_snapshots(flight_log)
        health = self.feed.health()
        if health != self._health:
            if health:
                log.error("%s (the vehicle flies on; the mission sees the last map view)", health)
            else:
                log.info("map healthy again")
            self._health = health

    def status(self) -> str:
        """The map's word for systemd's STATUS line."""
        return self._health or "ok"

    def close(self, flight_log: FlightLogSink | None) -> None:
        """Stop the map, log its last snapshot, write the map file; the map's CPU share over the flight."""
        if self.depth is not None:
            try:
                self.depth.close()
            except Exception:
                log.exception("map: closing the depth source raised")
        view = self.feed.close()
        self._log_snapshots(flight_log)
        if view is not None and self._started_ns is not None and self._last_ns > self._started_ns:
            flight_s = (self._last_ns - self._started_ns) / NS
            c = self.feed.counters
            log.info(
                "map: %.1f s CPU over %.1f s (%.1f %% of a core), %d batches (%d dropped), %d leaves "
                "free / %d occupied, %d of %d pool bytes",
                view.cpu_s,
                flight_s,
                100.0 * view.cpu_s / flight_s,
                c.batches,
                self.feed.runner.dropped,
                view.stats.free_leaves,
                view.stats.occupied_leaves,
                view.stats.memory_bytes,
                self.feed.runner.builder.map.config.pool_bytes,
            )

    def _log_snapshots(self, flight_log: FlightLogSink | None) -> None:
        for snap in self.feed.snapshots():
            if flight_log is not None:
                flight_log.map_snapshot(snapshot_sample(snap, self.feed))
                self.snapshots_logged += 1


def snapshot_sample(snap: MapSnapshot, feed: MapFeed) -> MapSnapshotSample:
    """The flight log's record of a snapshot, with the feed's counters at the time it is logged."""
    s, c = snap.stats, feed.counters.scan
    return MapSnapshotSample(
        t_ns=snap.t_ns,
        ot=snap.ot,
        final=snap.final,
        memory_bytes=s.memory_bytes,
        pool_bytes=feed.runner.builder.map.config.pool_bytes,
        nodes=s.nodes,
        free_leaves=s.free_leaves,
        occupied_leaves=s.occupied_leaves,
        known_volume_m3=float(s.known_volume_m3),
        inserted_batches=s.inserted_batches,
        inserted_rays=s.inserted_rays,
        refused_batches=s.refused_batches,
        compressions=s.compressions,
        pool_full=bool(s.pool_full),
        cpu_s=float(snap.cpu_s),
        batches_dropped=feed.runner.dropped,
        rays_invalid=c.rays_invalid,
        depth_frames=c.depth_frames,
        depth_frames_dropped=c.depth_frames_dropped,
        depth_pixels_invalid=c.depth_pixels_invalid,
    )
