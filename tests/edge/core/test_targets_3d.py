"""Targets of unknown height: each detection a 3-D point along its ray (edge.core.estimation.geolocation),
the target map's 3-D tracks triangulating them (edge.core.estimation.targets). A ball on a post and one on
the ground, seen from two places, converge to where they are, height included; from one place the
height stays as unsure as its ray says; bad rays are refused and counted; the peer link's float16 copy of
an elongated covariance stays usable."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from edge.core.estimation.common import Source, Verdict, rotation_ned_from_body
from edge.core.estimation.geolocation import (
    CapturePose,
    GeolocationParams,
    GroundFix,
    TargetGeolocator,
    geolocate,
)
from edge.core.estimation.targets import TargetMap, TargetMapParams
from edge.core.types import AttitudeReading, Detection, GeoObservation, TargetObservation
from edge.perception.geometry import CameraGeometry, RangeModel, observe
from edge.swarm.messages import TargetReports, decode, encode

S = 1_000_000_000
F = 160.0  # the swarm camera: 90 degrees across 320 px
MOUNT = (0.0, -math.pi / 4, 0.0)
OFFSET = (0.10, 0.0, 0.05)
GEOM = CameraGeometry(320, 240, F, F, 160.0, 120.0, MOUNT)
RANGES = RangeModel({"target": 1.0})  # a 1 m ball
PARAMS = GeolocationParams(focal_px=F, mount_euler_rad=MOUNT, camera_offset_body_m=OFFSET)
_FRD_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def detection(
    target_ned: tuple[float, float, float],
    pos_ned: tuple[float, float, float],
    euler: tuple[float, float, float],
    t_ns: int,
    rng: np.random.Generator,
) -> TargetObservation:
    """The pinhole image of a 1 m ball at target_ned from a vehicle at pos_ned (its box centre 0.5 px
    noisy, its size 5 % noisy), as the detector's observation."""
    r_nb = rotation_ned_from_body(euler)
    cam = np.asarray(pos_ned) + r_nb @ np.asarray(OFFSET)
    d_body = r_nb.T @ (np.asarray(target_ned) - cam)
    c = _FRD_FROM_CV.T @ (rotation_ned_from_body(MOUNT).T @ d_body)
    assert c[2] > 0
    u = F * c[0] / c[2] + 160.0 + rng.normal(0, 0.5)
    v = F * c[1] / c[2] + 120.0 + rng.normal(0, 0.5)
    # The box's side as observe reads it: f |ray| S / D, the off-axis ray (x, y, 1) stretching it.
    side = F * float(np.linalg.norm(c / c[2])) * 1.0 / float(np.linalg.norm(c)) * (1 + rng.normal(0, 0.05))
    box = (u - side / 2, v - side / 2, u + side / 2, v + side / 2)
    return observe(Detection(t_ns, "target", 0.9, box), GEOM, RANGES)


def fly_past(
    target_ned: tuple[float, float, float], starts: list[tuple[float, float]], seed: int, frames: int = 15
) -> tuple[TargetMap, list[GroundFix]]:
    """Vehicles at 6 m fly towards the target at 2 m/s from each start, 5 Hz frames, yawed along their
    track; every fix into one map (each vehicle an observer), in time order."""
    rng = np.random.default_rng(seed)
    m = TargetMap(TargetMapParams(), 1, range(1, len(starts) + 1))
    fixes: list[GroundFix] = []
    seq = 0
    for k in range(frames):
        t = k * S // 5
        for v, (n0, e0) in enumerate(starts, start=1):
            yaw = math.atan2(target_ned[1] - e0, target_ned[0] - n0)
            pos = (n0 + 0.4 * k * math.cos(yaw), e0 + 0.4 * k * math.sin(yaw), -6.0)
            euler = (float(rng.normal(0, 0.01)), float(rng.normal(0, 0.01)), yaw + float(rng.normal(0, 0.02)))
            obs = detection(target_ned, pos, euler, t, rng)
            fix = geolocate(obs, CapturePose(t, pos[:2], 6.0, euler), PARAMS)
            assert isinstance(fix, GroundFix), fix
            fixes.append(fix)
            p, cov = fix.ned()
            seq += 1
            m.update([GeoObservation(t, v, seq, p, cov, 0.9)])
    return m, fixes


