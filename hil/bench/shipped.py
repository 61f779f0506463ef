"""Scenario files of the kinds that are not RunPlan scenarios (exploration, swarm missions, swarm
navigation): the ones shipped in a folder of `hil.scenarios`, and any `.toml` of that kind a user names;
and the `python -m hil.bench.<kind>` command line of the kinds flown in variants side by side.

`hil bench run NAME|FILE` asks each kind in turn whether the argument is one of its files
(`ScenarioFiles.path`); a file whose `kind` is none of theirs goes to the RunPlan loader, which reports
what is wrong with it.
"""

from __future__ import annotations

import argparse
import importlib.resources
import json
import sys
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from edge.service.validation import Validator
from hil.bench.fanout import check_fan_out
from hil.bench.scenario import ScenarioError
from hil.errors import ConfigError


@dataclass(frozen=True, slots=True)
class ScenarioFiles:
    """The scenario files of one `kind`, shipped in `hil/scenarios/<folder>/`."""

    folder: str
    kind: str

    def _dir(self) -> Any:
        return importlib.resources.files("hil.scenarios").joinpath(self.folder)

    def names(self) -> list[str]:
        """The shipped scenarios' names (their file names without .toml), sorted."""
        return sorted(p.name.removesuffix(".toml") for p in self._dir().iterdir() if p.name.endswith(".toml"))

    def path(self, ref: str) -> Path | None:
        """The file of a scenario named on the command line: a shipped name, or a .toml (or a path) whose
        `kind` is this one; None: not one of these (an unreadable file included: its loader says why)."""
        if ref.endswith(".toml") or "/" in ref:
            path = Path(ref)
            try:
                kind = tomllib.loads(path.read_text(encoding="utf-8")).get("kind")
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
                return None
            return path if kind == self.kind else None
        if ref in self.names():
            return Path(str(self._dir().joinpath(f"{ref}.toml")))
        return None

    def read(self, ref: str | Path) -> tuple[dict[str, Any], Path]:
        """The TOML document of a scenario named by `ref` and its path; ScenarioError naming the file when
        it is missing, unreadable or not TOML."""
        path = self.path(str(ref)) or Path(ref)
        try:
            return tomllib.loads(path.read_text(encoding="utf-8")), path
        except FileNotFoundError:
            raise ScenarioError(f"{path}: no such scenario file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{path}: cannot read scenario file: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(f"{path}: not valid TOML: {exc}") from None


def check_variants(r: Validator, variants: Sequence[str], known: Sequence[str], where: str) -> None:
    """A scenario's variants: one or more of `known`, none twice; each problem named at `where`."""
    if not variants:
        r.error(where, f"expected one or more of {', '.join(known)}")
    for v in variants:
        if v not in known:
            r.error(where, f"unknown variant {v!r}; known: {', '.join(known)}")
    if len(set(variants)) != len(variants):
        r.error(where, f"a variant twice: {list(variants)}")


class VariantScenario(Protocol):
    """A scenario of N vehicles flown in variants side by side (swarm_mission, swarm_navigation)."""

    def with_options(
        self,
        *,
        count: int | None = None,
        runs: int | None = None,
        seed: int | None = None,
        variants: Sequence[str] | None = None,
    ) -> Any: ...


def variant_scenario_main(
    argv: Sequence[str] | None,
    *,
    prog: str,
    description: str,
    default: str,
    load: Callable[[str], VariantScenario],
    run: Callable[..., dict[str, Any]],
    line: Callable[[dict[str, Any]], str],
    help: Mapping[str, str],
    options: Mapping[str, tuple[type, str]] | None = None,
) -> int:
    """`python -m hil.bench.<kind>`: the scenario (a shipped name or a .toml) with --count, --runs, --seed,
    --variants and the kind's own `options` (name -> (type, help): --name, passed to `with_options`), flown
    by `run` with a line per run as it lands; 0 when every aim is met, 1 when one is not, 2 for a bad
    scenario or option. `help` gives the --count, --runs and --variants help texts."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("scenario", nargs="?", default=default, help="a shipped name or a .toml path")
    ap.add_argument("--count", type=int, default=None, help=help["count"])
    ap.add_argument("--runs", type=int, default=None, help=help["runs"])
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--variants", default=None, help=help["variants"])
    for name, (kind, text) in (options or {}).items():
        ap.add_argument(f"--{name}", type=kind, default=None, help=text)
    ap.add_argument("--out", type=Path, default=None, help="metrics.json and report.md here")
    ap.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run on this Ray cluster (HOST:PORT)")
    args = ap.parse_args(argv)
    extra = {name: getattr(args, name) for name in options or {}}
    try:
        sc = load(args.scenario).with_options(
            count=args.count,
            runs=args.runs,
            seed=args.seed,
            variants=args.variants.split(",") if args.variants else None,
            **extra,
        )
        check_fan_out(args.workers, args.ray)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    command = f"{prog} " + " ".join(argv if argv is not None else sys.argv[1:])
    m = run(
        sc,
        args.out,
        on_row=lambda row: print(line(row), flush=True),
        command=command,
        workers=args.workers,
        ray_address=args.ray,
    )
    for variant, s in m["summary"]["by_variant"].items():
        print(f"{variant}: {json.dumps(s)}")
    print(f"aims: {json.dumps(m['summary']['aims'])}")
    return 0 if all(a["met"] for a in m["summary"]["aims"].values()) else 1
