"""The "peer link" benchmark: 8 ZenohPeerLinks on loopback, each broadcasting its state at 10 Hz.

Each vehicle is its own process (as 8 daemons would be), fully connected over tcp/127.0.0.1. Measured:
the state's bytes a second per vehicle as the link publishes them; every byte the TCP connections
carried (zenoh framing, the timesync messages and keep-alives; `ss -ti` bytes_sent, so no TCP/IP
headers); the latency from `send` to the arrival stamp at each receiver (CLOCK_MONOTONIC is one clock
for all processes); and the CPU cost of encoding and checking one message.
Beside them, in the same run: a MAVLink 2 ODOMETRY at 10 Hz (its own position, velocity and covariance
message), and raw zenoh puts of the same size on the same sessions without signing or CDR, at 10 Hz
half a period after the states (all 8 vehicles send their states at the same instant, the worst case;
the raw puts in that same burst would double what each process handles at once).
"""

from __future__ import annotations

import json
import os
import re
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # a worker process must start fast: it never imports the bench (jsbsim...)
    from hil.benchmarks import Row

N_VEHICLES = 8
RATE_HZ = 10.0
_BYTES_SENT = re.compile(r"bytes_sent:(\d+)")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [int(s.getsockname()[1]) for s in socks]
    for s in socks:
        s.close()
    return ports


