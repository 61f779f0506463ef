"""Where a detected target is, with its covariance: each detection's ray placed in the local frame.

A detection's observation (`edge.perception.geometry.observe`) is a ray in the body frame, and a range
from the box's size when the class's size is known. Turned into the local NED frame with the attitude at
the frame's capture time and started at the camera (the vehicle's position at the capture plus the mount
offset), it is placed in one of two ways.

Height not known (`target_height_m` None, the default: targets on the ground and on posts mixed). The
ray is first tried against the plane of a target on the ground (`ground_target_height_m`, the centre of a
1 m ball): when the size-based range agrees with the slant range to that plane (within
`ground_agree_sigma` of its sigma), the ray is cut there, as below. Otherwise the fix is the 3-D point at
the size-based range rho along the unit ray u, kept inside the height band [min_target_height_m,
max_target_height_m]:

    p = c + rho u      P = sigma_rho^2 u u' + J_perp (pixel, attitude errors) J_perp' + camera errors

long along the ray (the detector's range error, 25 %) and thin across it (the angles' errors times rho).
The target map (edge.core.estimation.targets) fuses such points in 3-D: views from several places,
two vehicles or one that moved, triangulate the target, its height included. A ray without a range (a
box cut by the image's edge) is refused (`no_range`): its depth would be the band's prior alone, and a
prior every frame brings again is counted as many times by the map.

Height known (`target_height_m` set, a prior the user gives, or the ground hypothesis above): the ray is
cut with the horizontal plane at the target's height above the ground (a ball on the ground: its radius;
on a post: the post's top), using the fused height of the vehicle:

    r = R(roll, pitch, yaw) @ r_body            H = h_cam - h_target          (metres, H > 0)
    p_ne = cam_ne + H * r_ne / r_d              (r_d: the ray's down component)

Cut with the wrong plane, a fix is metres off and sure of it: a ball on a 2 m post cut at 0.5 m from 6 m
landed 3.40 m off (median of 40 rendered frames), and two views of it, metres apart, were two targets
(the swarm mission's ghost tracks on the JSBSim bench).

The plane cut's covariance is propagated by the Jacobian of p_ne (first order) from the independent errors
that go into it:

- the box centre's pixel error (sigma_px, per image axis): r_body = M [x, y, 1] with x = (u - cx) / f,
  M the mount's rotation to the body frame, so dr/du = R M [1/f, 0, 0] and dr/dv = R M [0, 1/f, 0];
- the attitude's error (roll, pitch, yaw sigmas): dr/dtheta = dR/dtheta @ r_body, with R = Rz Ry Rx, and
  the mount's lever arm o turning with it (the camera moves by dR/dtheta @ o);
- the height's error (sigma_h): dp/dH = r_ne / r_d;
- the vehicle's horizontal position error (its estimate's 2x2 covariance), which moves p one for one.

With dp/dr = (H / r_d) [[1, 0, -r_n / r_d], [0, 1, -r_e / r_d]]:
    P = Jr (R M S_px M^T R^T / f^2) Jr^T + Ja S_att Ja^T + sigma_h^2 j_h j_h^T + P_pos.

The ray's error grows as 1 / r_d^2: rays near the horizon are refused, as are NaN or infinite values (a
NaN or negative range too), a camera below the target's plane (or the band), a fix further than
`max_range_m`, and frames without a pose or an attitude close to their capture time. Nothing raises on
bad inputs: each detection gets a `Verdict`, counted in `counts` (`Source.VISION`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from edge.core.estimation.common import (
    NS_PER_S,
    EstimationError,
    Source,
    Verdict,
    VerdictCounts,
    is_finite,
    rotation_ned_from_body,
    validate_params,
)
from edge.core.types import AttitudeReading, TargetObservation, Vec3, VisionFrame

FloatArray = NDArray[np.float64]
Cov2 = tuple[tuple[float, float], tuple[float, float]]
Cov3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
#: One-sigma down error of a fix cut with a known plane, when its params give none (GroundFix.ned).
DOWN_SIGMA_M = 0.1
#: A ray point nearer the camera than this is not taken (metres).
MIN_RAY_RANGE_M = 0.5

# Camera FRD axes from OpenCV's optical axes (x right, y down, z forward), as edge.perception.geometry.
_FRD_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_EX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # [e_x]_x
_EY = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])  # [e_y]_x
_EZ = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # [e_z]_x


@dataclass(frozen=True, slots=True)
class GeolocationParams:
    """The camera the detections come from and the error model of one geolocation (units in the names)."""

    focal_px: float
    """The camera's focal length, pixels (square pixels): 160 for the swarm camera's 90 degrees on 320 px."""
    mount_euler_rad: Vec3 = (0.0, -math.pi / 4, 0.0)
    """The camera's FRD frame in the body frame (ZYX Euler angles): 45 degrees down by default."""
    camera_offset_body_m: Vec3 = (0.10, 0.0, 0.05)
    """Where the camera sits in the body frame (forward, right, down) from the vehicle's reference point."""
    class_name: str = "target"
    """The detector class that is geolocated (others are left to other estimators)."""
    min_confidence: float = 0.5
    """Weaker detections are not used."""
    target_height_m: float | None = None
    """Height of the target's centre above the ground when it is known (a prior: every fix is then the ray
    cut with that plane). None (the default): not known, each fix is a 3-D point along the ray (from the
    box's size-based range and the height band below) with its 3-D covariance, long along the ray, and
    the target map's tracks triangulate the height from several views."""
    min_target_height_m: float = 0.0
    max_target_height_m: float = 4.0
    """The band a target's centre is in when its height is not known (metres above the ground): a ball on
    the ground (0.5) or on a post (2-2.5). A fix's size-based range is kept inside it along the ray."""
    ground_target_height_m: float = 0.5
    ground_agree_sigma: float = 1.5
    """Without a known height, a ray whose size-based range is within ground_agree_sigma of its sigma of
    the slant range to the plane ground_target_height_m up (a target on the ground: the centre of a 1 m
    ball) is cut with that plane, as a known height would be; any other is a 3-D point along the ray.
    Seen from 6 m, 45 degrees down, a target 2.5 m up is cut 1.57 times as far on the ground plane: 2.3
    sigma of the detector's 25 % range error, so it is placed along its ray (the bench detector's ranges
    are 2-8 % short on rendered frames); one lower than 2 m (seen so) may pass for a ground target."""
    sigma_px: float = 1.0
    """One-sigma error of a box centre, per image axis: the committed detector's target box centres are off
    the projected ball centre by a std of 0.36 / 0.28 px (u / v), at most 1.3 px, on 40 bench frames from
    4-9 m (tests/edge/core/test_geolocation.py renders such frames); 1 px leaves room for blur and clutter."""
    roll_pitch_sigma_rad: float = 0.01
    """One-sigma error of the roll and of the pitch at the capture (an autopilot's: about 0.5 deg)."""
    yaw_sigma_rad: float = 0.02
    """One-sigma error of the yaw (a compass heading: about 1 deg)."""
    height_sigma_m: float = 0.1
    """One-sigma error of the height when the pose gives none."""
    position_sigma_m: float = 0.0
    """One-sigma horizontal error per axis added when the pose gives no covariance (0: none)."""
    min_ray_down: float = 0.1
    """A ray whose down component (of the unit ray) is smaller is refused: less than 6 degrees below the
    horizontal, or above it, the cut is far away and its error (as 1 / r_d^2) large."""
    max_range_m: float = 60.0
    """A cut further than this (horizontally) from the camera is refused."""
    max_age_s: float = 0.3
    """The attitude and pose used for a frame must be this close to its capture time."""
    width_px: int = 320
    height_px: int = 240
    """The image size (principal point at its centre), for `in_view`."""
    view_range_m: float = 12.0
    """`in_view` counts a point as seen only this close to the camera (3-D): the committed detector finds a
    1 m target out to 14 m from the forward camera."""
    view_margin_px: float = 10.0
    """...and this far inside the image's edges (a target cut by the edge is often missed)..."""
    view_size_m: float = 1.0
    """...plus half the target's image there (its size, metres, over its depth): a target seen whole."""

    def __post_init__(self) -> None:
        if not self.class_name:
            raise EstimationError("GeolocationParams.class_name must be a class name, got ''")
        for name in ("mount_euler_rad", "camera_offset_body_m"):
            value = getattr(self, name)
            if not (len(value) == 3 and is_finite(*value)):
                raise EstimationError(f"GeolocationParams.{name} must be 3 finite numbers, got {value!r}")
        validate_params(
            self,
            non_negative=frozenset(
                {
                    "position_sigma_m",
                    "min_confidence",
                    "min_target_height_m",
                    "max_target_height_m",
                    "ground_target_height_m",
                }
            ),
            skip=frozenset({"class_name", "mount_euler_rad", "camera_offset_body_m", "target_height_m"}),
        )
        h = self.target_height_m
        if h is not None and not (isinstance(h, int | float) and math.isfinite(h) and h >= 0):
            raise EstimationError(
                f"GeolocationParams.target_height_m must be None or a finite number >= 0, got {h!r}"
            )
        if not self.max_target_height_m > self.min_target_height_m:
            raise EstimationError(
                "GeolocationParams.max_target_height_m must be more than min_target_height_m "
                f"({self.min_target_height_m!r}), got {self.max_target_height_m!r}"
            )
        if not self.min_confidence < 1.0:
            raise EstimationError(
                f"GeolocationParams.min_confidence must be < 1, got {self.min_confidence!r}"
            )
        if not self.min_ray_down < 1.0:
            raise EstimationError(f"GeolocationParams.min_ray_down must be < 1, got {self.min_ray_down!r}")

    @property
    def view_height_m(self) -> float:
        """The height `in_view` looks at when a caller has no height of its own: the known target height,
        else a ground target's."""
        if self.target_height_m is not None:
            return self.target_height_m
        return self.ground_target_height_m


