"""Conformance against the real vehicle: the server in front of the real autopilot, on the lockstep bench."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import load_world

WORLD = Path(__file__).resolve().parents[3] / "hil" / "worlds" / "empty.toml"
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
GUIDED, AUTO, LAND = 4, 3, 9


class Peer:
    """A pymavlink client on a lockstep link: what it sends arrives at the vehicle's next step."""

    def __init__(self, bench: LockstepWorld, sysid: int, ids: tuple[int, int]) -> None:
        self.bench = bench
        self.end = bench.connect(sysid, f"{ids[0]}/{ids[1]}")
        self.mav = mavlink.MAVLink(None, ids[0], ids[1])
        self.rx = mavlink.MAVLink(None, ids[0], ids[1])
        self.target = sysid
        self.received: list[Any] = []

    def send(self, msg: Any) -> None:
        self.end.send(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) & 0xFF

    def pump(self) -> None:
        for datagram in self.end.drain():
            self.received.extend(self.rx.parse_buffer(datagram) or [])

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Step the bench; stop early (True) once `until` holds."""

        def step(_: LockstepWorld) -> bool:
            self.pump()
            return until is not None and until()

        self.bench.run_for(seconds, step)
        self.pump()
        return until is not None and until()

    def of_type(self, name: str) -> list[Any]:
        self.pump()
        return [m for m in self.received if m.get_type() == name]

    def last(self, name: str) -> Any:
        msgs = self.of_type(name)
        assert msgs, f"no {name}"
        return msgs[-1]

    def command(self, command: int, *params: float) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(self.target, 1, command, 0, *p))
        acks: list[Any] = []

        def acked() -> bool:
            acks[:] = [a for a in self.of_type("COMMAND_ACK") if a.command == command]
            return bool(acks)

        assert self.run(1.0, acked), f"no COMMAND_ACK for {command}"
        return acks[-1]

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0, 3))


@pytest.fixture
def bench() -> LockstepWorld:
    return LockstepWorld(load_world(WORLD), [VehicleConfig(sysid=1)])


def take_off(peer: Peer, alt_m: float = 3.0) -> None:
    """What MAVSDK does for ArduPilot: GUIDED, arm, NAV_TAKEOFF; then wait until at altitude."""
    assert peer.run(10.0, lambda: bool(peer.of_type("GPS_RAW_INT")) and bool(peer.of_type("HOME_POSITION")))
    assert peer.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    assert peer.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    ack = peer.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, alt_m)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    # The autopilot takes setpoints once its takeoff is complete, and says so.
    assert peer.run(20.0, lambda: "Takeoff complete" in [m.text for m in peer.of_type("STATUSTEXT")])
    assert peer.last("GLOBAL_POSITION_INT").relative_alt > (alt_m - 0.3) * 1000


def test_an_idle_vehicle_reports_like_a_disarmed_arducopter(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    gcs.run(3.0)
    hb = gcs.last("HEARTBEAT")
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert (hb.type, hb.autopilot, hb.custom_mode) == (
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        0,
    )
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY
    assert gcs.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    gp = gcs.last("GLOBAL_POSITION_INT")
    assert gp.lat == pytest.approx(447_258_010, abs=50) and gp.lon == pytest.approx(-930_758_660, abs=50)
    assert gcs.last("GPS_RAW_INT").fix_type >= 3
    assert gcs.last("HOME_POSITION").latitude == pytest.approx(447_258_010, abs=50)
    assert gcs.last("SYS_STATUS").voltage_battery > 14_000
    assert gcs.last("ATTITUDE").time_boot_ms == pytest.approx(3000, abs=300)


def test_guided_takeoff_the_way_mavsdk_does_it_reaches_the_altitude(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    take_off(gcs, 3.0)
    gcs.run(1.1)  # one more of each 1 Hz message
    hb = gcs.last("HEARTBEAT")
    assert hb.custom_mode == GUIDED and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert gcs.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert gcs.last("LOCAL_POSITION_NED").z == pytest.approx(-3.0, abs=0.4)


def test_a_companion_flies_velocity_setpoints_and_lands(bench: LockstepWorld) -> None:
    companion = Peer(bench, 1, (1, 191))
    take_off(companion, 3.0)
    for _ in range(60):  # 3 s of MAVSDK-style 20 Hz velocity setpoints
        companion.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, 1.0, 0.5, 0.0, 0, 0, 0, 0.0, 0.0
            )
        )
        companion.heartbeat()
        companion.run(0.05)
    lp = companion.last("LOCAL_POSITION_NED")
    assert lp.vx == pytest.approx(1.0, abs=0.2) and lp.vy == pytest.approx(0.5, abs=0.2)
    assert bench.vehicle(1).server.counters().setpoints_accepted == 60
    assert companion.command(mavlink.MAV_CMD_NAV_LAND).result == mavlink.MAV_RESULT_ACCEPTED

    def landed() -> bool:
        companion.heartbeat()
        return not companion.last("HEARTBEAT").base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

    assert companion.run(30.0, landed)
    assert companion.last("EXTENDED_SYS_STATE").landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_a_refusal_by_the_autopilot_is_acked_and_explained_once(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    gcs.run(1.0)
    ack = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    assert ack.result == mavlink.MAV_RESULT_FAILED
    texts = [m.text for m in gcs.of_type("STATUSTEXT")]
    assert texts.count("Takeoff: needs GUIDED, mode is STABILIZE") == 1


def test_a_setpoint_outside_guided_is_not_flown(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    gcs.send(
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0.0, 0.0
        )
    )
    gcs.run(0.1)
    assert bench.vehicle(1).server.counters().setpoints_rejected_by_autopilot == 1


def test_a_mission_flown_in_auto_reports_each_item_reached(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    assert gcs.run(10.0, lambda: bool(gcs.of_type("HOME_POSITION")))
    home = gcs.last("HOME_POSITION")
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    nan = float("nan")
    items = [
        (rel, mavlink.MAV_CMD_NAV_TAKEOFF, home.latitude, home.longitude, 3.0),
        (rel, mavlink.MAV_CMD_NAV_WAYPOINT, home.latitude + 450, home.longitude, 3.0),  # ~5 m north
        (rel, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0.0),
    ]
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    for _ in range(len(items)):
        assert gcs.run(1.0, lambda: len(gcs.of_type("MISSION_REQUEST_INT")) > 0)
        req = gcs.of_type("MISSION_REQUEST_INT")[-1]
        gcs.received.remove(req)
        frame, cmd, x, y, z = items[req.seq]
        gcs.send(
            mavlink.MAVLink_mission_item_int_message(
                1, 1, req.seq, frame, cmd, 0, 1, 0, 0, 0, nan, x, y, z, 0
            )
        )
    assert gcs.run(1.0, lambda: bool(gcs.of_type("MISSION_ACK")))
    assert gcs.last("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    # As with ArduPilot: arm in GUIDED, then MISSION_START switches to AUTO and the takeoff item flies.
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, GUIDED).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 0).result == mavlink.MAV_RESULT_ACCEPTED

    def done() -> bool:
        gcs.heartbeat()
        return [m.seq for m in gcs.of_type("MISSION_ITEM_REACHED")] == [0, 1, 2]

    assert gcs.run(60.0, done), [m.seq for m in gcs.of_type("MISSION_ITEM_REACHED")]
    assert any(hb.custom_mode == AUTO for hb in gcs.of_type("HEARTBEAT"))
    lp = gcs.last("LOCAL_POSITION_NED")
    assert lp.x == pytest.approx(5.0, abs=0.8)


def test_parameters_stream_through_the_server(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    n = len(bench.vehicle(1).params)
    assert gcs.run(2.0, lambda: len(gcs.of_type("PARAM_VALUE")) >= n)
    values = gcs.of_type("PARAM_VALUE")
    assert len(values) == n and {v.param_count for v in values} == {n}
    assert sorted(v.param_index for v in values) == list(range(n))


def test_timesync_answers_with_the_vehicle_clock(bench: LockstepWorld) -> None:
    gcs = Peer(bench, 1, (255, 190))
    gcs.run(2.0)
    gcs.send(mavlink.MAVLink_timesync_message(0, 42))
    gcs.run(0.01)
    reply = gcs.last("TIMESYNC")
    assert reply.ts1 == 42
    assert reply.tc1 == pytest.approx(2.004e9, abs=5e6)


def test_several_vehicles_each_answer_only_their_own_sysid() -> None:
    bench = LockstepWorld(
        load_world(WORLD), [VehicleConfig(sysid=i, start_ned_m=(5.0 * i, 0.0, 0.0)) for i in (1, 2, 3)]
    )
    peers = {i: Peer(bench, i, (255, 190)) for i in (1, 2, 3)}
    bench.run_for(1.0)
    for i, peer in peers.items():
        assert {m.get_srcSystem() for m in peer.of_type("HEARTBEAT")} == {i}
    peers[2].target = 3  # a command for vehicle 3 sent on vehicle 2's link
    peers[2].send(
        mavlink.MAVLink_command_long_message(
            3, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
    )
    bench.run_for(0.1)
    assert bench.vehicle(2).server.counters().ignored_other_sysid == 1
    assert not bench.vehicle(3).autopilot.status().armed
