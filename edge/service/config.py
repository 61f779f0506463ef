"""The daemon's one config file (`edge run --config FILE.toml`): TOML parsed into frozen dataclasses at start.

Sections (the keys of each are the fields of the dataclass named, so the schema cannot drift from the
code; `edge check-config` validates a file without flying):

    [link]        LinkConfig                   required
    [origin]      OriginConfig                 required
    [mission]     kind + that mission's params required (MISSIONS: kind -> params dataclass):
                  "fixed_point_landing" (FixedPointLandingParams), "navigation" (NavigationMissionParams;
                  the policy file is loaded and checked against policy_sha256 at start) or "swarm_targets"
                  (SwarmTargetsParams; with [swarm] its assigner is the swarm's auction, and its search
                  strips must be the roster's) or "exploration" (ExplorationMissionParams, needs [mapping];
                  with [swarm] and split_frontiers, the default, it splits the frontiers with the roster's
                  peers by their tracks: edge.mapping.sharing.FrontierSplit). The map's frontier
                  viewpoints are then placed for it as on the benches (EdgeConfig.map_frontiers: its
                  height's band; camera_viewpoints = true, which needs [mapping.depth]: the camera's, yawed)
                  or "swarm_navigation" (SwarmNavigationParams, needs [swarm]: one goal per roster vehicle,
                  allocated by a Hungarian on the peer tracks, then flown by the single-agent or swarm
                  policy file or the tuned planner; edge.core.missions.swarm_navigation)
    [safety]      SafetyParams + on_sigterm, handover_timeout_s
    [estimation]  position_source, [estimation.altitude] AltitudeFilterParams,
                  [estimation.horizontal] HorizontalFilterParams, [estimation.peers] PeerTrackerParams
                  (the peer tracks of a swarm's daemon) (overrides of the defaults)
    [log]         LogConfig                    required
    [can]         CanConfig                    optional: only when a DroneCAN rangefinder is wired
    [service]     ServiceConfig                tick and heartbeat rates, tick budget
    [perception]  edge.perception.runtime.PerceptionConfig   optional: absent, the daemon flies without
                  vision. The model file is checked against model_sha256 and loaded at start.
    [swarm]       edge.swarm.config.SwarmConfig   optional: absent, the daemon flies one vehicle alone.
                  roster is an array of ids or of tables {id, endpoint}; every endpoint (listen, connect,
                  roster) is a zenoh locator checked here; the key file is read here.
    [uwb]         UwbConfig                    optional, needs [swarm]: the UWB ranging radio (a serial
                  stream of edge.links.uwb frames) whose ranges to the roster's vehicles go to the core.
    [live]        edge.live.config.LiveConfig  optional: the live view, a Foxglove WebSocket server (port,
                  host, rate_hz, name) with the vehicle's pose, its peer tracks and its separation filter.
    [mapping]     edge.mapping.config.MappingConfig  optional: the occupancy map built off the control
                  path (box, resolution, memory pool, view and snapshot periods, map file, and
                  [mapping.depth] the depth camera); the box and pool are checked against each other here.

Every problem in the file is reported at once, one line each, naming the file, the key path and what
was expected; an unknown key or value gets "did you mean ...?". Relative paths are taken relative to
the config file's directory, so a config and its key file travel together. The verbatim text and its
sha256 go into every flight log.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from edge.core.allocation.cost import CostModel, CostParams
from edge.core.allocation.paths import PathPlanner
from edge.core.estimation import AltitudeFilterParams, GeodeticOrigin, HorizontalFilterParams
from edge.core.estimation.peers import PeerTrackerParams
from edge.core.missions.base import Mission
from edge.core.missions.exploration import (
    ExplorationMissionParams,
    exploration_frontiers,
    exploration_mission,
)
from edge.core.missions.landing import FixedPointLanding, FixedPointLandingParams
from edge.core.missions.local_targets import LocalGreedyAssigner
from edge.core.missions.navigation import NavigationMission, NavigationMissionParams
from edge.core.missions.swarm_assigner import SwarmAssigner
from edge.core.missions.swarm_navigation import (
    CONTROLLERS,
    SwarmNavigation,
    SwarmNavigationError,
    SwarmNavigationParams,
    check_goals,
    load_controller,
)
from edge.core.missions.swarm_targets import SwarmTargets, SwarmTargetsParams
from edge.core.pipeline import CoreConfig
from edge.core.safety import SafetyParams
from edge.core.types import VehicleMode
from edge.links.firmware import FIRMWARE_CHOICES, Firmware
from edge.links.transport import TransportError, parse_url
from edge.live.config import LIVE_RULES, LiveConfig
from edge.mapping.config import DEPTH_RULES, MAPPING_RULES, DepthCameraConfig, MappingConfig
from edge.mapping.diffs import refresh_runs
from edge.mapping.occupancy import MapError, OccupancyMap
from edge.policy.errors import PolicyHashError, PolicyLoadError
from edge.service.validation import (
    Rule,
    Validator,
    between,
    choice,
    did_you_mean,
    field_default,
    non_negative,
    open_interval,
    positive,
    toml_type,
)
from edge.swarm.config import EndpointError, RosterEntry, SwarmConfig, parse_endpoint

if TYPE_CHECKING:
    from edge.mapping.builder import FrontierSettings
    from edge.mapping.feed import MapFeed

    # Imported when a [perception] section is parsed: cv2 and onnxruntime load only for a daemon that sees.
    from edge.perception.runtime import PerceptionConfig

# The SIGTERM handover's modes as the core names them (edge.core.types.VehicleMode: HOLD, LAND); the link
# maps them to each firmware's (ArduPilot LOITER / LAND, PX4 AUTO.LOITER / AUTO.LAND).
HANDOVER_MODES: Final[Mapping[str, int]] = {"LOITER": VehicleMode.HOLD, "LAND": VehicleMode.LAND}
POSITION_SOURCES: Final = ("fused", "raw")


class ConfigError(Exception):
    """The config file cannot be used; the message has one line per problem, each naming file and key."""


# ----------------------------------------------------------------------------- sections
@dataclass(frozen=True, slots=True)
class LinkConfig:
    """The MAVLink link to the flight controller."""

    url: str
    """udpin://HOST:PORT, udpout://HOST:PORT, tcpout://HOST:PORT or serial:///dev/ttyX:BAUD."""
    signing_key_file: Path | None = None
    """MAVLink 2 signing key (32 raw bytes, 64 hex digits or a passphrase line); absent: unsigned."""
    target_sysid: int | None = None
    """The autopilot's sysid; absent: the first autopilot heard."""
    companion_sysid: int = 1
    """This computer's sysid (MAVLink convention: the vehicle's own; compid is 191)."""
    link_timeout_s: float = 3.0
    """The link is lost after this long without an autopilot HEARTBEAT (MAVSDK: 3 s)."""
    reconnect_min_s: float = 0.25
    """First back-off of a stream link (tcpout, serial) that went away; doubles up to reconnect_max_s."""
    reconnect_max_s: float = 5.0
    firmware: str = "auto"
    """The flight controller's firmware: "ardupilot", "px4", or "auto" (from its HEARTBEAT). A HEARTBEAT
    that disagrees with a configured firmware, or names one the daemon cannot fly, is logged and the vehicle
    is never commanded (edge.links.firmware)."""

    @property
    def firmware_or_none(self) -> Firmware | None:
        return None if self.firmware == "auto" else Firmware(self.firmware)


