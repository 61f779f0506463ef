"""The bench camera: a pinhole camera on a vehicle that renders the world with numpy/OpenCV and labels it.

Frames and conventions:

- World: the local NED frame (metres). Body: forward-right-down, ZYX Euler angles (roll, pitch, yaw).
- The camera's own forward-right-down frame sits in the body frame at `CameraMount.offset_body_m`, turned
  by `CameraMount.euler_rad` (pitch -0.35 rad looks 20 degrees down). Pixels follow OpenCV's optical frame
  (x right, y down, z forward): u = fx * x / z + cx, v = fy * y / z + cy, in continuous image coordinates
  where pixel (i, j) covers [i, i + 1) x [j, j + 1), so the image centre is (W / 2, H / 2).
- Ground-truth boxes are (x1, y1, x2, y2) in those coordinates: the projected geometry's extent clipped to
  the image. `occlusion` is the share of the object's in-frame silhouette hidden by nearer things,
  `truncation` the share of its projected box outside the image.

Rendering is a painter's algorithm over convex faces (back faces culled, near-plane clipped) on top of a
per-pixel ground plane (ray-plane intersection, a tiling procedural texture, distance haze) and a sky
gradient. Every labelled object is also drawn into an id buffer, which gives its visible pixel count.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Final

import cv2
import numpy as np
from numpy.typing import NDArray

from edge.core.estimation.common import rotation_ned_from_body  # re-exported: the bench uses the same
from hil.errors import ConfigError
from hil.sim.state import Vec3
from hil.sim.world import Cylinder, Obstacle, Target, World

if TYPE_CHECKING:
    from hil.lockstep import LockstepWorld

#: Detector classes, in label order (YOLO class index = position here). Targets map by kind;
#: every Cylinder and Box is an "obstacle"; peers (other vehicles) are "uav".
CLASS_NAMES: Final[tuple[str, ...]] = ("uav", "landing_pad", "target", "obstacle", "obstacle_marker")
CLASS_INDEX: Final[dict[str, int]] = {name: i for i, name in enumerate(CLASS_NAMES)}

FloatArray = NDArray[np.float64]
Bgr = tuple[int, int, int]

# OpenCV optical axes from a forward-right-down frame: x_cv = right, y_cv = down, z_cv = forward.
_CV_FROM_FRD: Final = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
_SHIFT: Final = 4  # fillPoly sub-pixel bits: edges land within 1/16 px of the projected geometry
_SCALE: Final = float(1 << _SHIFT)
_MAX_PX: Final = 4.0e6  # keeps near-plane-clipped vertices inside int32 after the sub-pixel shift


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (no distortion: the bench camera is ideal)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if not 8 <= value <= 8192:
                raise ConfigError(f"camera {name}: expected 8..8192 pixels, got {value}")
        for name in ("fx_px", "fy_px"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ConfigError(f"camera {name}: expected a positive focal length, got {value}")

    @classmethod
    def from_hfov(cls, width_px: int, height_px: int, hfov_rad: float) -> Intrinsics:
        """Square pixels, principal point at the image centre, the given horizontal field of view."""
        if not 0.05 < hfov_rad < 3.0:
            raise ConfigError(f"camera hfov_rad: expected 0.05..3.0 rad, got {hfov_rad}")
        f = width_px / 2 / math.tan(hfov_rad / 2)
        return cls(width_px, height_px, f, f, width_px / 2, height_px / 2)

    def matrix(self) -> FloatArray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True)
class CameraMount:
    """Where the camera sits on the vehicle: body-frame offset and the camera frame's Euler angles."""

    offset_body_m: Vec3 = (0.10, 0.0, 0.05)
    euler_rad: Vec3 = (0.0, -0.35, 0.0)


@dataclass(frozen=True, slots=True)
class Lighting:
    """Sun, ambient light, sky and haze; colours are BGR."""

    sun_azimuth_rad: float = 2.4
    sun_elevation_rad: float = 0.8
    ambient: float = 0.45
    diffuse: float = 0.6
    sky_zenith_bgr: Bgr = (200, 140, 80)
    sky_horizon_bgr: Bgr = (235, 215, 200)
    haze_bgr: Bgr = (220, 210, 200)
    haze_distance_m: float = 250.0

    def sun_dir_ned(self) -> FloatArray:
        """Unit vector from the scene towards the sun."""
        ce = math.cos(self.sun_elevation_rad)
        return np.array(
            [
                math.cos(self.sun_azimuth_rad) * ce,
                math.sin(self.sun_azimuth_rad) * ce,
                -math.sin(self.sun_elevation_rad),
            ]
        )