@dataclass(frozen=True, slots=True)
class CapturePose:
    """The vehicle's pose at a frame's capture: what the geolocation needs of the flight estimate.

    pos_cov_ne_m2 is the 2x2 covariance of pos_ne_m (None: GeolocationParams.position_sigma_m per axis);
    height_m is above the home ground, height_sigma_m its one sigma (None: the params' height_sigma_m).
    """

    t_ns: int
    pos_ne_m: tuple[float, float]
    height_m: float
    euler_rad: Vec3
    pos_cov_ne_m2: Cov2 | None = None
    height_sigma_m: float | None = None


@dataclass(frozen=True, slots=True)
class GroundFix:
    """One detection placed in the local frame: north/east of the target's centre and its covariance."""

    t_ns: int  # capture time of the frame
    class_name: str
    confidence: float
    pos_ne_m: tuple[float, float]
    cov_ne_m2: Cov2
    target_height_m: float  # the height of the target's centre above the ground: the plane or the estimate
    range_m: float  # horizontal distance from the camera to the fix
    pos_ned_m: Vec3 | None = None
    """The fix in 3-D (down: minus the height above the home ground) and its 3x3 covariance; None: a plane
    cut, (n, e, -target_height_m) with no correlation and `DOWN_SIGMA_M` down (`ned`)."""
    cov_ned_m2: Cov3 | None = None

    def ned(self) -> tuple[Vec3, Cov3]:
        """The fix as a 3-D point and its covariance, as the target map fuses it."""
        if self.pos_ned_m is not None and self.cov_ned_m2 is not None:
            return self.pos_ned_m, self.cov_ned_m2
        (a, b), (_, c) = self.cov_ne_m2
        v = DOWN_SIGMA_M**2
        return (
            (self.pos_ne_m[0], self.pos_ne_m[1], -self.target_height_m),
            ((a, b, 0.0), (b, c, 0.0), (0.0, 0.0, v)),
        )

    @property
    def sigma_m(self) -> float:
        """The larger one-sigma axis of the covariance ellipse."""
        (a, b), (_, c) = self.cov_ne_m2
        return math.sqrt(0.5 * (a + c) + math.sqrt(0.25 * (a - c) ** 2 + b * b))


