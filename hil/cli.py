"""The `hil` command: virtual autopilots, the demo flight, scenarios, replay, and training."""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Final

from edge.policy.errors import PolicyError
from hil.errors import HilError

if TYPE_CHECKING:
    from hil.bench.mjpeg import VehicleCameraStreams
    from hil.lockstep import LockstepWorld
    from hil.sim.world import World

log = logging.getLogger("hil")

COMMAND_GROUPS = (
    "hil.bench.cli",
    "hil.bench.exploration_cli",
    "hil.bench.exploration_swarm_cli",
    "hil.replay.cli",
    "hil.learn.detector.cli",
    "hil.learn.nav.cli",
)

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_USAGE = 2

DISTRIBUTION: Final = "layered-rsac-bench"
# The packages of the optional extras (pyproject.toml), by import name: the base install is the edge
# daemon alone, so a `hil` command run there names the extra to install instead of a traceback.
EXTRA_OF_MODULE: Final = {
    "jsbsim": "bench",
    "matplotlib": "bench",
    "tqdm": "bench",
    "pyulog": "bench",
    "ray": "bench",
    "gymnasium": "bench",
    "torch": "train",
    "onnx": "train",
    "pycocotools": "train",
    "stable_baselines3": "train",
}


def missing_extra_message(command: str, exc: ModuleNotFoundError) -> str | None:
    """What to install when `exc` is a missing package of an extra; None for any other module."""
    top = (exc.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(top)
    if extra is None:
        return None
    return (
        f"hil {command}: needs the Python package {top!r}, which is not installed: it comes with the "
        f"{extra!r} extra: pip install '{DISTRIBUTION}[{extra}]'"
    )


def _add_vehicle_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--world", default="arena", help="built-in world name or a world .toml file (default arena)"
    )
    p.add_argument("--profile", default="ideal", help="sensor profile: ideal or paper (default ideal)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random source (default 0)")
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        help="parameter file: ArduCopter .parm, or PX4 .params with --firmware px4 (default: the bench F450)",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at debug level")
    sub = parser.add_subparsers(dest="command", required=True)

    ap = sub.add_parser("autopilot", help="serve virtual autopilots over UDP (PX4 SITL port layout)")
    ap.add_argument("--count", type=int, default=1, help="number of vehicles, sysids 1..N (default 1)")
    ap.add_argument("--speedup", type=float, default=1.0, help="sim time per wall time (default 1)")
    ap.add_argument("--bind", default="127.0.0.1", help="address to bind the vehicles' ports to")
    ap.add_argument("--target", default="127.0.0.1", help="host the vehicles send to (MAVSDK, QGC)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this much sim time (s)")
    ap.add_argument("--signing-key", type=Path, default=None, help="MAVLink 2 signing key file")
    ap.add_argument("--require-signing", action="store_true", help="refuse unsigned messages")
    ap.add_argument(
        "--port-offset",
        type=int,
        default=0,
        help="shift every port of the layout by this much (tests, 2 benches)",
    )
    ap.add_argument(
        "--can",
        default=None,
        metavar="INTERFACE:CHANNEL",
        help="also publish vehicle 1's sonar as a DroneCAN rangefinder on this python-can bus "
        "(e.g. udp_multicast:239.74.163.2)",
    )
    ap.add_argument("--spacing", type=float, default=3.0, help="metres between vehicles' start points")
    ap.add_argument(
        "--firmware",
        default="ardupilot",
        help="personality: ardupilot (ArduCopter 4.5-like, the default) or px4 (PX4 v1.15-like: its modes, "
        "OFFBOARD rules, failsafes and parameters; docs/PX4_PERSONALITY.md)",
    )
    ap.add_argument(
        "--camera-port",
        type=int,
        default=None,
        metavar="PORT",
        help="serve each vehicle's bench camera as MJPEG over HTTP: sysid i at "
        "http://BIND:PORT+i-1/stream.mjpg (what [perception] source reads)",
    )
    ap.add_argument(
        "--camera-rate", type=float, default=10.0, help="camera frames per sim second (default 10)"
    )
    ap.add_argument(
        "--camera-size", default="640x480", metavar="WxH", help="camera image size (default 640x480)"
    )
    ap.add_argument(
        "--camera-hfov-deg", type=float, default=80.0, help="camera horizontal field of view (default 80)"
    )
    ap.add_argument(
        "--camera-pitch-deg",
        type=float,
        default=None,
        help="camera pitch in the body, negative down (default -20; -90: a downward camera for "
        "precision landing, firmware_configs/edge/bench_precision_landing.toml)",
    )
    _add_vehicle_args(ap)

    demo = sub.add_parser("demo", help="fly a short landing mission on the lockstep bench and report it")
    _add_vehicle_args(demo)
    # Command groups that live with their code; each adds its sub-commands and sets `func`.
    for module in COMMAND_GROUPS:
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # These print their own story or a progress bar; the library's INFO lines would drown it.
    quiet = args.command in ("demo", "bench", "replay")
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else (logging.WARNING if quiet else logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.command == "autopilot":
            return _cmd_autopilot(args)
        if args.command == "demo":
            from hil.demo import run_demo

            return run_demo(world=args.world, profile=args.profile, seed=args.seed, params=args.params)
        if hasattr(args, "func"):
            return int(args.func(args))
    except (HilError, PolicyError) as exc:  # a bad setting or a policy file the edge runtime refuses
        print(f"hil: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ModuleNotFoundError as exc:
        message = missing_extra_message(args.command, exc)
        if message is None:
            raise
        print(message, file=sys.stderr)
        return EXIT_USAGE
    parser.error(f"unknown command {args.command}")
    return EXIT_USAGE


def load_world_arg(arg: str) -> World:
    """A world named on the command line: a .toml path, or the name of a built-in world."""
    from hil.sim.world import builtin_world, load_world

    if arg.endswith(".toml") or "/" in arg:
        return load_world(Path(arg))
    return builtin_world(arg)


def _cmd_autopilot(args: argparse.Namespace) -> int:
    from hil.errors import ConfigError
    from hil.lockstep import LockstepWorld
    from hil.mavlink.signing import load_signing_key, signing_timestamp
    from hil.realtime import PortLayout, RealtimeServer
    from hil.sim.vehicle import VehicleConfig, parse_firmware

    firmware = parse_firmware(args.firmware, "--firmware")
    if not 1 <= args.count <= 250:
        raise ConfigError(f"--count {args.count}: must be 1..250 (one sysid each)")
    world = load_world_arg(args.world)
    key = load_signing_key(args.signing_key) if args.signing_key else None
    configs = [
        VehicleConfig(
            sysid=i,
            start_ned_m=(0.0, (i - 1) * args.spacing, 0.0),
            sensor_profile=args.profile,
            seed=args.seed,
            params_path=args.params,
            firmware=firmware,
            signing_key=key,
            require_signing=args.require_signing,
            # Real-time peers sign with the wall clock and refuse a stream more than 60 s behind theirs.
            signing_initial_timestamp=signing_timestamp(time.time()),
        )
        for i in range(1, args.count + 1)
    ]
    buses = {}
    if args.can:
        from edge.links.can_link import CanLinkError, open_bus

        interface, _, channel = args.can.partition(":")
        if not channel:
            raise ConfigError(
                f"--can {args.can!r}: expected INTERFACE:CHANNEL, e.g. udp_multicast:239.74.163.2"
            )
        try:
            buses[1] = open_bus(interface, channel)
        except CanLinkError as exc:
            raise ConfigError(f"--can: {exc}") from None
    bench = LockstepWorld(world, configs, can_buses=buses)
    off = args.port_offset
    lay = PortLayout(14580 + off, 14540 + off, 18570 + off, 14550 + off)
    server = RealtimeServer(
        bench, speedup=args.speedup, bind_host=args.bind, target_host=args.target, layout=lay
    )
    try:
        cameras = _camera_streams(args, bench)
    except ConfigError:
        server.close()
        for bus in buses.values():
            bus.shutdown()
        raise
    for sysid in bench.vehicles:
        log.info(
            "sysid %d: API udp %s:%d -> %s:%d, GCS udp %s:%d -> %s:%d",
            sysid,
            args.bind,
            lay.api_bind(sysid),
            args.target,
            lay.api_remote(sysid),
            args.bind,
            lay.gcs_bind(sysid),
            args.target,
            lay.gcs_remote,
        )
    stop = {"now": False}

    def _stop(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop["now"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    try:
        if cameras is not None:
            cameras.start(args.speedup)
        server.run(duration_s=args.duration, should_stop=lambda: stop["now"])
    finally:
        if cameras is not None:
            cameras.close()
        server.close()
        for bus in buses.values():
            bus.shutdown()
    log.info("stopped at sim t=%.1f s, worst lag behind real time %.3f s", bench.t_s, server.max_lag_s)
    return EXIT_OK


def _camera_streams(args: argparse.Namespace, bench: LockstepWorld) -> VehicleCameraStreams | None:
    """`--camera-port`: each vehicle's bench camera (hil.sim.camera) as an MJPEG stream of its own."""
    import math

    from hil.bench.mjpeg import VehicleCameraStreams
    from hil.errors import ConfigError
    from hil.sim.camera import BenchCamera, CameraMount, Intrinsics

    if args.camera_port is None:
        return None
    last = args.camera_port + len(bench.vehicles) - 1
    if args.camera_port < 1 or last > 65535:
        raise ConfigError(
            f"--camera-port {args.camera_port}: ports {args.camera_port}..{last} must be 1..65535"
        )
    width, sep, height = args.camera_size.lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise ConfigError(f"--camera-size {args.camera_size!r}: expected WIDTHxHEIGHT, e.g. 640x480")
    if not 1.0 <= args.camera_hfov_deg <= 170.0:
        raise ConfigError(f"--camera-hfov-deg {args.camera_hfov_deg}: expected 1..170")
    mount = CameraMount()
    if args.camera_pitch_deg is not None:
        if not -90.0 <= args.camera_pitch_deg <= 90.0:
            raise ConfigError(f"--camera-pitch-deg {args.camera_pitch_deg}: expected -90..90")
        mount = CameraMount(euler_rad=(0.0, math.radians(args.camera_pitch_deg), 0.0))
    intrinsics = Intrinsics.from_hfov(int(width), int(height), math.radians(args.camera_hfov_deg))
    streams = VehicleCameraStreams(
        bench, BenchCamera(intrinsics, mount), args.camera_rate, args.camera_port, host=args.bind
    )
    for sysid, url in streams.urls.items():
        log.info(
            "sysid %d: camera %s (%dx%d, hfov %.0f deg, %.0f Hz of sim time)",
            sysid,
            url,
            intrinsics.width_px,
            intrinsics.height_px,
            args.camera_hfov_deg,
            args.camera_rate,
        )
    return streams


if __name__ == "__main__":
    sys.exit(main())
