"""Tlog writer: pymavlink and mavlogdump read it back with timestamps, and a kill leaves it readable."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.service.tlog import LINK_RECEIVED, LINK_SENT, TlogError, TlogWriter, mavlink_packet_length

T0_NS = 1_800_000_000_123_456_000  # 2027-01-15, wall clock


def vehicle_mav() -> Any:
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def gcs_mav() -> Any:
    return mavlink.MAVLink(None, srcSystem=255, srcComponent=190)


def attitude(mav: Any, i: int) -> bytes:
    packet: bytes = mavlink.MAVLink_attitude_message(i, 0.01 * i, -0.02, 1.5, 0.0, 0.0, 0.0).pack(mav)
    return packet


def heartbeat(mav: Any) -> bytes:
    packet: bytes = mavlink.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3).pack(mav)
    return packet


def command_long(mav: Any) -> bytes:
    packet: bytes = mavlink.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 3.0).pack(mav)
    return packet


class FakeWallClock:
    def __init__(self, start_ns: int) -> None:
        self.now_ns = start_ns

    def __call__(self) -> int:
        return self.now_ns


def read_tlog(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := conn.recv_match()) is not None:
        out.append(msg)
    conn.close()
    return out


def write_flight(path: Path) -> list[tuple[str, float, int]]:
    """A short exchange in both directions; returns (type, timestamp s, link) as a reader must see it."""
    clock = FakeWallClock(T0_NS)
    vehicle, gcs = vehicle_mav(), gcs_mav()
    expected = []
    with TlogWriter.open(path, wall_clock_ns=clock, flush_interval_s=3600) as tlog:
        for i in range(5):
            clock.now_ns = T0_NS + i * 20_000_000
            tlog.write_received(heartbeat(vehicle) if i == 0 else attitude(vehicle, i))
            expected.append(("HEARTBEAT" if i == 0 else "ATTITUDE", clock.now_ns // 1000, LINK_RECEIVED))
            if i == 2:
                clock.now_ns += 1_000_000
                tlog.write_sent(command_long(gcs))
                expected.append(("COMMAND_LONG", clock.now_ns // 1000, LINK_SENT))
    return [(name, ((usec & ~3) | link) * 1e-6, link) for name, usec, link in expected]


def test_pymavlink_reads_both_directions_with_their_timestamps(tmp_path: Path) -> None:
    expected = write_flight(tmp_path / "flight.tlog")
    got = read_tlog(tmp_path / "flight.tlog")
    assert [(m.get_type(), m._timestamp, m._link) for m in got] == expected
    assert got[3].get_type() == "COMMAND_LONG"
    assert (got[3].command, got[3].param7, got[3].get_srcSystem()) == (22, 3.0, 255)
    assert got[4].time_boot_ms == 3


def test_each_record_is_a_big_endian_usec_stamp_and_the_raw_packet(tmp_path: Path) -> None:
    vehicle = vehicle_mav()
    packet = heartbeat(vehicle)
    with TlogWriter.open(
        tmp_path / "one.tlog", wall_clock_ns=FakeWallClock(T0_NS), flush_interval_s=3600
    ) as tlog:
        tlog.write_received(packet)
    data = (tmp_path / "one.tlog").read_bytes()
    assert data == struct.pack(">Q", (T0_NS // 1000) & ~3) + packet


def test_mavlogdump_prints_every_message_with_its_time(tmp_path: Path) -> None:
    expected = write_flight(tmp_path / "flight.tlog")
    mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
    assert mavlogdump.is_file(), f"mavlogdump.py not beside {sys.executable}"
    out = subprocess.run(
        [sys.executable, str(mavlogdump), str(tmp_path / "flight.tlog")],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
        env={**os.environ, "TZ": "UTC"},
    ).stdout.splitlines()
    assert len(out) == len(expected)
    for line, (name, t, _) in zip(out, expected, strict=True):
        stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t)) + f".{int(t * 100.0) % 100:02d}"
        assert line.startswith(f"{stamp}: {name} {{"), line


def test_a_torn_last_record_is_skipped_whatever_byte_the_kill_came_at(tmp_path: Path) -> None:
    expected = write_flight(tmp_path / "flight.tlog")
    data = (tmp_path / "flight.tlog").read_bytes()
    last = 8 + len(attitude(vehicle_mav(), 4))
    for cut in range(len(data) - last, len(data) + 1):
        (tmp_path / "cut.tlog").write_bytes(data[:cut])
        got = read_tlog(tmp_path / "cut.tlog")
        whole = len(expected) if cut == len(data) else len(expected) - 1
        assert [(m.get_type(), m._timestamp) for m in got] == [(n, t) for n, t, _ in expected[:whole]], cut


def test_a_signed_mavlink2_packet_is_one_record(tmp_path: Path) -> None:
    mav = vehicle_mav()
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 0
    mav.signing.timestamp = 1
    mav.signing.sign_outgoing = True
    packet = heartbeat(mav)
    assert mavlink_packet_length(packet) == len(packet) == 10 + 9 + 2 + 13
    with TlogWriter.open(tmp_path / "signed.tlog", flush_interval_s=3600) as tlog:
        tlog.write_received(packet)
    assert len((tmp_path / "signed.tlog").read_bytes()) == 8 + len(packet)


def test_anything_but_one_whole_packet_is_refused_with_what_was_wrong(tmp_path: Path) -> None:
    mav = vehicle_mav()
    with TlogWriter.open(tmp_path / "bad.tlog", flush_interval_s=3600) as tlog:
        with pytest.raises(ValueError, match=r"header says 21 bytes, got 42"):
            tlog.write_received(heartbeat(mav) + heartbeat(mav))
        with pytest.raises(ValueError, match=r"starts with 0x47, not 0xfd or 0xfe"):
            tlog.write_sent(b"GET / HTTP/1.1\r\n")
        with pytest.raises(ValueError, match=r"header says 21 bytes, got 20"):
            tlog.write_received(heartbeat(mav)[:-1])
    with pytest.raises(TlogError, match="is closed"):
        tlog.write_received(heartbeat(mav))
    assert (tmp_path / "bad.tlog").read_bytes() == b""


def test_an_existing_tlog_is_never_overwritten(tmp_path: Path) -> None:
    (tmp_path / "old.tlog").write_bytes(b"previous flight")
    with pytest.raises(TlogError, match=f"cannot create tlog {tmp_path / 'old.tlog'}"):
        TlogWriter.open(tmp_path / "old.tlog")
    assert (tmp_path / "old.tlog").read_bytes() == b"previous flight"


def test_the_background_thread_flushes_without_being_asked(tmp_path: Path) -> None:
    with TlogWriter.open(tmp_path / "live.tlog", flush_interval_s=0.05) as tlog:
        tlog.write_received(heartbeat(vehicle_mav()))
        deadline = time.monotonic() + 10.0
        while (tmp_path / "live.tlog").stat().st_size == 0:
            assert time.monotonic() < deadline, "no flush within 10 s at a 0.05 s interval"
            time.sleep(0.01)


CHILD = r"""
import sys, time
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from edge.service.tlog import TlogWriter

