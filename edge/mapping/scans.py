"""From what the sensors measured to the map's `ScanBatch`: rays and depth pixels put into local NED.

A sensor reading is turned into end points (a return) and unit directions (no return within the reach)
with the vehicle's pose at the reading's time. Nothing here raises on bad sensor data: a depth frame of the
wrong size is dropped, and a pixel that is NaN, infinite or negative is left out; both are counted in
`ScanCounters` (the daemon's health and the flight log report them).

"No reading" is never "nothing there": a ray whose distance is None (OBSTACLE_DISTANCE below its
min_distance) and a depth pixel of 0 (a depth camera's "no data": a dropout, a dark or shiny surface) are
left out, not cleared. Only a ray at its sensor's max_m (OBSTACLE_DISTANCE's max_distance + 1) and a
pixel at or beyond the camera's max_m clear free space to the reach. Cleared, a 1 % rate of dropped depth
pixels carved free cells through the warehouse's shelves (8 m rays through 1.2 m of shelf), and the
planner led the vehicle through a shelf's end that the map called free.

Frames: body is (forward, right, down); the camera's optical frame is (right, down, forward), mounted on
the body with a pitch down of `DepthCamera.pitch_down_rad`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from edge.core.types import ObstacleScan, RangeReading
from edge.mapping.occupancy import FloatArray, ScanBatch


@dataclass(frozen=True, slots=True)
class Pose:
    """Where the sensors were: local NED position and body attitude (roll, pitch, yaw), radians."""

    pos_ned_m: tuple[float, float, float]
    euler_rad: tuple[float, float, float]

    def rotation(self) -> FloatArray:
        """Body-to-NED rotation matrix (ZYX Euler)."""
        return rotation_zyx(*self.euler_rad)


def rotation_zyx(roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True, slots=True)
class DepthCamera:
    """A depth camera's intrinsics and mount: a pinhole of `width_px` x `height_px` over the given fields
    of view, depth along the optical axis in metres, returns beyond `max_m` not trusted."""

    width_px: int = 64
    height_px: int = 48
    hfov_rad: float = math.radians(87.0)
    vfov_rad: float = math.radians(58.0)
    max_m: float = 8.0
    pitch_down_rad: float = 0.0
    stride_px: int = 1  # use every stride-th pixel in each direction

    def pixel_rays_camera(self) -> FloatArray:
        """(H', W', 3) rays in the optical frame with unit z (depth along the axis), at the strided pixels."""
        fx = (self.width_px / 2.0) / math.tan(self.hfov_rad / 2.0)
        fy = (self.height_px / 2.0) / math.tan(self.vfov_rad / 2.0)
        us = np.arange(0, self.width_px, self.stride_px) + 0.5
        vs = np.arange(0, self.height_px, self.stride_px) + 0.5
        u, v = np.meshgrid(us, vs)
        x = (u - self.width_px / 2.0) / fx
        y = (v - self.height_px / 2.0) / fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def camera_to_body(self) -> FloatArray:
        """Optical (right, down, forward) to body (forward, right, down), pitched down by the mount."""
        optical_to_body = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        p = self.pitch_down_rad
        # pitch the forward axis down: a rotation about the body's right (y) axis by -p
        pitch = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
        out: FloatArray = pitch.T @ optical_to_body
        return out


@dataclass(frozen=True, slots=True)
class DepthFrame:
    """One depth image: `depth_m` holds height_px * width_px values, row-major, metres along the axis.

    0 means no data at that pixel (left out of the map); a value at or beyond the camera's `max_m` means
    no return within it (free space cleared to `max_m`)."""

    t_ns: int
    width_px: int
    height_px: int
    depth_m: NDArray[np.float32]


@dataclass(slots=True)
class ScanCounters:
    """What was turned away, cumulative."""

    depth_frames: int = 0
    depth_frames_dropped: int = 0  # wrong size for the configured camera
    depth_pixels_invalid: int = 0  # NaN, infinite or negative
    rays: int = 0
    rays_invalid: int = 0  # NaN, infinite or negative distance, or no reading (None)


def ray_batch(
    scan: ObstacleScan | None, down: RangeReading | None, pose: Pose, counters: ScanCounters
) -> ScanBatch:
    """The horizontal rays and the downward range of one tick, from the vehicle's position.

    The scan's sectors are horizontal round the vehicle, turned by its yaw only (OBSTACLE_DISTANCE as
    ArduPilot's proximity reads it: a 2-D ring, not tilted with the airframe; with the body's pitch a
    20 m ray would sweep 3.5 m of height at 10 deg and mark a wall's face below the flight height); the
    downward range is along the body's z, tilted with it (a slant range)."""
    rot = pose.rotation()
    level = rotation_zyx(0.0, 0.0, pose.euler_rad[2])
    hits: list[FloatArray] = []
    misses: list[FloatArray] = []
    reach = 0.0
    origin = np.asarray(pose.pos_ned_m, dtype=np.float64)
    if scan is not None:
        reach = max(reach, scan.max_m)
        for angle, dist in zip(scan.angles_rad, scan.distances_m, strict=True):
            _add_ray(
                level @ np.array([math.cos(angle), math.sin(angle), 0.0]),
                dist,
                scan.max_m,
                origin,
                hits,
                misses,
                counters,
            )
    if down is not None:
        reach = max(reach, down.max_m)
        _add_ray(rot @ np.array([0.0, 0.0, 1.0]), down.distance_m, down.max_m, origin, hits, misses, counters)
    return ScanBatch(
        origin_ned_m=pose.pos_ned_m,
        hits=np.array(hits).reshape(-1, 3),
        misses=np.array(misses).reshape(-1, 3),
        reach_m=max(reach, 1e-3),
    )


