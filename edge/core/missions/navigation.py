"""The navigation mission: take off, fly a learned policy from the ranging scan to a goal, land (or stop)
there.

Each policy step (the step_s the policy was trained at) it builds the policy's observation from the last
OBSTACLE_DISTANCE scan, the fused position and its own commanded heading and speed, runs the policy,
and integrates the action with the paper's model (`edge.policy.observation.kinematic_step`) into a GUIDED
velocity setpoint along the new heading, yaw on that heading so the rangers look where it flies, at a
fixed height. Between policy steps the last setpoint is repeated.

A ranger's lost reading (a dropout: no valid reading in the latest scan) is bridged: the policy sees
that ranger's last valid reading while it is at most `ranger_bridge_s` old (0.3 s: a one- or two-scan
dropout of a 10 Hz sensor), and every bridged reading is counted (`bridged_readings`). The navigation
environment trains the policy on the same model (`hil.learn.nav` presets' ranger_dropout_probability).

Loop supervisor: a policy that winds round a pole (its commanded heading turned through more than
`loop_turn_rad` in one sense since the last time the vehicle came `loop_progress_m` closer to the goal
than ever before) is stopped and restarted: the mission holds position with its heading turned to the
goal for `loop_recover_s`, then resets the policy's state and flies it on from rest facing the goal, as
a fresh episode starts. When the recovery ends with the goal at most `loop_approach_m` away and the
rangers showing the straight way to it clear, the mission flies straight to the goal at `loop_approach_mps`
instead (re-checked every tick; blocked, the policy is restarted). At most `max_loop_recoveries` a
flight (0: off); each is logged and counted (`loop_recoveries`, `loop_approaches`), its output phases
read "navigate (recover: loop)" and "navigate (recover: approach)". The vehicle lags its setpoints where
the policy's model does not, and a loop round a pole next to the goal is the lag's typical failure:
passing the goal just outside C at speed, the policy turns round for it at its turn limit and misses
again.

Lag compensation (`velocity_lead_gain`, off by default): the velocity setpoint leads the model's
velocity by the gain times the vehicle's lag behind it.

Time scale (`time_scale`, 1 by default): the policy's model flown slower in time, the same in space. The
paper's model changes heading and speed per step, so a model whose steps are step_s / time_scale apart
and whose velocity is time_scale times the model's speed along its heading flies the same path as the
policy's own model, over 1 / time_scale the time; the policy sees the model's own speed, as in training.
What changes is the vehicle: its lags and its acceleration limit bite less when turns and speed changes
come time_scale times as fast.

Safety response at run time: a missing position, a missing or stale scan, a ranger with no valid reading
for longer than `ranger_bridge_s` (or none yet), a non-finite observation or action make the mission
hold position (zero horizontal velocity, holding the height) and log why; the policy's state is left as
it was and flying resumes with the next good input.
Holding longer than `max_hold_s` fails the mission (the core then stops streaming setpoints and the
autopilot's own guided timeout takes over). A bad policy file fails at construction (PolicyLoadError):
building the mission reads its policy file once (edge.policy.runtime, sha256-checked); from then on it is
as pure as every mission here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from edge.core.missions.base import (
    LAUNCH_PHASES,
    NS,
    MissionOutput,
    MissionView,
    PhasedMission,
    height_climb_mps,
    hold_height_setpoint,
)
from edge.core.types import Setpoint
from edge.policy.errors import PolicyError
from edge.policy.observation import (
    N_RAYS,
    RAY_OFFSETS_RAD,
    RAY_STEP_RAD,
    NavObservation,
    ObservationSpec,
    clip_ranges,
    kinematic_step,
    missing_rays_error,
    observation_to_array,
    scan_rays,
)
from edge.policy.runtime import load_policy

log = logging.getLogger(__name__)


class _ObsSpecHolder(Protocol):
    @property
    def obs(self) -> ObservationSpec: ...


class NavigationPolicy(Protocol):
    """What the mission steps: a policy file's runtime (edge.policy.runtime.PolicyRuntime), the tuned
    planner (edge.policy.field_planner.FieldPlannerRuntime) or the swarm runtime on the joint state
    (edge.core.missions.swarm_navigation.JointStatePolicy): one observation array [OBS_DIM] in, one
    action [2] out, a PolicyError on bad input or output."""

    @property
    def spec(self) -> _ObsSpecHolder: ...

    @property
    def source(self) -> str: ...

    def reset(self) -> None: ...

    def step_array(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...


#: Without land_at_goal, the mission finishes once the vehicle is this slow (its last setpoint is a stop).
STOPPED_MPS = 0.2


@dataclass(frozen=True, slots=True)
class NavigationMissionParams:
    """Where to fly and with which policy; the policy file's spec gives the step, scales and C."""

    policy_path: Path
    """ONNX or safetensors policy file (edge.policy.runtime)."""
    policy_sha256: str
    """Its sha256 in hex: a different file is refused at load."""
    goal_n_m: float
    goal_e_m: float
    altitude_m: float = 3.0
    """Fixed flight height above home (the paper's model flies at one altitude)."""
    height_gain_per_s: float = 1.0
    """Climb speed per metre of height error."""
    align_s: float = 2.0
    """Time to turn to the initial heading before the first policy step (yaw rate limit 90 deg/s)."""
    initial_heading_rad: float | None = None
    """Heading (clockwise from north) the policy starts from; None: facing the goal."""
    arrive_radius_m: float | None = None
    """Goal reached within this distance; None: the policy's success radius C."""
    max_hold_s: float = 5.0
    """Holding (safety response) for longer than this fails the mission."""
    scan_max_age_s: float = 0.5
    """An OBSTACLE_DISTANCE older than this counts as missing."""
    ranger_bridge_s: float = 0.3
    """A ranger with no valid reading in the latest scan is flown on its last valid reading while that
    is at most this old (seconds, at the policy step); older, or never read, the mission holds. 0: every
    dropout holds (the mission before bridging)."""
    land_at_goal: bool = True
    """Command LAND at the goal and finish at the disarm; False: stop at the goal (zero velocity until
    slower than STOPPED_MPS) and finish there, the autopilot's guided timeout then holding it."""
    command_attempts: int = 3
    max_loop_recoveries: int = 3
    """Loop supervisor: at most this many stop-and-restart recoveries a flight (module docstring); 0: off."""
    loop_turn_rad: float = 1.5 * math.pi
    """A loop: the commanded heading wound through more than this (radians, one sense) without progress
    (three quarters of a turn: on the bench's 100 held-out maps it caught the same loops as a whole turn
    and two more, earlier; hil/bench/README.md)."""
    loop_progress_m: float = 0.5
    """Progress: the vehicle this much closer to the goal than its closest so far (which restarts the
    winding count)."""
    loop_recover_s: float = 2.0
    """A recovery holds position this long, turning to face the goal, before the policy flies again."""
    loop_approach_m: float = 3.0
    """At the end of a loop recovery, a goal at most this far with the way to it clear (no ranger within
    45 deg of its bearing sees an obstacle within loop_approach_clear_m of the straight segment to it) is
    flown to in a straight line at loop_approach_mps instead of restarting the policy; the way is checked
    every tick, and a blocked one restarts the policy. 0: always restart the policy."""
    loop_approach_mps: float = 1.0
    """Speed of that straight approach."""
    loop_approach_clear_m: float = 0.6
    """The clearance that straight approach needs on either side of its segment and past the goal to
    start; half of it to go on."""
    velocity_lead_gain: float = 0.0
    """Lag compensation: the velocity setpoint is the model's velocity plus this gain times the model's
    velocity minus the vehicle's (a first-order lag tau then follows the model as tau / (1 + gain)); the
    safety layer's speed limit still clips it. 0: the model's velocity as it is."""
    time_scale: float = 1.0
    """The policy's model slowed in time (module docstring): velocity setpoints time_scale times the
    model's, policy steps step_s / time_scale apart; in (0, 1], 1: the policy's own clock."""


