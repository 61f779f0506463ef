"""The live view's Foxglove WebSocket server and what publishes to it, kept off the control path.

`LiveView.start(host, port, name)` starts a foxglove-sdk WebSocket server on its own `foxglove.Context`
(so two views in one process, or a test's, never mix) and fails at once, with `LiveViewError` naming the
address, when it cannot bind. A `CorePublisher` per vehicle turns each core tick (`TickOutput`) into its
topics; the bench adds the truth (`LiveView.publish_truth`). Topics, all in frame `map` (ENU about the
core's origin, `edge.live.scene`):

    /tf                   foxglove.FrameTransforms  map -> uav<id>: the bench's truth, the daemon's fused pose
    /vehicles             foxglove.SceneUpdate      every vehicle as a sphere, heading arrow and label
    /uav<id>/fused        foxglove.PoseInFrame      the core's fused pose (the autopilot's attitude)
    /uav<id>/truth        foxglove.PoseInFrame      the bench only: the vehicle's true pose
    /uav<id>/tracks       foxglove.SceneUpdate      the core's peer tracks as 2-sigma ellipsoids (metadata:
                                                    the full covariance); dropped tracks are deleted
    /uav<id>/peer_tracks  JSON edge.live.PeerTracks the same tracks' numbers (NED, covariances, age)
    /uav<id>/separation   JSON edge.live.Separation what the separation filter did: every tick it changed
                                                    the setpoint (and the tick it stopped), else at rate_hz
    /separation           JSON edge.live.Proximity  the bench only: the truth's closest pair, now and so far

Poses and tracks go out at `rate_hz` of the publisher's clock (sim time on the bench). Off the control
path: a message is only built when a client subscribes to its topic (`has_sinks`), `log` hands it to the
server's own threads without waiting (each client has a bounded queue, the oldest data dropped when a slow
client falls behind, foxglove-sdk's `message_backlog_size`), and whatever raises while publishing is
counted and logged, never passed on: a broken view costs the flight nothing. A client that disconnects
is the server's business alone.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final

import foxglove
from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (
    FrameTransform,
    FrameTransforms,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
)
from foxglove.websocket import ChannelView, Client, ServerListener, WebSocketServer

from edge.core.pipeline import TickOutput
from edge.core.separation import SeparationReport
from edge.live import scene
from edge.live.config import LiveConfig

log = logging.getLogger(__name__)

NS: Final = 1_000_000_000
SUBPROTOCOL: Final = "foxglove.sdk.v1"
"""The WebSocket subprotocol foxglove-sdk 0.30's server speaks (the Foxglove app's "Foxglove WebSocket")."""
_LOG_EVERY: Final = 1000  # after the first failure, one log line per this many


class LiveViewError(Exception):
    """The live view's server cannot start (the port is taken, the address cannot be bound)."""


@dataclass(frozen=True, slots=True)
class Proximity:
    """The bench's word on how close the vehicles are (truth, metres): now and over the run so far."""

    min_distance_m: float
    pair: tuple[str, str]
    run_min_distance_m: float
    run_min_pair: tuple[str, str]
    separation_m: float
    conflicts: int


@dataclass(frozen=True, slots=True)
class TruthPose:
    vehicle_id: int
    pos_ned_m: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    label: str


class _Subscriptions(ServerListener):
    """foxglove-sdk's ServerListener: notes that a client subscribed (the bench's --live-wait waits on it)."""

    def __init__(self) -> None:
        self.any = threading.Event()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.any.set()


