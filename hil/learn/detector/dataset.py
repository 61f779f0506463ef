"""Detector datasets rendered by the bench camera: random scenes, domain randomisation, YOLO txt + COCO json.

Classes (`CLASS_NAMES`, YOLO index = position, COCO category id = index + 1):

- ``uav``: another quadcopter (a peer vehicle or a parked one), any attitude, 0.35-1.0 m span.
- ``landing_pad``: a square pad with a ring and an H, flat on the ground, 0.6-4 m.
- ``target``: a ball with a white equator band, in the air or on the ground, 0.3-1.2 m.
- ``obstacle``: a ground-standing cylinder (pole, tank) or box (building, wall).
- ``obstacle_marker``: a square checker marker, mostly fixed on the face of a box obstacle, 0.3-1.0 m.

Splits (`SPLITS`): each image i of a split is rendered from ``SeedSequence([split.seed, i])`` and uses ground
textures seeded from the split's own seed, so no scene or texture is shared between splits.

- ``train``: 1-6 objects 10-150 px, 0-6 distractors, altitudes 1-20 m, moderate blur and noise.
- ``test``: the same distribution as train from other seeds (the held-out split the aims are on).
- ``val``: the same distribution again from its own seeds, for choices made after training (the input
  size a model is exported at) so that they are not made on the split that is reported.
- ``hard``: small and distant objects (5-24 px), 6-14 objects, 8-20 distractors (clutter), more occluders,
  stronger blur and noise.

Domain randomisation per image: ground texture kind, seed, scale and tint; sun direction, ambient and diffuse
light, sky and haze colours and haze distance; field of view, aspect ratio, altitude, camera attitude;
object sizes, colours and distances; deliberate occluders in front of objects; unlabelled distractors
(ground decals, floating jagged shapes); then gamma, Gaussian or motion blur, sensor noise and JPEG quality.

Objects never interpenetrate: each keeps a clear footprint (a circle about its centre, the bounding circle
of a box) and height range, and one that would touch an object already placed (a pole through a pad, a
wall or another pole, a quadcopter inside a building) is not placed. The only contact is meant: a marker
plate on the face of the box behind it.

An object is labelled when at least 10 of its pixels are visible, its box is at least 2.5 px a side, at most
75% of its in-frame silhouette is occluded and at most 70% of its colour is haze. The box is the projected
extent clipped to the image, so a pole running out of the frame is labelled by its visible part.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
from numpy.typing import NDArray

from hil.errors import ConfigError
from hil.sim.camera import (
    CLASS_INDEX,
    CLASS_NAMES,
    GROUND_KINDS,
    BenchCamera,
    CameraMount,
    Distractor,
    Frame,
    GroundStyle,
    GroundTruthBox,
    Intrinsics,
    Lighting,
    Peer,
    Scene,
)
from hil.sim.world import Arena, Box, Cylinder, Obstacle, Target, World

log = logging.getLogger(__name__)

Bgr = tuple[int, int, int]
FloatArray = NDArray[np.float64]
MIN_VISIBLE_PX: Final = 10
MIN_BOX_SIDE_PX: Final = 2.5
MAX_OCCLUSION: Final = 0.75
MAX_HAZE: Final = 0.7  # beyond this share of haze colour an object is hardly distinguishable from the sky
CLEARANCE_M: Final = 0.15  # the least gap between two placed objects


@dataclass(frozen=True, slots=True)
class SplitSpec:
    """How one split's images are drawn."""

    name: str
    seed: int
    count: int
    object_px: tuple[float, float] = (10.0, 150.0)
    objects: tuple[int, int] = (1, 6)
    distractors: tuple[int, int] = (0, 6)
    occluder_prob: float = 0.3
    max_blur_sigma_px: float = 1.2
    max_noise_sigma: float = 6.0
    altitude_m: tuple[float, float] = (1.0, 20.0)
    textures: int = 32

    def __post_init__(self) -> None:
        if self.count < 0:
            raise ConfigError(f"split {self.name!r}: count must be >= 0, got {self.count}")
        lo, hi = self.object_px
        if not 1.0 <= lo <= hi:
            raise ConfigError(f"split {self.name!r}: object_px must be 1 <= lo <= hi, got {self.object_px}")


