"""From run results to `metrics.json`: per-run rows, the paper's aggregate metrics, thresholds, verdict.

Keys (README "Bench metrics" documents each): `landing_deviation_mean_abs_m.{fused,raw,vision}.{x,y}`,
`landing_table.{fused,raw,vision}[]`,
`landing_error_budget_m.{fused,raw,vision}.{steering,estimate_error,handover_drift}`,
`descent_height_error_mean_abs_m.{fused,raw,vision}.z`,
`localization_mean_abs_error_m.{fused,raw}.{x,y,z}`,
`localization_points[]`,
`paired_difference_m.{fused,vision}_minus_raw.{x,y,radial}.{mean,ci95_low,ci95_high,n}` (per-run paired
landing differences with a seeded bootstrap interval: what comparative verdicts rest on),
`paired_difference_m.localization_fused_minus_raw.{x,y,z}.*` (the same, per measured point),
`ratio_raw_over_fused.*`, `ratio_raw_over_vision.*`, `navigation_*`, `kinematic.*`,
`navigation_minus_kinematic.*`, `navigation_table[]` (hil.bench.navigation), `swarm.*`, `swarm_table[]`
(hil.bench.swarm: runs of several vehicles, instead of the single-vehicle landing figures),
`peer_localization.*`, `paired_difference_m.peer_fused_minus_broadcast.*` (hil.bench.peer_tracks: the peer
tracks against the truth beside the comparison trackers), `expectations.*`,
`runs.*`, `per_run[]`, `thresholds[]`, `verdict`. x is north and y east (the paper's x towards point 2,
y towards point 3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from hil.bench.checks import CheckResult
from hil.bench.plan import RunPlan, rerun_command
from hil.bench.scenario import Scenario, ThresholdSpec
from hil.bench.swarm import SeparationSummary
from hil.bench.trace import RunTrace
from hil.paths import portable

METRICS_SCHEMA: Final = "hil.bench.metrics/1"
# The paper's own figures (section "Experimental results and analysis"), for the report and the ratios.
PAPER: Final = {
    "landing_deviation_mean_abs_m": {"x": 0.1226, "y": 0.0972},
    "localization_mean_abs_error_m": {"x": 0.0935, "y": 0.0923, "z": 0.1759},
}


@dataclass(slots=True)
class RunResult:
    """What a worker sends back: the plan it flew, each vehicle's trace (none on an error), the checks
    and, with several vehicles, their separation."""

    plan: RunPlan
    status: str  # "ok" | "failed" | "error"
    reason: str = ""
    traces: list[RunTrace] = field(default_factory=list)
    checks: list[CheckResult] = field(default_factory=list)
    separation: SeparationSummary | None = None

    @property
    def trace(self) -> RunTrace | None:
        """Vehicle 1's trace: the whole record of a single-vehicle run."""
        return self.traces[0] if self.traces else None


def judged_traces(plan: RunPlan, traces: Sequence[RunTrace]) -> list[RunTrace]:
    """The traces a run's [[expect]] checks judge: the one vehicle's; with several, those a fault hit
    (every vehicle's when the scenario has no fault)."""
    if len(traces) == 1 or not plan.faults:
        return list(traces)
    hit = {f.vehicle for f in plan.faults}
    return [t for t in traces if t.sysid in hit]


def run_status(plan: RunPlan, traces: Sequence[RunTrace], checks: Sequence[CheckResult]) -> tuple[str, str]:
    """A run fails when a check fails or, for the paper's experiments and swarm runs, when a vehicle does
    not land its mission (the reason names the vehicle when there are several). In a swarm run a vehicle
    whose daemon was killed cannot finish its mission: its own checks judge it (its failsafe landing),
    the mission rule judges the others."""
    bad = [c for c in checks if not c.passed]
    if bad:
        return "failed", "; ".join(f"{c.check}: {c.detail}" for c in bad)
    for trace in traces:
        if len(traces) > 1 and trace.kill_t_s is not None:
            continue
        status, reason = _vehicle_status(plan, trace)
        if status != "ok":
            return status, reason if len(traces) == 1 else f"{trace.vehicle}: {reason}"
    return "ok", ""