class LiveView:
    """One Foxglove WebSocket server and the live view's channels on it."""

    def __init__(
        self,
        server: WebSocketServer,
        context: foxglove.Context,
        host: str,
        rate_hz: float,
        subscriptions: _Subscriptions | None = None,
    ) -> None:
        self.server = server
        self.subscriptions = subscriptions or _Subscriptions()
        self.host = host
        self.context = context
        self.frame_ns = round(NS / rate_hz)
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.vehicles = SceneUpdateChannel("/vehicles", context=context)
        self._proximity: foxglove.Channel | None = None
        self._truth: dict[int, PoseInFrameChannel] = {}
        self.failures = 0
        self.closed = False

    @classmethod
    def start(cls, host: str, port: int, name: str, rate_hz: float = 10.0) -> LiveView:
        """Serve on host:port (0: any free port); LiveViewError says why it cannot."""
        context = foxglove.Context()
        subs = _Subscriptions()
        try:
            server = foxglove.start_server(
                name=name, host=host, port=port, context=context, server_listener=subs
            )
        except Exception as exc:  # foxglove-sdk raises RuntimeError("FoxgloveError: ...")
            detail = str(exc).removeprefix("FoxgloveError: ")
            raise LiveViewError(
                f"cannot serve the live view on {host}:{port}: {detail}"
                + (" (another live view, or another program, holds that port)" if "in use" in detail else "")
            ) from None
        view = cls(server, context, host, rate_hz, subs)
        log.info("live view: Foxglove WebSocket server on %s (%s)", view.url, name)
        return view

    @classmethod
    def from_config(cls, config: LiveConfig, default_name: str) -> LiveView:
        return cls.start(config.host, config.port, config.name or default_name, config.rate_hz)

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection, Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Block until a client subscribes to a topic, at most `timeout_s`; whether one did."""
        return self.subscriptions.any.wait(timeout_s)

    def new_session(self) -> None:
        """Tell the clients a new flight begins (Foxglove clears what it shows; its clock starts again)."""
        self.guard("a new session", self.server.clear_session)

    def guard(self, what: str, fn: Callable[[], None]) -> None:
        """Run one publishing step; whatever it raises is counted and logged, never passed on."""
        if self.closed:
            return
        try:
            fn()
        except Exception:
            self.failures += 1
            if self.failures == 1 or self.failures % _LOG_EVERY == 0:
                log.exception("live view: publishing %s failed (%d so far); flying on", what, self.failures)

    def publish_truth(self, t_ns: int, poses: Sequence[TruthPose], proximity: Proximity | None) -> None:
        """The bench's truth: every vehicle's frame and sphere, its true pose, and how close they are."""
        self.guard("the truth", lambda: self._publish_truth(t_ns, poses, proximity))

    def _publish_truth(self, t_ns: int, poses: Sequence[TruthPose], proximity: Proximity | None) -> None:
        if self.tf.has_sinks():
            self.tf.log(
                FrameTransforms(
                    transforms=[scene.transform(t_ns, p.vehicle_id, p.pos_ned_m, p.euler_rad) for p in poses]
                ),
                log_time=t_ns,
            )
        if self.vehicles.has_sinks():
            entities = [
                scene.vehicle_entity(t_ns, p.vehicle_id, p.pos_ned_m, p.euler_rad, p.label) for p in poses
            ]
            self.vehicles.log(SceneUpdate(entities=entities), log_time=t_ns)
        for p in poses:
            ch = self._truth.get(p.vehicle_id)
            if ch is None:
                ch = self._truth[p.vehicle_id] = PoseInFrameChannel(
                    f"/uav{p.vehicle_id}/truth", context=self.context
                )
            if ch.has_sinks():
                ch.log(scene.pose_in_frame(t_ns, p.pos_ned_m, p.euler_rad), log_time=t_ns)
        if proximity is not None:
            if self._proximity is None:
                self._proximity = foxglove.Channel(
                    "/separation", schema=scene.PROXIMITY_SCHEMA, context=self.context
                )
            if self._proximity.has_sinks():
                self._proximity.log(_proximity_json(t_ns, proximity), log_time=t_ns)

    def close(self) -> None:
        """Stop the server (its clients are disconnected); publishing after this does nothing."""
        if self.closed:
            return
        self.closed = True
        try:
            self.server.stop()
        except Exception:
            log.exception("live view: stopping the server failed")
        log.info("live view stopped (%d publishing failures)", self.failures)


def _proximity_json(t_ns: int, p: Proximity) -> dict[str, Any]:
    def num(x: float) -> float | None:
        return x if math.isfinite(x) else None

    return {
        "t_ns": int(t_ns),
        "min_distance_m": num(p.min_distance_m),
        "pair": list(p.pair),
        "run_min_distance_m": num(p.run_min_distance_m),
        "run_min_pair": list(p.run_min_pair),
        "separation_m": num(p.separation_m),
        "conflicts": p.conflicts,
    }


class CorePublisher:
    """One core's topics (`/uav<id>/...`): fed every tick, it publishes at the view's rate.

    `own_scene`: this core's fused pose also drives `/tf` and `/vehicles` (the daemon, which has no truth);
    on the bench the truth does. `ground_down_m` is the take-off ground's down coordinate in the core's
    frame (origin altitude minus ground altitude), as the peer link's broadcasts use it."""

    def __init__(self, view: LiveView, vehicle_id: int, ground_down_m: float, *, own_scene: bool) -> None:
        self.view = view
        self.vehicle_id = vehicle_id
        self.ground_down_m = ground_down_m
        self.own_scene = own_scene
        ctx, root = view.context, f"/uav{vehicle_id}"
        self.fused = PoseInFrameChannel(f"{root}/fused", context=ctx)
        self.tracks = SceneUpdateChannel(f"{root}/tracks", context=ctx)
        self.peer_tracks = foxglove.Channel(f"{root}/peer_tracks", schema=scene.TRACKS_SCHEMA, context=ctx)
        self.separation = foxglove.Channel(f"{root}/separation", schema=scene.SEPARATION_SCHEMA, context=ctx)
        self.restart()

    def restart(self) -> None:
        """A new flight on a clock that starts again (the bench's next run): schedule and tracks anew."""
        self._next_frame_ns: int | None = None
        self._shown: set[str] = set()
        self._last_changed = False

    def tick(
        self, out: TickOutput, euler_rad: tuple[float, float, float] | None, stamp_ns: int | None = None
    ) -> None:
        """After a core tick: its separation report if it matters now, the rest when a frame is due.

        `stamp_ns` is the time the messages are stamped with (default the tick's, the core's clock): the
        bench stamps every vehicle on its one sim clock, whatever each companion's own clock reads."""
        t = out.t_ns if stamp_ns is None else stamp_ns
        self.view.guard(f"uav{self.vehicle_id}'s tick", lambda: self._tick(out, euler_rad, t))

    def _tick(self, out: TickOutput, euler_rad: tuple[float, float, float] | None, t: int) -> None:
        due = self._next_frame_ns
        period = self.view.frame_ns
        frame = due is None or t >= due or due - t > period  # (the last: a clock that jumped back)
        if frame:
            # On the schedule while ticks keep up with it, else from now.
            self._next_frame_ns = due + period if due is not None and 0 <= t - due < period else t + period
        rep = out.separation
        if rep is not None and (frame or rep.changed or self._last_changed):
            self._publish_separation(rep, t)
        if frame:
            self._publish_frame(out, euler_rad, t)

    def _publish_separation(self, rep: SeparationReport, t: int) -> None:
        self._last_changed = rep.changed
        if self.separation.has_sinks():
            self.separation.log(scene.separation_json(self.vehicle_id, rep), log_time=t)

    def _publish_frame(self, out: TickOutput, euler_rad: tuple[float, float, float] | None, t: int) -> None:
        vid = self.vehicle_id
        n, e = out.horizontal.pos_ne_m
        pos = (n, e, self.ground_down_m - out.altitude.height_m)  # as the peer link's own_state
        if scene.finite(pos):
            if self.fused.has_sinks():
                self.fused.log(scene.pose_in_frame(t, pos, euler_rad), log_time=t)
            if self.own_scene:
                if self.view.tf.has_sinks():
                    tf: list[FrameTransform] = [scene.transform(t, vid, pos, euler_rad)]
                    self.view.tf.log(FrameTransforms(transforms=tf), log_time=t)
                if self.view.vehicles.has_sinks():
                    label = f"uav{vid} {out.phase}"
                    entity = scene.vehicle_entity(t, vid, pos, euler_rad, label)
                    self.view.vehicles.log(SceneUpdate(entities=[entity]), log_time=t)
        tracks = [tr for tr in out.peers if scene.finite(tr.pos_ned_m)]
        if self.tracks.has_sinks():
            entities: list[SceneEntity] = scene.track_entities(t, vid, tracks)
            shown = {scene.track_entity_id(vid, tr.peer_id) for tr in tracks}
            stamp = scene.timestamp(t)
            gone = [
                SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.MatchingId, id=i)
                for i in sorted(self._shown - shown)
            ]
            self._shown = shown
            self.tracks.log(SceneUpdate(deletions=gone, entities=entities), log_time=t)
        if self.peer_tracks.has_sinks():
            self.peer_tracks.log(scene.tracks_json(t, vid, tracks), log_time=t)
