"""The live daemon with a [live] section: its Foxglove WebSocket server comes up at start and a real client
sees the vehicle's topics and its fused pose with the autopilot's attitude; a port already taken exits 2 at
start, before the daemon flies."""

from __future__ import annotations

import asyncio
import math
import socket
from pathlib import Path
from typing import Any

import pytest

from edge.service.daemon import EXIT_OK, EXIT_USAGE, EdgeDaemon
from edge.service.logsink import NullFlightLog
from edge.service.notify import SystemdNotifier
from tests.edge.live.client import Received, watch
from tests.edge.service.fake_autopilot import FakeAutopilot, until
from tests.edge.service.test_daemon import fly, make_config, open_udpin

pytestmark = pytest.mark.realtime

TOPICS = ("/tf", "/vehicles", "/uav1/fused", "/uav1/tracks", "/uav1/peer_tracks")


def test_the_daemons_live_view_shows_its_pose_to_a_client(tmp_path: Path) -> None:
    got: dict[str, Received] = {}

    async def scenario(d: EdgeDaemon, ap: FakeAutopilot) -> None:
        await until(lambda: d.live is not None, what="the live view")
        assert d.live is not None

        async def attitude(seconds: float) -> None:
            for k in range(int(seconds * 20)):
                ap.send(ap.mav.attitude_encode(k * 50, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))  # level, north
                await asyncio.sleep(0.05)

        watching = asyncio.create_task(watch(d.live.url, TOPICS, seconds=2.0, min_messages=5))
        await asyncio.gather(ap.beat(2.0), attitude(2.0))
        got["r"] = await watching

    code, d, _ = fly(make_config(tmp_path, live="port = 0\nrate_hz = 10"), scenario)
    assert code == EXIT_OK
    r = got["r"]
    assert r.server_info["name"] == "edge uav1"
    assert {t: r.channels[t].schema_name for t in TOPICS} == {
        "/tf": "foxglove.FrameTransforms",
        "/vehicles": "foxglove.SceneUpdate",
        "/uav1/fused": "foxglove.PoseInFrame",
        "/uav1/tracks": "foxglove.SceneUpdate",
        "/uav1/peer_tracks": "edge.live.PeerTracks",
    }
    for t in TOPICS:
        assert len(r.of(t)) >= 5, t
    # Its own frame from its fused pose; heading north in NED is +90 degrees about z (up) in ENU.
    tf = r.of("/tf")[-1]["transforms"][0]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("map", "uav1")
    q: dict[str, Any] = r.of("/uav1/fused")[-1]["pose"]["orientation"]
    s = math.sqrt(0.5)
    assert [q.get(k, 0.0) for k in "xyzw"] == pytest.approx([0.0, 0.0, s, s], abs=1e-6)
    assert r.of("/uav1/peer_tracks")[-1]["tracks"] == []  # flying alone
    assert d.live is not None and d.live.closed and d.live.failures == 0


def test_a_live_port_already_taken_exits_2_at_start(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        config = make_config(tmp_path, live=f"port = {port}")

        async def body() -> int:
            transport = await open_udpin(config)
            d = EdgeDaemon(
                config,
                transport=transport,
                notifier=SystemdNotifier({}),
                flight_log=lambda c: NullFlightLog(),
            )
            return await asyncio.wait_for(d.run(), 10.0)

        assert asyncio.run(body()) == EXIT_USAGE
    assert f"live.port: cannot serve the live view on 127.0.0.1:{port}" in caplog.text