@pytest.mark.parametrize(("name", "height_m"), [("post", 2.5), ("ground", 0.5)])
def test_a_target_seen_from_two_places_converges_to_its_true_3d_position(name: str, height_m: float) -> None:
    """A 1 m ball on a 2 m post (centre 2.5 m up) and one on the ground (0.5 m), the height told to
    nobody: two vehicles, 90 degrees apart, 14 m out, fly towards it. One track, within 0.25 m of it
    horizontally and 0.25 m in height, its error inside its own covariance; a single fix from 14 m lies
    inside its own; the same ray cut with the 0.5 m plane (the old default) lands metres off the post,
    its covariance sure of it."""
    target = (20.0, 20.0, -height_m)
    for seed in (1, 2, 3):
        m, _ = fly_past(target, [(6.0, 20.0), (20.0, 6.0)], seed)
        tracks = m.confirmed()
        assert len(tracks) == 1, (name, seed, [t.pos_ned_m for t in tracks])
        tr = tracks[0]
        err = np.asarray(tr.pos_ned_m) - np.asarray(target)
        assert math.hypot(err[0], err[1]) < 0.25 and abs(err[2]) < 0.25, (name, seed, err)
        assert tr.observers == {1, 2}
        P = np.asarray(tr.pos_cov_ne_m2)
        assert float(err[:2] @ np.linalg.solve(P, err[:2])) < 13.8, (name, seed, err, P)  # 99.9 %, 2 dof
        assert abs(err[2]) < 3.5 * tr.down_sigma_m + 0.05, (name, seed, err, tr.down_sigma_m)
    plane = replace(PARAMS, target_height_m=0.5)
    rng = np.random.default_rng(9)
    obs = detection(target, (6.0, 20.0, -6.0), (0.0, 0.0, 0.0), 0, rng)
    cut = geolocate(obs, CapturePose(0, (6.0, 20.0), 6.0, (0.0, 0.0, 0.0)), plane)
    ray = geolocate(obs, CapturePose(0, (6.0, 20.0), 6.0, (0.0, 0.0, 0.0)), PARAMS)
    assert isinstance(cut, GroundFix) and isinstance(ray, GroundFix)
    p, cov = ray.ned()
    e = np.asarray(p) - np.asarray(target)
    assert float(e @ np.linalg.solve(np.asarray(cov), e)) < 11.3  # one fix: inside its covariance (99 %)
    if name == "post":  # cut on the wrong plane: metres off, and sure of it (the ghosts' cause)
        e2 = np.asarray(cut.pos_ne_m) - np.asarray(target[:2])
        assert math.hypot(*e2) > 2.0 and float(e2 @ np.linalg.solve(np.asarray(cut.cov_ne_m2), e2)) > 50


def test_from_one_place_the_height_stays_as_unsure_as_the_ray() -> None:
    """A degenerate baseline: one vehicle hovering, 30 frames of a post target from one place. The rays
    all coincide, so only the size-based ranges place the target along them: the track's height sigma
    stays what they allow (above 0.1 m) and its error lies inside it, where two viewpoints bring it under
    0.05 m."""
    target = (20.0, 20.0, -2.5)
    rng = np.random.default_rng(4)
    m = TargetMap(TargetMapParams(), 1, (1,))
    for k in range(30):
        t = k * S // 5
        obs = detection(target, (12.0, 20.0, -6.0), (0.0, 0.0, 0.0), t, rng)
        fix = geolocate(obs, CapturePose(t, (12.0, 20.0), 6.0, (0.0, 0.0, 0.0)), PARAMS)
        assert isinstance(fix, GroundFix)
        p, cov = fix.ned()
        m.update([GeoObservation(t, 1, k, p, cov, 0.9)])
    (one,) = m.confirmed()
    assert one.down_sigma_m > 0.1, one.down_sigma_m
    assert abs(one.pos_ned_m[2] - target[2]) < 3 * one.down_sigma_m, one
    two, _ = fly_past(target, [(6.0, 20.0), (20.0, 6.0)], 4)
    assert two.confirmed()[0].down_sigma_m < 0.05


