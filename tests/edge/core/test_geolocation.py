"""Target geolocation: the ray cut against truth, its covariance against Monte Carlo errors (NEES) and
numerical Jacobians, on the bench camera's rendered frames through the committed detector, and bad inputs
dropped and counted."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from edge.core.estimation.common import EstimationError, Source, Verdict
from edge.core.estimation.geolocation import (
    CapturePose,
    GeolocationParams,
    GroundFix,
    TargetGeolocator,
    geolocate,
)
from edge.core.missions.swarm_targets import SwarmTargetsParams
from edge.core.types import AttitudeReading, Detection, TargetObservation, VisionFrame
from edge.perception.detector import OnnxDetector
from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.perception.runtime import DEFAULT_CLASSES
from hil.bench.vision import FORWARD_MOUNT, bench_camera, target_camera_spec
from hil.sim.camera import BenchCamera, Scene
from hil.sim.world import Arena, Target, World

MODEL = Path(__file__).resolve().parents[3] / "models" / "detector" / "yolov5n_bench.onnx"
SPEC = target_camera_spec(str(MODEL), MODEL.with_suffix(".onnx.sha256").read_text().split()[0])
CAM: BenchCamera = bench_camera(SPEC, FORWARD_MOUNT)
GEOM = CameraGeometry.from_hfov(
    SPEC.width_px, SPEC.height_px, math.radians(SPEC.hfov_deg), FORWARD_MOUNT.euler_rad
)
PARAMS = GeolocationParams(
    focal_px=GEOM.fx_px,
    mount_euler_rad=FORWARD_MOUNT.euler_rad,
    camera_offset_body_m=FORWARD_MOUNT.offset_body_m,
    position_sigma_m=0.05,
    target_height_m=0.5,  # the plane cut, where the height is known (the ray's 3-D fixes: test_targets_3d)
)
BALL_M = 1.0  # the target: a 1 m ball on the ground, its centre 0.5 m up
NEES_95 = 5.991  # chi-square, 2 degrees of freedom
NEES_999 = 13.816


def obs_at_pixel(u: float, v: float, t_ns: int = 0) -> TargetObservation:
    return observe(Detection(t_ns, "target", 0.9, (u - 5, v - 5, u + 5, v + 5)), GEOM, RangeModel())


def pixel_of(
    point_ned: tuple[float, float, float], pos_ned: tuple[float, float, float], euler: tuple[float, ...]
) -> NDArray[np.float64]:
    uv, z = CAM.project(CAM.pose(pos_ned, (euler[0], euler[1], euler[2])), np.array([point_ned]))
    assert z[0] > 0
    return uv[0]


def random_case(
    rng: np.random.Generator,
) -> tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]:
    """A vehicle pose and a target point in its camera's view (vehicle at 4-9 m, target 3-14 m ahead)."""
    h = float(rng.uniform(4.0, 9.0))
    yaw = float(rng.uniform(-math.pi, math.pi))
    euler = (float(rng.normal(0, 0.05)), float(rng.normal(0, 0.05)), yaw)
    fwd = float(rng.uniform(3.0, 14.0))
    lat = float(rng.uniform(-0.6, 0.6)) * fwd
    pos = (float(rng.uniform(-20, 20)), float(rng.uniform(-20, 20)), -h)
    n = pos[0] + fwd * math.cos(yaw) - lat * math.sin(yaw)
    e = pos[1] + fwd * math.sin(yaw) + lat * math.cos(yaw)
    return pos, euler, (n, e, -BALL_M / 2)


def test_a_noise_free_ray_lands_on_the_truth() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        pos, euler, tgt = random_case(rng)
        u, v = pixel_of(tgt, pos, euler)
        fix = geolocate(obs_at_pixel(u, v), CapturePose(0, pos[:2], -pos[2], euler), PARAMS, BALL_M / 2)
        assert isinstance(fix, GroundFix)
        assert fix.pos_ne_m == pytest.approx(tgt[:2], abs=1e-6)
        assert fix.range_m == pytest.approx(math.dist(pos[:2], tgt[:2]), abs=0.2)


