"""UWB ranging in the lockstep bench and peer localization: the [uwb] scenario table (bad keys named), the
ranges reaching each core on its own clock through the radio's frame and driver, the comparison trackers
and their metrics in a short lockstep flight, and the two faults that concern the tracks (the peer link
lost, a UWB non-line-of-sight burst)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from edge.core.estimation.peers import PeerTrackerParams
from edge.core.types import PeerRange
from edge.swarm.lockstep import LockstepBus, LockstepLinkParams
from hil.bench.peer_tracks import ShadowTrackers, _beyond_sigmas
from hil.bench.ranging import RangeSink, RunRanging, UwbPlan
from hil.bench.runner import run_scenario
from hil.bench.scenario import ScenarioError, load_scenario
from hil.bench.trace import PeerErrorSample
from hil.sim.uwb import UwbParams
from hil.sim.world import builtin_world

NS = 1_000_000_000

# Two vehicles 8 m apart cross head-on at 1 m/s past the arena's pole, with ranging and the comparison
# trackers; stopped early (a test flies the first seconds of the crossing only).
CROSS = """
name = "cross"
kind = "swarm"
world = "arena"
sensor_profile = "paper"
runs = 1
seed = 3
max_sim_s = {max_sim_s}
[vehicles]
count = 2
layout = "line"
spacing_m = 8.0
targets = "through_centre"
clock_offset_max_s = 5.0
clock_drift_max_ppm = 50.0
[start]
n_m = [21.0, 21.0]
e_m = [9.0, 9.0]
[mission]
cruise_speed_mps = 1.0
arrive_radius_m = 0.2
settle_s = 1.0
[core.horizontal]
vel_sigma_mps = 0.2
accel_sigma_mps2 = 0.5
[uwb]
compare_trackers = true
{extra}
"""


def scenario_file(tmp_path: Path, *, max_sim_s: float = 9.0, extra: str = "", name: str = "cross") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(CROSS.format(max_sim_s=max_sim_s, extra=extra))
    return p


# ----------------------------------------------------------------------------- the [uwb] table
@pytest.mark.parametrize(
    ("uwb", "key", "words"),
    [
        ("sigma_m = -0.1", "uwb.sigma_m", "expected a number >= 0"),
        ("sigmaa_m = 0.1", "uwb.sigmaa_m", "unknown key"),
        ("max_range_m = 'far'", "uwb.max_range_m", "expected a number"),
        ("dropout_probability = 1.5", "uwb.dropout_probability", "probability"),
        ("nlos_max_m = 0.1", "uwb.nlos_max_m", "nlos_min_m"),
        ("compare_trackers = 'yes'", "uwb.compare_trackers", "expected a boolean, got a string 'yes'"),
    ],
)
def test_a_bad_uwb_key_is_an_error_naming_it(tmp_path: Path, uwb: str, key: str, words: str) -> None:
    text = CROSS.format(max_sim_s=9.0, extra="").replace("compare_trackers = true", uwb)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(p)
    assert f"{key}:" in str(exc.value) and words in str(exc.value), str(exc.value)


def test_ranging_needs_two_vehicles_and_lockstep(tmp_path: Path) -> None:
    p = tmp_path / "one.toml"
    p.write_text(CROSS.format(max_sim_s=9.0, extra="").replace("count = 2", "count = 1"))
    with pytest.raises(ScenarioError, match=r"uwb: ranging needs 2 or more vehicles"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match=r"uwb: UWB ranging is flown in lockstep only"):
        run_scenario(load_scenario(scenario_file(tmp_path)), mode="process", out_dir=tmp_path / "out")
    lost = CROSS.format(max_sim_s=9.0, extra="").replace("[uwb]\ncompare_trackers = true\n", "")
    p.write_text(lost + '[[faults]]\nkind = "peer_link_loss"\nduration_s = 4.0\n')
    with pytest.raises(ScenarioError, match=r"faults: peer_link_loss is flown in lockstep only"):
        run_scenario(load_scenario(p), mode="process", out_dir=tmp_path / "out2")


# ----------------------------------------------------------------------------- ranges to the cores
def test_each_core_gets_its_ranges_on_its_own_clock_through_the_radio_frame_and_driver() -> None:
    """Two vehicles 7 m apart, companion clocks 3 s and 7.5 s ahead of sim time (with drift), radio clocks
    elsewhere again: every range reaches its core stamped at its measurement time on that core's clock."""
    clocks = {1: (3 * NS, 40.0), 2: (7_500_000_000, -30.0)}
    now = {"sim_ns": 0}
    got: dict[int, list[PeerRange]] = {1: [], 2: []}

    def local(sysid: int, sim_ns: int) -> int:
        off, ppm = clocks[sysid]
        return off + sim_ns + round(sim_ns * ppm * 1e-6)

    sinks = {
        i: RangeSink(lambda i=i: local(i, now["sim_ns"]), got[i].append, lambda: True)  # type: ignore[misc]
        for i in (1, 2)
    }
    params = UwbParams(dropout_probability=0.0, bias_sigma_m=0.0)
    ranging = RunRanging(UwbPlan(params, seed=4), builtin_world("empty"), [1, 2], sinks)
    positions = {1: (0.0, 0.0, -3.0), 2: (7.0, 0.0, -3.0)}
    for k in range(1, 1251):  # 5 s of 250 Hz physics steps
        now["sim_ns"] = k * 4_000_000
        ranging.step(k * 0.004, positions)
    rate = params.pair_rate_hz(2)
    for i in (1, 2):
        ranges = got[i]
        assert len(ranges) >= 0.95 * 5 * rate, (i, len(ranges))
        assert {r.peer_id for r in ranges} == {3 - i}
        assert abs(sum(r.range_m for r in ranges) / len(ranges) - 7.0) < 0.02
        # Measured at a slot time: its stamp on this core's clock, within the radio's latency and a step.
        for r in ranges[10:]:
            sim_ns = next(k * 4_000_000 for k in range(1251) if local(i, k * 4_000_000) >= r.t_ns - 1_000)
            assert abs(local(i, sim_ns) - r.t_ns) <= 8_000_000, (i, r)


