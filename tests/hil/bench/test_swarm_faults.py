"""Swarm faults: forged peer messages (dropped, counted by reason, the flight unchanged), 30 % peer loss
(swarm_fault_peer_loss run 1: the tracks coast, the crossing stays separated), one daemon killed in
process mode (a real SIGKILL: its failsafe lands it, the other keeps it out as a lost peer), and what the
shipped swarm fault scenarios hold themselves to."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge.core.separation import SeparationReport
from edge.core.types import PeerState
from edge.service.flightlog import open_flight_log
from edge.swarm.auth import DropReason
from edge.swarm.lockstep import LockstepLinkParams
from hil.bench.faults import FAULT_KINDS
from hil.bench.forgery import FORGERIES, PeerForger
from hil.bench.process_run import ProcessRunError, fly_process
from hil.bench.runconfig import plan_runs
from hil.bench.runner import run_scenario
from hil.bench.scenario import ScenarioError, load_scenario
from tests.edge.swarm.helpers import KEY, MS, bus_of, state
from tests.hil.bench.swarm_scenarios import swarm_toml, write

FORGERY = """
[[faults]]
kind = "peer_forgery"
trigger = "airborne"
duration_s = {duration_s}
vehicle = 1
"""


def swap(
    tmp_path: Path, name: str, *, count: int = 2, max_sim_s: float, seed: int = 5, extra: str = ""
) -> Path:
    # Two vehicles 6 m apart swap places head-on (tests/hil/bench/test_swarm.py flies the same crossing).
    text = swarm_toml(count=count, max_sim_s=max_sim_s, seed=seed, layout="line", spacing_m=6.0, name="swap")
    return write(tmp_path, text + extra, f"{name}.toml")


def peer_states(bag: Path) -> list[PeerState]:
    with open_flight_log(bag) as flight:
        return [r for r in flight.records() if isinstance(r, PeerState)]


# ----------------------------------------------------------------------------- forged messages
def test_forged_peer_messages_are_dropped_and_counted_and_the_flight_is_the_one_without_them(
    tmp_path: Path,
) -> None:
    clean = run_scenario(
        load_scenario(swap(tmp_path, "clean", count=3, max_sim_s=5.0)), out_dir=tmp_path / "a"
    )
    forged_path = swap(tmp_path, "forged", count=3, max_sim_s=5.0, extra=FORGERY.format(duration_s=2.0))
    forged = run_scenario(load_scenario(forged_path), out_dir=tmp_path / "b")
    (a,), (b,) = clean.results, forged.results
    # Every vehicle flew bit for bit the flight it flew without the forger: no forged state reached a core.
    for ta, tb in zip(a.traces, b.traces, strict=True):
        assert [s.truth_ned_m for s in ta.samples] == [s.truth_ned_m for s in tb.samples]
        assert ta.peer_link["messages_received"] == tb.peer_link["messages_received"] > 0
    assert b.traces[0].faults[0][1:3] == ("peer_forgery", "start")
    # 2 s at 10 Hz from the trigger, both ends included: 21 rounds of the four forgeries (the replayed
    # state is one vehicle 1 sent before it took off). Each receiver dropped exactly those, by reason.
    n = 21
    for tr in b.traces:
        assert tr.peer_link["drops"] == tr.forged, tr.vehicle
        assert sum(tr.forged.values()) == n * len(FORGERIES)
    # Vehicle 1's own id is on the bad-tag and replayed ones, vehicle 2's on the claimed-id one: each
    # drops those as its own id; vehicle 3 sees each forgery under its own reason.
    v1, v2, v3 = (tr.forged for tr in b.traces)
    assert v3 == {r.value: n for r in FORGERIES}
    assert v1 == {"own_id": 2 * n, "unknown_sender": n, "claimed_id": n}
    assert v2 == {"own_id": n, "unknown_sender": n, "bad_tag": n, "replay": n}
    link = forged.metrics["swarm"]["peer_link"]
    assert link["forged_injected"] == link["dropped"] == 3 * 4 * n and link["forged_mismatch"] == 0
    assert clean.metrics["swarm"]["peer_link"]["dropped"] == 0
    # What a core took in is what the genuine peers sent: nothing from the outsider, no state of vehicle 1
    # at the forged centre.
    run = tmp_path / "b" / "runs" / "001-fused"
    for k in (2, 3):
        states = peer_states(run / f"uav{k}" / "flight")
        assert {s.vehicle_id for s in states} == {1, 2, 3} - {k}
        assert all(abs(s.pos_ned_m[2]) < 3.5 for s in states)


def test_an_outsider_on_the_bus_never_changes_what_happens_to_the_swarms_own_messages() -> None:
    # With loss and jitter, the genuine deliveries are the same with and without a forger's traffic:
    # it draws from the bus's stream for outsiders, and publish says whom it queued each message for.
    params = LockstepLinkParams(latency_s=0.005, jitter_s=0.004, loss=0.3)

    def genuine(with_forger: bool) -> tuple[list[tuple[int, int, int]], list[int]]:
        _, links = bus_of((1, 2, 3), params, seed=7)
        forger = PeerForger(links[1].bus, "bench", (1, 2, 3), 1, KEY, 7, (0.0, 0.0, -3.0))
        got: list[tuple[int, int, int]] = []
        for k in range(2000):
            t = k * MS
            if k % 100 == 0:
                for i in (1, 2, 3):
                    links[i].send("state", state(float(i)), t)
            if with_forger and k % 50 == 0:
                forger.step(t, None)
            for i in (1, 2, 3):
                got += [(i, m.sender_id, m.received_t_ns) for m in links[i].poll(t)]
        return got, sorted(forger.expected)

    alone, _ = genuine(False)
    flooded, receivers = genuine(True)
    assert alone == flooded and len(alone) > 50
    assert receivers == [1, 2, 3]


def test_a_forgery_without_a_duration_on_one_vehicle_or_in_process_mode_is_refused(tmp_path: Path) -> None:
    assert "peer_forgery" in FAULT_KINDS and DropReason.OWN_ID not in FORGERIES
    no_duration = swap(tmp_path, "bad", max_sim_s=2.0, extra=FORGERY.format(duration_s=0.0))
    with pytest.raises(ScenarioError, match=r"faults\[0\]: peer_forgery needs duration_s > 0"):
        load_scenario(no_duration)
    alone = swap(tmp_path, "alone", count=1, max_sim_s=1.0, extra=FORGERY.format(duration_s=1.0))
    out = run_scenario(load_scenario(alone), out_dir=tmp_path / "alone-out")
    assert out.metrics["runs"]["errors"] == 1
    assert "needs a run of several vehicles" in out.metrics["per_run"][0]["reason"]
    sc = load_scenario(swap(tmp_path, "proc", max_sim_s=1.0, extra=FORGERY.format(duration_s=1.0)))
    (plan,) = plan_runs(sc, "process", tmp_path / "proc-out")
    with pytest.raises(ProcessRunError, match="peer_forgery fault is flown in lockstep only"):
        fly_process(plan)
    assert not (tmp_path / "proc-out").exists()  # refused before anything started


# ----------------------------------------------------------------------------- 30 % peer loss
@pytest.mark.slow
def test_with_30_percent_of_the_peer_messages_lost_the_crossing_keeps_its_separation(tmp_path: Path) -> None:
    # The shipped scenario's run 1 (the swarm fixture's flight): three vehicles through the centre.
    out = run_scenario(load_scenario("swarm_fault_peer_loss").with_runs(1, None), out_dir=tmp_path / "out")
    assert out.passed, out.metrics["per_run"][0]["reason"]
    swarm = out.metrics["swarm"]
    assert swarm["missions_done"] == 3 and swarm["min_pairwise_distance_m"] >= 2.0 and swarm["conflicts"] == 0
    (result,) = out.results
    for tr in result.traces:
        # About 7 in 10 of its two peers' states arrived: binomial, n about 490, 5 sigma is +-0.10.
        sent = sum(other.peer_link["states_sent"] for other in result.traces if other is not tr)
        got = tr.peer_link["states_received"] / sent
        assert abs(got - 0.7) < 0.10, (tr.vehicle, got)
        assert tr.peer_link["drops"] == {}


# ----------------------------------------------------------------------------- the shipped scenarios
@pytest.mark.parametrize(
    "name", ["swarm_fault_edge_kill", "swarm_fault_peer_loss", "swarm_fault_forged_peers"]
)
def test_the_shipped_swarm_fault_scenarios_say_what_must_hold(name: str) -> None:
    sc = load_scenario(name)
    assert sc.kind == "swarm" and sc.vehicles.count == 3
    metrics = {t.metric for t in sc.thresholds}
    assert {"runs.failed", "swarm.min_pairwise_distance_m", "swarm.conflicts"} <= metrics
    if name == "swarm_fault_forged_peers":
        assert {"swarm.peer_link.forged_injected", "swarm.peer_link.forged_mismatch"} <= metrics
    if name == "swarm_fault_peer_loss":
        assert sc.peers.loss_probability == 0.3


# ----------------------------------------------------------------------------- one daemon killed
KILL = """
[[faults]]
kind = "edge_kill"
trigger = "airborne"
after_s = 1.0
vehicle = 1
[[expect]]
check = "mode_within"
mode = "LAND"
within_s = 6.0
[[expect]]
check = "landed_disarmed"
[[expect]]
check = "no_crash"
"""


def lost_peer_reports(bag: Path) -> list[float]:
    """When (s, this daemon's clock) the separation filter constrained a lost peer."""
    with open_flight_log(bag) as flight:
        return [r.t_ns / 1e9 for r in flight.records() if isinstance(r, SeparationReport) and r.lost_peers]


@pytest.mark.realtime
def test_one_daemon_sigkilled_in_process_mode_its_failsafe_lands_it_and_the_other_keeps_it_out(
    tmp_path: Path,
) -> None:
    # Real time: the daemons need some seconds to start (20-27 s at a load average of 30 on 2 cores), arm
    # and climb; the killed vehicle then needs 5 s to LAND (FS_GCS_TIMEOUT) and about 6 s to come down.
    sc = load_scenario(swap(tmp_path, "kill", max_sim_s=45.0, extra=KILL))
    out = run_scenario(sc, mode="process", out_dir=tmp_path / "out")
    (result,) = out.results
    assert result.status != "error", result.reason
    killed, other = result.traces
    assert killed.kill_t_s is not None and other.kill_t_s is None
    assert "edge exit code -9" in killed.notes, killed.notes
    assert all(c.passed for c in result.checks), [(c.check, c.detail) for c in result.checks]
    assert any(mode == "LAND" for _, mode, _ in killed.modes) and killed.landed and not killed.crash
    # The other daemon heard vehicle 1 until the kill and then nothing; once its tracker dropped the
    # track it kept vehicle 1 out as a lost peer; no pair came closer than 2 m.
    run = tmp_path / "out" / "runs" / "001-fused"
    (bag,) = [b for b in (run / "uav2" / "edge").iterdir() if b.is_dir()]
    assert {s.vehicle_id for s in peer_states(bag)} == {1}
    assert lost_peer_reports(bag), "the killed vehicle was never kept out as a lost peer"
    assert result.separation is not None and result.separation.min_distance_m >= 2.0
    # It kept vehicle 1's ghost out sideways, never by going down under it: once in the air it did not
    # touch the ground again (before the floor in the separation filter it skidded along it at 0.8 m/s).
    up = next(i for i, s in enumerate(other.samples) if not s.on_ground)
    assert not any(s.on_ground for s in other.samples[up:]), "the other vehicle was pushed into the ground"
    # Its link's counters, from its daemon's flight log, are in metrics.json: states in, nothing dropped.
    (row,) = out.metrics["swarm_table"]
    link = row["per_vehicle"][1]["peer_link"]
    assert link["messages_received"] > 0 and link["drops"] == {}, link