@dataclass
class NavigationMission(PhasedMission):
    """Arm, take off to the fixed height, align, fly the policy to the goal, land (or stop) there."""

    params: NavigationMissionParams
    runtime: NavigationPolicy | None = None
    name: str = "navigation"
    phase: str = "wait_vehicle"
    hold_reason: str = ""
    policy_steps: int = 0
    path_length_m: float = 0.0
    _sent: dict[str, int] = field(default_factory=dict)
    _attempts: dict[str, int] = field(default_factory=dict)
    _phase_t_ns: int = 0
    _next_policy_ns: int = 0
    _heading_rad: float = 0.0
    _speed_mps: float = 0.0
    _velocity_ne: tuple[float, float] = (0.0, 0.0)
    _hold_since_ns: int | None = None
    _last_pos: tuple[float, float] | None = None
    _start_ne_m: tuple[float, float] | None = None
    _failure: str = ""
    bridged_readings: int = 0
    """Ranger readings flown on a ray's last valid reading (a dropout bridged) so far."""
    _ray_m: list[float | None] = field(default_factory=lambda: [None] * N_RAYS)
    _ray_t_ns: list[int] = field(default_factory=lambda: [0] * N_RAYS)
    _ray_scan_t_ns: int | None = None
    loop_recoveries: int = 0
    """Loops stopped and restarted by the loop supervisor so far."""
    _winding_rad: float = 0.0
    _closest_m: float = math.inf
    _recover_until_ns: int | None = None
    _recover_why: str = ""
    _approaching: bool = False
    loop_approaches: int = 0
    """Loop recoveries that ended in the straight approach to the goal (loop_approach_m)."""

    def __post_init__(self) -> None:
        if self.runtime is None:
            self.runtime = load_policy(self.params.policy_path, self.params.policy_sha256)
        p = self.params
        for name in ("goal_n_m", "goal_e_m", "altitude_m"):
            if not math.isfinite(getattr(p, name)):
                raise PolicyError(
                    f"navigation mission: {name} = {getattr(p, name)!r}: expected a finite number"
                )
        if p.altitude_m <= 0:
            raise PolicyError(f"navigation mission: altitude_m = {p.altitude_m!r}: expected > 0")
        if not (math.isfinite(p.ranger_bridge_s) and p.ranger_bridge_s >= 0):
            raise PolicyError(
                f"navigation mission: ranger_bridge_s = {p.ranger_bridge_s!r}: expected a number >= 0"
            )
        if not (math.isfinite(p.velocity_lead_gain) and p.velocity_lead_gain >= 0):
            raise PolicyError(
                f"navigation mission: velocity_lead_gain = {p.velocity_lead_gain!r}: expected a number >= 0"
            )
        if not (math.isfinite(p.loop_approach_m) and p.loop_approach_m >= 0):
            raise PolicyError(
                f"navigation mission: loop_approach_m = {p.loop_approach_m!r}: expected a number >= 0"
            )
        if not (math.isfinite(p.time_scale) and 0.0 < p.time_scale <= 1.0):
            raise PolicyError(
                f"navigation mission: time_scale = {p.time_scale!r}: expected a number in (0, 1]"
            )
        for name in (
            "loop_turn_rad",
            "loop_progress_m",
            "loop_recover_s",
            "loop_approach_mps",
            "loop_approach_clear_m",
        ):
            v = getattr(p, name)
            if not (math.isfinite(v) and v > 0):
                raise PolicyError(f"navigation mission: {name} = {v!r}: expected a number > 0")
        if p.max_loop_recoveries < 0:
            raise PolicyError(
                f"navigation mission: max_loop_recoveries = {p.max_loop_recoveries!r}: expected >= 0"
            )

    @property
    def policy(self) -> NavigationPolicy:
        if self.runtime is None:  # set in __post_init__; kept Optional only so a test can inject one
            raise PolicyError("navigation mission has no policy")
        return self.runtime

    @property
    def arrive_radius_m(self) -> float:
        r = self.params.arrive_radius_m
        return self.policy.spec.obs.success_radius_m if r is None else r

    @property
    def start_ne_m(self) -> tuple[float, float] | None:
        """Where the policy took over (for the extra distance ratio)."""
        return self._start_ne_m

    @property
    def step_ns(self) -> int:
        """Time between policy steps: the policy's step_s, over time_scale."""
        return round(self.policy.spec.obs.step_s / self.params.time_scale * NS)

    @property
    def command_attempts(self) -> int:
        return self.params.command_attempts

    def step(self, view: MissionView) -> MissionOutput:
        if self.phase in LAUNCH_PHASES:
            launching = self._launch(view, self.params.altitude_m)
            if launching is not None:
                return launching
            self._start_align(view)
            return MissionOutput(self.phase)
        if self.phase in ("align", "navigate"):
            return self._in_guided_flight(view) or self._fly(view)
        if self.phase == "stopping":
            if not view.armed:
                return self._fail("disarmed in stopping")
            return self._stop(view)
        if self.phase == "landing":
            return self._land(view)
        return MissionOutput(self.phase, done=self.phase == "done", failed=self._failure)

    # ------------------------------------------------------------------ flight
    def _climb(self, view: MissionView) -> float:
        h = view.height_m if view.height_m is not None else self.params.altitude_m
        return height_climb_mps(self.params.height_gain_per_s, self.params.altitude_m, h)

    def _setpoint(self, view: MissionView, vel_ne_mps: tuple[float, float]) -> Setpoint:
        """Fly `vel_ne_mps` at the fixed height, yawed on the model's heading (the rangers look ahead)."""
        return hold_height_setpoint(view.t_ns, vel_ne_mps, self._climb(view), self._heading_rad)

    def _start_align(self, view: MissionView) -> None:
        self._go("align", view.t_ns)
        pos = view.pos_ne_m or (0.0, 0.0)
        # At rest, facing the goal unless told otherwise: training episodes start at rest, any heading.
        h = self.params.initial_heading_rad
        self._heading_rad = (
            math.atan2(self.params.goal_e_m - pos[1], self.params.goal_n_m - pos[0]) if h is None else h
        )
        self._restart_policy()

    def _restart_policy(self) -> None:
        """The policy from rest on the current heading with a fresh state, as an episode starts."""
        self._speed_mps = 0.0
        self._velocity_ne = (0.0, 0.0)
        self._winding_rad = 0.0
        self._closest_m = math.inf
        self.policy.reset()

    def land_here(self, t_ns: int, note: str = "") -> MissionOutput:
        """Hand over to LAND now (a caller that flew the last of the way itself: the swarm navigation
        mission's centring); the "landing" phase then retries LAND until the disarm, as at the goal."""
        return self._start_landing(t_ns, note)

    def _stop(self, view: MissionView) -> MissionOutput:
        """Zero horizontal velocity at the fixed height until the vehicle is slower than STOPPED_MPS."""
        t = view.t_ns
        sp = self._setpoint(view, (0.0, 0.0))
        vel = view.vel_ne_mps
        if vel is not None and math.hypot(*vel) < STOPPED_MPS:
            self._go("done", t)
            return MissionOutput(self.phase, setpoint=sp, done=True)
        return MissionOutput(self.phase, setpoint=sp)

    def _hold(self, view: MissionView, why: str) -> MissionOutput:
        """Safety response: zero horizontal velocity at the fixed height, and say why (once per reason)."""
        t = view.t_ns
        if self._hold_since_ns is None:
            self._hold_since_ns = t
        if why != self.hold_reason:
            log.warning("mission %s: holding position: %s", self.name, why)
            self.hold_reason = why
        if t - self._hold_since_ns > self.params.max_hold_s * NS:
            return self._fail(f"held position for more than {self.params.max_hold_s} s: {why}")
        # The vehicle stops: the model's speed must say so when flying resumes.
        self._speed_mps = 0.0
        self._velocity_ne = (0.0, 0.0)
        sp = self._setpoint(view, (0.0, 0.0))
        return MissionOutput(f"{self.phase} (hold: {why})", setpoint=sp, hold=why)

    def _fly(self, view: MissionView) -> MissionOutput:
        p = self.params
        t = view.t_ns
        pos = view.pos_ne_m
        self._note_rays(view)
        if pos is None or not (math.isfinite(pos[0]) and math.isfinite(pos[1])):
            return self._hold(view, f"no usable position estimate ({pos!r})")
        if self.phase == "align":
            if t - self._phase_t_ns < p.align_s * NS:
                return MissionOutput(self.phase, setpoint=self._setpoint(view, (0.0, 0.0)))
            self._go("navigate", t)
            self._next_policy_ns = t
            self._start_ne_m = pos
            self._last_pos = pos
        if self._last_pos is not None:
            self.path_length_m += math.hypot(pos[0] - self._last_pos[0], pos[1] - self._last_pos[1])
        self._last_pos = pos
        if math.hypot(p.goal_n_m - pos[0], p.goal_e_m - pos[1]) <= self.arrive_radius_m:
            log.info("mission %s: goal reached after %d policy steps", self.name, self.policy_steps)
            if not p.land_at_goal:
                # Finishing at once would leave the autopilot on the last (moving) setpoint until its
                # guided timeout: stop first, then finish.
                self._go("stopping", t)
                return self._stop(view)
            return self._start_landing(t)
        if self._recover_until_ns is not None:
            if t < self._recover_until_ns:
                return self._recovering(view)
            self._recover_until_ns = None
            if self._way_clear(view, pos):
                log.info(
                    "mission %s: loop recovery over, the goal close and clear: flying straight to it",
                    self.name,
                )
                self._approaching = True
                self.loop_approaches += 1
            else:
                log.info("mission %s: loop recovery over, flying the policy again from rest", self.name)
                self._restart_policy()
                self._next_policy_ns = t
        if self._approaching:
            if self._way_clear(view, pos, started=True):
                return self._approach(view, pos)
            log.info(
                "mission %s: the way to the goal is no longer clear: flying the policy again from rest",
                self.name,
            )
            self._approaching = False
            self._restart_policy()
            self._next_policy_ns = t
        if t >= self._next_policy_ns:
            held = self._policy_step(view, pos)
            if held is not None:
                return held
            if self._looping(pos, t):
                self._next_policy_ns = t
                return self._recovering(view)
            self._next_policy_ns += self.step_ns
            if self._next_policy_ns <= t:  # a long gap (a hold): restart the step clock from now
                self._next_policy_ns = t + self.step_ns
        return MissionOutput(self.phase, setpoint=self._setpoint(view, self._led(view)))

    def _led(self, view: MissionView) -> tuple[float, float]:
        """The model's velocity, led by velocity_lead_gain times its difference from the vehicle's."""
        k, (vn, ve) = self.params.velocity_lead_gain, self._velocity_ne
        meas = view.vel_ne_mps
        if k == 0 or meas is None or not (math.isfinite(meas[0]) and math.isfinite(meas[1])):
            return vn, ve
        return vn + k * (vn - meas[0]), ve + k * (ve - meas[1])

    def _looping(self, pos: tuple[float, float], t_ns: int) -> bool:
        """After a policy step: has the heading wound through a loop without progress? Starts a recovery."""
        p = self.params
        if self.loop_recoveries >= p.max_loop_recoveries:
            return False
        d = math.hypot(p.goal_n_m - pos[0], p.goal_e_m - pos[1])
        if d < self._closest_m - p.loop_progress_m:
            self._closest_m, self._winding_rad = d, 0.0
            return False
        if abs(self._winding_rad) <= p.loop_turn_rad:
            return False
        self.loop_recoveries += 1
        self._recover_why = (
            f"loop {self.loop_recoveries} of at most {p.max_loop_recoveries}: heading wound "
            f"{math.degrees(self._winding_rad):.0f} deg, {d:.1f} m from the goal "
            f"(closest {self._closest_m:.1f} m)"
        )
        log.warning(
            "mission %s: %s; stopping, facing the goal, restarting the policy", self.name, self._recover_why
        )
        self._recover_until_ns = t_ns + round(p.loop_recover_s * NS)
        self._heading_rad = math.atan2(p.goal_e_m - pos[1], p.goal_n_m - pos[0])
        self._speed_mps = 0.0
        self._velocity_ne = (0.0, 0.0)
        return True

    def _way_clear(self, view: MissionView, pos: tuple[float, float], *, started: bool = False) -> bool:
        """Is the goal within loop_approach_m and the way to it clear? Every ranger within 45 deg of the
        goal's bearing (from the vehicle's yaw; at least three of them) has a reading no older than
        scan_max_age_s, and none puts an obstacle within c of the straight segment from the vehicle to c
        past the goal: c = loop_approach_clear_m to start, half of it to go on (a hysteresis: the yaw
        turning onto the goal sweeps the rangers over a pole beside the way)."""
        p = self.params
        c = p.loop_approach_clear_m * (0.5 if started else 1.0)
        d = math.hypot(p.goal_n_m - pos[0], p.goal_e_m - pos[1])
        if d > p.loop_approach_m:
            return False
        att = view.attitude
        yaw = att.euler_rad[2] if att is not None else self._heading_rad
        bearing = math.atan2(p.goal_e_m - pos[1], p.goal_n_m - pos[0])
        limit_ns = p.scan_max_age_s * NS
        seen = 0
        for i, off in enumerate(RAY_OFFSETS_RAD):
            off_path = math.remainder(yaw + off - bearing, 2.0 * math.pi)
            if abs(off_path) > 2.0 * RAY_STEP_RAD + 1e-9:
                continue
            r = self._ray_m[i]
            if r is None or view.t_ns - self._ray_t_ns[i] > limit_ns:
                return False
            if r * math.cos(off_path) < d + c and r * abs(math.sin(off_path)) < c:
                return False
            seen += 1
        return seen >= 3

    def _approach(self, view: MissionView, pos: tuple[float, float]) -> MissionOutput:
        """The straight approach after a loop: toward the goal at loop_approach_mps, yawed on it."""
        p = self.params
        dn, de = p.goal_n_m - pos[0], p.goal_e_m - pos[1]
        d = math.hypot(dn, de)
        self._heading_rad = math.atan2(de, dn)
        v = p.loop_approach_mps / d if d > 0 else 0.0
        sp = self._setpoint(view, (v * dn, v * de))
        return MissionOutput(f"{self.phase} (recover: approach)", setpoint=sp)

    def _recovering(self, view: MissionView) -> MissionOutput:
        """Loop recovery: zero horizontal velocity at the fixed height, yawed to the goal."""
        sp = self._setpoint(view, (0.0, 0.0))
        return MissionOutput(f"{self.phase} (recover: loop)", setpoint=sp)

    def _note_rays(self, view: MissionView) -> None:
        """Keep each ranger's last valid reading and its time, from every new scan."""
        scan = view.obstacle_scan
        if scan is None or scan.t_ns == self._ray_scan_t_ns:
            return
        self._ray_scan_t_ns = scan.t_ns
        try:
            rays = scan_rays(scan)
        except PolicyError:
            return  # a bad scan: the policy step holds on it and names it
        for i, d in enumerate(rays):
            if d is not None:
                self._ray_m[i], self._ray_t_ns[i] = d, scan.t_ns

    def _bridged(self, rays: tuple[float | None, ...], t_ns: int) -> tuple[float, ...]:
        """The rays with each lost reading replaced by that ranger's last valid one, if young enough;
        ObservationError naming the rangers that cannot be bridged."""
        limit_ns = self.params.ranger_bridge_s * NS
        out: list[float] = []
        missing: list[int] = []
        bridged = 0
        for i, d in enumerate(rays):
            last = self._ray_m[i]
            if d is not None:
                out.append(d)
            elif last is not None and t_ns - self._ray_t_ns[i] <= limit_ns:
                out.append(last)
                bridged += 1
            else:
                missing.append(i)
                out.append(0.0)
        if missing:
            raise missing_rays_error(missing)
        if bridged:
            log.debug("mission %s: %d ranger dropouts bridged with their last readings", self.name, bridged)
        self.bridged_readings += bridged
        return tuple(out)

    def _policy_step(self, view: MissionView, pos: tuple[float, float]) -> MissionOutput | None:
        """Run the policy once; on bad input return the hold output, else None with the new command set."""
        scan = view.obstacle_scan
        if scan is None:
            return self._hold(view, "no OBSTACLE_DISTANCE scan received")
        age_s = (view.t_ns - scan.t_ns) / NS
        if age_s > self.params.scan_max_age_s:
            return self._hold(
                view, f"OBSTACLE_DISTANCE is {age_s:.2f} s old (limit {self.params.scan_max_age_s} s)"
            )
        spec = self.policy.spec.obs
        try:
            ranges = clip_ranges(self._bridged(scan_rays(scan), view.t_ns), spec)
            obs = NavObservation(
                ranges, self._speed_mps, self._heading_rad, pos, (self.params.goal_n_m, self.params.goal_e_m)
            )
            action = self.policy.step_array(observation_to_array(obs, spec, where=self.policy.source))
        except PolicyError as exc:  # ObservationError (bad input) or PolicyOutputError (non-finite action)
            return self._hold(view, str(exc))
        if self._hold_since_ns is not None:
            log.info("mission %s: input good again, flying (held for: %s)", self.name, self.hold_reason)
        self._hold_since_ns = None
        self.hold_reason = ""
        w, v, _ = kinematic_step(
            np.array([self._heading_rad]),
            np.array([self._speed_mps]),
            np.array([pos]),
            action[None, :],
            spec,
        )
        turned = (float(w[0]) - self._heading_rad + math.pi) % (2.0 * math.pi) - math.pi
        self._winding_rad += turned
        self._heading_rad, self._speed_mps = float(w[0]), float(v[0])
        flown = self._speed_mps * self.params.time_scale
        self._velocity_ne = (flown * math.cos(self._heading_rad), flown * math.sin(self._heading_rad))
        self.policy_steps += 1
        return None