@dataclass(frozen=True, slots=True)
class OriginConfig:
    """The local NED frame's origin (the arena's localisation point 1) and the take-off ground's altitude."""

    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    ground_alt_msl_m: float | None = None
    """MSL altitude of the ground the vehicle takes off from; absent: alt_msl_m."""

    def geodetic(self) -> GeodeticOrigin:
        return GeodeticOrigin(self.lat_deg, self.lon_deg, self.alt_msl_m)

    @property
    def ground_m(self) -> float:
        return self.alt_msl_m if self.ground_alt_msl_m is None else self.ground_alt_msl_m


@dataclass(frozen=True, slots=True)
class MissionKind:
    """A mission the config can name: its parameter dataclass and how to build it."""

    params_type: type[Any]
    build: Callable[[Any, SwarmConfig | None], Mission]
    """(params, the [swarm] section or None) -> the mission."""


def _navigation(params: NavigationMissionParams) -> Mission:
    """The navigation mission; its policy was checked at parse time, so a failure now is a changed file."""
    try:
        return NavigationMission(params)
    except PolicyHashError as exc:
        raise ConfigError(
            f"mission.policy_sha256: {exc} (the file changed after the config was read)"
        ) from None
    except PolicyLoadError as exc:
        raise ConfigError(
            f"mission.policy_path: {exc} (the file changed after the config was read)"
        ) from None


def _swarm_targets(params: SwarmTargetsParams, swarm: SwarmConfig | None) -> Mission:
    """The swarm target mission. With the auction (`assigner` "auction", or "auto" with a [swarm]
    section) its assigner is the swarm's `SwarmAssigner`: the shared target map and the consensus auction,
    carried by the daemon's peer link, costs as straight-line flight times at the cruise speed (the
    daemon's config names no obstacles); else `LocalGreedyAssigner`, each vehicle on its own detections."""
    if params.assigner == "greedy" or (params.assigner == "auto" and swarm is None):
        return SwarmTargets(params, LocalGreedyAssigner())
    if swarm is None:  # pragma: no cover - refused at parse time (_swarm_targets_checks)
        raise ConfigError("mission.assigner: 'auction' needs a [swarm] section")
    costs = CostModel(PathPlanner(()), CostParams(cruise_speed_mps=params.cruise_speed_mps))
    return SwarmTargets(params, SwarmAssigner(swarm.vehicle_id, swarm.ids, costs))


def _swarm_navigation(params: SwarmNavigationParams, swarm: SwarmConfig | None) -> Mission:
    """The swarm navigation mission of this vehicle of the [swarm] roster (refused without one at parse
    time); its files were checked at parse time, so a failure now is a changed file."""
    if swarm is None:  # pragma: no cover - refused at parse time (_swarm_navigation_checks)
        raise ConfigError("mission.kind: 'swarm_navigation' needs a [swarm] section")
    try:
        return SwarmNavigation(params, swarm.vehicle_id, swarm.ids)
    except SwarmNavigationError as exc:
        raise ConfigError(
            f"mission.{exc.field}: {exc} (the file changed after the config was read)"
        ) from None


def _exploration(params: ExplorationMissionParams, swarm: SwarmConfig | None) -> Mission:
    """The exploration mission; with a [swarm] of more than one vehicle and `split_frontiers`, it takes
    its share of the frontiers first (`FrontierSplit` by the peer tracks the core hands it)."""
    if swarm is None:
        return exploration_mission(params)
    return exploration_mission(params, swarm.vehicle_id, swarm.ids)


def _fixed(build: Callable[[Any], Mission]) -> Callable[[Any, SwarmConfig | None], Mission]:
    """A mission that flies alone whatever the [swarm] section says."""
    return lambda params, swarm: build(params)


MISSIONS: Final[Mapping[str, MissionKind]] = {
    "fixed_point_landing": MissionKind(FixedPointLandingParams, _fixed(FixedPointLanding)),
    "navigation": MissionKind(NavigationMissionParams, _fixed(_navigation)),
    "swarm_targets": MissionKind(SwarmTargetsParams, _swarm_targets),
    "exploration": MissionKind(ExplorationMissionParams, _exploration),
    "swarm_navigation": MissionKind(SwarmNavigationParams, _swarm_navigation),
}


@dataclass(frozen=True, slots=True)
class MissionConfig:
    kind: str
    params: Any  # MISSIONS[kind].params_type

    def build(self, swarm: SwarmConfig | None = None) -> Mission:
        """The mission; `swarm` the config's [swarm] section (EdgeConfig.build_mission passes it)."""
        return MISSIONS[self.kind].build(self.params, swarm)


@dataclass(frozen=True, slots=True)
class SafetyConfig:
    """The core's SafetyParams, and what the daemon does with the vehicle when it is told to stop."""

    params: SafetyParams = field(default_factory=SafetyParams)
    on_sigterm: str = "LOITER"
    """Mode the vehicle is handed over in on SIGTERM: LOITER or LAND."""
    handover_timeout_s: float = 5.0
    """How long to wait for the autopilot's ACK of the handover mode."""

    @property
    def handover_mode(self) -> int:
        return HANDOVER_MODES[self.on_sigterm]


@dataclass(frozen=True, slots=True)
class EstimationConfig:
    position_source: str = "fused"
    """"fused" flies on the Kalman estimates; "raw" on the last positioning fix alone (a baseline)."""
    altitude: AltitudeFilterParams = field(default_factory=AltitudeFilterParams)
    horizontal: HorizontalFilterParams = field(default_factory=HorizontalFilterParams)
    peers: PeerTrackerParams = field(default_factory=PeerTrackerParams)
    """The peer tracker's (a swarm's daemon; with [uwb] its max_range_m is the radio's)."""


@dataclass(frozen=True, slots=True)
class LogConfig:
    directory: Path
    """Each flight writes `<UTC time>/` (the MCAP bag) and `<UTC time>.tlog` here."""
    flush_interval_s: float = 1.0
    """What was recorded is handed to the OS at least this often (what a kill -9 can lose)."""


