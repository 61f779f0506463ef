"""Distance fusion measured: relative position error of the peer tracks against the truth in the kinematic
swarm of `swarm_sim` (4 vehicles crossing among obstacles, the paper's positioning broadcast, the UWB model
of hil.sim.uwb), broadcast-only against ranges and detections fused, and through a 10 s link loss.

The numbers of the report come from `python -m tests.edge.core.swarm_sim` (60 s, three seeds); these tests
fly shorter and hold the same findings with margins.
"""

from __future__ import annotations

import functools

from edge.core.estimation.peers import PeerTrackerParams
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
    # Measured 0.77 against 0.84 m over the first 5 s, 2.11 against 3.06 m over the 10 s (seed 4; seeds
    # 1-3, 40 s with the loss at 20-30 s: 0.56-0.72 of coasting over the 10 s). The tracker's process
    # noise is a continuous white acceleration, the same whatever the step: the former per-step model
    # held the tracks at 0.57 / 1.15 m here only because its noise shrank with the 100-200 predict steps
    # a second (see edge.core.estimation.peers).
    assert fused.mean_between(15.0, 20.0) <= coasting.mean_between(15.0, 20.0)
    assert fused.mean_between(15.0, 25.0) <= 0.75 * coasting.mean_between(15.0, 25.0)
    # Back to a tenth of a metre within a second of the link's return.
    assert fused.mean_between(26.0, 30.0) <= 0.12
