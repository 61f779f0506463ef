"""The landing-pad estimator: camera rays cut with the ground, averaged, and every bad input refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge.core.estimation.common import EstimationError, Source, Verdict, rotation_ned_from_body
from edge.core.estimation.landing_target import LandingTargetFilter, LandingTargetParams
from edge.core.types import AttitudeReading, TargetObservation, VisionFrame

S = 1_000_000_000
PAD = (8.3, 7.9)
OFFSET = (0.02, -0.01, 0.05)


def seen(
    pos_ne: tuple[float, float], height: float, euler: tuple[float, float, float]
) -> tuple[float, float]:
    """Bearing and elevation of the pad in the body frame (the inverse of what the filter computes)."""
    r_nb = rotation_ned_from_body(euler)
    cam = np.array([pos_ne[0], pos_ne[1], -height]) + r_nb @ np.array(OFFSET)
    body = r_nb.T @ (np.array([PAD[0], PAD[1], 0.0]) - cam)
    return math.atan2(body[1], body[0]), math.atan2(-body[2], math.hypot(body[0], body[1]))


def frame(
    t_s: float, bearing: float, elevation: float, confidence: float = 0.8, cls: str = "landing_pad"
) -> VisionFrame:
    t = round(t_s * S)
    obs = TargetObservation(t, cls, confidence, bearing, elevation, None, None)
    return VisionFrame(t + 50_000_000, t, True, "ok", "", (), (obs,))


def filt(**kw: object) -> LandingTargetFilter:
    return LandingTargetFilter(LandingTargetParams(camera_offset_body_m=OFFSET, **kw), (8.0, 8.0))  # type: ignore[arg-type]


def feed_pose(
    f: LandingTargetFilter, t_s: float, pos: tuple[float, float], h: float, euler: tuple[float, float, float]
) -> None:
    f.note_pose(round(t_s * S), pos, h)
    f.note_attitude(AttitudeReading(round(t_s * S), euler, (0.0, 0.0, 0.0)))


def test_one_detection_puts_the_pad_where_it_is_whatever_the_attitude():
    f = filt()
    pos, h, euler = (7.6, 8.5), 2.7, (0.06, -0.05, 2.3)
    feed_pose(f, 1.0, pos, h, euler)
    assert f.update(frame(1.0, *seen(pos, h, euler))) is Verdict.INITIALISED
    est = f.estimate
    assert est is not None and est.measurements == 1 and not f.ready
    assert est.pos_ne_m == pytest.approx(PAD, abs=1e-9)


def test_noisy_detections_average_down_and_the_estimate_becomes_ready():
    rng = np.random.default_rng(5)
    f = filt()
    sigmas = []
    for i in range(30):
        t = 1.0 + 0.1 * i
        pos = (8.0 + 0.2 * math.sin(i), 8.0 - 0.1 * math.cos(i))
        euler = (0.03 * rng.standard_normal(), 0.03 * rng.standard_normal(), 0.5)
        feed_pose(f, t, pos, 3.0, euler)
        b, e = seen(pos, 3.0, euler)
        verdict = f.update(frame(t, b + 0.008 * rng.standard_normal(), e + 0.008 * rng.standard_normal()))
        assert verdict in (Verdict.INITIALISED, Verdict.ACCEPTED)
        sigmas.append(f.estimate.sigma_m)  # type: ignore[union-attr]
    est = f.estimate
    assert f.ready and est is not None and est.measurements == 30
    assert math.hypot(est.pos_ne_m[0] - PAD[0], est.pos_ne_m[1] - PAD[1]) < 0.01
    assert sigmas[-1] < sigmas[0] / 3


def test_the_pose_and_attitude_nearest_the_capture_time_are_used_not_the_latest():
    f = filt()
    euler = (0.0, 0.0, 0.0)
    feed_pose(f, 1.00, (7.5, 8.0), 3.0, euler)
    feed_pose(f, 1.02, (7.6, 8.0), 3.0, euler)
    b, e = seen((7.5, 8.0), 3.0, euler)
    f.update(frame(1.0, b, e))  # captured at 1.00 s, when the vehicle was at 7.5
    assert f.estimate.pos_ne_m == pytest.approx(PAD, abs=1e-9)  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("what", "verdict"),
    [
        ("nan_bearing", Verdict.INVALID),
        ("inf_elevation", Verdict.INVALID),
        ("too_low", Verdict.OUT_OF_RANGE),
        ("no_attitude", Verdict.NO_ATTITUDE),
        ("no_pose", Verdict.NOT_INITIALISED),
        ("stale_pose", Verdict.NOT_INITIALISED),
        ("far_from_expected", Verdict.GATE),
        ("near_horizon", Verdict.TILT),
    ],
)
def test_a_bad_measurement_is_refused_counted_and_leaves_no_estimate(what: str, verdict: Verdict):
    f = filt()
    pos, h, euler = (7.8, 8.1), 2.5, (0.0, 0.0, 0.0)
    b, e = seen(pos, h, euler)
    if what == "too_low":
        h = 0.5
        b, e = seen(pos, h, euler)
    if what != "no_pose":
        f.note_pose(round((0.0 if what == "stale_pose" else 1.0) * S), pos, h)
    if what != "no_attitude":
        f.note_attitude(AttitudeReading(S, euler, (0.0, 0.0, 0.0)))
    if what == "nan_bearing":
        b = math.nan
    if what == "inf_elevation":
        e = math.inf
    if what == "far_from_expected":
        f.expected_ne_m = (12.0, 8.0)
    if what == "near_horizon":
        e = math.radians(10.0)  # 80 degrees off the vertical
    assert f.update(frame(1.0, b, e)) is verdict
    assert f.estimate is None and f.counts.get(Source.VISION, verdict) == 1


def test_frames_without_the_pad_unhealthy_frames_and_repeats_change_nothing():
    f = filt()
    pos, h, euler = (8.0, 8.0), 3.0, (0.0, 0.0, 0.0)
    feed_pose(f, 1.0, pos, h, euler)
    b, e = seen(pos, h, euler)
    assert f.update(None) is None
    assert f.update(VisionFrame(S, S, False, "camera_stalled", "no frame for 1.2 s")) is None
    assert f.update(frame(1.0, b, e, cls="target")) is None
    assert f.update(frame(1.01, b, e, confidence=0.3)) is None
    first = frame(1.02, b, e)
    assert f.update(first) is Verdict.INITIALISED
    assert f.update(first) is None  # the core hands the latest frame to every tick: taken once
    assert f.estimate.measurements == 1  # type: ignore[union-attr]


def test_the_tally_says_where_the_pad_is_and_what_became_of_every_detection():
    f = filt()
    assert f.tally() == "landing pad never located; detections used 0, refused 0"
    pos, h, euler = (8.0, 8.0), 3.0, (0.0, 0.0, 0.0)
    feed_pose(f, 1.0, pos, h, euler)
    f.update(frame(1.0, *seen(pos, h, euler)))
    f.update(frame(1.05, *seen(pos, h, euler)))
    f.update(frame(1.1, 0.0, 0.2))  # a ray near the horizon
    f.update(frame(1.2, math.nan, 0.0))
    text = f.tally()
    assert text.startswith("landing pad at (8.30, 7.90) m, 0.32 m from the configured point, sigma ")
    assert text.endswith("from 2 measurements; detections used 2, refused 2 (invalid 1, tilt 1)")


def test_an_outlier_is_gated_and_a_moved_pad_restarts_the_estimate_after_repeated_refusals():
    f = filt(reset_after_rejections=3)
    euler = (0.0, 0.0, 0.0)
    for i in range(6):
        feed_pose(f, 1 + 0.1 * i, (8.0, 8.0), 3.0, euler)
        f.update(frame(1 + 0.1 * i, *seen((8.0, 8.0), 3.0, euler)))
    assert f.ready
    # The same pad seen from 1 m further north than the vehicle thinks it is: 1 m off the estimate.
    verdicts = []
    for i in range(5):
        t = 2 + 0.1 * i
        feed_pose(f, t, (8.0, 8.0), 3.0, euler)
        verdicts.append(f.update(frame(t, *seen((7.0, 8.0), 3.0, euler))))
    assert verdicts[:3] == [Verdict.GATE] * 3
    assert verdicts[3] is Verdict.INITIALISED and verdicts[4] is Verdict.ACCEPTED
    assert f.estimate.pos_ne_m == pytest.approx((PAD[0] + 1.0, PAD[1]), abs=1e-9)  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("kw", "names"),
    [
        ({"min_height_m": math.nan}, "min_height_m"),
        ({"angle_sigma_rad": -0.01}, "angle_sigma_rad"),
        ({"min_height_m": 5.0, "max_height_m": 4.0}, "min_height_m"),
        ({"min_confidence": 1.5}, "min_confidence"),
        ({"class_name": ""}, "class_name"),
        ({"camera_offset_body_m": (0.0, math.inf, 0.0)}, "camera_offset_body_m"),
    ],
)
def test_wrong_parameters_are_refused_naming_the_field(kw: dict[str, object], names: str):
    with pytest.raises(EstimationError, match=names):
        LandingTargetParams(**kw)  # type: ignore[arg-type]


def test_an_expected_point_that_is_not_finite_is_refused():
    with pytest.raises(EstimationError, match="expected_ne_m"):
        LandingTargetFilter(LandingTargetParams(), (math.nan, 8.0))
