"""Depth frames over HTTP: the bench's server and the daemon's source carry a rendered frame to the map
exactly to the millimetre (0 stays no data; NaN, inf and negative depths go as 0), a part that is not
a 16-bit PNG is dropped and counted, and the source reconnects after the stream is cut."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from edge.mapping.depth_stream import HttpDepthSource, decode_depth_png, encode_depth_png
from edge.mapping.scans import DepthCamera, DepthFrame, Pose
from hil.bench.depth_stream import DepthStreamServer
from hil.sim.depth import DepthNoise, DepthRenderer
from hil.sim.world import builtin_world


def _wait_frame(src: HttpDepthSource, server: DepthStreamServer, frame: DepthFrame) -> DepthFrame:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        server.publish(frame)
        got = src.poll()
        if got is not None:
            return got
        time.sleep(0.05)
    raise AssertionError("no frame came through the stream")


def test_a_rendered_frame_reaches_the_source_to_the_millimetre() -> None:
    cam = DepthCamera()
    renderer = DepthRenderer(builtin_world("warehouse"), cam, DepthNoise(), 3)
    frame = renderer.render(0, Pose((5.0, 5.0, -3.0), (0, 0, 0.3)))
    with DepthStreamServer() as server:
        src = HttpDepthSource(server.url, lambda: 42)
        try:
            got = _wait_frame(src, server, frame)
        finally:
            src.close()
    assert (got.t_ns, got.width_px, got.height_px) == (42, cam.width_px, cam.height_px)
    sent = np.asarray(frame.depth_m, dtype=np.float64).reshape(-1)
    assert np.max(np.abs(got.depth_m - np.round(sent * 1000) / 1000)) < 1e-6
    assert np.array_equal(got.depth_m == 0, sent == 0)


def test_bad_depths_go_as_no_return() -> None:
    d = np.array([[1.0, math.nan, math.inf, -2.0, 0.0, 70.0]])
    back = decode_depth_png(encode_depth_png(d, 6, 1))
    assert back is not None and back.tolist() == [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
    assert decode_depth_png(b"not a png") is None
    eight_bit = cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1].tobytes()
    assert decode_depth_png(eight_bit) is None  # 8-bit: not a depth frame


def test_a_cut_stream_is_reopened_and_a_bad_part_counted() -> None:
    frame = DepthFrame(0, 4, 3, np.full(12, 2.5, np.float32))
    with DepthStreamServer() as server:
        src = HttpDepthSource(server.url, reconnect_min_s=0.05)
        try:
            _wait_frame(src, server, frame)
            server.drop_clients()
            # A frame that arrived before the cut may still be waiting in the source: wait for the
            # reconnect itself (publishing, so the new connection has something to read), then a frame.
            deadline = time.monotonic() + 5.0
            while src.reconnects == 0 and time.monotonic() < deadline:
                server.publish(frame)
                src.poll()
                time.sleep(0.05)
            assert src.reconnects >= 1
            got = _wait_frame(src, server, frame)
            assert got.depth_m.tolist() == [2.5] * 12
            s = server._server  # a part that is not a PNG, as a broken camera might send
            with s.cond:
                s.png, s.seq = b"garbage", s.seq + 1
                s.cond.notify_all()
            deadline = time.monotonic() + 5.0
            while src.bad_parts == 0 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert src.bad_parts == 1
        finally:
            src.close()


def test_a_depth_url_that_is_not_http_host_port_is_refused() -> None:
    with pytest.raises(ValueError, match="expected http://HOST:PORT/PATH"):
        HttpDepthSource("rtsp://camera/depth")
