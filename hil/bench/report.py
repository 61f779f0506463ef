"""`report.md` and its PNG plots (matplotlib, Agg) from a scenario's metrics and run traces.

Plots: the touchdown scatter (landing, each variant, with the paper's mean deviation drawn as a box),
the Fig. 2-like per-point localization error in x, y and z, a fault timeline (distance from where
the fault began, height, autopilot mode changes) for each fault run that failed, or the first one, and
(navigation) every run's flown path over its map beside the kinematic environment's
(`hil.bench.navigation.paths_plot`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on a bench machine or in CI

import matplotlib.pyplot as plt
from matplotlib.patches import Rectangle

from hil.bench.metrics import BUDGET_TERMS, PAPER, RunResult
from hil.bench.scenario import Scenario

_COLOURS = {"fused": "tab:blue", "raw": "tab:orange", "vision": "tab:green"}


def _cm(v: float | None) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v * 100:.2f}"


def _num(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def touchdown_plot(metrics: Mapping[str, Any], path: Path) -> None:
    tables = metrics["landing_table"]
    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    for variant, rows in tables.items():
        xs = [r["signed_deviation_m"][1] * 100 for r in rows]  # east on the horizontal axis, as a map
        ys = [r["signed_deviation_m"][0] * 100 for r in rows]
        ax.scatter(xs, ys, s=28, label=f"{variant} ({len(rows)} runs)", color=_COLOURS.get(variant))
    px, py = (PAPER["landing_deviation_mean_abs_m"][k] * 100 for k in ("x", "y"))
    ax.add_patch(
        Rectangle((-py, -px), 2 * py, 2 * px, fill=False, ls="--", color="grey", label="paper mean |dev|")
    )
    ax.plot([0], [0], "k+", ms=14, label="pad (8, 8)")
    ax.set_xlabel("east deviation y (cm)")
    ax.set_ylabel("north deviation x (cm)")
    ax.set_title("Touchdown points relative to the pad")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def localization_plot(metrics: Mapping[str, Any], path: Path) -> None:
    points = metrics["localization_points"]
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    idx = list(range(1, len(points) + 1))
    for k, (ax, axis) in enumerate(zip(axes, ("x", "y", "z"), strict=True)):
        for variant in ("fused", "raw"):
            mean = [p[f"{variant}_mean_err_m"][k] * 100 for p in points]
            lo = [min(e[k] for e in p[f"{variant}_err_m"]) * 100 for p in points]
            hi = [max(e[k] for e in p[f"{variant}_err_m"]) * 100 for p in points]
            yerr = [
                [m - a for m, a in zip(mean, lo, strict=True)],
                [b - m for m, b in zip(mean, hi, strict=True)],
            ]
            ax.errorbar(idx, mean, yerr=yerr, fmt="o-", capsize=3, color=_COLOURS[variant], label=variant)
        paper = PAPER["localization_mean_abs_error_m"][axis] * 100
        ax.axhline(paper, ls="--", color="grey", lw=1)
        ax.axhline(-paper, ls="--", color="grey", lw=1, label="paper mean |error|")
        ax.axhline(0, color="black", lw=0.5)
        ax.set_ylabel(f"{axis} error (cm)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("Positioning error at nine random points (mean, min-max over the hover)")
    axes[-1].set_xlabel("point")
    axes[-1].set_xticks(idx)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fault_plot(result: RunResult, path: Path) -> None:
    tr = result.trace
    if tr is None:
        return
    start = tr.fault_start(0)
    n0, e0 = (start[1][0], start[1][1]) if start else tr.target_ne_m
    t = [s.t_s for s in tr.samples]
    dist = [math.hypot(s.truth_ned_m[0] - n0, s.truth_ned_m[1] - e0) for s in tr.samples]
    height = [-s.truth_ned_m[2] for s in tr.samples]
    fused_h = [s.fused_h_m for s in tr.samples]
    speed = [math.hypot(*s.truth_vel_ned_mps[:2]) for s in tr.samples]
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True)
    axes[0].plot(t, dist, label="truth distance from fault point")
    axes[0].set_ylabel("distance (m)")
    axes[1].plot(t, height, label="true height")
    axes[1].plot(t, fused_h, label="fused height", lw=0.8)
    axes[1].set_ylabel("height (m)")
    axes[2].plot(t, speed, label="horizontal speed")
    axes[2].set_ylabel("speed (m/s)")
    axes[2].set_xlabel("sim time (s)")
    for ft, _kind, what, _ in tr.faults:
        for ax in axes:
            ax.axvline(ft, color="red" if what == "start" else "green", ls="--", lw=1)
    for mt, mode, armed in tr.modes:
        axes[0].annotate(
            f"{mode}{'' if armed else ' (disarmed)'}", (mt, 0), rotation=90, fontsize=7, va="bottom"
        )
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{tr.run_id}: {', '.join(sorted({k for _, k, _, _ in tr.faults}))}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(
    out_dir: Path,
    scenario: Scenario,
    metrics: Mapping[str, Any],
    results: Sequence[RunResult],
    command: str,
) -> None:
    lines: list[str] = [f"# Bench report: {scenario.name}", ""]
    lines += [scenario.description.strip(), ""] if scenario.description else []
    runs = metrics["runs"]
    lines += [
        f"- verdict: **{metrics['verdict'].upper()}**",
        f"- command: `{command}`",
        f"- mode: {metrics['mode']}; seed {metrics['seed']}; sensor profile {scenario.sensor_profile!r}; "
        f"world {scenario.world_ref!r}; {scenario.vehicles.count} vehicle(s) a run",
        f"- runs: {runs['total']} ({runs['ok']} ok, {runs['failed']} failed, {runs['errors']} errors); "
        f"{metrics['timing']['sim_s']:.0f} s of flight in {metrics['timing']['wall_s']:.0f} s",
        f"- scenario file: `{scenario.path}` (sha256 {scenario.sha256[:16]}...), copied as `scenario.toml`",
        "",
        "## Thresholds",
        "",
        "| metric | value | limit | passed | why |",
        "|---|---|---|---|---|",
    ]
    for t in metrics["thresholds"]:
        limit = " and ".join(
            x
            for x in (
                f"<= {t['max']}" if t["max"] is not None else "",
                f">= {t['min']}" if t["min"] is not None else "",
            )
            if x
        )
        value = _num(t["value"]) + (f" ({t['note']})" if t["note"] else "")
        lines.append(
            f"| `{t['metric']}` | {value} | {limit} | {'yes' if t['passed'] else '**no**'} | {t['why']} |"
        )
    lines.append("")
    if "landing_deviation_mean_abs_m" in metrics:
        lines += _landing_section(metrics, out_dir)
    if "localization_mean_abs_error_m" in metrics:
        lines += _localization_section(metrics, out_dir)
    if scenario.navigation is not None:
        from hil.bench.navigation import report_section

        lines += report_section(scenario, metrics, out_dir)
    if "swarm" in metrics:
        from hil.bench import swarm

        lines += swarm.report_section(dict(metrics))
    if "peer_localization" in metrics:
        from hil.bench import peer_tracks

        lines += peer_tracks.report_section(metrics, results, out_dir)
    if scenario.kind == "fault" or metrics["expectations"]["checks"]:
        lines += _fault_section(scenario, metrics, results, out_dir)
    lines += _profile_section(scenario)
    lines += _runs_section(metrics)
    (out_dir / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def _landing_section(metrics: Mapping[str, Any], out_dir: Path) -> list[str]:
    touchdown_plot(metrics, out_dir / "touchdown.png")
    means = metrics["landing_deviation_mean_abs_m"]
    paper = PAPER["landing_deviation_mean_abs_m"]
    lines = [
        "## Landing deviation",
        "",
        "| | mean \\|dx\\| (cm) | mean \\|dy\\| (cm) | runs landed |",
        "|---|---|---|---|",
        f"| paper (Table 1) | {paper['x'] * 100:.2f} | {paper['y'] * 100:.2f} | 18 |",
    ]
    for variant, m in means.items():
        lines.append(f"| {variant} | {_cm(m['x'])} | {_cm(m['y'])} | {m['n']} |")
    lines += _paired_lines(metrics.get("paired_difference_m", {}))
    descent = metrics.get("descent_height_error_mean_abs_m", {})
    if descent:
        parts = ", ".join(f"{v} {_cm(d['z'])} cm" for v, d in descent.items())
        dr = metrics["ratio_raw_over_fused"].get("descent_height_error_mean_abs_m", {}).get("z")
        lines += [
            "",
            f"Height flown on during the descent, mean |error| against the truth: {parts}"
            + (f" (raw / fused {_num(dr)})" if dr else ""),
        ]
    lines += ["", "![touchdown points](touchdown.png)", ""]
    lines += _budget_lines(metrics.get("landing_error_budget_m", {}))
    for variant, rows in metrics["landing_table"].items():
        lines += [
            f"### Per run, {variant} (like the paper's Table 1)",
            "",
            "| experiment | landing position / m | landing deviation / m |",
            "|---|---|---|",
        ]
        for r in rows:
            (px, py), (dx, dy) = r["landing_position_m"], r["deviation_m"]
            lines.append(f"| {r['run']} | ({px:.3f}, {py:.3f}) | ({dx:.3f}, {dy:.3f}) |")
        lines.append("")
    return lines


def _paired_lines(paired: Mapping[str, Any]) -> list[str]:
    """What each estimate buys at touchdown over raw positioning, in the same runs, and how sure that is."""
    paired = {name: axes for name, axes in paired.items() if "radial" in axes}  # landings, not points
    if not paired:
        return []
    lines = [
        "",
        "### What the fused estimate buys at touchdown (paired with raw positioning in the same runs)",
        "",
        "Mean of (|deviation| of the variant - |deviation| of raw) over the runs both landed, with its 95 %"
        " bootstrap interval; below 0 the variant lands closer. An interval that straddles 0 means no"
        " measurable difference in this many runs.",
        "",
        "| variant - raw | x (cm) | y (cm) | radial (cm) | runs | reading |",
        "|---|---|---|---|---|---|",
    ]

    def cell(d: Mapping[str, Any]) -> str:
        return f"{d['mean'] * 100:+.2f} [{d['ci95_low'] * 100:+.2f}, {d['ci95_high'] * 100:+.2f}]"

    for name, axes in paired.items():
        radial = axes["radial"]
        if radial["ci95_high"] < 0:
            reading = "lands measurably closer"
        elif radial["ci95_low"] > 0:
            reading = "lands measurably farther"
        else:
            reading = "no measurable difference"
        lines.append(
            f"| {name.replace('_minus_raw', '')} | {cell(axes['x'])} | {cell(axes['y'])} | {cell(radial)} "
            f"| {radial['n']} | {reading} |"
        )
    return lines


def _budget_lines(budget: Mapping[str, Any]) -> list[str]:
    if not budget:
        return []
    lines = [
        "### Where the touchdown error comes from (rms over the runs, cm, x / y)",
        "",
        "touchdown - target = steering - estimate error + handover drift, each taken at the instant the",
        "core hands over to the autopilot's LAND (metrics.json `landing_error_budget_m`). For raw the",
        "estimate is one fix: the vehicle does not follow one fix's noise, so its first two terms cancel.",
        "",
        "| variant | steering (estimate - target) | estimate error (estimate - truth) "
        "| handover drift (touchdown - truth) | total |",
        "|---|---|---|---|---|",
    ]
    for variant, b in budget.items():
        cells = [f"{_cm(b[k]['x']['rms'])} / {_cm(b[k]['y']['rms'])}" for k in (*BUDGET_TERMS, "total")]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _localization_section(metrics: Mapping[str, Any], out_dir: Path) -> list[str]:
    localization_plot(metrics, out_dir / "localization.png")
    m = metrics["localization_mean_abs_error_m"]
    paper = PAPER["localization_mean_abs_error_m"]
    lines = [
        "## Localization error (estimate minus truth during the hover)",
        "",
        "| | x (cm) | y (cm) | z (cm) | samples |",
        "|---|---|---|---|---|",
        f"| paper (Fig. 2) | {paper['x'] * 100:.2f} | {paper['y'] * 100:.2f} | {paper['z'] * 100:.2f} | 9 |",
    ]
    for variant in ("fused", "raw"):
        if variant in m:
            v = m[variant]
            lines.append(f"| {variant} | {_cm(v['x'])} | {_cm(v['y'])} | {_cm(v['z'])} | {v['n']} |")
    paired = metrics.get("paired_difference_m", {}).get("localization_fused_minus_raw")
    if paired:
        cells = ", ".join(
            f"{axis} {d['mean'] * 100:+.2f} cm [{d['ci95_low'] * 100:+.2f}, {d['ci95_high'] * 100:+.2f}]"
            for axis, d in paired.items()
        )
        lines += [
            "",
            f"Fused minus raw mean |error| per point (95 % bootstrap interval, {paired['x']['n']} points): "
            f"{cells}.",
        ]
    lines += [
        "",
        "![localization error](localization.png)",
        "",
        "| point | at (n, e) m | fused mean error x, y, z (cm) | raw mean error (cm) |",
        "|---|---|---|---|",
    ]
    for i, p in enumerate(metrics["localization_points"], 1):
        f = ", ".join(f"{v * 100:.1f}" for v in p["fused_mean_err_m"])
        w = ", ".join(f"{v * 100:.1f}" for v in p["raw_mean_err_m"])
        n, e = p["point_ne_m"]
        lines.append(f"| {i} | ({n:.1f}, {e:.1f}) | {f} | {w} |")
    lines.append("")
    return lines


def _fault_section(
    scenario: Scenario, metrics: Mapping[str, Any], results: Sequence[RunResult], out_dir: Path
) -> list[str]:
    lines = ["## Faults and what must happen", ""]
    for f in scenario.faults:
        lines.append(f"- inject `{f.kind}`: trigger {f.trigger} + {f.after_s} s, duration {f.duration_s} s")
    from hil.bench.runconfig import expect_for

    for e in expect_for(scenario):  # the checks of the personality flown, modes in its names
        params = ", ".join(f"{k}={v}" for k, v in e.params)
        lines.append(f"- expect `{e.check}`({params}){': ' + e.why if e.why else ''}")
    lines.append("")
    plotted = [r for r in results if r.status != "ok"][:3] or list(results[:1])
    for r in plotted:
        if r.trace is None:
            continue
        name = f"fault-{r.plan.run_id}.png"
        fault_plot(r, out_dir / name)
        lines += [f"![{r.plan.run_id}]({name})", ""]
    return lines


def _profile_section(scenario: Scenario) -> list[str]:
    """Every parameter the runs were flown with that the paper does not fix: sensors, autopilot
    navigation estimate, wind (the code's values, so the report cannot drift from them)."""
    from dataclasses import asdict

    from hil.sim.nav import NAV_IDEAL, NAV_PAPER
    from hil.sim.sensors import sensor_profile

    profile = sensor_profile(scenario.sensor_profile)
    nav = NAV_IDEAL if scenario.sensor_profile == "ideal" else NAV_PAPER
    groups: list[tuple[str, Mapping[str, Any]]] = [
        (name, asdict(getattr(profile, name)))
        for name in ("positioning", "ultrasonic", "ranging", "baro", "imu")
    ]
    groups += [("autopilot navigation estimate", asdict(nav)), ("wind", asdict(scenario.world.wind))]
    lines = [f"## Sensor profile {scenario.sensor_profile!r}, autopilot estimate and wind", ""]
    for name, values in groups:
        lines.append(f"- {name}: " + ", ".join(f"{k} {_num(v)}" for k, v in values.items()))
    core = scenario.core
    lines += [
        f"- core horizontal filter: vel_sigma_mps {core.horizontal.vel_sigma_mps}, "
        f"accel_sigma_mps2 {core.horizontal.accel_sigma_mps2}, fix_sigma_m {core.horizontal.fix_sigma_m}",
        f"- core altitude filter: range_sigma_m {core.altitude.range_sigma_m}, "
        f"height_timeout_s {core.altitude.height_timeout_s}",
        "",
    ]
    return lines


def _runs_section(metrics: Mapping[str, Any]) -> list[str]:
    lines = ["## Runs", "", "| run | status | seed | outcome | re-run alone |", "|---|---|---|---|---|"]
    for r in metrics["per_run"]:
        outcome = r.get("reason") or r.get("mission_phase", "")
        if r.get("deviation_m"):
            d = r["deviation_m"]
            outcome = f"touchdown dev ({d['x'] * 100:.1f}, {d['y'] * 100:.1f}) cm" + (
                f"; {outcome}" if r.get("reason") else ""
            )
        lines.append(
            f"| [{r['run_id']}]({r['dir']}) | {r['status']} | {r['seed']} | {outcome} | `{r['rerun']}` |"
        )
    return [*lines, ""]
