"""The daemon's one hook into the flight log: what a live flight records, and where the recorder plugs in.

`FlightLogSink` is everything the daemon tells the log (raw MAVLink both ways, core inputs, tick outputs,
commands and ACKs, the firmware and its mode changes by name, phase changes, and with a `[swarm]` section
the peer messages both ways as their wire bytes and the peer link's counters, the peer tracks and what the
separation filter did). `start_flight_log` is the
single place that builds it: the MCAP bag (`edge.service.recorder.FlightRecorder`) and the `.tlog`
(`edge.service.tlog.TlogWriter`) of one flight, side by side in the configured directory:

    <log.directory>/<UTC start time>/       rosbag2 directory with the MCAP file and metadata.yaml
    <log.directory>/<UTC start time>.tlog   the raw link, for MAVProxy and mavlogdump

A log that fails mid-flight must not stop the flight: every call is guarded, the first failure of each
kind is logged with its traceback, and the rest are counted.

Of each tick the log keeps the estimates, the setpoint sent, and with peers the peer tracks at 10 Hz (on the
core's clock, `SWARM_LOG_PERIOD_NS`) and the separation filter's report at every tick it changed the
setpoint, at the first tick after that, and at 10 Hz while it ran with a peer within reach: every change it
made is recorded, and the rest is a fifth of the ticks, so a swarm of eight on the bench does not spend
its time encoding logs.
"""

from __future__ import annotations

import datetime
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Final, Protocol

from pymavlink import mavutil

from edge.core.pipeline import TickOutput
from edge.core.types import (
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Command,
    CoreInput,
    GpsFix,
    ImuReading,
    ObstacleScan,
    PeerRange,
    PeerState,
    RangeReading,
    VisionFrame,
)
from edge.service.bagcodec import MapDiffStatsSample, MapSnapshotSample, PeerLinkStatsSample, UwbStatsSample
from edge.service.config import EdgeConfig
from edge.service.recorder import FlightRecorder, RecorderError
from edge.service.tlog import TlogError, TlogWriter

log = logging.getLogger(__name__)

# A mode given as a number (a VehicleMode, whose values are ArduCopter's) is named as ArduCopter names it.
COPTER_MODE_NAMES: dict[int, str] = dict(mavutil.mode_mapping_acm)
#: The peer tracks (and an unchanged separation report) are recorded this often, on the core's clock.
SWARM_LOG_PERIOD_NS: Final = 100_000_000
_RECORDED_INPUTS = (
    GpsFix,
    RangeReading,
    BaroReading,
    ImuReading,
    AttitudeReading,
    AutopilotPosition,
    ObstacleScan,
    VisionFrame,
    PeerState,
    PeerRange,
)


class FlightLogStartError(Exception):
    """The flight log cannot be opened; the message names the path."""


class FlightLogSink(Protocol):
    """What the live daemon records. Implementations never raise from the recording calls."""

    @property
    def path(self) -> Path | None: ...

    def mavlink_received(self, packet: bytes) -> None: ...

    def mavlink_sent(self, packet: bytes) -> None: ...

    def core_input(self, x: CoreInput) -> None: ...

    def tick(self, out: TickOutput, setpoint_sent: bool) -> None: ...

    def command_sent(self, cmd: Command, confirmation: int) -> None: ...

    def command_ack(self, t_ns: int, cmd: Command, result: int) -> None: ...

    def mode(self, t_ns: int, mode: int | str, armed: bool) -> None:
        """A mode change: the firmware's own name of the mode (or a VehicleMode number)."""
        ...

    def firmware(self, t_ns: int, name: str, source: str) -> None:
        """The firmware the daemon flies (ardupilot, px4) and where it learnt it (heartbeat or config)."""
        ...

    def phase(self, t_ns: int, phase: str, detail: str) -> None: ...

    def peer_message(self, t_ns: int, direction: str, kind: str, wire: bytes) -> None: ...

    def peer_stats(self, stats: PeerLinkStatsSample) -> None: ...

    def uwb_stats(self, stats: UwbStatsSample) -> None: ...

    def map_snapshot(self, snapshot: MapSnapshotSample) -> None:
        """The occupancy map as .ot bytes with its statistics (`/edge/map/octomap`)."""
        ...

    def map_diffs(self, stats: MapDiffStatsSample) -> None:
        """The map sharing's counters and bytes/s (`/edge/map/diffs`)."""
        ...

    def close(self) -> None: ...


