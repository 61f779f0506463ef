"""Forged peer messages on a lockstep run's peer link: the `peer_forgery` fault's transmitter.

A `PeerForger` is a radio on the run's `LockstepBus` that is not in the swarm (it publishes as sender
None: heard by every vehicle, never partitioned, drawing its loss and jitter from the bus's own stream
for outsiders, so the swarm's own traffic is delivered exactly as without it). While the fault is on it
sends, every `PERIOD_S` (10 Hz, a state stream's rate), one message of each forgery, each a `state`
that puts the impersonated vehicle (the fault's `vehicle`) still at the crossing's centre, where a core
that believed it would have to fly around it:

    bad_tag         on the vehicle's key expression, signed with a key that is not the swarm's
    unknown_sender  on the key expression of an id outside the roster, signed with the swarm key
    replay          a `state` the vehicle sent about a second before, byte for byte (seen: too old)
    claimed_id      on another member's key expression, naming the vehicle in its header, signed with
                    the swarm key (a member that publishes as someone else)

Each receiver must drop every one of them under its `DropReason` (a receiver that is the key
expression's own id drops it as `own_id`, checked first). The forger counts, per receiver and reason,
what it put in that receiver's queue (`expected`); the run's trace compares it with the receiver's link
counters, so "forged messages counted = injected" is a number in metrics.json.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Final

from edge.swarm.auth import DropReason, SwarmAuth
from edge.swarm.kinds import STATE
from edge.swarm.link import key_expr
from edge.swarm.lockstep import WALL_EPOCH_NS, LockstepBus
from edge.swarm.messages import OwnState, encode

NS: Final = 1_000_000_000
PERIOD_S: Final = 0.1
FORGERIES: Final = (
    DropReason.BAD_TAG,
    DropReason.UNKNOWN_SENDER,
    DropReason.REPLAY,
    DropReason.CLAIMED_ID,
)
#: The id the `unknown_sender` forgery claims: above every roster the bench flies (at most 16 vehicles).
OUTSIDER_ID: Final = 200
_COV: Final = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
_ZERO: Final = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


class PeerForger:
    """Forges peer messages about vehicle `victim` of `roster` onto `bus` while its fault is on."""

    def __init__(
        self,
        bus: LockstepBus,
        swarm_name: str,
        roster: Sequence[int],
        victim: int,
        key: bytes,
        seed: int,
        position_ned_m: tuple[float, float, float],
    ) -> None:
        if victim not in roster or len(roster) < 2:
            raise ValueError(f"peer_forgery: vehicle {victim} is not one of a roster of 2 or more: {roster}")
        self.bus = bus
        self.swarm_name = swarm_name
        self.victim = victim
        # The member whose key expression the claimed-id forgery uses: the next one after the victim.
        ids = sorted(roster)
        self.accomplice = ids[(ids.index(victim) + 1) % len(ids)]
        self._auth = SwarmAuth(key, victim, roster)
        self._outsider = SwarmAuth(key, OUTSIDER_ID, (OUTSIDER_ID,))
        wrong = hashlib.sha256(f"hil-bench-forger-{seed}".encode()).digest()
        self._forger = SwarmAuth(wrong, victim, (victim,))
        self._payload = OwnState(position_ned_m, (0.0, 0.0, 0.0), _COV, _ZERO, 0.0, "navigate", True)
        self._period_ns = round(PERIOD_S * NS)
        self._next_ns: int | None = None
        self.sent = 0
        self.expected: dict[int, dict[str, int]] = {}

    def step(self, sim_ns: int, victim_state: bytes | None) -> None:
        """Called every physics step while the fault is on: one round of forgeries when one is due.

        `victim_state` is a `state` the victim sent about a second ago (its wire bytes; None before its
        first): every receiver has it by now, so the copy is one too old for all of them."""
        due = self._next_ns
        if due is not None and sim_ns < due:
            return
        self._next_ns = sim_ns + self._period_ns
        wall_ns = WALL_EPOCH_NS + sim_ns
        v, p = self.victim, self._payload
        fresh = encode(STATE, self._auth.next_seq(wall_ns), sim_ns, v, p)
        claimed = encode(STATE, self._auth.next_seq(wall_ns), sim_ns, v, p)
        outsider = encode(STATE, self._outsider.next_seq(wall_ns), sim_ns, OUTSIDER_ID, p)
        rounds: list[tuple[DropReason, int, bytes]] = [
            (DropReason.BAD_TAG, v, self._forger.sign(fresh)),
            (DropReason.UNKNOWN_SENDER, OUTSIDER_ID, self._outsider.sign(outsider)),
            (DropReason.CLAIMED_ID, self.accomplice, self._auth.sign(claimed)),
        ]
        if victim_state is not None:
            rounds.append((DropReason.REPLAY, v, victim_state))
        for reason, key_id, wire in rounds:
            receivers = self.bus.publish(None, key_expr(self.swarm_name, key_id, STATE), wire, sim_ns)
            self.sent += 1
            for rid in receivers:
                why = DropReason.OWN_ID if rid == key_id else reason
                counts = self.expected.setdefault(rid, {})
                counts[why.value] = counts.get(why.value, 0) + 1
