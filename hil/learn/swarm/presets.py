"""The swarm navigation presets: N UAVs and N targets on the single-agent presets' maps and vehicles.

A swarm preset is a navigation preset (hil.learn.nav.presets: map, vehicle, rangers, reward v1 terms,
optionally the radio link) plus what the swarm adds: the number of UAVs, their size, how apart they and
the targets start, the joint rewards, the peer-track noise and the joint-state layout the policy reads.
Lengths in metres, times in seconds.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from edge.policy.joint_state import TARGET_ORDERS, JointStateSpec
from hil.errors import ConfigError
from hil.learn.nav.presets import PAPER, QUAD, NavPreset
from hil.sim.radio import RADIO_PRESETS


def _check_finite(owner: str, obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{owner}.{f.name} = {v!r}: expected a finite number")


PROGRESS_TERMS = ("assigned", "team")
"""SwarmRewardParams.progress: the per-UAV assigned progress or the shared team potential."""


@dataclass(frozen=True, slots=True)
class SwarmRewardParams:
    """The joint rewards added to the navigation preset's (RewardParams: progress_weight, success_reward,
    step_cost, proximity_weight, safe_distance_frac, collision_penalty, outage_weight).

    Approach, per UAV still flying: progress_weight * progress + success_reward when it takes a target +
    team_success_reward to every UAV of the step the last target is taken - step_cost, progress in full
    steps (max_speed_mps * step_s). progress 'assigned' (default): at the start of each step the
    assignment sigma of the flying UAVs to the open targets of least total distance H (Hungarian, on the
    true positions: a training reward) is solved again and UAV i's progress is |p_i - t_sigma(i)| before
    the step minus after it (a UAV left without a target: 0). Summed over the team a step's progress is
    H(before) - cost(after; sigma) <= H(before) - H(after), so over an episode it never exceeds the fall
    of H: no loop of re-assignments pays, and the team optimum (every UAV straight to its share of the
    least-distance allocation) is the potential's. progress 'team': the fall of sum_j min_i |p_i - t_j|
    (j over the open targets, i over the UAVs flying before the step) divided by N, shared by all (the
    MPE cooperative-navigation reward): a UAV gains from any target coming closer to its nearest UAV,
    whoever moved, and a UAV nearest to no target gains nothing by flying.
    Evade, per UAV: -proximity_weight * (1 - min ray / safe_distance)^2 (the rays see peers too) -
    collision_penalty on hitting an obstacle or wall - peer_collision_penalty on hitting another UAV -
    separation_weight * (1 - d / separation_m)^2 while the nearest other UAV is d < separation_m away.
    Total: approach + evade - outage_weight for a step in outage (with a radio model).
    """

    progress: str = "assigned"
    """The progress term: 'assigned' (each UAV's own progress toward the target the least-total-distance
    assignment of flying UAVs to open targets gives it at the start of the step) or 'team' (the shared
    fall of sum_j min_i |p_i - t_j| divided by N, the MPE cooperative-navigation potential)."""
    team_success_reward: float = 10.0
    """To every UAV when the last target is taken (team success)."""
    peer_collision_penalty: float = 10.0
    """To each UAV of a pair that collides."""
    separation_weight: float = 0.5
    """Scale of the separation penalty inside separation_m."""

    def __post_init__(self) -> None:
        _check_finite("swarm reward", self)
        if self.progress not in PROGRESS_TERMS:
            raise ConfigError(
                f"swarm reward.progress = {self.progress!r}: expected one of {', '.join(PROGRESS_TERMS)}"
            )


@dataclass(frozen=True, slots=True)
class PeerNoise:
    """The simulated peer tracks the joint state is built from in training (hil.learn.swarm.tracks).

    Each UAV broadcasts its position and velocity every step; its position carries a first-order
    Gauss-Markov error (standard deviation position_sigma_m, correlation time position_tau_s: a GNSS
    error), its velocity white noise (velocity_sigma_mps). Each message reaches each other UAV with
    probability delivery_probability, independently; between messages a track coasts at its last
    velocity, its age grows by step_s, and its reported uncertainty is
    sqrt(position_sigma_m^2 + (age * sigma_growth_mps)^2). A new episode starts with every track fresh.
    """

    position_sigma_m: float
    position_tau_s: float
    velocity_sigma_mps: float
    delivery_probability: float
    sigma_growth_mps: float

    def __post_init__(self) -> None:
        _check_finite("peer noise", self)
        for name in ("position_sigma_m", "velocity_sigma_mps", "sigma_growth_mps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"peer noise.{name} = {getattr(self, name)!r}: expected >= 0")
        if self.position_tau_s <= 0:
            raise ConfigError(f"peer noise.position_tau_s = {self.position_tau_s!r}: expected > 0")
        if not 0.0 < self.delivery_probability <= 1.0:
            raise ConfigError(
                f"peer noise.delivery_probability = {self.delivery_probability!r}: expected in (0, 1]"
            )


@dataclass(frozen=True, slots=True)
class SwarmPreset:
    """N UAVs and N targets on a navigation preset's maps (module docstring)."""

    name: str
    nav: NavPreset
    """Map, vehicle model, rangers, single-agent reward terms, radio link (NavPreset.radio)."""
    n_agents: int
    uav_radius_m: float
    """Two UAVs collide when their centres come within 2 * uav_radius_m during a step; the rays see a
    peer as a circle of this radius."""
    separation_m: float
    """The separation penalty applies inside this centre distance."""
    min_start_separation_m: float
    """Starts are at least this far apart, and so are targets."""
    noise: PeerNoise
    reward: SwarmRewardParams = SwarmRewardParams()
    joint_history: int = 4
    """Joint-state steps in the observation (JointStateSpec.history)."""
    k_peers: int = 0
    """Peer slots of the joint state; 0: n_agents - 1 (every peer)."""
    k_targets: int = 0
    """Target slots of the joint state; 0: n_agents (every target)."""
    target_order: str = "assigned"
    """The joint state's target slots for UAV i: 'assigned' (only the open target the least-total-distance
    assignment of the flying UAVs, as UAV i believes them: itself and its peer tracks, to the open targets
    gives UAV i, in slot 0; the rest masked) or 'nearest' (every open target, nearest first)."""

    def __post_init__(self) -> None:
        _check_finite(f"swarm preset {self.name!r}", self)
        checks = [
            ("n_agents", isinstance(self.n_agents, int) and self.n_agents >= 1, "an integer >= 1"),
            ("uav_radius_m", self.uav_radius_m > 0, "> 0"),
            ("separation_m", self.separation_m > 2 * self.uav_radius_m, "> 2 uav_radius_m"),
            (
                "min_start_separation_m",
                self.min_start_separation_m > 2 * self.uav_radius_m,
                "> 2 uav_radius_m",
            ),
            ("joint_history", self.joint_history >= 1, ">= 1"),
            ("k_peers", self.k_peers >= 0, ">= 0"),
            ("k_targets", self.k_targets >= 0, ">= 0"),
            # How the joint state's target slots are filled (edge.policy.joint_state.TARGET_ORDERS).
            ("target_order", self.target_order in TARGET_ORDERS, f"one of {', '.join(TARGET_ORDERS)}"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(
                    f"swarm preset {self.name!r}: {name} = {getattr(self, name)!r}: expected {expected}"
                )

    @property
    def joint_spec(self) -> JointStateSpec:
        """The joint-state layout the observation carries, scaled to the map and vehicle."""
        p = self.nav
        return JointStateSpec(
            k_peers=self.k_peers or max(self.n_agents - 1, 1),
            k_targets=self.k_targets or self.n_agents,
            history=self.joint_history,
            pos_scale_m=p.arena_half_m,
            height_scale_m=1.0,
            max_speed_mps=p.max_speed_mps,
            peer_reach_m=2.0 * p.reach_m,
            peer_scale_m=p.reach_m,
            sigma_scale_m=max(self.noise.position_sigma_m, 1e-3) * 4.0,
            max_age_s=10.0 * p.step_s,
            target_reach_m=p.arena_half_m,
            target_scale_m=p.goal_scale_m,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def with_agents(self, n: int) -> SwarmPreset:
        """The same preset flown by n UAVs (the joint-state slot counts follow unless fixed)."""
        return replace(self, n_agents=n)


#: The `paper` scale: 50 m/s UAVs 10 m across among 120 m cylinders, targets 130-600 m from the starts.
#: GNSS-like peer errors (3 m, 20 s), 10 % message loss.
SWARM_PAPER = SwarmPreset(
    name="paper",
    nav=PAPER,
    n_agents=4,
    uav_radius_m=5.0,
    separation_m=40.0,
    min_start_separation_m=60.0,
    noise=PeerNoise(
        position_sigma_m=3.0,
        position_tau_s=20.0,
        velocity_sigma_mps=1.0,
        delivery_probability=0.9,
        sigma_growth_mps=2.0,
    ),
)

#: The `quad` scale: F450s (0.35 m with props) at 3 m/s among 1.5 m poles; UWB-like peer errors (0.25 m).
SWARM_QUAD = SwarmPreset(
    name="quad",
    nav=QUAD,
    n_agents=4,
    uav_radius_m=0.35,
    separation_m=2.0,
    min_start_separation_m=3.0,
    noise=PeerNoise(
        position_sigma_m=0.25,
        position_tau_s=2.0,
        velocity_sigma_mps=0.1,
        delivery_probability=0.9,
        sigma_growth_mps=0.3,
    ),
)

SWARM_PRESETS: dict[str, SwarmPreset] = {"paper": SWARM_PAPER, "quad": SWARM_QUAD}


def with_radio(sp: SwarmPreset, radio: bool, history: int = 0, outage_weight: float = 0.0) -> SwarmPreset:
    """`sp` flying its scale's radio model (hil.sim.radio.RADIO_PRESETS[sp.name]) with `history` SINR
    readings in the observation and outage_weight charged per step in outage; radio False: unchanged
    (history and outage_weight must then be 0)."""
    if not radio:
        if history or outage_weight:
            raise ConfigError(
                f"radio_history {history!r}, outage_weight {outage_weight!r}: need the radio model (--radio)"
            )
        return sp
    if sp.name not in RADIO_PRESETS:
        raise ConfigError(
            f"swarm preset {sp.name!r}: no radio model of its scale (known: {', '.join(RADIO_PRESETS)})"
        )
    nav = replace(
        sp.nav,
        radio=RADIO_PRESETS[sp.name],
        radio_history=history,
        reward=replace(sp.nav.reward, outage_weight=outage_weight),
    )
    return replace(sp, nav=nav)


def with_shaping(sp: SwarmPreset, progress: str, target_order: str) -> SwarmPreset:
    """`sp` with this progress term (SwarmRewardParams.progress) and target-slot order (target_order);
    an unknown one is named."""
    return replace(sp, reward=replace(sp.reward, progress=progress), target_order=target_order)


def swarm_preset(name: str) -> SwarmPreset:
    """The swarm preset called name; an unknown name gets "did you mean ...?"."""
    try:
        return SWARM_PRESETS[name]
    except KeyError:
        close = difflib.get_close_matches(name, SWARM_PRESETS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        known = ", ".join(SWARM_PRESETS)
        raise ConfigError(f"unknown swarm preset {name!r}{hint} (known: {known})") from None
