"""`hil explore`: fly the exploration strategies side by side in a world and report them against the truth.

    hil explore --world warehouse --seconds 150 --seeds 1,2,3 --out runs/explore/warehouse

Writes metrics.json (every run's samples and end figures), report.md (the definitions, a table per
strategy, the paired ratios of times to 85 %) and the figures: completion over time (the paper's Fig.
3(a)) and free / occupied leaves over time (Fig. 3(b)), with memory against the pool. The flights are the
kinematic closed loop of `hil.bench.exploration` (the daemon's map, frontiers, planner and mission on a
lagged point-mass vehicle), not JSBSim.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from edge.core.missions.exploration import STRATEGIES, ExplorationMissionParams
from edge.mapping.occupancy import MissionBox
from hil.bench.exploration import ExplorationResult, ExplorationSetup, compare_strategies
from hil.errors import ConfigError
from hil.sim.world import World

LEVELS = (0.85, 0.90, 0.95)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("explore", help="fly the exploration strategies side by side and score them")
    p.add_argument("--world", default="warehouse", help="built-in world or a .toml (default warehouse)")
    p.add_argument(
        "--box", default=None, help="mission box n0,e0,d0,n1,e1,d1 (default: the arena, 0..-ceiling)"
    )
    p.add_argument("--start", default="2,2", help="start north,east (default 2,2)")
    p.add_argument("--strategies", default="tour,nearest,lawnmower", help="comma-separated (default all)")
    p.add_argument("--seeds", default="1,2,3", help="comma-separated seeds (default 1,2,3)")
    p.add_argument("--seconds", type=float, default=150.0, help="flight time limit (default 150)")
    p.add_argument("--altitude", type=float, default=3.0, help="flight height, m (default 3)")
    p.add_argument("--speed", type=float, default=2.0, help="cruise speed, m/s (default 2)")
    p.add_argument("--resolution", type=float, default=0.2, help="map resolution, m (default 0.2)")
    p.add_argument("--out", type=Path, required=True, help="a new directory for metrics, report, figures")
    p.set_defaults(func=cmd_explore)


def _floats(text: str, n: int, flag: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"{flag} {text!r}: expected {n} comma-separated numbers") from exc
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{flag} {text!r}: expected {n} comma-separated finite numbers")
    return values


def _ints(text: str, flag: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"{flag} {text!r}: expected comma-separated integers") from exc


def mission_box(world: World, box_arg: str | None) -> MissionBox:
    """`--box n0,e0,d0,n1,e1,d1`, or the world's arena from the ground to its ceiling."""
    if box_arg is None:
        a = world.arena
        return MissionBox((a.n_min_m, a.e_min_m, -a.ceiling_m), (a.n_max_m, a.e_max_m, 0.0))
    b = _floats(box_arg, 6, "--box")
    return MissionBox((b[0], b[1], b[2]), (b[3], b[4], b[5]))


def cmd_explore(args: argparse.Namespace) -> int:
    from hil.cli import load_world_arg

    world = load_world_arg(args.world)
    box = mission_box(world, args.box)
    start = _floats(args.start, 2, "--start")
    strategies = tuple(s.strip() for s in args.strategies.split(","))
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad:
        raise ConfigError(f"--strategies: unknown {bad}; expected some of {STRATEGIES}")
    seeds = _ints(args.seeds, "--seeds")
    if args.out.exists():
        raise ConfigError(f"--out {args.out}: exists; give a new directory")
    setup = ExplorationSetup(
        world=world,
        box=box,
        start_ne_m=(start[0], start[1]),
        mission=ExplorationMissionParams(
            box_min_ne_m=(box.min_ned_m[0], box.min_ned_m[1]),
            box_max_ne_m=(box.max_ned_m[0], box.max_ned_m[1]),
            altitude_m=args.altitude,
            cruise_speed_mps=args.speed,
        ),
        resolution_m=args.resolution,
        max_s=args.seconds,
    )
    results = compare_strategies(setup, strategies, seeds)
    args.out.mkdir(parents=True)
    metrics = exploration_metrics(results, args.seconds)
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (args.out / "report.md").write_text(report_text(metrics, world.name, args) + "\n")
    plot(results, args.out)
    print((args.out / "report.md").read_text())
    return 0


