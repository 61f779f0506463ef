"""The swarm navigation environment: N UAVs, N targets, one numpy core stepping E environments at once.

The paper's navigation model (edge.policy.observation) for every UAV, on the single-agent maps
(hil.learn.nav: the vehicle state, kinematics, lags, rangers, ranger noise, radio link and obstacle
collisions are NavBatch's, one slot per UAV, slot m = b * N + i). Each target needs one UAV and which
UAV takes which target is the policy's (cooperative navigation): a UAV whose flown segment passes within
C of a target nobody has taken takes it (two on the same step: the one that entered first along its
segment, then the lower index) and parks there, stopped: it stays in the world as an obstacle its peers
see and can hit. An episode ends when no UAV flies (every UAV parked or crashed) or at max_steps.

Per step, in order (presets.SwarmRewardParams for the rewards):

1. each flying UAV flies its action (parked and crashed UAVs do not move);
2. obstacle collision as the single-agent env (segment within collision_margin_m of a cylinder or wall);
3. inter-UAV collision: two UAVs (flying or parked) whose centres come within 2 uav_radius_m during the
   step (closest approach of the relative straight-line motion): both crash. A crashed UAV leaves the
   world (it is no longer seen, tracked or hit) and its episode ends; so does a UAV hitting an obstacle;
4. targets are taken (above); team success when the last is; the progress term (SwarmRewardParams.
   progress: 'assigned', each UAV toward the target the least-total-distance assignment at the start of
   the step gives it, or 'team', the shared potential);
5. rangers: the rays see the obstacles, walls and every other UAV in the world as a circle of
   uav_radius_m, with the preset's ranger model;
6. the radio link (NavPreset.radio) at the new positions, peer tracks (tracks.PeerTracks: what each UAV
   believes about the others, from noisy, lossy broadcasts, never the truth), the joint state.

Observation of UAV i (float32, obs_dim = N_RAYS + 1 + radio_history + history * STEP_DIM):

    [0:9]       its rangers / reach_m in [0, 1] (as the single-agent observation)
    [9]         speed / max_speed_mps
    [10:10+H]   the last H SINR readings (NavPreset.radio_history, hil.learn.nav.link), if any
    then        the joint state (edge.policy.joint_state: own block, peer slots from its peer tracks,
                nearest first, target slots by SwarmPreset.target_order), the last `joint_history`
                steps oldest first, flattened

Target slots. target_order 'assigned' (default): slot 0 holds the one open target that the
least-total-distance assignment of the flying UAVs to the open targets (`assign_targets`, Hungarian)
gives UAV i, solved on what UAV i believes (its own position and its peer tracks of the flying peers,
never the others' truth), again every step; the other slots are masked. The daemon's conversion
(edge.policy.joint_state.joint_step, target_order 'assigned') solves the same assignment on the same
beliefs, so a vehicle sees there what it saw in training (tested against this env). 'nearest':
every open target, nearest first (the allocation then has to be learned from the set of targets and peers).

Why. Trained with the shared team potential (progress 'team') and every target in nearest order, neither
the multi-agent Layered-RSAC (quad, N = 4 to 100,000 env steps, N = 2 to 10,000) nor MAPPO (N = 4 to
50,000) took a team success: a UAV's progress is the team's divided by N and moves with whatever its
peers do (a UAV nearest to no target earns nothing by flying), while a crash costs it alone, and the
DeepSets encoding pools the targets without order, so no target is any UAV's. Both learners fell to
rest. Assigned progress gives each UAV the single-agent progress signal toward its own target and keeps
the team optimum (presets.SwarmRewardParams); the assigned slot tells the actor which target that is,
decentralised.

`VecSwarmEnv` resets a finished environment in the same step (its last observation in final_obs), or,
given fixed episode seeds (evaluation), plays each once. `SwarmParallelEnv` (parallel.py) is the
PettingZoo face of one environment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from edge.policy.joint_state import assign_targets, step_features
from edge.policy.observation import ACT_DIM, N_RAYS
from hil.errors import ConfigError
from hil.learn.nav.env import NavBatch, circle_entry_fraction
from hil.learn.nav.maps import TRAIN_SEED_LIMIT, Episode, draw_task, generate_episode
from hil.learn.swarm.presets import SwarmPreset
from hil.learn.swarm.tracks import PeerTracks
from hil.sim.planar import segment_closest

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class SwarmEpisode:
    """One map and task: the map of the single-agent episode `seed`, N starts and headings, N targets."""

    seed: int
    centers_ne_m: F64
    radii_m: F64
    present: B
    starts_ne_m: F64
    targets_ne_m: F64
    headings_rad: F64


def generate_swarm_episode(sp: SwarmPreset, seed: int) -> SwarmEpisode:
    """Episode `seed`: the single-agent map and task of that seed for UAV 0, then each further UAV's start
    and target by the preset's rules from a generator of the same seed, starts and targets at least
    min_start_separation_m from every other start and target; the targets are then shuffled, so target
    j is not UAV j's (every UAV has a target 130-600 m away on `paper`, which is the one it should take
    is for the policy to find)."""
    base = generate_episode(sp.nav, seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5A17]))
    starts, targets, headings = [base.start_ne_m], [base.goal_ne_m], [base.heading_rad]
    sep = sp.min_start_separation_m

    def apart(start: F64, goal: F64) -> bool:
        points = np.array(starts + targets)
        return bool(
            np.all(np.hypot(*(points - start).T) >= sep) and np.all(np.hypot(*(points - goal).T) >= sep)
        )

    for _ in range(1, sp.n_agents):
        s, g, h = draw_task(sp.nav, seed, rng, base.centers_ne_m, base.radii_m, base.present, apart)
        starts.append(s)
        targets.append(g)
        headings.append(h)
    order = rng.permutation(sp.n_agents)
    return SwarmEpisode(
        seed=seed,
        centers_ne_m=base.centers_ne_m,
        radii_m=base.radii_m,
        present=base.present,
        starts_ne_m=np.array(starts),
        targets_ne_m=np.array(targets)[order],
        headings_rad=np.array(headings),
    )


def obs_dim(sp: SwarmPreset) -> int:
    """The length of one UAV's observation (module docstring)."""
    spec = sp.joint_spec
    return N_RAYS + 1 + sp.nav.radio_history + spec.history * spec.step_dim


