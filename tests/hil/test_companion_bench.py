"""The companion cpu benchmark's reading and reporting, on recorded inputs (the benchmark itself needs a
writable cgroup and never runs in CI)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from edge.service.config import parse_config
from edge.service.daemon import DaemonStats
from hil.bench.process_run import edge_config_text
from hil.companion_bench import (
    DETECTOR_CPU_BUDGET,
    EDGE_EXTRA,
    MAP_TABLE,
    CompanionResult,
    DaemonCounters,
    cgroup_problem,
    companion_plans,
    parse_daemon_stats,
    rows,
    setpoint_gaps,
)
from hil.learn.nav.presets import preset

# The tail of an `edge run` log of the landing flown at 20 % of a core (the counters as the daemon logs them).
RECORDED_LOG = """\
2026-12-24 08:35:57,120 INFO edge: mission phase land -> done
2026-12-24 08:35:58,311 INFO edge.service.daemon: flight log closed: /tmp/companion-x/uav1/edge/flight
2026-12-24 08:35:58,312 INFO edge.service.daemon: daemon stopped: DaemonStats(ticks=1117, overruns=0, \
setpoints_sent=769, stale_setpoints_dropped=0, commands_sent=4, rate_requests=1, link_losses=0, \
watchdog_pings=0, endpoint_errors=0, truncated_frames=0, vision_frames=0, vision_health_changes=0, \
peer_states=0, peer_states_sent=0, peer_link_failures=0, uwb_ranges=0, uwb_queue_dropped=0, uwb_failures=0)
"""


def test_daemon_stats_are_read_from_the_recorded_log() -> None:
    assert parse_daemon_stats(RECORDED_LOG) == DaemonCounters(1117, 0, 0, 769)


def test_daemon_stats_are_read_as_the_daemon_writes_them() -> None:
    stats = DaemonStats(ticks=500, overruns=3, setpoints_sent=480, stale_setpoints_dropped=2)
    assert parse_daemon_stats(f"x INFO edge: daemon stopped: {stats}\n") == DaemonCounters(500, 3, 2, 480)


def test_a_daemon_that_never_stopped_has_no_stats() -> None:
    assert parse_daemon_stats("2026-12-24 INFO edge: mission phase start -> climb\n") is None


def test_setpoint_gaps_count_the_long_ones() -> None:
    ms = 1_000_000
    times = [i * 20 * ms for i in range(100)] + [99 * 20 * ms + 90 * ms]  # one 90 ms gap at the end
    g = setpoint_gaps(times, 50.0)
    assert g.count == 101
    assert g.p50_ms == pytest.approx(20.0)
    assert g.max_ms == pytest.approx(90.0)
    assert g.long_gaps == 1
    assert g.span_s == pytest.approx(2.07)
    assert math.isnan(setpoint_gaps([5], 50.0).max_ms)


def _result(config: str, pct: int, overruns: int) -> CompanionResult:
    ms = 1_000_000
    return CompanionResult(
        config,
        pct,
        50.0,
        DaemonCounters(1000, overruns, overruns, 990),
        20.0,
        setpoint_gaps([i * 20 * ms for i in range(50)], 50.0),
        2 * (100 - pct),
        200,
        "done",
    )


def test_each_quota_is_reported_next_to_its_unconstrained_run() -> None:
    out = rows([_result("alone", 100, 0), _result("alone", 12, 1), _result("detector", 100, 0)])
    assert [r.what.split(" at ")[-1] for r in out] == [f"{p} % of one core" for p in (100, 12, 100)]
    low = out[1]
    assert low.measured.startswith("50.0 Hz, 1 overruns (1 setpoints dropped stale)")
    assert "throttled in 176/200" in low.measured
    assert low.compared_with.startswith("100 %: 50.0 Hz, 0 overruns")
    assert out[0].compared_with == "100 %: (the reference)"


def test_a_machine_without_the_cpu_controller_is_named(tmp_path: Path) -> None:
    problem = cgroup_problem(tmp_path)
    assert problem is not None and str(tmp_path) in problem and "cgroup v1 cpu controller" in problem
    (tmp_path / "cpu.cfs_quota_us").write_text("-1\n")
    assert cgroup_problem(tmp_path) is None


def test_the_map_configuration_is_the_navigation_run_with_a_mapping_section_the_daemon_accepts(
    tmp_path: Path,
) -> None:
    plans = companion_plans(tmp_path)
    assert set(plans) == {"alone", "detector", "detector budget", "peer link", "navigation", "map"}
    nav = plans["map"]
    assert nav is plans["navigation"] and nav.kind == "navigation" and nav.mode == "process"
    (v,) = nav.vehicles
    with_map = parse_config(edge_config_text(nav, v, tmp_path / "edge", extra=MAP_TABLE), tmp_path / "e.toml")
    without = parse_config(edge_config_text(nav, v, tmp_path / "edge"), tmp_path / "e.toml")
    assert without.mapping is None and with_map.mapping is not None
    assert with_map.mapping.box_min_ned_m == (-30.0, -30.0, -12.0) and with_map.mapping.depth is None
    # The box holds the whole arena the policy flies (inside its walls) up to the poles' tops.
    assert nav.navigation is not None
    half, box = preset(nav.navigation.preset).arena_half_m, with_map.mapping
    lows, highs = box.box_min_ned_m[:2], box.box_max_ned_m[:2]
    assert all(lo <= -half and hi >= half for lo, hi in zip(lows, highs, strict=True))
    assert -box.box_min_ned_m[2] >= nav.navigation.obstacle_height_m


def test_the_detector_budget_configuration_is_the_vision_run_with_its_perception_paced(
    tmp_path: Path,
) -> None:
    """The budget's key joins the vision run's own [perception] section: the camera, model and everything
    else as the detector configuration has them."""
    plans = companion_plans(tmp_path)
    vision = plans["detector budget"]
    assert vision is plans["detector"] and vision.variant == "vision"
    v = vision.vehicles[0]
    paced = edge_config_text(vision, v, tmp_path / "edge", extra=EDGE_EXTRA["detector budget"])
    plain = edge_config_text(vision, v, tmp_path / "edge")
    p, q = (parse_config(t, tmp_path / "e.toml", check_files=False).perception for t in (paced, plain))
    assert p is not None and q is not None
    assert (p.cpu_budget, q.cpu_budget) == (DETECTOR_CPU_BUDGET, 0.0)
    assert replace(p, cpu_budget=0.0) == q
