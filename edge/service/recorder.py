"""Flight recorder: every flight as a ROS 2 bag in MCAP (rosbags) that Foxglove opens and replay reads back.

Layout. `FlightRecorder.open(directory, config_text)` creates the rosbag2 directory `directory` (it must
not exist) holding `<name>.mcap` (zstd-compressed chunks, the mode Foxglove reads) and, at close,
`metadata.yaml`, whose custom data holds the config's sha256. Topics, types and frames are in
`edge.service.bagcodec`; a topic appears in the bag from its first message. The config text and its
hash are the first message, on `/edge/config`.

Clock. Header stamps and bag log times are the core's `t_ns`: CLOCK_MONOTONIC at reception in the live
daemon, simulated time on the bench, the recorded times in replay. They are not wall-clock times (the
`.tlog` beside the bag has those). The config message takes the first record's `t_ns`, so a viewer's
timeline starts at the flight, not at zero.

Not blocking the control loop. A `record_*` call validates its record (errors name the value and the
call) and appends it to a queue: about a microsecond or two, no lock shared with the disk. A writer
thread wakes every 20 ms, encodes and serializes what is queued into the open chunk, and every
`flush_interval_s` closes the chunk and hands it to the OS. If the disk stalls the queue grows, up to
`MAX_QUEUED` records; beyond that new records are dropped and counted (`dropped_records`), never blocking.

Crash safety. A closed chunk is compressed and written with its message indexes, a self-contained MCAP
record (no fsync: a kill -9 does not lose the page cache; a power cut can lose what the disk had not
yet written). Summary, footer and metadata.yaml are only written by `close()`. After a kill the file
is header + complete chunks (+ at most one torn record, if the kill came mid-write), which rosbags
cannot open without a footer; `edge.service.flightlog.recover_flight_log` (the `edge log recover`
command, also run by `open_flight_log`) rebuilds a complete bag from the intact chunks, so everything
up to the last flush, at most `flush_interval_s` old, reads back. While recording, the writer holds an
flock on the MCAP file, so recovery refuses a bag that is still being written.
"""

from __future__ import annotations

import fcntl
import logging
import math
import os
import threading
import time
from collections import deque
from pathlib import Path
from types import TracebackType
from typing import Final, cast

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter

from edge.core.estimation.peers import PeerTrack
from edge.core.separation import SeparationReport
from edge.core.types import AltitudeEstimate, Command, HorizontalEstimate, Setpoint, Vec3
from edge.service.bagcodec import (
    INPUT_TYPES,
    TOPIC_TYPES,
    CommandAck,
    Encoder,
    FirmwareChange,
    InputReading,
    MapDiffStatsSample,
    MapSnapshotSample,
    MissionStateChange,
    ModeChange,
    PeerLinkStatsSample,
    PeerTracksSample,
    PeerWireMessage,
    Record,
    TruthSample,
    UwbStatsSample,
    config_sha256,
    edge_typestore,
    log_time,
    mav_result_name,
    type_info,
    validate,
)
from edge.service.flushing import PeriodicFlusher

logger = logging.getLogger(__name__)

CUSTOM_CONFIG_SHA256: Final = "edge.config_sha256"
CUSTOM_CLOCK: Final = "edge.clock"
CUSTOM_DROPPED_RECORDS: Final = "edge.dropped_records"
CLOCK_DESCRIPTION: Final = "core t_ns: CLOCK_MONOTONIC in the live daemon, simulated time on the bench"

WRITER_PERIOD_S: Final = 0.02
# About ten minutes of a 50 Hz daemon's records: room for a long disk stall, bounded memory.
MAX_QUEUED: Final = 300_000
# After this many records in a row (a backlog, after a disk stall) the writer thread sleeps briefly: a
# real sleep, not sleep(0), so that a control loop waiting for the GIL surely gets it.
_BATCH: Final = 32
_YIELD_S: Final = 0.0001


class RecorderError(Exception):
    """The flight recorder cannot open, write or close its bag."""


