"""The peer tracker keeps each tick's transition and process noise by dt (read-only), and builds a
broadcast's (its delay does not repeat) each time: a tracker whose kept matrices are thrown away before
every input gives the same tracks, bit for bit, and a broadcast leaves the store alone."""

from __future__ import annotations

import numpy as np
import pytest

from edge.core.estimation.peers import OwnPose, PeerTracker, PeerTrackerParams, _cwna6
from edge.core.types import Cov3, PeerState

MS = 1_000_000


def cov(sigma: float) -> Cov3:
    s = sigma * sigma
    return ((s, 0.0, 0.0), (0.0, s, 0.0), (0.0, 0.0, s))


def fly(tracker: PeerTracker, forget: bool) -> list[object]:
    out: list[object] = []
    for k in range(300):
        t = k * 20 * MS
        own = OwnPose(t, (0.1 * k / 50, 0.0, -3.0), (0.1, 0.0, 0.0), cov(0.03), (0.0, 0.0, 0.0), t)
        if forget:
            for kept in (tracker._q_pairs, tracker._advance_f):
                kept.clear()
        tracker.predict_to(t)
        if k % 5 == 0:
            for p in (2, 3, 4):
                ts = t - (3 + p + k % 7) * MS  # latencies that vary: several dts kept at once
                pos = (10.0 + p + 0.2 * k / 50, 2.0 * p, -3.0)
                vel = (0.2, 0.0, 0.0)
                msg = PeerState(ts, t, ts, p, pos, vel, cov(0.05), cov(0.05), 0.0, "mission", True)
                if forget:
                    tracker._q_pairs.clear()
                tracker.update_state(msg, own)
        out.append(tracker.tracks())
    return out


@pytest.mark.parametrize("tau_s", [0.0, 2.0])
def test_kept_transitions_give_the_same_tracks_as_rebuilt_ones(tau_s: float) -> None:
    params = PeerTrackerParams(broadcast_error_tau_s=tau_s)
    kept = fly(PeerTracker(params, 1, (1, 2, 3, 4)), forget=False)
    rebuilt = fly(PeerTracker(params, 1, (1, 2, 3, 4)), forget=True)
    assert len(kept[-1]) == 3  # type: ignore[arg-type]
    assert kept == rebuilt


def test_kept_transitions_are_read_only() -> None:
    tracker = PeerTracker(PeerTrackerParams(), 1, (1, 2))
    tracker.predict_to(0)
    tracker.update_state(PeerState(0, 0, 0, 2, (5.0, 0.0, -3.0), (0.0, 0.0, 0.0), cov(0.05), cov(0.05),
                                   0.0, "mission", True))  # fmt: skip
    tracker.predict_to(20 * MS)
    (F,) = tracker._advance_f(0.02)
    assert not F.flags.writeable
    expected = np.eye(10)
    expected[0:3, 3:6] = 0.02 * np.eye(3)
    expected[7:10, 7:10] = 0.0  # no offset state (tau 0): it does not carry over
    assert np.array_equal(F, expected)


def test_broadcasts_do_not_fill_the_store() -> None:
    """Delays that never repeat (a peer's clock put on this one's) keep nothing: the store holds the ticks'
    few steps, not one matrix a broadcast."""
    tracker = PeerTracker(PeerTrackerParams(), 1, (1, 2))
    for k in range(100):
        t = k * 20 * MS
        tracker.predict_to(t)
        ts = t - 3 * MS - 137 * k  # a different delay every time
        tracker.update_state(PeerState(ts, t, ts, 2, (5.0, 0.0, -3.0), (0.0, 0.0, 0.0), cov(0.05),
                                       cov(0.05), 0.0, "mission", True))  # fmt: skip
    assert len(tracker._q_pairs) == 1
    assert len(tracker._advance_f) == 1
    assert tracker.track(2) is not None


@pytest.mark.parametrize("dt", [0.0, 1e-6, 0.0071234, 0.02, 0.1, 1.0, 3.7])
def test_a_broadcasts_process_noise_is_the_trackers_block(dt: float) -> None:
    """_cwna6, built at once, is _cwna's (pos, vel) block bit for bit."""
    tracker = PeerTracker(PeerTrackerParams(), 1, (1, 2))
    for sigma in (0.0, 0.5, 1.3, 4.0):
        block = _cwna6(sigma, dt)
        assert block.shape == (6, 6)
        assert block.tobytes() == np.ascontiguousarray(tracker._cwna(sigma, dt)[0:6, 0:6]).tobytes()
