"""The navigation mission flies the policy from the scan, holds position on bad input, lands at the goal."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from edge.core.missions.base import MissionOutput, MissionView
from edge.core.missions.navigation import NavigationMission, NavigationMissionParams
from edge.core.types import CommandKind, ObstacleScan
from edge.policy.errors import PolicyError, PolicyLoadError
from tests.edge.policy.policy_files import constant_policy

S = 1_000_000_000
ANGLES = tuple(math.radians(-90.0 + 22.5 * i) for i in range(9))


def scan(t_s: float, dists: tuple[float | None, ...] = (20.0,) * 9) -> ObstacleScan:
    return ObstacleScan(int(t_s * S), ANGLES, dists, 20.0)


def view(t_s: float, **kw: object) -> MissionView:
    base = MissionView(
        t_ns=int(t_s * S),
        connected=True,
        mode=4,
        armed=True,
        landed_state=2,
        pos_ne_m=(0.0, 0.0),
        vel_ne_mps=(0.0, 0.0),
        height_m=3.0,
        climb_mps=0.0,
        estimate_healthy=True,
        obstacle_scan=scan(t_s),
    )
    return replace(base, **kw)  # type: ignore[arg-type]


@pytest.fixture
def mission(tmp_path: Path) -> NavigationMission:
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.5))
    return NavigationMission(NavigationMissionParams(path, sha, goal_n_m=0.0, goal_e_m=10.0, align_s=1.0))


def navigating(m: NavigationMission) -> float:
    """Walk the mission to its first policy step; returns the time of it."""
    m.step(view(0.0, mode=0, armed=False, landed_state=1, height_m=0.0))
    m.step(view(0.1, mode=0, armed=False))
    m.step(view(0.2, mode=4, armed=False))
    m.step(view(0.3, mode=4, armed=True, height_m=0.0))
    m.step(view(0.4, height_m=0.5))
    m.step(view(3.0, height_m=3.0))
    assert m.phase == "align"
    m.step(view(3.5))
    m.step(view(4.0))
    assert m.phase == "navigate"
    return 4.0


def test_it_takes_off_aligns_to_the_goal_then_flies_the_policy(mission: NavigationMission):
    m = mission
    out = m.step(view(0.0, mode=0, armed=False, landed_state=1, height_m=0.0))
    out = m.step(view(0.1, mode=0, armed=False))
    assert [c.kind for c in out.commands] == [CommandKind.SET_MODE]
    m.step(view(0.2, mode=4, armed=False))
    out = m.step(view(0.3, mode=4, armed=False))
    assert [c.kind for c in out.commands] == [CommandKind.ARM]
    m.step(view(0.4, height_m=0.0))
    out = m.step(view(0.5, height_m=0.2))
    assert [(c.kind, c.value) for c in out.commands] == [(CommandKind.TAKEOFF, 3.0)]
    out = m.step(view(3.0))
    out = m.step(view(3.2))
    assert out.phase == "align" and out.setpoint is not None
    assert out.setpoint.vel_ned_mps == pytest.approx((0.0, 0.0, 0.0))
    assert out.setpoint.yaw_rad == pytest.approx(math.pi / 2)  # facing the goal, due east
    out = m.step(view(4.1))
    assert out.phase == "navigate" and m.policy_steps == 1
    vn, ve, vd = out.setpoint.vel_ned_mps  # type: ignore[union-attr, misc]
    # a1 = 0.5: 1 m/s^2 for 0.2 s from rest, straight along the heading.
    assert (
        vn == pytest.approx(0.0, abs=1e-6) and ve == pytest.approx(0.2, abs=1e-6) and vd == pytest.approx(0.0)
    )
    # Between policy steps the setpoint is repeated; the next step comes 0.2 s later.
    m.step(view(4.2))
    assert m.policy_steps == 1
    out = m.step(view(4.31))
    assert m.policy_steps == 2 and out.setpoint.vel_ned_mps[1] == pytest.approx(0.4, abs=1e-6)  # type: ignore[union-attr, index]


def test_an_autopilot_whose_takeoff_stops_short_of_the_fused_height_still_starts_the_flight(
    mission: NavigationMission,
):
    # The autopilot's home is off by the GPS's vertical noise: its takeoff ends at a true 2.55 m.
    m = mission
    m.step(view(0.0, mode=4, armed=True, landed_state=1, height_m=0.0))
    m.phase = "takeoff"
    assert m.step(view(5.0, landed_state=3, height_m=2.55)).phase == "takeoff"  # still taking off
    m.step(view(5.1, landed_state=2, height_m=2.55))
    assert m.phase == "align"
    out = m.step(view(5.2, landed_state=2, height_m=2.55))
    assert out.setpoint is not None and out.setpoint.vel_ned_mps[2] == pytest.approx(-0.45)  # type: ignore[index]


def test_the_policy_state_is_reset_at_the_start_of_navigation(mission: NavigationMission):
    m = mission
    m.policy.step_array(m.policy.state[:13] * 0 + 0.5)
    assert m.policy.prev_action.any()
    navigating(m)
    assert m.policy.steps == 1  # reset at align, then the first step


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"obstacle_scan": None}, "no OBSTACLE_DISTANCE"),
        ({"obstacle_scan": scan(1.0)}, "s old"),
        (
            {"obstacle_scan": ObstacleScan(int(4.3 * S), ANGLES, (20.0, None) + (20.0,) * 7, 20.0)},
            r"rangers \[1\]",
        ),
        ({"obstacle_scan": ObstacleScan(int(4.3 * S), ANGLES[:8], (20.0,) * 8, 20.0)}, r"rangers \[8\]"),
        (
            {"obstacle_scan": ObstacleScan(int(4.3 * S), ANGLES, (math.nan,) + (20.0,) * 8, 20.0)},
            "not finite",
        ),
        ({"pos_ne_m": (math.nan, 0.0)}, "no usable position"),
        ({"pos_ne_m": None}, "no usable position"),
    ],
)
def test_bad_input_at_run_time_holds_position_and_logs_why(
    tmp_path: Path, change: dict[str, object], reason: str, caplog: pytest.LogCaptureFixture
):
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.5))
    # ranger_bridge_s 0: a lost ranger reading holds at once (the bridge is tested below).
    params = NavigationMissionParams(path, sha, 0.0, 10.0, align_s=1.0, ranger_bridge_s=0.0)
    m = NavigationMission(params)
    navigating(m)
    steps, state = m.policy_steps, m.policy.state.copy()
    out = m.step(view(4.3, **change))
    assert "hold" in out.phase and out.setpoint is not None and __import__("re").search(reason, out.hold)
    assert out.setpoint.vel_ned_mps[:2] == (0.0, 0.0)  # type: ignore[index]
    assert m.policy_steps == steps and (m.policy.state == state).all()
    assert any(
        "holding position" in r.message and __import__("re").search(reason, r.message) for r in caplog.records
    )
    # Good input again: flying resumes from rest.
    out = m.step(view(4.5))
    assert out.phase == "navigate" and m.policy_steps == steps + 1 and m.hold_reason == "" and out.hold == ""


class SeenObservations:
    """The policy runtime as it is, recording every observation array it is stepped with."""

    def __init__(self, m: NavigationMission) -> None:
        self.seen: list[np.ndarray] = []
        step = m.policy.step_array

        def recording(obs: np.ndarray) -> np.ndarray:
            self.seen.append(obs.copy())
            return step(obs)

        m.policy.step_array = recording  # type: ignore[method-assign]


def dropped(t_s: float, rays: dict[int, float | None]) -> ObstacleScan:
    dists: list[float | None] = [20.0] * 9
    for i, d in rays.items():
        dists[i] = d
    return ObstacleScan(int(t_s * S), ANGLES, tuple(dists), 20.0)


def test_a_short_ranger_dropout_is_flown_on_that_rangers_last_valid_reading(mission: NavigationMission):
    m = mission
    navigating(m)
    seen = SeenObservations(m)
    m.step(view(4.1, obstacle_scan=dropped(4.1, {2: 3.0})))  # between policy steps: remembered
    out = m.step(view(4.2, obstacle_scan=dropped(4.2, {2: None, 5: 1.5})))
    assert out.phase == "navigate" and out.hold == "" and m.policy_steps == 2
    assert m.bridged_readings == 1
    spec = m.policy.spec.obs
    assert seen.seen[-1][2] == pytest.approx(3.0 / spec.reach_m)  # the last valid reading
    assert seen.seen[-1][5] == pytest.approx(1.5 / spec.reach_m)  # the fresh one


def test_a_dropout_longer_than_the_bridge_or_a_ranger_never_read_holds(mission: NavigationMission):
    m = mission
    navigating(m)
    for t in (4.1, 4.2, 4.3, 4.4):
        out = m.step(view(t, obstacle_scan=dropped(t, {6: None})))
    assert m.params.ranger_bridge_s == 0.3
    assert out.hold and "rangers [6]" in out.hold and out.setpoint is not None
    assert out.setpoint.vel_ned_mps[:2] == (0.0, 0.0)  # type: ignore[index]
    assert m.bridged_readings == 1  # the one at 4.2 s, 0.2 s after the last valid reading at 4.0 s
    # A ranger that never read anything is not bridged either.
    fresh = NavigationMission(replace(m.params))
    fresh.step(view(0.0, mode=0, armed=False, landed_state=1, height_m=0.0, obstacle_scan=None))
    for t, kw in ((0.1, {"mode": 0, "armed": False}), (0.2, {"mode": 4, "armed": False})):
        fresh.step(view(t, obstacle_scan=None, **kw))
    fresh.step(view(0.3, mode=4, armed=True, height_m=0.0, obstacle_scan=None))
    fresh.step(view(3.0, obstacle_scan=None))
    out = fresh.step(view(4.0, obstacle_scan=dropped(4.0, {0: None})))
    assert fresh.phase == "navigate" and "rangers [0]" in out.hold


def test_a_negative_bridge_is_refused(tmp_path: Path):
    path = tmp_path / "p.safetensors"
    sha = constant_policy(path, (0.0, 0.0))
    with pytest.raises(PolicyError, match=r"ranger_bridge_s = -0\.1"):
        NavigationMission(NavigationMissionParams(path, sha, 0.0, 1.0, ranger_bridge_s=-0.1))


def test_holding_too_long_fails_the_mission(mission: NavigationMission):
    m = mission
    navigating(m)
    for k in range(60):
        out = m.step(view(4.2 + 0.1 * k, obstacle_scan=None))
        if out.failed:
            break
    assert out.failed.startswith("held position for more than 5.0 s") and m.phase == "failed"


def test_at_the_goal_it_lands_and_finishes_at_the_disarm(mission: NavigationMission):
    m = mission
    navigating(m)
    out = m.step(view(9.0, pos_ne_m=(0.2, 9.3)))
    assert m.phase == "landing" and [c.kind for c in out.commands] == [CommandKind.LAND]
    assert m.step(view(12.0, pos_ne_m=(0.2, 9.3), armed=False)).done


def test_without_landing_it_stops_at_the_goal_before_it_finishes(tmp_path: Path):
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.5))
    params = NavigationMissionParams(path, sha, 0.0, 10.0, align_s=1.0, land_at_goal=False)
    m = NavigationMission(params)
    navigating(m)
    out = m.step(view(9.0, pos_ne_m=(0.2, 9.3), vel_ne_mps=(0.0, 2.5)))
    assert m.phase == "stopping" and not out.done and out.commands == ()
    assert out.setpoint is not None and out.setpoint.vel_ned_mps == (0.0, 0.0, -0.0)
    assert not m.step(view(9.5, pos_ne_m=(0.2, 9.8), vel_ne_mps=(0.0, 0.5))).done
    out = m.step(view(10.0, pos_ne_m=(0.2, 9.9), vel_ne_mps=(0.0, 0.1)))
    assert out.done and m.phase == "done" and out.setpoint is not None


def test_leaving_guided_or_disarming_in_flight_fails(mission: NavigationMission):
    navigating(mission)
    assert "left GUIDED" in mission.step(view(4.5, mode=5)).failed


def test_a_bad_policy_file_fails_at_construction(tmp_path: Path):
    with pytest.raises(PolicyLoadError, match="no such file"):
        NavigationMission(NavigationMissionParams(tmp_path / "none.onnx", "0" * 64, 0.0, 1.0))
    path = tmp_path / "p.safetensors"
    constant_policy(path, (0.0, 0.0))
    with pytest.raises(PolicyLoadError, match="does not match"):
        NavigationMission(NavigationMissionParams(path, "1" * 64, 0.0, 1.0))


# ----------------------------------------------------------------------------- the loop supervisor
def fly(
    m: NavigationMission,
    t0_s: float,
    until_s: float,
    steps: list[int] | None = None,
    rays: Callable[[float], tuple[float | None, ...]] = lambda t: (20.0,) * 9,
) -> list[tuple[float, MissionOutput]]:
    """Tick the mission every 0.1 s from t0_s, the vehicle following each velocity setpoint at once;
    `steps` gets the mission's policy step count after each tick."""
    pos, vel = (0.0, 0.0), (0.0, 0.0)
    outs: list[tuple[float, MissionOutput]] = []
    t = t0_s
    while t < until_s and m.phase in ("navigate", "align"):
        out = m.step(view(t, pos_ne_m=pos, vel_ne_mps=vel, obstacle_scan=scan(t, rays(t))))
        outs.append((t, out))
        if steps is not None:
            steps.append(m.policy_steps)
        if out.setpoint is not None:
            vel = (out.setpoint.vel_ned_mps[0], out.setpoint.vel_ned_mps[1])
        pos = (pos[0] + 0.1 * vel[0], pos[1] + 0.1 * vel[1])
        t = round(t + 0.1, 6)
    return outs


