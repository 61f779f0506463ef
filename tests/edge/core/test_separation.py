"""Separation: the CBF filter against its QP oracle, its keep-out radii (uncertain and stale peers), and
vehicles flying head-on in a kinematic simulation with their own peer trackers, with the filter and without.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence

import numpy as np
import pytest

from edge.core.estimation.peers import OwnPose, PeerTrack, PeerTracker, PeerTrackerParams
from edge.core.safety import SafetyLayer, SafetyParams, SafetyView
from edge.core.separation import SeparationParams, filter_velocity, keepout_radius_m
from edge.core.types import Cov3, PeerRange, PeerState, Setpoint, Vec3
from hil.sim.uwb import UWB_PAPER, UwbNetwork
from hil.sim.world import builtin_world

NS = 1_000_000_000
PARAMS = SafetyParams(max_speed_mps=3.0)
SEP = PARAMS.separation()


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def track(
    peer: int, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0), sigma: float = 0.05, age_s: float = 0.0
) -> PeerTrack:
    """A track last broadcast `age_s` ago (and heard of in no other way since)."""
    t_ns = 100 * NS
    last = t_ns - round(age_s * NS)
    return PeerTrack(peer, t_ns, pos, vel, cov(sigma), cov(0.05), last, last, None, None, 0.0)


def barrier_rate_ok(u: Vec3, own: Vec3, tr: PeerTrack, p: SeparationParams, own_sigma: float = 0.0) -> bool:
    d = np.array(own) - np.array(tr.pos_ned_m)
    r = keepout_radius_m(tr, own_sigma, p)
    h = float(d @ d) - r * r
    return bool(2 * d @ (np.array(u) - np.array(tr.vel_ned_mps)) >= -p.gamma_per_s * h - 1e-6)


# ----------------------------------------------------------------------------- the filter
def test_no_peer_near_leaves_the_setpoint_as_it_is() -> None:
    r = filter_velocity(
        0, (2.0, 0.0, 0.0), (0.0, 0.0, -3.0), 0.03, [track(2, (50.0, 0.0, -3.0))], SEP, own_height_m=3.0
    )
    assert r.filtered_ned_mps == (2.0, 0.0, 0.0) and not r.changed and r.peers == 0
    r = filter_velocity(
        0, (2.0, 0.0, 0.0), (0.0, 0.0, -3.0), 0.03, [track(2, (0.0, 20.0, -3.0))], SEP, own_height_m=3.0
    )
    assert not r.changed and r.binding_peer is None and r.peers == 1


def test_a_peer_ahead_slows_the_vehicle_just_enough_and_is_named() -> None:
    no_nudge = dataclasses.replace(SEP, keep_right=0.0)
    own, tr = (0.0, 0.0, -3.0), track(2, (4.0, 0.0, -3.0))
    r = filter_velocity(0, (2.0, 0.0, 0.0), own, 0.03, [tr], no_nudge, own_height_m=3.0)
    assert r.changed and r.binding_peer == 2 and r.feasible
    assert 0.0 < r.filtered_ned_mps[0] < 2.0
    assert barrier_rate_ok(r.filtered_ned_mps, own, tr, no_nudge, 0.03)
    # Exactly on the boundary: the closest allowed velocity has the same sideways part (none).
    assert r.filtered_ned_mps[1] == pytest.approx(0.0, abs=1e-9)
    assert "peer 2" in r.describe()


def test_inside_the_keep_out_the_vehicle_is_pushed_out() -> None:
    own, tr = (0.0, 0.0, -3.0), track(2, (1.0, 0.0, -3.0))
    r = filter_velocity(0, (0.0, 0.0, 0.0), own, 0.03, [tr], SEP, own_height_m=3.0)
    assert r.filtered_ned_mps[0] < -0.5 and r.closest_margin_m < 0


def test_boxed_in_the_least_violating_velocity_within_the_speed_limits_is_taken() -> None:
    own = (0.0, 0.0, -3.0)
    peers = [
        track(i + 2, (1.5 * math.cos(a), 1.5 * math.sin(a), -3.0))
        for i, a in enumerate(np.arange(6) * math.pi / 3)
    ]
    peers += [track(8, (0.0, 0.0, -4.5)), track(9, (0.0, 0.0, -1.5))]
    r = filter_velocity(0, (1.0, 0.0, 0.0), own, 0.03, peers, SEP, own_height_m=3.0)
    assert not r.feasible
    u = r.filtered_ned_mps
    assert math.hypot(u[0], u[1]) <= SEP.max_speed_mps + 1e-9
    assert -SEP.max_climb_mps - 1e-9 <= u[2] <= SEP.max_descent_mps + 1e-9


def _nearest_by_active_sets(u_des: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Oracle: the nearest point to u_des with A u >= b, by trying every active set of up to 3 rows."""
    best, best_d = None, math.inf
    if np.all(A @ u_des >= b - 1e-9):
        return u_des
    for k in (1, 2, 3):
        for rows in itertools.combinations(range(len(b)), k):
            Ak, bk = A[list(rows)], b[list(rows)]
            # Projection onto {A_k u = b_k}: u = u_des + A_k' lam, A_k A_k' lam = b_k - A_k u_des.
            try:
                lam = np.linalg.solve(Ak @ Ak.T, bk - Ak @ u_des)
            except np.linalg.LinAlgError:
                continue
            u = u_des + Ak.T @ lam
            d = float(np.linalg.norm(u - u_des))
            if d < best_d and np.all(A @ u >= b - 1e-7):
                best, best_d = u, d
    return best


