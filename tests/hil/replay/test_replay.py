"""Replay acceptance tests over every fixture in logs/MANIFEST.toml, and replay's handling of bad logs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from edge.core.types import PeerState
from edge.service.bagcodec import PeerTracksSample
from edge.service.flightlog import open_flight_log
from hil.replay.cli import main
from hil.replay.flight import ReplayError, read_bag, read_tlog, replay_flight
from hil.replay.manifest import Fixture, load_manifest

LOGS = Path(__file__).parents[3] / "logs"
FIXTURES = load_manifest(LOGS)


def test_the_fixture_folder_is_small_and_every_fixture_is_described() -> None:
    size = sum(p.stat().st_size for p in LOGS.rglob("*") if p.is_file())
    assert size < 20e6
    assert {f.name for f in FIXTURES} >= {"landing", "edge_kill"}
    for f in FIXTURES:
        assert f.what and f.made_by and f.fixture_for


@pytest.mark.parametrize("fixture", FIXTURES, ids=[f.name for f in FIXTURES])
def test_every_fixture_replays_bit_exact_and_passes_its_thresholds(fixture: Fixture) -> None:
    for flight in fixture.flights:  # a swarm fixture: each vehicle's log alone
        result = replay_flight(flight, fixture.thresholds)
        by_name = {c.name: c for c in result.checks}
        assert by_name["bit_exact"].passed, (flight, by_name["bit_exact"].detail)
        assert result.passed, [(flight, c.name, c.detail) for c in result.checks if c.passed is False]
        assert by_name["setpoint_rate"].passed and by_name["geofence"].passed


def test_the_swarm_fixture_holds_each_vehicles_peer_traffic_tracks_and_separation() -> None:
    (fixture,) = (f for f in FIXTURES if f.name == "swarm")
    flights = fixture.flights
    assert [p.name for p in flights] == ["uav1", "uav2", "uav3"]
    for k, flight in enumerate(flights, start=1):
        topics: dict[str, int] = {}
        records: dict[str, int] = {}
        states_from: set[int] = set()
        with open_flight_log(flight / "flight") as log:
            for topic, _, _ in log.messages():
                topics[topic] = topics.get(topic, 0) + 1
            for r in log.records():
                records[type(r).__name__] = records.get(type(r).__name__, 0) + 1
                if isinstance(r, PeerState):
                    states_from.add(r.vehicle_id)
                if isinstance(r, PeerTracksSample):
                    assert {t.peer_id for t in r.tracks} <= {1, 2, 3} - {k}
        # Its own 10 Hz states went out and about 7 in 10 of its two peers' came in (30 % loss); each
        # accepted one is a core input; the tracks (10 Hz) and the separation filter's changes are there.
        sent, heard = topics["/edge/swarm/tx/state"], topics["/edge/swarm/rx/state"]
        assert sent > 200 and 0.6 < heard / (2 * sent) < 0.8, (sent, heard)
        assert topics["/edge/swarm/tx/timesync"] > 0 and topics["/edge/swarm/stats"] > 0
        assert records["PeerState"] == heard and states_from == {1, 2, 3} - {k}
        assert records["PeerTracksSample"] >= sent and records["SeparationReport"] > 0, records
        # Replay reads every peer state the core took back as an input, to hand it over again.
        assert len(read_bag(flight / "flight").peers) == heard


def test_the_landing_fixture_lands_on_the_pad() -> None:
    result = replay_flight(LOGS / "landing", None)
    dev = next(c for c in result.checks if c.name == "landing_deviation")
    assert dev.passed and dev.value is not None and dev.value < 0.15


def test_a_bag_cut_off_by_the_kill_reads_back_and_replays_up_to_it(tmp_path: Path) -> None:
    cut = tmp_path / "flight-at-kill"
    shutil.copytree(LOGS / "edge_kill" / "flight-at-kill", cut)
    assert not (cut / "metadata.yaml").exists()
    rec = read_bag(cut)  # recovers it
    assert rec.recovered and rec.altitude and rec.config_text
    whole = read_bag(LOGS / "edge_kill" / "flight")
    # Everything up to the last flush before the kill: at most one flush interval (1 s) of ticks lost.
    assert whole.altitude[: len(rec.altitude)] == rec.altitude
    assert (whole.altitude[-1].t_ns - rec.altitude[-1].t_ns) / 1e9 <= 1.5


def test_a_truncated_tlog_is_read_to_its_last_whole_record(tmp_path: Path) -> None:
    data = (LOGS / "landing" / "flight.tlog").read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])
    records, torn = read_tlog(cut)
    assert records and 0 < torn < 300


def test_a_wrong_format_or_missing_log_exits_2_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.ulg"
    text.write_text("this is not a ULog file\n" * 20)
    assert main(["replay", str(text)]) == 2
    assert f"{text}: not a readable ULog file" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "absent")]) == 2
    assert "no such flight log" in capsys.readouterr().err
    empty = tmp_path / "bag"
    empty.mkdir()
    (empty / "bag.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 5)
    assert main(["replay", str(empty)]) == 2
    assert "no /edge/config" in capsys.readouterr().err or "cannot read" in capsys.readouterr().err


def test_a_bag_with_a_damaged_file_is_a_replay_error(tmp_path: Path) -> None:
    bag = tmp_path / "flight"
    shutil.copytree(LOGS / "landing" / "flight", bag)
    mcap = bag / "flight.mcap"
    mcap.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(ReplayError, match=str(bag)):
        read_bag(bag)


def test_replay_writes_its_report_only_when_complete(tmp_path: Path) -> None:
    out = tmp_path / "r"
    assert main(["replay", str(LOGS / "landing"), "--out", str(out)]) == 0
    assert (out / "replay.json").is_file() and (out / "replay.md").is_file()
    assert main(["replay", str(LOGS / "landing"), "--out", str(out)]) == 2
