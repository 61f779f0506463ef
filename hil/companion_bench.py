"""The "companion cpu" benchmark: `edge run` flying a bench vehicle inside a CPU quota of one core.

A companion board's core (a Raspberry Pi 4's Cortex-A72, a Jetson's) is slower than one core of the
bench machine; a cgroup v1 `cpu` quota (`cpu.cfs_quota_us` of a 100 ms period) stands for it. Each run
is a process-mode bench run of the landing scenario (`hil.bench.process_run.fly_process`: the vehicle
process and the real `edge run`, on real UDP ports, in real time); the vehicle's daemon is moved into
the quota's group the moment `fly_process` starts it (`cgroup.procs`: all its threads, before it has
imported its packages, so the whole flight is flown inside the quota), and everything else (the
vehicle process, the other vehicle's daemon) runs unconstrained. Six configurations:

- alone: the landing mission (the scenario's fused variant);
- detector: the vision variant (the camera's MJPEG stream decoded and the committed detector run on
  every frame, inside the same quota);
- detector budget: the same with `[perception] cpu_budget = 0.05` (DETECTOR_CPU_BUDGET): the detector
  paced to a twentieth of a core, its rate falling instead of the tick's;
- peer link: the fused variant with a second vehicle, so the daemon holds a `[swarm]` zenoh peer link
  to one peer (the peer's daemon is unconstrained);
- navigation: run 1 of the navigation scenario instead (the committed `quad` policy stepped every 0.2 s
  on the autopilot's OBSTACLE_DISTANCE, nine rangers at 10 Hz);
- map: the same navigation run with a `[mapping]` section (`MAP_TABLE`): the daemon's map thread builds
  the occupancy map of the arena from the same rangers and the downward range (no depth camera), with
  a view every second and a snapshot every 10 s, inside the same quota.

Measured per run, from the daemon's own counters (its "daemon stopped" log line: ticks, overruns, stale
setpoints dropped) and its flight log (every setpoint it sent, with its time): the tick rate over the
flight, the overruns of its tick budget, the gaps between consecutive setpoints (the autopilot's
GUIDED stream), the periods the group was throttled in, and how the mission ended. Each quota is
printed next to the 100 % run of the same configuration, flown in the same benchmark (a quota of one full
core: the daemon's loop is one thread, so it is in effect unconstrained).

`python -m hil.benchmarks --only "companion cpu"` (root, or a writable /sys/fs/cgroup/cpu); without a
writable cgroup v1 cpu controller the suite says so and measures nothing.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import re
import tempfile
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Final

if TYPE_CHECKING:
    from hil.bench.plan import RunPlan
    from hil.benchmarks import Row

CGROUP_CPU: Final = Path("/sys/fs/cgroup/cpu")
PERIOD_US: Final = 100_000
NS: Final = 1_000_000_000
QUOTAS_PCT: Final = (100, 50, 25, 20, 12)
QUICK_QUOTAS_PCT: Final = (100, 20)
GAP_FACTOR: Final = 2.0  # a setpoint gap longer than this many tick periods is counted
_STATS_LINE: Final = re.compile(r"daemon stopped: DaemonStats\((.*)\)")
_FIELD: Final = re.compile(r"(\w+)=(\d+)")


class CgroupUnavailableError(Exception):
    """This machine has no writable cgroup v1 cpu controller: the quota cannot be imposed."""


@dataclass(frozen=True)
class DaemonCounters:
    ticks: int
    overruns: int
    stale_setpoints_dropped: int
    setpoints_sent: int


def parse_daemon_stats(log_text: str) -> DaemonCounters | None:
    """The counters of the last "daemon stopped: DaemonStats(...)" line of an `edge run` log; None if the
    daemon never got that far (killed, or it failed before its loop)."""
    found = _STATS_LINE.findall(log_text)
    if not found:
        return None
    values = {k: int(v) for k, v in _FIELD.findall(found[-1])}
    try:
        return DaemonCounters(
            values["ticks"], values["overruns"], values["stale_setpoints_dropped"], values["setpoints_sent"]
        )
    except KeyError as exc:
        raise ValueError(f"daemon stats line without {exc.args[0]}: {found[-1]!r}") from None


@dataclass(frozen=True)
class SetpointGaps:
    count: int  # setpoints recorded
    span_s: float  # first to last
    p50_ms: float
    p99_ms: float
    max_ms: float
    long_gaps: int  # gaps over GAP_FACTOR tick periods


def setpoint_gaps(times_ns: Sequence[int], tick_hz: float) -> SetpointGaps:
    """The intervals between consecutive setpoints the daemon sent (times in ns, ascending)."""
    ts = sorted(times_ns)
    gaps_ms = sorted((b - a) / 1e6 for a, b in itertools.pairwise(ts))
    if not gaps_ms:
        return SetpointGaps(len(ts), 0.0, float("nan"), float("nan"), float("nan"), 0)

    def pct(q: float) -> float:
        return gaps_ms[min(len(gaps_ms) - 1, round(q * (len(gaps_ms) - 1)))]

    limit_ms = GAP_FACTOR * 1000.0 / tick_hz
    return SetpointGaps(
        len(ts),
        (ts[-1] - ts[0]) / NS,
        pct(0.5),
        pct(0.99),
        gaps_ms[-1],
        sum(g > limit_ms for g in gaps_ms),
    )


@dataclass(frozen=True)
class CompanionResult:
    config: str
    quota_pct: int
    tick_hz: float  # the configured rate
    counters: DaemonCounters | None
    flight_s: float  # the span of the daemon's flight log records
    gaps: SetpointGaps
    throttled_periods: int
    periods: int
    mission_phase: str

    @property
    def tick_rate_hz(self) -> float:
        if self.counters is None or self.flight_s <= 0:
            return float("nan")
        return self.counters.ticks / self.flight_s

    def summary(self) -> str:
        c = self.counters
        counts = (
            "no daemon stats (it did not stop cleanly)"
            if c is None
            else f"{self.tick_rate_hz:.1f} Hz, {c.overruns} overruns ({c.stale_setpoints_dropped} setpoints "
            "dropped stale)"
        )
        g = self.gaps
        throttled = f"throttled in {self.throttled_periods}/{self.periods} periods"
        return (
            f"{counts}; setpoint gaps p50 {g.p50_ms:.0f} / p99 {g.p99_ms:.0f} / max {g.max_ms:.0f} ms, "
            f"{g.long_gaps} over {GAP_FACTOR * 1000 / self.tick_hz:.0f} ms; {throttled}; "
            f"mission {self.mission_phase}"
        )


def cgroup_problem(root: Path = CGROUP_CPU) -> str | None:
    """Why a cpu quota cannot be imposed under `root`, or None when it can."""
    if not (root / "cpu.cfs_quota_us").is_file():
        return f"no cgroup v1 cpu controller at {root} (cgroup v2 or none mounted)"
    if not os.access(root, os.W_OK):
        return f"{root} is not writable by this user"
    return None


@contextlib.contextmanager
def cpu_quota(pct: int) -> Iterator[Path]:
    """A cgroup whose processes together get `pct` % of one core (cfs quota of a 100 ms period);
    removed afterwards (its processes must have exited)."""
    problem = cgroup_problem()
    if problem is not None:
        raise CgroupUnavailableError(problem)
    group = CGROUP_CPU / f"edge-companion-{os.getpid()}-{pct}"
    try:
        group.mkdir()
        (group / "cpu.cfs_period_us").write_text(f"{PERIOD_US}\n")
        (group / "cpu.cfs_quota_us").write_text(f"{PERIOD_US * pct // 100}\n")
    except OSError as exc:
        with contextlib.suppress(OSError):
            group.rmdir()
        raise CgroupUnavailableError(f"cannot set up {group}: {exc}") from exc
    try:
        yield group
    finally:
        for _ in range(50):
            try:
                group.rmdir()
                break
            except OSError:
                threading.Event().wait(0.1)  # a process still exiting
        else:
            print(f"companion cpu: could not remove {group} (a process still in it): rmdir it by hand")


def cpu_stat(group: Path) -> dict[str, int]:
    out = {}
    for line in (group / "cpu.stat").read_text().splitlines():
        k, _, v = line.partition(" ")
        out[k] = int(v)
    return out


class _Attacher(threading.Thread):
    """Moves this process's child whose command line holds `needle` into `group` as soon as it exists."""

    def __init__(self, group: Path, needle: str) -> None:
        super().__init__(name="cgroup-attacher", daemon=True)
        self.group = group
        self.needle = needle.encode()
        self.attached: int | None = None
        self.done = threading.Event()

    def _children(self) -> list[int]:
        pids = []
        for task in Path("/proc/self/task").iterdir():
            with contextlib.suppress(OSError):
                pids += [int(p) for p in (task / "children").read_text().split()]
        return pids

    def run(self) -> None:
        while not self.done.is_set() and self.attached is None:
            for pid in self._children():
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                except OSError:
                    continue
                if self.needle in cmd:
                    (self.group / "cgroup.procs").write_text(f"{pid}\n")
                    self.attached = pid
                    return
            self.done.wait(0.002)


