"""The `navigation` scenario kind: a learned policy flown by the core through one obstacle map per run.

Maps. Run i (0-based) flies map `first_map_seed + i` of the scenario's preset (`hil.learn.nav.maps`;
seeds 1e9 + i are the held-out evaluation maps, which no training or planner-tuning episode can be).
The map's cylinders and walls become the run's world (`maps.episode_world`) at the scenario world's
site (its origin and wind); the vehicle starts on the ground at the map's start, the mission's goal is
the map's goal, and its initial heading the map's (`heading = "map"`, as the kinematic episode starts)
or the goal bearing (`"goal"`).

The core flies `edge.policy.NavigationMission`: take off to the fixed height, turn to the heading, fly
the policy on the autopilot's OBSTACLE_DISTANCE, land at the goal. Each run is judged from its
`RunTrace` only (truth samples and the mission's phases), so lockstep and process mode are judged alike:

- navigate: the first policy step (phase "navigate"); arrival: the mission's "landing" phase (or
  "stopping" when it does not land), entered when the fused position is within C of the goal;
- success: arrival within the kinematic environment's step budget (preset max_steps x step_s of
  navigation, over the mission's time_scale) and no crash in the whole run; collision: the vehicle
  touched an obstacle (the simulator's contact test on the truth; the kinematic environment counts a
  pass within collision_margin_m);
  timeout: no arrival within the budget and no crash;
- path: the true horizontal path from the first policy step to the arrival (trace samples, linearly
  interpolated at both ends); extra distance ratio = (path - straight) / straight with straight =
  |goal - start| - C, the kinematic environment's definition (`hil.learn.nav.evaluate`).

Next to the bench figures, the same policy file flies the same maps in the kinematic environment
(`hil.learn.nav.evaluate` through the edge runtime, deterministic, from the same initial heading), per
map and in aggregate.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from hil.bench.scenario import NavigationSpec, Scenario
from hil.bench.trace import RunTrace
from hil.learn.nav.maps import Episode, episode_world, generate_episode
from hil.learn.nav.presets import NavPreset, preset
from hil.paths import portable
from hil.sim.world import World

NAVIGATE: Final = "navigate"
ARRIVED: Final = ("landing", "stopping", "done")
HOLD_MARK: Final = "(hold:"
RECOVER_MARK: Final = "(recover: loop"
APPROACH_MARK: Final = "(recover: approach"


# ----------------------------------------------------------------------------- maps
def nav_preset(nav: NavigationSpec) -> NavPreset:
    return preset(nav.preset)


@functools.lru_cache(maxsize=256)
def _episode(preset_name: str, map_seed: int) -> Episode:
    return generate_episode(preset(preset_name), map_seed)


def map_episode(nav: NavigationSpec, map_seed: int) -> Episode:
    """The map, start, goal and heading of `map_seed` (a pure function of preset and seed)."""
    return _episode(nav.preset, map_seed)


def map_start_goal(
    nav: NavigationSpec, map_seed: int
) -> tuple[tuple[float, float, float], tuple[float, float]]:
    ep = map_episode(nav, map_seed)
    start = (float(ep.start_ne_m[0]), float(ep.start_ne_m[1]), 0.0)
    return start, (float(ep.goal_ne_m[0]), float(ep.goal_ne_m[1]))


def map_heading(nav: NavigationSpec, map_seed: int) -> float | None:
    """The mission's initial heading: the map's (like the kinematic episode), or None (face the goal)."""
    return map_episode(nav, map_seed).heading_rad if nav.heading == "map" else None


def goal_bearing(nav: NavigationSpec, map_seed: int) -> float:
    """The bearing from the map's start to its goal (clockwise from north), as the mission faces it."""
    return map_episode(nav, map_seed).goal_bearing_rad


def map_world(scenario: Scenario, map_seed: int) -> World:
    """The run's world: the map's obstacles and walls at the scenario world's origin, with its wind."""
    nav = scenario.navigation
    if nav is None:
        raise ValueError(f"{scenario.path}: not a navigation scenario")
    ep = map_episode(nav, map_seed)
    return episode_world(nav_preset(nav), ep, obstacle_height_m=nav.obstacle_height_m, site=scenario.world)


def straight_m(nav: NavigationSpec, map_seed: int) -> float:
    """The shortest way into the success circle, as the kinematic environment measures it."""
    return max(map_episode(nav, map_seed).straight_m - nav_preset(nav).success_radius_m, 1e-6)


