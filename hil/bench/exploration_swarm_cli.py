"""`hil explore-swarm`: fly the exploration with 1 and N vehicles on the same seeds and compare them.

    hil explore-swarm --world warehouse --vehicles 1,3 --seeds 1,2,3 --seconds 150 --out runs/explore/swarm

`--stop-at 0.9` ends each flight once the completion reaches 90 % (times to 85 % need no more).

Writes metrics.json (every run's samples and figures), report.md (the definitions, a row a run, the
paired ratios of times to 85 % against one vehicle on the same seed) and completion.png. The flights
are `hil.bench.exploration_swarm`'s kinematic loop (each vehicle's own map, frontiers, planner and
mission; map diffs through the wire codec; the Voronoi frontier split; the CBF separation filter).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from edge.core.missions.exploration import ExplorationMissionParams
from edge.mapping.diffs import refresh_runs
from edge.mapping.occupancy import MapError
from hil.bench.exploration import ExplorationSetup, _Truth
from hil.bench.exploration_cli import _floats, _fmt, _ints, mission_box
from hil.bench.exploration_swarm import SwarmResult, SwarmSetup, fly_swarm
from hil.errors import ConfigError

LEVELS = (0.85, 0.90, 0.95)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("explore-swarm", help="fly the exploration with 1 and N vehicles and compare")
    p.add_argument("--world", default="warehouse", help="built-in world or a .toml (default warehouse)")
    p.add_argument("--box", default=None, help="mission box n0,e0,d0,n1,e1,d1 (default: the arena)")
    p.add_argument(
        "--starts", default="2,2;2,5;5,2", help="north,east of each vehicle, ';'-separated (default 3)"
    )
    p.add_argument("--vehicles", default="1,3", help="swarm sizes to fly, comma-separated (default 1,3)")
    p.add_argument("--seeds", default="1,2,3", help="comma-separated seeds (default 1,2,3)")
    p.add_argument("--seconds", type=float, default=150.0, help="flight time limit (default 150)")
    p.add_argument("--altitude", type=float, default=3.0, help="flight height, m (default 3)")
    p.add_argument("--speed", type=float, default=2.0, help="cruise speed, m/s (default 2)")
    p.add_argument("--resolution", type=float, default=0.2, help="map resolution, m (default 0.2)")
    p.add_argument("--diff-period", type=float, default=1.0, help="seconds between map diffs (default 1)")
    p.add_argument(
        "--refresh-bytes",
        type=float,
        default=0.0,
        help="each vehicle's map refresh budget, B/s (default 0: none; this loop's link loses nothing)",
    )
    p.add_argument(
        "--keep-right",
        type=float,
        default=None,
        help="the separation filter's keep-right nudge (default the loop's, 0: it can push into obstacles)",
    )
    p.add_argument(
        "--stop-at", type=float, default=None, help="end a flight once completion reaches this (0..1)"
    )
    p.add_argument("--out", type=Path, required=True, help="a new directory for metrics, report, figures")
    p.set_defaults(func=cmd_explore_swarm)


def cmd_explore_swarm(args: argparse.Namespace) -> int:
    from hil.cli import load_world_arg

    world = load_world_arg(args.world)
    box = mission_box(world, args.box)
    starts = tuple(_floats(s, 2, "--starts") for s in args.starts.split(";"))
    sizes = _ints(args.vehicles, "--vehicles")
    if any(n < 1 or n > len(starts) for n in sizes):
        raise ConfigError(f"--vehicles {args.vehicles}: each between 1 and the {len(starts)} --starts given")
    seeds = _ints(args.seeds, "--seeds")
    if not (math.isfinite(args.diff_period) and args.diff_period > 0):
        raise ConfigError(f"--diff-period {args.diff_period}: must be a positive number of seconds")
    try:
        refresh_runs(args.refresh_bytes, args.diff_period)
    except MapError as exc:
        raise ConfigError(f"--refresh-bytes {args.refresh_bytes}: {exc}") from None
    if args.stop_at is not None and not 0.0 < args.stop_at <= 1.0:
        raise ConfigError(f"--stop-at {args.stop_at}: a completion fraction in (0, 1]")
    if args.out.exists():
        raise ConfigError(f"--out {args.out}: exists; give a new directory")
    runs: list[SwarmResult] = []
    for seed in seeds:
        base = ExplorationSetup(
            world=world,
            box=box,
            start_ne_m=(starts[0][0], starts[0][1]),
            mission=ExplorationMissionParams(
                box_min_ne_m=(box.min_ned_m[0], box.min_ned_m[1]),
                box_max_ne_m=(box.max_ned_m[0], box.max_ned_m[1]),
                altitude_m=args.altitude,
                cruise_speed_mps=args.speed,
            ),
            resolution_m=args.resolution,
            max_s=args.seconds,
            sample_s=2.5,
            seed=seed,
        )
        truth = _Truth(base)
        for n in sizes:
            swarm = SwarmSetup(
                base=base,
                starts_ne_m=tuple((s[0], s[1]) for s in starts[:n]),
                diff_period_s=args.diff_period,
                refresh_bytes_per_s=args.refresh_bytes,
                stop_at_completion=args.stop_at,
            )
            if args.keep_right is not None:
                sep = dataclasses.replace(swarm.separation, keep_right=args.keep_right)
                swarm = dataclasses.replace(swarm, separation=sep)
            runs.append(fly_swarm(swarm, truth))
    args.out.mkdir(parents=True)
    metrics = swarm_metrics(runs)
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (args.out / "report.md").write_text(report_text(metrics, world.name, args) + "\n")
    plot(runs, args.out)
    print((args.out / "report.md").read_text())
    return 0


def swarm_metrics(runs: list[SwarmResult]) -> dict[str, Any]:
    rows = []
    for r in runs:
        row = {k: v for k, v in asdict(r).items() if k != "diff_counters"}
        row["diff_counters"] = [asdict(c) for c in r.diff_counters]
        row["time_to"] = {f"{lvl:.2f}": r.time_to(lvl) for lvl in LEVELS}
        row["bytes_per_s"] = r.bytes_per_s()
        if not math.isfinite(r.min_separation_m):
            row["min_separation_m"] = None  # one vehicle: no pair
        rows.append(row)
    single = {r.seed: r.time_to(0.85) for r in runs if r.vehicles == 1}
    paired: dict[str, list[float | None]] = {}
    for r in runs:
        if r.vehicles > 1 and r.seed in single:
            t1, tn = single[r.seed], r.time_to(0.85)
            paired.setdefault(f"t85_{r.vehicles}_over_1", []).append(
                None if t1 is None or tn is None else tn / t1
            )
    return {"runs": rows, "paired": paired}


def report_text(metrics: dict[str, Any], world: str, args: argparse.Namespace) -> str:
    lines = [
        f"# Swarm exploration: {world}, {args.seconds:g} s, seeds {args.seeds}, vehicles {args.vehicles}",
        "",
        "Kinematic closed loop (`hil.bench.exploration_swarm`): each vehicle the daemon's map, frontiers, "
        "planner and mission on the single loop's point mass and sensors; map diffs through the wire codec "
        "every --diff-period s (a lossless, instant link); the Voronoi frontier split; the CBF separation "
        "filter. Not the JSBSim bench.",
        "",
        "Completion C(t) = |known by any vehicle AND explorable| / |explorable| at the map resolution; "
        "explorable = free cells 6-connected to the first vehicle's start inside the mission box, plus the "
        "occupied cells next to them. 'own C' is the least of the vehicles' own maps (diffs fused).",
        "",
        "| vehicles | seed | time to 85 % (s) | 90 % | 95 % | C at end | own C | diff bytes/s a vehicle | "
        "messages | collisions | near misses < 2 m | closest (m) | agreement | dropped diffs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in metrics["runs"]:
        t = r["time_to"]
        closest = r["min_separation_m"]
        closest_text = "-" if closest is None else f"{closest:.2f}"
        dropped = sum(sum(c["dropped"].values()) for c in r["diff_counters"])
        lines.append(
            f"| {r['vehicles']} | {r['seed']} | {_fmt(t['0.85'])} | {_fmt(t['0.90'])} | {_fmt(t['0.95'])} | "
            f"{r['completion'][-1]:.3f} | {min(r['own_completion']):.3f} | "
            f"{', '.join(f'{b:.0f}' for b in r['bytes_per_s'])} | {sum(r['diff_messages'])} | "
            f"{r['collisions']} | {r['near_misses']} | "
            f"{closest_text} | {r['agreement']:.4f} | {dropped} |"
        )
    for key, ratios in metrics["paired"].items():
        lines.append("")
        lines.append(f"- {key} (same seeds): " + ", ".join(_fmt(x, ".2f") for x in ratios))
    return "\n".join(lines)


def plot(runs: list[SwarmResult], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    colours: dict[int, str] = {}
    for r in runs:
        first = r.vehicles not in colours
        colour = colours.setdefault(r.vehicles, f"C{len(colours)}")
        label = f"{r.vehicles} vehicle{'s' if r.vehicles > 1 else ''}" if first else None
        ax.plot(r.t_s, [100 * c for c in r.completion], color=colour, label=label)
    ax.axhline(85, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("exploration completion (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "completion.png", dpi=120)
    plt.close(fig)
