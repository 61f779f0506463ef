"""`python -m hil.benchmarks --only "live view"`: what the live view costs the thread that ticks the core.

A `CorePublisher` is fed 50 Hz core ticks of a vehicle with 7 peer tracks whose separation filter changes
every other setpoint (the worst case: a separation message each such tick), at the daemon's default
`rate_hz` of 10 and at 50. Measured: CPU seconds of the calling thread (`time.thread_time`) per tick,
with nobody watching (nothing is built) and with every topic subscribed by an MCAP sink on the view's
context (every message built and encoded in this thread, as for a WebSocket client; the sending is the
server's own threads either way). Reported beside the daemon's 20 ms tick period.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Final

import foxglove

from edge.core.estimation.peers import PeerTrack
from edge.core.pipeline import TickOutput
from edge.core.separation import SeparationReport
from edge.core.types import AltitudeEstimate, Cov3, HorizontalEstimate
from edge.live.view import CorePublisher, LiveView

if TYPE_CHECKING:
    from hil.benchmarks import Row

NS: Final = 1_000_000_000
TICK_NS: Final = NS // 50
PEERS: Final = 7
_COV: Final[Cov3] = ((0.04, 0.01, 0.0), (0.01, 0.09, 0.0), (0.0, 0.0, 0.01))


def _ticks(n: int) -> list[TickOutput]:
    out = []
    alt_cov: Cov3 = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
    for k in range(n):
        t = k * TICK_NS
        peers = tuple(
            PeerTrack(p, t, (2.0 * p, 1.0, -3.0), (1.0, 0.0, 0.0), _COV, _COV, t, t, t, None, 0.0)
            for p in range(2, 2 + PEERS)
        )
        alt = AltitudeEstimate(t, 3.0, 0.0, 0.0, alt_cov, True, False)
        hor = HorizontalEstimate(t, (10.0, 20.0), (0.0, 2.0), (0.01,) * 16, True)
        filtered = (0.5, 1.5, 0.0) if k % 2 else (0.0, 2.0, 0.0)
        rep = SeparationReport(t, (0.0, 2.0, 0.0), filtered, 2 if k % 2 else None, 2, 0.7, True, PEERS)
        out.append(TickOutput(t, None, (), alt, hor, "cross", (), "", False, "", peers=peers, separation=rep))
    return out


def cpu_us_per_tick(rate_hz: float, watched: bool, n: int) -> float:
    """Mean CPU microseconds of this thread per `CorePublisher.tick`."""
    view = LiveView.start("127.0.0.1", 0, "bench", rate_hz=rate_hz)
    try:
        pub = CorePublisher(view, 1, 0.0, own_scene=True)
        ticks = _ticks(n)
        with tempfile.TemporaryDirectory() as tmp:
            sink = foxglove.open_mcap(Path(tmp) / "live.mcap", context=view.context) if watched else None
            try:
                c0 = time.thread_time()
                for out in ticks:
                    pub.tick(out, (0.0, 0.0, 0.3))
                cpu = time.thread_time() - c0
            finally:
                if sink is not None:
                    sink.close()
        return cpu / n * 1e6
    finally:
        view.close()


def bench_live_view(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    n = 500 if quick else 3000
    rows = []
    for rate_hz in (10.0, 50.0):
        idle = min(cpu_us_per_tick(rate_hz, False, n) for _ in range(1 if quick else 3))
        busy = min(cpu_us_per_tick(rate_hz, True, n) for _ in range(1 if quick else 3))
        rows.append(
            Row(
                f"live view CPU per 50 Hz core tick, {PEERS} peer tracks, frames at {rate_hz:g} Hz",
                f"{busy:.0f} us watched ({busy / 200:.1f} % of a 20 ms tick); {idle:.1f} us unwatched",
                "the 20 ms tick period; unwatched: nothing is built",
                "-",
            )
        )
    return rows
