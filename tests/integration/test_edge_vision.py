"""`edge run` with [perception] against `hil autopilot --camera-port`, as real processes: the bench camera
served as MJPEG over HTTP, read by the daemon's cv2.VideoCapture through a TCP "cable" the test can pull.

Checked from the outside: the flight log's MCAP holds detections with bearings and ranges; the control
ticks go on at the tick rate; when the cable is pulled the daemon reports vision unhealthy, keeps flying
(the vehicle stays in GUIDED, armed, in the air; no guided-setpoint timeout), reopens the camera with a
growing back-off, and reports vision healthy again once the cable is back. `hil replay` reads the log.
Measured numbers are logged at INFO (`pytest --log-cli-level=INFO` shows them).
"""

from __future__ import annotations

import contextlib
import logging
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from edge.perception.detector import read_sha256_file
from tests.integration.conftest import Autopilots, start_autopilots, stop
from tests.integration.test_edge_process import (
    ARMED,
    GUIDED,
    LOITER,
    EdgeProcess,
    GcsListener,
    start_edge,
    write_config,
)

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "detector" / "yolov5n_bench.onnx"
NS = 1_000_000_000

# The vehicle starts at the origin facing north (yaw 0); a pad and a target ball stand ahead of it, where
# its camera (20 degrees down, 80 degrees wide) sees both from the climb and the hover at (3, 0, -2).
WORLD = """\
name = "vision_bench"
origin_lat_deg = 44.725801
origin_lon_deg = -93.075866
origin_alt_msl_m = 285.2111

[arena]
n_min_m = 0.0
n_max_m = 2000.0
e_min_m = 0.0
e_max_m = 2000.0
ceiling_m = 120.0

[[targets]]
name = "pad"
kind = "landing_pad"
pos_ned_m = [7.0, 0.5, 0.0]
size_m = 1.2

[[targets]]
name = "ball"
kind = "target"
pos_ned_m = [8.0, -1.5, -2.0]
size_m = 0.5
"""


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class CameraCable:
    """A TCP relay between the daemon and the bench camera: `cut()` pulls the cable (every connection is
    dropped and new ones are refused), `restore()` plugs it back in on the same port."""

    def __init__(self, camera_port: int) -> None:
        self.upstream = ("127.0.0.1", camera_port)
        self.port = free_tcp_port()
        self.connections = 0
        self._lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._open: set[socket.socket] = set()
        self._stop = False
        self.restore()
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    def restore(self) -> None:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(8)
        with self._lock:
            self._listener = s

    def cut(self) -> None:
        with self._lock:
            listener, self._listener = self._listener, None
            conns, self._open = self._open, set()
        if listener is not None:
            listener.close()
        for c in conns:
            with contextlib.suppress(OSError):
                c.shutdown(socket.SHUT_RDWR)
            c.close()

    def _accept(self) -> None:
        while not self._stop:
            with self._lock:
                listener = self._listener
            if listener is None:
                time.sleep(0.02)
                continue
            try:
                ready, _, _ = select.select([listener], [], [], 0.1)
                if not ready:
                    continue
                down, _ = listener.accept()
            except (OSError, ValueError):
                continue  # cut while waiting
            try:
                up = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                down.close()
                continue
            with self._lock:
                if self._listener is not listener:  # cut meanwhile
                    down.close()
                    up.close()
                    continue
                self._open |= {down, up}
                self.connections += 1
            threading.Thread(target=self._pump, args=(down, up), daemon=True).start()

    def _pump(self, a: socket.socket, b: socket.socket) -> None:
        peer = {a: b, b: a}
        try:
            while not self._stop:
                ready, _, _ = select.select([a, b], [], [], 0.2)
                for s in ready:
                    data = s.recv(65536)
                    if not data:
                        return
                    peer[s].sendall(data)
        except (OSError, ValueError):
            return
        finally:
            for s in (a, b):
                with contextlib.suppress(OSError):
                    s.close()

    def close(self) -> None:
        self._stop = True
        self.cut()
        self._thread.join(2.0)


