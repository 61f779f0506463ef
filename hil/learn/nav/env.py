"""The navigation environment: one numpy core stepping N episodes at once, as a vector and a Gymnasium env.

Each step (edge.policy.observation for the model and the arrays):

1. the action moves the vehicle from p to p' (kinematic_step);
2. collision if the segment p -> p' comes within collision_margin_m of a cylinder's surface or p' within
   collision_margin_m of a wall: terminated, failure (checked first, so a step that also passes the goal
   is a collision);
3. success if the segment passes within C of the goal: terminated; the path ends where the segment enters
   the C circle (so a flight straight at the goal flies exactly the straight distance |goal - start| - C);
4. truncation at max_steps.

The vehicle follows the model exactly unless the preset gives it the bench vehicle's lag
(`velocity_lag_s`, `yaw_lag_s`): then its velocity and yaw follow the model's speed along heading as
first-order lags (exact over a step of constant command), the vehicle moves with that velocity, and the
rangers look along its yaw; the observation keeps the model's speed and heading (what the navigation
mission feeds the policy) with the true position.

The rangers the policy sees are exact unless the preset gives them the bench's model: white noise
(`ranger_sigma_m`) and dropouts (`ranger_dropout_probability`, independently per ray and step), a lost
reading replaced by that ray's last reading as the navigation mission bridges it. Rewards and collisions
always use the true distances. The sensor draws come from their own generator (`sensor_seed`), and only
when the model is on, so exact-ranger runs draw exactly what they drew before.

With a radio model (`NavPreset.radio`, hil.sim.radio) each step also samples the air-ground link at the
new position: the total reward is charged `outage_weight` for a step in outage, the result carries the
outage and the episode's outage steps and longest outage, and with `radio_history` > 0 the observation
has the last readings after its OBS_DIM elements (hil.learn.nav.link). Without one nothing changes.

Rewards (presets.RewardParams: goal progress less path flown; proximity and collision) come as three
arrays: approach, evade and total. The Gymnasium env returns the total as its reward, the others in info.
`VecNavEnv` resets finished episodes in the same step (the returned observation is the new episode's;
the last one of the old is in `StepResult.final_obs`),
or, given a fixed list of episode seeds (evaluation), plays each once and then leaves it finished.
Env i of a VecNavEnv seeded s draws its episodes exactly as a NavEnv reset with seed s + i.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from edge.policy.observation import (
    ACT_DIM,
    N_RAYS,
    OBS_DIM,
    RAY_OFFSETS_RAD,
    features,
    kinematic_step,
    wrap_pi,
)
from hil.errors import ConfigError
from hil.learn.nav.link import LinkLog
from hil.learn.nav.maps import TRAIN_SEED_LIMIT, Episode, generate_episode
from hil.learn.nav.presets import NavPreset
from hil.sim.planar import segment_closest

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]

_OFFSETS = np.asarray(RAY_OFFSETS_RAD, dtype=np.float64)
OBS_LOW = np.array([0.0] * N_RAYS + [0.0, -1.0, -1.0, 0.0], dtype=np.float32)
OBS_HIGH = np.ones(OBS_DIM, dtype=np.float32)


def observation_bounds(preset: NavPreset) -> tuple[F32, F32]:
    """The observation's bounds: OBS_LOW / OBS_HIGH, then [-1, 1] for each radio_history reading."""
    h = preset.radio_history
    low = np.concatenate([OBS_LOW, np.full(h, -1.0, dtype=np.float32)])
    return low, np.ones(OBS_DIM + h, dtype=np.float32)


