"""The shared TOML validator: typed fields, rules, unknown keys with did-you-mean, every problem at once."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from edge.service.validation import (
    Validator,
    between,
    choice,
    did_you_mean,
    positive,
)


@dataclass(frozen=True, slots=True)
class Part:
    name: str
    rate_hz: float = 10.0
    count: int = 1
    enabled: bool = False
    file: Path | None = None
    gains: tuple[float, float] = (1.0, 2.0)
    ids: tuple[int, ...] = ()
    sizes: Mapping[str, float] = field(default_factory=dict)
    mode: str = "fast"

    def __post_init__(self) -> None:
        if self.count > 5 and self.enabled:
            raise ValueError("count > 5 cannot be enabled")


RULES = {
    (Part, "rate_hz"): positive,
    (Part, "count"): between(1, 10),
    (Part, "mode"): choice(("fast", "slow")),
}


def read(text: str, tmp_path: Path) -> tuple[Part | None, list[str]]:
    v = Validator(tmp_path / "x.toml", rules=RULES)
    part = v.section(Part, v.table(tomllib.loads(text), "part"), "part")
    return part, v.errors


def test_a_good_table_builds_its_dataclass_with_typed_values(tmp_path: Path) -> None:
    text = (
        '[part]\nname = "a"\nrate_hz = 5\ncount = 3\nenabled = true\nfile = "sub/f.bin"\n'
        "gains = [3, 4.5]\nids = [1, 2]\nsizes = { uav = 0.5 }\n"
    )
    part, errors = read(text, tmp_path)
    assert errors == []
    assert part == Part("a", 5.0, 3, True, tmp_path / "sub" / "f.bin", (3.0, 4.5), (1, 2), {"uav": 0.5})
    assert isinstance(part.rate_hz, float)


def test_every_problem_is_named_with_file_key_path_and_what_was_expected(tmp_path: Path) -> None:
    text = (
        '[part]\nrate_hz = -1\ncount = 2.5\nenabled = "yes"\ngains = [1]\nids = [1, "x"]\n'
        'sizes = { uav = "big" }\nmode = "fats"\nrat_hz = 3\n'
    )
    part, errors = read(text, tmp_path)
    assert part is None
    src = f"{tmp_path / 'x.toml'}: "
    assert errors == [
        src + "part.rat_hz: unknown key (did you mean 'rate_hz'?); expected one of: name, rate_hz, count, "
        "enabled, file, gains, ids, sizes, mode",
        src + "part.name: missing; expected a string",
        src + "part.rate_hz: expected a value > 0, got -1",
        src + "part.count: expected an integer, got a float 2.5",
        src + "part.enabled: expected a boolean, got a string 'yes'",
        src + "part.gains: expected an array of 2 numbers, got 1 values [1]",
        src + "part.ids[1]: expected an integer, got a string 'x'",
        src + "part.sizes.uav: expected a number, got a string 'big'",
        src + "part.mode: expected 'fast' or 'slow' (did you mean 'fast'?), got 'fats'",
    ]


def test_a_constructor_error_is_reported_at_the_table(tmp_path: Path) -> None:
    part, errors = read('[part]\nname = "a"\ncount = 6\nenabled = true\n', tmp_path)
    assert part is None and errors == [f"{tmp_path / 'x.toml'}: part: count > 5 cannot be enabled"]


def test_non_finite_numbers_and_non_tables_are_refused(tmp_path: Path) -> None:
    _, errors = read('[part]\nname = "a"\nrate_hz = nan\n', tmp_path)
    assert errors == [f"{tmp_path / 'x.toml'}: part.rate_hz: expected a finite number, got nan"]
    v = Validator("x.toml")
    assert v.table({"part": 3}, "part") is None and v.tables({"faults": {"a": 1}}, "faults") == []
    assert v.errors == [
        "x.toml: part: expected a table [part], got an integer 3",
        "x.toml: faults: expected an array of tables ([[faults]]), got a table {'a': 1}",
    ]


def test_overrides_fall_back_to_the_defaults_so_the_rest_can_be_read(tmp_path: Path) -> None:
    @dataclass(frozen=True)
    class Gains:
        kp: float = 1.0
        ki: float = 0.5

    v = Validator("x.toml")
    assert v.overrides(Gains, None, "core.gains") == Gains()
    assert v.overrides(Gains, {"ki": 2}, "core.gains") == Gains(1.0, 2.0)
    assert v.overrides(Gains, {"ki": "2"}, "core.gains") == Gains()
    assert v.errors == ["x.toml: core.gains.ki: expected a number, got a string '2'"]


def test_get_reads_one_key_with_its_default_or_reports_it_missing() -> None:
    v = Validator("x.toml")
    assert v.get({}, "runs", int, "", 1) == 1
    assert v.get({"runs": 0}, "runs", int, "", 1, rule=between(1, 9)) is None
    assert v.get({}, "kind", str) is None
    assert v.errors == [
        "x.toml: runs: expected a value in [1, 9], got 0",
        "x.toml: kind: missing; expected a string",
    ]


def test_did_you_mean_offers_the_closest_names_or_a_case_only_match() -> None:
    assert did_you_mean("goal_east_m", ["goal_e_m", "goal_n_m", "altitude_m"]) == (
        " (did you mean 'goal_e_m' or 'goal_n_m'?)"
    )
    assert did_you_mean("LOITER", ["Loiter", "land"]) == " (did you mean 'Loiter'?)"
    assert did_you_mean("zzz", ["fast", "slow"]) == ""


def test_one_of_names_the_unknown_value_and_the_known_ones() -> None:
    v = Validator("x.toml")
    assert v.one_of({}, "layout", ("line", "grid"), "layout", "vehicles", "line") == "line"
    assert v.one_of({"layout": "gird"}, "layout", ("line", "grid"), "layout", "vehicles") is None
    assert v.one_of({}, "kind", ("a",), "kind") is None
    assert v.errors == [
        "x.toml: vehicles.layout: unknown layout 'gird' (did you mean 'grid'?); known: line, grid",
        "x.toml: kind: missing; expected a string",
    ]


def test_did_you_mean_leaves_out_a_name_far_behind_the_nearest() -> None:
    assert did_you_mean("gust_sigma", ["mean_ned_mps", "gust_sigma_mps", "gust_tau_s"]) == (
        " (did you mean 'gust_sigma_mps'?)"
    )
    assert (
        did_you_mean("orgin_lat_deg", ["origin_lat_deg", "origin_lon_deg"])
        == " (did you mean 'origin_lat_deg'?)"
    )
    assert did_you_mean("x", []) == ""


def test_a_constructor_complaint_naming_a_field_is_reported_at_that_field() -> None:
    @dataclass(frozen=True)
    class Radio:
        sigma_m: float = 0.1
        path: tuple[float, ...] = ()

        def __post_init__(self) -> None:
            if self.sigma_m > 1:
                raise ValueError(f"Radio.sigma_m: expected at most 1 m, got {self.sigma_m}")
            if any(x < 0 for x in self.path):
                raise ValueError("path[0]: expected a distance >= 0")

    v = Validator("x.toml")
    assert v.overrides(Radio, {"sigma_m": 2}, "uwb") == Radio()
    assert v.overrides(Radio, {"path": [-1]}, "uwb") == Radio()
    assert v.errors == [
        "x.toml: uwb.sigma_m: expected at most 1 m, got 2.0",
        "x.toml: uwb.path[0]: expected a distance >= 0",
    ]


@dataclass(frozen=True, slots=True)
class Assembly:
    label: str
    main: Part
    spares: tuple[Part, ...] = ()
    extra: Part | None = None


def test_a_dataclass_field_is_read_from_its_table_with_every_nested_problem_at_its_path() -> None:
    v = Validator("x.toml", base_dir=Path("/base"), rules=RULES)
    good = tomllib.loads(
        'label = "a"\n[main]\nname = "m"\nfile = "f.bin"\n[[spares]]\nname = "s1"\n[[spares]]\nname = "s2"\n'
    )
    built = v.section(Assembly, good, "")
    assert v.errors == []
    assert built == Assembly("a", Part("m", file=Path("/base/f.bin")), (Part("s1"), Part("s2")))
    bad = tomllib.loads(
        'label = "a"\nextra = 3\n[main]\nnam = "m"\n[[spares]]\nname = "s"\ncount = 6\nenabled = true\n'
        '[[spares]]\nname = "t"\nrate_hz = 0\n'
    )
    assert v.section(Assembly, bad, "") is None
    assert v.errors == [
        "x.toml: main.nam: unknown key (did you mean 'name'?); expected one of: name, rate_hz, count, "
        "enabled, file, gains, ids, sizes, mode",
        "x.toml: main.name: missing; expected a string",
        "x.toml: spares[0]: count > 5 cannot be enabled",
        "x.toml: spares[1].rate_hz: expected a value > 0, got 0",
        "x.toml: extra: expected a table of Part's fields, got an integer 3",
    ]