# ----------------------------------------------------------------------------- one run
@dataclass(frozen=True, slots=True)
class NavOutcome:
    """What one run's trace says about its navigation (module docstring for the definitions)."""

    map_seed: int
    navigate_t_s: float | None
    arrive_t_s: float | None
    navigate_s: float | None
    budget_s: float
    path_m: float | None
    straight_m: float
    crash: str
    holds: int
    hold_reasons: tuple[str, ...]
    loop_recoveries: int = 0
    """The mission's loop supervisor's recoveries (phases "... (recover: loop)")."""
    loop_approaches: int = 0
    """Of those, the ones that flew straight to the goal afterwards (phases "... (recover: approach)")."""

    @property
    def reached(self) -> bool:
        return self.arrive_t_s is not None

    @property
    def collision(self) -> bool:
        return "obstacle" in self.crash

    @property
    def in_budget(self) -> bool:
        return self.navigate_s is not None and self.navigate_s <= self.budget_s + 1e-6

    @property
    def success(self) -> bool:
        return self.reached and self.in_budget and not self.crash

    @property
    def timeout(self) -> bool:
        return not self.crash and not (self.reached and self.in_budget)

    @property
    def extra_ratio(self) -> float | None:
        if not self.success or self.path_m is None:
            return None
        return (self.path_m - self.straight_m) / self.straight_m


def _truth_ne_at(trace: RunTrace, t_s: float) -> tuple[float, float] | None:
    s = trace.samples
    if not s:
        return None
    times = [x.t_s for x in s]
    i = int(np.searchsorted(times, t_s))
    if i <= 0:
        return s[0].truth_ned_m[0], s[0].truth_ned_m[1]
    if i >= len(s):
        return s[-1].truth_ned_m[0], s[-1].truth_ned_m[1]
    a, b = s[i - 1], s[i]
    w = (t_s - a.t_s) / (b.t_s - a.t_s) if b.t_s > a.t_s else 0.0
    return (
        a.truth_ned_m[0] + w * (b.truth_ned_m[0] - a.truth_ned_m[0]),
        a.truth_ned_m[1] + w * (b.truth_ned_m[1] - a.truth_ned_m[1]),
    )


def flown_path(trace: RunTrace, t0_s: float, t1_s: float) -> list[tuple[float, float]]:
    """The true horizontal path between two times: the samples inside, the ends interpolated."""
    ends = (_truth_ne_at(trace, t0_s), _truth_ne_at(trace, t1_s))
    inner = [(x.truth_ned_m[0], x.truth_ned_m[1]) for x in trace.samples if t0_s < x.t_s < t1_s]
    return [p for p in (ends[0], *inner, ends[1]) if p is not None]


def path_length_m(points: Sequence[tuple[float, float]]) -> float:
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points)))


def run_outcome(nav: NavigationSpec, trace: RunTrace, map_seed: int) -> NavOutcome:
    p = nav_preset(nav)
    t_nav = next((t for t, phase in trace.phases if phase == NAVIGATE), None)
    t_arr = next((t for t, phase in trace.phases if phase in ARRIVED), None) if t_nav is not None else None
    path = path_length_m(flown_path(trace, t_nav, t_arr)) if t_nav is not None and t_arr is not None else None
    holds = [phase for _, phase in trace.phases if HOLD_MARK in phase]
    reasons = sorted({h.split(HOLD_MARK, 1)[1].strip(" )") for h in holds})
    return NavOutcome(
        map_seed=map_seed,
        navigate_t_s=t_nav,
        arrive_t_s=t_arr,
        navigate_s=(t_arr - t_nav) if t_nav is not None and t_arr is not None else None,
        budget_s=p.max_steps * p.step_s / nav.mission.time_scale,
        path_m=path,
        straight_m=straight_m(nav, map_seed),
        crash=trace.crash,
        holds=len(holds),
        hold_reasons=tuple(reasons),
        loop_recoveries=sum(RECOVER_MARK in phase for _, phase in trace.phases),
        loop_approaches=sum(APPROACH_MARK in phase for _, phase in trace.phases),
    )


