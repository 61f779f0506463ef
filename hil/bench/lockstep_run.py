"""One bench run in lockstep: every vehicle, its edge core and its faults on one simulated clock.

The run is flown from its `RunPlan` alone. Each vehicle's core is flown by `LockstepDaemon` (the same
endpoint and core as the live daemon) through a `BenchLink` that applies that vehicle's link faults and
taps both directions into its `.tlog`. Its flight log is written with the live daemon's own recorder
(`RecorderFlightLog`: MCAP bag + tlog), on the simulated clock, so replay reads bench and live logs alike;
the tlog's timestamps are sim microseconds. A run of several vehicles keeps each one's files in its own
folder (`uav<sysid>/`) and steps them all, one physics step at a time, in sysid order; a
`SeparationMonitor` watches their true positions after every step, and their cores exchange their states
over the peer link's lockstep twin (`hil.bench.peers`), on which a `peer_forgery` fault puts a forger
(`hil.bench.forgery`).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Final

from edge.core.estimation import fix_to_ne
from edge.core.estimation.peers import OwnPose, PeerTrack
from edge.core.mission import Mission
from edge.core.pipeline import Core, CoreConfig, TickOutput
from edge.core.types import Command, CommandAck, CoreInput, GpsFix, Vec3, VehicleStatus
from edge.links.mavlink_endpoint import MAV_CMD_FOR
from edge.links.memory import PipeEnd
from edge.service.flightlog import FlightLogError, open_flight_log
from edge.service.logsink import RecorderFlightLog
from edge.service.recorder import FlightRecorder
from edge.service.tlog import TlogWriter, mavlink_packet_length
from edge.swarm.lockstep import DriftingClock, LockstepBus
from hil.bench.faults import FAULT_KINDS, FaultSchedule, LinkShaper, apply_sensor_fault
from hil.bench.forgery import PeerForger
from hil.bench.lockstep_daemon import LockstepDaemon
from hil.bench.peer_tracks import FLYING_M, ShadowTrackers, relative_error_m
from hil.bench.peers import SWARM_NAME, VehiclePeers, peer_bus, swarm_key
from hil.bench.plan import RunPlan, VehiclePlan, plan_toml
from hil.bench.ranging import RangeSink, RunRanging
from hil.bench.swarm import SeparationMonitor, SeparationSummary
from hil.bench.trace import Estimates, LocalizationSample, PeerErrorSample, RunTrace, VehicleTracer
from hil.bench.vision import LockstepVision
from hil.lockstep import LockstepWorld
from hil.sim.modes import Firmware
from hil.sim.vehicle import VehicleConfig

if TYPE_CHECKING:
    from edge.mapping.feed import MapFeed
    from hil.bench.live import BenchLive, RunLive

NS: Final = 1_000_000_000
FLIGHT_DIR: Final = "flight"
FLIGHT_TLOG: Final = "flight.tlog"
KILL_SNAPSHOT: Final = "flight-at-kill"
FLUSH_INTERVAL_S: Final = 1.0  # as the live daemon's default: what a kill -9 can lose
# The recorder's own flushes are on the wall clock; in lockstep they are pushed out of the way and the
# driver flushes every FLUSH_INTERVAL_S of sim time instead, so chunk boundaries (and what a kill
# leaves) depend on the flight only, not on how fast the machine ran it.
_WALL_FLUSH_S: Final = 3600.0


def split_packets(datagram: bytes) -> list[bytes]:
    """The MAVLink packets in one datagram (the tlog holds one packet per record)."""
    out = []
    i = 0
    while i < len(datagram):
        try:
            n = mavlink_packet_length(datagram[i:])
        except ValueError:
            break  # garbage tail: not a packet, nothing a tlog could hold
        out.append(datagram[i : i + n])
        i += n
    return out


class BenchLink(PipeEnd):
    """The edge's end of the in-memory link, with the link faults applied and both directions logged."""

    def __init__(
        self,
        inner: PipeEnd,
        world: LockstepWorld,
        shaper: LinkShaper | None,
        log: RecorderFlightLog | None,
    ) -> None:
        super().__init__(inner.name)
        self.inner = inner
        self.world = world  # its clock stamps the shaper's decisions
        self.shaper = shaper
        self.log = log

    def send(self, data: bytes) -> None:
        if self.log is not None:
            for packet in split_packets(data):
                self.log.mavlink_sent(packet)
        if self.shaper is not None:
            passed = self.shaper.offer("up", data, self.world.t_s)
            if passed is None:
                return
        self.inner.send(data)

    def drain(self) -> list[bytes]:
        t = self.world.t_s
        raw = self.inner.drain()
        if self.shaper is None:
            out = raw
        else:
            for held in self.shaper.release("up", t):
                self.inner.send(held)
            out = [x for d in raw if (x := self.shaper.offer("down", d, t)) is not None]
            out += self.shaper.release("down", t)
        if self.log is not None:
            for datagram in out:
                for packet in split_packets(datagram):
                    self.log.mavlink_received(packet)
        return out

    def close(self) -> None:
        self.closed = True
        self.inner.close()


