"""The swarm navigation mission: N vehicles, N goals, each vehicle to its own goal through the obstacles.

Allocation. A deterministic Hungarian on shared peer states, not the consensus auction: every goal is
known to every daemon from the start (the config's `goals_ne_m`, the same list on every vehicle), so
there is nothing to discover and nothing to bid for over time; every daemon solves the same
least-total-distance assignment (`edge.policy.joint_state.assign_targets`, scipy's
linear_sum_assignment on horizontal distances; the rule the training environment's 'assigned' target
slots use) of the roster's vehicles, in sorted id order, to the goals, once, on the ground, from its own
fused position and its peer tracks (their broadcasts of their own fused positions), and flies the goal
its own row gets. The auction (edge.core.allocation) would reach the same optimum only after rounds of
claims on the peer link; here one solve on the same numbers agrees without a message. It waits (phase
"allocate") until every roster peer has a track, then `allocate_settle_s` more (a daemon's first
broadcasts, before its filters hold a fix, carry the origin), at most `max_allocate_s` in all (else it
fails naming the peers it never heard). The rows differ between daemons only by the tracks' errors
(each vehicle's own estimate against its broadcast as a peer holds it: centimetres on the ground); two
daemons pick
different assignments only where two assignments' total distances lie that close, and then two
vehicles may fly to one goal: the bench's team success (distinct goals) counts that as a failure.

Flight. Once allocated, the mission is a `NavigationMission` to that goal (launch, align, navigate,
land at the goal; its holds, loop supervisor and safety responses), stepping one of three controllers
(with `land_within_m` > 0 it flies the last of the way to the goal, phase "centre", before LAND):

- `controller = "policy"` without a swarm file: the single-agent policy file (`policy_path`, the
  committed quad policy) per vehicle; the peers enter only through the safety layer's separation
  filter (and through the rangers where they see them: the bench's rangers see obstacles only);
- `controller = "policy"` with `swarm_policy_path`: the swarm runtime (edge.policy.swarm_runtime) on
  the vehicle's own joint state, built every policy step by `edge.policy.joint_state.joint_step` from
  its own fused state, its peer tracks and the goals (the allocation's goal in slot 0 under the file's
  target order 'assigned'), at the file's policy step (`JointStatePolicy`);
- `controller = "planner"`: the classical pipeline, the tuned planner (`planner_path`,
  models/policy/planner_quad.json; edge.policy.field_planner) with the same allocation and the
  separation filter, on the single-agent policy file's observation scales.

Bad input at build (SwarmNavigationError naming the field): goals not finite, fewer or more goals than the
roster's vehicles, two goals within 2 x the arrival radius, this vehicle not in the roster, a missing
policy, planner or swarm file (or its hash), a fixed-slot ('flat' encoder) swarm file trained for
another N (a DeepSets file pools any number of peers and flies any N), or a swarm file that reads a
radio history (local_dim over the rangers and speed) the daemon does not have.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt

from edge.core.estimation.peers import PeerTrack
from edge.core.missions.base import (
    NS,
    MissionOutput,
    MissionView,
    height_climb_mps,
    hold_height_setpoint,
)
from edge.core.missions.navigation import NavigationMission, NavigationMissionParams, NavigationPolicy
from edge.policy.errors import ObservationError, PolicyHashError, PolicyLoadError
from edge.policy.field_planner import load_field_planner
from edge.policy.joint_state import (
    JointStateHistory,
    OwnState,
    TargetSlot,
    assign_targets,
    joint_step,
)
from edge.policy.observation import N_RAYS, ObservationSpec
from edge.policy.runtime import load_policy
from edge.policy.swarm_runtime import SwarmPolicyRuntime, load_swarm_policy

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]
CONTROLLERS: Final = ("policy", "planner")


class SwarmNavigationError(PolicyLoadError):
    """A bad swarm navigation parameter or file; `field` names the parameter (the config's key)."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name
        self.message = message


@dataclass(frozen=True, slots=True)
class SwarmNavigationParams:
    """The goals, the controller and the flight (module docstring); the roster comes from [swarm]."""

    goals_ne_m: tuple[tuple[float, float], ...]
    """One goal a vehicle (north, east in the shared frame, metres), the same list on every vehicle."""
    policy_path: Path
    """The single-agent policy file (edge.policy.runtime): flown by `controller = "policy"` without a swarm
    file, and its observation scales (reach, speed, step, C) are the planner's."""
    policy_sha256: str
    controller: str = "policy"
    """"policy" (the learned policy: the swarm file if given, else the single-agent one) or "planner"
    (the classical pipeline's tuned planner)."""
    planner_path: Path | None = None
    """The tuned planner's gains (models/policy/planner_quad.json): needed by `controller = "planner"`."""
    swarm_policy_path: Path | None = None
    """A swarm policy file (edge.policy.swarm_runtime) for `controller = "policy"`: flown on the joint
    state; None: the single-agent file flies."""
    swarm_policy_sha256: str = ""
    altitude_m: float = 3.0
    arrive_radius_m: float | None = None
    """Goal reached within this; None: the controller's success radius C."""
    land_at_goal: bool = True
    align_s: float = 2.0
    max_hold_s: float = 5.0
    max_loop_recoveries: int = 3
    allocate_settle_s: float = 2.0
    """The allocation is solved this long after every roster peer first had a track and the own estimate
    was healthy: a daemon's first broadcasts, sent before its filters hold a fix, carry the origin, and
    its peers' trackers restart their tracks on its next good broadcasts (5 refused in a row, 0.5 s at
    10 Hz); solved at once, the bench's first run 2 gave two vehicles one goal."""
    max_allocate_s: float = 30.0
    """Waiting longer than this for a track of every roster peer before the allocation fails the
    mission."""
    command_attempts: int = 3
    land_within_m: float = 0.0
    """0: LAND as the vehicle comes within C of its goal (the navigation mission's hand-over, so it may
    touch down about C from the goal). > 0: on arriving within C, fly straight to the goal at
    `centre_speed_mps` (phase "centre", yawed as it was) until within this and slower than
    `centre_stopped_mps`, then LAND; after `centre_timeout_s` it lands wherever it is (logged)."""
    centre_speed_mps: float = 0.5
    centre_stopped_mps: float = 0.2
    centre_timeout_s: float = 8.0


class JointStatePolicy:
    """The swarm runtime behind the navigation mission's policy interface: at each policy step the
    mission's observation array gives the rangers and the model speed, and the vehicle's joint state is
    one more `joint_step` (from `note`: its own state and peer tracks, this tick's) pushed on its history.
    """

    def __init__(self, runtime: SwarmPolicyRuntime, goals_ne_m: Sequence[tuple[float, float]]) -> None:
        self.runtime = runtime
        self.history = JointStateHistory(runtime.spec.joint)
        self.goals = [TargetSlot((g[0], g[1], 0.0), 0.0) for g in goals_ne_m]
        self.assigned: int | None = None
        self._own: OwnState | None = None
        self._peers: tuple[PeerTrack, ...] = ()

    @property
    def spec(self) -> SwarmPolicyRuntimeSpec:
        return SwarmPolicyRuntimeSpec(self.runtime.spec.obs)

    @property
    def source(self) -> str:
        return self.runtime.source

    def reset(self) -> None:
        self.runtime.reset()
        self.history.reset()

    def note(self, own: OwnState | None, peers: Sequence[PeerTrack]) -> None:
        """This tick's own state (None: no usable estimate) and peer tracks."""
        self._own = own
        self._peers = tuple(peers)

    def step_array(self, obs: F32) -> F32:
        o = np.asarray(obs, dtype=np.float32)
        if o.shape[0] < N_RAYS + 1:
            raise ObservationError(f"{self.source}: observation of shape {o.shape}")
        if self._own is None:
            raise ObservationError(f"{self.source}: no own state for the joint state")
        # The goals sit at the flight height, as the training environment's targets sit at the UAVs'.
        own = self._own
        goals = [TargetSlot((g.pos_ned_m[0], g.pos_ned_m[1], own.pos_ned_m[2]), 0.0) for g in self.goals]
        step = joint_step(
            own,
            self._peers,
            self.runtime.spec.joint,
            goals,
            where=self.source,
            target_order=self.runtime.spec.target_order,
            assigned=self.assigned,
        )
        spec = self.runtime.spec.obs
        ranges = o[:N_RAYS] * np.float32(spec.reach_m)
        speed = float(o[N_RAYS]) * spec.max_speed_mps
        history = self.history.push(step)
        return self.runtime.step_vehicle(ranges, speed, history)


@dataclass(frozen=True, slots=True)
class SwarmPolicyRuntimeSpec:
    obs: ObservationSpec


def load_controller(
    p: SwarmNavigationParams, n_vehicles: int
) -> tuple[NavigationPolicy, JointStatePolicy | None]:
    """The controller the params name (module docstring); SwarmNavigationError naming the field."""
    if p.controller not in CONTROLLERS:
        raise SwarmNavigationError(
            "controller", f"{p.controller!r}: expected one of {', '.join(CONTROLLERS)}"
        )
    try:
        single = load_policy(p.policy_path, p.policy_sha256)
    except PolicyHashError as exc:
        raise SwarmNavigationError("policy_sha256", str(exc)) from None
    except PolicyLoadError as exc:
        raise SwarmNavigationError("policy_path", str(exc)) from None
    if p.controller == "planner":
        if p.planner_path is None:
            raise SwarmNavigationError("planner_path", "controller 'planner' needs the planner file")
        try:
            return load_field_planner(p.planner_path, single.spec.obs), None
        except PolicyLoadError as exc:
            raise SwarmNavigationError("planner_path", str(exc)) from None
    if p.swarm_policy_path is None:
        return single, None
    try:
        rt = load_swarm_policy(p.swarm_policy_path, p.swarm_policy_sha256, local_dim=N_RAYS + 1)
    except PolicyHashError as exc:
        raise SwarmNavigationError("swarm_policy_sha256", str(exc)) from None
    except PolicyLoadError as exc:
        raise SwarmNavigationError("swarm_policy_path", str(exc)) from None
    if rt.spec.encoder != "deepsets" and rt.spec.n_agents != n_vehicles:
        # A fixed-slot file's slots are its N's peers and targets; a DeepSets file pools any number.
        raise SwarmNavigationError(
            "swarm_policy_path",
            f"swarm policy file {p.swarm_policy_path}: n_agents {rt.spec.n_agents}: a {rt.spec.encoder!r} "
            f"(fixed-slot) file trained for N = {rt.spec.n_agents}, the roster has {n_vehicles} vehicles",
        )
    adapter = JointStatePolicy(rt, p.goals_ne_m)
    return adapter, adapter


def check_goals(p: SwarmNavigationParams, roster: Sequence[int], vehicle_id: int, radius_m: float) -> None:
    """The goals finite, one a vehicle, apart; this vehicle in the roster (SwarmNavigationError)."""
    for i, g in enumerate(p.goals_ne_m):
        if len(g) != 2 or not all(math.isfinite(v) for v in g):
            raise SwarmNavigationError(f"goals_ne_m[{i}]", f"{g!r}: expected a finite (north, east) pair")
    if len(p.goals_ne_m) != len(roster):
        raise SwarmNavigationError(
            "goals_ne_m",
            f"{len(p.goals_ne_m)} goals, but the roster has {len(roster)} vehicles (one goal each)",
        )
    for i in range(len(p.goals_ne_m)):
        for j in range(i):
            d = math.dist(p.goals_ne_m[i], p.goals_ne_m[j])
            if d < 2.0 * radius_m:
                raise SwarmNavigationError(
                    f"goals_ne_m[{i}]",
                    f"{d:.2f} m from goals_ne_m[{j}]: goals must be at least 2 x the arrival radius "
                    f"({2.0 * radius_m:g} m) apart",
                )
    if vehicle_id not in roster:
        raise SwarmNavigationError(
            "goals_ne_m", f"vehicle {vehicle_id} is not in the roster {sorted(roster)}"
        )


@dataclass
class SwarmNavigation:
    """Allocate the goals (a Hungarian on shared states), then a NavigationMission to this one's."""

    params: SwarmNavigationParams
    vehicle_id: int
    roster: tuple[int, ...]
    controller: NavigationPolicy | None = None
    name: str = "swarm_navigation"
    goal_index: int | None = None
    """The goal this vehicle flies (index into goals_ne_m), once allocated."""
    allocated_t_ns: int | None = None
    allocation_rows: tuple[tuple[float, float], ...] = ()
    """The positions the allocation was solved on (roster in sorted id order)."""
    nav: NavigationMission | None = None
    centring: bool = False
    """Flying the last of the way to the goal before LAND (land_within_m > 0)."""
    centre_timeouts: int = 0
    _centre_t_ns: int = 0
    _centred: bool = False
    _joint: JointStatePolicy | None = None
    _tracks: dict[int, PeerTrack] = field(default_factory=dict)
    _first_t_ns: int | None = None
    _ready_t_ns: int | None = None
    _failure: str = ""

    def __post_init__(self) -> None:
        self.roster = tuple(sorted(self.roster))
        if self.controller is None:
            self.controller, self._joint = load_controller(self.params, len(self.roster))
        elif isinstance(self.controller, JointStatePolicy):
            self._joint = self.controller
        r = self.params.arrive_radius_m
        check_goals(self.params, self.roster, self.vehicle_id, r or self.controller.spec.obs.success_radius_m)

    @property
    def phase(self) -> str:
        if self._failure:
            return "failed"
        if self.centring:
            return "centre"
        return "allocate" if self.nav is None else self.nav.phase

    @property
    def goal_ne_m(self) -> tuple[float, float] | None:
        return None if self.goal_index is None else self.params.goals_ne_m[self.goal_index]

    def peer_tracks(self, t_ns: int, tracks: Sequence[PeerTrack]) -> None:
        self._tracks = {t.peer_id: t for t in tracks}

    def step(self, view: MissionView) -> MissionOutput:
        if self._failure:
            return MissionOutput("failed", failed=self._failure)
        if self.nav is None:
            return self._allocate(view)
        if self._joint is not None:
            self._joint.note(_own_state(view), tuple(self._tracks.values()))
        if self.centring:
            return self._centre(view, self.nav)
        out = self.nav.step(view)
        if self.params.land_within_m > 0 and self.nav.phase == "stopping" and not self._centred:
            # Arrived within C (land_at_goal off: the navigation mission stops there): the last of the
            # way to the goal before LAND.
            self.centring, self._centred, self._centre_t_ns = True, True, view.t_ns
            return self._centre(view, self.nav)
        return out

    def _centre(self, view: MissionView, nav: NavigationMission) -> MissionOutput:
        """Straight to the goal at the flight height until within land_within_m and stopped, then LAND
        (the navigation mission's hand-over); LAND anyway after centre_timeout_s."""
        p, t = self.params, view.t_ns
        goal = self.goal_ne_m
        pos, vel = view.pos_ne_m, view.vel_ne_mps
        if not view.armed:
            self.centring = False
            self._failure = "disarmed in centre"
            return MissionOutput("failed", failed=self._failure)
        assert goal is not None
        if pos is None or not all(math.isfinite(v) for v in pos):
            return MissionOutput(
                "centre (hold: no usable position estimate)",
                setpoint=hold_height_setpoint(t, (0.0, 0.0), self._climb(view)),
                hold="no usable position estimate",
            )
        dn, de = goal[0] - pos[0], goal[1] - pos[1]
        d = math.hypot(dn, de)
        speed = math.hypot(*vel) if vel is not None else math.inf
        timed_out = t - self._centre_t_ns > p.centre_timeout_s * NS
        if (d <= p.land_within_m and speed < p.centre_stopped_mps) or timed_out:
            self.centring = False
            if timed_out:
                self.centre_timeouts += 1
                log.warning("mission %s: centre timed out %.2f m from the goal: landing", self.name, d)
            return nav.land_here(t, note=f"landing {d:.2f} m from the goal")
        v = min(p.centre_speed_mps, d) / d if d > 0 else 0.0
        att = view.attitude
        yaw = att.euler_rad[2] if att is not None else None
        sp = hold_height_setpoint(t, (v * dn, v * de), self._climb(view), yaw)
        return MissionOutput("centre", setpoint=sp)

    def _climb(self, view: MissionView) -> float:
        h = view.height_m if view.height_m is not None else self.params.altitude_m
        return height_climb_mps(1.0, self.params.altitude_m, h)

    def _allocate(self, view: MissionView) -> MissionOutput:
        t = view.t_ns
        if self._first_t_ns is None:
            self._first_t_ns = t
        pos = view.pos_ne_m
        missing = [i for i in self.roster if i != self.vehicle_id and i not in self._tracks]
        ready = view.connected and view.estimate_healthy and pos is not None and not missing
        if not ready or pos is None:
            self._ready_t_ns = None
            if t - self._first_t_ns > self.params.max_allocate_s * NS:
                why = f"no track of peers {missing}" if missing else "no usable position estimate"
                self._failure = f"allocation: {why} after {self.params.max_allocate_s} s"
                log.warning("mission %s failed: %s", self.name, self._failure)
                return MissionOutput("failed", failed=self._failure)
            return MissionOutput("allocate")
        if self._ready_t_ns is None:
            self._ready_t_ns = t
        if t - self._ready_t_ns < self.params.allocate_settle_s * NS:
            return MissionOutput("allocate")
        rows = tuple(
            (pos[0], pos[1])
            if i == self.vehicle_id
            else (self._tracks[i].pos_ned_m[0], self._tracks[i].pos_ned_m[1])
            for i in self.roster
        )
        goals = np.asarray(self.params.goals_ne_m, dtype=np.float64)
        n = len(rows)
        assigned = assign_targets(np.asarray(rows), np.ones(n, bool), goals, np.ones(len(goals), bool))
        mine = int(assigned[self.roster.index(self.vehicle_id)])
        self.goal_index, self.allocated_t_ns, self.allocation_rows = mine, t, rows
        if self._joint is not None:
            self._joint.assigned = mine
        g = self.params.goals_ne_m[mine]
        note = f"goal {mine} ({g[0]:.2f}, {g[1]:.2f}) of {n}: assignment {assigned.tolist()}"
        log.info("mission %s: %s", self.name, note)
        p = self.params
        assert self.controller is not None
        self.nav = NavigationMission(
            NavigationMissionParams(
                policy_path=p.policy_path,
                policy_sha256=p.policy_sha256,
                goal_n_m=g[0],
                goal_e_m=g[1],
                altitude_m=p.altitude_m,
                align_s=p.align_s,
                arrive_radius_m=p.arrive_radius_m,
                max_hold_s=p.max_hold_s,
                land_at_goal=p.land_at_goal and p.land_within_m <= 0,
                command_attempts=p.command_attempts,
                max_loop_recoveries=p.max_loop_recoveries,
            ),
            runtime=self.controller,
            name=f"{self.name}-{self.vehicle_id}",
        )
        out = self.nav.step(view)
        return MissionOutput(
            out.phase,
            out.setpoint,
            out.commands,
            out.done,
            out.failed,
            out.hold,
            note=note,
        )


def _own_state(view: MissionView) -> OwnState | None:
    pos, vel, h = view.pos_ne_m, view.vel_ne_mps, view.height_m
    if pos is None or vel is None or h is None:
        return None
    att = view.attitude
    yaw = att.euler_rad[2] if att is not None else 0.0
    climb = view.climb_mps or 0.0
    return OwnState((pos[0], pos[1], -h), (vel[0], vel[1], -climb), h, yaw)
