"""Plain recurrent SAC, top to bottom: one LSTM actor and twin LSTM critics on the total reward, no prior.

The baseline without layering and without the Prior-Policy: the same environment, workers, sequence
replay, hyper-parameters, evaluation schedule and held-out maps as train_layered_rsac.py, so the
comparison isolates the Evade/Approach/Integrated split and the prior.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from edge.policy.observation import ACT_DIM, INPUT_DIM, OBS_DIM
from hil.learn.nav.env import VecNavEnv
from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.export import export_policy, single_tensors
from hil.learn.nav.maps import eval_seeds
from hil.learn.nav.presets import preset as get_preset
from hil.learn.nav.prior import behaviour_action
from hil.learn.nav.replay import SequenceReplay
from hil.learn.nav.rsac import (
    ContinuousSac,
    SacHyper,
    SinglePolicy,
    StepState,
    batch_tensors,
    learners_checkpoint,
    restore_learners,
    restore_rng,
    rng_tensors,
)
from hil.learn.nav.runs import ROOT, RunDir


@dataclass
class Args:
    preset: str = "paper"
    """Environment preset (hil.learn.nav.presets.PRESETS)."""
    seed: int = 1
    """Seeds torch, the workers' episodes (worker i: seed * 1000 + i) and the replay sampler."""
    steps: int = 186_000
    """Environment steps over all workers."""
    workers: int = 15
    """Parallel environment workers, stepped together in numpy."""
    lr: float = 1e-4
    """Adam learning rate (paper)."""
    batch: int = 22
    """Replayed windows per gradient step (paper)."""
    gamma: float = 0.99
    """Discount factor (paper)."""
    tau: float = 0.005
    """Target network update rate."""
    hidden: int = 64
    """LSTM width."""
    head: tuple[int, ...] = (64,)
    """Hidden layers after each LSTM."""
    burn_in: int = 8
    """Replay window burn-in steps (replay.py)."""
    train_len: int = 12
    """Replay window trained steps."""
    updates_per_step: int = 2
    """Gradient steps per vector step of all workers."""
    replay_size: int = 300_000
    """Replay capacity in transitions over all workers (the whole run up to 300,000 steps is kept)."""
    learning_starts: int = 2_000
    """Env steps collected before the first gradient step."""
    init_alpha: float = 0.1
    """Initial entropy temperature."""
    eval_every: int = 5_000
    """Env steps between evaluations and checkpoints."""
    eval_maps: int = 200
    """Held-out maps of every evaluation."""
    run_root: Path = ROOT
    """Where run directories go."""
    tag: str = ""
    """Appended to the run name."""
    threads: int = 1
    """torch threads."""
    progress: bool = True
    """Show a progress bar."""


ALGO = "rsac"


def main(args: Args) -> Path:
    torch.set_num_threads(args.threads)
    preset = get_preset(args.preset)
    spec = preset.obs_spec
    config = {"algo": ALGO, "args": asdict(args), "preset": preset.to_dict()}
    run, resume = RunDir.find_or_create(args.run_root, ALGO, args.preset, args.seed, args.tag, config)

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    env = VecNavEnv(preset, args.workers, seed=args.seed * 1000)
    hp = SacHyper(args.lr, args.gamma, args.tau, args.hidden, args.head, -float(ACT_DIM), args.init_alpha)
    agent = ContinuousSac(INPUT_DIM, ACT_DIM, hp)
    learners = {"agent": agent}
    capacity = math.ceil(args.replay_size / args.workers) + args.burn_in + args.train_len + 1
    replay = SequenceReplay(
        args.workers,
        capacity,
        OBS_DIM,
        ACT_DIM,
        1,
        burn_in=args.burn_in,
        train_len=args.train_len,
        seed=args.seed,
    )
    maps = eval_seeds(args.eval_maps)
    env_steps, updates, next_eval, wall0 = 0, 0, 0, 0.0

    if resume:
        tensors, state, arrays = run.load_checkpoint()
        restore_learners(learners, tensors, state["optimizers"])
        restore_rng(gen, tensors)
        replay.load_arrays(arrays)
        replay.rng.bit_generator.state = state["replay_rng"]
        env.set_state(state["env"])
        env_steps, updates, next_eval, wall0 = (
            state["env_steps"],
            state["updates"],
            state["next_eval"],
            state["wall_s"],
        )
        run.truncate_curves(env_steps)

    def checkpoint() -> None:
        tensors, opt_meta = learners_checkpoint(learners)
        tensors.update(rng_tensors(gen))
        state = {
            "env_steps": env_steps,
            "updates": updates,
            "next_eval": next_eval,
            "wall_s": wall0 + time.perf_counter() - t0,
            "optimizers": opt_meta,
            "env": env.get_state(),
            "replay_rng": replay.rng.bit_generator.state,
        }
        run.save_checkpoint(tensors, state, replay.state_arrays())

    obs = env.reset()
    prev = np.zeros((args.workers, ACT_DIM), np.float32)
    st = StepState(args.hidden, args.workers)
    t0 = time.perf_counter()
    bar = tqdm(
        total=args.steps,
        initial=env_steps,
        disable=not args.progress,
        desc=f"{ALGO} {args.preset} s{args.seed}",
    )
    while True:
        if env_steps >= next_eval or env_steps >= args.steps:
            res = evaluate(SinglePolicy(agent.actor), preset, maps)
            row = {
                **res.summary(),
                "env_steps": env_steps,
                "wall_s": wall0 + time.perf_counter() - t0,
                "updates": updates,
            }
            run.append_curve(row)
            bar.set_postfix(success=f"{res.success_rate:.2f}", extra=f"{res.mean_extra_ratio:.2f}")
            next_eval += args.eval_every
            checkpoint()
            if env_steps >= args.steps:
                break

        with torch.no_grad():
            x = torch.from_numpy(np.concatenate([obs, prev], axis=1)).unsqueeze(1)
            mean, log_std, s = agent.actor.dist(x, st.state)
            st.set(s)
            action = behaviour_action(mean[:, 0], log_std[:, 0], None, 0.0, gen).numpy().astype(np.float32)

        step = env.step(action)
        done = step.terminated | step.truncated
        replay.add(
            obs,
            prev,
            action,
            step.final_obs,
            step.reward_total[:, None].astype(np.float32),
            step.terminated,
            done,
        )
        prev = np.where(done[:, None], 0.0, action).astype(np.float32)
        st.reset_rows(done)
        obs = step.obs
        env_steps += args.workers
        bar.update(args.workers)

        if env_steps >= args.learning_starts:
            for _ in range(args.updates_per_step):
                b = batch_tensors(replay.sample(args.batch))
                agent.update(b, b["rew"][..., 0])
                updates += 1
    bar.close()

    info = {
        "algo": ALGO,
        "preset": args.preset,
        "seed": args.seed,
        "env_steps": env_steps,
        "commit": run.config()["commits"][-1],
    }
    hashes = export_policy(
        run.path, "policy", "single", single_tensors(agent.actor), args.hidden, args.head, spec, info
    )
    (run.path / "policy.sha256").write_text("".join(f"{h}  {n}\n" for n, h in hashes.items()))
    return run.path
