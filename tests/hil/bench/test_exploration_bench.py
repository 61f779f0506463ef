"""The exploration scenario on the JSBSim lockstep bench: its file, its bad input, and a short flight."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edge.mapping.diffs import REFRESH_BYTES_PER_S
from edge.mapping.occupancy import MapConfig, OccupancyMap
from edge.service.flightlog import open_flight_log
from hil.bench.cli import main
from hil.bench.exploration_scenario import (
    exploration_scenario_names,
    exploration_scenario_path,
    load_exploration_scenario,
    run_exploration_scenario,
)
from hil.bench.scenario import ScenarioError

ROOM = """
name = "room"
origin_lat_deg = 44.7
origin_lon_deg = -93.0
origin_alt_msl_m = 285.0

[arena]
n_min_m = 0.0
n_max_m = 14.0
e_min_m = 0.0
e_max_m = 14.0
ceiling_m = 4.0

[[obstacles]]
type = "box"
center_n_m = -0.15
center_e_m = 7.0
size_n_m = 0.3
size_e_m = 14.6
height_m = 4.0

[[obstacles]]
type = "box"
center_n_m = 14.15
center_e_m = 7.0
size_n_m = 0.3
size_e_m = 14.6
height_m = 4.0

[[obstacles]]
type = "box"
center_n_m = 7.0
center_e_m = -0.15
size_n_m = 14.0
size_e_m = 0.3
height_m = 4.0

[[obstacles]]
type = "box"
center_n_m = 7.0
center_e_m = 14.15
size_n_m = 14.0
size_e_m = 0.3
height_m = 4.0

[[obstacles]]
type = "cylinder"
center_n_m = 7.0
center_e_m = 7.0
radius_m = 0.4
height_m = 4.0
"""

SCENARIO = """
name = "room_exploration"
kind = "exploration"
world = "room.toml"
seeds = [4]
strategies = ["tour"]
explore_s = 10.0
aim_s = 10.0
start_ne_m = [2.0, 2.0]
land_budget_s = 60.0

[mission]
altitude_m = 2.0
stop_distance_m = 1.0
brake_gain_per_s = 1.0

[mission.plan]
clearance_m = 1.0
unknown_near_occupied_m = 1.0

[map]
resolution_m = 0.25
pool_mb = 8.0
snapshot_period_s = 5.0

[depth]
width_px = 32
height_px = 24

[[thresholds]]
metric = "summary.tour.collisions"
max = 0

