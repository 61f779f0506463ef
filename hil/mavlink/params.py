"""The virtual autopilot's parameters: loaded from an ArduPilot .parm file, typed and indexed like ArduPilot.

Types decide how clients read a value. ArduPilot stores each parameter as AP_Int8, AP_Int16, AP_Int32 or
AP_Float and sends every one of them in PARAM_VALUE's float field *cast* to float (5 goes out as 5.0f), with
param_type MAV_PARAM_TYPE_INT8/INT16/INT32/REAL32. MAVSDK sees MAV_AUTOPILOT_ARDUPILOTMEGA in the heartbeat,
decodes with that cast convention (PX4's is bytewise), and keys its typed API on param_type:
`get_param_int` accepts INT8/16/32 and answers WrongType for REAL32, `get_param_float` only REAL32, and a set
succeeds only when the echoed PARAM_VALUE has the same type and value as what it sent. So each parameter
here carries the type ArduPilot Copter 4.5 gives it (table `ARDUPILOT_INTEGER_TYPES`, taken from the
`AP_Int*` declarations in ArduPilot's sources; everything else is AP_Float, i.e. REAL32).

Index order is sorted by name, so it is stable for a given file (ArduPilot's own order follows its internal
key table, which a client must not rely on either).
"""

from __future__ import annotations

import difflib
import enum
import logging
import math
import os
import re
import struct
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from hil.errors import ParamFileError
from hil.sim.autopilot_api import ACCEPTED, MavResult, Outcome

log = logging.getLogger(__name__)

# MAVLink's param_id is char[16]: exactly 16 characters go out without a terminating NUL.
PARAM_ID_LEN = 16

_NAME_RE = re.compile(r"[A-Z0-9_]+")


