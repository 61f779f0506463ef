"""The navigation environment's two presets, `paper` and `quad`, every parameter documented with its unit.

Both are the paper's model (edge.policy.observation): fixed altitude, state [w, v, x, y], actions heading
change and acceleration, nine rangers at w + i pi/8, success within C of the goal, termination on a
collision, truncation at a step limit. Maps are cylinders on an n x n layout with random jitter and
random gaps, inside square walls that the rangers see and that end an episode like an obstacle.
"""

from __future__ import annotations

import difflib
import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from edge.policy.observation import ObservationSpec
from hil.errors import ConfigError
from hil.sim.radio import RadioParams


@dataclass(frozen=True, slots=True)
class RewardParams:
    """The three rewards (the paper gives their purpose, eqs. 12-14, not their form).

    Approach (goal progress): (progress_weight * (d_t - d_{t+1}) - path_weight * |p_{t+1} - p_t|)
      / (max_speed_mps * step_s) + success_reward on success - step_cost every step
      - approach_collision_penalty on a collision.
    Evade (obstacle avoidance): -proximity_weight * (1 - min ray / safe_distance)^2 when the nearest ray
      is within safe_distance, times min(1, goal distance / goal_fade_m) when goal_fade_m > 0 (a goal
      beside an obstacle is not penalised for being reached), - collision_penalty on a collision,
      + (evade_progress_weight * (d_t - d_{t+1}) - evade_path_weight * |p_{t+1} - p_t|) / (max_speed_mps
      * step_s) (both 0 by default: goal-blind).
    Total (the Integrated network and every single-network baseline): approach + evade, the collision
      counted once (collision_penalty; approach_collision_penalty is the Approach network's alone).

    The defaults are reward v1 (no path term). Measured on `paper`, seed 1, the same everything else:
    v1 reached 90% held-out success at 85,005 env steps and 99.5% at 105,000, extra distance ratio
    0.42 at 125,000. v2 (path_weight 0.5, safe_distance_frac 0.15: charge every metre flown, since
    progress alone sums to d_0 - d_T whatever the path) learned to stop first (95% timeouts at 40,000),
    reached 90% only at 145,005, ended at 97% with an extra distance ratio of 0.44: no shorter paths,
    slower and less stable learning, so v1 stays (models/policy/results keeps both curves).
    """

    progress_weight: float = 1.0
    """Reward for closing on the goal by one full-speed step."""
    path_weight: float = 0.0
    """Cost of flying one full-speed step, whatever its direction (v2 experiment: 0.5)."""
    success_reward: float = 10.0
    """Bonus when the goal is reached."""
    step_cost: float = 0.01
    """Paid every step: dawdling costs."""
    proximity_weight: float = 0.5
    """Scale of the near-obstacle penalty."""
    safe_distance_frac: float = 0.3
    """safe_distance = this fraction of the ranger reach."""
    collision_penalty: float = 10.0
    """Paid on a collision (obstacle or wall)."""
    approach_collision_penalty: float = 0.0
    """Also charged to the Approach reward on a collision (0: Approach learns only that a crash ends its
    progress). With it, Approach can learn to reach a goal beside an obstacle without the Integrated
    network handing over to Evade, which turns away from the goal (the v1 policy near such goals)."""
    evade_progress_weight: float = 0.0
    """Goal progress in the Evade network's own reward (not the total's: that has the Approach part's).
    0, the paper's split: Evade knows no goal, and where the Integrated network hands it a flight near a
    goal beside a cylinder it turns away (the v1 policy's orbits)."""
    evade_path_weight: float = 0.0
    """Cost of flying one full-speed step in the Evade network's own reward (not the total's), the
    Approach reward's path_weight for Evade: with evade_progress_weight it pays Evade for the path as
    Approach is paid, so that the steps the Integrated network hands to Evade in open air are not flown
    without regard to the goal (0: the paper's goal-blind Evade)."""
    goal_fade_m: float = 0.0
    """Within this distance of the goal the proximity penalty fades linearly to 0 (0: never). Without it
    the policy orbits goals that lie within safe_distance of an obstacle: the penalty pushes it out as
    the progress reward pulls it in (the v1 policy's worst held-out maps). Measured with 40 m (`paper`,
    seed 1, 250,000 steps): 90 % success at the same 85,005 steps as v1, mean extra distance ratio over
    the last ten evaluations 0.84 against v1's 0.65: no shorter paths, so the default stays 0."""
    outage_weight: float = 0.0
    """Charged to the total reward (the Integrated network's) for every step the air-ground link is in
    outage (NavPreset.radio; hil.sim.radio). 0: connectivity-blind, the rewards every committed policy
    was trained on."""