def observation_bounds(sp: SwarmPreset) -> tuple[F32, F32]:
    """Lower and upper bounds of one UAV's observation: rangers and speed in [0, 1], the rest [-1, 1]."""
    d = obs_dim(sp)
    low = np.full(d, -1.0, dtype=np.float32)
    low[: N_RAYS + 1] = 0.0
    return low, np.ones(d, dtype=np.float32)


@dataclass
class SwarmStepResult:
    """One step of E environments; per-UAV arrays [E, N], per-environment arrays [E]."""

    obs: F32
    """[E, N, obs_dim]: after a reset in the same step, the new episode's."""
    final_obs: F32
    """The last observation of each finished environment's episode (else equal to obs)."""
    reward_total: F64
    reward_approach: F64
    reward_evade: F64
    acting: B
    """The UAVs that flew this step (the rest have no reward and no transition)."""
    terminated: B
    """Took a target or crashed this step."""
    truncated: B
    """Still flying at max_steps."""
    took_target: B
    obstacle_collision: B
    peer_collision: B
    outage: B
    done: B
    """[E]: the environment's episode ended this step."""
    team_success: B
    """[E]: every target taken (set on the step the last one was)."""
    targets_taken: I64
    """[E]: targets taken so far this episode."""
    path_length_m: F64
    outage_steps: I64
    longest_outage_steps: I64
    steps: I64
    """[E]: steps so far this episode."""
    episode_seed: I64
    """[E]."""


