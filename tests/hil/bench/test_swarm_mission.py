"""The swarm target mission on the JSBSim lockstep bench (hil.bench.swarm_mission): a short flight of two
vehicles with the daemon's auction over the peer link, one with a decoy and a partition, and the scenario's
bad input named by key."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from hil.bench.cli import main as bench_main
from hil.bench.scenario import ScenarioError
from hil.bench.swarm_mission import (
    CLAIMS_SAMPLE_S,
    DecoyFault,
    PartitionFault,
    VehicleResult,
    fly_swarm_mission,
    load_swarm_mission_scenario,
    loss_detected_s,
    partition_report,
    run_scenario,
    summarize,
    swarm_mission_scenario_names,
)
from hil.bench.swarm_mission import main as module_main

WORLD = """
name = "mission_tiny"
origin_lat_deg = 44.725801
origin_lon_deg = -93.075866
origin_alt_msl_m = 285.2111

[arena]
n_min_m = -8.0
n_max_m = 16.0
e_min_m = -6.0
e_max_m = 14.0
ceiling_m = 20.0

[[obstacles]]
type = "cylinder"
center_n_m = 3.0
center_e_m = 4.0
radius_m = 0.5
height_m = 1.5

[[targets]]
name = "a"
kind = "target"
pos_ned_m = [4.0, 1.5, -0.5]
size_m = 1.0

[[targets]]
name = "b"
kind = "target"
pos_ned_m = [3.5, 6.5, -2.0]
size_m = 1.0
post_m = 1.5
"""

SCENARIO = """
name = "tiny_mission"
kind = "swarm_mission"
world = "world.toml"
runs = 1
seed = 3
variants = ["auction"]
max_sim_s = 60.0

[vehicles]
count = 2
start_n_m = -2.0
centre_e_m = 4.0
spacing_m = 4.0

[area]
n_min_m = 0.0
n_max_m = 6.0
e_min_m = 0.0
e_max_m = 8.0

[mission]
search_height_m = 3.0
lane_spacing_m = 4.0
service_s = 1.0
max_mission_s = 60.0