def cast_rays(
    pos: F64, heading: F64, centers: F64, radii: F64, present: B, arena_half_m: float, reach_m: float
) -> F64:
    """Ranges [N, 9] along heading + RAY_OFFSETS to the first cylinder or wall, at most reach_m.

    Ray p + t u against circle |x - c| = r: t^2 + 2 b t + c0 = 0 with b = (p - c).u, c0 = |p - c|^2 - r^2;
    nearest root t = -b - sqrt(b^2 - c0) when b < 0 and b^2 >= c0. Inside a cylinder (c0 <= 0) reads 0.
    """
    ang = heading[:, None] + _OFFSETS[None, :]
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # [N, R, 2]
    f = pos[:, None, :] - centers  # [N, K, 2]
    b = np.einsum("nrd,nkd->nrk", u, f)
    c0 = np.einsum("nkd,nkd->nk", f, f) - radii**2
    disc = b * b - c0[:, None, :]
    hit = present[:, None, :] & (b < 0.0) & (disc >= 0.0)
    t = np.where(hit, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    inside = present & (c0 <= 0.0)
    t = np.where(inside[:, None, :], 0.0, t)
    obstacle = t.min(axis=2) if t.shape[2] else np.full(ang.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        tw = np.where(
            u > 0.0,
            (arena_half_m - pos[:, None, :]) / u,
            np.where(u < 0.0, (-arena_half_m - pos[:, None, :]) / u, np.inf),
        )
    wall = np.maximum(tw.min(axis=2), 0.0)
    return np.asarray(np.minimum(np.minimum(obstacle, wall), reach_m), dtype=np.float64)


def _within_reach(pos: F64, centers: F64, radii: F64, present: B, reach_m: float) -> tuple[F64, F64, B]:
    """The cylinders a ray from pos [N, 2] can meet within reach_m (surface nearer than the reach), as
    [N, K', ...] arrays with K' the most any row has (the rest masked): cast_rays reads the same ranges
    from them as from all K, in a fraction of the time on maps where few cylinders are near."""
    k = centers.shape[1]
    if k <= 8:
        return centers, radii, present
    gap = np.hypot(pos[:, None, 0] - centers[..., 0], pos[:, None, 1] - centers[..., 1]) - radii
    near = present & (gap < reach_m)
    keep = max(int(near.sum(axis=1).max()), 1)
    if keep >= k:
        return centers, radii, present
    order = np.argsort(~near, axis=1, kind="stable")[:, :keep]
    rows = np.arange(pos.shape[0])[:, None]
    return centers[rows, order], radii[rows, order], near[rows, order]


def circle_entry_fraction(p0: F64, p1: F64, centres: F64, radius: float) -> F64:
    """Where segments p0 -> p1 [N, 2] first come within radius of centres [N, 2], as a fraction of each.

    The smaller root of |p0 + t (p1 - p0) - c|^2 = radius^2, clipped to [0, 1]; 0 for a segment starting
    inside, 1 for one that never enters (the caller only asks where it does).
    """
    d = p1 - p0
    w = p0 - centres
    a = np.einsum("nd,nd->n", d, d)
    b = np.einsum("nd,nd->n", w, d)
    c = np.einsum("nd,nd->n", w, w) - radius * radius
    disc = b * b - a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_in = np.where(a > 0.0, (-b - root) / a, np.inf)
        t_out = np.where(a > 0.0, (-b + root) / a, -np.inf)
    misses = (disc < 0.0) | (t_out < 0.0) | (t_in > 1.0)
    t = np.where(c <= 0.0, 0.0, np.where(misses, 1.0, t_in))
    return np.asarray(np.clip(t, 0.0, 1.0), dtype=np.float64)


@dataclass
class StepResult:
    obs: F32
    reward_total: F64
    reward_approach: F64
    reward_evade: F64
    terminated: B
    truncated: B
    final_obs: F32
    """For finished envs, the last observation of the finished episode (else equal to obs)."""
    success: B
    collision: B
    path_length_m: F64
    """Flown path of the finished episodes (on success, to where the last step entered the C circle)."""
    straight_m: F64
    """Shortest distance to the success circle: |goal - start| - C."""
    episode_seed: npt.NDArray[np.int64]
    steps: npt.NDArray[np.int64]
    outage: B
    """The link was in outage after this step (always False without a radio model)."""
    outage_steps: npt.NDArray[np.int64]
    """Steps in outage so far this episode."""
    longest_outage_steps: npt.NDArray[np.int64]
    """The episode's longest run of consecutive outage steps so far."""


class NavBatch:
    """The state of N episodes and the one step function every environment here uses."""

    def __init__(self, preset: NavPreset, num_envs: int, sensor_seed: int = 0) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs {num_envs!r}: expected >= 1")
        p = self.preset = preset
        self.spec = preset.obs_spec
        k = p.grid_n * p.grid_n
        n = self.n = num_envs
        self.centers = np.zeros((n, k, 2))
        self.radii = np.zeros((n, k))
        self.present = np.zeros((n, k), dtype=bool)
        self.pos = np.zeros((n, 2))
        self.start = np.zeros((n, 2))
        self.goal = np.zeros((n, 2))
        self.heading = np.zeros(n)
        self.speed = np.zeros(n)
        self.vel = np.zeros((n, 2))
        """The vehicle's velocity (north, east): the model's unless velocity_lag_s > 0."""
        self.yaw = np.zeros(n)
        """Where the rangers look: the model's heading unless yaw_lag_s > 0."""
        self.velocity_lag_s = np.full(n, preset.velocity_lag_s)
        """Each episode's velocity lag (the preset's, times a draw when lag_scale_low < lag_scale_high)."""
        self.yaw_lag_s = np.full(n, preset.yaw_lag_s)
        self.steps = np.zeros(n, dtype=np.int64)
        self.path = np.zeros(n)
        self.seed = np.zeros(n, dtype=np.int64)
        self.ranges = np.zeros((n, N_RAYS))
        """The true ranger distances (rewards, collisions)."""
        self.seen = np.zeros((n, N_RAYS))
        """The ranger distances the policy sees (the true ones unless the preset has a ranger model)."""
        self.sensor_rng = _rng(sensor_seed)
        self.link = (
            LinkLog(preset.radio, preset.arena_half_m, n, 1, preset.radio_history)
            if preset.radio is not None
            else None
        )

    @property
    def sensor_model(self) -> bool:
        return self.preset.ranger_sigma_m > 0.0 or self.preset.ranger_dropout_probability > 0.0

    def sense(self, true_m: F64, last_m: F64 | None) -> F64:
        """What the rangers read of true distances [M, 9]: noise, then each dropout the ray's last reading
        (`last_m`; None at an episode's first step, which reads without dropouts)."""
        p = self.preset
        if not self.sensor_model:
            return true_m
        noisy = true_m + p.ranger_sigma_m * self.sensor_rng.standard_normal(true_m.shape)
        # As the bench's rangers: a ray with nothing within reach reads the reach, without noise.
        noisy = np.where(true_m >= p.reach_m, p.reach_m, np.clip(noisy, 0.0, p.reach_m))
        lost = self.sensor_rng.random(true_m.shape) < p.ranger_dropout_probability
        if last_m is None:
            return np.asarray(noisy, dtype=np.float64)
        return np.asarray(np.where(lost, last_m, noisy), dtype=np.float64)

    def load(self, i: int, ep: Episode) -> None:
        self.centers[i] = ep.centers_ne_m
        self.radii[i] = ep.radii_m
        self.present[i] = ep.present
        self.pos[i] = ep.start_ne_m
        self.start[i] = ep.start_ne_m
        self.goal[i] = ep.goal_ne_m
        self.heading[i] = ep.heading_rad
        self.speed[i] = 0.0
        self.vel[i] = 0.0
        self.yaw[i] = ep.heading_rad
        p = self.preset
        scale = 1.0
        if p.lag_scale_low < p.lag_scale_high and (p.velocity_lag_s > 0.0 or p.yaw_lag_s > 0.0):
            scale = float(self.sensor_rng.uniform(p.lag_scale_low, p.lag_scale_high))
        self.velocity_lag_s[i] = p.velocity_lag_s * scale
        self.yaw_lag_s[i] = p.yaw_lag_s * scale
        self.steps[i] = 0
        self.path[i] = 0.0
        self.seed[i] = ep.seed
        self.ranges[i] = self.rays(np.array([i]))[0]
        self.seen[i] = self.sense(self.ranges[i : i + 1], None)[0]
        if self.link is not None:
            self.link.load_map(i, ep.seed, ep.centers_ne_m, ep.radii_m, ep.present)
            self.link.start(np.array([i]), self.pos[i : i + 1])

    def rays(self, idx: npt.NDArray[np.int64], extra: tuple[F64, F64, B] | None = None) -> F64:
        """True ranges of episodes idx; `extra` (centres [M, J, 2], radii [M, J], present [M, J]) adds
        circles the rays also see (the swarm's peers)."""
        p = self.preset
        pos = self.pos[idx]
        centers, radii, present = _within_reach(
            pos, self.centers[idx], self.radii[idx], self.present[idx], p.reach_m
        )
        if extra is not None:
            centers = np.concatenate([centers, extra[0]], axis=1)
            radii = np.concatenate([radii, extra[1]], axis=1)
            present = np.concatenate([present, extra[2]], axis=1)
        return cast_rays(pos, self.yaw[idx], centers, radii, present, p.arena_half_m, p.reach_m)

    def observe(self, idx: npt.NDArray[np.int64] | None = None) -> F32:
        sel = np.arange(self.n) if idx is None else idx
        obs = features(
            self.seen[sel],
            self.speed[sel],
            self.heading[sel],
            self.pos[sel],
            self.goal[sel],
            spec=self.spec,
        )
        if self.link is not None and self.preset.radio_history:
            obs = np.concatenate([obs, self.link.history[sel].astype(np.float32)], axis=1)
        return obs

    def _lagged(self, p0: F64, w: F64, v: F64) -> F64:
        """The vehicle's step behind the model's (velocity_lag_s, yaw_lag_s): its new position; its
        velocity and yaw are updated."""
        p, dt = self.preset, self.preset.step_s
        cmd = v[:, None] * np.stack([np.cos(w), np.sin(w)], axis=1)
        # u(t) = c + (u0 - c) exp(-t / tau): exact for a command held over the step; tau 0: u = c.
        tau = self.velocity_lag_s[:, None]
        decay = np.where(tau > 0.0, np.exp(-dt / np.maximum(tau, 1e-12)), 0.0)
        p1 = p0 + cmd * dt + (self.vel - cmd) * tau * (1.0 - decay)
        self.vel = cmd + (self.vel - cmd) * decay
        tau_y = self.yaw_lag_s
        follow = np.where(tau_y > 0.0, 1.0 - np.exp(-dt / np.maximum(tau_y, 1e-12)), 1.0)
        turn = np.clip(wrap_pi(w - self.yaw) * follow, -p.max_heading_change_rad, p.max_heading_change_rad)
        self.yaw = np.where(tau_y > 0.0, wrap_pi(self.yaw + turn), w)
        return np.asarray(p1, dtype=np.float64)

    def move(self, a: F64) -> tuple[F64, F64]:
        """The vehicles fly actions a [N, 2] for one step (the model, behind its lags when the preset has
        them): the positions before and after; heading, speed, yaw and velocity are updated."""
        p = self.preset
        p0 = self.pos.copy()
        w, v, p1 = kinematic_step(self.heading, self.speed, p0, a, self.spec)
        if p.velocity_lag_s > 0.0 or p.yaw_lag_s > 0.0:
            p1 = self._lagged(p0, w, v)
        else:
            self.yaw = w
        self.pos, self.heading, self.speed = p1, w, v
        return p0, p1

    def obstacle_collision(self, p0: F64, p1: F64) -> B:
        """Whether segments p0 -> p1 [N, 2] come within collision_margin_m of a cylinder or a wall."""
        p = self.preset
        dist, _ = segment_closest(p0, p1, self.centers)
        surface = np.where(self.present, dist - self.radii, np.inf)
        collision = np.any(surface < p.collision_margin_m, axis=1)
        return np.asarray(collision | (np.max(np.abs(p1), axis=1) > p.arena_half_m - p.collision_margin_m))

    def advance(self, actions: F32 | F64) -> StepResult:
        """One step of every episode (module docstring); finished episodes keep their final state."""
        p, r = self.preset, self.preset.reward
        a = np.asarray(actions, dtype=np.float64).reshape(self.n, ACT_DIM)
        if not np.all(np.isfinite(a)):
            raise ConfigError(f"actions {a.tolist()!r}: not finite")
        d0 = np.hypot(*(self.goal - self.pos).T)
        p0, p1 = self.move(a)
        collision = self.obstacle_collision(p0, p1)
        gdist, _ = segment_closest(p0, p1, self.goal[:, None, :])
        success = (gdist[:, 0] <= p.success_radius_m) & ~collision
        seg = np.hypot(*(p1 - p0).T)
        flown = np.where(success, circle_entry_fraction(p0, p1, self.goal, p.success_radius_m) * seg, seg)
        self.path += flown
        self.steps += 1
        self.ranges = self.rays(np.arange(self.n))
        self.seen = self.sense(self.ranges, self.seen)
        d1 = np.where(success, gdist[:, 0], np.hypot(*(self.goal - p1).T))
        full_step_m = p.max_speed_mps * p.step_s
        progress = (d0 - d1) / full_step_m
        approach = r.progress_weight * progress - r.path_weight * flown / full_step_m - r.step_cost
        approach = approach + np.where(success, r.success_reward, 0.0)
        safe = r.safe_distance_frac * p.reach_m
        near = np.clip(1.0 - self.ranges.min(axis=1) / safe, 0.0, 1.0)
        fade = np.clip(d1 / r.goal_fade_m, 0.0, 1.0) if r.goal_fade_m > 0 else 1.0
        evade = -r.proximity_weight * near**2 * fade - np.where(collision, r.collision_penalty, 0.0)
        crash_approach = np.where(collision, r.approach_collision_penalty, 0.0)
        evade_goal = r.evade_progress_weight * progress - r.evade_path_weight * flown / full_step_m
        terminated = collision | success
        truncated = ~terminated & (self.steps >= p.max_steps)
        every = np.arange(self.n)
        outage = self.link.step(every, p1) if self.link is not None else np.zeros(self.n, dtype=bool)
        obs = self.observe()
        straight = np.maximum(np.hypot(*(self.goal - self.start).T) - p.success_radius_m, 1e-6)
        zeros = np.zeros(self.n, dtype=np.int64)
        return StepResult(
            obs=obs,
            reward_total=approach + evade - np.where(outage, r.outage_weight, 0.0),
            reward_approach=approach - crash_approach,
            reward_evade=evade + evade_goal,
            terminated=terminated,
            truncated=truncated,
            final_obs=obs.copy(),
            success=success,
            collision=collision,
            path_length_m=self.path.copy(),
            straight_m=straight,
            episode_seed=self.seed.copy(),
            steps=self.steps.copy(),
            outage=outage,
            outage_steps=self.link.outage_steps.copy() if self.link is not None else zeros,
            longest_outage_steps=self.link.longest.copy() if self.link is not None else zeros,
        )


def _rng(seed: int) -> np.random.Generator:
    """What gymnasium's `reset(seed=s)` makes (gymnasium.utils.seeding.np_random)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


class VecNavEnv:
    """N navigation episodes stepped together in numpy (the training workers and the evaluator)."""

    def __init__(
        self, preset: NavPreset, num_envs: int, seed: int | None = 0, episode_seeds: list[int] | None = None
    ) -> None:
        self.preset = preset
        self.fixed = episode_seeds is not None
        n = len(episode_seeds) if episode_seeds is not None else num_envs
        self.batch = NavBatch(preset, n, sensor_seed=(seed or 0) + 7_777_777)
        self.num_envs = n
        self.episode_seeds = list(episode_seeds or [])
        self.rngs = [_rng((seed or 0) + i) for i in range(n)]
        self.active = np.ones(n, dtype=bool)
        self.episodes_done = 0

    def _next_episode(self, i: int) -> Episode:
        if self.fixed:
            return generate_episode(self.preset, self.episode_seeds[i])
        return generate_episode(self.preset, int(self.rngs[i].integers(0, TRAIN_SEED_LIMIT)))

    def reset(self) -> F32:
        for i in range(self.num_envs):
            self.batch.load(i, self._next_episode(i))
        self.active[:] = True
        return self.batch.observe()

    def step(self, actions: F32 | F64) -> StepResult:
        a = np.where(self.active[:, None], actions, 0.0)
        res = self.batch.advance(a)
        done = (res.terminated | res.truncated) & self.active
        # Finished fixed episodes stay finished: no reward, no further outcome.
        for name in ("terminated", "truncated", "success", "collision", "outage"):
            setattr(res, name, getattr(res, name) & self.active)
        for name in ("reward_total", "reward_approach", "reward_evade"):
            setattr(res, name, np.where(self.active, getattr(res, name), 0.0))
        for i in np.flatnonzero(done):
            self.episodes_done += 1
            if self.fixed:
                self.active[i] = False
            else:
                self.batch.load(int(i), self._next_episode(int(i)))
        if not self.fixed and np.any(done):
            res.obs = self.batch.observe()
        return res

    @property
    def all_done(self) -> bool:
        return not bool(np.any(self.active))

    def get_state(self) -> dict[str, Any]:
        """What resuming a run needs: each worker's generator (episodes in flight are restarted)."""
        return {
            "rngs": [r.bit_generator.state for r in self.rngs],
            "episodes_done": self.episodes_done,
            "sensor_rng": self.batch.sensor_rng.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        for r, s in zip(self.rngs, state["rngs"], strict=True):
            r.bit_generator.state = s
        self.episodes_done = int(state["episodes_done"])
        if "sensor_rng" in state:  # checkpoints written before the ranger model have none
            self.batch.sensor_rng.bit_generator.state = state["sensor_rng"]


class NavEnv(gym.Env[F32, F32]):
    """The Gymnasium env: one episode of the preset; `reset(options={"episode_seed": s})` plays map s."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(self, preset: NavPreset) -> None:
        self.preset = preset
        self.batch = NavBatch(preset, 1)
        self.observation_space = gym.spaces.Box(*observation_bounds(preset), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[F32, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.batch.sensor_rng = _rng(seed + 7_777_777)
        if options and "episode_seed" in options:
            ep_seed = int(options["episode_seed"])
        else:
            ep_seed = int(self.np_random.integers(0, TRAIN_SEED_LIMIT))
        self.batch.load(0, generate_episode(self.preset, ep_seed))
        return self.batch.observe()[0], {"episode_seed": ep_seed}

    def step(self, action: F32) -> tuple[F32, float, bool, bool, dict[str, Any]]:
        res = self.batch.advance(np.asarray(action, dtype=np.float64)[None, :])
        info: dict[str, Any] = {
            "reward_approach": float(res.reward_approach[0]),
            "reward_evade": float(res.reward_evade[0]),
            "success": bool(res.success[0]),
            "collision": bool(res.collision[0]),
            "path_length_m": float(res.path_length_m[0]),
            "straight_m": float(res.straight_m[0]),
            "outage": bool(res.outage[0]),
            "outage_steps": int(res.outage_steps[0]),
            "longest_outage_steps": int(res.longest_outage_steps[0]),
        }
        return res.obs[0], float(res.reward_total[0]), bool(res.terminated[0]), bool(res.truncated[0]), info
