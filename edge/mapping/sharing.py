"""The swarm's split of the frontiers: each vehicle takes the frontiers nearest to it (a Voronoi split).

A frontier belongs to the vehicle whose last known horizontal position (its own, its peers' broadcast
states) is nearest the frontier's viewpoint; ties go to the lowest vehicle id. Every vehicle computes
the split from the same positions, so with the same maps they agree without a message of their own
(the target allocation's auction, `edge.core.allocation`, would trade one cluster a vehicle by path
cost; the split here needs nothing but the state broadcasts and keeps each vehicle's whole tour in its
own cell). The mission (`ExplorationMission.frontier_share`) orders and tries this vehicle's share first
and the others' frontiers only when none of its own is usable (too near, visited, no free viewpoint), so
no vehicle goes home while another still has frontiers; a vehicle whose cell holds no frontier at all
gets them all. A peer whose state is older than `stale_after_s` is left out of the split (its cell is
shared out again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from edge.mapping.frontiers import Frontier


@dataclass(slots=True)
class FrontierSplit:
    """One vehicle's share of the frontiers; call it with (frontiers, own north-east position)."""

    own_id: int
    stale_after_s: float = 5.0
    peers: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    """peer id -> (north, east, the time of its state in seconds on this vehicle's clock)."""
    now_s: float = 0.0
    shared_out: int = 0
    """Times this vehicle's cell held no frontier and it took them all."""

    def update_peer(self, peer_id: int, ne_m: tuple[float, float], t_s: float) -> None:
        if peer_id != self.own_id and all(math.isfinite(v) for v in (*ne_m, t_s)):
            self.peers[peer_id] = (ne_m[0], ne_m[1], t_s)

    def __call__(self, frontiers: list[Frontier], own_ne_m: tuple[float, float]) -> list[Frontier]:
        live = [
            (pid, (n, e)) for pid, (n, e, t) in self.peers.items() if self.now_s - t <= self.stale_after_s
        ]
        if not live:
            return frontiers
        vehicles = sorted([(self.own_id, own_ne_m), *live])
        mine = []
        for f in frontiers:
            v = f.viewpoint_ned_m
            owner = min(vehicles, key=lambda x: (math.dist((v[0], v[1]), x[1]), x[0]))[0]
            if owner == self.own_id:
                mine.append(f)
        if not mine and frontiers:
            self.shared_out += 1
            return frontiers
        return mine