SPLITS: Final[dict[str, SplitSpec]] = {
    "train": SplitSpec("train", seed=1, count=4000),
    "test": SplitSpec("test", seed=1001, count=500),
    "val": SplitSpec("val", seed=3001, count=500),
    "hard": SplitSpec(
        "hard",
        seed=2001,
        count=300,
        object_px=(5.0, 24.0),
        objects=(6, 14),
        distractors=(8, 20),
        occluder_prob=0.5,
        max_blur_sigma_px=1.8,
        max_noise_sigma=10.0,
        altitude_m=(2.0, 35.0),
    ),
}

_OBSTACLE_COLORS: Final = ((150, 150, 150), (120, 130, 140), (60, 80, 150), (90, 110, 120), (200, 200, 195))
_PAD_COLORS: Final = ((60, 60, 60), (120, 60, 30), (40, 100, 40), (40, 40, 140), (90, 90, 90))
_TARGET_COLORS: Final = ((20, 110, 240), (30, 30, 220), (20, 200, 240), (200, 80, 20), (160, 40, 160))
_UAV_COLORS: Final = ((30, 30, 30), (220, 220, 220), (40, 40, 170), (150, 70, 20), (70, 70, 70))
_CLASS_P: Final = np.array([0.26, 0.18, 0.2, 0.14, 0.22])


@dataclass(frozen=True, slots=True)
class _Solid:
    """The space an object takes: a vertical cylinder at (n, e) of radius r from bottom_m to top_m (up)."""

    n: float
    e: float
    r: float
    bottom_m: float
    top_m: float

    @staticmethod
    def around(p: FloatArray, size_m: float) -> _Solid:
        """A compact object (ball, quadcopter, marker) of size size_m centred on p (NED)."""
        h = size_m / 2
        return _Solid(float(p[0]), float(p[1]), h, -float(p[2]) - h, -float(p[2]) + h)

    @staticmethod
    def standing(o: Obstacle) -> _Solid:
        if isinstance(o, Cylinder):
            return _Solid(o.center_n_m, o.center_e_m, o.radius_m, 0.0, o.height_m)
        return _Solid(o.center_n_m, o.center_e_m, 0.5 * math.hypot(o.size_n_m, o.size_e_m), 0.0, o.height_m)

    def touches(self, other: _Solid) -> bool:
        apart = math.hypot(self.n - other.n, self.e - other.e) >= self.r + other.r + CLEARANCE_M
        above = self.bottom_m >= other.top_m + CLEARANCE_M or other.bottom_m >= self.top_m + CLEARANCE_M
        return not (apart or above)


@dataclass(frozen=True)
class Sample:
    """One rendered, degraded training image with its labels."""

    image_bgr: NDArray[np.uint8]
    boxes: tuple[GroundTruthBox, ...]
    jpeg_quality: int


def _pick(rng: np.random.Generator, options: Sequence[Bgr]) -> Bgr:
    base = options[int(rng.integers(len(options)))]
    j = rng.uniform(0.8, 1.2, 3)
    return (min(255, int(base[0] * j[0])), min(255, int(base[1] * j[1])), min(255, int(base[2] * j[2])))


def _lighting(rng: np.random.Generator) -> Lighting:
    dusk = rng.random() < 0.2
    zenith = (rng.uniform(150, 230), rng.uniform(110, 170), rng.uniform(50, 110))
    horizon = (
        (rng.uniform(120, 190), rng.uniform(150, 200), rng.uniform(200, 250))
        if dusk
        else (rng.uniform(200, 250), rng.uniform(190, 235), rng.uniform(170, 220))
    )
    if rng.random() < 0.25:  # overcast
        grey = rng.uniform(160, 225)
        zenith = horizon = (grey, grey, grey * rng.uniform(0.95, 1.05))
    return Lighting(
        sun_azimuth_rad=rng.uniform(0, 2 * math.pi),
        sun_elevation_rad=rng.uniform(0.15, 1.45),
        ambient=rng.uniform(0.3, 0.7),
        diffuse=rng.uniform(0.25, 0.8),
        sky_zenith_bgr=(int(zenith[0]), int(zenith[1]), int(zenith[2])),
        sky_horizon_bgr=(int(horizon[0]), int(horizon[1]), int(horizon[2])),
        haze_bgr=(int(horizon[0]), int(horizon[1]), int(horizon[2])),
        haze_distance_m=float(np.exp(rng.uniform(math.log(80), math.log(800)))),
    )


