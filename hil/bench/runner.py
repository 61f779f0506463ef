"""Runs a scenario: plans its runs, fans them out, and writes the output directory atomically.

Fan-out (`hil.bench.fanout`): in this process for --workers 1, a local process pool for more, a Ray
cluster when an address is given. Each run is `execute_run(plan)`, a plain function of a picklable
`RunPlan` resolved once here (`hil.bench.runconfig.plan_runs`), so all three call the same code and no
worker reads the scenario again; `--live` flies them one at a time in this process. `rerun_plan` flies
one run again from the `run.toml` it recorded.

Output: everything is written into a sibling staging directory `.<name>.incomplete-<pid>` (with an
`INCOMPLETE` marker file) and renamed to the requested name only once metrics.json and report.md are
written, so a directory under the requested name is always complete; a crash or Ctrl-C leaves only the
staging directory, which says what it is.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
import traceback
import typing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

from hil.bench.checks import run_checks
from hil.bench.fanout import BenchError, check_fan_out, fan_out
from hil.bench.metrics import RunResult, compute_metrics, judged_traces, run_status
from hil.bench.plan import RunPlan, parse_plan
from hil.bench.runconfig import plan_runs
from hil.bench.scenario import MODES, Scenario, ScenarioError
from hil.bench.swarm import SeparationSummary
from hil.bench.trace import RunTrace, finite_json

if TYPE_CHECKING:
    from hil.bench.live import BenchLive, ProcessLive

log = logging.getLogger(__name__)

INCOMPLETE_MARKER: Final = "INCOMPLETE"


# ----------------------------------------------------------------------------- one run
def execute_run(plan: RunPlan, live: BenchLive | ProcessLive | None = None) -> RunResult:
    """Fly one run in its mode and check it; never raises (an error becomes the result). `live`: shown as
    it flies (lockstep: by this process; process mode: by each daemon's [live] server)."""
    try:
        if plan.mode == "lockstep":
            from hil.bench.lockstep_run import fly_lockstep

            flown = fly_lockstep(plan, _live_of(live, "lockstep"))
        else:
            from hil.bench.process_run import fly_process

            flown = fly_process(plan, _live_of(live, "process"))
        write_traces(plan, flown.traces, flown.separation)
        expect = tuple((e.check, e.params_dict, e.why) for e in plan.expect)
        checks = []
        for trace in judged_traces(plan, flown.traces):
            for c in run_checks(trace, expect):
                checks.append(
                    c if len(flown.traces) == 1 else replace(c, detail=f"{trace.vehicle}: {c.detail}")
                )
        status, reason = run_status(plan, flown.traces, checks)
        return RunResult(plan, status, reason, flown.traces, checks, flown.separation)
    except Exception as exc:
        # One broken run must not take the others with it; the report shows the traceback's end.
        tb = traceback.format_exc(limit=6)
        log.error("run %s raised: %s", plan.run_id, tb)
        return RunResult(plan, "error", f"{type(exc).__name__}: {exc}")


@typing.overload
def _live_of(live: BenchLive | ProcessLive | None, mode: Literal["lockstep"]) -> BenchLive | None: ...
@typing.overload
def _live_of(live: BenchLive | ProcessLive | None, mode: Literal["process"]) -> ProcessLive | None: ...
def _live_of(live: BenchLive | ProcessLive | None, mode: str) -> BenchLive | ProcessLive | None:
    """The live view if it is the one for `mode` (run_scenario checks they agree)."""
    return live if live is not None and live.mode == mode else None


def write_traces(plan: RunPlan, traces: Sequence[RunTrace], separation: SeparationSummary | None) -> None:
    """trace.json beside each vehicle's flight log; with several vehicles, swarm.json in the run's folder."""
    for v, trace in zip(plan.vehicles, traces, strict=True):
        trace.write(plan.vehicle_dir(v) / "trace.json")
    if separation is not None:
        doc = {"vehicles": [v.name for v in plan.vehicles], "separation": separation.to_json()}
        (Path(plan.out_dir) / "swarm.json").write_text(
            json.dumps(finite_json(doc), indent=1), encoding="utf-8"
        )


def rerun_plan(plan_path: Path, out_dir: Path, mode: str | None = None) -> RunResult:
    """Fly a run again from the run.toml it recorded (its plan and seed), into out_dir (must not exist)."""
    try:
        text = plan_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise BenchError(f"{plan_path}: cannot read the run plan: {exc.strerror or exc}") from None
    plan, _ = parse_plan(text, str(plan_path), str(out_dir.resolve()))
    if mode is not None and mode not in MODES:
        raise BenchError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    plan = replace(plan, mode=mode or plan.mode)
    if out_dir.exists():
        raise BenchError(f"--out {out_dir}: already exists; a run is never overwritten")
    if plan.mode == "process":
        from hil.bench.process_run import assign_ports

        (plan,) = assign_ports([plan])
    return execute_run(plan)


def _live(plans: Sequence[RunPlan], live: BenchLive | ProcessLive) -> Iterator[RunResult]:
    for plan in plans:
        yield execute_run(plan, live)


@dataclass(frozen=True, slots=True)
class BenchOutcome:
    out_dir: Path
    metrics: dict[str, Any]
    results: list[RunResult]

    @property
    def passed(self) -> bool:
        return bool(self.metrics["verdict"] == "pass")


Progress = Callable[[RunResult], None]


def run_scenario(
    scenario: Scenario,
    *,
    mode: str = "lockstep",
    out_dir: Path,
    workers: int = 1,
    ray_address: str | None = None,
    only: tuple[int, ...] | None = None,
    command: str = "",
    on_start: Callable[[int], None] | None = None,
    on_result: Progress | None = None,
    live: BenchLive | ProcessLive | None = None,
) -> BenchOutcome:
    """Run every planned run of the scenario and write out_dir (which must not exist); `live` shows each
    run as it flies, one at a time (hil.bench.live: lockstep by this process, process mode by each
    daemon)."""
    if mode not in MODES:
        raise BenchError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    if live is not None and live.mode != mode:
        raise BenchError(f"--live: set up for {live.mode} runs, not --mode {mode}")
    if live is not None and (workers > 1 or ray_address is not None):
        raise BenchError(
            "--live shows the runs flown one at a time from this process: not with --workers or --ray"
        )
    check_fan_out(workers, ray_address)
    out_dir = out_dir.resolve()
    if out_dir.exists():
        raise BenchError(f"--out {out_dir}: already exists; a report is never overwritten")
    staging = out_dir.parent / f".{out_dir.name}.incomplete-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    (staging / INCOMPLETE_MARKER).write_text(
        "This run of the bench did not finish: its metrics and report are missing or partial.\n",
        encoding="utf-8",
    )
    (staging / "scenario.toml").write_text(scenario.text, encoding="utf-8")
    plans = plan_runs(scenario, mode, staging, only)
    if mode == "process":
        from hil.bench.process_run import assign_ports

        plans = assign_ports(plans)
    if on_start is not None:
        on_start(len(plans))
    t0 = time.perf_counter()
    if live is not None:
        source = _live(plans, live)
    else:
        source = (r for _, r in fan_out(execute_run, plans, workers=workers, ray_address=ray_address))
    results = []
    for result in source:
        results.append(result)
        if on_result is not None:
            on_result(result)
    wall = time.perf_counter() - t0
    metrics = compute_metrics(scenario, mode, results, wall)
    metrics["command"] = command
    from hil.bench.report import write_report

    write_report(staging, scenario, metrics, results, command)
    (staging / "metrics.json").write_text(json.dumps(metrics, indent=1), encoding="utf-8")
    (staging / INCOMPLETE_MARKER).unlink()
    staging.rename(out_dir)
    return BenchOutcome(out_dir, metrics, results)


def check_only(value: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in value.split(",") if x.strip())
    except ValueError:
        raise ScenarioError(f"--only {value!r}: expected run numbers like 3 or 1,4,7") from None