def _d_rotation(euler_rad: Vec3) -> tuple[FloatArray, FloatArray, FloatArray]:
    """dR/droll, dR/dpitch, dR/dyaw of R = Rz(yaw) Ry(pitch) Rx(roll) (rotation_ned_from_body)."""
    r, p, y = euler_rad
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx @ _EX, rz @ _EY @ ry @ rx, _EZ @ rz @ ry @ rx


def geolocate(
    obs: TargetObservation, pose: CapturePose, params: GeolocationParams, target_height_m: float | None = None
) -> GroundFix | Verdict:
    """The ground fix of one observation from a vehicle at `pose`, or the verdict that refused it."""
    p = params
    h_t = p.target_height_m if target_height_m is None else target_height_m
    sigma_h = p.height_sigma_m if pose.height_sigma_m is None else pose.height_sigma_m
    values = (
        obs.bearing_rad,
        obs.elevation_rad,
        *pose.euler_rad,
        *pose.pos_ne_m,
        pose.height_m,
        sigma_h,
        *((h_t,) if h_t is not None else ()),
        *((obs.range_m,) if obs.range_m is not None and h_t is None else ()),
        *((obs.range_sigma_m,) if obs.range_sigma_m is not None and h_t is None else ()),
    )
    if not is_finite(*values) or (
        pose.pos_cov_ne_m2 is not None and not is_finite(*np.ravel(pose.pos_cov_ne_m2))
    ):
        return Verdict.INVALID
    ce = math.cos(obs.elevation_rad)
    d_body = np.array(
        [ce * math.cos(obs.bearing_rad), ce * math.sin(obs.bearing_rad), -math.sin(obs.elevation_rad)]
    )
    r_bm = rotation_ned_from_body(p.mount_euler_rad)
    d_cv = _FRD_FROM_CV.T @ (r_bm.T @ d_body)  # the ray in the camera's optical frame
    if d_cv[2] <= 1e-6:
        return Verdict.INVALID  # behind the camera: no pixel of it makes such a ray
    m = r_bm @ _FRD_FROM_CV  # optical -> body
    r_body = m @ (d_cv / d_cv[2])  # through (x, y, 1): its derivatives in x and y are m's first two columns
    r_nb = rotation_ned_from_body(pose.euler_rad)
    r = r_nb @ r_body
    if r[2] / float(np.linalg.norm(r)) < p.min_ray_down:
        return Verdict.ABOVE_HORIZON
    off = r_nb @ np.asarray(p.camera_offset_body_m, dtype=float)
    if h_t is None:
        if obs.range_m is None or obs.range_sigma_m is None:
            return Verdict.NO_RANGE
        if not (obs.range_m > 0 and obs.range_sigma_m > 0):
            return Verdict.INVALID
        # The ground hypothesis: where the size-based range agrees with the ray's cut with the plane of a
        # target on the ground, it is cut there (a tight fix); else the 3-D point along the ray.
        h_g = p.ground_target_height_m
        big_g = pose.height_m - float(off[2]) - h_g
        slant_g = big_g * float(np.linalg.norm(r)) / r[2]
        if not (big_g > 0 and abs(slant_g - obs.range_m) <= p.ground_agree_sigma * obs.range_sigma_m):
            return _along_ray(obs, obs.range_m, obs.range_sigma_m, pose, p, r_nb, m, r_body, r, off, sigma_h)
        h_t = h_g
    big_h = pose.height_m - float(off[2]) - h_t
    if big_h <= 0:
        return Verdict.OUT_OF_RANGE  # the camera is not above the target's plane
    k = big_h / r[2]
    rel = k * r[:2]
    rng = float(math.hypot(rel[0], rel[1]))
    if rng > p.max_range_m:
        return Verdict.OUT_OF_RANGE
    pos = (pose.pos_ne_m[0] + float(off[0] + rel[0]), pose.pos_ne_m[1] + float(off[1] + rel[1]))
    j_r = (big_h / r[2]) * np.array([[1.0, 0.0, -r[0] / r[2]], [0.0, 1.0, -r[1] / r[2]]])
    # Pixels: dr/du = R m[:, 0] / f, dr/dv = R m[:, 1] / f.
    j_px = j_r @ (r_nb @ m[:, :2]) / p.focal_px
    cov = (p.sigma_px**2) * (j_px @ j_px.T)
    # Attitude: the ray turns (dR r_body), and so does the mount's lever arm o, which moves the camera
    # sideways ((dR o)_ne) and up or down (H changes by -(dR o)_d, moving the cut by j_h per metre).
    j_h = r[:2] / r[2]
    o = np.asarray(p.camera_offset_body_m, dtype=float)
    cols = [j_r @ (d @ r_body) + (d @ o)[:2] - j_h * (d @ o)[2] for d in _d_rotation(pose.euler_rad)]
    j_att = np.column_stack(cols)
    s_att = np.diag([p.roll_pitch_sigma_rad**2, p.roll_pitch_sigma_rad**2, p.yaw_sigma_rad**2])
    cov += j_att @ s_att @ j_att.T
    cov += sigma_h**2 * np.outer(j_h, j_h)
    if pose.pos_cov_ne_m2 is not None:
        cov += np.asarray(pose.pos_cov_ne_m2, dtype=float)
    else:
        cov += p.position_sigma_m**2 * np.eye(2)
    cov = 0.5 * (cov + cov.T)
    c: Cov2 = ((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1])))
    return GroundFix(obs.t_ns, obs.class_name, obs.confidence, pos, c, h_t, rng)


