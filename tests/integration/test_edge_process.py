"""`edge run` as a process against `hil autopilot` on real UDP ports, in real time: fly, SIGTERM, SIGKILL.

What the vehicle did is read from the autopilot's side: a listener on its GCS port (14550+offset), and
for the SIGKILL case a UDP relay between daemon and autopilot that sees every datagram on the wire.
Measured numbers are logged at INFO (`pytest --log-cli-level=INFO` shows them).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.integration.conftest import Autopilots, start_autopilots, stop

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
log = logging.getLogger(__name__)

GUIDED, LOITER, LAND = 4, 5, 9
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
ARENA_ORIGIN = "lat_deg = 44.725801\nlon_deg = -93.075866\nalt_msl_m = 285.2111\nground_alt_msl_m = 285.2111"


@dataclass
class Heard:
    t: float
    msg: Any


@dataclass
class Tap:
    """Parses every datagram on one socket in a thread; keeps (time, message) per direction."""

    name: str
    heard: list[Heard] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True

    def feed(self, data: bytes) -> None:
        t = time.monotonic()
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink.MAVError:
            return
        with self.lock:
            self.heard += [Heard(t, m) for m in msgs if m.get_type() != "BAD_DATA"]

    def of_type(self, mtype: str, cond: Callable[[Any], bool] | None = None) -> list[Heard]:
        with self.lock:
            return [h for h in self.heard if h.msg.get_type() == mtype and (cond is None or cond(h.msg))]

    def wait_for(
        self, mtype: str, cond: Callable[[Any], bool], timeout_s: float, after: float = 0.0
    ) -> Heard:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            got = [h for h in self.of_type(mtype, cond) if h.t >= after]
            if got:
                return got[0]
            time.sleep(0.02)
        raise AssertionError(f"{self.name}: no {mtype} matching within {timeout_s} s")


class GcsListener:
    """A ground station's view of the vehicle: binds the GCS port the bench sends to."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.tap = Tap("gcs")
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            r, _, _ = select.select([self.sock], [], [], 0.1)
            if r:
                self.tap.feed(self.sock.recv(65535))

    def vehicle_heartbeat(self, cond: Callable[[Any], bool], timeout_s: float, after: float = 0.0) -> Heard:
        return self.tap.wait_for(
            "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and cond(m), timeout_s, after
        )

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()


class Relay:
    """daemon <-> relay <-> autopilot API port: what each side sent, seen on the wire."""

    def __init__(self, ap: Autopilots) -> None:
        self.to_ap = ("127.0.0.1", ap.bound_port())
        self.ap_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ap_side.bind(("127.0.0.1", ap.api_port()))  # where the autopilot sends
        self.daemon_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.daemon_side.bind(("127.0.0.1", 0))
        self.port = self.daemon_side.getsockname()[1]  # the daemon's udpout target
        self.daemon_addr: tuple[str, int] | None = None
        self.from_daemon = Tap("daemon->autopilot")
        self.from_ap = Tap("autopilot->daemon")
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop:
            r, _, _ = select.select([self.ap_side, self.daemon_side], [], [], 0.1)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.daemon_side:
                    self.daemon_addr = addr
                    self.from_daemon.feed(data)
                    self.ap_side.sendto(data, self.to_ap)
                else:
                    self.from_ap.feed(data)
                    if self.daemon_addr is not None:
                        # OSError: the daemon is gone (ICMP port unreachable).
                        with contextlib.suppress(OSError):
                            self.daemon_side.sendto(data, self.daemon_addr)

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.ap_side.close()
        self.daemon_side.close()


def write_config(tmp_path: Path, url: str, mission: str = "", safety: str = "") -> Path:
    path = tmp_path / "edge.toml"
    path.write_text(
        f'[link]\nurl = "{url}"\ntarget_sysid = 1\n\n[origin]\n{ARENA_ORIGIN}\n\n'
        f'[mission]\nkind = "fixed_point_landing"\n{mission}\n\n[safety]\n{safety}\n\n'
        f'[log]\ndirectory = "{tmp_path / "flights"}"\nflush_interval_s = 0.5\n'
    )
    return path


