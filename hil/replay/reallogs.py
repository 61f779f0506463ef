"""Flight logs not made by this project: PX4 ULog (pyulog), ArduPilot .tlog and .bin (pymavlink), imported
as core inputs, run through the edge's altitude filter and compared with the flight controller's own
estimate (EKF2 `vehicle_local_position.z`, ArduPilot LOCAL_POSITION_NED.z or the EKF's XKF1/NKF1.PD).

Alignment: the flight controller's z is relative to its own origin, the filter's height to
`ground_alt_msl_m`; that is chosen so that the two agree at the filter's first estimate (the GPS
altitude of the first fix plus the EKF's z then). The report gives the RMS of (filter height - EKF
height) over every EKF sample after that, and the same with the mean offset removed. A log without a
topic the comparison needs is reported as such (`missing`), never a crash; a log without a downward
rangefinder is compared on GPS, baro and IMU and says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from edge.core.estimation import AltitudeFilter, AltitudeFilterParams
from edge.core.types import (
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    GpsFix,
    ImuReading,
    RangeReading,
)
from hil.replay.flight import LINK_RECEIVED, ReplayError, read_tlog

NS: Final = 1_000_000_000
AltInput = GpsFix | BaroReading | ImuReading | AttitudeReading | RangeReading


@dataclass(slots=True)
class FlightInputs:
    """Time-ordered altitude-filter inputs and the flight controller's own height (up, m)."""

    path: Path
    format: str
    inputs: list[AltInput] = field(default_factory=list)
    reference: list[tuple[int, float]] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)  # what was found, with counts
    missing: list[str] = field(default_factory=list)  # what the comparison needed and did not find
    notes: list[str] = field(default_factory=list)


