"""Replay of a flight with vision: the recorded config builds its core without the model file, and the
recorded VisionFrames reach the mission at the ticks the live daemon handed them over."""

from __future__ import annotations

from dataclasses import dataclass, field

from edge.core.mission import MissionOutput, MissionView
from edge.core.pipeline import Core
from edge.core.types import Detection, TargetObservation, VisionFrame
from hil.replay.flight import build_core, replay_core
from tests.edge.service.configs import MINIMAL

NS = 1_000_000_000

EDGE_CONFIG = (
    MINIMAL
    + """

[perception]
model_path = "/the/companion/board/models/yolov5n_bench.onnx"
model_sha256 = "f0546e796c78ae8c90a182721cfc9df450ef97f022ba627a2e7f8ce64db5bbe3"
source = "/dev/video0"
"""
)


@dataclass
class SpyMission:
    """Records what the mission layer saw of vision at each tick."""

    name: str = "spy"
    seen: list[tuple[int, VisionFrame | None]] = field(default_factory=list)

    def step(self, view: MissionView) -> MissionOutput:
        self.seen.append((view.t_ns, view.vision))
        return MissionOutput("spying")


def frame(t_s: float, healthy: bool = True) -> VisionFrame:
    t = round(t_s * NS)
    if not healthy:
        return VisionFrame(t, t - 30_000_000, False, "camera_stalled", "no frame for 1.1 s")
    det = Detection(t - 30_000_000, "landing_pad", 0.7, (100.0, 90.0, 150.0, 110.0))
    obs = TargetObservation(t - 30_000_000, "landing_pad", 0.7, 0.12, -0.41, 4.4, 1.1)
    return VisionFrame(t, t - 30_000_000, True, "ok", "", (det,), (obs,))


def test_a_recorded_config_with_perception_builds_its_core_without_the_model_file() -> None:
    core, mission, source, _ = build_core(EDGE_CONFIG, "flights/20261213T000000Z")
    assert source == "edge"
    assert mission.name == "fixed_point_landing"
    assert core.vision is None


def test_recorded_vision_frames_reach_the_mission_at_the_tick_they_were_handed_over_at() -> None:
    core, _, _, _ = build_core(EDGE_CONFIG, "flights/x")
    spy = SpyMission()
    core = Core(core.config, spy)
    ticks = [round(k * 0.02 * NS) for k in range(1, 21)]  # 50 Hz for 0.4 s
    frames = [frame(0.1), frame(0.2), frame(0.3, healthy=False)]
    replay_core(core, ticks, [], 1, frames)
    seen = dict(spy.seen)
    assert seen[ticks[3]] is None  # 0.08 s: nothing yet
    assert seen[round(0.1 * NS)] == frames[0]  # stamped with a tick: handled before that tick
    assert seen[round(0.18 * NS)] == frames[0]
    assert seen[round(0.2 * NS)] == frames[1]
    assert seen[round(0.3 * NS)] == frames[2]
    last = seen[ticks[-1]]
    assert last is not None and not last.healthy and not last.detections
