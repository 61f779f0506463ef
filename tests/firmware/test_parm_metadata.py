"""Every .parm file in firmware_configs/ardupilot/ checked against ArduCopter 4.5.3's own parameter metadata.

The metadata is the apm.pdef.xml that ArduPilot generates from its sources (param_parse.py), shipped in
the ardupilot_methodic_configurator wheel. Names must exist; values must sit inside the documented range,
be one of the documented codes for integer enums, and use only documented bits for bitmasks. The bench's
own type and range tables (hil/mavlink/params.py) are checked against the same metadata.
"""

from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

from hil.mavlink.params import ARDUPILOT_INTEGER_TYPES, DEFAULT_RANGES, MavParamType, ParameterStore

COPTER_TAG = "Copter-4.5.3"
PARM_DIR = Path(__file__).resolve().parents[2] / "firmware_configs" / "ardupilot"
PARM_FILES = sorted(PARM_DIR.glob("*.parm"))


@dataclass(frozen=True)
class ParamDoc:
    """What apm.pdef.xml documents for one parameter."""

    name: str
    range: tuple[float, float] | None
    codes: frozenset[float]
    bits: frozenset[int] | None
    increment: float | None
    read_only: bool


def _metadata_path() -> Path:
    """ArduCopter's apm.pdef.xml for COPTER_TAG inside the installed methodic-configurator distribution."""
    dist = importlib.metadata.distribution("ardupilot_methodic_configurator")
    candidates = sorted(
        str(f)
        for f in dist.files or []
        if f.name == "apm.pdef.xml" and "/vehicle_templates/ArduCopter/" in f"/{f}"
    )
    for rel in candidates:
        path = Path(str(dist.locate_file(rel)))
        with path.open(encoding="utf-8") as fh:
            head = fh.read(400)
        if f"Generated from git tag {COPTER_TAG}" in head:
            return path
    raise AssertionError(f"no ArduCopter apm.pdef.xml for {COPTER_TAG} among {candidates}")


def _float(text: str) -> float:
    return float(text.strip())


@cache
def copter_metadata() -> dict[str, ParamDoc]:
    root = ET.parse(_metadata_path()).getroot()
    docs: dict[str, ParamDoc] = {}
    # Vehicle parameters are named "ArduCopter:NAME"; library ones carry their full prefixed name.
    for param in root.iter("param"):
        name = param.get("name", "").split(":")[-1]
        fields = {f.get("name"): (f.text or "") for f in param.findall("field")}
        rng = None
        if "Range" in fields:
            lo, hi = fields["Range"].split()
            rng = (_float(lo), _float(hi))
        bits = None
        if "Bitmask" in fields:
            bits = frozenset(
                int(item.split(":", 1)[0]) for item in fields["Bitmask"].split(",") if item.strip()
            )
        codes = frozenset(_float(v.get("code", "")) for v in param.iter("value"))
        increment = _float(fields["Increment"]) if "Increment" in fields else None
        docs[name] = ParamDoc(name, rng, codes, bits, increment, fields.get("ReadOnly") == "True")
    return docs


def _fractional(x: float) -> bool:
    return x != math.floor(x)


def _integer_enum(doc: ParamDoc) -> bool:
    """Documented like an ArduPilot AP_Int enum: whole codes, no range, no fractional increment."""
    return (
        bool(doc.codes)
        and doc.range is None
        and not any(_fractional(c) for c in doc.codes)
        and not (doc.increment is not None and _fractional(doc.increment))
    )


@cache
def load(path: Path) -> ParameterStore:
    return ParameterStore.from_parm_file(path)


def parm_ids(path: Path) -> str:
    return path.name


def test_there_is_a_parm_file_to_check() -> None:
    assert PARM_FILES, f"no .parm files in {PARM_DIR}"


