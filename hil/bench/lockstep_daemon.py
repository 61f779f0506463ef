"""The edge core flown against a virtual vehicle on the lockstep clock, through an in-memory MAVLink link.

This is the daemon's lockstep driver (DESIGN.md section 2): the same `MavlinkEndpoint` encode/decode and
the same `Core` as the live daemon, clocked by sim time instead of CLOCK_MONOTONIC, so a run is exactly
repeatable and many times faster than real time.
"""

from __future__ import annotations

from collections.abc import Callable

from edge.core.pipeline import Core, TickOutput
from edge.links.firmware import Firmware
from edge.links.mavlink_endpoint import MavlinkEndpoint
from edge.links.memory import PipeEnd
from hil.lockstep import LockstepWorld

NS = 1_000_000_000


class LockstepDaemon:
    """Connects a Core to one vehicle of a LockstepWorld and drives it at `tick_hz` of sim time."""

    def __init__(
        self,
        world: LockstepWorld,
        sysid: int,
        core: Core,
        *,
        tick_hz: float = 50.0,
        companion_sysid: int | None = None,
        on_tick: Callable[[TickOutput], None] | None = None,
        before_tick: Callable[[int], None] | None = None,
        clock: Callable[[int], int] | None = None,
        firmware: Firmware | None = None,
    ) -> None:
        self.world = world
        self.core = core
        self.link: PipeEnd = world.connect(sysid, name="edge")
        # firmware None: detected from the autopilot's HEARTBEAT, as the daemon's [link] firmware "auto".
        self.endpoint = MavlinkEndpoint(sysid=companion_sysid or sysid, target_sysid=sysid, firmware=firmware)
        self.tick_ns = round(NS / tick_hz)
        # The companion's own clock (sim ns -> its ns); the identity by default. Ticks are scheduled from
        # its reading at sim time 0, so the identity clock ticks at 0, 20 ms, ... as it always has.
        self.clock = clock
        self._next_tick_ns = clock(0) if clock is not None else 0
        self._next_hb_ns = self._next_tick_ns
        self._rates_requested = False
        self.on_tick = on_tick
        self.before_tick = before_tick  # the peer link's poll, as the daemon polls it before each tick
        self.last: TickOutput | None = None
        self.alive = True

    def t_ns(self) -> int:
        """Now on the companion's clock (the core's time)."""
        sim_ns = round(self.world.t_s * NS)
        return self.clock(sim_ns) if self.clock is not None else sim_ns

    def step(self) -> None:
        """Called after every world step: take what arrived, and tick when a tick is due."""
        if not self.alive:
            return
        t = self.t_ns()
        for datagram in self.link.drain():
            for x in self.endpoint.feed(datagram, t, datagram=True):
                self.core.handle(x)
        if t >= self._next_hb_ns:
            self.link.send(self.endpoint.heartbeat())
            self.link.send(self.endpoint.timesync_request(t))
            self._next_hb_ns = t + NS
        if not self._rates_requested and self.core.connected(t):
            for msg in self.endpoint.request_rates():
                self.link.send(msg)
            self._rates_requested = True
        if t >= self._next_tick_ns:
            self._next_tick_ns += self.tick_ns
            if self.before_tick is not None:
                self.before_tick(t)
            out = self.core.tick(t)
            for send in out.sends:
                packet = self.endpoint.command(send.command, send.confirmation)
                if packet:
                    self.link.send(packet)
            for x in self.endpoint.pending_inputs(t):
                self.core.handle(x)
            # The core's setpoint, or on PX4 the launch stream OFFBOARD needs before the core flies its own.
            sp = self.endpoint.outgoing_setpoint(t, out.setpoint)
            if sp is not None:
                self.link.send(self.endpoint.setpoint(sp, t // 1_000_000))
            self.last = out
            if self.on_tick is not None:
                self.on_tick(out)

    def kill(self) -> None:
        """The daemon dies: nothing more is sent, the autopilot's own failsafes must take over."""
        self.alive = False
        self.link.close()