def circling(tmp_path: Path, **kw: object) -> NavigationMission:
    """A policy that always turns right at half the limit at full throttle: it circles (radius 3.8 m)."""
    path = tmp_path / "circle.safetensors"
    sha = constant_policy(path, (0.5, 0.9))
    return NavigationMission(NavigationMissionParams(path, sha, 0.0, 30.0, align_s=1.0, **kw))


def test_a_policy_that_circles_is_stopped_turned_to_the_goal_and_restarted(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    m = circling(tmp_path)
    navigating(m)
    steps: list[int] = []
    outs = fly(m, 4.1, 60.0, steps)
    recovering = [(t, o) for t, o in outs if "(recover:" in o.phase]
    assert recovering, "the supervisor never acted"
    t_first, first = recovering[0]
    # Three quarters of a turn and a bit (loop_turn_rad 1.5 pi): 9 deg a step; then 2 s of recovery.
    assert 6.0 < t_first - 4.1 < 9.0
    assert first.phase == "navigate (recover: loop)" and first.hold == ""
    sp = first.setpoint
    assert sp.vel_ned_mps[:2] == (0.0, 0.0)
    ones = [t for t, o in recovering if t < t_first + 3.0]
    assert ones[-1] - t_first == pytest.approx(1.9)  # loop_recover_s = 2 s at 0.1 s ticks
    assert any("loop 1 of at most 3: heading wound" in r.message for r in caplog.records)
    # The yaw setpoint during the recovery is the goal's bearing from where the loop was detected.
    yaws = {round(o.setpoint.yaw_rad, 9) for t, o in recovering if t < t_first + 3.0}
    assert len(yaws) == 1
    # Then the policy flies again from rest with a fresh state: 0.36 m/s, 9 deg off the goal bearing.
    after = next(o for t, o in outs if t > ones[-1])
    assert after.phase == "navigate"
    vn, ve, _ = after.setpoint.vel_ned_mps
    assert math.hypot(vn, ve) == pytest.approx(0.36, abs=1e-6)
    assert math.atan2(ve, vn) == pytest.approx(next(iter(yaws)) + 0.05 * math.pi, abs=1e-6)
    # No policy step during the recovery.
    during = [n for (t, _), n in zip(outs, steps, strict=True) if t_first <= t <= ones[-1]]
    assert len(set(during)) == 1 and during[0] < steps[-1]
    # Bounded: it kept circling, was recovered three times (max_loop_recoveries) and then left alone.
    assert m.loop_recoveries == 3
    starts = [
        t
        for (t, o), (_, prev) in zip(outs[1:], outs, strict=False)
        if "(recover:" in o.phase and "(recover:" not in prev.phase
    ]
    assert len(starts) == 3 and outs[-1][0] - starts[-1] > 20.0
    assert m.phase == "navigate" and "(recover:" not in outs[-1][1].phase


def test_with_the_supervisor_off_a_circling_policy_is_left_alone(tmp_path: Path) -> None:
    m = circling(tmp_path, max_loop_recoveries=0)
    navigating(m)
    outs = fly(m, 4.1, 40.0)
    assert m.loop_recoveries == 0 and not any("(recover:" in o.phase for _, o in outs)


def test_a_flight_that_makes_progress_is_untouched_by_the_supervisor(tmp_path: Path) -> None:
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.9))
    m = NavigationMission(NavigationMissionParams(path, sha, 0.0, 10.0, align_s=1.0))
    navigating(m)
    outs = fly(m, 4.1, 30.0)
    assert m.phase == "landing" and m.loop_recoveries == 0
    assert not any("(recover:" in o.phase for _, o in outs)