@dataclass(frozen=True, slots=True)
class CanConfig:
    """A python-can bus for the DroneCAN rangefinder path."""

    interface: str
    """A python-can interface `edge.links.can_link` supports: socketcan, slcan, virtual, udp_multicast."""
    channel: str
    bitrate: int | None = None
    """Set by socketcan and slcan; absent: the interface's own (`ip link set can0 type can bitrate ...`)."""


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    tick_hz: float = 50.0
    heartbeat_hz: float = 1.0
    tick_budget_s: float = 0.05
    """A core tick that takes longer overran: its setpoint is stale and is not sent."""


#: Link URL schemes a ranging radio is read through: a byte stream.
UWB_SCHEMES: Final = ("serial", "tcpout")


@dataclass(frozen=True, slots=True)
class UwbConfig:
    """The UWB two-way-ranging radio (its frame format: edge.links.uwb); its ranges go to the core."""

    url: str
    """serial:///dev/ttyUSB1:921600, or tcpout://HOST:PORT for a radio behind a serial-to-TCP bridge."""
    max_range_m: float = 60.0
    """The radio's reach: a longer range is dropped and counted, by the driver and by the peer tracker."""
    radio_ids: Mapping[int, int] = field(default_factory=dict)
    """Vehicle id -> the id its radio reports, for radios whose id is not their vehicle's
    (`radio_ids = {2 = 0x0102, 3 = 0x0103}`); every other vehicle's radio reports its vehicle id."""
    reconnect_min_s: float = 0.25
    """First back-off of a radio that went away (unplugged); doubles up to reconnect_max_s."""
    reconnect_max_s: float = 5.0


@dataclass(frozen=True, slots=True)
class EdgeConfig:
    path: Path
    text: str
    sha256: str
    link: LinkConfig
    origin: OriginConfig
    mission: MissionConfig
    log: LogConfig
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    can: CanConfig | None = None
    perception: PerceptionConfig | None = None
    swarm: SwarmConfig | None = None
    uwb: UwbConfig | None = None
    live: LiveConfig | None = None
    mapping: MappingConfig | None = None

    def build_mission(self) -> Mission:
        """The mission the daemon flies, with the swarm's roster where it needs it (the target auction)."""
        return self.mission.build(self.swarm)

    def map_frontiers(self) -> FrontierSettings | None:
        """Where the map's frontier viewpoints go for the mission: the exploration mission's flight band
        and, with `camera_viewpoints`, the [mapping.depth] camera's viewpoints (yawed), exactly as the
        benches build their maps (`edge.core.missions.exploration.exploration_frontiers`); None for
        another mission or without [mapping]."""
        params, mapping = self.mission.params, self.mapping
        if not isinstance(params, ExplorationMissionParams) or mapping is None:
            return None
        camera = mapping.depth.camera() if mapping.depth is not None else None
        return exploration_frontiers(params, camera)

    def start_map_feed(self, *, threaded: bool = True) -> MapFeed:
        """The daemon's map of [mapping] (ConfigError without one): its thread (`threaded`; else stepped),
        shared with the peers when there is a [swarm], its frontiers the mission's (`map_frontiers`).
        MapError when the prior map file changed since the config was read."""
        from edge.mapping.feed import start_map_feed

        if self.mapping is None:
            raise ConfigError("mapping: no enabled [mapping] section: the daemon builds no map")
        return start_map_feed(
            self.mapping, threaded=threaded, share=self.swarm is not None, frontiers=self.map_frontiers()
        )

    def core_config(self) -> CoreConfig:
        """The core's config; with a [swarm] section it knows its own id and its peers' (the roster
        without itself), else it flies alone and refuses every peer input as from an unknown vehicle."""
        swarm = self.swarm
        vehicle_id = swarm.vehicle_id if swarm is not None else 1
        peer_ids = tuple(i for i in swarm.ids if i != vehicle_id) if swarm is not None else ()
        peers = self.estimation.peers
        if self.uwb is not None:
            # The tracker refuses what the radio cannot measure, as the driver does.
            peers = replace(peers, max_range_m=self.uwb.max_range_m)
        return CoreConfig(
            origin=self.origin.geodetic(),
            ground_alt_msl_m=self.origin.ground_m,
            position_source=self.estimation.position_source,
            link_timeout_s=self.link.link_timeout_s,
            altitude=self.estimation.altitude,
            horizontal=self.estimation.horizontal,
            safety=self.safety.params,
            vehicle_id=vehicle_id,
            peer_ids=peer_ids,
            peers=peers,
        )


SECTIONS: Final = (
    "link",
    "origin",
    "mission",
    "safety",
    "estimation",
    "log",
    "can",
    "service",
    "perception",
    "swarm",
    "uwb",
    "live",
    "mapping",
)
REQUIRED_SECTIONS: Final = ("link", "origin", "mission", "log")


