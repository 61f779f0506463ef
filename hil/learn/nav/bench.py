"""Navigation speed figures, each next to what it is compared with in the same run (`bench_nav`).

Environment steps per second (one Gymnasium env, Gymnasium's SyncVectorEnv, the numpy vector env),
training throughput (env steps per second of a whole training loop with its gradient updates, against
collection alone and SB3 SAC on the same budget, on one core and on two), the wall time each would take to
90 % success at those rates (the steps to 90 % from the model card, STEPS_TO_90), and the policy's
inference time per control tick
through the edge runtime (ONNX and numpy over safetensors, against torch), p50 and p99.
"""

from __future__ import annotations

import hashlib
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import torch

from edge.policy.runtime import PolicyRuntime, load_policy
from hil.benchmarks import Row
from hil.learn.nav import train_layered_rsac, train_sb3
from hil.learn.nav.classical import MODELS
from hil.learn.nav.env import NavEnv, VecNavEnv
from hil.learn.nav.export import export_policy, layered_tensors
from hil.learn.nav.networks import Actor, Selector
from hil.learn.nav.presets import PAPER
from hil.learn.nav.rsac import LayeredPolicy

DEFAULT = train_layered_rsac.Args()

STEPS_TO_90 = {"layered-rsac": 53_340, "sb3-sac": 156_675}
"""Env steps to 90 % success on `paper` with the excess20 reward, mean of seeds 1-3, at the training
defaults' update-to-data ratio (models/policy/MODEL_CARD.md, "Every algorithm on the excess20 reward")."""

F32 = npt.NDArray[np.float32]


def _actions(n: int, k: int) -> F32:
    rng = np.random.default_rng(0)
    a = rng.uniform(-1, 1, (k, n, 2)).astype(np.float32)
    a[..., 1] = np.abs(a[..., 1])
    return a


def single_env_rate(steps: int) -> float:
    env = NavEnv(PAPER)
    env.reset(seed=0)
    acts = _actions(1, steps)
    t0 = time.perf_counter()
    for k in range(steps):
        _, _, term, trunc, _ = env.step(acts[k, 0])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def sync_vector_rate(n: int, steps: int) -> float:
    env = gym.vector.SyncVectorEnv([lambda: NavEnv(PAPER) for _ in range(n)])
    env.reset(seed=0)
    acts = _actions(n, steps)
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
    return n * steps / (time.perf_counter() - t0)


def numpy_vector_rate(n: int, steps: int) -> float:
    env = VecNavEnv(PAPER, n, seed=0)
    env.reset()
    acts = _actions(n, steps)
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
    return n * steps / (time.perf_counter() - t0)


def training_rate(
    kind: str, steps: int, widths: tuple[int, tuple[int, ...]] | None = None, cores: int = 1
) -> tuple[float, float]:
    """Env steps per second of a real training run (start and end evaluation on 2 maps included), by
    the wall clock and per CPU second of this process (on a shared machine the second moves less);
    widths = (LSTM, head) of the Layered-RSAC learners, None: the training default. cores = 2: SB3 SAC
    with two torch threads, Layered-RSAC with its three learners' updates on two threads (one torch
    thread each, `learner_threads`)."""
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        common = {
            "steps": steps,
            "eval_maps": 2,
            "eval_every": 10**9,
            "progress": False,
            "run_root": Path(tmp),
        }
        t0, c0 = time.perf_counter(), time.process_time()
        if kind == "sb3-sac":
            train_sb3.main(
                train_sb3.Args(
                    algo="sac",
                    learning_starts=0,
                    replay_size=steps + 100,
                    threads=cores,
                    **common,  # type: ignore[arg-type]
                )
            )
        else:
            updates = 0 if kind == "collect" else 2
            args = train_layered_rsac.Args(
                learning_starts=0 if updates else 10**9,
                replay_size=steps + 100,
                updates_per_step=max(updates, 1),
                hidden=widths[0] if widths else DEFAULT.hidden,
                head=widths[1] if widths else DEFAULT.head,
                learner_threads=cores,
                **common,  # type: ignore[arg-type]
            )
            train_layered_rsac.main(args)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        return steps / wall, steps / cpu


def to_90_minutes(layered: float, sac: float) -> tuple[float, float]:
    """Wall minutes to 90 % success at these training rates (env steps/s): Layered-RSAC's and SB3 SAC's."""
    return STEPS_TO_90["layered-rsac"] / layered / 60.0, STEPS_TO_90["sb3-sac"] / sac / 60.0


def _policy_file(tmp: Path, hidden: int, head: tuple[int, ...]) -> tuple[Path, str, LayeredPolicy]:
    """A Layered-RSAC policy of these widths (inference time does not depend on the weights)."""
    torch.manual_seed(0)
    e, a = Actor(15, 2, hidden, list(head)), Actor(15, 2, hidden, list(head))
    s = Selector(15, hidden, list(head))
    hashes = export_policy(
        tmp, "bench", "layered", layered_tensors(e, a, s), hidden, head, PAPER.obs_spec, {}
    )
    return tmp / "bench.onnx", hashes["bench.onnx"], LayeredPolicy(e, a, s)


def committed_widths() -> set[tuple[int, tuple[int, ...]]]:
    """(LSTM width, head) of every committed Layered-RSAC policy file, read from the file itself."""
    sums = MODELS / "SHA256SUMS"
    out = set()
    for line in sums.read_text().splitlines():
        sha, name = line.split()
        if name.endswith(".safetensors"):
            spec = load_policy(MODELS / name, sha).spec
            out.add((spec.hidden, spec.mlp))
    return out