def test_the_filter_is_the_exact_minimiser_of_its_qp() -> None:
    # Oracle: the same QP written out again here and solved by enumerating active sets, random instances.
    rng = np.random.default_rng(19)
    p = dataclasses.replace(SEP, keep_right=0.0)
    own = (0.0, 0.0, -3.0)
    checked = 0
    for _ in range(200):
        peers = [
            track(
                2 + k,
                (rng.uniform(-6, 6), rng.uniform(-6, 6), -3.0 + rng.uniform(-1, 1)),
                tuple(rng.uniform(-1, 1, 3)),
            )  # type: ignore[arg-type]
            for k in range(int(rng.integers(1, 4)))
        ]
        u_des = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-0.8, 0.8)])
        r = filter_velocity(0, tuple(u_des), own, 0.0, peers, p, own_height_m=3.0)  # type: ignore[arg-type]
        rows, rhs = [], []
        for tr in peers:
            d = np.array(own) - np.array(tr.pos_ned_m)
            rad = keepout_radius_m(tr, 0.0, p)
            rows.append(2 * d)
            rhs.append(2 * d @ np.array(tr.vel_ned_mps) - p.gamma_per_s * (float(d @ d) - rad * rad))
        for k in range(8):
            a = math.pi / 8 + k * math.pi / 4
            rows.append(np.array([-math.cos(a), -math.sin(a), 0.0]))
            rhs.append(-p.max_speed_mps * math.cos(math.pi / 8))
        rows += [np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])]
        rhs += [-p.max_descent_mps, -p.max_climb_mps]
        A, b = np.array(rows), np.array(rhs)
        ref = _nearest_by_active_sets(u_des, A, b)
        if ref is None:
            assert not r.feasible
            continue
        u = np.array(r.filtered_ned_mps)
        if r.changed:
            assert np.all(A @ u >= b - 1e-6)
            assert np.linalg.norm(u - ref) < 1e-6
            checked += 1
    assert checked > 50


# ----------------------------------------------------------------------------- keep-out radii
def test_the_keep_out_grows_with_the_uncertainty_and_more_for_a_stale_peer() -> None:
    fresh = keepout_radius_m(track(2, (5.0, 0.0, 0.0), sigma=0.05), 0.03, SEP)
    unsure = keepout_radius_m(track(2, (5.0, 0.0, 0.0), sigma=0.5), 0.03, SEP)
    stale = keepout_radius_m(track(2, (5.0, 0.0, 0.0), sigma=0.5, age_s=2.0), 0.03, SEP)
    lost = keepout_radius_m(track(2, (5.0, 0.0, 0.0), sigma=50.0, age_s=4.0), 0.03, SEP)
    assert SEP.min_separation_m < fresh < unsure < stale < lost == SEP.max_keepout_m
    assert fresh == pytest.approx(2.0 + 2.0 * math.sqrt(3 * 0.05**2 + 0.03**2))
    assert stale == pytest.approx(unsure + SEP.stale_margin_m)