class SwarmBatch:
    """The state of E swarm episodes and the one step function the swarm environments use."""

    def __init__(self, sp: SwarmPreset, num_envs: int, sensor_seed: int = 0, track_seed: int = 0) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs {num_envs!r}: expected >= 1")
        self.sp = sp
        self.spec = sp.joint_spec
        e, n = self.e, self.n = num_envs, sp.n_agents
        self.nav = NavBatch(sp.nav, e * n, sensor_seed=sensor_seed)
        self.tracks = PeerTracks(sp.noise, e, n, sp.nav.step_s, track_seed)
        self.targets = np.zeros((e, n, 2))
        self.taken = np.zeros((e, n), dtype=bool)
        self.flying = np.zeros((e, n), dtype=bool)
        self.parked = np.zeros((e, n), dtype=bool)
        self.steps = np.zeros(e, dtype=np.int64)
        self.seed = np.zeros(e, dtype=np.int64)
        self.joint = np.zeros((e, n, self.spec.history, self.spec.step_dim), dtype=np.float32)
        self._eye = np.eye(n, dtype=bool)

    @property
    def alive(self) -> B:
        """UAVs in the world (flying or parked)."""
        return np.asarray(self.flying | self.parked)

    def _vel(self) -> F64:
        """Every UAV's velocity [E, N, 2] (the lagged one when the preset has lags)."""
        b, p = self.nav, self.sp.nav
        if p.velocity_lag_s > 0.0:
            vel = b.vel
        else:
            vel = b.speed[:, None] * np.stack([np.cos(b.heading), np.sin(b.heading)], axis=1)
        return np.asarray(vel.reshape(self.e, self.n, 2), dtype=np.float64)

    def load(self, env: int, ep: SwarmEpisode) -> None:
        n = self.n
        for i in range(n):
            self.nav.load(
                env * n + i,
                Episode(
                    ep.seed,
                    ep.centers_ne_m,
                    ep.radii_m,
                    ep.present,
                    ep.starts_ne_m[i],
                    ep.starts_ne_m[i],
                    float(ep.headings_rad[i]),
                ),
            )
        self.targets[env] = ep.targets_ne_m
        self.taken[env] = False
        self.flying[env] = True
        self.parked[env] = False
        self.steps[env] = 0
        self.seed[env] = ep.seed
        slots = np.arange(env * n, env * n + n)
        self.nav.ranges[slots] = self.nav.rays(slots, self._peer_circles(np.array([env])))
        self.nav.seen[slots] = self.nav.sense(self.nav.ranges[slots], None)
        self.tracks.start(env, self.nav.pos[slots], self._vel()[env])
        self.joint[env] = 0.0
        self._push(np.array([env]))

    def _peer_circles(self, envs: I64) -> tuple[F64, F64, B]:
        """For each slot of these environments, the other UAVs in the world as circles for the rays."""
        n = self.n
        pos = self.nav.pos.reshape(self.e, n, 2)[envs]
        centers = np.broadcast_to(pos[:, None, :, :], (len(envs), n, n, 2)).reshape(-1, n, 2)
        radii = np.full((len(envs) * n, n), self.sp.uav_radius_m)
        present = (self.alive[envs][:, None, :] & ~self._eye[None]).reshape(-1, n)
        return np.ascontiguousarray(centers), radii, present

    def _push(self, envs: I64) -> None:
        """The joint state of every UAV of these environments from its tracks, pushed into its history."""
        n, spec = self.n, self.spec
        m = len(envs) * n
        slots = (envs[:, None] * n + np.arange(n)[None, :]).reshape(-1)
        own = np.zeros((m, 3))
        own[:, :2] = self.nav.pos[slots]
        vel = np.zeros((m, 3))
        vel[:, :2] = self._vel()[envs].reshape(m, 2)
        peer_pos = np.zeros((m, n, 3))
        peer_pos[..., :2] = self.tracks.pos[envs].reshape(m, n, 2)
        peer_vel = np.zeros((m, n, 3))
        peer_vel[..., :2] = self.tracks.vel[envs].reshape(m, n, 2)
        present = (self.alive[envs][:, None, :] & ~self._eye[None]).reshape(m, n)
        tpos = np.zeros((m, n, 3))
        targets = np.repeat(self.targets[envs], n, axis=0)
        open_ = np.repeat(~self.taken[envs], n, axis=0)
        dist = np.hypot(*(targets - own[:, None, :2]).transpose(2, 0, 1))
        order = np.argsort(np.where(open_, dist, np.inf), axis=1, kind="stable")
        rows = np.arange(m)[:, None]
        tpos[..., :2] = targets[rows, order]
        shown = open_[rows, order]
        if self.sp.target_order == "assigned":
            shown = self._assigned_slots(envs, own[:, :2], peer_pos[..., :2], targets, open_, tpos)
        step = step_features(
            own,
            vel,
            np.zeros(m),
            self.nav.heading[slots],
            peer_pos,
            peer_vel,
            self.tracks.sigma_m()[envs].reshape(m, n),
            self.tracks.age_s[envs].reshape(m, n),
            present,
            spec=spec,
            target_pos_ned_m=tpos,
            target_sigma_m=np.zeros((m, n)),
            target_present=shown,
        )
        j = self.joint[envs]
        j[:, :, :-1] = j[:, :, 1:]
        j[:, :, -1] = step.reshape(len(envs), n, spec.step_dim)
        self.joint[envs] = j

    def _assigned_slots(self, envs: I64, own: F64, peers: F64, targets: F64, open_: B, tpos: F64) -> B:
        """target_order 'assigned': each UAV's target slots [M, N] hold only the open target the
        least-total-distance assignment gives it, solved on what it believes (its own position and its
        peer tracks of the flying peers), in slot 0 (written into tpos); the rest are masked. A UAV not
        flying, or left without a target, keeps its nearest open target in slot 0."""
        n = self.n
        shown = np.zeros(open_.shape, dtype=bool)
        flying = np.repeat(self.flying[envs], n, axis=0)
        for k in range(len(envs) * n):
            i = k % n
            if not flying[k, i] or not open_[k].any():
                shown[k, 0] = open_[k].any()
                continue
            pos = peers[k].copy()
            pos[i] = own[k]
            j = assign_targets(pos, flying[k], targets[k], open_[k])[i]
            if j >= 0:
                tpos[k, 0, :2] = targets[k, j]
            shown[k, 0] = True
        return shown

    def observe(self) -> F32:
        """Every UAV's observation [E, N, obs_dim] (module docstring)."""
        b, p = self.nav, self.sp.nav
        parts = [
            np.clip(b.seen / p.reach_m, 0.0, 1.0),
            np.clip(b.speed / p.max_speed_mps, 0.0, 1.0)[:, None],
        ]
        if b.link is not None and p.radio_history:
            parts.append(b.link.history)
        local = np.concatenate(parts, axis=1).reshape(self.e, self.n, -1)
        joint = self.joint.reshape(self.e, self.n, -1)
        return np.concatenate([local.astype(np.float32), joint], axis=2)

    def _potential(self, pos: F64, flying: B, taken: B) -> F64:
        """sum_j min_i |p_i - t_j| over open targets j and flying UAVs i, per environment [E]."""
        d = np.linalg.norm(pos[:, :, None, :] - self.targets[:, None, :, :], axis=-1)  # [E, N_uav, N_tgt]
        nearest = np.where(flying[:, :, None], d, np.inf).min(axis=1)
        nearest = np.where(np.isfinite(nearest) & ~taken, nearest, 0.0)
        return np.asarray(nearest.sum(axis=1), dtype=np.float64)

    def advance(self, actions: F32 | F64) -> SwarmStepResult:
        """One step of every environment (module docstring); finished ones keep their final state."""
        sp, p, r, rs = self.sp, self.sp.nav, self.sp.nav.reward, self.sp.reward
        e, n = self.e, self.n
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (e, n, ACT_DIM):
            raise ConfigError(f"actions of shape {a.shape}: expected ({e}, {n}, {ACT_DIM}) (envs, UAVs, 2)")
        bad = ~np.all(np.isfinite(a), axis=2) & self.flying
        if np.any(bad):
            env, uav = (int(x) for x in np.argwhere(bad)[0])
            raise ConfigError(f"action of UAV {uav} in env {env}: {a[env, uav].tolist()!r} is not finite")
        flying0 = self.flying.copy()
        acting = flying0.reshape(-1)
        nav = self.nav
        pos0 = nav.pos.reshape(e, n, 2).copy()
        phi0 = self._potential(pos0, flying0, self.taken)
        heading0, yaw0 = nav.heading.copy(), nav.yaw.copy()
        p0, p1 = nav.move(np.where(acting[:, None], a.reshape(-1, ACT_DIM), 0.0))
        still = ~acting  # parked and crashed UAVs stay where they are, stopped
        p1[still] = p0[still]
        nav.pos[still], nav.heading[still], nav.yaw[still] = p0[still], heading0[still], yaw0[still]
        nav.speed[still], nav.vel[still] = 0.0, 0.0
        hit_obs = nav.obstacle_collision(p0, p1).reshape(e, n) & flying0
        P0, P1 = p0.reshape(e, n, 2), p1.reshape(e, n, 2)
        r0 = (P0[:, :, None, :] - P0[:, None, :, :]).reshape(-1, 2)
        r1 = (P1[:, :, None, :] - P1[:, None, :, :]).reshape(-1, 2)
        closest, _ = segment_closest(r0, r1, np.zeros((r0.shape[0], 1, 2)))
        alive0 = self.alive
        pair = alive0[:, :, None] & alive0[:, None, :] & ~self._eye[None]
        pair &= closest.reshape(e, n, n) < 2.0 * sp.uav_radius_m
        pair &= flying0[:, :, None] | flying0[:, None, :]
        hit_peer = np.asarray(pair.any(axis=2))
        crash = hit_obs | hit_peer
        took, entry, taken_now = self._take(p0, p1, flying0 & ~crash)
        seg = np.hypot(*(p1 - p0).T).reshape(e, n)
        flown = np.where(took, entry * seg, np.where(flying0, seg, 0.0))
        nav.path += flown.reshape(-1)
        parked_at = P0 + entry[..., None] * (P1 - P0)
        P1 = np.where(took[..., None], parked_at, P1)
        nav.pos[:] = P1.reshape(-1, 2)
        nav.speed[took.reshape(-1)] = 0.0
        nav.vel[took.reshape(-1)] = 0.0
        phi1 = self._potential(P1, flying0, self.taken)
        full_step_m = p.max_speed_mps * p.step_s
        if rs.progress == "team":
            progress = np.repeat(((phi0 - phi1) / (full_step_m * n))[:, None], n, axis=1)
        else:
            progress = np.zeros((e, n))
            for k in np.flatnonzero(flying0.any(axis=1)):
                goal = assign_targets(pos0[k], flying0[k], self.targets[k], ~self.taken[k])
                has = goal >= 0
                t = self.targets[k, goal[has]]
                d0 = np.hypot(*(pos0[k, has] - t).T)
                d1 = np.hypot(*(P1[k, has] - t).T)
                progress[k, has] = (d0 - d1) / full_step_m
        self.taken |= taken_now
        self.flying = flying0 & ~crash & ~took
        self.parked = (self.parked | took) & ~crash
        self.steps += 1
        every = np.arange(e)
        nav.ranges = nav.rays(np.arange(e * n), self._peer_circles(every))
        nav.seen = nav.sense(nav.ranges, nav.seen)
        if nav.link is not None:
            outage = nav.link.step(np.arange(e * n), nav.pos).reshape(e, n)
        else:
            outage = np.zeros((e, n), dtype=bool)
        self.tracks.step(P1, self._vel(), self.alive)
        self._push(every)
        last = self.taken.all(axis=1) & np.any(took, axis=1)
        done = ~self.flying.any(axis=1) | (self.steps >= p.max_steps)
        approach = (
            r.progress_weight * progress
            - r.step_cost
            + np.where(took, r.success_reward, 0.0)
            + np.where(last, rs.team_success_reward, 0.0)[:, None]
        )
        safe = r.safe_distance_frac * p.reach_m
        near = np.clip(1.0 - nav.ranges.min(axis=1) / safe, 0.0, 1.0).reshape(e, n)
        d = np.linalg.norm(P1[:, :, None, :] - P1[:, None, :, :], axis=-1)
        others = self.alive[:, None, :] & ~self._eye[None]
        d_min = np.where(others, d, np.inf).min(axis=2)
        sep = np.clip(1.0 - d_min / sp.separation_m, 0.0, 1.0) ** 2
        evade = (
            -r.proximity_weight * near**2
            - np.where(hit_obs, r.collision_penalty, 0.0)
            - np.where(hit_peer & flying0, rs.peer_collision_penalty, 0.0)
            - rs.separation_weight * sep
        )
        total = approach + evade - np.where(outage, r.outage_weight, 0.0)
        zero = np.zeros((e, n))
        obs = self.observe()
        link = nav.link
        return SwarmStepResult(
            obs=obs,
            final_obs=obs.copy(),
            reward_total=np.where(flying0, total, zero),
            reward_approach=np.where(flying0, approach, zero),
            reward_evade=np.where(flying0, evade, zero),
            acting=flying0,
            terminated=flying0 & (crash | took),
            truncated=flying0 & ~(crash | took) & (self.steps >= p.max_steps)[:, None],
            took_target=took,
            obstacle_collision=hit_obs,
            peer_collision=hit_peer,
            outage=outage & flying0,
            done=done,
            team_success=last,
            targets_taken=self.taken.sum(axis=1),
            path_length_m=nav.path.reshape(e, n).copy(),
            outage_steps=(link.outage_steps.reshape(e, n).copy() if link else np.zeros((e, n), np.int64)),
            longest_outage_steps=(link.longest.reshape(e, n).copy() if link else np.zeros((e, n), np.int64)),
            steps=self.steps.copy(),
            episode_seed=self.seed.copy(),
        )

    def _take(self, p0: F64, p1: F64, can: B) -> tuple[B, F64, B]:
        """Which UAVs take a target this step [E, N], where along their segment they enter its circle
        [E, N], and which targets are taken [E, N targets].

        A UAV that `can` take one and whose segment passes within C
        of an open target takes it; conflicts go to the first entry along the segment, then the lower
        UAV index; a UAV takes at most one target and a target goes to at most one UAV.
        """
        e, n, c = self.e, self.n, self.sp.nav.success_radius_m
        targets = np.repeat(self.targets, n, axis=0)  # [E * N, N, 2]
        gd, _ = segment_closest(p0, p1, targets)
        ok = (gd.reshape(e, n, n) <= c) & can[:, :, None] & ~self.taken[:, None, :]
        took = np.zeros((e, n), dtype=bool)
        entry = np.ones((e, n))
        taken_now = np.zeros((e, n), dtype=bool)
        for env in np.flatnonzero(ok.any(axis=(1, 2))):
            cand = ok[env].copy()
            fr = np.full((n, n), np.inf)
            for i, j in np.argwhere(cand):
                m = env * n + i
                fr[i, j] = circle_entry_fraction(p0[m : m + 1], p1[m : m + 1], self.targets[env, j][None], c)[
                    0
                ]
            while np.isfinite(fr).any():
                i, j = np.unravel_index(int(np.argmin(fr)), fr.shape)
                took[env, i], entry[env, i] = True, fr[i, j]
                taken_now[env, j] = True
                fr[i, :] = np.inf
                fr[:, j] = np.inf
        return took, entry, taken_now


