"""`make bench`: speed figures measured on this machine, each printed next to what it is compared with.

Writes BENCHMARKS.md. Benchmarks never run in CI and never assert: they report.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from hil.lockstep import LockstepWorld
from hil.sim.physics import F450Physics
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import builtin_world


@dataclass(frozen=True)
class Row:
    what: str
    measured: str
    compared_with: str
    aim: str


def _hover_world(count: int) -> LockstepWorld:
    """N vehicles armed and hovering at 3 m in GUIDED, the steady state of a bench run."""
    w = LockstepWorld(
        builtin_world("arena"),
        [
            VehicleConfig(sysid=i, start_ned_m=(20.0, 3.0 * i, 0.0), sensor_profile="paper", seed=1)
            for i in range(1, count + 1)
        ],
    )
    w.run_for(1.0)
    from hil.sim.autopilot_api import Source

    src = Source(255, 190)
    for v in w.vehicles.values():
        ap = v.autopilot
        ap.set_mode(src, v.t_s, 4)
        ap.arm(src, v.t_s)
        ap.takeoff(src, v.t_s, 3.0)
    w.run_for(5.0)
    return w


def real_time_factor(count: int, sim_s: float) -> float:
    w = _hover_world(count)
    t0 = time.perf_counter()
    w.run_for(sim_s)
    return sim_s / (time.perf_counter() - t0)


def bare_jsbsim_factor(sim_s: float) -> float:
    p = F450Physics()
    n = round(sim_s / p.dt_s)
    t0 = time.perf_counter()
    for _ in range(n):
        p.step()
    return sim_s / (time.perf_counter() - t0)


def best_of(fn: Callable[[], float], repeats: int) -> tuple[float, float]:
    vals = [fn() for _ in range(repeats)]
    return max(vals), statistics.median(vals)


def bench_simulation(quick: bool) -> list[Row]:
    sim_s = 10.0 if quick else 30.0
    reps = 1 if quick else 3
    bare, bare_med = best_of(lambda: bare_jsbsim_factor(sim_s), reps)
    one, one_med = best_of(lambda: real_time_factor(1, sim_s), reps)
    eight, eight_med = best_of(lambda: real_time_factor(8, sim_s / 2), reps)
    return [
        Row(
            "real-time factor, 1 vehicle (JSBSim F450 at 250 Hz + autopilot + sensors + MAVLink telemetry)",
            f"{one:.0f}x (median {one_med:.0f}x)",
            f"bare JSBSim F450 run() alone {bare:.0f}x (median {bare_med:.0f}x), same run; "
            "gym-pybullet-drones reports 15.5x for one drone",
            ">= 50x",
        ),
        Row(
            "real-time factor, 8 vehicles in one process (same stack each)",
            f"{eight:.1f}x (median {eight_med:.1f}x)",
            f"1 vehicle {one:.0f}x / 8 = {one / 8:.1f}x; gym-pybullet-drones reports 2.1x for ten drones; "
            "ArduPilot autotest runs copter at speed-up 8",
            ">= 5x",
        ),
    ]


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def bench_control_tick(quick: bool) -> list[Row]:
    """The edge core's work per 50 Hz tick (inputs of the tick + estimation + mission + safety), timed
    while it flies the fixed-point landing against the lockstep vehicle."""
    from edge.core.estimation import GeodeticOrigin
    from edge.core.mission import FixedPointLanding
    from edge.core.pipeline import Core, CoreConfig
    from hil.bench.lockstep_daemon import LockstepDaemon

    w = builtin_world("arena")
    bench = LockstepWorld(w, [VehicleConfig(sensor_profile="paper", seed=2)])
    mission = FixedPointLanding()
    core = Core(
        CoreConfig(
            GeodeticOrigin(w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m), w.origin_alt_msl_m
        ),
        mission,
    )
    daemon = LockstepDaemon(bench, 1, core)
    handle, tick = core.handle, core.tick
    per_tick: list[float] = []
    acc = [0.0]

    def timed_handle(x: object) -> None:
        t0 = time.perf_counter()
        handle(x)  # type: ignore[arg-type]
        acc[0] += time.perf_counter() - t0

    def timed_tick(t_ns: int) -> object:
        t0 = time.perf_counter()
        out = tick(t_ns)
        per_tick.append(acc[0] + time.perf_counter() - t0)
        acc[0] = 0.0
        return out

    core.handle = timed_handle  # type: ignore[method-assign]
    core.tick = timed_tick  # type: ignore[method-assign,assignment]
    limit = 20.0 if quick else 60.0
    while bench.t_s < limit and mission.phase not in ("done", "failed"):
        bench.step()
        daemon.step()
    us = [x * 1e6 for x in per_tick]
    p50, p99 = _percentile(us, 0.5), _percentile(us, 0.99)
    share = sum(per_tick) / (len(per_tick) / 50.0)
    return [
        Row(
            f"edge core per 50 Hz tick (inputs, estimation, mission, safety), {len(us)} ticks of a landing",
            f"p50 {p50:.0f} us, p99 {p99:.0f} us, max {max(us):.0f} us",
            "budget p99 2000 us (a 50 Hz tick is 20000 us)",
            "p99 < 2 ms",
        ),
        Row(
            "edge core CPU share at 50 Hz (core work only; the live daemon's I/O comes on top)",
            f"{100 * share:.1f} % of one core",
            "MAVProxy idles at about 10 % of a Raspberry Pi 3 core",
            "< 10 % of one core",
        ),
    ]


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_live_daemon(quick: bool) -> list[Row]:
    """`edge run` against `hil autopilot` on real UDP ports in real time: the daemon process's CPU share
    while it flies the landing (50 Hz ticks, MAVLink I/O, flight log), next to the autopilot's."""
    import subprocess
    import sys
    import tempfile

    off = 7000
    window_s = 10.0 if quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "edge.toml"
        text = (Path(__file__).resolve().parents[1] / "firmware_configs" / "edge" / "bench.toml").read_text()
        text = text.replace("udpin://0.0.0.0:14540", f"udpin://127.0.0.1:{14540 + off}")
        text = "\n".join(
            f'directory = "{tmp}/flights"' if line.startswith("directory") else line
            for line in text.splitlines()
        )
        cfg.write_text(text)
        ap = subprocess.Popen(
            [sys.executable, "-m", "hil.cli", "autopilot", "--port-offset", str(off), "--profile", "paper"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        edge = subprocess.Popen(
            [sys.executable, "-m", "edge.cli", "run", "--config", str(cfg)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            time.sleep(5.0)  # start-up, discovery and takeoff: not the steady state
            e0, a0, t0 = _cpu_s(edge.pid), _cpu_s(ap.pid), time.monotonic()
            time.sleep(window_s)
            e1, a1, t1 = _cpu_s(edge.pid), _cpu_s(ap.pid), time.monotonic()
        finally:
            for p in (edge, ap):
                p.terminate()
            for p in (edge, ap):
                p.wait(20)
    wall = t1 - t0
    return [
        Row(
            f"edge daemon process CPU share in flight (real time, {wall:.0f} s window, paper sensors)",
            f"{100 * (e1 - e0) / wall:.1f} % of one core",
            f"the virtual autopilot process in the same window: {100 * (a1 - a0) / wall:.1f} %; "
            "MAVProxy idles at about 10 % of a Raspberry Pi 3 core",
            "< 10 % of one core",
        )
    ]


def _suite(module: str, function: str) -> Callable[[bool], list[Row]]:
    """A suite that lives with its code, imported only when it runs (torch, onnxruntime...)."""

    def run(quick: bool) -> list[Row]:
        import importlib

        fn: Callable[[bool], list[Row]] = getattr(importlib.import_module(module), function)
        return fn(quick)

    return run


SUITES: dict[str, Callable[[bool], list[Row]]] = {
    "simulation": bench_simulation,
    "control tick": bench_control_tick,
    "live daemon": bench_live_daemon,
    "bench runner": _suite("hil.bench.bench", "bench_runner"),
    "swarm lockstep": _suite("hil.bench.bench", "bench_swarm"),
    "swarm process": _suite("hil.bench.bench", "bench_swarm_process"),
    "detector": _suite("hil.learn.detector.bench", "bench_detector"),
    "detector accuracy": _suite("hil.learn.detector.bench", "bench_detector_accuracy"),
    "navigation": _suite("hil.learn.nav.bench", "bench_nav"),
    "swarm navigation": _suite("hil.learn.swarm.bench", "bench_swarm_nav"),
    "peer link": _suite("hil.peer_link_bench", "bench_peer_link"),
    "live view": _suite("hil.live_bench", "bench_live_view"),
    "companion cpu": _suite("hil.companion_bench", "bench_companion_cpu"),
    "allocation": _suite("hil.allocation_bench", "bench_allocation"),
    "map": _suite("hil.map_bench", "bench_map"),
}


def _sections(text: str) -> dict[str, str]:
    """The `## suite` sections of an existing BENCHMARKS.md, by suite name, each with its own lines."""
    out: dict[str, str] = {}
    name = ""
    for line in text.splitlines(keepends=True):
        if line.startswith("## "):
            name = line[3:].strip()
            out[name] = ""
        if name:
            out[name] += line
    return out


def render(results: dict[str, list[Row]], previous: str = "") -> str:
    """BENCHMARKS.md: the suites just run, and the sections of the suites not run kept from `previous`
    (each section says when and where it was measured)."""
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    where = f"{platform.node() or 'this machine'}: {platform.machine()}, {os.cpu_count()} cores, "
    where += f"Python {platform.python_version()}"
    kept = _sections(previous)
    lines = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`python -m hil.benchmarks`; `--only SUITE` re-measures one suite and keeps",
        "the others' sections); numbers vary +-30% between runs on a shared machine.",
        "",
    ]
    for suite in SUITES:
        if suite in results:
            lines += [
                f"## {suite}",
                "",
                f"Measured {now} on {where}.",
                "",
                "| what | measured | compared with (same run) | aim |",
                "|---|---|---|---|",
            ]
            lines += [f"| {r.what} | {r.measured} | {r.compared_with} | {r.aim} |" for r in results[suite]]
            lines.append("")
        elif suite in kept:
            lines.append(kept[suite].rstrip("\n") + "\n")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.benchmarks", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="shorter runs, one repeat")
    ap.add_argument("--out", type=Path, default=Path("BENCHMARKS.md"))
    ap.add_argument("--only", choices=sorted(SUITES), action="append", help="run only these suites")
    args = ap.parse_args(argv)
    results = {}
    for name in args.only or SUITES:
        rows = SUITES[name](args.quick)
        for r in rows:
            print(f"{r.what}: {r.measured}  [vs {r.compared_with}]  aim {r.aim}")
        results[name] = rows
    previous = args.out.read_text() if args.out.is_file() else ""
    args.out.write_text(render(results, previous))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
