"""The one observation/action conversion: layout and scales, validation, scans to rangers, the model step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.core.types import ObstacleScan
from edge.policy.errors import ObservationError
from edge.policy.observation import (
    OBS_DIM,
    RAY_OFFSETS_RAD,
    NavObservation,
    ObservationSpec,
    array_to_action,
    kinematic_step,
    observation_to_array,
    ranges_from_scan,
    split_array,
)
from tests.edge.policy.policy_files import SPEC


def obs(**kw: object) -> NavObservation:
    base: dict[str, object] = {
        "ranges_m": (8.0,) * 9,
        "speed_mps": 1.5,
        "heading_rad": 0.0,
        "pos_ne_m": (0.0, 0.0),
        "goal_ne_m": (0.0, 8.0),
    }
    base.update(kw)
    return NavObservation(**base)  # type: ignore[arg-type]


def test_the_array_layout_is_rays_speed_goal_bearing_and_squashed_distance():
    a = observation_to_array(obs(ranges_m=(4.0, 8.0, 12.0, 0.0, 2.0, 8.0, 8.0, 8.0, 8.0)), SPEC)
    assert a.shape == (OBS_DIM,) and a.dtype == np.float32
    assert a[:9].tolist() == pytest.approx([0.5, 1.0, 1.0, 0.0, 0.25, 1, 1, 1, 1])
    assert a[9] == pytest.approx(0.5)
    # Goal due east while heading north: 90 deg to the right (clockwise positive).
    assert a[10] == pytest.approx(0.0, abs=1e-6) and a[11] == pytest.approx(1.0)
    assert a[12] == pytest.approx(8.0 / (8.0 + 8.0))


def test_rangers_point_left_to_right_at_pi_over_8_steps():
    assert RAY_OFFSETS_RAD[0] == pytest.approx(-math.pi / 2)
    assert RAY_OFFSETS_RAD[4] == 0.0
    assert np.diff(RAY_OFFSETS_RAD) == pytest.approx([0.125 * math.pi] * 8)


def test_split_array_inverts_the_conversion():
    o = obs(heading_rad=0.3, goal_ne_m=(5.0, -3.0), ranges_m=(1.0, 2, 3, 4, 5, 6, 7, 7.5, 8))
    ranges, speed, bearing, dist = split_array(observation_to_array(o, SPEC)[None, :], SPEC)
    assert ranges[0] == pytest.approx(o.ranges_m, abs=1e-5)
    assert speed[0] == pytest.approx(1.5, abs=1e-6)
    assert bearing[0] == pytest.approx(math.atan2(-3.0, 5.0) - 0.3, abs=1e-5)
    assert dist[0] == pytest.approx(math.hypot(5.0, 3.0), rel=1e-4)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("ranges_m", (8.0,) * 8, "8 ranges"),
        ("ranges_m", (8.0,) * 4 + (math.nan,) + (8.0,) * 4, "ranges_m[4] = nan"),
        ("ranges_m", (math.inf,) + (8.0,) * 8, "ranges_m[0] = inf"),
        ("ranges_m", (-1.0,) + (8.0,) * 8, "ranges_m[0] = -1.0"),
        ("speed_mps", math.nan, "speed_mps = nan"),
        ("speed_mps", -0.5, "speed_mps = -0.5"),
        ("heading_rad", math.inf, "heading_rad = inf"),
        ("pos_ne_m", (0.0, math.nan), "pos_ne_m[1] = nan"),
        ("goal_ne_m", (math.inf, 0.0), "goal_ne_m[0] = inf"),
    ],
)
def test_bad_observations_raise_naming_the_value(field: str, value: object, message: str):
    with pytest.raises(ObservationError, match=message.replace("[", r"\[").replace("]", r"\]")):
        observation_to_array(obs(**{field: value}), SPEC, where="test")


def scan(dists: list[float | None], angles_deg: list[float] | None = None) -> ObstacleScan:
    angles = angles_deg if angles_deg is not None else [-90.0 + 22.5 * i for i in range(9)]
    return ObstacleScan(0, tuple(math.radians(a) for a in angles), tuple(dists), 20.0)


def test_a_scan_maps_onto_the_nine_rangers_clipped_to_reach():
    got = ranges_from_scan(scan([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 20.0, 9.0]), SPEC)
    assert got == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 8.0)


def test_a_scan_in_another_order_still_maps_by_angle():
    angles = [-90.0 + 22.5 * i for i in range(9)][::-1]
    got = ranges_from_scan(scan([float(i) for i in range(9)], angles), SPEC)
    assert got == tuple(float(8 - i) for i in range(9))


def test_dropouts_and_missing_rays_raise_naming_the_rangers():
    with pytest.raises(ObservationError, match=r"rangers \[2\]"):
        ranges_from_scan(scan([1.0, 1.0, None, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]), SPEC)
    # The MAVLink decoder drops an "unknown" element entirely: the ranger is then missing.
    angles = [-90.0 + 22.5 * i for i in range(9) if i != 6]
    with pytest.raises(ObservationError, match=r"rangers \[6\]"):
        ranges_from_scan(scan([1.0] * 8, angles), SPEC)
    with pytest.raises(ObservationError, match="not finite"):
        ranges_from_scan(scan([1.0, math.nan] + [1.0] * 7), SPEC)


def test_actions_scale_clip_and_refuse_non_finite_values():
    a = array_to_action(np.array([1.0, -0.5]), SPEC)
    assert a.heading_change_rad == pytest.approx(0.1 * math.pi) and a.accel_mps2 == pytest.approx(-1.0)
    assert array_to_action(np.array([3.0, 9.0]), SPEC).accel_mps2 == pytest.approx(2.0)
    with pytest.raises(ObservationError, match="not finite"):
        array_to_action(np.array([math.nan, 0.0]), SPEC)
    with pytest.raises(ObservationError, match="shape"):
        array_to_action(np.array([0.0, 0.0, 0.0]), SPEC)


def test_the_model_turns_first_then_moves_along_the_new_heading():
    w, v, p = kinematic_step(np.array([0.0]), np.array([2.9]), np.zeros((1, 2)), np.array([[1.0, 1.0]]), SPEC)
    assert w[0] == pytest.approx(0.1 * math.pi)
    assert v[0] == pytest.approx(3.0)  # clipped at max_speed_mps
    assert p[0] == pytest.approx([3.0 * 0.2 * math.cos(w[0]), 3.0 * 0.2 * math.sin(w[0])])


def test_a_spec_with_a_bad_value_is_refused():
    with pytest.raises(ObservationError, match="reach_m = -1"):
        ObservationSpec(-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    with pytest.raises(ObservationError, match="missing"):
        ObservationSpec.from_dict({"reach_m": 1.0}, "test")


def test_the_training_environment_uses_this_same_conversion():
    import hil.learn.nav.env as env
    from edge.policy import observation

    assert env.features is observation.features and env.kinematic_step is observation.kinematic_step
