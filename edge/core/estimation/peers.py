"""Peer tracks (distance fusion): where every other vehicle of the swarm is, from its broadcasts, the UWB
ranges to it and the camera's `uav` detections; one constant-velocity Kalman filter per peer (filterpy's
arithmetic, bit-identical, as `edge.core.estimation.kalman.LinearKalman`; all tracks predicted at once).

Frame and state. A track lives in this vehicle's local NED frame, which is the swarm's shared frame (every
vehicle's origin is the arena's point 1): x = [n, e, d, vn, ve, vd, b, on, oe, od], metres and m/s, b
the constant bias of the UWB range between the two radios (antenna-delay calibration residual), o the
broadcast offset, with its 10x10 P. All tracks are kept at one state time T, the newest input's or tick's.

The broadcast offset (`broadcast_error_tau_s` > 0; 0, the default, keeps the white model). A peer
broadcasts its own fused estimate, whose error wanders slowly (the GPS bias, the filter's lag: a
correlation time of seconds), and this vehicle measures from its own fused estimate, whose error wanders
likewise. What the separation filter and the joint state need is the relative position, so the track's
position is kept relative to the own estimate (p = the peer's true position plus the own estimate's
error), and a broadcast reads p + o with o = e_peer - e_own: a first-order Gauss-Markov process of
correlation time tau and stationary covariance C = the peer's reported position covariance (floored) + the
own one, refreshed at every broadcast; only `broadcast_white_sigma_m` of a broadcast is white. Treated as
white (tau 0, the former model), 10 Hz of broadcasts average that error down in P and a range, 0.1 m a
measurement, is all but ignored, though it alone measures the relative distance itself: the fused tracks
were 1.07x better than broadcast-only. With the offset a state, a range corrects the offset along its line
of sight, and as the geometry turns the whole horizontal offset. The own position's covariance is then in
C and not added to a range's or a detection's R. Measured: in the kinematic crossing of
tests/edge/core/swarm_sim.py (estimate errors Gauss-Markov, 10 s) it helps (30 s, seed 1, fused
broadcasts: 0.059 m against 0.065 m white, 0.047 m against 0.064 m in an open world); on the bench (hil
bench run peer_localization) it does harm (run 1: fused 0.19 m against 0.15 m white, broadcast-only 0.35
against 0.15 m): there the fused estimates err by 0.1-0.4 m while the vehicles accelerate (a lag of the
estimate, not a slow wander) and report a sigma of about 0.03 m, so C is too small and the track, no
longer pinned to the broadcast position, dead-reckons on the broadcast velocity. Measured again once
the estimates were stamped with their sample times and their covariance honest (own position NEES 2.2):
tau 5 s gives fused 0.100 m against 0.069 m white, broadcast-only 0.150 against 0.071 m (4 runs, seed
19). Hence off by default.

Correlated broadcasts without the offset state (`broadcast_error_correlation_s` c > 0, with tau 0): a
broadcast's error is its sender's estimate error, which stays the same error for a while, so the
broadcasts of c seconds carry about one broadcast's information; each broadcast's position covariance is
multiplied by c / (the time since the previous one), at least 1. Taken as independent (c = 0, the
default), ten broadcasts a second shrink the track's covariance below the error they share: on the bench
(hil bench run peer_localization, run 1, link up) the tracks erred 0.046 m while reporting sigma 0.031 m,
the broadcasts' own 0.047 m (NEES 5.4 in 2-D; the estimates' error autocorrelation 0.42-0.54 at 1 s). With
c = 1 s the ranges, which measure the relative distance itself, get their weight along the line of
sight. Measured, the same four runs of that scenario (seed 19) with c = 0 and 1 s, against the same
broadcast-only tracker (c = 0): fused error 0.0599 / 0.0823 / 0.0640 / 0.0547 m against 0.0588 / 0.0712 /
0.0602 / 0.0559 m (along the line of sight 0.038 / 0.054 / 0.045 / 0.030 against 0.035 / 0.042 / 0.038 /
0.028 m); the fused error beyond 2 of its sigmas in 2.2 / 13.6 / 3.9 / 1.0 % of the samples against
0.2 / 0.7 / 0.1 / 0.0 %. Where the estimate's error
wanders slowly instead (the kinematic crossing of tests/edge/core/swarm_sim.py: a 10 s Gauss-Markov
error, seeds 1-4), c = 1 s makes the tracks err more (0.062-0.072 -> 0.076-0.094 m): the broadcasts,
less believed, no longer pin a manoeuvring peer. Which holds depends on how the vehicles' estimates err,
so it is off by default; a daemon's config sets it in [estimation.peers], a bench scenario in [core.peers]
(peer_localization does).
Ranges from a radio that reports low quality (`range_min_quality`; its first-path power test) are refused
before the gate.

    predict:    x = F x, P = F P F' + Q     F = [[I, dt I, 0, 0], [0, I, 0, 0], [0, 0, 1, 0],
                                                 [0, 0, 0, a I]], a = exp(-dt / tau), a continuous
                                            white acceleration of spectral density sigma_a^2 per axis,
                                            a slow random walk of b, (1 - a^2) C for o

    Q (pos, vel; per axis) = sigma_a^2 [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]]

  The same growth whatever the step: the tracker predicts at every tick and every input, 50 to 200
  times a second. The piecewise-constant acceleration it had before, sigma_a^2 [[dt^4/4, dt^3/2],
  [dt^3/2, dt^2]] a step, let a peer's velocity wander by sigma_a sqrt(dt) per sqrt(s), 7 to 14 times less
  than sigma_a at those rates and less with every peer more: the tracks lagged a manoeuvring peer by
  0.2-1.4 m (0.15-0.3 s of its motion) and refused its broadcasts (the bench's swarm_fault_peer_loss,
  run 1: 115 refused and 28 restarts in 24 s of flight; with this model and the default sigma_a, 10
  refused and no restart; peer_localization_link_loss run 1: the cut pairs' fused error during the 10 s
  outage 0.25 -> 0.18 m, the whole run's 0.105 -> 0.088 m). A peer silent for `rejoin_after_s` (no
  broadcast: the link lost, or its daemon gone and its autopilot braking or landing it on its own) is
  predicted with `silent_accel_sigma_mps2`.

An input measured at t < T (a broadcast's latency, a range read before the tick) is fused at T by
compensating its delay with the track's own velocity, tau = t - T <= 0.

Broadcast (the peer's own state at its stamp t, already on this daemon's clock), predicted to T:

    z = [p + v (T - t) + o, v]    R = F6(T - t) blockdiag(Pp, Pv) F6(T - t)' + Q6(T - t)

  (Pp, Pv the covariances it reported, floored, Pp the white part alone with the offset modelled; Q6 the
  acceleration it may have had since its stamp). A
  broadcast outside `broadcast_gate_sigma` is refused; `reset_after_rejections` in a row restart the
  track from the broadcast (the broadcast is the peer itself, so it wins a lasting disagreement; the
  learned bias is kept), and so does the first one after `rejoin_after_s` without any. Only a broadcast
  starts a track: it alone says which peer is where.

UWB range r measured at t, with this vehicle's fused position q and its covariance Po handed in
(`OwnPose`, moved to t with the own velocity):

    h(x) = |p + v tau - q(t)| + b    H = [u', tau u', 1, 0]    u = (p + v tau - q) / |.|
    R = sigma_r^2 (+ u' Po u without the offset: the own position's error along the line)
        + tr(P_perp^2) / (2 |.|^2)      P_perp = (I - u u') P_p (I - u u'), P_p the covariance of p + v tau

  The last term is the second-order one of h (its Hessian is (I - u u') / |.|): a peer unsure across
  the line lies on an arc of the range's radius, not on the straight line a first-order update assumes.
  Nothing while broadcasts pin the track (cm across); after a link loss the track is metres unsure
  across, and without the term ranges shrank its covariance along a line that was itself wrong: in the
  10 s link loss of tests/edge/core/swarm_sim.py (seeds 1-4) the error outgrew the separation filter's
  2 sigma at 13-16 % of the ticks (3 sigma at 5-8 %, NEES 82-114), against 0-2.5 % (0-0.1 %, NEES 1-4)
  with it, and the tracks erred 1.06-1.23 m against 1.38-2.41 m (coasting 2.85-3.05 m).

  a nonlinear (EKF) update linearised at the prediction, done by filterpy's linear update with the
  equivalent measurement z' = r - h(x) + H x (so y = r - h(x)). Non-line-of-sight makes a range long,
  never short: y above `nlos_gate_sigma` sqrt(S) is refused as NLOS, y below -`range_gate_sigma` sqrt(S)
  as an outlier (both counted as GATE); NLOS excesses under about 3 sigma (0.3-0.35 m) pass, which is what
  a one-sided gate on a 0.1 m range costs. While the peer is silent, `range_reset_after_rejections`
  refused in a row mean the track is wrong, not the ranges: its position is opened along the line (P +=
  y^2 u u') and the range taken (REANCHORED). b is learned where broadcasts pin the distance, slowly: the
  broadcasts' own error along the line is as large as b (a few cm), so it takes minutes.

  A range constrains a track only along the line of sight. A peer heard by range alone (its broadcasts
  lost) keeps its track: its distance stays right, its uncertainty across the line grows with the predict
  until the line of sight turns, a broadcast or a detection comes. Variances are bounded (speed by
  `max_speed_mps`, position by `max_pos_sigma_m`, bias by its prior) so a long spell cannot blow P up.

Vision: a `uav` detection (bearing b and elevation e in the body frame FRD, range rho from the box size)
is turned into a position with the own attitude and position at its capture time t:

    ray = R_nb(roll, pitch, yaw) [cos e cos b, cos e sin b, -sin e]'     z = q(t) + rho ray
    H = [I3, tau I3, 0]    R = sigma_rho^2 ray ray' + (rho sigma_angle)^2 (I - ray ray') + Po

  Without a size-based range (a cut box) rho is the distance to the track nearest the ray and sigma_rho
  `vision_no_range_sigma_m`: the detection then says only where the peer is across the ray (so does every
  detection with `vision_size_range` off). The camera is
  taken to sit at the body origin. A detection has no identity: it is associated to a track, never starts
  one. Association, per frame: the squared Mahalanobis distance y' S^-1 y of every detection to every
  track, pairs beyond `vision_gate_sigma` forbidden, then the assignment of least total cost y' S^-1 y +
  ln det S, the negative log-likelihood (scipy's `linear_sum_assignment`, so two detections never take one
  track; the distance alone favours the least certain track, which then takes a detection of a peer
  well known elsewhere); a detection no track takes is GATE.

Ageing: tracks that get nothing are only predicted, so their covariance grows (sigma_a^2 t^3 / 3 per axis);
a track with no accepted input for `drop_after_s` is dropped (and counted).

Every input returns a `Verdict` and is counted per source; nothing raises on bad data: NaN or infinite
values, negative or over-long ranges, broadcasts stamped after their arrival, unknown peers (not in the
roster, or this vehicle) and stamps not newer than the same peer's previous one of that source (or older
than T by more than `max_lag_s`) are dropped and counted.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment

from edge.core.estimation.common import (
    NS_PER_S,
    EstimationError,
    Verdict,
    is_finite,
    rotation_ned_from_body,
    validate_params,
)
from edge.core.estimation.kalman import KeptMatrices, LinearKalman, predict_stacked
from edge.core.types import Cov3, PeerRange, PeerState, TargetObservation, Vec3, VisionFrame

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]

_I3 = np.eye(3)
_AXES = np.arange(3)
_I6 = np.eye(6)
IB = 6  # the state index of the range bias
IO = slice(7, 10)  # the state indices of the broadcast's offset (its correlated position error)
DIM_X = 10
# A broadcast measures position plus its offset, and velocity.
_H_STATE = np.eye(6, DIM_X)
_H_STATE[0:3, IO] = np.eye(3)
# A pair forbidden by the vision gate costs this in the assignment (finite: linear_sum_assignment needs
# a feasible matrix; such a pair is discarded after).
_FORBIDDEN = 1e12


class PeerSource(enum.Enum):
    """What a peer-track input was (the key of the tracker's counters)."""

    CLOCK = "clock"  # predict_to: the core's tick
    BROADCAST = "broadcast"  # a PeerState from the peer link
    RANGE = "range"  # a UWB range
    VISION = "vision"  # a camera detection of class uav
    DROP = "drop"  # a track dropped for age (counted as ACCEPTED: the drop happened)


@dataclass(frozen=True, slots=True)
class PeerTrackerParams:
    """Every number of the peer tracker, with units in the names."""

    accel_sigma_mps2: float = 0.5
    """A peer's manoeuvres: its continuous white acceleration per axis, the square root of the spectral
    density (m/s^2 per sqrt(Hz)): the velocity's variance grows by its square every second. Measured on
    the bench's swarm_fault_peer_loss (run 1, 30 % of the broadcasts lost): 0.3 refuses 89 broadcasts and
    restarts 20 tracks, 0.5 refuses 10 and restarts none, 1.0 refuses none; in the kinematic 10 s link
    loss of tests/edge/core/swarm_sim.py (seeds 1-3) ranges and detections hold the tracks at 1.9 m with
    0.5 and let them go further off than coasting with 1.0 (4.6 against 2.9 m): a loose velocity is pushed
    about by ranges, which measure along the line of sight only, and by their NLOS excess."""
    silent_accel_sigma_mps2: float = 0.5
    """The same for a peer that has not broadcast for `rejoin_after_s`: it may be braking or landing on
    its own (a daemon gone, its autopilot's failsafe) and no longer says so. Not larger by default, for the
    reason above (1.0: 2.6 m against 1.9 m over that link loss); the separation filter keeps a silent peer
    further off by itself (`stale_margin_m`, `lost_coast_s`)."""
    broadcast_pos_sigma_floor_m: float = 0.02
    """Smallest position sigma believed of a broadcast, per axis (a peer reporting 0 is not exact)."""
    broadcast_vel_sigma_floor_mps: float = 0.02
    """Smallest velocity sigma believed of a broadcast, per axis."""
    broadcast_error_tau_s: float = 0.0
    """Correlation time of a broadcast's position error (the peer's fused estimate wanders slowly, and so
    does this vehicle's own): the error is then a state of the track, the broadcast offset, and not
    averaged away as white noise; ranges and detections, which measure the relative position itself,
    correct it. 0: the broadcast's error is taken as white (each broadcast independent)."""
    broadcast_error_correlation_s: float = 0.0
    """Without the offset modelled (tau 0): how long a broadcast's position error stays the same error. The
    broadcasts of that time then count as one: each one's position covariance is multiplied by this over
    the time since the previous one (at least 1). 0: each broadcast independent."""
    broadcast_white_sigma_m: float = 0.01
    """With the offset modelled: the white part of a broadcast's position error per axis (what is not
    in the offset: rounding, the peer's estimate between its own updates)."""
    broadcast_gate_sigma: float = 6.0
    """A broadcast whose position innovation exceeds this (Mahalanobis, 3 dof) is refused..."""
    reset_after_rejections: int = 5
    """...and after this many in a row the track restarts from the next one (0.5 s at 10 Hz)..."""
    rejoin_after_s: float = 1.0
    """...or at once when the previous broadcast is older than this (the link was lost, the track coasted
    on ranges and detections, and the peer's own word is the better one)."""
    unhealthy_sigma_scale: float = 10.0
    """A broadcast whose sender says its own estimate is unhealthy is believed this many times less
    (sigma; it still keeps the track alive)."""
    max_future_s: float = 0.1
    """A broadcast stamped later than its own arrival by more than this has a wrong clock: refused."""
    range_sigma_m: float = 0.10
    """White noise of one range (a calibrated DW1000 pair in the open)."""
    range_bias_sigma_m: float = 0.05
    """Prior sigma of the pair's constant range bias (antenna-delay calibration residual), a state of
    each track, learned where the broadcasts pin the distance; also its variance's bound."""
    range_bias_walk_m_per_sqrt_s: float = 0.001
    """Random walk of that bias (temperature)."""
    max_range_m: float = 60.0
    """A longer range is not a measurement (the radio's reach)."""
    range_min_quality: float = 0.0
    """A range whose radio quality (1..100) is below this is refused as non-line-of-sight before the gate
    (the radio's first-path power test; 0 unknown always passes it). 0: quality not used."""
    nlos_gate_sigma: float = 3.0
    """A range longer than predicted by more than this many sigma is refused as non-line-of-sight."""
    range_gate_sigma: float = 5.0
    """A range shorter than predicted by more than this many sigma is refused as an outlier."""
    range_reset_after_rejections: int = 10
    """While the peer is silent (no broadcast for `rejoin_after_s`), this many ranges refused in a row move
    the track to them: it is the track that is wrong (1 s of ranges at 10 Hz a pair)."""
    vision_class: str = "uav"
    """The detector class of a peer."""
    vision_min_confidence: float = 0.5
    """Weaker detections are not used."""
    vision_angle_sigma_rad: float = 0.02
    """Error of the ray through a box centre (a few pixels of a 320 px, 90-120 degree camera)."""
    vision_range_sigma_floor_m: float = 0.1
    """Smallest sigma believed of a size-based range."""
    vision_no_range_sigma_m: float = 100.0
    """Along-ray sigma of a detection whose box gives no range (bearing only)."""
    vision_size_range: bool = True
    """Whether a detection's size-based range is used; False: every detection is bearing and elevation
    only (where the box size misjudges the distance and the UWB ranges measure it)."""
    vision_gate_sigma: float = 4.0
    """A detection further than this (Mahalanobis, 3 dof) from a track cannot be associated to it."""
    max_attitude_age_s: float = 0.2
    """The attitude used for a detection must be this close to its capture time."""
    max_speed_mps: float = 30.0
    """A broadcast velocity faster than this is refused; the velocity variance is bounded by its square."""
    max_pos_sigma_m: float = 100.0
    """The position variance of a track is bounded by its square (a long range-only or silent spell)."""
    max_abs_pos_m: float = 1e5
    """A position (broadcast, own) further than this from the origin is not one of this swarm's."""
    max_lag_s: float = 0.5
    """An input measured more than this before the state time is refused."""
    drop_after_s: float = 5.0
    """A track with no accepted input for this long is dropped."""

    def __post_init__(self) -> None:
        if not self.vision_class:
            raise EstimationError("PeerTrackerParams.vision_class must be a class name, got ''")
        validate_params(
            self,
            non_negative=frozenset(
                {"broadcast_error_tau_s", "broadcast_error_correlation_s", "range_min_quality"}
            ),
            skip=frozenset({"vision_class"}),
        )
        if not self.vision_min_confidence < 1.0:
            raise EstimationError(
                f"PeerTrackerParams.vision_min_confidence must be < 1, got {self.vision_min_confidence!r}"
            )


@dataclass(frozen=True, slots=True)
class OwnPose:
    """This vehicle's fused state at `t_ns` in the shared NED frame, what ranges and detections are
    measured from. `euler_rad` is the attitude at `attitude_t_ns` (None: no attitude; vision unusable)."""

    t_ns: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    pos_cov_m2: Cov3
    euler_rad: Vec3 | None = None
    attitude_t_ns: int | None = None


@dataclass(frozen=True, slots=True)
class PeerTrack:
    """One peer's estimated state at `t_ns` (the tracker's state time) and where it came from."""

    peer_id: int
    t_ns: int
    pos_ned_m: Vec3
    vel_ned_mps: Vec3
    pos_cov_m2: Cov3
    vel_cov_m2s2: Cov3
    last_update_t_ns: int
    """When an input was last accepted into it (measurement time)."""
    last_broadcast_t_ns: int | None
    last_range_t_ns: int | None
    last_vision_t_ns: int | None
    range_bias_m: float
    """The learned bias of the UWB range to this peer."""

    @property
    def age_s(self) -> float:
        """Seconds since the last accepted input, at the track's time."""
        return (self.t_ns - self.last_update_t_ns) / NS_PER_S

    @property
    def pos_sigma_m(self) -> float:
        """sqrt(trace of the position covariance): the radius of its uncertainty, metres."""
        c = self.pos_cov_m2
        return math.sqrt(max(c[0][0] + c[1][1] + c[2][2], 0.0))


def _cov3(m: FloatArray) -> Cov3:
    a, b, c = m.tolist()
    return (tuple(a), tuple(b), tuple(c))


def _finite_cov(c: Cov3) -> bool:
    return len(c) == 3 and all(len(row) == 3 and is_finite(*row) for row in c)


def _bounded_cov(c: Cov3, sigma_max: float) -> bool:
    """Variances >= 0 and at most sigma_max^2, covariances no larger than the variances allow."""
    var = [c[i][i] for i in range(3)]
    if not all(0.0 <= v <= sigma_max * sigma_max for v in var):
        return False
    return all(abs(c[i][j]) <= math.sqrt(var[i] * var[j]) * (1 + 1e-9) for i in range(3) for j in range(3))


class _Track:
    """One peer's filter and bookkeeping (internal: `PeerTrack` is what leaves the tracker)."""

    def __init__(self, peer_id: int, x: FloatArray, P: FloatArray, t_ns: int) -> None:
        self.peer_id = peer_id
        self.kf = LinearKalman(x, P)
        self.last_update_t_ns = t_ns
        self.last_t_ns: dict[PeerSource, int] = {}
        self.rejections = 0  # broadcasts refused in a row
        self.range_rejections = 0
        # The stationary covariance of the broadcast offset (the peer's reported position covariance plus
        # this vehicle's own, from the last broadcast); zero when the offset is not modelled.
        self.offset_cov = np.zeros((3, 3))


class PeerTracker:
    """The tracks of every peer in the roster; feed it peer inputs and `predict_to` every tick."""

    def __init__(self, params: PeerTrackerParams, own_id: int, roster: Iterable[int]) -> None:
        self.p = params
        self.own_id = own_id
        self.roster = frozenset(roster) - {own_id}
        self._tracks: dict[int, _Track] = {}
        self._t_ns: int | None = None
        self._last_frame_t_ns: int | None = None
        self._counts: dict[tuple[PeerSource, Verdict], int] = {}
        self.dropped = 0
        self._var_caps = (
            np.array(
                [params.max_pos_sigma_m] * 3
                + [params.max_speed_mps] * 3
                + [params.range_bias_sigma_m]
                + [params.max_pos_sigma_m] * 3
            )
            ** 2
        )
        self._q_pairs = KeptMatrices(self._build_process_noise_pair)
        # The state's transition of a step of dt (DIM_X square, the offset's decay in it), kept read-only as
        # its Q is: the ticks repeat a few dts. A broadcast's delay does not repeat (every peer's clock
        # is put on this one's), so its matrices are built each time, outside these stores.
        self._advance_f = KeptMatrices(self._build_advance_transition)
        # A broadcast's covariance floors, the same matrices at every broadcast.
        self._pos_floor = _I3 * params.broadcast_pos_sigma_floor_m**2
        self._vel_floor = _I3 * params.broadcast_vel_sigma_floor_mps**2
        self._pos_floor.flags.writeable = self._vel_floor.flags.writeable = False
        self._own_checked: tuple[OwnPose, bool] | None = None

    # ------------------------------------------------------------------------------------------ inputs
    def predict_to(self, t_ns: int) -> Verdict:
        """Advance every track to `t_ns` (the core's tick) and drop the ones too long without an input."""
        if self._t_ns is not None and t_ns < self._t_ns:
            return self._add(PeerSource.CLOCK, Verdict.OUT_OF_ORDER)
        self._advance(t_ns)
        limit = round(self.p.drop_after_s * NS_PER_S)
        for pid in [pid for pid, tr in self._tracks.items() if t_ns - tr.last_update_t_ns > limit]:
            del self._tracks[pid]
            self.dropped += 1
            self._add(PeerSource.DROP, Verdict.ACCEPTED)
            log.warning("peers: track of vehicle %d dropped: nothing for %.1f s", pid, self.p.drop_after_s)
        return self._add(PeerSource.CLOCK, Verdict.ACCEPTED)

    def update_state(self, msg: PeerState, own: OwnPose | None = None) -> Verdict:
        """Fuse a peer's broadcast (starting its track if it has none); `own` is this vehicle's fused state
        (its covariance is part of the broadcast offset's, see the module docstring)."""
        src = PeerSource.BROADCAST
        p = self.p
        if msg.vehicle_id not in self.roster:
            return self._add(src, Verdict.UNKNOWN_PEER)
        if not (
            is_finite(*msg.pos_ned_m, *msg.vel_ned_mps)
            and max(abs(c) for c in msg.pos_ned_m) <= p.max_abs_pos_m
            and _finite_cov(msg.pos_cov_m2)
            and _bounded_cov(msg.pos_cov_m2, p.max_pos_sigma_m)
            and _bounded_cov(msg.vel_cov_m2s2, p.max_speed_mps)
            and _finite_cov(msg.vel_cov_m2s2)
            and math.hypot(*msg.vel_ned_mps) <= p.max_speed_mps
        ):
            return self._add(src, Verdict.INVALID)
        if msg.t_ns > msg.received_t_ns + p.max_future_s * NS_PER_S:
            return self._add(src, Verdict.INVALID)
        track = self._tracks.get(msg.vehicle_id)
        if not self._admit(track, src, msg.t_ns):
            return self._add(src, Verdict.OUT_OF_ORDER)
        self._advance(msg.t_ns)
        T = self._state_t()
        tau = (msg.t_ns - T) / NS_PER_S  # <= 0
        pos, vel = np.array(msg.pos_ned_m), np.array(msg.vel_ned_mps)
        Pp = _sym(msg.pos_cov_m2) + self._pos_floor
        Pv = _sym(msg.vel_cov_m2s2) + self._vel_floor
        offset_cov = np.zeros((3, 3))
        if p.broadcast_error_tau_s > 0:
            # The reported error (and the own one, the frame the track is kept in) is the offset state's;
            # the measurement keeps only the white part.
            offset_cov = Pp + (_sym(own.pos_cov_m2) if own is not None and self._own_ok(own) else 0.0)
            Pp = _I3 * p.broadcast_white_sigma_m**2
        elif p.broadcast_error_correlation_s > 0 and track is not None:
            last_b = track.last_t_ns.get(src)
            if last_b is not None and msg.t_ns > last_b:
                Pp = Pp * max(1.0, p.broadcast_error_correlation_s * NS_PER_S / (msg.t_ns - last_b))
        if not msg.healthy:
            offset_cov = offset_cov * p.unhealthy_sigma_scale**2
        # z = [p + v (T - t), v]: the broadcast predicted to the state time, with what that adds to R.
        z = np.concatenate([pos - vel * tau, vel]).reshape(6, 1)
        F = self._transition(-tau)
        R = F @ _block(Pp, Pv) @ F.T + _cwna6(p.accel_sigma_mps2, abs(tau))
        if not msg.healthy:
            R = R * p.unhealthy_sigma_scale**2
        if track is None:
            self._start(msg.vehicle_id, z, R, msg.t_ns, offset_cov)
            return self._add(src, Verdict.INITIALISED)
        kf = track.kf
        track.offset_cov = offset_cov
        # y = z - H x ; S = H P H' + R with H = [I6, 0]; gated on the position part alone (a manoeuvring
        # peer's velocity jumps by more than a constant-velocity prediction allows, its position does not)
        y = z - _H_STATE @ kf.x
        S = _H_STATE @ kf.P @ _H_STATE.T + R
        d2 = float((y[0:3].T @ np.linalg.solve(S[0:3, 0:3], y[0:3]))[0, 0])
        if d2 > p.broadcast_gate_sigma**2:
            track.rejections += 1
            last = track.last_t_ns.get(src)
            rejoin = last is None or msg.t_ns - last > p.rejoin_after_s * NS_PER_S
            if track.rejections < p.reset_after_rejections and not rejoin:
                return self._add(src, Verdict.GATE)
            log.warning(
                "peers: vehicle %d: track restarted from its broadcast (%s)",
                msg.vehicle_id,
                "first after a gap" if rejoin else f"{track.rejections} refused in a row",
            )
            self._start(msg.vehicle_id, z, R, msg.t_ns, offset_cov)
            return self._add(src, Verdict.REANCHORED)
        track.rejections = 0
        # filterpy, Joseph form: K = P H' S^-1 ; x = x + K y ; P = (I - K H) P (I - K H)' + K R K'
        kf.update(z, R=R, H=_H_STATE)
        self._accepted(track, src, msg.t_ns)
        return self._add(src, Verdict.ACCEPTED)

    def update_range(self, r: PeerRange, own: OwnPose | None) -> Verdict:
        """Fuse a UWB range to a peer, measured from the own fused position `own`."""
        src = PeerSource.RANGE
        p = self.p
        if r.peer_id not in self.roster:
            return self._add(src, Verdict.UNKNOWN_PEER)
        if not math.isfinite(r.range_m) or r.range_m < 0.0:
            return self._add(src, Verdict.INVALID)
        if r.range_m > p.max_range_m:
            return self._add(src, Verdict.OUT_OF_RANGE)
        if 0 < r.quality < p.range_min_quality:
            return self._add(src, Verdict.GATE)
        track = self._tracks.get(r.peer_id)
        if track is None or own is None or not self._own_ok(own):
            return self._add(src, Verdict.NOT_INITIALISED)
        if not self._admit(track, src, r.t_ns):
            return self._add(src, Verdict.OUT_OF_ORDER)
        self._advance(r.t_ns)
        tau = (r.t_ns - self._state_t()) / NS_PER_S
        kf = track.kf
        q = np.array(own.pos_ned_m) + np.array(own.vel_ned_mps) * ((r.t_ns - own.t_ns) / NS_PER_S)
        # The peer at the range's time, from the track: p + v tau.
        delta = kf.x[0:3, 0] + kf.x[3:6, 0] * tau - q
        h = float(np.linalg.norm(delta))
        if h < 1e-3:
            return self._add(src, Verdict.NOT_INITIALISED)  # on top of us: no direction to linearise on
        u = delta / h
        H = np.concatenate([u, tau * u, [1.0], [0.0, 0.0, 0.0]]).reshape(1, DIM_X)
        # R = sigma_r^2 + u' Po u: the own position error along the line reads as range error (unless the
        # broadcast offset carries it: the track is then kept relative to the own estimate)
        own_var = 0.0 if p.broadcast_error_tau_s > 0 else float(u @ _sym(own.pos_cov_m2) @ u)
        # The second-order terms of h (its Hessian (I - u u') / h): the range to a peer whose position is
        # uncertain across the line is longer on average by tr(P_perp) / 2h, and spread by tr(P_perp^2) /
        # 2h^2 more than the first order says. Negligible while broadcasts pin the track (a few cm across);
        # metres across after a link loss, where the first-order update would shrink P along a line that is
        # itself uncertain and leave the track far more sure than it is.
        across = np.eye(3) - np.outer(u, u)
        p_at = kf.P[0:3, 0:3] + tau * (kf.P[0:3, 3:6] + kf.P[3:6, 0:3]) + tau * tau * kf.P[3:6, 3:6]
        p_perp = across @ p_at @ across
        R = np.array([[p.range_sigma_m**2 + own_var + 0.5 * float(np.sum(p_perp * p_perp)) / (h * h)]])
        y = r.range_m - h - float(kf.x[IB, 0])
        # S = H P H' + R
        S = float((H @ kf.P @ H.T + R)[0, 0])
        verdict = Verdict.ACCEPTED
        if y > p.nlos_gate_sigma * math.sqrt(S) or y < -p.range_gate_sigma * math.sqrt(S):
            track.range_rejections += 1
            if track.range_rejections < p.range_reset_after_rejections or not self._silent(track, r.t_ns):
                return self._add(src, Verdict.GATE)
            # No broadcast for a while and the ranges keep disagreeing: the track is what is wrong (the
            # peer braked, turned, landed). Open its position along the line so the range sets it.
            log.warning(
                "peers: vehicle %d: %d ranges refused in a row, track moved to them",
                r.peer_id,
                track.range_rejections,
            )
            kf.P[0:3, 0:3] = kf.P[0:3, 0:3] + (y * y) * np.outer(u, u)
            verdict = Verdict.REANCHORED
        track.range_rejections = 0
        # EKF update by filterpy's linear one: z' = r - h(x) + H x, so that y = z' - H x = r - h(x)
        z = np.array([[y]]) + H @ kf.x
        kf.update(z, R=R, H=H)
        self._bound(track)
        self._accepted(track, src, r.t_ns)
        return self._add(src, verdict)

    def update_vision(self, frame: VisionFrame | None, own: OwnPose | None) -> list[Verdict]:
        """Associate and fuse the `uav` detections of a new frame; one verdict per such detection."""
        if frame is None or frame.frame_t_ns == self._last_frame_t_ns or not frame.healthy:
            return []
        if self._last_frame_t_ns is not None and frame.frame_t_ns < self._last_frame_t_ns:
            obs_all = self._peer_observations(frame.observations)
            return [self._add(PeerSource.VISION, Verdict.OUT_OF_ORDER) for _ in obs_all]
        self._last_frame_t_ns = frame.frame_t_ns
        obs = self._peer_observations(frame.observations)
        if not obs:
            return []
        verdicts: list[Verdict | None] = [None] * len(obs)
        cands: list[tuple[int, FloatArray, FloatArray, float]] = []  # index, z, R, tau
        for i, o in enumerate(obs):
            v, meas = self._vision_measurement(o, own)
            if meas is None:
                verdicts[i] = v
            else:
                cands.append((i, *meas))
        tracks = list(self._tracks.values())
        if cands and tracks:
            cost = np.full((len(cands), len(tracks)), _FORBIDDEN)
            for a, (_, z, R, tau) in enumerate(cands):
                for b, tr in enumerate(tracks):
                    H = _vision_h(tau)
                    y = z - H @ tr.kf.x
                    S = H @ tr.kf.P @ H.T + R
                    d2 = float((y.T @ np.linalg.solve(S, y))[0, 0])
                    if d2 <= self.p.vision_gate_sigma**2:
                        # the negative log-likelihood (less its constant), not d2 alone: d2 favours the
                        # least certain track, which would take a detection of a well-known peer
                        cost[a, b] = d2 + float(np.linalg.slogdet(S)[1])
            rows, cols = linear_sum_assignment(cost)
            for a, b in zip(rows.tolist(), cols.tolist(), strict=True):
                if cost[a, b] >= _FORBIDDEN:
                    continue
                i, z, R, tau = cands[a]
                tr = tracks[b]
                t_obs = obs[i].t_ns
                if not self._admit(tr, PeerSource.VISION, t_obs):
                    verdicts[i] = Verdict.OUT_OF_ORDER
                    continue
                H = _vision_h(tau)
                # filterpy, Joseph form, as for a broadcast
                tr.kf.update(z, R=R, H=H)
                self._bound(tr)
                self._accepted(tr, PeerSource.VISION, t_obs)
                verdicts[i] = Verdict.ACCEPTED
        # A detection no track took: outside every gate (or there is no track to take it).
        unassociated = Verdict.GATE if tracks else Verdict.NOT_INITIALISED
        return [self._add(PeerSource.VISION, unassociated if v is None else v) for v in verdicts]

    # ------------------------------------------------------------------------------------------ output
    def tracks(self) -> tuple[PeerTrack, ...]:
        """Every track at the state time, by peer id."""
        return tuple(self._view(self._tracks[pid]) for pid in sorted(self._tracks))

    def track(self, peer_id: int) -> PeerTrack | None:
        tr = self._tracks.get(peer_id)
        return None if tr is None else self._view(tr)

    @property
    def state_t_ns(self) -> int | None:
        return self._t_ns

    def count(self, source: PeerSource, verdict: Verdict) -> int:
        return self._counts.get((source, verdict), 0)

    def counts(self) -> Mapping[tuple[PeerSource, Verdict], int]:
        return dict(self._counts)

    def tally(self) -> str:
        """One line for the flight log: the tracks and what became of every input, by source."""
        parts = []
        for src in (PeerSource.BROADCAST, PeerSource.RANGE, PeerSource.VISION):
            by_v = {v: n for (s, v), n in self._counts.items() if s is src}
            if by_v:
                text = ", ".join(
                    f"{v.value} {n}" for v, n in sorted(by_v.items(), key=lambda kv: kv[0].value)
                )
                parts.append(f"{src.value}: {text}")
        tracks = ", ".join(f"{t.peer_id} (sigma {t.pos_sigma_m:.2f} m)" for t in self.tracks()) or "none"
        return f"peer tracks {tracks}; dropped {self.dropped}; " + ("; ".join(parts) or "no inputs")

    # ------------------------------------------------------------------------------------------ internals
    def _add(self, source: PeerSource, verdict: Verdict) -> Verdict:
        key = (source, verdict)
        self._counts[key] = self._counts.get(key, 0) + 1
        return verdict

    def _state_t(self) -> int:
        t = self._t_ns
        if t is None:
            raise EstimationError("PeerTracker: no state time yet")  # unreachable: _advance sets it first
        return t

    def _admit(self, track: _Track | None, source: PeerSource, t_ns: int) -> bool:
        """Monotonic per peer and source (a repeat is refused too), and not too far behind the state."""
        if self._t_ns is not None and t_ns < self._t_ns - self.p.max_lag_s * NS_PER_S:
            return False
        if track is None:
            return True
        last = track.last_t_ns.get(source)
        return last is None or t_ns > last

    def _own_ok(self, own: OwnPose) -> bool:
        """Whether the own pose is usable; the verdict on the last one is kept (a tick hands the same
        OwnPose to every peer input)."""
        last = self._own_checked
        if last is not None and last[0] is own:
            return last[1]
        ok = self._own_valid(own)
        self._own_checked = (own, ok)
        return ok

    def _own_valid(self, own: OwnPose) -> bool:
        p = self.p
        return (
            is_finite(*own.pos_ned_m, *own.vel_ned_mps)
            and max(abs(c) for c in own.pos_ned_m) <= p.max_abs_pos_m
            and math.hypot(*own.vel_ned_mps) <= p.max_speed_mps
            and _finite_cov(own.pos_cov_m2)
            and _bounded_cov(own.pos_cov_m2, p.max_pos_sigma_m)
        )

    def _mark(self, track: _Track, source: PeerSource, t_ns: int) -> None:
        track.last_t_ns[source] = t_ns

    def _accepted(self, track: _Track, source: PeerSource, t_ns: int) -> None:
        self._mark(track, source, t_ns)
        track.last_update_t_ns = max(track.last_update_t_ns, t_ns)

    def _start(self, peer_id: int, z: FloatArray, R: FloatArray, t_ns: int, offset_cov: FloatArray) -> None:
        # The state is the broadcast; the range bias is kept from a track being restarted (it is the pair's
        # radios', not the track's), else starts at 0 with its prior. The offset starts at 0 with its
        # stationary covariance C, so the position is the broadcast less an unknown offset: P_pp = R + C,
        # P_po = -C.
        old = self._tracks.get(peer_id)
        x = np.zeros((DIM_X, 1))
        x[0:6] = z
        P = np.zeros((DIM_X, DIM_X))
        P[0:6, 0:6] = R
        P[0:3, 0:3] += offset_cov
        P[0:3, IO] = -offset_cov
        P[IO, 0:3] = -offset_cov
        P[IO, IO] = offset_cov
        if old is None:
            P[IB, IB] = self.p.range_bias_sigma_m**2
        else:
            x[IB, 0], P[IB, IB] = old.kf.x[IB, 0], old.kf.P[IB, IB]
        tr = _Track(peer_id, x, P, t_ns)
        tr.offset_cov = offset_cov
        self._tracks[peer_id] = tr
        self._mark(tr, PeerSource.BROADCAST, t_ns)
        log.info("peers: track of vehicle %d started at (%.1f, %.1f, %.1f) m", peer_id, *z[0:3, 0])

    def _advance(self, t_ns: int) -> None:
        if self._t_ns is None:
            self._t_ns = t_ns
            return
        if t_ns <= self._t_ns:
            return
        dt = (t_ns - self._t_ns) / NS_PER_S
        tau_o = self.p.broadcast_error_tau_s
        a = math.exp(-dt / tau_o) if tau_o > 0 else 0.0
        (F,) = self._advance_f(dt)
        tracks = list(self._tracks.values())
        if tracks:
            # x = F x ; P = F P F' + Q, Q of a silent peer's larger acceleration; the offset a first-order
            # Gauss-Markov process of stationary covariance C: o = a o + w, Var(w) = (1 - a^2) C. All
            # tracks in one batched product (the same numbers as one by one, see kalman.predict_stacked).
            quiet, silent = self._process_noise_pair(dt)
            Q = np.stack([silent if self._silent(tr, t_ns) else quiet for tr in tracks])
            if tau_o > 0:
                Q[:, IO, IO] = (1.0 - a * a) * np.stack([tr.offset_cov for tr in tracks])
            xs, Ps = predict_stacked(
                F, np.stack([tr.kf.x for tr in tracks]), np.stack([tr.kf.P for tr in tracks]), Q
            )
            # `_bound` on the stack: with no range to learn it, the bias variance meets its cap each tick.
            caps = self._var_caps
            diag = Ps.diagonal(axis1=1, axis2=2)
            over = (diag > caps).any(axis=1)
            if over.any():
                d = np.sqrt(np.minimum(caps / np.maximum(diag[over], 1e-300), 1.0))
                Ps[over] = Ps[over] * (d[:, :, None] * d[:, None, :])
            for i, tr in enumerate(tracks):
                tr.kf.x, tr.kf.P = xs[i], Ps[i]
        self._t_ns = t_ns

    def _silent(self, tr: _Track, t_ns: int) -> bool:
        """Whether the peer has not broadcast for `rejoin_after_s` (a lost link, or its daemon gone)."""
        last = tr.last_t_ns.get(PeerSource.BROADCAST)
        return last is None or t_ns - last > self.p.rejoin_after_s * NS_PER_S

    def _build_advance_transition(self, dt: float) -> tuple[FloatArray]:
        """F of `_advance`: constant velocity on (pos, vel), the bias kept, the offset decaying by a."""
        tau_o = self.p.broadcast_error_tau_s
        F = np.eye(DIM_X)
        F[0:6, 0:6] = self._transition(dt)
        F[IO, IO] = _I3 * (math.exp(-dt / tau_o) if tau_o > 0 else 0.0)
        return (F,)

    @staticmethod
    def _transition(dt: float) -> FloatArray:
        F = np.eye(6)
        F[0:3, 3:6] = _I3 * dt
        return F

    def _process_noise(self, dt: float, silent: bool = False) -> FloatArray:
        """Q (DIM_X square): per axis sigma_a^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]] on (pos, vel), the
        bias walk; zero on the offset (its noise is the track's own, added by `_advance`).

        A negative dt (a measurement older than the state) has the uncertainty of a positive one of that
        length. Ticks repeat a few values, so the matrices are kept by dt (a broadcast's delay, which does
        not repeat, takes `_cwna6`'s block: the same numbers).
        """
        quiet, silent_q = self._process_noise_pair(dt)
        return silent_q if silent else quiet

    def _process_noise_pair(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """(Q, Q of a silent peer) for a step of |dt| (see `_process_noise`); kept, read-only."""
        return self._q_pairs(abs(dt))

    def _build_process_noise_pair(self, dt: float) -> tuple[FloatArray, FloatArray]:
        quiet, silent = (
            self._cwna(sigma, dt) for sigma in (self.p.accel_sigma_mps2, self.p.silent_accel_sigma_mps2)
        )
        return quiet, silent

    def _cwna(self, sigma: float, dt: float) -> FloatArray:
        q = sigma * sigma
        Q = np.zeros((DIM_X, DIM_X))
        Q[_AXES, _AXES] = dt**3 / 3.0 * q
        Q[_AXES, _AXES + 3] = Q[_AXES + 3, _AXES] = 0.5 * dt * dt * q
        Q[_AXES + 3, _AXES + 3] = dt * q
        Q[IB, IB] = self.p.range_bias_walk_m_per_sqrt_s**2 * dt
        return Q

    def _bound(self, tr: _Track) -> None:
        """Scale P's rows and columns (P = D P D, still PSD) so no variance exceeds its bound."""
        P = tr.kf.P
        caps = self._var_caps
        diag = P.diagonal()
        if not (diag > caps).any():
            return
        d = np.sqrt(np.minimum(caps / np.maximum(diag, 1e-300), 1.0))
        tr.kf.P = P * np.outer(d, d)

    def _peer_observations(self, observations: Iterable[TargetObservation]) -> list[TargetObservation]:
        p = self.p
        return [
            o
            for o in observations
            if o.class_name == p.vision_class and o.confidence >= p.vision_min_confidence
        ]

    def _vision_measurement(
        self, o: TargetObservation, own: OwnPose | None
    ) -> tuple[Verdict, tuple[FloatArray, FloatArray, float] | None]:
        """(verdict, (z, R, tau)): the detection as a peer position at the state time's reference."""
        p = self.p
        if not is_finite(o.bearing_rad, o.elevation_rad) or (
            o.range_m is not None and not (math.isfinite(o.range_m) and 0 < o.range_m <= p.max_range_m)
        ):
            return Verdict.INVALID, None
        if own is None or not self._own_ok(own):
            return Verdict.NOT_INITIALISED, None
        if (
            own.euler_rad is None
            or own.attitude_t_ns is None
            or not is_finite(*own.euler_rad)
            or abs(o.t_ns - own.attitude_t_ns) > p.max_attitude_age_s * NS_PER_S
        ):
            return Verdict.NO_ATTITUDE, None
        if self._t_ns is not None and o.t_ns < self._t_ns - p.max_lag_s * NS_PER_S:
            return Verdict.OUT_OF_ORDER, None
        self._advance(o.t_ns)
        tau = (o.t_ns - self._state_t()) / NS_PER_S
        ce = math.cos(o.elevation_rad)
        ray_b = np.array(
            [ce * math.cos(o.bearing_rad), ce * math.sin(o.bearing_rad), -math.sin(o.elevation_rad)]
        )
        ray = rotation_ned_from_body(own.euler_rad) @ ray_b
        q = np.array(own.pos_ned_m) + np.array(own.vel_ned_mps) * ((o.t_ns - own.t_ns) / NS_PER_S)
        if o.range_m is not None and p.vision_size_range:
            rho = o.range_m
            s = o.range_sigma_m
            # A range without its sigma (or a bad one) is taken as 20 % of itself.
            s = s if s is not None and math.isfinite(s) and s > 0 else 0.2 * rho
            sigma_rho = min(max(s, p.vision_range_sigma_floor_m), p.vision_no_range_sigma_m)
        else:
            rho = self._nearest_distance(q, ray)
            sigma_rho = p.vision_no_range_sigma_m
        z = (q + rho * ray).reshape(3, 1)
        along = np.outer(ray, ray)
        R = sigma_rho**2 * along + (rho * p.vision_angle_sigma_rad) ** 2 * (_I3 - along)
        if p.broadcast_error_tau_s <= 0:
            R = R + _sym(own.pos_cov_m2)
        return Verdict.ACCEPTED, (z, R, tau)

    def _nearest_distance(self, q: FloatArray, ray: FloatArray) -> float:
        """For a bearing-only detection: the distance along the ray of the track it most likely is."""
        best = math.inf
        rho = 10.0
        for tr in self._tracks.values():
            d = tr.kf.x[0:3, 0] - q
            along = float(d @ ray)
            if along <= 0:
                continue
            off = float(np.linalg.norm(d - along * ray))
            if off / along < best:
                best, rho = off / along, along
        return rho

    def _view(self, tr: _Track) -> PeerTrack:
        x, P = tr.kf.x[:, 0].tolist(), tr.kf.P
        return PeerTrack(
            peer_id=tr.peer_id,
            t_ns=self._state_t(),
            pos_ned_m=(x[0], x[1], x[2]),
            vel_ned_mps=(x[3], x[4], x[5]),
            pos_cov_m2=_cov3(P[0:3, 0:3]),
            vel_cov_m2s2=_cov3(P[3:6, 3:6]),
            last_update_t_ns=tr.last_update_t_ns,
            last_broadcast_t_ns=tr.last_t_ns.get(PeerSource.BROADCAST),
            last_range_t_ns=tr.last_t_ns.get(PeerSource.RANGE),
            last_vision_t_ns=tr.last_t_ns.get(PeerSource.VISION),
            range_bias_m=x[IB],
        )


def _cwna6(sigma: float, dt: float) -> FloatArray:
    """The (pos, vel) block of `PeerTracker._cwna(sigma, dt)`, the same numbers, built at once (a
    broadcast's; `_cwna`'s zeros and index assignments cost it 8 us, this 3)."""
    q = sigma * sigma
    a3, a2, a1 = dt**3 / 3.0 * q, 0.5 * dt * dt * q, dt * q
    return np.array(
        [
            [a3, 0.0, 0.0, a2, 0.0, 0.0],
            [0.0, a3, 0.0, 0.0, a2, 0.0],
            [0.0, 0.0, a3, 0.0, 0.0, a2],
            [a2, 0.0, 0.0, a1, 0.0, 0.0],
            [0.0, a2, 0.0, 0.0, a1, 0.0],
            [0.0, 0.0, a2, 0.0, 0.0, a1],
        ]
    )


def _sym(c: Cov3) -> FloatArray:
    m = np.array(c, dtype=np.float64)
    return 0.5 * (m + m.T)


def _vision_h(tau: float) -> FloatArray:
    """A detection measures the position at its time, p + v tau (H, 3 x DIM_X)."""
    return np.hstack([_I3, tau * _I3, np.zeros((3, 4))])


def _block(Pp: FloatArray, Pv: FloatArray) -> FloatArray:
    """blockdiag(Pp, Pv), 6 x 6."""
    out = np.zeros((6, 6))
    out[0:3, 0:3] = Pp
    out[3:6, 3:6] = Pv
    return out
