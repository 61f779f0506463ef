"""The decentralised target allocation in every daemon: Bertsekas' epsilon-auction, distributed as in
Zavlanos, Spesivtsev and Pappas (2008), warm-started from the daemon's own view of the swarm.

One `AuctionVehicle` per daemon; it is a pure state machine fed by the peer link and the target map:

    auction.heard(peer_id, t_ns)              any message from a peer (its state broadcast): it is alive
    auction.set_targets(target_ids, t_ns)     the confirmed, unserviced targets of the target map
    auction.set_costs(row, view, t_ns)        own costs {target: s}; view: estimated rows of the peers
    auction.receive(sender_id, claims, t_ns)  a peer's `ClaimSet` (kind "claims" on the peer link)
    claims = auction.step(t_ns)               one round: bid if outbid; the `ClaimSet` to broadcast
    auction.assigned_target()                 the target this vehicle holds (None: none)

What a vehicle keeps and sends. For every claimed target: the highest price bid for it and who bid
it (the winner). Values are v[j] = value_horizon_s - c[j] (seconds saved), so the best target is the one
of largest v[j] - p[j]. A received vector is merged target by target: the larger (price, winner id)
wins (max-consensus, so every vehicle ends with the same vector, in at most D rounds after the last
bid). A vehicle that no longer holds any target (outbid) bids in its next round: on its best j at
v[j] - p[j] = a, the second best b (0 if none: the value of staying idle), it raises p[j] by
a - b + eps_s and becomes the winner. Idle is worth 0 and a bid must beat it by more than eps_s: it
bids nothing when a <= eps_s (more vehicles than worthwhile targets: it stays idle; and the warm start's
least prices leave the vehicle they left idle exactly indifferent, net 0 on the target whose price its
value set: bidding on that 0 took the target from its holder at each new epoch). The result is within
N * eps_s of the optimum (Bertsekas); no two vehicles hold one target once the vectors agree.

Holding. The costs change every round (the vehicles fly) while an epoch's prices stay: a price set by
one cost would let a peer take the target as its own cost falls, the holder's falling too. So the
holder of a target raises its price by as much as its own cost to it fell since the price was set (its
bid, or the warm start's claim; `AuctionStats.raises`); a cost that rises leaves the price. A peer
flying towards the target no faster than the holder never gains on it (before, two vehicles closing on
one target at the same speed took it from each other every few rounds, each a re-allocation flown); one
that really comes closer still outbids it. Prices only rise within an epoch, so the merge is unchanged.

Warm start. At the start of an epoch a vehicle solves its view of the whole problem (its own costs
exactly, each peer's estimated from the peer tracks, see `CostModel.rows`) with the Hungarian
(`oracle.hungarian`), claims its own target of that optimum at that target's equilibrium price
(`oracle.equilibrium_prices`), and keeps the other targets' equilibrium prices as private hints for
its first bid. Where the views agree, every vehicle claims a different target at once and the auction
is over when the claims have spread (D rounds); where they disagree, the auction resolves it. Hints
never travel (a price nobody bid must not outbid a claim); a vehicle that would stay idle under its
hints after an epoch's first round drops them, so a target nobody claimed is bid for at its true price.

Epochs: re-allocation. An epoch is (count, origin id); a larger one replaces a vector (prices and
claims restart from the warm start). A vehicle starts a new epoch when the set of targets changes (a
target confirmed, serviced, gone), a peer holding a claim is lost (nothing heard for `lost_after_s`: the
same rule on every daemon, fed by the same broadcasts; a lost vehicle's claims are void in every merge
and left out of the warm start), a lost peer is heard again (a message newer than its last) or a new
one joins, or its own costs changed so that another target beats its
own by more than `hysteresis_s` (the hysteresis against flapping; the cost's switching term holds the
current target too). Several vehicles starting one at the same time agree on the largest. After a
partition the larger epoch wins; with equal epochs the vectors merge and the auction settles conflicts.

Serviced targets travel in the same message as a grow-only set (the union is kept), so a target
serviced by one vehicle is never taken again by another. So do the targets the sender refutes
(`Refutation`: negative evidence, edge.core.missions.swarm_assigner); the auction itself ignores them, the
assigner takes them out of the targets it sets.

Bad input is dropped and counted (`drops`), never raised: a sender or a winner outside the roster, a
NaN or infinite or negative price, a message from this vehicle's own id.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from edge.core.allocation.oracle import UNASSIGNED, equilibrium_prices, hungarian

NO_WINNER: Final = 65535
NS: Final = 1_000_000_000


@dataclass(frozen=True, slots=True)
class Claim:
    """One target's entry: the highest price bid for it (s) and its winner (NO_WINNER: none; this auction
    sends none, a receiver ignores them)."""

    target_id: int
    price_s: float
    winner_id: int


@dataclass(frozen=True, slots=True)
class Refutation:
    """A target the sender refutes: its camera (or a peer's, passed on) looked where the track is on
    several frames in a row and fixed nothing (edge.core.missions.swarm_assigner). `age_s`: how long before
    the claims were made the last such frame was (an age, not a time: it needs no clock of the sender's);
    a fix of the track captured after that frame brings it back."""

    track_id: int
    age_s: float


@dataclass(frozen=True, slots=True)
class ClaimSet:
    """A vehicle's auction state as broadcast (kind "claims"): its epoch, every target's entry, the targets
    it knows to be serviced, and those it refutes (state, sent every round while they hold)."""

    epoch: int
    epoch_origin: int
    claims: tuple[Claim, ...]
    serviced: tuple[int, ...] = ()
    refuted: tuple[Refutation, ...] = ()


@dataclass(frozen=True, slots=True)
class AuctionParams:
    """eps_s: the minimum bid increment (s), the bound on the gap to the optimum is N * eps_s.
    value_horizon_s: a target costing more is not worth bidding for. hysteresis_s: how much better
    another target must become before a vehicle restarts the allocation. lost_after_s: a peer not heard
    for this long is lost and its target re-allocated."""

    eps_s: float = 0.5
    value_horizon_s: float = 600.0
    hysteresis_s: float = 5.0
    lost_after_s: float = 1.0
    warm_start: bool = True

    def __post_init__(self) -> None:
        for name in ("eps_s", "value_horizon_s", "hysteresis_s", "lost_after_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"AuctionParams.{name} must be a finite number > 0, got {v!r}")


@dataclass(slots=True)
class AuctionStats:
    rounds: int = 0
    bids: int = 0
    epochs_started: int = 0
    assignment_changes: int = 0
    drops: dict[str, int] = field(
        default_factory=lambda: {"unknown_sender": 0, "own_id": 0, "unknown_winner": 0, "bad_value": 0}
    )
    stale_epoch: int = 0  # a message of an older epoch (normal after a re-allocation; not a drop)
    raises: int = 0  # a holder's price raised as its own cost to the target fell (see "Holding")


class AuctionVehicle:
    """One vehicle's side of the distributed auction (see the module docstring)."""

    def __init__(
        self,
        vehicle_id: int,
        roster: Iterable[int],
        params: AuctionParams | None = None,
        t_ns: int | None = None,
    ) -> None:
        """`t_ns`: when the vehicle starts listening (None: at its first step); a peer not heard within
        lost_after_s of it is lost."""
        self.vehicle_id = vehicle_id
        self.roster = frozenset(roster) | {vehicle_id}
        self.params = params or AuctionParams()
        self.stats = AuctionStats()
        self.epoch: tuple[int, int] = (0, 0)  # every vehicle's first epoch, so a start is no restart
        self.prices: dict[int, float] = {}
        self.winners: dict[int, int] = {}
        self._hints: dict[int, float] = {}  # warm-start prices of targets nobody claimed (never sent)
        self._bid_cost: dict[int, float] = {}  # own cost of a target held, when its price was last set
        self._raised: dict[int, float] = {}  # how much this vehicle raised a held target's price (Holding)
        self._first_round = True
        self.serviced: set[int] = set()
        self.targets: frozenset[int] = frozenset()
        self.costs: dict[int, float] = {}
        self.view: dict[int, dict[int, float]] = {}
        self.current_target: int | None = None  # the target last held; kept across epochs
        self._heard: dict[int, int] = {}
        self._lost: set[int] = set()
        self._start_ns = t_ns
        self._started = False
        self._restart_due = False

    # ------------------------------------------------------------------ inputs
    def heard(self, peer_id: int, t_ns: int) -> None:
        """A message from `peer_id` was sent or received at t_ns (any kind): it is alive. A lost peer
        rejoins only on news: a time later than the last one heard of it. The core's peer track of a
        vehicle that died keeps its last broadcast time for seconds (until the track is dropped); handed
        in every tick, that old time must not bring the lost vehicle back (it did: every round restarted
        the allocation, the lost vehicle rejoining and being lost again, and its target was never
        re-allocated)."""
        if peer_id == self.vehicle_id or peer_id not in self.roster:
            return
        prev = self._heard.get(peer_id)
        if prev is not None and t_ns <= prev:
            return
        self._heard[peer_id] = t_ns
        if peer_id in self._lost:
            self._lost.discard(peer_id)
            self._restart_due = True

    def set_targets(self, target_ids: Iterable[int], t_ns: int) -> None:
        """The targets to allocate (the target map's confirmed, unserviced ones); a change restarts."""
        ids = frozenset(int(t) for t in target_ids) - self.serviced
        if ids != self.targets:
            self.targets = ids
            self._restart_due = True

    def mark_serviced(self, target_id: int) -> None:
        """This vehicle serviced `target_id` (or learnt it was): no vehicle bids for it again."""
        if target_id not in self.serviced:
            self.serviced.add(target_id)
            self.set_targets(self.targets, 0)

    def set_costs(
        self, row: Mapping[int, float], view: Mapping[int, Mapping[int, float]] | None = None
    ) -> None:
        """Own costs (s) to the targets (inf or missing: unreachable), and the estimated rows of the peers
        for the warm start. Restarts when another target beats the held one by more than hysteresis_s."""
        self.costs = {
            int(t): float(c) for t, c in row.items() if not math.isnan(c) and c >= 0 and not math.isinf(c)
        }
        self.view = {int(p): {int(t): float(c) for t, c in r.items()} for p, r in (view or {}).items()}
        held = self.assigned_target()
        if held is None or self._restart_due or not self._started:
            return
        if held not in self.costs:  # the held target became unreachable
            self._restart_due = True
            return
        # The held target's own raises left out: its net would stay flat as the vehicle closes on it
        # while a target beyond it gains, and restarted the allocation every hysteresis_s of flight.
        own = self._net(held) + self._raised.get(held, 0.0)
        best = max((self._net(j) for j in self._biddable() if j != held), default=-math.inf)
        if best - own > self.params.hysteresis_s:
            self._restart_due = True

    def receive(self, sender_id: int, msg: ClaimSet, t_ns: int) -> None:
        """Merge a peer's vector (see the module docstring); bad input is dropped and counted."""
        if sender_id == self.vehicle_id:
            self.stats.drops["own_id"] += 1
            return
        if sender_id not in self.roster:
            self.stats.drops["unknown_sender"] += 1
            return
        if any(not (math.isfinite(c.price_s) and c.price_s >= 0) for c in msg.claims):
            self.stats.drops["bad_value"] += 1
            return
        first_epoch = msg.epoch == 0 and msg.epoch_origin == 0
        if any(c.winner_id != NO_WINNER and c.winner_id not in self.roster for c in msg.claims) or not (
            first_epoch or msg.epoch_origin in self.roster
        ):
            self.stats.drops["unknown_winner"] += 1
            return
        self.heard(sender_id, t_ns)
        new_serviced = set(msg.serviced) - self.serviced
        if new_serviced:
            self.serviced |= new_serviced
            self.set_targets(self.targets, t_ns)
        if not self._started:
            self._reset(self.epoch)
        epoch = (msg.epoch, msg.epoch_origin)
        if epoch < self.epoch:
            self.stats.stale_epoch += 1
            return
        if epoch > self.epoch:
            self._reset(epoch)
        for c in msg.claims:
            # A lost vehicle's claim is void on every daemon (the merge rule): a survivor still in the
            # epoch of before the loss must not pass it back into a vector that dropped it.
            if c.target_id in self.serviced or c.winner_id == NO_WINNER or c.winner_id in self._lost:
                continue
            mine = (self.prices.get(c.target_id, -1.0), self._rank(self.winners.get(c.target_id)))
            if (c.price_s, self._rank(c.winner_id)) > mine:
                self.prices[c.target_id] = c.price_s
                self.winners[c.target_id] = c.winner_id

    # ------------------------------------------------------------------ one round
    def step(self, t_ns: int) -> ClaimSet:
        """One round: detect lost peers, restart when due, bid when not holding a target; what to send."""
        self.stats.rounds += 1
        if self._start_ns is None:
            self._start_ns = t_ns
        lost_ns = round(self.params.lost_after_s * NS)
        for peer in self.roster - {self.vehicle_id} - self._lost:
            if t_ns - self._heard.get(peer, self._start_ns) > lost_ns:
                self._lost.add(peer)
                if peer in self.winners.values():
                    self._restart_due = True
        if not self._started:
            self._reset(self.epoch)
        elif self._restart_due:
            self._reset((self.epoch[0] + 1, self.vehicle_id))
        held = self.assigned_target()
        if held is None:
            self._bid()
        else:
            self._hold(held)
        self._first_round = False
        held = self.assigned_target()
        if held is not None and held != self.current_target:
            self.current_target = held
            self.stats.assignment_changes += 1
        return self.message()

    def loss_due(self, t_ns: int) -> bool:
        """Whether a round at t_ns would count a peer that holds a claim lost: the assigner then runs its
        round at once instead of at its next period (a loss re-allocated up to a round later)."""
        if self._start_ns is None:
            return False
        lost_ns = round(self.params.lost_after_s * NS)
        holders = set(self.winners.values()) - {self.vehicle_id} - self._lost
        return any(t_ns - self._heard.get(peer, self._start_ns) > lost_ns for peer in holders)

    def restart(self) -> None:
        """Start a new epoch now (a forced re-allocation; the warm start runs on the current costs)."""
        self._reset((self.epoch[0] + 1, self.vehicle_id))

    def message(self) -> ClaimSet:
        claims = tuple(Claim(t, self.prices[t], self.winners[t]) for t in sorted(self.winners))
        return ClaimSet(self.epoch[0], self.epoch[1], claims, tuple(sorted(self.serviced)))

    # ------------------------------------------------------------------ readout
    def assigned_target(self) -> int | None:
        """The target this vehicle holds in its current vector (None: none, or only a serviced one)."""
        held = [t for t, w in self.winners.items() if w == self.vehicle_id and t not in self.serviced]
        return min(held) if held else None

    def assignment(self) -> dict[int, int]:
        """Vehicle id -> target id as this vehicle's vector has it (claims of lost peers left out)."""
        return {
            w: t
            for t, w in sorted(self.winners.items())
            if w != NO_WINNER and w not in self._lost and t not in self.serviced
        }

    @property
    def lost(self) -> frozenset[int]:
        return frozenset(self._lost)

    # ------------------------------------------------------------------ internals
    @staticmethod
    def _rank(winner: int | None) -> int:
        return -1 if winner is None or winner == NO_WINNER else winner

    def _biddable(self) -> list[int]:
        return sorted(t for t in self.targets if t in self.costs and t not in self.serviced)

    def _net(self, target: int) -> float:
        price = self.prices[target] if target in self.winners else self._hints.get(target, 0.0)
        return self.params.value_horizon_s - self.costs[target] - price

    def _bid(self) -> None:
        options = self._biddable()
        if not options:
            return
        nets = sorted(((self._net(j), -j) for j in options), reverse=True)
        best, neg_j = nets[0]
        # Idle is worth 0, and a bid must beat it by more than eps_s: the warm start's least prices leave a
        # vehicle it left idle exactly indifferent (net 0 on the target whose price its own value set), and
        # bidding on that 0 took the target from the vehicle the optimum gave it (by eps_s) at every new
        # epoch, for a round or more (the kinematic mission_field swarm, N = 3: a vehicle 9.7 s from a
        # target took it from the one hovering over it, 1.7 s, and flew to it when the settle passed).
        idle = self.params.eps_s
        if best <= idle and self._hints and not self._first_round:
            # Idle under the hints: a target nobody claimed may be worth its true price; bid on that.
            self._hints.clear()
            nets = sorted(((self._net(j), -j) for j in options), reverse=True)
            best, neg_j = nets[0]
        if best <= idle:
            return
        second = max(nets[1][0], 0.0) if len(nets) > 1 else 0.0
        j = -neg_j
        base = self.prices[j] if j in self.winners else self._hints.get(j, 0.0)
        self.prices[j] = base + best - second + self.params.eps_s
        self.winners[j] = self.vehicle_id
        self._bid_cost[j] = self.costs[j]
        self.stats.bids += 1

    def _hold(self, held: int) -> None:
        """Holding: the price of the held target follows this vehicle's own cost down (see the module
        docstring)."""
        cost = self.costs.get(held)
        if cost is None:
            return
        was = self._bid_cost.get(held, cost)
        if cost < was:
            self.prices[held] += was - cost
            self._raised[held] = self._raised.get(held, 0.0) + was - cost
            self.stats.raises += 1
        self._bid_cost[held] = cost  # a cost that rose (a detour, a crowd) leaves the price

    def _reset(self, epoch: tuple[int, int]) -> None:
        """Enter `epoch`: forget the vector, start from the warm start (or from zero prices)."""
        if epoch[1] == self.vehicle_id and epoch > self.epoch:
            self.stats.epochs_started += 1
        self.epoch = epoch
        self._started = True
        self._restart_due = False
        self.prices, self.winners, self._hints, self._bid_cost, self._raised = {}, {}, {}, {}, {}
        self._first_round = True
        if self.params.warm_start:
            self._warm_start()

    def _warm_start(self) -> None:
        targets = self._biddable()
        if not targets:
            return
        me = self.vehicle_id
        peers = sorted(p for p in self.view if p in self.roster and p not in self._lost and p != me)
        vehicles = [self.vehicle_id, *peers]
        horizon = self.params.value_horizon_s
        cost = np.full((len(vehicles), len(targets)), math.inf)
        for col, t in enumerate(targets):
            cost[0, col] = self.costs[t]
            for row, p in enumerate(peers, start=1):
                c = self.view[p].get(t, math.inf)
                cost[row, col] = c if c >= 0 and not math.isnan(c) else math.inf
        cost[cost > horizon] = math.inf
        best = hungarian(cost)
        values = np.where(np.isfinite(cost), horizon - cost, -math.inf)
        prices = equilibrium_prices(values, best.target_of)
        for col, t in enumerate(targets):
            if prices[col] > 0:
                self._hints[t] = float(prices[col])
        mine = best.target_of[0]
        if mine != UNASSIGNED:
            t = targets[mine]
            self._hints.pop(t, None)
            self.prices[t] = float(prices[mine])
            self.winners[t] = self.vehicle_id
            self._bid_cost[t] = self.costs[t]