def _vehicle_status(plan: RunPlan, trace: RunTrace) -> tuple[str, str]:
    if plan.kind == "navigation":
        from hil.bench.navigation import run_status as navigation_status

        if trace.map_seed is None or plan.navigation is None:
            return "failed", "navigation run without a map seed in its trace"
        return navigation_status(plan.navigation, trace, trace.map_seed)
    if plan.kind in ("landing", "localization", "swarm"):
        if trace.crash:
            return "failed", f"crash: {trace.crash}"
        if trace.mission_phase != "done" or not trace.landed:
            why = trace.mission_failure or "; ".join(trace.notes) or "did not land"
            return "failed", f"mission ended in {trace.mission_phase!r}: {why}"
        if plan.kind == "localization" and not trace.localization:
            return "failed", "no hover samples (the mission never settled)"
    return "ok", ""


def _mean_abs(values: Sequence[float]) -> float | None:
    return float(np.mean(np.abs(values))) if values else None


def _landing(results: Sequence[RunResult], variants: Sequence[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    tables: dict[str, Any] = {}
    for v in variants:
        rows: list[dict[str, Any]] = []
        for r in results:
            if r.plan.variant != v or r.trace is None or r.status == "error":
                continue
            dev = r.trace.deviation_ne_m()
            td = r.trace.touchdown_ned_m
            if dev is None or td is None or not r.trace.landed or r.trace.crash:
                continue
            rows.append(
                {
                    "run": r.plan.index + 1,
                    "run_id": r.plan.run_id,
                    "start_ne_m": list(r.plan.start_ned_m[:2]),
                    "landing_position_m": [td[0], td[1]],
                    "deviation_m": [abs(dev[0]), abs(dev[1])],
                    "signed_deviation_m": [dev[0], dev[1]],
                }
            )
        tables[v] = rows
    return landing_means(tables), tables


def landing_means(tables: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """`landing_deviation_mean_abs_m.<variant>` from each variant's per-run signed deviations."""
    means: dict[str, Any] = {}
    for v, rows in tables.items():
        xs = [row["signed_deviation_m"][0] for row in rows]
        ys = [row["signed_deviation_m"][1] for row in rows]
        if rows:
            means[v] = {
                "x": _mean_abs(xs),
                "y": _mean_abs(ys),
                "n": len(rows),
                "mean_signed_x": float(np.mean(xs)),
                "mean_signed_y": float(np.mean(ys)),
                "radial_rms": float(np.sqrt(np.mean(np.square(xs) + np.square(ys)))),
            }
    return means


BUDGET_TERMS: Final = ("steering", "estimate_error", "handover_drift")


def _landing_budget(results: Sequence[RunResult], variants: Sequence[str]) -> dict[str, Any]:
    """Where each touchdown error comes from, split exactly at the instant the core hands over to LAND.

    With e the estimate the run flew on (fused or raw fix), x the truth and T the target, all at the
    handover, and D the touchdown point:  D - T = (e - T) - (e - x) + (D - x), i.e.
    steering (where the core was holding the vehicle by its own estimate) - estimate_error (estimate
    minus truth) + handover_drift (how far the autopilot's LAND moved it). Per variant and axis: the mean
    |term| and its rms over the landed runs, and the same for the total.
    """
    out: dict[str, Any] = {}
    for v in variants:
        terms: dict[str, list[tuple[float, float]]] = {k: [] for k in (*BUDGET_TERMS, "total")}
        for r in results:
            tr = r.trace
            if r.plan.variant != v or tr is None or r.status == "error" or not tr.landed or tr.crash:
                continue
            t_hand = next((t for t, phase in tr.phases if phase == "landing"), None)
            td = tr.touchdown_ned_m
            if t_hand is None or td is None or not tr.samples:
                continue
            s = min(tr.samples, key=lambda x: abs(x.t_s - t_hand))
            est = s.raw_ne_m if v == "raw" else s.fused_ne_m
            if not all(math.isfinite(c) for c in est):
                continue
            tgt, tru = r.plan.target_ne_m, s.truth_ned_m
            for name, a, b in (
                ("steering", est, tgt),
                ("estimate_error", est, tru),
                ("handover_drift", td, tru),
                ("total", td, tgt),
            ):
                terms[name].append((a[0] - b[0], a[1] - b[1]))
        if terms["total"]:
            out[v] = {"n": len(terms["total"])}
            for name, rows in terms.items():
                arr = np.array(rows)
                out[v][name] = {
                    axis: {
                        "mean_abs": float(np.abs(arr[:, i]).mean()),
                        "rms": float(np.sqrt((arr[:, i] ** 2).mean())),
                    }
                    for i, axis in enumerate(("x", "y"))
                }
    return out


def _localization(results: Sequence[RunResult]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    points = []
    fused: list[tuple[float, float, float]] = []
    raw: list[tuple[float, float, float]] = []
    for r in results:
        if r.trace is None or not r.trace.localization:
            continue
        f = np.array([s.fused_err_m for s in r.trace.localization])
        w = np.array([s.raw_err_m for s in r.trace.localization])
        fused.extend(tuple(row) for row in f.tolist())
        raw.extend(tuple(row) for row in w.tolist())
        points.append(
            {
                "run": r.plan.index + 1,
                "run_id": r.plan.run_id,
                "point_ne_m": list(r.plan.target_ne_m),
                "samples": len(f),
                "fused_mean_err_m": f.mean(0).tolist(),
                "fused_mean_abs_err_m": np.abs(f).mean(0).tolist(),
                "raw_mean_err_m": w.mean(0).tolist(),
                "raw_mean_abs_err_m": np.abs(w).mean(0).tolist(),
                "fused_err_m": f.tolist(),
                "raw_err_m": w.tolist(),
            }
        )
    out: dict[str, Any] = {}
    for name, errs in (("fused", fused), ("raw", raw)):
        if errs:
            a = np.abs(np.array(errs))
            out[name] = {"x": float(a[:, 0].mean()), "y": float(a[:, 1].mean()), "z": float(a[:, 2].mean())}
            out[name]["n"] = len(errs)
    return out, points


def _descent_height(results: Sequence[RunResult], variants: Sequence[str]) -> dict[str, Any]:
    """Mean |height flown on - true height| during the core's descent, per variant.

    The height flown on is the raw fix's height for "raw" runs and the fused estimate for the others:
    this is what fusing the ultrasonic near the ground buys (the paper's reason for fusing it).
    """
    out: dict[str, Any] = {}
    for v in variants:
        errs: list[float] = []
        for r in results:
            tr = r.trace
            if r.plan.variant != v or tr is None:
                continue
            starts = {phase: t for t, phase in reversed(tr.phases)}
            t0, t1 = starts.get("descend"), starts.get("landing")
            if t0 is None or t1 is None:
                continue
            for s in tr.samples:
                h = s.raw_h_m if v == "raw" else s.fused_h_m
                if t0 <= s.t_s < t1 and math.isfinite(h):
                    errs.append(abs(h + s.truth_ned_m[2]))
        if errs:
            out[v] = {"z": float(np.mean(errs)), "n": len(errs)}
    return out


BOOTSTRAP_RESAMPLES: Final = 10_000


def paired_difference(
    diffs: Sequence[float], seed: int, resamples: int = BOOTSTRAP_RESAMPLES
) -> dict[str, float | int]:
    """Mean of per-run paired differences and its 95 % percentile-bootstrap interval (seeded).

    Each difference compares two variants of the same run (same start, seed and wind), so the run's own
    difficulty cancels and the interval is that of the variants' difference alone.
    """
    d = np.asarray(diffs, dtype=np.float64)
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, len(d), size=(resamples, len(d)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {"mean": float(d.mean()), "ci95_low": float(lo), "ci95_high": float(hi), "n": len(d)}


def paired_landing(tables: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """`paired_difference_m.<variant>_minus_raw.{x,y,radial}`: |deviation| of the variant minus raw's in
    the same runs, with its bootstrap interval; below 0 the variant lands closer."""
    raw = {row["run"]: row["signed_deviation_m"] for row in tables.get("raw", [])}
    out: dict[str, Any] = {}
    for v, rows in tables.items():
        if v == "raw":
            continue
        pairs = [(row["signed_deviation_m"], raw[row["run"]]) for row in rows if row["run"] in raw]
        if len(pairs) < 2:
            continue
        out[f"{v}_minus_raw"] = {
            "x": paired_difference([abs(a[0]) - abs(b[0]) for a, b in pairs], seed),
            "y": paired_difference([abs(a[1]) - abs(b[1]) for a, b in pairs], seed),
            "radial": paired_difference([math.hypot(*a) - math.hypot(*b) for a, b in pairs], seed),
        }
    return out


def paired_localization(points: Sequence[Mapping[str, Any]], seed: int) -> dict[str, Any]:
    """`paired_difference_m.localization_fused_minus_raw.{x,y,z}`: at each measured point, the fused
    estimate's mean |error| minus the raw fix's at the same samples, with its bootstrap interval."""
    if len(points) < 2:
        return {}
    out: dict[str, Any] = {}
    for k, axis in enumerate(("x", "y", "z")):
        diffs = [p["fused_mean_abs_err_m"][k] - p["raw_mean_abs_err_m"][k] for p in points]
        out[axis] = paired_difference(diffs, seed)
    return {"localization_fused_minus_raw": out}


def _ratios(metrics: Mapping[str, Any], over: str) -> dict[str, Any]:
    """raw / `over` for every metric both variants have, per axis (> 1: `over` is the better)."""
    ratios: dict[str, Any] = {}
    for key in (
        "landing_deviation_mean_abs_m",
        "localization_mean_abs_error_m",
        "descent_height_error_mean_abs_m",
    ):
        m = metrics.get(key, {})
        if over in m and "raw" in m:
            ratios[key] = {
                axis: (m["raw"][axis] / m[over][axis] if m[over][axis] > 0 else None)
                for axis in ("x", "y", "z")
                if axis in m[over]
            }
    return ratios


def lookup(metrics: Mapping[str, Any], path: str) -> Any:
    node: Any = metrics
    for part in path.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def evaluate_thresholds(metrics: Mapping[str, Any], specs: Sequence[ThresholdSpec]) -> list[dict[str, Any]]:
    out = []
    for t in specs:
        value = lookup(metrics, t.metric)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            passed = False
            note = "metric not available in this run" if value is None else f"not a number: {value!r}"
        else:
            passed = (t.max is None or value <= t.max) and (t.min is None or value >= t.min)
            note = ""
        out.append(
            {
                "metric": t.metric,
                "value": value if isinstance(value, int | float) else None,
                "max": t.max,
                "min": t.min,
                "passed": passed,
                "why": t.why,
                "note": note,
            }
        )
    return out


def _flight_s(tr: RunTrace) -> float | None:
    """From arming to the disarm that ended the flight (the modes as the autopilot had them)."""
    armed = next((t for t, _, a in tr.modes if a), None)
    if armed is None:
        return None
    disarmed = next((t for t, _, a in tr.modes if not a and t > armed), None)
    return (disarmed if disarmed is not None else tr.t_end_s) - armed


def per_run_row(r: RunResult) -> dict[str, Any]:
    tr = r.trace
    row: dict[str, Any] = {
        "run_id": r.plan.run_id,
        "run": r.plan.index + 1,
        "variant": r.plan.variant,
        "seed": r.plan.seed,
        "status": r.status,
        "reason": r.reason,
        "start_ned_m": list(r.plan.start_ned_m),
        "target_ne_m": list(r.plan.target_ne_m),
        "dir": f"runs/{r.plan.run_id}",
        "rerun": rerun_command(r.plan),
        "checks": [{"check": c.check, "passed": c.passed, "detail": c.detail} for c in r.checks],
    }
    if r.plan.map_seed is not None:
        row["map_seed"] = r.plan.map_seed
    if len(r.plan.vehicles) > 1:
        from hil.bench.swarm import vehicle_rows

        row["vehicles"] = vehicle_rows(r)
        sep = r.separation
        row["min_pairwise_distance_m"] = sep.min_distance_m if sep is not None else None
    if tr is not None:
        dev = tr.deviation_ne_m()
        row.update(
            {
                "touchdown_ned_m": list(tr.touchdown_ned_m) if tr.touchdown_ned_m else None,
                "deviation_m": {"x": dev[0], "y": dev[1]} if dev else None,
                "mission_phase": tr.mission_phase,
                "mission_failure": tr.mission_failure,
                "crash": tr.crash,
                "landed": tr.landed,
                "sim_s": tr.t_end_s,
                "flight_s": _flight_s(tr),
                "wall_s": tr.wall_s,
                "setpoint_rate_hz": tr.setpoints_sent / tr.guided_s if tr.guided_s > 0 else None,
                "notes": tr.notes,
            }
        )
    return row


def _single_vehicle(metrics: dict[str, Any], scenario: Scenario, results: Sequence[RunResult]) -> None:
    """The paper's landing and localization figures (a run of one vehicle)."""
    landing, tables = _landing(results, scenario.variants)
    if landing and scenario.kind != "navigation":  # a navigation run lands within C, not on a pad
        metrics["landing_deviation_mean_abs_m"] = landing
        metrics["landing_table"] = tables
        if "raw" in tables:
            metrics["paired_difference_m"] = paired_landing(tables, scenario.seed)
        metrics["landing_error_budget_m"] = _landing_budget(results, scenario.variants)
    descent = _descent_height(results, scenario.variants)
    if descent:
        metrics["descent_height_error_mean_abs_m"] = descent
    loc, points = _localization(results)
    if loc:
        metrics["localization_mean_abs_error_m"] = loc
        metrics["localization_points"] = points
        paired = paired_localization(points, scenario.seed)
        if paired:
            metrics.setdefault("paired_difference_m", {}).update(paired)


def compute_metrics(
    scenario: Scenario, mode: str, results: Sequence[RunResult], wall_s: float
) -> dict[str, Any]:
    results = sorted(results, key=lambda r: (r.plan.index, r.plan.variant))
    metrics: dict[str, Any] = {
        "schema": METRICS_SCHEMA,
        "complete": True,
        "scenario": scenario.name,
        "kind": scenario.kind,
        "scenario_file": portable(str(scenario.path)),
        "scenario_sha256": scenario.sha256,
        "mode": mode,
        "seed": scenario.seed,
        "variants": list(scenario.variants),
        "runs": {
            "total": len(results),
            "ok": sum(r.status == "ok" for r in results),
            "failed": sum(r.status != "ok" for r in results),
            "errors": sum(r.status == "error" for r in results),
        },
        "paper": PAPER,
    }
    if scenario.vehicles.count > 1:
        from hil.bench.swarm import swarm_metrics

        metrics.update(swarm_metrics(results))
        from hil.bench.peer_tracks import peer_metrics

        metrics.update(peer_metrics(results, scenario.seed))  # the runs with [uwb] compare_trackers
    else:
        _single_vehicle(metrics, scenario, results)
    metrics["ratio_raw_over_fused"] = _ratios(metrics, "fused")
    if "vision" in scenario.variants:
        metrics["ratio_raw_over_vision"] = _ratios(metrics, "vision")
    if scenario.navigation is not None:
        from hil.bench.navigation import navigation_metrics

        metrics.update(
            navigation_metrics(
                scenario, [(r.plan, r.trace if r.status != "error" else None) for r in results]
            )
        )
    checks = [c for r in results for c in r.checks]
    by_check: dict[str, dict[str, int]] = {}
    for c in checks:
        entry = by_check.setdefault(c.check, {"passed": 0, "failed": 0})
        entry["passed" if c.passed else "failed"] += 1
    metrics["expectations"] = {
        "checks": len(checks),
        "checks_failed": sum(not c.passed for c in checks),
        "runs_failed": sum(any(not c.passed for c in r.checks) for r in results),
        "by_check": by_check,
    }
    sim_s = sum(max(t.t_end_s for t in r.traces) for r in results if r.traces)  # the run's clock, not x N
    metrics["timing"] = {
        "wall_s": wall_s,
        "sim_s": sim_s,
        "runs_per_minute": len(results) / wall_s * 60.0 if wall_s > 0 else None,
    }
    metrics["per_run"] = [per_run_row(r) for r in results]
    metrics["thresholds"] = evaluate_thresholds(metrics, scenario.thresholds)
    # A run the harness could not fly is never a pass, whatever the thresholds say.
    passed = all(t["passed"] for t in metrics["thresholds"]) and metrics["runs"]["errors"] == 0
    metrics["verdict"] = "pass" if passed else "fail"
    return metrics
