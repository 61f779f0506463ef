"""Untrained references in the swarm env: single-agent controllers flown by every UAV, with an allocation.

Each UAV runs its own controller on the single-agent observation (edge.policy.observation) built from its
own rangers, which see the other UAVs as obstacles (its only knowledge of them), its speed, heading and
position, and a goal from the allocation, chosen again every step: `nearest` (greedy: the nearest target
not yet taken; two UAVs may head for the same one until one takes it) or `hungarian` (the assignment of
flying UAVs to free targets of least total distance). Controllers: `file`, the committed single-agent
Layered-RSAC file through the daemon's runtime (the independent reference: each UAV flies the
single-agent policy), or `planner`, the committed tuned planner (with `hungarian`, the classical
pipeline, here without the daemon's separation filter). Nothing is trained: these are the floor a
collaborative policy must clear.

`python -m hil.learn.swarm.independent --preset paper --n 2,4 --episodes 20` flies them on the held-out
swarm maps and prints evaluate.evaluate's figures for each N; `--radio` flies them with the preset
scale's radio model, for the connectivity-blind controllers' outage figures.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from edge.policy.errors import ObservationError
from edge.policy.observation import ObservationSpec, features
from edge.policy.runtime import PolicyRuntime, load_policy
from hil.errors import ConfigError
from hil.learn.nav.classical import MODELS, planner_params_path
from hil.learn.nav.planner import FieldPolicy, load_field_params
from hil.learn.swarm.env import SwarmBatch, VecSwarmEnv
from hil.learn.swarm.evaluate import evaluate
from hil.learn.swarm.presets import SwarmPreset, swarm_preset, with_radio

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]

#: A controller for every UAV: (single-agent observations [E, N, OBS_DIM], who flies [E, N]) -> actions.
Controller = Callable[[F32, B], F64]


def nearest_free_targets(batch: SwarmBatch) -> F64:
    """Each UAV's goal [E * N, 2]: the nearest target not yet taken (its own position when none is left)."""
    e, n = batch.e, batch.n
    pos = batch.nav.pos.reshape(e, n, 2)
    d = np.linalg.norm(pos[:, :, None, :] - batch.targets[:, None, :, :], axis=-1)
    d = np.where(batch.taken[:, None, :], np.inf, d)
    j = np.argmin(d, axis=2)
    goal = np.take_along_axis(batch.targets, j[..., None].repeat(2, axis=-1), axis=1)
    goal = np.where(np.isfinite(d.min(axis=2))[..., None], goal, pos)
    return np.asarray(goal.reshape(e * n, 2), dtype=np.float64)


