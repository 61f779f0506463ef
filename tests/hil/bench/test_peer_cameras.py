"""A swarm's peer cameras in lockstep: the ring of four level cameras renders the peers, the committed
detector finds them, and their `uav` detections reach the peer tracker, pull a track that is off in bearing
onto the peer and leave what fits no track (or is malformed) dropped and counted; the [vision] mount key in
a scenario (named when wrong, flown in every variant, refused in process mode)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from edge.core.estimation.common import Verdict
from edge.core.estimation.peers import OwnPose, PeerSource, PeerTracker, PeerTrackerParams
from edge.core.types import PeerState, VisionFrame
from hil.bench.plan import parse_plan, plan_toml
from hil.bench.runconfig import plan_runs
from hil.bench.scenario import ScenarioError, load_scenario
from hil.bench.vision import PEER_RING_MOUNTS, LockstepVision, VisionSpec
from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import Arena, World

MODEL = Path(__file__).resolve().parents[3] / "models" / "detector" / "yolov5n_bench.onnx"
SHA = MODEL.with_suffix(".onnx.sha256").read_text().split()[0]
SPEC = VisionSpec(str(MODEL), SHA, rate_hz=5.0, hfov_deg=90.0, width_px=416, height_px=312, mount="peer_ring")
NS = 1_000_000_000
# Vehicle 1 hovers 3 m up facing north; vehicle 2 is 6.7 m away ahead-right (its front camera) 1.5 m higher,
# vehicle 3 5.8 m behind-left (its rear camera) 1 m lower. (A peer at the same height is seen edge-on, a
# box 5 px tall: the detector, trained on views from above, scores it 0.24.)
POS = {1: (0.0, 0.0, -3.0), 2: (6.0, 3.0, -4.5), 3: (-3.0, -5.0, -2.0)}


def bench() -> LockstepWorld:
    world = World("open", 45.0, 7.0, 100.0, Arena(-50.0, 50.0, -50.0, 50.0, 30.0))
    return LockstepWorld(world, [VehicleConfig(sysid=k, start_ned_m=p) for k, p in POS.items()])


def bearing(p: tuple[float, float, float]) -> float:
    return math.atan2(p[1] - POS[1][1], p[0] - POS[1][0])


def test_the_ring_sees_a_peer_and_its_detections_pull_the_track_bearing_onto_it() -> None:
    b = bench()
    vision = LockstepVision(b, 1, SPEC)
    assert len(vision.cameras) == 4
    params = PeerTrackerParams(
        vision_size_range=False, vision_angle_sigma_rad=0.03, vision_min_confidence=0.3, drop_after_s=60.0
    )
    tracker = PeerTracker(params, 1, (1, 2, 3))
    # Peer 2's track starts from one broadcast 0.15 rad (1 m) off its true bearing, at its distance.
    d = math.dist(POS[1][:2], POS[2][:2])
    off = bearing(POS[2]) + 0.15
    wrong = (d * math.cos(off), d * math.sin(off), -3.0)
    s2 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    small = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
    tracker.update_state(PeerState(0, 0, 0, 2, wrong, (0.0, 0.0, 0.0), s2, small, 0.0, "mission", True))
    frames: list[VisionFrame] = []
    for _ in range(7):  # 1.2 s of frames at 5 Hz, each handed over its latency after the capture
        b.run_for(0.2)
        t_ns = round(b.t_s * NS)
        truth = b.vehicle(1).truth  # hovering: its pose at the capture, 0.2 s ago, is this one
        for frame in vision.step(t_ns):
            assert frame.t_ns == frame.frame_t_ns + vision.latency_ns <= t_ns
            frames.append(frame)
            own = OwnPose(
                frame.frame_t_ns, truth.pos_ned_m, (0.0, 0.0, 0.0), small, truth.euler_rad, frame.frame_t_ns
            )
            tracker.predict_to(t_ns)
            tracker.update_vision(frame, own)
    assert len(frames) == 6
    # Both peers found, each where it is (2 ahead-right, 3 behind-left), in most frames.
    for peer in (2, 3):
        seen = sum(
            any(
                o.class_name == "uav" and abs(o.bearing_rad - bearing(POS[peer])) < 0.05
                for o in f.observations
            )
            for f in frames
        )
        assert seen >= 4, (peer, [f.observations for f in frames])
    track = tracker.track(2)
    assert track is not None
    err = abs(bearing(track.pos_ned_m) - bearing(b.vehicle(2).truth.pos_ned_m))
    assert err < 0.04, err  # from 0.15 rad
    assert tracker.count(PeerSource.VISION, Verdict.ACCEPTED) >= 4
    # Vehicle 3 has no track (it never broadcast): its detections fit none, dropped and counted.
    assert tracker.count(PeerSource.VISION, Verdict.GATE) >= 4
    assert tracker.track(3) is None
    assert vision.detections["uav"] >= 8
    assert vision.note().startswith(f"camera: {vision.frames} frames x 4 cameras")

    # A malformed detection (NaN bearing) is dropped and counted; the track does not move.
    last = frames[-1]
    before = tracker.track(2)
    bad = tuple(
        dataclasses.replace(o, bearing_rad=math.nan) for o in last.observations if o.class_name == "uav"
    )
    t_ns = last.frame_t_ns + 1
    broken = dataclasses.replace(last, t_ns=t_ns + vision.latency_ns, frame_t_ns=t_ns, observations=bad)
    truth = b.vehicle(1).truth
    own = OwnPose(t_ns, truth.pos_ned_m, (0.0, 0.0, 0.0), small, truth.euler_rad, t_ns)
    assert tracker.update_vision(broken, own) == [Verdict.INVALID] * len(bad)
    assert tracker.count(PeerSource.VISION, Verdict.INVALID) == len(bad) > 0
    after = tracker.track(2)
    assert before is not None and after is not None and after.pos_ned_m == before.pos_ned_m


def test_the_peer_ring_looks_every_way_level() -> None:
    assert [round(math.degrees(m.euler_rad[2])) for m in PEER_RING_MOUNTS] == [0, 90, 180, 270]
    assert all(m.euler_rad[:2] == (0.0, 0.0) and m.offset_body_m == (0.0, 0.0, 0.0) for m in PEER_RING_MOUNTS)


SWARM = f"""
name = "ring"
kind = "swarm"
world = "arena"
runs = 1
seed = 3
variants = ["fused"]
[vehicles]
count = 2
layout = "line"
spacing_m = 8.0
targets = "through_centre"
[start]
n_m = [21.0, 21.0]
e_m = [9.0, 9.0]
[vision]
model_path = "{MODEL}"
model_sha256 = "{SHA}"
mount = "peer_ring"
"""


def test_peer_cameras_fly_in_every_variant_and_lockstep_only(tmp_path: Path) -> None:
    p = tmp_path / "ring.toml"
    p.write_text(SWARM)
    sc = load_scenario(p)
    (plan,) = plan_runs(sc, mode="lockstep", out_dir=tmp_path / "out")
    assert all(v.camera is not None and v.camera.mount == "peer_ring" for v in plan.vehicles)
    assert not any(v.mission.precision_landing for v in plan.vehicles)  # type: ignore[union-attr]
    again, _ = parse_plan(plan_toml(plan), "run.toml")  # what replay and rerun read back
    assert [v.camera for v in again.vehicles] == [v.camera for v in plan.vehicles]
    with pytest.raises(ScenarioError, match=r"vision\.mount: the peer cameras are flown in lockstep only"):
        plan_runs(sc, mode="process", out_dir=tmp_path / "p")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            ('mount = "peer_ring"', 'mount = "sideways"'),
            r"vision: mount 'sideways': expected one of down, peer_ring",
        ),
        (("count = 2", "count = 1"), r"vision\.mount: peer cameras need 2 or more vehicles"),
        (('variants = ["fused"]', 'variants = ["vision"]'), r"vision\.mount: the 'vision' variant lands"),
    ],
)
def test_a_bad_peer_camera_table_is_named(tmp_path: Path, change: tuple[str, str], message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(SWARM.replace(*change))
    with pytest.raises(ScenarioError, match=message):
        load_scenario(p)