def test_the_metadata_is_arducopter_4_5_3() -> None:
    docs = copter_metadata()
    assert len(docs) > 1000
    assert {"GUID_TIMEOUT", "ATC_RAT_RLL_P", "BATT_FS_LOW_ACT", "RNGFND1_ORIENT"} <= set(docs)


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_every_name_exists_in_arducopter_metadata(path: Path) -> None:
    docs = copter_metadata()
    unknown = [n for n in load(path).names if n not in docs]
    assert unknown == [], f"{path.name}: not ArduCopter {COPTER_TAG} parameters: {unknown}"


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_no_read_only_parameter_is_set(path: Path) -> None:
    docs = copter_metadata()
    read_only = [n for n in load(path).names if n in docs and docs[n].read_only]
    assert read_only == []


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_values_are_inside_documented_ranges(path: Path) -> None:
    docs = copter_metadata()
    store = load(path)
    outside = []
    for name in store.names:
        doc = docs.get(name)
        if doc is None or doc.range is None:
            continue
        value = store.get(name)
        lo, hi = doc.range
        # A documented code outside the range is still valid (RTL_CONE_SLOPE 0 = disabled, range 0.5-10).
        if not (lo <= value <= hi or value in doc.codes):
            outside.append(f"{name}={value:g} not in {lo:g}..{hi:g}")
    assert outside == []


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_integer_enum_values_are_documented_codes(path: Path) -> None:
    docs = copter_metadata()
    store = load(path)
    wrong = []
    for name in store.names:
        doc = docs.get(name)
        # Codes on float parameters are suggestions (MOT_SPIN_ARM 0.1 "Default"), not a closed list.
        if (
            doc is None
            or doc.bits is not None
            or not doc.codes
            or store.mav_type(name) == MavParamType.REAL32
        ):
            continue
        value = store.get(name)
        in_range = doc.range is not None and doc.range[0] <= value <= doc.range[1]
        if value not in doc.codes and not in_range:
            wrong.append(f"{name}={value:g} not one of {sorted(doc.codes)}")
    assert wrong == []


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_bitmask_values_use_only_documented_bits(path: Path) -> None:
    docs = copter_metadata()
    store = load(path)
    wrong = []
    for name in store.names:
        doc = docs.get(name)
        if doc is None or doc.bits is None:
            continue
        value = store.get(name)
        mask = sum(1 << b for b in doc.bits)
        if value < 0 or _fractional(value) or int(value) & ~mask:
            undocumented = [b for b in range(32) if int(abs(value)) >> b & 1 and b not in doc.bits]
            wrong.append(f"{name}={value:g} sets undocumented bits {undocumented}")
    assert wrong == []


@pytest.mark.parametrize("path", PARM_FILES, ids=parm_ids)
def test_bitmask_and_integer_enum_parameters_are_typed_as_integers(path: Path) -> None:
    # ArduPilot stores every bitmask and whole-number enum in an AP_Int*; sending one as REAL32 would make
    # MAVSDK's get_param_int answer WrongType where a real ArduCopter answers the value.
    docs = copter_metadata()
    untyped = [
        n
        for n in load(path).names
        if n in docs
        and (docs[n].bits is not None or _integer_enum(docs[n]))
        and n not in ARDUPILOT_INTEGER_TYPES
    ]
    assert untyped == []


def test_integer_typed_parameters_have_no_fractional_metadata() -> None:
    docs = copter_metadata()
    wrong = []
    for name in ARDUPILOT_INTEGER_TYPES:
        doc = docs.get(name)
        if doc is None:
            wrong.append(f"{name}: not in the metadata")
            continue
        numbers = list(doc.codes) + (list(doc.range) if doc.range else [])
        if doc.increment is not None:
            numbers.append(doc.increment)
        if any(_fractional(x) for x in numbers):
            wrong.append(f"{name}: fractional codes, range or increment for an integer type")
    assert wrong == []


def test_default_set_ranges_are_the_documented_ranges() -> None:
    docs = copter_metadata()
    wrong = []
    for name, allowed in DEFAULT_RANGES.items():
        doc = docs.get(name)
        if doc is None or doc.range != (allowed.min, allowed.max):
            wrong.append(f"{name}: bench {allowed}, documented {doc.range if doc else 'nothing'}")
    assert wrong == []
