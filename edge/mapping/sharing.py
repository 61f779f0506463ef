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
shared out again); a position or time that is not finite is ignored (the peer keeps its last good one).

The positions come from the core's peer tracks (`peer_tracks`, which the exploration mission forwards
from `edge.core.pipeline.Core` each tick: the daemon, the lockstep bench and the kinematic bench alike),
a track's time being its last accepted input (a broadcast state, a UWB range, a sighting): a track that
only coasts grows stale. The daemon builds the split from `[swarm]` and `[mission] split_frontiers`
(`edge.core.missions.exploration.exploration_mission`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from edge.mapping.frontiers import Frontier

if TYPE_CHECKING:
    from edge.core.estimation.peers import PeerTrack

NS = 1_000_000_000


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

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        """The tick's peer tracks (`edge.core.pipeline.Core`): the clock goes to `t_ns`; each track's
        north-east position, timed by its last accepted input, goes into the split (non-finite: ignored)."""
        self.now_s = t_ns / NS
        for tr in tracks:
            self.update_peer(tr.peer_id, (tr.pos_ned_m[0], tr.pos_ned_m[1]), tr.last_update_t_ns / NS)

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