def _geolocator() -> TargetGeolocator:
    g = TargetGeolocator(PARAMS)
    for k in range(5):
        g.note_pose(k * S // 10, (0.0, 0.0), 6.0)
        g.note_attitude(AttitudeReading(k * S // 10, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    return g


@pytest.mark.parametrize(
    ("obs", "verdict"),
    [
        (TargetObservation(S // 10, "target", 0.9, math.nan, -0.8, 8.0, 2.0), Verdict.INVALID),
        (TargetObservation(S // 10, "target", 0.9, 0.0, -0.8, math.nan, 2.0), Verdict.INVALID),
        (TargetObservation(S // 10, "target", 0.9, 0.0, -0.8, 8.0, math.inf), Verdict.INVALID),
        (TargetObservation(S // 10, "target", 0.9, 0.0, -0.8, -3.0, 1.0), Verdict.INVALID),
        (TargetObservation(S // 10, "target", 0.9, 0.0, 0.05, 8.0, 2.0), Verdict.ABOVE_HORIZON),
        (TargetObservation(S // 10, "target", 0.9, 0.0, -0.03, 8.0, 2.0), Verdict.ABOVE_HORIZON),
        (TargetObservation(S // 10, "target", 0.9, 0.0, -0.8, None, None), Verdict.NO_RANGE),
    ],
)
def test_a_bad_ray_is_refused_and_counted_never_raised(obs: TargetObservation, verdict: Verdict) -> None:
    g = _geolocator()
    assert g.locate(obs) is verdict
    assert g.counts.snapshot() == {(Source.VISION, verdict): 1}


def test_a_camera_below_the_band_is_refused_and_a_range_is_kept_inside_it() -> None:
    """A camera at 0.2 m under a band starting at 0.5 m: nothing to place (out_of_range). A size-based
    range that puts the target under the ground (30 m along a ray 45 degrees down from 6 m) is kept at
    the band's bottom, its sigma unchanged; with a known height the ray is cut with its plane, range or
    none."""
    band = replace(PARAMS, min_target_height_m=0.5)
    obs = TargetObservation(0, "target", 0.9, 0.0, -0.8, 30.0, 2.0)
    assert geolocate(obs, CapturePose(0, (0.0, 0.0), 0.2, (0.0, 0.0, 0.0)), band) is Verdict.OUT_OF_RANGE
    fix = geolocate(obs, CapturePose(0, (0.0, 0.0), 6.0, (0.0, 0.0, 0.0)), PARAMS)
    assert isinstance(fix, GroundFix) and fix.target_height_m == pytest.approx(0.0, abs=1e-9)
    plane = replace(PARAMS, target_height_m=2.5)
    for o in (obs, replace(obs, range_m=None, range_sigma_m=None)):
        cut = geolocate(o, CapturePose(0, (0.0, 0.0), 6.0, (0.0, 0.0, 0.0)), plane)
        assert isinstance(cut, GroundFix) and cut.target_height_m == 2.5 and cut.pos_ned_m is None


def test_a_ray_fix_s_covariance_matches_monte_carlo_errors() -> None:
    """Errors of 2,000 fixes of one post target (pixel, attitude and size noise drawn as the model says;
    the size's 5 %, under the model's 25 %) against the fixes' own 3x3 covariance: the mean NEES of the
    fixes along the ray between 1 and 4 (3 dof: 3); under 5 % of them pass for a ground target."""
    rng = np.random.default_rng(7)
    target = np.array([8.0, 1.0, -2.5])
    pos = (0.0, 0.0, -6.0)
    nees = []
    for _ in range(2000):
        euler = (float(rng.normal(0, 0.01)), float(rng.normal(0, 0.01)), float(rng.normal(0, 0.02)))
        obs = detection((8.0, 1.0, -2.5), pos, euler, 0, rng)
        height = 6.0 + float(rng.normal(0, PARAMS.height_sigma_m))
        fix = geolocate(obs, CapturePose(0, pos[:2], height, (0.0, 0.0, 0.0)), PARAMS)
        assert isinstance(fix, GroundFix)
        if fix.pos_ned_m is None:
            continue  # cut with the ground plane: its size-based range agreed with it
        p, cov = fix.ned()
        e = np.asarray(p) - target
        nees.append(float(e @ np.linalg.solve(np.asarray(cov), e)))
    assert len(nees) > 1900
    assert 1.0 < float(np.mean(nees)) < 4.0, float(np.mean(nees))


def test_ray_fixes_survive_the_peer_link_s_float16_and_a_peer_s_map_takes_them() -> None:
    """Ray fixes' covariances are metres along the ray and centimetres across it, and the peer link's
    codec rounds covariances to float16: 300 fixes from 2.5-7 m at targets 2-12 m ahead, encoded and
    decoded, stay positive definite (the map would drop them as bad_value) and a peer's map takes them;
    a rounded matrix made indefinite is dropped and counted."""
    rng = np.random.default_rng(0)
    m = TargetMap(TargetMapParams(), 1, (1, 2))
    taken = 0
    for k in range(300):
        h, fwd = float(rng.uniform(2.5, 7.0)), float(rng.uniform(2.0, 12.0))
        target = (fwd, float(rng.uniform(-0.5, 0.5)) * fwd, -float(rng.choice([0.5, 2.5])))
        obs = detection(target, (0.0, 0.0, -h), (0.0, 0.0, 0.0), k, rng)
        fix = geolocate(obs, CapturePose(k, (0.0, 0.0), h, (0.0, 0.0, 0.0)), PARAMS)
        if not isinstance(fix, GroundFix):
            continue
        p, cov = fix.ned()
        wire = encode("targets", k, 0, 2, TargetReports((GeoObservation(k, 2, k, p, cov),)))
        got = decode("targets", bytes(wire))
        assert isinstance(got, TargetReports)
        o = replace(got.observations[0], observer_id=2)
        assert min(np.linalg.eigvalsh(np.asarray(o.cov_m2))) > 0, (h, fwd, target)
        taken += m.update([o]) != [None]
    assert taken > 250 and m.drops["bad_value"] == 0
    flat = ((1.0, 0.0, 1.5), (0.0, 1.0, 0.0), (1.5, 0.0, 1.0))  # its horizontal block fine, the 3x3 not
    assert m.update([GeoObservation(1, 2, 999, (0.0, 0.0, 0.0), flat)]) == [None]
    assert m.drops["bad_value"] == 1
