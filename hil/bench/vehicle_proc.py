"""The process-mode virtual autopilot: one vehicle on real UDP ports, faults on its clock, truth to a file.

    python -m hil.bench.vehicle_proc --spec RUN_DIR/spec.json --out RUN_DIR/vehicle.json

It serves the vehicle like `hil autopilot` (PX4 port layout shifted by the spec's port offset, paced by
`RealtimeServer` at the scenario's speed-up), injects the scenario's faults on the truth-based schedule
(link faults through a UDP relay between the edge and the vehicle), and writes the vehicle side of the
run trace plus a (sim time, CLOCK_MONOTONIC) map, so the parent can align the edge's flight log with the
truth. It tells the parent what happens on stdout, one line each: READY, EDGE_KILL <sim s>, DONE.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import socket
import sys
import time
import tomllib
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any, Final

from hil.bench.faults import FAULT_KINDS, FaultSchedule, LinkShaper, apply_sensor_fault
from hil.bench.runconfig import RunSpec, run_vision, run_world
from hil.bench.scenario import parse_scenario
from hil.bench.trace import RunTrace, VehicleTracer
from hil.lockstep import LockstepWorld
from hil.realtime import PortLayout, RealtimeServer
from hil.sim.vehicle import VehicleConfig

MAX_DATAGRAM: Final = 65535


def ports(offset: int) -> dict[str, int]:
    """The ports of one process-mode run (sysid 1): PX4's layout shifted, plus the relay's."""
    return {
        "vehicle_api": 14580 + offset,  # the vehicle's bound API port
        "edge": 14540 + offset,  # where the edge daemon listens (udpin)
        "gcs_bind": 18570 + offset,
        "gcs_remote": 14550 + offset,
        "relay": 14560 + offset,  # the fault relay, when the scenario has link faults
        "camera": 18600 + offset,  # the vision variant's MJPEG stream (TCP)
    }


class UdpRelay:
    """Forwards datagrams between the vehicle's API port and the edge through a LinkShaper."""

    def __init__(
        self, port: int, vehicle: tuple[str, int], edge: tuple[str, int], shaper: LinkShaper
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.vehicle = vehicle
        self.edge = edge
        self.shaper = shaper

    def poll(self, t_s: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue  # ICMP port unreachable from an earlier send: the peer is not up yet
            direction = "down" if addr[1] == self.vehicle[1] else "up"
            passed = self.shaper.offer(direction, data, t_s)
            if passed is not None:
                self._send(direction, passed)
        for direction in ("up", "down"):
            for data in self.shaper.release(direction, t_s):
                self._send(direction, data)

    def _send(self, direction: str, data: bytes) -> None:
        # Nobody listening yet: UDP semantics, the datagram is gone.
        with contextlib.suppress(OSError):
            self.sock.sendto(data, self.edge if direction == "down" else self.vehicle)

    def close(self) -> None:
        self.sock.close()


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def spec_from_json(d: dict[str, Any]) -> RunSpec:
    kwargs = {f.name: d[f.name] for f in fields(RunSpec)}
    kwargs["start_ned_m"] = tuple(kwargs["start_ned_m"])
    kwargs["target_ne_m"] = tuple(kwargs["target_ne_m"])
    return RunSpec(**kwargs)


def serve(spec: RunSpec, out: Path) -> int:
    scenario = parse_scenario(tomllib.loads(spec.scenario_text), Path(spec.scenario_path), spec.scenario_text)
    p = ports(spec.port_offset)
    bench = LockstepWorld(
        run_world(scenario, spec),
        [
            VehicleConfig(
                sysid=1, start_ned_m=spec.start_ned_m, sensor_profile=scenario.sensor_profile, seed=spec.seed
            )
        ],
    )
    vehicle = bench.vehicle(1)
    schedule = FaultSchedule(scenario.faults, spec.target_ne_m, scenario.climb_alt_m)
    link_faults = any(FAULT_KINDS[f.kind].link for f in scenario.faults)
    api_remote = p["relay"] if link_faults else p["edge"]
    layout = PortLayout(p["vehicle_api"], api_remote, p["gcs_bind"], p["gcs_remote"])
    # PortLayout's remote is per sysid from a base: sysid 1 sends to the base itself.
    server = RealtimeServer(bench, speedup=scenario.speedup, layout=layout)
    relay = (
        UdpRelay(
            p["relay"],
            ("127.0.0.1", p["vehicle_api"]),
            ("127.0.0.1", p["edge"]),
            LinkShaper(schedule, spec.seed),
        )
        if link_faults
        else None
    )
    trace = RunTrace(
        run_id=spec.run_id,
        variant=spec.variant,
        seed=spec.seed,
        mode="process",
        start_ned_m=spec.start_ned_m,
        target_ne_m=spec.target_ne_m,
        climb_alt_m=scenario.climb_alt_m,
        map_seed=spec.map_seed,
    )
    tracer = VehicleTracer(trace, scenario.record_every_s)
    clock: list[tuple[float, int]] = []
    state = {"over": False, "next_clock_s": 0.0}

    def on_step(world: LockstepWorld) -> None:
        truth = vehicle.truth
        t = truth.t_s
        if t + 1e-9 >= state["next_clock_s"]:
            clock.append((t, time.monotonic_ns()))
            state["next_clock_s"] += scenario.record_every_s
        for _, fault, what in schedule.step(truth):
            if what != "start":
                continue
            if fault.kind == "edge_kill":
                trace.kill_t_s = t
                _say(f"EDGE_KILL {t:.6f}")
            elif not FAULT_KINDS[fault.kind].link:
                apply_sensor_fault(vehicle, fault, t)
        if relay is not None:
            relay.poll(t)
        ap = vehicle.autopilot
        over = tracer.step(t, truth.pos_ned_m, truth.vel_ned_mps, truth.on_ground, ap.armed, ap.mode.name)
        state["over"] = over or vehicle.crash is not None

    cameras = None
    vision = run_vision(scenario, spec)
    if vision is not None:
        from hil.bench.mjpeg import VehicleCameraStreams
        from hil.bench.vision import bench_camera

        # Rendered on its own thread at rate_hz of sim time: the edge reads it as an IP camera.
        cameras = VehicleCameraStreams(bench, bench_camera(vision), vision.rate_hz, base_port=p["camera"])
        cameras.start(scenario.speedup)
    _say("READY")
    try:
        server.run(duration_s=scenario.max_sim_s, should_stop=lambda: bool(state["over"]), on_step=on_step)
    finally:
        server.close()
        if relay is not None:
            relay.close()
        if cameras is not None:
            cameras.close()
            trace.notes.append(f"camera: {cameras.frames} frames, {cameras.render_errors} render errors")
    trace.faults = [(e.t_s, e.kind, e.what, e.pos_ned_m) for e in schedule.events]
    if vehicle.crash is not None:
        trace.crash = f"{vehicle.crash.reason} at t={vehicle.crash.t_s:.2f} s"
    truth = vehicle.truth
    tracer.finish(truth.on_ground, vehicle.autopilot.armed, truth.pos_ned_m)
    if bench.t_s >= scenario.max_sim_s:
        trace.notes.append(f"stopped at max_sim_s {scenario.max_sim_s} s")
    trace.notes.append(f"worst lag behind real time {server.max_lag_s:.3f} s")
    clock.append((truth.t_s, time.monotonic_ns()))
    doc = {"trace": trace.to_json(), "clock": clock}
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc), encoding="utf-8")
    tmp.replace(out)
    _say("DONE")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.bench.vehicle_proc", description=__doc__)
    parser.add_argument("--spec", type=Path, required=True, help="the run's spec.json")
    parser.add_argument(
        "--out", type=Path, required=True, help="where to write the vehicle side of the trace"
    )
    args = parser.parse_args(argv)
    spec = spec_from_json(json.loads(args.spec.read_text(encoding="utf-8")))
    return serve(spec, args.out)


if __name__ == "__main__":
    sys.exit(main())