def hungarian_targets(batch: SwarmBatch) -> F64:
    """Each UAV's goal [E * N, 2]: the free target the optimal assignment of flying UAVs to free targets
    (least total distance, scipy's linear_sum_assignment) gives it, solved again every step; a UAV left
    without one (more UAVs than free targets) holds its position."""
    e, n = batch.e, batch.n
    pos = batch.nav.pos.reshape(e, n, 2)
    goal = pos.copy()
    for b in range(e):
        uavs, free = np.flatnonzero(batch.flying[b]), np.flatnonzero(~batch.taken[b])
        if len(uavs) == 0 or len(free) == 0:
            continue
        cost = np.linalg.norm(pos[b, uavs][:, None, :] - batch.targets[b, free][None, :, :], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        goal[b, uavs[rows]] = batch.targets[b, free[cols]]
    return np.asarray(goal.reshape(e * n, 2), dtype=np.float64)


ALLOCATIONS: dict[str, Callable[[SwarmBatch], F64]] = {
    "nearest": nearest_free_targets,
    "hungarian": hungarian_targets,
}


def single_agent_obs(batch: SwarmBatch, spec: ObservationSpec, goals: F64) -> F32:
    """Every UAV's single-agent observation [E, N, OBS_DIM] toward its goal [E * N, 2]."""
    nav = batch.nav
    obs = features(nav.seen, nav.speed, nav.heading, nav.pos, goals, spec=spec)
    return obs.reshape(batch.e, batch.n, -1)


def file_controller(sp: SwarmPreset, policy: Path, sha256: str) -> Controller:
    """A policy file's runtime for every UAV (one per UAV and episode: its own recurrent state)."""
    first = load_policy(policy, sha256)
    if first.spec.obs != sp.nav.obs_spec:
        raise ConfigError(f"{policy}: trained for {first.spec.obs}, the preset is {sp.nav.obs_spec}")
    runtimes: dict[tuple[int, int], PolicyRuntime] = {}

    def act(obs: F32, flying: B) -> F64:
        out = np.zeros((*obs.shape[:2], 2))
        for b, i in np.argwhere(flying):
            key = (int(b), int(i))
            if key not in runtimes:
                runtimes[key] = load_policy(policy, sha256)
            try:
                out[b, i] = runtimes[key].step_array(obs[b, i])
            except ObservationError as exc:
                raise ConfigError(f"env {b} UAV {i}: {exc}") from None
        return out

    return act


def planner_controller(sp: SwarmPreset) -> Controller:
    """The committed tuned planner of the preset (hil.learn.nav.planner, stateless) for every UAV."""
    params = load_field_params(planner_params_path(sp.nav.name), sp.nav.name)
    planner = FieldPolicy(sp.nav.obs_spec, params)

    def act(obs: F32, flying: B) -> F64:
        e, n, d = obs.shape
        out = planner.act(obs.reshape(e * n, d)).reshape(e, n, 2).astype(np.float64)
        return np.where(flying[..., None], out, 0.0)

    return act


def fly(
    sp: SwarmPreset, controller: Controller, episodes: int, seed: int = 1, allocation: str = "nearest"
) -> dict[str, float]:
    """Every UAV flown by `controller` toward the goal `allocation` gives it, on `episodes` held-out
    swarm maps (evaluate.evaluate's figures)."""
    if allocation not in ALLOCATIONS:
        raise ConfigError(f"allocation {allocation!r}: expected one of {', '.join(ALLOCATIONS)}")
    goals_of = ALLOCATIONS[allocation]

    def act(env: VecSwarmEnv, _obs: F32) -> F64:
        obs = single_agent_obs(env.batch, sp.nav.obs_spec, goals_of(env.batch))
        return controller(obs, env.batch.flying & env.active[:, None])

    return evaluate(sp, act, episodes, seed)


def committed(preset: str) -> tuple[Path, str]:
    """The committed Layered-RSAC file of a preset and its sha256 (models/policy/SHA256SUMS)."""
    name = f"layered-rsac_{preset}.onnx"
    sums = (MODELS / "SHA256SUMS").read_text().splitlines()
    for line in sums:
        parts = line.split()
        if len(parts) == 2 and parts[1] == name:
            return MODELS / name, parts[0]
    raise ConfigError(f"{MODELS / 'SHA256SUMS'}: no line for {name}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.learn.swarm.independent", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--n", default="2,4", help="UAV counts, e.g. 2,4,8")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--radio", action="store_true", help="fly the preset scale's radio model")
    ap.add_argument("--allocation", default="nearest", help="nearest (greedy) or hungarian")
    ap.add_argument("--controller", default="file", help="file (the committed Layered-RSAC) or planner")
    args = ap.parse_args(argv)
    try:
        ns = [int(x) for x in args.n.split(",")]
        for n in ns:
            sp = with_radio(swarm_preset(args.preset).with_agents(n), args.radio)
            if args.controller == "planner":
                controller = planner_controller(sp)
            elif args.controller == "file":
                controller = file_controller(sp, *committed(args.preset))
            else:
                raise ConfigError(f"--controller {args.controller!r}: expected file or planner")
            row = fly(sp, controller, args.episodes, args.seed, args.allocation)
            print(f"N = {n}: " + ", ".join(f"{k} {v:.3g}" for k, v in row.items()))
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