def _add_ray(
    direction: FloatArray,
    dist: float | None,
    max_m: float,
    origin: FloatArray,
    hits: list[FloatArray],
    misses: list[FloatArray],
    counters: ScanCounters,
) -> None:
    counters.rays += 1
    if dist is None or not (math.isfinite(dist) and dist >= 0.0):
        counters.rays_invalid += 1  # no reading: nothing is known along the ray, so nothing is cleared
        return
    if dist >= max_m:
        misses.append(direction)
    else:
        hits.append(origin + direction * dist)


def depth_batch(
    frame: DepthFrame, camera: DepthCamera, pose: Pose, counters: ScanCounters
) -> ScanBatch | None:
    """The depth frame's pixels as rays from the camera at `pose`; None when the frame is dropped."""
    counters.depth_frames += 1
    expected = camera.width_px * camera.height_px
    flat = np.asarray(frame.depth_m, dtype=np.float64).reshape(-1)
    if (frame.width_px, frame.height_px) != (camera.width_px, camera.height_px) or flat.size != expected:
        counters.depth_frames_dropped += 1
        return None
    s = camera.stride_px
    rays_cam = camera.pixel_rays_camera()
    depth = flat.reshape(camera.height_px, camera.width_px)[::s, ::s]
    depth = depth[: rays_cam.shape[0], : rays_cam.shape[1]]
    bad = ~np.isfinite(depth) | (depth < 0.0)
    counters.depth_pixels_invalid += int(bad.sum())
    rot = pose.rotation() @ camera.camera_to_body()
    dirs = rays_cam.reshape(-1, 3) @ rot.T  # un-normalised: depth along the axis scales them to points
    d = depth.reshape(-1)
    ok = ~bad.reshape(-1)
    hit = ok & (d > 0.0) & (d < camera.max_m)
    miss = ok & (d >= camera.max_m)  # 0 is no data: neither a hit nor cleared
    origin = np.asarray(pose.pos_ned_m, dtype=np.float64)
    hits = origin + dirs[hit] * d[hit, None]
    miss_dirs = dirs[miss] / np.linalg.norm(dirs[miss], axis=1, keepdims=True)
    # A no-return pixel is cleared to max_m along its ray, which is short of max_m along the axis at the
    # image's edges: the map may under-clear there, never over-clear.
    reach = camera.max_m
    return ScanBatch(origin_ned_m=pose.pos_ned_m, hits=hits, misses=miss_dirs, reach_m=reach)
