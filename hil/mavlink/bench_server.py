"""What the MAVLink server costs per physics step and per simulated second (run as a module).

Budget it is compared with: 8 vehicles at 5x real time on one core leave 1 / (8 * 5 * 250) s = 100 us of wall
time per vehicle-step for physics, sensors, autopilot and server together. Measured in the same run:

- an idle `tick` (nothing due) next to a bare Python method call;
- one simulated second of the server's work on a real vehicle's samples and status (every `publish` and
  `tick` of the second replayed into a fresh server on that vehicle's autopilot), with the default stream
  rates of the bench parameters;
- a whole vehicle step (physics, sensors, autopilot, server) for scale.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.mavlink.server import MavlinkServer
from hil.sim.vehicle import VehicleConfig, VirtualVehicle
from hil.sim.world import load_world

WORLD = Path(__file__).resolve().parents[1] / "worlds" / "empty.toml"
BUDGET_US_PER_VEHICLE_STEP = 1e6 / (8 * 5 * 250)


class _Nothing:
    def tick(self, t_s: float) -> None:
        return None


def _per_call_ns(fn: Callable[[float], None], arg: float, n: int) -> float:
    t0 = time.perf_counter_ns()
    for _ in range(n):
        fn(arg)
    return (time.perf_counter_ns() - t0) / n


def _record(vehicle: VirtualVehicle, seconds: float) -> list[tuple[float, list[Any]]]:
    """Run the vehicle and keep, per step, the samples it published and the tick time."""
    steps: list[tuple[float, list[Any]]] = []
    pending: list[Any] = []
    server = vehicle.server
    real_publish, real_tick = server.publish, server.tick

    def publish(sample: Any) -> None:
        pending.append(sample)
        real_publish(sample)

    def tick(t_s: float) -> None:
        steps.append((t_s, list(pending)))
        pending.clear()
        real_tick(t_s)

    server.publish = publish  # type: ignore[method-assign]
    server.tick = tick  # type: ignore[method-assign]
    try:
        vehicle.run_for(seconds)
    finally:
        server.publish, server.tick = real_publish, real_tick  # type: ignore[method-assign]
    return steps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds to replay")
    args = ap.parse_args(argv)

    vehicle = VirtualVehicle(load_world(WORLD), VehicleConfig(sysid=1))
    vehicle.run_for(2.0)  # sensors initialised, home set
    steps = _record(vehicle, args.seconds)

    server = MavlinkServer(vehicle.autopilot, vehicle.params, sysid=1)
    sent = [0, 0]

    def sink(data: bytes) -> None:
        sent[0] += 1
        sent[1] += len(data)

    server.add_channel(sink)
    server.tick(steps[0][0])  # the first tick sends everything once; not part of a steady second
    sent[:] = [0, 0]
    t0 = time.perf_counter()
    for t_s, samples in steps[1:]:
        for s in samples:
            server.publish(s)
        server.tick(t_s)
    replay_s = time.perf_counter() - t0
    sim_s = steps[-1][0] - steps[0][0]
    per_second_us = replay_s / sim_s * 1e6

    # Idle ticks: a time just after the last one, when nothing is due.
    idle_t = steps[-1][0] + 1e-4
    n = 200_000
    idle_ns = _per_call_ns(server.tick, idle_t, n)
    bare_ns = _per_call_ns(_Nothing().tick, idle_t, n)

    t0 = time.perf_counter()
    step_n = 500
    for _ in range(step_n):
        vehicle.step()
    vehicle_step_us = (time.perf_counter() - t0) / step_n * 1e6

    steps_per_s = len(steps) / sim_s
    print(f"idle tick:                {idle_ns:8.0f} ns   (bare method call {bare_ns:.0f} ns, same run)")
    print(
        f"one simulated second:     {per_second_us:8.0f} us   "
        f"({sent[0] / sim_s:.0f} messages, {sent[1] / sim_s / 1000:.1f} kB, {steps_per_s:.0f} ticks)"
    )
    print(
        f"server per vehicle-step:  {per_second_us / steps_per_s:8.1f} us   "
        f"(whole vehicle step {vehicle_step_us:.1f} us; budget {BUDGET_US_PER_VEHICLE_STEP:.0f} us "
        "for 8 vehicles at 5x real time)"
    )


if __name__ == "__main__":
    main()