def _along_ray(
    obs: TargetObservation,
    range_m: float,
    range_sigma_m: float,
    pose: CapturePose,
    p: GeolocationParams,
    r_nb: FloatArray,
    m: FloatArray,
    r_body: FloatArray,
    r: FloatArray,
    off: FloatArray,
    sigma_h: float,
) -> GroundFix | Verdict:
    """The 3-D fix of a target of unknown height: the point at range rho along the unit ray u from the
    camera c, p = c + rho u. rho is the size-based range (`range_m` > 0, with its sigma > 0: the caller
    checks), kept inside the height band (the ray between the planes at max_target_height_m and
    min_target_height_m). A detection without a range (its box cut by the image's edge, so its centre is
    not the target's either) is refused by the caller (no_range): its depth would be the band's prior
    alone, and a prior that every frame brings again is counted as many times by the map's fusion (such
    fixes, at the band's middle, pulled the bench's tracks up and gave still targets a velocity). The band
    is not fused into a ranged fix for the same reason: it only bounds it.
    The covariance:
    rho's variance along u, and across it the pixel and attitude errors at range rho (du = (I - u u') dr /
    |r|), the camera's lever arm turning with the attitude, its height and horizontal position errors."""
    norm = float(np.linalg.norm(r))
    u = r / norm
    cam = np.array([pose.pos_ne_m[0] + off[0], pose.pos_ne_m[1] + off[1], -pose.height_m + off[2]])
    h_cam = -float(cam[2])
    far = (h_cam - p.min_target_height_m) / u[2]
    near = max((h_cam - p.max_target_height_m) / u[2], MIN_RAY_RANGE_M)
    if far <= near:
        return Verdict.OUT_OF_RANGE  # the camera is not above the band
    var = range_sigma_m**2
    rho = min(max(range_m, near), far)
    rng = rho * float(math.hypot(u[0], u[1]))
    if rng > p.max_range_m:
        return Verdict.OUT_OF_RANGE
    pos = cam + rho * u
    j_r = (rho / norm) * (np.eye(3) - np.outer(u, u))  # dp/dr at fixed rho
    j_px = j_r @ (r_nb @ m[:, :2]) / p.focal_px
    cov = (p.sigma_px**2) * (j_px @ j_px.T)
    o = np.asarray(p.camera_offset_body_m, dtype=float)
    j_att = np.column_stack([j_r @ (d @ r_body) + d @ o for d in _d_rotation(pose.euler_rad)])
    s_att = np.diag([p.roll_pitch_sigma_rad**2, p.roll_pitch_sigma_rad**2, p.yaw_sigma_rad**2])
    cov += j_att @ s_att @ j_att.T
    cov += var * np.outer(u, u)
    cov[2, 2] += sigma_h**2
    if pose.pos_cov_ne_m2 is not None:
        cov[:2, :2] += np.asarray(pose.pos_cov_ne_m2, dtype=float)
    else:
        cov[:2, :2] += p.position_sigma_m**2 * np.eye(2)
    cov = 0.5 * (cov + cov.T)
    c3: Cov3 = tuple(tuple(float(x) for x in row) for row in cov)  # type: ignore[assignment]
    c2: Cov2 = ((c3[0][0], c3[0][1]), (c3[1][0], c3[1][1]))
    ned: Vec3 = (float(pos[0]), float(pos[1]), float(pos[2]))
    return GroundFix(obs.t_ns, obs.class_name, obs.confidence, (ned[0], ned[1]), c2, -ned[2], rng, ned, c3)