class _SceneBuilder:
    """Places objects where the camera will see them, at chosen pixel sizes."""

    def __init__(
        self, rng: np.random.Generator, camera: BenchCamera, pos: tuple[float, float, float]
    ) -> None:
        self.rng = rng
        self.camera = camera
        self.pos = pos
        self.euler = (0.0, 0.0, 0.0)
        self.obstacles: list[Obstacle] = []
        self.obstacle_colors: list[Bgr] = []
        self.targets: list[Target] = []
        self.target_colors: list[Bgr] = []
        self.peers: list[Peer] = []
        self.distractors: list[Distractor] = []
        self.solids: list[_Solid] = []

    def clear(self, solid: _Solid) -> bool:
        """True when solid keeps CLEARANCE_M from every object placed so far."""
        return all(not s.touches(solid) for s in self.solids)

    def ray(self, u: float, v: float) -> tuple[FloatArray, FloatArray]:
        pose = self.camera.pose(self.pos, self.euler)
        k = self.camera.intrinsics
        d_cv = np.array([(u - k.cx_px) / k.fx_px, (v - k.cy_px) / k.fy_px, 1.0])
        d = pose.r_cv_from_ned.T @ d_cv
        return pose.pos_ned_m, d / np.linalg.norm(d)

    def random_pixel(self) -> tuple[float, float]:
        k = self.camera.intrinsics
        return (
            self.rng.uniform(-0.05, 1.05) * k.width_px,
            self.rng.uniform(-0.05, 1.05) * k.height_px,
        )

    def ground_point(self) -> FloatArray | None:
        for _ in range(8):
            cam, d = self.ray(*self.random_pixel())
            if d[2] > 0.03:
                p: FloatArray = cam + d * (-cam[2] / d[2])
                if np.linalg.norm(p - cam) < 300:
                    return p
        return None

    def air_point(self, size_m: float, size_px: float) -> FloatArray | None:
        f = self.camera.intrinsics.fx_px
        dist = f * size_m / size_px
        if dist < 1.0:
            return None
        for _ in range(8):
            cam, d = self.ray(*self.random_pixel())
            p = cam + d * dist
            if p[2] < -0.6 * size_m:
                return p
        return None

    def add(self, cls: str, size_px: float) -> FloatArray | None:
        rng = self.rng
        name = f"{cls}{len(self.targets) + len(self.peers) + len(self.obstacles)}"
        if cls == "uav":
            span = rng.uniform(0.35, 1.0)
            p = self.air_point(span * 0.8, size_px)
            if p is None:
                return None
            if not self._claim(_Solid.around(p, span)):
                return None
            euler = (rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), rng.uniform(-math.pi, math.pi))
            self.peers.append(Peer(name, (p[0], p[1], p[2]), euler, span, _pick(rng, _UAV_COLORS)))
            return p
        if cls == "target":
            size = rng.uniform(0.3, 1.2)
            p = self.air_point(size, size_px)
            if p is None or not self._claim(_Solid.around(p, size)):
                return None
            self._target(name, "target", p, size, _pick(rng, _TARGET_COLORS))
            return p
        if cls == "obstacle_marker":
            size = rng.uniform(0.3, 1.0)
            p = self.air_point(size, size_px)
            if p is None:
                return None
            marker = _Solid.around(p, size)
            if not self.clear(marker):
                return None
            if rng.random() < 0.7:
                self._wall_behind(p, size)
            self.solids.append(marker)  # after its wall: the plate is meant to touch it
            self._target(name, "obstacle_marker", p, size, (250, 250, 250))
            return p
        g = self.ground_point()
        if g is None:
            return None
        dist = float(np.linalg.norm(g - np.asarray(self.camera.pose(self.pos, self.euler).pos_ned_m)))
        f = self.camera.intrinsics.fx_px
        if cls == "landing_pad":
            size = float(np.clip(size_px * dist / f, 0.6, 4.0))
            if not self._claim(_Solid(float(g[0]), float(g[1]), size / math.sqrt(2.0), 0.0, 0.05)):
                return None
            self._target(name, "landing_pad", np.array([g[0], g[1], 0.0]), size, _pick(rng, _PAD_COLORS))
            return g
        width = float(np.clip(size_px * dist / f, 0.3, 8.0))
        cam = self.camera.pose(self.pos, self.euler).pos_ned_m
        height = float(rng.uniform(1.0, 15.0))
        if math.hypot(g[0] - cam[0], g[1] - cam[1]) < width + 1.0:
            return None
        o: Obstacle = (
            Cylinder(g[0], g[1], width / 2, height)
            if rng.random() < 0.5
            else Box(g[0], g[1], width, width * rng.uniform(0.4, 2.0), height, rng.uniform(-math.pi, math.pi))
        )
        if not self._obstacle(o):
            return None
        return np.array([g[0], g[1], -height / 2])

    def _target(self, name: str, kind: str, p: FloatArray, size: float, color: Bgr) -> None:
        self.targets.append(Target(name, kind, (float(p[0]), float(p[1]), float(p[2])), size))
        self.target_colors.append(color)

    def _claim(self, solid: _Solid) -> bool:
        """Take solid's space if it is clear (True), else leave the scene as it is (False)."""
        if not self.clear(solid):
            return False
        self.solids.append(solid)
        return True

    def _obstacle(self, o: Obstacle) -> bool:
        """Place o unless it would touch an object already placed; True when placed."""
        if not self._claim(_Solid.standing(o)):
            return False
        self.obstacles.append(o)
        self.obstacle_colors.append(_pick(self.rng, _OBSTACLE_COLORS))
        return True

    def _wall_behind(self, p: FloatArray, size: float) -> None:
        """A box whose camera-facing side carries the marker (the marker plate also faces the camera)."""
        cam = self.camera.pose(self.pos, self.euler).pos_ned_m
        away = p[:2] - cam[:2]
        norm = float(np.linalg.norm(away))
        if norm < 1e-6:
            return
        away /= norm
        depth = self.rng.uniform(0.5, 3.0)
        width = size * self.rng.uniform(1.5, 5.0)
        c = p[:2] + away * (depth / 2 + 0.03)
        yaw = math.atan2(away[1], away[0])
        self._obstacle(Box(c[0], c[1], depth, width, -p[2] + size * self.rng.uniform(0.6, 3.0), yaw))

    def occluder(self, obj: FloatArray, size_m: float) -> None:
        """A pole between the camera and obj covering part of it."""
        cam = self.camera.pose(self.pos, self.euler).pos_ned_m
        frac = self.rng.uniform(0.3, 0.75)
        q = cam + frac * (obj - cam)
        side = np.array([-(obj - cam)[1], (obj - cam)[0]])
        side /= max(float(np.linalg.norm(side)), 1e-9)
        r = max(0.05, frac * size_m / 2 * self.rng.uniform(0.3, 0.9))
        c = q[:2] + side * self.rng.uniform(-1.0, 1.0) * frac * size_m / 2
        if math.hypot(c[0] - cam[0], c[1] - cam[1]) < r + 0.5:
            return
        self._obstacle(
            Cylinder(float(c[0]), float(c[1]), r, max(0.5, -float(q[2]) * self.rng.uniform(0.9, 1.6)))
        )

    def distractor(self, index: int) -> None:
        rng = self.rng
        color = (int(rng.integers(0, 256)), int(rng.integers(0, 256)), int(rng.integers(0, 256)))
        seed = int(rng.integers(2**31))
        if rng.random() < 0.5:
            g = self.ground_point()
            if g is not None:
                self.distractors.append(
                    Distractor("decal", (g[0], g[1], 0.0), rng.uniform(0.5, 4.0), color, 7, seed)
                )
            return
        size = rng.uniform(0.2, 1.5)
        p = self.air_point(size, float(np.exp(rng.uniform(math.log(6), math.log(80)))))
        if p is not None:
            verts = int(rng.integers(3, 9))
            self.distractors.append(Distractor("billboard", (p[0], p[1], p[2]), size, color, verts, seed))

    def scene(self) -> Scene:
        world = World(
            "dataset",
            0.0,
            0.0,
            0.0,
            Arena(-1e4, 1e4, -1e4, 1e4, 1e3),
            obstacles=tuple(self.obstacles),
            targets=tuple(self.targets),
        )
        return Scene(
            world,
            tuple(self.peers),
            tuple(self.distractors),
            tuple(self.obstacle_colors),
            tuple(self.target_colors),
        )


