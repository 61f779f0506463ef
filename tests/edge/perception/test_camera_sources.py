"""Camera sources: parsing the config string, back-off, the bench's MJPEG stream read by cv2.VideoCapture."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge.perception.camera import Backoff, CvCapture, SourceSpec, parse_source
from edge.perception.runtime import PerceptionConfig, PerceptionRuntime
from edge.perception.types import Detection, FrameError, HealthStatus, PerceptionConfigError
from hil.bench.mjpeg import MjpegServer


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def test_sources_parse_as_device_index_device_path_url_or_existing_file(tmp_path: Path):
    video = tmp_path / "clip.avi"
    video.write_bytes(b"x")
    assert parse_source("0") == SourceSpec("device", 0)
    assert parse_source(2) == SourceSpec("device", 2)
    assert parse_source("/dev/video1") == SourceSpec("device", "/dev/video1")
    assert parse_source("rtsp://10.0.0.2:8554/cam") == SourceSpec("url", "rtsp://10.0.0.2:8554/cam")
    assert parse_source("http://127.0.0.1:8080/stream.mjpg").kind == "url"
    assert parse_source(str(video)) == SourceSpec("file", str(video))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("-1", "index must be >= 0"),
        ("", "expected a device index"),
        ("udp://1.2.3.4:5000", "unsupported URL scheme 'udp'"),
        ("http://", "no host"),
        ("/no/such/video.mp4", "no such video file"),
    ],
)
def test_bad_sources_are_configuration_errors_naming_the_value(text: str, match: str):
    with pytest.raises(PerceptionConfigError, match=match):
        parse_source(text)


def test_back_off_doubles_up_to_its_cap_and_resets():
    b = Backoff(0.5, 4.0)
    assert [b.next_delay_s() for _ in range(6)] == [0.5, 1.0, 2.0, 4.0, 4.0, 4.0]
    b.reset()
    assert b.next_delay_s() == 0.5
    with pytest.raises(PerceptionConfigError, match="back-off"):
        Backoff(2.0, 1.0)


def test_a_video_file_opens_and_reads_and_a_missing_device_does_not_open(tmp_path: Path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (64, 48))
    for i in range(3):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    cap = CvCapture(parse_source(str(path)))
    assert cap.open()
    ok, frame = cap.read()
    assert ok and frame is not None and frame.shape == (48, 64, 3)
    cap.release()
    cap.release()
    assert CvCapture(SourceSpec("device", 97)).open() is False


def _clip(path: Path, fourcc: str, frames: int = 4) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*fourcc), 10.0, (64, 48))
    assert writer.isOpened(), f"this OpenCV cannot write {fourcc}"
    for i in range(frames):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    return path


def test_an_mjpeg_file_is_read_as_jpeg_packets_each_decoded_only_when_read(tmp_path: Path):
    cap = CvCapture(parse_source(str(_clip(tmp_path / "clip.avi", "MJPG"))))
    assert cap.open() and cap.raw
    assert cap.skip()  # frame 0, not decoded
    ok, frame = cap.read()  # frame 1
    assert ok and frame is not None and frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert abs(int(frame.mean()) - 40) <= 2
    assert cap.skip() and cap.skip()
    assert not cap.skip()  # the end of the file
    cap.release()


def test_a_codec_that_codes_frames_against_earlier_ones_is_decoded_frame_by_frame(tmp_path: Path):
    cap = CvCapture(parse_source(str(_clip(tmp_path / "clip.mp4", "mp4v"))))
    assert cap.open() and not cap.raw
    assert cap.skip()
    ok, frame = cap.read()
    assert ok and frame is not None and frame.shape == (48, 64, 3)
    cap.release()


def test_a_jpeg_packet_that_does_not_decode_is_a_frame_error_naming_the_source(tmp_path: Path):
    path = _clip(tmp_path / "clip.avi", "MJPG", frames=3)
    data = bytearray(path.read_bytes())
    second = data.find(b"\xff\xd8\xff", data.find(b"\xff\xd8\xff") + 3)
    data[second : second + 3] = b"\x00\x00\x00"  # frame 1 loses its start-of-image marker
    path.write_bytes(bytes(data))
    cap = CvCapture(parse_source(str(path)))
    assert cap.open() and cap.raw
    assert cap.read()[0]
    with pytest.raises(FrameError, match=r"JPEG packet of \d+ bytes from file .*clip.avi does not decode"):
        cap.read()
    ok, frame = cap.read()  # the stream goes on
    assert ok and frame is not None
    cap.release()


class CountingDetector:
    def __init__(self) -> None:
        self.calls = 0

    def detect(self, frame_bgr: np.ndarray, t_ns: int) -> list[Detection]:
        self.calls += 1
        return []


@pytest.fixture
def stream() -> Iterator[tuple[MjpegServer, threading.Event]]:
    """A bench camera stream publishing a 320x240 frame every 20 ms while `running` is set."""
    server = MjpegServer()
    running = threading.Event()
    running.set()
    done = threading.Event()

    def publish() -> None:
        i = 0
        while not done.is_set():
            if running.is_set():
                img = np.full((240, 320, 3), i % 200, np.uint8)
                server.publish(img)
                i += 1
            time.sleep(0.02)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    yield server, running
    done.set()
    t.join(2)
    server.close()


def test_the_bench_mjpeg_stream_is_read_by_opencv_s_ffmpeg_backend(
    stream: tuple[MjpegServer, threading.Event],
):
    server, _ = stream
    cap = cv2.VideoCapture(server.url, cv2.CAP_FFMPEG)
    try:
        assert cap.isOpened()
        assert cap.getBackendName() == "FFMPEG"
        frames = [cap.read() for _ in range(3)]
    finally:
        cap.release()
    assert all(ok and f.shape == (240, 320, 3) for ok, f in frames)


class DecodeCounter(CvCapture):
    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.decoded = 0

    def read(self) -> tuple[bool, np.ndarray | None]:
        ok, frame = super().read()
        self.decoded += ok
        return ok, frame


def test_a_paced_detector_on_the_bench_stream_decodes_only_the_frames_it_infers(
    stream: tuple[MjpegServer, threading.Event],
):
    """The bench's 50 Hz MJPEG stream and a detector paced to 5 Hz: about one frame in ten is decoded."""
    server, _ = stream
    cfg = PerceptionConfig(Path("unused.onnx"), "0" * 64, server.url, max_rate_hz=5.0)
    src = DecodeCounter(parse_source(server.url), cfg.open_timeout_s, cfg.read_timeout_s)
    det = CountingDetector()
    with PerceptionRuntime(cfg, det, src) as rt:
        wait_for(lambda: det.calls >= 6)
        h = rt.health()
        decoded, calls = src.decoded, det.calls
    assert src.raw
    assert h.status is HealthStatus.OK
    assert h.frames > 3 * decoded, (h.frames, decoded)
    assert decoded <= 2 * calls + 2, (decoded, calls)


