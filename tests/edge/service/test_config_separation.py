"""The separation keys of `[safety]`: read into the core's SafetyParams, bad values named by key."""

from __future__ import annotations

import pytest

from edge.service.config import ConfigError, parse_config
from tests.edge.service.configs import MINIMAL


def test_separation_keys_reach_the_core() -> None:
    cfg = parse_config(MINIMAL + "\n[safety]\nmin_separation_m = 3.5\nseparation_enabled = false\n")
    params = cfg.core_config().safety
    assert params.min_separation_m == 3.5 and not params.separation_enabled
    assert parse_config(MINIMAL).core_config().safety.min_separation_m == 2.0


def test_the_walls_keys_reach_the_separation_filter() -> None:
    """`[safety] separation_obstacle_stop_m` / `_within_m` are the filter's wall limits (edge.core.separation,
    "The walls"); the defaults are the filter's own."""
    cfg = parse_config(
        MINIMAL + "\n[safety]\nseparation_obstacle_stop_m = 1.5\nseparation_obstacle_within_m = 0.0\n"
    )
    sep = cfg.core_config().safety.separation()
    assert (sep.obstacle_stop_m, sep.obstacle_within_m) == (1.5, 0.0)
    default = parse_config(MINIMAL).core_config().safety.separation()
    assert (default.obstacle_stop_m, default.obstacle_within_m) == (1.0, 5.0)


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("min_separation_m = 0.0", "min_separation_m"),
        ("separation_gamma_per_s = -1.0", "separation_gamma_per_s"),
        ("separation_max_keepout_m = 1.0", "separation_max_keepout_m"),
        ("separation_keep_right = -0.5", "separation_keep_right"),
        ("separation_floor_m = -1.0", "separation_floor_m"),
        ("separation_obstacle_stop_m = -0.5", "separation_obstacle_stop_m"),
        ("separation_obstacle_within_m = nan", "separation_obstacle_within_m"),
        ('separation_obstacle_within_m = "far"', "separation_obstacle_within_m"),
    ],
)
def test_a_bad_separation_value_is_an_error_naming_the_key(line: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        parse_config(MINIMAL + f"\n[safety]\n{line}\n")