def test_a_stale_peer_is_kept_further_off_than_a_fresh_one() -> None:
    def stop_distance(age_s: float) -> float:
        p = dataclasses.replace(SEP, keep_right=0.0)
        pos = [0.0, 0.0, -3.0]
        tr = track(2, (20.0, 0.0, -3.0), sigma=0.1, age_s=age_s)
        for _ in range(1000):
            u = filter_velocity(
                0, (2.0, 0.0, 0.0), tuple(pos), 0.03, [tr], p, own_height_m=3.0
            ).filtered_ned_mps  # type: ignore[arg-type]
            pos[0] += u[0] * 0.02
        return 20.0 - pos[0]

    fresh, stale = stop_distance(0.0), stop_distance(2.0)
    assert fresh > SEP.min_separation_m
    assert stale > fresh + 0.9 * SEP.stale_margin_m


# ----------------------------------------------------------------------------- the safety layer
def view(t_ns: int, own: Vec3 | None, peers: Sequence[PeerTrack]) -> SafetyView:
    return SafetyView(t_ns, True, (0.0, 0.0), 3.0, True, True, own, 0.03, tuple(peers))


def test_the_safety_layer_filters_mission_setpoints_and_says_which_peer_bound() -> None:
    layer = SafetyLayer(dataclasses.replace(PARAMS, separation_keep_right=0.0))
    d = layer.apply(view(0, (0.0, 0.0, -3.0), [track(3, (3.5, 0.0, -3.0))]), Setpoint(0, (2.0, 0.0, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps is not None and d.setpoint.vel_ned_mps[0] < 2.0
    assert d.reason == "separation: peer 3"
    assert d.separation is not None and d.separation.desired_ned_mps == (2.0, 0.0, 0.0)
    # A mission hold is filtered too, and keeps its reason first.
    d = layer.apply(
        view(1, (0.0, 0.0, -3.0), [track(3, (1.0, 0.0, -3.0))]), Setpoint(1, (0.0, 0.0, 0.0)), "bad scan"
    )
    assert d.reason == "mission hold: bad scan; separation: peer 3"


def test_the_filter_can_be_switched_off_and_needs_the_own_position() -> None:
    off = SafetyLayer(dataclasses.replace(PARAMS, separation_enabled=False))
    d = off.apply(view(0, (0.0, 0.0, -3.0), [track(3, (3.0, 0.0, -3.0))]), Setpoint(0, (2.0, 0.0, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps == (2.0, 0.0, 0.0) and d.separation is None
    on = SafetyLayer(PARAMS)
    d = on.apply(view(0, None, [track(3, (3.0, 0.0, -3.0))]), Setpoint(0, (2.0, 0.0, 0.0)))
    assert d.setpoint is not None and d.setpoint.vel_ned_mps == (2.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("min_separation_m", 0.0),
        ("separation_gamma_per_s", -1.0),
        ("separation_sigma_k", math.nan),
        ("separation_max_keepout_m", 1.0),
    ],
)
def test_bad_separation_parameters_are_refused_naming_the_key(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=key):
        dataclasses.replace(PARAMS, **{key: value})


# ----------------------------------------------------------------------------- kinematic flights
TICK_S = 0.02
TAU_S = 0.3  # the autopilot's velocity response (first order)
EMPTY = builtin_world("empty")


def head_on(
    seed: int, *, enabled: bool = True, seconds: float = 22.0, killed_at_s: float = math.inf
) -> tuple[float, bool]:
    """Two vehicles 30 m apart swap places at 2 m/s, each on its own tracker and safety layer; returns the
    closest true approach (3-D) and whether both reached the other's start.

    From `killed_at_s` vehicle 2's daemon is gone: no broadcasts, its autopilot brakes and holds where it
    is, its radio goes on ranging (the UWB module ranges by itself); vehicle 1 must keep clear of it.
    """
    rng = np.random.default_rng(seed)
    starts = [
        np.array([0.0, rng.uniform(-0.3, 0.3), -3.0]),
        np.array([30.0, rng.uniform(-0.3, 0.3), -3.0 + rng.uniform(-0.3, 0.3)]),
    ]
    goals = [starts[1].copy(), starts[0].copy()]
    pos = [s.copy() for s in starts]
    vel = [np.zeros(3), np.zeros(3)]
    trackers = [PeerTracker(PeerTrackerParams(), i + 1, (1, 2)) for i in range(2)]
    layers = [SafetyLayer(dataclasses.replace(PARAMS, separation_enabled=enabled)) for _ in range(2)]
    net = UwbNetwork(UWB_PAPER, EMPTY, (1, 2), seed=seed)
    closest = math.inf
    for k in range(round(seconds / TICK_S)):
        t_s = k * TICK_S
        t_ns = round(t_s * NS)
        own_err = [rng.normal(0.0, 0.03, 3) for _ in range(2)]
        own = [
            OwnPose(t_ns, tuple(pos[i] + own_err[i]), tuple(vel[i]), cov(0.04), (0.0, 0.0, 0.0), t_ns)  # type: ignore[arg-type]
            for i in range(2)
        ]
        alive = t_s < killed_at_s
        if k % 5 == 0:
            for i in range(2 if alive else 1):
                noisy = pos[i] + rng.normal(0.0, [0.1147, 0.1147, 0.2196])
                noisy_vel = vel[i] + rng.normal(0.0, 0.05, 3)
                msg = PeerState(t_ns, t_ns, t_ns, i + 1, tuple(noisy), tuple(noisy_vel), cov(0.12), cov(0.05),  # type: ignore[arg-type]
                                0.0, "mission", True)  # fmt: skip
                trackers[1 - i].update_state(msg)
        for r in net.step(t_s, {1: tuple(pos[0]), 2: tuple(pos[1])}):  # type: ignore[dict-item]
            trackers[r.radio_id - 1].update_range(
                PeerRange(round(r.t_s * NS), r.peer_id, r.range_m), own[r.radio_id - 1]
            )
        for i in range(2 if alive else 1):
            trackers[i].predict_to(t_ns)
            to_goal = goals[i] - np.array(own[i].pos_ned_m)
            want = (
                to_goal * min(1.0, 2.0 / max(float(np.linalg.norm(to_goal)), 1e-9))
                if np.linalg.norm(to_goal) > 0.2
                else np.zeros(3)
            )
            d = layers[i].apply(
                SafetyView(
                    t_ns,
                    True,
                    (own[i].pos_ned_m[0], own[i].pos_ned_m[1]),
                    3.0,
                    True,
                    True,
                    own[i].pos_ned_m,
                    0.07,
                    trackers[i].tracks(),
                ),
                Setpoint(t_ns, tuple(want)),  # type: ignore[arg-type]
            )
            assert d.setpoint is not None and d.setpoint.vel_ned_mps is not None
            vel[i] += (np.array(d.setpoint.vel_ned_mps) - vel[i]) * (TICK_S / TAU_S)
        if not alive:
            vel[1] += -vel[1] * (TICK_S / TAU_S)  # the autopilot's failsafe: brake and hold
        for i in range(2):
            pos[i] = pos[i] + vel[i] * TICK_S
        closest = min(closest, float(np.linalg.norm(pos[0] - pos[1])))
    arrived = all(np.linalg.norm(pos[i] - goals[i]) < 1.0 for i in range(2))
    return closest, arrived


def test_two_vehicles_head_on_never_come_closer_than_the_minimum_separation() -> None:
    results = [head_on(seed) for seed in range(8)]
    closest = min(c for c, _ in results)
    assert closest >= PARAMS.min_separation_m, closest
    # Keeping right, they pass each other and get where they were going.
    assert all(arrived for _, arrived in results)


@pytest.mark.slow
def test_over_twenty_five_more_seeds_no_head_on_pair_comes_closer_than_the_minimum_separation() -> None:
    # Seeds 100-124. All of 100-199 passed when measured (closest about 3.4 m); CI flies a quarter of them
    # for its time budget (each seed costs about 1.2 s of CPU; the 8-vehicle swarm_crossing runs on the
    # JSBSim bench test the same filter through the daemon).
    results = [head_on(seed) for seed in range(100, 125)]
    assert min(c for c, _ in results) >= PARAMS.min_separation_m
    assert all(arrived for _, arrived in results)


def test_without_the_filter_they_collide() -> None:
    results = [head_on(seed, enabled=False) for seed in range(3)]
    assert all(c < 0.5 for c, _ in results)


def test_a_peer_whose_daemon_died_is_kept_clear_of_on_its_ranges_and_its_stale_track() -> None:
    for seed in range(4):
        closest, _ = head_on(seed, killed_at_s=3.0)
        # Stale, the peer's keep-out grows by the stale margin: it is passed wider than a live one.
        assert closest >= PARAMS.min_separation_m + 0.5 * PARAMS.separation_stale_margin_m, closest


# ----------------------------------------------------------------------------- the floor
def _fly_under(
    peer_pos: Vec3, own_height_m: float, desired: Vec3, *, floor: bool, seconds: float = 12.0
) -> float:
    """Fly a kinematic vehicle (it tracks its setpoint) from `own_height_m` with `desired` against one
    unsure peer; the lowest height it reached."""
    tr = track(2, peer_pos, sigma=1.5)  # an unsure peer: a large keep-out
    pos, lowest = [0.0, 0.0, -own_height_m], own_height_m
    for _ in range(round(seconds / 0.02)):
        height = -pos[2]
        u = filter_velocity(
            0,
            desired,
            tuple(pos),
            0.03,
            [tr],
            SEP,
            own_height_m=height if floor else None,  # type: ignore[arg-type]
        ).filtered_ned_mps
        for i in range(3):
            pos[i] += u[i] * 0.02
        lowest = min(lowest, -pos[2])
    return lowest


def test_a_peer_above_never_drives_the_vehicle_into_the_ground() -> None:
    # The bench's process-mode edge kill: a lost peer's ghost coasted up above this vehicle, which flew on
    # under it; without the floor the cheapest way out of the keep-out was down, into the ground.
    above = (0.5, 0.0, -5.0)
    assert _fly_under(above, 2.5, (1.0, 0.0, 0.0), floor=False) < 0.0
    lowest = _fly_under(above, 2.5, (1.0, 0.0, 0.0), floor=True)
    assert lowest >= SEP.floor_height_m - 0.02


def test_the_floor_lets_the_missions_own_descent_through_and_never_makes_the_vehicle_climb() -> None:
    above = track(2, (0.3, 0.0, -1.8), sigma=0.3)
    # A landing at 0.5 m under a peer 1.3 m above: it descends as asked, no faster, no slower.
    r = filter_velocity(0, (0.0, 0.0, 0.5), (0.0, 0.0, -0.5), 0.03, [above], SEP, own_height_m=0.5)
    assert r.filtered_ned_mps[2] == pytest.approx(0.5)
    # Hovering below the floor under it: pushed away sideways, not down, and not up into the peer either.
    r = filter_velocity(0, (0.0, 0.0, 0.0), (0.0, 0.0, -0.5), 0.03, [above], SEP, own_height_m=0.5)
    assert r.changed and r.filtered_ned_mps[2] == pytest.approx(0.0, abs=1e-9)
    assert r.filtered_ned_mps[0] < -0.1
    # Well above the floor the whole descent limit is there.
    high = track(2, (0.0, 0.0, -9.0), sigma=0.3)
    r = filter_velocity(0, (0.0, 0.0, 0.0), (0.0, 0.0, -7.5), 0.03, [high], SEP, own_height_m=7.5)
    assert r.filtered_ned_mps[2] > 0.5


def test_the_speed_limit_rows_kept_read_only_are_the_octagon_and_the_climb_and_descent_rows() -> None:
    from edge.core.separation import _limits

    G, h = _limits(SEP, 1.5)
    rows = [
        (-math.cos(math.pi / 8 + k * math.pi / 4), -math.sin(math.pi / 8 + k * math.pi / 4), 0.0)
        for k in range(8)
    ]
    assert np.array_equal(G, np.array([*rows, (0.0, 0.0, -1.0), (0.0, 0.0, 1.0)])) and not G.flags.writeable
    vmax = -SEP.max_speed_mps * math.cos(math.pi / 8)
    assert np.array_equal(h, np.array([vmax] * 8 + [-1.5, -SEP.max_climb_mps]))
