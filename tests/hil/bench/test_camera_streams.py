"""The bench camera served beside a real-time bench: rendered on its own thread, read like an IP camera;
`hil autopilot --camera-*` refuses bad values with a message naming the option."""

from __future__ import annotations

import math
import socket
import threading
import time

import cv2
import pytest

from hil.bench.mjpeg import VehicleCameraStreams
from hil.cli import EXIT_USAGE, main
from hil.errors import ConfigError
from hil.lockstep import LockstepWorld
from hil.sim.camera import BenchCamera, CameraMount, Intrinsics
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import builtin_world
from tests.integration.conftest import _free_udp_block

pytestmark = pytest.mark.realtime


def small_bench() -> tuple[LockstepWorld, BenchCamera]:
    bench = LockstepWorld(builtin_world("empty"), [VehicleConfig(sysid=1, start_ned_m=(0.0, 0.0, 0.0))])
    return bench, BenchCamera(Intrinsics.from_hfov(160, 120, math.radians(80)), CameraMount())


def test_a_render_thread_serves_frames_while_another_thread_steps_the_bench() -> None:
    bench, cam = small_bench()
    streams = VehicleCameraStreams(bench, cam, rate_hz=20.0).start(speedup=1.0)
    stop = threading.Event()

    def physics() -> None:
        # What RealtimeServer does: step in real time; it never renders.
        t0, sim0 = time.monotonic(), bench.t_s
        while not stop.is_set():
            if bench.t_s - sim0 < time.monotonic() - t0:
                bench.run_for(0.01)
            else:
                time.sleep(0.002)

    sim0 = bench.t_s
    stepper = threading.Thread(target=physics, daemon=True)
    stepper.start()
    frames = []
    try:
        cap = cv2.VideoCapture(
            streams.urls[1],
            cv2.CAP_FFMPEG,
            [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000],
        )
        try:
            assert cap.isOpened()
            while len(frames) < 5:
                ok, frame = cap.read()
                assert ok
                frames.append(frame)
        finally:
            cap.release()
    finally:
        stop.set()
        stepper.join(5.0)
        streams.close()
    assert frames[0].shape == (120, 160, 3)
    assert streams.render_errors == 0
    # 20 frames per sim second at most: the thread waits for sim time, it does not spin.
    assert streams.frames <= 20 * (bench.t_s - sim0) + 2


def test_rendering_that_falls_behind_skips_the_missed_frames_instead_of_bursting() -> None:
    bench, cam = small_bench()
    streams = VehicleCameraStreams(bench, cam, rate_hz=10.0)
    try:
        assert streams.tick()
        bench.run_for(1.0)  # ten frames' worth of sim time without a tick
        assert streams.tick()
        assert not streams.tick(), "one frame for the late slot, not ten in a row"
        assert streams.frames == 2
    finally:
        streams.close()


def test_a_camera_port_that_is_taken_is_a_clear_error_naming_it() -> None:
    bench, cam = small_bench()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=rf"mjpeg 127.0.0.1:{port}: cannot listen"):
            VehicleCameraStreams(bench, cam, base_port=port)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--camera-port", "70000"], "--camera-port 70000: ports 70000..70000 must be 1..65535"),
        (["--camera-port", "0"], "--camera-port 0: ports 0..0 must be 1..65535"),
        (
            ["--camera-port", "8090", "--camera-size", "640by480"],
            "--camera-size '640by480': expected WIDTHxHEIGHT",
        ),
        (["--camera-port", "8090", "--camera-size", "4x4"], "width_px"),
        (["--camera-port", "8090", "--camera-hfov-deg", "200"], "--camera-hfov-deg 200.0: expected 1..170"),
        (["--camera-port", "8090", "--camera-rate", "0"], "camera rate_hz 0.0: expected 0 < rate <= 120"),
        (
            ["--camera-port", "8090", "--camera-pitch-deg", "-120"],
            "--camera-pitch-deg -120.0: expected -90..90",
        ),
    ],
)
def test_hil_autopilot_refuses_bad_camera_options_naming_them(
    args: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    off = _free_udp_block()
    assert main(["autopilot", "--port-offset", str(off), "--duration", "0.1", *args]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert expected in err, err


def test_camera_pitch_minus_90_gives_the_downward_camera_precision_landing_needs() -> None:
    import argparse

    from hil.cli import _camera_streams

    bench, _ = small_bench()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = argparse.Namespace(
        camera_port=port,
        camera_size="320x240",
        camera_hfov_deg=120.0,
        camera_pitch_deg=-90.0,
        camera_rate=10.0,
        bind="127.0.0.1",
    )
    streams = _camera_streams(args, bench)
    assert streams is not None
    try:
        assert streams.camera.mount.euler_rad == pytest.approx((0.0, -math.pi / 2, 0.0))
        assert streams.camera.intrinsics.width_px == 320
    finally:
        streams.close()