def exploration_metrics(results: dict[str, list[ExplorationResult]], seconds: float) -> dict[str, Any]:
    out: dict[str, Any] = {"seconds": seconds, "strategies": {}, "paired": {}}
    for strategy, runs in results.items():
        rows = []
        for r in runs:
            row = {k: v for k, v in asdict(r).items() if k != "counters"}
            row["counters"] = asdict(r.counters)
            row["time_to"] = {f"{lvl:.2f}": r.time_to(lvl) for lvl in LEVELS}
            row["completion_at_end"] = r.completion[-1] if r.completion else 0.0
            row["map_cpu_fraction"] = r.map_cpu_s / max(r.end_s, 1e-9)
            rows.append(row)
        out["strategies"][strategy] = rows
    if "tour" in results:
        for other, others in results.items():
            if other == "tour":
                continue
            ratios = []
            for a, b in zip(results["tour"], others, strict=True):
                ta, tb = a.time_to(0.85), b.time_to(0.85)
                ratios.append(None if ta is None or tb is None else ta / tb)
            out["paired"][f"tour_over_{other}_t85"] = ratios
    return out


def _fmt(v: object, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def report_text(metrics: dict[str, Any], world: str, args: argparse.Namespace) -> str:
    lines = [
        f"# Exploration: {world}, {args.seconds:g} s, seeds {args.seeds}",
        "",
        "Kinematic closed loop (`hil.bench.exploration`): the daemon's map, frontiers, planner and mission "
        "on a point mass with the bench F450's 0.25 s velocity lag; sensors as the bench's (nine rays, "
        "downward range, depth camera). Not the JSBSim bench.",
        "",
        "Completion C(t) = |known AND explorable| / |explorable| at the map resolution; explorable = free "
        "cells 6-connected to the start inside the mission box, plus the occupied cells next to them.",
        "",
        "| strategy | seed | C at end | t 85 % (s) | t 90 % | t 95 % | path (m) | collisions | end | "
        "free-but-occupied | map CPU (of one core) | memory (MB) / pool |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for strategy, rows in metrics["strategies"].items():
        for r in rows:
            t = r["time_to"]
            lines.append(
                f"| {strategy} | {r['seed']} | {r['completion_at_end']:.3f} | {_fmt(t['0.85'])} | "
                f"{_fmt(t['0.90'])} | {_fmt(t['0.95'])} | {r['path_m']:.0f} | {r['collisions']} | "
                f"{r['end_reason']} | {100 * r['free_but_occupied']:.2f} % | "
                f"{100 * r['map_cpu_fraction']:.1f} % | {r['memory_bytes'][-1] / 1e6:.1f} / "
                f"{r['pool_bytes'] / 1e6:.0f} |"
            )
    for key, ratios in metrics["paired"].items():
        lines.append("")
        lines.append(f"- {key}: " + ", ".join(_fmt(x, ".2f") for x in ratios))
    return "\n".join(lines)


def plot(results: dict[str, list[ExplorationResult]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for strategy, runs in results.items():
        for k, r in enumerate(runs):
            ax.plot(
                r.t_s,
                [100 * c for c in r.completion],
                label=strategy if k == 0 else None,
                color={"tour": "C0", "nearest": "C1", "lawnmower": "C2"}.get(strategy, "C3"),
            )
    ax.axhline(85, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("exploration completion (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "completion.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for strategy, runs in results.items():
        r = runs[0]
        ax.plot(r.t_s, r.free_leaves, label=f"{strategy} free leaves")
        ax.plot(r.t_s, r.occupied_leaves, ls="--", label=f"{strategy} occupied leaves")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("octree leaves")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "leaves.png", dpi=120)
    plt.close(fig)
