"""A peer whose track was dropped (nothing heard of it: its companion gone) stays a keep-out for
`separation_lost_hold_s` where it stopped (its last input flown on for `separation_lost_coast_s`, as its
autopilot holds its last velocity setpoint until its own timeout), not moving, its uncertainty growing; a
vehicle flying at it keeps clear, and without the hold it flies into it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from edge.core.estimation.peers import PeerTrack, PeerTracker, PeerTrackerParams
from edge.core.safety import SafetyLayer, SafetyParams, SafetyView
from edge.core.separation import LostPeers, coasted, keepout_radius_m
from edge.core.types import Cov3, PeerState, Setpoint, Vec3

NS = 1_000_000_000
PARAMS = SafetyParams(max_speed_mps=3.0)
SEP = PARAMS.separation()


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def track(t_ns: int, pos: Vec3, vel: Vec3, last_input_ns: int, sigma: float = 0.5) -> PeerTrack:
    return PeerTrack(2, t_ns, pos, vel, cov(sigma), cov(0.1), last_input_ns, last_input_ns, None, None, 0.01)


def view(t_ns: int, peers: tuple[PeerTrack, ...]) -> SafetyView:
    return SafetyView(t_ns, True, (0.0, 0.0), 3.0, True, True, (0.0, 0.0, -3.0), 0.05, peers)


def test_a_dropped_track_becomes_a_still_keep_out_where_it_stopped() -> None:
    lost = LostPeers(hold_s=30.0, growth_mps=0.5, coast_s=3.0)
    # Last input at 1 s; the tracker has predicted it on at 2 m/s north for 4 s: 8 m further on. It flew
    # on for 3 s (6 m) and stopped: 2 m short of the prediction.
    last = track(5 * NS, (18.0, 1.0, -3.0), (2.0, 0.0, 0.0), 1 * NS)
    assert lost.update(5 * NS, (last,)) == ()
    (ghost,) = lost.update(5 * NS + 20_000_000, ())
    assert ghost.peer_id == 2 and ghost.pos_ned_m == pytest.approx((16.0, 1.0, -3.0))
    still = LostPeers(hold_s=30.0, growth_mps=0.5, coast_s=0.0)  # coast 0: stopped at its last input
    still.update(5 * NS, (last,))
    (at_input,) = still.update(5 * NS + 20_000_000, ())
    assert at_input.pos_ned_m == pytest.approx((10.0, 1.0, -3.0))
    assert ghost.vel_ned_mps == (0.0, 0.0, 0.0) and ghost.last_broadcast_t_ns == 1 * NS
    (later,) = lost.update(15 * NS, ())
    # Its covariance grows by (0.5 m/s * 10 s)^2 per axis, its position stays.
    assert later.pos_ned_m == ghost.pos_ned_m
    assert later.pos_cov_m2[0][0] == pytest.approx(0.25 + 25.0) and later.pos_cov_m2[0][1] == 0.0
    assert keepout_radius_m(later, 0.05, SEP) >= keepout_radius_m(ghost, 0.05, SEP)
    assert lost.update(5 * NS + 20_000_000 + 30 * NS, ()) != ()  # held 30 s from the loss...
    assert lost.update(5 * NS + 40_000_000 + 30 * NS, ()) == ()  # ...then forgotten


def test_a_silent_track_is_constrained_where_its_last_input_flown_on_for_the_coast_time_stops() -> None:
    fresh = track(2 * NS, (4.0, 0.0, -3.0), (2.0, 0.0, 0.0), 1 * NS)
    assert coasted(fresh, 3.0) is fresh  # 1 s old: flying on, as predicted
    old = track(6 * NS, (12.0, 0.0, -3.0), (2.0, 0.0, 0.0), 1 * NS)  # 5 s old: predicted 10 m on
    stopped = coasted(old, 3.0)
    assert stopped.pos_ned_m == pytest.approx((8.0, 0.0, -3.0)) and stopped.vel_ned_mps == (0.0, 0.0, 0.0)
    assert stopped.pos_cov_m2 == old.pos_cov_m2 and stopped.last_update_t_ns == 1 * NS
    with pytest.raises(ValueError, match="separation_lost_coast_s"):
        dataclasses.replace(PARAMS, separation_lost_coast_s=-0.5)


def test_a_peer_heard_again_has_its_track_and_no_ghost() -> None:
    lost = LostPeers(hold_s=30.0, growth_mps=0.5)
    lost.update(0, (track(0, (5.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0),))
    assert len(lost.update(NS, ())) == 1
    back = track(2 * NS, (6.0, 0.0, -3.0), (0.0, 0.0, 0.0), 2 * NS)
    assert lost.update(2 * NS, (back,)) == () and lost.lost_ids == ()


def test_no_hold_forgets_a_peer_with_its_track() -> None:
    lost = LostPeers(hold_s=0.0, growth_mps=0.5)
    lost.update(0, (track(0, (5.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0),))
    assert lost.update(NS, ()) == ()


def test_bad_lost_peer_parameters_are_refused_naming_the_key() -> None:
    with pytest.raises(ValueError, match="separation_lost_hold_s"):
        dataclasses.replace(PARAMS, separation_lost_hold_s=-1.0)
    with pytest.raises(ValueError, match="separation_lost_growth_mps"):
        dataclasses.replace(PARAMS, separation_lost_growth_mps=math.inf)


def test_the_safety_layer_keeps_out_of_a_lost_peer_and_says_so() -> None:
    layer = SafetyLayer(dataclasses.replace(PARAMS, separation_keep_right=0.0))
    last = track(10 * NS, (6.0, 0.0, -3.0), (0.0, 0.0, 0.0), 4 * NS)
    layer.apply(view(10 * NS, (last,)), Setpoint(10 * NS, (0.0, 0.0, 0.0)))
    d = layer.apply(view(10 * NS + 20_000_000, ()), Setpoint(10 * NS + 20_000_000, (2.0, 0.0, 0.0)))
    assert d.separation is not None and d.separation.lost_peers == (2,) and d.separation.binding_peer == 2
    assert d.setpoint is not None and d.setpoint.vel_ned_mps is not None and d.setpoint.vel_ned_mps[0] < 0.5
    assert d.reason == "separation: peer 2 (lost: kept out where it was last)"
    assert "lost peers 2" in d.separation.describe()


TICK_S = 0.02
TAU_S = 0.3  # the autopilot's velocity response (first order)


def companion_dies(
    seed: int,
    hold_s: float,
    seconds: float = 30.0,
    died_at_s: float = 3.0,
    flies_on_s: float = 0.0,
    coast_s: float = PARAMS.separation_lost_coast_s,
) -> float:
    """Two vehicles 30 m apart swap places at 2 m/s, each on its own tracker and safety layer. At
    `died_at_s` vehicle 2's companion dies (no broadcasts, no ranges: the tracker drops it after 5 s);
    its autopilot holds its last velocity setpoint for `flies_on_s` (ArduPilot's GUID_TIMEOUT) and then
    brakes it and holds it there. The closest true approach of vehicle 1 to it."""
    rng = np.random.default_rng(seed)
    pos = [np.array([0.0, rng.uniform(-0.3, 0.3), -3.0]), np.array([30.0, rng.uniform(-0.3, 0.3), -3.0])]
    goals = [pos[1].copy(), pos[0].copy()]
    vel = [np.zeros(3), np.zeros(3)]
    trackers = [PeerTracker(PeerTrackerParams(), i + 1, (1, 2)) for i in range(2)]
    params = dataclasses.replace(PARAMS, separation_lost_hold_s=hold_s, separation_lost_coast_s=coast_s)
    last_setpoint = [np.zeros(3), np.zeros(3)]
    layers = [SafetyLayer(params) for _ in range(2)]
    closest = math.inf
    for k in range(round(seconds / TICK_S)):
        t_s = k * TICK_S
        t_ns = round(t_s * NS)
        alive = [True, t_s < died_at_s]
        if k % 5 == 0:  # broadcasts at 10 Hz
            for i in (0, 1):
                if alive[i]:
                    p, v = pos[i] + rng.normal(0.0, 0.05, 3), vel[i] + rng.normal(0.0, 0.05, 3)
                    p3: Vec3 = (float(p[0]), float(p[1]), float(p[2]))
                    v3: Vec3 = (float(v[0]), float(v[1]), float(v[2]))
                    msg = PeerState(t_ns, t_ns, t_ns, i + 1, p3, v3, cov(0.1), cov(0.05), 0.0, "m", True)
                    trackers[1 - i].update_state(msg)
        for i in (0, 1):
            if not alive[i]:
                # Its autopilot flies the last setpoint until its timeout, then its failsafe brakes and holds.
                held = last_setpoint[i] if t_s < died_at_s + flies_on_s else np.zeros(3)
                vel[i] += (held - vel[i]) * (TICK_S / TAU_S)
                continue
            trackers[i].predict_to(t_ns)
            to_goal = goals[i] - pos[i]
            dist = float(np.linalg.norm(to_goal))
            want = to_goal * min(1.0, 2.0 / max(dist, 1e-9)) if dist > 0.2 else np.zeros(3)
            own = (float(pos[i][0]), float(pos[i][1]), float(pos[i][2]))
            d = layers[i].apply(
                SafetyView(t_ns, True, own[:2], 3.0, True, True, own, 0.05, trackers[i].tracks()),
                Setpoint(t_ns, (float(want[0]), float(want[1]), float(want[2]))),
            )
            assert d.setpoint is not None and d.setpoint.vel_ned_mps is not None
            last_setpoint[i] = np.array(d.setpoint.vel_ned_mps)
            vel[i] += (last_setpoint[i] - vel[i]) * (TICK_S / TAU_S)
        for i in (0, 1):
            pos[i] = pos[i] + vel[i] * TICK_S
        closest = min(closest, float(np.linalg.norm(pos[0] - pos[1])))
    assert trackers[0].track(2) is None  # the track was dropped
    return closest


@pytest.mark.parametrize("seed", [0, 1])
def test_a_vehicle_keeps_clear_of_a_peer_whose_companion_died_after_its_track_is_dropped(seed: int) -> None:
    closest = companion_dies(seed, hold_s=PARAMS.separation_lost_hold_s)
    assert closest >= PARAMS.min_separation_m + PARAMS.separation_stale_margin_m, closest


def test_without_the_hold_it_flies_into_the_peer_once_the_track_is_dropped() -> None:
    assert companion_dies(0, hold_s=0.0) < 0.5 * PARAMS.min_separation_m


@pytest.mark.parametrize("seed", [0, 1])
def test_a_peer_whose_autopilot_flies_its_last_setpoint_on_for_3_s_is_kept_clear_of(seed: int) -> None:
    # ArduPilot's GUID_TIMEOUT: 6 m further on at 2 m/s before it brakes. Constrained where its last
    # input flown on for separation_lost_coast_s (3 s) puts it, and kept out there once dropped.
    closest = companion_dies(seed, hold_s=PARAMS.separation_lost_hold_s, flies_on_s=3.0)
    assert closest >= PARAMS.min_separation_m + PARAMS.separation_stale_margin_m, closest
