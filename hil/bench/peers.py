"""The peer link between the cores of a lockstep run: the link's lockstep twin, driven as the daemon drives
zenoh.

One `LockstepBus` (edge.swarm.lockstep) per run, seeded from the plan's `peers` block, with the block's
latency, jitter, loss and partitions; one `LockstepPeerLink` per vehicle (its sysid is its vehicle id,
the roster is the run's sysids, the swarm key is derived from the run's seed, the link's clock is the
vehicle's companion clock). `VehiclePeers` does for
its vehicle what `edge.service.daemon` does for a live daemon, through the same `core_input` and
`outgoing` (edge.swarm.link): before each tick it polls the link and hands the `PeerState`s, target
observations and claims to the core (whose flight log records the states as inputs), after each tick it
sends the mission's `peer_sends` and broadcasts the vehicle's own state from the tick's estimates at
`rate_hz`, and it records every message
sent and accepted as its wire bytes and the link's counters once a second.

Process mode needs none of this: each `edge run` gets a `[swarm]` section (`swarm_table`) and the daemons
talk over zenoh on loopback, each listening on its vehicle's `peer` port.
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import replace
from pathlib import Path
from typing import Any, Final

from edge.core.pipeline import Core, TickOutput
from edge.core.types import PeerState
from edge.service.bagcodec import PeerLinkStatsSample
from edge.service.logsink import FlightLogSink
from edge.swarm.kinds import STATE
from edge.swarm.link import core_input, outgoing
from edge.swarm.lockstep import DriftingClock, LockstepBus, LockstepLinkParams, LockstepPeerLink, Partition
from edge.swarm.messages import own_state
from hil.bench.plan import RunPlan, VehiclePlan

NS: Final = 1_000_000_000
SWARM_NAME: Final = "bench"
STATS_PERIOD_NS: Final = NS
STATES_KEPT: Final = 10


def swarm_key(plan: RunPlan) -> bytes:
    """The run's 32-byte swarm key: a function of its seed, so a re-run signs the same bytes."""
    return hashlib.sha256(f"hil-bench-swarm-{plan.seed}".encode()).digest()


def peer_bus(plan: RunPlan) -> LockstepBus:
    p = plan.peers
    partitions = tuple(
        Partition(q.start_s, q.start_s + q.duration_s, (frozenset(q.vehicles),)) for q in p.partitions
    )
    return LockstepBus(LockstepLinkParams(p.latency_s, p.jitter_s, p.loss_probability, partitions), p.seed)


class VehiclePeers:
    """One vehicle's end of the run's peer link, polled and fed like the daemon's."""

    def __init__(
        self,
        plan: RunPlan,
        v: VehiclePlan,
        bus: LockstepBus,
        core: Core,
        log: FlightLogSink,
        clock: DriftingClock,
    ) -> None:
        self.bus = bus
        self.sysid = v.sysid
        self.link: LockstepPeerLink | None = bus.attach(
            v.sysid, [x.sysid for x in plan.vehicles], swarm_key(plan), swarm_name=SWARM_NAME, clock=clock
        )
        self.stats = self.link.stats
        self.core = core
        self.log = log
        self.ground_down_m = v.core.origin.alt_msl_m - v.core.ground_alt_msl_m
        self.period_ns = round(NS / plan.peers.rate_hz)
        self._next_state_ns: int | None = None
        self._next_stats_ns: int | None = None
        self.states_received = 0
        self.states_sent = 0
        self.mission_received = 0  # peers' target observations and claims handed to the core
        self.mission_sent = 0  # the mission's own (TickOutput.peer_sends)
        # Its last STATES_KEPT state messages as sent (wire bytes): what a replaying forger has heard.
        self.sent_states: deque[bytes] = deque(maxlen=STATES_KEPT)

    def before_tick(self, t_ns: int) -> None:
        """What the peers sent since the last tick: their states to the core, every message to the log."""
        link = self.link
        if link is None:
            return
        for m in link.poll(t_ns):
            self.log.peer_message(m.received_t_ns, "rx", m.kind, m.wire)
            x = core_input(m)
            if x is None:
                continue
            self.core.handle(x)
            if isinstance(x, PeerState):
                self.states_received += 1
            else:
                self.mission_received += 1
        self._flush(t_ns)

    def after_tick(self, out: TickOutput) -> None:
        """Broadcast this vehicle's state from the tick's estimates, on the rate_hz schedule."""
        link, att, now = self.link, self.core.attitude, out.t_ns
        if link is not None and out.peer_sends:
            for x in out.peer_sends:
                kind, payload = outgoing(x)
                if link.send(kind, payload, now) is not None:
                    self.mission_sent += 1
            self._flush(now)
        due, period = self._next_state_ns, self.period_ns
        if link is None or att is None or (due is not None and now < due):
            return
        self._next_state_ns = due + period if due is not None and now - due < period else now + period
        state = own_state(out.altitude, out.horizontal, att.euler_rad[2], out.phase, self.ground_down_m)
        if link.send(STATE, state, now) is not None:
            self.states_sent += 1
        self._flush(now)

    def _flush(self, now: int) -> None:
        link = self.link
        if link is None:
            return
        for sent in link.take_sent():
            self.log.peer_message(sent.t_ns, "tx", sent.kind, sent.wire)
            if sent.kind == STATE:
                self.sent_states.append(sent.wire)
        due = self._next_stats_ns
        if due is None or now >= due:
            self._next_stats_ns = now + STATS_PERIOD_NS
            st = link.stats
            self.log.peer_stats(
                PeerLinkStatsSample(
                    now,
                    st.messages_sent,
                    st.bytes_sent,
                    st.messages_received,
                    st.bytes_received,
                    tuple(st.drops.items()),
                )
            )

    def cut(self, t_s: float, duration_s: float) -> None:
        """The `peer_link_loss` fault: from t_s (sim) for duration_s this vehicle hears none of its peers
        and they none of it (a partition of the bus from now on)."""
        bus = self.bus
        cut = Partition(t_s, t_s + duration_s, (frozenset({self.sysid}),))
        bus.params = replace(bus.params, partitions=(*bus.params.partitions, cut))

    def close(self) -> None:
        """The daemon is gone: nothing more is sent or heard."""
        if self.link is not None:
            self.link.close()
            self.link = None

    def counters(self) -> dict[str, Any]:
        """The link's counters for the trace: messages and bytes both ways, drops by reason."""
        st = self.stats
        return {
            "messages_sent": st.messages_sent,
            "bytes_sent": st.bytes_sent,
            "messages_received": st.messages_received,
            "bytes_received": st.bytes_received,
            "states_sent": self.states_sent,
            "states_received": self.states_received,
            "mission_sent": self.mission_sent,
            "mission_received": self.mission_received,
            "drops": {k: v for k, v in st.drops.items() if v},
        }

    def note(self) -> str:
        return (
            f"peer link: {self.states_sent} states sent, {self.states_received} peer states received, "
            f"{self.stats.dropped} messages dropped"
        )


def swarm_table(plan: RunPlan, v: VehiclePlan, key_file: Path) -> dict[str, Any]:
    """Process mode: the `[swarm]` section of this vehicle's `edge run` config (zenoh on loopback)."""
    return {
        "vehicle_id": v.sysid,
        "roster": [{"id": x.sysid, "endpoint": f"tcp/127.0.0.1:{x.ports.peer}"} for x in plan.vehicles],
        "key_file": str(key_file),
        "swarm_name": SWARM_NAME,
        "state_rate_hz": plan.peers.rate_hz,
    }
