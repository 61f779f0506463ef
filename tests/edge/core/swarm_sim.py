"""A small kinematic swarm for the peer-tracker tests: true motion, what each daemon's peer tracker is fed
(broadcasts, the UWB model of `hil.sim.uwb`, a forward camera's `uav` detections) and the own fused
estimate it measures from; the relative position error of every track against the truth.

Models (all seeded; each noise source has its own generator, so switching a source off leaves the others'
draws unchanged and the variants of one seed are compared on the same noise):
- own fused estimate: truth + a first-order Gauss-Markov error per axis, stationary sigma 0.037 / 0.032 /
  0.009 m (n / e / d), tau 10 s: the bench's `localization` scenario measured the fused estimate's mean
  |error| at 2.96 / 2.52 / 0.69 cm (sigma = mean |x| sqrt(pi / 2)); velocity + 0.02 m/s white.
- broadcast at 10 Hz, 20 ms latency, of one of two kinds: "gps" is the paper's positioning as
  `hil.sim.sensors.POSITIONING_PAPER` has it (white 0.1147 / 0.1147 / 0.2196 m, a 0.02 m Gauss-Markov
  bias of 60 s, velocity 0.05 m/s white), reporting sigma 0.12 / 0.12 / 0.22 m; "fused" is the peer's
  own fused estimate (the model above), reporting 0.04 / 0.04 / 0.01 m.
- UWB: `hil.sim.uwb.UwbNetwork` with `UWB_PAPER` (TDMA 10 Hz a pair at N = 4, 0.10 m noise, 0.05 m bias a
  pair, NLOS where the world's obstacles cut the line), ranges stamped at their measurement time.
- camera: forward, +-45 degrees across, +-30 up and down, out to 25 m, 10 Hz, through the world's line of
  sight; bearing and elevation noise 0.01 rad, range from size with 15 % sigma.

`python -m tests.edge.core.swarm_sim` prints the table of the report (broadcast-only, ranges, all fused,
and a 10 s link loss), three seeds each.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from edge.core.estimation.common import Verdict
from edge.core.estimation.peers import OwnPose, PeerTracker, PeerTrackerParams
from edge.core.types import Cov3, PeerRange, PeerState, TargetObservation, Vec3, VisionFrame
from hil.sim.sensors import POSITIONING_PAPER
from hil.sim.uwb import UWB_PAPER, UwbNetwork, UwbParams
from hil.sim.world import World, builtin_world

NS = 1_000_000_000
TICK_S = 0.02
LATENCY_NS = 20_000_000
OWN_SIGMA_M = (0.037, 0.032, 0.009)
OWN_TAU_S = 10.0
FUSED_REPORTED_SIGMA_M = (0.04, 0.04, 0.01)
GPS_REPORTED_SIGMA_M = (0.12, 0.12, 0.22)

Path = Callable[[float], tuple[Vec3, Vec3]]


def circle(
    center_ne: tuple[float, float],
    radius_m: float,
    height_m: float,
    speed_mps: float,
    phase_rad: float,
    clockwise: bool = True,
) -> Path:
    """A vehicle flying a circle: t -> (position NED, velocity NED)."""
    w = speed_mps / radius_m * (1.0 if clockwise else -1.0)

    def at(t: float) -> tuple[Vec3, Vec3]:
        a = phase_rad + w * t
        n, e = center_ne[0] + radius_m * math.cos(a), center_ne[1] + radius_m * math.sin(a)
        return (n, e, -height_m), (-radius_m * w * math.sin(a), radius_m * w * math.cos(a), 0.0)

    return at


#: Four vehicles crossing around the obstacles world's pole, wall and cube (they hide each other part of
#: the time), at 1.2-2 m/s and 3-4 m.
CROSSING: tuple[Path, ...] = (
    circle((0.0, 0.0), 14.0, 3.0, 1.5, 0.0),
    circle((0.0, 0.0), 14.0, 3.5, 1.5, math.pi),
    circle((2.0, 2.0), 9.0, 3.0, 1.2, 1.0, clockwise=False),
    circle((-2.0, 1.0), 18.0, 4.0, 2.0, 2.0, clockwise=False),
)


class _GaussMarkov:
    """Three first-order Gauss-Markov processes, stationary from the start."""

    def __init__(self, rng: np.random.Generator, sigma: Sequence[float], tau_s: float, dt_s: float) -> None:
        self.rng = rng
        self.sigma = np.array(sigma, dtype=np.float64)
        self.a = math.exp(-dt_s / tau_s)
        self.x: npt.NDArray[np.float64] = self.sigma * rng.standard_normal(3)

    def step(self) -> npt.NDArray[np.float64]:
        w: npt.NDArray[np.float64] = self.rng.standard_normal(3)
        x: npt.NDArray[np.float64] = self.a * self.x + self.sigma * math.sqrt(1 - self.a**2) * w
        self.x = x
        return x


def _cov(sigma: Sequence[float]) -> Cov3:
    s = [v * v for v in sigma]
    return ((s[0], 0.0, 0.0), (0.0, s[1], 0.0), (0.0, 0.0, s[2]))


def _vec(a: npt.NDArray[np.float64]) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass
class FusionResult:
    """Relative position errors (track - own estimate) - (peer truth - own truth), every tick after the
    warm-up, of every track of every vehicle."""

    errors_m: list[float] = field(default_factory=list)
    times_s: list[float] = field(default_factory=list)
    along_m: list[float] = field(default_factory=list)
    """|error| along the true line of sight (what a range measures), same order."""
    across_m: list[float] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    """The error's normalised squared size under the track's position covariance (3 degrees of freedom:
    mean 3 when the covariance is honest), same order."""
    sigmas_m: list[float] = field(default_factory=list)
    """The track's pos_sigma_m (what the separation filter inflates its keep-out by), same order."""
    ranges: int = 0
    ranges_used: int = 0
    nlos_ranges: int = 0
    nlos_gated: int = 0
    los_gated: int = 0
    detections_used: int = 0

    @property
    def mean_m(self) -> float:
        return float(np.mean(self.errors_m))

    def mean_between(self, t0_s: float, t1_s: float) -> float:
        t, e = np.array(self.times_s), np.array(self.errors_m)
        return float(e[(t >= t0_s) & (t < t1_s)].mean())