@dataclass(slots=True)
class AltitudeComparison:
    log: str
    format: str
    compared: bool
    samples: int = 0
    rms_m: float | None = None
    rms_debiased_m: float | None = None
    mean_offset_m: float | None = None
    max_abs_m: float | None = None
    duration_s: float | None = None
    topics: dict[str, int] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def _euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX) of a unit quaternion (PX4's q[0..3] is w, x, y, z)."""
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


# ----------------------------------------------------------------------------- PX4 ULog
def import_ulog(path: Path) -> FlightInputs:
    from pyulog import ULog

    wanted = [
        "vehicle_gps_position",
        "sensor_gps",
        "vehicle_air_data",
        "sensor_combined",
        "vehicle_attitude",
        "distance_sensor",
        "vehicle_local_position",
    ]
    try:
        ulog = ULog(str(path), wanted)
    except Exception as exc:
        # pyulog raises bare exceptions (struct errors, "Invalid file format") on a non-ULog file.
        raise ReplayError(f"{path}: not a readable ULog file: {type(exc).__name__}: {exc}") from None
    out = FlightInputs(path, "ulog")
    data: dict[str, dict[str, Any]] = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in data:
            data[d.name] = d.data
            out.topics[d.name] = len(d.data["timestamp"])
    gps_name = next((n for n in ("vehicle_gps_position", "sensor_gps") if n in data), None)
    if gps_name is None:
        out.missing.append("vehicle_gps_position (or sensor_gps)")
    else:
        out.inputs += _ulog_gps(data[gps_name])
    if "vehicle_local_position" not in data:
        out.missing.append("vehicle_local_position (EKF2's estimate to compare with)")
    else:
        lp = data["vehicle_local_position"]
        valid = lp["z_valid"] if "z_valid" in lp else np.ones(len(lp["z"]))
        out.reference = [
            (int(t) * 1000, -float(z))
            for t, z, ok in zip(lp["timestamp"], lp["z"], valid, strict=True)
            if ok and math.isfinite(z)
        ]
    if "vehicle_air_data" in data:
        a = data["vehicle_air_data"]
        out.inputs += [
            BaroReading(int(t) * 1000, float(p), float(c))
            for t, p, c in zip(a["timestamp"], a["baro_pressure_pa"], a["baro_temp_celcius"], strict=True)
        ]
    else:
        out.notes.append("no vehicle_air_data: no barometer")
    if "sensor_combined" in data:
        s = data["sensor_combined"]
        acc = [s[f"accelerometer_m_s2[{i}]"] for i in range(3)]
        gyr = [s[f"gyro_rad[{i}]"] for i in range(3)]
        rel = s.get("accelerometer_timestamp_relative", np.zeros(len(s["timestamp"])))
        out.inputs += [
            ImuReading(
                (int(t) + int(r)) * 1000,
                (float(acc[0][k]), float(acc[1][k]), float(acc[2][k])),
                (float(gyr[0][k]), float(gyr[1][k]), float(gyr[2][k])),
            )
            for k, (t, r) in enumerate(zip(s["timestamp"], rel, strict=True))
        ]
    else:
        out.notes.append("no sensor_combined: no IMU (constant-velocity predict)")
    if "vehicle_attitude" in data:
        q = data["vehicle_attitude"]
        out.inputs += [
            AttitudeReading(
                int(t) * 1000,
                _euler(float(q["q[0]"][k]), float(q["q[1]"][k]), float(q["q[2]"][k]), float(q["q[3]"][k])),
                (0.0, 0.0, 0.0),
            )
            for k, t in enumerate(q["timestamp"])
        ]
    if "distance_sensor" in data:
        r = data["distance_sensor"]
        out.inputs += [
            RangeReading(int(t) * 1000, float(d), float(lo), float(hi), "ulog", max(0, int(qual)))
            for t, d, lo, hi, qual in zip(
                r["timestamp"],
                r["current_distance"],
                r["min_distance"],
                r["max_distance"],
                r.get("signal_quality", np.zeros(len(r["timestamp"]))),
                strict=True,
            )
        ]
    else:
        out.notes.append("no distance_sensor topic: the filter runs on GPS, baro and IMU only")
    return out


def _ulog_gps(g: dict[str, Any]) -> list[AltInput]:
    n = len(g["timestamp"])
    if "latitude_deg" in g:  # PX4 >= 1.14: degrees and metres as floats
        lat, lon, alt = g["latitude_deg"], g["longitude_deg"], g["altitude_msl_m"]
    else:  # older: 1e-7 degrees and millimetres as integers
        lat, lon, alt = g["lat"] * 1e-7, g["lon"] * 1e-7, g["alt"] * 1e-3
    sats = g.get("satellites_used", np.zeros(n))
    return [
        GpsFix(
            int(g["timestamp"][k]) * 1000,
            float(lat[k]),
            float(lon[k]),
            float(alt[k]),
            int(g["fix_type"][k]),
            int(sats[k]),
            float(g["eph"][k]),
            float(g["epv"][k]),
        )
        for k in range(n)
    ]


# ----------------------------------------------------------------------------- ArduPilot
def import_tlog(path: Path) -> FlightInputs:
    """A MAVLink telemetry log, decoded by the edge's own endpoint (what the daemon would have seen)."""
    from edge.links.mavlink_endpoint import MavlinkEndpoint

    records, torn = read_tlog(path)
    out = FlightInputs(path, "tlog")
    if torn:
        out.notes.append(f"{torn} bytes at the end are not a whole record (a torn end): ignored")
    endpoint = MavlinkEndpoint(sysid=255, target_sysid=None)
    for r in records:
        if r.link != LINK_RECEIVED:
            continue
        for x in endpoint.feed(r.packet, r.usec * 1000):
            name = type(x).__name__
            out.topics[name] = out.topics.get(name, 0) + 1
            if isinstance(x, AutopilotPosition):
                out.reference.append((x.t_ns, -x.pos_ned_m[2]))
            elif isinstance(x, GpsFix | BaroReading | ImuReading | AttitudeReading | RangeReading):
                out.inputs.append(x)
    if not out.topics.get("GpsFix"):
        out.missing.append("GPS_RAW_INT")
    if not out.reference:
        out.missing.append("LOCAL_POSITION_NED (the autopilot's estimate to compare with)")
    if not out.topics.get("RangeReading"):
        out.notes.append("no DISTANCE_SENSOR: the filter runs on GPS, baro and IMU only")
    return out


def import_dataflash(path: Path) -> FlightInputs:
    """An ArduPilot DataFlash .bin log (pymavlink's DFReader): GPS, BARO, IMU, ATT, RFND; XKF1/NKF1 PD."""
    from pymavlink import mavutil

    try:
        reader: Any = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except Exception as exc:
        raise ReplayError(f"{path}: not a readable DataFlash log: {type(exc).__name__}: {exc}") from None
    out = FlightInputs(path, "bin")
    decoders: dict[str, Callable[[Any, int], None]] = {
        "GPS": lambda m, t: out.inputs.append(
            GpsFix(t, float(m.Lat), float(m.Lng), float(m.Alt), int(m.Status), int(m.NSats), None, None)
        ),
        "BARO": lambda m, t: out.inputs.append(BaroReading(t, float(m.Press), float(m.Temp))),
        "IMU": lambda m, t: out.inputs.append(
            ImuReading(
                t,
                (float(m.AccX), float(m.AccY), float(m.AccZ)),
                (float(m.GyrX), float(m.GyrY), float(m.GyrZ)),
            )
        ),
        "ATT": lambda m, t: out.inputs.append(
            AttitudeReading(
                t, (math.radians(m.Roll), math.radians(m.Pitch), math.radians(m.Yaw)), (0.0, 0.0, 0.0)
            )
        ),
        "RFND": lambda m, t: out.inputs.append(RangeReading(t, float(m.Dist), 0.0, 1e9, "dataflash")),
        "XKF1": lambda m, t: out.reference.append((t, -float(m.PD))),
        "NKF1": lambda m, t: out.reference.append((t, -float(m.PD))),
    }
    try:
        while (m := reader.recv_match(type=list(decoders))) is not None:
            name = m.get_type()
            if name in ("XKF1", "NKF1") and getattr(m, "C", 0) != 0:
                continue  # EKF cores other than the primary
            out.topics[name] = out.topics.get(name, 0) + 1
            decoders[name](m, int(m.TimeUS) * 1000)
    except Exception as exc:
        out.notes.append(f"stopped reading at a damaged record: {type(exc).__name__}: {exc}")
    if not out.topics.get("GPS"):
        out.missing.append("GPS")
    if not out.reference:
        out.missing.append("XKF1 or NKF1 (the EKF's PD to compare with)")
    if not out.topics.get("RFND"):
        out.notes.append("no RFND: the filter runs on GPS, baro and IMU only")
    return out


IMPORTERS: Final[dict[str, Callable[[Path], FlightInputs]]] = {
    ".ulg": import_ulog,
    ".tlog": import_tlog,
    ".bin": import_dataflash,
}


def import_log(path: Path) -> FlightInputs:
    if not path.is_file():
        raise ReplayError(f"{path}: no such log file")
    importer = IMPORTERS.get(path.suffix.lower())
    if importer is None:
        raise ReplayError(f"{path}: unknown log type {path.suffix!r}; known: {', '.join(IMPORTERS)}")
    return importer(path)


# ----------------------------------------------------------------------------- comparison
def _first_fix(inputs: Sequence[AltInput]) -> GpsFix | None:
    return next((x for x in inputs if isinstance(x, GpsFix) and x.fix_type >= 3), None)


def compare_altitude(flight: FlightInputs, params: AltitudeFilterParams | None = None) -> AltitudeComparison:
    """Run the edge altitude filter over the flight and compare it with the controller's own height."""
    res = AltitudeComparison(
        str(flight.path),
        flight.format,
        False,
        topics=dict(flight.topics),
        missing=list(flight.missing),
        notes=list(flight.notes),
    )
    if flight.missing:
        res.notes.append("not compared: " + "; ".join(flight.missing) + " missing")
        return res
    fix = _first_fix(flight.inputs)
    if fix is None:
        res.notes.append("not compared: no 3D GPS fix in the log, so the altitude filter never starts")
        return res
    ref_t = [t for t, _ in flight.reference]
    k = min(int(np.searchsorted(ref_t, fix.t_ns)), len(ref_t) - 1)
    # Heights relative to the ground where the controller's z was -ref: align at the first fix.
    ground = fix.alt_msl_m - flight.reference[k][1]
    filt = AltitudeFilter(params or AltitudeFilterParams(), ground)
    update: dict[type, Callable[[Any], object]] = {
        GpsFix: filt.update_gps,
        BaroReading: filt.update_baro,
        ImuReading: filt.update_imu,
        AttitudeReading: filt.update_attitude,
        RangeReading: filt.update_range,
    }
    inputs = sorted(flight.inputs, key=lambda x: x.t_ns)
    diffs: list[float] = []
    i = 0
    started = False
    for t, ref in flight.reference:
        while i < len(inputs) and inputs[i].t_ns <= t:
            update[type(inputs[i])](inputs[i])
            i += 1
        if t < fix.t_ns or not filt.initialised:
            continue
        est = filt.estimate(t)
        if not math.isfinite(est.height_m):
            continue
        started = True
        diffs.append(est.height_m - ref)
    if not started or not diffs:
        res.notes.append("not compared: the altitude filter gave no estimate at the EKF's sample times")
        return res
    d = np.array(diffs)
    res.compared = True
    res.samples = len(d)
    res.rms_m = float(np.sqrt(np.mean(d**2)))
    res.mean_offset_m = float(d.mean())
    res.rms_debiased_m = float(d.std())
    res.max_abs_m = float(np.abs(d).max())
    res.duration_s = (flight.reference[-1][0] - fix.t_ns) / NS
    return res
