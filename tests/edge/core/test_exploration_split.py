"""The exploration mission in a swarm, through the core: the peers' broadcast states become tracks, the
core hands them to the mission's frontier split (`edge.mapping.sharing.FrontierSplit`, built as the
daemon's config builds it), and the goal is chosen from this vehicle's share of the frontiers; with none
in its own cell it takes the others'; a peer silent for longer than `split_stale_after_s` leaves the
split; a peer state with NaN is refused and never raised on.

The map is a fixed view (all free, a few frontiers) served by a stand-in for the map feed; the mission
starts in its explore phase (its launch is the missions' shared phase machine, tested with them).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from edge.core.estimation.peers import PeerTrack
from edge.core.missions.base import MODE_GUIDED
from edge.core.missions.exploration import ExplorationMission, ExplorationMissionParams, exploration_mission
from edge.core.pipeline import Core, CoreConfig, TickOutput
from edge.core.types import AttitudeReading, LandedStateReading, VehicleStatus
from edge.mapping.builder import MapView
from edge.mapping.frontiers import Frontier
from edge.mapping.occupancy import MapStats
from edge.mapping.sharing import FrontierSplit
from edge.service.config import parse_config
from tests.edge.core.test_pipeline_peers import COV, own_inputs, peer_state
from tests.edge.service.configs import MINIMAL

MS = 1_000_000
NS = 1_000_000_000

OWN = (2.0, 2.0)
PEER_2 = (10.0, 2.0)
PEER_3 = (18.0, 18.0)
# Nearer this vehicle, but in peer 2's cell (3 m from it, 5 m from here) ...
PEERS_FRONTIER = (7.0, 2.0)
# ... and farther, in this vehicle's own cell (7 m from here, 10.6 m from peer 2).
OWN_FRONTIER = (2.0, 9.0)


def frontier(ne: tuple[float, float]) -> Frontier:
    return Frontier(20, (ne[0], ne[1], -3.0), (ne[0], ne[1], -3.0), 50)


class FixedMap:
    """The map feed's part the core uses: scans in (ignored), a fixed view out from `from_ns` on."""

    def __init__(self, frontiers: list[tuple[float, float]], from_ns: int = 0) -> None:
        self.from_ns = from_ns
        self.view = MapView(
            t_ns=0,
            labels=np.zeros((40, 40, 12), dtype=np.int8),  # 20 x 20 x 6 m at 0.5 m, all free
            grid_lo_ned_m=(0.0, 0.0, -6.0),
            grid_m=0.5,
            frontiers=tuple(frontier(f) for f in frontiers),
            stats=MapStats(),
            cpu_s=0.0,
        )

    def on_range(self, x: object) -> None:
        pass

    def on_scan(self, x: object) -> None:
        pass

    def step(self, t_ns: int, at: object, attitude: object) -> MapView | None:
        return self.view if t_ns >= self.from_ns else None


def flying_core(
    frontiers: list[tuple[float, float]], map_from_ns: int = 0, split: bool = True
) -> tuple[Core, CoreConfig, ExplorationMission]:
    cfg = parse_config(MINIMAL)
    cc = dataclasses.replace(cfg.core_config(), vehicle_id=1, peer_ids=(2, 3))
    params = ExplorationMissionParams(
        (0.0, 0.0), (20.0, 20.0), strategy="nearest", max_hold_s=30.0, split_frontiers=split
    )
    mission = exploration_mission(params, 1, (1, 2, 3))
    mission.phase = "explore"  # in the air at 3 m, exploring
    core = Core(cc, mission, FixedMap(frontiers, map_from_ns))  # type: ignore[arg-type]
    return core, cc, mission


