"""The missions, in one place: what the vehicle should do next, from the fused state.

- `base`: the interface every mission has (`MissionView` in, `MissionOutput` out, `Mission`) and
  `PhasedMission`, the phase machine the missions share: commands issued once per phase entry and tried
  again after a refusal, the launch (GUIDED, arm, take off), the armed-in-GUIDED check of the flying
  phases, the hand-over to LAND and the wait for the disarm; the fixed-height velocity setpoint.
- `landing`: `FixedPointLanding`, the paper's fixed-point takeoff and landing (and precision landing).
- `navigation`: `NavigationMission`, a learned policy flown from the ranging scan to a goal; it steps
  the policy through `edge.policy` (the runtime and the one observation/array conversion).
- `swarm_targets`: `SwarmTargets`, the swarm's target mission (search a strip, fly to the allocated
  target, service it, next, home), on `search` (the partitioned lawnmower search) and an assigner: the
  swarm's allocation, or `local_targets.LocalGreedyAssigner` (each vehicle for itself, the baseline).

A mission keeps its own state and reads no clock but the view's `t_ns`. The core (`edge.core.pipeline`)
knows only the interface; the daemon's config (`edge.service.config`) builds the mission it names.
"""

from edge.core.missions.base import (
    LAUNCH_PHASES,
    MODE_GUIDED,
    MODE_LAND,
    Mission,
    MissionOutput,
    MissionView,
    PhasedMission,
)
from edge.core.missions.landing import FixedPointLanding, FixedPointLandingParams

__all__ = [
    "LAUNCH_PHASES",
    "MODE_GUIDED",
    "MODE_LAND",
    "FixedPointLanding",
    "FixedPointLandingParams",
    "Mission",
    "MissionOutput",
    "MissionView",
    "PhasedMission",
]