@dataclass(frozen=True, slots=True)
class GroundStyle:
    """The ground texture: a procedural tiling pattern `kind` seeded by `seed`, tile_m metres per tile."""

    kind: str = "grass"
    seed: int = 0
    tile_m: float = 16.0
    tint_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.kind not in GROUND_KINDS:
            raise ConfigError(f"ground kind {self.kind!r}: expected one of {', '.join(GROUND_KINDS)}")
        if not self.tile_m > 0:
            raise ConfigError(f"ground tile_m: expected a positive size, got {self.tile_m}")


@dataclass(frozen=True, slots=True)
class Peer:
    """Another vehicle in view, drawn as a quadcopter of tip-to-tip span_m."""

    name: str
    pos_ned_m: Vec3
    euler_rad: Vec3 = (0.0, 0.0, 0.0)
    span_m: float = 0.65
    color_bgr: Bgr = (40, 40, 40)


@dataclass(frozen=True, slots=True)
class Distractor:
    """Unlabelled clutter: a ground `decal` or a floating `billboard` (a jagged polygon facing the camera)."""

    kind: str
    pos_ned_m: Vec3
    size_m: float
    color_bgr: Bgr
    vertices: int = 7
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Scene:
    """What the camera can see: the world's obstacles and targets, peers, clutter, and per-object colours."""

    world: World
    peers: tuple[Peer, ...] = ()
    distractors: tuple[Distractor, ...] = ()
    # Colour per obstacle index (default: a concrete grey); lets the data generator randomise appearance.
    obstacle_colors: tuple[Bgr, ...] = ()
    target_colors: tuple[Bgr, ...] = ()


@dataclass(frozen=True, slots=True)
class GroundTruthBox:
    """One labelled object in a frame (see the module docstring for the conventions)."""

    name: str
    class_name: str
    box_xyxy_px: tuple[float, float, float, float]
    occlusion: float
    truncation: float
    visible_px: int
    distance_m: float


@dataclass(frozen=True)
class Frame:
    """A rendered image (BGR, uint8) and the ground truth of everything labelled in it."""

    image_bgr: NDArray[np.uint8]
    boxes: tuple[GroundTruthBox, ...]


# ----------------------------------------------------------------------------- meshes
@dataclass
class _Face:
    verts: FloatArray  # (n, 3) NED
    color: Bgr
    normal: FloatArray | None  # None: two-sided (normal faces the camera)


@dataclass
class _Item:
    """Something to draw: faces in drawing order rules, a label (or None), and a distance for sorting."""

    faces: list[_Face]
    label: tuple[str, str] | None  # (name, class)
    center: FloatArray
    ground: bool = False  # flat on the ground: drawn before everything standing
    layered: bool = False  # coplanar faces drawn in list order (decals on a plate), not by depth
    extra: list[tuple[FloatArray, Bgr, float]] = field(
        default_factory=list
    )  # polylines: pts, colour, width_m


def _shade(color: Bgr, k: float) -> Bgr:
    return (min(255, int(color[0] * k)), min(255, int(color[1] * k)), min(255, int(color[2] * k)))


def _ring(cn: float, ce: float, d: float, r: float, n: int) -> FloatArray:
    """n points on a horizontal circle of radius r about (cn, ce) at down = d."""
    a = np.arange(n) * (2 * math.pi / n)
    return np.stack([cn + r * np.cos(a), ce + r * np.sin(a), np.full(n, d)], axis=1)


def _cylinder_faces(o: Cylinder, color: Bgr, sides: int = 20) -> list[_Face]:
    bottom = _ring(o.center_n_m, o.center_e_m, 0.0, o.radius_m, sides)
    top = _ring(o.center_n_m, o.center_e_m, -o.height_m, o.radius_m, sides)
    faces = []
    for i in range(sides):
        j = (i + 1) % sides
        mid = (i + 0.5) * 2 * math.pi / sides
        normal = np.array([math.cos(mid), math.sin(mid), 0.0])
        faces.append(_Face(np.stack([bottom[i], bottom[j], top[j], top[i]]), color, normal))
    faces.append(_Face(top[::-1].copy(), color, np.array([0.0, 0.0, -1.0])))
    return faces


