"""The live daemon in-process against a scripted autopilot on real UDP: link, stream, faults, handover."""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import socket
import tempfile
import time
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from edge.core.pipeline import Core, TickOutput
from edge.core.types import CoreInput, GpsFix, Setpoint
from edge.links.mavlink_endpoint import WANTED_RATES_HZ
from edge.links.transport import UdpInTransport, create_transport
from edge.service.config import EdgeConfig, parse_config
from edge.service.daemon import EXIT_FAILURE, EXIT_OK, DaemonError, EdgeDaemon
from edge.service.logsink import FlightLogSink, NullFlightLog
from edge.service.notify import SystemdNotifier
from tests.edge.service.fake_autopilot import FakeAutopilot, started, until

pytestmark = pytest.mark.realtime

GUIDED, LOITER, LAND = 4, 5, 9
COMPANION_COMPID = 191


def config_text(log_dir: Path, **extra: str) -> str:
    """A config for tests: udpin on an ephemeral port, fast heartbeats and a short link timeout."""
    sections = {
        "link": 'url = "udpin://127.0.0.1:0"\ntarget_sysid = 1\nlink_timeout_s = 0.4',
        "origin": "lat_deg = 44.725801\nlon_deg = -93.075866\nalt_msl_m = 285.2111",
        "mission": 'kind = "fixed_point_landing"',
        "safety": 'on_sigterm = "LOITER"\nhandover_timeout_s = 1.0',
        "log": f'directory = "{log_dir}"\nflush_interval_s = 0.2',
        "service": "heartbeat_hz = 5.0",
    }
    for name, lines in extra.items():
        sections[name] = sections.get(name, "") + "\n" + lines
    return "".join(f"[{name}]\n{body}\n\n" for name, body in sections.items())


def make_config(tmp_path: Path, **extra: str) -> EdgeConfig:
    return parse_config(config_text(tmp_path / "flights", **extra), tmp_path / "edge.toml")


class ScriptedCore:
    """The real core, with a scripted setpoint stream and injectable faults (slow ticks, a raise)."""

    def __init__(self, config: EdgeConfig) -> None:
        self.core = Core(config.core_config(), config.mission.build())
        self.produce = True
        self.sleep_s = 0.0
        self.raise_at_tick: int | None = None
        self.ticks = 0
        self.produced: list[Setpoint] = []
        self.handled = 0

    def handle(self, x: CoreInput) -> None:
        self.handled += 1
        self.core.handle(x)

    def connected(self, t_ns: int) -> bool:
        return self.core.connected(t_ns)

    def tick(self, t_ns: int) -> TickOutput:
        self.ticks += 1
        if self.raise_at_tick is not None and self.ticks >= self.raise_at_tick:
            raise RuntimeError("a bug in the core")
        if self.sleep_s:
            time.sleep(self.sleep_s)
        out = self.core.tick(t_ns)
        sp = None
        if self.produce and self.ticks % 3 == 0:  # a setpoint in every third tick only
            sp = Setpoint(t_ns, (0.1 * (self.ticks % 7), 0.0, 0.0))
            self.produced.append(sp)
        # The mission's own commands would need a flying vehicle: the scripted autopilot gets none.
        return dataclasses.replace(out, setpoint=sp, sends=())