[[thresholds]]
metric = "summary.tour.completion_at_end_min"
min = {min_completion}
"""


def _files(tmp_path: Path, text: str = SCENARIO, min_completion: float = 0.1) -> Path:
    (tmp_path / "room.toml").write_text(ROOM)
    path = tmp_path / "s.toml"
    path.write_text(text.replace("{min_completion}", str(min_completion)))
    return path


def test_the_shipped_exploration_scenario_loads_with_the_papers_shape() -> None:
    assert "exploration" in exploration_scenario_names()
    sc = load_exploration_scenario("exploration")
    assert sc.world.name == "warehouse"
    assert sc.strategies == ("tour", "nearest", "lawnmower")
    assert (sc.aim_s, sc.mission.cruise_speed_mps, sc.mission.altitude_m) == (150.0, 2.0, 3.0)
    assert len(sc.seeds) >= 3 and sc.thresholds
    metrics = {t.metric for t in sc.thresholds}
    assert {"summary.tour.completion_at_aim_min", "paired.tour_over_lawnmower_t85_max"} <= metrics
    # --runs / --seed: the same seeds for every strategy
    assert sc.with_runs(2, None).seeds == sc.seeds[:2]
    assert sc.with_runs(2, 10).seeds == (10, 11)
    # a RunPlan scenario's name is not an exploration scenario
    assert exploration_scenario_path("landing") is None


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("explore_s = 10.0", "explore_sec = 10.0"), "explore_sec: unknown key (did you mean 'explore_s'?)"),
        (('strategies = ["tour"]', 'strategies = ["spiral"]'), "strategies: unknown strategy 'spiral'"),
        (("seeds = [4]", "seeds = []"), "seeds: expected one or more distinct seeds"),
        (("altitude_m = 2.0", "altitude_m = -1.0"), "altitude_m = -1.0: expected a positive number"),
        (("pool_mb = 8.0", "pool_mb = 0.001"), "map.pool_mb"),
        (
            ("start_ne_m = [2.0, 2.0]", "start_ne_m = [7.0, 7.0]"),
            "start_ne_m: the start (7.0, 7.0) at 2.0 m is inside",
        ),
        (('world = "room.toml"', 'world = "nowhere.toml"'), "world: world file"),
        (("stride_px", "stride_px"), ""),
    ],
)
def test_a_bad_exploration_scenario_names_the_file_and_key(
    tmp_path: Path, edit: tuple[str, str], message: str
) -> None:
    text = SCENARIO.replace(*edit)
    path = _files(tmp_path, text)
    if not message:
        load_exploration_scenario(path)  # the unedited file is good
        return
    with pytest.raises(ScenarioError) as exc:
        load_exploration_scenario(path)
    assert str(path) in str(exc.value) and message in str(exc.value)


def test_a_box_with_no_free_space_is_refused(tmp_path: Path) -> None:
    # a 1 x 1 m pen round the start, floor to ceiling: nothing to explore
    pen = "".join(
        f"""
