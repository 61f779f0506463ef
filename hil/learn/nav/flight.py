"""One navigation episode flown by the edge core against a JSBSim F450 in lockstep (the bench side).

The episode's map becomes a bench World (maps.episode_world), the vehicle starts at the episode's start,
the core runs edge.policy.NavigationMission with a policy file, fed by the autopilot's OBSTACLE_DISTANCE
through the in-memory MAVLink link. Outcome: success when the mission reached the goal and nothing
crashed, the flown horizontal path (ground truth, from the policy's first step to the arrival) and the
extra distance ratio against the same straight distance as the kinematic environment's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from edge.core.estimation import GeodeticOrigin
from edge.core.pipeline import Core, CoreConfig
from edge.policy.navigation_mission import NavigationMission, NavigationMissionParams
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.learn.nav.maps import episode_world, generate_episode
from hil.learn.nav.presets import NavPreset
from hil.lockstep import LockstepWorld
from hil.sim.vehicle import VehicleConfig


@dataclass(frozen=True, slots=True)
class FlightResult:
    episode_seed: int
    success: bool
    crashed: str
    phase: str
    path_length_m: float
    straight_m: float
    sim_s: float
    policy_steps: int

    @property
    def extra_ratio(self) -> float:
        return (self.path_length_m - self.straight_m) / self.straight_m if self.success else math.nan


def fly_episode(
    preset: NavPreset,
    episode_seed: int,
    policy_path: Path,
    policy_sha256: str,
    *,
    sensor_profile: str = "ideal",
    seed: int = 0,
    altitude_m: float = 3.0,
    max_sim_s: float | None = None,
) -> FlightResult:
    """Fly one episode; stops at the arrival (LAND commanded), a crash, a mission failure or max_sim_s."""
    ep = generate_episode(preset, episode_seed)
    world = episode_world(preset, ep)
    start = (float(ep.start_ne_m[0]), float(ep.start_ne_m[1]))
    bench = LockstepWorld(
        world, [VehicleConfig(sysid=1, start_ned_m=(*start, 0.0), sensor_profile=sensor_profile, seed=seed)]
    )
    params = NavigationMissionParams(
        policy_path,
        policy_sha256,
        float(ep.goal_ne_m[0]),
        float(ep.goal_ne_m[1]),
        altitude_m=altitude_m,
        initial_heading_rad=ep.heading_rad,  # the kinematic episode's start, for a like-for-like comparison
    )
    mission = NavigationMission(params)
    core = Core(
        CoreConfig(
            origin=GeodeticOrigin(world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_msl_m),
            ground_alt_msl_m=world.origin_alt_msl_m,
        ),
        mission,
    )
    daemon = LockstepDaemon(bench, 1, core)
    vehicle = bench.vehicle(1)
    limit = max_sim_s if max_sim_s is not None else 30.0 + 1.5 * preset.max_steps * preset.step_s
    path = 0.0
    last: tuple[float, float] | None = None
    while bench.t_s < limit:
        bench.step()
        daemon.step()
        if mission.phase == "navigate":
            n, e, _ = vehicle.truth.pos_ned_m
            if last is not None:
                path += math.hypot(n - last[0], e - last[1])
            last = (n, e)
        if vehicle.crash is not None or mission.phase in ("landing", "done", "failed"):
            break
    if mission.phase == "landing" and last is not None:
        # The path ends at the arrival point, as in the kinematic environment.
        n, e, _ = vehicle.truth.pos_ned_m
        path += math.hypot(n - last[0], e - last[1])
    crashed = vehicle.crash.reason if vehicle.crash is not None else ""
    straight = max(ep.straight_m - preset.success_radius_m, 1e-6)
    return FlightResult(
        episode_seed=episode_seed,
        success=mission.phase in ("landing", "done") and not crashed,
        crashed=crashed,
        phase=mission.phase,
        path_length_m=path,
        straight_m=straight,
        sim_s=bench.t_s,
        policy_steps=mission.policy_steps,
    )


def compare_bench_and_kinematic(
    preset: NavPreset,
    episode_seeds: list[int],
    policy_path: Path,
    policy_sha256: str,
    *,
    sensor_profile: str = "ideal",
) -> dict[str, object]:
    """The same policy file on the same maps: flown on the bench (JSBSim, MAVLink, core) and in the env."""
    from hil.learn.nav.evaluate import evaluate
    from hil.learn.nav.runtime_policy import RuntimeBatchPolicy

    flights = [
        fly_episode(preset, s, policy_path, policy_sha256, sensor_profile=sensor_profile, seed=k)
        for k, s in enumerate(episode_seeds)
    ]
    kin = evaluate(RuntimeBatchPolicy.load(policy_path, policy_sha256), preset, episode_seeds)
    ratios = [f.extra_ratio for f in flights if f.success]
    return {
        "runs": len(flights),
        "bench_success_rate": sum(f.success for f in flights) / len(flights),
        "bench_extra_distance_ratio": sum(ratios) / len(ratios) if ratios else math.nan,
        "bench_crashes": sum(bool(f.crashed) for f in flights),
        "kinematic_success_rate": kin.success_rate,
        "kinematic_extra_distance_ratio": kin.mean_extra_ratio,
        "episodes": [
            {
                "seed": f.episode_seed,
                "bench_success": f.success,
                "bench_phase": f.phase,
                "crash": f.crashed,
                "bench_extra_ratio": f.extra_ratio,
                "kinematic_success": kin.success[k],
                "kinematic_extra_ratio": kin.extra_ratio[k],
            }
            for k, f in enumerate(flights)
        ],
    }
