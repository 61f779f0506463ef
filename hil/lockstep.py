"""Lockstep bench: several virtual vehicles and their MAVLink links stepped on one simulated clock.

Clients talk to a vehicle through an in-memory datagram pipe (`connect`), so the same MAVLink encode and
decode code runs as on UDP. Datagrams a client sends are delivered at the start of the next physics step,
which is what makes a run repeatable: the same inputs at the same sim times give the same trajectory.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

import can

from edge.links.memory import MemoryPipe, PipeEnd
from hil.errors import ConfigError
from hil.sim.vehicle import VehicleConfig, VirtualVehicle
from hil.sim.world import World


class LockstepWorld:
    """Vehicles in one world, one clock. Vehicle i is addressed by its sysid."""

    def __init__(
        self,
        world: World,
        configs: Iterable[VehicleConfig],
        *,
        can_buses: Mapping[int, can.BusABC] | None = None,
    ) -> None:
        self.world = world
        self.vehicles: dict[int, VirtualVehicle] = {}
        for cfg in configs:
            if cfg.sysid in self.vehicles:
                raise ConfigError(f"two vehicles with sysid {cfg.sysid}: sysids must be unique")
            bus = (can_buses or {}).get(cfg.sysid)
            self.vehicles[cfg.sysid] = VirtualVehicle(world, cfg, can_bus=bus)
        if not self.vehicles:
            raise ConfigError("a lockstep world needs at least one vehicle")
        dts = {v.physics.dt_s for v in self.vehicles.values()}
        if len(dts) != 1:
            raise ConfigError(f"all vehicles must share one physics dt, got {sorted(dts)}")
        self.dt_s = dts.pop()
        self._links: list[tuple[VirtualVehicle, int, PipeEnd]] = []
        self._steps = 0

    @property
    def t_s(self) -> float:
        return self._steps * self.dt_s

    def vehicle(self, sysid: int) -> VirtualVehicle:
        try:
            return self.vehicles[sysid]
        except KeyError:
            raise ConfigError(f"no vehicle with sysid {sysid} (have {sorted(self.vehicles)})") from None

    def connect(self, sysid: int, name: str = "client") -> PipeEnd:
        """A new link to a vehicle; returns the client's end of the pipe."""
        v = self.vehicle(sysid)
        pipe = MemoryPipe(f"{name}<->{sysid}")
        channel = v.server.add_channel(pipe.b.send, datagrams=True)
        self._links.append((v, channel, pipe.b))
        return pipe.a

    def step(self) -> None:
        for v, channel, end in self._links:
            for datagram in end.drain():
                v.server.receive(channel, datagram, v.t_s)
        vehicles = self.vehicles.values()
        # VirtualVehicle.step in its three parts, every vehicle's JSBSim step back to back (the same
        # numbers, see VirtualVehicle.control).
        for v in vehicles:
            v.control()
        truths = [v.physics.step() for v in vehicles]
        for v, truth in zip(vehicles, truths, strict=True):
            v.after_physics(truth)
        self._steps += 1

    def run_for(self, seconds: float, on_step: Callable[[LockstepWorld], bool | None] | None = None) -> None:
        """Step for a span of sim time; `on_step` runs after every step and may return True to stop."""
        for _ in range(round(seconds / self.dt_s)):
            self.step()
            if on_step is not None and on_step(self):
                return
