"""The target maps made consistent again after a partition heals: a daemon that hears a peer again after
`resync_after_s` of silence re-sends its own observations of its confirmed tracks
(`SwarmAssigner`'s resync), the receiver fuses each observation once (`TargetMap`'s observation ids), and
bad re-sent reports are dropped and counted, never raised on."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest

from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation.geolocation import GroundFix
from edge.core.missions.swarm_assigner import (
    MAX_OBSERVATIONS_PER_MESSAGE,
    SwarmAssigner,
    SwarmAssignerParams,
)
from edge.core.types import GeoObservation, PeerClaims, PeerTargets
from edge.swarm.link import core_input, outgoing
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams, Partition
from edge.swarm.messages import MAX_TARGET_OBSERVATIONS, TargetReports, encode
from tests.edge.swarm.helpers import KEY, MS, S

COV2 = ((0.04, 0.0), (0.0, 0.04))
TARGET = (10.0, 20.0)  # seen by vehicle 1 only, only during the cut
A = (5.0, 0.0)  # seen by vehicle 1 before the cut
CUT = Partition(2.0, 6.0, (frozenset({1}), frozenset({2})))


def assigners(params: SwarmAssignerParams | None = None) -> list[SwarmAssigner]:
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=2.0))
    return [SwarmAssigner(i, (1, 2), costs, params) for i in (1, 2)]


def fix(t_ns: int, ne: tuple[float, float] = TARGET) -> GroundFix:
    return GroundFix(t_ns, "target", 0.9, ne, COV2, 0.5, 8.0)


def near(a: SwarmAssigner, ne: tuple[float, float], r_m: float = 0.5) -> list[int]:
    """The confirmed tracks of a's map within r_m of ne."""
    return [
        tr.track_id
        for tr in a.map.tracks()
        if tr.confirmed and math.dist((tr.pos_ned_m[0], tr.pos_ned_m[1]), ne) <= r_m
    ]


def fly(
    pair: Sequence[SwarmAssigner], until_s: float, held: bool = False, again_s: float | None = None
) -> float | None:
    """Both assigners on the lockstep bus (the real codec) with CUT, 50 Hz, vehicle 1 seeing TARGET at
    10 Hz from 3 to 4 s (and from again_s for 0.3 s) and, unless `held`, target A (5, 0) near it from
    0.5 to 1 s, before the cut, so that vehicle 1 holds A and TARGET is nobody's; the first time vehicle
    2's map holds TARGET confirmed."""
    bus = LockstepBus(LockstepLinkParams(latency_s=0.005, partitions=(CUT,)), seed=3)
    links = {a.vehicle_id: bus.attach(a.vehicle_id, (1, 2), KEY) for a in pair}
    first: float | None = None
    for k in range(round(until_s * 50)):
        t = k * 20 * MS
        if k % 5 == 0:
            fixes = [fix(t)] if 3 * S <= t < 4 * S or (again_s and 0 <= t - again_s * S < 0.3 * S) else []
            if not held and S // 2 <= t < S:
                fixes.append(fix(t, A))
            pair[0].note_frame(t, (0.0, 0.0), fixes, lambda ne, h=None: False)
        for a in pair:
            a.assignment(t, (0.0, 0.0) if a.vehicle_id == 1 else (0.0, 40.0))
            for x in a.peer_outbox():
                kind, payload = outgoing(x)
                assert links[a.vehicle_id].send(kind, payload, t) is not None
        for a in pair:
            for m in links[a.vehicle_id].poll(t):
                a.heard(m.sender_id, m.received_t_ns)
                got = core_input(m)
                if isinstance(got, PeerTargets | PeerClaims):
                    a.peer_input(got)
        if first is None and near(pair[1], TARGET):
            first = t / S
    return first