def in_view(
    pose: CapturePose, params: GeolocationParams, point_ne_m: tuple[float, float], height_m: float
) -> bool:
    """Whether the camera at `pose` sees a point `height_m` above the ground at point_ne_m well: in front,
    inside the image by view_margin_px and within view_range_m. The negative evidence of a target map: a
    target predicted where the camera looks, but not detected, was perhaps never there."""
    p = params
    r_nb = rotation_ned_from_body(pose.euler_rad)
    cam = np.array([pose.pos_ne_m[0], pose.pos_ne_m[1], -pose.height_m]) + r_nb @ np.asarray(
        p.camera_offset_body_m, dtype=float
    )
    d = np.array([point_ne_m[0], point_ne_m[1], -height_m]) - cam
    if not is_finite(*d) or float(np.linalg.norm(d)) > p.view_range_m:
        return False
    r_bm = rotation_ned_from_body(p.mount_euler_rad)
    c = _FRD_FROM_CV.T @ (r_bm.T @ (r_nb.T @ d))
    if c[2] <= 1e-6:
        return False
    u = p.focal_px * c[0] / c[2] + p.width_px / 2
    v = p.focal_px * c[1] / c[2] + p.height_px / 2
    m = p.view_margin_px + p.focal_px * p.view_size_m / (2 * c[2])
    return bool(m <= u <= p.width_px - m and m <= v <= p.height_px - m)