class NullFlightLog:
    """Records nothing (tests that look at the wire only)."""

    path: Path | None = None

    def mavlink_received(self, packet: bytes) -> None:
        pass

    def mavlink_sent(self, packet: bytes) -> None:
        pass

    def core_input(self, x: CoreInput) -> None:
        pass

    def tick(self, out: TickOutput, setpoint_sent: bool) -> None:
        pass

    def command_sent(self, cmd: Command, confirmation: int) -> None:
        pass

    def command_ack(self, t_ns: int, cmd: Command, result: int) -> None:
        pass

    def mode(self, t_ns: int, mode: int | str, armed: bool) -> None:
        pass

    def firmware(self, t_ns: int, name: str, source: str) -> None:
        pass

    def phase(self, t_ns: int, phase: str, detail: str) -> None:
        pass

    def peer_message(self, t_ns: int, direction: str, kind: str, wire: bytes) -> None:
        pass

    def peer_stats(self, stats: PeerLinkStatsSample) -> None:
        pass

    def uwb_stats(self, stats: UwbStatsSample) -> None:
        pass

    def map_snapshot(self, snapshot: MapSnapshotSample) -> None:
        pass

    def map_diffs(self, stats: MapDiffStatsSample) -> None:
        pass

    def close(self) -> None:
        pass


