"""The live daemon: the pure core driven over a real MAVLink link on the monotonic clock, under systemd.

It does what the lockstep driver (`hil/bench/lockstep_daemon.py`) does, with real I/O:

- announces itself as an onboard computer (HEARTBEAT at `service.heartbeat_hz`, compid 191), finds the
  autopilot, and asks for the message rates the core needs, again after every reconnect;
- feeds every decoded message to the core, stamped with the clock at reception, and ticks the core at
  `service.tick_hz`, sending the commands it asks for (ACK, retry and timeout live in the core);
- sends a setpoint only in a tick where the core produced one. Nothing here ever repeats an old one
  (MAVSDK issue 2346: a stack that resends the last setpoint keeps a vehicle flying after its app died).
  The one exception is PX4's launch: OFFBOARD engages only on a live stream, so from the core's request for
  guided flight until it flies its own setpoints the endpoint streams a fresh hold, then the takeoff climb,
  each tick (edge.links.firmware.OffboardLaunch; it ends for good once the core takes over);
  When the core stops producing, raises, or overruns its tick budget, the stream stops and the
  autopilot's own GUID_TIMEOUT takes over;
- watches the link (no autopilot HEARTBEAT for `link.link_timeout_s` is a loss), logs it, and keeps
  listening; stream transports reconnect by themselves in `Transport.maintain`;
- on SIGTERM hands the vehicle over in `safety.on_sigterm` (DO_SET_MODE LOITER or LAND, waiting up to
  `safety.handover_timeout_s` for the ACK), closes the flight log and exits 0;
- tells systemd READY=1 once the autopilot is found and the log is open, WATCHDOG=1 from healthy ticks
  only (a hung or overrunning core gets the service restarted), STATUS= with the mission phase;
- with a `[perception]` section, starts the detector (`edge.perception.runtime`: its own capture and
  inference threads, off the control path) and polls it at every tick without waiting: a new result or
  a change of health goes to the core, and into the flight log, as a `VisionFrame`. Health changes are
  logged (unhealthy with the reason, and back); while vision is unhealthy the core gets no detections
  and control goes on without them. The camera reopens itself with back-off; closed at shutdown;
- with a `[swarm]` section, opens the peer link (`edge.swarm.zenoh_link.ZenohPeerLink`) after the flight
  log, polls it at every tick (authenticated, decoded, clock-corrected `PeerState`s go to the core's
  `handle` and into the flight log as inputs), broadcasts its own state at `swarm.state_rate_hz` from the
  tick's estimates and phase (once the autopilot's attitude gives a heading), and its `uav` detections
  with each new frame that has some. The peers' target observations and claims go to the core too
  (`edge.swarm.link.core_input`), and what the mission has for its peers (`TickOutput.peer_sends`: its
  own observations and claims, the swarm target mission's auction) is sent after each tick. Every peer
  message sent and accepted is recorded as its wire bytes, the link's counters once a second. A link
  that fails is closed and the vehicle flies on alone;
- with a `[uwb]` section, reads the ranging radio (`edge.links.uwb.UwbDriver` on its serial port, a task of
  the task group): its ranges to the roster's vehicles are queued and handed to the core's `handle` (and
  into the flight log as inputs) at the next tick, with the driver's counters (bad frames, impossible
  ranges, unknown radios) on /edge/uwb/stats once a second. A radio that is absent or unplugged is
  retried with back-off; a driver that raises is closed and the vehicle flies on without ranges;
- with a `[mapping]` section, builds the occupancy map in its own thread (`edge.mapping.feed`: the core
  feeds it each scan with the downward range and its pose, and hands the newest map view to the
  mission); `edge.service.mapservice` puts depth frames into it, its snapshots into the flight log, its
  health into the log, and at the end writes the map file. A map that fails never stops the flight.
  With a `[swarm]` too (and `[mapping] share_diffs`, on by default) the map thread takes the cells its
  scans changed every `mapping.diff_period_s` and they go out after the tick as signed `mapdiff` messages;
  the roster peers' `mapdiff` messages are handed to the map thread, which fuses them into the map (a bad
  one is dropped and counted there). The bytes/s and the counters go to `/edge/map/diffs`;
- with a `[live]` section, starts the live view (`edge.live.view`: a Foxglove WebSocket server on
  live.host:live.port; a port already taken exits 2 at start, naming it) and hands it every tick's output:
  its fused pose, its peer tracks and what the separation filter did, published at live.rate_hz without
  waiting and only to subscribed clients; a publishing failure is counted and logged, never raised.

One task owns the core: it waits for a datagram until the next tick or heartbeat is due, so every wait
has a deadline and no lock is needed. A core that hangs for ever blocks that task, and with it every
send and every watchdog ping: the vehicle's GUID_TIMEOUT and systemd's WatchdogSec take over.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final, Protocol

from edge.core.commands import CommandOutcome, CommandTracker
from edge.core.pipeline import Core, TickOutput
from edge.core.types import (
    AttitudeReading,
    Command,
    CommandAck,
    CommandKind,
    CoreInput,
    PeerRange,
    PeerState,
    StatusText,
    VehicleStatus,
)
from edge.links.can_link import CanLinkError, DroneCanLink, open_bus
from edge.links.mavlink_endpoint import MAV_CMD_FOR, MavlinkEndpoint
from edge.links.signing import SigningKeyError, load_signing_key, signing_timestamp
from edge.links.transport import Transport, TransportError, create_transport
from edge.links.uwb import UwbDriver, UwbFrameDecoder
from edge.mapping.diffs import MapDiff
from edge.perception.types import PerceptionConfigError, PerceptionHealth, PerceptionOutput
from edge.service.bagcodec import PeerLinkStatsSample, UwbStatsSample
from edge.service.config import HANDOVER_MODES, EdgeConfig
from edge.service.logsink import FlightLogSink, FlightLogStartError, start_flight_log
from edge.service.mapservice import DepthSource, MapService
from edge.service.notify import SystemdNotifier
from edge.swarm.kinds import MAPDIFF, STATE, UAV
from edge.swarm.link import PeerLink, core_input, outgoing
from edge.swarm.messages import Payload, UavSightings, own_state

if TYPE_CHECKING:
    from edge.live.view import CorePublisher, LiveView

log = logging.getLogger(__name__)

NS: Final = 1_000_000_000
EXIT_OK: Final = 0
EXIT_FAILURE: Final = 1
EXIT_USAGE: Final = 2  # a bad input found at start: the live view's port already taken
MAV_CMD_DO_SET_MODE: Final = 176
MAV_RESULT_ACCEPTED: Final = 0
# How long after an accepted handover to wait for a HEARTBEAT that shows the new mode (logged only).
_CONFIRM_S: Final = 1.5
_HANDOVER_RETRY_S: Final = 0.5
_PEER_STATS_PERIOD_NS: Final = NS
# A peer counts as heard (systemd STATUS) while its last state is younger than this.
_PEER_HEARD_NS: Final = 3 * NS
_UWB_STATS_PERIOD_NS: Final = NS
# Ranges held for the core task between two ticks; beyond this (a core that stalls) the oldest go.
_UWB_QUEUE_MAX: Final = 4096
# pymavlink's idle expectation: a MAVLink 1 header and CRC (HEADER_LEN_V1 + 2).


class DaemonError(Exception):
    """The daemon cannot start (signing key, link, flight log); the message names what and where."""


class PerceptionLike(Protocol):
    """What the daemon needs of the detector (`edge.perception.runtime.PerceptionRuntime`)."""

    def poll(self) -> PerceptionOutput: ...

    def close(self) -> None: ...


class CoreLike(Protocol):
    """What the daemon needs of the core (`edge.core.pipeline.Core`; tests pass instrumented ones)."""

    def handle(self, x: CoreInput) -> None: ...

    def tick(self, t_ns: int) -> TickOutput: ...

    def connected(self, t_ns: int) -> bool: ...


@dataclass(slots=True)
class DaemonStats:
    ticks: int = 0
    overruns: int = 0
    setpoints_sent: int = 0
    stale_setpoints_dropped: int = 0
    commands_sent: int = 0
    rate_requests: int = 0
    link_losses: int = 0
    watchdog_pings: int = 0
    endpoint_errors: int = 0
    truncated_frames: int = 0
    vision_frames: int = 0  # VisionFrames handed to the core (new results and health changes)
    vision_health_changes: int = 0
    peer_states: int = 0  # PeerStates handed to the core
    peer_mission_inputs: int = 0  # peers' target observations and claims handed to the core
    peer_mission_sent: int = 0  # the mission's own sent (TickOutput.peer_sends)
    peer_states_sent: int = 0
    peer_link_failures: int = 0
    peer_map_diffs: int = 0  # peers' map diffs handed to the map thread
    map_diffs_sent: int = 0  # this vehicle's map diff messages sent
    uwb_ranges: int = 0  # UWB ranges handed to the core
    uwb_queue_dropped: int = 0  # ranges dropped because the core task fell behind the radio
    uwb_failures: int = 0  # the radio driver raised (it is then closed)


@dataclass(frozen=True, slots=True)
class HandoverResult:
    mode: str
    outcome: CommandOutcome | None  # None: nothing was sent (no link, or the vehicle was disarmed)
    confirmed: bool  # a HEARTBEAT showed the mode afterwards
    reason: str


class EdgeDaemon:
    """One vehicle's live daemon: `await run()` flies until SIGTERM or `request_stop`, gives the exit code."""

    def __init__(
        self,
        config: EdgeConfig,
        *,
        transport: Transport | None = None,
        core: CoreLike | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock_ns: Callable[[], int] = time.time_ns,
        notifier: SystemdNotifier | None = None,
        flight_log: Callable[[EdgeConfig], FlightLogSink] | None = None,
        install_signal_handlers: bool = False,
        can: DroneCanLink | None = None,
        perception: PerceptionLike | None = None,
        peer_link: PeerLink | None = None,
        live: LiveView | None = None,
        depth: DepthSource | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.wall_clock_ns = wall_clock_ns
        key: bytes | None = None
        if config.link.signing_key_file is not None:
            try:
                key = load_signing_key(config.link.signing_key_file)
            except SigningKeyError as exc:
                raise DaemonError(f"link.signing_key_file: {exc}") from None
        try:
            self.transport = transport or create_transport(
                config.link.url,
                reconnect_min_s=config.link.reconnect_min_s,
                reconnect_max_s=config.link.reconnect_max_s,
            )
        except TransportError as exc:
            raise DaemonError(f"link.url: {exc}") from None
        self.endpoint = MavlinkEndpoint(
            sysid=config.link.companion_sysid,
            target_sysid=config.link.target_sysid,
            signing_key=key,
            firmware=config.link.firmware_or_none,
        )
        if key is not None:
            # The signing timestamp is wall-clock time: a peer refuses a new stream 60 s behind its own.
            self.endpoint.mav.signing.timestamp = signing_timestamp(wall_clock_ns() / NS)
        self.endpoint.mav.set_callback(self._on_packet)
        # The occupancy map, in its own thread, fed by the core (only for a core built here).
        self.map: MapService | None = None
        if core is None and config.mapping is not None:
            from edge.mapping.occupancy import MapError

            cam = config.mapping.depth
            if depth is None and cam is not None and cam.url:
                from edge.mapping.depth_stream import HttpDepthSource

                depth = HttpDepthSource(cam.url, clock)
            try:
                # the frontiers the mission's (its flight band, its camera's viewpoints), as on the benches
                map_feed = config.start_map_feed(threaded=True)
                self.map = MapService(map_feed, depth)
            except MapError as exc:  # check-config passed: the prior map changed since
                if depth is not None:
                    depth.close()
                raise DaemonError(f"mapping.prior_map_file: {exc}") from None
        feed = self.map.feed if self.map is not None else None
        self.core: CoreLike = core or Core(config.core_config(), config.build_mission(), feed)
        self.can: DroneCanLink | None = can
        if self.can is None and config.can is not None:
            try:
                bus = open_bus(config.can.interface, config.can.channel, config.can.bitrate)
            except CanLinkError as exc:
                raise DaemonError(f"can: {exc}") from None
            self.can = DroneCanLink(bus, clock_ns=clock)
        self.notifier = notifier or SystemdNotifier()
        # Started in run(), after the flight log, unless a test hands one in.
        self.perception: PerceptionLike | None = perception
        self._vision_status: str | None = None
        self._vision_frame_t_ns = -1
        self._vision_unhealthy_since_ns: int | None = None
        self._vision_was_healthy = False
        self._vision_poll_failed = False
        # Opened in run(), after the flight log, unless a test hands one in.
        self.peer_link: PeerLink | None = peer_link
        self._last_attitude: AttitudeReading | None = None
        # The live view (Foxglove WebSocket), started in run() with a [live] section unless handed in.
        self.live: LiveView | None = live
        self._live_pub: CorePublisher | None = None
        rate = config.swarm.state_rate_hz if config.swarm is not None else 10.0
        self._state_ns = round(NS / rate)
        self._next_state_ns: int | None = None
        self._next_peer_stats_ns: int | None = None
        self._peers_heard: dict[int, int] = {}
        # The ranging radio; read in run()'s task group, its ranges handed over at each tick.
        self.uwb: UwbDriver | None = None
        self._uwb_ranges: deque[PeerRange] = deque()
        self._next_uwb_stats_ns: int | None = None
        if config.uwb is not None and config.swarm is not None:
            u, s = config.uwb, config.swarm
            try:
                decoder = UwbFrameDecoder(s.vehicle_id, s.ids, u.max_range_m, radio_ids=u.radio_ids)
                self.uwb = UwbDriver(
                    u.url,
                    decoder,
                    clock,
                    reconnect_min_s=u.reconnect_min_s,
                    reconnect_max_s=u.reconnect_max_s,
                )
            except (TransportError, ValueError) as exc:
                raise DaemonError(f"uwb: {exc}") from None
        self._open_log = flight_log or (lambda c: start_flight_log(c, wall_clock_ns=wall_clock_ns))
        self.flight_log: FlightLogSink | None = None
        self.install_signal_handlers = install_signal_handlers
        self.stats = DaemonStats()
        self.phase = ""
        self.link_up = False
        self.ready = False
        self.handover: HandoverResult | None = None
        self._stop = asyncio.Event()
        self._stop_reason = ""
        self._exit_code = EXIT_OK
        self._core_failed = False
        self._t0_ns = clock()
        self._tick_ns = round(NS / config.service.tick_hz)
        self._hb_ns = round(NS / config.service.heartbeat_hz)
        self._budget_ns = round(config.service.tick_budget_s * NS)
        interval = self.notifier.watchdog_interval_s
        # systemd's advice: ping at half the watchdog period.
        self._watchdog_ns = round(interval * NS / 2) if interval else NS
        self._last_ping_ns: int | None = None
        self._pinned_source: str | None = None
        self._lost_at_ns: int | None = None
        self._ever_connected = False
        self._last_status: VehicleStatus | None = None
        self._logged_firmware: str | None = None
        self._sent_commands: dict[int, Command] = {}
        self._handover_tracker: CommandTracker | None = None
        self._handover_outcome: CommandOutcome | None = None

    # ------------------------------------------------------------------ lifecycle
    def request_stop(self, reason: str = "stop requested") -> None:
        """What SIGTERM does: stop ticking, hand the vehicle over, close the log, exit 0."""
        if self._stop.is_set():
            log.info("%s: already stopping", reason)
            return
        log.info("%s: stopping; the vehicle is handed over in %s", reason, self.config.safety.on_sigterm)
        self._stop_reason = reason
        self.notifier.stopping(f"{reason}: handing over in {self.config.safety.on_sigterm}")
        self._stop.set()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        signals = (signal.SIGTERM, signal.SIGINT) if self.install_signal_handlers else ()
        for sig in signals:
            loop.add_signal_handler(sig, self.request_stop, sig.name)
        try:
            try:
                await self.transport.open()
            except TransportError as exc:
                log.error("cannot open the link: %s", exc)
                return EXIT_FAILURE
            try:
                self.flight_log = self._open_log(self.config)
            except FlightLogStartError as exc:
                log.error("cannot open the flight log: %s", exc)
                return EXIT_FAILURE
            if self.perception is None and self.config.perception is not None:
                from edge.perception.runtime import start_perception

                try:
                    self.perception = start_perception(self.config.perception, clock_ns=self.clock)
                except PerceptionConfigError as exc:
                    # check-config passed; the file changed since (or onnxruntime refuses it now).
                    log.error("perception: %s", exc)
                    return EXIT_FAILURE
                log.info("perception started: camera %s", self.config.perception.source)
            if self.peer_link is None and self.config.swarm is not None:
                from edge.swarm.auth import SwarmKeyError
                from edge.swarm.zenoh_link import PeerLinkError, ZenohPeerLink

                try:
                    self.peer_link = ZenohPeerLink(
                        self.config.swarm, clock=self.clock, wall_clock_ns=self.wall_clock_ns
                    )
                except (SwarmKeyError, PeerLinkError) as exc:
                    log.error("swarm: %s", exc)
                    return EXIT_FAILURE
            if self.config.live is not None or self.live is not None:
                code = self._start_live()
                if code is not None:
                    return code
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.transport.maintain(), name="edge-link")
                tg.create_task(self._main(), name="edge-core")
                if self.uwb is not None:
                    tg.create_task(self._read_uwb(self.uwb), name="edge-uwb")
            return self._exit_code
        finally:
            self.transport.close()
            if self.can is not None:
                self.can.close()
            if self.perception is not None:
                self.perception.close()
            if self.peer_link is not None:
                self._close_peer_link()
            if self.uwb is not None:
                self._close_uwb(self.uwb)
            if self.live is not None:
                self.live.close()
            if self.map is not None:
                self.map.close(self.flight_log)
            if self.flight_log is not None:
                self.flight_log.close()
                log.info("flight log closed: %s", self.flight_log.path)
            for sig in signals:
                loop.remove_signal_handler(sig)
            log.info("daemon stopped: %s", self.stats)
            self.notifier.close()

    async def _main(self) -> None:
        try:
            await self._fly()
            if self._stop.is_set():
                self.handover = await self._handover()
        finally:
            # maintain() returns once the transport is closed: that ends the task group.
            self.transport.close()
            if self.uwb is not None:
                self.uwb.close()  # and the radio's reader with it

    def _start_live(self) -> int | None:
        """The live view's server and this vehicle's publisher; EXIT_USAGE when the server cannot start."""
        from edge.live.view import CorePublisher, LiveView, LiveViewError

        c = self.config
        # The swarm's id for it, else its autopilot's sysid (1 when the config leaves it to discovery).
        vehicle_id = c.swarm.vehicle_id if c.swarm is not None else c.link.target_sysid or 1
        if self.live is None and c.live is not None:
            try:
                self.live = LiveView.from_config(c.live, f"edge uav{vehicle_id}")
            except LiveViewError as exc:
                log.error("live.port: %s", exc)
                return EXIT_USAGE
        if self.live is not None:
            ground_down_m = c.origin.alt_msl_m - c.origin.ground_m
            self._live_pub = CorePublisher(self.live, vehicle_id, ground_down_m, own_scene=True)
        return None

    # ------------------------------------------------------------------ the loop
    async def _fly(self) -> None:
        period = self._tick_ns
        now = self.clock()
        next_tick, next_hb = now, now
        while not self._stop.is_set():
            now = self.clock()
            wait_ns = min(next_tick, next_hb) - now
            try:
                data, source = await self.transport.recv(min(max(wait_ns, 0), period) / NS)
            except TimeoutError:
                pass
            else:
                self._receive(data, source, self.clock())
                if self._core_failed:
                    return
            self._poll_can()
            if self._core_failed:
                return
            now = self.clock()
            # A clock that jumped back is met by re-arming the schedules from now, never by waiting it out.
            if now >= next_hb or next_hb - now > self._hb_ns:
                self._send(self.endpoint.heartbeat())
                # Beside each HEARTBEAT: its answer keeps the autopilot's clock offset (sample times).
                self._send(self.endpoint.timesync_request(now))
                next_hb = now + self._hb_ns
            self._watch_link(now)
            if now >= next_tick or next_tick - now > period:
                self._poll_vision(now)
                if self._core_failed:
                    return
                self._poll_peers(now)
                if self._core_failed:
                    return
                self._poll_uwb(now)
                if self._core_failed:
                    return
                if not self._tick(now):
                    return
                next_tick = next_tick + period if 0 <= now - next_tick < period else now + period

    def _send(self, packet: bytes) -> None:
        self.transport.send(packet)
        if self.flight_log is not None:
            self.flight_log.mavlink_sent(packet)

    def _on_packet(self, msg: object) -> None:
        """pymavlink's callback for every parsed packet: the tlog gets each good one verbatim."""
        get_type = getattr(msg, "get_type", None)
        if self.flight_log is not None and get_type is not None and get_type() != "BAD_DATA":
            self.flight_log.mavlink_received(bytes(msg.get_msgbuf()))  # type: ignore[attr-defined]

    def _feed(self, data: bytes, t_ns: int, source: str) -> list[CoreInput]:
        before = self.endpoint.counters.truncated_frames
        inputs = self.endpoint.feed(data, t_ns, source, datagram=self.transport.datagrams)
        self.stats.truncated_frames += self.endpoint.counters.truncated_frames - before
        return inputs

    def _receive(self, data: bytes, source: str, t_ns: int) -> None:
        try:
            inputs = self._feed(data, t_ns, source)
        except Exception:
            # The endpoint answers garbage with BAD_DATA counts; anything it raises on is still garbage.
            self.stats.endpoint_errors += 1
            if self.stats.endpoint_errors == 1:
                log.exception("datagram from %s could not be decoded (further ones are counted)", source)
            return
        self._deliver(inputs, source)

    def _poll_can(self) -> None:
        """Take what the DroneCAN rangefinder (and GNSS) put on the bus since the last look."""
        if self.can is not None:
            self._deliver(self.can.poll(0.0), "can")

    def _poll_vision(self, now: int) -> None:
        """Take the detector's latest result without waiting; hand it on when it is new or health changed."""
        rt = self.perception
        if rt is None or self._vision_poll_failed:
            return
        try:
            out = rt.poll()
        except Exception:
            # poll() only reads what the threads left; a raise is a bug there: fly on without vision.
            log.exception("perception: poll raised; flying on without vision")
            self._vision_poll_failed = True
            return
        status = out.health.status.value
        changed = status != self._vision_status
        if changed:
            self._on_vision_health(now, out.health)
        if changed or out.t_ns != self._vision_frame_t_ns:
            self._vision_frame_t_ns = out.t_ns
            self.stats.vision_frames += 1
            frame = out.vision_frame(now)
            self._deliver([frame], "camera")
            uavs = tuple(o for o in frame.observations if o.class_name == "uav")
            att = self._last_attitude
            if uavs and att is not None and self.peer_link is not None:
                self._peer_send(UAV, UavSightings(frame.frame_t_ns, att.euler_rad, uavs), now)

    def _on_vision_health(self, now: int, h: PerceptionHealth) -> None:
        before = self._vision_status
        if before is not None:
            self.stats.vision_health_changes += 1
        since = self._vision_unhealthy_since_ns
        since = now if since is None else since
        detail = f" ({h.detail})" if h.detail else ""
        if h.healthy:
            if self._vision_was_healthy:
                log.info(
                    "vision healthy again after %.1f s unhealthy (last %s; %d camera reopen attempts so far)",
                    (now - since) / NS,
                    before,
                    h.reopen_attempts,
                )
            else:
                log.info(
                    "vision healthy: frames from %s after %.1f s", self._camera_name(), (now - since) / NS
                )
            self._vision_was_healthy = True
            self._vision_unhealthy_since_ns = None
        else:
            self._vision_unhealthy_since_ns = since
            if h.status.value == "starting":
                log.info("vision starting%s", detail)
            else:
                log.warning("vision unhealthy: %s%s; control goes on without vision", h.status.value, detail)
        self._vision_status = h.status.value
        self.notifier.status(self._status_line())

    def _camera_name(self) -> str:
        return self.config.perception.source if self.config.perception is not None else "the camera"

    # ------------------------------------------------------------------ the ranging radio
    async def _read_uwb(self, driver: UwbDriver) -> None:
        """The radio's reader task: ranges are queued here, the core task hands them over at its tick."""
        try:
            await driver.run(self._on_range)
        except Exception:
            # The driver promises never to raise on data; if it does, it is broken: fly on without ranges.
            self.stats.uwb_failures += 1
            log.exception("uwb: the radio driver raised; flying on without ranges")
            driver.close()

    def _on_range(self, r: PeerRange) -> None:
        q = self._uwb_ranges
        if len(q) >= _UWB_QUEUE_MAX:
            q.popleft()
            self.stats.uwb_queue_dropped += 1
        q.append(r)

    def _poll_uwb(self, now: int) -> None:
        """Hand the ranges read since the last tick to the core (and the log); the counters once a second."""
        driver = self.uwb
        if driver is None:
            return
        if self._uwb_ranges:
            ranges = list(self._uwb_ranges)
            self._uwb_ranges.clear()
            self.stats.uwb_ranges += len(ranges)
            self._deliver(ranges, "uwb")
        due = self._next_uwb_stats_ns
        if due is None or now >= due or due - now > _UWB_STATS_PERIOD_NS:
            self._next_uwb_stats_ns = now + _UWB_STATS_PERIOD_NS
            self._log_uwb_stats(driver, now)

    def _log_uwb_stats(self, driver: UwbDriver, now: int) -> None:
        if self.flight_log is None:
            return
        c = driver.counters
        self.flight_log.uwb_stats(
            UwbStatsSample(
                now,
                c.frames,
                c.ranges,
                c.garbage_bytes,
                c.bad_length,
                c.bad_crc,
                c.impossible_range,
                c.unknown_radio,
                self.stats.uwb_queue_dropped,
            )
        )

    def _close_uwb(self, driver: UwbDriver) -> None:
        driver.close()
        self._log_uwb_stats(driver, self.clock())  # the final counters
        log.info("uwb radio closed: %s (queue dropped %d)", driver.counters, self.stats.uwb_queue_dropped)

    # ------------------------------------------------------------------ the peer link
    def _poll_peers(self, now: int) -> None:
        """Take what the peers sent since the last tick; their states go to the core and the log."""
        link = self.peer_link
        if link is None:
            return
        try:
            messages = link.poll(now)
        except Exception:
            self._peer_link_failed("poll")
            return
        log_ = self.flight_log
        inputs: list[CoreInput] = []
        for m in messages:
            if log_ is not None:
                log_.peer_message(m.received_t_ns, "rx", m.kind, m.wire)
            if isinstance(m.payload, MapDiff):
                if self.map is not None:
                    self.map.on_peer_diff(now, m.payload)
                    self.stats.peer_map_diffs += 1
                continue
            x = core_input(m)
            if isinstance(x, PeerState):
                if m.sender_id not in self._peers_heard:
                    log.info("peer %d heard (%s)", m.sender_id, x.phase)
                self._peers_heard[m.sender_id] = now
                self.stats.peer_states += 1
            elif x is not None:
                self.stats.peer_mission_inputs += 1
            if x is not None:
                inputs.append(x)
        self._deliver(inputs, "peer")
        self._flush_peer_log(now)

    def _publish_state(self, now: int, out: TickOutput) -> None:
        """Broadcast this vehicle's state from the tick's estimates, at swarm.state_rate_hz."""
        att, due, period = self._last_attitude, self._next_state_ns, self._state_ns
        if self.peer_link is None or att is None or (due is not None and 0 < due - now <= period):
            return
        # On schedule, or re-armed from now after a gap or a clock that jumped back.
        self._next_state_ns = due + period if due is not None and 0 <= now - due < period else now + period
        origin = self.config.origin
        state = own_state(
            out.altitude, out.horizontal, att.euler_rad[2], out.phase, origin.alt_msl_m - origin.ground_m
        )
        if self._peer_send(STATE, state, now):
            self.stats.peer_states_sent += 1

    def _send_map_diff(self, part: MapDiff, now: int) -> bytes | None:
        wire = self._peer_send(MAPDIFF, part, now)
        if wire is not None:
            self.stats.map_diffs_sent += 1
        return wire

    def _peer_send(self, kind: str, payload: Payload, now: int) -> bytes | None:
        link = self.peer_link
        if link is None:
            return None
        try:
            wire = link.send(kind, payload, now)
        except Exception:
            self._peer_link_failed("send")
            return None
        self._flush_peer_log(now)
        return wire

    def _flush_peer_log(self, now: int) -> None:
        """What the link sent (its own timesync too) into the log; its counters once a second."""
        link, log_ = self.peer_link, self.flight_log
        if link is None or log_ is None:
            return
        for sent in link.take_sent():
            log_.peer_message(sent.t_ns, "tx", sent.kind, sent.wire)
        due = self._next_peer_stats_ns
        if due is None or now >= due or due - now > _PEER_STATS_PERIOD_NS:
            self._next_peer_stats_ns = now + _PEER_STATS_PERIOD_NS
            self._log_peer_stats(link, now)

    def _log_peer_stats(self, link: PeerLink, now: int) -> None:
        if self.flight_log is None:
            return
        st = link.stats
        self.flight_log.peer_stats(
            PeerLinkStatsSample(
                now,
                st.messages_sent,
                st.bytes_sent,
                st.messages_received,
                st.bytes_received,
                tuple(st.drops.items()),
            )
        )

    def _peer_link_failed(self, what: str) -> None:
        # The link promises never to raise on data; if it does, it is broken: fly on alone.
        self.stats.peer_link_failures += 1
        log.exception("swarm: the peer link raised in %s; closing it and flying on without peers", what)
        self._close_peer_link()
        self.peer_link = None

    def _close_peer_link(self) -> None:
        link = self.peer_link
        if link is None:
            return
        try:
            for sent in link.take_sent():
                if self.flight_log is not None:
                    self.flight_log.peer_message(sent.t_ns, "tx", sent.kind, sent.wire)
            self._log_peer_stats(link, self.clock())  # the final counters
            link.close()
        except Exception:
            log.exception("swarm: closing the peer link failed")
        log.info("peer link closed: %s", link.stats)

    def peers_heard(self, now: int) -> int:
        return sum(1 for t in self._peers_heard.values() if now - t <= _PEER_HEARD_NS)

    def _deliver(self, inputs: Sequence[CoreInput], source: str) -> None:
        for x in inputs:
            if isinstance(x, AttitudeReading):
                self._last_attitude = x
            if isinstance(x, VehicleStatus):
                self._on_status(x, source)
            elif isinstance(x, CommandAck):
                self._on_ack(x)
            elif isinstance(x, StatusText):
                log.info("autopilot says [%d]: %s", x.severity, x.text)
            if self.flight_log is not None:
                self.flight_log.core_input(x)
            try:
                self.core.handle(x)
            except Exception:
                # The core promises never to raise on data; if it does, it is broken like a raising tick.
                log.exception("the core raised on %r: stopping the setpoint stream; exiting with failure", x)
                self._core_failed = True
                self._exit_code = EXIT_FAILURE
                return

    def _on_status(self, x: VehicleStatus, source: str) -> None:
        if self._pinned_source is None:
            try:
                self.transport.pin_peer(source)
            except TransportError as exc:
                log.warning("%s", exc)
            else:
                self._pinned_source = source
        last = self._last_status
        firmware = self.endpoint.firmware
        if firmware is not None and self._logged_firmware is None and self.flight_log is not None:
            self._logged_firmware = firmware.value
            source = "config" if self.config.link.firmware_or_none is not None else "heartbeat"
            self.flight_log.firmware(x.t_ns, firmware.value, source)
        if last is None or last.autopilot_mode != x.autopilot_mode or last.armed != x.armed:
            log.info(
                "autopilot sysid %d: %s %s, %s",
                x.sysid,
                firmware.value if firmware is not None else "(firmware not flown)",
                x.autopilot_mode or f"mode {x.mode}",
                "armed" if x.armed else "disarmed",
            )
            if self.flight_log is not None:
                self.flight_log.mode(x.t_ns, x.autopilot_mode or f"MODE_{x.mode}", x.armed)
        self._last_status = x

    def _on_ack(self, x: CommandAck) -> None:
        cmd = self._sent_commands.get(x.mav_cmd)
        if cmd is not None and self.flight_log is not None:
            self.flight_log.command_ack(x.t_ns, cmd, x.result)
        if self._handover_tracker is not None and x.mav_cmd == MAV_CMD_DO_SET_MODE:
            outcome = self._handover_tracker.on_ack(x.mav_cmd, x.result, x.t_ns)
            if outcome is not None:
                self._handover_outcome = outcome

    def _watch_link(self, now: int) -> None:
        up = self.core.connected(now)
        if up and not self.link_up:
            sysid = self._last_status.sysid if self._last_status is not None else self.endpoint.target_sysid
            if self._ever_connected:
                down_s = (now - self._lost_at_ns) / NS if self._lost_at_ns is not None else 0.0
                log.warning(
                    "link back after %.1f s (sysid %s): requesting message rates again", down_s, sysid
                )
            else:
                log.info(
                    "autopilot sysid %s found at %s: requesting message rates", sysid, self._pinned_source
                )
            for packet in self.endpoint.request_rates():
                self._send(packet)
            self.stats.rate_requests += 1
            self.link_up = True
            self._ever_connected = True
            if not self.ready and self.flight_log is not None:
                self.ready = True
                self.notifier.ready(self._status_line())
            else:
                self.notifier.status(self._status_line())
        elif not up and self.link_up:
            self.link_up = False
            self._lost_at_ns = now
            self.stats.link_losses += 1
            log.warning(
                "link lost: no HEARTBEAT from the autopilot for %.1f s; listening for it to come back",
                self.config.link.link_timeout_s,
            )
            self.notifier.status(self._status_line())

    def _status_line(self) -> str:
        link = "up" if self.link_up else "down"
        line = f"phase {self.phase or 'starting'}; link {link}; {self.config.mission.kind}"
        if self.perception is not None:
            line += f"; vision {self._vision_status or 'starting'}"
        if self.config.swarm is not None:
            line += f"; peers {self.peers_heard(self.clock())}/{len(self.config.swarm.roster) - 1}"
        if self.uwb is not None:
            line += f"; uwb {'up' if self.uwb.transport.connected else 'down'}"
        if self.map is not None:
            line += f"; map {self.map.status()}"
        return line

    def _tick(self, now: int) -> bool:
        """Tick the core once; False when it raised (the daemon then exits for systemd to restart it)."""
        started = self.clock()
        try:
            out = self.core.tick(now)
        except Exception:
            log.exception(
                "the core raised in its tick: setpoint stream stopped (the autopilot's GUID_TIMEOUT takes "
                "over); exiting with failure"
            )
            self._core_failed = True
            self._exit_code = EXIT_FAILURE
            return False
        elapsed = self.clock() - started
        overrun = elapsed > self._budget_ns
        self.stats.ticks += 1
        for send in out.sends:
            self._sent_commands[MAV_CMD_FOR[send.command.kind]] = send.command
            packet = self.endpoint.command(send.command, send.confirmation)
            if packet:
                self._send(packet)
            self.stats.commands_sent += 1
            if self.flight_log is not None:
                self.flight_log.command_sent(send.command, send.confirmation)
        # Commands the firmware table answered itself (a refusal, PX4's OFFBOARD takeoff).
        self._deliver(self.endpoint.pending_inputs(now), "firmware")
        if self._core_failed:
            return False
        sent = False
        if overrun:
            if out.setpoint is not None:
                # Computed on inputs that are now `elapsed` old: stale, so it is not sent.
                self.stats.stale_setpoints_dropped += 1
        else:
            # The core's setpoint, or on PX4 the launch stream OFFBOARD needs until the core flies its own.
            sp = self.endpoint.outgoing_setpoint(now, out.setpoint)
            if sp is not None:
                boot_ms = (now - self._t0_ns) // 1_000_000
                self._send(self.endpoint.setpoint(sp, boot_ms))
                self.stats.setpoints_sent += 1
                sent = out.setpoint is not None
        if self.flight_log is not None:
            self.flight_log.tick(out, sent)
        if self.map is not None:  # never raises, never waits
            self.map.poll(now, self.flight_log)
        if not overrun:
            self._publish_state(now, out)
            if self.map is not None and self.peer_link is not None:  # the diffs wait out an overrun
                self.map.share(now, lambda part: self._send_map_diff(part, now))
        for x in out.peer_sends:  # target observations and claims: late ones still inform the peers
            kind, payload = outgoing(x)
            if self._peer_send(kind, payload, now):
                self.stats.peer_mission_sent += 1
        if self._live_pub is not None:  # guarded: it never raises, never waits
            att = self._last_attitude
            self._live_pub.tick(out, att.euler_rad if att is not None else None)
        if out.phase != self.phase:
            detail = out.phase_detail
            log.info(
                "mission phase %s -> %s%s", self.phase or "start", out.phase, f" ({detail})" if detail else ""
            )
            self.phase = out.phase
            if self.flight_log is not None:
                self.flight_log.phase(now, out.phase, detail)
            self.notifier.status(self._status_line())
        if overrun:
            self.stats.overruns += 1
            if self.stats.overruns == 1 or self.stats.overruns % 100 == 0:
                log.warning(
                    "core tick took %.1f ms (budget %.1f ms): its setpoint was not sent, no watchdog ping "
                    "(%d overruns so far)",
                    elapsed / 1e6,
                    self._budget_ns / 1e6,
                    self.stats.overruns,
                )
            return True
        last = self._last_ping_ns
        if last is None or now - last >= self._watchdog_ns or now < last:
            if self.notifier.watchdog():
                self.stats.watchdog_pings += 1
            self._last_ping_ns = now
        return True

    # ------------------------------------------------------------------ SIGTERM
    async def _handover(self) -> HandoverResult:
        name = self.config.safety.on_sigterm
        now = self.clock()
        status = self._last_status
        if not self.core.connected(now) or status is None:
            log.error("%s: no link to the autopilot: cannot hand the vehicle over", self._stop_reason)
            return HandoverResult(name, None, False, "no link")
        if not status.armed:
            log.info("%s: the vehicle is disarmed: nothing to hand over", self._stop_reason)
            return HandoverResult(name, None, False, "disarmed")
        result = await self._set_mode(name)
        if (
            result.outcome is not None
            and result.outcome.result not in (None, MAV_RESULT_ACCEPTED)
            and name != "LAND"
        ):
            # Refused (no position estimate for LOITER, say): LAND needs nothing but a working autopilot.
            log.error("handover in %s refused (MAV_RESULT %s): trying LAND", name, result.outcome.result)
            result = await self._set_mode("LAND")
        return result

    async def _set_mode(self, name: str) -> HandoverResult:
        mode = HANDOVER_MODES[name]
        timeout_s = self.config.safety.handover_timeout_s
        tracker = CommandTracker(
            retries=max(1, int(timeout_s / _HANDOVER_RETRY_S)),
            retry_interval_s=_HANDOVER_RETRY_S,
            timeout_s=timeout_s,
        )
        now = self.clock()
        tracker.submit(Command(now, CommandKind.SET_MODE, float(mode)), MAV_CMD_DO_SET_MODE)
        self._handover_tracker, self._handover_outcome = tracker, None
        outcome: CommandOutcome | None = None
        confirm_until: int | None = None
        next_hb = now
        try:
            while True:
                now = self.clock()
                if now >= next_hb or next_hb - now > self._hb_ns:
                    self._send(self.endpoint.heartbeat())
                    next_hb = now + self._hb_ns
                for cmd, mav_cmd, confirmation in tracker.due(now):
                    self._sent_commands[mav_cmd] = cmd
                    packet = self.endpoint.command(cmd, confirmation)
                    if packet:
                        self._send(packet)
                    self.stats.commands_sent += 1
                    if self.flight_log is not None:
                        self.flight_log.command_sent(cmd, confirmation)
                for ack in self.endpoint.pending_inputs(now):
                    self._on_ack(ack)
                if outcome is None:
                    expired = tracker.expire(now)
                    outcome = self._handover_outcome or (expired[0] if expired else None)
                    if outcome is not None:
                        if not outcome.accepted:
                            break
                        confirm_until = now + round(_CONFIRM_S * NS)
                last = self._last_status
                if (
                    outcome is not None
                    and last is not None
                    and last.mode == mode
                    and last.t_ns >= outcome.t_ns
                ):
                    log.info("handed over: the autopilot is in %s (ACK accepted, HEARTBEAT shows it)", name)
                    return HandoverResult(name, outcome, True, "accepted")
                if confirm_until is not None and now >= confirm_until:
                    break
                with contextlib.suppress(TimeoutError):
                    data, source = await self.transport.recv(0.05)
                    self._receive(data, source, self.clock())
        finally:
            self._handover_tracker = None
        if outcome is not None and outcome.accepted:
            log.warning("handover to %s accepted, but no HEARTBEAT showed it within %.1f s", name, _CONFIRM_S)
            return HandoverResult(name, outcome, False, "accepted, unconfirmed")
        why = "no ACK" if outcome is None or outcome.result is None else f"MAV_RESULT {outcome.result}"
        log.error("handover to %s failed: %s within %.1f s", name, why, timeout_s)
        return HandoverResult(name, outcome, False, why)


async def run_daemon(config: EdgeConfig) -> int:
    """`edge run`: the daemon with real signals, systemd notification and the flight log."""
    try:
        daemon = EdgeDaemon(config, install_signal_handlers=True)
    except DaemonError as exc:
        log.error("%s: %s", config.path, exc)
        return EXIT_FAILURE
    return await daemon.run()
