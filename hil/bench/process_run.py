"""One bench run in process mode: the virtual autopilot and `edge run` as two processes on real UDP ports.

The vehicle process (`hil.bench.vehicle_proc`) serves the vehicle in real time (or the scenario's
speed-up), injects the faults and writes the truth; the edge daemon is the real `edge run --config` with
a config generated for the run, writing its own MCAP flight log and tlog into the run directory. An
`edge_kill` fault is a SIGKILL sent by this process when the vehicle process reports it. Afterwards the
edge's flight log is read back and aligned with the truth through the shared CLOCK_MONOTONIC, giving the
same `RunTrace` the lockstep driver builds.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Final

from edge.core.estimation import GeodeticOrigin, fix_to_ne
from edge.core.types import AltitudeEstimate, GpsFix, HorizontalEstimate, Setpoint
from edge.service.bagcodec import MissionStateChange
from edge.service.flightlog import FlightLogError, open_flight_log
from hil.bench.lockstep_run import read_back
from hil.bench.runconfig import RunSpec, core_config, dump_toml, mission_table, run_config_text, run_vision
from hil.bench.scenario import Scenario
from hil.bench.trace import LocalizationSample, RunTrace
from hil.bench.vehicle_proc import ports
from hil.bench.vision import perception_table
from hil.errors import HilError

NS: Final = 1_000_000_000
READY_TIMEOUT_S: Final = 60.0
EDGE_STOP_TIMEOUT_S: Final = 20.0


class ProcessRunError(HilError):
    """A process-mode run could not be carried out (a process did not start, a log is missing)."""


def _ports_free(offset: int) -> bool:
    socks = []
    try:
        for port in ports(offset).values():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def assign_ports(specs: Sequence[RunSpec]) -> list[RunSpec]:
    """A free port block per run. Offsets start away from the integration tests' range (1000..9000),
    spread by the process id so two benches started together rarely probe the same blocks."""
    out = []
    offset = 9500 + (os.getpid() % 40) * 97 * 8
    for spec in specs:
        while not _ports_free(offset):
            offset += 97
            if offset > 46000:
                raise ProcessRunError("no free UDP port block for a process-mode run")
        out.append(replace(spec, port_offset=offset))
        offset += 97
    return out


def edge_config_text(scenario: Scenario, spec: RunSpec, log_dir: Path) -> str:
    """The `edge run` config for this run: the same core parameters as the lockstep run uses."""
    cfg = core_config(scenario, spec)
    p = ports(spec.port_offset)
    mission = mission_table(scenario, spec)
    vision = run_vision(scenario, spec)
    perception = {} if vision is None else {"perception": perception_table(vision, camera_url(spec))}
    return dump_toml(
        {
            "link": {
                "url": f"udpin://127.0.0.1:{p['edge']}",
                "target_sysid": 1,
                "companion_sysid": 1,
                "link_timeout_s": cfg.link_timeout_s,
            },
            "origin": {
                "lat_deg": cfg.origin.lat_deg,
                "lon_deg": cfg.origin.lon_deg,
                "alt_msl_m": cfg.origin.alt_msl_m,
                "ground_alt_msl_m": cfg.ground_alt_msl_m,
            },
            "mission": mission,
            "safety": {**asdict(cfg.safety), "on_sigterm": "LOITER", "handover_timeout_s": 5.0},
            "estimation": {"position_source": cfg.position_source},
            "estimation.altitude": asdict(cfg.altitude),
            "estimation.horizontal": asdict(cfg.horizontal),
            "log": {"directory": str(log_dir), "flush_interval_s": 1.0},
            "service": {"tick_hz": scenario.tick_hz},
            **perception,
        }
    )


def camera_url(spec: RunSpec) -> str:
    """Where the vehicle process serves the vision variant's camera."""
    return f"http://127.0.0.1:{ports(spec.port_offset)['camera']}/stream.mjpg"


class _Watcher(threading.Thread):
    """Reads the vehicle process's stdout; SIGKILLs the edge when it says so."""

    def __init__(self, vehicle: subprocess.Popen[bytes], edge_ref: dict[str, Any]) -> None:
        super().__init__(name="vehicle-watcher", daemon=True)
        self.vehicle = vehicle
        self.edge_ref = edge_ref
        self.ready = threading.Event()
        self.kill_mono_s: float | None = None
        self.lines: list[str] = []

    def run(self) -> None:
        out = self.vehicle.stdout
        if out is None:
            return
        for raw in out:
            line = raw.decode(errors="replace").strip()
            self.lines.append(line)
            if line == "READY":
                self.ready.set()
            elif line.startswith("EDGE_KILL"):
                edge = self.edge_ref.get("proc")
                if edge is not None and edge.poll() is None:
                    edge.send_signal(signal.SIGKILL)
                self.kill_mono_s = time.monotonic_ns() / NS
        self.ready.set()  # EOF: whoever waits for READY must not wait for ever


