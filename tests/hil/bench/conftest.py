"""Small scenario files for the runner's tests: one short landing each, a few seconds of CPU."""

from __future__ import annotations

from pathlib import Path

import pytest

TINY = """
name = "tiny_landing"
kind = "landing"
description = "One short landing near the pad: the runner's tests."
world = "arena"
sensor_profile = "paper"
runs = 1
seed = 11
variants = ["fused"]
max_sim_s = 60.0

[start]
n_m = [6.0, 7.0]
e_m = [6.0, 7.0]

[mission]
arrive_radius_m = 0.2
settle_s = 1.0

[core.horizontal]
vel_sigma_mps = 0.2
accel_sigma_mps2 = 0.5

[[thresholds]]
metric = "landing_deviation_mean_abs_m.fused.x"
max = 0.25
why = "it lands near the pad"

[[thresholds]]
metric = "runs.failed"
max = 0
"""


@pytest.fixture
def tiny_scenario(tmp_path: Path) -> Path:
    p = tmp_path / "tiny_landing.toml"
    p.write_text(TINY)
    return p