def test_turning_most_of_a_turn_onto_the_goal_is_not_a_loop(tmp_path: Path) -> None:
    # Where the circling policy is after 300 deg of turning (a flight without the supervisor), as the goal:
    # the way there first leads away from it, then closes on it, and arrives before a full turn.
    free = circling(tmp_path, max_loop_recoveries=0)
    navigating(free)
    outs = fly(free, 4.1, 40.0)
    vel = [o.setpoint.vel_ned_mps for _, o in outs]
    turned = np.unwrap([math.atan2(v[1], v[0]) for v in vel]) - math.atan2(vel[0][1], vel[0][0])
    k = int(np.argmax(turned >= math.radians(300.0)))
    pos = np.cumsum([(0.1 * v[0], 0.1 * v[1]) for v in vel], axis=0)[k - 1]
    m = circling(tmp_path)
    m.params = replace(
        m.params, goal_n_m=float(pos[0]), goal_e_m=float(pos[1]), initial_heading_rad=0.5 * math.pi
    )
    navigating(m)
    outs = fly(m, 4.1, 30.0)
    assert m.phase == "landing" and m.loop_recoveries == 0
    assert not any("(recover:" in o.phase for _, o in outs)


@pytest.mark.parametrize(
    ("key", "value", "expected"),
    [
        ("loop_turn_rad", 0.0, r"loop_turn_rad = 0\.0: expected a number > 0"),
        ("loop_turn_rad", math.nan, r"loop_turn_rad = nan: expected a number > 0"),
        ("loop_progress_m", -1.0, r"loop_progress_m = -1\.0: expected a number > 0"),
        ("loop_recover_s", math.inf, r"loop_recover_s = inf: expected a number > 0"),
        ("max_loop_recoveries", -1, r"max_loop_recoveries = -1: expected >= 0"),
        ("loop_approach_m", -1.0, r"loop_approach_m = -1\.0: expected a number >= 0"),
        ("loop_approach_mps", 0.0, r"loop_approach_mps = 0\.0: expected a number > 0"),
        ("loop_approach_clear_m", math.nan, r"loop_approach_clear_m = nan: expected a number > 0"),
        ("velocity_lead_gain", -0.5, r"velocity_lead_gain = -0\.5: expected a number >= 0"),
        ("velocity_lead_gain", math.nan, r"velocity_lead_gain = nan: expected a number >= 0"),
        ("time_scale", 0.0, r"time_scale = 0\.0: expected a number in \(0, 1\]"),
        ("time_scale", -0.5, r"time_scale = -0\.5: expected a number in \(0, 1\]"),
        ("time_scale", 1.5, r"time_scale = 1\.5: expected a number in \(0, 1\]"),
        ("time_scale", math.nan, r"time_scale = nan: expected a number in \(0, 1\]"),
    ],
)
def test_bad_loop_supervisor_values_are_refused(
    tmp_path: Path, key: str, value: float, expected: str
) -> None:
    path = tmp_path / "p.safetensors"
    sha = constant_policy(path, (0.0, 0.0))
    with pytest.raises(PolicyError, match=expected):
        NavigationMission(NavigationMissionParams(path, sha, 0.0, 1.0, **{key: value}))