[camera]
rate_hz = 2.0
"""


def _write(tmp_path: Path, scenario: str = SCENARIO, world: str = WORLD) -> Path:
    (tmp_path / "world.toml").write_text(world, encoding="utf-8")
    path = tmp_path / "sc.toml"
    path.write_text(scenario, encoding="utf-8")
    return path


def test_two_vehicles_find_allocate_and_service_every_target_once_and_land(tmp_path: Path) -> None:
    """The daemon's mission and auction on two JSBSim vehicles: the detector finds both targets, one on
    the ground and one on a 1.5 m post (nobody told their heights), the auction gives one to each over
    the peer link, each is serviced once (the truth's target within the service radius), both vehicles
    land at home, no pair inside 2 m (about 11 s of CPU). Cut with the ground target's plane, as every
    ray was before the 3-D target map, the post's target was never serviced (1 of 2)."""
    sc = load_swarm_mission_scenario(_write(tmp_path))
    row = fly_swarm_mission(sc, "auction", sc.seed)
    assert row["serviced"] == 2 and row["targets"] == 2
    assert row["completion_s"] is not None
    assert row["duplicates"] == 0 and row["false_services"] == 0
    assert row["collisions"] == 0 and row["landed_home"] == 2 and row["end_s"] is not None
    assert row["min_separation_m"] >= 2.0 and row["conflicts"] == 0
    services = [s for v in row["per_vehicle"] for s in v["services"]]
    assert sorted(s["true_target"] for s in services) == ["a", "b"]
    assert all(s["miss_m"] <= sc.mission.service_radius_m for s in services)
    # Each vehicle took one: the allocation split them over the link, and the link carried both ways.
    assert [len(v["services"]) for v in row["per_vehicle"]] == [1, 1]
    assert all(v["peer_link"]["messages_received"] > 0 for v in row["per_vehicle"])
    assert all(not v["assigner_drops"] for v in row["per_vehicle"])
    s = summarize(sc, [row])
    assert s["aims"]["no_duplicates"]["met"] and s["by_variant"]["auction"]["complete"] == 1


def test_the_shipped_scenario_loads_with_each_swarm_size() -> None:
    assert "swarm_mission" in swarm_mission_scenario_names()
    sc = load_swarm_mission_scenario("swarm_mission")
    assert sc.vehicles.count == 3 and len(sc.targets) == 5 and sc.variants == ("auction", "greedy", "oracle")
    for n in (3, 5, 8):
        starts = sc.with_options(count=n).starts_ne_m()
        assert len(starts) == n


def test_a_target_inside_an_obstacle_is_refused_at_load_naming_it(tmp_path: Path) -> None:
    world = WORLD.replace("pos_ned_m = [4.0, 1.5, -0.5]", "pos_ned_m = [3.0, 4.2, -0.5]")
    with pytest.raises(
        ScenarioError,
        match=r"world: .*targets\[0\]\.pos_ned_m: target 'a' is inside obstacles\[0\]",
    ):
        load_swarm_mission_scenario(_write(tmp_path, world=world))


def test_no_targets_is_refused_at_load(tmp_path: Path) -> None:
    world = WORLD.split("[[targets]]", maxsplit=1)[0]
    with pytest.raises(
        ScenarioError, match=r"world: world 'mission_tiny' declares no \[\[targets\]\].*M = 0"
    ):
        load_swarm_mission_scenario(_write(tmp_path, world=world))


def test_one_vehicle_is_refused_in_the_file_and_on_the_command_line(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"vehicles\.count: 1: a swarm mission needs at least 2 vehicles"):
        load_swarm_mission_scenario(_write(tmp_path, SCENARIO.replace("count = 2", "count = 1")))
    sc = load_swarm_mission_scenario(_write(tmp_path))
    with pytest.raises(ScenarioError, match=r"--count: 1: a swarm mission needs at least 2 vehicles"):
        sc.with_options(count=1)


def test_other_bad_keys_are_named(tmp_path: Path) -> None:
    bad = (
        SCENARIO.replace('variants = ["auction"]', 'variants = ["auction", "hungarian"]')
        .replace("rate_hz = 2.0", "rate_hz = 0.0")
        .replace("n_max_m = 6.0", "n_max_m = -1.0")
        + '\n[[faults]]\nkind = "edge_kill"\nvehicle = 3\n'
    )
    with pytest.raises(ScenarioError) as exc:
        load_swarm_mission_scenario(_write(tmp_path, bad))
    text = str(exc.value)
    assert "variants: unknown variant 'hungarian'" in text
    assert "camera.rate_hz" in text
    assert "area.n_max_m" in text
    assert "faults[0].vehicle: 3" in text


@pytest.mark.parametrize("value", ["3.0", "nan", "inf", "-0.5"])
def test_a_target_height_that_is_not_finite_negative_or_not_below_the_flight_is_named(
    tmp_path: Path, value: str
) -> None:
    bad = SCENARIO.replace("service_s = 1.0", f"service_s = 1.0\ntarget_height_m = {value}")
    with pytest.raises(ScenarioError, match=r"mission\.target_height_m: expected a finite number") as exc:
        load_swarm_mission_scenario(_write(tmp_path, bad))
    # NaN and inf are refused by the scenario's number check, the rest by the mission's own rule.
    tail = f"got {value}" if value in ("nan", "inf") else f"below search_height_m (3), got {float(value)!r}"
    assert str(exc.value).endswith(tail), str(exc.value)
    ok = SCENARIO.replace("service_s = 1.0", "service_s = 1.0\ntarget_height_m = 2.5")
    assert load_swarm_mission_scenario(_write(tmp_path, ok)).mission.target_height_m == 2.5


def test_hil_bench_lists_the_mission_scenarios_and_refuses_what_they_cannot_do(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert bench_main(["bench", "list"]) == 0
    out = capsys.readouterr().out
    for name in (
        "swarm_mission ",
        "edge_kill",
        "peer_loss",
        "swarm_mission_decoy",
        "swarm_mission_partition",
    ):
        assert name in out, name
    path = _write(tmp_path)
    assert bench_main(["bench", "run", str(path), "--mode", "process", "--out", str(tmp_path / "o")]) == 2
    assert "--mode process: a swarm mission scenario flies in lockstep" in capsys.readouterr().err
    assert bench_main(["bench", "run", str(path), "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--workers 0: must be at least 1" in capsys.readouterr().err
    assert bench_main(["bench", "run", str(path), "--ray", "nohost", "--out", str(tmp_path / "o")]) == 2
    assert "--ray 'nohost': expected HOST:PORT" in capsys.readouterr().err
    assert module_main([str(path), "--workers", "0"]) == 2
    assert "--workers 0: must be at least 1" in capsys.readouterr().err
    assert module_main([str(path), "--ray", "127.0.0.1:9"]) == 2
    assert "--ray 127.0.0.1:9: no Ray cluster answers at 127.0.0.1:9" in capsys.readouterr().err
    bad = _write(tmp_path, SCENARIO.replace("count = 2", "count = 1"))
    assert bench_main(["bench", "run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "vehicles.count: 1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    path = _write(tmp_path)
    assert module_main([str(path), "--count", "1"]) == 2
    assert "--count: 1: a swarm mission needs at least 2 vehicles" in capsys.readouterr().err
    assert module_main([str(path), "--loss", "2"]) == 2
    assert "--loss: expected a probability in [0, 1), got 2.0" in capsys.readouterr().err


@pytest.mark.slow
def test_the_module_s_exit_status_is_its_aims(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`python -m hil.bench.swarm_mission` exits as `hil bench run` does: 1 when an aim is not met (one
    run is fewer seeds than the paired aims need), with every aim printed."""
    short = SCENARIO.replace("max_sim_s = 60.0", "max_sim_s = 12.0")
    path = _write(tmp_path, short.replace('["auction"]', '["auction", "oracle"]'))
    assert module_main([str(path), "--runs", "1", "--out", str(tmp_path / "out")]) == 1
    aims = json.loads((tmp_path / "out" / "metrics.json").read_text())["summary"]["aims"]
    assert not aims["over_oracle"]["met"] and "1 paired seeds: at least 5" in aims["over_oracle"]["note"]
    assert aims["no_duplicates"]["met"]
    assert '"over_oracle"' in capsys.readouterr().out
    path = _write(tmp_path, short)  # the auction alone: its aims are met
    assert module_main([str(path), "--runs", "1", "--out", str(tmp_path / "out2")]) == 0


@pytest.mark.slow
def test_runs_fanned_out_to_worker_processes_give_the_same_rows_in_the_same_order(tmp_path: Path) -> None:
    """Two variants on two seeds, 12 s of flight each, in this process and in two spawned workers (their
    own interpreters, their own hash seeds): the same rows but the wall time, listed in run and variant
    order whatever order the workers finished in."""
    short = SCENARIO.replace("max_sim_s = 60.0", "max_sim_s = 12.0")
    short = short.replace('["auction"]', '["auction", "greedy"]')
    sc = load_swarm_mission_scenario(_write(tmp_path, short)).with_options(runs=2)
    seen: list[tuple[int, str]] = []
    serial = run_scenario(sc, tmp_path / "serial")
    fanned = run_scenario(
        sc, tmp_path / "fanned", on_row=lambda r: seen.append((r["run"], r["variant"])), workers=2
    )
    order = [(1, "auction"), (1, "greedy"), (2, "auction"), (2, "greedy")]
    assert [(r["run"], r["variant"]) for r in fanned["runs"]] == order and sorted(seen) == order

    def without_wall(m: dict[str, Any]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in m["runs"]]

    assert without_wall(fanned) == without_wall(serial)
    assert fanned["summary"] == serial["summary"]
    assert [r["seed"] for r in fanned["runs"]] == [3, 3, 4, 4]
    assert json.loads((tmp_path / "fanned" / "metrics.json").read_text())["runs"][3]["variant"] == "greedy"


def _rows(completions: dict[str, list[float]]) -> list[dict[str, Any]]:
    """Rows as fly_swarm_mission writes them, with only the completion times differing."""
    base = {
        "end_s": 60.0,
        "distance_m": 100.0,
        "serviced": 2,
        "targets": 2,
        "duplicates": 0,
        "false_services": 0,
        "allocation_changes": 1,
        "min_separation_m": 3.0,
        "conflicts": 0,
        "collisions": 0,
    }
    return [
        {**base, "variant": v, "seed": seed, "completion_s": t}
        for v, times in completions.items()
        for seed, t in enumerate(times, start=1)
    ]


def test_the_completion_aims_rest_on_a_paired_bound_over_enough_seeds(tmp_path: Path) -> None:
    """The auction's completion against the oracle's and greedy's is judged per seed, on the 95 % bound
    of the paired ratios, never on their mean alone, and not at all on fewer than five seeds."""
    sc = load_swarm_mission_scenario(_write(tmp_path))
    oracle = [40.0, 50.0, 45.0, 42.0, 48.0, 44.0]
    greedy = [t * 1.6 for t in oracle]
    # 5 % over the oracle on every seed: the bound is 5 % too, both aims met
    aims = summarize(sc, _rows({"auction": [t * 1.05 for t in oracle], "oracle": oracle, "greedy": greedy}))[
        "aims"
    ]
    assert aims["over_oracle"]["met"] and aims["under_greedy"]["met"]
    assert aims["over_oracle"]["value"] == pytest.approx(0.05, abs=1e-4) and aims["over_oracle"]["seeds"] == 6
    assert aims["over_oracle"]["ci95"] == pytest.approx([0.05, 0.05], abs=1e-4)
    # a mean of 8 % over it, but 0 % on half the seeds and 16 % on the others: the bound is above 10 %
    spread = [t * (1.0 if i % 2 else 1.16) for i, t in enumerate(oracle)]
    aims = summarize(sc, _rows({"auction": spread, "oracle": oracle}))["aims"]
    assert aims["over_oracle"]["value"] == pytest.approx(0.08, abs=1e-4)
    assert aims["over_oracle"]["ci95"][1] > 0.10 and not aims["over_oracle"]["met"]
    # greedy only 15 % slower than the auction on every seed: the auction is 13 % shorter, short of 20 %
    aims = summarize(sc, _rows({"auction": oracle, "greedy": [t * 1.15 for t in oracle]}))["aims"]
    assert (
        aims["under_greedy"]["value"] == pytest.approx(1 - 1 / 1.15, abs=1e-4)
        and not aims["under_greedy"]["met"]
    )
    # three seeds, however good, are no verdict: not met, and the report says why
    aims = summarize(sc, _rows({"auction": oracle[:3], "oracle": oracle[:3]}))["aims"]
    assert not aims["over_oracle"]["met"] and aims["over_oracle"]["note"] == "3 paired seeds: at least 5"


def test_the_loss_time_is_the_last_survivor_s_and_a_lost_vehicle_counted_alive_again_is_counted() -> None:
    dead = VehicleResult(2, killed_at_s=10.0)
    a = VehicleResult(1, lost_changes=[(11.1, (2,))])
    b = VehicleResult(3, lost_changes=[(4.0, (1,)), (4.2, ()), (11.3, (2,))])
    assert loss_detected_s(dead, [a, b]) == (1.3, 0)
    flapping = VehicleResult(3, lost_changes=[(11.2, (2,)), (11.22, ()), (11.4, (2,)), (11.42, ())])
    assert loss_detected_s(dead, [a, flapping]) == (1.2, 2)
    assert loss_detected_s(dead, [a, VehicleResult(3)]) == (None, 0)


# ----------------------------------------------------------------------------- decoy and partition
DECOY = """
[[faults]]
kind = "decoy"
vehicle = 1
pos_ne_m = [10.0, 4.0]
frames = 4
"""
PARTITION = """
[[faults]]
kind = "partition"
groups = [[1], [2]]
start_s = 6.0
duration_s = 4.0
"""
# The tiny field 12 m long, so that the decoy stands 5 m or more from both targets; flown 25 s (both
# targets are serviced by 13.5 s and the decoy out of every allocation by 14 s).
LONGER = SCENARIO.replace("n_max_m = 6.0", "n_max_m = 12.0").replace("max_sim_s = 60.0", "max_sim_s = 25.0")


@pytest.mark.slow  # 25 sim s of two JSBSim vehicles with cameras: about 10 s of CPU
def test_a_decoy_is_never_serviced_and_the_claims_agree_again_after_a_partition(tmp_path: Path) -> None:
    """Vehicle 1's detector reports a target at (10, 4) on four frames (7.0-8.5 s) while the link is cut
    between the two vehicles (6-10 s): the decoy's track is confirmed and assigned to vehicle 1, then
    refuted when its camera looks there and sees nothing (SwarmAssigner's negative evidence), and never
    serviced; both real targets are serviced once. Cut off, each vehicle counts the other lost and both
    hold target a (vehicle 1 services it at 8.3 s); after the heal the serviced set and the claims spread
    and the claims agree within a round. Without the negative evidence (max_misses never reached) the
    decoy was serviced at 15.6 s, 6.3 m from any target."""
    sc = load_swarm_mission_scenario(_write(tmp_path, LONGER + DECOY + PARTITION))
    row = fly_swarm_mission(sc, "auction", sc.seed)
    (decoy,) = row["decoys"]
    assert decoy["frames"] == 4 and decoy["assigned"], decoy  # it was seen, confirmed and flown to
    assert row["decoy_services"] == 0 and decoy["services"] == 0
    assert decoy["dead_after_s"] is not None and decoy["dead_after_s"] < 10.0, decoy
    assert row["serviced"] == 2 and row["duplicates"] == 0 and row["false_services"] == 0
    (cut,) = row["partitions"]
    assert cut["diverged_s"] > 1.0, cut  # the partition did split the claims
    assert cut["reconsistent_s"] is not None and cut["reconsistent_s"] <= 1.0, cut
    assert row["reconsistent_s"] == cut["reconsistent_s"]
    # The maps hold the same true targets again after the heal (SwarmAssigner's resync).
    assert cut["maps_reconsistent_s"] is not None and cut["maps_reconsistent_s"] <= 2.0, cut
    assert row["conflicts"] == 0 and row["collisions"] == 0
    s = summarize(sc, [row])
    assert s["aims"]["decoy_never_serviced"]["met"] and s["aims"]["consistent_after_heal"]["met"]


def test_the_shipped_decoy_and_partition_scenarios_load() -> None:
    dec = load_swarm_mission_scenario("swarm_mission_decoy")
    (d,) = dec.faults
    assert isinstance(d, DecoyFault) and d.vehicle == 2 and d.pos_ne_m == (8.0, 20.0) and d.frames == 4
    par = load_swarm_mission_scenario("swarm_mission_partition")
    (q,) = par.faults
    assert isinstance(q, PartitionFault) and q.groups == ((1,), (2, 3)) and (q.start_s, q.end_s) == (12, 22)
    # Fewer vehicles on the command line than a partition names: refused, naming the key.
    with pytest.raises(
        ScenarioError, match=r"faults\[0\]\.groups: 3: the scenario flies vehicles 1\.\.2 \(--count\)"
    ):
        par.with_options(count=2)


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        (
            DECOY.replace("vehicle = 1", "vehicle = 3"),
            r"faults\[0\]\.vehicle: 3: the scenario flies vehicles 1\.\.2",
        ),
        (
            DECOY.replace("[10.0, 4.0]", "[10.0, 9.0]"),
            r"faults\[0\]\.pos_ne_m: \(10, 9\) is outside the search area \(n 0\.\.12, e 0\.\.8\)",
        ),
        (
            DECOY.replace("[10.0, 4.0]", "[3.0, 4.2]"),
            r"faults\[0\]\.pos_ne_m: \(3, 4\.2\) is inside obstacles\[0\]",
        ),
        (
            DECOY.replace("[10.0, 4.0]", "[7.0, 3.0]"),
            r"faults\[0\]\.pos_ne_m: \(7, 3\) is within 5 m of target 'a'",
        ),
        (
            DECOY.replace("[10.0, 4.0]", "[10.0, nan]"),
            r"faults\[0\]\.pos_ne_m\[1\]: expected a finite number",
        ),
        (DECOY.replace("frames = 4", "frames = 0"), r"faults\[0\]\.frames: expected a value in \[1, 100\]"),
        (DECOY + "height_m = -0.5\n", r"faults\[0\]\.height_m: expected a value in \(0, 100\)"),
        (DECOY + "start_s = -1.0\n", r"faults\[0\]\.start_s: expected a value in \[0, 3600\]"),
        (DECOY + "after_s = 1.0\n", r"faults\[0\]\.after_s: unknown key"),
        (
            PARTITION.replace("[[1], [2]]", "[[1], [1, 2]]"),
            r"faults\[0\]\.groups\[1\]: vehicles \[1\] are in another",
        ),
        (
            PARTITION.replace("[[1], [2]]", "[[1], [3]]"),
            r"faults\[0\]\.groups: 3: the scenario flies vehicles 1\.\.2",
        ),
        (
            PARTITION.replace("[[1], [2]]", "[[1, 2]]"),
            r"faults\[0\]\.groups: one group of every vehicle 1\.\.2",
        ),
        (PARTITION.replace("[[1], [2]]", "[[], [2]]"), r"faults\[0\]\.groups\[0\]: an empty group"),
        (PARTITION.replace("[[1], [2]]", "[]"), r"faults\[0\]\.groups: expected one or more groups"),
        (
            PARTITION.replace("duration_s = 4.0", "duration_s = -4.0"),
            r"faults\[0\]\.duration_s: -4: expected a",
        ),
        (PARTITION.replace("start_s = 6.0\n", ""), r"faults\[0\]\.start_s: missing"),
        (
            PARTITION.replace('kind = "partition"', 'kind = "partitoin"'),
            r"faults\[0\]\.kind: unknown fault kind",
        ),
    ],
)
def test_a_bad_decoy_or_partition_is_refused_naming_its_key(tmp_path: Path, fault: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        load_swarm_mission_scenario(_write(tmp_path, LONGER + fault))
    assert load_swarm_mission_scenario(_write(tmp_path, LONGER + DECOY + PARTITION)).faults


def test_the_partition_report_counts_the_split_the_heal_and_later_disagreement() -> None:
    f = PartitionFault("partition", ((1,),), 1.0, 1.0)
    dt = CLAIMS_SAMPLE_S
    samples = [(k * dt, not (1.2 <= k * dt < 2.3) and abs(k * dt - 3.0) > 0.01) for k in range(80)]
    q = partition_report(f, samples, 4.0)
    assert q["diverged_s"] == pytest.approx(0.8) and q["reconsistent_s"] == pytest.approx(0.3)
    assert q["inconsistent_after_s"] == pytest.approx(dt)
    assert partition_report(f, [(t, t < 1.5) for t, _ in samples], 4.0)["reconsistent_s"] is None


def test_the_partition_report_times_the_maps_holding_the_same_true_targets_again() -> None:
    """Vehicle 1 found target b during the cut (1-2 s); vehicle 2's map has it 0.4 s after the heal."""
    f = PartitionFault("partition", ((1,),), 1.0, 1.0)
    dt = CLAIMS_SAMPLE_S
    a, ab = frozenset({"a"}), frozenset({"a", "b"})
    maps = [(k * dt, [ab if k * dt >= 1.5 else a, ab if k * dt >= 2.4 - 1e-9 else a]) for k in range(80)]
    samples = [(t, True) for t, _ in maps]
    q = partition_report(f, samples, 4.0, maps)
    assert q["maps_reconsistent_s"] == pytest.approx(0.4) and q["maps_differ_at_heal"] == ["b"]
    never = [(t, [ab, a]) for t, _ in maps]
    q = partition_report(f, samples, 4.0, never)
    assert q["maps_reconsistent_s"] is None and q["maps_differ_at_heal"] == ["b"]
    assert partition_report(f, samples, 4.0)["maps_reconsistent_s"] is None  # no map samples
