"""The raw MAVLink link as a `.tlog`, the telemetry log that pymavlink, mavlogdump, MAVProxy and QGC read.

Format: one record per MAVLink packet, `struct.pack('>Q', usec) + packet`, `usec` being wall-clock
microseconds since the Unix epoch from an injected clock. As MAVProxy does, the two low bits of `usec`
carry a link number (pymavlink reads them back as `msg._link`): 0 for packets received from the
flight controller, 3 for packets the daemon sent. Timestamps therefore have 4 us resolution.

Crash safety: records collect in memory and a background thread hands them to the OS every
`flush_interval_s` (no fsync: a kill -9 keeps the page cache). A kill can leave at most one torn record
at the end; pymavlink's reader stops there without a BAD_DATA message, so everything up to the last
flush reads back and no recovery step is needed.
"""

from __future__ import annotations

import io
import math
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Final

from edge.service.flushing import PeriodicFlusher

LINK_RECEIVED: Final = 0
LINK_SENT: Final = 3  # MAVProxy's link number for what it sends

_MAGIC_V1: Final = 0xFE
_MAGIC_V2: Final = 0xFD
_V2_SIGNED: Final = 0x01  # incompat_flags bit: a 13-byte signature follows the checksum
_TIMESTAMP: Final = struct.Struct(">Q")


class TlogError(Exception):
    """The tlog cannot be opened or written."""


def mavlink_packet_length(packet: bytes | bytearray | memoryview) -> int:
    """The length a MAVLink 1 or 2 packet must have, from its header; ValueError if it is not one."""
    if len(packet) < 3:
        raise ValueError(f"not a MAVLink packet: {len(packet)} bytes ({bytes(packet[:3]).hex()})")
    magic, payload = packet[0], packet[1]
    if magic == _MAGIC_V2:
        return 10 + payload + 2 + (13 if packet[2] & _V2_SIGNED else 0)
    if magic == _MAGIC_V1:
        return 6 + payload + 2
    raise ValueError(f"not a MAVLink packet: starts with 0x{magic:02x}, not 0xfd or 0xfe")


class TlogWriter:
    """Writes both directions of one MAVLink link to a `.tlog`; thread-safe, flushed in the background."""

    def __init__(
        self, path: Path, file: io.FileIO, wall_clock_ns: Callable[[], int], flush_interval_s: float
    ) -> None:
        # Private: `open()` creates the file.
        self.path = path
        self._file = file
        self._clock = wall_clock_ns
        self._buffer = bytearray()
        self._lock = threading.Lock()  # the buffer
        self._io_lock = threading.Lock()  # the file: one flush at a time, in order
        self._closed = False
        self.record_count = 0
        self._flusher = PeriodicFlusher(self.flush, flush_interval_s, f"tlog-flush:{path.name}")
        self._flusher.start()

    @classmethod
    def open(
        cls,
        path: Path | str,
        *,
        wall_clock_ns: Callable[[], int] = time.time_ns,
        flush_interval_s: float = 1.0,
    ) -> TlogWriter:
        """Create `path` (it must not exist: a previous flight's log is never overwritten)."""
        path = Path(path)
        if not (
            isinstance(flush_interval_s, int | float)
            and math.isfinite(flush_interval_s)
            and flush_interval_s > 0
        ):
            raise ValueError(
                f"TlogWriter.open({path}): flush_interval_s must be > 0, got {flush_interval_s!r}"
            )
        try:
            # Unbuffered: this class is the buffer, and flush() must reach the OS in one step.
            file = path.open("xb", buffering=0)
        except OSError as exc:
            raise TlogError(f"cannot create tlog {path}: {exc}") from exc
        return cls(path, file, wall_clock_ns, float(flush_interval_s))

    def write_received(self, packet: bytes | bytearray | memoryview) -> None:
        """Record one whole MAVLink packet received from the flight controller."""
        self._append(packet, LINK_RECEIVED)

    def write_sent(self, packet: bytes | bytearray | memoryview) -> None:
        """Record one whole MAVLink packet the daemon sent."""
        self._append(packet, LINK_SENT)

    def flush(self) -> None:
        """Hand every record so far to the OS; after this returns, a kill -9 loses none of them."""
        with self._io_lock:
            with self._lock:
                if self._closed:
                    return
                data, self._buffer = self._buffer, bytearray()
            # Written outside `_lock`: a stalled disk must not block write_received/write_sent.
            self._write_all(data)

    def close(self) -> None:
        """Stop the flush thread, write what is left and close the file; idempotent."""
        if self._closed:
            return
        self._flusher.stop()
        with self._io_lock:
            with self._lock:
                if self._closed:
                    return
                self._closed = True
                data, self._buffer = self._buffer, bytearray()
            try:
                self._write_all(data)
            finally:
                self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _append(self, packet: bytes | bytearray | memoryview, link: int) -> None:
        expected = mavlink_packet_length(packet)
        if len(packet) != expected:
            # One packet per record: readers take the bytes after a packet as the next timestamp.
            raise ValueError(
                f"{self.path}: a record holds exactly one MAVLink packet; header says {expected} bytes, "
                f"got {len(packet)}"
            )
        usec = self._clock() // 1000
        if not 0 <= usec < 2**64:
            raise ValueError(f"{self.path}: wall clock gave {usec} us, not a uint64 time since the epoch")
        with self._lock:
            if self._closed:
                raise TlogError(f"tlog {self.path} is closed")
            if self._flusher.error is not None:
                raise TlogError(f"tlog {self.path}: background flush failed: {self._flusher.error!r}") from (
                    self._flusher.error
                )
            self._buffer += _TIMESTAMP.pack((usec & ~3) | link)
            self._buffer += packet
            self.record_count += 1

    def _write_all(self, data: bytearray) -> None:
        view = memoryview(data)
        written = 0
        while written < len(view):
            n = self._file.write(view[written:])
            if n is None:
                raise TlogError(f"tlog {self.path}: write would block")
            written += n