def _degrade(img: NDArray[np.uint8], rng: np.random.Generator, spec: SplitSpec) -> NDArray[np.uint8]:
    """Camera and lens effects: gamma, blur (Gaussian or motion), noise."""
    out = img.astype(np.float32) / 255.0
    out = np.power(out, rng.uniform(0.75, 1.3)) * rng.uniform(0.85, 1.15)
    x: NDArray[np.uint8] = np.asarray(np.clip(out * 255.0, 0, 255), dtype=np.uint8)
    r = rng.random()
    if r < 0.45:
        sigma = rng.uniform(0.3, max(0.31, spec.max_blur_sigma_px))
        x = np.asarray(cv2.GaussianBlur(x, (0, 0), sigma), dtype=np.uint8)
    elif r < 0.6:
        length = int(rng.integers(3, 8))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0 / length
        rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), rng.uniform(0, 180), 1.0)
        kernel = np.asarray(cv2.warpAffine(kernel, rot, (length, length)), dtype=np.float32)
        kernel /= max(float(kernel.sum()), 1e-6)
        x = np.asarray(cv2.filter2D(x, -1, kernel), dtype=np.uint8)
    noise = rng.uniform(0, spec.max_noise_sigma)
    if noise > 0.5:
        x = np.clip(x + rng.normal(0, noise, x.shape), 0, 255).astype(np.uint8)
    return x