def fly_process(scenario: Scenario, spec: RunSpec) -> RunTrace:
    wall0 = time.perf_counter()
    run_dir = Path(spec.out_dir)
    run_dir.mkdir(parents=True)
    (run_dir / "run.toml").write_text(run_config_text(scenario, spec), encoding="utf-8")
    (run_dir / "spec.json").write_text(json.dumps(asdict(spec)), encoding="utf-8")
    edge_dir = run_dir / "edge"
    edge_toml = run_dir / "edge.toml"
    edge_toml.write_text(edge_config_text(scenario, spec, edge_dir), encoding="utf-8")
    env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
    vehicle_json = run_dir / "vehicle.json"
    with (run_dir / "vehicle.log").open("wb") as vlog, (run_dir / "edge.log").open("wb") as elog:
        vehicle = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hil.bench.vehicle_proc",
                "--spec",
                str(run_dir / "spec.json"),
                "--out",
                str(vehicle_json),
            ],
            stdout=subprocess.PIPE,
            stderr=vlog,
            env=env,
        )
        edge_ref: dict[str, Any] = {}
        watcher = _Watcher(vehicle, edge_ref)
        watcher.start()
        try:
            if not watcher.ready.wait(READY_TIMEOUT_S) or vehicle.poll() is not None:
                raise ProcessRunError(
                    f"{spec.run_id}: the vehicle process did not start (see {run_dir}/vehicle.log)"
                )
            edge_ref["proc"] = subprocess.Popen(
                [sys.executable, "-m", "edge.cli", "run", "--config", str(edge_toml)],
                stdout=elog,
                stderr=subprocess.STDOUT,
                env=env,
            )
            limit = scenario.max_sim_s / scenario.speedup + 60.0
            try:
                vehicle.wait(timeout=limit)
            except subprocess.TimeoutExpired:
                raise ProcessRunError(f"{spec.run_id}: the vehicle process ran past {limit:.0f} s") from None
        finally:
            _stop(edge_ref.get("proc"), signal.SIGTERM)
            _stop(vehicle, signal.SIGTERM)
            watcher.join(timeout=5.0)
    if not vehicle_json.is_file():
        raise ProcessRunError(
            f"{spec.run_id}: the vehicle process wrote no {vehicle_json.name} (exit {vehicle.returncode})"
        )
    doc = json.loads(vehicle_json.read_text(encoding="utf-8"))
    trace = RunTrace.from_json(doc["trace"])
    clock = [(float(t), int(m)) for t, m in doc["clock"]]
    bag = _find_bag(edge_dir)
    _merge_edge_log(scenario, spec, trace, bag, clock)
    if trace.kill_t_s is not None and watcher.kill_mono_s is not None:
        trace.log_readback = read_back(bag, watcher.kill_mono_s)
    edge = edge_ref.get("proc")
    if edge is not None:
        trace.notes.append(f"edge exit code {edge.returncode}")
    trace.wall_s = time.perf_counter() - wall0
    return trace


def _stop(proc: subprocess.Popen[bytes] | None, sig: int) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=EDGE_STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _find_bag(edge_dir: Path) -> Path:
    bags = sorted(p for p in edge_dir.iterdir() if p.is_dir()) if edge_dir.is_dir() else []
    if not bags:
        raise ProcessRunError(
            f"the edge daemon wrote no flight log under {edge_dir} (see edge.log beside it)"
        )
    return bags[-1]


class _ClockMap:
    """CLOCK_MONOTONIC seconds <-> sim seconds, piecewise linear through the vehicle's samples."""

    def __init__(self, pairs: Sequence[tuple[float, int]]) -> None:
        self.sim = [t for t, _ in pairs]
        self.mono = [m / NS for _, m in pairs]

    def to_sim(self, mono_s: float) -> float:
        i = bisect.bisect_left(self.mono, mono_s)
        i = min(max(i, 1), len(self.mono) - 1)
        m0, m1, s0, s1 = self.mono[i - 1], self.mono[i], self.sim[i - 1], self.sim[i]
        return s0 + (mono_s - m0) * (s1 - s0) / (m1 - m0) if m1 > m0 else s0

    def to_mono(self, sim_s: float) -> float:
        i = bisect.bisect_left(self.sim, sim_s)
        i = min(max(i, 1), len(self.sim) - 1)
        m0, m1, s0, s1 = self.mono[i - 1], self.mono[i], self.sim[i - 1], self.sim[i]
        return m0 + (sim_s - s0) * (m1 - m0) / (s1 - s0) if s1 > s0 else m0


