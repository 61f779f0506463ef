"""SET_POSITION_TARGET_* become GuidedTargets; what cannot be flown is refused, logged and announced."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.sim.autopilot_api import GuidedTarget, Home, MavResult, NavEstimate, Outcome
from tests.hil.mavlink.server_harness import ORIGIN, Bench, Client, type_mask

NAN = math.nan
LOCAL = mavlink.MAV_FRAME_LOCAL_NED
# The masks MAVSDK's offboard plugin sends (0x09C7 and 0x09F8): velocity or position, with yaw.
MAVSDK_VELOCITY = type_mask("pos", "acc", "yaw_rate")
MAVSDK_POSITION = type_mask("vel", "acc", "yaw_rate")


def local(
    client: Client,
    mask: int,
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    acc: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
    frame: int = LOCAL,
) -> None:
    client.send(
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate
        )
    )


def targets(bench: Bench) -> list[GuidedTarget]:
    return [args[2] for args in bench.ap.called("set_guided_target")]


def test_mavsdk_velocity_setpoint_becomes_a_velocity_target_with_yaw() -> None:
    bench = Bench()
    local(bench.client(), MAVSDK_VELOCITY, vel=(1.0, -2.0, 0.5), yaw=0.3)
    (t,) = targets(bench)
    assert (t.pos_ned_m, t.vel_ned_mps, t.yaw_rate_rps) == (None, (1.0, -2.0, 0.5), None)
    assert t.yaw_rad == pytest.approx(0.3)
    assert bench.server.counters().setpoints_accepted == 1


def test_mavsdk_position_setpoint_becomes_a_position_target() -> None:
    bench = Bench()
    local(bench.client(), MAVSDK_POSITION, pos=(8.0, 8.0, -3.0), yaw=1.0)
    (t,) = targets(bench)
    assert t.pos_ned_m == (8.0, 8.0, -3.0) and t.vel_ned_mps is None and t.yaw_rad == pytest.approx(1.0)


def test_position_with_velocity_feed_forward_and_yaw_rate() -> None:
    bench = Bench()
    local(bench.client(), type_mask("acc", "yaw"), pos=(1.0, 2.0, -3.0), vel=(0.5, 0.0, 0.0), yaw_rate=0.2)
    (t,) = targets(bench)
    assert t.pos_ned_m == (1.0, 2.0, -3.0) and t.vel_ned_mps == (0.5, 0.0, 0.0)
    assert t.yaw_rad is None and t.yaw_rate_rps == pytest.approx(0.2)


def test_yaw_only_setpoint_is_passed_on() -> None:
    bench = Bench()
    local(bench.client(), type_mask("pos", "vel", "acc", "yaw_rate", force=True), yaw=2.0)
    (t,) = targets(bench)
    assert t.pos_ned_m is None and t.vel_ned_mps is None and t.yaw_rad == pytest.approx(2.0)


def test_body_frame_velocity_is_rotated_by_the_heading() -> None:
    bench = Bench()
    bench.ap.nav = NavEstimate((5.0, 5.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0))
    local(
        bench.client(),
        type_mask("pos", "acc", "yaw"),
        vel=(1.0, 0.0, 0.2),
        yaw_rate=0.1,
        frame=mavlink.MAV_FRAME_BODY_NED,
    )
    (t,) = targets(bench)
    # Facing east: forward is east.
    assert t.vel_ned_mps == pytest.approx((0.0, 1.0, 0.2), abs=1e-6)
    assert t.yaw_rate_rps == pytest.approx(0.1)


def test_body_offset_position_is_relative_to_the_vehicle_and_yaw_to_its_heading() -> None:
    bench = Bench()
    bench.ap.nav = NavEstimate((5.0, 5.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0))
    local(
        bench.client(),
        MAVSDK_POSITION,
        pos=(2.0, 1.0, -1.0),
        yaw=math.pi,
        frame=mavlink.MAV_FRAME_BODY_OFFSET_NED,
    )
    (t,) = targets(bench)
    assert t.pos_ned_m == pytest.approx((4.0, 7.0, -3.0))
    assert t.yaw_rad == pytest.approx(-math.pi / 2)


def test_local_offset_position_is_relative_but_not_rotated() -> None:
    bench = Bench()
    bench.ap.nav = NavEstimate((5.0, 5.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0))
    local(
        bench.client(),
        MAVSDK_POSITION,
        pos=(2.0, 1.0, 0.0),
        yaw=0.5,
        frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    )
    (t,) = targets(bench)
    assert t.pos_ned_m == pytest.approx((7.0, 6.0, -2.0)) and t.yaw_rad == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("mask", "why"),
    [
        (type_mask("pos", "vel", "acc", "yaw", "yaw_rate"), "commands nothing"),
        (type_mask("pos", "vel", "yaw", "yaw_rate"), "acceleration unsupported"),
        (type_mask("pos", "vel", "yaw", "yaw_rate", force=True), "force unsupported"),
        (type_mask("pos", "acc"), "yaw and yaw rate both set"),
        (type_mask("z", "acc", "yaw_rate"), "some position axes ignored"),
        (type_mask("pos", "vz", "acc", "yaw_rate"), "some velocity axes ignored"),
    ],
)
def test_impossible_type_masks_are_refused_with_a_statustext(mask: int, why: str) -> None:
    bench = Bench()
    gcs = bench.client()
    local(gcs, mask, vel=(1.0, 0.0, 0.0), acc=(0.5, 0.0, 0.0))
    assert targets(bench) == []
    assert bench.server.counters().refused_setpoints == 1
    assert any(why in t for t in gcs.texts()), gcs.texts()


def test_nan_in_an_enabled_field_is_refused_and_nan_in_an_ignored_field_is_not() -> None:
    bench = Bench()
    gcs = bench.client()
    local(gcs, MAVSDK_VELOCITY, vel=(1.0, NAN, 0.0))
    assert targets(bench) == []
    assert any("vy is nan" in t for t in gcs.texts())
    local(gcs, MAVSDK_VELOCITY, pos=(NAN, NAN, NAN), vel=(1.0, 0.0, 0.0))
    assert len(targets(bench)) == 1


def test_an_unsupported_frame_is_ignored_and_logged_without_statustext() -> None:
    bench = Bench()
    gcs = bench.client()
    local(gcs, MAVSDK_VELOCITY, vel=(1.0, 0.0, 0.0), frame=mavlink.MAV_FRAME_BODY_FRD)
    assert targets(bench) == []
    assert bench.server.counters().setpoints_unsupported_frame == 1
    assert gcs.texts() == []


def test_refusal_statustext_is_limited_to_one_a_second_but_every_refusal_is_counted() -> None:
    bench = Bench()
    gcs = bench.client()
    for _ in range(20):
        local(gcs, type_mask("pos", "vel", "acc", "yaw", "yaw_rate"))
        bench.run(0.05)
    assert bench.server.counters().refused_setpoints == 20
    assert len([t for t in gcs.texts() if "commands nothing" in t]) == 1


def test_an_autopilot_refusal_is_counted() -> None:
    bench = Bench()
    bench.ap.outcomes["set_guided_target"] = Outcome(MavResult.DENIED, "Setpoint ignored: mode is LOITER")
    local(bench.client(), MAVSDK_VELOCITY, vel=(1.0, 0.0, 0.0))
    assert bench.server.counters().setpoints_rejected_by_autopilot == 1


def test_setpoints_for_another_vehicle_are_ignored() -> None:
    bench = Bench()
    gcs = bench.client()
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(0, 2, 1, LOCAL, MAVSDK_VELOCITY, *[0.0] * 11)
    )
    assert targets(bench) == []
    assert bench.server.counters().ignored_other_sysid == 1


def test_global_setpoint_is_converted_to_the_local_frame() -> None:
    bench = Bench()
    bench.ap.home = Home(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_msl_m + 1.0, (0.0, 0.0, -1.0))
    gcs = bench.client()
    lat, lon, _ = ORIGIN.to_geodetic((30.0, 40.0, 0.0))
    gcs.send(
        mavlink.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            MAVSDK_POSITION,
            round(lat * 1e7),
            round(lon * 1e7),
            4.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0.0,
            0.0,
        )
    )
    (t,) = targets(bench)
    assert t.pos_ned_m == pytest.approx((30.0, 40.0, -5.0), abs=0.02)


def test_global_setpoint_without_home_is_refused() -> None:
    bench = Bench(origin=None)
    gcs = bench.client()
    gcs.send(
        mavlink.MAVLink_set_position_target_global_int_message(
            0,
            1,
            1,
            mavlink.MAV_FRAME_GLOBAL_INT,
            MAVSDK_POSITION,
            447_000_000,
            -930_000_000,
            300.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0.0,
            0.0,
        )
    )
    assert targets(bench) == []
    assert any("needs a home" in t for t in gcs.texts())