def _flight_log_times(edge_dir: Path) -> tuple[list[int], float]:
    """(the setpoints' times, the span of all records in s) from the daemon's flight log."""
    from edge.core.types import Setpoint
    from edge.service.flightlog import open_flight_log

    bags = sorted(p for p in edge_dir.iterdir() if p.is_dir())
    setpoints: list[int] = []
    first, last = None, None
    with open_flight_log(bags[-1]) as flight:
        for rec in flight.records():
            first = rec.t_ns if first is None else first
            last = rec.t_ns
            if isinstance(rec, Setpoint):
                setpoints.append(rec.t_ns)
    span = (last - first) / NS if first is not None and last is not None else 0.0
    return setpoints, span


MAP_TABLE: Final = {
    "mapping": {
        # The navigation arena (hil.learn.nav.presets QUAD: +-25 m, poles 10 m high) with a margin.
        "box_min_ned_m": [-30.0, -30.0, -12.0],
        "box_max_ned_m": [30.0, 30.0, 0.0],
        "view_period_s": 1.0,
        "snapshot_period_s": 10.0,
    }
}
"""The "map" configuration's `[mapping]` section (edge.mapping.config.MappingConfig)."""

DETECTOR_CPU_BUDGET: Final = 0.05
"""The "detector budget" configuration's `[perception] cpu_budget`: the detector paced to a twentieth of a
core (edge.perception.runtime), so it slows down before the control loop does."""