def test_an_nlos_burst_makes_every_exchange_of_that_radio_long() -> None:
    got: dict[int, list[PeerRange]] = {1: [], 2: [], 3: []}
    sinks = {i: RangeSink(lambda: 0, got[i].append, lambda: True) for i in got}
    params = UwbParams(dropout_probability=0.0, bias_sigma_m=0.0, sigma_m=0.01)
    ranging = RunRanging(UwbPlan(params, seed=2), builtin_world("empty"), [1, 2, 3], sinks)
    positions = {1: (0.0, 0.0, -3.0), 2: (5.0, 0.0, -3.0), 3: (0.0, 5.0, -3.0)}
    ranging.nlos_burst(1, until_t_s=1.0)
    for k in range(1, 250):  # until the burst ends
        ranging.step(k * 0.004, positions)
    assert ranging.nlos[1] == ranging.delivered[1] > 0  # every range of vehicle 1's radio was NLOS
    assert 0 < ranging.nlos[2] < ranging.delivered[2]  # its pair with 1, not the 2-3 pair
    assert all(r.range_m > 5.25 for r in got[1])
    assert any(abs(r.range_m - math.hypot(5, 5)) < 0.05 for r in got[2])


def test_a_peer_link_loss_cuts_that_vehicle_off_for_its_duration() -> None:
    from hil.bench.peers import VehiclePeers

    bus = LockstepBus(LockstepLinkParams(), seed=1)
    peers = object.__new__(VehiclePeers)
    peers.bus, peers.sysid = bus, 2
    peers.cut(10.0, 10.0)
    (q,) = bus.params.partitions
    assert q.cuts(2, 1, 10.0) and q.cuts(3, 2, 19.9) and not q.cuts(1, 3, 15.0)
    assert not q.cuts(2, 1, 9.9) and not q.cuts(2, 1, 20.0)