def default_params(broadcast: str) -> PeerTrackerParams:
    """The tracker for a broadcast kind: a "gps" broadcast's error is white (the default model), a "fused"
    one's wanders with the peer's estimate, as this simulation models it (the broadcast offset, 10 s)."""
    return PeerTrackerParams() if broadcast == "gps" else PeerTrackerParams(broadcast_error_tau_s=10.0)


def fly(
    world: World,
    paths: Sequence[Path],
    seconds: float,
    seed: int,
    *,
    broadcast: str = "gps",
    use_ranges: bool = True,
    use_vision: bool = False,
    broadcast_gap_s: tuple[float, float] = (math.inf, math.inf),
    warmup_s: float = 5.0,
    params: PeerTrackerParams | None = None,
    uwb: UwbParams = UWB_PAPER,
) -> FusionResult:
    """Fly the vehicles (ids 1..N) for `seconds` and run a peer tracker in each."""
    if broadcast not in ("gps", "fused"):
        raise ValueError(f"broadcast {broadcast!r}: expected 'gps' or 'fused'")
    ids = list(range(1, len(paths) + 1))
    own_seq, bc_seq, cam_seq = np.random.SeedSequence(seed).spawn(3)
    own_rng, bc_rng, cam_rng = (np.random.default_rng(s) for s in (own_seq, bc_seq, cam_seq))
    trackers = {i: PeerTracker(params or default_params(broadcast), i, ids) for i in ids}
    own_err = {i: _GaussMarkov(own_rng, OWN_SIGMA_M, OWN_TAU_S, TICK_S) for i in ids}
    pp = POSITIONING_PAPER
    gps_bias = {i: _GaussMarkov(bc_rng, [pp.bias_sigma_m] * 3, pp.bias_tau_s, 0.1) for i in ids}
    net = UwbNetwork(uwb, world, ids, seed=seed)
    result = FusionResult()
    in_flight: list[PeerState] = []
    for k in range(round(seconds / TICK_S) + 1):
        t_s = k * TICK_S
        t_ns = round(t_s * NS)
        truth = [path(t_s) for path in paths]
        own: dict[int, OwnPose] = {}
        for i in ids:
            pos, vel = truth[i - 1]
            e, w = own_err[i].step(), own_rng.standard_normal(3)
            own[i] = OwnPose(
                t_ns,
                _vec(np.array(pos) + e),
                _vec(np.array(vel) + 0.02 * w),
                _cov(FUSED_REPORTED_SIGMA_M),
                (0.0, 0.0, math.atan2(vel[1], vel[0])),
                t_ns,
            )
        if k % 5 == 0:
            link_up = not broadcast_gap_s[0] <= t_s < broadcast_gap_s[1]
            for j in ids:
                pos, vel = truth[j - 1]
                w, b = bc_rng.standard_normal(6), gps_bias[j].step()
                if broadcast == "gps":
                    sig = np.array([pp.sigma_h_m, pp.sigma_h_m, pp.sigma_v_m])
                    bpos, bvel = _vec(np.array(pos) + sig * w[:3] + b), _vec(np.array(vel) + 0.05 * w[3:])
                    cov = _cov(GPS_REPORTED_SIGMA_M)
                else:
                    bpos, bvel, cov = own[j].pos_ned_m, own[j].vel_ned_mps, _cov(FUSED_REPORTED_SIGMA_M)
                if link_up:
                    in_flight.append(
                        PeerState(
                            t_ns,
                            t_ns + LATENCY_NS,
                            t_ns,
                            j,
                            bpos,
                            bvel,
                            cov,
                            _cov([0.05] * 3),
                            0.0,
                            "mission",
                            True,
                        )
                    )
        for msg in [m for m in in_flight if m.received_t_ns <= t_ns]:
            for i in ids:
                if i != msg.vehicle_id:
                    trackers[i].update_state(msg, own[i])
        in_flight = [m for m in in_flight if m.received_t_ns > t_ns]
        for r in net.step(t_s, {i: truth[i - 1][0] for i in ids}):
            if not use_ranges:
                continue
            v = trackers[r.radio_id].update_range(
                PeerRange(round(r.t_s * NS), r.peer_id, r.range_m, r.quality), own[r.radio_id]
            )
            result.ranges += 1
            result.nlos_ranges += r.nlos
            result.ranges_used += v is Verdict.ACCEPTED
            if v is Verdict.GATE:
                result.nlos_gated += r.nlos
                result.los_gated += not r.nlos
        for i in ids:
            obs = _camera(world, truth, i, ids, t_ns, cam_rng) if k % 5 == 0 else []
            if use_vision and k % 5 == 0:
                frame = VisionFrame(t_ns, t_ns, True, "ok", "", (), tuple(obs))
                verdicts = trackers[i].update_vision(frame, own[i])
                result.detections_used += sum(v is Verdict.ACCEPTED for v in verdicts)
            trackers[i].predict_to(t_ns)
        if t_s < warmup_s:
            continue
        for i in ids:
            oi, ti = np.array(own[i].pos_ned_m), np.array(truth[i - 1][0])
            for tr in trackers[i].tracks():
                tj = np.array(truth[tr.peer_id - 1][0])
                err = (np.array(tr.pos_ned_m) - oi) - (tj - ti)
                u = (tj - ti) / np.linalg.norm(tj - ti)
                along = float(err @ u)
                result.errors_m.append(float(np.linalg.norm(err)))
                result.times_s.append(t_s)
                result.along_m.append(abs(along))
                result.across_m.append(float(np.linalg.norm(err - along * u)))
                result.nees.append(float(err @ np.linalg.solve(np.array(tr.pos_cov_m2), err)))
                result.sigmas_m.append(tr.pos_sigma_m)
    return result