def _tcp_bytes_sent(ports: list[int]) -> dict[str, int] | None:
    """Bytes sent on each established loopback connection touching `ports` (both ends are ours)."""
    expr: list[str] = []
    for p in ports:
        expr += [*(["or"] if expr else []), "sport", "=", f":{p}", "or", "dport", "=", f":{p}"]
    try:
        out = subprocess.run(
            ["ss", "-tinH", "state", "established", "(", *expr, ")"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    sockets: dict[str, int] = {}
    name = ""
    for line in out.splitlines():
        if not line.startswith((" ", "\t")):
            name = " ".join(line.split()[2:4])  # local and peer address: one socket
        elif (m := _BYTES_SENT.search(line)) is not None and name:
            sockets[name] = int(m.group(1))
    return sockets


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


def _odometry_bytes_per_s() -> float:
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    cov = [0.01] * 21
    msg = mav.odometry_encode(
        0, 1, 8, 1.0, 2.0, -3.0, [1, 0, 0, 0], 0.5, 0.1, 0.0, 0, 0, 0, cov, cov, 0, 0, 0
    )
    return len(msg.pack(mav)) * RATE_HZ


def _cpu_us_per_message() -> tuple[float, float]:
    from edge.core.types import PeerState
    from edge.swarm.lockstep import LockstepBus, LockstepLinkParams
    from edge.swarm.messages import OwnState

    cov = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.09))
    st = OwnState((1.0, 2.0, -3.0), (0.5, 0.0, 0.0), cov, cov, 0.5, "navigate", True)
    bus = LockstepBus(LockstepLinkParams(latency_s=0.0), seed=1)
    a, b = bus.attach(1, (1, 2), bytes(32)), bus.attach(2, (1, 2), bytes(32))
    b.poll(0)
    n = 2000
    t0 = time.thread_time()
    for k in range(n):
        a.send("state", st, 1_000 + k)
    t1 = time.thread_time()
    got = [m for m in b.poll(10_000) if isinstance(m.payload, PeerState)]
    t2 = time.thread_time()
    assert len(got) == n
    return (t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6


def _worker(vid: int, ports: list[int], key_file: Path, start_ns: int, seconds: float, out: Path) -> None:
    """One vehicle: from `start_ns` send the state at 10 Hz (and a raw zenoh put of the same size) for
    `seconds`, polling every 2 ms; write what it measured to `out` (JSON)."""
    import zenoh

    from edge.core.types import PeerState
    from edge.swarm.config import RosterEntry, SwarmConfig
    from edge.swarm.messages import OwnState
    from edge.swarm.zenoh_link import ZenohPeerLink

    roster = tuple(RosterEntry(i + 1, f"tcp/127.0.0.1:{p}") for i, p in enumerate(ports))
    link = ZenohPeerLink(SwarmConfig(vehicle_id=vid, roster=roster, key_file=key_file, swarm_name="bench"))
    raw_ms: list[float] = []

    def on_raw(sample: zenoh.Sample) -> None:
        arrival = time.monotonic_ns()
        (sent,) = struct.unpack_from("<q", sample.payload.to_bytes())
        if start_ns + 1_000_000_000 <= sent < start_ns + 1_000_000_000 + round(seconds * 1e9):
            raw_ms.append((arrival - sent) / 1e6)

    sub = link.session.declare_subscriber("rawbench/*", on_raw, allowed_origin=zenoh.Locality.REMOTE)
    pub = link.session.declare_publisher(f"rawbench/{vid}", express=True)
    cov = ((0.04, 0.0, 0.0), (0.0, 0.04, 0.0), (0.0, 0.0, 0.09))
    st = OwnState((float(vid), 2.0, -3.0), (0.5, 0.0, 0.0), cov, cov, 0.5, "navigate", True)
    peers_at_start = 0
    while (now := time.monotonic_ns()) < start_ns:
        peers_at_start = link.connected_peers()
        time.sleep(0.01)
    measure_from = start_ns + 1_000_000_000  # one second of warm-up
    window_end = measure_from + round(seconds * 1e9)
    end = window_end + 1_500_000_000  # traffic goes on while the bench reads the sockets' counters
    period = round(1e9 / RATE_HZ)
    next_send, state_bytes, state_count, latency_ms = start_ns, 0, 0, []
    # The raw puts go half a period after the states: in the same burst they would double the messages
    # every process handles at once and inflate both latencies.
    next_raw, raw_size = start_ns + period // 2, 0
    app_bytes0 = app_bytes1 = -1
    while (now := time.monotonic_ns()) < end:
        if now >= measure_from and app_bytes0 < 0:
            app_bytes0 = link.stats.bytes_sent
        if now >= window_end and app_bytes1 < 0:
            app_bytes1 = link.stats.bytes_sent
        in_window = measure_from <= now < window_end
        if now >= next_send:
            wire = link.send("state", st, now)
            if wire is not None:
                if in_window:
                    state_bytes += len(wire)
                    state_count += 1
                raw_size = len(wire)
            # On schedule; a process held up by the machine does not catch up in a burst.
            next_send = next_send + period if now - next_send < period else now + period
        if now >= next_raw:
            if raw_size:
                pub.put(struct.pack("<q", time.monotonic_ns()) + bytes(raw_size - 8))
            next_raw = next_raw + period if now - next_raw < period else now + period
        for m in link.poll(time.monotonic_ns()):
            if isinstance(m.payload, PeerState) and measure_from <= m.sent_t_ns < window_end:
                latency_ms.append((m.received_t_ns - m.sent_t_ns) / 1e6)
        link.take_sent()
        time.sleep(0.002)
    result = {
        "state_bytes": state_bytes,
        "state_count": state_count,
        "app_bytes": app_bytes1 - app_bytes0,
        "latency_ms": latency_ms,
        "raw_ms": list(raw_ms),
        "drops": link.stats.dropped,
        "peers": peers_at_start,
    }
    sub.undeclare()  # type: ignore[no-untyped-call]
    pub.undeclare()  # type: ignore[no-untyped-call]
    link.close()
    out.write_text(json.dumps(result))


def bench_peer_link(quick: bool) -> list[Row]:
    from hil.benchmarks import Row

    seconds = 4.0 if quick else 15.0
    load_before = os.getloadavg()[0]
    ports = _free_ports(N_VEHICLES)
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "swarm.key"
        key_file.write_text(bytes(range(32)).hex())
        # Time for 8 processes to start and connect: a loaded machine (load 20 on 2 cores) needs over 12 s.
        start_ns = time.monotonic_ns() + 30_000_000_000
        outs = [Path(tmp) / f"v{i}.json" for i in range(1, N_VEHICLES + 1)]
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "hil.peer_link_bench",
                    str(i),
                    ",".join(map(str, ports)),
                    str(key_file),
                    str(start_ns),
                    str(seconds),
                    str(out),
                ],
                env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
            )
            for i, out in enumerate(outs, start=1)
        ]
        time.sleep(max(0.0, (start_ns - time.monotonic_ns()) / 1e9 + 1.2))
        tcp0, t0 = _tcp_bytes_sent(ports), time.monotonic()
        time.sleep(seconds)
        tcp1, elapsed = _tcp_bytes_sent(ports), time.monotonic() - t0
        for p in procs:
            p.wait(timeout=60)
        if any(p.returncode != 0 for p in procs):
            raise RuntimeError(f"a peer-link worker failed: exit codes {[p.returncode for p in procs]}")
        results = [json.loads(o.read_text()) for o in outs]
    latency = [x for r in results for x in r["latency_ms"]]
    raw = [x for r in results for x in r["raw_ms"]]
    sent = sum(r["state_count"] for r in results)
    if sent == 0:
        raise RuntimeError("peer link bench: no worker sent in the window (they started too late?)")
    state_bps = sum(r["state_bytes"] for r in results) / sent * RATE_HZ  # bytes a message x 10 Hz
    app_bps = statistics.mean(r["app_bytes"] for r in results) / seconds
    drops = sum(r["drops"] for r in results)
    links = N_VEHICLES - 1
    late = sum(r["peers"] < links for r in results)
    late_text = f"; {late} of {N_VEHICLES} not yet connected to all peers at the start" if late else ""
    # The raw puts (as large as the states) share the connections: half the traffic is theirs.
    both = [k for k in tcp1 or {} if k in (tcp0 or {}) and (tcp1 or {})[k] >= (tcp0 or {})[k]]
    if tcp0 is not None and tcp1 is not None and both:
        # Both ends of a pair connect and zenoh uses one connection of a pair: per directed pair, not socket.
        # Normalised by the states actually sent (a loaded machine sends fewer than 10 a second).
        per_msg = (
            sum(tcp1[k] - tcp0[k] for k in both)
            / 2
            / (N_VEHICLES * links)
            / (sent / N_VEHICLES)
            * seconds
            / elapsed
        )
        per_peer = per_msg * RATE_HZ
        tcp = (
            f"{per_peer:.0f} B/s to each of its {links} peers at 10 Hz ({per_msg:.0f} B a state, "
            f"timesync included; {per_peer * links:.0f} B/s in all)"
        )
    else:
        tcp = "n/a (no ss, or no connection stayed up through the run)"
    enc_us, dec_us = _cpu_us_per_message()
    odometry = _odometry_bytes_per_s()
    load = os.getloadavg()[0]
    return [
        Row(
            "peer link: state bytes/s a vehicle at 10 Hz (the signed CDR messages published)",
            f"{state_bps:.0f} B/s ({state_bps / RATE_HZ:.0f} B a message)",
            f"MAVLink 2 ODOMETRY (position, velocity, covariances) at 10 Hz, signed: {odometry:.0f} B/s",
            "<= 1 kB/s",
        ),
        Row(
            "peer link: bytes/s a vehicle on its TCP connections "
            "(zenoh framing, 1 Hz timesync, keep-alives; no TCP/IP headers; zenoh sends to each peer)",
            tcp,
            f"published by the link (states + timesync) as measured: {app_bps:.0f} B/s "
            f"at {sent / N_VEHICLES / seconds:.1f} states a second",
            "",
        ),
        Row(
            f"peer link latency, send to arrival, loopback, {N_VEHICLES} zenoh peers, a process each: "
            "p50 / p99",
            f"{_pct(latency, 50):.3f} / {_pct(latency, 99):.3f} ms "
            f"({len(latency)} received of {sent * links} sent, {drops} dropped{late_text}; "
            f"load average {load_before:.1f} before, {load:.1f} after, on {os.cpu_count()} cores)",
            f"raw zenoh put of the same size, same sessions, no signing or CDR, half a period later: "
            f"{_pct(raw, 50):.3f} / {_pct(raw, 99):.3f} ms",
            "p99 < 5 ms",
        ),
        Row(
            "peer link CPU a state message (thread CPU clock): encode + sign / verify + decode + clock",
            f"{enc_us:.0f} / {dec_us:.0f} us",
            "the daemon's 50 Hz tick: 20,000 us",
            "",
        ),
    ]


if __name__ == "__main__":
    vid, ports, key_file, start_ns, seconds, out = sys.argv[1:7]
    _worker(
        int(vid), [int(p) for p in ports.split(",")], Path(key_file), int(start_ns), float(seconds), Path(out)
    )
