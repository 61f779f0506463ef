"""The joint state: the documented layout, heading frame, k nearest peers, masks, history, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.core.estimation.peers import PeerTrack
from edge.core.types import Cov3, Vec3
from edge.policy.errors import ObservationError
from edge.policy.joint_state import (
    OWN_DIM,
    PEER_DIM,
    TARGET_DIM,
    JointStateHistory,
    JointStateSpec,
    OwnState,
    TargetSlot,
    flat,
    joint_step,
    masks,
    read_peer_slots,
    step_features,
)

NS = 1_000_000_000
SPEC = JointStateSpec()


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def track(
    peer: int, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0), sigma: float = 0.1, age_s: float = 0.0
) -> PeerTrack:
    t = 10 * NS
    return PeerTrack(peer, t, pos, vel, cov(sigma), cov(0.1), t - round(age_s * NS), t, None, None, 0.0)


OWN = OwnState((10.0, 20.0, -3.0), (0.0, 2.0, 0.0), 3.0, math.pi / 2)  # flying east at 2 m/s


def test_the_layout_is_the_documented_one() -> None:
    assert (OWN_DIM, PEER_DIM, TARGET_DIM) == (8, 10, 6)
    assert SPEC.step_dim == 57 and SPEC.peers_at == 9 and SPEC.targets_at == 39
    step = joint_step(OWN, [], SPEC)
    assert step.shape == (57,) and step.dtype == np.float32
    assert step[0] == 1.0
    assert step[1:4] == pytest.approx([10.0 / 50.0, 20.0 / 50.0, 3.0 / 10.0])
    # Flying east with heading east: 2 m/s forward.
    assert step[4:7] == pytest.approx([2.0 / 3.0, 0.0, 0.0], abs=1e-6)
    assert step[7:9] == pytest.approx([0.0, 1.0], abs=1e-6)
    assert not step[9:].any()  # no peer, no target: every slot masked and zero


def test_a_peer_is_seen_in_the_heading_frame_with_its_range_uncertainty_and_age() -> None:
    # 5 m east (ahead) and 1 m north (left), 0.5 m higher; flying towards us at 1 m/s.
    peer = track(2, (11.0, 25.0, -3.5), (0.0, -1.0, 0.0), sigma=0.2, age_s=0.5)
    step = joint_step(OWN, [peer], SPEC)
    slot = step[9:19]
    assert slot[0] == 1.0
    assert slot[1:4] == pytest.approx([5.0 / 20.0, -1.0 / 20.0, -0.5 / 20.0], abs=1e-6)
    assert slot[4:7] == pytest.approx([-3.0 / 6.0, 0.0, 0.0], abs=1e-6)
    (view,) = read_peer_slots(step, SPEC)
    assert view.rel_pos_frd_m == pytest.approx((5.0, -1.0, -0.5), abs=1e-5)
    assert view.rel_vel_frd_mps == pytest.approx((-3.0, 0.0, 0.0), abs=1e-5)
    assert view.range_m == pytest.approx(math.sqrt(26.25), rel=1e-4)
    assert view.sigma_m == pytest.approx(peer.pos_sigma_m, rel=1e-4)
    assert view.age_s == pytest.approx(0.5, abs=1e-5)


def test_the_k_nearest_peers_fill_the_slots_nearest_first() -> None:
    peers = [
        track(i, (10.0 + d, 20.0, -3.0)) for i, d in ((2, 9.0), (3, 2.0), (4, 15.0), (5, 4.0), (6, 30.0))
    ]
    views = read_peer_slots(joint_step(OWN, peers, SPEC), SPEC)
    assert [round(v.range_m, 3) for v in views] == [2.0, 4.0, 9.0]


def test_missing_peers_leave_masked_zero_slots_and_masks_say_so() -> None:
    hist = JointStateHistory(SPEC)
    state = hist.push(
        joint_step(OWN, [track(2, (12.0, 20.0, -3.0))], SPEC, [TargetSlot((0.0, 0.0, 0.0), 1.0)])
    )
    m = masks(state, SPEC)
    assert m.shape == (SPEC.history, SPEC.k_peers + SPEC.k_targets)
    assert m[-1].tolist() == [True, False, False, True, False, False]
    assert not m[:-1].any()
    last = state[-1]
    assert not last[19:39].any()  # the empty peer slots are all zeros


def test_history_keeps_the_last_steps_oldest_first() -> None:
    hist = JointStateHistory(SPEC)
    first = hist.push(joint_step(OWN, [], SPEC))
    assert first.shape == (4, 57)
    assert first[:3].sum() == 0.0 and first[3, 0] == 1.0  # older rows not seen yet: step_valid 0
    for k in range(6):
        own = OwnState((float(k), 0.0, -3.0), (0.0, 0.0, 0.0), 3.0, 0.0)
        state = hist.push(joint_step(own, [], SPEC))
    assert [round(float(v) * 50.0, 3) for v in state[:, 1]] == [2.0, 3.0, 4.0, 5.0]
    assert flat(state).shape == (4 * 57,) and flat(state)[57] == state[1, 0]
    hist.reset()
    assert hist.array().sum() == 0.0
    with pytest.raises(ObservationError, match="shape"):
        hist.push(np.zeros(3, dtype=np.float32))


def test_targets_fill_their_slots_in_order() -> None:
    step = joint_step(OWN, [], SPEC, [TargetSlot((10.0, 40.0, 0.0), 2.0)])
    t = step[39:45]
    assert t[0] == 1.0
    assert t[1:4] == pytest.approx([20.0 / 50.0, 0.0, 3.0 / 50.0], abs=1e-6)
    assert t[5] == pytest.approx(2.0 / 3.0)


def test_the_batch_conversion_is_the_same_conversion() -> None:
    rng = np.random.default_rng(0)
    n, p = 5, 4
    own_pos, own_vel = rng.uniform(-20, 20, (n, 3)), rng.uniform(-2, 2, (n, 3))
    height, yaw = rng.uniform(1, 5, n), rng.uniform(-math.pi, math.pi, n)
    ppos, pvel = rng.uniform(-20, 20, (n, p, 3)), rng.uniform(-2, 2, (n, p, 3))
    sig, age = rng.uniform(0, 1, (n, p)), rng.uniform(0, 3, (n, p))
    present = rng.random((n, p)) < 0.7
    batch = step_features(own_pos, own_vel, height, yaw, ppos, pvel, sig, age, present, spec=SPEC)
    for i in range(n):
        own = OwnState(tuple(own_pos[i]), tuple(own_vel[i]), float(height[i]), float(yaw[i]))  # type: ignore[arg-type]
        tracks = [
            PeerTrack(
                j,
                10 * NS,
                tuple(ppos[i, j]),
                tuple(pvel[i, j]),
                cov(float(sig[i, j]) / math.sqrt(3)),
                cov(0.1),  # type: ignore[arg-type]
                10 * NS - round(float(age[i, j]) * NS),
                10 * NS,
                None,
                None,
                0.0,
            )
            for j in range(p)
            if present[i, j]
        ]
        assert joint_step(own, tracks, SPEC) == pytest.approx(batch[i], abs=1e-5)


@pytest.mark.parametrize(
    ("own", "name"),
    [
        (OwnState((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), 3.0, 0.0), r"own.pos_ned_m\[0\]"),
        (OwnState((0.0, 0.0, 0.0), (0.0, math.inf, 0.0), 3.0, 0.0), r"own.vel_ned_mps\[1\]"),
        (OwnState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), math.nan, 0.0), "own.height_m"),
        (OwnState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 3.0, math.nan), "own.yaw_rad"),
    ],
)
def test_a_non_finite_own_value_raises_naming_it(own: OwnState, name: str) -> None:
    with pytest.raises(ObservationError, match=name):
        joint_step(own, [], SPEC)


def test_a_non_finite_track_is_left_out() -> None:
    views = read_peer_slots(
        joint_step(OWN, [track(2, (math.nan, 0.0, 0.0)), track(3, (12.0, 20.0, -3.0))], SPEC), SPEC
    )
    assert len(views) == 1 and views[0].range_m == pytest.approx(2.0, rel=1e-4)


def test_the_spec_round_trips_and_bad_specs_are_named() -> None:
    spec = JointStateSpec(k_peers=5, history=8)
    assert JointStateSpec.from_dict(spec.to_dict(), "policy.json") == spec
    with pytest.raises(ObservationError, match="missing"):
        JointStateSpec.from_dict({"k_peers": 3}, "policy.json")
    with pytest.raises(ObservationError, match="history"):
        JointStateSpec(history=0)
    with pytest.raises(ObservationError, match="peer_reach_m"):
        JointStateSpec(peer_reach_m=-1.0)
    assert JointStateSpec(k_peers=0, k_targets=0).step_dim == 9


finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.tuples(finite, finite, finite, finite, st.floats(0, 100), st.floats(0, 100)), max_size=8),
    finite,
    finite,
)
def test_every_element_is_in_minus_one_to_one(
    peers: list[tuple[float, ...]], yaw: float, speed: float
) -> None:
    own = OwnState((0.0, 0.0, -3.0), (speed, 0.0, 0.0), 3.0, yaw)
    tracks = [
        track(i, (a, b, c), (d, 0.0, 0.0), sigma=s, age_s=age) for i, (a, b, c, d, s, age) in enumerate(peers)
    ]
    step = joint_step(own, tracks, SPEC)
    assert np.all(step >= -1.0) and np.all(step <= 1.0)


def _target_ranges(step: np.ndarray) -> list[float]:
    """The ranges (m) of the filled target slots, in slot order."""
    out = []
    for j in range(SPEC.k_targets):
        s = step[SPEC.targets_at + j * TARGET_DIM : SPEC.targets_at + (j + 1) * TARGET_DIM]
        if s[0] > 0.5:
            out.append(float(SPEC.target_scale_m * s[4] / (1.0 - s[4])))
    return out


def test_target_slots_follow_the_assignment_the_env_trains_with() -> None:
    """Own at (0, 0), a peer at (0, 20); A (10, 0) and B (4, 8): B is the nearer, but the least-total-
    distance assignment gives this vehicle A (10 + 12.6 m against 8.9 + 22.4 m)."""
    own = OwnState((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 3.0, 0.0)
    peer = [track(2, (0.0, 20.0, -3.0))]
    a, b = TargetSlot((10.0, 0.0, -3.0), 0.0), TargetSlot((4.0, 8.0, -3.0), 0.0)
    ra, rb = 10.0, math.hypot(4.0, 8.0)
    assert _target_ranges(joint_step(own, peer, SPEC, [b, a])) == pytest.approx([ra], abs=1e-4)
    assert _target_ranges(joint_step(own, peer, SPEC, [a, b], target_order="nearest")) == pytest.approx(
        [rb, ra], abs=1e-4
    )
    assert _target_ranges(joint_step(own, peer, SPEC, [a, b], target_order="given")) == pytest.approx(
        [ra, rb], abs=1e-4
    )
    # The daemon's own allocation, when it gives one, fills slot 0 instead.
    assert _target_ranges(joint_step(own, peer, SPEC, [a, b], assigned=1)) == pytest.approx([rb], abs=1e-4)
    # A parked peer is not assigned: alone, this vehicle's assignment is its nearest target.
    parked = joint_step(own, peer, SPEC, [a, b], parked_peer_ids={2})
    assert _target_ranges(parked) == pytest.approx([rb], abs=1e-4)
    # More flying vehicles than targets and none left for this one: its nearest open target.
    peers = [track(2, (10.0, 1.0, -3.0)), track(3, (0.0, 20.0, -3.0))]
    assert _target_ranges(joint_step(own, peers, SPEC, [a])) == pytest.approx([ra], abs=1e-4)


def test_a_bad_target_order_or_assignment_is_named() -> None:
    own = OwnState((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 3.0, 0.0)
    a, nan = TargetSlot((10.0, 0.0, -3.0), 0.0), TargetSlot((math.nan, 0.0, -3.0), 0.0)
    with pytest.raises(ObservationError, match="target order 'first'"):
        joint_step(own, [], SPEC, [a], target_order="first")
    with pytest.raises(ObservationError, match="assigned target 2"):
        joint_step(own, [], SPEC, [a, a], assigned=2)
    with pytest.raises(ObservationError, match=r"assigned target 1 .* not finite"):
        joint_step(own, [], SPEC, [a, nan], assigned=1)
    # A non-finite target that is not the assigned one is left out; the index still means the caller's.
    step = joint_step(own, [], SPEC, [nan, a], assigned=1)
    assert _target_ranges(step) == pytest.approx([10.0], abs=1e-4)
