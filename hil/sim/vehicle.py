"""One virtual vehicle: JSBSim physics, seeded sensors, the autopilot and its MAVLink server on a sim clock.

`VirtualVehicle.step()` advances exactly one physics step. Nothing in it reads the wall clock, so the
same seed, world and inputs give the same trajectory bit for bit, however fast it is driven.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
import pymap3d

from hil.errors import ConfigError
from hil.mavlink.firmware import PERSONALITIES
from hil.mavlink.geodesy import LocalOrigin
from hil.mavlink.params import ParameterStore
from hil.mavlink.px4_params import load_px4_params
from hil.mavlink.server import MavlinkServer
from hil.sim.autopilot import Autopilot
from hil.sim.dronecan_range import DroneCanRangefinder
from hil.sim.geodetic import ned_to_geodetic
from hil.sim.modes import Firmware
from hil.sim.nav import NAV_IDEAL, NAV_PAPER, NavFilter
from hil.sim.physics import MAX_DT_S, F450Physics
from hil.sim.px4 import Px4Autopilot
from hil.sim.samples import PositionFix, RangeSample
from hil.sim.sensors import SensorSuite, sensor_profile
from hil.sim.state import CrashReport, Vec3, VehicleTruth
from hil.sim.world import GustGenerator, World

log = logging.getLogger(__name__)

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware_configs"
DEFAULT_PARAMS = FIRMWARE_DIR / "ardupilot" / "f450_bench.parm"
DEFAULT_PX4_PARAMS = FIRMWARE_DIR / "px4" / "f450_bench.params"
DEFAULT_PARAMS_BY_FIRMWARE = {Firmware.ARDUPILOT: DEFAULT_PARAMS, Firmware.PX4: DEFAULT_PX4_PARAMS}


def parse_firmware(name: str, where: str) -> Firmware:
    """A firmware named in config or on the command line; ConfigError naming `where` otherwise."""
    try:
        return Firmware(name)
    except ValueError:
        known = ", ".join(f.value for f in Firmware)
        raise ConfigError(f"{where}: unknown firmware {name!r} (known: {known})") from None


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    """Everything that makes one vehicle's run reproducible."""

    sysid: int = 1
    start_ned_m: Vec3 = (0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    sensor_profile: str = "ideal"
    seed: int = 0
    # None: the bench F450's file for the firmware (DEFAULT_PARAMS_BY_FIRMWARE).
    params_path: Path | None = None
    dt_s: float = MAX_DT_S
    signing_key: bytes | None = None
    require_signing: bool = False
    # Signing timestamp to start from: 0 keeps lockstep runs repeatable; live peers need the wall clock's.
    signing_initial_timestamp: int = 0
    # The personality: ArduCopter 4.5-like (hil/sim/autopilot.py) or PX4 v1.15-like (hil/sim/px4.py).
    firmware: Firmware = Firmware.ARDUPILOT


class VirtualVehicle:
    """Physics + sensors + autopilot + MAVLink server, stepped together."""

    def __init__(
        self, world: World, config: VehicleConfig | None = None, *, can_bus: can.BusABC | None = None
    ) -> None:
        cfg = config or VehicleConfig()
        self.config = cfg
        self.world = world
        seeds = np.random.SeedSequence([cfg.seed, cfg.sysid]).spawn(3)
        lat, lon, _ = pymap3d.ned2geodetic(
            cfg.start_ned_m[0],
            cfg.start_ned_m[1],
            0.0,
            world.origin_lat_deg,
            world.origin_lon_deg,
            world.origin_alt_msl_m,
        )
        self.physics = F450Physics(
            start_ned_m=cfg.start_ned_m,
            start_lat_deg=float(lat),
            start_lon_deg=float(lon),
            ground_msl_m=world.origin_alt_msl_m,
            heading_rad=cfg.heading_rad,
            dt_s=cfg.dt_s,
        )
        profile = sensor_profile(cfg.sensor_profile)
        self.sensors = SensorSuite(world, profile, seed=int(seeds[0].generate_state(1)[0]))
        self.gusts = GustGenerator(world.wind, seed=int(seeds[1].generate_state(1)[0]))
        personality = PERSONALITIES[cfg.firmware]
        params_path = cfg.params_path or DEFAULT_PARAMS_BY_FIRMWARE[cfg.firmware]
        if cfg.firmware == Firmware.PX4:
            self.params = load_px4_params(params_path)
        else:
            self.params = ParameterStore.from_parm_file(params_path)
        sysid_param = personality.sysid_param
        if sysid_param not in self.params:
            kind = cfg.firmware.value
            raise ConfigError(f"{params_path}: no {sysid_param} (is it a {kind} parameter file?)")
        outcome = self.params.set(sysid_param, float(cfg.sysid))
        if not outcome.accepted:
            raise ConfigError(f"{params_path}: {sysid_param}={cfg.sysid} refused: {outcome.reason}")
        nav_params = NAV_IDEAL if cfg.sensor_profile == "ideal" else NAV_PAPER
        autopilot_cls = Px4Autopilot if cfg.firmware == Firmware.PX4 else Autopilot
        self.autopilot = autopilot_cls(
            sysid=cfg.sysid,
            params=self.params,
            nav=NavFilter(nav_params, np.random.default_rng(seeds[2])),
            home_geodetic=self.ned_to_geodetic,
        )
        self.params.on_change(lambda _name, _value: self.autopilot.reload_params())
        self.server = MavlinkServer(
            self.autopilot,
            self.params,
            sysid=cfg.sysid,
            signing_key=cfg.signing_key,
            require_signing=cfg.require_signing,
            signing_initial_timestamp=cfg.signing_initial_timestamp,
            origin=LocalOrigin(world.origin_lat_deg, world.origin_lon_deg, world.origin_alt_msl_m),
            personality=personality,
        )
        self.crash: CrashReport | None = None
        # The downward sonar is also a DroneCAN node when the vehicle has a CAN bus (the CAN path).
        self.can_rangefinder = DroneCanRangefinder(can_bus, node_id=42) if can_bus is not None else None

    @property
    def t_s(self) -> float:
        return self.physics.t_s

    @property
    def truth(self) -> VehicleTruth:
        return self.physics.truth

    def ned_to_geodetic(self, pos_ned_m: Vec3) -> tuple[float, float, float]:
        w = self.world
        return ned_to_geodetic(
            pos_ned_m[0], pos_ned_m[1], pos_ned_m[2], w.origin_lat_deg, w.origin_lon_deg, w.origin_alt_msl_m
        )

    def step(self) -> VehicleTruth:
        """Advance one physics step: control on the state at t, physics to t + dt, sensors, MAVLink."""
        self.control()
        return self.after_physics(self.physics.step())

    # `step` in three parts, for a world of several vehicles (hil.lockstep): each vehicle's control, then
    # every vehicle's JSBSim step back to back, then each one's sensors and MAVLink. A vehicle's step
    # reads nothing of another's, so the numbers are those of `step`; JSBSim runs 2-4x faster with its
    # code and data still in the CPU's caches from the vehicle before than after a vehicle's Python work.
    def control(self) -> None:
        """The autopilot's control on the state at t, and the wind to t + dt, into the physics."""
        dt = self.physics.dt_s
        motors = self.autopilot.update(self.physics.truth, dt)
        self.physics.set_motors(motors)
        self.physics.set_wind(self.gusts.step(dt))

    def after_physics(self, truth: VehicleTruth) -> VehicleTruth:
        """After the physics step to t + dt: crashes, sensors, MAVLink."""
        self._check_crash(truth)
        for sample in self.sensors.step(truth):
            if isinstance(sample, PositionFix):
                self.autopilot.on_position_fix(sample)
            elif isinstance(sample, RangeSample) and self.can_rangefinder is not None:
                self.can_rangefinder.publish(sample)
            self.server.publish(sample)
        if self.can_rangefinder is not None:
            self.can_rangefinder.tick(truth.t_s)
        self.server.tick(truth.t_s)
        return truth

    def run_for(self, seconds: float) -> VehicleTruth:
        """Step for a span of sim time (tests and scripted runs)."""
        n = round(seconds / self.physics.dt_s)
        truth = self.physics.truth
        for _ in range(n):
            truth = self.step()
        return truth

    def _check_crash(self, truth: VehicleTruth) -> None:
        if self.crash is not None:
            return
        report = self.physics.check_ground_crash()
        if report is None and not truth.on_ground:
            hit = self.world.contact(truth.pos_ned_m, self.physics.limits.body_radius_m)
            if hit is not None:
                report = self.physics.declare_crash(f"hit obstacle {hit}")
        if report is not None:
            self.crash = report
            log.warning("sysid %d crashed at t=%.2f s: %s", self.config.sysid, report.t_s, report.reason)
            self.autopilot.notify_crash(report.reason)