def test_a_stalled_then_dropped_stream_goes_unhealthy_and_is_reopened(
    stream: tuple[MjpegServer, threading.Event],
):
    server, running = stream
    cfg = PerceptionConfig(
        Path("unused.onnx"),
        "0" * 64,
        server.url,
        stall_timeout_s=0.3,
        read_timeout_s=0.8,
        reopen_min_s=0.05,
        reopen_max_s=0.2,
    )
    src = CvCapture(parse_source(server.url), cfg.open_timeout_s, cfg.read_timeout_s)
    det = CountingDetector()
    with PerceptionRuntime(cfg, det, src) as rt:
        wait_for(lambda: rt.health().status is HealthStatus.OK and det.calls > 2)
        running.clear()  # the camera stops sending: reads block until FFMPEG's read timeout
        wait_for(lambda: rt.health().status is HealthStatus.CAMERA_STALLED)
        running.set()
        wait_for(lambda: rt.health().status is HealthStatus.OK)
        frames = rt.health().frames
        server.drop_clients()  # a camera reboot: the connection is cut
        wait_for(lambda: rt.health().reopen_attempts >= 1 and rt.health().frames > frames + 3)
        assert rt.health().status is HealthStatus.OK


def test_each_lockstep_vehicle_gets_a_stream_of_its_own_view_at_the_camera_rate():
    from hil.bench.mjpeg import VehicleCameraStreams
    from hil.lockstep import LockstepWorld
    from hil.sim.camera import BenchCamera, CameraMount, Intrinsics
    from hil.sim.vehicle import VehicleConfig
    from hil.sim.world import builtin_world

    bench = LockstepWorld(
        builtin_world("empty"),
        [
            VehicleConfig(sysid=1, start_ned_m=(0.0, 0.0, 0.0)),
            VehicleConfig(sysid=2, start_ned_m=(5.0, 0.0, 0.0)),
        ],
    )
    cam = BenchCamera(Intrinsics.from_hfov(160, 120, 1.4), CameraMount(euler_rad=(0.0, 0.0, 0.0)))
    streams = VehicleCameraStreams(bench, cam, rate_hz=10.0)
    try:
        assert set(streams.urls) == {1, 2}
        assert streams.tick()
        assert not streams.tick()  # no new frame until 0.1 s of sim time has passed
        bench.run_for(0.1)
        assert streams.tick()
        # FFMPEG probes the stream while opening, so frames must keep coming: the bench runs in a thread.
        stop = threading.Event()

        def run() -> None:
            while not stop.is_set():
                bench.run_for(0.02)
                streams.tick()

        t = threading.Thread(target=run, daemon=True)
        t.start()
        cap = cv2.VideoCapture(streams.urls[1], cv2.CAP_FFMPEG)
        try:
            assert cap.isOpened()
            ok, frame = cap.read()
        finally:
            cap.release()
            stop.set()
            t.join(5)
        assert ok and frame.shape == (120, 160, 3)
    finally:
        streams.close()