class NotifySocket:
    """A real unix datagram socket standing in for systemd's NOTIFY_SOCKET."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="edge-sd-", dir="/tmp"))  # short: sun_path is 108 bytes
        self.path = str(self.dir / "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.setblocking(False)
        self.messages: list[tuple[float, str]] = []

    def notifier(self, watchdog_usec: int | None = None) -> SystemdNotifier:
        env = {"NOTIFY_SOCKET": self.path}
        if watchdog_usec is not None:
            env["WATCHDOG_USEC"] = str(watchdog_usec)
        return SystemdNotifier(env)

    def drain(self) -> list[tuple[float, str]]:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return self.messages
            self.messages.append((time.monotonic(), data.decode()))

    def with_prefix(self, prefix: str) -> list[tuple[float, str]]:
        return [(t, m) for t, m in self.drain() if m.startswith(prefix) or f"\n{prefix}" in m]

    def close(self) -> None:
        self.sock.close()
        Path(self.path).unlink()
        self.dir.rmdir()


@pytest.fixture
def notify_socket() -> Iterator[NotifySocket]:
    s = NotifySocket()
    yield s
    s.close()


async def open_udpin(config: EdgeConfig) -> UdpInTransport:
    t = create_transport(config.link.url)
    assert isinstance(t, UdpInTransport)
    await t.open()
    return t


Scenario = Callable[[EdgeDaemon, FakeAutopilot], Awaitable[None]]


def fly(
    config: EdgeConfig,
    scenario: Scenario,
    *,
    core: Any = None,
    notifier: SystemdNotifier | None = None,
    flight_log: Callable[[EdgeConfig], FlightLogSink] | None = None,
    clock: Callable[[], int] = time.monotonic_ns,
    fake: dict[str, Any] | None = None,
    stop: bool = True,
    perception: Any = None,
) -> tuple[int, EdgeDaemon, FakeAutopilot]:
    """Run the daemon and a scripted autopilot together through `scenario`, then stop the daemon."""

    async def body() -> tuple[int, EdgeDaemon, FakeAutopilot]:
        transport = await open_udpin(config)
        daemon = EdgeDaemon(
            config,
            transport=transport,
            core=core,
            clock=clock,
            notifier=notifier or SystemdNotifier({}),
            flight_log=flight_log or (lambda c: NullFlightLog()),
            perception=perception,
        )
        async with started(FakeAutopilot(transport.local_port, **(fake or {}))) as ap:
            async with asyncio.TaskGroup() as tg:
                run = tg.create_task(daemon.run())
                await scenario(daemon, ap)
                if stop:
                    daemon.request_stop("test")
                # The autopilot keeps talking while the daemon hands over.
                beat = tg.create_task(ap.beat(10.0))
                code = await asyncio.wait_for(asyncio.shield(run), 10.0)
                beat.cancel()
            return code, daemon, ap

    return asyncio.run(body())


# ----------------------------------------------------------------------------- link
def test_the_daemon_announces_itself_as_an_onboard_computer_and_requests_rates_once_found(
    tmp_path: Path,
) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await asyncio.sleep(0.5)
        assert ap.heard == []  # udpin: nobody to talk to before the autopilot speaks
        await ap.beat(1.2)

    code, d, ap = fly(make_config(tmp_path), scenario)
    assert code == EXIT_OK
    hbs = [h.msg for h in ap.of_type("HEARTBEAT")]
    assert len(hbs) >= 5  # 5 Hz in this config for 1.2 s
    assert {(m.type, m.autopilot, m.get_srcComponent(), m.get_srcSystem()) for m in hbs} == {
        (18, 8, COMPANION_COMPID, 1)
    }
    requested = {round(h.msg.param1): h.msg.param2 for h in ap.rate_requests()}
    assert requested == {msg_id: 1e6 / hz for msg_id, hz in WANTED_RATES_HZ.items()}
    assert d.stats.rate_requests == 1


def test_the_daemon_syncs_to_the_autopilots_clock_and_hands_the_core_a_fix_at_its_sample_time(
    tmp_path: Path,
) -> None:
    """Beside each HEARTBEAT the daemon asks for a TIMESYNC; with the answer a GPS_RAW_INT sampled 50 ms
    before it was sent (its time_usec on the autopilot's own clock) reaches the core stamped then, on the
    daemon's monotonic clock, not at its arrival."""
    cfg = make_config(tmp_path)
    core = ScriptedCore(cfg)
    fixes: list[tuple[int, GpsFix]] = []
    handle = core.handle

    def record(x: CoreInput) -> None:
        if isinstance(x, GpsFix):
            fixes.append((time.monotonic_ns(), x))
        handle(x)

    core.handle = record  # type: ignore[method-assign]
    sampled: list[int] = []

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(1.5)
        await until(lambda: d.endpoint.clock.offset_ns is not None, what="a TIMESYNC answer")
        t_sample = ap.boot_time_ns() - 50_000_000
        sampled.append(t_sample + ap.boot_ns)  # the sample time on the monotonic clock
        ap.send(
            ap.mav.gps_raw_int_encode(t_sample // 1000, 3, 447258010, -930758660, 285_211, 12, 20, 0, 0, 14)
        )
        await until(lambda: bool(fixes), what="the fix at the core")

    code, d, ap = fly(cfg, scenario, core=core)
    assert code == EXIT_OK
    assert ap.of_type("TIMESYNC") and d.endpoint.clock.counters.replies >= 1
    ((arrived, fix),) = fixes
    # Within the sync's error (half a loopback round trip, and time_usec's microsecond), far from 50 ms.
    assert abs(fix.t_ns - sampled[0]) < 5_000_000
    assert arrived - fix.t_ns > 45_000_000


def test_a_link_that_goes_away_is_noticed_and_the_rates_are_requested_again_when_it_returns(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, "edge.service.daemon")

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.6)
        assert d.link_up
        ap.beating = False
        await until(lambda: not d.link_up, 2.0, "the link loss")
        await ap.beat(0.4)  # silent
        ap.beating = True
        await ap.beat(0.6)
        assert d.link_up

    code, d, ap = fly(make_config(tmp_path), scenario)
    assert code == EXIT_OK
    assert d.stats.link_losses == 1
    assert d.stats.rate_requests == 2
    assert len(ap.rate_requests()) == 2 * len(WANTED_RATES_HZ)
    assert "link lost: no HEARTBEAT from the autopilot for 0.4 s" in caplog.text
    assert "requesting message rates again" in caplog.text


def test_malformed_datagrams_do_not_stop_the_daemon(tmp_path: Path) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.4)
        hb = bytes(ap.mav.heartbeat_encode(2, 3, 0, 0, 4).pack(ap.mav))
        corrupt = bytearray(hb)
        corrupt[-1] ^= 0xFF
        for junk in (
            b"",
            b"\x00" * 300,
            os.urandom(2000),
            hb[:5],
            bytes(corrupt),
            b"\xfe\xff" + b"\x01" * 40,
        ):
            ap.send_raw(junk)
        ticks = d.stats.ticks
        await ap.beat(0.5)
        assert d.stats.ticks > ticks + 10  # still ticking at 50 Hz
        assert d.endpoint.counters.bad_data >= 2
        assert d.link_up
        # Heartbeats behind a stray magic byte that claims a long frame, in the same datagram, still count.
        ap.beating = False
        for _ in range(8):
            good = bytes(ap.mav.heartbeat_encode(2, 3, 0, 0, 4).pack(ap.mav))
            ap.send_raw(b"\xfd\x30\x00" + good)
            await asyncio.sleep(0.1)
        assert d.link_up
        assert d.stats.truncated_frames >= 8

    code, _, ap = fly(make_config(tmp_path), scenario)
    assert code == EXIT_OK
    assert ap.of_type("HEARTBEAT")