EDGE_EXTRA: Final[dict[str, dict[str, dict[str, object]]]] = {
    "map": MAP_TABLE,
    "detector budget": {"perception": {"cpu_budget": DETECTOR_CPU_BUDGET}},
}
"""What each configuration adds to the daemon's config (`fly_process`'s edge_extra, merged by section)."""


def fly_in_quota(plan: RunPlan, config: str, pct: int) -> CompanionResult:
    """Fly one process-mode run with vehicle 1's daemon in a `pct` % quota; read back what it did."""
    from hil.bench.process_run import assign_ports, fly_process

    (plan,) = assign_ports([plan])
    v = plan.vehicles[0]
    edge_toml = str(plan.vehicle_dir(v) / "edge.toml")
    with cpu_quota(pct) as group:
        attacher = _Attacher(group, edge_toml)
        attacher.start()
        try:
            flown = fly_process(plan, edge_extra=EDGE_EXTRA.get(config))
        finally:
            attacher.done.set()
            attacher.join()
        if attacher.attached is None:
            raise CgroupUnavailableError(
                f"the daemon of {plan.run_id} was never seen starting: no quota applied"
            )
        stat = cpu_stat(group)
    log_text = (plan.vehicle_dir(v) / "edge.log").read_text(errors="replace")
    times, span = _flight_log_times(plan.vehicle_dir(v) / "edge")
    return CompanionResult(
        config,
        pct,
        plan.tick_hz,
        parse_daemon_stats(log_text),
        span,
        setpoint_gaps(times, plan.tick_hz),
        stat.get("nr_throttled", 0),
        stat.get("nr_periods", 0),
        flown.traces[0].mission_phase,
    )


