"""pymavlink's mavutil, as MAVProxy and most scripts use it, flies a virtual vehicle over UDP."""

from __future__ import annotations

import os
import time
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from tests.integration.conftest import Autopilots

pytestmark = [pytest.mark.slow, pytest.mark.realtime]

GUIDED, LAND, LOITER_MODE = 4, 9, 5


def recv(conn: Any, mtype: str | list[str], timeout_s: float = 5.0, cond: Any = None) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    raise AssertionError(f"no {mtype} within {timeout_s} s")


def drain(conn: Any) -> None:
    while conn.recv_match(blocking=False) is not None:
        pass


def hb_is_v2(conn: Any) -> bool:
    hb = recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcComponent() == 1)
    return bool(hb.get_msgbuf()[0] == 0xFD)  # MAVLink 2 start marker


def command(conn: Any, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, 0, *p)
    ack = recv(conn, "COMMAND_ACK", 3.0, lambda m: m.command == cmd)
    return int(ack.result)


@pytest.fixture
def conn(autopilot: Autopilots) -> Any:
    c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{autopilot.api_port()}", source_system=255)
    hb = c.wait_heartbeat(timeout=10)
    assert hb is not None, "no heartbeat from the virtual autopilot"
    yield c
    c.close()


def test_mavutil_flies_takeoff_guided_velocity_and_land(conn: Any) -> None:
    assert conn.target_system == 1  # mavutil leaves target_component 0 (broadcast), as MAVProxy does
    assert hb_is_v2(conn)
    hb = recv(conn, "HEARTBEAT", cond=lambda m: m.get_srcComponent() == 1)
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    for mtype in ("SYS_STATUS", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "BATTERY_STATUS"):
        recv(conn, mtype)

    assert command(conn, 176, 1, GUIDED) == 0
    recv(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == GUIDED and m.get_srcComponent() == 1)
    assert command(conn, 400, 1) == 0
    assert command(conn, 22, 0, 0, 0, 0, 0, 0, 3.0) == 0
    recv(conn, "LOCAL_POSITION_NED", 15, lambda m: m.z < -2.8)

    mask = 0b0000_1101_1100_0111  # velocity only, as MAVSDK sends it (0x0DC7 incl. yaw rate ignore)
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:
        conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, mask, 0, 0, 0, -1.0, 0.5, 0, 0, 0, 0, 0, 0)
        # Keep reading, as MAVProxy does: the vehicle streams about 100 datagrams a second, and a client that
        # stops reading for 3 s overflows its socket's receive buffer, after which the kernel drops what
        # arrives next (this test once lost the LAND command's COMMAND_ACK that way).
        drain(conn)
        time.sleep(0.05)
    recv(conn, "LOCAL_POSITION_NED", 2.0, lambda m: abs(m.vx + 1.0) < 0.2 and abs(m.vy - 0.5) < 0.2)

    assert command(conn, 21) == 0
    recv(
        conn, "EXTENDED_SYS_STATE", 20, lambda m: m.landed_state == mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
    )
    recv(conn, "HEARTBEAT", 10, lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128)


def test_mavutil_sees_its_velocity_setpoints_time_out_into_a_hold(conn: Any) -> None:
    assert command(conn, 176, 1, GUIDED) == 0
    assert command(conn, 400, 1) == 0
    assert command(conn, 22, 0, 0, 0, 0, 0, 0, 2.0) == 0
    recv(conn, "LOCAL_POSITION_NED", 15, lambda m: m.z < -1.8)
    conn.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, 0)
    # GUID_TIMEOUT is 3 s: the vehicle must report the timeout and come to a stop.
    st = recv(conn, "STATUSTEXT", 6, lambda m: "timeout" in m.text.lower())
    assert "holding" in st.text.lower()
    recv(conn, "LOCAL_POSITION_NED", 6, lambda m: abs(m.vx) < 0.1)


def test_mavutil_uploads_downloads_missions_and_uses_the_parameter_protocol(conn: Any) -> None:
    m = conn.mav
    items = [(22, 0, 0, 5.0), (16, 447260000, -930758660, 5.0), (21, 447260000, -930758660, 0.0)]
    m.mission_count_send(1, 1, len(items), 0)
    for _ in items:
        req = recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST"])
        cmd, lat, lon, alt = items[req.seq]
        m.mission_item_int_send(1, 1, req.seq, 6, cmd, int(req.seq == 0), 1, 0, 0, 0, 0, lat, lon, alt, 0)
    assert recv(conn, "MISSION_ACK").type == mavutil.mavlink.MAV_MISSION_ACCEPTED

    m.mission_request_list_send(1, 1, 0)
    assert recv(conn, "MISSION_COUNT").count == 3
    got = []
    for seq in range(3):
        m.mission_request_int_send(1, 1, seq, 0)
        it = recv(conn, "MISSION_ITEM_INT", cond=lambda x, s=seq: x.seq == s)
        got.append((it.command, it.x, it.y, it.z))
    m.mission_ack_send(1, 1, 0, 0)
    assert got == [(c, la, lo, pytest.approx(al)) for c, la, lo, al in items]

    m.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    assert recv(conn, "PARAM_VALUE", cond=lambda p: p.param_id == "WPNAV_SPEED").param_value == pytest.approx(
        500
    )
    m.param_set_send(1, 1, b"WPNAV_SPEED", 400.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(conn, "PARAM_VALUE", cond=lambda p: p.param_id == "WPNAV_SPEED").param_value == pytest.approx(
        400
    )
    m.param_request_list_send(1, 1)
    first = recv(conn, "PARAM_VALUE")
    seen = {first.param_id}
    deadline = time.monotonic() + 10
    while len(seen) < first.param_count and time.monotonic() < deadline:
        p = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None:
            seen.add(p.param_id)
    assert len(seen) == first.param_count


def test_a_signing_vehicle_answers_signed_clients_and_refuses_unsigned_ones(tmp_path: Any) -> None:
    from edge.links.signing import load_signing_key, signing_timestamp
    from tests.integration.conftest import start_autopilots, stop

    keyfile = tmp_path / "bench.key"
    keyfile.write_text("bench passphrase\n")
    ap = start_autopilots("--signing-key", str(keyfile), "--require-signing")
    try:
        signed = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ap.api_port()}", source_system=255)
        signed.setup_signing(load_signing_key(keyfile), sign_outgoing=True)
        signed.mav.signing.timestamp = signing_timestamp(time.time())
        assert signed.wait_heartbeat(timeout=10) is not None
        hb = recv(signed, "HEARTBEAT", cond=lambda m: m.get_srcComponent() == 1)
        assert hb.get_signed()
        assert command(signed, 176, 1, GUIDED) == 0
        signed.close()

        unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.bound_port()}", source_system=254)
        unsigned.mav.command_long_send(1, 1, 176, 0, 1, LOITER_MODE, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            m = unsigned.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            assert m is None, "an unsigned command was answered"
        unsigned.close()
    finally:
        out = stop(ap)
    assert "unsigned" in out.lower() or "refused" in out.lower()
