"""`hil bench`: list the scenarios, run one and report its verdict (exit 0 pass, 1 fail, 2 usage/config).

`register(subparsers)` adds the commands to the `hil` parser; `main(argv)` runs them alone
(`python -m hil.bench.cli run landing`).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import logging
import shlex
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from hil.errors import HilError

if TYPE_CHECKING:
    from hil.bench.live import BenchLive, ProcessLive

EXIT_OK: Final = 0
EXIT_FAIL: Final = 1
EXIT_USAGE: Final = 2
DEFAULT_OUT_ROOT: Final = Path("runs") / "bench"


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `bench list` and `bench run` to a parser's subcommands; the handler is args.bench_handler."""
    bench = subparsers.add_parser("bench", help="run the paper's experiments and the fault scenarios")
    bench.set_defaults(func=run_command)
    sub = bench.add_subparsers(dest="bench_command", required=True)
    ls = sub.add_parser("list", help="list the shipped scenarios")
    ls.set_defaults(bench_handler=cmd_list)
    run = sub.add_parser("run", help="run a scenario; exit 0 when every threshold passes, 1 when one fails")
    run.add_argument("scenario", help="a shipped scenario's name (see `hil bench list`) or a scenario .toml")
    run.add_argument("--runs", type=int, default=None, help="number of runs (default: the scenario's)")
    run.add_argument("--seed", type=int, default=None, help="scenario seed (default: the scenario's)")
    run.add_argument(
        "--mode",
        choices=("lockstep", "process"),
        default="lockstep",
        help="lockstep: one process, one sim clock; process: autopilot and `edge run` as processes on UDP",
    )
    run.add_argument(
        "--firmware",
        choices=("ardupilot", "px4"),
        default=None,
        help="the virtual autopilot's personality (default: the scenario's, ardupilot unless it says)",
    )
    run.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    run.add_argument("--ray", default=None, metavar="ADDRESS", help="run on this Ray cluster (HOST:PORT)")
    run.add_argument(
        "--out", type=Path, default=None, help="output directory (default runs/bench/<scenario>-<UTC time>)"
    )
    run.add_argument(
        "--only", default=None, metavar="N[,M...]", help="fly only these runs (1-based): re-run one run alone"
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    live = run.add_argument_group("live view (Foxglove: open connection, Foxglove WebSocket, ws://HOST:PORT)")
    live.add_argument(
        "--live", action="store_true", help="publish each run as it flies (process mode: each daemon its own)"
    )
    live.add_argument("--live-port", type=int, default=None, metavar="P", help="its TCP port (default 8765)")
    live.add_argument("--live-host", default=None, metavar="ADDR", help="the address it binds (127.0.0.1)")
    live.add_argument(
        "--live-speed",
        type=float,
        default=None,
        metavar="X",
        help="at most X x real time (1; 0: unpaced)",
    )
    live.add_argument(
        "--live-wait", type=float, default=None, metavar="S", help="wait S s for a client before flying"
    )
    run.set_defaults(bench_handler=cmd_run)
    rerun = sub.add_parser(
        "rerun", help="fly one run again from the run.toml it recorded (its plan and seed), alone"
    )
    rerun.add_argument("plan", type=Path, help="a run's run.toml (runs/<NNN>-<variant>/run.toml)")
    rerun.add_argument("--out", type=Path, required=True, help="the new run's directory (must not exist)")
    rerun.add_argument(
        "--mode", choices=("lockstep", "process"), default=None, help="default: the mode it was flown in"
    )
    rerun.set_defaults(bench_handler=cmd_rerun)


def cmd_list(args: argparse.Namespace) -> int:
    from hil.bench.exploration_scenario import exploration_scenario_names, load_exploration_scenario
    from hil.bench.scenario import builtin_scenario_names, load_scenario
    from hil.bench.swarm_mission import load_swarm_mission_scenario, swarm_mission_scenario_names

    for name in builtin_scenario_names():
        sc = load_scenario(name)
        first = sc.description.strip().split("\n")[0] if sc.description else ""
        print(f"{name:24s} {sc.kind:12s} {sc.runs:3d} runs x {len(sc.variants)}  {first}")
    for name in exploration_scenario_names():
        ex = load_exploration_scenario(name)
        first = ex.description.strip().split("\n")[0] if ex.description else ""
        print(f"{name:24s} {'exploration':12s} {len(ex.seeds):3d} runs x {len(ex.strategies)}  {first}")
    for name in swarm_mission_scenario_names():
        sm = load_swarm_mission_scenario(name)
        first = sm.description.strip().split("\n")[0] if sm.description else ""
        print(f"{name:24s} {'swarm_mission':12s} {sm.runs:3d} runs x {len(sm.variants)}  {first}")
    from hil.bench.swarm_navigation import load_swarm_navigation_scenario, swarm_navigation_scenario_names

    for name in swarm_navigation_scenario_names():
        sn = load_swarm_navigation_scenario(name)
        first = sn.description.strip().split("\n")[0] if sn.description else ""
        print(f"{name:24s} {'swarm_nav':12s} {sn.runs:3d} runs x {len(sn.variants)}  {first}")
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from hil.bench.exploration_scenario import exploration_scenario_path
    from hil.bench.swarm_mission import swarm_mission_scenario_path
    from hil.bench.swarm_navigation import swarm_navigation_scenario_path

    if exploration_scenario_path(args.scenario) is not None:
        return cmd_run_exploration(args)
    if swarm_mission_scenario_path(args.scenario) is not None:
        return cmd_run_swarm_mission(args)
    if swarm_navigation_scenario_path(args.scenario) is not None:
        return cmd_run_swarm_navigation(args)
    from hil.bench.progress import RunProgress
    from hil.bench.runner import check_only, run_scenario
    from hil.bench.scenario import load_scenario

    scenario = load_scenario(args.scenario).with_runs(args.runs, args.seed).with_firmware(args.firmware)
    only = check_only(args.only) if args.only else None
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = args.out or DEFAULT_OUT_ROOT / f"{scenario.name}-{args.mode}-{stamp}"
    argv = getattr(args, "argv", None) or sys.argv[1:]
    command = "hil " + " ".join(shlex.quote(a) for a in argv)
    with (
        live_view(args, scenario.name) as live,
        RunProgress(f"{scenario.name} ({args.mode})", enabled=not args.no_progress) as progress,
    ):
        outcome = run_scenario(
            scenario,
            mode=args.mode,
            out_dir=out,
            workers=args.workers,
            ray_address=args.ray,
            only=only,
            command=command.strip(),
            on_start=progress.start,
            on_result=progress.update,
            live=live,
        )
    m = outcome.metrics
    print(f"{scenario.name}: {m['verdict'].upper()}  ({m['runs']['ok']}/{m['runs']['total']} runs ok)")
    _print_thresholds(m["thresholds"])
    for r in m["per_run"]:
        if r["status"] != "ok":
            print(f"  run {r['run_id']} {r['status']}: {r['reason']}")
    print(f"  report: {outcome.out_dir / 'report.md'}")
    return EXIT_OK if outcome.passed else EXIT_FAIL


def _print_thresholds(thresholds: list[dict[str, Any]]) -> None:
    for t in thresholds:
        mark = "ok  " if t["passed"] else "FAIL"
        bounds = (
            f"<= {t['max']}" if t["max"] is not None else "",
            f">= {t['min']}" if t["min"] is not None else "",
        )
        limit = " ".join(x for x in bounds if x)
        print(f"  {mark} {t['metric']} = {t['value']} ({limit}){' ' + t['note'] if t['note'] else ''}")


def _refuse_outside_lockstep(args: argparse.Namespace, what: str, *more: tuple[str, bool]) -> None:
    """The flags a scenario kind that flies in lockstep only cannot take, named at once, and its fan-out
    (--workers, --ray: `hil.bench.fanout`) checked."""
    from hil.bench.fanout import check_fan_out

    refused = [
        flag
        for flag, given in (
            ("--mode process", args.mode != "lockstep"),
            ("--firmware", args.firmware is not None),
            ("--live", args.live),
            *more,
        )
        if given
    ]
    if refused:
        raise HilError(f"{', '.join(refused)}: {what} flies in lockstep")
    check_fan_out(args.workers, args.ray)


def _lockstep_out_and_command(args: argparse.Namespace, name: str) -> tuple[Path, str]:
    """The output folder (`--out`, or a stamped one under runs/bench) and the command line to record."""
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = args.out or DEFAULT_OUT_ROOT / f"{name}-lockstep-{stamp}"
    argv = getattr(args, "argv", None) or sys.argv[1:]
    return Path(out), ("hil " + " ".join(shlex.quote(a) for a in argv)).strip()


def cmd_run_exploration(args: argparse.Namespace) -> int:
    """An exploration scenario (`hil.bench.exploration_scenario`): lockstep, its own report; the flights
    fan out to --workers or --ray."""
    from hil.bench.exploration_scenario import load_exploration_scenario, run_exploration_scenario
    from hil.bench.runner import check_only

    _refuse_outside_lockstep(args, "an exploration scenario")
    scenario = load_exploration_scenario(args.scenario).with_runs(args.runs, args.seed)
    only = check_only(args.only) if args.only else None
    out, command = _lockstep_out_and_command(args, scenario.name)
    say = None if args.no_progress else (lambda line: print(line, file=sys.stderr, flush=True))
    outcome = run_exploration_scenario(
        scenario, out, only=only, command=command, on_result=say, workers=args.workers, ray_address=args.ray
    )
    m = outcome.metrics
    print(f"{scenario.name}: {m['verdict'].upper()}  ({m['runs']['ok']}/{m['runs']['total']} flights ok)")
    _print_thresholds(m["thresholds"])
    for e in m["errors"]:
        print(f"  error: {e}")
    print(f"  report: {outcome.out_dir / 'report.md'}")
    return EXIT_OK if outcome.passed else EXIT_FAIL


def cmd_run_swarm_mission(args: argparse.Namespace) -> int:
    """A swarm mission scenario (`hil.bench.swarm_mission`): lockstep, its own metrics.json (the runs fan
    out to --workers or --ray);
    `python -m hil.bench.swarm_mission --count N` flies it with another number of vehicles."""
    from hil.bench.swarm_mission import line, load_swarm_mission_scenario, run_scenario

    _refuse_outside_lockstep(args, "a swarm mission scenario", ("--only", bool(args.only)))
    scenario = load_swarm_mission_scenario(args.scenario).with_options(runs=args.runs, seed=args.seed)
    out, command = _lockstep_out_and_command(args, scenario.name)
    say = None if args.no_progress else (lambda row: print(line(row), file=sys.stderr, flush=True))
    m = run_scenario(scenario, out, on_row=say, command=command, workers=args.workers, ray_address=args.ray)
    for variant, s in m["summary"]["by_variant"].items():
        print(
            f"{scenario.name} {variant}: {s['complete']}/{s['runs']} complete, completion "
            f"{s['completion_s_mean']} s, duplicates {s['duplicates']}, closest {s['min_separation_m']} m, "
            f"collisions {s['collisions']}"
        )
    aims = m["summary"]["aims"]
    for name, a in aims.items():
        print(f"  {'ok  ' if a['met'] else 'FAIL'} {name} = {a['value']}")
    print(f"  report: {out / 'report.md'}")
    return EXIT_OK if all(a["met"] for a in aims.values()) else EXIT_FAIL


def cmd_run_swarm_navigation(args: argparse.Namespace) -> int:
    """A swarm navigation scenario (`hil.bench.swarm_navigation`): lockstep, its own metrics.json (the
    runs fan out to --workers or --ray); `python -m hil.bench.swarm_navigation --count N` flies it with
    another number of vehicles. Exit 0 when its aims are met."""
    from hil.bench.swarm_navigation import line, load_swarm_navigation_scenario, run_scenario

    _refuse_outside_lockstep(args, "a swarm navigation scenario", ("--only", bool(args.only)))
    scenario = load_swarm_navigation_scenario(args.scenario).with_options(runs=args.runs, seed=args.seed)
    out, command = _lockstep_out_and_command(args, scenario.name)
    say = None if args.no_progress else (lambda row: print(line(row), file=sys.stderr, flush=True))
    m = run_scenario(scenario, out, on_row=say, command=command, workers=args.workers, ray_address=args.ray)
    for variant, s in m["summary"]["by_variant"].items():
        if variant == "paired_path":
            continue
        lo, hi = s["team_success_ci95"]
        print(
            f"{scenario.name} {variant}: team success {s['team_success']}/{s['runs']} "
            f"(95 % CI {lo:.3f}-{hi:.3f}), UAV collisions {s['uav_collisions']}, obstacle collisions "
            f"{s['obstacle_collisions']}, closest {s['min_separation_m']} m, path "
            f"{s['path_m_mean_successful']} m"
        )
    aims = m["summary"]["aims"]
    for name, a in aims.items():
        print(f"  {'ok  ' if a['met'] else 'FAIL'} {name} = {a['value']}")
    print(f"  report: {out / 'report.md'}")
    return EXIT_OK if all(a["met"] for a in aims.values()) else EXIT_FAIL


@contextlib.contextmanager
def live_view(args: argparse.Namespace, scenario: str) -> Iterator[BenchLive | ProcessLive | None]:
    """`--live`'s server for the whole command (None without it); --live-* alone is a usage error."""
    given = {
        k: v
        for k, v in (
            ("port", args.live_port),
            ("host", args.live_host),
            ("speed", args.live_speed),
            ("wait_s", args.live_wait),
        )
        if v is not None
    }
    if not args.live:
        if given:
            raise HilError(f"--live-{next(iter(given)).removesuffix('_s')}: needs --live")
        yield None
        return
    from hil.bench.live import BenchLive, LiveOptions, ProcessLive

    if args.mode == "process" and ("speed" in given or "wait_s" in given):
        what = "speed" if "speed" in given else "wait"
        raise HilError(f"--live-{what}: lockstep only (a process-mode run flies at the scenario's speed-up)")
    options = LiveOptions(**given)
    with (ProcessLive if args.mode == "process" else BenchLive)(options, scenario) as live:
        print(f"live view: {live.url} (Foxglove: Open connection, Foxglove WebSocket)", file=sys.stderr)
        yield live


def cmd_rerun(args: argparse.Namespace) -> int:
    from hil.bench.runner import rerun_plan

    r = rerun_plan(args.plan, args.out, args.mode)
    print(f"{r.plan.scenario} run {r.plan.run_id} ({r.plan.mode}): {r.status.upper()}")
    if r.reason:
        print(f"  {r.reason}")
    for tr in r.traces:
        crash = f", crash {tr.crash}" if tr.crash else ""
        print(f"  {tr.vehicle}: mission {tr.mission_phase}, landed {tr.landed}{crash}")
    if r.separation is not None:
        s = r.separation
        print(f"  closest approach {s.min_distance_m:.2f} m ({' / '.join(s.min_pair)} at {s.min_t_s:.1f} s)")
    print(f"  files: {args.out}")
    return EXIT_OK if r.status == "ok" else EXIT_FAIL


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hil", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at debug level")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return run_command(args)


def run_command(args: argparse.Namespace) -> int:
    """Dispatch a parsed `bench` command; a HilError is a usage or config error (exit 2)."""
    try:
        return int(args.bench_handler(args))
    except HilError as exc:
        print(f"hil: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
