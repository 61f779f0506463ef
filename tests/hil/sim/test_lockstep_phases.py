"""LockstepWorld steps its vehicles in three phases (every vehicle's control, then every JSBSim step back
to back, then every vehicle's sensors and MAVLink): a vehicle among others flies exactly as it does alone,
stepped by VirtualVehicle.step."""

from __future__ import annotations

from pathlib import Path

from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VehicleConfig, VirtualVehicle
from hil.sim.world import load_world
from tests.hil.mavlink.test_server_vehicle import Peer, take_off

WORLD = Path(__file__).resolve().parents[3] / "hil" / "worlds" / "empty.toml"


class _Alone(LockstepWorld):
    """One vehicle stepped by VirtualVehicle.step, as the world stepped it before its phases."""

    def step(self) -> None:
        for v, channel, end in self._links:
            for datagram in end.drain():
                v.server.receive(channel, datagram, v.t_s)
        for v in self.vehicles.values():
            VirtualVehicle.step(v)
        self._steps += 1


def _fly(bench: LockstepWorld) -> list[tuple[object, ...]]:
    peer = Peer(bench, 1, (255, 190))
    take_off(peer, 2.0)
    truths = []
    for _ in range(200):
        bench.step()
        t = bench.vehicle(1).truth
        truths.append((t.t_s, t.pos_ned_m, t.vel_ned_mps, t.euler_rad, t.rates_body_rps, t.motor_cmd))
    peer.pump()
    truths.append(tuple(m.get_msgbuf() for m in peer.received))
    return truths


def test_a_vehicle_among_others_flies_as_it_does_alone() -> None:
    world = load_world(WORLD)
    alone = _Alone(world, [VehicleConfig(sysid=1, sensor_profile="paper", seed=5)])
    crowd = LockstepWorld(
        world,
        [
            VehicleConfig(sysid=1, sensor_profile="paper", seed=5),
            VehicleConfig(sysid=2, start_ned_m=(5.0, 0.0, 0.0), sensor_profile="paper", seed=6),
        ],
    )
    flown_alone, flown_in_crowd = _fly(alone), _fly(crowd)
    assert flown_alone[-2][1][2] < -1.5  # it flew
    assert flown_in_crowd == flown_alone