# ----------------------------------------------------------------------------- value rules
_SYSID = between(1, 255)
# Checks beyond the type, per (dataclass, field). Numbers are always required to be finite.
FIELD_RULES: Final[Mapping[tuple[type[Any], str], Rule]] = {
    (LinkConfig, "target_sysid"): _SYSID,
    (LinkConfig, "companion_sysid"): _SYSID,
    (LinkConfig, "link_timeout_s"): positive,
    (LinkConfig, "reconnect_min_s"): positive,
    (LinkConfig, "reconnect_max_s"): positive,
    (LinkConfig, "firmware"): choice(FIRMWARE_CHOICES),
    (OriginConfig, "lat_deg"): between(-90.0, 90.0),
    (OriginConfig, "lon_deg"): between(-180.0, 180.0),
    (OriginConfig, "alt_msl_m"): between(-500.0, 9000.0),
    (OriginConfig, "ground_alt_msl_m"): between(-500.0, 9000.0),
    (FixedPointLandingParams, "climb_alt_m"): positive,
    (FixedPointLandingParams, "cruise_speed_mps"): positive,
    (FixedPointLandingParams, "position_gain_per_s"): positive,
    (FixedPointLandingParams, "arrive_radius_m"): positive,
    (FixedPointLandingParams, "settle_s"): non_negative,
    (FixedPointLandingParams, "descent_speed_mps"): positive,
    (FixedPointLandingParams, "slow_descent_speed_mps"): positive,
    (FixedPointLandingParams, "slow_below_m"): non_negative,
    (FixedPointLandingParams, "handover_height_m"): non_negative,
    (FixedPointLandingParams, "height_gain_per_s"): positive,
    (FixedPointLandingParams, "command_attempts"): between(1, 100),
    (FixedPointLandingParams, "pad_min_height_m"): positive,
    (FixedPointLandingParams, "pad_max_offset_m"): positive,
    (FixedPointLandingParams, "pad_angle_sigma_rad"): positive,
    (FixedPointLandingParams, "pad_drift_sigma_mps"): positive,
    (SafetyParams, "max_speed_mps"): positive,
    (SafetyParams, "max_climb_mps"): positive,
    (SafetyParams, "max_descent_mps"): positive,
    (SafetyParams, "fence_max_height_m"): positive,
    (SafetyParams, "unhealthy_hold_s"): non_negative,
    (SafetyConfig, "on_sigterm"): choice(HANDOVER_MODES),
    (SafetyConfig, "handover_timeout_s"): positive,
    (EstimationConfig, "position_source"): choice(POSITION_SOURCES),
    (LogConfig, "flush_interval_s"): positive,
    (CanConfig, "bitrate"): between(10_000, 8_000_000),
    (ServiceConfig, "tick_hz"): between(1.0, 1000.0),
    (ServiceConfig, "heartbeat_hz"): between(0.2, 50.0),
    (ServiceConfig, "tick_budget_s"): positive,
    (NavigationMissionParams, "altitude_m"): positive,
    (SwarmNavigationParams, "controller"): choice(CONTROLLERS),
    (SwarmNavigationParams, "altitude_m"): positive,
    (SwarmNavigationParams, "arrive_radius_m"): positive,
    (SwarmNavigationParams, "align_s"): non_negative,
    (SwarmNavigationParams, "max_hold_s"): positive,
    (SwarmNavigationParams, "max_loop_recoveries"): between(0, 100),
    (SwarmNavigationParams, "max_allocate_s"): positive,
    (SwarmNavigationParams, "allocate_settle_s"): non_negative,
    (SwarmNavigationParams, "land_within_m"): non_negative,
    (SwarmNavigationParams, "centre_speed_mps"): positive,
    (SwarmNavigationParams, "centre_stopped_mps"): positive,
    (SwarmNavigationParams, "centre_timeout_s"): positive,
    (SwarmNavigationParams, "command_attempts"): between(1, 100),
    (NavigationMissionParams, "height_gain_per_s"): positive,
    (NavigationMissionParams, "align_s"): non_negative,
    (NavigationMissionParams, "initial_heading_rad"): between(-2.0 * math.pi, 2.0 * math.pi),
    (NavigationMissionParams, "arrive_radius_m"): positive,
    (NavigationMissionParams, "max_hold_s"): positive,
    (NavigationMissionParams, "scan_max_age_s"): positive,
    (NavigationMissionParams, "ranger_bridge_s"): non_negative,
    (NavigationMissionParams, "command_attempts"): between(1, 100),
    (NavigationMissionParams, "max_loop_recoveries"): between(0, 100),
    (NavigationMissionParams, "loop_turn_rad"): positive,
    (NavigationMissionParams, "loop_progress_m"): positive,
    (NavigationMissionParams, "loop_recover_s"): positive,
    (NavigationMissionParams, "loop_approach_m"): non_negative,
    (NavigationMissionParams, "loop_approach_mps"): positive,
    (NavigationMissionParams, "loop_approach_clear_m"): positive,
    (NavigationMissionParams, "velocity_lead_gain"): non_negative,
    (NavigationMissionParams, "time_scale"): between(1e-3, 1.0),
}


def _section(p: Validator, doc: Mapping[str, Any], name: str, cls: type[Any]) -> Any:
    return p.section(cls, p.table(doc, name), name)


def _link(p: Validator, doc: Mapping[str, Any]) -> LinkConfig | None:
    link: LinkConfig | None = _section(p, doc, "link", LinkConfig)
    if link is None:
        return None
    try:
        parse_url(link.url)
    except TransportError as exc:
        p.error("link.url", str(exc))
    if link.reconnect_min_s > link.reconnect_max_s:
        p.error(
            "link.reconnect_min_s",
            f"{link.reconnect_min_s} is above link.reconnect_max_s {link.reconnect_max_s}",
        )
    if link.signing_key_file is not None and not link.signing_key_file.is_file():
        p.error("link.signing_key_file", f"no such file: {link.signing_key_file}")
    return link


def _mission(p: Validator, doc: Mapping[str, Any], check_files: bool = True) -> MissionConfig | None:
    table = p.table(doc, "mission")
    if table is None:
        return None
    kind = table.get("kind")
    if not isinstance(kind, str):
        got = "missing" if kind is None else f"got {toml_type(kind)} {kind!r}"
        p.error("mission.kind", f"expected one of {', '.join(map(repr, MISSIONS))}; {got}")
        return None
    spec = MISSIONS.get(kind)
    if spec is None:
        p.error(
            "mission.kind",
            f"unknown mission {kind!r}{did_you_mean(kind, MISSIONS)}; known: {', '.join(MISSIONS)}",
        )
        return None
    p.check_keys(table, ["kind", *(f.name for f in fields(spec.params_type))], "mission")
    rules: dict[str, Rule] | None = None
    if spec.params_type is NavigationMissionParams:
        rules = {"policy_sha256": _sha256_hex}
    elif spec.params_type is SwarmNavigationParams:
        rules = {"policy_sha256": _sha256_hex, "swarm_policy_sha256": _sha256_hex}
    values = p.fill(spec.params_type, table, "mission", rules=rules)
    params = p.construct(spec.params_type, values, "mission")
    if params is None:
        return None
    if isinstance(params, NavigationMissionParams) and check_files:
        _check_policy(p, params)
    if isinstance(params, FixedPointLandingParams) and params.handover_height_m >= params.climb_alt_m:
        p.error(
            "mission.handover_height_m",
            f"{params.handover_height_m} must be below mission.climb_alt_m {params.climb_alt_m}",
        )
    return MissionConfig(kind, params)


def _safety(p: Validator, doc: Mapping[str, Any]) -> SafetyConfig | None:
    table = p.table(doc, "safety")
    if table is None:
        return SafetyConfig()
    own = [f.name for f in fields(SafetyConfig) if f.name != "params"]
    p.check_keys(table, [*(f.name for f in fields(SafetyParams)), *own], "safety")
    params: SafetyParams | None = p.construct(SafetyParams, p.fill(SafetyParams, table, "safety"), "safety")
    rest = p.fill(SafetyConfig, table, "safety", skip=("params",))
    if params is None or rest is None:
        return None
    for axis in ("n", "e"):
        lo, hi = getattr(params, f"fence_{axis}_min_m"), getattr(params, f"fence_{axis}_max_m")
        if lo >= hi:
            p.error(f"safety.fence_{axis}_min_m", f"{lo} must be below safety.fence_{axis}_max_m {hi}")
    return SafetyConfig(params, **rest)