def companion_plans(out_dir: Path) -> dict[str, RunPlan]:
    """The six configurations: run 1 of the landing scenario, run 1 of the navigation scenario."""
    from hil.bench.runconfig import plan_runs
    from hil.bench.scenario import load_scenario

    landing = load_scenario("landing")
    by_variant = {p.variant: p for p in plan_runs(landing, "process", out_dir / "single", only=(1,))}
    pair = replace(landing, vehicles=replace(landing.vehicles, count=2), variants=("fused",))
    (peer,) = plan_runs(pair, "process", out_dir / "pair", only=(1,))
    (nav,) = plan_runs(load_scenario("navigation"), "process", out_dir / "navigation", only=(1,))
    return {
        "alone": by_variant["fused"],
        "detector": by_variant["vision"],
        "detector budget": by_variant["vision"],
        "peer link": peer,
        "navigation": nav,
        "map": nav,
    }


_WHAT: Final = {
    "alone": "`edge run` alone (landing mission)",
    "detector": "`edge run` with the detector (landing, vision variant: camera stream + ONNX detector)",
    "detector budget": "`edge run` with the detector paced to 5 % of a core "
    "(`[perception] cpu_budget = 0.05`)",
    "peer link": "`edge run` with a zenoh peer link to one other daemon (landing, 2 vehicles)",
    "navigation": "`edge run` flying the navigation policy (navigation run 1: ONNX policy every 0.2 s)",
    "map": "`edge run` flying the navigation policy with the occupancy map thread (rangers into the map, "
    "a view every 1 s)",
}


def rows(results: Sequence[CompanionResult]) -> list[Row]:
    """One row per run; each quota next to its configuration's 100 % run."""
    from hil.benchmarks import Row

    base = {r.config: r for r in results if r.quota_pct == 100}
    out = []
    for r in results:
        ref = base.get(r.config)
        compared = "(the reference)" if r is ref else (ref.summary() if ref else "no 100 % run")
        out.append(
            Row(
                f"{_WHAT[r.config]} at {r.quota_pct} % of one core",
                r.summary(),
                f"100 %: {compared}",
                f"{r.tick_hz:.0f} Hz, 0 overruns, no gap over {GAP_FACTOR * 1000 / r.tick_hz:.0f} ms",
            )
        )
    return out


def bench_companion_cpu(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    problem = cgroup_problem()
    if problem is not None:
        print(f"companion cpu: skipped: {problem}")
        return [Row("`edge run` inside a cpu quota", f"not measured: {problem}", "-", "-")]
    quotas = QUICK_QUOTAS_PCT if quick else QUOTAS_PCT
    configs = (
        ("alone", "detector")
        if quick
        else ("alone", "detector", "detector budget", "peer link", "navigation", "map")
    )
    results: list[CompanionResult] = []
    with tempfile.TemporaryDirectory(prefix="companion-") as tmp:
        for config in configs:
            for pct in quotas:
                plan = companion_plans(Path(tmp) / f"{config.replace(' ', '_')}-{pct}")[config]
                try:
                    r = fly_in_quota(plan, config, pct)
                except CgroupUnavailableError as exc:
                    print(f"companion cpu: skipped: {exc}")
                    return [Row("`edge run` inside a cpu quota", f"not measured: {exc}", "-", "-")]
                print(f"companion cpu: {config} at {pct} %: {r.summary()}", flush=True)
                results.append(r)
    return rows(results)