def test_a_target_seen_only_during_the_cut_reaches_the_other_map_after_the_heal() -> None:
    pair = assigners()
    seen_at = fly(pair, until_s=8.0)
    v1, v2 = pair
    assert near(v1, TARGET) and near(v2, A)  # vehicle 1 confirmed it during the cut; A both knew before
    # Vehicle 2 has it within half a second of the heal (6 s), under vehicle 1's id, confirmed, and
    # nothing it received was refused or dropped.
    assert seen_at is not None and CUT.end_s < seen_at <= CUT.end_s + 0.5
    assert near(v2, TARGET) == near(v1, TARGET)
    assert v1.resync["resyncs"] >= 1 and v1.resync["observations"] >= 1
    assert v2.map.drops["bad_value"] == v2.map.drops["unknown_observer"] == 0
    assert v2.map.drops["duplicate"] >= 1  # the repeat, 1 s later: every observation was fused already
    # Every observation vehicle 1 made during the cut, fused in the same order: the same track.
    (tr,) = [t for t in v2.map.tracks() if t.track_id in near(v2, TARGET)]
    (mine,) = [t for t in v1.map.tracks() if t.track_id == tr.track_id]
    assert tr.hits == mine.hits == 10 and tr.observers == {1}
    assert tr.pos_ned_m == pytest.approx(mine.pos_ned_m, abs=1e-9)
    assert tr.pos_cov_ne_m2[0] == pytest.approx(mine.pos_cov_ne_m2[0], rel=1e-3, abs=1e-9)  # binary16 sent


def test_without_the_resync_the_target_stays_unknown_to_the_other_map() -> None:
    """The gap the resync closes: observations made during the cut are sent once, into the cut."""
    pair = assigners(SwarmAssignerParams(resync_after_s=1e6, refresh_s=0.0))
    assert fly(pair, until_s=12.0) is None
    assert near(pair[0], TARGET) and not near(pair[1], TARGET)
    assert pair[0].resync["resyncs"] == 0 and pair[0].refresh["refreshes"] == 0


def test_a_resync_that_never_arrived_is_repaired_by_the_low_rate_refresh() -> None:
    """No resync reaches vehicle 2 (here: none sent, as if it and its repeat were both lost): the refresh,
    10 s after the first round, carries three of vehicle 1's observations of TARGET, and vehicle 2
    confirms it from them alone. Before, it stayed unknown there (the test above)."""
    pair = assigners(SwarmAssignerParams(resync_after_s=1e6))
    seen_at = fly(pair, until_s=11.0)
    v1, v2 = pair
    assert seen_at is not None and 10.0 <= seen_at <= 10.5, seen_at
    assert near(v2, TARGET) == near(v1, TARGET)
    # One refresh: A (held by vehicle 1, seen since) and TARGET, three observations each; bytes bounded.
    assert v1.refresh == {"refreshes": 1, "messages": 1, "observations": 6}
    assert v1.resync["resyncs"] == 0