def _estimation(p: Validator, doc: Mapping[str, Any]) -> EstimationConfig | None:
    table = p.table(doc, "estimation")
    if table is None:
        return EstimationConfig()
    p.check_keys(table, [f.name for f in fields(EstimationConfig)], "estimation")
    rest = p.fill(EstimationConfig, table, "estimation", skip=("altitude", "horizontal", "peers"))
    parts: dict[str, Any] = {}
    for name, cls in (
        ("altitude", AltitudeFilterParams),
        ("horizontal", HorizontalFilterParams),
        ("peers", PeerTrackerParams),
    ):
        sub = p.table(table, name, "estimation")
        if sub is None:
            continue
        where = f"estimation.{name}"
        p.check_keys(sub, [f.name for f in fields(cls)], where)
        parts[name] = p.construct(cls, p.fill(cls, sub, where), where)
    if rest is None or any(v is None for v in parts.values()):
        return None
    return EstimationConfig(**rest, **parts)


def _can(p: Validator, doc: Mapping[str, Any]) -> CanConfig | None:
    can: CanConfig | None = _section(p, doc, "can", CanConfig)
    if can is None:
        return None
    from edge.links.can_link import INTERFACES

    if can.interface not in INTERFACES:
        p.error(
            "can.interface",
            f"unsupported python-can interface {can.interface!r}{did_you_mean(can.interface, INTERFACES)}; "
            f"expected one of: {', '.join(INTERFACES)}",
        )
    if not can.channel.strip():
        p.error("can.channel", "expected a channel name (e.g. 'can0'), got an empty string")
    return can


# ----------------------------------------------------------------------------- [perception]
def _sha256_hex(v: str) -> str | None:
    s = v.strip().lower()
    return None if len(s) == 64 and all(c in "0123456789abcdef" for c in s) else "64 hex digits (a sha256)"


def _class_names(v: tuple[str, ...]) -> str | None:
    if not v or any(not n.strip() for n in v):
        return "a non-empty array of non-empty class names, in the model's output order"
    if len(set(v)) != len(v):
        dup = sorted({n for n in v if v.count(n) > 1})
        return f"unique class names (repeated: {', '.join(dup)})"
    return None


_PERCEPTION_RULES: Final[Mapping[str, Rule]] = {
    "model_sha256": _sha256_hex,
    "class_names": _class_names,
    "conf_threshold": open_interval(0.0, 1.0),
    "iou_threshold": open_interval(0.0, 1.0),
    "frame_size": lambda v: None if min(v) >= 8 else "[width, height], each >= 8 pixels",
    "hfov_rad": open_interval(0.05, 3.0),
    "known_size_m": lambda v: (
        None if all(x > 0 for x in v.values()) else "a table of positive sizes in metres, by class"
    ),
    "stall_timeout_s": positive,
    "read_timeout_s": positive,
    "open_timeout_s": positive,
    "reopen_min_s": positive,
    "reopen_max_s": positive,
    "threads": between(1, 64),
    "max_rate_hz": between(0.0, 120.0),
    "cpu_budget": between(0.0, 1.0),
}


def _camera_source(p: Validator, raw: object, check_files: bool) -> str | None:
    """The source as the runtime takes it: an index or URL as written, a file relative to the config."""
    from edge.perception.camera import parse_source
    from edge.perception.types import PerceptionConfigError

    where = "perception.source"
    if isinstance(raw, int) and not isinstance(raw, bool):
        raw = str(raw)  # `source = 0`: a device index
    if not isinstance(raw, str):
        p.error(
            where, f"expected a device index, a device path, a file or a URL; got {toml_type(raw)} {raw!r}"
        )
        return None
    s = raw.strip()
    try:
        if not s or "://" in s or s.lstrip("-").isdigit():
            parse_source(s)  # index and URL checks touch nothing outside
        elif not s.startswith("/dev/"):
            path = Path(s).expanduser()
            s = str(path if path.is_absolute() else (p.base_dir / path).resolve())
            if check_files:
                parse_source(s)
    except PerceptionConfigError as exc:
        p.error(where, str(exc))
        return None
    return s


def _check_model(p: Validator, config: PerceptionConfig) -> None:
    """The model file is there, has the configured sha256, and loads with the configured classes."""
    from edge.perception.detector import OnnxDetector
    from edge.perception.types import ModelFileError

    path, want = config.model_path, config.model_sha256.strip().lower()
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        p.error("perception.model_path", f"no such file: {path}")
        return
    except OSError as exc:
        p.error("perception.model_path", f"cannot read {path}: {exc.strerror or exc}")
        return
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        p.error(
            "perception.model_sha256",
            f"{path} has sha256 {got}, not the configured {want}: a corrupt or different model file",
        )
        return
    try:
        OnnxDetector(path, want, config.class_names, threads=1)
    except ModelFileError as exc:
        p.error("perception.model_path", str(exc))


def _perception(p: Validator, doc: Mapping[str, Any], check_files: bool) -> PerceptionConfig | None:
    table = p.table(doc, "perception")
    if table is None:
        return None
    from edge.perception.runtime import PerceptionConfig
    from edge.perception.types import PerceptionConfigError

    p.check_keys(table, [f.name for f in fields(PerceptionConfig)], "perception")
    values = p.fill(PerceptionConfig, table, "perception", skip=("source",), rules=_PERCEPTION_RULES)
    source = _camera_source(p, table["source"], check_files) if "source" in table else None
    if "source" not in table:
        p.error("perception.source", "missing; expected a device index, a device path, a file or a URL")
    if values is None or source is None:
        return None
    values["source"] = source
    values["model_sha256"] = values["model_sha256"].strip().lower()
    ok = True
    classes = values.get("class_names", field_default(PerceptionConfig, "class_names"))
    sizes = values.get("known_size_m", field_default(PerceptionConfig, "known_size_m"))
    unknown = sorted(set(sizes) - set(classes))
    if unknown:
        p.error(
            "perception.known_size_m",
            f"classes {', '.join(map(repr, unknown))} are not in perception.class_names "
            f"({', '.join(classes)})",
        )
        ok = False
    lo = values.get("reopen_min_s", field_default(PerceptionConfig, "reopen_min_s"))
    hi = values.get("reopen_max_s", field_default(PerceptionConfig, "reopen_max_s"))
    if lo > hi:
        p.error("perception.reopen_min_s", f"{lo} is above perception.reopen_max_s {hi}")
        ok = False
    if not ok:
        return None
    try:
        config = PerceptionConfig(**values)
    except PerceptionConfigError as exc:
        p.error("perception", str(exc))
        return None
    if check_files:
        _check_model(p, config)
    return config


# ----------------------------------------------------------------------------- [swarm]
def _swarm_name(v: str) -> str | None:
    from edge.swarm.link import SWARM_NAME_RE

    return None if SWARM_NAME_RE.fullmatch(v) else "1-64 letters, digits, '_' or '-' (a key-expression chunk)"


