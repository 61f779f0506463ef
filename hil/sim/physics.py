"""JSBSim's F450 quadcopter as the bench's rigid-body physics, with the crash detection JSBSim lacks."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import jsbsim

from hil.errors import SimulationError
from hil.sim.state import CrashReport, Vec3, VehicleTruth

FT = 0.3048
MAX_DT_S = 1.0 / 250.0


class _QuietLogger(jsbsim.FGLogger):
    """Swallows JSBSim's console output (banner, 'INCOMPATIBLE CFG FILE', tie failures)."""

    def set_level(self, level: object) -> None:
        pass

    def file_location(self, filename: object, line: object) -> None:
        pass

    def message(self, message: object) -> None:
        pass

    def format(self, format: object) -> None:
        pass

    def flush(self) -> None:
        pass


# JSBSim's logger is per thread: install it once in every thread that builds a model.
_quiet = threading.local()


def _silence_jsbsim() -> None:
    if not getattr(_quiet, "installed", False):
        _quiet.logger = _QuietLogger()
        jsbsim.set_logger(_quiet.logger)
        _quiet.installed = True


@dataclass(frozen=True, slots=True)
class CrashLimits:
    """When a contact stops being a landing and becomes a crash."""

    # Vertical speed at ground contact; a gentle landing is under 1 m/s, LAND_SPEED is 0.5 m/s.
    max_touchdown_down_mps: float = 3.0
    # Horizontal speed at ground contact: skidding in at this speed tips a quad over.
    max_touchdown_horizontal_mps: float = 3.0
    # Tilt while touching the ground: past this the props strike.
    max_ground_tilt_rad: float = math.radians(40.0)
    # Tilt in the air that only a tumble reaches (ANGLE_MAX is 30-45 deg).
    max_air_tilt_rad: float = math.radians(100.0)
    # Radius of the sphere used for obstacle contact (arm tip to tip is 0.45 m).
    body_radius_m: float = 0.25


