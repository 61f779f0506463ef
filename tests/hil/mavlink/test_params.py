"""ParameterStore: loading .parm files (the bench's own and broken ones), lookup, index order, set rules."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from hil.errors import ParamFileError
from hil.mavlink.params import (
    ARDUPILOT_INTEGER_TYPES,
    MavParamType,
    ParameterStore,
    ParamRange,
)
from hil.sim.autopilot_api import MavResult

BENCH_PARM = Path(__file__).resolve().parents[3] / "firmware_configs" / "ardupilot" / "f450_bench.parm"

# What the virtual autopilot reads (the list, with BRD_SAFETY_DEFLT for the removed BRD_SAFETYENABLE
# and BATT_FS_LOW_ACT / BATT_FS_CRT_ACT for the FS_BATT_ENABLE that Copter 4.5 no longer has).
_READ_BY_AUTOPILOT = """
SYSID_THISMAV SYSID_MYGCS FRAME_CLASS FRAME_TYPE GUID_TIMEOUT FS_GCS_ENABLE FS_GCS_TIMEOUT FS_OPTIONS
FS_THR_ENABLE BATT_CAPACITY BATT_LOW_VOLT BATT_CRT_VOLT BATT_FS_LOW_ACT BATT_FS_CRT_ACT WPNAV_SPEED
WPNAV_SPEED_UP WPNAV_SPEED_DN WPNAV_ACCEL WPNAV_RADIUS LAND_SPEED LAND_SPEED_HIGH LAND_ALT_LOW
PILOT_SPEED_UP PILOT_SPEED_DN RTL_ALT RTL_SPEED RTL_ALT_FINAL RTL_LOIT_TIME DISARM_DELAY ARMING_CHECK
ANGLE_MAX PSC_POSXY_P PSC_VELXY_P PSC_VELXY_I PSC_VELXY_D PSC_POSZ_P PSC_VELZ_P PSC_ACCZ_P PSC_ACCZ_I
ATC_ANG_RLL_P ATC_ANG_PIT_P ATC_ANG_YAW_P ATC_RAT_RLL_P ATC_RAT_RLL_I ATC_RAT_RLL_D ATC_RAT_PIT_P
ATC_RAT_PIT_I ATC_RAT_PIT_D ATC_RAT_YAW_P ATC_RAT_YAW_I MOT_THST_HOVER FENCE_ENABLE FENCE_RADIUS
FENCE_ALT_MAX RNGFND1_TYPE RNGFND1_MIN_CM RNGFND1_MAX_CM RNGFND1_ORIENT PRX1_TYPE BRD_SAFETY_DEFLT
"""
READ_BY_AUTOPILOT = _READ_BY_AUTOPILOT.split()


def f32(x: float) -> float:
    out: float = struct.unpack("<f", struct.pack("<f", x))[0]
    return out


def write_parm(tmp_path: Path, text: str, name: str = "bad.parm") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def bench() -> ParameterStore:
    return ParameterStore.from_parm_file(BENCH_PARM)


# -- the bench's own file ---------------------------------------------------------------------------------


def test_bench_parm_file_loads_with_every_parameter_the_autopilot_reads(bench: ParameterStore) -> None:
    missing = [n for n in READ_BY_AUTOPILOT if n not in bench]
    assert missing == []
    assert 80 <= len(bench) <= 150


def test_bench_parm_file_holds_the_values_the_design_asks_for(bench: ParameterStore) -> None:
    assert bench.get("FRAME_CLASS") == 1  # quad
    assert bench.get("FRAME_TYPE") == 1  # X
    assert bench.get("GUID_TIMEOUT") == 3
    assert bench.get("FS_GCS_ENABLE") == 5  # Land
    assert bench.get("RNGFND1_ORIENT") == 25  # down
    assert bench.get("RNGFND1_MIN_CM") == 20
    assert bench.get("RNGFND1_MAX_CM") == 765
    assert bench.get("MOT_THST_HOVER") == f32(0.41)


def test_bench_parameters_carry_ardupilot_storage_types(bench: ParameterStore) -> None:
    assert bench.mav_type("FRAME_CLASS") == MavParamType.INT8
    assert bench.mav_type("SYSID_THISMAV") == MavParamType.INT16
    assert bench.mav_type("RTL_ALT") == MavParamType.INT32
    assert bench.mav_type("GUID_TIMEOUT") == MavParamType.REAL32
    assert bench.mav_type("WPNAV_SPEED") == MavParamType.REAL32


def test_index_order_is_sorted_by_name_and_round_trips(bench: ParameterStore) -> None:
    assert list(bench.names) == sorted(bench.names)
    assert list(bench) == list(bench.names)
    for i, name in enumerate(bench.names):
        assert bench.index(name) == i
        entry = bench.by_index(i)
        assert (entry.name, entry.index, entry.value) == (name, i, bench.get(name))


def test_index_order_does_not_depend_on_file_order(tmp_path: Path) -> None:
    a = ParameterStore.from_parm_file(write_parm(tmp_path, "ZED,1\nALPHA,2\nMID,3\n", "a.parm"))
    b = ParameterStore.from_parm_file(write_parm(tmp_path, "MID,3\nZED,1\nALPHA,2\n", "b.parm"))
    assert a.names == b.names == ("ALPHA", "MID", "ZED")


def test_by_index_outside_the_table_raises_index_error(bench: ParameterStore) -> None:
    with pytest.raises(IndexError, match=str(len(bench))):
        bench.by_index(len(bench))
    with pytest.raises(IndexError):
        bench.by_index(-1)


def test_get_of_an_unknown_name_suggests_close_names(bench: ParameterStore) -> None:
    with pytest.raises(KeyError, match="GUID_TIMEOUT"):
        bench.get("GUID_TIMOUT")
    assert bench.get_or("GUID_TIMOUT", 7.0) == 7.0
    assert bench.get_or("GUID_TIMEOUT", 7.0) == 3.0


# -- file formats -----------------------------------------------------------------------------------------


def test_comma_space_and_tab_lines_with_comments_all_parse(tmp_path: Path) -> None:
    path = write_parm(
        tmp_path,
        "# header\n\nGUID_TIMEOUT,3  # why\nWPNAV_SPEED 500\nFRAME_CLASS\t1\n  RTL_ALT , 1500 \n",
    )
    store = ParameterStore.from_parm_file(path)
    assert store.as_dict() == {
        "FRAME_CLASS": 1.0,
        "GUID_TIMEOUT": 3.0,
        "RTL_ALT": 1500.0,
        "WPNAV_SPEED": 500.0,
    }


def test_a_sixteen_character_name_is_allowed(tmp_path: Path) -> None:
    store = ParameterStore.from_parm_file(write_parm(tmp_path, "ABCDEFGHIJKLMNOP,1\n"))
    assert store.names == ("ABCDEFGHIJKLMNOP",)


# -- broken files: every error names the file and the line ------------------------------------------------


@pytest.mark.parametrize(
    ("text", "line", "problem"),
    [
        ("GUID_TIMEOUT,3\nJUSTANAME\n", 2, "expected 'NAME,VALUE'"),
        ("GUID_TIMEOUT,3,9\n", 1, "expected 'NAME,VALUE'"),
        ("GUID_TIMEOUT,\n", 1, "expected 'NAME,VALUE'"),
        ("GUID_TIMEOUT,three\n", 1, "'three' is not a number"),
        ("WPNAV_SPEED,500\n# c\nWPNAV_SPEED,600\n", 3, "duplicate parameter WPNAV_SPEED (first on line 1)"),
        ("ABCDEFGHIJKLMNOPQ,1\n", 1, "17 characters, longer than MAVLink's 16"),
        ("guid_timeout,3\n", 1, "not made of A-Z, 0-9 and _"),
        ("WPNAV_SPEED,nan\n", 1, "WPNAV_SPEED value nan is not finite"),
        ("WPNAV_SPEED,inf\n", 1, "WPNAV_SPEED value inf is not finite"),
        ("WPNAV_SPEED,1e39\n", 1, "does not fit a 32-bit float"),
        ("FRAME_CLASS,1.5\n", 1, "FRAME_CLASS is an INT8 parameter; 1.5 is not whole"),
        ("FRAME_CLASS,200\n", 1, "FRAME_CLASS value 200 outside INT8 -128..127"),
        ("GUID_TIMEOUT,30\n", 1, "GUID_TIMEOUT value 30 outside 0.1..5"),
    ],
)
def test_a_broken_line_is_reported_with_file_line_and_problem(
    tmp_path: Path, text: str, line: int, problem: str
) -> None:
    path = write_parm(tmp_path, text)
    with pytest.raises(ParamFileError) as err:
        ParameterStore.from_parm_file(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line}: ")
    assert problem in message


def test_a_missing_file_is_reported_with_its_path(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.parm"
    with pytest.raises(ParamFileError, match=r"nowhere\.parm: cannot read parameter file"):
        ParameterStore.from_parm_file(path)


def test_a_file_without_parameters_is_refused(tmp_path: Path) -> None:
    path = write_parm(tmp_path, "# only comments\n\n")
    with pytest.raises(ParamFileError, match=r"bad\.parm: no parameters"):
        ParameterStore.from_parm_file(path)


def test_a_file_that_is_not_utf8_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bin.parm"
    path.write_bytes(b"GUID_TIMEOUT,3\n\xff\xfe\n")
    with pytest.raises(ParamFileError, match=r"bin\.parm: not UTF-8"):
        ParameterStore.from_parm_file(path)


def test_a_bad_name_given_in_code_is_refused_with_its_source() -> None:
    with pytest.raises(ParamFileError, match="<test>: name 'bad name'"):
        ParameterStore({"bad name": 1.0}, source="<test>")


# -- set --------------------------------------------------------------------------------------------------


def test_an_accepted_set_changes_the_value_and_tells_listeners(bench: ParameterStore) -> None:
    heard: list[tuple[str, float]] = []
    bench.on_change(lambda name, value: heard.append((name, value)))
    outcome = bench.set("GUID_TIMEOUT", 1.5)
    assert outcome.accepted
    assert bench.get("GUID_TIMEOUT") == 1.5
    assert heard == [("GUID_TIMEOUT", 1.5)]


def test_setting_the_value_already_held_is_accepted_without_telling_listeners(bench: ParameterStore) -> None:
    heard: list[str] = []
    bench.on_change(lambda name, value: heard.append(name))
    assert bench.set("GUID_TIMEOUT", 3.0).accepted
    assert heard == []


def test_an_unsubscribed_listener_hears_nothing(bench: ParameterStore) -> None:
    heard: list[str] = []
    unsubscribe = bench.on_change(lambda name, value: heard.append(name))
    unsubscribe()
    unsubscribe()  # twice is harmless
    bench.set("GUID_TIMEOUT", 2.0)
    assert heard == []


def test_a_set_of_an_unknown_name_fails_with_a_suggestion(bench: ParameterStore) -> None:
    outcome = bench.set("GUID_TIMOUT", 2.0)
    assert outcome.result == MavResult.FAILED
    assert "unknown parameter 'GUID_TIMOUT'" in outcome.reason
    assert "did you mean GUID_TIMEOUT" in outcome.reason


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_set_is_denied_and_changes_nothing(bench: ParameterStore, value: float) -> None:
    outcome = bench.set("WPNAV_SPEED", value)
    assert outcome.result == MavResult.DENIED
    assert "WPNAV_SPEED" in outcome.reason and "not finite" in outcome.reason
    assert bench.get("WPNAV_SPEED") == 500


def test_a_set_outside_the_range_table_is_denied_and_changes_nothing(bench: ParameterStore) -> None:
    outcome = bench.set("GUID_TIMEOUT", 7.0)
    assert outcome.result == MavResult.DENIED
    assert outcome.reason == "GUID_TIMEOUT value 7 outside 0.1..5"
    assert bench.get("GUID_TIMEOUT") == 3.0
    assert bench.set("GUID_TIMEOUT", 0.1).accepted
    assert bench.set("GUID_TIMEOUT", 5.0).accepted


def test_a_set_outside_the_integer_type_is_denied(bench: ParameterStore) -> None:
    outcome = bench.set("FRAME_CLASS", 128)
    assert outcome.result == MavResult.DENIED
    assert "INT8 -128..127" in outcome.reason
    assert bench.get("FRAME_CLASS") == 1


def test_an_integer_set_is_cast_the_way_ardupilot_casts_it(bench: ParameterStore) -> None:
    # AP_Param::set_float adds 0.01 away from zero, then truncates.
    assert bench.set("DISARM_DELAY", 4.995).accepted
    assert bench.get("DISARM_DELAY") == 5
    assert bench.set("DISARM_DELAY", 4.7).accepted
    assert bench.get("DISARM_DELAY") == 4


def test_a_float_set_is_held_as_the_float32_the_wire_carries(bench: ParameterStore) -> None:
    assert bench.set("WPNAV_SPEED", 123.456).accepted
    assert bench.get("WPNAV_SPEED") == f32(123.456)


def test_custom_types_and_ranges_replace_the_defaults() -> None:
    store = ParameterStore(
        {"MY_INT": 3, "MY_FLOAT": 0.5},
        types={"MY_INT": MavParamType.INT16},
        ranges={"MY_FLOAT": ParamRange(0, 1)},
    )
    assert store.mav_type("MY_INT") == MavParamType.INT16
    assert store.mav_type("MY_FLOAT") == MavParamType.REAL32
    assert store.set("MY_FLOAT", 2).result == MavResult.DENIED
    # GUID_TIMEOUT's default range is not in the custom table, so it does not apply.
    assert "GUID_TIMEOUT" not in store
    assert store.set("MY_INT", 40000).result == MavResult.DENIED


def test_the_integer_type_table_only_names_integer_types() -> None:
    assert set(ARDUPILOT_INTEGER_TYPES.values()) <= {
        MavParamType.INT8,
        MavParamType.INT16,
        MavParamType.INT32,
    }


def test_a_range_must_be_ordered_and_finite() -> None:
    with pytest.raises(ValueError, match=r"bad parameter range 2\.\.1"):
        ParamRange(2, 1)
    with pytest.raises(ValueError):
        ParamRange(0, math.inf)