def fly(
    core: Core, cc: CoreConfig, seconds: float, peers: dict[int, tuple[float, float]], t0_s: float = 0.0
) -> TickOutput:
    """Tick at 10 Hz hovering at OWN, 3 m up, in GUIDED; `peers` broadcast their states each tick."""
    out = None
    for k in range(round(seconds * 10)):
        t = round(t0_s * NS) + k * 100 * MS
        own_inputs(core, cc, t, (OWN[0], OWN[1], -3.0))
        core.handle(VehicleStatus(t, 1, MODE_GUIDED, True, 4))
        core.handle(LandedStateReading(t, 2))
        core.handle(AttitudeReading(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
        for pid, ne in peers.items():
            core.handle(peer_state(t, pid, (ne[0], ne[1], -3.0)))
        out = core.tick(t)
    assert out is not None
    return out


def heading_to(out: TickOutput, goal: tuple[float, float]) -> bool:
    """The mission flies from OWN towards `goal`: the setpoint's yaw (the flight direction the mission
    chose; the separation filter may bend the velocity round a peer) within 10 degrees of it."""
    sp = out.setpoint
    assert sp is not None and sp.vel_ned_mps is not None and sp.yaw_rad is not None, out
    want = math.atan2(goal[1] - OWN[1], goal[0] - OWN[0])
    moving = math.hypot(sp.vel_ned_mps[0], sp.vel_ned_mps[1]) > 0.1
    return moving and abs(math.remainder(sp.yaw_rad - want, math.tau)) < 0.17


def test_the_goal_is_chosen_from_this_vehicles_share_of_the_frontiers() -> None:
    core, cc, mission = flying_core([PEERS_FRONTIER, OWN_FRONTIER])
    out = fly(core, cc, 2.0, {2: PEER_2, 3: PEER_3})
    assert [tr.peer_id for tr in out.peers] == [2, 3]
    split = mission.frontier_share
    assert isinstance(split, FrontierSplit) and set(split.peers) == {2, 3}
    assert math.dist(split.peers[2][:2], PEER_2) < 0.1
    assert heading_to(out, OWN_FRONTIER), out.setpoint  # not the nearer frontier, peer 2's
    assert split.shared_out == 0
    # Without the split the nearest frontier wins: the one in peer 2's cell.
    core, cc, mission = flying_core([PEERS_FRONTIER, OWN_FRONTIER], split=False)
    assert mission.frontier_share is None
    assert heading_to(fly(core, cc, 2.0, {2: PEER_2, 3: PEER_3}), PEERS_FRONTIER)


def test_with_no_frontier_in_its_own_cell_it_takes_the_others() -> None:
    core, cc, mission = flying_core([PEERS_FRONTIER])
    out = fly(core, cc, 2.0, {2: PEER_2, 3: PEER_3})
    assert heading_to(out, PEERS_FRONTIER)
    assert isinstance(mission.frontier_share, FrontierSplit) and mission.frontier_share.shared_out >= 1


def test_a_peer_silent_past_stale_after_s_leaves_the_split() -> None:
    # Peer 2 is heard for 1 s, then only peer 3; the map (and the first goal choice) comes at 7 s.
    core, cc, mission = flying_core([PEERS_FRONTIER, OWN_FRONTIER], map_from_ns=7 * NS)
    fly(core, cc, 1.0, {2: PEER_2, 3: PEER_3})
    out = fly(core, cc, 6.5, {3: PEER_3}, t0_s=1.0)
    assert heading_to(out, PEERS_FRONTIER)  # peer 2's cell is this vehicle's again: the nearest wins
    split = mission.frontier_share
    assert isinstance(split, FrontierSplit) and split.now_s - split.peers[2][2] > split.stale_after_s
    assert split.shared_out == 0


def test_a_nan_peer_state_is_refused_and_the_split_keeps_going() -> None:
    core, cc, mission = flying_core([PEERS_FRONTIER, OWN_FRONTIER])
    nan = (math.nan, PEER_2[1])
    fly(core, cc, 1.0, {2: PEER_2, 3: PEER_3})
    out = fly(core, cc, 1.0, {2: nan, 3: PEER_3}, t0_s=1.0)  # never raised on
    assert heading_to(out, OWN_FRONTIER)
    split = mission.frontier_share
    assert isinstance(split, FrontierSplit)
    assert all(math.isfinite(v) for v in split.peers[2])


def test_the_split_ignores_tracks_with_nan_and_never_raises() -> None:
    split = FrontierSplit(1)
    good = PeerTrack(2, NS, (10.0, 2.0, -3.0), (0.0,) * 3, COV, COV, NS, NS, None, None, 0.0)
    split.peer_tracks(NS, [good])
    for bad in (
        dataclasses.replace(good, pos_ned_m=(math.nan, 2.0, -3.0)),
        dataclasses.replace(good, pos_ned_m=(10.0, math.inf, -3.0)),
        dataclasses.replace(good, peer_id=1),  # its own id: not a peer
    ):
        split.peer_tracks(2 * NS, [bad])
    assert split.peers == {2: (10.0, 2.0, 1.0)} and split.now_s == 2.0
    mine = split([frontier(PEERS_FRONTIER), frontier(OWN_FRONTIER)], OWN)
    assert [f.viewpoint_ned_m[:2] for f in mine] == [OWN_FRONTIER]
    split.peer_tracks(7 * NS, [])  # 6 s since peer 2's last input: stale, out of the split
    assert len(split([frontier(PEERS_FRONTIER), frontier(OWN_FRONTIER)], OWN)) == 2
