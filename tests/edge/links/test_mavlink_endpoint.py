"""The MAVLink endpoint decodes real pymavlink-encoded messages; "unknown" sentinels become None."""

from __future__ import annotations

import os
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.core.types import GpsFix, RangeReading, VehicleStatus
from edge.links.mavlink_endpoint import MavlinkEndpoint

UINT16_MAX = 65535
DOWN = mavlink.MAV_SENSOR_ROTATION_PITCH_270


def autopilot(sysid: int = 1) -> Any:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def heartbeat(mav: Any, mode: int = 4, armed: bool = False) -> bytes:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    msg = mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, mavlink.MAV_STATE_ACTIVE
    )
    return bytes(msg.pack(mav))


def found(source: str = "udp:127.0.0.1:14580") -> tuple[MavlinkEndpoint, Any]:
    ep = MavlinkEndpoint(sysid=1)
    ap = autopilot()
    (status,) = ep.feed(heartbeat(ap, armed=True), 1, source)
    assert isinstance(status, VehicleStatus)
    assert status.armed and status.mode == 4
    return ep, ap


def distance(mav: Any, current_cm: int, orientation: int = DOWN) -> bytes:
    msg = mav.distance_sensor_encode(1000, 20, 765, current_cm, 1, 0, orientation, 255)
    return bytes(msg.pack(mav))


def gps(mav: Any, *, eph: int = 120, epv: int = 200, vel: int = 150, cog: int = 9000) -> bytes:
    msg = mav.gps_raw_int_encode(1_000_000, 3, 447258010, -930758660, 285_211, eph, epv, vel, cog, 14)
    return bytes(msg.pack(mav))


def test_distance_sensor_unknown_distance_sentinel_decodes_to_none() -> None:
    ep, ap = found()
    (r,) = ep.feed(distance(ap, UINT16_MAX), 2, "udp:127.0.0.1:14580")
    assert isinstance(r, RangeReading)
    assert r.distance_m is None
    assert (r.min_m, r.max_m) == (0.20, 7.65)


def test_distance_sensor_reading_decodes_to_metres() -> None:
    ep, ap = found()
    (r,) = ep.feed(distance(ap, 123), 2, "udp:127.0.0.1:14580")
    assert isinstance(r, RangeReading)
    assert r.distance_m == 1.23
    assert r.t_ns == 2
    assert r.source == "mavlink"


def test_a_distance_sensor_not_looking_down_is_not_an_altimeter() -> None:
    ep, ap = found()
    assert ep.feed(distance(ap, 300, orientation=mavlink.MAV_SENSOR_ROTATION_NONE), 2) == []


def test_gps_raw_int_unknown_accuracy_and_velocity_sentinels_decode_to_none() -> None:
    ep, ap = found()
    (fix,) = ep.feed(gps(ap, eph=UINT16_MAX, epv=UINT16_MAX, vel=UINT16_MAX, cog=UINT16_MAX), 3)
    assert isinstance(fix, GpsFix)
    assert fix.eph_m is None
    assert fix.epv_m is None
    assert fix.vel_ned_mps is None
    assert fix.lat_deg == 44.725801
    assert fix.lon_deg == -93.075866
    assert fix.alt_msl_m == 285.211


def test_gps_raw_int_known_accuracy_and_velocity_decode_in_si_units() -> None:
    ep, ap = found()
    (fix,) = ep.feed(gps(ap), 3)
    assert isinstance(fix, GpsFix)
    assert (fix.eph_m, fix.epv_m) == (1.2, 2.0)
    assert fix.vel_ned_mps is not None
    vn, ve, _ = fix.vel_ned_mps
    assert abs(vn) < 1e-9  # course 90 degrees: due east
    assert abs(ve - 1.5) < 1e-9
    assert fix.fix_type == 3
    assert fix.satellites == 14


def test_unknown_only_in_course_still_drops_the_velocity() -> None:
    ep, ap = found()
    (fix,) = ep.feed(gps(ap, cog=UINT16_MAX), 3)
    assert isinstance(fix, GpsFix)
    assert fix.vel_ned_mps is None
    assert fix.eph_m == 1.2


def test_malformed_bytes_are_counted_and_the_next_good_message_still_decodes() -> None:
    ep, ap = found()
    good = distance(ap, 200)
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF  # payload byte: the CRC no longer matches
    for junk in (b"\x00\x01\x02garbage", bytes(corrupt), good[:7], b"\xfd"):
        assert ep.feed(junk, 4) == []
    assert ep.counters.bad_data >= 2
    ep2 = MavlinkEndpoint(sysid=1)
    ep2.feed(heartbeat(ap), 1)
    (r,) = ep2.feed(b"\x55\xaa" + good, 5)
    assert isinstance(r, RangeReading)


def test_a_second_autopilot_with_the_same_sysid_from_another_source_is_ignored() -> None:
    ep, _ = found("udp:127.0.0.1:14580")
    impostor = autopilot(1)
    assert ep.feed(heartbeat(impostor, mode=9), 10, "udp:10.0.0.9:14580") == []
    assert ep.feed(distance(impostor, 50), 11, "udp:10.0.0.9:14580") == []
    assert ep.counters.duplicate_autopilot == 2


def test_another_system_is_counted_not_decoded() -> None:
    ep, _ = found()
    other = autopilot(7)
    assert ep.feed(distance(other, 50), 11, "udp:127.0.0.1:14580") == []
    assert ep.counters.other_system == 1


def test_heartbeats_of_ground_stations_and_companions_do_not_make_an_autopilot() -> None:
    ep = MavlinkEndpoint(sysid=1)
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert ep.feed(bytes(hb.pack(gcs)), 1) == []
    assert ep.target_sysid is None


def test_an_autopilot_silent_for_a_link_timeout_is_followed_to_its_new_address() -> None:
    ep, _ = found("udp:127.0.0.1:14580")
    rebooted = autopilot(1)
    late = 4_000_000_000  # 4 s after the last heartbeat from the first address (timeout 3 s)
    (status,) = ep.feed(heartbeat(rebooted, mode=5), late, "udp:127.0.0.1:14999")
    assert isinstance(status, VehicleStatus) and status.mode == 5
    assert ep.counters.autopilot_moved == 1
    # And now the old address is the stranger.
    assert ep.feed(heartbeat(autopilot(1)), late + 1, "udp:127.0.0.1:14580") == []


def test_a_frame_cut_short_at_the_end_of_a_datagram_does_not_swallow_the_next_datagram() -> None:
    ep, ap = found()
    whole = heartbeat(ap, mode=9)
    assert ep.feed(whole[:7], 2, "udp:127.0.0.1:14580", datagram=True) == []
    assert ep.counters.truncated_frames >= 1
    (status,) = ep.feed(heartbeat(ap, mode=3), 3, "udp:127.0.0.1:14580", datagram=True)
    assert isinstance(status, VehicleStatus) and status.mode == 3
