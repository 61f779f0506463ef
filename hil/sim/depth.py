"""The depth camera and the world's true occupancy, for mapping and exploration.

`DepthRenderer` renders what a depth camera (`edge.mapping.scans.DepthCamera`: pinhole, depth along the
optical axis; no return within `max_m` reported as `max_m`, a pixel without data as 0) sees of a `World`
from a pose: exact ray intersections with the ground (down = 0) and every obstacle, in numpy over all
pixels at once. Each obstacle is a 2-D shape (circle or rotated rectangle) extruded from the ground to
its height, so a ray is inside it for the intersection of its horizontal interval and its vertical one;
the nearest entry ahead is the hit. Noise: a seeded Gaussian of `sigma_m` + `sigma_per_m` x depth
(structured-light cameras grow with range), and a pixel dropout probability (0: no data, which the map
leaves out; it must not clear space through what the pixel did not see).

`true_occupancy` samples the world on a grid (a cell is occupied when its centre is inside an obstacle
or below the ground), and `explorable` is the explorable set of the exploration report: free cells
reachable from the start by a 6-connected flood fill inside the mission box, plus the occupied cells
next to them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from edge.mapping.occupancy import MissionBox
from edge.mapping.scans import DepthCamera, DepthFrame, Pose
from hil.sim.world import Box, Cylinder, World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class DepthNoise:
    sigma_m: float = 0.01
    sigma_per_m: float = 0.005
    dropout_probability: float = 0.01


class DepthRenderer:
    """Renders depth frames of a world; see the module docstring."""

    def __init__(self, world: World, camera: DepthCamera, noise: DepthNoise | None, seed: int) -> None:
        self._world = world
        self._camera = camera
        self._noise = noise
        self._rng = np.random.default_rng(seed)
        full = DepthCamera(
            width_px=camera.width_px,
            height_px=camera.height_px,
            hfov_rad=camera.hfov_rad,
            vfov_rad=camera.vfov_rad,
            max_m=camera.max_m,
            pitch_down_rad=camera.pitch_down_rad,
            stride_px=1,
        )
        self._rays_cam = full.pixel_rays_camera().reshape(-1, 3)
        self._cam_to_body = camera.camera_to_body()

    def render(self, t_ns: int, pose: Pose) -> DepthFrame:
        dirs = self._rays_cam @ (pose.rotation() @ self._cam_to_body).T  # depth units along the axis
        depth = cast_depth(
            self._world, np.asarray(pose.pos_ned_m, dtype=np.float64), dirs, self._camera.max_m
        )
        max_m = self._camera.max_m
        hit = depth > 0.0
        if self._noise is not None:
            n = self._noise
            sigma = n.sigma_m + n.sigma_per_m * depth
            depth = np.where(hit, depth + self._rng.normal(0.0, 1.0, depth.shape) * sigma, max_m)
            depth = np.minimum(np.maximum(depth, 1e-3), max_m)
            depth = np.where(self._rng.random(depth.shape) < n.dropout_probability, 0.0, depth)
        else:
            depth = np.where(hit, depth, max_m)
        image = depth.reshape(self._camera.height_px, self._camera.width_px).astype(np.float32)
        return DepthFrame(t_ns, self._camera.width_px, self._camera.height_px, image)


def cast_depth(world: World, origin: FloatArray, dirs: FloatArray, max_m: float) -> FloatArray:
    """The t of the nearest hit along origin + t * dirs (0: none before t = max_m, the axis depth)."""
    best = np.full(dirs.shape[0], np.inf)
    ox, oy, oz = origin
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ground = np.where(dz > 1e-12, -oz / dz, np.inf)
    best = np.where(ground >= 0.0, np.minimum(best, ground), best)
    for obstacle in world.obstacles:
        t = _extruded_entry(obstacle, ox, oy, oz, dx, dy, dz)
        best = np.minimum(best, t)
    return np.where(best < max_m, best, 0.0)


def _extruded_entry(
    o: Cylinder | Box, ox: float, oy: float, oz: float, dx: FloatArray, dy: FloatArray, dz: FloatArray
) -> FloatArray:
    """Entry t (>= 0) of each ray into an obstacle standing on the ground; inf where it misses."""
    n = dx.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        if isinstance(o, Cylinder):
            fx, fy = ox - o.center_n_m, oy - o.center_e_m
            a = dx * dx + dy * dy
            b = fx * dx + fy * dy
            c = fx * fx + fy * fy - o.radius_m * o.radius_m
            disc = b * b - a * c
            root = np.sqrt(np.maximum(disc, 0.0))
            h_lo = np.where(disc >= 0.0, (-b - root) / a, np.inf)
            h_hi = np.where(disc >= 0.0, (-b + root) / a, -np.inf)
            vertical = a < 1e-18
            inside = c <= 0.0
            h_lo = np.where(vertical, np.where(inside, -np.inf, np.inf), h_lo)
            h_hi = np.where(vertical, np.where(inside, np.inf, -np.inf), h_hi)
        else:
            cy, sy = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
            fx, fy = ox - o.center_n_m, oy - o.center_e_m
            x0, y0 = fx * cy + fy * sy, -fx * sy + fy * cy
            ux, uy = dx * cy + dy * sy, -dx * sy + dy * cy
            lo_x, hi_x = _slab(x0, ux, o.size_n_m / 2.0, n)
            lo_y, hi_y = _slab(y0, uy, o.size_e_m / 2.0, n)
            h_lo, h_hi = np.maximum(lo_x, lo_y), np.minimum(hi_x, hi_y)
        # vertical extent: down in [-height, 0]
        v_lo, v_hi = _interval(oz, dz, -o.height_m, 0.0, n)
    t_in = np.maximum(np.maximum(h_lo, v_lo), 0.0)
    t_out = np.minimum(h_hi, v_hi)
    out: FloatArray = np.where(t_in <= t_out, t_in, np.inf)
    return out


def _slab(x0: float, u: FloatArray, half: float, n: int) -> tuple[FloatArray, FloatArray]:
    return _interval(x0, u, -half, half, n)


def _interval(x0: float, u: FloatArray, lo: float, hi: float, n: int) -> tuple[FloatArray, FloatArray]:
    """The t where x0 + t u lies in [lo, hi] (all t, or none, for a ray parallel to the slab)."""
    parallel = np.abs(u) < 1e-12
    inside = lo <= x0 <= hi
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - x0) / u
        t2 = (hi - x0) / u
    t_lo = np.where(parallel, -np.inf if inside else np.inf, np.minimum(t1, t2))
    t_hi = np.where(parallel, np.inf if inside else -np.inf, np.maximum(t1, t2))
    return np.broadcast_to(t_lo, (n,)), np.broadcast_to(t_hi, (n,))


def true_occupancy(world: World, box: MissionBox, grid_m: float) -> NDArray[np.bool_]:
    """Occupied cells of the box's grid (cell centres inside an obstacle, or at or below the ground)."""
    lo = np.asarray(box.min_ned_m)
    shape = tuple(max(1, math.ceil(s / grid_m)) for s in box.size_m)
    axes = [lo[k] + (np.arange(shape[k]) + 0.5) * grid_m for k in range(3)]
    n, e, d = np.meshgrid(*axes, indexing="ij")
    occ = d >= 0.0
    for o in world.obstacles:
        below_top = d >= -o.height_m
        if isinstance(o, Cylinder):
            inside = (n - o.center_n_m) ** 2 + (e - o.center_e_m) ** 2 <= o.radius_m**2
        else:
            cy, sy = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
            fn, fe = n - o.center_n_m, e - o.center_e_m
            x, y = fn * cy + fe * sy, -fn * sy + fe * cy
            inside = (np.abs(x) <= o.size_n_m / 2.0) & (np.abs(y) <= o.size_e_m / 2.0)
        occ |= inside & below_top
    out: NDArray[np.bool_] = occ
    return out


def explorable(occupied: NDArray[np.bool_], start_idx: tuple[int, int, int]) -> NDArray[np.bool_]:
    """Free cells 6-connected to the start inside the grid, and the occupied cells that touch them."""
    if occupied[start_idx]:
        raise ValueError(f"the start cell {start_idx} is occupied")
    labels, _ = ndimage.label(~occupied)  # 6-connectivity by default
    reach = labels == labels[start_idx]
    touching = ndimage.binary_dilation(reach) & occupied
    out: NDArray[np.bool_] = reach | touching
    return out
