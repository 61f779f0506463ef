"""Peer tracks: broadcasts (delay-compensated), UWB ranges (NLOS gate), `uav` detections (association),
ageing and dropping, and every bad input answered with a verdict, never an exception."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.core.estimation.common import EstimationError, Verdict
from edge.core.estimation.peers import OwnPose, PeerSource, PeerTrack, PeerTracker, PeerTrackerParams
from edge.core.types import Cov3, PeerRange, PeerState, TargetObservation, Vec3, VisionFrame

NS = 1_000_000_000
MS = 1_000_000
OWN_ID = 1


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def state(
    t_ns: int,
    pos: Vec3,
    vel: Vec3 = (0.0, 0.0, 0.0),
    *,
    peer: int = 2,
    sigma_m: float = 0.05,
    received_t_ns: int | None = None,
    healthy: bool = True,
) -> PeerState:
    return PeerState(
        t_ns, t_ns if received_t_ns is None else received_t_ns, t_ns, peer, pos, vel, cov(sigma_m),
        cov(0.05), 0.0, "mission", healthy,
    )  # fmt: skip


def own(t_ns: int, pos: Vec3 = (0.0, 0.0, -3.0), yaw_rad: float = 0.0) -> OwnPose:
    return OwnPose(t_ns, pos, (0.0, 0.0, 0.0), cov(0.03), (0.0, 0.0, yaw_rad), t_ns)


def tracker(**changes: Any) -> PeerTracker:
    return PeerTracker(dataclasses.replace(PeerTrackerParams(), **changes), OWN_ID, (1, 2, 3))


def var_along(track: PeerTrack, u: Vec3) -> float:
    P = np.array(track.pos_cov_m2)
    v = np.array(u) / np.linalg.norm(u)
    return float(v @ P @ v)


def settled(t: PeerTracker, pos: Vec3 = (10.0, 0.0, -3.0), seconds: float = 3.0, peer: int = 2) -> int:
    """A hovering peer broadcast at 10 Hz for a while; returns the time reached."""
    t_ns = 0
    for k in range(round(seconds * 10) + 1):
        t_ns = k * 100 * MS
        t.update_state(state(t_ns, pos, peer=peer))
        t.predict_to(t_ns)
    return t_ns


# ----------------------------------------------------------------------------- broadcasts
def test_a_broadcast_starts_a_track_predicted_from_its_stamp_to_the_state_time() -> None:
    t = tracker()
    t.predict_to(1_100 * MS)
    # Measured at 1.0 s, handed over at 1.1 s: the track is where the peer is at 1.1 s.
    assert t.update_state(
        state(1_000 * MS, (10.0, 0.0, -3.0), (2.0, 0.0, 0.0), received_t_ns=1_100 * MS)
    ) is (Verdict.INITIALISED)
    tr = t.track(2)
    assert tr is not None and tr.t_ns == 1_100 * MS
    assert tr.pos_ned_m == pytest.approx((10.2, 0.0, -3.0))
    # ...and less sure of it than of the broadcast alone (0.1 s of unknown acceleration and velocity).
    assert tr.pos_cov_m2[0][0] > 0.05**2 + 0.02**2


def test_a_moving_peer_broadcast_late_is_tracked_where_it_is_now() -> None:
    t = tracker()
    latency = 150 * MS
    for k in range(50):
        t_meas = k * 100 * MS
        truth = (2.0 * t_meas / NS, 0.0, -3.0)
        t.predict_to(t_meas + latency)
        t.update_state(state(t_meas, truth, (2.0, 0.0, 0.0), received_t_ns=t_meas + latency))
    tr = t.track(2)
    assert tr is not None
    now_s = tr.t_ns / NS
    assert tr.pos_ned_m[0] == pytest.approx(2.0 * now_s, abs=0.02)  # not 0.3 m behind


def _nees_of_correlated_broadcasts(correlation_s: float, seed: int) -> float:
    """Mean NEES (3 dof) of a track of a hovering peer whose broadcasts err by a Gauss-Markov process of
    1.4 s (what the bench's fused estimates do) and report that error's sigma, 0.05 m, truthfully."""
    rng = np.random.default_rng(seed)
    t = tracker(broadcast_error_correlation_s=correlation_s)
    truth = np.array([10.0, 0.0, -3.0])
    a = math.exp(-0.1 / 1.4)
    err = rng.normal(0.0, 0.05, 3)
    nees = []
    for k in range(600):
        t_ns = k * 100 * MS
        err = a * err + math.sqrt(1 - a * a) * rng.normal(0.0, 0.05, 3)
        t.update_state(state(t_ns, tuple(truth + err), sigma_m=0.05))
        t.predict_to(t_ns)
        track = t.tracks()[0]
        if k >= 50:
            e = np.array(track.pos_ned_m) - truth
            nees.append(float(e @ np.linalg.solve(np.array(track.pos_cov_m2), e)))
    return float(np.mean(nees))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_broadcasts_of_one_slowly_wandering_error_are_not_averaged_as_independent(seed: int) -> None:
    # Taken as independent, ten broadcasts a second shrink the track's covariance far below the error they
    # share (the bench's peer_localization: NEES 5.4 in 2-D); counted as one a correlation time, honest.
    assert _nees_of_correlated_broadcasts(0.0, seed) > 6.0
    assert 1.5 < _nees_of_correlated_broadcasts(1.0, seed) < 4.5


def test_a_broadcast_far_off_the_track_is_refused_until_it_lasts() -> None:
    t = tracker()
    t_ns = settled(t)
    verdicts = []
    for _ in range(6):
        t_ns += 100 * MS
        verdicts.append(t.update_state(state(t_ns, (20.0, 0.0, -3.0))))
    assert verdicts[:4] == [Verdict.GATE] * 4
    assert verdicts[4] is Verdict.REANCHORED
    assert verdicts[5] is Verdict.ACCEPTED
    tr = t.track(2)
    assert tr is not None and tr.pos_ned_m[0] == pytest.approx(20.0, abs=0.1)


def test_an_unhealthy_peer_is_believed_less() -> None:
    # The white-error model (broadcast_error_tau_s 0): a jump is believed at once, by the healthy peer's.
    sure, unsure = tracker(broadcast_error_tau_s=0.0), tracker(broadcast_error_tau_s=0.0)
    settled(sure)
    settled(unsure)
    sure.update_state(state(3_100 * MS, (10.3, 0.0, -3.0)))
    unsure.update_state(state(3_100 * MS, (10.3, 0.0, -3.0), healthy=False))
    a, b = sure.track(2), unsure.track(2)
    assert a is not None and b is not None
    assert b.pos_ned_m[0] - 10.0 < 0.1 * (a.pos_ned_m[0] - 10.0)


# ----------------------------------------------------------------------------- ranges
def test_a_range_shrinks_the_uncertainty_along_the_line_only() -> None:
    t = tracker()
    t_ns = settled(t, seconds=0.0)
    before = t.track(2)
    assert before is not None
    assert t.update_range(PeerRange(t_ns, 2, 10.0), own(t_ns)) is Verdict.ACCEPTED
    after = t.track(2)
    assert after is not None
    assert var_along(after, (1.0, 0.0, 0.0)) < 0.9 * var_along(before, (1.0, 0.0, 0.0))
    assert var_along(after, (0.0, 1.0, 0.0)) == pytest.approx(var_along(before, (0.0, 1.0, 0.0)), rel=1e-6)


def test_a_range_moves_the_track_along_the_line_to_the_measured_distance() -> None:
    t = tracker()
    t_ns = settled(t)
    for k in range(1, 50):
        t.update_range(PeerRange(t_ns + k * 100 * MS, 2, 10.3), own(t_ns + k * 100 * MS))
    tr = t.track(2)
    assert tr is not None
    # The 0.3 m is split between the track and the pair's bias, both pulled towards the range.
    assert tr.pos_ned_m[0] + tr.range_bias_m == pytest.approx(10.3, abs=0.01)
    assert 10.05 < tr.pos_ned_m[0] < 10.3
    assert abs(tr.pos_ned_m[1]) < 1e-6 and abs(tr.pos_ned_m[2] + 3.0) < 1e-6


@pytest.mark.parametrize("excess_m", [0.5, 1.0, 1.5])
def test_a_non_line_of_sight_range_reads_long_and_is_gated(excess_m: float) -> None:
    t = tracker()
    t_ns = settled(t)
    for k in range(1, 20):  # a converged track
        t.update_range(PeerRange(t_ns + k * 100 * MS, 2, 10.0), own(t_ns + k * 100 * MS))
    t_ns += 20 * 100 * MS
    assert t.update_range(PeerRange(t_ns, 2, 10.0 + excess_m), own(t_ns)) is Verdict.GATE
    assert t.count(PeerSource.RANGE, Verdict.GATE) == 1
    tr = t.track(2)
    assert tr is not None and tr.pos_ned_m[0] == pytest.approx(10.0, abs=0.02)


def test_a_peer_heard_only_by_range_keeps_its_track_its_distance_and_grows_across() -> None:
    t = tracker(drop_after_s=2.0)
    t_ns = settled(t)
    start = t.track(2)
    assert start is not None
    for k in range(1, 101):  # 10 s of ranges, no broadcast
        tk = t_ns + k * 100 * MS
        assert t.update_range(PeerRange(tk, 2, 10.0), own(tk)) is Verdict.ACCEPTED
        t.predict_to(tk)
        if k == 20:
            # Along the line the position is as sure as the pair's bias lets it be (ranges measure their
            # sum) while it is known across to a fraction of the distance.
            early = t.track(2)
            assert early is not None and var_along(early, (1.0, 0.0, 0.0)) < 0.1**2
    tr = t.track(2)
    assert tr is not None  # kept: ranges are inputs
    assert math.dist(tr.pos_ned_m, (0.0, 0.0, -3.0)) + tr.range_bias_m == pytest.approx(10.0, abs=0.05)
    across = var_along(tr, (0.0, 1.0, 0.0))
    assert across > 100 * var_along(start, (0.0, 1.0, 0.0))
    # Once it is metres across, a range pins it less along: the peer lies on an arc of the range's radius
    # (the update's second-order term), metres from the straight line a first-order update assumes.
    # Measured: along 0.007 / 0.28 / 2.55 m^2 at 2 / 6 / 10 s, across 0.68 / 18 / 84 m^2.
    assert 0.1**2 < var_along(tr, (1.0, 0.0, 0.0)) < across / 20


def test_ranges_and_detections_cannot_start_a_track() -> None:
    t = tracker()
    assert t.update_range(PeerRange(0, 2, 10.0), own(0)) is Verdict.NOT_INITIALISED
    frame = VisionFrame(0, 1, True, "ok", "", (), (TargetObservation(1, "uav", 0.9, 0.0, 0.0, 10.0, 1.0),))
    assert t.update_vision(frame, own(1)) == [Verdict.NOT_INITIALISED]
    assert t.tracks() == ()


def test_a_range_without_an_own_position_waits() -> None:
    t = tracker()
    t_ns = settled(t)
    assert t.update_range(PeerRange(t_ns, 2, 10.0), None) is Verdict.NOT_INITIALISED


# ----------------------------------------------------------------------------- vision
def obs(
    t_ns: int, bearing_deg: float, range_m: float | None = 10.0, elevation_deg: float = 0.0
) -> TargetObservation:
    sigma = None if range_m is None else 0.1 * range_m
    return TargetObservation(
        t_ns, "uav", 0.9, math.radians(bearing_deg), math.radians(elevation_deg), range_m, sigma
    )


def frame(t_ns: int, *observations: TargetObservation) -> VisionFrame:
    return VisionFrame(t_ns, t_ns, True, "ok", "", (), observations)


def two_peers() -> tuple[PeerTracker, int]:
    t = tracker()
    t_ns = 0
    for k in range(31):
        t_ns = k * 100 * MS
        t.update_state(state(t_ns, (10.0, 0.0, -3.0), peer=2, sigma_m=0.5))
        t.update_state(state(t_ns, (0.0, 10.0, -3.0), peer=3, sigma_m=0.5))
        t.predict_to(t_ns)
    return t, t_ns


def test_each_detection_goes_to_the_track_it_is_nearest_to() -> None:
    t, t_ns = two_peers()
    t_ns += 10 * MS
    # Own vehicle at the origin facing north: peer 2 straight ahead 10.2 m, peer 3 at 90 deg right.
    verdicts = t.update_vision(frame(t_ns, obs(t_ns, 90.0, 10.0), obs(t_ns, 1.0, 10.2)), own(t_ns))
    assert verdicts == [Verdict.ACCEPTED, Verdict.ACCEPTED]
    p2, p3 = t.track(2), t.track(3)
    assert p2 is not None and p3 is not None
    assert p2.last_vision_t_ns == t_ns and p3.last_vision_t_ns == t_ns
    assert p2.pos_ned_m[1] > 0.01  # pulled towards the 1 degree bearing
    assert p2.pos_ned_m[0] > 10.0


def test_a_detection_far_from_every_track_is_gated_and_two_never_take_one_track() -> None:
    t, t_ns = two_peers()
    t_ns += 10 * MS
    verdicts = t.update_vision(
        frame(t_ns, obs(t_ns, 0.0, 10.0), obs(t_ns, 0.5, 10.0), obs(t_ns, 180.0)), own(t_ns)
    )
    assert sorted(v.value for v in verdicts) == ["accepted", "gate", "gate"]


def test_a_detection_without_a_range_moves_the_track_across_the_ray_only() -> None:
    t, t_ns = two_peers()
    t_ns += 10 * MS
    before = t.track(2)
    assert t.update_vision(frame(t_ns, obs(t_ns, 2.0, None)), own(t_ns)) == [Verdict.ACCEPTED]
    after = t.track(2)
    assert before is not None and after is not None
    assert after.pos_ned_m[1] > before.pos_ned_m[1] + 0.05
    assert after.pos_ned_m[0] == pytest.approx(before.pos_ned_m[0], abs=0.05)


def test_with_the_size_range_off_a_detection_moves_the_track_across_the_ray_only() -> None:
    """`vision_size_range = False`: a box whose size says 9 m (the peer is 10 m away) does not pull the
    track nearer; its bearing still pulls it across the ray, as a bearing-only detection does."""
    along: dict[bool, float] = {}
    for use_size in (True, False):
        t = tracker(vision_size_range=use_size)
        t_ns = 0
        for k in range(31):
            t_ns = k * 100 * MS
            t.update_state(state(t_ns, (10.0, 0.0, -3.0), peer=2, sigma_m=0.5))
            t.predict_to(t_ns)
        t_ns += 10 * MS
        before = t.track(2)
        assert t.update_vision(frame(t_ns, obs(t_ns, 2.0, 9.0)), own(t_ns)) == [Verdict.ACCEPTED]
        after = t.track(2)
        assert before is not None and after is not None
        assert after.pos_ned_m[1] > before.pos_ned_m[1] + 0.05
        along[use_size] = after.pos_ned_m[0] - before.pos_ned_m[0]
    assert along[True] < -0.01 and abs(along[False]) < abs(along[True]) / 4, along
    # Bad inputs are refused the same with the size range off: a NaN bearing, an infinite range.
    t = tracker(vision_size_range=False)
    settled(t)
    t_ns = 3 * NS + 10 * MS
    bad = (
        TargetObservation(t_ns, "uav", 0.9, NAN, 0.0, None, None),
        TargetObservation(t_ns, "uav", 0.9, 0.0, 0.0, math.inf, 1.0),
    )
    assert t.update_vision(frame(t_ns, *bad), own(t_ns)) == [Verdict.INVALID, Verdict.INVALID]
    assert t.count(PeerSource.VISION, Verdict.INVALID) == 2


def test_a_detection_is_rotated_with_the_own_attitude() -> None:
    t, t_ns = two_peers()
    t_ns += 10 * MS
    # Facing east (yaw 90 deg), peer 3 (north-east... at (0, 10)) is straight ahead.
    assert t.update_vision(frame(t_ns, obs(t_ns, 0.0, 10.0)), own(t_ns, yaw_rad=math.pi / 2)) == [
        Verdict.ACCEPTED
    ]
    p3 = t.track(3)
    assert p3 is not None and p3.last_vision_t_ns == t_ns


def test_other_classes_weak_detections_repeated_and_unhealthy_frames_are_not_used() -> None:
    t, t_ns = two_peers()
    pad = TargetObservation(t_ns, "landing_pad", 0.9, 0.0, 0.0, 10.0, 1.0)
    weak = TargetObservation(t_ns, "uav", 0.2, 0.0, 0.0, 10.0, 1.0)
    assert t.update_vision(frame(t_ns, pad, weak), own(t_ns)) == []
    f = frame(t_ns + MS, obs(t_ns + MS, 0.0))
    assert len(t.update_vision(f, own(t_ns + MS))) == 1
    assert t.update_vision(f, own(t_ns + MS)) == []  # the same frame again
    sick = VisionFrame(
        t_ns + 2 * MS, t_ns + 2 * MS, False, "camera_stalled", "", (), (obs(t_ns + 2 * MS, 0.0),)
    )
    assert t.update_vision(sick, own(t_ns + 2 * MS)) == []


def test_a_detection_without_a_recent_attitude_is_refused() -> None:
    t, t_ns = two_peers()
    stale = dataclasses.replace(own(t_ns), attitude_t_ns=t_ns - NS)
    assert t.update_vision(frame(t_ns, obs(t_ns, 0.0)), stale) == [Verdict.NO_ATTITUDE]
    assert t.update_vision(
        frame(t_ns + 1, obs(t_ns + 1, 0.0)), dataclasses.replace(own(t_ns), euler_rad=None)
    ) == [Verdict.NO_ATTITUDE]


# ----------------------------------------------------------------------------- ageing
def test_a_silent_track_grows_uncertain_and_is_dropped_after_the_configured_time() -> None:
    t = tracker(drop_after_s=3.0)
    t_ns = settled(t)
    sigmas = []
    for k in range(1, 40):
        t.predict_to(t_ns + k * 100 * MS)
        tr = t.track(2)
        if tr is None:
            break
        sigmas.append(tr.pos_sigma_m)
    assert sigmas == sorted(sigmas) and sigmas[-1] > 10 * sigmas[0]
    assert t.track(2) is None and len(sigmas) == 30
    assert t.dropped == 1 and t.count(PeerSource.DROP, Verdict.ACCEPTED) == 1
    # A broadcast starts it again.
    assert t.update_state(state(t_ns + 4 * NS, (10.0, 0.0, -3.0))) is Verdict.INITIALISED


def test_a_tracks_uncertainty_grows_the_same_whatever_the_number_of_predict_steps() -> None:
    # A core ticking at 50 Hz and a bench predicting at every input (200 a second) must believe the same
    # peer: the process noise is a continuous white acceleration. (The former per-step model grew the
    # velocity's variance sigma_a^2 dt a second, four times less at 200 Hz than at 50 Hz.)
    grown = []
    for rate_hz in (10, 50, 200):
        t = tracker()
        t_ns = settled(t)
        for k in range(1, rate_hz + 1):
            t.predict_to(t_ns + k * NS // rate_hz)
        tr = t.track(2)
        assert tr is not None and tr.t_ns == t_ns + NS
        grown.append((tr.pos_cov_m2[0][0], tr.vel_cov_m2s2[0][0]))
    for pos_var, vel_var in grown[1:]:
        assert pos_var == pytest.approx(grown[0][0], rel=1e-9)
        assert vel_var == pytest.approx(grown[0][1], rel=1e-9)
    # 1 s of a 0.5 m/s^2 continuous white acceleration: at least sigma_a^2 on the velocity's variance.
    assert grown[0][1] >= PeerTrackerParams().accel_sigma_mps2 ** 2


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_manoeuvring_peer_is_followed_through_lost_broadcasts_without_a_refusal(seed: int) -> None:
    # Starts and stops at 3 m/s^2 every 3 s, a 2 cm broadcast at 10 Hz of which 30 % are lost, the core
    # predicting 200 times a second: the track keeps up with the peer instead of lagging into the gate
    # (the former per-step process noise refused 16-28 of these broadcasts and restarted the track 4-7
    # times a run, seeds 1-6).
    rng = np.random.default_rng(seed)
    t = tracker()
    pos = vel = 0.0
    verdicts = []
    for k in range(1, 4001):  # 20 s
        t_ns = k * 5 * MS
        cycle_s = (t_ns / NS) % 6.0
        acc = 3.0 if cycle_s < 1.0 else -3.0 if 3.0 <= cycle_s < 4.0 else 0.0
        vel += acc * 0.005
        pos += vel * 0.005
        if k % 20 == 0 and rng.random() >= 0.3:
            verdicts.append(t.update_state(state(t_ns, (pos, 0.0, -3.0), (vel, 0.0, 0.0), sigma_m=0.02)))
        t.predict_to(t_ns)
    assert verdicts[0] is Verdict.INITIALISED
    assert set(verdicts[1:]) == {Verdict.ACCEPTED}
    tr = t.track(2)
    assert tr is not None and tr.pos_ned_m[0] == pytest.approx(pos, abs=0.1)


def test_an_unsure_track_does_not_take_the_detection_of_a_peer_known_well() -> None:
    # Peer 2 broadcasts (its track is sure); peer 3, last heard 4 s ago 3 m behind it on the same bearing,
    # has a track metres wide. A detection of peer 2 whose size-based range reads 1.5 m long (1.3 of its
    # sigmas) is nearer the wide track by the Mahalanobis distance alone; by the likelihood it is peer 2's.
    t = tracker(drop_after_s=10.0)
    t_ns = 0
    for k in range(71):
        t_ns = k * 100 * MS
        t.update_state(state(t_ns, (10.0, 0.0, -3.0), peer=2, sigma_m=0.02))
        if k <= 30:
            t.update_state(state(t_ns, (13.0, 0.0, -3.0), peer=3, sigma_m=0.02))
        t.predict_to(t_ns)
    wide = t.track(3)
    assert wide is not None and wide.pos_sigma_m > 2.0
    t_ns += 10 * MS
    assert t.update_vision(frame(t_ns, obs(t_ns, 0.0, 11.5)), own(t_ns, (0.0, 0.0, -3.0))) == [
        Verdict.ACCEPTED
    ]
    p2, p3 = t.track(2), t.track(3)
    assert p2 is not None and p3 is not None
    assert p2.last_vision_t_ns == t_ns and p3.last_vision_t_ns is None


def test_the_age_says_how_long_since_the_last_input() -> None:
    t = tracker()
    t_ns = settled(t)
    t.predict_to(t_ns + 1_500 * MS)
    tr = t.track(2)
    assert tr is not None and tr.age_s == pytest.approx(1.5)


# ----------------------------------------------------------------------------- bad input
NAN = math.nan


@pytest.mark.parametrize(
    ("msg", "verdict"),
    [
        (state(NS, (NAN, 0.0, -3.0)), Verdict.INVALID),
        (state(NS, (10.0, 0.0, -3.0), (math.inf, 0.0, 0.0)), Verdict.INVALID),
        (state(NS, (10.0, 0.0, -3.0), (40.0, 0.0, 0.0)), Verdict.INVALID),  # faster than a vehicle
        (dataclasses.replace(state(NS, (10.0, 0.0, -3.0)), pos_cov_m2=cov(NAN)), Verdict.INVALID),
        (
            dataclasses.replace(
                state(NS, (10.0, 0.0, -3.0)), pos_cov_m2=((-1.0, 0, 0), (0, 1, 0), (0, 0, 1))
            ),
            Verdict.INVALID,
        ),
        (state(NS, (10.0, 0.0, -3.0), received_t_ns=NS - 500 * MS), Verdict.INVALID),  # stamped after arrival
        (state(NS, (10.0, 0.0, -3.0), peer=9), Verdict.UNKNOWN_PEER),  # not in the roster
        (state(NS, (10.0, 0.0, -3.0), peer=OWN_ID), Verdict.UNKNOWN_PEER),  # this vehicle
    ],
)
def test_a_bad_broadcast_is_dropped_and_counted(msg: PeerState, verdict: Verdict) -> None:
    t = tracker()
    assert t.update_state(msg) is verdict
    assert t.count(PeerSource.BROADCAST, verdict) == 1
    assert t.tracks() == ()


def test_a_broadcast_older_than_or_repeating_the_previous_one_is_out_of_order() -> None:
    t = tracker()
    t_ns = settled(t)
    assert t.update_state(state(t_ns, (10.0, 0.0, -3.0))) is Verdict.OUT_OF_ORDER
    assert t.update_state(state(t_ns - 50 * MS, (10.0, 0.0, -3.0))) is Verdict.OUT_OF_ORDER
    t.predict_to(t_ns + 2 * NS)
    assert t.update_state(state(t_ns + 1 * NS, (10.0, 0.0, -3.0))) is Verdict.OUT_OF_ORDER  # 1 s behind
    assert t.count(PeerSource.BROADCAST, Verdict.OUT_OF_ORDER) == 3


@pytest.mark.parametrize(
    ("rng", "verdict"),
    [
        (PeerRange(4 * NS, 2, NAN), Verdict.INVALID),
        (PeerRange(4 * NS, 2, -0.5), Verdict.INVALID),
        (PeerRange(4 * NS, 2, math.inf), Verdict.INVALID),
        (PeerRange(4 * NS, 2, 61.0), Verdict.OUT_OF_RANGE),
        (PeerRange(4 * NS, 9, 10.0), Verdict.UNKNOWN_PEER),  # unknown radio
        (PeerRange(4 * NS, OWN_ID, 10.0), Verdict.UNKNOWN_PEER),
        (PeerRange(2 * NS, 2, 10.0), Verdict.OUT_OF_ORDER),  # 1 s behind the state
    ],
)
def test_a_bad_range_is_dropped_and_counted(rng: PeerRange, verdict: Verdict) -> None:
    t = tracker()
    settled(t)
    assert t.update_range(rng, own(rng.t_ns)) is verdict
    assert t.count(PeerSource.RANGE, verdict) == 1


def test_a_range_not_newer_than_the_previous_one_is_out_of_order() -> None:
    t = tracker()
    t_ns = settled(t)
    assert t.update_range(PeerRange(t_ns, 2, 10.0), own(t_ns)) is Verdict.ACCEPTED
    assert t.update_range(PeerRange(t_ns, 2, 10.0), own(t_ns)) is Verdict.OUT_OF_ORDER
    assert t.update_range(PeerRange(t_ns - MS, 2, 10.0), own(t_ns)) is Verdict.OUT_OF_ORDER


def test_a_nan_own_pose_is_not_measured_from() -> None:
    t = tracker()
    t_ns = settled(t)
    bad = OwnPose(t_ns, (NAN, 0.0, -3.0), (0.0, 0.0, 0.0), cov(0.03), (0.0, 0.0, 0.0), t_ns)
    assert t.update_range(PeerRange(t_ns, 2, 10.0), bad) is Verdict.NOT_INITIALISED
    assert t.update_vision(frame(t_ns, obs(t_ns, 0.0)), bad) == [Verdict.NOT_INITIALISED]


def test_a_nan_detection_is_refused_and_an_older_frame_is_out_of_order() -> None:
    t, t_ns = two_peers()
    bad = TargetObservation(t_ns, "uav", 0.9, NAN, 0.0, 10.0, 1.0)
    assert t.update_vision(frame(t_ns, bad), own(t_ns)) == [Verdict.INVALID]
    assert t.update_vision(frame(t_ns - 10 * MS, obs(t_ns - 10 * MS, 0.0)), own(t_ns)) == [
        Verdict.OUT_OF_ORDER
    ]


def test_the_clock_going_back_is_refused() -> None:
    t = tracker()
    t_ns = settled(t)
    assert t.predict_to(t_ns - 1) is Verdict.OUT_OF_ORDER


def test_bad_parameters_are_refused_naming_the_field() -> None:
    with pytest.raises(EstimationError, match="range_sigma_m"):
        PeerTrackerParams(range_sigma_m=-1.0)
    with pytest.raises(EstimationError, match="broadcast_error_correlation_s"):
        PeerTrackerParams(broadcast_error_correlation_s=-1.0)
    with pytest.raises(EstimationError, match="vision_class"):
        PeerTrackerParams(vision_class="")
    with pytest.raises(EstimationError, match="vision_min_confidence"):
        PeerTrackerParams(vision_min_confidence=1.0)


def test_the_tally_says_what_became_of_the_inputs() -> None:
    t = tracker()
    t_ns = settled(t)
    t.update_range(PeerRange(t_ns, 2, NAN), own(t_ns))
    text = t.tally()
    assert "peer tracks 2 (sigma" in text and "broadcast: " in text and "range: invalid 1" in text


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.tuples(
                st.just("state"), st.integers(0, 3), st.integers(-NS, 5 * NS), finite, finite, finite, finite
            ),
            st.tuples(
                st.just("range"), st.integers(0, 3), st.integers(-NS, 5 * NS), finite, finite, finite, finite
            ),
            st.tuples(
                st.just("vision"), st.integers(0, 3), st.integers(-NS, 5 * NS), finite, finite, finite, finite
            ),
            st.tuples(
                st.just("tick"), st.integers(0, 3), st.integers(-NS, 5 * NS), finite, finite, finite, finite
            ),
        ),
        max_size=40,
    )
)
def test_any_sequence_of_inputs_is_answered_never_raised(
    inputs: list[tuple[str, int, int, float, float, float, float]],
) -> None:
    t = tracker()
    for kind, peer, t_ns, a, b, c, d in inputs:
        pose = OwnPose(t_ns, (a, b, c), (d, 0.0, 0.0), cov(0.03), (a, b, c), t_ns)
        if kind == "state":
            t.update_state(state(t_ns, (a, b, c), (d, 0.0, 0.0), peer=peer, sigma_m=abs(d)))
        elif kind == "range":
            assert isinstance(t.update_range(PeerRange(t_ns, peer, a), pose), Verdict)
        elif kind == "vision":
            o = TargetObservation(t_ns, "uav", 0.9, a, b, c, d)
            assert all(isinstance(v, Verdict) for v in t.update_vision(frame(t_ns, o), pose))
        else:
            t.predict_to(t_ns)
    for tr in t.tracks():
        assert all(math.isfinite(v) for v in tr.pos_ned_m)


def test_a_silent_peer_whose_ranges_keep_disagreeing_is_moved_to_them() -> None:
    # The peer stops broadcasting at 10 m, its ranges say 10 m for 2 s, then (unsaid) 12 m.
    t = tracker()
    t_ns = settled(t)
    verdicts = []
    for k in range(1, 60):
        tk = t_ns + k * 100 * MS
        verdicts.append(t.update_range(PeerRange(tk, 2, 10.0 if k <= 20 else 12.0), own(tk)))
        t.predict_to(tk)
    assert verdicts[:20] == [Verdict.ACCEPTED] * 20
    jumped = verdicts[20:]
    first = jumped.index(Verdict.REANCHORED)
    assert jumped[:first] == [Verdict.GATE] * first
    assert first + 1 == PeerTrackerParams().range_reset_after_rejections
    assert jumped[first + 1 :] == [Verdict.ACCEPTED] * len(jumped[first + 1 :])
    tr = t.track(2)
    assert tr is not None
    assert math.dist(tr.pos_ned_m, (0.0, 0.0, -3.0)) + tr.range_bias_m == pytest.approx(12.0, abs=0.1)


def test_while_the_peer_broadcasts_long_ranges_stay_refused_as_nlos() -> None:
    t = tracker()
    t_ns = settled(t)
    for k in range(1, 40):
        tk = t_ns + k * 100 * MS
        t.update_state(state(tk, (10.0, 0.0, -3.0)))
        assert t.update_range(PeerRange(tk, 2, 11.0), own(tk)) is Verdict.GATE
        t.predict_to(tk)


def test_with_the_broadcast_offset_modelled_ranges_correct_a_lasting_broadcast_error() -> None:
    """A peer 10 m off whose broadcasts say 10.1 m for 10 s (its estimate's slowly wandering error), and the
    ranges the truth: the white model believes the broadcasts and puts the difference in the range bias;
    with the offset a state, the ranges take their share of the relative position."""
    errors = {}
    for tau in (0.0, 10.0):
        t = tracker(broadcast_error_tau_s=tau)
        for k in range(1, 1001):
            t_ns = k * 10 * MS
            if k % 10 == 0:
                t.update_state(state(t_ns, (10.1, 0.0, -3.0)), own(t_ns))
            if k % 10 == 5:
                t.update_range(PeerRange(t_ns, 2, 10.0, 100), own(t_ns))
            t.predict_to(t_ns)
        tr = t.track(2)
        assert tr is not None
        errors[tau] = abs(tr.pos_ned_m[0] - 10.0)
    assert errors[0.0] > 0.08, errors
    assert errors[10.0] < 0.6 * errors[0.0], errors
