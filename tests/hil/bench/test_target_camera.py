"""The swarm's forward target camera: rendered from the vehicle's pose in lockstep, served as MJPEG, and the
committed detector finds the world's targets in it, a walking one where it has walked to."""

from __future__ import annotations

import math
import threading
from pathlib import Path

import cv2
import pytest

from edge.core.estimation.geolocation import GeolocationParams, GroundFix, TargetGeolocator
from edge.core.types import AttitudeReading
from hil.bench.mjpeg import VehicleCameraStreams
from hil.bench.vision import FORWARD_MOUNT, LockstepVision, target_camera_spec
from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import Arena, Target, World

MODEL = Path(__file__).resolve().parents[3] / "models" / "detector" / "yolov5n_bench.onnx"
SPEC = target_camera_spec(str(MODEL), MODEL.with_suffix(".onnx.sha256").read_text().split()[0])
NS = 1_000_000_000


def bench() -> LockstepWorld:
    world = World(
        "targets",
        45.0,
        7.0,
        100.0,
        Arena(-100.0, 100.0, -100.0, 100.0, 50.0),
        targets=(
            Target("walker", "target", (8.0, -4.0, -0.5), 1.0, path_ne_m=((8.0, 4.0),), speed_mps=1.0),
            Target("raised", "target", (12.0, 6.0, -2.5), 1.0, post_m=2.0),
        ),
    )
    # The vehicle starts hovering 6 m up, facing north: both targets are ahead, 10-14 m away.
    return LockstepWorld(world, [VehicleConfig(sysid=1, start_ned_m=(0.0, 0.0, -6.0))])


def test_the_forward_camera_sees_the_targets_and_they_geolocate_to_the_truth() -> None:
    b = bench()
    vision = LockstepVision(b, 1, SPEC, FORWARD_MOUNT)
    geo = TargetGeolocator(
        GeolocationParams(
            focal_px=vision.geometry.fx_px,
            mount_euler_rad=FORWARD_MOUNT.euler_rad,
            camera_offset_body_m=FORWARD_MOUNT.offset_body_m,
        )
    )
    for t_s in (0.0, 3.0):
        b.run_for(t_s - b.t_s)
        t_ns = round(b.t_s * NS)
        truth = b.vehicle(1).truth
        geo.note_pose(t_ns, truth.pos_ned_m[:2], -truth.pos_ned_m[2])
        geo.note_attitude(AttitudeReading(t_ns, truth.euler_rad, (0.0, 0.0, 0.0)))
        assert vision.step(t_ns) == []  # captured now, handed over a latency later
        (frame,) = vision.step(t_ns + vision.latency_ns)
        assert frame.frame_t_ns == t_ns
        assert len(geo.update(frame)) == 2, f"t={t_s}: {frame.detections}"
        world = b.world.at(t_s)
        for name in ("walker", "raised"):
            tgt = world.target(name)
            # Each cut with the plane of the target's own height: the walker's centre 0.5 m up, the
            # raised one's 2.5 m; the nearer of the two detections' cuts is this target's.
            cuts = [geo.locate(o, -tgt.pos_ned_m[2]) for o in frame.observations if o.class_name == "target"]
            err = min(math.dist(c.pos_ne_m, tgt.pos_ned_m[:2]) for c in cuts if isinstance(c, GroundFix))
            assert err < 0.3, f"t={t_s} {name}: {err:.2f} m off"
    assert b.world.at(3.0).target("walker").pos_ned_m[1] == pytest.approx(-1.0)


@pytest.mark.realtime
def test_the_forward_camera_is_served_as_mjpeg_and_the_detector_finds_the_target_in_it() -> None:
    b = bench()
    vision = LockstepVision(b, 1, SPEC, FORWARD_MOUNT)
    streams = VehicleCameraStreams(b, vision.camera, rate_hz=SPEC.rate_hz)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            streams.tick()
            b.run_for(0.1)
            stop.wait(0.05)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        cap = cv2.VideoCapture(
            streams.urls[1],
            cv2.CAP_FFMPEG,
            [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000],
        )
        try:
            assert cap.isOpened()
            ok, image = cap.read()
            assert ok and image.shape == (SPEC.height_px, SPEC.width_px, 3)
        finally:
            cap.release()
    finally:
        stop.set()
        thread.join(5.0)
        streams.close()
    found = [d for d in vision.detector.detect(image, 0) if d.class_name == "target"]
    assert len(found) == 2, found
