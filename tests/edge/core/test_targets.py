"""The target map: one track a target however many vehicles see it, confirmation and the death of false
positives, a moving target followed, the same track ids on two daemons fed the same observations in
different orders, and bad observations dropped and counted."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from edge.core.estimation.targets import TargetMap, TargetMapParams, observation_id
from edge.core.types import Cov3, GeoObservation

S = 1_000_000_000
SIGMA = 0.5
COV: Cov3 = ((SIGMA**2, 0.0, 0.0), (0.0, SIGMA**2, 0.0), (0.0, 0.0, 0.04))
TARGETS = {"a": (10.0, 0.0), "b": (30.0, 12.0), "c": (-15.0, 25.0)}


def observations(seed: int, frames: int = 20, observers: tuple[int, ...] = (1, 2, 3)) -> list[GeoObservation]:
    """Every observer sees every target at 5 Hz with 0.5 m noise, each at its own seq."""
    rng = np.random.default_rng(seed)
    out = []
    seq = dict.fromkeys(observers, 0)
    for f in range(frames):
        for v in observers:
            t = f * S // 5 + v * 1000
            for n, e in TARGETS.values():
                seq[v] += 1
                pos = (n + rng.normal(0, SIGMA), e + rng.normal(0, SIGMA), 0.0)
                out.append(GeoObservation(t, v, seq[v], pos, COV, 0.9))
    return out


def test_one_confirmed_track_a_target_seen_by_three_vehicles() -> None:
    m = TargetMap(TargetMapParams(confirm_hits=3), 1, (1, 2, 3))
    for o in observations(1):
        m.update([o])
    tracks = m.confirmed()
    assert len(tracks) == 3 and all(t.observers == {1, 2, 3} for t in tracks)
    for t in tracks:
        truth = min(TARGETS.values(), key=lambda p: math.dist(p, t.pos_ned_m[:2]))
        assert math.dist(truth, t.pos_ned_m[:2]) < 0.3


def test_two_daemons_fed_the_same_observations_in_different_orders_give_the_same_ids() -> None:
    obs = observations(2, frames=10)
    rng = np.random.default_rng(5)
    a, b = TargetMap(TargetMapParams(), 1, (1, 2, 3)), TargetMap(TargetMapParams(), 2, (1, 2, 3))
    for o in obs:
        a.update([o])
    # Daemon 2 hears its own at once and the others late, shuffled within each second.
    late = [o for o in obs if o.observer_id != 2]
    order = [o for o in obs if o.observer_id == 2]
    chunks = [late[k : k + 30] for k in range(0, len(late), 30)]
    for c in chunks:
        rng.shuffle(c)
        order += c
    for o in order:
        b.update([o])
    ids_a = sorted(t.track_id for t in a.confirmed())
    ids_b = sorted(t.track_id for t in b.confirmed())
    assert len(ids_a) == 3 and ids_a == ids_b
    # Each id names the target's first observation in the swarm's order (observer 1, seq 1..3).
    assert ids_a == [observation_id(1, s) for s in (1, 2, 3)]


def test_an_observer_s_track_id_reaches_a_daemon_that_missed_its_first_observations() -> None:
    obs = observations(3, frames=10, observers=(1, 2))
    a = TargetMap(TargetMapParams(), 1, (1, 2))
    sent = []
    for o in obs:
        if o.observer_id == 1:
            (tid,) = a.update([o])
            sent.append(GeoObservation(o.t_ns, 1, o.seq, o.pos_ned_m, o.cov_m2, o.confidence, tid or 0))
        else:
            a.update([o])
    b = TargetMap(TargetMapParams(), 2, (1, 2))
    for o in [o for o in obs if o.observer_id == 2] + sent[6:]:  # vehicle 1's first frames were lost
        b.update([o])
    assert sorted(t.track_id for t in a.confirmed()) == sorted(t.track_id for t in b.confirmed())


def test_a_false_positive_seen_on_two_frames_never_confirms_and_dies_out() -> None:
    m = TargetMap(TargetMapParams(confirm_hits=3, tentative_timeout_s=2.0), 1, (1, 2))
    decoy = (50.0, 50.0, 0.0)
    m.update([GeoObservation(0, 2, 1, decoy, COV)])
    m.update([GeoObservation(S // 5, 2, 2, decoy, COV)])
    assert [t.confirmed for t in m.tracks()] == [False]
    m.prune(3 * S)
    assert m.tracks() == ()


def test_a_walking_target_is_followed_by_the_constant_velocity_filter() -> None:
    """On 20 seeds: one track each, the velocity within 0.35 m/s (median within 0.2) of a 1.2 m/s walker
    and the position within 0.5 m (the white acceleration is set for walkers that turn back, so the
    velocity of a straight walker is noisier than a stiffer filter's)."""
    vel_err, pos_err = [], []
    truth = (1.2 * math.cos(0.5), 1.2 * math.sin(0.5))
    for seed in range(20):
        m = TargetMap(TargetMapParams(), 1, (1,))
        rng = np.random.default_rng(seed)
        for k in range(60):  # 12 s at 5 Hz, 1.2 m/s north-east
            t = k * S // 5
            n, e = truth[0] * 0.2 * k, truth[1] * 0.2 * k
            pos = (n + rng.normal(0, 0.3), e + rng.normal(0, 0.3), 0.0)
            m.update([GeoObservation(t, 1, k + 1, pos, ((0.09, 0, 0), (0, 0.09, 0), (0, 0, 0.01)))])
        (tr,) = m.tracks()
        vel_err.append(max(abs(tr.vel_ne_mps[0] - truth[0]), abs(tr.vel_ne_mps[1] - truth[1])))
        pos_err.append(math.dist(tr.pos_ned_m[:2], (n, e)))
    assert max(vel_err) < 0.35 and float(np.median(vel_err)) < 0.2
    assert max(pos_err) < 0.5


def test_a_serviced_target_stays_and_absorbs_its_observations() -> None:
    m = TargetMap(TargetMapParams(), 1, (1, 2, 3))
    obs = observations(6, frames=6)
    for o in obs[:30]:
        m.update([o])
    first = m.confirmed()[0].track_id
    assert m.mark_serviced(first)
    for o in obs[30:]:
        m.update([o])
    assert first not in {t.track_id for t in m.confirmed()} and len(m.confirmed()) == 2
    assert m.track(first) is not None and m.track(first).serviced  # type: ignore[union-attr]


def test_a_target_serviced_under_an_id_this_map_renamed_is_serviced_here() -> None:
    """A peer's track takes this daemon's smaller id when this daemon's own observation joins it; the peer,
    cut off, services it under its old id: marking that id services the renamed track."""
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    tight: Cov3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.01))
    for k in range(3):
        (peer_id,) = m.update([GeoObservation(k * S // 5, 2, k + 1, (5.0, 4.0, -0.5), tight, 0.9)])
    assert peer_id == observation_id(2, 1)
    (own_id,) = m.update([GeoObservation(S, 1, 7, (5.0, 4.0, -0.5), tight, 0.9)])
    assert own_id == observation_id(1, 7) < peer_id and m.track(peer_id) is None
    assert m.mark_serviced(peer_id)
    assert m.confirmed() == () and m.track(own_id).serviced  # type: ignore[union-attr]


def test_a_long_unseen_track_stops_coasting_and_does_not_swallow_a_far_new_target() -> None:
    """A serviced target at (5, 4), then 25 s later a new one 42 m away: a new track, the old one kept."""
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    tight: Cov3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.01))
    for k in range(10):
        m.update([GeoObservation(k * S // 10, 1, k + 1, (5.0, 4.0, -0.5), tight, 0.9)])
    old = m.confirmed()[0].track_id
    m.mark_serviced(old)
    ids = {
        m.update([GeoObservation(25 * S + k * S // 10, 1, 20 + k, (47.0, 3.0, -0.5), tight, 0.9)])[0]
        for k in range(10)
    }
    assert old not in ids and len(ids) == 1
    kept = m.track(old)
    assert kept is not None and kept.serviced and math.dist(kept.pos_ned_m[:2], (5.0, 4.0)) < 0.1


@pytest.mark.parametrize(
    ("obs", "reason"),
    [
        (GeoObservation(1, 2, 1, (math.nan, 0.0, 0.0), COV), "bad_value"),
        (GeoObservation(1, 2, 1, (0.0, 0.0, 0.0), ((math.inf, 0, 0), (0, 1, 0), (0, 0, 1))), "bad_value"),
        (GeoObservation(1, 2, 1, (0.0, 0.0, 0.0), ((1, 2, 0), (2, 1, 0), (0, 0, 1))), "bad_value"),
        (GeoObservation(1, 2, 1, (0.0, 0.0, 0.0), COV, confidence=1.5), "bad_value"),
        (GeoObservation(1, 9, 1, (0.0, 0.0, 0.0), COV), "unknown_observer"),
    ],
)
def test_bad_observations_are_dropped_and_counted_never_raised(obs: GeoObservation, reason: str) -> None:
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    assert m.update([obs]) == [None]
    assert m.drops[reason] == 1 and m.tracks() == ()


def test_the_same_observation_twice_is_fused_once() -> None:
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    o = GeoObservation(1, 2, 1, (0.0, 0.0, 0.0), COV)
    m.update([o])
    assert m.update([o]) == [None] and m.drops["duplicate"] == 1 and m.tracks()[0].hits == 1


def test_a_still_target_unseen_for_seconds_is_not_merged_with_one_10_m_away() -> None:
    """A target watched for 3 s, then unseen; 5.5 s later a peer reports a target 10 m away with the
    first one's track id (its own map had merged them). The coasting track's gate must not have grown to
    take it: two tracks, the first still where it was, standing still (with a 5 s coast its sigma reached
    4 m, the two merged and the survivor got a velocity of 3.5 m/s)."""
    cov: Cov3 = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.01))
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    rng = np.random.default_rng(1)
    for k in range(30):
        m.update([GeoObservation(k * S // 10, 1, k + 1, (rng.normal(0, 0.2), rng.normal(0, 0.2), -0.5), cov)])
    first = observation_id(1, 1)
    for k in range(5):
        pos = (10 + rng.normal(0, 0.2), rng.normal(0, 0.2), -0.5)
        m.update([GeoObservation(int(8.5 * S) + k * S // 10, 2, k + 1, pos, cov, track_id=first)])
    a, b = m.tracks()
    assert a.track_id == first and math.dist(a.pos_ned_m[:2], (0.0, 0.0)) < 0.3
    assert math.hypot(*a.vel_ne_mps) < 0.2 and a.hits == 30
    assert math.dist(b.pos_ned_m[:2], (10.0, 0.0)) < 0.5 and b.hits == 5


WALK_COV: Cov3 = ((0.09, 0.0, 0.0), (0.0, 0.09, 0.0), (0.0, 0.0, 0.01))


def _walk(
    m: TargetMap,
    rng: np.random.Generator,
    seq: dict[int, int],
    t0: float,
    t1: float,
    observers: tuple[int, ...],
    at: Callable[[float], tuple[float, float]],
) -> None:
    """Every observer sees the target at 5 Hz from t0 to t1 with 0.3 m of noise (the bench's fixes)."""
    for k in range(round((t1 - t0) * 5)):
        t = t0 + k / 5
        for v in observers:
            seq[v] += 1
            n, e = at(t)
            pos = (n + rng.normal(0, 0.3), e + rng.normal(0, 0.3), -0.5)
            m.update([GeoObservation(round(t * S) + v * 1000, v, seq[v], pos, WALK_COV, 0.9)])


@pytest.mark.parametrize("speed", [1.0, 1.2, 1.5])
def test_a_serviced_walker_seen_again_after_it_walked_on_is_no_new_target(speed: float) -> None:
    """The walker of hil.bench.swarm_mission's decoy flight (seed 2): tracked by two vehicles, serviced,
    unseen for 4 s in which it turned back (its track coasts on the old velocity for max_coast_s, then
    stops), then seen again 3.3-5 m from where its track stopped: those fixes start a new track, and it
    must merge into the serviced one (before: a second confirmed track, serviced again under a new id).
    On 10 seeds."""
    for seed in range(10):
        m = TargetMap(TargetMapParams(), 1, (1, 2))
        rng = np.random.default_rng(seed)
        seq = {1: 0, 2: 0}

        def at(t: float) -> tuple[float, float]:  # turns back at 5 s, unseen
            return (30.0, 4.0 + speed * (t if t < 5.0 else 10.0 - t))

        _walk(m, rng, seq, 0.0, 4.0, (1, 2), at)
        (first,) = m.confirmed()
        assert m.mark_serviced(first.track_id)
        _walk(m, rng, seq, 8.0, 11.0, (2,), at)
        assert m.confirmed() == (), (speed, seed, m.tracks())
        kept = m.track(first.track_id)
        assert kept is not None and kept.serviced and math.dist(kept.pos_ned_m[:2], at(11.0)) < 1.0


def test_a_still_target_and_a_walker_beside_serviced_ones_stay_targets() -> None:
    """Only a moving track joins a serviced moving one: a still target first seen 7 m from where a
    serviced walker's track stopped, and a walker passing 4 m from that serviced still target, are new
    targets. (Closer, the still track's gate, grown over max_coast_s, takes the walker.)"""
    for seed in range(10):
        m = TargetMap(TargetMapParams(), 1, (1, 2))
        rng = np.random.default_rng(seed)
        seq = {1: 0, 2: 0}
        _walk(m, rng, seq, 0.0, 4.0, (1, 2), lambda t: (30.0, 4.0 + 1.2 * t))
        (walker,) = m.confirmed()
        m.mark_serviced(walker.track_id)
        _walk(m, rng, seq, 6.0, 9.0, (2,), lambda t: (37.0, 11.5))
        (still,) = m.confirmed()
        assert math.dist(still.pos_ned_m[:2], (37.0, 11.5)) < 0.5
        m.mark_serviced(still.track_id)
        _walk(m, rng, seq, 10.0, 14.0, (1,), lambda t: (41.0, 6.0 + 1.2 * (t - 10.0)))
        assert len(m.confirmed()) == 1, (seed, m.tracks())


@pytest.mark.parametrize("name", ["serviced_merge_m", "serviced_walk_s", "walk_min_speed_mps"])
@pytest.mark.parametrize("value", [-0.5, math.nan, math.inf])
def test_bad_serviced_merge_parameters_are_refused_naming_them(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"TargetMapParams.{name} must be a finite number >= 0"):
        TargetMapParams(**{name: value})  # type: ignore[arg-type]
