"""Fixtures that start real bench processes on real UDP ports."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest


def _free_udp_block(size: int = 40) -> int:
    """An offset such that the bench's ports 14540+off .. 18570+off+size are all free."""
    for off in range(1000, 9000, 97):
        ports = [p + off for base in (14540, 14550, 14580, 18570) for p in range(base, base + 4)]
        socks = []
        try:
            for port in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return off
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port block for the bench")


@dataclass
class Autopilots:
    proc: subprocess.Popen[bytes]
    offset: int

    def api_port(self, sysid: int = 1) -> int:
        return 14540 + self.offset + sysid - 1

    def bound_port(self, sysid: int = 1) -> int:
        return 14580 + self.offset + sysid - 1


def start_autopilots(*extra: str, count: int = 1) -> Autopilots:
    off = _free_udp_block()
    cmd = [
        sys.executable,
        "-m",
        "hil.cli",
        "autopilot",
        "--count",
        str(count),
        "--port-offset",
        str(off),
        *extra,
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    time.sleep(0.5)
    if proc.poll() is not None:
        out = proc.stdout.read().decode() if proc.stdout else ""
        raise RuntimeError(f"hil autopilot exited at start: {out}")
    return Autopilots(proc, off)


def stop(ap: Autopilots) -> str:
    ap.proc.send_signal(signal.SIGTERM)
    try:
        out, _ = ap.proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        ap.proc.kill()
        out, _ = ap.proc.communicate()
    return out.decode(errors="replace") if out else ""


@pytest.fixture
def autopilot() -> Iterator[Autopilots]:
    ap = start_autopilots()
    yield ap
    stop(ap)
