"""A seeded, synchronous, lossy message exchange between the real per-vehicle auction state machines: the
auction's test and benchmark harness (the daemons run the same `AuctionVehicle` over the peer link).

A round: every live vehicle receives what was sent to it in the previous round, then steps and sends
its `ClaimSet` to each neighbour in the link graph; each copy is lost with probability `loss`, drawn
from one `numpy.random.Generator(seed)`. `links` is a set of undirected edges (None: fully connected);
`partition` cuts the graph; `kill` stops a vehicle (it sends and receives nothing more).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_array
from scipy.sparse.csgraph import shortest_path

from edge.core.allocation.auction import AuctionVehicle, ClaimSet


@dataclass(frozen=True, slots=True)
class RoundResult:
    round: int
    t_ns: int
    delivered: int
    lost: int


def graph_diameter(ids: Iterable[int], links: Iterable[tuple[int, int]] | None) -> int:
    """Hops of the longest shortest path of the link graph (1 when fully connected; -1 disconnected)."""
    order = sorted(ids)
    if len(order) <= 1:
        return 0
    if links is None:
        return 1
    index = {v: k for k, v in enumerate(order)}
    pairs = [(index[a], index[b]) for a, b in links if a in index and b in index]
    rows = [a for a, b in pairs] + [b for a, b in pairs]
    cols = [b for a, b in pairs] + [a for a, b in pairs]
    g = csr_array((np.ones(len(rows)), (rows, cols)), shape=(len(order), len(order)))
    d = shortest_path(g, unweighted=True, directed=False)
    return -1 if np.isinf(d).any() else int(d.max())


class RoundExchange:
    """Drives `vehicles` (id -> AuctionVehicle) in synchronous rounds of `period_s` (see the docstring)."""

    def __init__(
        self,
        vehicles: Mapping[int, AuctionVehicle],
        *,
        loss: float = 0.0,
        seed: int = 0,
        links: Iterable[tuple[int, int]] | None = None,
        period_s: float = 0.2,
        t0_ns: int = 0,
    ) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {loss!r}")
        self.vehicles = dict(vehicles)
        self.loss = loss
        self.rng = np.random.default_rng(seed)
        self.period_ns = round(period_s * 1e9)
        self.t_ns = t0_ns
        self.round = 0
        self.dead: set[int] = set()
        self.set_links(links)
        self._inbox: dict[int, list[tuple[int, ClaimSet]]] = {v: [] for v in self.vehicles}

    def set_links(self, links: Iterable[tuple[int, int]] | None) -> None:
        """The undirected link graph from now on (None: every pair)."""
        ids = sorted(self.vehicles)
        if links is None:
            self.links = {(a, b) for a in ids for b in ids if a != b}
        else:
            self.links = {(a, b) for a, b in links} | {(b, a) for a, b in links}

    def partition(self, *groups: Iterable[int]) -> None:
        """Only vehicles of one group hear each other, fully connected inside it."""
        self.set_links([(a, b) for g in map(sorted, groups) for a in g for b in g if a < b])

    def kill(self, vehicle_id: int) -> None:
        self.dead.add(vehicle_id)

    def step(self) -> RoundResult:
        self.round += 1
        self.t_ns += self.period_ns
        delivered = lost = 0
        sent: dict[int, ClaimSet] = {}
        for vid in sorted(self.vehicles):
            if vid in self.dead:
                continue
            v = self.vehicles[vid]
            for sender, msg in self._inbox[vid]:
                v.receive(sender, msg, self.t_ns)
            self._inbox[vid] = []
            sent[vid] = v.step(self.t_ns)
        for sender, msg in sent.items():
            for receiver in sorted(self.vehicles):
                if receiver == sender or receiver in self.dead or (sender, receiver) not in self.links:
                    continue
                if self.loss and self.rng.random() < self.loss:
                    lost += 1
                    continue
                self._inbox[receiver].append((sender, msg))
                delivered += 1
        return RoundResult(self.round, self.t_ns, delivered, lost)

    def agreed(self) -> bool:
        """Every live vehicle has the same epoch and vector, and no vehicle holds two targets."""
        live = [self.vehicles[v] for v in sorted(self.vehicles) if v not in self.dead]
        if not live:
            return True
        first = live[0]
        same = all(
            (v.epoch, v.prices, v.winners) == (first.epoch, first.prices, first.winners) for v in live[1:]
        )
        winners = [w for w in first.winners.values() if w in self.vehicles]
        return same and len(winners) == len(set(winners))

    def assignment(self) -> dict[int, int | None]:
        """Each live vehicle's own answer: the target it holds."""
        return {v: self.vehicles[v].assigned_target() for v in sorted(self.vehicles) if v not in self.dead}

    def conflict_free(self) -> bool:
        held = [t for t in self.assignment().values() if t is not None]
        return len(held) == len(set(held))

    def snapshot(self) -> tuple[object, ...]:
        return tuple(
            (v, a.epoch, tuple(sorted(a.prices.items())), tuple(sorted(a.winners.items())))
            for v, a in sorted(self.vehicles.items())
            if v not in self.dead
        )

    def run_until_settled(self, max_rounds: int, confirm_rounds: int = 5) -> int | None:
        """Step until the vehicles agree and nothing changes for `confirm_rounds` more rounds; the round
        of the first agreement that lasted (counted from this call), None if none within `max_rounds`."""
        start, since, last = self.round, None, None
        while self.round - start < max_rounds:
            self.step()
            snap = self.snapshot()
            if self.agreed() and snap == last:
                if since is not None and self.round - since >= confirm_rounds:
                    return since - start
            elif self.agreed():
                since = self.round
            else:
                since = None
            last = snap
        return None