class F450Physics:
    """One JSBSim F450, started on the ground at a point of the local NED frame, driven motor by motor.

    Motor order is JSBSim's engine order: [0] front right, [1] aft left, [2] front left, [3] aft right.
    """

    # Per-motor inputs are added to the model's own mixer output, which we keep at zero.
    _MOTOR_PROPS = ("fcs/cmdFR_ext_nd", "fcs/cmdAL_ext_nd", "fcs/cmdFL_ext_nd", "fcs/cmdAR_ext_nd")

    def __init__(
        self,
        *,
        start_ned_m: Vec3 = (0.0, 0.0, 0.0),
        start_lat_deg: float = 44.725801,
        start_lon_deg: float = -93.075866,
        ground_msl_m: float = 285.2111,
        heading_rad: float = 0.0,
        dt_s: float = MAX_DT_S,
        crash_limits: CrashLimits | None = None,
    ) -> None:
        if not 0.0 < dt_s <= MAX_DT_S:
            raise SimulationError(
                f"physics dt_s={dt_s}: must be in (0, {MAX_DT_S}] (the gear chatters above)"
            )
        _silence_jsbsim()
        self.dt_s = dt_s
        self.limits = crash_limits or CrashLimits()
        self._start = start_ned_m
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
        fdm.set_debug_level(0)
        if not fdm.load_model("F450"):
            raise SimulationError("JSBSim could not load aircraft/F450 from the jsbsim wheel")
        fdm.set_dt(dt_s)
        fdm["ic/lat-geod-deg"] = start_lat_deg
        fdm["ic/long-gc-deg"] = start_lon_deg
        fdm["ic/terrain-elevation-ft"] = ground_msl_m / FT
        fdm["ic/h-agl-ft"] = 0.49  # resting on its gear
        fdm["ic/psi-true-deg"] = math.degrees(heading_rad)
        for name in ("ic/u-fps", "ic/v-fps", "ic/w-fps", "ic/phi-deg", "ic/theta-deg"):
            fdm[name] = 0.0
        if not fdm.run_ic():
            raise SimulationError("JSBSim run_ic() failed for the F450")
        fdm["fcs/throttle-cmd-norm"] = 0.0
        self._fdm = fdm
        pm = fdm.get_property_manager()

        def node(name: str) -> jsbsim.FGPropertyNode:
            n = pm.get_node(name, False)
            if n is None:
                raise SimulationError(f"JSBSim F450 has no property {name!r}")
            return n

        self._n = [
            node(p)
            for p in (
                "position/from-start-neu-n-ft",
                "position/from-start-neu-e-ft",
                "position/h-agl-ft",
                "velocities/v-north-fps",
                "velocities/v-east-fps",
                "velocities/v-down-fps",
                "attitude/phi-rad",
                "attitude/theta-rad",
                "attitude/psi-rad",
                "velocities/p-rad_sec",
                "velocities/q-rad_sec",
                "velocities/r-rad_sec",
                "accelerations/a-pilot-x-ft_sec2",
                "accelerations/a-pilot-y-ft_sec2",
                "accelerations/a-pilot-z-ft_sec2",
                "gear/wow",
            )
        ]
        self._motor_nodes = [node(p) for p in self._MOTOR_PROPS]
        self._wind_nodes = [
            node(p)
            for p in ("atmosphere/wind-north-fps", "atmosphere/wind-east-fps", "atmosphere/wind-down-fps")
        ]
        self._h0_ft = self._n[2].get_double_value()
        self._t_s = 0.0
        self._motors = (0.0, 0.0, 0.0, 0.0)
        self.crash: CrashReport | None = None
        self._was_on_ground = True
        self._truth = self._read()

    @property
    def t_s(self) -> float:
        return self._t_s

    @property
    def truth(self) -> VehicleTruth:
        return self._truth

    def set_motors(self, cmd: tuple[float, float, float, float]) -> None:
        """Normalised motor commands in [0, 1] (JSBSim clips and applies them one step late)."""
        if self.crash is not None:
            cmd = (0.0, 0.0, 0.0, 0.0)
        self._motors = cmd
        for n, c in zip(self._motor_nodes, cmd, strict=True):
            n.set_double_value(c)

    def set_wind(self, wind_ned_mps: Vec3) -> None:
        """The air's velocity in NED (where it blows to), gusts included."""
        for n, w in zip(self._wind_nodes, wind_ned_mps, strict=True):
            n.set_double_value(w / FT)

    def step(self) -> VehicleTruth:
        """Advance one dt. A crashed vehicle no longer moves: JSBSim's answer to an impact is unphysical."""
        if self.crash is not None:
            self._t_s += self.dt_s
            t = self._truth
            self._truth = VehicleTruth(
                self._t_s,
                t.pos_ned_m,
                (0.0, 0.0, 0.0),
                (0.0, 0.0, -9.80665),
                t.euler_rad,
                (0.0, 0.0, 0.0),
                True,
                (0.0, 0.0, 0.0, 0.0),
            )
            return self._truth
        if not self._fdm.run():
            raise SimulationError(f"JSBSim stopped at t={self._t_s:.3f} s")
        self._t_s += self.dt_s
        self._truth = self._read()
        return self._truth

    def declare_crash(self, reason: str) -> CrashReport:
        """Mark the vehicle crashed (used for obstacle contact, which JSBSim does not know about)."""
        if self.crash is None:
            t = self._truth
            self.crash = CrashReport(t.t_s, reason, t.pos_ned_m, math.hypot(*t.vel_ned_mps))
        return self.crash

    def check_ground_crash(self) -> CrashReport | None:
        """Apply the crash limits to the current state; returns the report when this step crashed."""
        if self.crash is not None:
            return None
        t = self._truth
        lim = self.limits
        tilt = math.acos(max(-1.0, min(1.0, math.cos(t.euler_rad[0]) * math.cos(t.euler_rad[1]))))
        reason = None
        if t.on_ground:
            vn, ve, vd = t.vel_ned_mps
            if not self._was_on_ground and vd > lim.max_touchdown_down_mps:
                reason = f"hit the ground at {vd:.1f} m/s down (limit {lim.max_touchdown_down_mps})"
            elif not self._was_on_ground and math.hypot(vn, ve) > lim.max_touchdown_horizontal_mps:
                reason = (
                    f"hit the ground at {math.hypot(vn, ve):.1f} m/s horizontally "
                    f"(limit {lim.max_touchdown_horizontal_mps})"
                )
            elif tilt > lim.max_ground_tilt_rad:
                reason = f"tipped over on the ground (tilt {math.degrees(tilt):.0f} deg)"
        elif tilt > lim.max_air_tilt_rad:
            reason = f"tumbled in the air (tilt {math.degrees(tilt):.0f} deg)"
        elif t.pos_ned_m[2] > 0.05:
            reason = f"went {t.pos_ned_m[2]:.2f} m below the ground"
        self._was_on_ground = t.on_ground
        return self.declare_crash(reason) if reason else None

    def _read(self) -> VehicleTruth:
        v = [n.get_double_value() for n in self._n]
        n0, e0, d0 = self._start
        return VehicleTruth(
            t_s=self._t_s,
            pos_ned_m=(n0 + v[0] * FT, e0 + v[1] * FT, d0 - (v[2] - self._h0_ft) * FT),
            vel_ned_mps=(v[3] * FT, v[4] * FT, v[5] * FT),
            specific_force_body_mps2=(v[12] * FT, v[13] * FT, v[14] * FT),
            euler_rad=(v[6], v[7], v[8]),
            rates_body_rps=(v[9], v[10], v[11]),
            on_ground=v[15] > 0.5,
            motor_cmd=self._motors,
        )