def _keep(b: GroundTruthBox, haze_distance_m: float) -> bool:
    x1, y1, x2, y2 = b.box_xyxy_px
    return (
        1.0 - math.exp(-b.distance_m / haze_distance_m) <= MAX_HAZE
        and b.visible_px >= MIN_VISIBLE_PX
        and min(x2 - x1, y2 - y1) >= MIN_BOX_SIDE_PX
        and b.occlusion <= MAX_OCCLUSION
    )


def render_sample(spec: SplitSpec, index: int) -> Sample:
    """Image `index` of a split: the same (spec, index) always gives the same pixels and labels."""
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, index]))
    w, h = (320, 320) if rng.random() < 0.5 else (320, 240)
    intr = Intrinsics.from_hfov(w, h, math.radians(rng.uniform(55, 95)))
    mount = CameraMount(euler_rad=(0.0, -rng.uniform(0.0, 1.2), 0.0))
    ground = GroundStyle(
        kind=GROUND_KINDS[int(rng.integers(len(GROUND_KINDS)))],
        seed=spec.seed * 1000 + int(rng.integers(spec.textures)),
        tile_m=float(np.exp(rng.uniform(math.log(4), math.log(40)))),
        tint_bgr=(rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2)),
    )
    camera = BenchCamera(intr, mount, lighting=_lighting(rng), ground=ground)
    lo_alt, hi_alt = spec.altitude_m
    alt = float(np.exp(rng.uniform(math.log(lo_alt), math.log(hi_alt))))
    builder = _SceneBuilder(rng, camera, (rng.uniform(-50, 50), rng.uniform(-50, 50), -alt))
    builder.euler = (rng.uniform(-0.25, 0.25), rng.uniform(-0.3, 0.2), rng.uniform(-math.pi, math.pi))
    lo_px, hi_px = spec.object_px
    n_objects = int(rng.integers(spec.objects[0], spec.objects[1] + 1))
    for _ in range(n_objects):
        cls = CLASS_NAMES[int(rng.choice(len(CLASS_NAMES), p=_CLASS_P))]
        size_px = float(np.exp(rng.uniform(math.log(lo_px), math.log(hi_px))))
        p = builder.add(cls, size_px)
        if p is not None and cls != "obstacle" and rng.random() < spec.occluder_prob:
            builder.occluder(p, 0.8)
    for i in range(int(rng.integers(spec.distractors[0], spec.distractors[1] + 1))):
        builder.distractor(i)
    frame: Frame = camera.render(builder.scene(), builder.pos, builder.euler)
    image = _degrade(frame.image_bgr, rng, spec)
    boxes = tuple(b for b in frame.boxes if _keep(b, camera.lighting.haze_distance_m))
    return Sample(image, boxes, int(rng.integers(60, 96)))


# ----------------------------------------------------------------------------- writing
def yolo_lines(boxes: Sequence[GroundTruthBox], width: int, height: int) -> list[str]:
    """YOLO txt rows: class cx cy w h, normalised to the image size."""
    rows = []
    for b in boxes:
        x1, y1, x2, y2 = b.box_xyxy_px
        rows.append(
            f"{CLASS_INDEX[b.class_name]} {(x1 + x2) / 2 / width:.6f} {(y1 + y2) / 2 / height:.6f} "
            f"{(x2 - x1) / width:.6f} {(y2 - y1) / height:.6f}"
        )
    return rows


def coco_categories() -> list[dict[str, Any]]:
    return [{"id": i + 1, "name": n, "supercategory": "bench"} for i, n in enumerate(CLASS_NAMES)]


