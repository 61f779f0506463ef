"""Scenario files of the kinds that are not RunPlan scenarios (exploration, swarm missions, swarm
navigation): the ones shipped in a folder of `hil.scenarios`, and any `.toml` of that kind a user names.

`hil bench run NAME|FILE` asks each kind in turn whether the argument is one of its files
(`ScenarioFiles.path`); a file whose `kind` is none of theirs goes to the RunPlan loader, which reports
what is wrong with it.
"""

from __future__ import annotations

import importlib.resources
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from edge.service.validation import Validator
from hil.bench.scenario import ScenarioError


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