def run_status(nav: NavigationSpec, trace: RunTrace, map_seed: int) -> tuple[str, str]:
    """ok when the run reached its goal in the budget without a crash and (landing at the goal) landed."""
    o = run_outcome(nav, trace, map_seed)
    if o.crash:
        return "failed", f"crash: {o.crash}"
    if not o.reached:
        why = trace.mission_failure or "; ".join(trace.notes) or "never within C of the goal"
        return "failed", f"did not reach the goal: mission ended in {trace.mission_phase!r}: {why}"
    if not o.in_budget:
        return "failed", (
            f"reached the goal after {o.navigate_s:.1f} s of navigation, over the kinematic budget of "
            f"{o.budget_s:.0f} s"
        )
    if nav.mission.land_at_goal and not (trace.mission_phase == "done" and trace.landed):
        why = trace.mission_failure or "; ".join(trace.notes) or "did not land and disarm"
        return "failed", f"reached the goal but the mission ended in {trace.mission_phase!r}: {why}"
    return "ok", ""


# ----------------------------------------------------------------------------- the kinematic reference
@dataclass(frozen=True, slots=True)
class KinematicReference:
    seeds: list[int]
    success: list[bool]
    collision: list[bool]
    steps: list[int]
    extra_ratio: list[float | None]
    paths: list[list[tuple[float, float]]]


def kinematic_reference(nav: NavigationSpec, map_seeds: Sequence[int]) -> KinematicReference:
    """The scenario's policy file on the same maps in the kinematic environment (edge runtime)."""
    from hil.learn.nav.evaluate import evaluate
    from hil.learn.nav.runtime_policy import RuntimeBatchPolicy

    seeds = list(map_seeds)
    if not seeds:
        return KinematicReference([], [], [], [], [], [])
    policy = RuntimeBatchPolicy.load(nav.mission.policy_path, nav.mission.policy_sha256)
    headings = [None if nav.heading == "map" else goal_bearing(nav, s) for s in seeds]
    res = evaluate(policy, nav_preset(nav), seeds, record_paths=True, start_headings=headings)
    return KinematicReference(
        seeds,
        list(res.success),
        list(res.collision),
        list(res.steps),
        [x if math.isfinite(x) else None for x in res.extra_ratio],
        res.paths,
    )


# ----------------------------------------------------------------------------- metrics
def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if values else None


def _rounded(points: Sequence[tuple[float, float]]) -> list[list[float]]:
    return [[round(n, 3), round(e, 3)] for n, e in points]


def navigation_metrics(scenario: Scenario, rows: Sequence[tuple[Any, RunTrace | None]]) -> dict[str, Any]:
    """The navigation keys of metrics.json from (RunPlan, trace) pairs in run order (README documents them).

    A run that could not be flown (no trace) counts as a failure of the bench, not of the policy's figures:
    it is in `navigation_runs` but in no rate's denominator (`runs.errors` fails the verdict anyway).
    """
    nav = scenario.navigation
    if nav is None:
        return {}
    seeds = [int(spec.map_seed) for spec, _ in rows]
    kin = kinematic_reference(nav, seeds)
    table: list[dict[str, Any]] = []
    flown: list[NavOutcome] = []
    for k, (spec, trace) in enumerate(rows):
        ep = map_episode(nav, seeds[k])
        row: dict[str, Any] = {
            "run": spec.index + 1,
            "run_id": spec.run_id,
            "map_seed": seeds[k],
            "start_ne_m": [float(ep.start_ne_m[0]), float(ep.start_ne_m[1])],
            "goal_ne_m": [float(ep.goal_ne_m[0]), float(ep.goal_ne_m[1])],
            "straight_m": straight_m(nav, seeds[k]),
            "kinematic_success": kin.success[k],
            "kinematic_collision": kin.collision[k],
            "kinematic_steps": kin.steps[k],
            "kinematic_extra_ratio": kin.extra_ratio[k],
            "kinematic_path_ne_m": _rounded(kin.paths[k]),
        }
        if trace is not None:
            o = run_outcome(nav, trace, seeds[k])
            flown.append(o)
            t0 = o.navigate_t_s
            t1 = o.arrive_t_s if o.arrive_t_s is not None else trace.t_end_s
            row.update(
                {
                    "success": o.success,
                    "reached": o.reached,
                    "collision": o.collision,
                    "timeout": o.timeout,
                    "crash": o.crash,
                    "navigate_s": o.navigate_s,
                    "path_m": o.path_m,
                    "extra_ratio": o.extra_ratio,
                    "holds": o.holds,
                    "hold_reasons": list(o.hold_reasons),
                    "loop_recoveries": o.loop_recoveries,
                    "loop_approaches": o.loop_approaches,
                    "path_ne_m": _rounded(flown_path(trace, t0, t1)) if t0 is not None else [],
                }
            )
        table.append(row)
    ratios = [r for o in flown if (r := o.extra_ratio) is not None]
    k_ok = [i for i, (_, tr) in enumerate(rows) if tr is not None]
    k_ratios = [r for i in k_ok if (r := kin.extra_ratio[i]) is not None]
    n, nk = len(flown), len(k_ok)
    bench: dict[str, Any] = {
        "navigation_runs": n,
        "navigation_success_rate": sum(o.success for o in flown) / n if n else None,
        "navigation_extra_distance_ratio": _mean(ratios),
        "navigation_extra_distance_ratio_median": _median(ratios),
        "navigation_collisions": sum(o.collision for o in flown),
        "navigation_crashes": sum(bool(o.crash) for o in flown),
        "navigation_timeouts": sum(o.timeout for o in flown),
        "navigation_holds": sum(o.holds for o in flown),
        "navigation_loop_recoveries": sum(o.loop_recoveries for o in flown),
        "navigation_loop_approaches": sum(o.loop_approaches for o in flown),
    }
    kinematic = {
        "runs": nk,
        "success_rate": sum(kin.success[i] for i in k_ok) / nk if nk else None,
        "extra_distance_ratio": _mean(k_ratios),
        "extra_distance_ratio_median": _median(k_ratios),
        "collisions": sum(kin.collision[i] for i in k_ok),
        "timeouts": sum(not kin.success[i] and not kin.collision[i] for i in k_ok),
        "preset": nav.preset,
        "policy": portable(str(nav.mission.policy_path)),
        "policy_sha256": nav.mission.policy_sha256,
    }
    diff: dict[str, Any] = {}
    for key, kkey in (
        ("navigation_success_rate", "success_rate"),
        ("navigation_extra_distance_ratio", "extra_distance_ratio"),
    ):
        a, b = bench[key], kinematic[kkey]
        diff[kkey] = a - b if a is not None and b is not None else None
    return {**bench, "kinematic": kinematic, "navigation_minus_kinematic": diff, "navigation_table": table}