class MavParamType(enum.IntEnum):
    """MAV_PARAM_TYPE values ArduPilot uses for its four storage types."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


_INT_LIMITS: dict[MavParamType, tuple[int, int]] = {
    MavParamType.INT8: (-(2**7), 2**7 - 1),
    MavParamType.INT16: (-(2**15), 2**15 - 1),
    MavParamType.INT32: (-(2**31), 2**31 - 1),
}


def _int8(*names: str) -> dict[str, MavParamType]:
    return dict.fromkeys(names, MavParamType.INT8)


def _int16(*names: str) -> dict[str, MavParamType]:
    return dict.fromkeys(names, MavParamType.INT16)


def _int32(*names: str) -> dict[str, MavParamType]:
    return dict.fromkeys(names, MavParamType.INT32)


# ArduCopter 4.5 storage types of the integer parameters the bench files use (ArduCopter/Parameters.h,
# AP_Arming.h, AP_BattMonitor_Params.h, AP_RangeFinder_Params.h, AC_Fence.h, GCS.h ...). A name missing
# here is REAL32. tests/firmware/test_parm_metadata.py checks that every bitmask or integer-enum parameter
# of every firmware_configs/ardupilot/*.parm is listed, and that no listed one has fractional metadata.
ARDUPILOT_INTEGER_TYPES: Mapping[str, MavParamType] = {
    **_int8(
        "AHRS_EKF_TYPE",
        "ARMING_RUDDER",
        "ATC_ANGLE_BOOST",
        "ATC_RATE_FF_ENAB",
        "AVOID_ENABLE",
        "BATT_FS_CRT_ACT",
        "BATT_FS_LOW_ACT",
        "BATT_FS_VOLTSRC",
        "BATT_LOW_TIMER",
        "BATT_MONITOR",
        "BRD_SAFETY_DEFLT",
        "COMPASS_ENABLE",
        "DISARM_DELAY",
        "EK3_ENABLE",
        "EK3_RNG_USE_HGT",
        "EK3_SRC1_POSXY",
        "EK3_SRC1_POSZ",
        "EK3_SRC1_VELXY",
        "EK3_SRC1_VELZ",
        "EK3_SRC1_YAW",
        "FENCE_ACTION",
        "FENCE_ENABLE",
        "FENCE_TYPE",
        "FLTMODE_CH",
        "FRAME_CLASS",
        "FRAME_TYPE",
        "FS_CRASH_CHECK",
        "FS_EKF_ACTION",
        "FS_GCS_ENABLE",
        "FS_THR_ENABLE",
        "FS_VIBE_ENABLE",
        "GPS_TYPE",
        "INITIAL_MODE",
        "LAND_REPOSITION",
        "MOT_HOVER_LEARN",
        "PRX1_ORIENT",
        "PRX1_TYPE",
        "RNGFND1_ADDR",
        "RNGFND1_GNDCLEAR",
        "RNGFND1_ORIENT",
        "RNGFND1_TYPE",
        "RTL_ALT_TYPE",
        "SERIAL0_PROTOCOL",
        "SERIAL1_PROTOCOL",
        "SYSID_ENFORCE",
        "WPNAV_RFND_USE",
        "WP_YAW_BEHAVIOR",
    ),
    **_int16(
        "ANGLE_MAX",
        "GPS_RATE_MS",
        "LAND_ALT_LOW",
        "LAND_SPEED",
        "LAND_SPEED_HIGH",
        "MOT_PWM_MAX",
        "MOT_PWM_MIN",
        "PILOT_ACCEL_Z",
        "PILOT_SPEED_DN",
        "PILOT_SPEED_UP",
        "RNGFND1_MAX_CM",
        "RNGFND1_MIN_CM",
        "RTL_ALT_FINAL",
        "RTL_SPEED",
        "SERVO1_FUNCTION",
        "SERVO2_FUNCTION",
        "SERVO3_FUNCTION",
        "SERVO4_FUNCTION",
        "SR0_EXT_STAT",
        "SR0_EXTRA1",
        "SR0_EXTRA2",
        "SR0_EXTRA3",
        "SR0_PARAMS",
        "SR0_POSITION",
        "SR1_EXT_STAT",
        "SR1_EXTRA1",
        "SR1_EXTRA2",
        "SR1_EXTRA3",
        "SR1_PARAMS",
        "SR1_POSITION",
        "SYSID_MYGCS",
        "SYSID_THISMAV",
    ),
    **_int32(
        "ARMING_CHECK",
        "BATT_CAPACITY",
        "FS_OPTIONS",
        "RTL_ALT",
        "RTL_LOIT_TIME",
        "SERIAL1_BAUD",
    ),
}


@dataclass(frozen=True, slots=True)
class ParamRange:
    """Inclusive bounds a set must respect."""

    min: float
    max: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min) and math.isfinite(self.max) and self.min <= self.max):
            raise ValueError(f"bad parameter range {self.min}..{self.max}")

    def __contains__(self, value: float) -> bool:
        return self.min <= value <= self.max

    def __str__(self) -> str:
        return f"{self.min:g}..{self.max:g}"


# Ranges the bench enforces on the parameters its autopilot acts on, each the documented range of
# ArduCopter 4.5 (apm.pdef.xml; the metadata test checks they agree). ArduPilot itself only documents
# these and lets a GCS write anything; refusing here keeps a mistyped GUID_TIMEOUT of 30 from silently
# disabling the stale-setpoint failsafe on the bench.
DEFAULT_RANGES: Mapping[str, ParamRange] = {
    "ANGLE_MAX": ParamRange(1000, 8000),
    "DISARM_DELAY": ParamRange(0, 127),
    "FENCE_ALT_MAX": ParamRange(10, 1000),
    "FENCE_RADIUS": ParamRange(30, 10000),
    "FS_GCS_TIMEOUT": ParamRange(2, 120),
    "GUID_TIMEOUT": ParamRange(0.1, 5),
    "LAND_SPEED": ParamRange(30, 200),
    "LAND_SPEED_HIGH": ParamRange(0, 500),
    "MOT_THST_HOVER": ParamRange(0.2, 0.8),
    "PILOT_SPEED_DN": ParamRange(0, 500),
    "PILOT_SPEED_UP": ParamRange(50, 500),
    "RTL_ALT": ParamRange(200, 300000),
    "RTL_ALT_FINAL": ParamRange(0, 1000),
    "RTL_SPEED": ParamRange(0, 2000),
    "SYSID_MYGCS": ParamRange(1, 255),
    "SYSID_THISMAV": ParamRange(1, 255),
    "WPNAV_ACCEL": ParamRange(50, 500),
    "WPNAV_RADIUS": ParamRange(5, 1000),
    "WPNAV_SPEED": ParamRange(20, 2000),
    "WPNAV_SPEED_DN": ParamRange(10, 500),
    "WPNAV_SPEED_UP": ParamRange(10, 1000),
}


@dataclass(frozen=True, slots=True)
class ParamEntry:
    """One parameter as PARAM_VALUE carries it."""

    name: str
    value: float
    mav_type: MavParamType
    index: int


ChangeListener = Callable[[str, float], None]


def _to_float32(value: float) -> float | None:
    """The value as a 32-bit float holds it (what goes on the wire), or None when it does not fit."""
    try:
        out: float = struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return None
    return out


def _cast_like_ardupilot(value: float) -> int:
    """AP_Param::set_float for integer types: add 0.01 away from zero, then truncate (C conversion)."""
    return int(value + (0.01 if value >= 0 else -0.01))


def _check_name(name: str) -> str | None:
    """Why a name cannot be a parameter id, or None when it can."""
    if len(name) > PARAM_ID_LEN:
        return f"name {name!r} is {len(name)} characters, longer than MAVLink's {PARAM_ID_LEN}"
    if not _NAME_RE.fullmatch(name):
        return f"name {name!r} is not made of A-Z, 0-9 and _ like ArduPilot's"
    return None


def _check_value(
    name: str, value: float, mav_type: MavParamType, ranges: Mapping[str, ParamRange]
) -> tuple[float | None, str]:
    """The value as it would be stored, or None and why it cannot be."""
    if not math.isfinite(value):
        return None, f"{name} value {value} is not finite"
    stored: float | None
    if mav_type == MavParamType.REAL32:
        stored = _to_float32(value)
        if stored is None:
            return None, f"{name} value {value:g} does not fit a 32-bit float"
    else:
        lo, hi = _INT_LIMITS[mav_type]
        cast = _cast_like_ardupilot(value)
        if not lo <= cast <= hi:
            return None, f"{name} value {value:g} outside {mav_type.name} {lo}..{hi}"
        stored = float(cast)
    allowed = ranges.get(name)
    if allowed is not None and stored not in allowed:
        return None, f"{name} value {value:g} outside {allowed}"
    return stored, ""


class ParameterStore:
    """A vehicle's parameters by name and by index, with the validation PARAM_SET goes through.

    Values are held as the wire holds them (float32 for REAL32, whole numbers for integer types), so what
    `get` returns is exactly what PARAM_VALUE reports.
    """

    def __init__(
        self,
        values: Mapping[str, float],
        *,
        types: Mapping[str, MavParamType] | None = None,
        ranges: Mapping[str, ParamRange] | None = None,
        source: str = "<values>",
    ) -> None:
        type_table = ARDUPILOT_INTEGER_TYPES if types is None else types
        self._ranges: Mapping[str, ParamRange] = DEFAULT_RANGES if ranges is None else dict(ranges)
        self._names: tuple[str, ...] = tuple(sorted(values))
        self._index: dict[str, int] = {n: i for i, n in enumerate(self._names)}
        self._types: dict[str, MavParamType] = {
            n: type_table.get(n, MavParamType.REAL32) for n in self._names
        }
        self._values: dict[str, float] = {}
        for name in self._names:
            problem = _check_name(name)
            if problem is not None:
                raise ParamFileError(f"{source}: {problem}")
            stored, problem = self._validate(name, values[name])
            if stored is None:
                raise ParamFileError(f"{source}: {problem}")
            self._values[name] = stored
        self._listeners: list[ChangeListener] = []
        self.source = source

    @classmethod
    def from_parm_file(
        cls,
        path: str | os.PathLike[str],
        *,
        types: Mapping[str, MavParamType] | None = None,
        ranges: Mapping[str, ParamRange] | None = None,
    ) -> ParameterStore:
        """Load a Mission Planner / MAVProxy parameter file: `NAME,VALUE` or `NAME VALUE` lines, `#` comments.

        Raises ParamFileError naming the file, the line and the problem.
        """
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ParamFileError(f"{p}: cannot read parameter file: {exc.strerror or exc}") from None
        except UnicodeDecodeError as exc:
            raise ParamFileError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None

        type_table = ARDUPILOT_INTEGER_TYPES if types is None else types
        range_table = DEFAULT_RANGES if ranges is None else ranges
        values: dict[str, float] = {}
        first_line: dict[str, int] = {}
        for lineno, raw in enumerate(text.splitlines(), start=1):
            where = f"{p}:{lineno}"
            # Comments run to the end of the line; names and numbers never contain '#'.
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = [f.strip() for f in line.split(",")] if "," in line else line.split()
            if len(fields) != 2 or not all(fields):
                raise ParamFileError(f"{where}: expected 'NAME,VALUE' or 'NAME VALUE', got {raw.strip()!r}")
            name, value_text = fields
            problem = _check_name(name)
            if problem is not None:
                raise ParamFileError(f"{where}: {problem}")
            if name in first_line:
                raise ParamFileError(
                    f"{where}: duplicate parameter {name} (first on line {first_line[name]})"
                )
            try:
                value = float(value_text)
            except ValueError:
                raise ParamFileError(f"{where}: {name} value {value_text!r} is not a number") from None
            mav_type = type_table.get(name, MavParamType.REAL32)
            if mav_type != MavParamType.REAL32 and math.isfinite(value) and value != math.floor(value):
                # A set may truncate like ArduPilot does, but a fraction in the file is a typo.
                raise ParamFileError(
                    f"{where}: {name} is an {mav_type.name} parameter; {value_text} is not whole"
                )
            stored, problem = _check_value(name, value, mav_type, range_table)
            if stored is None:
                raise ParamFileError(f"{where}: {problem}")
            values[name] = value
            first_line[name] = lineno
        if not values:
            raise ParamFileError(f"{p}: no parameters in the file")
        return cls(values, types=type_table, ranges=range_table, source=str(p))

    # -- lookup ---------------------------------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        """All names in index order."""
        return self._names

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def get(self, name: str) -> float:
        """The value; KeyError (with close matches) for an unknown name."""
        try:
            return self._values[name]
        except KeyError:
            raise KeyError(self._unknown(name)) from None

    def get_or(self, name: str, default: float) -> float:
        return self._values.get(name, default)

    def mav_type(self, name: str) -> MavParamType:
        try:
            return self._types[name]
        except KeyError:
            raise KeyError(self._unknown(name)) from None

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(self._unknown(name)) from None

    def entry(self, name: str) -> ParamEntry:
        i = self.index(name)
        return ParamEntry(name, self._values[name], self._types[name], i)

    def by_index(self, i: int) -> ParamEntry:
        """The parameter at index i (0 <= i < len); IndexError otherwise (no negative indexing)."""
        if not 0 <= i < len(self._names):
            raise IndexError(f"parameter index {i} outside 0..{len(self._names) - 1} of {self.source}")
        name = self._names[i]
        return ParamEntry(name, self._values[name], self._types[name], i)

    def as_dict(self) -> dict[str, float]:
        return dict(self._values)

    # -- change ---------------------------------------------------------------------------------------

    def set(self, name: str, value: float) -> Outcome:
        """Set a value as PARAM_SET would; listeners hear of real changes only."""
        if name not in self._index:
            return Outcome(MavResult.FAILED, self._unknown(name, where=False))
        stored, problem = self._validate(name, value)
        if stored is None:
            return Outcome(MavResult.DENIED, problem)
        if stored == self._values[name]:
            return ACCEPTED
        self._values[name] = stored
        log.info("parameter %s set to %g (%s)", name, stored, self.source)
        for listener in tuple(self._listeners):
            listener(name, stored)
        return ACCEPTED

    def on_change(self, callback: ChangeListener) -> Callable[[], None]:
        """Call `callback(name, new_value)` after each change; returns a function that unsubscribes."""
        self._listeners.append(callback)

        def unsubscribe() -> None:
            if callback in self._listeners:
                self._listeners.remove(callback)

        return unsubscribe

    # -- helpers --------------------------------------------------------------------------------------

    def _validate(self, name: str, value: float) -> tuple[float | None, str]:
        return _check_value(name, value, self._types[name], self._ranges)

    def _unknown(self, name: str, *, where: bool = True) -> str:
        # The short form (no file) is what a refused PARAM_SET reports in a 50-character STATUSTEXT.
        close = difflib.get_close_matches(name, self._names, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        source = f" in {self.source}" if where else ""
        return f"unknown parameter {name!r}{source}{hint}"
