"""The peer link's lockstep twin: an in-process bus on simulated time with latency, loss and partitions.

`LockstepBus` stands where zenoh stands: every attached `LockstepPeerLink` publishes real wire bytes
(signed, CDR) to it, and each other link of the same swarm receives them after

    latency = latency_s + U(0, jitter_s)     per message and receiver, seeded (numpy Generator)

unless the message is lost (probability `loss`, independently per receiver, as on a radio) or a
`Partition` is in force when it is sent. A transmitter outside the swarm (sender None: a forger on the
bench) draws its loss and jitter from a stream of its own, so what it sends never changes what happens to
the swarm's own messages. Each sender-receiver pair stays FIFO (a later message never
overtakes an earlier one, as over zenoh's TCP), so jitter delays but never reorders. The same seed and
the same calls give the same deliveries.

Clocks: the bus runs on simulated time; each link has a `DriftingClock` (offset and drift from the
simulated time), the clock its daemon's core runs on, so `send(..., now_ns)` and `poll(now_ns)` take
that vehicle's own time, as the real daemon's do, and arrival stamps are on it. Wall clocks (the
signing sequence) are shared: `wall_epoch_ns` + simulated time, as NTP-synced companions would have.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from edge.swarm.link import KEY_PREFIX, PeerLink

NS: Final = 1_000_000_000
# 2025-01-01T00:00:00Z: the shared wall clock at simulated time 0.
WALL_EPOCH_NS: Final = 1_735_689_600 * NS


@dataclass(frozen=True, slots=True)
class DriftingClock:
    """A vehicle's clock on the bench: local = offset_ns + sim_ns * (1 + drift_ppm * 1e-6)."""

    offset_ns: int = 0
    drift_ppm: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drift_ppm) and abs(self.drift_ppm) < 1e4):
            raise ValueError(f"drift_ppm must be finite and below 10,000 in size, got {self.drift_ppm!r}")

    def local(self, sim_ns: int) -> int:
        return self.offset_ns + sim_ns + round(sim_ns * self.drift_ppm * 1e-6)

    def sim(self, local_ns: int) -> int:
        return round((local_ns - self.offset_ns) / (1.0 + self.drift_ppm * 1e-6))