_VEHICLE_ID = between(1, 65535)
_SWARM_RULES: Final[Mapping[str, Rule]] = {
    "vehicle_id": _VEHICLE_ID,
    "swarm_name": _swarm_name,
    "state_rate_hz": between(0.1, 100.0),
    "timesync_period_s": between(0.1, 60.0),
    "max_clock_skew_s": positive,
}
_ROSTER_KEYS: Final = ("id", "endpoint")


def _roster(p: Validator, raw: object) -> tuple[RosterEntry, ...] | None:
    """`roster = [1, 2, 3]` or `roster = [{id = 1, endpoint = "tcp/10.0.0.1:7447"}, ...]` (or a mix)."""
    where = "swarm.roster"
    if not isinstance(raw, list) or not raw:
        got = f"got {toml_type(raw)} {raw!r}" if raw is not None else "missing"
        p.error(where, f"expected a non-empty array of vehicle ids or of tables {{id, endpoint}}; {got}")
        return None
    entries: list[RosterEntry] = []
    ok = True
    for i, item in enumerate(raw):
        at = f"{where}[{i}]"
        vid: object = item
        endpoint: str | None = None
        if isinstance(item, dict):
            p.check_keys(item, _ROSTER_KEYS, at)
            vid = item.get("id")
            ep = item.get("endpoint")
            if ep is not None:
                if not isinstance(ep, str):
                    p.error(f"{at}.endpoint", f"expected a zenoh locator string, got {toml_type(ep)} {ep!r}")
                    ok = False
                else:
                    try:
                        parse_endpoint(ep)
                    except EndpointError as exc:
                        p.error(f"{at}.endpoint", str(exc))
                        ok = False
                    endpoint = ep
            at = f"{at}.id"
        if isinstance(vid, bool) or not isinstance(vid, int) or _VEHICLE_ID(vid) is not None:
            got = "missing" if vid is None else f"got {toml_type(vid)} {vid!r}"
            p.error(at, f"expected a vehicle id, an integer in [1, 65535]; {got}")
            ok = False
            continue
        entries.append(RosterEntry(vid, endpoint))
    ids = [e.vehicle_id for e in entries]
    for dup in sorted({i for i in ids if ids.count(i) > 1}):
        p.error(where, f"vehicle id {dup} is listed {ids.count(dup)} times; each vehicle once")
        ok = False
    return tuple(entries) if ok else None


def _swarm(p: Validator, doc: Mapping[str, Any], check_files: bool) -> SwarmConfig | None:
    table = p.table(doc, "swarm")
    if table is None:
        return None
    from edge.swarm.auth import SwarmKeyError, load_swarm_key

    p.check_keys(table, [f.name for f in fields(SwarmConfig)], "swarm")
    values = p.fill(SwarmConfig, table, "swarm", skip=("roster",), rules=_SWARM_RULES)
    roster = _roster(p, table.get("roster"))
    if values is None or roster is None:
        return None
    bad = False
    for name, listen in (("listen", True), ("connect", False)):
        for i, ep in enumerate(values.get(name, ())):
            try:
                parse_endpoint(ep, listen=listen)
            except EndpointError as exc:
                p.error(f"swarm.{name}[{i}]", str(exc))
                bad = True
    config = SwarmConfig(roster=roster, **values)
    if config.vehicle_id not in config.ids:
        p.error(
            "swarm.vehicle_id",
            f"{config.vehicle_id} is not in swarm.roster ({', '.join(map(str, config.ids))})",
        )
        bad = True
    if not (config.listen_endpoints() or config.connect_endpoints() or config.multicast_scouting):
        p.error(
            "swarm.connect",
            "no endpoint to connect to or listen on, and multicast_scouting is off: this daemon would "
            "hear no peer (give listen/connect locators, or endpoints in the roster)",
        )
        bad = True
    if check_files:
        try:
            load_swarm_key(config.key_file)
        except SwarmKeyError as exc:
            p.error("swarm.key_file", str(exc))
            bad = True
    return None if bad else config


# ----------------------------------------------------------------------------- [uwb]
_UWB_RULES: Final[Mapping[str, Rule]] = {
    "max_range_m": between(0.5, 1000.0),
    "reconnect_min_s": positive,
    "reconnect_max_s": positive,
}
_RADIO_ID = between(0, 65535)


def _radio_ids(p: Validator, raw: object, swarm: SwarmConfig | None) -> dict[int, int] | None:
    """`radio_ids = {2 = 0x0102}`: vehicle ids of the roster as keys, 16-bit radio ids as values."""
    where = "uwb.radio_ids"
    if not isinstance(raw, dict):
        p.error(
            where, f"expected a table of vehicle id = radio id, e.g. {{2 = 0x0102}}; got {toml_type(raw)}"
        )
        return None
    out: dict[int, int] = {}
    ok = True
    for key, value in raw.items():
        at = f"{where}.{key}"
        vid = int(key) if key.isascii() and key.isdigit() else None
        if vid is None or _VEHICLE_ID(vid) is not None:
            p.error(at, f"expected a vehicle id (an integer in [1, 65535]) as the key, got {key!r}")
            ok = False
            continue
        if swarm is not None and vid not in swarm.ids:
            p.error(at, f"vehicle {vid} is not in swarm.roster ({', '.join(map(str, swarm.ids))})")
            ok = False
        if isinstance(value, bool) or not isinstance(value, int) or _RADIO_ID(value) is not None:
            p.error(at, f"expected a radio id, an integer in [0, 65535]; got {toml_type(value)} {value!r}")
            ok = False
            continue
        out[vid] = value
    if swarm is not None:
        carried: dict[int, list[int]] = {}
        for vid in swarm.ids:
            carried.setdefault(out.get(vid, vid), []).append(vid)
        for radio, vids in sorted(carried.items()):
            if len(vids) > 1:
                p.error(
                    where,
                    f"radio id {radio} is carried by vehicles {' and '.join(map(str, vids))} "
                    "(a vehicle's radio reports its vehicle id unless mapped here); one radio id a vehicle",
                )
                ok = False
    return out if ok else None


