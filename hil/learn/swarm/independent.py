"""Single-agent policy files flown by every UAV of the swarm env: the independent-learner reference.

Each UAV runs its own copy of a single-agent policy file (edge.policy.runtime: the daemon's runtime,
recurrent state per UAV) on the single-agent observation (edge.policy.observation) built from its own
rangers, which see the other UAVs as obstacles (its only knowledge of them), its speed, heading and
position, and a goal: the nearest target nobody has taken, chosen again every step (greedy allocation;
when a nearer UAV takes a UAV's target, it turns to the next). Nothing here is trained: it is what the
committed single-agent files do in a swarm, the floor a collaborative policy must clear.

`python -m hil.learn.swarm.independent --preset paper --n 2,4 --episodes 20` flies the committed file of
the preset on the held-out swarm maps and prints evaluate.evaluate's figures for each N; `--radio` flies
them with the preset scale's radio model, for the connectivity-blind policy's outage figures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.errors import ObservationError
from edge.policy.observation import features
from edge.policy.runtime import PolicyRuntime, load_policy
from hil.errors import ConfigError
from hil.learn.swarm.env import SwarmBatch, VecSwarmEnv
from hil.learn.swarm.evaluate import evaluate
from hil.learn.swarm.presets import SwarmPreset, swarm_preset, with_radio

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
MODELS = Path("models/policy")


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


def single_agent_obs(batch: SwarmBatch, runtime: PolicyRuntime) -> F32:
    """Every UAV's single-agent observation [E, N, OBS_DIM] toward its nearest free target."""
    nav = batch.nav
    obs = features(
        nav.seen, nav.speed, nav.heading, nav.pos, nearest_free_targets(batch), spec=runtime.spec.obs
    )
    return obs.reshape(batch.e, batch.n, -1)


def fly(sp: SwarmPreset, policy: Path, sha256: str, episodes: int, seed: int = 1) -> dict[str, float]:
    """The policy file flown by every UAV on `episodes` held-out swarm maps (evaluate.evaluate's
    figures)."""
    runtimes: dict[tuple[int, int], PolicyRuntime] = {}
    first = load_policy(policy, sha256)
    if first.spec.obs != sp.nav.obs_spec:
        raise ConfigError(f"{policy}: trained for {first.spec.obs}, the preset is {sp.nav.obs_spec}")

    def act(env: VecSwarmEnv, _obs: F32) -> F64:
        obs = single_agent_obs(env.batch, first)
        out = np.zeros((env.num_envs, sp.n_agents, 2))
        for b, i in np.argwhere(env.batch.flying & env.active[:, None]):
            key = (int(b), int(i))
            if key not in runtimes:  # one runtime (recurrent state) per UAV and episode
                runtimes[key] = load_policy(policy, sha256)
            rt = runtimes[key]
            try:
                out[b, i] = rt.step_array(obs[b, i])
            except ObservationError as exc:
                raise ConfigError(f"env {b} UAV {i}: {exc}") from None
        return out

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
    args = ap.parse_args(argv)
    try:
        ns = [int(x) for x in args.n.split(",")]
        path, sha = committed(args.preset)
        for n in ns:
            sp = with_radio(swarm_preset(args.preset).with_agents(n), args.radio)
            row = fly(sp, path, sha, args.episodes, args.seed)
            print(f"N = {n}: " + ", ".join(f"{k} {v:.3g}" for k, v in row.items()))
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
