"""The committed single-agent files flown by every UAV of the swarm env (the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.learn.swarm.env import SwarmBatch, SwarmEpisode, generate_swarm_episode
from hil.learn.swarm.independent import (
    committed,
    file_controller,
    fly,
    hungarian_targets,
    nearest_free_targets,
    planner_controller,
)
from hil.learn.swarm.presets import SWARM_QUAD


def test_each_uav_heads_for_the_nearest_free_target() -> None:
    sp = SWARM_QUAD.with_agents(2)
    base = generate_swarm_episode(sp, 0)
    ep = SwarmEpisode(
        0,
        base.centers_ne_m,
        base.radii_m,
        np.zeros_like(base.present),
        np.array([[0.0, 0.0], [10.0, 0.0]]),
        np.array([[2.0, 0.0], [-15.0, 0.0]]),
        np.zeros(2),
    )
    b = SwarmBatch(sp, 1)
    b.load(0, ep)
    assert nearest_free_targets(b).tolist() == [[2.0, 0.0], [2.0, 0.0]]  # both nearest the same: greedy
    # The least total distance: 0 -> (-15, 0), 1 -> (2, 0) costs 15 + 8, the greedy pairing 2 + 25.
    assert hungarian_targets(b).tolist() == [[-15.0, 0.0], [2.0, 0.0]]
    b.taken[0, 0] = True
    assert nearest_free_targets(b).tolist() == [[-15.0, 0.0], [-15.0, 0.0]]
    b.flying[0, 0] = False  # UAV 0 parked: UAV 1 gets the one left
    assert hungarian_targets(b)[1].tolist() == [-15.0, 0.0]
    b.taken[0, 1] = True
    assert np.array_equal(nearest_free_targets(b), b.nav.pos)  # nothing left: hold
    assert np.array_equal(hungarian_targets(b), b.nav.pos)


def test_the_classical_pipeline_flies_a_pair() -> None:
    sp = SWARM_QUAD.with_agents(2)
    row = fly(sp, planner_controller(sp), episodes=3, allocation="hungarian")
    assert row["episodes"] == 3 and row["targets_taken_rate"] >= 0.5


def test_the_committed_quad_file_flies_a_pair() -> None:
    sp = SWARM_QUAD.with_agents(2)
    row = fly(sp, file_controller(sp, *committed("quad")), episodes=3, allocation="hungarian")
    assert row["episodes"] == 3 and row["targets_taken_rate"] >= 0.5
    assert 0.0 <= row["team_success_rate"] <= row["targets_taken_rate"] <= 1.0
    with pytest.raises(ConfigError, match="trained for"):
        file_controller(sp, *committed("paper"))
    with pytest.raises(ConfigError, match="allocation 'auction'"):
        fly(sp, planner_controller(sp), episodes=1, allocation="auction")
    with pytest.raises(ConfigError, match="SHA256SUMS"):
        committed("arena-x")