# ----------------------------------------------------------------------------- lag compensation
def test_the_velocity_lead_adds_the_gain_times_the_vehicles_lag_behind_the_model(tmp_path: Path) -> None:
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.5))
    led = NavigationMission(
        NavigationMissionParams(path, sha, 0.0, 10.0, align_s=1.0, velocity_lead_gain=1.5)
    )
    plain = NavigationMission(replace(led.params, velocity_lead_gain=0.0))
    for m in (led, plain):
        navigating(m)
        m.step(view(4.2, vel_ne_mps=(0.0, 0.1)))
    # The model flies 0.4 m/s east after two steps; the vehicle lags at 0.1 m/s east and 0.05 m/s north.
    lagging = view(4.3, vel_ne_mps=(0.05, 0.1))
    vn, ve, _ = led.step(lagging).setpoint.vel_ned_mps  # type: ignore[union-attr, misc]
    assert (vn, ve) == pytest.approx((0.0 + 1.5 * (0.0 - 0.05), 0.4 + 1.5 * (0.4 - 0.1)))
    assert plain.step(lagging).setpoint.vel_ned_mps[:2] == pytest.approx((0.0, 0.4))  # type: ignore[union-attr, index]
    # A vehicle on the model's velocity gets the model's velocity; without a velocity, no lead.
    assert led.step(view(4.35, vel_ne_mps=(0.0, 0.4))).setpoint.vel_ned_mps[:2] == pytest.approx((0.0, 0.4))  # type: ignore[union-attr, index]
    assert led.step(view(4.38, vel_ne_mps=None)).setpoint.vel_ned_mps[:2] == pytest.approx((0.0, 0.4))  # type: ignore[union-attr, index]