def test_a_second_autopilot_with_the_same_sysid_from_another_address_is_logged_and_ignored(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.4)
        async with started(FakeAutopilot(ap.daemon_port, mode=LAND, armed=True)) as impostor:
            await asyncio.gather(ap.beat(0.6), impostor.beat(0.6))
            assert impostor.heard == []  # replies stay pinned to the first autopilot
        assert d.endpoint.counters.duplicate_autopilot >= 3
        assert d._last_status is not None and d._last_status.mode == 0  # the first one's mode

    code, _, _ = fly(make_config(tmp_path), scenario)
    assert code == EXIT_OK
    assert "a second autopilot with sysid 1" in caplog.text


def test_timestamps_going_backwards_do_not_crash_the_daemon(tmp_path: Path) -> None:
    offset = [0]

    def clock() -> int:
        return time.monotonic_ns() - offset[0]

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.5)
        ticks, beats = d.stats.ticks, len(ap.of_type("HEARTBEAT"))
        offset[0] = 2_000_000_000  # the clock jumps 2 s back
        await ap.beat(0.6)
        assert d.stats.ticks > ticks + 15
        assert len(ap.of_type("HEARTBEAT")) > beats

    code, _, _ = fly(make_config(tmp_path), scenario, clock=clock)
    assert code == EXIT_OK


