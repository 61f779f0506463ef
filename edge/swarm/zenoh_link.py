"""The peer link over eclipse-zenoh: a peer-mode session with explicit endpoints and no discovery.

Session (`zenoh_config`): mode "peer"; `listen/endpoints` and `connect/endpoints` exactly as configured
(the roster endpoints of the other vehicles added to connect: zenoh peers do not forward for each
other); multicast and gossip scouting off unless the config turns them on; shared memory off;
`transport/link/rx/max_message_size` lowered from zenoh's 1 GiB to RX_MAX_MESSAGE_BYTES. Zenoh does the
connecting, reconnecting (its own back-off), framing and ordering; nothing here retries.

Each kind has a publisher on `swarm/<swarm_name>/<vehicle_id>/<kind>`: express (not batched, for
latency), congestion control DROP (a slow peer never blocks the control loop). One subscriber on
`swarm/<swarm_name>/*/*`, remote origin only, stamps each sample with this daemon's clock as it arrives
(on zenoh's thread) and queues it, bounded (QUEUE_SIZE; beyond it the oldest are dropped and counted as
`queue_full`), for `poll` to check on the daemon's thread. The arrival stamps, not the poll time, feed
the clock estimate.

Zenoh's LowLatency unicast transport (`transport/unicast/lowlatency`, which needs
`transport/unicast/qos/enabled` false: LOW_LATENCY): a publication is written to the socket from the
publishing thread instead of being handed to zenoh's tx thread. Measured (zenoh 1.10.2, 2026-12-25,
hil.peer_link_bench's 8 processes on 2 cores, alternated with the default transport in one session,
8 s windows, runs/peerlink; other work held the load at 8-17): at nice 0 its p99 was lower in 7 of 8
adjacent pairs (44.0 -> 13.1, 39.3 -> 33.8, 48.0 -> 33.9, 32.5 -> 23.0, 43.8 -> 42.6, 44.5 -> 30.8,
140.0 -> 68.4; 48.0 -> 72.6 ms the other way), median p99 33.9 against 44.2 ms and p50 7.7 against
9.6 ms over those runs; at nice 5, 2 pairs went the other way (21.5 -> 34.7, 11.4 -> 17.4 ms). A small
gain at most beside that noise, taken because it costs nothing we use: the link sets no priorities
(QoS off), and the transport does not fragment (a 65,000-byte put was lost, 30,000 passed; our messages
are at most MAX_MESSAGE_BYTES, 16 kB). Mixing is safe: the transport is negotiated, so a daemon of an
older config (zenoh's defaults) and this one connect and exchange on the default transport (QoS off if
either side has it off); tested.

Tried and not set:
- The tokio runtimes, `ZENOH_RUNTIME` (RON, read once when zenoh first needs a runtime; setting
  os.environ before the first `zenoh.open` is enough): by default app, acc, tx and net one worker each
  and rx two, 11 threads a process with the Python one. `(rx: (handover: app), acc: (handover: app),
  tx: (handover: app), net: (handover: app), app: (worker_threads: 1))` leaves 6 and cuts the voluntary
  context switches a received message costs by about a third (11 against 16), but its latency did not
  differ beyond the noise (p99 20.6-34.7 ms in 5 runs against 11.4-48.0 in 6 of the same sessions), and
  one worker for all of zenoh's I/O waits whenever a subscriber callback waits for the GIL, which a
  daemon's tick holds for milliseconds. `rx: (worker_threads: 1)` alone: no difference in 2 runs.
- `transport/link/tx/batching`: express publications skip batching already.
- Phases: the bench's 8 vehicles send at the same instant (the worst case); spread 12.5 ms apart the
  latency was the same at that load (p99 34.9 and 38.9 ms).
What the latency is made of: the link adds 0.1-1.5 ms at p50 to raw zenoh puts of the same size on the
same sessions (CDR, signing, the callback's stamp); the rest is the scheduling of 8 processes' threads
on 2 cores. On a quiet machine (load 0.5) raw zenoh alone had a p99 of 6.1 ms: zenoh's own path misses
the 5 ms aim with 8 processes on 2 cores.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Final

import zenoh

from edge.swarm.auth import DropReason, load_swarm_key
from edge.swarm.config import SwarmConfig
from edge.swarm.link import PeerLink, subscription

log = logging.getLogger(__name__)

RX_MAX_MESSAGE_BYTES: Final = 65_536
QUEUE_SIZE: Final = 4096
# Zenoh's LowLatency unicast transport (see the module docstring); zenoh refuses it with QoS on.
LOW_LATENCY: Final[dict[str, Any]] = {
    "transport/unicast/lowlatency": True,
    "transport/unicast/qos/enabled": False,
}


class PeerLinkError(Exception):
    """The zenoh session cannot be opened (a listen endpoint taken, say); the message says why."""


def zenoh_config(config: SwarmConfig) -> zenoh.Config:
    conf = zenoh.Config()
    settings: dict[str, Any] = {
        "mode": "peer",
        "listen/endpoints": list(config.listen_endpoints()),
        "connect/endpoints": list(config.connect_endpoints()),
        "scouting/multicast/enabled": config.multicast_scouting,
        "scouting/gossip/enabled": config.gossip_scouting,
        "transport/shared_memory/enabled": False,
        "transport/link/rx/max_message_size": RX_MAX_MESSAGE_BYTES,
        **LOW_LATENCY,
    }
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class ZenohPeerLink(PeerLink):
    """The live daemon's peer link (see the module docstring); `close()` ends the session."""

    def __init__(
        self,
        config: SwarmConfig,
        *,
        key: bytes | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        super().__init__(
            swarm_name=config.swarm_name,
            vehicle_id=config.vehicle_id,
            roster=config.ids,
            key=key if key is not None else load_swarm_key(config.key_file),
            wall_clock_ns=wall_clock_ns,
            timesync_period_s=config.timesync_period_s,
            max_clock_skew_s=config.max_clock_skew_s,
        )
        self.config = config
        self._clock = clock
        self._queue: deque[tuple[str, bytes, int]] = deque(maxlen=QUEUE_SIZE)
        self._overflow = 0
        self._lock = threading.Lock()
        self._closed = False
        try:
            self.session = zenoh.open(zenoh_config(config))
        except zenoh.ZError as exc:
            raise PeerLinkError(f"cannot open the zenoh session: {exc}") from None
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscriber = self.session.declare_subscriber(
            subscription(config.swarm_name), self._on_sample, allowed_origin=zenoh.Locality.REMOTE
        )
        log.info(
            "peer link: vehicle %d of %s in swarm %r; listening on %s, connecting to %s",
            config.vehicle_id,
            list(config.ids),
            config.swarm_name,
            ", ".join(config.listen_endpoints()) or "nothing",
            ", ".join(config.connect_endpoints()) or "nothing",
        )

    def connected_peers(self) -> int:
        """How many zenoh peers the session is connected to now."""
        return len(self.session.info.peers_zid())

    # ------------------------------------------------------------------ zenoh's thread
    def _on_sample(self, sample: zenoh.Sample) -> None:
        arrival = self._clock()
        item = (str(sample.key_expr), sample.payload.to_bytes(), arrival)
        with self._lock:
            if len(self._queue) == QUEUE_SIZE:
                self._overflow += 1
            self._queue.append(item)

    # ------------------------------------------------------------------ PeerLink
    def _put(self, key: str, data: bytes, now_ns: int) -> None:
        if self._closed:
            raise PeerLinkError("the peer link is closed")
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(
                key, express=True, congestion_control=zenoh.CongestionControl.DROP
            )
        pub.put(data)

    def _take(self, now_ns: int) -> list[tuple[str, bytes, int]]:
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
            overflow, self._overflow = self._overflow, 0
        if overflow:
            self.stats.drops[DropReason.QUEUE_FULL.value] += overflow
        return items

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            # zenoh's stubs leave these untyped.
            self._subscriber.undeclare()  # type: ignore[no-untyped-call]
            for pub in self._publishers.values():
                pub.undeclare()  # type: ignore[no-untyped-call]
            self.session.close()  # type: ignore[no-untyped-call]
        except zenoh.ZError as exc:
            log.warning("peer link: closing the zenoh session: %s", exc)