def _rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))


class VecSwarmEnv:
    """E swarm environments stepped together in numpy (training and evaluation), as VecNavEnv.

    Environment b seeded s draws its episodes from its own generator (seed s + b); the rangers' and the
    peer tracks' noise from generators of seed s (offsets 7,777,777 and 8,888,888).
    """

    def __init__(
        self, sp: SwarmPreset, num_envs: int, seed: int = 0, episode_seeds: list[int] | None = None
    ) -> None:
        self.sp = sp
        self.fixed = episode_seeds is not None
        e = len(episode_seeds) if episode_seeds is not None else num_envs
        self.batch = SwarmBatch(sp, e, sensor_seed=seed + 7_777_777, track_seed=seed + 8_888_888)
        self.num_envs = e
        self.n_agents = sp.n_agents
        self.obs_dim = obs_dim(sp)
        self.episode_seeds = list(episode_seeds or [])
        self.rngs = [_rng(seed + i) for i in range(e)]
        self.active = np.ones(e, dtype=bool)
        self.episodes_done = 0

    def _next_episode(self, i: int) -> SwarmEpisode:
        if self.fixed:
            return generate_swarm_episode(self.sp, self.episode_seeds[i])
        return generate_swarm_episode(self.sp, int(self.rngs[i].integers(0, TRAIN_SEED_LIMIT)))

    def reset(self) -> F32:
        for i in range(self.num_envs):
            self.batch.load(i, self._next_episode(i))
        self.active[:] = True
        return self.batch.observe()

    def step(self, actions: F32 | F64) -> SwarmStepResult:
        """Actions [E, N, 2] (those of UAVs not flying are ignored); finished environments restart."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, self.n_agents, ACT_DIM):
            raise ConfigError(
                f"actions of shape {a.shape}: expected ({self.num_envs}, {self.n_agents}, {ACT_DIM})"
            )
        if not self.fixed:
            res = self.batch.advance(a)
        else:
            self.batch.flying &= self.active[:, None]
            res = self.batch.advance(np.where(self.active[:, None, None], a, 0.0))
            res.done &= self.active
        for i in np.flatnonzero(res.done):
            self.episodes_done += 1
            if self.fixed:
                self.active[i] = False
            else:
                self.batch.load(int(i), self._next_episode(int(i)))
        if not self.fixed and np.any(res.done):
            res.obs = self.batch.observe()
        return res

    @property
    def all_done(self) -> bool:
        return not bool(np.any(self.active))

    def get_state(self) -> dict[str, Any]:
        """What resuming a run needs: the generators (episodes in flight are restarted)."""
        return {
            "rngs": [g.bit_generator.state for g in self.rngs],
            "episodes_done": self.episodes_done,
            "sensor_rng": self.batch.nav.sensor_rng.bit_generator.state,
            "tracks": self.batch.tracks.get_state(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        for g, s in zip(self.rngs, state["rngs"], strict=True):
            g.bit_generator.state = s
        self.episodes_done = int(state["episodes_done"])
        self.batch.nav.sensor_rng.bit_generator.state = state["sensor_rng"]
        self.batch.tracks.set_state(state["tracks"])