class RecordingCore(Core):
    """The core, with every input it takes written to the flight log first (as the live daemon does)."""

    def __init__(
        self,
        config: CoreConfig,
        mission: Mission,
        log: RecorderFlightLog | None,
        map_feed: MapFeed | None = None,
    ) -> None:
        super().__init__(config, mission, map_feed)
        self.log = log
        self.sent_commands: dict[int, Command] = {}
        self.last_fix: GpsFix | None = None
        self._raw: tuple[tuple[float, float], float] | None = None  # raw_position of last_fix
        self._last_status: VehicleStatus | None = None
        self.shadows: ShadowTrackers | None = None  # the comparison trackers (hil.bench.peer_tracks)
        self.last_own: OwnPose | None = None  # the own pose of the last tick's peer fusion

    def _track_peers(self, t_ns: int, own: OwnPose | None) -> tuple[PeerTrack, ...]:
        """The core's own peer fusion; the comparison trackers then take the same inputs."""
        inputs = tuple(self._peer_inputs)
        tracks = super()._track_peers(t_ns, own)
        self.last_own = own
        if self.shadows is not None:
            self.shadows.step(t_ns, inputs, self.vision, own)
        return tracks

    def handle(self, x: CoreInput) -> None:
        log = self.log
        if isinstance(x, VehicleStatus):
            last = self._last_status
            if log is not None and (last is None or last.mode != x.mode or last.armed != x.armed):
                log.mode(x.t_ns, x.autopilot_mode or x.mode, x.armed)
            self._last_status = x
        elif isinstance(x, CommandAck):
            cmd = self.sent_commands.get(x.mav_cmd)
            if cmd is not None and log is not None:
                log.command_ack(x.t_ns, cmd, x.result)
        elif isinstance(x, GpsFix) and x.fix_type >= 3 and math.isfinite(x.lat_deg):
            self.last_fix = x
            self._raw = None
        if log is not None:
            log.core_input(x)
        super().handle(x)

    def raw_position(self) -> tuple[tuple[float, float], float]:
        """The last fix as the raw-positioning baseline flies on it: north/east and height."""
        fix = self.last_fix
        if fix is None:
            return (math.nan, math.nan), math.nan
        if self._raw is None:  # once per fix, not once per physics step
            self._raw = fix_to_ne(fix, self.config.origin), fix.alt_msl_m - self.config.ground_alt_msl_m
        return self._raw


def new_trace(plan: RunPlan, vehicle: VehiclePlan) -> RunTrace:
    return RunTrace(
        run_id=plan.run_id,
        variant=plan.variant,
        seed=plan.seed,
        mode=plan.mode,
        start_ned_m=vehicle.start_ned_m,
        target_ne_m=vehicle.target_ne_m,
        climb_alt_m=plan.climb_alt_m,
        map_seed=plan.map_seed,
        vehicle=vehicle.name,
        sysid=vehicle.sysid,
    )


def vehicle_config(vehicle: VehiclePlan, firmware: str = "ardupilot") -> VehicleConfig:
    return VehicleConfig(
        sysid=vehicle.sysid,
        start_ned_m=vehicle.start_ned_m,
        heading_rad=vehicle.heading_rad,
        sensor_profile=vehicle.sensor_profile,
        seed=vehicle.seed,
        firmware=Firmware(firmware),
    )


