"""`make bench` figures for the scenario runner: landing runs per minute, lockstep against process mode.

`bench_runner(quick)` flies the shipped landing scenario's first runs (fused variant) in lockstep with
one worker and with two, and in process mode (real time, two runs side by side), each into a scratch
directory, and reports runs per minute of each next to the others, measured in the same call.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

from hil.bench.runner import run_scenario
from hil.bench.scenario import load_scenario
from hil.benchmarks import Row

# Landing runs (seed 2024) whose flights complete with the current mission: runs 1 and 5 hang in its
# takeoff phase (see the README), which would time a 150 s timeout instead of a flight.
_RUNS = (2, 3, 4, 6, 7, 8)


def _runs_per_minute(mode: str, runs: int, workers: int, root: Path) -> tuple[float, float]:
    scenario = replace(load_scenario("landing"), variants=("fused",))
    out = run_scenario(
        scenario, mode=mode, out_dir=root / f"{mode}-{workers}", workers=workers, only=_RUNS[:runs]
    )
    timing = out.metrics["timing"]
    return float(timing["runs_per_minute"]), float(timing["sim_s"]) / float(timing["wall_s"])


def bench_runner(quick: bool) -> list[Row]:
    lock_runs = 4 if quick else 6
    with tempfile.TemporaryDirectory(prefix="bench-runner-") as tmp:
        root = Path(tmp)
        one, one_rtf = _runs_per_minute("lockstep", lock_runs, 1, root)
        two, _ = _runs_per_minute("lockstep", lock_runs, 2, root)
        proc, proc_rtf = _runs_per_minute("process", 2, 2, root)
    return [
        Row(
            "landing runs per minute, lockstep, 1 worker (flight log + tlog + trace recorded)",
            f"{one:.1f} ({one_rtf:.0f}x real time)",
            f"process mode, 2 runs side by side: {proc:.1f} ({proc_rtf:.1f}x real time), same call",
            ">= 10x process mode per worker",
        ),
        Row(
            "landing runs per minute, lockstep, 2 workers (local process pool)",
            f"{two:.1f}",
            f"1 worker {one:.1f}: {two / one:.2f}x on this machine's cores",
            "close to the number of free cores",
        ),
    ]
