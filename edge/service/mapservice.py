"""The daemon's side of the occupancy map: depth frames in, snapshots to the flight log, health in the log,
the map's diffs to and from the peers.

The core feeds the map itself (`edge.mapping.feed.MapFeed`: each OBSTACLE_DISTANCE scan, the newest
downward range and the tick's pose); `MapService` does what needs the daemon's I/O, once a tick after the
core's tick and never raising:

- a `DepthSource` (the depth camera's driver) is polled without waiting; its frame goes to the feed,
  which puts it into the map at the next tick's pose. The daemon builds one from `[mapping.depth] url`
  (`edge.mapping.depth_stream.HttpDepthSource`) or is handed one; the bench's server for that stream
  (`hil.bench.depth_stream.DepthStreamServer`) is not started by `hil autopilot` or the process-mode
  runs yet, so there the map gets no depth frames;
- with a swarm (the feed's runner has a `DiffExchange`, `edge.mapping.diffs`), `share(now, send)` hands
  the diffs the map thread took to `send` (the daemon's signed peer-link send, kind `mapdiff`) and counts
  their wire bytes; `on_peer_diff` hands a roster peer's diff (authenticated by the link) to the map
  thread, which fuses it or drops and counts it. The counters and the bytes/s sent go to the flight log
  on `/edge/map/diffs` (MapDiffStats.msg) about once a second and at the end. The refresh of lost diffs
  (`[mapping] diff_refresh_bytes_per_s`, `edge.mapping.diffs` "Lost diffs") travels as `mapdiff` messages
  too: its bytes are in those counts, and what it sent and what the peers' refreshes brought is logged
  at the end;
- the map's snapshots (`.ot` bytes and statistics, every `[mapping] snapshot_period_s`) go to the flight
  log on `/edge/map/octomap` (MapSnapshot.msg);
- a change of the map's health (its thread stopped on an error, the pool full) is logged once;
- at the end, the map thread is stopped, the last snapshot logged (final = true) and the map file written
  (atomically), with the map's CPU time over the flight.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Final, Protocol

from edge.service.bagcodec import MapDiffStatsSample, MapSnapshotSample

if TYPE_CHECKING:
    from edge.mapping.diffs import MapDiff
    from edge.mapping.feed import MapFeed, MapSnapshot
    from edge.mapping.scans import DepthFrame
    from edge.service.logsink import FlightLogSink

log = logging.getLogger(__name__)

NS = 1_000_000_000
#: How often the map sharing's counters go to the flight log.
DIFF_STATS_PERIOD_NS: Final = NS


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
        # The map sharing (with a DiffExchange): what went out on the peer link.
        self.diff_messages_sent = 0
        self.diff_bytes_sent = 0
        self.diff_messages_unsent = 0
        self._next_diff_stats_ns: int | None = None
        self._diff_stats_at: tuple[int, int] | None = None  # (t_ns, bytes sent) of the last record
        self._share_failed = False

    @property
    def sharing(self) -> bool:
        """The map has a diff exchange (`[mapping] share_diffs` with a `[swarm]`)."""
        return self.feed.runner.exchange is not None

    def on_peer_diff(self, now: int, diff: MapDiff) -> None:
        """A roster peer's diff (authenticated and decoded by the link) to the map thread."""
        try:
            self.feed.runner.submit_diff(now, diff)
        except Exception:
            self._share_error("handing a peer's diff to the map")

    def share(self, now: int, send: Callable[[MapDiff], bytes | None]) -> None:
        """The diffs the map took since the last call, each through `send` (the wire bytes, or None
        when the link refused it or there is none)."""
        try:
            parts = self.feed.runner.take_diffs(now)
        except Exception:
            self._share_error("taking the map's diffs")
            return
        for part in parts:
            wire = send(part)
            if wire is None:
                self.diff_messages_unsent += 1
            else:
                self.diff_messages_sent += 1
                self.diff_bytes_sent += len(wire)

    def _share_error(self, what: str) -> None:
        if not self._share_failed:
            self._share_failed = True
            log.exception("map: %s raised; the map goes on", what)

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
        due = self._next_diff_stats_ns
        if self.sharing and (due is None or now >= due or due - now > DIFF_STATS_PERIOD_NS):
            self._next_diff_stats_ns = now + DIFF_STATS_PERIOD_NS
            self._log_diff_stats(now, flight_log)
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
        if self.sharing:
            self._log_diff_stats(self._last_ns, flight_log)  # the final counters
            log.info("map sharing: %s", self.diff_stats(self._last_ns))
            self._log_refresh()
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

    def diff_stats(self, now: int) -> MapDiffStatsSample:
        """The map sharing's counters now, bytes/s over the time since the last record (or the start)."""
        ex = self.feed.runner.exchange
        assert ex is not None
        st = ex.stats()
        t0, b0 = self._diff_stats_at or (self._started_ns if self._started_ns is not None else now, 0)
        rate = (self.diff_bytes_sent - b0) / ((now - t0) / NS) if now > t0 else 0.0
        return MapDiffStatsSample(
            t_ns=now,
            diffs=st.diffs,
            messages_sent=self.diff_messages_sent,
            bytes_sent=self.diff_bytes_sent,
            cells_sent=st.cells_sent,
            messages_unsent=self.diff_messages_unsent + st.outbox_lost,
            received=st.received,
            applied=st.applied,
            cells_applied=st.cells_applied,
            bytes_per_s=float(max(rate, 0.0)),
            drops=st.dropped,
        )

    def _log_refresh(self) -> None:
        ex = self.feed.runner.exchange
        assert ex is not None
        st = ex.stats()
        log.info(
            "map refresh: %d messages sent (%d cells); the peers' %d refreshes: %d cells news here "
            "(fused), %d known (ignored)",
            st.refreshes_sent,
            st.refresh_cells_sent,
            st.refreshes,
            st.refresh_cells_new,
            st.refresh_cells_known,
        )

    def _log_diff_stats(self, now: int, flight_log: FlightLogSink | None) -> None:
        sample = self.diff_stats(now)
        self._diff_stats_at = (now, self.diff_bytes_sent)
        if flight_log is not None:
            flight_log.map_diffs(sample)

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