def _uwb(
    p: Validator, doc: Mapping[str, Any], swarm: SwarmConfig | None, link: LinkConfig | None
) -> UwbConfig | None:
    table = p.table(doc, "uwb")
    if table is None:
        return None
    p.check_keys(table, [f.name for f in fields(UwbConfig)], "uwb")
    values = p.fill(UwbConfig, table, "uwb", skip=("radio_ids",), rules=_UWB_RULES)
    radio_ids = _radio_ids(p, table.get("radio_ids", {}), swarm)
    if "swarm" not in doc:
        p.error("uwb", "needs a [swarm] section: the ranges are to the vehicles of its roster")
    if values is None:
        return None
    ok = radio_ids is not None
    url = values["url"]
    try:
        scheme = parse_url(url).scheme
    except TransportError as exc:
        p.error("uwb.url", str(exc))
        ok = False
    else:
        if scheme not in UWB_SCHEMES:
            p.error(
                "uwb.url",
                f"{url!r}: a ranging radio is read as a byte stream: serial:///dev/ttyUSB1:921600, or "
                f"tcpout://HOST:PORT for one behind a serial-to-TCP bridge; not {scheme}://",
            )
            ok = False
    if link is not None and url == link.url:
        p.error("uwb.url", f"{url!r} is link.url too: the radio and the flight controller need a port each")
        ok = False
    lo = values.get("reconnect_min_s", field_default(UwbConfig, "reconnect_min_s"))
    hi = values.get("reconnect_max_s", field_default(UwbConfig, "reconnect_max_s"))
    if lo > hi:
        p.error("uwb.reconnect_min_s", f"{lo} is above uwb.reconnect_max_s {hi}")
        ok = False
    return UwbConfig(radio_ids=radio_ids, **values) if ok and radio_ids is not None else None


def _mapping(p: Validator, doc: Mapping[str, Any], check_files: bool) -> MappingConfig | None:
    """[mapping], its box and pool checked against each other; None when absent, disabled or bad."""
    table = p.table(doc, "mapping")
    if table is None:
        return None
    p.check_keys(table, [f.name for f in fields(MappingConfig)], "mapping")
    values = p.fill(MappingConfig, table, "mapping", skip=("depth",), rules=MAPPING_RULES)
    depth_table = p.table(table, "depth", "mapping")
    depth = p.section(DepthCameraConfig, depth_table, "mapping.depth", rules=DEPTH_RULES)
    if values is None or (depth_table is not None and depth is None):
        return None
    config = MappingConfig(depth=depth, **values)
    if not config.enabled:
        return None
    lo, hi, res = config.box_min_ned_m, config.box_max_ned_m, config.resolution_m
    ok = True
    for i, axis in enumerate("NED"):
        if hi[i] - lo[i] < res:
            p.error(
                f"mapping.box_max_ned_m[{i}]",
                f"the box's {axis} extent [{lo[i]}, {hi[i]}] holds no cell of resolution_m {res}: "
                "expected max >= min + resolution_m",
            )
            ok = False
    if ok and lo[2] >= 0.0:
        p.error(
            "mapping.box_min_ned_m[2]",
            f"{lo[2]}: the box is all at or below the take-off ground (z = -height), it has no free space "
            "to fly in; expected a negative top",
        )
        ok = False
    if not ok:
        return None
    try:
        map_config = config.map_config()
    except MapError as exc:
        message = str(exc)
        if message.startswith("pool_bytes"):
            p.error("mapping.pool_mb", f"{config.pool_mb} MiB is {message}")
        else:
            p.error("mapping", message)
        return None
    try:
        refresh_runs(config.diff_refresh_bytes_per_s, config.diff_period_s)
    except MapError as exc:
        p.error("mapping.diff_refresh_bytes_per_s", str(exc).removeprefix("refresh_bytes_per_s = "))
        return None
    if check_files:
        if config.map_file is not None and not config.map_file.parent.is_dir():
            p.error("mapping.map_file", f"{config.map_file}: its folder does not exist")
            ok = False
        if config.prior_map_file is not None:
            try:
                OccupancyMap.read(config.prior_map_file, map_config)
            except MapError as exc:
                p.error("mapping.prior_map_file", str(exc))
                ok = False
    return config if ok else None


def _check_policy(p: Validator, params: NavigationMissionParams) -> None:
    """The policy file is there, hashes to policy_sha256, and loads (shapes, metadata, a probe step)."""
    from edge.policy.runtime import load_policy

    try:
        load_policy(params.policy_path, params.policy_sha256)
    except PolicyHashError as exc:
        p.error("mission.policy_sha256", str(exc))
    except PolicyLoadError as exc:
        p.error("mission.policy_path", str(exc))


def _swarm_targets_checks(
    p: Validator, params: SwarmTargetsParams, swarm: SwarmConfig | None, has_swarm: bool
) -> None:
    """The target auction needs the roster; with one, the search strips are the roster's."""
    if params.assigner == "auction" and not has_swarm:
        p.error("mission.assigner", "'auction' needs a [swarm] section: the auction runs over its peer link")
    if swarm is None:
        return
    ids = sorted(swarm.ids)
    if params.vehicle_count != len(ids):
        p.error(
            "mission.vehicle_count",
            f"{params.vehicle_count}, but the [swarm] roster has {len(ids)} vehicles (one search strip each)",
        )
    elif swarm.vehicle_id in ids and params.vehicle_index != ids.index(swarm.vehicle_id):
        p.error(
            "mission.vehicle_index",
            f"{params.vehicle_index}, but vehicle {swarm.vehicle_id} is number {ids.index(swarm.vehicle_id)} "
            f"of the sorted [swarm] roster {ids}",
        )


def _swarm_navigation_checks(
    p: Validator,
    params: SwarmNavigationParams,
    swarm: SwarmConfig | None,
    has_swarm: bool,
    safety: SafetyConfig | None,
    check_files: bool,
) -> None:
    """One goal a vehicle of the [swarm] roster, finite, apart, inside the fence; the controller's files
    there and loading (edge.core.missions.swarm_navigation.load_controller), each error on its key."""
    if not has_swarm:
        p.error("mission.kind", "'swarm_navigation' needs a [swarm] section: one goal per roster vehicle")
    if params.controller == "planner" and params.planner_path is None:
        p.error("mission.planner_path", "controller 'planner' needs the planner file")
    if params.swarm_policy_path is not None and not params.swarm_policy_sha256:
        p.error("mission.swarm_policy_sha256", "swarm_policy_path needs its sha256")
    n = len(swarm.ids) if swarm is not None else len(params.goals_ne_m)
    loaded = None
    if check_files and not p.errors:
        try:
            loaded = load_controller(params, n)[0]
        except SwarmNavigationError as exc:
            p.error(f"mission.{exc.field}", exc.message)
    if swarm is not None:
        radius = params.arrive_radius_m or (loaded.spec.obs.success_radius_m if loaded else 1.0)
        try:
            check_goals(params, swarm.ids, swarm.vehicle_id, radius)
        except SwarmNavigationError as exc:
            p.error(f"mission.{exc.field}", exc.message)
    if safety is not None:
        fence = safety.params
        for i, (gn, ge) in enumerate(params.goals_ne_m):
            if not (
                fence.fence_n_min_m <= gn <= fence.fence_n_max_m
                and fence.fence_e_min_m <= ge <= fence.fence_e_max_m
            ):
                p.error(
                    f"mission.goals_ne_m[{i}]",
                    f"the goal ({gn}, {ge}) is outside the [safety] fence "
                    f"n [{fence.fence_n_min_m}, {fence.fence_n_max_m}], "
                    f"e [{fence.fence_e_min_m}, {fence.fence_e_max_m}]",
                )
        if params.altitude_m >= fence.fence_max_height_m:
            p.error(
                "mission.altitude_m",
                f"{params.altitude_m} is not below safety.fence_max_height_m {fence.fence_max_height_m}",
            )