_Stamped = TypeVar("_Stamped", CapturePose, AttitudeReading)


class TargetGeolocator:
    """Ground fixes of the target detections in vision frames; feed it poses every tick and each new frame.

    Poses (position, height and their errors) and attitudes are kept for HISTORY ticks, so that a frame that
    arrives a latency after its capture is cut with the pose and attitude of the capture time.
    """

    HISTORY = 64  # 1.3 s at 50 Hz ticks: enough for a frame's latency

    def __init__(self, params: GeolocationParams) -> None:
        self.params = params
        self.counts = VerdictCounts()
        self._poses: deque[CapturePose] = deque(maxlen=self.HISTORY)
        self._attitudes: deque[AttitudeReading] = deque(maxlen=self.HISTORY)
        self._last_frame_t_ns: int | None = None

    def note_pose(
        self,
        t_ns: int,
        pos_ne_m: tuple[float, float] | None,
        height_m: float | None,
        pos_cov_ne_m2: Cov2 | None = None,
        height_sigma_m: float | None = None,
    ) -> None:
        """The position the vehicle flies on at a tick (None or non-finite: that tick is skipped)."""
        if pos_ne_m is None or height_m is None or not is_finite(*pos_ne_m, height_m):
            return
        if self._poses and t_ns <= self._poses[-1].t_ns:
            return
        self._poses.append(
            CapturePose(t_ns, pos_ne_m, height_m, (0.0, 0.0, 0.0), pos_cov_ne_m2, height_sigma_m)
        )

    def note_attitude(self, reading: AttitudeReading) -> None:
        """An attitude reading; a NaN one or one older than the last is skipped and counted."""
        if not is_finite(*reading.euler_rad):
            self.counts.add(Source.ATTITUDE, Verdict.INVALID)
            return
        if self._attitudes and reading.t_ns <= self._attitudes[-1].t_ns:
            self.counts.add(Source.ATTITUDE, Verdict.OUT_OF_ORDER)
            return
        self._attitudes.append(reading)

    def _nearest(self, seq: deque[_Stamped], t_ns: int) -> _Stamped | None:
        """The entry nearest t_ns in time (within max_age_s). Entries rise in time and frames are recent:
        walk back from the newest until the gap grows."""
        best: _Stamped | None = None
        gap = math.inf
        for x in reversed(seq):
            d = abs(x.t_ns - t_ns)
            if d > gap:
                break
            best, gap = x, d
        if best is None or gap > self.params.max_age_s * NS_PER_S:
            return None
        return best

    def capture_pose(self, t_ns: int) -> CapturePose | None:
        """The pose and attitude nearest t_ns (within max_age_s), as a frame captured then is cut with."""
        pose = self._nearest(self._poses, t_ns)
        att = self._nearest(self._attitudes, t_ns)
        if pose is None or att is None:
            return None
        return CapturePose(
            t_ns, pose.pos_ne_m, pose.height_m, att.euler_rad, pose.pos_cov_ne_m2, pose.height_sigma_m
        )

    def update(self, frame: VisionFrame | None) -> list[GroundFix]:
        """The ground fixes of a new frame's target detections (none for a frame seen before or unhealthy)."""
        if frame is None or frame.frame_t_ns == self._last_frame_t_ns:
            return []
        self._last_frame_t_ns = frame.frame_t_ns
        if not frame.healthy:
            return []
        p = self.params
        fixes: list[GroundFix] = []
        for obs in frame.observations:
            if obs.class_name != p.class_name or not obs.confidence >= p.min_confidence:
                continue
            result = self.locate(obs)
            if isinstance(result, GroundFix):
                fixes.append(result)
        return fixes

    def locate(self, obs: TargetObservation, target_height_m: float | None = None) -> GroundFix | Verdict:
        """One observation cut with the pose and attitude nearest its capture time; counted either way."""
        add = self.counts.add
        if self._nearest(self._poses, obs.t_ns) is None:
            return add(Source.VISION, Verdict.NOT_INITIALISED)
        full = self.capture_pose(obs.t_ns)
        if full is None:
            return add(Source.VISION, Verdict.NO_ATTITUDE)
        result = geolocate(obs, full, self.params, target_height_m)
        if isinstance(result, GroundFix):
            add(Source.VISION, Verdict.ACCEPTED)
            return result
        return add(Source.VISION, result)
