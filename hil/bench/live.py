"""`hil bench run ... --live`: a lockstep run shown as it flies, on a Foxglove WebSocket server.

`BenchLive` is one server (`edge.live.view.LiveView`) for the whole `bench run`; the runs are flown one
after the other in this process, each a new session (Foxglove clears its panels and its clock starts
again). For each run `begin(plan)` gives a `RunLive`, which the lockstep driver steps after every
physics step (`hil.bench.lockstep_run._fly`). At `rate_hz` of sim time it publishes the truth of every
vehicle (`/tf`, `/vehicles`, `/uav<id>/truth`) and the truth's closest pair (`/separation`); after every
core tick it hands the tick's output to that vehicle's `CorePublisher` (`/uav<id>/fused`, `/tracks`,
`/peer_tracks`, `/separation`: the same topics a daemon's `[live]` view has). Everything is stamped with
sim time.

Pacing: lockstep flies many times faster than real time; `speed` (`--live-speed`, default 1) holds the
run to at most that many times real time so a person can follow it, 0 flies it as fast as it goes. The
pause is taken between physics steps, when every core is between ticks: the sim clock stands still, so
pacing changes nothing of the flight (the same plan flies the same with or without --live). `wait_s`
(`--live-wait`) waits for a client to subscribe before the first run flies.

Process mode (`ProcessLive`): no server in the bench, which sees no core there; each vehicle's `edge run`
gets a `[live]` section, uav k's server on port `--live-port` + k - 1 (their own pose, tracks and
separation, the daemon's live view). The runs fly one at a time; the truth is not shown.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

from edge.live.config import DEFAULT_HOST, DEFAULT_PORT
from edge.live.view import CorePublisher, LiveView, LiveViewError, Proximity, TruthPose
from hil.bench.plan import RunPlan
from hil.errors import ConfigError

if TYPE_CHECKING:
    from edge.core.pipeline import TickOutput
    from hil.bench.lockstep_run import VehicleFlight
    from hil.bench.swarm import SeparationMonitor

log = logging.getLogger(__name__)

NS: Final = 1_000_000_000
_MIN_SLEEP_S: Final = 0.002  # pacing sleeps are batched to at least this


class LiveError(ConfigError):
    """`--live` cannot start: its server cannot bind, or the options do not go together (exit 2)."""


@dataclass(frozen=True, slots=True)
class LiveOptions:
    port: int = DEFAULT_PORT
    host: str = DEFAULT_HOST
    rate_hz: float = 10.0
    speed: float = 1.0
    """At most this many times real time; 0: unpaced."""
    wait_s: float = 0.0
    """Before the first run, wait this long for a client to subscribe (0: fly at once)."""


def check_options(options: LiveOptions) -> None:
    """LiveError naming the option whose value cannot be."""
    if options.speed < 0 or not math.isfinite(options.speed):
        raise LiveError(f"--live-speed {options.speed}: expected a factor of real time >= 0 (0: unpaced)")
    if options.wait_s < 0 or not math.isfinite(options.wait_s):
        raise LiveError(f"--live-wait {options.wait_s}: expected seconds >= 0")
    if not 0 <= options.port <= 65535:
        raise LiveError(f"--live-port {options.port}: expected a TCP port in [0, 65535]")


class ProcessLive:
    """Process mode's live view: a `[live]` table for each vehicle's `edge run` config."""

    mode: Final = "process"

    def __init__(self, options: LiveOptions, scenario: str) -> None:
        check_options(options)
        self.options = options
        self.scenario = scenario

    @property
    def url(self) -> str:
        o = self.options
        if o.port == 0:
            return f"ws://{o.host}:<a free port per daemon, in its log>"
        return f"ws://{o.host}:{o.port} (uav1), :{o.port + 1} (uav2), ..."

    def daemon_table(self, index: int, sysid: int) -> dict[str, object]:
        """The `[live]` section of the `index`-th vehicle's (0-based) config."""
        o = self.options
        port = o.port + index if o.port else 0
        if port > 65535:
            raise LiveError(f"--live-port {o.port}: vehicle {index + 1} would need port {port}, beyond 65535")
        name = f"hil bench {self.scenario} uav{sysid}"
        return {"port": port, "host": o.host, "rate_hz": o.rate_hz, "name": name}

    def close(self) -> None:
        pass

    def __enter__(self) -> ProcessLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class BenchLive:
    """The live view of one `bench run`: a server, and a publisher per vehicle id kept across runs."""

    mode: Final = "lockstep"

    def __init__(self, options: LiveOptions, scenario: str) -> None:
        check_options(options)
        try:
            self.view = LiveView.start(options.host, options.port, f"hil bench {scenario}", options.rate_hz)
        except LiveViewError as exc:
            raise LiveError(f"--live-port {options.port}: {exc}") from None
        self.options = options
        self._publishers: dict[int, CorePublisher] = {}
        self._waited = False

    @property
    def url(self) -> str:
        return self.view.url

    def begin(self, plan: RunPlan) -> RunLive:
        """The live view of one run (called by the lockstep driver before its first step)."""
        if not self._waited and self.options.wait_s > 0:
            log.warning("live view: waiting up to %.0f s for a client on %s", self.options.wait_s, self.url)
            if not self.view.wait_for_subscriber(self.options.wait_s):
                log.warning("live view: no client after %.0f s; flying anyway", self.options.wait_s)
        self._waited = True
        self.view.new_session()
        pubs = []
        for v in plan.vehicles:
            pub = self._publishers.get(v.sysid)
            if pub is None:
                ground_down_m = v.core.origin.alt_msl_m - v.core.ground_alt_msl_m
                pub = self._publishers[v.sysid] = CorePublisher(
                    self.view, v.sysid, ground_down_m, own_scene=False
                )
            pub.restart()
            pubs.append(pub)
        return RunLive(self.view, plan, pubs, self.options.speed)

    def close(self) -> None:
        self.view.close()

    def __enter__(self) -> BenchLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RunLive:
    """One run's live view, stepped by the lockstep driver after every physics step."""

    def __init__(
        self, view: LiveView, plan: RunPlan, publishers: Sequence[CorePublisher], speed: float
    ) -> None:
        self.view = view
        self.plan = plan
        self.publishers = list(publishers)
        self.speed = speed
        self.names = [v.name for v in plan.vehicles]
        self.pairs = list(itertools.combinations(range(len(self.names)), 2))
        self._last: list[TickOutput | None] = [None] * len(self.publishers)
        self._next_frame_ns = 0
        self._wall0: float | None = None

    def step(self, t_s: float, flights: Sequence[VehicleFlight], monitor: SeparationMonitor | None) -> None:
        """After a physics step: new core ticks out, the truth when a frame is due, then the pacing."""
        t_ns = round(t_s * NS)
        for i, (f, pub) in enumerate(zip(flights, self.publishers, strict=True)):
            out = f.daemon.last
            if out is not None and out is not self._last[i]:
                self._last[i] = out
                att = f.core.attitude
                pub.tick(out, att.euler_rad if att is not None else None, stamp_ns=t_ns)
        if t_ns >= self._next_frame_ns:
            self._next_frame_ns = t_ns + self.view.frame_ns
            self._publish_truth(t_ns, flights, monitor)
        if self.speed > 0:
            self._pace(t_s)

    def _publish_truth(
        self, t_ns: int, flights: Sequence[VehicleFlight], monitor: SeparationMonitor | None
    ) -> None:
        poses = []
        for f in flights:
            truth = f.vehicle.truth
            phase = f.mission.phase
            label = f"{f.v.name} {phase}" + (" (daemon gone)" if not f.daemon.alive else "")
            poses.append(TruthPose(f.v.sysid, truth.pos_ned_m, truth.euler_rad, label))
        proximity = None
        if monitor is not None and self.pairs:
            pos = [p.pos_ned_m for p in poses]
            d, (i, j) = min((math.dist(pos[i], pos[j]), (i, j)) for i, j in self.pairs)
            s = monitor.summary
            proximity = Proximity(
                d,
                (self.names[i], self.names[j]),
                s.min_distance_m,
                s.min_pair,
                s.separation_m,
                len(s.conflict_pairs),
            )
        self.view.publish_truth(t_ns, poses, proximity)

    def _pace(self, t_s: float) -> None:
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t_s / self.speed
            return
        ahead = self._wall0 + t_s / self.speed - now
        if ahead >= _MIN_SLEEP_S:
            time.sleep(ahead)
