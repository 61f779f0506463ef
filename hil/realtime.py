"""Real-time bench server: virtual vehicles on UDP ports, paced to the wall clock times a speed-up factor.

Port layout (PX4 SITL's, so MAVSDK, MAVProxy and QGroundControl find the vehicles with their defaults),
for the vehicle with sysid i (k = i - 1):

- API link: bound to UDP 14580+k, sends to 14540+k on the target host (MAVSDK `udpin://0.0.0.0:14540+k`);
- GCS link: bound to UDP 18570+k, sends to 14550 (QGroundControl's and MAVProxy's default listen port).

Each link also answers whichever peer last sent to it, as PX4 does, so a client may connect to the bound
port directly (`udpout://127.0.0.1:14580`). Physics never waits on the network: datagrams are taken at
step boundaries, and the trajectory for the same inputs at the same sim times does not depend on the
speed-up.
"""

from __future__ import annotations

import logging
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from hil.errors import ConfigError
from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VirtualVehicle

log = logging.getLogger(__name__)

MAX_DATAGRAM = 65535


@dataclass(frozen=True, slots=True)
class PortLayout:
    api_bind_base: int = 14580
    api_remote_base: int = 14540
    gcs_bind_base: int = 18570
    gcs_remote: int = 14550

    def api_bind(self, sysid: int) -> int:
        return self.api_bind_base + sysid - 1

    def api_remote(self, sysid: int) -> int:
        return self.api_remote_base + sysid - 1

    def gcs_bind(self, sysid: int) -> int:
        return self.gcs_bind_base + sysid - 1


class UdpChannel:
    """One UDP socket of one vehicle: sends to a default peer and to whoever last talked to it."""

    def __init__(self, vehicle: VirtualVehicle, bind: tuple[str, int], remote: tuple[str, int]) -> None:
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            sysid = vehicle.config.sysid
            raise ConfigError(f"cannot bind UDP {bind[0]}:{bind[1]} for sysid {sysid}: {exc}") from None
        self.sock.setblocking(False)
        self.remote = remote
        self.peer: tuple[str, int] | None = None
        self.channel = vehicle.server.add_channel(self.send, datagrams=True)
        self.tx_errors = 0

    def send(self, data: bytes) -> None:
        dests = (self.remote,) if self.peer is None or self.peer == self.remote else (self.remote, self.peer)
        for dest in dests:
            try:
                self.sock.sendto(data, dest)
            except OSError:
                # Nobody listening (ECONNREFUSED) or a full buffer: UDP semantics, drop it.
                self.tx_errors += 1

    def poll(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # An ICMP "port unreachable" from an earlier send surfaces here on Linux.
                continue
            self.peer = (addr[0], addr[1])
            self.vehicle.server.receive(self.channel, data, self.vehicle.t_s)

    def close(self) -> None:
        self.sock.close()


class RealtimeServer:
    """Serve a LockstepWorld's vehicles over UDP, stepping physics at `speedup` x real time."""

    def __init__(
        self,
        world: LockstepWorld,
        *,
        speedup: float = 1.0,
        bind_host: str = "127.0.0.1",
        target_host: str = "127.0.0.1",
        layout: PortLayout | None = None,
    ) -> None:
        if not speedup > 0.0:
            raise ConfigError(f"speedup {speedup}: must be > 0")
        self.world = world
        self.speedup = speedup
        self.layout = layout or PortLayout()
        self.channels: list[UdpChannel] = []
        lay = self.layout
        try:
            for sysid, v in world.vehicles.items():
                self.channels.append(
                    UdpChannel(v, (bind_host, lay.api_bind(sysid)), (target_host, lay.api_remote(sysid)))
                )
                self.channels.append(
                    UdpChannel(v, (bind_host, lay.gcs_bind(sysid)), (target_host, lay.gcs_remote))
                )
        except ConfigError:
            self.close()
            raise
        self._sel = selectors.DefaultSelector()
        for ch in self.channels:
            self._sel.register(ch.sock, selectors.EVENT_READ, ch)
        self.max_lag_s = 0.0

    def run(
        self,
        duration_s: float | None = None,
        should_stop: Callable[[], bool] | None = None,
        on_step: Callable[[LockstepWorld], None] | None = None,
    ) -> None:
        """Run until `duration_s` of sim time has passed or `should_stop()` is true."""
        w = self.world
        t0_wall = time.monotonic()
        t0_sim = w.t_s
        # Poll sockets and check the clock every ~1 ms of sim time, not every step: cheaper, same result.
        steps_per_slice = max(1, round(0.001 / w.dt_s))
        while True:
            for ch in self.channels:
                ch.poll()
            for _ in range(steps_per_slice):
                w.step()
                if on_step is not None:
                    on_step(w)
            sim_elapsed = w.t_s - t0_sim
            if duration_s is not None and sim_elapsed >= duration_s:
                return
            if should_stop is not None and should_stop():
                return
            lag = (time.monotonic() - t0_wall) - sim_elapsed / self.speedup
            self.max_lag_s = max(self.max_lag_s, lag)
            # Sleep until sim time is due, waking early only to take incoming datagrams.
            while (ahead := sim_elapsed / self.speedup - (time.monotonic() - t0_wall)) > 0.0:
                for key, _ in self._sel.select(timeout=ahead):
                    channel: UdpChannel = key.data
                    channel.poll()

    def close(self) -> None:
        for ch in self.channels:
            ch.close()
        self.channels = []