def test_the_covariance_is_the_numerical_jacobian_of_the_cut() -> None:
    # Central differences of the cut in each input, weighted by its sigma, give the same covariance.
    pos, euler, tgt = random_case(np.random.default_rng(7))
    u0, v0 = pixel_of(tgt, pos, euler)
    height = -pos[2]
    p = GeolocationParams(
        focal_px=GEOM.fx_px,
        mount_euler_rad=FORWARD_MOUNT.euler_rad,
        camera_offset_body_m=FORWARD_MOUNT.offset_body_m,
    )

    def cut(u: float, v: float, att: tuple[float, float, float], h: float) -> NDArray[np.float64]:
        fix = geolocate(obs_at_pixel(u, v), CapturePose(0, pos[:2], h, att), p, BALL_M / 2)
        assert isinstance(fix, GroundFix)
        return np.array(fix.pos_ne_m)

    eps = 1e-5
    cols = []
    for k, sigma in ((0, p.sigma_px), (1, p.sigma_px)):
        d = [0.0, 0.0]
        d[k] = eps
        cols.append(
            sigma
            * (cut(u0 + d[0], v0 + d[1], euler, height) - cut(u0 - d[0], v0 - d[1], euler, height))
            / (2 * eps)
        )
    for k, sigma in ((0, p.roll_pitch_sigma_rad), (1, p.roll_pitch_sigma_rad), (2, p.yaw_sigma_rad)):
        plus = list(euler)
        minus = list(euler)
        plus[k] += eps
        minus[k] -= eps
        cols.append(
            sigma * (cut(u0, v0, tuple(plus), height) - cut(u0, v0, tuple(minus), height)) / (2 * eps)
        )  # type: ignore[arg-type]
    cols.append(
        p.height_sigma_m * (cut(u0, v0, euler, height + eps) - cut(u0, v0, euler, height - eps)) / (2 * eps)
    )
    j = np.column_stack(cols)
    fix = geolocate(obs_at_pixel(u0, v0), CapturePose(0, pos[:2], height, euler), p, BALL_M / 2)
    assert isinstance(fix, GroundFix)
    np.testing.assert_allclose(np.array(fix.cov_ne_m2), j @ j.T, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_errors_match_the_predicted_covariance_over_many_draws(seed: int) -> None:
    """NEES: pixel, attitude, height and position errors drawn at the params' sigmas, 400 draws a seed; the
    mean normalised error is chi-square with 2 degrees of freedom (mean 2, std of the mean 0.1)."""
    rng = np.random.default_rng(100 + seed)
    p = PARAMS
    nees = []
    for _ in range(400):
        pos, euler, tgt = random_case(rng)
        u, v = pixel_of(tgt, pos, euler) + rng.normal(0.0, p.sigma_px, 2)
        att = (
            euler[0] + rng.normal(0, p.roll_pitch_sigma_rad),
            euler[1] + rng.normal(0, p.roll_pitch_sigma_rad),
            euler[2] + rng.normal(0, p.yaw_sigma_rad),
        )
        h = -pos[2] + rng.normal(0, p.height_sigma_m)
        ne = (pos[0] + rng.normal(0, p.position_sigma_m), pos[1] + rng.normal(0, p.position_sigma_m))
        fix = geolocate(obs_at_pixel(float(u), float(v)), CapturePose(0, ne, h, att), p, BALL_M / 2)
        assert isinstance(fix, GroundFix)
        err = np.array(fix.pos_ne_m) - np.array(tgt[:2])
        nees.append(float(err @ np.linalg.solve(np.array(fix.cov_ne_m2), err)))
    mean = float(np.mean(nees))
    inside = float(np.mean(np.array(nees) < NEES_95))
    assert 1.6 < mean < 2.5, f"mean NEES {mean:.2f}"
    assert 0.92 < inside < 0.98, f"{inside:.1%} inside the 95% ellipse"


def test_detections_on_rendered_frames_lie_within_their_covariance() -> None:
    """The forward camera renders a 1 m target from 4-9 m; the committed detector finds it; the cut with
    the true pose (the covariance still carrying the params' sigmas) is within the 99.9% ellipse, and
    the whole is centimetres from the truth."""
    det = OnnxDetector(
        MODEL, SPEC.model_sha256, DEFAULT_CLASSES, conf_threshold=0.25, iou_threshold=0.45, threads=1
    )
    rng = np.random.default_rng(3)
    arena = Arena(-100.0, 100.0, -100.0, 100.0, 50.0)
    errors = []
    for i in range(12):
        pos, euler, tgt = random_case(rng)
        world = World("g", 0.0, 0.0, 0.0, arena, targets=(Target("t", "target", tgt, BALL_M),))
        frame = CAM.render(Scene(world), pos, euler)
        found = [d for d in det.detect(frame.image_bgr, i) if d.class_name == "target"]
        assert found, f"frame {i}: the detector missed the target at {tgt}"
        best = max(found, key=lambda d: d.confidence)
        fix = geolocate(
            observe(best, GEOM, RangeModel()), CapturePose(i, pos[:2], -pos[2], euler), PARAMS, BALL_M / 2
        )
        assert isinstance(fix, GroundFix)
        err = np.array(fix.pos_ne_m) - np.array(tgt[:2])
        assert float(err @ np.linalg.solve(np.array(fix.cov_ne_m2), err)) < NEES_999, f"frame {i}: {err}"
        errors.append(float(np.linalg.norm(err)))
    assert float(np.median(errors)) < 0.15


def vision_frame(t_ns: int, *obs: TargetObservation) -> VisionFrame:
    return VisionFrame(t_ns, t_ns, True, "ok", "", (), obs)


def test_the_geolocator_uses_the_pose_and_attitude_of_the_capture_time() -> None:
    pos, euler, tgt = random_case(np.random.default_rng(11))
    u, v = pixel_of(tgt, pos, euler)
    g = TargetGeolocator(PARAMS)
    ms = 1_000_000
    for k in range(10):
        t = k * 20 * ms
        # The vehicle turned after the capture at 60 ms: a frame taken late must use the old attitude.
        yaw = euler[2] if t <= 60 * ms else euler[2] + 0.5
        g.note_pose(t, (pos[0], pos[1]), -pos[2])
        g.note_attitude(AttitudeReading(t, (euler[0], euler[1], yaw), (0.0, 0.0, 0.0)))
    fixes = g.update(vision_frame(60 * ms, obs_at_pixel(u, v, 60 * ms)))
    assert len(fixes) == 1 and fixes[0].pos_ne_m == pytest.approx(tgt[:2], abs=0.02)
    assert g.counts.get(Source.VISION, Verdict.ACCEPTED) == 1
    assert g.update(vision_frame(60 * ms, obs_at_pixel(u, v, 60 * ms))) == []  # the same frame again


def test_bad_inputs_are_dropped_and_counted_never_raised() -> None:
    pos, euler, tgt = random_case(np.random.default_rng(5))
    u, v = pixel_of(tgt, pos, euler)
    good = obs_at_pixel(u, v)
    pose = CapturePose(0, pos[:2], -pos[2], euler)
    nan = math.nan
    # The pure cut: each bad input has its verdict.
    assert geolocate(good, CapturePose(0, pos[:2], -pos[2], (nan, 0.0, 0.0)), PARAMS) is Verdict.INVALID
    assert (
        geolocate(TargetObservation(0, "target", 0.9, nan, 0.1, None, None), pose, PARAMS) is Verdict.INVALID
    )
    assert geolocate(good, CapturePose(0, (nan, 0.0), 5.0, euler), PARAMS) is Verdict.INVALID
    assert (
        geolocate(good, CapturePose(0, pos[:2], 5.0, euler, ((nan, 0.0), (0.0, 1.0))), PARAMS)
        is Verdict.INVALID
    )
    # A ray through the top of the frame with the nose 40 degrees up points above the horizon.
    up = CapturePose(0, pos[:2], 5.0, (0.0, math.radians(40), 0.0))
    assert geolocate(obs_at_pixel(160.0, 5.0), up, PARAMS) is Verdict.ABOVE_HORIZON
    # A ray straight behind the camera cannot come from any pixel.
    behind = TargetObservation(0, "target", 0.9, math.pi, 0.0, None, None)
    assert geolocate(behind, pose, PARAMS) is Verdict.INVALID
    # Below the target's plane, or the cut too far away.
    assert geolocate(good, CapturePose(0, pos[:2], 0.3, euler), PARAMS) is Verdict.OUT_OF_RANGE
    # Level at 30 m, the top of the frame is 9 degrees below the horizon: the cut is 180 m away.
    shallow = CapturePose(0, pos[:2], 30.0, (0.0, 0.0, 0.0))
    assert geolocate(obs_at_pixel(160.0, 5.0), shallow, PARAMS) is Verdict.OUT_OF_RANGE

    g = TargetGeolocator(PARAMS)
    assert g.update(vision_frame(1, good)) == []  # no pose yet
    assert g.counts.get(Source.VISION, Verdict.NOT_INITIALISED) == 1
    g.note_pose(10, pos[:2], -pos[2])
    g.note_pose(20, (nan, 0.0), 5.0)  # skipped
    g.note_attitude(AttitudeReading(10, (nan, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert g.counts.get(Source.ATTITUDE, Verdict.INVALID) == 1
    assert g.update(vision_frame(11, good)) == []  # no finite attitude near the frame
    assert g.counts.get(Source.VISION, Verdict.NO_ATTITUDE) == 1
    g.note_attitude(AttitudeReading(12, euler, (0.0, 0.0, 0.0)))
    g.note_attitude(AttitudeReading(11, euler, (0.0, 0.0, 0.0)))  # older than the last
    assert g.counts.get(Source.ATTITUDE, Verdict.OUT_OF_ORDER) == 1
    weak = TargetObservation(0, "target", 0.2, good.bearing_rad, good.elevation_rad, None, None)
    other = TargetObservation(0, "uav", 0.9, good.bearing_rad, good.elevation_rad, None, None)
    nan_obs = TargetObservation(13, "target", 0.9, nan, nan, None, None)
    assert g.update(vision_frame(13, weak, other, nan_obs)) == []
    assert g.counts.get(Source.VISION, Verdict.INVALID) == 1
    assert g.update(VisionFrame(14, 14, False, "camera_stalled", "no frame")) == []
    fixes = g.update(
        vision_frame(
            15, TargetObservation(15, "target", 0.9, good.bearing_rad, good.elevation_rad, None, None)
        )
    )
    assert len(fixes) == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"focal_px": 0.0}, r"GeolocationParams\.focal_px must be > 0, got 0\.0"),
        ({"focal_px": 160.0, "sigma_px": math.nan}, r"GeolocationParams\.sigma_px must be finite"),
        ({"focal_px": 160.0, "min_ray_down": 1.5}, r"GeolocationParams\.min_ray_down must be < 1"),
        ({"focal_px": 160.0, "mount_euler_rad": (0.0, math.inf, 0.0)}, r"GeolocationParams\.mount_euler_rad"),
        ({"focal_px": 160.0, "class_name": ""}, r"GeolocationParams\.class_name"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(EstimationError, match=message):
        GeolocationParams(**kwargs)  # type: ignore[arg-type]


def test_a_target_on_a_post_is_placed_at_the_missions_known_target_height() -> None:
    """A 1 m ball on a 2 m post seen from the swarm mission's 6 m: the mission's rays cut with the ground
    ball's plane (0.5 m, the default) land metres beyond it, cut at its configured target_height_m (2.5 m)
    centimetres from it (rendered frames, the committed detector, the mission's own GeolocationParams)."""
    det = OnnxDetector(
        MODEL, SPEC.model_sha256, DEFAULT_CLASSES, conf_threshold=0.25, iou_threshold=0.45, threads=1
    )
    off, pitch = FORWARD_MOUNT.offset_body_m, FORWARD_MOUNT.euler_rad[1]
    ground = SwarmTargetsParams(
        -50, 50, -50, 50, camera_offset_body_m=off, camera_pitch_rad=pitch, target_height_m=0.5
    ).geolocation()
    post = SwarmTargetsParams(
        -50, 50, -50, 50, camera_offset_body_m=off, camera_pitch_rad=pitch, target_height_m=2.5
    ).geolocation()
    assert ground.target_height_m == 0.5 and post.target_height_m == 2.5
    rng = np.random.default_rng(5)
    arena = Arena(-100.0, 100.0, -100.0, 100.0, 50.0)
    errors: dict[float, list[float]] = {0.5: [], 2.5: []}
    for i in range(8):
        yaw = float(rng.uniform(-math.pi, math.pi))
        euler = (float(rng.normal(0, 0.05)), float(rng.normal(0, 0.05)), yaw)
        fwd = float(rng.uniform(2.5, 9.0))
        lat = float(rng.uniform(-0.5, 0.5)) * fwd
        pos = (float(rng.uniform(-20, 20)), float(rng.uniform(-20, 20)), -6.0)
        tgt = (
            pos[0] + fwd * math.cos(yaw) - lat * math.sin(yaw),
            pos[1] + fwd * math.sin(yaw) + lat * math.cos(yaw),
        )
        world = World(
            "g", 0.0, 0.0, 0.0, arena, targets=(Target("t", "target", (*tgt, -2.5), BALL_M, post_m=2.0),)
        )
        found = [
            d
            for d in det.detect(CAM.render(Scene(world), pos, euler).image_bgr, i)
            if d.class_name == "target"
        ]
        assert found, f"frame {i}: the detector missed the target on its post at {tgt}"
        obs = observe(max(found, key=lambda d: d.confidence), GEOM, RangeModel())
        for params in (ground, post):
            fix = geolocate(obs, CapturePose(i, pos[:2], 6.0, euler), params)
            assert isinstance(fix, GroundFix) and fix.target_height_m == params.target_height_m
            errors[params.target_height_m].append(math.dist(fix.pos_ne_m, tgt))
    assert float(np.median(errors[0.5])) > 2.0, errors[0.5]
    assert float(np.median(errors[2.5])) < 0.15 and max(errors[2.5]) < 0.3, errors[2.5]