@dataclass(frozen=True, slots=True)
class Partition:
    """From `start_s` to `end_s` (simulated), only vehicles in the same group hear each other.

    Vehicles named in no group form one more group together: `Partition(10, 20, (frozenset({3}),))` cuts
    vehicle 3 off from all the others for 10 s.
    """

    start_s: float
    end_s: float
    groups: tuple[frozenset[int], ...]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s) and self.start_s < self.end_s):
            raise ValueError(f"partition: start_s {self.start_s} must be below end_s {self.end_s}")
        seen: set[int] = set()
        for g in self.groups:
            if seen & g:
                raise ValueError(f"partition: vehicles {sorted(seen & g)} are in two groups")
            seen |= g

    def _group(self, vehicle_id: int) -> int:
        for k, g in enumerate(self.groups):
            if vehicle_id in g:
                return k
        return -1

    def cuts(self, a: int, b: int, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s and self._group(a) != self._group(b)


@dataclass(frozen=True, slots=True)
class LockstepLinkParams:
    latency_s: float = 0.002
    jitter_s: float = 0.0
    loss: float = 0.0
    partitions: tuple[Partition, ...] = ()

    def __post_init__(self) -> None:
        for name in ("latency_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite value >= 0, got {v!r}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be a probability in [0, 1], got {self.loss!r}")


@dataclass(slots=True)
class BusStats:
    published: int = 0
    delivered: int = 0
    lost: int = 0
    partitioned: int = 0


@dataclass(order=True, slots=True)
class _InFlight:
    arrival_sim_ns: int
    order: int
    key: str = field(compare=False)
    data: bytes = field(compare=False)


def _matches(key: str, swarm_name: str) -> bool:
    """What the zenoh subscription `swarm/<swarm_name>/*/*` matches."""
    parts = key.split("/")
    return len(parts) == 4 and parts[0] == KEY_PREFIX and parts[1] == swarm_name and all(parts[2:])


class LockstepBus:
    """The shared medium of one bench run; `attach` a link per vehicle."""

    def __init__(self, params: LockstepLinkParams, seed: int) -> None:
        self.params = params
        self.rng = np.random.default_rng(seed)
        self.outsider_rng = np.random.default_rng([seed, 0x0F0E])
        self.links: dict[int, LockstepPeerLink] = {}
        self.stats = BusStats()
        self._order = 0
        self._last_arrival: dict[tuple[int, int], int] = {}

    def attach(
        self,
        vehicle_id: int,
        roster: Iterable[int],
        key: bytes,
        *,
        swarm_name: str = "bench",
        clock: DriftingClock | None = None,
        timesync_period_s: float = 1.0,
        max_clock_skew_s: float = 60.0,
        wall_epoch_ns: int = WALL_EPOCH_NS,
    ) -> LockstepPeerLink:
        if vehicle_id in self.links:
            raise ValueError(f"vehicle {vehicle_id} is already attached to this bus")
        link = LockstepPeerLink(
            self,
            vehicle_id=vehicle_id,
            roster=roster,
            key=key,
            swarm_name=swarm_name,
            clock=clock or DriftingClock(),
            timesync_period_s=timesync_period_s,
            max_clock_skew_s=max_clock_skew_s,
            wall_epoch_ns=wall_epoch_ns,
        )
        self.links[vehicle_id] = link
        return link

    def publish(self, sender_id: int | None, key: str, data: bytes, sim_ns: int) -> list[int]:
        """Put bytes on the medium at `sim_ns`: to every link of the key's swarm but the sender; the ids
        of the links it was queued for (not lost, not partitioned), in id order.

        `sender_id` None is a transmitter outside the swarm (a forger on the bench): heard by all, never
        partitioned, still subject to latency and loss (from its own random stream).
        """
        self.stats.published += 1
        p = self.params
        rng = self.rng if sender_id is not None else self.outsider_rng
        queued: list[int] = []
        t_s = sim_ns / NS
        for rid in sorted(self.links):
            link = self.links[rid]
            if rid == sender_id or not _matches(key, link.swarm_name):
                continue
            # Both draws always happen, so one receiver's fate never shifts another's random stream.
            lost = rng.random() < p.loss
            jitter_ns = round(rng.random() * p.jitter_s * NS)
            if sender_id is not None and any(q.cuts(sender_id, rid, t_s) for q in p.partitions):
                self.stats.partitioned += 1
                continue
            if lost:
                self.stats.lost += 1
                continue
            arrival = sim_ns + round(p.latency_s * NS) + jitter_ns
            pair = (-1 if sender_id is None else sender_id, rid)
            arrival = max(arrival, self._last_arrival.get(pair, arrival))
            self._last_arrival[pair] = arrival
            self._order += 1
            heapq.heappush(link._inbox, _InFlight(arrival, self._order, key, bytes(data)))
            queued.append(rid)
        return queued

    def detach(self, vehicle_id: int) -> None:
        self.links.pop(vehicle_id, None)


class LockstepPeerLink(PeerLink):
    """One vehicle's end of a `LockstepBus`; the `PeerLink` interface on that vehicle's clock."""

    def __init__(
        self,
        bus: LockstepBus,
        *,
        vehicle_id: int,
        roster: Iterable[int],
        key: bytes,
        swarm_name: str,
        clock: DriftingClock,
        timesync_period_s: float,
        max_clock_skew_s: float,
        wall_epoch_ns: int,
    ) -> None:
        self.bus = bus
        self.clock = clock
        self._sim_now_ns = 0
        self._wall_epoch_ns = wall_epoch_ns
        self._inbox: list[_InFlight] = []
        self._closed = False
        super().__init__(
            swarm_name=swarm_name,
            vehicle_id=vehicle_id,
            roster=roster,
            key=key,
            wall_clock_ns=lambda: self._wall_epoch_ns + self._sim_now_ns,
            timesync_period_s=timesync_period_s,
            max_clock_skew_s=max_clock_skew_s,
        )

    def _at(self, now_ns: int) -> None:
        self._sim_now_ns = self.clock.sim(now_ns)

    def _put(self, key: str, data: bytes, now_ns: int) -> None:
        if self._closed:
            raise RuntimeError("link closed")
        self.bus.publish(self.vehicle_id, key, data, self.clock.sim(now_ns))

    def _take(self, now_ns: int) -> list[tuple[str, bytes, int]]:
        sim_now = self.clock.sim(now_ns)
        out = []
        while self._inbox and self._inbox[0].arrival_sim_ns <= sim_now:
            m = heapq.heappop(self._inbox)
            out.append((m.key, m.data, min(self.clock.local(m.arrival_sim_ns), now_ns)))
            self.bus.stats.delivered += 1
        return out

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.bus.detach(self.vehicle_id)
            self._inbox.clear()