class FlightRecorder:
    """Records one flight into a rosbag2/MCAP directory; thread-safe; writes on its own thread."""

    def __init__(self, writer: Writer, lock_fd: int, config_text: str, flush_interval_s: float) -> None:
        # Private: `open()` builds the writer and takes the lock.
        self.path = writer.path
        self.config_sha256 = config_sha256(config_text)
        self.message_count = 0
        self.dropped_records = 0
        self.rejected_records = 0
        self._writer = writer
        self._storage = cast("McapWriter", writer.storage)
        self._lock_fd = lock_fd
        self._config_text: str | None = config_text  # None once written
        self._store = edge_typestore()
        self._encoder = Encoder(self._store)
        self._connections: dict[str, Connection] = {}
        self._queue: deque[Record] = deque()
        self._write_lock = threading.Lock()  # the rosbags writer; never taken by record_* calls
        self._closed = False
        self._flush_interval_s = flush_interval_s
        self._next_flush = time.monotonic() + flush_interval_s
        self._thread = PeriodicFlusher(self._service, WRITER_PERIOD_S, f"flight-recorder:{self.path.name}")
        self._thread.start()

    @classmethod
    def open(
        cls, directory: Path | str, config_text: str, *, flush_interval_s: float = 1.0
    ) -> FlightRecorder:
        """Create the bag directory `directory` (it must not exist) and start recording."""
        if not isinstance(config_text, str):
            raise TypeError(f"FlightRecorder.open: config_text must be str, got {type(config_text).__name__}")
        if (
            not (isinstance(flush_interval_s, int | float) and math.isfinite(flush_interval_s))
            or flush_interval_s <= 0
        ):
            raise ValueError(f"FlightRecorder.open: flush_interval_s must be > 0, got {flush_interval_s!r}")
        path = Path(directory)
        try:
            writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
            writer.set_custom_data(CUSTOM_CONFIG_SHA256, config_sha256(config_text))
            writer.set_custom_data(CUSTOM_CLOCK, CLOCK_DESCRIPTION)
            writer.open()
        except (WriterError, OSError) as exc:
            raise RecorderError(f"cannot create flight log {path}: {exc}") from exc
        storage = cast("McapWriter", writer.storage)
        try:
            # The magic and header reach the file now: even a kill before the first flush leaves an MCAP.
            storage.bio.flush()
            lock_fd = os.open(storage.path, os.O_RDONLY)
        except OSError as exc:
            writer.abort()
            raise RecorderError(f"cannot start flight log {storage.path}: {exc}") from exc
        try:
            # The kernel drops this lock when the process dies, however it dies.
            fcntl.flock(lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(lock_fd)
            writer.abort()
            raise RecorderError(f"cannot lock flight log {storage.path}: {exc}") from exc
        return cls(writer, lock_fd, config_text, float(flush_interval_s))

    # ------------------------------------------------------------------ public recording API
    def record_input(self, x: InputReading) -> None:
        """Record one raw input as the core received it."""
        if not isinstance(x, INPUT_TYPES):
            raise TypeError(f"record_input: not a core input type: {type(x).__name__} ({x!r})")
        self._submit(x, f"record_input({type(x).__name__})")

    def record_altitude(self, est: AltitudeEstimate) -> None:
        self._submit(est, "record_altitude")

    def record_horizontal(self, est: HorizontalEstimate) -> None:
        self._submit(est, "record_horizontal")

    def record_setpoint(self, sp: Setpoint) -> None:
        self._submit(sp, "record_setpoint")

    def record_command(self, cmd: Command) -> None:
        """Record a command the core asked the driver to send."""
        self._submit(cmd, "record_command")

    def record_ack(self, t_ns: int, command: Command, result: int) -> None:
        """Record the flight controller's COMMAND_ACK (`result` is a MAV_RESULT) for `command`."""
        name = mav_result_name(result) if isinstance(result, int) else ""
        self._submit(CommandAck(t_ns, command, result, name), "record_ack")

    def record_mission_state(self, t_ns: int, phase: str, detail: str = "") -> None:
        self._submit(MissionStateChange(t_ns, phase, detail), "record_mission_state")

    def record_mode(self, t_ns: int, mode_name: str, armed: bool) -> None:
        self._submit(ModeChange(t_ns, mode_name, armed), "record_mode")

    def record_firmware(self, t_ns: int, firmware: str, source: str) -> None:
        self._submit(FirmwareChange(t_ns, firmware, source), "record_firmware")

    def record_peer_message(self, t_ns: int, direction: str, kind: str, data: bytes) -> None:
        """The bytes of a peer message as they travelled: sent ("tx") or accepted ("rx") at `t_ns`."""
        self._submit(PeerWireMessage(t_ns, direction, kind, data), "record_peer_message")

    def record_peer_stats(self, stats: PeerLinkStatsSample) -> None:
        self._submit(stats, "record_peer_stats")

    def record_uwb_stats(self, stats: UwbStatsSample) -> None:
        """The UWB ranging driver's counters (`/edge/uwb/stats`)."""
        self._submit(stats, "record_uwb_stats")

    def record_map(self, snapshot: MapSnapshotSample) -> None:
        """The occupancy map as `.ot` bytes with its statistics (`/edge/map/octomap`)."""
        self._submit(snapshot, "record_map")

    def record_map_diffs(self, stats: MapDiffStatsSample) -> None:
        """The map sharing's counters and bytes/s (`/edge/map/diffs`)."""
        self._submit(stats, "record_map_diffs")

    def record_peer_tracks(self, t_ns: int, tracks: tuple[PeerTrack, ...]) -> None:
        """The peer tracks of the tick at `t_ns` (`/edge/peers/tracks`; `/edge/peers/poses` for viewers)."""
        self._submit(PeerTracksSample(t_ns, tuple(tracks)), "record_peer_tracks")

    def record_separation(self, report: SeparationReport) -> None:
        """What the separation filter did to a tick's setpoint (`/edge/safety/separation`)."""
        self._submit(report, "record_separation")

    def record_truth(self, t_ns: int, pos_ned_m: Vec3) -> None:
        """Bench only: the simulator's true position, on `/bench/truth`, never mixed with the estimates."""
        self._submit(TruthSample(t_ns, pos_ned_m), "record_truth")

    # ------------------------------------------------------------------ flushing and closing
    def flush(self) -> None:
        """Write everything recorded so far and hand it to the OS; then a kill -9 loses none of it."""
        with self._write_lock:
            if not self._closed:
                self._drain_locked()
                self._flush_locked()

    def close(self) -> None:
        """Stop the writer thread, write what is queued, the summary, footer and metadata.yaml; idempotent."""
        if self._closed:
            return
        self._thread.stop()
        with self._write_lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._drain_locked()
                if self._config_text is not None:
                    self._write_config_locked(0, self._config_text)
                if self.dropped_records:
                    self._writer.set_custom_data(CUSTOM_DROPPED_RECORDS, str(self.dropped_records))
                self._writer.close()
            except (WriterError, OSError) as exc:
                raise RecorderError(f"cannot close flight log {self.path}: {exc}") from exc
            finally:
                # Released only now: metadata.yaml exists before a recovery could start.
                os.close(self._lock_fd)

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        # Closed properly on an exception too: the log of a flight that failed is the one most wanted.
        self.close()

    # ------------------------------------------------------------------ internals
    def _submit(self, record: Record, where: str) -> None:
        validate(record, where)
        if self._closed:
            raise RecorderError(f"flight log {self.path} is closed; cannot {where}")
        if self._thread.error is not None:
            raise RecorderError(
                f"flight log {self.path}: writer thread failed: {self._thread.error!r}"
            ) from (self._thread.error)
        if len(self._queue) >= MAX_QUEUED:
            if not self.dropped_records:
                logger.error(
                    "%s: %d records queued, the disk is not keeping up: dropping", self.path, MAX_QUEUED
                )
            self.dropped_records += 1
            return
        self._queue.append(record)  # deque.append is atomic: no lock on the control loop's path

    def _service(self) -> None:
        """The writer thread's tick: write what is queued; close and flush the chunk when it is due."""
        with self._write_lock:
            if self._closed:
                return
            self._drain_locked()
            # Flushed up to one period early, so no record waits more than flush_interval_s.
            if time.monotonic() + WRITER_PERIOD_S >= self._next_flush:
                self._flush_locked()
                self._next_flush = time.monotonic() + self._flush_interval_s

    def _drain_locked(self) -> None:
        queue, encode, store = self._queue, self._encoder.encode_cdr, self._store
        done = 0
        while queue:
            record = queue.popleft()
            try:
                data = encode(record, store)
            except Exception:
                # validate() should make this impossible; a record that slips through must not stop the log.
                self.rejected_records += 1
                logger.exception("%s: cannot encode %r; skipped", self.path, record)
                continue
            if self._config_text is not None:
                self._write_config_locked(record.t_ns, self._config_text)
            # A record's messages (a pair with its /ext) go out together: no flush can split them.
            t_log = log_time(record)
            for topic, raw in data:
                self._writer.write(self._connection(topic), t_log, raw)
            self.message_count += len(data)
            done += 1
            if done % _BATCH == 0:
                time.sleep(_YIELD_S)

    def _write_config_locked(self, t_ns: int, text: str) -> None:
        topic, msg = self._encoder.config(t_ns, text)
        self._writer.write(self._connection(topic), t_ns, self._store.serialize_cdr(msg, TOPIC_TYPES[topic]))
        self.message_count += 1
        self._config_text = None

    def _connection(self, topic: str) -> Connection:
        conn = self._connections.get(topic)
        if conn is None:
            info = type_info(TOPIC_TYPES[topic])
            conn = self._writer.add_connection(topic, info.msgtype, msgdef=info.msgdef, rihs01=info.rihs01)
            self._connections[topic] = conn
        return conn

    def _flush_locked(self) -> None:
        storage = self._storage
        # A chunk with no message yet stays open: rosbags would index it with an empty time range.
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