class RecorderFlightLog:
    """The MCAP flight recorder and the tlog writer of one flight behind `FlightLogSink`."""

    def __init__(self, recorder: FlightRecorder, tlog: TlogWriter) -> None:
        self.recorder = recorder
        self.tlog = tlog
        self.failures: dict[str, int] = {}
        self._next_swarm_ns: int | None = None
        self._separation_changed = False

    @property
    def path(self) -> Path | None:
        return Path(self.recorder.path)

    def _guard(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception:
            n = self.failures.get(what, 0) + 1
            self.failures[what] = n
            if n == 1:
                log.exception("flight log: %s failed (further failures of it are counted, not logged)", what)

    def mavlink_received(self, packet: bytes) -> None:
        self._guard("tlog received", lambda: self.tlog.write_received(packet))

    def mavlink_sent(self, packet: bytes) -> None:
        self._guard("tlog sent", lambda: self.tlog.write_sent(packet))

    def core_input(self, x: CoreInput) -> None:
        if isinstance(x, _RECORDED_INPUTS):
            self._guard(f"record_input({type(x).__name__})", lambda: self.recorder.record_input(x))

    def tick(self, out: TickOutput, setpoint_sent: bool) -> None:
        def record() -> None:
            self.recorder.record_altitude(out.altitude)
            self.recorder.record_horizontal(out.horizontal)
            if setpoint_sent and out.setpoint is not None:
                self.recorder.record_setpoint(out.setpoint)

        self._guard("record tick", record)
        if out.peers or out.separation is not None:
            self._guard("record tick (swarm)", lambda: self._record_swarm(out))

    def _record_swarm(self, out: TickOutput) -> None:
        t, due = out.t_ns, self._next_swarm_ns
        periodic = due is None or t >= due or due - t > SWARM_LOG_PERIOD_NS  # (a clock that jumped back)
        sep = out.separation
        changed = sep is not None and sep.changed
        if sep is not None and sep.peers > 0 and (changed or periodic or self._separation_changed):
            self.recorder.record_separation(sep)
        self._separation_changed = changed
        if out.peers and periodic:
            self.recorder.record_peer_tracks(t, out.peers)
        if periodic:
            self._next_swarm_ns = t + SWARM_LOG_PERIOD_NS

    def command_sent(self, cmd: Command, confirmation: int) -> None:
        # Retransmissions are in the tlog; the bag has what the core asked for.
        if confirmation == 0:
            self._guard("record_command", lambda: self.recorder.record_command(cmd))

    def command_ack(self, t_ns: int, cmd: Command, result: int) -> None:
        self._guard("record_ack", lambda: self.recorder.record_ack(t_ns, cmd, result))

    def mode(self, t_ns: int, mode: int | str, armed: bool) -> None:
        name = mode if isinstance(mode, str) else COPTER_MODE_NAMES.get(mode, f"MODE_{mode}")
        self._guard("record_mode", lambda: self.recorder.record_mode(t_ns, name, armed))

    def firmware(self, t_ns: int, name: str, source: str) -> None:
        self._guard("record_firmware", lambda: self.recorder.record_firmware(t_ns, name, source))

    def phase(self, t_ns: int, phase: str, detail: str) -> None:
        self._guard("record_mission_state", lambda: self.recorder.record_mission_state(t_ns, phase, detail))

    def peer_message(self, t_ns: int, direction: str, kind: str, wire: bytes) -> None:
        self._guard(
            f"record_peer_message({direction})",
            lambda: self.recorder.record_peer_message(t_ns, direction, kind, wire),
        )

    def peer_stats(self, stats: PeerLinkStatsSample) -> None:
        self._guard("record_peer_stats", lambda: self.recorder.record_peer_stats(stats))

    def uwb_stats(self, stats: UwbStatsSample) -> None:
        self._guard("record_uwb_stats", lambda: self.recorder.record_uwb_stats(stats))

    def map_snapshot(self, snapshot: MapSnapshotSample) -> None:
        self._guard("record_map", lambda: self.recorder.record_map(snapshot))

    def map_diffs(self, stats: MapDiffStatsSample) -> None:
        self._guard("record_map_diffs", lambda: self.recorder.record_map_diffs(stats))

    def close(self) -> None:
        # Both are closed even when one fails: each holds what it could write.
        for what, closer in (("close bag", self.recorder.close), ("close tlog", self.tlog.close)):
            self._guard(what, closer)


def flight_name(wall_clock_ns: int) -> str:
    t = datetime.datetime.fromtimestamp(wall_clock_ns / 1e9, tz=datetime.UTC)
    return t.strftime("%Y%m%dT%H%M%SZ")


def start_flight_log(
    config: EdgeConfig, *, wall_clock_ns: Callable[[], int] = time.time_ns
) -> RecorderFlightLog:
    """Create this flight's bag and tlog under `config.log.directory`; FlightLogStartError says why not."""
    directory = config.log.directory
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FlightLogStartError(f"cannot create log directory {directory}: {exc.strerror or exc}") from None
    base = flight_name(wall_clock_ns())
    name = base
    n = 1
    # Two starts within one second (a restart loop) must not collide: a log is never overwritten.
    while (directory / name).exists() or (directory / f"{name}.tlog").exists():
        n += 1
        name = f"{base}-{n}"
    try:
        recorder = FlightRecorder.open(
            directory / name, config.text, flush_interval_s=config.log.flush_interval_s
        )
    except (RecorderError, ValueError, TypeError) as exc:
        raise FlightLogStartError(str(exc)) from None
    try:
        tlog = TlogWriter.open(
            directory / f"{name}.tlog",
            wall_clock_ns=wall_clock_ns,
            flush_interval_s=config.log.flush_interval_s,
        )
    except (TlogError, ValueError) as exc:
        recorder.close()
        raise FlightLogStartError(str(exc)) from None
    log.info("flight log %s (+ .tlog), config sha256 %s", recorder.path, config.sha256)
    return RecorderFlightLog(recorder, tlog)
