"""The bench camera: boxes match projected geometry, occlusion is counted, peers and lockstep views render."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.sim.camera import (
    BenchCamera,
    CameraMount,
    Intrinsics,
    Peer,
    Scene,
    render_vehicle_view,
    rotation_ned_from_body,
)
from hil.sim.world import Arena, Box, Cylinder, Target, World

ARENA = Arena(-100, 100, -100, 100, 100)
LEVEL = CameraMount(offset_body_m=(0.0, 0.0, 0.0), euler_rad=(0.0, 0.0, 0.0))


def world(obstacles=(), targets=()) -> World:
    return World("t", 0.0, 0.0, 0.0, ARENA, obstacles=tuple(obstacles), targets=tuple(targets))


def camera(w: int = 320, h: int = 240, hfov_deg: float = 90.0, mount: CameraMount = LEVEL) -> BenchCamera:
    return BenchCamera(Intrinsics.from_hfov(w, h, math.radians(hfov_deg)), mount)


def test_a_point_straight_ahead_projects_to_the_image_centre_and_one_to_the_right_moves_right():
    cam = camera()
    pose = cam.pose((0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
    uv, z = cam.project(pose, np.array([[10.0, 0.0, -2.0], [10.0, 1.0, -2.0], [10.0, 0.0, -1.0]]))
    f = 160.0  # 90 degrees across 320 px
    assert uv[0] == pytest.approx([160.0, 120.0])
    assert uv[1] == pytest.approx([160.0 + f * 0.1, 120.0])  # east is right when facing north
    assert uv[2] == pytest.approx([160.0, 120.0 + f * 0.1])  # lower (down +) is further down the image
    assert z == pytest.approx([10.0, 10.0, 10.0])


def test_yaw_east_and_mount_pitch_down_turn_the_view_as_the_euler_angles_say():
    cam = camera(mount=CameraMount((0.0, 0.0, 0.0), (0.0, -math.pi / 2, 0.0)))  # looking straight down
    pose = cam.pose((0.0, 0.0, -10.0), (0.0, 0.0, math.pi / 2))  # vehicle faces east
    uv, _ = cam.project(pose, np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert uv[0] == pytest.approx([160.0, 120.0])
    # Looking down with the body facing east, east (forward) is up the image.
    assert uv[1][0] == pytest.approx(160.0)
    assert uv[1][1] < 120.0
    r = rotation_ned_from_body((0.0, 0.0, math.pi / 2))
    assert r @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)


def test_a_box_obstacle_s_ground_truth_box_is_its_projected_corners_extent():
    box = Box(20.0, 2.0, 2.0, 3.0, 4.0, yaw_rad=0.3)
    cam = camera()
    frame = cam.render(Scene(world(obstacles=[box])), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
    (gt,) = frame.boxes
    c, s = math.cos(0.3), math.sin(0.3)
    corners = []
    for dn in (-1.0, 1.0):
        for de in (-1.5, 1.5):
            for d in (0.0, -4.0):
                corners.append([20.0 + c * dn - s * de, 2.0 + s * dn + c * de, d])
    uv, _ = cam.project(cam.pose((0.0, 0.0, -2.0), (0.0, 0.0, 0.0)), np.array(corners))
    expected = (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max())
    assert gt.class_name == "obstacle"
    assert gt.box_xyxy_px == pytest.approx(expected, abs=1e-6)
    assert gt.occlusion == pytest.approx(0.0, abs=0.02)
    assert gt.truncation == 0.0
    # The pixels really are there: the box's rows and columns hold obstacle grey, outside is ground/sky.
    x1, y1, x2, y2 = (round(v) for v in gt.box_xyxy_px)
    assert gt.visible_px > 0.5 * (x2 - x1) * (y2 - y1)


def test_a_box_running_out_of_the_frame_is_clipped_and_its_truncation_reported():
    tall = Cylinder(8.0, 0.0, 0.5, 40.0)
    frame = camera().render(Scene(world(obstacles=[tall])), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
    (gt,) = frame.boxes
    assert gt.box_xyxy_px[1] == 0.0
    assert gt.box_xyxy_px[3] <= 240.0
    assert gt.truncation > 0.3


def test_an_object_behind_a_wall_is_fully_occluded_and_half_behind_a_pole_is_partly():
    pad = Target("tgt", "target", (20.0, 0.0, -2.0), 1.0)
    wall = Box(10.0, 0.0, 0.5, 6.0, 6.0)
    frame = camera().render(Scene(world(obstacles=[wall], targets=[pad])), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
    hidden = next(b for b in frame.boxes if b.name == "tgt")
    assert hidden.occlusion == pytest.approx(1.0)
    assert hidden.visible_px == 0
    pole = Cylinder(10.0, -0.25, 0.25, 5.0)  # covers about the left half of the ball as seen
    frame = camera().render(Scene(world(obstacles=[pole], targets=[pad])), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
    half = next(b for b in frame.boxes if b.name == "tgt")
    assert 0.2 < half.occlusion < 0.8


def test_a_peer_quadcopter_renders_with_a_box_about_its_span_and_the_viewer_does_not_see_itself():
    peer = Peer("uav2", (10.0, 0.0, -2.0), (0.0, 0.0, 0.0), span_m=0.65)
    me = Peer("uav1", (0.0, 0.0, -2.0))
    cam = camera()
    frame = cam.render(Scene(world(), peers=(peer, me)), (0.0, 0.0, -2.0), (0.0, 0.0, 0.0), exclude=("uav1",))
    (gt,) = frame.boxes
    assert gt.class_name == "uav"
    width = gt.box_xyxy_px[2] - gt.box_xyxy_px[0]
    assert width == pytest.approx(160.0 * 0.65 / 10.0, rel=0.25)


def test_a_landing_pad_seen_from_above_is_labelled_and_its_h_is_white():
    pad = Target("pad", "landing_pad", (0.0, 0.0, 0.0), 2.0)
    cam = camera(mount=CameraMount((0.0, 0.0, 0.0), (0.0, -math.pi / 2, 0.0)))
    frame = cam.render(Scene(world(targets=[pad])), (0.0, 0.0, -5.0), (0.0, 0.0, 0.0))
    (gt,) = frame.boxes
    assert gt.class_name == "landing_pad"
    assert gt.box_xyxy_px == pytest.approx((160 - 32, 120 - 32, 160 + 32, 120 + 32), abs=1.0)
    assert frame.image_bgr[120, 160].min() > 200  # the H's crossbar sits at the centre


def test_bad_intrinsics_are_configuration_errors_naming_the_field():
    with pytest.raises(ConfigError, match="width_px"):
        Intrinsics(4, 240, 100.0, 100.0, 2.0, 120.0)
    with pytest.raises(ConfigError, match="hfov_rad"):
        Intrinsics.from_hfov(320, 240, 3.5)


def test_each_lockstep_vehicle_s_camera_sees_the_others_but_not_itself():
    from hil.lockstep import LockstepWorld
    from hil.sim.vehicle import VehicleConfig

    bench = LockstepWorld(
        world(),
        [
            VehicleConfig(sysid=1, start_ned_m=(0.0, 0.0, 0.0)),
            VehicleConfig(sysid=2, start_ned_m=(6.0, 0.0, 0.0)),
        ],
    )
    cam = camera(mount=CameraMount((0.1, 0.0, -0.1), (0.0, 0.0, 0.0)))
    frame = render_vehicle_view(bench, 1, cam)
    assert [b.name for b in frame.boxes] == ["uav2"]
    assert frame.image_bgr.shape == (240, 320, 3)
