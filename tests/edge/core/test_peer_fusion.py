"""Distance fusion measured: relative position error of the peer tracks against the truth in the kinematic
swarm of `swarm_sim` (4 vehicles crossing among obstacles, the paper's positioning broadcast, the UWB model
of hil.sim.uwb), broadcast-only against ranges and detections fused, and through a 10 s link loss.

The numbers of the report come from `python -m tests.edge.core.swarm_sim` (60 s, three seeds); these tests
fly shorter and hold the same findings with margins.
"""

from __future__ import annotations

import functools

import numpy as np

from edge.core.estimation.peers import PeerTrackerParams
from edge.core.safety import SafetyParams
from hil.sim.world import builtin_world
from tests.edge.core.swarm_sim import CROSSING, FusionResult, fly

WORLD = builtin_world("obstacles")


@functools.cache
def flight(use_ranges: bool, use_vision: bool, gap: bool = False) -> FusionResult:
    if gap:
        return fly(
            WORLD, CROSSING, 30.0, seed=4, broadcast_gap_s=(15.0, 25.0), use_ranges=use_ranges,
            use_vision=use_vision, params=PeerTrackerParams(drop_after_s=60.0, broadcast_error_tau_s=0.0),
        )  # fmt: skip
    return fly(WORLD, CROSSING, 30.0, seed=4, use_ranges=use_ranges, use_vision=use_vision)


def test_fused_tracks_are_within_10_cm_of_the_truth_and_no_worse_than_broadcast_only() -> None:
    broadcast_only = flight(False, False)
    fused = flight(True, True)
    assert fused.mean_m <= 0.10, fused.mean_m
    assert fused.mean_m <= broadcast_only.mean_m, (fused.mean_m, broadcast_only.mean_m)
    # Ranges make the distance itself better: the error along the line of sight is what they measure.
    assert sum(fused.along_m) < 0.95 * sum(broadcast_only.along_m)


def test_non_line_of_sight_ranges_are_gated_and_line_of_sight_ones_are_kept() -> None:
    fused = flight(True, True)
    assert fused.nlos_ranges > 500  # the obstacles hide the vehicles from each other part of the time
    assert fused.nlos_gated >= 0.85 * fused.nlos_ranges
    assert fused.los_gated <= 0.01 * (fused.ranges - fused.nlos_ranges)


def test_during_a_link_loss_ranges_and_detections_keep_the_tracks_far_closer_than_coasting() -> None:
    coasting = flight(False, False, gap=True)
    fused = flight(True, True, gap=True)
    # Measured 0.60 against 0.84 m over the first 5 s, 0.88 against 3.06 m over the 10 s (seed 4; seeds
    # 1-4, 40 s with the loss at 20-30 s: 1.06-1.23 against 2.85-3.05 m). Before the range update's
    # second-order term (edge.core.estimation.peers) 0.77 and 2.11 m here: a first-order update trusted
    # ranges to a track metres unsure across the line and bent it the wrong way.
    assert fused.mean_between(15.0, 20.0) <= 0.85 * coasting.mean_between(15.0, 20.0)
    assert fused.mean_between(15.0, 25.0) <= 0.5 * coasting.mean_between(15.0, 25.0)
    # Back to a tenth of a metre within a second of the link's return.
    assert fused.mean_between(26.0, 30.0) <= 0.12


def test_during_a_link_loss_the_tracks_error_stays_inside_what_the_separation_filter_allows_for() -> None:
    """The separation filter keeps out of a peer by the minimum plus k = 2 times the track's sigma
    (sqrt of its position covariance's trace, `SafetyParams.separation_sigma_k`): a track whose error
    outgrows that lets the vehicles closer than the minimum. Measured over the 10 s loss (seed 4): the
    error beyond 2 sigma at 0.27 % of the track-ticks, beyond 3 sigma at none, the mean NEES 14; with the
    first-order range update 14 % and 4.6 %, NEES 82 (seeds 1-4, 40 s: 13-16 % and 5-8 %)."""
    fused = flight(True, True, gap=True)
    t, e, sigma, nees = (np.array(a) for a in (fused.times_s, fused.errors_m, fused.sigmas_m, fused.nees))
    gap = (t >= 15.0) & (t < 25.0)
    k = SafetyParams().separation_sigma_k
    assert float(np.mean(e[gap] > k * sigma[gap])) <= 0.01
    assert float(np.mean(e[gap] > 1.5 * k * sigma[gap])) <= 0.001
    assert float(np.mean(nees[gap])) <= 30.0
    # While linked the covariance is about honest (NEES of 3 degrees of freedom: 3).
    assert float(np.mean(nees[(t < 15.0) | (t >= 26.0)])) <= 8.0
