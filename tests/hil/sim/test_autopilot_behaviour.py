"""The virtual autopilot behaves like ArduPilot Copter: arming checks, takeoff, landing, failsafes, control.

Every test flies the real vehicle (JSBSim, sensors, autopilot, MAVLink server) on the lockstep clock and
talks to it with pymavlink over the in-memory link, as a GCS or a companion would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.links.memory import PipeEnd
from hil.lockstep import LockstepWorld
from hil.sim.autopilot_api import FlightMode, LandedState
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import Cylinder, World, builtin_world

GUIDED, LOITER, LAND = 4, 5, 9


@dataclass
class Client:
    """A MAVLink peer on the lockstep link, keeping every message it received."""

    world: LockstepWorld
    end: PipeEnd
    sysid: int = 255
    compid: int = 190
    mav: Any = None
    parser: Any = None
    inbox: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.parser = mavlink.MAVLink(None)

    def send(self, msg: Any) -> None:
        self.end.send(msg.pack(self.mav))

    def pump(self) -> None:
        for d in self.end.drain():
            self.inbox.extend(self.parser.parse_buffer(d) or [])

    def command(self, cmd: int, *p: float) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *params))
        self.world.run_for(0.1)
        self.pump()
        acks = [m for m in self.inbox if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert acks, f"no COMMAND_ACK for {cmd}"
        self.inbox.remove(acks[-1])
        return int(acks[-1].result)

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def texts(self) -> list[str]:
        self.pump()
        return [m.text for m in self.inbox if m.get_type() == "STATUSTEXT"]

    def velocity(self, vn: float, ve: float, vd: float = 0.0) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x0DC7, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
            )
        )


def make_world(world: World | None = None, **cfg: Any) -> tuple[LockstepWorld, Client]:
    w = LockstepWorld(world or builtin_world("empty"), [VehicleConfig(**cfg)])
    return w, Client(w, w.connect(1))


def take_off(w: LockstepWorld, c: Client, alt_m: float = 3.0, tol_m: float = 0.15) -> None:
    w.run_for(1.0)
    assert c.command(176, 1, GUIDED) == 0
    assert c.command(400, 1) == 0
    assert c.command(22, 0, 0, 0, 0, 0, 0, alt_m) == 0
    for _ in range(20):
        c.heartbeat()
        w.run_for(0.5)
    assert w.vehicle(1).truth.pos_ned_m[2] == pytest.approx(-alt_m, abs=tol_m)


def test_arming_is_refused_with_a_reason_until_the_position_estimate_is_ready():
    w, c = make_world()
    # No positioning fix has arrived at t = 0: a GCS gets FAILED and the PreArm reason.
    assert c.command(400, 1) == mavlink.MAV_RESULT_FAILED
    assert any(t.startswith("PreArm") for t in c.texts())
    w.run_for(1.0)
    assert c.command(400, 1) == mavlink.MAV_RESULT_ACCEPTED


def test_force_arming_skips_the_checks_as_21196_does_in_ardupilot():
    _, c = make_world()
    assert c.command(400, 1, 21196) == mavlink.MAV_RESULT_ACCEPTED


def test_takeoff_climbs_to_the_commanded_height_and_land_touches_down_gently_and_disarms():
    w, c = make_world()
    take_off(w, c, 4.0)
    ap = w.vehicle(1).autopilot
    assert ap.landed_state == LandedState.IN_AIR
    assert c.command(21) == 0
    peak_descent = 0.0
    for _ in range(round(15 / w.dt_s)):
        w.step()
        peak_descent = max(peak_descent, w.vehicle(1).truth.vel_ned_mps[2])
        if not ap.armed:
            break
    assert not ap.armed and ap.mode == FlightMode.LAND
    assert w.vehicle(1).crash is None
    assert peak_descent < 1.6  # LAND_SPEED_HIGH / WPNAV_SPEED_DN is 1.5 m/s
    assert "Landed" in c.texts()


def test_an_armed_vehicle_that_never_takes_off_disarms_after_disarm_delay():
    w, c = make_world()
    w.run_for(1.0)
    assert c.command(176, 1, GUIDED) == 0
    assert c.command(400, 1) == 0
    w.run_for(10.5)
    assert not w.vehicle(1).autopilot.armed
    assert any("auto-disarm" in t for t in c.texts())


def test_a_stale_velocity_setpoint_stops_the_vehicle_after_guid_timeout():
    w, c = make_world()
    take_off(w, c)
    c.velocity(2.0, 0.0)
    w.run_for(2.5)
    assert w.vehicle(1).truth.vel_ned_mps[0] > 1.5
    for _ in range(10):
        c.heartbeat()
        w.run_for(0.5)
    assert abs(w.vehicle(1).truth.vel_ned_mps[0]) < 0.1
    assert w.vehicle(1).autopilot.mode == FlightMode.GUIDED
    assert "Guided setpoint timeout: holding" in c.texts()


def test_losing_the_controlling_companions_heartbeat_lands_the_vehicle():
    w, c = make_world()
    take_off(w, c)
    # Heartbeats stop: after FS_GCS_TIMEOUT (5 s) the FS_GCS_ENABLE action (5 = LAND) starts.
    w.run_for(5.5)
    ap = w.vehicle(1).autopilot
    assert ap.mode == FlightMode.LAND
    assert "GCS Failsafe: Land" in c.texts()
    w.run_for(15.0)
    assert not ap.armed and w.vehicle(1).crash is None


def test_a_second_client_cannot_steer_a_vehicle_another_client_controls():
    w, c = make_world()
    take_off(w, c)
    intruder = Client(w, w.connect(1, name="intruder"), sysid=42, compid=191)
    for _ in range(30):
        c.heartbeat()
        c.velocity(0.0, 1.0)
        intruder.velocity(0.0, -1.0)
        w.run_for(0.1)
    assert w.vehicle(1).truth.vel_ned_mps[1] == pytest.approx(1.0, abs=0.15)
    assert any("ignored" in t and "42/191" in t for t in intruder.texts())
    # A GCS can still take over with a mode change, as on a real autopilot.
    assert intruder.command(176, 1, LOITER) == 0
    assert w.vehicle(1).autopilot.mode == FlightMode.LOITER


def test_rtl_climbs_returns_home_and_lands():
    w, c = make_world()
    take_off(w, c)
    assert (
        c.send(
            c.mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x0DF8, 10, 0, -3, 0, 0, 0, 0, 0, 0, 0, 0)
        )
        is None
    )
    for _ in range(24):
        c.heartbeat()
        w.run_for(0.5)
    assert w.vehicle(1).truth.pos_ned_m[0] == pytest.approx(10.0, abs=0.2)
    assert c.command(20) == 0
    ap = w.vehicle(1).autopilot
    for _ in range(120):
        c.heartbeat()
        w.run_for(0.5)
        if not ap.armed:
            break
    n, e, _ = w.vehicle(1).truth.pos_ned_m
    assert not ap.armed
    assert abs(n) < 0.5 and abs(e) < 0.5


def test_flying_into_an_obstacle_is_reported_as_a_crash_and_the_vehicle_stays_down():
    base = builtin_world("empty")
    pillar = World(
        name="pillar",
        origin_lat_deg=base.origin_lat_deg,
        origin_lon_deg=base.origin_lon_deg,
        origin_alt_msl_m=base.origin_alt_msl_m,
        arena=base.arena,
        obstacles=(Cylinder(6.0, 0.0, 1.0, 10.0),),
    )
    w, c = make_world(pillar)
    take_off(w, c)
    for _ in range(60):
        c.heartbeat()
        c.velocity(2.0, 0.0)
        w.run_for(0.1)
    v = w.vehicle(1)
    assert v.crash is not None and "obstacle" in v.crash.reason
    assert v.autopilot.crashed and not v.autopilot.armed
    assert any(t.startswith("Crash") for t in c.texts())
    assert c.command(400, 1) == mavlink.MAV_RESULT_FAILED


def test_the_same_seed_and_inputs_give_the_same_trajectory_bit_for_bit():
    def fly() -> list[tuple[float, ...]]:
        w, c = make_world(builtin_world("arena"), sensor_profile="paper", seed=7)
        take_off(w, c, 2.0, tol_m=0.5)  # the paper profile's fixes have 0.22 m vertical noise
        trace = []
        for i in range(40):
            c.heartbeat()
            c.velocity(1.0, 0.3 * (i % 3))
            w.run_for(0.1)
            t = w.vehicle(1).truth
            trace.append((*t.pos_ned_m, *t.vel_ned_mps, *t.euler_rad))
        return trace

    assert fly() == fly()


def test_auto_flies_an_uploaded_mission_takeoff_waypoint_land_after_arming_in_auto():
    w, c = make_world()
    w.run_for(1.0)
    home = w.vehicle(1).ned_to_geodetic((0.0, 0.0, 0.0))
    wp = w.vehicle(1).ned_to_geodetic((6.0, 4.0, 0.0))
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        (mavlink.MAV_CMD_NAV_TAKEOFF, home, 3.0),
        (mavlink.MAV_CMD_NAV_WAYPOINT, wp, 3.0),
        (mavlink.MAV_CMD_NAV_LAND, wp, 0.0),
    ]
    c.send(c.mav.mission_count_encode(1, 1, len(items), 0))
    for seq, (cmd, (lat, lon, _), alt) in enumerate(items):
        w.run_for(0.05)
        c.send(
            c.mav.mission_item_int_encode(
                1, 1, seq, frame, cmd, 0, 1, 0, 0, 0, 0, round(lat * 1e7), round(lon * 1e7), alt, 0
            )
        )
    w.run_for(0.2)
    c.pump()
    assert [m.type for m in c.inbox if m.get_type() == "MISSION_ACK"] == [mavlink.MAV_MISSION_ACCEPTED]
    assert c.command(176, 1, 3) == 0  # AUTO while disarmed: waits on the takeoff item
    assert c.command(400, 1) == 0
    ap = w.vehicle(1).autopilot
    for _ in range(120):
        c.heartbeat()
        w.run_for(0.5)
        if not ap.armed:
            break
    n, e, d = w.vehicle(1).truth.pos_ned_m
    assert not ap.armed and w.vehicle(1).crash is None
    assert n == pytest.approx(6.0, abs=0.3) and e == pytest.approx(4.0, abs=0.3) and abs(d) < 0.05
    c.pump()
    reached = [m.seq for m in c.inbox if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2]