tlog = TlogWriter.open(sys.argv[1], flush_interval_s=1.0)
vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
print("logging", flush=True)
i, next_tick = 0, time.monotonic()
while True:  # a 50 Hz link until it is killed
    tlog.write_received(mavlink.MAVLink_attitude_message(i, 0.01 * i, 0.0, 0.0, 0.0, 0.0, 0.0).pack(vehicle))
    tlog.write_sent(mavlink.MAVLink_set_position_target_local_ned_message(
        i, 1, 1, 1, 0x09C7, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(gcs))
    i += 1
    next_tick += 0.02
    time.sleep(max(0.0, next_tick - time.monotonic()))
"""


@pytest.mark.slow
def test_a_tlog_killed_with_sigkill_reads_back_up_to_its_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "killed.tlog"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        assert child.stdout.readline().strip() == "logging"
        time.sleep(2.5)
        kill_wall_s = time.time()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL

    got = read_tlog(path)
    assert [m.get_type() for m in got] == ["ATTITUDE", "SET_POSITION_TARGET_LOCAL_NED"] * (len(got) // 2)
    assert len(got) > 0
    for i in range(len(got) // 2):
        received, sent = got[2 * i], got[2 * i + 1]
        assert (received.time_boot_ms, received._link) == (i, LINK_RECEIVED)
        assert received.roll == pytest.approx(0.01 * i, abs=1e-6)  # float32 on the wire
        assert (sent.time_boot_ms, sent.vx, sent._link) == (i, 1.0, LINK_SENT)
    assert got[-1]._timestamp >= kill_wall_s - 1.0, (
        f"last message read back is {kill_wall_s - got[-1]._timestamp:.3f} s older than the kill"
    )