# ----------------------------------------------------------------------------- report
def paths_plot(scenario: Scenario, metrics: Mapping[str, Any], path: Path) -> None:
    """One panel per run: the map's obstacles, start and goal circle, the flown and the kinematic path."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    nav = scenario.navigation
    if nav is None:
        return
    p = nav_preset(nav)
    rows = metrics["navigation_table"]
    cols = min(5, max(1, len(rows)))
    lines = math.ceil(len(rows) / cols)
    fig, axes = plt.subplots(lines, cols, figsize=(3.0 * cols, 3.1 * lines), squeeze=False)
    a = p.arena_half_m
    for k, ax in enumerate(axes.flat):
        if k >= len(rows):
            ax.axis("off")
            continue
        row = rows[k]
        ep = map_episode(nav, row["map_seed"])
        for c, r, ok in zip(ep.centers_ne_m, ep.radii_m, ep.present, strict=True):
            if ok:  # east on the horizontal axis, north up: a map
                ax.add_patch(Circle((float(c[1]), float(c[0])), float(r), color="0.55", lw=0))
        ax.add_patch(Rectangle((-a, -a), 2 * a, 2 * a, fill=False, color="0.3", lw=1))
        gn, ge = row["goal_ne_m"]
        ax.add_patch(Circle((ge, gn), p.success_radius_m, fill=False, color="tab:green", lw=1.2))
        sn, se = row["start_ne_m"]
        ax.plot([se], [sn], "k^", ms=5)
        kin = row["kinematic_path_ne_m"]
        if kin:
            ax.plot([q[1] for q in kin], [q[0] for q in kin], "--", color="tab:orange", lw=1.0)
        flown = row.get("path_ne_m") or []
        if flown:
            ax.plot([q[1] for q in flown], [q[0] for q in flown], "-", color="tab:blue", lw=1.2)
        bench = "error" if "success" not in row else ("ok" if row["success"] else "FAIL")
        ratio = row.get("extra_ratio")
        kr = row["kinematic_extra_ratio"]
        ax.set_title(
            f"run {row['run']}: {bench}"
            + (f" {ratio:.2f}" if ratio is not None else "")
            + f" | kin {'ok' if row['kinematic_success'] else 'FAIL'}"
            + (f" {kr:.2f}" if kr is not None else ""),
            fontsize=8,
        )
        ax.set_xlim(-a - 1, a + 1)
        ax.set_ylim(-a - 1, a + 1)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
    fig.suptitle(
        "blue: bench (truth, first policy step to the goal); orange dashed: kinematic env\n"
        "(same policy, same map); green: goal radius C; title: outcome and extra distance ratio",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _f(v: Any, fmt: str = ".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def report_section(scenario: Scenario, metrics: Mapping[str, Any], out_dir: Path) -> list[str]:
    nav = scenario.navigation
    if nav is None or "navigation_table" not in metrics:
        return []
    paths_plot(scenario, metrics, out_dir / "paths.png")
    k = metrics["kinematic"]
    n = metrics["navigation_runs"]
    lines = [
        "## Navigation",
        "",
        f"Policy `{nav.mission.policy_path.name}` (sha256 {nav.mission.policy_sha256[:16]}...), preset "
        f"`{nav.preset}`, maps {nav.first_map_seed} + run - 1, heading from the {nav.heading}, flying at "
        f"{nav.mission.altitude_m} m. Kinematic: the same file in the environment on the same maps.",
        "",
        "| | success rate | extra distance ratio (mean / median, successful runs) | collisions | timeouts "
        "| runs |",
        "|---|---|---|---|---|---|",
        f"| bench ({metrics['mode']}) | {_f(metrics['navigation_success_rate'])} | "
        f"{_f(metrics['navigation_extra_distance_ratio'])} / "
        f"{_f(metrics['navigation_extra_distance_ratio_median'])} | {metrics['navigation_collisions']} | "
        f"{metrics['navigation_timeouts']} | {n} |",
        f"| kinematic | {_f(k['success_rate'])} | {_f(k['extra_distance_ratio'])} / "
        f"{_f(k['extra_distance_ratio_median'])} | {k['collisions']} | {k['timeouts']} | {k['runs']} |",
        "",
        f"Policy holds on the bench (bad or missing input, the mission's safety response): "
        f"{metrics['navigation_holds']} over the runs; loop recoveries (the mission's loop supervisor): "
        f"{metrics.get('navigation_loop_recoveries', 0)}.",
        "",
        "![flown paths](paths.png)",
        "",
        "| run | map | straight (m) | bench | path (m) | extra ratio | navigate (s) | holds "
        "| loop recoveries | kinematic | kinematic extra ratio |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in metrics["navigation_table"]:
        if "success" not in r:
            bench = "error"
        elif r["success"]:
            bench = "success"
        else:
            bench = "collision" if r["collision"] else (r["crash"] or "timeout")
        kin = (
            "success" if r["kinematic_success"] else ("collision" if r["kinematic_collision"] else "timeout")
        )
        cells = [
            str(r["run"]),
            str(r["map_seed"]),
            f"{r['straight_m']:.2f}",
            bench,
            _f(r.get("path_m"), ".2f"),
            _f(r.get("extra_ratio")),
            _f(r.get("navigate_s"), ".1f"),
            str(r.get("holds", "n/a")),
            str(r.get("loop_recoveries", "n/a")),
            kin,
            _f(r["kinematic_extra_ratio"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return lines


# ----------------------------------------------------------------------------- a scenario from arguments
def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def scenario_text(
    policy_path: Path,
    policy_sha256: str,
    *,
    preset_name: str = "quad",
    runs: int = 20,
    sensor_profile: str = "paper",
    first_map_seed: int = 1_000_000_000,
    seed: int = 6,
    name: str = "nav-fly",
) -> str:
    """A navigation scenario document for a policy file (what `nav-fly` runs): the shipped scenario's
    shape and thresholds, with this policy, preset, sensor profile and number of maps."""
    p = preset(preset_name)
    budget_s = p.max_steps * p.step_s
    what = f"{policy_path.name} on {runs} maps of preset {preset_name} from {first_map_seed}"
    return f"""# Written by hil.bench.navigation.scenario_text (nav-fly).
name = {_toml_str(name)}
kind = "navigation"
description = {_toml_str(what + ", next to the same policy in the kinematic environment")}
world = "empty"
sensor_profile = {_toml_str(sensor_profile)}
runs = {runs}
seed = {seed}
variants = ["fused"]
max_sim_s = {30.0 + budget_s:.1f}

[navigation]
preset = {_toml_str(preset_name)}
first_map_seed = {first_map_seed}

[mission]
policy_path = {_toml_str(str(policy_path.resolve()))}
policy_sha256 = {_toml_str(policy_sha256)}

[core.horizontal]
vel_sigma_mps = 0.2
accel_sigma_mps2 = 0.5

[[thresholds]]
metric = "navigation_success_rate"
min = 0.9

[[thresholds]]
metric = "navigation_collisions"
max = 0

[[thresholds]]
metric = "runs.errors"
max = 0
"""
