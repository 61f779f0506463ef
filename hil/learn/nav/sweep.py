"""`hil nav-sweep`: the comparison's grid of runs (algorithms x seeds, and the prior-std sweep) fanned out.

Each job is one `train` command in its own process (one torch thread each), so a job is resumable on
its own and a crash takes only itself. Jobs run on a local pool of `jobs` processes, or, given a Ray
address, as Ray tasks on that cluster (DESIGN.md section 9).
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from hil.errors import ConfigError


@dataclass(frozen=True)
class Job:
    algo: str
    preset: str
    seed: int
    steps: int
    prior_std0: float | None = None

    def argv(self, run_root: Path) -> list[str]:
        cmd = [sys.executable, "-m", "hil.learn.nav.cli", "train", self.algo, "--preset", self.preset]
        cmd += ["--seed", str(self.seed), "--run-root", str(run_root), "--no-progress"]
        if self.algo not in ("prior", "planner"):
            cmd += ["--steps", str(self.steps)]
        if self.prior_std0 is not None:
            cmd += ["--prior-std0", f"{self.prior_std0:g}", "--tag", f"sigma{self.prior_std0:g}"]
        return cmd


def grid(algos: list[str], seeds: list[int], preset: str, steps: int, prior_stds: list[float]) -> list[Job]:
    """Every algorithm for every seed, plus Layered-RSAC at each prior std (first seed only)."""
    jobs = [
        Job(a, preset, s, steps)
        for a in algos
        for s in (seeds if a not in ("prior", "planner") else seeds[:1])
    ]
    jobs += [Job("layered-rsac", preset, seeds[0], steps, sd) for sd in prior_stds]
    return jobs


def _run(argv: list[str], log_path: str) -> int:
    with Path(log_path).open("a") as log:
        return subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, check=False).returncode


def run_jobs(
    jobs: list[Job], run_root: Path, *, parallel: int = 1, ray_address: str | None = None
) -> list[int]:
    """Run every job; returns their exit codes in order. Logs go to run_root/sweep-logs/."""
    if parallel < 1:
        raise ConfigError(f"--jobs {parallel}: expected >= 1")
    logs = run_root / "sweep-logs"
    logs.mkdir(parents=True, exist_ok=True)
    names = [
        str(
            logs
            / f"{j.algo}_{j.preset}_s{j.seed}{'' if j.prior_std0 is None else f'_sigma{j.prior_std0:g}'}.log"
        )
        for j in jobs
    ]
    argvs = [j.argv(run_root.resolve()) for j in jobs]
    if ray_address is None:
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            return list(pool.map(_run, argvs, names))
    import ray

    ray.init(address=ray_address)
    remote = ray.remote(num_cpus=1)(_run)
    return [int(rc) for rc in ray.get([remote.remote(a, n) for a, n in zip(argvs, names, strict=True)])]
