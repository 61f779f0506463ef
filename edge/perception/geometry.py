"""Detections -> bearings, elevations and ranges in the body frame, from the pinhole model and known sizes.

A box centre (u, v) gives the optical ray K^-1 [u, v, 1]; the camera mount turns it into the body frame
(forward-right-down). Range from size: an object of known size S seen over s pixels at focal length f lies
at r = f * S / s (pinhole similar triangles), using the box's larger side. Its uncertainty combines a pixel
error on s and a relative error for the object's pose and the box fit:
    sigma_r = r * sqrt((sigma_px / s)^2 + rel^2)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from edge.core.estimation.common import rotation_ned_from_body
from edge.perception.types import Detection, PerceptionConfigError, TargetObservation

# Camera FRD axes from OpenCV's optical axes (x right, y down, z forward).
_FRD_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True, slots=True)
class CameraGeometry:
    """Pinhole intrinsics (pixels) and the camera's mount (ZYX Euler angles of its FRD frame in the body)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    mount_euler_rad: tuple[float, float, float] = (0.0, -0.35, 0.0)

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise PerceptionConfigError(
                f"camera size {self.width_px}x{self.height_px}: expected at least 8x8"
            )
        if not (self.fx_px > 0 and self.fy_px > 0):
            raise PerceptionConfigError(f"camera focal length ({self.fx_px}, {self.fy_px}): expected > 0")

    @classmethod
    def from_hfov(
        cls, width_px: int, height_px: int, hfov_rad: float, mount_euler_rad: tuple[float, float, float]
    ) -> CameraGeometry:
        if not 0.05 < hfov_rad < 3.0:
            raise PerceptionConfigError(f"camera hfov_rad {hfov_rad}: expected 0.05..3.0")
        f = width_px / 2 / math.tan(hfov_rad / 2)
        return cls(width_px, height_px, f, f, width_px / 2, height_px / 2, mount_euler_rad)


@dataclass(frozen=True, slots=True)
class RangeModel:
    """Known object sizes (metres, by class) and the error model of range from size."""

    known_size_m: Mapping[str, float] = field(default_factory=dict)
    sigma_px: float = 1.5
    # The committed model's boxes are 15-25% off in size on the held-out split (mAP50-95 about 0.3):
    # that, not the pinhole model, dominates the error of a range from size.
    relative_sigma: float = 0.25
    edge_margin_px: float = 1.0  # a box this close to the border is cut: its size says nothing

    def __post_init__(self) -> None:
        for name, size in self.known_size_m.items():
            if not (size > 0 and math.isfinite(size)):
                raise PerceptionConfigError(f"known_size_m[{name!r}] = {size}: expected a positive size")


def observe(det: Detection, cam: CameraGeometry, ranges: RangeModel) -> TargetObservation:
    """The bearing, elevation and (when the size is known and the box whole) range of one detection."""
    x1, y1, x2, y2 = det.box_xyxy_px
    u, v = (x1 + x2) / 2, (y1 + y2) / 2
    ray_cv = np.array([(u - cam.cx_px) / cam.fx_px, (v - cam.cy_px) / cam.fy_px, 1.0])
    ray_body = rotation_ned_from_body(cam.mount_euler_rad) @ (_FRD_FROM_CV @ ray_cv)
    fwd, right, down = (float(c) for c in ray_body)
    bearing = math.atan2(right, fwd)
    elevation = math.atan2(-down, math.hypot(fwd, right))
    size_m = ranges.known_size_m.get(det.class_name)
    m = ranges.edge_margin_px
    cut = x1 <= m or y1 <= m or x2 >= cam.width_px - m or y2 >= cam.height_px - m
    rng: float | None = None
    sigma: float | None = None
    side_px = max(x2 - x1, y2 - y1)
    if size_m is not None and not cut and side_px > 0:
        # The box spans the object's size across the ray: correct f for the off-axis ray's length.
        f = math.sqrt(cam.fx_px * cam.fy_px) * float(np.linalg.norm(ray_cv))
        rng = f * size_m / side_px
        sigma = rng * math.hypot(ranges.sigma_px / side_px, ranges.relative_sigma)
    return TargetObservation(det.t_ns, det.class_name, det.confidence, bearing, elevation, rng, sigma)