@dataclass(slots=True)
class FlownRun:
    """What a driver hands back: one trace per vehicle (sysid order) and, with several, their separation."""

    traces: list[RunTrace]
    separation: SeparationSummary | None = None
    notes: list[str] = field(default_factory=list)


def read_back(bag: Path, kill_t_s: float, *, in_place: bool = True) -> dict[str, object]:
    """Open (recovering it) the flight log as a kill left it; when was its last record?

    `in_place=False` recovers a copy, leaving `bag` exactly as the kill left it (evidence, fixtures)."""
    if not in_place:
        with tempfile.TemporaryDirectory(prefix="readback-") as tmp:
            copy = Path(tmp) / bag.name
            shutil.copytree(bag, copy)
            return read_back(copy, kill_t_s)
    try:
        with open_flight_log(bag) as flight:
            last_ns = -1
            records = 0
            for rec in flight.records():
                records += 1
                last_ns = max(last_ns, rec.t_ns)
            recovered = flight.recovered
    except FlightLogError as exc:
        return {"kill_t_s": kill_t_s, "error": str(exc)}
    if records == 0:
        return {"kill_t_s": kill_t_s, "error": "no records", "records": 0}
    return {
        "kill_t_s": kill_t_s,
        "last_record_t_s": last_ns / NS,
        "records": records,
        "recovered": recovered,
    }


def fly_lockstep(plan: RunPlan, live: BenchLive | None = None) -> FlownRun:
    """Fly one run in lockstep; its files go to plan.out_dir (which must not exist yet); `live` shows it
    as it flies (hil.bench.live)."""
    wall0 = time.perf_counter()
    run_dir = Path(plan.out_dir)
    run_dir.mkdir(parents=True)
    (run_dir / "run.toml").write_text(plan_toml(plan), encoding="utf-8")
    bench = LockstepWorld(plan.world, [vehicle_config(v, plan.firmware) for v in plan.vehicles])
    bus = peer_bus(plan) if len(plan.vehicles) > 1 else None
    flights: list[VehicleFlight] = []
    try:
        for v in plan.vehicles:
            flights.append(VehicleFlight(plan, v, bench, bus))
        ranging = _ranging(plan, flights)
        monitor = _fly(plan, bench, flights, live.begin(plan) if live is not None else None, ranging)
    finally:
        for f in flights:
            f.log.close()
    wall = time.perf_counter() - wall0
    for f in flights:
        tr = f.trace
        if tr.kill_t_s is not None and f.kill_local_s is not None:
            tr.log_readback = read_back(f.folder / KILL_SNAPSHOT, f.kill_local_s, in_place=False)
        tr.wall_s = wall
    return FlownRun([f.trace for f in flights], monitor.summary if monitor is not None else None)


def _ranging(plan: RunPlan, flights: list[VehicleFlight]) -> RunRanging | None:
    """The run's UWB radios feeding every core (a scenario with [uwb]), or None."""
    if plan.uwb is None or len(flights) < 2:
        return None
    sinks = {f.v.sysid: RangeSink(f.now_ns, f.core.handle, f.alive, f.log) for f in flights}
    ranging = RunRanging(plan.uwb, plan.world, [f.v.sysid for f in flights], sinks)
    for f in flights:
        f.ranging = ranging
    return ranging


