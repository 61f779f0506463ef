"""One bench run in process mode: the virtual autopilots and one `edge run` per vehicle, on real UDP ports.

The vehicle process (`hil.bench.vehicle_proc`) serves every vehicle of the plan in real time (or the
scenario's speed-up) on `hil autopilot --count N`'s port layout shifted to the run's block, injects the
faults and writes the truth; each vehicle's edge daemon is the real `edge run --config` with a config
written for it (its sysid, its ports, the same core parameters as in lockstep and, with several vehicles,
a `[swarm]` section: the daemons exchange their states over zenoh on loopback), writing its own MCAP
flight log and tlog into the vehicle's folder. An `edge_kill` fault is a SIGKILL sent by this process to that
vehicle's daemon when the vehicle process reports it. Afterwards each edge's flight log is read back and
aligned with the truth through the shared CLOCK_MONOTONIC, giving the same `RunTrace`s the lockstep
driver builds.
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
from collections.abc import Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Final

import tomli_w

from edge.core.estimation import GeodeticOrigin, fix_to_ne
from hil.bench.lockstep_run import FlownRun, read_back
from hil.bench.peers import swarm_key, swarm_table
from hil.bench.plan import RunPlan, VehiclePlan, encode, mission_table, plan_toml, vehicle_ports
from hil.bench.runconfig import with_port_offset
from hil.bench.swarm import SeparationSummary
from hil.bench.trace import LocalizationSample, RunTrace
from hil.bench.vision import perception_table
from hil.errors import HilError
from hil.replay.flight import ReplayError, read_bag

if TYPE_CHECKING:
    from hil.bench.live import ProcessLive

NS: Final = 1_000_000_000
READY_TIMEOUT_S: Final = 60.0
EDGE_STOP_TIMEOUT_S: Final = 20.0
PORT_BLOCK: Final = 97  # between runs' port blocks: more than the 50 ports ten vehicles span


class ProcessRunError(HilError):
    """A process-mode run could not be carried out (a process did not start, a log is missing)."""


def _ports_free(plan: RunPlan, offset: int) -> bool:
    socks = []
    try:
        for v in plan.vehicles:
            ports = vehicle_ports(offset, v.sysid)
            for f in fields(ports):
                if f.name == "gcs_remote" and v.sysid > 1:
                    continue  # shared
                tcp = f.name in ("camera", "peer")
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", getattr(ports, f.name)))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def assign_ports(plans: Sequence[RunPlan]) -> list[RunPlan]:
    """A free port block per run. Offsets start away from the integration tests' range (1000..9000),
    spread by the process id so two benches started together rarely probe the same blocks."""
    out = []
    offset = 9500 + (os.getpid() % 40) * PORT_BLOCK * 8
    for plan in plans:
        while not _ports_free(plan, offset):
            offset += PORT_BLOCK
            if offset > 46000:
                raise ProcessRunError("no free UDP port block for a process-mode run")
        out.append(with_port_offset(plan, offset))
        offset += PORT_BLOCK
    return out


def edge_config_text(
    plan: RunPlan,
    v: VehiclePlan,
    log_dir: Path,
    key_file: Path | None = None,
    live: dict[str, object] | None = None,
    extra: Mapping[str, Mapping[str, object]] | None = None,
) -> str:
    """The `edge run` config of one vehicle: its sysid and ports, the core parameters lockstep flies and,
    with several vehicles, its `[swarm]` section (the key in `key_file`) and its peer tracker's
    parameters; `live`: its `[live]` section; `extra`: further sections (the companion benchmark's
    `[mapping]`), or keys added to its `[perception]` (the benchmark's `cpu_budget`)."""
    cfg = v.core
    perception = {} if v.camera is None else {"perception": perception_table(v.camera, camera_url(v))}
    swarm = {} if key_file is None else {"swarm": swarm_table(plan, v, key_file)}
    return tomli_w.dumps(
        {
            "link": {
                "url": f"udpin://127.0.0.1:{v.ports.edge}",
                "target_sysid": v.sysid,
                "companion_sysid": v.sysid,
                "link_timeout_s": cfg.link_timeout_s,
            },
            "origin": {
                "lat_deg": cfg.origin.lat_deg,
                "lon_deg": cfg.origin.lon_deg,
                "alt_msl_m": cfg.origin.alt_msl_m,
                "ground_alt_msl_m": cfg.ground_alt_msl_m,
            },
            "mission": mission_table(v.mission),
            "safety": {**encode(cfg.safety), "on_sigterm": "LOITER", "handover_timeout_s": 5.0},
            "estimation": {
                "position_source": cfg.position_source,
                "altitude": encode(cfg.altitude),
                "horizontal": encode(cfg.horizontal),
                **({} if key_file is None else {"peers": encode(cfg.peers)}),
            },
            "log": {"directory": str(log_dir), "flush_interval_s": 1.0},
            "service": {"tick_hz": plan.tick_hz},
            **perception,
            **swarm,
            **({} if live is None else {"live": live}),
            **{k: {**perception.get(k, {}), **section} for k, section in (extra or {}).items()},
        }
    )


def camera_url(v: VehiclePlan) -> str:
    """Where the vehicle process serves this vehicle's camera (the vision variant)."""
    return f"http://127.0.0.1:{v.ports.camera}/stream.mjpg"


class _Watcher(threading.Thread):
    """Reads the vehicle process's stdout; SIGKILLs a vehicle's edge when it says so."""

    def __init__(self, vehicle: subprocess.Popen[bytes], edges: dict[int, subprocess.Popen[bytes]]) -> None:
        super().__init__(name="vehicle-watcher", daemon=True)
        self.vehicle = vehicle
        self.edges = edges
        self.ready = threading.Event()
        self.kill_mono_s: dict[int, float] = {}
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
                sysid = int(line.split()[1])
                edge = self.edges.get(sysid)
                if edge is not None and edge.poll() is None:
                    edge.send_signal(signal.SIGKILL)
                self.kill_mono_s[sysid] = time.monotonic_ns() / NS
        self.ready.set()  # EOF: whoever waits for READY must not wait for ever


def fly_process(
    plan: RunPlan,
    live: ProcessLive | None = None,
    edge_extra: Mapping[str, Mapping[str, object]] | None = None,
) -> FlownRun:
    """Fly one run as processes; `live`: each daemon serves its own live view (hil.bench.live);
    `edge_extra`: sections added to every daemon's config (`edge_config_text`'s `extra`)."""
    if any(f.kind == "peer_forgery" for f in plan.faults):
        raise ProcessRunError(f"{plan.run_id}: the peer_forgery fault is flown in lockstep only")
    wall0 = time.perf_counter()
    run_dir = Path(plan.out_dir)
    run_dir.mkdir(parents=True)
    (run_dir / "run.toml").write_text(plan_toml(plan), encoding="utf-8")
    env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
    key_file = None
    if len(plan.vehicles) > 1:
        key_file = (run_dir / "swarm.key").resolve()  # absolute: a config resolves its paths from its folder
        key_file.write_text(swarm_key(plan).hex() + "\n", encoding="utf-8")
    for i, v in enumerate(plan.vehicles):
        folder = plan.vehicle_dir(v)
        folder.mkdir(parents=True, exist_ok=True)
        table = live.daemon_table(i, v.sysid) if live is not None else None
        text = edge_config_text(plan, v, (folder / "edge").resolve(), key_file, table, edge_extra)
        (folder / "edge.toml").write_text(text, encoding="utf-8")
    vehicle_json = run_dir / "vehicle.json"
    edges: dict[int, subprocess.Popen[bytes]] = {}
    edge_logs = []
    with (run_dir / "vehicle.log").open("wb") as vlog:
        vehicle = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "hil.bench.vehicle_proc",
                "--plan",
                str(run_dir / "run.toml"),
                "--out",
                str(vehicle_json),
            ],
            stdout=subprocess.PIPE,
            stderr=vlog,
            env=env,
        )
        watcher = _Watcher(vehicle, edges)
        watcher.start()
        try:
            if not watcher.ready.wait(READY_TIMEOUT_S) or vehicle.poll() is not None:
                raise ProcessRunError(
                    f"{plan.run_id}: the vehicle process did not start (see {run_dir}/vehicle.log)"
                )
            for v in plan.vehicles:
                folder = plan.vehicle_dir(v)
                elog = (folder / "edge.log").open("wb")
                edge_logs.append(elog)
                edges[v.sysid] = subprocess.Popen(
                    [sys.executable, "-m", "edge.cli", "run", "--config", str(folder / "edge.toml")],
                    stdout=elog,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
            limit = plan.max_sim_s / plan.speedup + 60.0
            try:
                vehicle.wait(timeout=limit)
            except subprocess.TimeoutExpired:
                raise ProcessRunError(f"{plan.run_id}: the vehicle process ran past {limit:.0f} s") from None
        finally:
            for edge in edges.values():
                if edge.poll() is None:
                    edge.send_signal(signal.SIGTERM)
            for edge in edges.values():
                _stop(edge, signal.SIGTERM)
            _stop(vehicle, signal.SIGTERM)
            watcher.join(timeout=5.0)
            for elog in edge_logs:
                elog.close()
    if not vehicle_json.is_file():
        raise ProcessRunError(
            f"{plan.run_id}: the vehicle process wrote no {vehicle_json.name} (exit {vehicle.returncode})"
        )
    doc = json.loads(vehicle_json.read_text(encoding="utf-8"))
    traces = [RunTrace.from_json(t) for t in doc["traces"]]
    clock = [(float(t), int(m)) for t, m in doc["clock"]]
    for v, trace in zip(plan.vehicles, traces, strict=True):
        bag = _find_bag(plan.vehicle_dir(v) / "edge")
        _merge_edge_log(plan, v, trace, bag, clock)
        kill = watcher.kill_mono_s.get(v.sysid)
        if trace.kill_t_s is not None and kill is not None:
            trace.log_readback = read_back(bag, kill)
        trace.notes.append(f"edge exit code {edges[v.sysid].returncode}")
    wall = time.perf_counter() - wall0
    for trace in traces:
        trace.wall_s = wall
    sep = doc.get("separation")
    return FlownRun(traces, SeparationSummary.from_json(sep) if sep is not None else None)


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
    plan: RunPlan, v: VehiclePlan, trace: RunTrace, bag: Path, pairs: Sequence[tuple[float, int]]
) -> None:
    """Fill the trace's estimate columns, phases and localization samples from the edge's flight log
    (read as replay reads it: `hil.replay.flight.read_bag`)."""
    cmap = _ClockMap(pairs)
    origin: GeodeticOrigin = v.core.origin
    ground = v.core.ground_alt_msl_m
    try:
        rec = read_bag(bag)
    except ReplayError as exc:
        trace.notes.append(f"edge flight log unreadable: {exc}")
        return
    alt = [(a.t_ns / NS, a.height_m) for a in rec.altitude]
    hor = [(h.t_ns / NS, h.pos_ne_m) for h in rec.horizontal]
    fixes = [
        (f.t_ns / NS, fix_to_ne(f, origin), f.alt_msl_m - ground)
        for f in rec.fixes
        if f.fix_type >= 3 and math.isfinite(f.lat_deg)
    ]
    trace.setpoints_sent += len(rec.setpoints)
    for change in rec.phases:
        ts = cmap.to_sim(change.t_ns / NS)
        trace.phases.append((ts, change.phase))
        trace.mission_phase = change.phase
        if change.phase == "failed":
            trace.mission_failure = change.detail
        if change.phase.startswith("safety_land") and change.detail:
            trace.safety.append((ts, change.detail))
    trace.notes.append(f"edge flight log {bag.name}: recovered={rec.recovered}")
    if trace.mission_phase.startswith("safety_land"):
        trace.mission_failure = trace.mission_failure or trace.mission_phase
    if rec.link_stats:  # the daemon's last once-a-second sample of its peer link's counters
        link = rec.link_stats[-1]
        trace.peer_link = {
            "messages_sent": link.messages_sent,
            "bytes_sent": link.bytes_sent,
            "messages_received": link.messages_received,
            "bytes_received": link.bytes_received,
            "drops": {k: v for k, v in link.drops if v},
        }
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
    _localization(plan.sample_every_s, trace, cmap, alt, hor, fixes)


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
    sample_every_s: float,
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
        next_s = t + sample_every_s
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