def wait_in_log(edge: EdgeProcess, text: str, timeout_s: float, after: int = 0) -> int:
    """Wait for `text` in the edge's output past offset `after`; returns the offset just after it."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        out = edge.output()
        i = out.find(text, after)
        if i >= 0:
            return i + len(text)
        if edge.proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in the edge's output within {timeout_s} s:\n{edge.output()[-4000:]}")


@pytest.fixture
def vision_bench(tmp_path: Path) -> Iterator[tuple[Autopilots, GcsListener, CameraCable]]:
    world = tmp_path / "world.toml"
    world.write_text(WORLD)
    camera_port = free_tcp_port()
    ap = start_autopilots(
        "--world", str(world), "--camera-port", str(camera_port), "--camera-size", "320x240"
    )
    gcs = GcsListener(14550 + ap.offset)
    cable = CameraCable(camera_port)
    yield ap, gcs, cable
    cable.close()
    gcs.close()
    out = stop(ap)
    assert "camera http://127.0.0.1:" in out, out[-2000:]


def test_the_daemon_sees_through_the_bench_camera_and_flies_on_when_the_stream_is_cut(
    tmp_path: Path, vision_bench: tuple[Autopilots, GcsListener, CameraCable], record_property: Any
) -> None:
    ap, gcs, cable = vision_bench
    config = write_config(
        tmp_path,
        f"udpin://127.0.0.1:{ap.api_port()}",
        mission="climb_alt_m = 2.0\ntarget_n_m = 3.0\ntarget_e_m = 0.0\nsettle_s = 600.0",
        safety='on_sigterm = "LOITER"\nhandover_timeout_s = 3.0',
    )
    with config.open("a") as f:
        f.write(
            f'\n[perception]\nmodel_path = "{MODEL}"\n'
            f'model_sha256 = "{read_sha256_file(MODEL.with_name(MODEL.name + ".sha256"))}"\n'
            f'source = "{cable.url}"\n'
            "stall_timeout_s = 1.0\nread_timeout_s = 1.0\nopen_timeout_s = 3.0\n"
            "reopen_min_s = 0.3\nreopen_max_s = 1.5\n"
        )
    t_start = time.monotonic()
    edge = start_edge(config)
    try:
        wait_in_log(edge, "vision healthy: frames from", 20.0)
        airborne = gcs.tap.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -1.6, 30.0)
        t_airborne = time.monotonic()
        # Hovering near (3, 0) with the pad and the ball in view: 4 s, so that a machine that detects
        # at a few frames per second (a slow or loaded one) still logs the 10 pad sightings checked below.
        time.sleep(4.0)

        t_cut = time.monotonic_ns()
        cut_offset = len(edge.output())
        cable.cut()
        offset = wait_in_log(edge, "vision unhealthy: camera_", 5.0, cut_offset)
        time.sleep(3.0)  # long enough for three reopen attempts: 0.3, 0.6, 1.2 s apart
        flying = gcs.vehicle_heartbeat(
            lambda m: m.custom_mode == GUIDED and m.base_mode & ARMED, 2.0, after=time.monotonic() - 1.0
        )
        in_air = gcs.tap.wait_for("LOCAL_POSITION_NED", lambda m: m.z < -1.5, 2.0, after=flying.t)
        t_restore = time.monotonic_ns()
        cable.restore()
        wait_in_log(edge, "vision healthy again after", 10.0, offset)
        t_back = time.monotonic_ns()
        time.sleep(1.0)

        edge.proc.send_signal(signal.SIGTERM)
        assert edge.wait(20.0) == 0, edge.output()[-3000:]
        loiter = gcs.vehicle_heartbeat(lambda m: m.custom_mode == LOITER, 3.0, after=flying.t)
        assert loiter.msg.base_mode & ARMED
    finally:
        if edge.proc.poll() is None:
            edge.proc.kill()
            edge.proc.wait()
    out = edge.output()
    assert in_air.msg.z < -1.5 and airborne.msg.z < -1.6
    assert not gcs.tap.of_type("STATUSTEXT", lambda m: "timeout" in m.text.lower()), "no guided timeout"

    # The camera was reopened with a growing back-off while the cable was out.
    cut_log = out[cut_offset:]
    delays = [
        float(d) for d in re.findall(r"reopening in ([0-9.]+) s", cut_log[: cut_log.find("healthy again")])
    ]
    assert delays[:3] == [0.3, 0.6, 1.2], delays
    assert max(delays) <= 1.5

    # The flight log: detections with bearings and ranges, the health changes, and ticks all along.
    from edge.core.types import AltitudeEstimate, Setpoint, VisionFrame
    from edge.service.flightlog import open_flight_log

    (bag,) = [p for p in (tmp_path / "flights").iterdir() if p.is_dir()]
    with open_flight_log(bag) as fl:
        assert "/edge/input/vision" in fl.topics
        records = list(fl.records())
    frames = [r for r in records if isinstance(r, VisionFrame)]
    ticks = np.array([r.t_ns for r in records if isinstance(r, AltitudeEstimate)])
    setpoints = np.array([r.t_ns for r in records if isinstance(r, Setpoint)])
    seen = [f for f in frames if f.healthy and f.detections]
    classes = {o.class_name for f in seen for o in f.observations}
    assert {"landing_pad", "target"} <= classes, classes
    pads = [o for f in seen for o in f.observations if o.class_name == "landing_pad" and o.range_m]
    assert len(pads) >= 10
    # Hovering at (3, 0, -2) the pad's centre lies 4.0 m ahead, 0.5 m right, 2 m down: range 4.5 m.
    assert abs(float(np.median([o.bearing_rad for o in pads])) - np.arctan2(0.5, 4.0)) < 0.1
    assert 2.5 < float(np.median([o.range_m for o in pads])) < 6.0
    assert all(len(f.observations) == len(f.detections) for f in frames)
    statuses = [f.status for f in frames]
    first_bad = next(i for i, f in enumerate(frames) if f.t_ns > t_cut and not f.healthy)
    assert statuses[first_bad] in ("camera_disconnected", "camera_stalled")
    assert not frames[first_bad].detections
    assert any(f.healthy for f in frames[first_bad:]), "healthy again after the cable was restored"
    # From the first unhealthy frame until the cable is back the core had no detections at all.
    outage = [f for f in frames if frames[first_bad].t_ns <= f.t_ns < t_restore]
    assert not any(f.healthy or f.detections for f in outage), outage

    # Control went on at the tick rate through the outage.
    in_outage = ticks[(ticks > t_cut) & (ticks < t_restore)]
    rate_hz = (len(in_outage) - 1) / ((in_outage[-1] - in_outage[0]) / NS)
    gaps_ms = np.diff(ticks[(ticks > ticks[0] + 2 * NS)]) / 1e6
    sp_outage = setpoints[(setpoints > t_cut) & (setpoints < t_restore)]
    detection_latency_ms = [(f.t_ns - f.frame_t_ns) / 1e6 for f in seen]
    # Results the core got per second while the camera was in, over the hover before the cut.
    hover = [f for f in seen if t_cut - 2 * NS < f.t_ns < t_cut]
    fps = len(hover) / 2.0
    log.info(
        "vision: %d frames with detections (%.1f per s in the hover), capture-to-core latency "
        "median %.0f ms, "
        "p95 %.0f ms; pad bearing %.3f rad, range %.2f m (median of %d); outage %.1f s: %d ticks at "
        "%.1f Hz, %d setpoints; tick gap p99 %.1f ms, max %.1f ms; healthy again %.1f s after the "
        "cable came back; reopen delays %s; airborne %.1f s after start",
        len(seen),
        fps,
        float(np.median(detection_latency_ms)),
        float(np.percentile(detection_latency_ms, 95)),
        float(np.median([o.bearing_rad for o in pads])),
        float(np.median([o.range_m for o in pads])),
        len(pads),
        (t_restore - t_cut) / NS,
        len(in_outage),
        rate_hz,
        len(sp_outage),
        float(np.percentile(gaps_ms, 99)),
        float(gaps_ms.max()),
        (t_back - t_restore) / NS,
        delays,
        t_airborne - t_start,
    )
    record_property("vision_fps", round(fps, 1))
    record_property("outage_tick_rate_hz", round(rate_hz, 1))
    assert rate_hz > 40.0
    assert len(sp_outage) > 40 * (t_restore - t_cut) / NS * 0.8
    assert gaps_ms.max() < 500.0

    # `hil replay` reads the log, vision and all (a live log: thresholds only, no bit-exact check).
    replay = subprocess.run(
        [sys.executable, "-m", "hil.cli", "replay", str(bag)],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert replay.returncode == 0, replay.stdout + replay.stderr