class VehicleFlight:
    """One vehicle of a lockstep run: its core, daemon, link faults, camera, flight log and trace."""

    def __init__(self, plan: RunPlan, v: VehiclePlan, bench: LockstepWorld, bus: LockstepBus | None) -> None:
        self.plan = plan
        self.v = v
        self.bench = bench
        self.folder = plan.vehicle_dir(v)
        self.folder.mkdir(parents=True, exist_ok=True)
        text = plan_toml(plan, v.name)
        self.vehicle = bench.vehicle(v.sysid)
        self.clock = DriftingClock(v.clock_offset_ns, v.clock_drift_ppm)
        self.own_clock = v.clock_offset_ns != 0 or v.clock_drift_ppm != 0
        recorder = FlightRecorder.open(self.folder / FLIGHT_DIR, text, flush_interval_s=_WALL_FLUSH_S)
        try:
            tlog = TlogWriter.open(
                self.folder / FLIGHT_TLOG,
                wall_clock_ns=self.now_ns,
                flush_interval_s=_WALL_FLUSH_S,
            )
        except BaseException:
            recorder.close()
            raise
        self.log = log = RecorderFlightLog(recorder, tlog)
        self.trace = trace = new_trace(plan, v)
        self.mission = v.build_mission()
        self.core = core = RecordingCore(v.core, self.mission, log)
        if plan.uwb is not None and plan.uwb.compare_trackers and len(plan.vehicles) > 1:
            core.shadows = ShadowTrackers(v.core.peers, v.sysid, v.core.peer_ids)
        self.ranging: RunRanging | None = None  # set by _ranging once every vehicle's flight exists
        self._next_peer_s = 0.0
        faults = plan.faults_of(v.sysid)
        self.schedule = FaultSchedule(faults, v.target_ne_m, plan.climb_alt_m)
        link_faults = any(FAULT_KINDS[f.kind].link for f in faults)
        self.shaper = LinkShaper(self.schedule, v.link_seed) if link_faults else None
        self.tracer = VehicleTracer(trace, plan.record_every_s)
        self.state: dict[str, str | float] = {"phase": "", "safety": "", "failed": "", "next_loc_s": 0.0}
        self.peers = VehiclePeers(plan, v, bus, core, log, self.clock) if bus is not None else None
        self.forger: PeerForger | None = None
        if any(f.kind == "peer_forgery" for f in faults):
            if bus is None:
                raise ValueError("a peer_forgery fault needs a run of several vehicles (a peer link)")
            starts = [x.start_ned_m for x in plan.vehicles]
            centre = (
                sum(p[0] for p in starts) / len(starts),
                sum(p[1] for p in starts) / len(starts),
                -plan.climb_alt_m,
            )
            roster = [x.sysid for x in plan.vehicles]
            self.forger = PeerForger(bus, SWARM_NAME, roster, v.sysid, swarm_key(plan), plan.seed, centre)
        self.daemon = LockstepDaemon(
            bench,
            v.sysid,
            core,
            tick_hz=plan.tick_hz,
            on_tick=self.on_tick,
            before_tick=self.peers.before_tick if self.peers is not None else None,
            clock=self.local_ns if self.own_clock else None,
        )
        self.daemon.link = BenchLink(self.daemon.link, bench, self.shaper, log)
        self.camera = LockstepVision(bench, v.sysid, v.camera) if v.camera is not None else None
        self.seen_text = 0
        self.finished = False
        self.kill_local_s: float | None = None  # the kill on this core's clock (its flight log's)

    def local_ns(self, sim_ns: int) -> int:
        """This companion's clock at a sim time, in steps of 4 us: what a tlog stamp holds exactly (its
        two low bits carry the direction), so the replay feeds its core at the times this one was fed."""
        return (self.clock.local(sim_ns) + 2000) // 4000 * 4000

    def now_ns(self) -> int:
        """Now on this vehicle's core clock."""
        sim_ns = round(self.bench.t_s * NS)
        return self.local_ns(sim_ns) if self.own_clock else sim_ns

    def sim_s(self, local_ns: int) -> float:
        """A core time stamp as sim seconds (the trace is on the bench's clock)."""
        return (self.clock.sim(local_ns) if self.own_clock else local_ns) / NS

    def on_tick(self, out: TickOutput) -> None:
        trace, state, log, core = self.trace, self.state, self.log, self.core
        t_s = self.sim_s(out.t_ns)
        for send in out.sends:
            core.sent_commands[MAV_CMD_FOR[send.command.kind]] = send.command
            log.command_sent(send.command, send.confirmation)
        log.tick(out, out.setpoint is not None)
        if out.setpoint is not None:
            trace.setpoints_sent += 1
        if out.phase != state["phase"]:
            log.phase(out.t_ns, out.phase, out.phase_detail)
            trace.phases.append((t_s, out.phase))
            state["phase"] = out.phase
        if out.failed:
            state["failed"] = out.failed
        if out.safety_reason != state["safety"]:
            if out.safety_reason:
                trace.safety.append((t_s, out.safety_reason))
            state["safety"] = out.safety_reason
        if self.peers is not None:
            self.peers.after_tick(out)
        if core.shadows is not None and t_s + 1e-9 >= self._next_peer_s:
            self._next_peer_s = t_s + self.plan.record_every_s
            self._record_peer_errors(t_s, out)
        if out.phase == "settle" and t_s + 1e-9 >= float(state["next_loc_s"]):
            state["next_loc_s"] = t_s + self.plan.sample_every_s
            truth = self.vehicle.truth.pos_ned_m
            (rn, re), rh = core.raw_position()
            fn, fe = out.horizontal.pos_ne_m
            trace.localization.append(
                LocalizationSample(
                    t_s,
                    (fn - truth[0], fe - truth[1], out.altitude.height_m + truth[2]),
                    (rn - truth[0], re - truth[1], rh + truth[2]),
                )
            )

    def alive(self) -> bool:
        """Whether this vehicle's daemon still runs."""
        return self.daemon.alive

    def _record_peer_errors(self, t_s: float, out: TickOutput) -> None:
        """Each tracker's relative position error of every peer, both flying (hil.bench.peer_tracks)."""
        core, shadows, own = self.core, self.core.shadows, self.core.last_own
        mine = self.vehicle.truth.pos_ned_m
        if shadows is None or own is None or -mine[2] < FLYING_M:
            return
        fused = {t.peer_id: t for t in out.peers}
        own_var = sum(own.pos_cov_m2[k][k] for k in range(3))
        for peer in core.config.peer_ids:
            theirs = self.bench.vehicle(peer).truth.pos_ned_m
            if -theirs[2] < FLYING_M:
                continue
            track = fused.get(peer)
            parts = [
                (math.nan, math.nan) if pos is None else relative_error_m(pos, own.pos_ned_m, theirs, mine)
                for pos in (
                    _pos(track),
                    _pos(shadows.broadcast.track(peer)),
                    _pos(shadows.ranging.track(peer)),
                )
            ]
            spread = math.nan if track is None else math.sqrt(track.pos_sigma_m**2 + own_var)
            sigmas = parts[0][0] / spread if spread > 0 else math.nan
            (fused_m, fused_along), (broadcast_m, broadcast_along), (ranging_m, ranging_along) = parts
            self.trace.peer_errors.append(
                PeerErrorSample(
                    t_s, peer, fused_m, broadcast_m, ranging_m, fused_along, broadcast_along, ranging_along,
                    sigmas,
                )
            )  # fmt: skip

    def flush(self) -> None:
        self.log.recorder.flush()
        self.log.tlog.flush()

    def step(self) -> None:
        """After a physics step: this vehicle's faults, camera, daemon and trace; `finished` once over.

        A finished vehicle of a swarm run keeps its daemon going (it still tells its peers where it
        stands), and nothing more is traced of it."""
        vehicle, daemon, core, trace = self.vehicle, self.daemon, self.core, self.trace
        if self.finished:
            daemon.step()
            return
        truth = vehicle.truth
        for _, fault, what in self.schedule.step(truth):
            if what != "start":
                continue
            if fault.kind == "edge_kill":
                # What a kill -9 leaves: the bag file as the writer thread last flushed it.
                snap = self.folder / KILL_SNAPSHOT
                snap.mkdir()
                shutil.copyfile(recorder_mcap(self.folder), snap / f"{KILL_SNAPSHOT}.mcap")
                daemon.kill()
                if self.peers is not None:
                    self.peers.close()
                trace.kill_t_s = truth.t_s
                self.kill_local_s = self.now_ns() / NS
            elif fault.kind == "peer_link_loss":
                if self.peers is None:
                    raise ValueError("a peer_link_loss fault needs a run of several vehicles (a peer link)")
                self.peers.cut(truth.t_s, fault.duration_s)
            elif fault.kind == "uwb_nlos_burst":
                if self.ranging is None:
                    raise ValueError("a uwb_nlos_burst fault needs a run with [uwb] ranging")
                self.ranging.nlos_burst(self.v.sysid, truth.t_s + fault.duration_s)
            elif not FAULT_KINDS[fault.kind].link:
                apply_sensor_fault(vehicle, fault, truth.t_s)
        if self.forger is not None and self.peers is not None and self.schedule.active("peer_forgery"):
            states = self.peers.sent_states
            self.forger.step(round(truth.t_s * NS), states[0] if states else None)
        if self.camera is not None and daemon.alive:
            for frame in self.camera.step(self.now_ns()):
                core.handle(frame)
        daemon.step()
        for x in core.statustext[self.seen_text :]:
            trace.statustext.append((self.sim_s(x.t_ns), x.text))
        self.seen_text = len(core.statustext)
        est: Estimates | None = None
        if daemon.last is not None:
            raw_ne, raw_h = core.raw_position()
            est = (daemon.last.horizontal.pos_ne_m, daemon.last.altitude.height_m, raw_ne, raw_h)
        ap = vehicle.autopilot
        samples = len(trace.samples)
        over = self.tracer.step(
            truth.t_s, truth.pos_ned_m, truth.vel_ned_mps, truth.on_ground, ap.armed, ap.mode_name, est
        )
        if len(trace.samples) > samples:
            # The truth beside the estimates in the bag, for replay's threshold checks.
            self.log.recorder.record_truth(self.now_ns(), truth.pos_ned_m)
        self.finished = over or vehicle.crash is not None

    def finish(self) -> None:
        trace, vehicle = self.trace, self.vehicle
        trace.faults = [(e.t_s, e.kind, e.what, e.pos_ned_m) for e in self.schedule.events]
        if vehicle.crash is not None:
            trace.crash = f"{vehicle.crash.reason} at t={vehicle.crash.t_s:.2f} s"
        trace.mission_phase = self.mission.phase
        trace.mission_failure = str(self.state["failed"])
        if not self.finished and self.bench.t_s >= self.plan.max_sim_s:
            trace.notes.append(
                f"stopped at max_sim_s {self.plan.max_sim_s} s in mission phase {self.mission.phase!r}"
            )
        truth = vehicle.truth
        self.tracer.finish(truth.on_ground, vehicle.autopilot.armed, truth.pos_ned_m)
        if self.shaper is not None:
            trace.notes.append(
                f"link shaper: lost {self.shaper.lost}, delayed {self.shaper.delayed} datagrams"
            )
        if self.camera is not None:
            trace.notes.append(self.camera.note())
        if self.peers is not None:
            trace.notes.append(self.peers.note())
            trace.peer_link = self.peers.counters()
            self.peers.close()
        if self.forger is not None:
            trace.notes.append(f"peer forger: {self.forger.sent} forged messages sent")
        if self.ranging is not None:
            trace.notes.append(self.ranging.note(self.v.sysid))
        if self.core.config.peer_ids:
            trace.notes.append(self.core.peers.tally())


