"""The static world of a bench run (arena, obstacles, targets, wind) and the TOML files describing it."""

from __future__ import annotations

import dataclasses
import importlib.resources
import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np

from edge.service.validation import Validator, did_you_mean, init_fields
from hil.errors import WorldError
from hil.sim.state import Vec3

_T = TypeVar("_T")

#: What each target kind stands for; a world file's `kind` must be one of these names.
TARGET_KINDS: Final[Mapping[str, str]] = {
    "uav": "a parked or hovering vehicle that is not simulated (a peer for the camera to see)",
    "landing_pad": "a flat pad on the ground where a landing should end (pos is its centre, down = 0)",
    "target": "a point a mission or the swarm allocation must reach (pos is its centre)",
    "obstacle_marker": "a visual marker fixed on an obstacle, for detector training and evaluation",
}


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def _require(ok: bool, where: str, expected: str, value: object) -> None:
    if not ok:
        raise WorldError(f"{where}: expected {expected}, got {_fmt(value)}")


def _finite(value: float) -> bool:
    return math.isfinite(value)


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A vertical cylinder standing on the ground (down = 0) up to height_m."""

    center_n_m: float
    center_e_m: float
    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        _require(_finite(self.center_n_m), "center_n_m", "a finite number", self.center_n_m)
        _require(_finite(self.center_e_m), "center_e_m", "a finite number", self.center_e_m)
        _require(self.radius_m > 0 and _finite(self.radius_m), "radius_m", "a positive number", self.radius_m)
        _require(self.height_m > 0 and _finite(self.height_m), "height_m", "a positive number", self.height_m)


@dataclass(frozen=True, slots=True)
class Box:
    """A box standing on the ground up to height_m; yaw_rad turns its size_n_m side from north to east."""

    center_n_m: float
    center_e_m: float
    size_n_m: float
    size_e_m: float
    height_m: float
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _require(_finite(self.center_n_m), "center_n_m", "a finite number", self.center_n_m)
        _require(_finite(self.center_e_m), "center_e_m", "a finite number", self.center_e_m)
        _require(self.size_n_m > 0 and _finite(self.size_n_m), "size_n_m", "a positive number", self.size_n_m)
        _require(self.size_e_m > 0 and _finite(self.size_e_m), "size_e_m", "a positive number", self.size_e_m)
        _require(self.height_m > 0 and _finite(self.height_m), "height_m", "a positive number", self.height_m)
        _require(_finite(self.yaw_rad), "yaw_rad", "a finite number", self.yaw_rad)


Obstacle = Cylinder | Box


#: Fastest a moving target may walk (m/s): the swarm mission's targets are people or vehicles at walking pace.
MAX_TARGET_SPEED_MPS: Final = 3.0


@dataclass(frozen=True, slots=True)
class Target:
    """Something to see or reach: kind is one of TARGET_KINDS, size_m its largest dimension.

    A target stands still at pos_ned_m, or walks at speed_mps from pos_ned_m through the north/east points
    of path_ne_m and back again, forever (a ping-pong along the polyline; its down stays pos_ned_m's).
    post_m > 0 draws a post of that height under it (a target raised on a pole: pos_ned_m's down is then
    about -(post_m + size_m / 2)); the post is scenery, not an obstacle.
    """

    name: str
    kind: str
    pos_ned_m: Vec3
    size_m: float
    path_ne_m: tuple[tuple[float, float], ...] = ()
    speed_mps: float = 0.0
    post_m: float = 0.0

    def __post_init__(self) -> None:
        _require(bool(self.name), "name", "a non-empty string", self.name)
        if self.kind not in TARGET_KINDS:
            raise WorldError(
                f"kind: unknown target kind {self.kind!r}{did_you_mean(self.kind, TARGET_KINDS)}"
            )
        _require(all(_finite(x) for x in self.pos_ned_m), "pos_ned_m", "finite numbers", self.pos_ned_m)
        _require(self.size_m > 0 and _finite(self.size_m), "size_m", "a positive number", self.size_m)
        for k, point in enumerate(self.path_ne_m):
            _require(
                len(point) == 2 and all(_finite(x) for x in point),
                f"path_ne_m[{k}]",
                "two finite numbers (north, east)",
                point,
            )
        _require(
            0 <= self.speed_mps <= MAX_TARGET_SPEED_MPS,
            "speed_mps",
            f"a speed in [0, {MAX_TARGET_SPEED_MPS:g}] m/s (walking pace)",
            self.speed_mps,
        )
        if self.speed_mps > 0 and self.path_length_m() == 0:
            raise WorldError(f"path_ne_m: a target moving at {self.speed_mps:g} m/s needs a path to walk")
        if self.path_ne_m and self.speed_mps == 0:
            raise WorldError("speed_mps: a target with a path_ne_m needs a speed above 0 to walk it")
        _require(self.post_m >= 0 and _finite(self.post_m), "post_m", "a number >= 0", self.post_m)

    @property
    def moving(self) -> bool:
        return self.speed_mps > 0

    def _polyline(self) -> list[tuple[float, float]]:
        return [(self.pos_ned_m[0], self.pos_ned_m[1]), *self.path_ne_m]

    def path_length_m(self) -> float:
        """Length of the walk out (pos_ned_m through path_ne_m), metres."""
        pts = self._polyline()
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))

    def position_at(self, t_s: float) -> Vec3:
        """Where the target is t_s seconds into the run (NED, metres)."""
        if not self.moving:
            return self.pos_ned_m
        length = self.path_length_m()
        s = (self.speed_mps * max(t_s, 0.0)) % (2 * length)
        if s > length:
            s = 2 * length - s  # on the way back
        pts = self._polyline()
        for a, b in itertools.pairwise(pts):
            seg = math.dist(a, b)
            if s <= seg and seg > 0:
                f = s / seg
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), self.pos_ned_m[2])
            s -= seg
        last = pts[-1]
        return (last[0], last[1], self.pos_ned_m[2])

    def velocity_at(self, t_s: float, dt_s: float = 1e-3) -> Vec3:
        """The target's velocity (NED, m/s) at t_s, by a central difference of position_at."""
        if not self.moving:
            return (0.0, 0.0, 0.0)
        a, b = self.position_at(t_s - dt_s), self.position_at(t_s + dt_s)
        return ((b[0] - a[0]) / (2 * dt_s), (b[1] - a[1]) / (2 * dt_s), 0.0)

    def footprint_samples(self, step_m: float = 0.25) -> list[tuple[str, Vec3]]:
        """Points the target occupies over its walk, each with the key that put it there (for load checks)."""
        d = self.pos_ned_m[2]
        out: list[tuple[str, Vec3]] = [("pos_ned_m", self.pos_ned_m)]
        pts = self._polyline()
        for k, (a, b) in enumerate(itertools.pairwise(pts)):
            n = max(1, math.ceil(math.dist(a, b) / step_m))
            for i in range(1, n + 1):
                f = i / n
                out.append((f"path_ne_m[{k}]", (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), d)))
        return out