# ----------------------------------------------------------------------------- time scale
def test_a_time_scale_flies_the_models_path_slower_each_step_as_far(tmp_path: Path) -> None:
    path = tmp_path / "straight.safetensors"
    sha = constant_policy(path, (0.0, 0.5))
    plain = NavigationMission(NavigationMissionParams(path, sha, 0.0, 10.0, align_s=1.0))
    slow = NavigationMission(replace(plain.params, time_scale=0.5))
    for m in (plain, slow):
        navigating(m)
    # The model's first step from rest is 0.2 m/s along the heading (east); the slow mission flies half.
    v_plain = plain.step(view(4.1)).setpoint.vel_ned_mps  # type: ignore[union-attr]
    v_slow = slow.step(view(4.1)).setpoint.vel_ned_mps  # type: ignore[union-attr]
    assert v_plain[:2] == pytest.approx((0.0, 0.2), abs=1e-6)  # type: ignore[index]
    assert v_slow[:2] == pytest.approx((0.0, 0.1), abs=1e-6)  # type: ignore[index]
    assert (plain.step_ns, slow.step_ns) == (int(0.2 * S), int(0.4 * S))
    # Each step as far as the policy's own: half the speed for twice the time.
    assert v_slow[1] * slow.step_ns == pytest.approx(v_plain[1] * plain.step_ns)  # type: ignore[index]
    # The next policy step comes 0.4 s later, with the model's second step (0.4 m/s) flown at half.
    slow.step(view(4.31))
    assert slow.policy_steps == 1
    out = slow.step(view(4.51))
    assert slow.policy_steps == 2
    assert out.setpoint.vel_ned_mps[:2] == pytest.approx((0.0, 0.2), abs=1e-6)  # type: ignore[union-attr, index]