@dataclass(frozen=True, slots=True)
class NavPreset:
    """One environment configuration. Lengths in metres, times in seconds, angles in radians."""

    name: str
    grid_n: int
    """Obstacle layout is grid_n x grid_n cylinders, centred on the origin."""
    grid_spacing_m: float
    """Distance between neighbouring layout points."""
    obstacle_radius_m: float
    """Cylinder radius."""
    jitter_m: float
    """Each cylinder moves by uniform(-jitter_m, jitter_m) along north and east."""
    gap_probability: float
    """Each cylinder is left out with this probability (random gaps)."""
    arena_half_m: float
    """Walls at north and east = +-arena_half_m (seen by the rangers; touching one is a collision)."""
    spawn_half_m: float
    """Start and goal are drawn in the square +-spawn_half_m."""
    reach_m: float
    """Ranger reach."""
    success_radius_m: float
    """C: success when the flown segment passes within C of the goal."""
    collision_margin_m: float
    """Collision when the flown segment comes within this of an obstacle's surface or a wall."""
    max_heading_change_rad: float
    """Largest heading change per step."""
    max_accel_mps2: float
    """Largest acceleration (either sign)."""
    step_s: float
    """Duration of one step."""
    max_speed_mps: float
    """Speed limit (speed is in [0, max_speed_mps]; the vehicle starts at rest)."""
    min_start_goal_m: float
    """Start-goal distance at least this."""
    max_start_goal_m: float
    """Start-goal distance at most this."""
    start_clearance_m: float
    """The start is at least this far from every obstacle surface and wall."""
    goal_clearance_m: float
    """The goal is at least this far from every obstacle surface and wall."""
    max_steps: int
    """Truncation: an episode ends unfinished after this many steps."""
    goal_scale_m: float
    """Goal distance d enters the observation as d / (d + goal_scale_m)."""
    reward: RewardParams = RewardParams()
    uniform_distance: bool = False
    """Draw the start-goal distance first, uniform in [min_start_goal_m, max_start_goal_m], then a
    direction and a start that keep both in the spawn square (maps.generate_episode), so long distances
    are as common as short ones. False (`paper`, `quad`): the start first, then a distance and direction,
    redrawn until the goal lies in the square, which makes distances near the square's diagonal rare."""
    velocity_lag_s: float = 0.0
    """The vehicle's velocity follows the model's (the commanded velocity, speed along heading) as a
    first-order lag of this time constant, and the vehicle flies that velocity; 0: the paper's model,
    commands take effect at once. The bench F450 fits 0.25 s (its GUIDED velocity setpoints against its
    true velocity, six navigation flights: 0.25 on five, 0.3 on one). The observation keeps the model's
    speed and heading, as the navigation mission's does; the rangers and the goal are seen from where the
    vehicle really is."""
    yaw_lag_s: float = 0.0
    """The vehicle's yaw (where its rangers look) follows the model's heading as a first-order lag of this
    time constant, at most max_heading_change_rad per step; 0: the rangers look along the heading. The
    bench F450 fits 0.35 s (its yaw setpoints against its ATTITUDE yaw, the same six flights)."""
    lag_scale_low: float = 1.0
    """Each episode's velocity_lag_s and yaw_lag_s are the preset's times one draw uniform in
    [lag_scale_low, lag_scale_high] (domain randomisation; 1 and 1: the preset's lags every episode).
    The first-order fit underestimates the bench in sharp turns, where the F450's acceleration limit
    bites: the committed `quad` file, on 100 held-out maps, flies 1.00 / 0.358 at the fitted lags but
    0.97 / 0.354 with 3 % collisions at 0.4 / 0.5 s and 0.93 / 0.504 with 7 % at 0.5 / 0.7 s, next to
    the bench's 0.94 / 0.674 with 4 % (bridging dropouts)."""
    lag_scale_high: float = 1.0
    """The upper end of the lags' scale (lag_scale_low)."""
    ranger_sigma_m: float = 0.0
    """White noise on each ranger reading the policy sees (0: exact rangers; the bench's `paper` sensor
    profile: 0.02). The rewards and collisions use the true distances."""
    ranger_dropout_probability: float = 0.0
    """Each ranger's reading is lost with this probability at each step (independently per ray; the
    bench's `paper` profile: 0.005 per ray and scan), and the policy sees that ray's last reading instead,
    as the navigation mission bridges a dropout (edge.core.missions.navigation). 0: no dropouts."""
    radio: RadioParams | None = None
    """The air-ground link (hil.sim.radio: ground base stations, SINR outage), each episode's radio map
    drawn from its episode seed; None: no link is modelled (outage never happens)."""
    radio_history: int = 0
    """The observation carries the last this many SINR readings after its OBS_DIM elements (hil.learn.nav
    .link; needs `radio`). 0: the observation layout every committed policy file has."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"preset {self.name!r}: {f.name} = {v!r}: expected a finite number")
        checks = [
            ("grid_n", self.grid_n >= 1, ">= 1"),
            ("gap_probability", 0.0 <= self.gap_probability < 1.0, "in [0, 1)"),
            ("jitter_m", self.jitter_m >= 0.0, ">= 0"),
            ("max_steps", self.max_steps >= 1, ">= 1"),
            ("radio_history", self.radio_history >= 0, ">= 0"),
            ("radio_history", self.radio_history == 0 or self.radio is not None, "0 without a radio model"),
            (
                "min_start_goal_m",
                0.0 < self.min_start_goal_m <= self.max_start_goal_m,
                "in (0, max_start_goal_m]",
            ),
            ("spawn_half_m", 0.0 < self.spawn_half_m < self.arena_half_m, "in (0, arena_half_m)"),
            (
                "max_start_goal_m",
                self.max_start_goal_m < 2.0 * math.sqrt(2.0) * self.spawn_half_m,
                "< the spawn square's diagonal, 2 sqrt(2) spawn_half_m",
            ),
            ("ranger_sigma_m", self.ranger_sigma_m >= 0.0, ">= 0"),
            ("velocity_lag_s", self.velocity_lag_s >= 0.0, ">= 0"),
            ("yaw_lag_s", self.yaw_lag_s >= 0.0, ">= 0"),
            ("lag_scale_low", 0.0 <= self.lag_scale_low <= self.lag_scale_high, "in [0, lag_scale_high]"),
            (
                "ranger_dropout_probability",
                0.0 <= self.ranger_dropout_probability < 1.0,
                "in [0, 1)",
            ),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(
                    f"preset {self.name!r}: {name} = {getattr(self, name)!r}: expected {expected}"
                )
        for name in ("grid_spacing_m", "obstacle_radius_m", "reach_m", "success_radius_m", "step_s"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"preset {self.name!r}: {name} = {getattr(self, name)!r}: expected > 0")

    @property
    def obs_spec(self) -> ObservationSpec:
        return ObservationSpec(
            reach_m=self.reach_m,
            max_speed_mps=self.max_speed_mps,
            goal_scale_m=self.goal_scale_m,
            step_s=self.step_s,
            max_heading_change_rad=self.max_heading_change_rad,
            max_accel_mps2=self.max_accel_mps2,
            success_radius_m=self.success_radius_m,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_overrides(self, **changes: Any) -> NavPreset:
        return replace(self, **changes)


#: The scale of the paper's line of work: 120 m wide cylinders 180 m apart, a 2 km x 2 km (4 km^2) arena.
PAPER = NavPreset(
    name="paper",
    grid_n=8,
    grid_spacing_m=180.0,
    obstacle_radius_m=60.0,
    jitter_m=15.0,
    gap_probability=0.15,
    arena_half_m=1000.0,
    spawn_half_m=720.0,
    reach_m=100.0,
    success_radius_m=15.0,
    collision_margin_m=1.0,
    max_heading_change_rad=0.25 * math.pi,
    max_accel_mps2=2.0,
    step_s=1.0,
    max_speed_mps=50.0,
    min_start_goal_m=130.0,
    max_start_goal_m=600.0,
    start_clearance_m=10.0,
    goal_clearance_m=5.0,
    max_steps=300,
    goal_scale_m=100.0,
)

#: The F450 on the bench: 1.5 m wide poles 5 m apart, 3 m/s, 0.2 s steps (5 Hz policy), heading change
#: 0.1 pi per step = 90 deg/s (the bench autopilot's yaw rate limit), rangers clipped to 8 m (the bench's
#: reach 20 m), C = 1 m, collision within 0.4 m of a surface (the F450's radius with props is 0.35 m).
QUAD = NavPreset(
    name="quad",
    grid_n=8,
    grid_spacing_m=5.0,
    obstacle_radius_m=0.75,
    jitter_m=0.5,
    gap_probability=0.15,
    arena_half_m=25.0,
    spawn_half_m=20.0,
    reach_m=8.0,
    success_radius_m=1.0,
    collision_margin_m=0.4,
    max_heading_change_rad=0.1 * math.pi,
    max_accel_mps2=2.0,
    step_s=0.2,
    max_speed_mps=3.0,
    min_start_goal_m=6.0,
    max_start_goal_m=25.0,
    start_clearance_m=1.0,
    goal_clearance_m=0.6,
    max_steps=400,
    goal_scale_m=8.0,
)

#: The paper's maps and vehicle with goals anywhere in the arena: start and goal in +-960 m (40 m inside
#: the walls), 130 m to 2,600 m apart, the distance uniform (the spawn square's diagonal is 2,715 m, the
#: arena's 2,828 m), where `paper` draws them 130-600 m apart in +-720 m. The goal-distance feature
#: d / (d + goal_scale_m) takes goal_scale_m 400 m: 0.88 at the arena's diagonal (0.97 with paper's
#: 100 m, where 1,000 m and 2,600 m differ by 0.05), 0.036 at 15 m from the goal (paper's 0.13). The
#: observation layout is paper's; a policy file carries its own goal_scale_m, so `paper` files still load
#: and fly `paper` as before (a file flown on a preset of other scales is refused by `hil nav-eval`).
ARENA = replace(
    PAPER,
    name="arena",
    spawn_half_m=960.0,
    min_start_goal_m=130.0,
    max_start_goal_m=2600.0,
    goal_scale_m=400.0,
    uniform_distance=True,
)

#: The start-goal distance bands `hil nav-eval --bands` reports by default on the paper scale (metres).
PAPER_BANDS_M: tuple[float, ...] = (130.0, 600.0, 1000.0, 1400.0, 1900.0, 2600.0)

PRESETS: dict[str, NavPreset] = {"paper": PAPER, "quad": QUAD, "arena": ARENA}


def band_presets(base: NavPreset, edges_m: Sequence[float]) -> list[NavPreset]:
    """`base` once per distance band [edges_m[i], edges_m[i + 1]] (start-goal distance, metres)."""
    if len(edges_m) < 2 or any(b <= a for a, b in itertools.pairwise(edges_m)):
        raise ConfigError(f"bands {list(edges_m)!r}: expected at least two increasing distances in metres")
    out: list[NavPreset] = []
    for lo, hi in itertools.pairwise(edges_m):
        try:
            out.append(replace(base, min_start_goal_m=float(lo), max_start_goal_m=float(hi)))
        except ConfigError as exc:
            raise ConfigError(f"band {lo:g}-{hi:g} m on preset {base.name!r}: {exc}") from None
    return out


def preset(name: str) -> NavPreset:
    """The preset called name; an unknown name gets "did you mean ...?"."""
    try:
        return PRESETS[name]
    except KeyError:
        close = difflib.get_close_matches(name, PRESETS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown navigation preset {name!r}{hint} (known: {', '.join(PRESETS)})") from None


def with_env(base: NavPreset, overrides: Sequence[tuple[str, float]]) -> NavPreset:
    """`base` with some of its own fields changed (`train --env NAME=VALUE`: the ranger model, the
    start-goal distances, the arena), checked as the preset is; the run's config.json records the result.

    An integer field (grid_n, max_steps) takes a whole number; `name`, `reward` and `radio` are not
    changed here.
    """
    known = [f.name for f in fields(NavPreset) if f.name not in ("name", "reward", "radio")]
    changes: dict[str, Any] = {}
    for name, value in overrides:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"--env {name}={value}: unknown environment parameter{hint} (known: {', '.join(known)})"
            )
        if not math.isfinite(value):
            raise ConfigError(f"--env {name}={value}: expected a finite number")
        if isinstance(getattr(base, name), bool):
            if value not in (0.0, 1.0):
                raise ConfigError(f"--env {name}={value}: expected 1 (true) or 0 (false)")
            changes[name] = value == 1.0
        elif isinstance(getattr(base, name), int):
            if value != int(value):
                raise ConfigError(f"--env {name}={value}: expected a whole number")
            changes[name] = int(value)
        else:
            changes[name] = float(value)
    return replace(base, **changes) if changes else base


def with_reward(base: NavPreset, overrides: Sequence[tuple[str, float]]) -> NavPreset:
    """`base` with some RewardParams fields changed (`train --reward NAME=VALUE`), for reward experiments.

    The changed preset is what the run's config.json records, so the experiment is written down with it.
    """
    known = [f.name for f in fields(RewardParams)]
    for name, value in overrides:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"--reward {name}={value}: unknown reward parameter{hint} (known: {', '.join(known)})"
            )
        if not math.isfinite(value):
            raise ConfigError(f"--reward {name}={value}: expected a finite number")
    return replace(base, reward=replace(base.reward, **dict(overrides))) if overrides else base
