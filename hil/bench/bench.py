"""`make bench` figures for the scenario runner: landing runs per minute, lockstep against process mode,
and the lockstep speed of a run of several vehicles.

`bench_runner(quick)` flies the shipped landing scenario's first runs (fused variant) in lockstep with
one worker and with two, and in process mode (real time, two runs side by side), each into a scratch
directory, and reports runs per minute of each next to the others, measured in the same call.

`bench_swarm(quick)` flies `swarm_crossing`'s run 1 in lockstep in this one process with 1, 8 and 16
vehicles (each with its core, its flight log and tlog, and the peer link between the cores), and the 8
again with UWB ranging between them (what the aim counts), over the same span of sim time, and reports
sim seconds per second of wall clock and per second of this process's CPU (the machine is shared: CPU
time is what one core gives), next to the single vehicle's.

`bench_swarm_process(quick)` flies the same run in process mode (real time: `hil.bench.vehicle_proc` with
the virtual autopilots, one `edge run` daemon a vehicle) with 1 vehicle and with 8, and reports each
daemon's CPU share in flight from /proc (CPU seconds, so the machine's other load is not counted as the
daemon's), the autopilots' worst lag behind real time, and the load average it ran at.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

from hil.bench.runner import run_scenario
from hil.bench.scenario import Scenario, load_scenario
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


def _swarm_scenario(count: int, sim_s: float) -> Scenario:
    """swarm_crossing with `count` vehicles for at most `sim_s`; one vehicle flies one of its crossings."""
    from hil.bench.scenario import VehiclesSpec

    sc = load_scenario("swarm_crossing")
    if count == 1:
        # One vehicle flying the same 20 m crossing as each of the circle's.
        vehicles = VehiclesSpec(
            count=1,
            layout="explicit",
            starts_ne_m=((20.0, 10.0),),
            targets="explicit",
            targets_ne_m=((20.0, 30.0),),
        )
    else:
        vehicles = replace(sc.vehicles, count=count)
    return replace(sc, vehicles=vehicles, max_sim_s=sim_s)


def _swarm_speed(count: int, sim_s: float, root: Path, *, uwb: bool = False) -> tuple[float, float, float]:
    """(sim s per wall s, sim s per CPU s, sim s flown) of swarm_crossing run 1 with `count` vehicles;
    `uwb`: with UWB ranging between them too (hil.sim.uwb's default radios, as peer_localization's)."""
    from hil.bench.lockstep_run import fly_lockstep
    from hil.bench.ranging import UwbSpec
    from hil.bench.runconfig import plan_runs

    sc = _swarm_scenario(count, sim_s)
    if uwb:
        sc = replace(sc, uwb=UwbSpec())
    (plan,) = plan_runs(sc, "lockstep", root / f"swarm-{count}{'-uwb' if uwb else ''}", only=(1,))
    wall0, cpu0 = time.perf_counter(), time.process_time()
    flown = fly_lockstep(plan)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    flown_s = max(t.t_end_s for t in flown.traces)
    return flown_s / wall, flown_s / cpu, flown_s


def bench_swarm(quick: bool) -> list[Row]:
    sim_s = 10.0 if quick else 20.0
    with tempfile.TemporaryDirectory(prefix="bench-swarm-") as tmp:
        root = Path(tmp)
        # A short flight first, not counted: the first run in a process pays the imports and the one-time
        # set-up (typestores, JSBSim's model files), which would be charged to the 1-vehicle figure.
        _swarm_speed(1, 2.0, root / "warm-up")
        one_w, one_c, one_s = _swarm_speed(1, sim_s, root)
        eight_w, eight_c, eight_s = _swarm_speed(8, sim_s, root)
        uwb_w, uwb_c, uwb_s = _swarm_speed(8, sim_s, root, uwb=True)
        sixteen_w, sixteen_c, sixteen_s = _swarm_speed(16, sim_s / 2, root)
    what = "with their cores, flight logs and the peer link, one process"
    return [
        Row(
            f"lockstep speed, 8 vehicles of swarm_crossing {what} ({eight_s:.0f} s of sim)",
            f"{eight_c:.2f}x real time per CPU second ({eight_w:.2f}x by the wall clock)",
            f"1 vehicle, the same 20 m crossing ({one_s:.0f} s of sim), same call: {one_c:.1f}x per CPU "
            f"second ({one_w:.1f}x wall); "
            f"8 x 1 vehicle's cost would give {one_c / 8:.2f}x",
            ">= 5x (with UWB ranging too)",
        ),
        Row(
            f"lockstep speed, 8 vehicles of swarm_crossing {what}, and UWB ranging between them "
            f"({uwb_s:.0f} s of sim)",
            f"{uwb_c:.2f}x real time per CPU second ({uwb_w:.2f}x by the wall clock)",
            f"the same 8 vehicles without ranging {eight_c:.2f}x, same call",
            ">= 5x",
        ),
        Row(
            f"lockstep speed, 16 vehicles of swarm_crossing {what} ({sixteen_s:.0f} s of sim)",
            f"{sixteen_c:.2f}x real time per CPU second ({sixteen_w:.2f}x by the wall clock)",
            f"8 vehicles {eight_c:.2f}x, 1 vehicle {one_c:.1f}x, same call",
            "report",
        ),
    ]


class _ChildCpu(threading.Thread):
    """Samples, every `period_s`, the CPU seconds (utime + stime of /proc/<pid>/stat) of this process's
    children whose command line holds `marker`: (monotonic s, CPU s) series by pid. CPU time, not wall
    time, so the machine's other load does not count as the daemon's."""

    def __init__(self, marker: str, period_s: float = 0.25) -> None:
        super().__init__(name="child-cpu", daemon=True)
        self.marker = marker
        self.period_s = period_s
        self.series: dict[int, list[tuple[float, float]]] = {}
        self._stop_event = threading.Event()
        self._tick = os.sysconf("SC_CLK_TCK")

    def _sample(self) -> None:
        me = os.getpid()
        now = time.monotonic()
        for proc in Path("/proc").iterdir():
            entry = proc.name
            if not entry.isdigit():
                continue
            try:
                stat = (proc / "stat").read_text()
                fields = stat[stat.rindex(")") + 2 :].split()
                if int(fields[1]) != me:  # the parent pid
                    continue
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except (OSError, ValueError):
                continue  # gone in between
            if self.marker in cmd:
                cpu = (int(fields[11]) + int(fields[12])) / self._tick
                self.series.setdefault(int(entry), []).append((now, cpu))

    def run(self) -> None:
        while not self._stop_event.wait(self.period_s):
            self._sample()

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5.0)

    def shares(self, settle_s: float) -> list[float]:
        """Each child's CPU share (CPU s per wall s) over the span all of them were running, less the first
        `settle_s` (imports, connecting): the steady state of the flight."""
        spans = [s for s in self.series.values() if len(s) >= 2]
        if not spans:
            return []
        t0 = max(s[0][0] for s in spans) + settle_s
        t1 = min(s[-1][0] for s in spans)
        out = []
        for s in spans:
            inside = [x for x in s if t0 <= x[0] <= t1]
            if len(inside) >= 2:
                out.append((inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0]))
        return out


def _process_swarm(count: int, sim_s: float, root: Path) -> tuple[list[float], float, str, str]:
    """swarm_crossing run 1 with `count` vehicles in process mode (real time): each daemon's CPU share, the
    vehicle process's, how real time was kept (the autopilots' worst lag behind it, or why the run did not
    finish: the shares are then those of the span it flew), and the load average."""
    from hil.bench.process_run import ProcessRunError, assign_ports, fly_process
    from hil.bench.runconfig import plan_runs

    sc = _swarm_scenario(count, sim_s)
    sc = replace(sc, uwb=None)  # UWB ranging is flown in lockstep only
    (plan,) = assign_ports(plan_runs(sc, "process", root / f"proc-{count}", only=(1,)))
    edges, vehicle = _ChildCpu("edge.cli run"), _ChildCpu("hil.bench.vehicle_proc")
    edges.start()
    vehicle.start()
    try:
        flown = fly_process(plan)
        lags = [
            float(n.rsplit(" ", 2)[1])
            for t in flown.traces
            for n in t.notes
            if n.startswith("worst lag behind real time")
        ]
        kept = f"worst lag behind real time {max(lags, default=float('nan')):.3f} s"
    except ProcessRunError as exc:
        kept = f"real time not held: {exc}"
    finally:
        edges.stop()
        vehicle.stop()
    load = f"{os.getloadavg()[0]:.1f}"
    return edges.shares(8.0), max(vehicle.shares(8.0), default=float("nan")), kept, load


def bench_swarm_process(quick: bool) -> list[Row]:
    sim_s = 20.0 if quick else 35.0
    with tempfile.TemporaryDirectory(prefix="bench-swarm-proc-") as tmp:
        root = Path(tmp)
        one, one_ap, one_kept, one_load = _process_swarm(1, sim_s, root)
        eight, eight_ap, eight_kept, eight_load = _process_swarm(8, sim_s, root)
    single = one[0] if one else float("nan")
    worst = max(eight, default=float("nan"))
    mean = statistics.mean(eight) if eight else float("nan")
    return [
        Row(
            f"process mode, 8 daemons of swarm_crossing ({sim_s:.0f} s, real time): each edge daemon's CPU "
            "share in flight (CPU s per wall s, /proc, after 8 s to settle)",
            f"mean {100 * mean:.1f} %, worst {100 * worst:.1f} % of one core ({len(eight)} daemons): "
            f"worst / single vehicle {worst / single:.2f}x; the virtual autopilots (8, one process) "
            f"{100 * eight_ap:.0f} %; {eight_kept} (load average {eight_load} on {os.cpu_count()} cores)",
            f"1 vehicle, the same 20 m crossing, same call: its daemon {100 * single:.1f} %, its autopilot "
            f"{100 * one_ap:.0f} %, {one_kept} (load {one_load})",
            "real time held on 2 cores; each daemon <= 1.3x its single-vehicle share",
        )
    ]