def write_split(root: Path, spec: SplitSpec, progress: bool = False) -> dict[str, Any]:
    """Render and write one split: images/NAME/*.jpg, labels/NAME/*.txt, annotations/NAME.json (COCO).

    The split's earlier images and labels are removed first: training reads every .jpg in the folder, so a
    split re-written smaller must not keep the old run's extra images.
    """
    img_dir = root / "images" / spec.name
    lbl_dir = root / "labels" / spec.name
    img_dir.mkdir(parents=True, exist_ok=True)
    lbl_dir.mkdir(parents=True, exist_ok=True)
    for old in [*img_dir.glob("*.jpg"), *lbl_dir.glob("*.txt")]:
        old.unlink()
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    indices: range | Any = range(spec.count)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc=f"render {spec.name}", unit="img")
    for i in indices:
        sample = render_sample(spec, i)
        h, w = sample.image_bgr.shape[:2]
        stem = f"{i:06d}"
        ok = cv2.imwrite(
            str(img_dir / f"{stem}.jpg"), sample.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, sample.jpeg_quality]
        )
        if not ok:
            raise ConfigError(f"{img_dir / stem}.jpg: OpenCV could not write the image")
        (lbl_dir / f"{stem}.txt").write_text("".join(r + "\n" for r in yolo_lines(sample.boxes, w, h)))
        images.append({"id": i + 1, "file_name": f"{spec.name}/{stem}.jpg", "width": w, "height": h})
        for b in sample.boxes:
            x1, y1, x2, y2 = b.box_xyxy_px
            annotations.append(
                {
                    "id": len(annotations) + 1,
                    "image_id": i + 1,
                    "category_id": CLASS_INDEX[b.class_name] + 1,
                    "bbox": [round(x1, 3), round(y1, 3), round(x2 - x1, 3), round(y2 - y1, 3)],
                    "area": round((x2 - x1) * (y2 - y1), 3),
                    "iscrowd": 0,
                    "occlusion": round(b.occlusion, 4),
                    "truncation": round(b.truncation, 4),
                    "distance_m": round(b.distance_m, 3),
                }
            )
    coco = {
        "info": {"description": f"bench camera detector dataset, split {spec.name}", "split": asdict(spec)},
        "images": images,
        "annotations": annotations,
        "categories": coco_categories(),
    }
    (root / "annotations" / f"{spec.name}.json").write_text(json.dumps(coco))
    per_class = {n: 0 for n in CLASS_NAMES}
    for a in annotations:
        per_class[CLASS_NAMES[a["category_id"] - 1]] += 1
    return {"spec": asdict(spec), "images": len(images), "objects": len(annotations), "per_class": per_class}


def write_dataset(root: Path, specs: Sequence[SplitSpec], progress: bool = False) -> dict[str, Any]:
    """Write every split and dataset.json (classes, split specs, counts).

    dataset.json keeps the entries of splits written by an earlier command into the same root (splits are
    often written one command at a time); an entry is replaced when its split is written again.
    """
    root.mkdir(parents=True, exist_ok=True)
    manifest = root / "dataset.json"
    splits: dict[str, Any] = {}
    if manifest.exists():
        try:
            earlier = json.loads(manifest.read_text())
        except json.JSONDecodeError as e:
            raise ConfigError(
                f"{manifest}: not valid JSON ({e}); remove it or write into another root"
            ) from None
        if earlier.get("classes") != list(CLASS_NAMES):
            raise ConfigError(
                f"{manifest}: classes {earlier.get('classes')} differ from this generator's"
                f" {list(CLASS_NAMES)}; write into another root"
            )
        splits = dict(earlier.get("splits", {}))
    for s in specs:
        splits[s.name] = write_split(root, s, progress)
    summary: dict[str, Any] = {"classes": list(CLASS_NAMES), "splits": splits}
    manifest.write_text(json.dumps(summary, indent=2))
    log.info("wrote %s: %s", root, {k: v["objects"] for k, v in summary["splits"].items()})
    return summary


def split_with_count(name: str, count: int | None) -> SplitSpec:
    """A named split from SPLITS, optionally resized; an unknown name lists the known ones."""
    try:
        spec = SPLITS[name]
    except KeyError:
        raise ConfigError(f"split {name!r}: expected one of {', '.join(SPLITS)}") from None
    if count is None:
        return spec
    return SplitSpec(**{**asdict(spec), "count": count})