def _merge_edge_log(
    scenario: Scenario, spec: RunSpec, trace: RunTrace, bag: Path, pairs: Sequence[tuple[float, int]]
) -> None:
    """Fill the trace's estimate columns, phases and localization samples from the edge's flight log."""
    cmap = _ClockMap(pairs)
    origin: GeodeticOrigin = core_config(scenario, spec).origin
    ground = core_config(scenario, spec).ground_alt_msl_m
    alt: list[tuple[float, float]] = []
    hor: list[tuple[float, tuple[float, float]]] = []
    fixes: list[tuple[float, tuple[float, float], float]] = []
    try:
        with open_flight_log(bag) as flight:
            for rec in flight.records():
                t = rec.t_ns / NS
                if isinstance(rec, AltitudeEstimate):
                    alt.append((t, rec.height_m))
                elif isinstance(rec, HorizontalEstimate):
                    hor.append((t, rec.pos_ne_m))
                elif isinstance(rec, GpsFix) and rec.fix_type >= 3 and math.isfinite(rec.lat_deg):
                    fixes.append((t, fix_to_ne(rec, origin), rec.alt_msl_m - ground))
                elif isinstance(rec, Setpoint):
                    trace.setpoints_sent += 1
                elif isinstance(rec, MissionStateChange):
                    ts = cmap.to_sim(t)
                    trace.phases.append((ts, rec.phase))
                    trace.mission_phase = rec.phase
                    if rec.phase == "failed":
                        trace.mission_failure = rec.detail
                    if rec.phase.startswith("safety_land") and rec.detail:
                        trace.safety.append((ts, rec.detail))
            trace.notes.append(f"edge flight log {bag.name}: recovered={flight.recovered}")
    except FlightLogError as exc:
        trace.notes.append(f"edge flight log unreadable: {exc}")
        return
    if trace.mission_phase.startswith("safety_land"):
        trace.mission_failure = trace.mission_failure or trace.mission_phase
    alt_t = [t for t, _ in alt]
    hor_t = [t for t, _ in hor]
    fix_t = [t for t, _, _ in fixes]

    def latest(ts: list[float], mono: float) -> int:
        return bisect.bisect_right(ts, mono) - 1

    for s in trace.samples:
        m = cmap.to_mono(s.t_s)
        i, j, k = latest(alt_t, m), latest(hor_t, m), latest(fix_t, m)
        if i >= 0:
            s.fused_h_m = alt[i][1]
        if j >= 0:
            s.fused_ne_m = hor[j][1]
        if k >= 0:
            s.raw_ne_m, s.raw_h_m = fixes[k][1], fixes[k][2]
    _localization(scenario, trace, cmap, alt, hor, fixes)


def _truth_at(trace: RunTrace, t_s: float) -> tuple[float, float, float]:
    ts = [s.t_s for s in trace.samples]
    i = min(max(bisect.bisect_left(ts, t_s), 1), len(ts) - 1)
    a, b = trace.samples[i - 1], trace.samples[i]
    w = (t_s - a.t_s) / (b.t_s - a.t_s) if b.t_s > a.t_s else 0.0
    return (
        a.truth_ned_m[0] + w * (b.truth_ned_m[0] - a.truth_ned_m[0]),
        a.truth_ned_m[1] + w * (b.truth_ned_m[1] - a.truth_ned_m[1]),
        a.truth_ned_m[2] + w * (b.truth_ned_m[2] - a.truth_ned_m[2]),
    )


def _localization(
    scenario: Scenario,
    trace: RunTrace,
    cmap: _ClockMap,
    alt: list[tuple[float, float]],
    hor: list[tuple[float, tuple[float, float]]],
    fixes: list[tuple[float, tuple[float, float], float]],
) -> None:
    """Estimate minus truth during the settle phase, once every sample_every_s, as the lockstep driver."""
    spans = []
    for i, (t, phase) in enumerate(trace.phases):
        if phase == "settle":
            end = trace.phases[i + 1][0] if i + 1 < len(trace.phases) else math.inf
            spans.append((t, end))
    if not spans or len(trace.samples) < 2:
        return
    fix_t = [cmap.to_sim(t) for t, _, _ in fixes]
    next_s = -math.inf
    for (t_mono, h), (_, ne) in zip(alt, hor, strict=False):
        t = cmap.to_sim(t_mono)
        if t < next_s or not any(a <= t < b for a, b in spans):
            continue
        next_s = t + scenario.sample_every_s
        truth = _truth_at(trace, t)
        k = bisect.bisect_right(fix_t, t) - 1
        (rn, re), rh = (fixes[k][1], fixes[k][2]) if k >= 0 else ((math.nan, math.nan), math.nan)
        trace.localization.append(
            LocalizationSample(
                t,
                (ne[0] - truth[0], ne[1] - truth[1], h + truth[2]),
                (rn - truth[0], re - truth[1], rh + truth[2]),
            )
        )