# ----------------------------------------------------------------------------- the setpoint stream
def test_a_setpoint_is_sent_only_in_a_tick_where_the_core_produced_one(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    core = ScriptedCore(cfg)
    seen: dict[str, int] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(1.0)
        core.produce = False
        await asyncio.sleep(0.1)
        seen["at_stop"] = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
        await ap.beat(0.6)

    code, d, ap = fly(cfg, scenario, core=core)
    assert code == EXIT_OK
    sent = ap.of_type("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sent) == len(core.produced) == d.stats.setpoints_sent > 10
    assert [round(h.msg.vx, 3) for h in sent] == [
        round(sp.vel_ned_mps[0], 3) for sp in core.produced if sp.vel_ned_mps
    ]
    assert len(sent) == seen["at_stop"], "no setpoint may follow the last one the core produced"
    assert core.ticks > 2 * len(sent)  # most ticks produced none, and none was filled in


def test_a_tick_that_overruns_sends_no_setpoint_and_no_watchdog_ping(
    tmp_path: Path, notify_socket: NotifySocket
) -> None:
    cfg = make_config(tmp_path, service="tick_budget_s = 0.03")
    core = ScriptedCore(cfg)
    window: dict[str, float] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.6)
        notify_socket.drain()
        setpoints = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
        assert setpoints > 0
        core.sleep_s = 0.06  # a hanging core: every tick is twice over its budget
        window["start"] = time.monotonic()
        await ap.beat(0.8)
        window["end"] = time.monotonic()
        window["setpoints"] = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) - setpoints
        core.sleep_s = 0.0
        await ap.beat(0.4)

    code, d, _ = fly(cfg, scenario, core=core, notifier=notify_socket.notifier(watchdog_usec=100_000))
    assert code == EXIT_OK
    assert window["setpoints"] <= 1  # at most one sent by a tick that had begun before the hang
    assert d.stats.overruns >= 5
    assert d.stats.stale_setpoints_dropped >= 1
    pings = [t for t, m in notify_socket.with_prefix("WATCHDOG=1")]
    assert not [t for t in pings if window["start"] + 0.07 < t < window["end"]]
    assert [t for t in pings if t > window["end"]], "healthy ticks ping the watchdog again"


def test_a_core_that_raises_stops_the_stream_and_the_daemon_exits_with_failure(tmp_path: Path) -> None:
    cfg = make_config(tmp_path)
    core = ScriptedCore(cfg)
    seen: dict[str, int] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.5)
        core.raise_at_tick = core.ticks + 1
        await ap.beat(0.3)
        seen["setpoints"] = len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED"))
        await ap.beat(0.5)

    code, d, ap = fly(cfg, scenario, core=core, stop=False)
    assert code == EXIT_FAILURE
    assert d.handover is None  # the autopilot's GUID_TIMEOUT takes over
    assert len(ap.of_type("SET_POSITION_TARGET_LOCAL_NED")) == seen["setpoints"]


# ----------------------------------------------------------------------------- SIGTERM handover
@pytest.mark.parametrize(("on_sigterm", "mode"), [("LOITER", LOITER), ("LAND", LAND)])
def test_stop_hands_the_armed_vehicle_over_in_the_configured_mode(
    tmp_path: Path, on_sigterm: str, mode: int
) -> None:
    cfg = parse_config(
        config_text(tmp_path / "flights").replace('on_sigterm = "LOITER"', f'on_sigterm = "{on_sigterm}"'),
        tmp_path / "edge.toml",
    )
    assert cfg.safety.on_sigterm == on_sigterm
    core = ScriptedCore(cfg)
    seen: dict[str, float] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.6)
        seen["stop"] = time.monotonic()

    code, d, ap = fly(cfg, scenario, core=core, fake={"mode": GUIDED, "armed": True})
    assert code == EXIT_OK
    assert ap.mode_commands() == [mode]
    assert ap.mode == mode
    assert d.handover is not None and d.handover.confirmed and d.handover.mode == on_sigterm
    late = [h for h in ap.of_type("SET_POSITION_TARGET_LOCAL_NED") if h.t > seen["stop"] + 0.05]
    assert late == [], "the stream stops when the handover starts"


def test_a_refused_loiter_handover_falls_back_to_land(tmp_path: Path) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.5)

    code, d, ap = fly(
        make_config(tmp_path), scenario, fake={"mode": GUIDED, "armed": True, "refuse_modes": {LOITER}}
    )
    assert code == EXIT_OK
    assert ap.mode_commands() == [LOITER, LAND]
    assert d.handover is not None and d.handover.mode == "LAND" and d.handover.confirmed


def test_a_handover_without_an_ack_gives_up_after_the_timeout_and_still_exits_0(tmp_path: Path) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.5)
        ap.answering = False

    t0 = time.monotonic()
    code, d, ap = fly(make_config(tmp_path), scenario, fake={"mode": GUIDED, "armed": True})
    assert code == EXIT_OK
    assert d.handover is not None and not d.handover.confirmed and d.handover.reason == "no ACK"
    assert len(ap.mode_commands()) >= 2  # retried every 0.5 s within the 1 s timeout
    assert time.monotonic() - t0 < 5.0