def _camera(
    world: World,
    truth: Sequence[tuple[Vec3, Vec3]],
    i: int,
    ids: Sequence[int],
    t_ns: int,
    rng: np.random.Generator,
) -> list[TargetObservation]:
    pos, vel = truth[i - 1]
    yaw = math.atan2(vel[1], vel[0])
    out = []
    for j in ids:
        if j == i:
            continue
        pj = truth[j - 1][0]
        w = rng.standard_normal(3)  # drawn for every peer, seen or not
        d = np.array(pj) - np.array(pos)
        dist = float(np.linalg.norm(d))
        bearing = math.remainder(math.atan2(d[1], d[0]) - yaw, 2 * math.pi)
        elevation = math.atan2(-d[2], math.hypot(d[0], d[1]))
        if dist > 25.0 or abs(bearing) > math.radians(45) or abs(elevation) > math.radians(30):
            continue
        if not world.line_of_sight(pos, pj):
            continue
        rng_m = dist * (1 + 0.15 * w[2])
        out.append(
            TargetObservation(
                t_ns, "uav", 0.8, bearing + 0.01 * w[0], elevation + 0.01 * w[1], rng_m, 0.15 * rng_m
            )
        )
    return out


def main(argv: Sequence[str] = ()) -> None:
    """Print the table; `fusion` or `link` as the only argument prints that part alone."""
    world = builtin_world("obstacles")
    seeds = (1, 2, 3)
    variants = (
        ("broadcast only", False, False),
        ("+ ranges", True, False),
        ("+ ranges + vision", True, True),
    )
    print(f"relative position error, mean 3D (m), 60 s of the 4-vehicle crossing, seeds {seeds}")
    for bc in ("gps", "fused") if "link" not in argv else ():
        base = 0.0
        for name, ranges, vision in variants:
            runs = [
                fly(world, CROSSING, 60.0, s, broadcast=bc, use_ranges=ranges, use_vision=vision)
                for s in seeds
            ]
            mean = float(np.mean([r.mean_m for r in runs]))
            along = float(np.mean([np.mean(r.along_m) for r in runs]))
            across = float(np.mean([np.mean(r.across_m) for r in runs]))
            base = base or mean
            extra = ""
            if ranges:
                nlos = sum(r.nlos_ranges for r in runs)
                los = sum(r.ranges for r in runs) - nlos
                nlos_gated = sum(r.nlos_gated for r in runs) / nlos
                los_gated = sum(r.los_gated for r in runs) / los
                extra = f"; NLOS ranges gated {nlos_gated:.1%}, line-of-sight ones {los_gated:.1%}"
            print(
                f"  {bc:5s} broadcast, {name:18s} {mean:.4f} (along the line {along:.4f}, "
                f"across {across:.4f}; broadcast-only / this {base / mean:.2f}){extra}"
            )
    print("gps broadcasts lost from 20 to 30 s: mean 3D (m) over 20-25 s / 25-30 s / 30-40 s")
    no_drop = PeerTrackerParams(drop_after_s=60.0, broadcast_error_tau_s=0.0)
    for name, ranges, vision in variants if "fusion" not in argv else ():
        runs = [
            fly(world, CROSSING, 40.0, s, broadcast_gap_s=(20.0, 30.0), params=no_drop, use_ranges=ranges,
                use_vision=vision)
            for s in seeds
        ]  # fmt: skip
        cells = [
            float(np.mean([r.mean_between(a, b) for r in runs])) for a, b in ((20, 25), (25, 30), (30, 40))
        ]
        print(f"  {name:18s} " + " / ".join(f"{c:.3f}" for c in cells))


if __name__ == "__main__":
    import logging
    import sys

    logging.basicConfig(level=logging.ERROR)
    main(sys.argv[1:])
