"""TOML documents validated into typed dataclasses, every problem at once, each naming its key path.

One toolkit for every file a user writes: the daemon's config (`edge.service.config`) and the bench's
scenarios (`hil.bench.scenario`), the bench's worlds and run plans (`hil.sim.world`, `hil.bench.plan`).
`Validator` walks a parsed TOML document (`tomllib.loads`), converts each value by the dataclass field's
type hint (bool, int, float, str, Path, `tuple[X, ...]`, `tuple[X, Y]`, `Mapping[str, X]`, `X | None`,
and a dataclass as a table of its fields), applies value rules (`positive`, `between`, `choice`, ...) and
collects one line per problem:

    FILE: KEY.PATH: what was expected, got what was written

An unknown key or name gets "did you mean ...?" (`did_you_mean`). Nothing is raised while reading: the
caller reads everything it can, then raises its own error type with `Validator.errors` joined, so the
user sees every problem of the file in one go. Numbers must be finite; TOML has no null, so `X | None`
is "absent or X".
"""

from __future__ import annotations

import collections.abc
import difflib
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Any, Final

Rule = Callable[[Any], str | None]
"""A check beyond the type: None when the value is good, else what was expected ("a value > 0")."""


# ----------------------------------------------------------------------------- words
def did_you_mean(word: str, known: Iterable[Any]) -> str:
    """' (did you mean 'x' or 'y'?)' naming the known names nearest `word`, else ''.

    Offered: up to 3 names at least 0.6 alike (difflib's ratio) and within 0.12 of the nearest, so an
    equally plausible second name is offered ('goal_east_m': 'goal_e_m' or 'goal_n_m') and a far one is
    not ('gust_sigma': 'gust_sigma_mps', not 'gust_tau_s'); with none, a name that differs in case only.
    """
    names = [k for k in known if isinstance(k, str)]
    # difflib.get_close_matches's ratio (the candidate first), nearest first
    scored = sorted(((difflib.SequenceMatcher(None, k, word).ratio(), k) for k in names), key=lambda s: -s[0])
    best = scored[0][0] if scored else 0.0
    close = [k for r, k in scored[:3] if r >= 0.6 and r >= best - _NEAR]
    if not close:
        close = [k for k in names if k.lower() == word.lower()]
    return f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""


_NEAR: Final = 0.12


_TOML_TYPE_NAMES: Final[Mapping[type, str]] = {
    bool: "a boolean",
    int: "an integer",
    float: "a float",
    str: "a string",
    dict: "a table",
    list: "an array",
}


def toml_type(v: object) -> str:
    """What a parsed TOML value is, as the TOML spec names it ("an integer", "a table")."""
    return _TOML_TYPE_NAMES.get(type(v), type(v).__name__)


def describe(hint: Any) -> str:
    """What a field of type `hint` takes, in words ("an array of 3 numbers")."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return " or ".join(describe(a) for a in typing.get_args(hint) if a is not type(None))
    if hint is Path:
        return "a path (string)"
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_plural(args[0])}"
        if len(set(args)) == 1:
            return f"an array of {len(args)} {_plural(args[0])}"
        return f"an array of {', '.join(describe(a) for a in args)}"
    if typing.get_origin(hint) is collections.abc.Mapping:
        return f"a table of {_plural(args[1])}"
    if isinstance(hint, type) and is_dataclass(hint):
        return f"a table of {hint.__name__}'s fields"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


def _plural(hint: Any) -> str:
    return {bool: "booleans", int: "integers", float: "numbers", str: "strings"}.get(hint, describe(hint))


def join(where: str, key: str) -> str:
    """The key path of `key` inside the table at `where` ("" is the document)."""
    return f"{where}.{key}" if where else key


def init_fields(cls: type[Any]) -> list[str]:
    """The names of dataclass `cls`'s constructor fields: the keys a table of it may hold."""
    return [f.name for f in fields(cls) if f.init]


def field_default(cls: type[Any], name: str) -> Any:
    """The default of dataclass `cls`'s field `name` (its factory called); MISSING when it has none."""
    (f,) = (f for f in fields(cls) if f.name == name)
    if f.default is MISSING and f.default_factory is not MISSING:
        return f.default_factory()
    return f.default


