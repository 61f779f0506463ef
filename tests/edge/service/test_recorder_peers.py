"""The flight log keeps what the core made of its peers: the peer tracks and what the separation filter did,
as ROS 2 messages (edge_msgs/PeerTracks, Separation; a PoseArray for viewers) that read back exactly, at
10 Hz on the core's clock, every change the filter made included."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from edge.core.estimation.peers import PeerTrack, PeerTracker, PeerTrackerParams
from edge.core.pipeline import Core, TickOutput
from edge.core.safety import SafetyParams
from edge.core.separation import SeparationReport, filter_velocity
from edge.core.types import Cov3, PeerState
from edge.service.bagcodec import (
    TOPIC_PEER_POSES,
    TOPIC_PEER_TRACKS,
    TOPIC_SEPARATION,
    PeerTracksSample,
)
from edge.service.config import parse_config
from edge.service.flightlog import open_flight_log
from edge.service.logsink import SWARM_LOG_PERIOD_NS, RecorderFlightLog
from edge.service.recorder import FlightRecorder
from edge.service.tlog import TlogWriter
from tests.edge.service.configs import MINIMAL

MS = 1_000_000
T0 = 5_000 * MS
COV: Cov3 = ((0.04, 0.001, 0.0), (0.001, 0.09, 0.0), (0.0, 0.0, 0.25))


def tracks_at(tracker: PeerTracker, t_ns: int) -> tuple[PeerTrack, ...]:
    tracker.predict_to(t_ns)
    for peer, east in ((2, 3.0), (3, -4.0)):
        state = PeerState(
            t_ns - 30 * MS, t_ns - 5 * MS, 0, peer, (1.0, east, -3.0), (0.5, 0, 0), COV, COV, 0, "m", True
        )
        tracker.update_state(state)
    return tracker.tracks()


def separation(
    t_ns: int, tracks: tuple[PeerTrack, ...], desired: tuple[float, float, float]
) -> SeparationReport:
    return filter_velocity(
        t_ns, desired, (0.0, 0.0, -3.0), 0.1, tracks, SafetyParams().separation(), own_height_m=3.0
    )


def test_tracks_and_separation_reports_read_back_exactly(tmp_path: Path) -> None:
    tracker = PeerTracker(PeerTrackerParams(), 1, (2, 3))
    first = tracks_at(tracker, T0)
    later = tracks_at(tracker, T0 + 100 * MS)
    assert later[0].last_broadcast_t_ns is not None and later[0].last_range_t_ns is None
    toward = separation(T0 + 100 * MS, later, (0.0, 2.0, 0.0))  # straight at peer 2: changed
    assert toward.changed and toward.binding_peer == 2
    alone = separation(T0 + 120 * MS, (), (1.0, 0.0, 0.0))  # nobody near: closest margin inf
    with FlightRecorder.open(tmp_path / "bag", "[swarm]\n") as rec:
        rec.record_peer_tracks(T0, first)
        rec.record_peer_tracks(T0 + 100 * MS, later)
        rec.record_separation(toward)
        rec.record_separation(alone)
    with open_flight_log(tmp_path / "bag") as fl:
        records = list(fl.records())
        assert records == [
            PeerTracksSample(T0, first),
            PeerTracksSample(T0 + 100 * MS, later),
            toward,
            alone,
        ]
        assert fl.topics[TOPIC_PEER_TRACKS] == "edge_msgs/msg/PeerTracks"
        assert fl.topics[TOPIC_SEPARATION] == "edge_msgs/msg/Separation"
        # The viewers' copy: a standard PoseArray, one pose per peer at its track position.
        assert fl.topics[TOPIC_PEER_POSES] == "geometry_msgs/msg/PoseArray"
        poses: list[Any] = [m for _, _, m in fl.messages(TOPIC_PEER_POSES)]
        assert [[(p.position.x, p.position.y, p.position.z) for p in m.poses] for m in poses] == [
            [tr.pos_ned_m for tr in first],
            [tr.pos_ned_m for tr in later],
        ]
        (_, _, sep), _ = list(fl.messages(TOPIC_SEPARATION))
        assert sep.changed and sep.has_binding_peer and sep.binding_peer == 2


def test_the_flight_log_keeps_tracks_at_10_hz_and_every_change_the_filter_made(tmp_path: Path) -> None:
    config = parse_config(MINIMAL)
    base = Core(config.core_config(), config.mission.build()).tick(T0)
    tracker = PeerTracker(PeerTrackerParams(), 1, (2, 3))
    sink = RecorderFlightLog(
        FlightRecorder.open(tmp_path / "bag", config.text), TlogWriter.open(tmp_path / "bag.tlog")
    )
    outs: list[TickOutput] = []
    for k in range(50):  # one second of 50 Hz ticks
        t = T0 + k * 20 * MS
        tracks = tracks_at(tracker, t)
        # Flying at peer 2 in ticks 12-17 (the filter changes the setpoint), away from it otherwise.
        desired = (0.0, 2.0, 0.0) if 12 <= k < 18 else (0.0, -0.5, 0.0)
        out = dataclasses.replace(base, t_ns=t, peers=tracks, separation=separation(t, tracks, desired))
        outs.append(out)
        sink.tick(out, setpoint_sent=False)
    sink.close()
    assert sink.failures == {}
    with open_flight_log(tmp_path / "bag") as fl:
        records = list(fl.records())
    tracks_t = [r.t_ns for r in records if isinstance(r, PeerTracksSample)]
    assert tracks_t == [T0 + k * SWARM_LOG_PERIOD_NS for k in range(10)]
    seps = [r for r in records if isinstance(r, SeparationReport)]
    # Every change (ticks 12-17), the tick after the last one (the filter letting go), and 10 Hz.
    assert all(o.separation is not None and o.separation.changed for o in outs[12:18])
    assert outs[18].separation is not None and not outs[18].separation.changed
    kept = sorted(set(range(0, 50, 5)) | set(range(12, 19)))
    assert seps == [outs[k].separation for k in kept]


def test_a_vehicle_alone_records_no_swarm_topics(tmp_path: Path) -> None:
    config = parse_config(MINIMAL)
    core = Core(config.core_config(), config.mission.build())
    sink = RecorderFlightLog(
        FlightRecorder.open(tmp_path / "bag", config.text), TlogWriter.open(tmp_path / "bag.tlog")
    )
    for k in range(20):
        sink.tick(core.tick(T0 + k * 20 * MS), setpoint_sent=False)
    sink.close()
    with open_flight_log(tmp_path / "bag") as fl:
        assert not {TOPIC_PEER_TRACKS, TOPIC_PEER_POSES, TOPIC_SEPARATION} & set(fl.topics)
