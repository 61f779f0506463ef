"""The live view's publisher against a real Foxglove WebSocket server and a real client: the daemon's topics
from core outputs (own pose, peer tracks with covariance, the separation filter's changes), their frames
and values as decoded, a dropped track deleted, a port already taken, and a client that goes away."""

from __future__ import annotations

import asyncio
import dataclasses
import math
import socket

import pytest

from edge.core.estimation.peers import PeerTrack
from edge.core.pipeline import TickOutput
from edge.core.separation import SeparationReport
from edge.core.types import AltitudeEstimate, Cov3, HorizontalEstimate
from edge.live.view import CorePublisher, LiveView, LiveViewError
from tests.edge.live.client import watch

NS = 1_000_000_000
TOPICS = ("/tf", "/vehicles", "/uav1/fused", "/uav1/tracks", "/uav1/peer_tracks", "/uav1/separation")


def track(peer: int, t_ns: int, pos: tuple[float, float, float], cov: Cov3) -> PeerTrack:
    return PeerTrack(peer, t_ns, pos, (1.0, 0.0, 0.0), cov, cov, t_ns - NS // 2, t_ns - NS, t_ns, None, 0.03)


def tick(t_ns: int, peers: tuple[PeerTrack, ...], changed: bool) -> TickOutput:
    alt = AltitudeEstimate(t_ns, 3.0, 0.0, 0.0, ((0.01, 0, 0), (0, 0.01, 0), (0, 0, 0.01)), True, False)
    hor = HorizontalEstimate(t_ns, (10.0, 20.0), (0.0, 2.0), (0.01,) * 16, True)
    filtered = (0.5, 1.5, 0.0) if changed else (0.0, 2.0, 0.0)
    rep = SeparationReport(t_ns, (0.0, 2.0, 0.0), filtered, 2 if changed else None, 2, 0.7, True, len(peers))
    return TickOutput(t_ns, None, (), alt, hor, "cross", (), "", False, "", peers=peers, separation=rep)


DIAG: Cov3 = ((0.04, 0.0, 0.0), (0.0, 0.25, 0.0), (0.0, 0.0, 0.01))


def test_the_daemons_topics_carry_its_pose_tracks_and_separation_as_foxglove_decodes_them() -> None:
    view = LiveView.start("127.0.0.1", 0, "test", rate_hz=10.0)
    pub = CorePublisher(view, 1, 0.0, own_scene=True)
    euler = (0.0, 0.0, math.pi / 2)  # level, heading east

    async def feed() -> None:
        # 50 Hz ticks for 1.5 s: the filter changes the setpoint from 0.5 to 0.7 s; peer 3 is dropped at 1 s.
        for k in range(75):
            t = 10 * NS + k * NS // 50
            peers = (track(2, t, (12.0, 20.0, -3.0), DIAG),)
            if t < 11 * NS:
                peers += (track(3, t, (0.0, 0.0, -1.0), DIAG),)
            pub.tick(tick(t, peers, 10.5 * NS <= t < 10.7 * NS), euler)
            await asyncio.sleep(0.02)

    async def main() -> object:
        client = asyncio.create_task(watch(view.url, TOPICS, seconds=2.8, min_messages=10**6))
        await asyncio.sleep(0.5)  # subscribed before the ticks come
        await feed()
        return await client

    try:
        got = asyncio.run(main())
    finally:
        view.close()
    assert got.server_info["name"] == "test"
    schemas = {t: got.channels[t].schema_name for t in TOPICS}
    assert schemas == {
        "/tf": "foxglove.FrameTransforms",
        "/vehicles": "foxglove.SceneUpdate",
        "/uav1/fused": "foxglove.PoseInFrame",
        "/uav1/tracks": "foxglove.SceneUpdate",
        "/uav1/peer_tracks": "edge.live.PeerTracks",
        "/uav1/separation": "edge.live.Separation",
    }
    # About 10 Hz of frames over 1.5 s.
    fused = got.of("/uav1/fused")
    assert 12 <= len(fused) <= 17
    p = fused[0]["pose"]
    assert p["position"] == {"x": 20.0, "y": 10.0, "z": 3.0}  # ENU of NED (10, 20, -3)
    q = p["orientation"]  # heading east in NED is yaw 0 in ENU: the identity (protobuf omits zeros)
    assert [q.get(k, 0.0) for k in "xyzw"] == pytest.approx([0.0, 0.0, 0.0, 1.0], abs=1e-12)
    tf = got.of("/tf")[0]["transforms"][0]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("map", "uav1")
    # Tracks: the ellipsoid of the covariance (2 sigma across: 2 x 2 x sqrt), metadata with all of it.
    updates = got.of("/uav1/tracks")
    first = updates[0]["entities"]
    assert sorted(e["id"] for e in first) == ["uav1/track/uav2", "uav1/track/uav3"]
    e2 = next(e for e in first if e["id"] == "uav1/track/uav2")
    size = e2["spheres"][0]["size"]
    assert sorted(size.values()) == pytest.approx(sorted([4 * 0.2, 4 * 0.5, 4 * 0.1]))
    meta = {kv["key"]: kv["value"] for kv in e2["metadata"]}
    assert [float(x) for x in meta["cov_ned_m2"].split(",")] == [x for row in DIAG for x in row]
    assert meta["sources"] == "broadcast+range"
    deletions = [d["id"] for u in updates for d in u.get("deletions", [])]
    assert deletions == ["uav1/track/uav3"]  # once, when the track went
    last = updates[-1]["entities"]
    assert [e["id"] for e in last] == ["uav1/track/uav2"]
    raw = got.of("/uav1/peer_tracks")[0]["tracks"]
    assert {t["peer_id"] for t in raw} == {2, 3}
    assert next(t for t in raw if t["peer_id"] == 2)["pos_cov_m2"] == [list(r) for r in DIAG]
    # Separation: every changed tick (10 of them) plus the tick it stopped, besides the 10 Hz ones.
    seps = got.of("/uav1/separation")
    changed = [s for s in seps if s["changed"]]
    assert len(changed) == 10
    assert changed[0]["filtered_ned_mps"] == [0.5, 1.5, 0.0] and changed[0]["binding_peer"] == 2
    assert "separation (peer 2)" in changed[0]["reason"]
    t_changed = [s["t_ns"] for s in changed]
    assert t_changed == sorted(t_changed) and t_changed[0] == 10 * NS + NS // 2
    stop = next(s for s in seps if s["t_ns"] > t_changed[-1])
    assert not stop["changed"] and stop["t_ns"] == t_changed[-1] + NS // 50
    assert view.failures == 0


def test_a_port_already_taken_is_a_clear_error_naming_the_address() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveViewError, match=rf"127\.0\.0\.1:{port}: .*in use"):
            LiveView.start("127.0.0.1", port, "test")