# ----------------------------------------------------------------------------- value rules
def positive(v: float) -> str | None:
    return None if v > 0 else "a value > 0"


def non_negative(v: float) -> str | None:
    return None if v >= 0 else "a value >= 0"


def between(lo: float, hi: float) -> Rule:
    """lo <= v <= hi."""

    def check(v: float) -> str | None:
        return None if lo <= v <= hi else f"a value in [{lo:g}, {hi:g}]"

    return check


def open_interval(lo: float, hi: float) -> Rule:
    """lo < v < hi."""

    def check(v: float) -> str | None:
        return None if lo < v < hi else f"a value in ({lo:g}, {hi:g})"

    return check


def choice(names: Iterable[str]) -> Rule:
    """One of `names`, with a did-you-mean for a near miss."""
    allowed = tuple(names)

    def check(v: str) -> str | None:
        if v in allowed:
            return None
        return " or ".join(repr(a) for a in allowed) + did_you_mean(v, allowed)

    return check


# ----------------------------------------------------------------------------- the validator
class _Bad:
    """A value that failed its check (already reported)."""

    def __repr__(self) -> str:
        return "BAD"


BAD: Final = _Bad()
"""What `Validator.convert` returns for a value it reported."""


class Validator:
    """Reads one parsed TOML document, collecting every problem with its key path.

    `source` names the file in every line; relative paths (fields typed `Path`) are taken relative to
    `base_dir` (default: the source's folder). `rules` are value checks by (dataclass, field), applied by
    `fill` and `overrides` to every dataclass they build. A field typed as a dataclass is read from a
    table of its fields (unknown keys reported), its constructor's `nested_errors` reported at its path.
    """

    def __init__(
        self,
        source: str | Path,
        *,
        base_dir: Path | None = None,
        rules: Mapping[tuple[type[Any], str], Rule] | None = None,
        nested_errors: tuple[type[Exception], ...] = (ValueError,),
    ) -> None:
        self.source = str(source)
        self.base_dir = Path(source).parent if base_dir is None else base_dir
        self.rules: Mapping[tuple[type[Any], str], Rule] = rules or {}
        self.nested_errors = nested_errors
        self.errors: list[str] = []

    def error(self, key_path: str, problem: str) -> None:
        """Record one problem at `key_path` ("mission.climb_alt_m", "faults[0].kind")."""
        self.errors.append(f"{self.source}: {key_path}: {problem}")

    # ------------------------------------------------------------------------- tables
    def table(self, doc: Mapping[str, Any], key: str, where: str = "") -> Mapping[str, Any] | None:
        """The sub-table `key` of the table at `where`, None when absent; a non-table is reported."""
        if key not in doc:
            return None
        value = doc[key]
        if not isinstance(value, dict):
            at = join(where, key)
            self.error(at, f"expected a table [{at}], got {toml_type(value)} {value!r}")
            return None
        return value

    def tables(self, doc: Mapping[str, Any], key: str, where: str = "") -> list[Mapping[str, Any]]:
        """The array of tables `[[key]]`, [] when absent; anything else is reported."""
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            at = join(where, key)
            self.error(at, f"expected an array of tables ([[{at}]]), got {toml_type(value)} {value!r}")
            return []
        return value

    def check_keys(
        self, table: Mapping[str, Any], known: Iterable[str], where: str, what: str = "key"
    ) -> None:
        """Report every key of `table` not in `known`, with a did-you-mean and the known keys."""
        names = list(known)
        for key in table:
            if key not in names:
                self.error(
                    join(where, key),
                    f"unknown {what}{did_you_mean(key, names)}; expected one of: {', '.join(names)}",
                )

    # ------------------------------------------------------------------------- values
    def get(
        self,
        table: Mapping[str, Any],
        key: str,
        hint: Any,
        where: str = "",
        default: Any = MISSING,
        rule: Rule | None = None,
    ) -> Any:
        """One value: `default` when absent (MISSING: required, reported); None when it was bad."""
        at = join(where, key)
        if key not in table:
            if default is MISSING:
                self.error(at, f"missing; expected {describe(hint)}")
                return None
            return default
        value = self.check(table[key], hint, at, rule)
        return None if value is BAD else value

    def one_of(
        self,
        table: Mapping[str, Any],
        key: str,
        known: Iterable[str],
        what: str,
        where: str = "",
        default: Any = MISSING,
    ) -> Any:
        """A name out of `known` ("unknown layout 'ring' (did you mean ...?); known: ..." when it is not);
        `default` when absent (MISSING: required); None when it was bad."""
        value = self.get(table, key, str, where, default)
        names = list(known)
        if value is None or value is default or value in names:
            return value
        self.error(
            join(where, key),
            f"unknown {what} {value!r}{did_you_mean(value, names)}; known: {', '.join(names)}",
        )
        return None

    def check(self, raw: object, hint: Any, key_path: str, rule: Rule | None) -> Any:
        """`convert`, then `rule` on what it gave; BAD (reported) when either fails."""
        value = self.convert(raw, hint, key_path)
        if value is not BAD and value is not None and rule is not None:
            expected = rule(value)
            if expected is not None:
                self.error(key_path, f"expected {expected}, got {raw!r}")
                return BAD
        return value

    def convert(self, raw: object, hint: Any, key_path: str) -> Any:
        """`raw` as the type `hint` says, or BAD (reported)."""
        args = typing.get_args(hint)
        if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
            # `X | None`: None is the absent key (TOML has no null), so only X can be written.
            inner = [a for a in args if a is not type(None)]
            if len(inner) != 1:  # pragma: no cover - a field type this reader does not know
                raise TypeError(f"field {key_path} has unsupported type {hint!r}")
            return self.convert(raw, inner[0], key_path)
        origin = typing.get_origin(hint)
        if origin is tuple:
            return self._array(raw, hint, key_path)
        if origin is collections.abc.Mapping:
            return self._map(raw, hint, key_path)
        if isinstance(hint, type) and is_dataclass(hint):
            return self._dataclass(raw, hint, key_path)
        if hint is bool:
            ok = isinstance(raw, bool)
        elif hint is int:
            ok = isinstance(raw, int) and not isinstance(raw, bool)
        elif hint is float:
            ok = isinstance(raw, int | float) and not isinstance(raw, bool)
            if ok and not math.isfinite(float(raw)):  # type: ignore[arg-type]
                self.error(key_path, f"expected a finite number, got {raw!r}")
                return BAD
        elif hint is str:
            ok = isinstance(raw, str)
        elif hint is Path:
            if isinstance(raw, str) and raw.strip():
                p = Path(raw).expanduser()
                return p if p.is_absolute() else (self.base_dir / p).resolve()
            ok = False
        else:  # pragma: no cover - a field type this reader does not know is a programming error
            raise TypeError(f"field {key_path} has unsupported type {hint!r}")
        if not ok:
            self.error(key_path, f"expected {describe(hint)}, got {toml_type(raw)} {raw!r}")
            return BAD
        return float(raw) if hint is float else raw  # type: ignore[arg-type]

    def _array(self, raw: object, hint: Any, key_path: str) -> Any:
        """A TOML array as `tuple[X, ...]` (any length) or `tuple[X, Y, Z]` (that many)."""
        args = typing.get_args(hint)
        if not isinstance(raw, list):
            self.error(key_path, f"expected {describe(hint)}, got {toml_type(raw)} {raw!r}")
            return BAD
        if len(args) == 2 and args[1] is Ellipsis:
            item_hints = [args[0]] * len(raw)
        elif len(raw) != len(args):
            self.error(key_path, f"expected {describe(hint)}, got {len(raw)} values {raw!r}")
            return BAD
        else:
            item_hints = list(args)
        items = [
            self.convert(v, h, f"{key_path}[{i}]")
            for i, (v, h) in enumerate(zip(raw, item_hints, strict=True))
        ]
        return BAD if any(v is BAD for v in items) else tuple(items)

    def _map(self, raw: object, hint: Any, key_path: str) -> Any:
        """A TOML table as `Mapping[str, X]` (a dict)."""
        _, value_hint = typing.get_args(hint)
        if not isinstance(raw, dict):
            self.error(key_path, f"expected {describe(hint)}, got {toml_type(raw)} {raw!r}")
            return BAD
        items = {k: self.convert(v, value_hint, f"{key_path}.{k}") for k, v in raw.items()}
        return BAD if any(v is BAD for v in items.values()) else items

    def _dataclass(self, raw: object, hint: type[Any], key_path: str) -> Any:
        """A TOML table as dataclass `hint` (a field of another dataclass, an item of an array)."""
        if not isinstance(raw, dict):
            self.error(
                key_path, f"expected a table of {hint.__name__}'s fields, got {toml_type(raw)} {raw!r}"
            )
            return BAD
        built = self.section(hint, raw, key_path, errors=self.nested_errors)
        return BAD if built is None else built

    # ------------------------------------------------------------------------- dataclasses
    def fill(
        self,
        cls: type[Any],
        table: Mapping[str, Any],
        where: str,
        *,
        skip: Sequence[str] = (),
        rules: Mapping[str, Rule] | None = None,
    ) -> dict[str, Any] | None:
        """Convert and check the keys of `table` that are fields of dataclass `cls`; None when any was bad.

        A field without a default must be there; one the constructor does not take (init=False) is not
        read. `rules` (field -> check) come before the validator's
        own (cls, field) rules, for a dataclass whose checks depend on where it is read.
        """
        hints = typing.get_type_hints(cls)
        out: dict[str, Any] = {}
        ok = True
        for f in fields(cls):
            if f.name in skip or not f.init:
                continue
            key_path = join(where, f.name)
            if f.name not in table:
                if f.default is MISSING and f.default_factory is MISSING:
                    self.error(key_path, f"missing; expected {describe(hints[f.name])}")
                    ok = False
                continue
            rule = (rules or {}).get(f.name) or self.rules.get((cls, f.name))
            value = self.check(table[f.name], hints[f.name], key_path, rule)
            if value is BAD:
                ok = False
            else:
                out[f.name] = value
        return out if ok else None

    def construct(
        self,
        cls: type[Any],
        values: Mapping[str, Any] | None,
        where: str,
        errors: tuple[type[Exception], ...] = (ValueError,),
    ) -> Any:
        """`cls(**values)`, a constructor's own `errors` reported at `where`; None when it failed.

        A complaint that starts with one of cls's fields ("radius_m: expected ...", "UwbParams.sigma_m:
        ...", "path_ne_m[1]: ...") is reported at that field's key path instead.
        """
        if values is None:
            return None
        try:
            return cls(**values)
        except errors as exc:
            message = str(exc)
            key, sep, problem = message.partition(": ")
            key = key.removeprefix(f"{cls.__name__}.")
            if sep and key.split("[", 1)[0] in init_fields(cls):
                self.error(join(where, key), problem)
            else:
                self.error(where, message)
            return None

    def section(
        self,
        cls: type[Any],
        table: Mapping[str, Any] | None,
        where: str,
        *,
        rules: Mapping[str, Rule] | None = None,
        errors: tuple[type[Exception], ...] = (ValueError,),
    ) -> Any:
        """Dataclass `cls` from every key of `table` (unknown keys reported); None when absent or bad."""
        if table is None:
            return None
        self.check_keys(table, init_fields(cls), where)
        return self.construct(cls, self.fill(cls, table, where, rules=rules), where, errors)

    def overrides(
        self,
        cls: type[Any],
        table: Mapping[str, Any] | None,
        where: str,
        *,
        rules: Mapping[str, Rule] | None = None,
        errors: tuple[type[Exception], ...] = (ValueError,),
    ) -> Any:
        """`section` for a dataclass whose every field has a default: cls() when absent, and when the
        table was bad (reported), so the rest of the document can still be read."""
        built = self.section(cls, table or {}, where, rules=rules, errors=errors)
        return cls() if built is None else built