def _exploration_checks(
    p: Validator,
    params: ExplorationMissionParams,
    doc: Mapping[str, Any],
    mapping: MappingConfig | None,
    safety: SafetyConfig | None,
) -> None:
    """The exploration mission flies on the map: [mapping] enabled, the mission box inside its box and the
    flight height inside its height; both inside the [safety] fence."""
    table = doc.get("mapping")
    if not isinstance(table, dict) or table.get("enabled", True) is False:
        p.error(
            "mission.kind", "'exploration' needs an enabled [mapping] section: the mission flies on the map"
        )
        return
    lo, hi = params.box_min_ne_m, params.box_max_ne_m
    if mapping is not None:
        if params.camera_viewpoints and mapping.depth is None:
            p.error(
                "mission.camera_viewpoints",
                "true needs a [mapping.depth] camera: the frontier viewpoints are the depth camera's",
            )
        mlo, mhi = mapping.box_min_ned_m, mapping.box_max_ned_m
        for i, axis in enumerate("NE"):
            if lo[i] < mlo[i] or hi[i] > mhi[i]:
                p.error(
                    f"mission.box_min_ne_m[{i}]" if lo[i] < mlo[i] else f"mission.box_max_ne_m[{i}]",
                    f"the mission box's {axis} extent [{lo[i]}, {hi[i]}] is outside the [mapping] box's "
                    f"[{mlo[i]}, {mhi[i]}]: the map would not cover it",
                )
        if not mlo[2] < -params.altitude_m < mhi[2]:
            p.error(
                "mission.altitude_m",
                f"{params.altitude_m} m is outside the [mapping] box's heights ({-mhi[2]}, {-mlo[2]}) m",
            )
    if safety is not None:
        fence = safety.params
        if not (fence.fence_n_min_m <= lo[0] and hi[0] <= fence.fence_n_max_m) or not (
            fence.fence_e_min_m <= lo[1] and hi[1] <= fence.fence_e_max_m
        ):
            p.error(
                "mission.box_min_ne_m",
                f"the mission box {lo} .. {hi} is not inside the [safety] fence "
                f"n [{fence.fence_n_min_m}, {fence.fence_n_max_m}], "
                f"e [{fence.fence_e_min_m}, {fence.fence_e_max_m}]",
            )
        if params.altitude_m >= fence.fence_max_height_m:
            p.error(
                "mission.altitude_m",
                f"{params.altitude_m} is not below safety.fence_max_height_m {fence.fence_max_height_m}",
            )


def _cross_checks(p: Validator, mission: MissionConfig, safety: SafetyConfig) -> None:
    """The mission's point (landing target or navigation goal) inside the fence, its height below it."""
    params, fence = mission.params, safety.params
    if isinstance(params, NavigationMissionParams):
        point, (n, e), height = "goal", ("goal_n_m", "goal_e_m"), "altitude_m"
    elif isinstance(params, FixedPointLandingParams):
        point, (n, e), height = "target", ("target_n_m", "target_e_m"), "climb_alt_m"
    else:
        return
    pn, pe, h = getattr(params, n), getattr(params, e), getattr(params, height)
    if not (
        fence.fence_n_min_m <= pn <= fence.fence_n_max_m and fence.fence_e_min_m <= pe <= fence.fence_e_max_m
    ):
        p.error(
            f"mission.{n}",
            f"the {point} ({pn}, {pe}) is outside the [safety] fence "
            f"n [{fence.fence_n_min_m}, {fence.fence_n_max_m}], "
            f"e [{fence.fence_e_min_m}, {fence.fence_e_max_m}]",
        )
    if h >= fence.fence_max_height_m:
        p.error(f"mission.{height}", f"{h} is not below safety.fence_max_height_m {fence.fence_max_height_m}")


def parse_config(text: str, path: Path | str = "<config>", *, check_files: bool = True) -> EdgeConfig:
    """Parse and validate config text; `path` names it in errors and anchors relative paths.

    `check_files=False` skips what needs the files a config names to be there (the model file and its
    hash, a video file source): for reading back the config recorded in a flight log on another machine.
    """
    path = Path(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    p = Validator(path, rules=FIELD_RULES)
    p.check_keys(doc, SECTIONS, "", "section")
    for name in REQUIRED_SECTIONS:
        if name not in doc:
            p.error(name, f"missing section [{name}]")
    link = _link(p, doc)
    origin: OriginConfig | None = _section(p, doc, "origin", OriginConfig)
    mission = _mission(p, doc, check_files)
    log: LogConfig | None = _section(p, doc, "log", LogConfig)
    safety = _safety(p, doc)
    estimation = _estimation(p, doc)
    service: ServiceConfig | None = _section(p, doc, "service", ServiceConfig) if "service" in doc else None
    can = _can(p, doc)
    perception = _perception(p, doc, check_files)
    swarm = _swarm(p, doc, check_files)
    uwb = _uwb(p, doc, swarm, link)
    live: LiveConfig | None = p.section(LiveConfig, p.table(doc, "live"), "live", rules=LIVE_RULES)
    mapping = _mapping(p, doc, check_files)
    if mission is not None and safety is not None:
        _cross_checks(p, mission, safety)
    if mission is not None and isinstance(mission.params, SwarmTargetsParams):
        _swarm_targets_checks(p, mission.params, swarm, "swarm" in doc)
    if mission is not None and isinstance(mission.params, ExplorationMissionParams):
        _exploration_checks(p, mission.params, doc, mapping, safety)
    if mission is not None and isinstance(mission.params, SwarmNavigationParams):
        _swarm_navigation_checks(p, mission.params, swarm, "swarm" in doc, safety, check_files)
    if p.errors:
        raise ConfigError("\n".join(p.errors))
    # No errors means every required part was built.
    if link is None or origin is None or mission is None or log is None or safety is None:
        raise ConfigError(f"{path}: incomplete config")  # pragma: no cover - reported above
    return EdgeConfig(
        path=path,
        text=text,
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        link=link,
        origin=origin,
        mission=mission,
        log=log,
        safety=safety,
        estimation=estimation or EstimationConfig(),
        service=service or ServiceConfig(),
        can=can,
        perception=perception,
        swarm=swarm,
        uwb=uwb,
        live=live,
        mapping=mapping,
    )


def load_config(path: Path | str) -> EdgeConfig:
    """Read and validate the config file at `path`; ConfigError names every problem."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}): TOML files are UTF-8") from None
    return parse_config(text, path.resolve())
