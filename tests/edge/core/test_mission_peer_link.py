"""The swarm target mission on the peer link: the core hands the peers' target observations and claims to
its mission and sends what the mission has (`TickOutput.peer_sends`), through the same `core_input` and
`outgoing` the daemon and the lockstep bench use; bad messages are dropped and counted, never raised on."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from edge.core.allocation.auction import Claim, ClaimSet
from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_targets import SwarmTargets
from edge.core.pipeline import Core
from edge.core.types import Cov3, GeoObservation, PeerClaims, PeerTargets, Vec3
from edge.service.config import EdgeConfig, parse_config
from edge.swarm.link import core_input, outgoing
from edge.swarm.messages import TargetReports
from tests.edge.core.swarm_mission_sim import (
    Kinematic,
    LinkBus,
    fly,
    random_instance,
    score,
    strip_params,
    swarm_assigners,
)
from tests.edge.service.configs import LINK_ORIGIN, LOG, MINIMAL
from tests.edge.swarm.helpers import MS, S, bus_of, state

COV: Cov3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.01))
INF_VAR: Cov3 = ((math.inf, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.01))
MISSION = """
[mission]
kind = "swarm_targets"
area_n_min_m = 0.0
area_n_max_m = 40.0
area_e_min_m = 0.0
area_e_max_m = 40.0
vehicle_index = 0
vehicle_count = 3
"""
SWARM = """
[swarm]
vehicle_id = 1
roster = [{id = 1, endpoint = "tcp/127.0.0.1:7447"}, 2, 3]
key_file = "swarm.key"
"""


def swarm_config(tmp_path: Path) -> EdgeConfig:
    (tmp_path / "swarm.key").write_text("00" * 31 + "01\n")
    return parse_config(LINK_ORIGIN + MISSION + LOG + SWARM, tmp_path / "edge.toml")


def swarm_core(tmp_path: Path) -> tuple[Core, SwarmAssigner]:
    config = swarm_config(tmp_path)
    mission = config.build_mission()
    assert isinstance(mission, SwarmTargets) and isinstance(mission.assigner, SwarmAssigner)
    return Core(config.core_config(), mission), mission.assigner


def obs(observer: int, seq: int, t_ns: int, pos: Vec3 = (12.0, 7.0, -0.5), cov: Cov3 = COV) -> GeoObservation:
    return GeoObservation(t_ns, observer, seq, pos, cov, 0.9)


def test_the_core_takes_targets_and_claims_from_the_link_and_sends_the_missions(tmp_path: Path) -> None:
    core, assigner = swarm_core(tmp_path)
    _, links = bus_of((1, 2, 3))
    t0 = 2 * S
    links[2].send("targets", TargetReports(tuple(obs(2, k, t0 - 5 * MS) for k in range(3))), t0)
    links[2].send("claims", ClaimSet(0, 0, (), serviced=(5,)), t0)  # peer 2 knows target 5 serviced
    links[2].send("state", state(), t0)
    inputs = [x for m in links[1].poll(t0 + 10 * MS) if (x := core_input(m)) is not None]
    assert sorted(type(x).__name__ for x in inputs) == ["PeerClaims", "PeerState", "PeerTargets"]
    for x in inputs:
        core.handle(x)
    core.tick(t0 + 20 * MS)
    # The observations are in this daemon's target map, the peer's claims in its auction; nothing dropped.
    tracks = assigner.map.tracks()
    assert len(tracks) == 1 and tracks[0].hits == 3 and tracks[0].observers == {2}
    assert 5 in assigner.auction.serviced
    assert not any(assigner.all_drops().values())
    # What the mission has for its peers leaves in the tick's output and goes out as the link's kinds.
    assigner.assignment(t0 + 30 * MS, (0.0, 0.0))  # an auction round: its claims in the outbox
    out = core.tick(t0 + 40 * MS)
    assert [type(x) for x in out.peer_sends] == [PeerClaims]
    kind, payload = outgoing(out.peer_sends[0])
    assert kind == "claims" and links[1].send(kind, payload, t0 + 40 * MS) is not None
    (m,) = [m for m in links[3].poll(t0 + 60 * MS) if m.kind == "claims" and m.sender_id == 1]
    assert m.payload == payload
    assert core.tick(t0 + 60 * MS).peer_sends == ()  # sent once


def test_bad_target_messages_and_claims_are_dropped_and_counted_never_raised(tmp_path: Path) -> None:
    core, assigner = swarm_core(tmp_path)
    t = 3 * S
    bad: list[PeerTargets | PeerClaims] = [
        PeerTargets(t, 2, (obs(2, 1, t, (math.nan, 1.0, -0.5)),)),  # NaN position
        PeerTargets(t, 2, (obs(2, 2, t, cov=INF_VAR),)),  # an infinite variance
        PeerTargets(t, 2, (obs(9, 3, t),)),  # an observer that is not its sender
        PeerTargets(t, 9, (obs(9, 4, t),)),  # a sender outside the roster
        PeerTargets(t, 1, (obs(1, 5, t),)),  # this vehicle's own id
        PeerClaims(t, 9, ClaimSet(0, 0, (Claim(1, 1.0, 9),))),  # a claim from outside the roster
        PeerClaims(t, 2, ClaimSet(0, 0, (Claim(1, 1.0, 7),))),  # a winner outside the roster
        PeerClaims(t, 2, ClaimSet(0, 0, (Claim(1, math.nan, 2),))),  # a NaN price
    ]
    for x in bad:
        core.handle(x)
    out = core.tick(t + 20 * MS)
    assert out.failed == ""
    assert assigner.map.tracks() == ()
    drops = assigner.all_drops()
    assert drops["bad_value"] == 3  # two observations, one claim set
    assert drops["observer_mismatch"] == 1
    assert drops["unknown_sender"] == 2 and drops["own_id"] == 1
    assert drops["unknown_winner"] == 1
    assert sum(drops.values()) == len(bad)
    # The map and the auction still take good input after all that.
    core.handle(PeerTargets(t, 3, (obs(3, 1, t),)))
    core.tick(t + 40 * MS)
    assert len(assigner.map.tracks()) == 1


def test_a_mission_that_talks_to_no_peer_counts_what_it_is_sent(tmp_path: Path) -> None:
    config = parse_config(MINIMAL)
    core = Core(config.core_config(), config.build_mission())
    core.handle(PeerClaims(S, 2, ClaimSet(0, 0, ())))
    core.handle(PeerTargets(S, 2, (obs(2, 1, S),)))
    assert core.tick(S + 20 * MS).peer_sends == ()
    assert core.mission_peer_inputs_unused == 2


def test_three_vehicles_share_targets_and_claims_over_the_links_twin_and_service_all() -> None:
    """The kinematic swarm (tests.edge.core.swarm_mission_sim) with its assigners' messages on the real
    link's lockstep twin: every target serviced, every vehicle home, nothing refused or dropped, and
    each vehicle heard both kinds from both peers."""
    world, starts = random_instance(0, 3, 6)
    params = strip_params((0.0, 60.0, 0.0, 60.0), 3, service_s=3.0)
    swarm = swarm_assigners(3, params[0].cruise_speed_mps)
    bus = LinkBus(swarm, 0.0, 1, bytes(range(32)))
    sc = score(fly(world, starts, params, swarm, 0, bus=bus))
    assert sc.serviced == 6 and sc.completion_s is not None and sc.all_home
    assert bus.refused == 0
    for link, a in zip(bus.links, swarm, strict=True):
        assert link.stats.dropped == 0
        # Duplicates: only the peers' low-rate refreshes (SwarmAssigner.refresh_s), all fused already.
        refreshed = sum(b.refresh["observations"] for b in swarm if b is not a)
        assert a.map.drops == {"bad_value": 0, "unknown_observer": 0, "duplicate": refreshed}, refreshed
        assert not any(a.auction.stats.drops.values())
        assert bus.received[(a.vehicle_id, "claims")] > 100 and bus.received[(a.vehicle_id, "targets")] > 10


def test_a_killed_daemon_is_reallocated_without_within_2_s_and_its_target_serviced() -> None:
    """Three vehicles over the link's twin; vehicle 1's daemon dies at 30 s holding a target (seed 0):
    1.0-2.0 s later every survivor has lost it and allocates without it (peers are lost after
    lost_after_s = 1 s without a message), and the survivors service every target, its one too."""
    world, starts = random_instance(0, 3, 6)
    params = strip_params((0.0, 60.0, 0.0, 60.0), 3, service_s=3.0)
    swarm = swarm_assigners(3, params[0].cruise_speed_mps)
    bus = LinkBus(swarm, 0.0, 1, bytes(range(32)))
    sc = score(fly(world, starts, params, swarm, 0, bus=bus, kill=(0, 30.0)))
    assert bus.orphan is not None and bus.killed_t_s == pytest.approx(30.0)
    assert bus.reallocated_after_s is not None and 1.0 <= bus.reallocated_after_s <= 2.0
    assert bus.orphan_taken_after_s is not None
    assert sc.serviced == 6 and sc.all_home  # the survivors (the dead one hovers where it died)
    assert all(1 in a.auction.lost for a in swarm[1:])


def test_the_auctions_target_reaches_the_mission_once_it_has_held_settle_s() -> None:
    """A bid a peer outbids within settle_s is never flown to; a held target is, settle_s after the auction
    gave it; a lost one is let go settle_s after the auction took it away."""
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=2.0))
    a = SwarmAssigner(1, (1, 2), costs)  # settle_s 0.6, a round every 0.2 s
    cov = ((0.04, 0.0), (0.0, 0.04))
    fixes = [GroundFix(k * MS, "target", 0.9, (10.0, 0.0), cov, 0.5, 8.0) for k in range(3)]
    a.note_frame(3 * MS, (0.0, 0.0), fixes, lambda ne, h=None: True)
    given: list[int | None] = []
    t = 10 * MS
    for _ in range(5):  # 0.8 s: held by the auction from the first round
        a.heard(2, t)
        got = a.assignment(t, (0.0, 0.0))
        given.append(got.target_id if got is not None else None)
        t += 200 * MS
    (tid,) = {g for g in given if g is not None}
    assert a.auction.assigned_target() == tid
    assert given == [None, None, None, tid, tid]  # 0, 0.2, 0.4 s: not yet; 0.6 s on: flown to
    # Peer 2 outbids it: the mission keeps it for settle_s, then has none.
    e = a.auction.epoch
    a.receive_claims(2, ClaimSet(e[0], e[1], (Claim(tid, 1e3, 2),)), t)
    after = []
    for _ in range(5):
        a.heard(2, t)
        got = a.assignment(t, (0.0, 0.0))
        after.append(got.target_id if got is not None else None)
        t += 200 * MS
    assert a.auction.assigned_target() is None
    assert after == [tid, tid, tid, None, None]
    assert a.changes == 1


def test_a_lost_vehicle_s_target_goes_to_an_idle_survivor_within_2_s_while_its_track_coasts() -> None:
    """Three assigners over the link's twin, hovering: vehicle 1 holds target A, vehicle 2 target B, vehicle
    3 (the farthest) none. Vehicle 2's daemon dies; the survivors' peer trackers keep its track, its last
    broadcast the kill's, for 5 s more (as the core's do). Within 2 s vehicle 3's assigner gives it B, no
    survivor counts vehicle 2 alive again on any tick from lost_after_s + a round on, and the allocation then
    stays in one epoch (an old broadcast time handed in every tick brought the lost vehicle back: a new
    epoch every round, the orphan never re-allocated on the JSBSim bench)."""
    swarm = swarm_assigners(3, 2.0)
    bus = LinkBus(swarm, 0.0, 1, bytes(range(32)))
    vehicles = [Kinematic([0.0, e], height=6.0) for e in (0.0, 20.0, 42.0)]
    cov = ((0.04, 0.0), (0.0, 0.04))
    a_ne, b_ne = (4.0, 0.0), (4.0, 20.0)
    t_s, kill_s = 0.0, 3.0
    given: dict[int, list[tuple[float, int | None]]] = {1: [], 2: [], 3: []}
    alive_again: list[float] = []
    epochs: list[tuple[int, int]] = []
    while t_s < kill_s + 7.0:
        t = round(t_s * S)
        if t_s >= kill_s and not bus.dead:
            bus.kill(1, t_s, vehicles[1])
            orphan = swarm[1].auction.assigned_target()
        if t_s < 0.1:  # vehicle 1 sees both targets on five frames; its map shares them
            fixes = [GroundFix(t, "target", 0.9, ne, cov, 0.5, 5.0) for ne in (a_ne, b_ne)]
            swarm[0].note_frame(t, (0.0, 0.0), fixes, lambda ne, h=None: True)
        for k, a in enumerate(swarm):
            if k in bus.dead:
                continue
            got = a.assignment(t, (vehicles[k].pos[0], vehicles[k].pos[1]))
            given[a.vehicle_id].append((t_s, got.target_id if got is not None else None))
            if t_s >= kill_s + 1.0 + 0.2 and k != 1 and 2 not in a.auction.lost:
                alive_again.append(t_s)
        if t_s >= kill_s + 2.0:
            epochs.extend(swarm[k].auction.epoch for k in (0, 2))
        bus.step(t_s, vehicles)
        t_s += 0.02
    before = {v: g[round(kill_s / 0.02) - 1][1] for v, g in given.items()}
    ids = {tr.track_id: tr.pos_ned_m[:2] for tr in swarm[0].map.confirmed()}
    assert len(ids) == 2 and before[3] is None and before[1] != before[2]
    assert ids[before[1] or 0] == pytest.approx(a_ne, abs=0.1) and orphan == before[2]
    taken = [ts for ts, tid in given[3] if ts >= kill_s and tid == orphan]
    assert taken and taken[0] - kill_s <= 2.0, f"vehicle 3 given the orphan {taken[:1]} s after the kill"
    # The round runs when the loss is due and an orphan skips the settle: lost_after_s (1 s) and a tick
    # or two of the link's (1.02 s), not a round and settle_s more (1.80 s before).
    assert taken[0] - kill_s <= 1.2, f"vehicle 3 given the orphan {taken[0] - kill_s:.2f} s after the kill"
    assert all(tid == orphan for ts, tid in given[3] if ts >= taken[0])  # and it keeps it
    assert all(tid == before[1] for ts, tid in given[1] if ts >= kill_s)  # vehicle 1 keeps its own
    assert alive_again == [], f"vehicle 2 counted alive again at {alive_again[:3]} s"
    assert len(set(epochs)) == 1, f"{len(set(epochs))} epochs after the re-allocation"
    # Its coasting track is no longer a bidder's row nor a crowd in the survivors' costs.
    assert all(2 not in swarm[k].auction.view for k in (0, 2)) and 2 in swarm[2].peers_ne_m
