"""Random navigation maps: the obstacle field, start, goal and initial heading of one episode, from one seed.

An episode is a pure function of (preset, episode seed). The seed ranges are disjoint, so no training
episode can be an evaluation or planner-tuning map:

    training episodes   [0, 1e9)          drawn by each worker's own generator
    evaluation maps     1e9 + i           the fixed held-out set (EVAL_SEED_BASE)
    planner tuning      2e9 + i           kept apart for tuning the classical planner (TUNE_SEED_BASE)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError
from hil.learn.nav.presets import NavPreset
from hil.sim.world import Arena, Box, Cylinder, WindModel, World

F64 = npt.NDArray[np.float64]

TRAIN_SEED_LIMIT = 1_000_000_000
EVAL_SEED_BASE = 1_000_000_000
TUNE_SEED_BASE = 2_000_000_000
_MAX_TRIES = 10_000


@dataclass(frozen=True)
class Episode:
    """One map and task. Obstacles are all grid_n^2 layout slots; a gap has present False."""

    seed: int
    centers_ne_m: F64
    radii_m: F64
    present: npt.NDArray[np.bool_]
    start_ne_m: F64
    goal_ne_m: F64
    heading_rad: float

    @property
    def straight_m(self) -> float:
        return float(np.hypot(*(self.goal_ne_m - self.start_ne_m)))

    @property
    def goal_bearing_rad(self) -> float:
        """The bearing from start to goal (the heading convention: atan2(east, north))."""
        d = self.goal_ne_m - self.start_ne_m
        return math.atan2(float(d[1]), float(d[0]))


def eval_seeds(count: int) -> list[int]:
    return [EVAL_SEED_BASE + i for i in range(count)]


def tune_seeds(count: int) -> list[int]:
    return [TUNE_SEED_BASE + i for i in range(count)]


def clearance_m(
    point: F64, centers: F64, radii: F64, present: npt.NDArray[np.bool_], arena_half_m: float
) -> float:
    """Distance from a point to the nearest obstacle surface or wall (negative inside an obstacle)."""
    d = np.hypot(centers[:, 0] - point[0], centers[:, 1] - point[1]) - radii
    obstacle = float(np.min(d[present])) if np.any(present) else math.inf
    wall = arena_half_m - float(np.max(np.abs(point)))
    return min(obstacle, wall)


def generate_episode(p: NavPreset, seed: int) -> Episode:
    """The map, start, goal and heading of episode `seed` (module docstring for the seed ranges)."""
    if not 0 <= seed < 2**63:
        raise ConfigError(f"episode seed {seed!r}: expected an integer in [0, 2**63)")
    rng = np.random.default_rng(seed)
    idx = np.arange(p.grid_n, dtype=np.float64) - (p.grid_n - 1) / 2.0
    gn, ge = np.meshgrid(idx * p.grid_spacing_m, idx * p.grid_spacing_m, indexing="ij")
    centers = np.stack([gn.ravel(), ge.ravel()], axis=1)
    centers = centers + rng.uniform(-p.jitter_m, p.jitter_m, size=centers.shape)
    present = rng.random(len(centers)) >= p.gap_probability
    radii = np.full(centers.shape[0], p.obstacle_radius_m)
    start, goal, heading = draw_task(p, seed, rng, centers, radii, present)
    return Episode(seed, centers, radii, present, start, goal, heading)


def draw_task(
    p: NavPreset,
    seed: int,
    rng: np.random.Generator,
    centers: F64,
    radii: F64,
    present: npt.NDArray[np.bool_],
    accept: Callable[[F64, F64], bool] | None = None,
) -> tuple[F64, F64, float]:
    """A start, goal and heading on this map (the preset's rules); `accept(start, goal)` may reject a
    candidate pair (the swarm keeps its vehicles and targets apart). Without it the draws are exactly
    those `generate_episode` has always made."""
    if p.uniform_distance:
        return _distance_first(p, seed, rng, centers, radii, present, accept)
    for _ in range(_MAX_TRIES):
        start = rng.uniform(-p.spawn_half_m, p.spawn_half_m, size=2)
        if clearance_m(start, centers, radii, present, p.arena_half_m) < p.start_clearance_m:
            continue
        for _ in range(100):
            dist = rng.uniform(p.min_start_goal_m, p.max_start_goal_m)
            ang = rng.uniform(-math.pi, math.pi)
            goal = start + dist * np.array([math.cos(ang), math.sin(ang)])
            if np.max(np.abs(goal)) > p.spawn_half_m:
                continue
            if clearance_m(goal, centers, radii, present, p.arena_half_m) >= p.goal_clearance_m:
                if accept is not None and not accept(start, goal):
                    break
                heading = float(rng.uniform(-math.pi, math.pi))
                return start, goal, heading
    raise ConfigError(f"preset {p.name!r}: no free start and goal found for episode seed {seed}")


def _distance_first(
    p: NavPreset,
    seed: int,
    rng: np.random.Generator,
    centers: F64,
    radii: F64,
    present: npt.NDArray[np.bool_],
    accept: Callable[[F64, F64], bool] | None = None,
) -> tuple[F64, F64, float]:
    """Start and goal with the distance drawn first (NavPreset.uniform_distance): a distance, a direction
    whose offset fits the spawn square, then the start uniform where start and goal both lie in it."""
    h = p.spawn_half_m
    for _ in range(_MAX_TRIES):
        dist = rng.uniform(p.min_start_goal_m, p.max_start_goal_m)
        ang = rng.uniform(-math.pi, math.pi)
        off = dist * np.array([math.cos(ang), math.sin(ang)])
        if np.any(np.abs(off) > 2.0 * h):
            continue
        low = -h + np.maximum(0.0, -off)
        high = h - np.maximum(0.0, off)
        start = rng.uniform(low, high)
        goal = start + off
        if clearance_m(start, centers, radii, present, p.arena_half_m) < p.start_clearance_m:
            continue
        if clearance_m(goal, centers, radii, present, p.arena_half_m) >= p.goal_clearance_m:
            if accept is not None and not accept(start, goal):
                continue
            heading = float(rng.uniform(-math.pi, math.pi))
            return start, goal, heading
    raise ConfigError(f"preset {p.name!r}: no free start and goal found for episode seed {seed}")


def episode_world(
    p: NavPreset,
    episode: Episode,
    *,
    obstacle_height_m: float = 10.0,
    name: str = "",
    site: World | None = None,
) -> World:
    """The episode's obstacle field as a bench World: cylinders up to obstacle_height_m, and the walls.

    The kinematic environment's walls become four 1 m thick boxes just outside +-arena_half_m (the bench
    rangers see them, touching one is a crash); the bench arena is 1 m wider. Origin and wind: those of
    `site` (its obstacles, targets and arena are not used), by default the bench's site without wind.
    """
    a = p.arena_half_m
    walls = (
        Box(a + 0.5, 0.0, 1.0, 2.0 * a + 2.0, obstacle_height_m),
        Box(-a - 0.5, 0.0, 1.0, 2.0 * a + 2.0, obstacle_height_m),
        Box(0.0, a + 0.5, 2.0 * a + 2.0, 1.0, obstacle_height_m),
        Box(0.0, -a - 0.5, 2.0 * a + 2.0, 1.0, obstacle_height_m),
    )
    cyl = tuple(
        Cylinder(float(c[0]), float(c[1]), float(r), obstacle_height_m)
        for c, r, ok in zip(episode.centers_ne_m, episode.radii_m, episode.present, strict=True)
        if ok
    )
    return World(
        name=name or f"nav-{p.name}-{episode.seed}",
        origin_lat_deg=site.origin_lat_deg if site is not None else 44.725801,
        origin_lon_deg=site.origin_lon_deg if site is not None else -93.075866,
        origin_alt_msl_m=site.origin_alt_msl_m if site is not None else 285.2111,
        arena=Arena(-a - 1.0, a + 1.0, -a - 1.0, a + 1.0, 4.0 * obstacle_height_m),
        obstacles=(*cyl, *walls),
        wind=site.wind if site is not None else WindModel(),
    )