@dataclass(frozen=True, slots=True)
class Arena:
    """The rectangle in the local frame the vehicles must stay in, and the ceiling above ground."""

    n_min_m: float
    n_max_m: float
    e_min_m: float
    e_max_m: float
    ceiling_m: float

    def __post_init__(self) -> None:
        for name in ("n_min_m", "n_max_m", "e_min_m", "e_max_m"):
            value = getattr(self, name)
            _require(_finite(value), name, "a finite number", value)
        _require(
            self.n_max_m > self.n_min_m, "n_max_m", f"more than n_min_m ({self.n_min_m:g})", self.n_max_m
        )
        _require(
            self.e_max_m > self.e_min_m, "e_max_m", f"more than e_min_m ({self.e_min_m:g})", self.e_max_m
        )
        _require(
            self.ceiling_m > 0 and _finite(self.ceiling_m), "ceiling_m", "a positive number", self.ceiling_m
        )


@dataclass(frozen=True, slots=True)
class WindModel:
    """Mean wind plus first-order Gauss-Markov gusts of stationary std gust_sigma_mps per axis."""

    mean_ned_mps: Vec3 = (0.0, 0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_tau_s: float = 1.0

    def __post_init__(self) -> None:
        _require(
            all(_finite(x) for x in self.mean_ned_mps), "mean_ned_mps", "finite numbers", self.mean_ned_mps
        )
        _require(
            self.gust_sigma_mps >= 0 and _finite(self.gust_sigma_mps),
            "gust_sigma_mps",
            "a number >= 0",
            self.gust_sigma_mps,
        )
        _require(
            self.gust_tau_s > 0 and _finite(self.gust_tau_s),
            "gust_tau_s",
            "a positive number",
            self.gust_tau_s,
        )


# Obstacles flattened into tuples of floats once, so the per-scan loops touch no attributes. Cylinder:
# n, e, radius, radius^2, top, index. Box: n, e, half sizes, bounding radius, cos/sin yaw, top, index.
_CylRow = tuple[float, float, float, float, float, int]
_BoxRow = tuple[float, float, float, float, float, float, float, float, int]


def _cyl_rows(obstacles: Sequence[Obstacle]) -> tuple[_CylRow, ...]:
    return tuple(
        (o.center_n_m, o.center_e_m, o.radius_m, o.radius_m * o.radius_m, o.height_m, i)
        for i, o in enumerate(obstacles)
        if isinstance(o, Cylinder)
    )


def _box_rows(obstacles: Sequence[Obstacle]) -> tuple[_BoxRow, ...]:
    rows: list[_BoxRow] = []
    for i, o in enumerate(obstacles):
        if isinstance(o, Box):
            hn, he = o.size_n_m / 2, o.size_e_m / 2
            rows.append(
                (
                    o.center_n_m,
                    o.center_e_m,
                    hn,
                    he,
                    math.hypot(hn, he),
                    math.cos(o.yaw_rad),
                    math.sin(o.yaw_rad),
                    o.height_m,
                    i,
                )
            )
    return tuple(rows)


@dataclass(frozen=True, slots=True)
class World:
    """Everything static about a run; its local NED frame starts at (origin_lat_deg, origin_lon_deg).

    Geodetic conversions (pymap3d) take origin_alt_msl_m as the origin's height: across an arena a few km
    wide the geoid-ellipsoid offset is nearly constant, so heights stay MSL to within centimetres.
    """

    name: str
    origin_lat_deg: float
    origin_lon_deg: float
    origin_alt_msl_m: float
    arena: Arena
    obstacles: tuple[Obstacle, ...] = ()
    targets: tuple[Target, ...] = ()
    wind: WindModel = field(default_factory=WindModel)
    _cyls: tuple[_CylRow, ...] = field(init=False, repr=False, compare=False, hash=False)
    _boxes: tuple[_BoxRow, ...] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        _require(bool(self.name), "name", "a non-empty string", self.name)
        _require(
            -90 <= self.origin_lat_deg <= 90, "origin_lat_deg", "a latitude in [-90, 90]", self.origin_lat_deg
        )
        _require(
            -180 <= self.origin_lon_deg <= 180,
            "origin_lon_deg",
            "a longitude in [-180, 180]",
            self.origin_lon_deg,
        )
        _require(_finite(self.origin_alt_msl_m), "origin_alt_msl_m", "a finite number", self.origin_alt_msl_m)
        seen: set[str] = set()
        for i, target in enumerate(self.targets):
            if target.name in seen:
                raise WorldError(f"targets[{i}].name: duplicate target name {target.name!r}")
            seen.add(target.name)
        object.__setattr__(self, "_cyls", _cyl_rows(self.obstacles))
        object.__setattr__(self, "_boxes", _box_rows(self.obstacles))
        self._check_targets_clear()

    def _check_targets_clear(self) -> None:
        """A `target` (the detector's class, what a mission reaches) must not stand in an obstacle anywhere
        on its walk: it could be neither seen whole nor reached. Markers on obstacles are meant to touch."""
        for i, target in enumerate(self.targets):
            if target.kind != "target":
                continue
            for key, point in target.footprint_samples():
                hit = self.contact(point, target.size_m / 2)
                if hit is not None:
                    j = self.obstacles.index(hit)
                    where = "" if key == "pos_ned_m" else f" (its walk reaches ({point[0]:g}, {point[1]:g}))"
                    raise WorldError(
                        f"targets[{i}].{key}: target {target.name!r} is inside obstacles[{j}] "
                        f"({type(hit).__name__.lower()} at ({hit.center_n_m:g}, {hit.center_e_m:g})){where}"
                    )

    def at(self, t_s: float) -> World:
        """This world with every moving target where it is t_s seconds into the run (self if none moves)."""
        if not any(t.moving for t in self.targets):
            return self
        moved = tuple(
            dataclasses.replace(t, pos_ned_m=t.position_at(t_s), path_ne_m=(), speed_mps=0.0)
            if t.moving
            else t
            for t in self.targets
        )
        return dataclasses.replace(self, targets=moved)

    def target(self, name: str) -> Target:
        """The target called name; an unknown name raises WorldError with the closest names."""
        for target in self.targets:
            if target.name == name:
                return target
        names = [t.name for t in self.targets]
        raise WorldError(f"world {self.name!r}: no target {name!r}{did_you_mean(name, names)}")

    def inside_arena(self, pos_ned_m: Vec3) -> bool:
        """Whether a point is in the arena rectangle and below its ceiling (ground contact is physics)."""
        n, e, d = pos_ned_m
        a = self.arena
        return a.n_min_m <= n <= a.n_max_m and a.e_min_m <= e <= a.e_max_m and -d <= a.ceiling_m

    def ray_distance(
        self, n_m: float, e_m: float, d_m: float, bearing_rad: float, max_range_m: float
    ) -> float:
        """Distance along a horizontal ray at height -d_m to the first obstacle (max_range_m if none nearer).

        bearing 0 is north, pi/2 east. Obstacles lower than the ray's height are not seen; a ray that starts
        inside an obstacle returns 0.
        """
        return self.ray_distances(n_m, e_m, d_m, (bearing_rad,), max_range_m)[0]

    def ray_distances(
        self, n_m: float, e_m: float, d_m: float, bearings_rad: Sequence[float], max_range_m: float
    ) -> list[float]:
        """ray_distance for several bearings from one point at once (what a ranging scan needs).

        Exact ray-circle and ray-rectangle (slab) intersections in plain Python: with an obstacle culled by
        its bounding circle before any ray is tried, this beats numpy for the tens of obstacles a world has.
        """
        height_m = -d_m
        dirs = [(math.cos(b), math.sin(b)) for b in bearings_rad]
        best = [max_range_m] * len(dirs)
        for cn, ce, r, r2, top, _ in self._cyls:
            if top < height_m:
                continue
            fn, fe = n_m - cn, e_m - ce
            f2 = fn * fn + fe * fe
            reach = max_range_m + r
            if f2 > reach * reach:
                continue
            c = f2 - r2
            if c <= 0.0:
                return [0.0] * len(dirs)
            # |f + t u|^2 = r^2 with |u| = 1: t^2 + 2 b t + c = 0, nearest root -b - sqrt(b^2 - c).
            for k, (un, ue) in enumerate(dirs):
                b = fn * un + fe * ue
                if b >= 0.0:
                    continue  # pointing away from the centre while outside: no hit ahead
                disc = b * b - c
                if disc < 0.0:
                    continue
                t = -b - math.sqrt(disc)
                best[k] = t if t < best[k] else best[k]
        for cn, ce, hn, he, r_bound, cos_y, sin_y, top, _ in self._boxes:
            if top < height_m:
                continue
            fn, fe = n_m - cn, e_m - ce
            reach = max_range_m + r_bound
            if fn * fn + fe * fe > reach * reach:
                continue
            # Ray origin in the box's own axes (its size_n side along x).
            x = fn * cos_y + fe * sin_y
            y = -fn * sin_y + fe * cos_y
            if abs(x) <= hn and abs(y) <= he:
                return [0.0] * len(dirs)
            # Slab method: the ray is inside the x slab for t in [tx1, tx2] and the y slab for [ty1, ty2];
            # it enters the box where both hold, if that happens ahead (t >= 0) and before the best so far.
            for k, (un, ue) in enumerate(dirs):
                ux = un * cos_y + ue * sin_y
                uy = -un * sin_y + ue * cos_y
                t_near, t_far = 0.0, best[k]
                # Conditional expressions, not min()/max(): this loop runs per ray and obstacle.
                if ux != 0.0:
                    t1, t2 = (-hn - x) / ux, (hn - x) / ux
                    if t1 > t2:
                        t1, t2 = t2, t1
                    t_near = t1 if t1 > t_near else t_near
                    t_far = t2 if t2 < t_far else t_far
                elif abs(x) > hn:
                    continue
                if uy != 0.0:
                    t1, t2 = (-he - y) / uy, (he - y) / uy
                    if t1 > t2:
                        t1, t2 = t2, t1
                    t_near = t1 if t1 > t_near else t_near
                    t_far = t2 if t2 < t_far else t_far
                elif abs(y) > he:
                    continue
                if t_near <= t_far:
                    best[k] = t_near
        return best

    def contact(self, pos_ned_m: Vec3, radius_m: float) -> Obstacle | None:
        """The obstacle a sphere of radius_m at pos_ned_m touches (the nearest one if several), else None."""
        n, e, d = pos_ned_m
        height_m = -d
        best_gap = math.inf
        best_idx = -1
        for cn, ce, r, _, top, i in self._cyls:
            fn, fe = n - cn, e - ce
            reach = r + radius_m
            f2 = fn * fn + fe * fe
            if f2 > reach * reach:
                continue
            gap = math.hypot(max(math.sqrt(f2) - r, 0.0), _vertical_gap(height_m, top))
            if gap < best_gap:
                best_gap, best_idx = gap, i
        for cn, ce, hn, he, r_bound, cos_y, sin_y, top, i in self._boxes:
            fn, fe = n - cn, e - ce
            reach = r_bound + radius_m
            if fn * fn + fe * fe > reach * reach:
                continue
            dx = max(abs(fn * cos_y + fe * sin_y) - hn, 0.0)
            dy = max(abs(-fn * sin_y + fe * cos_y) - he, 0.0)
            gap = math.sqrt(dx * dx + dy * dy + _vertical_gap(height_m, top) ** 2)
            if gap < best_gap:
                best_gap, best_idx = gap, i
        if best_idx >= 0 and best_gap <= radius_m:
            return self.obstacles[best_idx]
        return None

    def line_of_sight(self, a_ned_m: Vec3, b_ned_m: Vec3) -> bool:
        """Whether the straight segment from a to b passes no obstacle (what a radio link between two
        vehicles needs; an end inside an obstacle is not in sight).

        With P(t) = a + t (b - a), t in [0, 1]: an obstacle blocks when its footprint (the circle, or the
        rectangle by the slab method) and its height span [0, top] hold P(t) for a common t. Both are
        intervals of t (the height is linear in t), so the test is an interval intersection.
        """
        an, ae, ad = a_ned_m
        dn, de, dd = b_ned_m[0] - an, b_ned_m[1] - ae, b_ned_m[2] - ad
        # Height -d(t) = -(ad + t dd) in [0, top]: an interval of t, clipped to [0, 1].
        h0, dh = -ad, -dd
        for cn, ce, _, r2, top, _ in self._cyls:
            lo, hi = _linear_span(h0, dh, 0.0, top)
            if lo > hi:
                continue
            # |f + t u|^2 <= r^2 with f = a - c, u = b - a: A t^2 + 2 B t + C <= 0.
            fn, fe = an - cn, ae - ce
            A = dn * dn + de * de
            B = fn * dn + fe * de
            C = fn * fn + fe * fe - r2
            if A == 0.0:
                if C > 0.0:
                    continue
            else:
                disc = B * B - A * C
                if disc < 0.0:
                    continue
                root = math.sqrt(disc)
                lo, hi = max(lo, (-B - root) / A), min(hi, (-B + root) / A)
            if lo <= hi:
                return False
        for cn, ce, hn, he, _, cos_y, sin_y, top, _ in self._boxes:
            lo, hi = _linear_span(h0, dh, 0.0, top)
            fn, fe = an - cn, ae - ce
            x, y = fn * cos_y + fe * sin_y, -fn * sin_y + fe * cos_y
            ux, uy = dn * cos_y + de * sin_y, -dn * sin_y + de * cos_y
            lo_x, hi_x = _linear_span(x, ux, -hn, hn)
            lo_y, hi_y = _linear_span(y, uy, -he, he)
            if max(lo, lo_x, lo_y) <= min(hi, hi_x, hi_y):
                return False
        return True


def _linear_span(x0: float, dx: float, lo: float, hi: float) -> tuple[float, float]:
    """The t in [0, 1] with lo <= x0 + t dx <= hi, as (first, last); first > last when there is none."""
    if dx == 0.0:
        return (0.0, 1.0) if lo <= x0 <= hi else (1.0, 0.0)
    t1, t2 = (lo - x0) / dx, (hi - x0) / dx
    if t1 > t2:
        t1, t2 = t2, t1
    return max(t1, 0.0), min(t2, 1.0)


def _vertical_gap(height_m: float, top_m: float) -> float:
    # Obstacles span heights [0, top]; a point below ground is as far from them as it is below ground.
    return max(height_m - top_m, -height_m, 0.0)


class GustGenerator:
    """Total wind (mean + gusts) in NED, reproducible for a seed.

    Each axis's gust is a first-order Gauss-Markov process with stationary std gust_sigma_mps and correlation
    time gust_tau_s, discretised exactly: g' = a g + sigma sqrt(1 - a^2) w, a = exp(-dt/tau), w ~ N(0, 1).
    The gust starts from the stationary distribution, so statistics hold from the first step.
    """

    # Normals are drawn in blocks: one numpy call per block instead of one per physics step.
    _BLOCK: Final = 256

    __slots__ = (
        "_a",
        "_dt_s",
        "_gd",
        "_ge",
        "_gn",
        "_mean",
        "_noise",
        "_noise_gain",
        "_rng",
        "_sigma",
        "_tau_s",
    )

    def __init__(self, wind: WindModel, seed: int) -> None:
        self._mean = wind.mean_ned_mps
        self._sigma = wind.gust_sigma_mps
        self._tau_s = wind.gust_tau_s
        self._rng = np.random.default_rng(seed)
        w0 = self._rng.standard_normal(3).tolist()
        self._gn, self._ge, self._gd = (self._sigma * w for w in w0)
        self._noise: list[list[float]] = []
        # a and its noise gain are cached for the last dt: the physics steps at one fixed dt.
        self._dt_s = math.nan
        self._a = 0.0
        self._noise_gain = 0.0

    def step(self, dt_s: float) -> Vec3:
        """Advance the gusts by dt_s seconds and return the total wind NED in m/s."""
        if not dt_s > 0:
            raise ValueError(f"GustGenerator.step: dt_s must be positive, got {dt_s!r}")
        if self._sigma == 0.0:
            return self._mean
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            self._a = math.exp(-dt_s / self._tau_s)
            self._noise_gain = self._sigma * math.sqrt(1.0 - self._a * self._a)
        if not self._noise:
            self._noise = self._rng.standard_normal((self._BLOCK, 3)).tolist()[::-1]
        wn, we, wd = self._noise.pop()
        a, k = self._a, self._noise_gain
        self._gn = a * self._gn + k * wn
        self._ge = a * self._ge + k * we
        self._gd = a * self._gd + k * wd
        mn, me, md = self._mean
        return (mn + self._gn, me + self._ge, md + self._gd)


# --- world files -------------------------------------------------------------------------------------------

_OBSTACLE_TYPES: Final = {"cylinder": Cylinder, "box": Box}


def _build(v: Validator, cls: type[_T], table: Mapping[str, Any], where: str) -> _T | None:
    """cls from the table's keys, by its fields' types; None when anything was wrong (reported)."""
    built: _T | None = v.construct(cls, v.fill(cls, table, where), where, (WorldError,))
    return built


def _read_obstacle(v: Validator, where: str, t: Mapping[str, Any]) -> Obstacle | None:
    kind = v.one_of(t, "type", _OBSTACLE_TYPES, "obstacle type", where)
    if kind is None:
        v.check_keys(
            t, ["type", *sorted({k for c in _OBSTACLE_TYPES.values() for k in init_fields(c)})], where
        )
        return None
    cls = _OBSTACLE_TYPES[kind]
    v.check_keys(t, ["type", *init_fields(cls)], where)
    obstacle: Obstacle | None = _build(v, cls, t, where)
    return obstacle


def parse_world(data: Mapping[str, Any], source: str, default_name: str) -> World:
    """Build a World from parsed TOML; every problem raises one WorldError, a line each naming the file
    and the key (read through edge.service.validation, as the scenarios and the daemon's config are)."""
    v = Validator(source)
    v.check_keys(data, init_fields(World), "")
    name = v.get(data, "name", str, default=default_name)
    lat = v.get(data, "origin_lat_deg", float)
    lon = v.get(data, "origin_lon_deg", float)
    alt = v.get(data, "origin_alt_msl_m", float)
    arena_t = v.table(data, "arena")
    if "arena" not in data:
        v.error("arena", "missing required table [arena]")
    arena: Arena | None = None
    if arena_t is not None:
        v.check_keys(arena_t, init_fields(Arena), "arena")
        arena = _build(v, Arena, arena_t, "arena")
    wind_t = v.table(data, "wind")
    wind = WindModel()
    if wind_t is not None:
        v.check_keys(wind_t, init_fields(WindModel), "wind")
        wind = _build(v, WindModel, wind_t, "wind") or wind
    obstacles = []
    for i, t in enumerate(v.tables(data, "obstacles")):
        obstacles.append(_read_obstacle(v, f"obstacles[{i}]", t))
    targets = []
    for i, t in enumerate(v.tables(data, "targets")):
        v.check_keys(t, init_fields(Target), f"targets[{i}]")
        targets.append(_build(v, Target, t, f"targets[{i}]"))
    if v.errors or arena is None:
        raise WorldError("\n".join(v.errors))
    try:
        return World(
            name=name,
            origin_lat_deg=lat,
            origin_lon_deg=lon,
            origin_alt_msl_m=alt,
            arena=arena,
            obstacles=tuple(o for o in obstacles if o is not None),
            targets=tuple(t for t in targets if t is not None),
            wind=wind,
        )
    except WorldError as exc:
        raise WorldError(f"{source}: {exc}") from None


def load_world(path: str | Path) -> World:
    """Read a world TOML file; every problem raises WorldError naming the file and the field."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise WorldError(f"{path}: no such world file") from None
    except OSError as exc:
        raise WorldError(f"{path}: cannot read world file: {exc.strerror}") from None
    return _parse_bytes(raw, str(path), p.stem)


def _parse_bytes(raw: bytes, source: str, default_name: str) -> World:
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise WorldError(f"{source}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise WorldError(f"{source}: not valid TOML: {exc}") from None
    return parse_world(data, source, default_name)


def builtin_world_names() -> list[str]:
    """Names of the world files shipped in hil/worlds/, sorted."""
    folder = importlib.resources.files("hil.worlds")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def builtin_world_path(name: str) -> Path:
    """Path of a shipped world file, e.g. builtin_world_path("arena"); an unknown name suggests close ones."""
    names = builtin_world_names()
    if name not in names:
        raise WorldError(
            f"no built-in world {name!r}{did_you_mean(name, names)}; built-in: {', '.join(names)}"
        )
    # The package is installed as plain files (setuptools package data), so the resource is a real path.
    return Path(str(importlib.resources.files("hil.worlds").joinpath(f"{name}.toml")))


def builtin_world(name: str) -> World:
    """A shipped world by name ("arena", "empty", "obstacles")."""
    return load_world(builtin_world_path(name))