@dataclass
class EdgeProcess:
    proc: subprocess.Popen[bytes]
    out: Path

    def output(self) -> str:
        return self.out.read_text(errors="replace")

    def wait_until_logging(self, flights: Path, timeout_s: float = 60.0) -> None:
        """Wait until the daemon has opened its flight log under `flights`: it is then in run(), with its
        SIGTERM handler installed and the link open. Count a test's time window from here, not from the
        spawn: on a loaded machine the imports alone have taken more than 6 s."""
        deadline = time.monotonic() + timeout_s
        while not (flights.is_dir() and any(p.is_dir() for p in flights.iterdir())):
            assert self.proc.poll() is None, f"edge exited ({self.proc.returncode}):\n{self.output()[-2000:]}"
            assert time.monotonic() < deadline, f"no flight log after {timeout_s} s:\n{self.output()[-2000:]}"
            time.sleep(0.1)

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(
                f"edge did not exit within {timeout_s} s:\n{self.output()[-3000:]}"
            ) from None


def start_edge(config: Path) -> EdgeProcess:
    out = config.with_name("edge.log")
    with out.open("wb") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "edge.cli", "run", "--config", str(config)],
            stdout=f,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
    return EdgeProcess(proc, out)


@pytest.fixture
def bench() -> Iterator[tuple[Autopilots, GcsListener]]:
    ap = start_autopilots()
    gcs = GcsListener(14550 + ap.offset)
    yield ap, gcs
    gcs.close()
    stop(ap)


def test_the_daemon_flies_the_fixed_point_landing_in_real_time_and_touches_down_at_the_point(
    tmp_path: Path, bench: tuple[Autopilots, GcsListener], record_property: Any
) -> None:
    ap, gcs = bench
    edge = start_edge(write_config(tmp_path, f"udpin://127.0.0.1:{ap.api_port()}"))
    try:
        armed = gcs.vehicle_heartbeat(lambda m: m.base_mode & ARMED, 20.0)
        disarmed = gcs.vehicle_heartbeat(lambda m: not m.base_mode & ARMED, 90.0, after=armed.t)
        pos = gcs.tap.wait_for("LOCAL_POSITION_NED", lambda m: True, 5.0, after=disarmed.t).msg
        dx, dy = pos.x - 8.0, pos.y - 8.0
        record_property("touchdown_ned_m", (round(pos.x, 3), round(pos.y, 3)))
        log.info(
            "touchdown at (%.3f, %.3f): deviation x %.1f cm, y %.1f cm, %.1f cm from (8, 8); "
            "armed for %.1f s",
            pos.x,
            pos.y,
            abs(dx) * 100,
            abs(dy) * 100,
            math.hypot(dx, dy) * 100,
            disarmed.t - armed.t,
        )
        assert math.hypot(dx, dy) < 0.5
        assert abs(pos.z) < 0.3
        edge.proc.send_signal(signal.SIGTERM)
        assert edge.wait(15.0) == 0
    finally:
        if edge.proc.poll() is None:
            edge.proc.kill()
            edge.proc.wait()
    out = edge.output()
    assert "mission phase landing -> done" in out, out[-3000:]
    assert "nothing to hand over" in out
    flights = sorted((tmp_path / "flights").iterdir())
    assert [p.suffix for p in flights] == ["", ".tlog"]


