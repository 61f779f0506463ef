"""`logs/MANIFEST.toml`: the committed fixture flights, what each is, how it was made and what it is for.

Schema, one `[[fixtures]]` table per fixture:

    name = "landing"                  the fixture's directory under logs/ (a run of several vehicles: one
                                      flight log per vehicle in its uav<sysid>/, each replayed alone)
    scenario, seed, run, variant      bench fixtures: the scenario run that recorded it
    what = "..."                      what the flight is
    made_by = "hil bench run ..."     the command that recorded it (re-recording runs it again)
    fixture_for = "..."               which tests use it and for what
    source = "bench" | "real"         recorded by this bench, or a log from elsewhere
    [fixtures.thresholds]             replay's threshold checks (defaults: hil.replay.flight)
    landing_deviation_max_m = 0.15    a negative value skips a check that does not apply
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from hil.replay.flight import DEFAULT_THRESHOLDS, ReplayError

MANIFEST: Final = "MANIFEST.toml"
_KEYS: Final = (
    "name",
    "what",
    "made_by",
    "fixture_for",
    "source",
    "thresholds",
    "scenario",
    "seed",
    "run",
    "variant",
)


@dataclass(frozen=True, slots=True)
class Fixture:
    name: str
    path: Path
    what: str
    made_by: str
    fixture_for: str
    source: str
    thresholds: dict[str, float] = field(default_factory=dict)
    # Bench fixtures: the run that made them (`python -m hil.replay.fixtures` flies it again).
    scenario: str = ""
    seed: int = 0
    run: int = 0
    variant: str = "fused"

    @property
    def flights(self) -> list[Path]:
        """The flight logs to replay: the fixture itself, or each vehicle's folder of a swarm fixture."""
        vehicles = sorted(
            (p for p in self.path.glob("uav*") if (p / "flight").is_dir()),
            key=lambda p: (len(p.name), p.name),
        )
        return vehicles or [self.path]


def load_manifest(folder: Path, *, require_files: bool = True) -> list[Fixture]:
    path = folder / MANIFEST
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReplayError(f"{path}: no manifest") from None
    except tomllib.TOMLDecodeError as exc:
        raise ReplayError(f"{path}: not valid TOML: {exc}") from None
    out = []
    for i, t in enumerate(doc.get("fixtures", [])):
        where = f"{path}: fixtures[{i}]"
        unknown = sorted(set(t) - set(_KEYS))
        if unknown:
            raise ReplayError(f"{where}: unknown keys {unknown}; known: {', '.join(_KEYS)}")
        missing = [
            k for k in ("name", "what", "made_by", "fixture_for", "source") if not isinstance(t.get(k), str)
        ]
        if missing:
            raise ReplayError(f"{where}: missing or not a string: {', '.join(missing)}")
        limits = t.get("thresholds", {})
        bad = sorted(set(limits) - set(DEFAULT_THRESHOLDS))
        if bad:
            raise ReplayError(
                f"{where}.thresholds: unknown keys {bad}; known: {', '.join(DEFAULT_THRESHOLDS)}"
            )
        fixture_path = folder / t["name"]
        if require_files and not fixture_path.exists():
            raise ReplayError(f"{where}: {fixture_path} does not exist")
        out.append(
            Fixture(
                t["name"],
                fixture_path,
                t["what"],
                t["made_by"],
                t["fixture_for"],
                t["source"],
                {k: float(v) for k, v in limits.items()},
                str(t.get("scenario", "")),
                int(t.get("seed", 0)),
                int(t.get("run", 0)),
                str(t.get("variant", "fused")),
            )
        )
    return out


def thresholds_for(log: Path) -> dict[str, float] | None:
    """The manifest's thresholds for a log that is one of its fixtures (None when it is not)."""
    log = log.resolve()
    for folder in (log.parent, log.parent.parent, log.parent.parent.parent):
        if (folder / MANIFEST).is_file():
            for f in load_manifest(folder):
                if log in (p.resolve() for p in f.flights):
                    return f.thresholds
    return None
