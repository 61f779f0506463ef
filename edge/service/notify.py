"""systemd's notify protocol (sd_notify(3)): READY=1, STATUS=..., WATCHDOG=1, STOPPING=1 to $NOTIFY_SOCKET.

One datagram per call on a unix datagram socket, never blocking the caller; without NOTIFY_SOCKET (not
started by systemd) every call does nothing. The watchdog period comes from WATCHDOG_USEC, honoured only
when WATCHDOG_PID is unset or names this process, as sd_watchdog_enabled(3) does.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Sends notify messages to the socket named in `env` (the process environment by default)."""

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        env = os.environ if env is None else env
        self.address: str | None = None
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failed = 0
        path = env.get("NOTIFY_SOCKET", "")
        if path:
            # "@name" is a socket in the abstract namespace.
            self.address = "\0" + path[1:] if path.startswith("@") else path
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        self.watchdog_interval_s: float | None = None
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        if usec and (not pid or pid == str(os.getpid())):
            try:
                value = int(usec)
            except ValueError:
                log.warning("WATCHDOG_USEC=%r is not an integer: watchdog pings off", usec)
            else:
                if value > 0:
                    self.watchdog_interval_s = value / 1e6

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        """Send `message` (newline-separated assignments); False when not sent. Never raises."""
        if self._sock is None or self.address is None:
            return False
        try:
            self._sock.sendto(message.encode("utf-8", "replace"), self.address)
        except OSError as exc:
            self.failed += 1
            if self.failed == 1:
                log.warning("sd_notify to %r failed: %s", self.address, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, text: str) -> bool:
        # STATUS is one line in systemctl status.
        return self.notify("STATUS=" + text.replace("\n", " "))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1" + (f"\nSTATUS={status}" if status else ""))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