def _box_faces(
    center: FloatArray, half: tuple[float, float, float], yaw: float, color: Bgr, bottom: bool
) -> list[_Face]:
    """A box centred at center (NED), half sizes (n, e, d) before the yaw turn."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    signs = np.array([[sx, sy, sz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)], dtype=float)
    corners = center + (signs * np.asarray(half)) @ rot.T
    # Corner index = x + 2y + 4z with bit 1 meaning the +half side; z -1 is the top (up in NED).
    quads = {
        (1, 0, 0): (1, 3, 7, 5),
        (-1, 0, 0): (0, 4, 6, 2),
        (0, 1, 0): (2, 6, 7, 3),
        (0, -1, 0): (0, 1, 5, 4),
        (0, 0, -1): (0, 2, 3, 1),
        (0, 0, 1): (4, 5, 7, 6),
    }
    faces = []
    for n_local, idx in quads.items():
        if n_local == (0, 0, 1) and not bottom:
            continue
        faces.append(_Face(corners[list(idx)], color, rot @ np.asarray(n_local, dtype=float)))
    return faces


def _obstacle_item(o: Obstacle, index: int, color: Bgr) -> _Item:
    if isinstance(o, Cylinder):
        faces = _cylinder_faces(o, color)
        h = o.height_m
    else:
        h = o.height_m
        center = np.array([o.center_n_m, o.center_e_m, -h / 2])
        faces = _box_faces(center, (o.size_n_m / 2, o.size_e_m / 2, h / 2), o.yaw_rad, color, bottom=False)
    center = np.array([o.center_n_m, o.center_e_m, -h / 2])
    return _Item(faces, (f"obstacle{index}", "obstacle"), center)


_H_SHAPE: Final = np.array(
    [
        (-0.30, -0.22),
        (-0.30, -0.12),
        (-0.05, -0.12),
        (-0.05, 0.12),
        (-0.30, 0.12),
        (-0.30, 0.22),
        (0.30, 0.22),
        (0.30, 0.12),
        (0.05, 0.12),
        (0.05, -0.12),
        (0.30, -0.12),
        (0.30, -0.22),
    ]
)  # (north, east) in pad sizes: two bars along north joined across the middle


def _pad_item(t: Target, color: Bgr) -> _Item:
    n, e, d = t.pos_ned_m
    half = t.size_m / 2
    up = np.array([0.0, 0.0, -1.0])
    lift = d - 0.002  # just above the ground so the painter's order is unambiguous
    square = np.array(
        [[n - half, e - half], [n - half, e + half], [n + half, e + half], [n + half, e - half]]
    )

    def flat(pts: FloatArray) -> FloatArray:
        return np.column_stack([pts, np.full(len(pts), lift)])

    faces = [
        _Face(flat(square), color, up),
        _Face(_ring(n, e, lift, half * 0.86, 32), (235, 235, 235), up),
        _Face(_ring(n, e, lift, half * 0.74, 32), color, up),
        _Face(flat(np.array([n, e]) + _H_SHAPE * t.size_m), (245, 245, 245), up),
    ]
    return _Item(faces, (t.name, "landing_pad"), np.array([n, e, d]), ground=True, layered=True)


def _toward(cam: FloatArray, p: FloatArray) -> FloatArray:
    v = cam - p
    v[2] = 0.0
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])


def _marker_item(t: Target, cam: FloatArray) -> _Item:
    """A square plate with a 2x2 checker inside a white border, facing the camera horizontally."""
    p = np.asarray(t.pos_ned_m, dtype=float)
    nrm = _toward(cam, p)
    right = np.array([-nrm[1], nrm[0], 0.0])
    down = np.array([0.0, 0.0, 1.0])
    s = t.size_m / 2

    def quad(u0: float, u1: float, v0: float, v1: float) -> FloatArray:
        return np.stack([p + right * u + down * v for u, v in ((u0, v0), (u1, v0), (u1, v1), (u0, v1))])

    faces = [_Face(quad(-s, s, -s, s), (250, 250, 250), nrm)]
    k = s * 0.75
    faces.append(_Face(quad(-k, 0, -k, 0), (15, 15, 15), nrm))
    faces.append(_Face(quad(0, k, 0, k), (15, 15, 15), nrm))
    faces.append(_Face(quad(0, k, -k, 0), (230, 230, 230), nrm))
    faces.append(_Face(quad(-k, 0, 0, k), (230, 230, 230), nrm))
    return _Item(faces, (t.name, "obstacle_marker"), p, layered=True)


def _uav_faces(pos: FloatArray, euler: Vec3, span: float, color: Bgr) -> list[_Face]:
    """A quad-X: central body, four arms, four rotor discs, two skids; span is rotor tip to tip."""
    r_nb = rotation_ned_from_body(euler)
    rotor_r = 0.2 * span
    arm = span / 2 - rotor_r  # centre to motor axis, along the diagonal
    faces: list[_Face] = []

    def body_box(c_body: Sequence[float], half: tuple[float, float, float], yaw: float, col: Bgr) -> None:
        for f in _box_faces(np.asarray(c_body, dtype=float), half, yaw, col, bottom=True):
            faces.append(_Face(pos + f.verts @ r_nb.T, col, None if f.normal is None else r_nb @ f.normal))

    body_box((0.0, 0.0, 0.0), (0.14 * span, 0.09 * span, 0.045 * span), 0.0, color)
    for k in range(4):
        a = math.pi / 4 + k * math.pi / 2
        mid = (arm / 2 * math.cos(a), arm / 2 * math.sin(a), 0.0)
        body_box(mid, (arm / 2, 0.022 * span, 0.018 * span), a, color)
        motor = np.array([arm * math.cos(a), arm * math.sin(a), -0.04 * span])
        disc = _ring(motor[0], motor[1], motor[2], rotor_r, 16)
        faces.append(_Face(pos + disc @ r_nb.T, (175, 175, 170), None))
    for side in (-1, 1):
        body_box((0.0, side * 0.1 * span, 0.11 * span), (0.16 * span, 0.008 * span, 0.008 * span), 0.0, color)
    return faces


def _sphere_outline(center: FloatArray, radius: float, cam: FloatArray, n: int = 28) -> FloatArray | None:
    """The silhouette circle of a sphere seen from cam (points on the sphere), or None from inside it."""
    v = center - cam
    dist2 = float(v @ v)
    if dist2 <= radius * radius * 1.0001:
        return None
    dist = math.sqrt(dist2)
    w = v / dist
    ring_c = center - w * (radius * radius / dist)
    ring_r = radius * math.sqrt(1.0 - radius * radius / dist2)
    a = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(w, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(w, e1)
    t = np.arange(n) * (2 * math.pi / n)
    pts: FloatArray = ring_c + ring_r * (np.outer(np.cos(t), e1) + np.outer(np.sin(t), e2))
    return pts


# ----------------------------------------------------------------------------- ground textures
GROUND_KINDS: Final[tuple[str, ...]] = ("grass", "sand", "asphalt", "checker", "field", "snow")
_TEX_PX: Final = 256


def _tileable_noise(rng: np.random.Generator, size: int, falloff: float) -> NDArray[np.float32]:
    """Periodic 1/f^falloff noise in [0, 1]: filtering white noise in the Fourier domain makes it tile."""
    spec = np.fft.rfft2(rng.standard_normal((size, size)))
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = 1.0
    img = np.fft.irfft2(spec / f**falloff, s=(size, size))
    img -= img.min()
    img /= max(float(img.max()), 1e-9)
    return img.astype(np.float32)


@lru_cache(maxsize=64)
def ground_texture(kind: str, seed: int) -> NDArray[np.uint8]:
    """A seamless BGR texture of one of GROUND_KINDS (cached: datasets reuse a few dozen)."""
    rng = np.random.default_rng(seed)
    n = _TEX_PX
    coarse = _tileable_noise(rng, n, 1.6)[..., None]
    fine = _tileable_noise(rng, n, 0.6)[..., None]
    jitter = rng.uniform(0.8, 1.2, 3)
    if kind == "grass":
        base = np.array([40, 120, 70]) * jitter
        img = base * (0.6 + 0.6 * coarse) * (0.75 + 0.5 * fine)
    elif kind == "sand":
        base = np.array([130, 180, 205]) * jitter
        img = base * (0.8 + 0.3 * coarse) * (0.85 + 0.3 * fine)
    elif kind == "asphalt":
        img = np.full(3, 85.0) * jitter * (0.8 + 0.3 * coarse) * (0.6 + 0.8 * fine)
    elif kind == "snow":
        img = np.array([245, 240, 235]) * (0.85 + 0.15 * coarse) * (0.95 + 0.05 * fine)
    elif kind == "checker":
        y, x = np.mgrid[0:n, 0:n]
        cells = ((x // (n // 8) + y // (n // 8)) % 2)[..., None]
        a, b = np.array([170, 170, 170]) * jitter, np.array([95, 95, 95]) * jitter
        img = (a * cells + b * (1 - cells)) * (0.9 + 0.2 * fine)
    else:  # "field": crop rows
        y = np.mgrid[0:n, 0:n][0]
        rows = (0.5 + 0.5 * np.sin(y * (2 * math.pi * 16 / n)))[..., None]
        base = np.array([50, 140, 110]) * jitter
        img = base * (0.6 + 0.4 * rows) * (0.7 + 0.5 * coarse) * (0.85 + 0.3 * fine)
    tex: NDArray[np.uint8] = np.clip(img, 0, 255).astype(np.uint8)
    return tex


# ----------------------------------------------------------------------------- the camera
@dataclass(frozen=True, slots=True)
class CameraPose:
    """Camera position (NED) and the rotation from NED to the OpenCV optical frame."""

    pos_ned_m: FloatArray
    r_cv_from_ned: FloatArray


class BenchCamera:
    """A pinhole camera that renders a Scene from a vehicle pose; see the module docstring."""

    def __init__(
        self,
        intrinsics: Intrinsics,
        mount: CameraMount | None = None,
        *,
        lighting: Lighting | None = None,
        ground: GroundStyle | None = None,
        near_m: float = 0.05,
        far_m: float = 2000.0,
    ) -> None:
        if not 0 < near_m < far_m:
            raise ConfigError(f"camera near_m/far_m: expected 0 < near < far, got {near_m}, {far_m}")
        self.intrinsics = intrinsics
        self.mount = mount or CameraMount()
        self.lighting = lighting or Lighting()
        self.ground = ground or GroundStyle()
        self.near_m = near_m
        self.far_m = far_m
        k = intrinsics
        u = (np.arange(k.width_px) + 0.5 - k.cx_px) / k.fx_px
        v = (np.arange(k.height_px) + 0.5 - k.cy_px) / k.fy_px
        uu, vv = np.meshgrid(u, v)
        # Rays through pixel centres in the optical frame, z = 1: rotated per frame, never rebuilt.
        rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1).reshape(-1, 3)
        self._rays_cv = rays.astype(np.float32)
        self._ray_len = np.linalg.norm(rays, axis=1).astype(np.float32)

    # -- geometry
    def pose(self, pos_ned_m: Vec3, euler_rad: Vec3) -> CameraPose:
        """The camera's pose for a vehicle at pos_ned_m with attitude euler_rad."""
        r_nb = rotation_ned_from_body(euler_rad)
        r_bc = rotation_ned_from_body(self.mount.euler_rad)
        cam = np.asarray(pos_ned_m, dtype=float) + r_nb @ np.asarray(self.mount.offset_body_m, dtype=float)
        return CameraPose(cam, _CV_FROM_FRD @ (r_nb @ r_bc).T)

    def project(self, pose: CameraPose, points_ned: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixel coordinates (n, 2) and optical depths (n,) of NED points (depth <= 0: behind)."""
        pc = (np.asarray(points_ned, dtype=float) - pose.pos_ned_m) @ pose.r_cv_from_ned.T
        z = pc[:, 2]
        safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
        k = self.intrinsics
        uv = np.stack([k.fx_px * pc[:, 0] / safe + k.cx_px, k.fy_px * pc[:, 1] / safe + k.cy_px], axis=1)
        return uv, z

    # -- rendering
    def render(self, scene: Scene, pos_ned_m: Vec3, euler_rad: Vec3, exclude: Iterable[str] = ()) -> Frame:
        """The image the camera sees from a vehicle at pos_ned_m, euler_rad; `exclude` names peers to skip."""
        pose = self.pose(pos_ned_m, euler_rad)
        k = self.intrinsics
        h, w = k.height_px, k.width_px
        img = self._background(pose)
        ids = np.zeros((h, w), dtype=np.uint16)
        items = self._items(scene, pose, set(exclude))
        cam = pose.pos_ned_m
        # Ground clutter first, then pads on top of it, then everything standing, far to near.
        items.sort(key=lambda it: (_layer(it), -float(np.linalg.norm(it.center - cam))))
        sun = self.lighting.sun_dir_ned()
        drawn: list[tuple[_Item, int, tuple[float, float, float, float] | None, int, float]] = []
        for idx, item in enumerate(items, start=1):
            label_id = idx if item.label is not None else 0
            box, full_px, trunc = self._draw_item(img, ids, pose, item, label_id=label_id, sun=sun)
            if item.label is not None:
                drawn.append((item, label_id, box, full_px, trunc))
        boxes = []
        counts = np.bincount(ids.ravel(), minlength=len(items) + 1)
        for item, label_id, box, full_px, trunc in drawn:
            if box is None or full_px == 0 or item.label is None:
                continue
            visible = int(counts[label_id])
            boxes.append(
                GroundTruthBox(
                    name=item.label[0],
                    class_name=item.label[1],
                    box_xyxy_px=box,
                    occlusion=float(np.clip(1.0 - visible / full_px, 0.0, 1.0)),
                    truncation=trunc,
                    visible_px=visible,
                    distance_m=float(np.linalg.norm(item.center - cam)),
                )
            )
        return Frame(img, tuple(boxes))

    def _background(self, pose: CameraPose) -> NDArray[np.uint8]:
        k = self.intrinsics
        lt = self.lighting
        g = self.ground
        # float32 throughout: this runs over every pixel and is most of a frame's cost.
        # Optical -> NED for rays (u, v, 1): row j of R^T weighted by u, v, 1. Written out rather than as a
        # matmul, which goes through BLAS and its thread pool: on a busy machine that is 40x slower.
        r = pose.r_cv_from_ned.astype(np.float32)
        u, v = self._rays_cv[:, 0], self._rays_cv[:, 1]
        ray_n = u * r[0, 0] + v * r[1, 0] + r[2, 0]
        ray_e = u * r[0, 1] + v * r[1, 1] + r[2, 1]
        down = u * r[0, 2] + v * r[1, 2] + r[2, 2]
        cam = pose.pos_ned_m.astype(np.float32)
        height = float(-cam[2])
        hits = down > 1e-6 if height > 0 else np.zeros(len(down), dtype=bool)
        t = np.zeros(len(down), dtype=np.float32)
        np.divide(np.float32(height), down, out=t, where=hits)
        dist = t * self._ray_len
        hits &= dist < self.far_m
        tex = ground_texture(g.kind, g.seed)
        px_per_m = np.float32(_TEX_PX / g.tile_m)
        size = np.float32(_TEX_PX)
        map_x = (cam[1] + t * ray_e) * px_per_m
        map_y = (cam[0] + t * ray_n) * px_per_m
        # Wrap into one tile here: remap's own wrapping only reaches a tile or so beyond the edge.
        map_x -= np.floor(map_x / size) * size
        map_y -= np.floor(map_y / size) * size
        shape = (k.height_px, k.width_px)
        ground = cv2.remap(
            tex, map_x.reshape(shape), map_y.reshape(shape), cv2.INTER_LINEAR, None, cv2.BORDER_WRAP
        )
        sun = lt.sun_dir_ned()
        light = lt.ambient + lt.diffuse * max(0.0, -float(sun[2]))
        haze = 1.0 - np.exp(dist * np.float32(-1.0 / lt.haze_distance_m))
        haze = haze.reshape(shape)[..., None]
        gain = np.asarray(g.tint_bgr, np.float32) * np.float32(light)
        out = ground.astype(np.float32) * gain * (1.0 - haze) + np.asarray(lt.haze_bgr, np.float32) * haze
        # Sky: elevation of the ray above the horizon picks a zenith/horizon blend, through a lookup table.
        elev = np.clip(-down / self._ray_len * np.float32(255 / 0.6), 0, 255).astype(np.uint8)
        sky = self._sky_lut()[elev].reshape(*shape, 3)
        img: NDArray[np.uint8] = np.clip(out, 0, 255).astype(np.uint8)
        mask = ~hits.reshape(shape)
        img[mask] = sky[mask]
        return img

    def _sky_lut(self) -> NDArray[np.uint8]:
        lt = self.lighting
        s = np.linspace(0.0, 1.0, 256, dtype=np.float32)[:, None]
        lut = (
            np.asarray(lt.sky_horizon_bgr, np.float32) * (1 - s)
            + np.asarray(lt.sky_zenith_bgr, np.float32) * s
        )
        return np.asarray(lut, dtype=np.uint8)

    def _items(self, scene: Scene, pose: CameraPose, exclude: set[str]) -> list[_Item]:
        cam = pose.pos_ned_m
        items: list[_Item] = []
        for i, o in enumerate(scene.world.obstacles):
            color = scene.obstacle_colors[i] if i < len(scene.obstacle_colors) else (150, 150, 150)
            items.append(_obstacle_item(o, i, color))
        for i, t in enumerate(scene.world.targets):
            color = scene.target_colors[i] if i < len(scene.target_colors) else _DEFAULT_TARGET_COLOR[t.kind]
            if t.kind == "landing_pad":
                items.append(_pad_item(t, color))
            elif t.kind == "obstacle_marker":
                items.append(_marker_item(t, cam))
            elif t.kind == "uav":
                p = np.asarray(t.pos_ned_m, dtype=float)
                items.append(_Item(_uav_faces(p, (0.0, 0.0, 0.0), t.size_m, color), (t.name, "uav"), p))
            else:
                items.append(self._target_item(t, color, cam))
                if t.post_m > 0:
                    items.append(_post_item(t))
        for peer in scene.peers:
            if peer.name in exclude:
                continue
            p = np.asarray(peer.pos_ned_m, dtype=float)
            faces = _uav_faces(p, peer.euler_rad, peer.span_m, peer.color_bgr)
            items.append(_Item(faces, (peer.name, "uav"), p))
        for dis in scene.distractors:
            items.append(_distractor_item(dis, cam))
        return items

    @staticmethod
    def _target_item(t: Target, color: Bgr, cam: FloatArray) -> _Item:
        """A ball with a white equator band (a buoy-like marker), size_m across."""
        c = np.asarray(t.pos_ned_m, dtype=float)
        r = t.size_m / 2
        outline = _sphere_outline(c, r, cam)
        faces = [] if outline is None else [_Face(outline, color, None)]
        item = _Item(faces, (t.name, "target"), c)
        ring = _ring(c[0], c[1], c[2], r * 1.001, 32)
        front = (ring - c) @ (cam - c) > 0
        if front.any():
            # Roll so the visible arc is contiguous, then keep it as one polyline.
            start = int(np.argmin(front)) if not front.all() else 0
            ring, front = np.roll(ring, -start, axis=0), np.roll(front, -start)
            item.extra.append((ring[front], (245, 245, 245), 0.22 * r))
        return item

    def _draw_item(
        self,
        img: NDArray[np.uint8],
        ids: NDArray[np.uint16],
        pose: CameraPose,
        item: _Item,
        *,
        label_id: int,
        sun: FloatArray,
    ) -> tuple[tuple[float, float, float, float] | None, int, float]:
        """Draw one item; returns its clipped box, in-frame silhouette pixels and truncation."""
        cam = pose.pos_ned_m
        lt = self.lighting
        k = self.intrinsics
        dist = float(np.linalg.norm(item.center - cam))
        haze = 1.0 - math.exp(-dist / lt.haze_distance_m)
        polys: list[tuple[float, NDArray[np.int32], Bgr]] = []
        extent: list[FloatArray] = []
        for face in item.faces:
            to_cam = cam - face.verts[0]
            normal = face.normal
            if normal is not None:
                if float(normal @ to_cam) <= 0:
                    continue
                lambert = max(0.0, float(normal @ sun))
            else:
                lambert = abs(float(sun[2])) * 0.8
            uv, depth = self._project_clipped(pose, face.verts)
            if uv is None:
                continue
            extent.append(uv)
            kf = lt.ambient + lt.diffuse * lambert
            shaded = np.asarray(_shade(face.color, kf), dtype=float)
            hazed = shaded * (1 - haze) + np.asarray(lt.haze_bgr, dtype=float) * haze
            pts = np.round(np.clip(uv - 0.5, -_MAX_PX, _MAX_PX) * _SCALE).astype(np.int32)
            polys.append((depth, pts, (int(hazed[0]), int(hazed[1]), int(hazed[2]))))
        if not extent:
            return None, 0, 0.0
        allpts = np.concatenate(extent)
        x0, y0 = allpts.min(axis=0)
        x1, y1 = allpts.max(axis=0)
        cx0, cy0 = max(0.0, float(x0)), max(0.0, float(y0))
        cx1, cy1 = min(float(k.width_px), float(x1)), min(float(k.height_px), float(y1))
        if cx1 <= cx0 or cy1 <= cy0:
            return None, 0, 0.0
        full_area = max(float((x1 - x0) * (y1 - y0)), 1e-9)
        trunc = float(np.clip(1.0 - (cx1 - cx0) * (cy1 - cy0) / full_area, 0.0, 1.0))
        if not item.layered:
            polys.sort(key=lambda p: -p[0])
        rx0, ry0 = int(cx0), int(cy0)
        rx1, ry1 = min(k.width_px, math.ceil(cx1) + 1), min(k.height_px, math.ceil(cy1) + 1)
        mask = np.zeros((ry1 - ry0, rx1 - rx0), dtype=np.uint8)
        roi_shift = np.array([rx0, ry0], dtype=np.int32) * int(_SCALE)
        for _, pts, col in polys:
            cv2.fillPoly(img, [pts], col, cv2.LINE_8, _SHIFT)
            # Unlabelled clutter writes 0, so whatever it covers counts as occluded.
            cv2.fillPoly(ids, [pts], label_id, cv2.LINE_8, _SHIFT)
            if label_id:
                cv2.fillPoly(mask, [pts - roi_shift], 1, cv2.LINE_8, _SHIFT)
        for pts3, col, width_m in item.extra:
            uv, z = self.project(pose, pts3)
            if (z <= self.near_m).any() or len(uv) < 2:
                continue
            width_px = max(1, round(k.fx_px * width_m / max(float(z.mean()), self.near_m)))
            line = np.round((uv - 0.5) * _SCALE).astype(np.int32)
            cv2.polylines(img, [line], False, col, width_px, cv2.LINE_AA, _SHIFT)
        full_px = int(mask.sum()) if label_id else 0
        return (cx0, cy0, cx1, cy1), full_px, trunc

    def _project_clipped(self, pose: CameraPose, verts: FloatArray) -> tuple[FloatArray | None, float]:
        """Project a convex polygon, clipping it at the near plane; None when nothing is in front."""
        pc = (verts - pose.pos_ned_m) @ pose.r_cv_from_ned.T
        near = self.near_m
        if (pc[:, 2] < near).any():
            pc = _clip_near(pc, near)
            if len(pc) < 3:
                return None, 0.0
        k = self.intrinsics
        uv = np.stack(
            [k.fx_px * pc[:, 0] / pc[:, 2] + k.cx_px, k.fy_px * pc[:, 1] / pc[:, 2] + k.cy_px], axis=1
        )
        return uv, float(pc[:, 2].mean())


_DEFAULT_TARGET_COLOR: Final[dict[str, Bgr]] = {
    "uav": (40, 40, 40),
    "landing_pad": (70, 70, 70),
    "target": (20, 110, 240),
    "obstacle_marker": (250, 250, 250),
}


_POST_COLOR: Final[Bgr] = (60, 75, 90)


def _post_item(t: Target) -> _Item:
    """The unlabelled pole a raised target stands on: a thin box from the ground up to the ball's bottom."""
    n, e, d = t.pos_ned_m
    top = min(t.post_m, max(-d - t.size_m / 2, 0.01))
    half = max(0.03, 0.08 * t.size_m)
    center = np.array([n, e, -top / 2])
    return _Item(_box_faces(center, (half, half, top / 2), 0.0, _POST_COLOR, bottom=False), None, center)


def _layer(item: _Item) -> int:
    if item.ground:
        return 0 if item.label is None else 1
    return 2


def _clip_near(pc: FloatArray, near: float) -> FloatArray:
    """Sutherland-Hodgman against the plane z = near (optical frame)."""
    out: list[FloatArray] = []
    n = len(pc)
    for i in range(n):
        a, b = pc[i], pc[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _distractor_item(dis: Distractor, cam: FloatArray) -> _Item:
    rng = np.random.default_rng(dis.seed)
    a = np.sort(rng.uniform(0, 2 * math.pi, max(3, dis.vertices)))
    r = dis.size_m / 2 * rng.uniform(0.45, 1.0, len(a))
    p = np.asarray(dis.pos_ned_m, dtype=float)
    if dis.kind == "decal":
        verts = np.column_stack([p[0] + r * np.cos(a), p[1] + r * np.sin(a), np.full(len(a), p[2] - 0.001)])
        # Star-shaped, not convex: fan it into triangles so each face stays convex.
        faces = [
            _Face(
                np.stack([p + np.array([0.0, 0.0, -0.001]), verts[i], verts[(i + 1) % len(a)]]),
                dis.color_bgr,
                None,
            )
            for i in range(len(a))
        ]
        return _Item(faces, None, p, ground=True)
    if dis.kind != "billboard":
        raise ConfigError(f"distractor kind {dis.kind!r}: expected 'decal' or 'billboard'")
    nrm = _toward(cam, p)
    right = np.array([-nrm[1], nrm[0], 0.0])
    down = np.array([0.0, 0.0, 1.0])
    verts = p + np.outer(r * np.cos(a), right) + np.outer(r * np.sin(a), down)
    faces = [
        _Face(np.stack([p, verts[i], verts[(i + 1) % len(a)]]), dis.color_bgr, None) for i in range(len(a))
    ]
    return _Item(faces, None, p)


def scene_from_lockstep(bench: LockstepWorld, span_m: float = 0.65) -> Scene:
    """The lockstep world as the cameras see it now: its world (moving targets where they are at the bench's
    time) plus every vehicle as a peer named 'uavSYSID'."""
    peers = tuple(
        Peer(f"uav{sysid}", v.truth.pos_ned_m, v.truth.euler_rad, span_m)
        for sysid, v in bench.vehicles.items()
    )
    return Scene(bench.world.at(bench.t_s), peers)


def render_vehicle_view(bench: LockstepWorld, sysid: int, camera: BenchCamera) -> Frame:
    """What vehicle sysid's camera sees now (it does not see itself)."""
    truth = bench.vehicle(sysid).truth
    return camera.render(
        scene_from_lockstep(bench), truth.pos_ned_m, truth.euler_rad, exclude=(f"uav{sysid}",)
    )