def test_the_refresh_spreads_its_picks_and_leaves_out_serviced_and_refuted_tracks() -> None:
    v1, _ = assigners(SwarmAssignerParams(refresh_per_track=3))
    t = 0
    for ne in ((5.0, 0.0), (10.0, 20.0), (30.0, 30.0)):
        for _ in range(7):
            t += S // 10
            v1.note_frame(t, (0.0, 0.0), [fix(t, ne)], lambda ne, h=None: False)
    a, b, c = (tr.track_id for tr in v1.map.tracks())
    v1.serviced(t, b)
    for _ in range(5):  # c looked at without a fix: refuted
        t += S // 10
        v1.note_frame(t, (0.0, 0.0), [], lambda ne, h=None: math.dist(ne, (30.0, 30.0)) < 1.0)
    assert c in v1.refuted
    got = v1.refresh_observations()
    assert [o.track_id for o in got] == [a, a, a]
    assert [o.seq for o in got] == [0, 3, 6]  # the first, middle and last of the seven kept
    one, _ = assigners(SwarmAssignerParams(refresh_per_track=1))
    for k in range(1, 5):
        one.note_frame(k * S // 10, (0.0, 0.0), [fix(k * S // 10)], lambda ne, h=None: False)
        if k == 2:
            assert one.refresh_observations() == []  # tentative: not believed
    assert [o.seq for o in one.refresh_observations()] == [3]  # the newest


def test_a_target_the_vehicle_flies_to_is_held_back_until_its_camera_sees_it_again() -> None:
    """TARGET is vehicle 1's own assignment at the heal: held back (its camera will see, service or refute
    it), then sent, with every observation of the cut, when vehicle 1 sees it again at 7 s."""
    pair = assigners()
    seen_at = fly(pair, until_s=8.0, held=True, again_s=7.0)
    v1, v2 = pair
    (tid,) = near(v1, TARGET)
    assert v1.auction.assigned_target() == tid
    assert seen_at is not None and 7.0 < seen_at <= 7.5
    (tr,) = [t for t in v2.map.tracks() if t.track_id == tid]
    assert tr.hits == 13  # the 10 of the cut (re-sent) and the 3 at 7 s (live)
    # Never seen again: never sent.
    pair = assigners()
    assert fly(pair, until_s=8.0, held=True) is None
    assert pair[0].resync["observations"] == 0


def resync_of(v1: SwarmAssigner, frames: int = 5, ne: tuple[float, float] = TARGET) -> PeerTargets:
    for k in range(frames):
        v1.note_frame(k * 100 * MS, (0.0, 0.0), [fix(k * 100 * MS, ne)], lambda ne, h=None: False)
    v1.take_outbox()  # the live sends lost (the cut)
    obs = v1.resync_observations()
    assert obs
    return PeerTargets(frames * 100 * MS, 1, tuple(obs))


def test_a_resent_observation_counts_once_hits_and_covariance_unchanged_on_a_second_receipt() -> None:
    v1, v2 = assigners()
    msg = resync_of(v1)
    v2.peer_input(msg)
    (once,) = v2.map.tracks()
    assert once.confirmed and once.hits == len(msg.observations) == 5
    v2.peer_input(msg)
    v2.peer_input(msg)
    (twice,) = v2.map.tracks()
    assert twice == once  # hits, covariance, position, confirmation: all as after the first receipt
    assert v2.map.drops["duplicate"] == 2 * len(msg.observations)
    # A peer that had every observation live: a resync changes nothing in its map either.
    v1b, v3 = assigners()
    for k in range(5):
        v1b.note_frame(k * 100 * MS, (0.0, 0.0), [fix(k * 100 * MS)], lambda ne, h=None: False)
        for x in v1b.take_outbox():
            assert isinstance(x, PeerTargets)
            v3.peer_input(x)
    before = v3.map.tracks()
    v3.peer_input(PeerTargets(S, 1, tuple(v1b.resync_observations())))
    assert v3.map.tracks() == before and before[0].hits == 5


def test_bad_resent_reports_are_dropped_and_counted_never_raised() -> None:
    v1, v2 = assigners()
    good = resync_of(v1).observations
    o = good[0]
    nan = (math.nan, 1.0, -0.5)
    bad = [
        PeerTargets(S, 1, (GeoObservation(o.t_ns, 1, 900, nan, o.cov_m2, 0.9, o.track_id),)),
        PeerTargets(S, 1, (GeoObservation(o.t_ns, 1, 901, o.pos_ned_m, o.cov_m2, math.inf, o.track_id),)),
        PeerTargets(S, 1, (GeoObservation(o.t_ns, 1, -1, o.pos_ned_m, o.cov_m2, 0.9, o.track_id),)),
        PeerTargets(S, 1, (GeoObservation(o.t_ns, 7, 902, o.pos_ned_m, o.cov_m2, 0.9, o.track_id),)),
        PeerTargets(S, 7, (GeoObservation(o.t_ns, 7, 903, o.pos_ned_m, o.cov_m2, 0.9, o.track_id),)),
        PeerTargets(S, 2, good),  # this vehicle's own id as the sender
    ]
    for x in bad:
        v2.peer_input(x)
    assert v2.map.tracks() == ()
    drops = v2.all_drops()
    assert drops["bad_value"] == 3 and drops["observer_mismatch"] == 1
    assert drops["unknown_sender"] == 1 and drops["own_id"] == 1
    # A track id this map never had (the sender's own name for the target) is no error: the id rule.
    v2.peer_input(PeerTargets(S, 1, good))
    (tr,) = v2.map.tracks()
    assert tr.confirmed and tr.track_id == good[0].track_id


def test_a_resent_fix_older_than_the_refuting_frame_does_not_bring_a_track_back() -> None:
    """Vehicle 2 saw a decoy, then looked at it max_misses times: refuted. Vehicle 1's re-sent old fixes of
    it arrive after the heal: still refuted (and out of vehicle 1's resync while vehicle 1 refutes it);
    a fix newer than the refuting frame brings it back."""
    v1, v2 = assigners()
    msg = resync_of(v1)
    v2.peer_input(PeerTargets(S, 1, msg.observations[:3]))
    (tr,) = v2.map.tracks()
    misses = SwarmAssignerParams().max_misses
    for k in range(misses):
        v2.note_frame(2 * S + k * 100 * MS, (0.0, 0.0), [], lambda ne, h=None: True)
    assert tr.track_id in v2.refuted
    v2.peer_input(PeerTargets(3 * S, 1, msg.observations[3:]))
    assert tr.track_id in v2.refuted and v2.map.tracks()[0].hits == 5
    v2.note_frame(4 * S, (0.0, 0.0), [fix(4 * S)], lambda ne, h=None: True)
    assert tr.track_id not in v2.refuted
    # The refuter does not re-send what it refutes.
    for k in range(misses):
        v1.note_frame(5 * S + k * 100 * MS, (0.0, 0.0), [], lambda ne, h=None: True)
    assert v1.resync_observations() == []


def test_a_large_resync_is_split_within_the_codecs_limit_and_its_bytes_are_30_plus_56_each() -> None:
    """20 confirmed targets x 5 observations: two messages of at most 64, each encodable."""
    v1, v2 = assigners()
    for k in range(5):
        t = k * 100 * MS
        v1.note_frame(t, (0.0, 0.0), [fix(t, (5.0 * i, 0.0)) for i in range(20)], lambda ne, h=None: False)
    v1.take_outbox()
    v1._resync_ns = [S]  # due now (a peer heard again)
    v1.assignment(S, (0.0, 0.0))
    sent = [x for x in v1.take_outbox() if isinstance(x, PeerTargets)]
    assert MAX_OBSERVATIONS_PER_MESSAGE == MAX_TARGET_OBSERVATIONS
    assert [len(x.observations) for x in sent] == [64, 36]
    assert v1.resync == {"resyncs": 1, "messages": 2, "observations": 100}
    sizes = [len(encode("targets", 1, S, 1, TargetReports(x.observations))) for x in sent]
    assert sizes == [30 + 56 * 64, 30 + 56 * 36]
    for x in sent:
        v2.peer_input(x)
    assert len([t for t in v2.map.tracks() if t.confirmed]) == 20


def test_the_resync_is_due_on_a_peer_heard_again_after_silence_not_on_every_message() -> None:
    v1, _ = assigners(SwarmAssignerParams(resync_repeat_s=0.0))
    resync_of(v1)
    for k in range(10):  # heard first with a confirmed target here (a late joiner), then every 0.2 s
        t = S + k * 200 * MS
        v1.heard(2, t)
        v1.assignment(t, (0.0, 0.0))
    assert v1.resync == {"resyncs": 1, "messages": 1, "observations": 5}  # all it kept
    v1.note_frame(
        2900 * MS, (0.0, 0.0), [fix(2900 * MS)], lambda ne, h=None: False
    )  # the peer silent since 2.8 s
    (tr,) = v1.map.tracks()
    v1.serviced(2950 * MS, tr.track_id)  # serviced: re-sent (held back while it was flown to)
    v1.heard(2, 5 * S)  # 2.2 s unheard
    v1.assignment(5 * S, (0.0, 0.0))
    # Only what it made since resync_after_s before the silence (1.8 s): the fix at 2.9 s.
    assert v1.resync == {"resyncs": 2, "messages": 2, "observations": 6}
    v1.heard(2, 5 * S)  # the same time again (a peer track's last broadcast, handed in every tick)
    v1.assignment(6 * S, (0.0, 0.0))
    assert v1.resync["resyncs"] == 2
    # A peer first heard while this map holds no confirmed target: nothing to send, none due.
    v3, _ = assigners()
    v3.heard(2, S)
    v3.assignment(S, (0.0, 0.0))
    assert v3.resync["resyncs"] == 0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("resync_kept_per_track", 0),
        ("resync_after_s", math.nan),
        ("resync_repeat_s", -1.0),
        ("refresh_s", math.inf),
        ("refresh_s", -1.0),
        ("refresh_per_track", 0),
    ],
)
def test_bad_resync_params_are_refused_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"SwarmAssignerParams.{field}"):
        SwarmAssignerParams(**{field: value})  # type: ignore[arg-type]
