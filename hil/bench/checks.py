"""What a run must show: named checks a scenario's `[[expect]]` tables pick, evaluated on a `RunTrace`.

Each check has documented parameters with defaults (the scenario may override them) and returns a
verdict with a sentence saying what was measured, so a failed run explains itself in the report.
Times are measured from the start of the scenario's first fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final

from hil.bench.trace import RunTrace, Sample


@dataclass(frozen=True, slots=True)
class CheckResult:
    check: str
    passed: bool
    detail: str
    why: str = ""


Params = Mapping[str, float | str]


@dataclass(frozen=True, slots=True)
class Check:
    doc: str
    params: Mapping[str, float | str]
    fn: Callable[[RunTrace, Params], tuple[bool, str]]


def _f(p: Params, key: str) -> float:
    return float(p[key])


def _fault(trace: RunTrace) -> tuple[float, tuple[float, float, float]] | None:
    return trace.fault_start(0)


def _speed(s: Sample) -> float:
    return math.hypot(s.truth_vel_ned_mps[0], s.truth_vel_ned_mps[1])


def _no_crash(trace: RunTrace, p: Params) -> tuple[bool, str]:
    return (not trace.crash, f"crash: {trace.crash}" if trace.crash else "no crash")


def _mission_done(trace: RunTrace, p: Params) -> tuple[bool, str]:
    ok = trace.mission_phase == "done"
    why = f" ({trace.mission_failure})" if trace.mission_failure else ""
    return ok, f"mission ended in phase {trace.mission_phase!r}{why}"


def _landed_disarmed(trace: RunTrace, p: Params) -> tuple[bool, str]:
    where = ""
    if trace.touchdown_ned_m is not None:
        n, e, _ = trace.touchdown_ned_m
        where = f" at ({n:.2f}, {e:.2f})"
    return trace.landed, ("landed and disarmed" + where) if trace.landed else "did not land and disarm"


def _touchdown_within(trace: RunTrace, p: Params) -> tuple[bool, str]:
    if trace.touchdown_ned_m is None:
        return False, "no touchdown"
    of = str(p["of"])
    if of == "fault":
        fault = _fault(trace)
        if fault is None:
            return False, "no fault started"
        ref = (fault[1][0], fault[1][1])
    else:
        ref = trace.target_ne_m
    dist = math.hypot(trace.touchdown_ned_m[0] - ref[0], trace.touchdown_ned_m[1] - ref[1])
    limit = _f(p, "radius_m")
    return dist <= limit, f"touchdown {dist:.3f} m from the {of} (limit {limit} m)"


def _stopped_within(trace: RunTrace, p: Params) -> tuple[bool, str]:
    fault = _fault(trace)
    if fault is None:
        return False, "no fault started"
    t0 = fault[0]
    limit, vmax = _f(p, "within_s"), _f(p, "max_speed_mps")
    speed0 = max((_speed(s) for s in trace.samples if abs(s.t_s - t0) < 0.15), default=math.nan)
    for s in trace.samples:
        if t0 <= s.t_s <= t0 + limit and _speed(s) <= vmax:
            return True, (
                f"moving at {speed0:.2f} m/s at the fault; below {vmax} m/s after {s.t_s - t0:.2f} s "
                f"(limit {limit} s)"
            )
    return False, f"still faster than {vmax} m/s {limit} s after the fault (at {speed0:.2f} m/s then)"


def _mode_within(trace: RunTrace, p: Params) -> tuple[bool, str]:
    fault = _fault(trace)
    if fault is None:
        return False, "no fault started"
    mode, limit = str(p["mode"]), _f(p, "within_s")
    for t, name, _ in trace.modes:
        if t >= fault[0] and name == mode:
            dt = t - fault[0]
            return dt <= limit, f"autopilot in {mode} {dt:.2f} s after the fault (limit {limit} s)"
    return False, f"autopilot never in {mode} after the fault"


def _mode_never(trace: RunTrace, p: Params) -> tuple[bool, str]:
    mode = str(p["mode"])
    fault = _fault(trace)
    t0 = fault[0] if fault is not None else 0.0
    # The mission's own LAND at its handover is the plan, not a failsafe.
    t1 = min((t for t, phase in trace.phases if phase == "landing"), default=math.inf)
    for t, name, _ in trace.modes:
        if t0 <= t < t1 and name == mode:
            return False, f"autopilot went to {mode} {t - t0:.2f} s after the fault"
    return True, f"autopilot never in {mode} before the mission's own landing"


def _window(trace: RunTrace, window_s: float) -> tuple[float, float] | None:
    fault = _fault(trace)
    if fault is None:
        return None
    end = trace.fault_end(0)
    if end is None:
        end = fault[0] if trace.kill_t_s is not None else trace.t_end_s
    return fault[0], end + window_s


def _max_excursion(trace: RunTrace, p: Params) -> tuple[bool, str]:
    fault = _fault(trace)
    span = _window(trace, _f(p, "window_s"))
    if fault is None or span is None:
        return False, "no fault started"
    n0, e0, _ = fault[1]
    worst = max(
        (
            math.hypot(s.truth_ned_m[0] - n0, s.truth_ned_m[1] - e0)
            for s in trace.samples
            if span[0] <= s.t_s <= span[1]
        ),
        default=0.0,
    )
    limit = _f(p, "max_m")
    return worst <= limit, (
        f"truth strayed at most {worst:.3f} m from where the fault began, over {span[1] - span[0]:.1f} s "
        f"(limit {limit} m)"
    )


def _altitude_error_max(trace: RunTrace, p: Params) -> tuple[bool, str]:
    span = _window(trace, _f(p, "window_s"))
    if span is None:
        return False, "no fault started"
    errs = [
        abs(s.fused_h_m + s.truth_ned_m[2])
        for s in trace.samples
        if span[0] <= s.t_s <= span[1] and not s.on_ground and math.isfinite(s.fused_h_m)
    ]
    limit = _f(p, "max_m")
    if not errs:
        return False, "no airborne altitude estimate in the fault window"
    worst = max(errs)
    return worst <= limit, f"fused height off the truth by at most {worst:.3f} m (limit {limit} m)"


def _safety_reason(trace: RunTrace, p: Params) -> tuple[bool, str]:
    fault = _fault(trace)
    t0 = fault[0] if fault is not None else 0.0
    want = str(p["contains"])
    for t, reason in trace.safety:
        if t >= t0 and want in reason:
            return True, f"safety layer: {reason!r} {t - t0:.2f} s after the fault"
    seen = sorted({r for _, r in trace.safety})
    return False, f"no safety reason containing {want!r} (saw {seen})"


def _mission_hold(trace: RunTrace, p: Params) -> tuple[bool, str]:
    fault = _fault(trace)
    t0 = fault[0] if fault is not None else 0.0
    want = str(p["contains"])
    for t, phase in trace.phases:
        if t >= t0 and "(hold:" in phase and want in phase:
            return True, f"mission phase {phase!r} {t - t0:.2f} s after the fault"
    seen = sorted({ph for _, ph in trace.phases if "(hold:" in ph})
    return False, f"no mission hold with a reason containing {want!r} (holds seen: {seen})"


def _log_reads_back(trace: RunTrace, p: Params) -> tuple[bool, str]:
    info = trace.log_readback
    if not info:
        return False, "no flight log read-back was attempted"
    if info.get("error"):
        return False, f"flight log did not read back: {info['error']}"
    gap = float(info["kill_t_s"]) - float(info["last_record_t_s"])
    limit = _f(p, "max_gap_s")
    return gap <= limit, (
        f"flight log read back {info['records']} records, the last {gap:.2f} s before the kill "
        f"(limit {limit} s; recovered: {info.get('recovered')})"
    )


CHECKS: Final[dict[str, Check]] = {
    "no_crash": Check("the vehicle did not crash", {}, _no_crash),
    "mission_done": Check("the core's mission ended in phase 'done'", {}, _mission_done),
    "landed_disarmed": Check("the vehicle ended on the ground, disarmed", {}, _landed_disarmed),
    "touchdown_within": Check(
        "touchdown within radius_m of the target (of = target) or of where the fault began (of = fault)",
        {"radius_m": 0.1, "of": "target"},
        _touchdown_within,
    ),
    "stopped_within": Check(
        "horizontal speed below max_speed_mps within within_s of the fault",
        {"within_s": 4.5, "max_speed_mps": 0.2},
        _stopped_within,
    ),
    "mode_within": Check(
        "the autopilot entered `mode` within within_s of the fault",
        {"mode": "LAND", "within_s": 6.0},
        _mode_within,
    ),
    "mode_never": Check(
        "the autopilot never entered `mode` after the fault and before the mission's own landing phase",
        {"mode": "LAND"},
        _mode_never,
    ),
    "max_excursion": Check(
        "truth stayed within max_m of where the fault began, until window_s after it ended",
        {"max_m": 0.5, "window_s": 3.0},
        _max_excursion,
    ),
    "altitude_error_max": Check(
        "|fused height - true height| <= max_m while airborne, until window_s after the fault ended",
        {"max_m": 0.15, "window_s": 0.0},
        _altitude_error_max,
    ),
    "safety_reason": Check(
        "the core's safety layer gave a reason containing `contains` after the fault",
        {"contains": "unhealthy"},
        _safety_reason,
    ),
    "mission_hold": Check(
        "the mission held position (its response to bad input) with a reason containing `contains`, "
        "after the fault",
        {"contains": "no valid reading"},
        _mission_hold,
    ),
    "log_reads_back": Check(
        "the flight log written up to the kill reads back, its last record within max_gap_s of the kill",
        {"max_gap_s": 1.5},
        _log_reads_back,
    ),
}


def run_checks(trace: RunTrace, expect: tuple[tuple[str, Params, str], ...]) -> list[CheckResult]:
    out = []
    for name, params, why in expect:
        ok, detail = CHECKS[name].fn(trace, params)
        out.append(CheckResult(name, ok, detail, why))
    return out
