"""The committed detector model at the edge: sha256 checks, bad files and frames, and real detections."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from edge.perception.detector import OnnxDetector, check_frame, read_sha256_file, read_verified
from edge.perception.runtime import DEFAULT_CLASSES, PerceptionConfig, start_perception
from edge.perception.types import FrameError, HealthStatus, ModelFileError, PerceptionConfigError

pytestmark = pytest.mark.realtime

MODEL_DIR = Path(__file__).resolve().parents[3] / "models" / "detector"
MODEL = MODEL_DIR / "yolov5n_bench.onnx"
SHA = read_sha256_file(MODEL_DIR / "yolov5n_bench.onnx.sha256")


@pytest.fixture(scope="module")
def detector() -> OnnxDetector:
    return OnnxDetector(MODEL, SHA, DEFAULT_CLASSES)


def iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_the_committed_model_matches_its_sha256_file_and_is_small():
    assert read_verified(MODEL, SHA)
    assert MODEL.stat().st_size < 4_000_000


def bench_frame() -> tuple[np.ndarray, tuple]:
    """A bench camera view (640x480, 20 degrees down, 3 m up) of a pad, a target ball and a marker."""
    from hil.sim.camera import BenchCamera, CameraMount, Intrinsics, Scene
    from hil.sim.world import Arena, Target, World

    world = World(
        "t",
        0.0,
        0.0,
        0.0,
        Arena(-50, 50, -50, 50, 50),
        targets=(
            Target("pad", "landing_pad", (6.0, 0.0, 0.0), 1.5),
            Target("goal", "target", (9.0, -2.5, -2.5), 0.6),
            Target("mark", "obstacle_marker", (10.0, 3.0, -2.0), 0.6),
        ),
    )
    cam = BenchCamera(
        Intrinsics.from_hfov(640, 480, math.radians(80)), CameraMount(euler_rad=(0.0, -0.35, 0.0))
    )
    frame = cam.render(Scene(world), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))
    return frame.image_bgr, frame.boxes


def test_the_committed_model_finds_a_pad_a_target_and_a_marker_in_a_bench_camera_frame(
    detector: OnnxDetector,
):
    image, truth = bench_frame()
    dets = detector.detect(image, 123)
    assert {gt.class_name for gt in truth} == {"landing_pad", "target", "obstacle_marker"}
    for gt in truth:
        best = max(
            (iou(d.box_xyxy_px, gt.box_xyxy_px) for d in dets if d.class_name == gt.class_name), default=0.0
        )
        assert best > 0.5, (gt, dets)
    assert all(d.t_ns == 123 for d in dets)


def test_the_runtime_reads_the_bench_mjpeg_stream_and_reports_the_pad_s_bearing_and_range():
    import threading
    import time

    from hil.bench.mjpeg import MjpegServer

    image, _ = bench_frame()
    with MjpegServer() as server:
        done = threading.Event()

        def publish() -> None:
            while not done.is_set():
                server.publish(image)
                time.sleep(0.05)

        t = threading.Thread(target=publish, daemon=True)
        t.start()
        cfg = PerceptionConfig(
            MODEL, SHA, server.url, known_size_m={"landing_pad": 1.5}, mount_euler_rad=(0.0, -0.35, 0.0)
        )
        rt = start_perception(cfg)
        try:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                out = rt.poll()
                pads = [o for o in out.observations if o.class_name == "landing_pad"]
                if pads and out.health.healthy:
                    break
                time.sleep(0.02)
        finally:
            rt.close()
            done.set()
            t.join(2)
    assert out.health.healthy, out.health
    (pad,) = pads
    # The pad's centre is 6 m ahead and 3 m below: bearing 0, elevation -atan(3 / 6) = -0.46 rad, range
    # sqrt(6^2 + 3^2) = 6.7 m. A flat pad seen obliquely looks as wide as its near edge, which is closer:
    # the estimate runs short, and its reported sigma must cover the truth.
    assert pad.bearing_rad == pytest.approx(0.0, abs=0.03)
    assert pad.elevation_rad == pytest.approx(-math.atan2(3.0, 6.0), abs=0.05)
    assert pad.range_m is not None and pad.range_sigma_m is not None
    assert abs(pad.range_m - math.hypot(6.0, 3.0)) < 3 * pad.range_sigma_m


def test_a_missing_model_file_is_refused_with_its_path(tmp_path: Path):
    with pytest.raises(ModelFileError, match="no such file"):
        OnnxDetector(tmp_path / "nope.onnx", SHA, DEFAULT_CLASSES)


def test_a_model_whose_hash_differs_from_the_config_is_refused(tmp_path: Path):
    copy = tmp_path / "m.onnx"
    data = bytearray(MODEL.read_bytes())
    data[-1] ^= 0xFF
    copy.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="does not match the configured"):
        OnnxDetector(copy, SHA, DEFAULT_CLASSES)


def test_a_corrupt_file_with_a_matching_hash_is_refused_by_onnxruntime_with_a_clear_error(tmp_path: Path):
    import hashlib

    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model at all" * 10)
    with pytest.raises(ModelFileError, match="onnxruntime cannot load it"):
        OnnxDetector(bad, hashlib.sha256(bad.read_bytes()).hexdigest(), DEFAULT_CLASSES)


def test_a_malformed_sha256_and_a_model_for_other_classes_are_refused(tmp_path: Path):
    with pytest.raises(ModelFileError, match="64 hex digits"):
        OnnxDetector(MODEL, "abc123", DEFAULT_CLASSES)
    with pytest.raises(ModelFileError, match="does not fit 2 classes"):
        OnnxDetector(MODEL, SHA, ("uav", "target"))
    sha_file = tmp_path / "x.sha256"
    sha_file.write_text("zz  x.onnx\n")
    with pytest.raises(ModelFileError, match="64-hex-digit"):
        read_sha256_file(sha_file)


@pytest.mark.parametrize(
    ("frame", "match"),
    [
        (None, "expected a numpy image"),
        (np.zeros((0, 0, 3), np.uint8), "empty image"),
        (np.zeros((48, 64), np.uint8), "H x W x 3 uint8"),
        (np.zeros((48, 64, 3), np.float32), "H x W x 3 uint8"),
    ],
)
def test_empty_or_malformed_frames_raise_frame_errors(detector: OnnxDetector, frame: object, match: str):
    with pytest.raises(FrameError, match=match):
        detector.detect(frame, 0)  # type: ignore[arg-type]


def test_a_frame_of_another_size_than_configured_is_refused():
    with pytest.raises(FrameError, match="differs from the configured 640x480"):
        check_frame(np.zeros((240, 320, 3), np.uint8), (640, 480))


def test_start_refuses_configuration_problems_and_tolerates_a_camera_that_does_not_open(tmp_path: Path):
    with pytest.raises(ModelFileError):
        start_perception(PerceptionConfig(tmp_path / "none.onnx", SHA, "0"))
    with pytest.raises(PerceptionConfigError, match="unsupported URL scheme"):
        start_perception(PerceptionConfig(MODEL, SHA, "ftp://camera/stream"))
    with pytest.raises(PerceptionConfigError, match="no such video file"):
        start_perception(PerceptionConfig(MODEL, SHA, str(tmp_path / "missing.mp4")))
    # Port 9 on loopback: nothing listens, so the open fails at once; that is a run-time state, not a crash.
    cfg = PerceptionConfig(MODEL, SHA, "http://127.0.0.1:9/stream.mjpg", reopen_min_s=0.05, reopen_max_s=0.1)
    rt = start_perception(cfg)
    try:
        import time

        deadline = time.monotonic() + 10
        while rt.health().status is not HealthStatus.CAMERA_DISCONNECTED and time.monotonic() < deadline:
            time.sleep(0.01)
        out = rt.poll()
        assert out.health.status is HealthStatus.CAMERA_DISCONNECTED
        assert out.detections == ()
    finally:
        rt.close()