def test_publishing_with_nobody_watching_or_after_a_client_left_costs_the_core_nothing() -> None:
    view = LiveView.start("127.0.0.1", 0, "test")
    pub = CorePublisher(view, 1, 0.0, own_scene=True)
    try:
        for k in range(20):  # nobody subscribed: nothing is built
            pub.tick(tick(k * NS // 10, (), False), None)

        async def visit() -> None:
            got = await watch(view.url, ["/uav1/fused"], seconds=0.3, min_messages=10**6)
            assert "/uav1/fused" in got.channels

        asyncio.run(visit())  # connects, subscribes, and leaves without a goodbye
        for k in range(20, 40):
            pub.tick(tick(k * NS // 10, (track(2, k * NS // 10, (math.nan, 0.0, 0.0), DIAG),), False), None)
        assert view.failures == 0
    finally:
        view.close()
    pub.tick(tick(50 * NS, (), True), None)  # a closed view: nothing, no raise
    assert view.failures == 0


def test_a_publishing_failure_is_counted_and_logged_never_raised(caplog: pytest.LogCaptureFixture) -> None:
    view = LiveView.start("127.0.0.1", 0, "test")
    pub = CorePublisher(view, 1, 0.0, own_scene=True)

    async def watched() -> None:
        client = asyncio.create_task(watch(view.url, ["/uav1/fused"], seconds=1.0, min_messages=1))
        await asyncio.sleep(0.5)  # subscribed: the frame is built, and fails
        for k in range(3):  # a frame due at each (1 s apart at 10 Hz)
            broken = dataclasses.replace(tick(2 * k * NS, (), False), horizontal=None)
            pub.tick(broken, None)
            pub.tick(tick((2 * k + 1) * NS, (), False), None)  # and the next good tick goes out
        got = await client
        assert got.of("/uav1/fused")

    try:
        asyncio.run(watched())
    finally:
        view.close()
    assert view.failures == 3
    assert caplog.text.count("live view: publishing uav1's tick failed") == 1  # the first, then every 1000th