def test_sigterm_mid_flight_hands_the_vehicle_over_in_loiter_and_the_daemon_exits_0(
    tmp_path: Path, bench: tuple[Autopilots, GcsListener]
) -> None:
    ap, gcs = bench
    config = write_config(
        tmp_path,
        f"udpin://127.0.0.1:{ap.api_port()}",
        mission="climb_alt_m = 1.5\ntarget_n_m = 4.0\ntarget_e_m = 0.0",
        safety='on_sigterm = "LOITER"\nhandover_timeout_s = 3.0',
    )
    edge = start_edge(config)
    try:
        climbed = gcs.tap.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -1.3, 30.0)
        time.sleep(1.0)  # in transit, the daemon streaming setpoints
        assert gcs.vehicle_heartbeat(lambda m: m.custom_mode == GUIDED, 1.5, after=climbed.t)
        t_term = time.monotonic()
        edge.proc.send_signal(signal.SIGTERM)
        code = edge.wait(15.0)
        t_exit = time.monotonic()
        loiter = gcs.vehicle_heartbeat(lambda m: m.custom_mode == LOITER, 3.0, after=t_term)
        log.info(
            "SIGTERM -> LOITER heartbeat after %.2f s, daemon exit %d after %.2f s",
            loiter.t - t_term,
            code,
            t_exit - t_term,
        )
        assert code == 0, edge.output()[-3000:]
        assert loiter.msg.base_mode & ARMED  # handed over in the air, still flying
    finally:
        if edge.proc.poll() is None:
            edge.proc.kill()
            edge.proc.wait()
    out = edge.output()
    assert "SIGTERM: stopping" in out
    assert "handed over: the autopilot is in LOITER" in out, out[-3000:]


def test_sigkill_mid_flight_stops_the_setpoint_stream_and_the_guided_timeout_takes_over(
    tmp_path: Path, bench: tuple[Autopilots, GcsListener]
) -> None:
    ap, _ = bench
    relay = Relay(ap)
    config = write_config(
        tmp_path,
        f"udpout://127.0.0.1:{relay.port}",
        mission="climb_alt_m = 1.5\ntarget_n_m = 6.0\ntarget_e_m = 0.0\ncruise_speed_mps = 1.0",
    )
    edge = start_edge(config)
    try:
        streaming = relay.from_daemon.wait_for("SET_POSITION_TARGET_LOCAL_NED", lambda m: True, 40.0)
        time.sleep(1.0)
        assert len(relay.from_daemon.of_type("SET_POSITION_TARGET_LOCAL_NED")) > 25
        t_kill = time.monotonic()
        edge.proc.send_signal(signal.SIGKILL)
        edge.proc.wait(5.0)
        timeout = relay.from_ap.wait_for(
            "STATUSTEXT", lambda m: "Guided setpoint timeout" in m.text, 8.0, after=t_kill
        )
        setpoints = relay.from_daemon.of_type("SET_POSITION_TARGET_LOCAL_NED")
        last = setpoints[-1].t
        log.info(
            "SIGKILL: last setpoint %.3f s after the kill (%d streamed since %.1f s), guided timeout "
            "message %.2f s after the last setpoint, %.2f s after the kill",
            last - t_kill,
            len(setpoints),
            t_kill - streaming.t,
            timeout.t - last,
            timeout.t - t_kill,
        )
        assert last - t_kill < 0.1, "no setpoint may reach the wire after the daemon died"
        assert 2.5 < timeout.t - last < 4.0  # GUID_TIMEOUT 3 s in the bench parameters
        assert not [h for h in setpoints if h.t > t_kill + 0.1]
    finally:
        if edge.proc.poll() is None:
            edge.proc.kill()
            edge.proc.wait()
        relay.close()
    # The killed daemon's flight log reads back after `edge log recover`, up to its last flush.
    from edge.service.flightlog import open_flight_log

    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    recover = subprocess.run(
        [sys.executable, "-m", "edge.cli", "log", "recover", str(bag)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert recover.returncode == 0, recover.stderr
    with open_flight_log(bag, recover=False) as fl:
        assert fl.recovered
        sent = list(fl.messages("/edge/output/setpoint"))
        assert len(sent) >= 0.5 * len(setpoints)  # flushed every 0.5 s
        ((_, _, cfg),) = fl.messages("/edge/config")
        assert cfg.text == config.read_text()
