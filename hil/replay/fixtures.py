"""Re-record the bench fixture flights of `logs/MANIFEST.toml` (when the core changes on purpose).

    python -m hil.replay.fixtures [--logs logs] [NAME ...]

Each bench fixture names the scenario, seed, run and variant that made it; this resolves that run's plan
(`hil.bench.runconfig.plan_runs`), flies it again in lockstep and replaces the fixture's files (run.toml,
the MCAP bag, the tlog, and for a kill the bag as the kill left it; a run of several vehicles keeps each
vehicle's bag and tlog in its own `uav<sysid>/`, as the bench writes them). The flight is deterministic, so
re-recording with an unchanged core gives a flight that replays bit-exact against the old one; after a
deliberate core change the new recording is the new reference. Nothing is replaced unless the run flew
and passed its scenario's own checks.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from hil.bench.runconfig import plan_runs
from hil.bench.runner import execute_run
from hil.bench.scenario import load_scenario
from hil.errors import HilError
from hil.replay.manifest import Fixture, load_manifest

KEEP = ("run.toml", "flight", "flight.tlog", "flight-at-kill")
KEEP_PER_VEHICLE = ("flight", "flight.tlog", "flight-at-kill")


def rerecord(fixture: Fixture) -> str:
    if fixture.source != "bench":
        return f"{fixture.name}: not a bench fixture ({fixture.source}): left as it is"
    scenario = load_scenario(fixture.scenario).with_runs(None, fixture.seed)
    with tempfile.TemporaryDirectory(prefix="fixture-") as tmp:
        plans = [
            p
            for p in plan_runs(scenario, "lockstep", Path(tmp), only=(fixture.run,))
            if p.variant == fixture.variant
        ]
        if len(plans) != 1:
            raise HilError(
                f"{fixture.name}: run {fixture.run} {fixture.variant} is not in {fixture.scenario}"
            )
        result = execute_run(plans[0])
        if result.status != "ok":
            raise HilError(f"{fixture.name}: the run did not pass its checks ({result.reason}): not replaced")
        run_dir = Path(plans[0].out_dir)
        shutil.rmtree(fixture.path, ignore_errors=True)
        fixture.path.mkdir(parents=True)
        _copy(run_dir, fixture.path, KEEP)
        if len(plans[0].vehicles) > 1:
            for v in plans[0].vehicles:
                _copy(run_dir / v.name, fixture.path / v.name, KEEP_PER_VEHICLE)
    size = sum(p.stat().st_size for p in fixture.path.rglob("*") if p.is_file())
    return f"{fixture.name}: re-recorded ({size / 1e6:.2f} MB)"


def _copy(src_dir: Path, dst_dir: Path, names: Sequence[str]) -> None:
    dst_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        src = src_dir / name
        if src.is_dir():
            shutil.copytree(src, dst_dir / name)
        elif src.is_file():
            shutil.copy2(src, dst_dir / name)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.replay.fixtures", description=__doc__)
    parser.add_argument("--logs", type=Path, default=Path("logs"), help="the fixture folder (default logs)")
    parser.add_argument("names", nargs="*", help="fixtures to re-record (default: every bench fixture)")
    args = parser.parse_args(argv)
    try:
        fixtures = load_manifest(args.logs, require_files=False)
        unknown = set(args.names) - {f.name for f in fixtures}
        if unknown:
            raise HilError(f"{args.logs}/MANIFEST.toml has no fixture {sorted(unknown)}")
        for f in fixtures:
            if not args.names or f.name in args.names:
                print(rerecord(f))
    except HilError as exc:
        print(f"fixtures: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
