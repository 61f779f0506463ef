"""Several vehicles in one run: layouts, their bad input, N vehicles flying in lockstep each with its own
sysid, folder and flight log, the separation the truth shows, and two daemons in process mode."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from edge.core.types import PeerState
from edge.service.config import parse_config
from edge.service.flightlog import open_flight_log
from edge.service.tlog import mavlink_packet_length
from edge.swarm.lockstep import DriftingClock
from hil.bench.plan import parse_plan
from hil.bench.process_run import edge_config_text
from hil.bench.runconfig import draw_layout, plan_runs
from hil.bench.runner import run_scenario
from hil.bench.scenario import ScenarioError, VehiclesSpec, load_scenario
from hil.bench.swarm import SeparationMonitor
from hil.bench.trace import RunTrace
from hil.replay.flight import read_bag, read_tlog, replay_flight
from tests.hil.bench.swarm_scenarios import swarm_toml, write


def short_toml(count: int, layout: str, max_sim_s: float) -> str:
    """Vehicles that take off and start their crossing, in a few sim seconds: what N vehicles cost is N x."""
    return swarm_toml(
        count=count, layout=layout, max_sim_s=max_sim_s, spacing_m=4.0, seed=3, name="short_swarm"
    )


def short(tmp_path: Path, count: int, layout: str = "circle", max_sim_s: float = 6.0) -> Path:
    return write(tmp_path, short_toml(count, layout, max_sim_s))


def tlog_sysids(path: Path) -> set[int]:
    """The MAVLink 2 system ids of every packet in a tlog (byte 5 of a v2 frame)."""
    records, _ = read_tlog(path)
    assert all(mavlink_packet_length(r.packet) == len(r.packet) for r in records)
    return {r.packet[5] for r in records if r.packet[0] == 0xFD}


def peer_states(bag: Path) -> dict[int, int]:
    """How many PeerStates from each peer a flight log holds as core inputs."""
    counts: dict[int, int] = {}
    with open_flight_log(bag) as flight:
        for r in flight.records():
            if isinstance(r, PeerState):
                counts[r.vehicle_id] = counts.get(r.vehicle_id, 0) + 1
    return counts


# ----------------------------------------------------------------------------- layouts
def test_layouts_put_the_vehicles_where_the_docstring_says() -> None:
    line = VehiclesSpec(count=3, layout="line", spacing_m=2.0).offsets_ne_m()
    assert line == ((0.0, -2.0), (0.0, 0.0), (0.0, 2.0))
    circle = VehiclesSpec(count=4, layout="circle", radius_m=5.0).offsets_ne_m()
    assert circle[0] == pytest.approx((5.0, 0.0)) and circle[1] == pytest.approx((0.0, 5.0), abs=1e-12)
    spaced = VehiclesSpec(count=8, layout="circle", spacing_m=3.0)
    a, b = spaced.offsets_ne_m()[:2]
    assert math.dist(a, b) == pytest.approx(3.0)
    grid = VehiclesSpec(count=5, layout="grid", spacing_m=1.5).offsets_ne_m()
    assert len(set(grid)) == 5 and min(math.dist(p, q) for p in grid for q in grid if p != q) == 1.5


def test_crossing_targets_mirror_each_start_through_the_centre_and_keep_the_clearances(
    tmp_path: Path,
) -> None:
    sc = load_scenario(short(tmp_path, 6))
    starts, targets = draw_layout(sc, 1234)
    cn = sum(p[0] for p in starts) / 6
    ce = sum(p[1] for p in starts) / 6
    assert 20.0 <= cn <= 22.0 and 20.0 <= ce <= 22.0
    for s, t in zip(starts, targets, strict=True):
        assert (s[0] + t[0], s[1] + t[1]) == pytest.approx((2 * cn, 2 * ce))
    assert draw_layout(sc, 1234) == (starts, targets)


def test_explicit_starts_and_targets_are_flown_as_given(tmp_path: Path) -> None:
    text = short_toml(2, "explicit", 5.0).replace(
        'targets = "through_centre"',
        'targets = "explicit"\nstarts_ne_m = [[10.0, 10.0], [10.0, 14.0]]\n'
        "targets_ne_m = [[12.0, 10.0], [12.0, 14.0]]",
    )
    text = text.replace("[start]\nn_m = [20.0, 22.0]\ne_m = [20.0, 22.0]\n", "")
    (plan,) = plan_runs(load_scenario(write(tmp_path, text)), "lockstep", tmp_path / "out")
    assert [v.start_ned_m for v in plan.vehicles] == [(10.0, 10.0, 0.0), (10.0, 14.0, 0.0)]
    assert [v.target_ne_m for v in plan.vehicles] == [(12.0, 10.0), (12.0, 14.0)]


def test_a_process_mode_daemon_tracks_its_peers_with_the_parameters_lockstep_flies(tmp_path: Path) -> None:
    text = (
        short_toml(2, "circle", 5.0)
        + "[core.peers]\nrange_sigma_m = 0.2\nbroadcast_error_correlation_s = 1.0\n"
    )
    (plan,) = plan_runs(load_scenario(write(tmp_path, text)), "process", tmp_path / "out")
    key = tmp_path / "swarm.key"
    key.write_bytes(bytes(range(32)))
    for v in plan.vehicles:
        daemon = parse_config(edge_config_text(plan, v, tmp_path / "log", key_file=key), tmp_path / "e.toml")
        assert daemon.core_config().peers == v.core.peers
        assert v.core.peers.range_sigma_m == 0.2 and v.core.peers.broadcast_error_correlation_s == 1.0


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("vehicles = 0", r"vehicles: expected an integer 1\.\.16 \(one sysid each\), got 0"),
        ("vehicles = 17", r"vehicles: expected an integer 1\.\.16 \(one sysid each\), got 17"),
        ('vehicles = "four"', r"vehicles: expected an integer 1\.\.16 or a \[vehicles\] table, got 'four'"),
        (
            "[vehicles]\ncount = 2.5",
            r"vehicles\.count: expected an integer 1\.\.16 \(one sysid each\), got 2\.5",
        ),
        ("[vehicles]\ncount = -3", r"vehicles\.count: expected an integer 1\.\.16"),
        ("[vehicles]\ncount = 20", r"vehicles\.count: expected an integer 1\.\.16"),
        (
            '[vehicles]\ncount = 4\nlayout = "ring"',
            r"vehicles\.layout: unknown layout 'ring'; known: line, circle, grid, explicit",
        ),
        (
            '[vehicles]\ncount = 4\nlayout = "circel"',
            r"vehicles\.layout: unknown layout 'circel' \(did you mean 'circle'\?\)",
        ),
        (
            "[vehicles]\ncount = 3\nspacing_m = 0.5",
            r"vehicles\.spacing_m: vehicles 1 and 2 would start 0\.50 m apart, closer than "
            r"vehicles\.min_start_separation_m 1 m",
        ),
        (
            '[vehicles]\ncount = 3\nlayout = "circle"\nradius_m = 0.4',
            r"vehicles\.radius_m: vehicles 1 and 2 would start 0\.69 m apart",
        ),
        (
            '[vehicles]\ncount = 2\nlayout = "explicit"\nstarts_ne_m = [[5.0, 5.0], [5.3, 5.0]]',
            r"vehicles\.starts_ne_m: vehicles 1 and 2 would start 0\.30 m apart",
        ),
        (
            '[vehicles]\ncount = 3\nlayout = "explicit"\nstarts_ne_m = [[5.0, 5.0], [9.0, 5.0]]',
            r"vehicles\.starts_ne_m: layout = 'explicit' needs 3 \[north_m, east_m\] pairs, got 2",
        ),
        (
            '[vehicles]\ncount = 2\ntargets = "explicit"',
            r"vehicles\.targets_ne_m: targets = 'explicit' needs 2 \[north_m, east_m\] pairs, got 0",
        ),
        ("[vehicles]\ncount = 2\ncolour = 1", r"vehicles\.colour: unknown key"),
        (
            "[vehicles]\ncount = 2\nclock_drift_max_ppm = 5000.0",
            r"vehicles\.clock_drift_max_ppm: expected at most 1000 ppm",
        ),
        (
            "[vehicles]\ncount = 2\nclock_offset_max_s = -1.0",
            r"vehicles\.clock_offset_max_s: expected a value >= 0, got -1\.0",
        ),
    ],
)
def test_a_bad_vehicles_table_is_refused_naming_the_key(tmp_path: Path, table: str, message: str) -> None:
    text = f'name = "bad"\nkind = "swarm"\n{table}\n[[thresholds]]\nmetric = "runs.failed"\nmax = 0\n'
    with pytest.raises(ScenarioError, match=message) as exc:
        load_scenario(write(tmp_path, text))
    assert str(tmp_path / "s.toml") in str(exc.value)


def test_a_fault_on_a_vehicle_the_scenario_does_not_fly_is_refused(tmp_path: Path) -> None:
    text = short_toml(2, "line", 5.0)
    text += '[[faults]]\nkind = "gps_outage"\ntrigger = "airborne"\nduration_s = 2.0\nvehicle = 3\n'
    with pytest.raises(
        ScenarioError, match=r"faults\[0\]\.vehicle: no vehicle 3: the scenario flies sysids 1\.\.2"
    ):
        load_scenario(write(tmp_path, text))


def test_process_mode_refuses_more_vehicles_than_the_port_layout_holds(tmp_path: Path) -> None:
    sc = load_scenario(short(tmp_path, 12))
    with pytest.raises(ScenarioError, match=r"vehicles\.count 12: process mode serves at most 10 vehicles"):
        plan_runs(sc, "process", tmp_path / "out")


# ----------------------------------------------------------------------------- separation
def test_the_separation_monitor_keeps_the_closest_approach_and_the_conflicts() -> None:
    m = SeparationMonitor(["uav1", "uav2", "uav3"], separation_m=2.0)
    m.step(0.0, [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 5.0, 0.0)])
    m.step(0.5, [(0.0, 0.0, -1.0), (1.5, 0.0, -1.0), (0.0, 5.0, 0.0)])
    m.step(1.0, [(0.0, 0.0, -1.0), (4.0, 0.0, -1.0), (0.0, 5.0, 0.0)])
    s = m.summary
    assert s.min_distance_m == 1.5 and s.min_pair == ("uav1", "uav2") and s.min_t_s == 0.5
    assert s.pair_min_m["uav1-uav3"] == 5.0 and s.pair_min_m["uav2-uav3"] == pytest.approx(
        math.hypot(1.5, 5, 1)
    )
    assert s.conflict_pairs == ["uav1-uav2"] and s.conflict_s == pytest.approx(0.5)


# ----------------------------------------------------------------------------- flying
@pytest.mark.parametrize("count", [2, 5, 8])
def test_n_vehicles_fly_in_lockstep_each_with_its_own_sysid_folder_and_flight_log(
    tmp_path: Path, count: int
) -> None:
    out = run_scenario(load_scenario(short(tmp_path, count, max_sim_s=4.5)), out_dir=tmp_path / "out")
    run = tmp_path / "out" / "runs" / "001-fused"
    plan, _ = parse_plan((run / "run.toml").read_text(), "run.toml")
    assert [v.sysid for v in plan.vehicles] == list(range(1, count + 1))
    assert len({v.start_ned_m for v in plan.vehicles}) == count
    (result,) = out.results
    assert [t.sysid for t in result.traces] == list(range(1, count + 1))
    for v in plan.vehicles:
        folder = run / v.name
        trace = RunTrace.read(folder / "trace.json")
        assert trace.vehicle == v.name and trace.start_ned_m == pytest.approx(v.start_ned_m, abs=1e-6)
        # It flew: armed in GUIDED, off the ground, and its core sent setpoints.
        assert any(mode == "GUIDED" and armed for _, mode, armed in trace.modes)
        assert max(-s.truth_ned_m[2] for s in trace.samples) > 1.0 and trace.setpoints_sent > 20
        assert math.dist(trace.samples[0].truth_ned_m[:2], v.start_ned_m[:2]) < 0.05
        # Its own flight log: the config names this vehicle, the link carries this sysid only.
        logged, name = parse_plan(read_bag(folder / "flight").config_text, "flight config")
        assert name == v.name and logged == plan
        assert tlog_sysids(folder / "flight.tlog") == {v.sysid}
        # Its core heard every other vehicle over the peer link's lockstep twin, and its log says so.
        heard = peer_states(folder / "flight")
        assert set(heard) == {x.sysid for x in plan.vehicles} - {v.sysid}
        assert min(heard.values()) >= 5 * plan.max_sim_s
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    row = m["swarm_table"][0]
    assert row["vehicles"] == count and len(row["per_vehicle"]) == count
    assert (
        0
        < row["min_pairwise_distance_m"]
        <= min(
            math.dist(a.start_ned_m, b.start_ned_m)
            for a in plan.vehicles
            for b in plan.vehicles
            if a is not b
        )
    )
    assert (run / "swarm.json").is_file()


def test_two_vehicles_swap_places_kept_apart_by_their_cores_and_each_log_replays_bit_exact(
    tmp_path: Path,
) -> None:
    out = run_scenario(
        load_scenario(short(tmp_path, 2, layout="line", max_sim_s=45.0)), out_dir=tmp_path / "on"
    )
    assert out.passed, out.metrics["per_run"][0]["reason"]
    swarm = out.metrics["swarm"]
    assert swarm["missions_done"] == swarm["missions"] == 2
    # Each core knows its peer (vehicle_id, peer_ids from the plan), tracks it from its broadcasts and
    # its separation filter keeps the 2 m minimum through the head-on swap.
    assert swarm["min_pairwise_distance_m"] >= 2.0 and swarm["conflicts"] == 0
    row = out.metrics["swarm_table"][0]
    for v in row["per_vehicle"]:
        assert v["mission_done"] and v["deviation_m"] < 0.3
    report = (tmp_path / "on" / "report.md").read_text()
    assert "## Swarm" in report and "2 of 2 missions done" in report
    # The peer states the core fused are in its flight log, and replay feeds them back: bit for bit.
    run = tmp_path / "on" / "runs" / "001-fused"
    for k in (1, 2):
        replayed = replay_flight(run / f"uav{k}", None)
        assert next(c for c in replayed.checks if c.name == "bit_exact").passed


def test_without_the_separation_filter_the_same_swap_goes_through_the_other_vehicle(tmp_path: Path) -> None:
    off = write(
        tmp_path,
        short_toml(2, "line", 12.0) + "[core.safety]\nseparation_enabled = false\n",
        "off.toml",
    )
    unfiltered = run_scenario(load_scenario(off), out_dir=tmp_path / "off").metrics["swarm"]
    assert unfiltered["min_pairwise_distance_m"] < 1.0 and unfiltered["conflicts"] == 1


def test_the_peer_links_loss_and_partitions_come_from_the_scenario(tmp_path: Path) -> None:
    base = short_toml(3, "line", 2.0)
    lossy = write(tmp_path, base + "[peers]\nloss_probability = 1.0\n", "lossy.toml")
    run_scenario(load_scenario(lossy), out_dir=tmp_path / "lossy")
    for k in (1, 2, 3):
        assert peer_states(tmp_path / "lossy" / "runs" / "001-fused" / f"uav{k}" / "flight") == {}
    cut = write(
        tmp_path,
        base + "[peers]\n[[peers.partitions]]\nstart_s = 0.0\nduration_s = 10.0\nvehicles = [2]\n",
        "cut.toml",
    )
    run_scenario(load_scenario(cut), out_dir=tmp_path / "cut")
    heard = {
        k: peer_states(tmp_path / "cut" / "runs" / "001-fused" / f"uav{k}" / "flight") for k in (1, 2, 3)
    }
    assert set(heard[1]) == {3} and set(heard[3]) == {1} and heard[2] == {}


def test_each_companion_runs_on_its_own_clock_its_log_replays_and_peer_states_land_on_the_receivers(
    tmp_path: Path,
) -> None:
    text = short_toml(3, "line", 4.0).replace(
        "spacing_m = 4.0", "spacing_m = 4.0\nclock_offset_max_s = 30.0\nclock_drift_max_ppm = 100.0"
    )
    out = run_scenario(load_scenario(write(tmp_path, text)), out_dir=tmp_path / "out")
    run = tmp_path / "out" / "runs" / "001-fused"
    plan, _ = parse_plan((run / "run.toml").read_text(), "run.toml")
    clocks = {v.sysid: DriftingClock(v.clock_offset_ns, v.clock_drift_ppm) for v in plan.vehicles}
    assert len({c.offset_ns for c in clocks.values()}) == 3 and all(c.drift_ppm != 0 for c in clocks.values())
    for v in plan.vehicles:
        rec = read_bag(run / v.name / "flight")
        # The core ran on its companion's clock: its first tick is at the clock's offset, not at 0.
        assert abs(rec.altitude[0].t_ns - v.clock_offset_ns) < 0.05e9
        # Each PeerState is on this receiver's clock: the instant the sender measured it, within 1 ms
        # once the link's clock estimate has had its first exchange.
        with open_flight_log(run / v.name / "flight") as flight:
            states = [r for r in flight.records() if isinstance(r, PeerState)]
        late = [r for r in states if clocks[v.sysid].sim(r.t_ns) > 1.5e9]
        assert late and all(
            abs(clocks[v.sysid].sim(r.t_ns) - clocks[r.vehicle_id].sim(r.sent_t_ns)) < 1e6 for r in late
        )
    # The trace stays on the bench's clock, and a vehicle's log replays bit for bit on its own.
    (result,) = out.results
    assert all(abs(tr.samples[0].t_s) < 0.01 for tr in result.traces)
    replayed = replay_flight(run / "uav3", None)
    assert next(c for c in replayed.checks if c.name == "bit_exact").passed


def test_runs_of_several_vehicles_fan_out_to_a_local_pool(tmp_path: Path) -> None:
    p = write(tmp_path, short_toml(2, "line", 1.0).replace("runs = 1", "runs = 2"))
    out = run_scenario(load_scenario(p), out_dir=tmp_path / "out", workers=2)
    assert [r.plan.run_id for r in sorted(out.results, key=lambda r: r.plan.index)] == [
        "001-fused",
        "002-fused",
    ]
    assert all(len(r.traces) == 2 and r.separation is not None for r in out.results)
    for run in ("001-fused", "002-fused"):
        assert (tmp_path / "out" / "runs" / run / "uav2" / "flight.tlog").is_file()


@pytest.mark.realtime
def test_two_vehicles_in_process_mode_fly_with_their_own_autopilot_ports_and_daemons(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The daemons start in parallel with the vehicles (zenoh, onnxruntime, ...): on a loaded machine that
    # takes seconds of the run, so 20 s of sim leave them time to connect, arm and climb.
    sc = load_scenario(short(tmp_path, 2, layout="line", max_sim_s=20.0))
    # A relative output folder, as a user types it: each daemon's config names its key file and its log
    # folder absolutely (a config resolves relative paths from its own folder).
    monkeypatch.chdir(tmp_path)
    out = run_scenario(sc, mode="process", out_dir=Path("out"))
    run = tmp_path / "out" / "runs" / "001-fused"
    configs = [tomllib.loads((run / f"uav{k}" / "edge.toml").read_text()) for k in (1, 2)]
    assert [c["link"]["target_sysid"] for c in configs] == [1, 2]
    assert configs[1]["link"]["url"] != configs[0]["link"]["url"]
    (result,) = out.results
    assert result.status != "error", result.reason
    for k, tr in enumerate(result.traces, start=1):
        assert tr.sysid == k and any(mode == "GUIDED" and armed for _, mode, armed in tr.modes)
        assert max(-s.truth_ned_m[2] for s in tr.samples) > 1.0
        assert any(math.isfinite(s.fused_h_m) for s in tr.samples), "the daemon's flight log was merged"
        bags = [b for b in (run / f"uav{k}" / "edge").iterdir() if b.is_dir()]
        assert len(bags) == 1
        # The two daemons heard each other over zenoh (their [swarm] sections name each other).
        assert set(peer_states(bags[0])) == {3 - k}
        assert configs[k - 1]["swarm"]["vehicle_id"] == k
    assert result.separation is not None and result.separation.min_distance_m < 4.1