def test_stop_with_the_vehicle_disarmed_changes_no_mode(tmp_path: Path) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.5)

    code, d, ap = fly(make_config(tmp_path), scenario)
    assert code == EXIT_OK
    assert ap.mode_commands() == []
    assert d.handover is not None and d.handover.reason == "disarmed"


def test_stop_with_no_link_exits_0_without_a_handover(tmp_path: Path) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await asyncio.sleep(0.3)

    # Waiting for sysid 77, which no fake autopilot of any test is: a stray heartbeat from another test's
    # sender on a reused ephemeral port (seen once in a full run: "disarmed") is no link to this vehicle.
    text = config_text(tmp_path / "flights").replace("target_sysid = 1", "target_sysid = 77")
    code, d, _ = fly(parse_config(text, tmp_path / "edge.toml"), scenario)
    assert code == EXIT_OK
    assert d.handover is not None and d.handover.reason == "no link"


# ----------------------------------------------------------------------------- systemd
def test_ready_once_the_autopilot_is_found_then_status_with_the_phase_and_watchdog_pings(
    tmp_path: Path, notify_socket: NotifySocket
) -> None:
    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await asyncio.sleep(0.4)
        assert notify_socket.with_prefix("READY=1") == []  # no autopilot yet
        assert notify_socket.with_prefix("WATCHDOG=1"), "healthy ticks ping from the start"
        await ap.beat(0.6)
        assert len(notify_socket.with_prefix("READY=1")) == 1

    code, _, _ = fly(make_config(tmp_path), scenario, notifier=notify_socket.notifier(watchdog_usec=200_000))
    assert code == EXIT_OK
    messages = [m for _, m in notify_socket.drain()]
    ready = next(m for m in messages if m.startswith("READY=1"))
    assert "STATUS=phase " in ready and "link up" in ready
    # No fix from this autopilot: the mission waits for a healthy estimate, and says so.
    assert "STATUS=phase wait_vehicle; link down; fixed_point_landing" in messages
    assert any(m.startswith("STOPPING=1") for m in messages)
    assert sum(m == "WATCHDOG=1" for m in messages) >= 5  # every 0.1 s


# ----------------------------------------------------------------------------- signing and the log
def test_a_signed_link_signs_what_the_daemon_sends_and_ignores_unsigned_autopilots(tmp_path: Path) -> None:
    key = bytes(range(32))
    (tmp_path / "signing.key").write_text(key.hex() + "\n")
    cfg = make_config(tmp_path, link='signing_key_file = "signing.key"')

    async def signed(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.6)
        assert d.link_up

    code, _, ap = fly(cfg, signed, fake={"key": key})
    assert code == EXIT_OK
    assert ap.heard and all(h.msg._signed for h in ap.heard)
    assert ap.bad_data == 0

    async def unsigned(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(0.6)
        assert not d.link_up
        assert d.endpoint.counters.bad_data >= 3

    fly(cfg, unsigned)


def test_a_bad_signing_key_file_is_a_daemon_error_naming_it(tmp_path: Path) -> None:
    (tmp_path / "signing.key").write_text("abcd" * 10 + "\n")
    cfg = make_config(tmp_path, link='signing_key_file = "signing.key"')
    with pytest.raises(
        DaemonError, match=r"signing_key_file: .*signing.key: hex key has 40 digits, expected 64"
    ):
        EdgeDaemon(cfg)


def test_the_flight_log_gets_the_config_the_raw_link_and_the_mission(tmp_path: Path) -> None:
    from pymavlink import mavutil

    from edge.service.flightlog import open_flight_log

    cfg = make_config(tmp_path)

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await ap.beat(1.0)

    code, d, _ = fly(cfg, scenario, flight_log=_real_log)
    assert code == EXIT_OK
    assert d.flight_log is not None and d.flight_log.path is not None
    bag = d.flight_log.path
    with open_flight_log(bag) as fl:
        configs = list(fl.messages("/edge/config"))
        assert len(configs) == 1
        assert configs[0][2].sha256 == cfg.sha256
        assert configs[0][2].text == cfg.text
    tlog = bag.with_name(bag.name + ".tlog")
    conn = mavutil.mavlink_connection(str(tlog))
    sources = set()
    while (m := conn.recv_match(type="HEARTBEAT")) is not None:
        sources.add(m.get_srcComponent())
    assert sources == {1, COMPANION_COMPID}  # both directions


def _real_log(config: EdgeConfig) -> FlightLogSink:
    from edge.service.logsink import start_flight_log

    return start_flight_log(config)