def circling_round_its_goal(tmp_path: Path) -> NavigationMission:
    """The circling policy with its goal at the centre of the circle it flies (found by flying it without
    the supervisor), a radius from the goal: never within C, and within loop_approach_m (5 m here)."""
    free = circling(tmp_path, max_loop_recoveries=0)
    navigating(free)
    vel = [o.setpoint.vel_ned_mps for _, o in fly(free, 4.1, 30.0)]  # type: ignore[union-attr]
    pos = np.cumsum([(0.1 * v[0], 0.1 * v[1]) for v in vel], axis=0)[-100:]  # type: ignore[index]
    centre = pos.mean(axis=0)
    radius = np.hypot(*(pos - centre).T)
    assert radius.min() > 2.0 and radius.max() < 5.0
    m = circling(tmp_path, loop_approach_m=5.0)
    m.params = replace(
        m.params, goal_n_m=float(centre[0]), goal_e_m=float(centre[1]), initial_heading_rad=0.5 * math.pi
    )
    navigating(m)
    return m


def test_after_a_loop_near_the_goal_with_the_way_clear_it_flies_straight_to_the_goal(tmp_path: Path) -> None:
    m = circling_round_its_goal(tmp_path)
    outs = fly(m, 4.1, 40.0)
    phases = [o.phase for _, o in outs]
    first = phases.index("navigate (recover: approach)")
    assert "navigate (recover: loop)" in phases[:first] and m.phase == "landing"
    assert (m.loop_recoveries, m.loop_approaches) == (1, 1)
    # Straight at loop_approach_mps (1 m/s) toward the goal, yawed on it, until it is within C.
    for _, o in outs[first:-1]:
        assert o.phase == "navigate (recover: approach)" and o.setpoint is not None
        vn, ve, _ = o.setpoint.vel_ned_mps  # type: ignore[misc]
        assert math.hypot(vn, ve) == pytest.approx(1.0) and math.atan2(ve, vn) == pytest.approx(
            o.setpoint.yaw_rad
        )