[[obstacles]]
type = "box"
center_n_m = {n}
center_e_m = {e}
size_n_m = {sn}
size_e_m = {se}
height_m = 4.0
"""
        for n, e, sn, se in (
            (1.25, 2.0, 0.5, 2.0),
            (2.75, 2.0, 0.5, 2.0),
            (2.0, 1.25, 2.0, 0.5),
            (2.0, 2.75, 2.0, 0.5),
        )
    )
    path = _files(tmp_path)
    (tmp_path / "room.toml").write_text(ROOM + pen)
    with pytest.raises(
        ScenarioError, match=r"box_min_ned_m: .* m\^2 of free space .* no free space to explore"
    ):
        load_exploration_scenario(path)


def test_a_scenario_without_thresholds_could_never_fail(tmp_path: Path) -> None:
    text = SCENARIO.split("[[thresholds]]", maxsplit=1)[0]
    with pytest.raises(ScenarioError, match="thresholds"):
        load_exploration_scenario(_files(tmp_path, text))


def test_hil_bench_run_flies_the_exploration_on_the_bench_and_judges_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _files(tmp_path, min_completion=0.1)
    out = tmp_path / "out"
    assert main(["bench", "run", str(path), "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["verdict"] == "pass" and m["runs"] == {"total": 1, "ok": 1, "failed": 0, "errors": 0}
    (row,) = m["strategies"]["tour"]
    bench = row["bench"]
    # it took off through the autopilot, explored, came back and landed, without touching anything
    assert bench["landed"] and not bench["crash"] and not bench["mission_failure"]
    assert bench["explore_start_s"] > 2.0  # the take-off came first
    assert row["end_reason"] == "explored for 10 s"
    assert 0.1 < row["completion_at_end"] <= 1.0
    assert row["completion"] == sorted(row["completion"])  # a known cell stays known
    assert row["free_leaves"][-1] > row["free_leaves"][0] and row["occupied_leaves"][-1] > 0
    assert 0 < row["memory_max_bytes"] <= row["pool_bytes"]
    assert bench["feed"]["scans"] > 50 and bench["feed"]["depth_frames"] > 20 and bench["feed"]["errors"] == 0
    for name in ("completion.png", "leaves.png", "memory.png", "report.md"):
        assert (out / name).stat().st_size > 0
    flight = out / "004-tour"
    # the map file reads back (probabilities kept), and the flight log holds the map's snapshots
    cfg = MapConfig(box=load_exploration_scenario(path).box, resolution_m=0.25, pool_bytes=8 * 1024 * 1024)
    assert OccupancyMap.read(flight / "map.ot", cfg).refresh_stats().free_leaves > 0
    with open_flight_log(flight / "flight") as log:
        snapshots = [msg for _, _, msg in log.messages("/edge/map/octomap")]
    assert len(snapshots) >= 2 and snapshots[-1].final and snapshots[-1].free_leaves > 0
    assert bench["snapshots_logged"] >= 2
    # the same flight judged against a completion it cannot reach fails (exit 1), same numbers
    strict = _files(tmp_path, min_completion=0.99)
    out2 = tmp_path / "out2"
    assert main(["bench", "run", str(strict), "--out", str(out2), "--no-progress"]) == 1
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert m2["strategies"]["tour"][0]["completion"] == row["completion"]  # lockstep: bit for bit
    assert "FAIL summary.tour.completion_at_end_min" in capsys.readouterr().out


def test_hil_bench_run_refuses_what_an_exploration_scenario_cannot_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _files(tmp_path)
    assert main(["bench", "run", str(path), "--mode", "process", "--out", str(tmp_path / "o")]) == 2
    assert "--mode process" in capsys.readouterr().err
    assert main(["bench", "run", str(path), "--only", "2", "--out", str(tmp_path / "o2")]) == 2
    assert "--only [2]" in capsys.readouterr().err
    assert main(["bench", "run", str(path), "--workers", "0", "--out", str(tmp_path / "o3")]) == 2
    assert "--workers 0: must be at least 1" in capsys.readouterr().err
    assert main(["bench", "run", str(path), "--ray", "127.0.0.1:9", "--out", str(tmp_path / "o4")]) == 2
    assert "--ray 127.0.0.1:9: no Ray cluster answers" in capsys.readouterr().err
    assert not any((tmp_path / o).exists() for o in ("o", "o2", "o3", "o4"))


def _without_costs(x: object) -> object:
    """A metrics document without its wall-clock and CPU-time figures: the measured costs, which differ
    from one flight to its repeat, the only figures a fan-out may change."""
    if isinstance(x, dict):
        return {k: _without_costs(v) for k, v in x.items() if "wall" not in k and "cpu" not in k}
    if isinstance(x, list):
        return [_without_costs(v) for v in x]
    return x


@pytest.mark.slow
def test_flights_fanned_out_to_workers_score_as_they_do_in_this_process(tmp_path: Path) -> None:
    """Two strategies on two seeds (10 s of exploring each) in this process and in two spawned workers:
    the same metrics but the measured costs, in the file's seed and strategy order, and each flight's files
    where a serial run writes them."""
    text = SCENARIO.replace('["tour"]', '["tour", "lawnmower"]').replace("seeds = [4]", "seeds = [4, 5]")
    sc = load_exploration_scenario(_files(tmp_path, text))
    lines: list[str] = []
    serial = run_exploration_scenario(sc, tmp_path / "serial")
    fanned = run_exploration_scenario(sc, tmp_path / "fanned", on_result=lines.append, workers=2)
    assert _without_costs(fanned.metrics) == _without_costs(serial.metrics)
    assert [r["seed"] for r in fanned.metrics["strategies"]["lawnmower"]] == [4, 5]
    assert sorted(line.split(":")[0] for line in lines) == [
        "seed 4 lawnmower",
        "seed 4 tour",
        "seed 5 lawnmower",
        "seed 5 tour",
    ]
    for flight in ("004-tour", "005-lawnmower"):
        assert (tmp_path / "fanned" / flight / "map.ot").stat().st_size > 0


SWARM = """
[swarm]
starts_ne_m = [[2.0, 2.0], [2.0, 6.0]]
diff_period_s = 1.0
"""


def test_two_vehicles_share_their_maps_over_the_peer_link_and_keep_apart(tmp_path: Path) -> None:
    from hil.bench.exploration_swarm_lockstep import fly_lockstep_swarm

    sc = load_exploration_scenario(_files(tmp_path, SCENARIO + SWARM))
    assert sc.swarm is not None and len(sc.swarm.starts_ne_m) == 2
    res = fly_lockstep_swarm(sc.swarm_setup(4))
    assert res.ok, [(v.crash, v.mission_failure, v.mission_phase) for v in res.per_vehicle]
    assert res.near_misses == 0 and res.min_separation_m >= 2.0
    for v in res.per_vehicle:
        # each sent its own cells as signed mapdiff messages and fused the other's
        assert v.diff_messages > 0 and v.diff_bytes > 0 and v.diff_cells > 0
        assert v.diffs_applied > 0 and v.cells_applied > 0 and not v.diffs_dropped
        # and refreshed them within the scenario's default budget; a lossless link leaves them no news,
        # and the peer holds what it announced
        assert 0 < v.refresh_bytes <= REFRESH_BYTES_PER_S * res.sim_s and v.refresh_cells_new == 0
        assert v.announced_cells > 0 and min(v.held.values()) == 1.0
        assert v.state_messages > 10 and not v.link_drops
        # its own map knows about what the union does (the peer's cells arrived)
        assert v.own_completion >= 0.9 * res.completion[-1]
    assert res.completion == sorted(res.completion) and res.completion[-1] > 0.1


@pytest.mark.parametrize(
    ("swarm", "message"),
    [
        ("[swarm]\nstarts_ne_m = [[2.0, 2.0]]\n", "swarm.starts_ne_m: 1 starts: a swarm needs 2 or more"),
        ("[swarm]\nstarts_ne_m = [[2.0, 2.0], [2.0, 3.0]]\n", "swarm.starts_ne_m[1]: (2.0, 3.0) is 1.00 m"),
        (
            "[swarm]\nstarts_ne_m = [[3.0, 3.0], [2.0, 6.0]]\n",
            "the first start (3.0, 3.0) must be start_ne_m",
        ),
        (
            "[swarm]\nstarts_ne_m = [[2.0, 2.0], [2.0, 6.0]]\nloss_probability = 1.5\n",
            "swarm.loss_probability",
        ),
        (
            "[swarm]\nstarts_ne_m = [[2.0, 2.0], [2.0, 6.0]]\nrefresh_bytes_per_s = -1.0\n",
            "swarm.refresh_bytes_per_s: expected a value in [0, 1e+06]",
        ),
        (
            "[swarm]\nstarts_ne_m = [[2.0, 2.0], [2.0, 6.0]]\nrefresh_bytes_per_s = 60.0\n",
            "swarm.refresh_bytes_per_s: 60.0: 60 B a diff period of 1.0 s buys no run",
        ),
    ],
)
def test_a_bad_swarm_table_is_named(tmp_path: Path, swarm: str, message: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        load_exploration_scenario(_files(tmp_path, SCENARIO + swarm))
    assert message in str(exc.value)


def test_every_shipped_exploration_scenario_loads_and_can_fail() -> None:
    names = exploration_scenario_names()
    assert {"exploration", "exploration_field", "exploration_swarm"} <= set(names)
    worlds = {load_exploration_scenario(n).world.name for n in names}
    assert {"warehouse", "obstacle_field"} <= worlds
    for name in names:
        assert load_exploration_scenario(name).thresholds


def test_the_shipped_swarm_scenario_flies_three_vehicles_beside_one() -> None:
    sc = load_exploration_scenario("exploration_swarm")
    assert sc.swarm is not None and len(sc.swarm.starts_ne_m) == 3 and sc.strategies == ("tour",)
    assert "swarm.over_single_t85_max" in {t.metric for t in sc.thresholds}
