"""The real-time server paces the lockstep world to the wall clock without changing what happens in it."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.errors import ConfigError
from hil.lockstep import LockstepWorld
from hil.realtime import PortLayout, RealtimeServer
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import builtin_world
from tests.integration.conftest import _free_udp_block

pytestmark = pytest.mark.realtime


def scripted_world() -> tuple[LockstepWorld, list[tuple[float, bytes]]]:
    """A world and a schedule of (sim time, datagram): GUIDED, arm, take off, fly a velocity."""
    w = LockstepWorld(builtin_world("arena"), [VehicleConfig(sensor_profile="paper", seed=3)])
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def cmd(c: int, *p: float) -> bytes:
        params = [*p] + [0.0] * (7 - len(p))
        return bytes(gcs.command_long_encode(1, 1, c, 0, *params).pack(gcs))

    script = [(1.0, cmd(176, 1, 4)), (1.1, cmd(400, 1)), (1.2, cmd(22, 0, 0, 0, 0, 0, 0, 2.0))]
    for k in range(30):
        sp = gcs.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1.0, -0.5, 0, 0, 0, 0, 0, 0
        )
        script.append((4.0 + 0.1 * k, bytes(sp.pack(gcs))))
    return w, script


def trace_of(mode: str, speedup: float = 1.0) -> list[tuple[float, ...]]:
    w, script = scripted_world()
    end = w.connect(1, name="script")
    pending = list(script)
    trace: list[tuple[float, ...]] = []

    def on_step(world: LockstepWorld) -> None:
        while pending and pending[0][0] <= world.t_s + 1e-9:
            end.send(pending.pop(0)[1])
        end.drain()
        t = world.vehicle(1).truth
        trace.append((t.t_s, *t.pos_ned_m, *t.vel_ned_mps, *t.euler_rad))

    if mode == "lockstep":
        w.run_for(7.0, on_step=on_step)
    else:
        off = _free_udp_block()
        lay = PortLayout(14580 + off, 14540 + off, 18570 + off, 14550 + off)
        server = RealtimeServer(w, speedup=speedup, layout=lay)
        try:
            server.run(duration_s=7.0, on_step=on_step)
        finally:
            server.close()
    return trace


def test_the_same_inputs_give_the_same_trajectory_bit_for_bit_at_any_speed_up():
    reference = trace_of("lockstep")
    assert reference[-1][1] > 1.0  # it flew: north at 1 m/s for a few seconds
    t0 = time.monotonic()
    fast = trace_of("realtime", speedup=20.0)
    wall_fast = time.monotonic() - t0
    t0 = time.monotonic()
    slow = trace_of("realtime", speedup=3.5)
    wall_slow = time.monotonic() - t0
    assert fast == reference
    assert slow == reference
    # And the pacing was real: 7 s of sim time took about 7/3.5 s of wall time.
    assert wall_slow == pytest.approx(7.0 / 3.5, rel=0.25)
    assert wall_fast < wall_slow


def test_the_server_streams_telemetry_on_the_px4_port_layout():
    off = _free_udp_block()
    lay = PortLayout(14580 + off, 14540 + off, 18570 + off, 14550 + off)
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", lay.api_remote(2)))
    w = LockstepWorld(
        builtin_world("empty"), [VehicleConfig(sysid=i, start_ned_m=(0.0, 3.0 * i, 0.0)) for i in (1, 2)]
    )
    server = RealtimeServer(w, speedup=5.0, layout=lay)
    try:
        server.run(duration_s=2.0)
        parser = mavlink.MAVLink(None)
        sysids: set[int] = set()
        listener.settimeout(0.2)
        # The server has stopped; read what it sent to this port while it ran.
        while True:
            try:
                data = listener.recv(65535)
            except TimeoutError:
                break
            sysids |= {m.get_srcSystem() for m in parser.parse_buffer(data) or []}
        assert sysids == {2}  # vehicle 2 sends to 14541 (+offset), vehicle 1 to 14540
    finally:
        server.close()
        listener.close()


def test_a_port_that_is_taken_is_a_clear_error_naming_it():
    off = _free_udp_block()
    lay = PortLayout(14580 + off, 14540 + off, 18570 + off, 14550 + off)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", lay.api_bind(1)))
    try:
        w = LockstepWorld(builtin_world("empty"), [VehicleConfig()])
        with pytest.raises(ConfigError, match=f"127.0.0.1:{lay.api_bind(1)}"):
            RealtimeServer(w, layout=lay)
    finally:
        blocker.close()