# ----------------------------------------------------------------------------- a short flight
@pytest.mark.slow
def test_a_short_crossing_feeds_ranges_to_the_cores_and_reports_the_trackers_through_a_link_loss(
    tmp_path: Path,
) -> None:
    """Ranges reach both cores and are fused, the three trackers are reported side by side, and while
    vehicle 1's peer link is lost the fused tracks carry on on ranges and the broadcast-only ones coast."""
    fault = '[[faults]]\nkind = "peer_link_loss"\ntrigger = "airborne"\nduration_s = 4.0\nvehicle = 1\n'
    out = run_scenario(
        load_scenario(scenario_file(tmp_path, max_sim_s=10.0, extra=fault)), out_dir=tmp_path / "out"
    )
    (result,) = out.results
    for tr in result.traces:
        uwb = next(n for n in tr.notes if n.startswith("uwb:"))
        assert int(uwb.split()[1]) > 200, uwb  # 30 Hz a pair at N = 2 for 10 s, each end
        tally = next(n for n in tr.notes if n.startswith("peer tracks"))
        assert "range: accepted" in tally, tally
        assert tr.peer_link["states_received"] < 75, tr.peer_link  # 10 Hz for 10 s, less the 4 s outage
    p = out.metrics["peer_localization"]
    assert p["samples"] > 50
    for k in ("fused", "broadcast", "ranging"):
        assert p[k]["tracked_fraction"] == 1.0
        assert 0.0 < p[k]["mean_3d_m"] < 50.0
    d = out.metrics["paired_difference_m"]["peer_fused_minus_broadcast"]
    assert d["n"] == 2 and d["ci95_low"] <= d["mean"] <= d["ci95_high"]
    outage = p["link_outage"]
    assert 3.9 < outage["seconds"] < 4.1 and outage["fused"]["samples"] > 30
    # Ranges keep the fused track's distance; the broadcast-only track coasts on its last velocity.
    assert outage["fused"]["mean_3d_m"] < outage["broadcast"]["mean_3d_m"], outage
    # How often the fused error outgrew the separation filter's allowance, for the whole run and the outage.
    for where in (p["fused"], outage["fused"]):
        assert 0.0 <= where["beyond_3_sigma_fraction"] <= where["beyond_2_sigma_fraction"] <= 1.0
    assert (tmp_path / "out" / "peer_errors.png").stat().st_size > 1000
    report = (tmp_path / "out" / "report.md").read_text()
    assert "## Peer localization" in report and report.count("Fused error beyond 2 / 3") == 2


def test_the_fused_error_in_sigmas_is_counted_beyond_2_and_3_and_missing_samples_are_not() -> None:
    got = _beyond_sigmas([0.5, 2.5, 3.5, math.nan])
    assert got == {"beyond_2_sigma_fraction": 2 / 3, "beyond_3_sigma_fraction": 1 / 3}
    assert _beyond_sigmas([math.nan]) == {"beyond_2_sigma_fraction": None, "beyond_3_sigma_fraction": None}
    # A sample of a run trace written before the field reads it as not recorded.
    assert math.isnan(PeerErrorSample(1.0, 2, 0.1, 0.2, 0.3).fused_sigmas)


def test_the_broadcast_only_baseline_takes_broadcasts_as_independent_whatever_the_core_does() -> None:
    # The best broadcast-only tracker is the one that follows the broadcasts closest; the core's setting
    # (which gives ranges their weight) would make the baseline it is compared with worse.
    params = PeerTrackerParams(broadcast_error_correlation_s=1.0)
    shadows = ShadowTrackers(params, 1, (1, 2))
    assert shadows.broadcast.p.broadcast_error_correlation_s == 0.0
    assert shadows.ranging.p == params
    assert load_scenario("peer_localization").core.peers.broadcast_error_correlation_s == 1.0


def test_the_ranges_and_vision_tracker_starts_only_from_a_broadcast_of_a_healthy_estimate() -> None:
    from edge.core.estimation.peers import OwnPose, PeerTrackerParams
    from edge.core.types import PeerState
    from hil.bench.peer_tracks import ShadowTrackers

    cov = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
    own = OwnPose(0, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0), cov)

    def state(t_s: float, pos: tuple[float, float, float], healthy: bool) -> PeerState:
        t = round(t_s * 1e9)
        return PeerState(t, t, t, 2, pos, (0.0, 0.0, 0.0), cov, cov, 0.0, "transit", healthy)

    shadows = ShadowTrackers(PeerTrackerParams(), own_id=1, roster=(1, 2))
    # The peer's first broadcasts are of an estimate not yet started (at the origin): no ranging track.
    shadows.step(100_000_000, [state(0.1, (0.0, 0.0, 0.0), False)], None, own)
    assert shadows.ranging.track(2) is None and shadows.broadcast.track(2) is not None
    shadows.step(200_000_000, [state(0.2, (6.0, 2.0, -3.0), True)], None, own)
    track = shadows.ranging.track(2)
    assert track is not None and abs(track.pos_ned_m[0] - 6.0) < 0.5 and abs(track.pos_ned_m[1] - 2.0) < 0.5