def _fly(
    plan: RunPlan,
    bench: LockstepWorld,
    flights: list[VehicleFlight],
    live: RunLive | None = None,
    ranging: RunRanging | None = None,
) -> SeparationMonitor | None:
    """Step the world until every vehicle's flight is over (or max_sim_s); the monitor, with several."""
    monitor = SeparationMonitor([f.v.name for f in flights], plan.separation_m) if len(flights) > 1 else None
    vehicles = [f.vehicle for f in flights]
    flying = flights
    next_flush_s = FLUSH_INTERVAL_S
    while bench.t_s < plan.max_sim_s:
        bench.step()
        if ranging is not None:
            # Before the cores tick: a range published now is in the next tick's inputs.
            ranging.step(bench.t_s, {f.v.sysid: f.vehicle.truth.pos_ned_m for f in flights})
        if bench.t_s + 1e-9 >= next_flush_s:
            next_flush_s += FLUSH_INTERVAL_S
            for f in flying:
                f.flush()
        for f in flying:
            f.step()
        if monitor is not None:
            monitor.step(bench.t_s, [v.truth.pos_ned_m for v in vehicles])
        if live is not None:
            live.step(bench.t_s, flights, monitor)
        if all(f.finished for f in flying):
            break
    for f in flights:
        f.finish()
    by_sysid = {f.v.sysid: f.trace for f in flights}
    for f in flights:
        for rid, counts in (f.forger.expected if f.forger is not None else {}).items():
            forged = by_sysid[rid].forged
            for reason, n in counts.items():
                forged[reason] = forged.get(reason, 0) + n
    return monitor


def _pos(track: PeerTrack | None) -> Vec3 | None:
    return None if track is None else track.pos_ned_m


def recorder_mcap(run_dir: Path) -> Path:
    bag = run_dir / FLIGHT_DIR
    return bag / f"{bag.name}.mcap"