def test_after_a_loop_with_the_way_to_the_goal_blocked_the_policy_flies_again(tmp_path: Path) -> None:
    m = circling_round_its_goal(tmp_path)
    # A pole 1.5 m ahead, whichever way it faces: the goal is never clear.
    outs = fly(m, 4.1, 40.0, rays=lambda t: (20.0, 20.0, 20.0, 1.5, 1.5, 1.5, 20.0, 20.0, 20.0))
    phases = [o.phase for _, o in outs]
    assert "navigate (recover: loop)" in phases and "navigate (recover: approach)" not in phases
    assert m.loop_approaches == 0 and m.loop_recoveries >= 1


def test_a_way_that_closes_during_the_approach_hands_back_to_the_policy(tmp_path: Path) -> None:
    m = circling_round_its_goal(tmp_path)
    opened = fly(m, 4.1, 40.0)
    t_approach = next(t for t, o in opened if "approach" in o.phase)
    m2 = circling_round_its_goal(tmp_path)
    outs = fly(m2, 4.1, 40.0, rays=lambda t: (20.0,) * 9 if t < t_approach + 0.25 else (1.0,) * 9)
    phases = [o.phase for t, o in outs if t > t_approach]
    assert phases[:2] == ["navigate (recover: approach)"] * 2 and phases[3] == "navigate"
    assert m2.loop_approaches == 1 and m2.phase == "navigate"