def _tick_times(step: Callable[[F32], object], ticks: int) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    obs = rng.uniform(0, 1, (ticks, 13)).astype(np.float32)
    times = []
    for k in range(ticks):
        t0 = time.perf_counter()
        step(obs[k])
        times.append(time.perf_counter() - t0)
    q = statistics.quantiles(times, n=100)
    return statistics.median(times) * 1e3, q[98] * 1e3


def inference_times(ticks: int, hidden: int, head: tuple[int, ...]) -> dict[str, tuple[float, float]]:
    torch.set_num_threads(1)
    out: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path, sha, torch_policy = _policy_file(Path(tmp), hidden, head)
        st_path = onnx_path.with_suffix(".safetensors")
        runtimes: dict[str, PolicyRuntime] = {
            "onnx": load_policy(onnx_path, sha),
            "numpy": load_policy(st_path, hashlib.sha256(st_path.read_bytes()).hexdigest()),
        }
        for name, rt in runtimes.items():
            rt.step_array(np.zeros(13, np.float32))  # warm up
            out[name] = _tick_times(rt.step_array, ticks)
        torch_policy.reset(1)
        out["torch"] = _tick_times(lambda o: torch_policy.act(o[None, :]), ticks)
    return out


def bench_nav(quick: bool) -> list[Row]:
    steps = 300 if quick else 2000
    single = single_env_rate(steps)
    sync15 = sync_vector_rate(15, steps // 5)
    vec15 = numpy_vector_rate(15, steps // 2)
    vec200 = numpy_vector_rate(200, steps // 10)
    train_steps = 600 if quick else 3000
    collect, _ = training_rate("collect", train_steps)
    layered, layered_cpu = training_rate("layered", train_steps)
    narrow, _ = training_rate("layered", train_steps, (64, (64,)))
    sac, sac_cpu = training_rate("sb3-sac", train_steps)
    layered2, _ = training_rate("layered", train_steps, cores=2)
    sac2, _ = training_rate("sb3-sac", train_steps, cores=2)
    mins, mins_sac = to_90_minutes(layered, sac)
    mins_cpu, mins_sac_cpu = to_90_minutes(layered_cpu, sac_cpu)
    mins2, mins_sac2 = to_90_minutes(layered2, sac2)
    l90, s90 = STEPS_TO_90["layered-rsac"], STEPS_TO_90["sb3-sac"]
    widths = committed_widths() | {(DEFAULT.hidden, DEFAULT.head)}
    inf = {w: inference_times(500 if quick else 5000, *w) for w in sorted(widths)}
    return [
        Row(
            "nav env steps/s, one Gymnasium NavEnv (paper preset)",
            f"{single:,.0f}",
            f"Gymnasium SyncVectorEnv of 15 NavEnvs {sync15:,.0f} env steps/s, same run",
            "-",
        ),
        Row(
            "nav env steps/s, numpy vector env, 15 workers / 200 envs (evaluation)",
            f"{vec15:,.0f} / {vec200:,.0f}",
            f"one NavEnv {single:,.0f}; SyncVectorEnv(15) {sync15:,.0f} (same run)",
            "faster than SyncVectorEnv",
        ),
        Row(
            f"training throughput, Layered-RSAC (15 workers, 2 updates of 3 learners per vector step, "
            f"LSTM {DEFAULT.hidden}, head {list(DEFAULT.head)})",
            f"{layered:,.0f} env steps/s ({layered_cpu:,.0f} per CPU second)",
            f"LSTM 64, head [64] {narrow:,.0f}; the same loop collecting only {collect:,.0f}; SB3 SAC on "
            f"the same budget {sac:,.0f} ({sac_cpu:,.0f} per CPU second; same run)",
            "250k steps in < 1 h",
        ),
        Row(
            f"wall time to 90 % success, Layered-RSAC against SB3 SAC, one core ({l90:,} and {s90:,} env "
            "steps to 90 %: paper, excess20, seeds 1-3, models/policy/MODEL_CARD.md; at the rates above)",
            f"{mins:.1f} min ({mins_cpu:.1f} min of CPU)",
            f"SB3 SAC {mins_sac:.1f} min ({mins_sac_cpu:.1f} of CPU): {mins / mins_sac:.2f}x its wall time, "
            f"{mins_cpu / mins_sac_cpu:.2f}x its CPU time (same run)",
            "<= 0.5x SB3 SAC's",
        ),
        Row(
            "training throughput on two cores, Layered-RSAC (as above, learner_threads=2: the three "
            "learners' updates side by side)",
            f"{layered2:,.0f} env steps/s",
            f"SB3 SAC with 2 torch threads {sac2:,.0f}; to 90 %: {mins2:.1f} min against "
            f"{mins_sac2:.1f} min, {mins2 / mins_sac2:.2f}x (same run)",
            "<= 0.5x SB3 SAC's wall time",
        ),
    ] + [
        Row(
            f"policy inference per tick, Layered-RSAC (3 LSTM-{h} blocks, head {list(head)}), edge ONNX",
            f"p50 {t['onnx'][0]:.3f} ms, p99 {t['onnx'][1]:.3f} ms",
            f"numpy over safetensors p50 {t['numpy'][0]:.3f} / p99 {t['numpy'][1]:.3f} ms; torch "
            f"p50 {t['torch'][0]:.3f} / p99 {t['torch'][1]:.3f} ms (same run)",
            "p99 < 2 ms",
        )
        for (h, head), t in inf.items()
    ]
