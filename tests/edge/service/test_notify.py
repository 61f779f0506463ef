"""sd_notify over a real unix datagram socket: READY, STATUS, WATCHDOG, STOPPING; nothing without systemd."""

from __future__ import annotations

import os
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge.service.notify import SystemdNotifier


@pytest.fixture
def sock_path() -> Iterator[tuple[socket.socket, str]]:
    d = Path(tempfile.mkdtemp(prefix="edge-n-", dir="/tmp"))
    path = str(d / "notify")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(1.0)
    yield s, path
    s.close()
    Path(path).unlink()
    d.rmdir()


def test_messages_reach_the_notify_socket_one_datagram_each(sock_path: tuple[socket.socket, str]) -> None:
    s, path = sock_path
    n = SystemdNotifier({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("phase wait_vehicle")
    assert n.status("phase transit\nlink up")
    assert n.watchdog()
    assert n.stopping("SIGTERM")
    got = [s.recv(4096).decode() for _ in range(4)]
    assert got == [
        "READY=1\nSTATUS=phase wait_vehicle",
        "STATUS=phase transit link up",
        "WATCHDOG=1",
        "STOPPING=1\nSTATUS=SIGTERM",
    ]
    assert n.sent == 4
    n.close()


def test_an_abstract_namespace_socket_is_addressed_with_a_leading_nul() -> None:
    name = f"edge-test-{os.getpid()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(1.0)
    try:
        assert SystemdNotifier({"NOTIFY_SOCKET": "@" + name}).ready()
        assert s.recv(100) == b"READY=1"
    finally:
        s.close()


def test_without_notify_socket_every_call_does_nothing() -> None:
    n = SystemdNotifier({})
    assert not n.enabled
    assert not n.ready()
    assert not n.watchdog()
    assert n.watchdog_interval_s is None


def test_a_socket_that_went_away_is_counted_not_raised() -> None:
    n = SystemdNotifier({"NOTIFY_SOCKET": "/tmp/edge-no-such-notify-socket"})
    assert not n.ready()
    assert not n.watchdog()
    assert n.failed == 2


def test_the_watchdog_period_comes_from_watchdog_usec_for_this_process_only() -> None:
    assert SystemdNotifier({"WATCHDOG_USEC": "5000000"}).watchdog_interval_s == 5.0
    mine = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert SystemdNotifier(mine).watchdog_interval_s == 2.0
    other = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert SystemdNotifier(other).watchdog_interval_s is None
    assert SystemdNotifier({"WATCHDOG_USEC": "soon"}).watchdog_interval_s is None
