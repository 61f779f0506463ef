"""The small swarm scenario the bench's swarm tests fly: N vehicles from a start line (or circle) cross
through the arena's centre at 2 m/s, with a lightly tuned horizontal filter and one threshold (no failed
run). `swarm_toml` writes it with the few fields the tests vary."""

from __future__ import annotations

from pathlib import Path

TEMPLATE = """
name = "{name}"
kind = "swarm"
world = "arena"
sensor_profile = "paper"
runs = 1
seed = {seed}
max_sim_s = {max_sim_s}
[vehicles]
count = {count}
layout = "{layout}"
spacing_m = {spacing_m}
targets = "through_centre"
[start]
n_m = [20.0, 22.0]
e_m = [20.0, 22.0]
[mission]
cruise_speed_mps = 2.0
arrive_radius_m = 0.2
settle_s = 1.0
[core.horizontal]
vel_sigma_mps = 0.2
accel_sigma_mps2 = 0.5
[[thresholds]]
metric = "runs.failed"
max = 0
"""


def swarm_toml(*, count: int, max_sim_s: float, layout: str, spacing_m: float, seed: int, name: str) -> str:
    return TEMPLATE.format(
        name=name, seed=seed, max_sim_s=max_sim_s, count=count, layout=layout, spacing_m=spacing_m
    )


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p
