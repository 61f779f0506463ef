"""Detections to bearings, elevations and ranges: pinhole geometry worked by hand."""

from __future__ import annotations

import math

import pytest

from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.perception.types import Detection, PerceptionConfigError

LEVEL = CameraGeometry.from_hfov(320, 240, math.radians(90), (0.0, 0.0, 0.0))  # f = 160 px
SIZES = RangeModel({"uav": 0.65, "landing_pad": 1.2})


def det(box: tuple[float, float, float, float], cls: str = "uav") -> Detection:
    return Detection(7, cls, 0.8, box)


def test_a_centred_box_is_straight_ahead_and_its_range_follows_from_its_known_size():
    # 0.65 m over 10.4 px at f = 160 px: r = 160 * 0.65 / 10.4 = 10 m.
    obs = observe(det((154.8, 114.8, 165.2, 125.2)), LEVEL, SIZES)
    assert obs.bearing_rad == pytest.approx(0.0, abs=1e-12)
    assert obs.elevation_rad == pytest.approx(0.0, abs=1e-12)
    assert obs.range_m == pytest.approx(10.0)
    # sigma = r * hypot(sigma_px / 10.4 px, relative_sigma)
    assert obs.range_sigma_m == pytest.approx(10.0 * math.hypot(SIZES.sigma_px / 10.4, SIZES.relative_sigma))
    assert (obs.t_ns, obs.class_name, obs.confidence) == (7, "uav", 0.8)


def test_right_and_up_in_the_image_are_positive_bearing_and_elevation():
    # Centre at u = 320 (image edge is 320): 45 degrees right with f = 160 px.
    obs = observe(det((300.0, 110.0, 310.0, 130.0)), LEVEL, SIZES)
    assert obs.bearing_rad == pytest.approx(math.atan2(305 - 160, 160))
    up = observe(det((150.0, 30.0, 170.0, 50.0)), LEVEL, SIZES)
    assert up.elevation_rad == pytest.approx(math.atan2(80, 160))


def test_the_mount_pitch_turns_image_rays_into_the_body_frame():
    down = CameraGeometry.from_hfov(320, 240, math.radians(90), (0.0, -0.35, 0.0))
    obs = observe(det((150.0, 110.0, 170.0, 130.0)), down, SIZES)
    assert obs.elevation_rad == pytest.approx(-0.35)
    assert obs.bearing_rad == pytest.approx(0.0, abs=1e-12)
    yawed = CameraGeometry.from_hfov(320, 240, math.radians(90), (0.0, 0.0, math.pi / 2))
    assert observe(det((150.0, 110.0, 170.0, 130.0)), yawed, SIZES).bearing_rad == pytest.approx(math.pi / 2)


def test_no_range_for_a_box_cut_by_the_image_edge_or_a_class_without_a_known_size():
    assert observe(det((0.0, 100.0, 30.0, 130.0)), LEVEL, SIZES).range_m is None
    obs = observe(det((150.0, 110.0, 170.0, 130.0), "obstacle"), LEVEL, SIZES)
    assert obs.range_m is None and obs.range_sigma_m is None


def test_bad_geometry_and_sizes_are_configuration_errors():
    with pytest.raises(PerceptionConfigError, match="hfov_rad"):
        CameraGeometry.from_hfov(320, 240, 0.0, (0.0, 0.0, 0.0))
    with pytest.raises(PerceptionConfigError, match="uav"):
        RangeModel({"uav": -1.0})
