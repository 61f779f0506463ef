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


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("min_separation_m = 0.0", "min_separation_m"),
        ("separation_gamma_per_s = -1.0", "separation_gamma_per_s"),
        ("separation_max_keepout_m = 1.0", "separation_max_keepout_m"),
        ("separation_keep_right = -0.5", "separation_keep_right"),
        ("separation_floor_m = -1.0", "separation_floor_m"),
    ],
)
def test_a_bad_separation_value_is_an_error_naming_the_key(line: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        parse_config(MINIMAL + f"\n[safety]\n{line}\n")
