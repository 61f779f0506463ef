"""Command delivery with ACK, retry and timeout, on the core's clock (no I/O: the driver sends for it).

MAVSDK's numbers are the anchor: a command is sent up to 4 times, 0.5 s apart, and times out 2 s after
the first send. A newer command of the same kind replaces a pending one (its ACK would be ambiguous).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from edge.core.types import Command

log = logging.getLogger(__name__)

NS = 1_000_000_000
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """What became of a command: accepted, refused with a MAV_RESULT, or timed out (result None)."""

    command: Command
    mav_cmd: int
    result: int | None
    t_ns: int
    attempts: int

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED


@dataclass(slots=True)
class _Pending:
    command: Command
    mav_cmd: int
    first_sent_ns: int
    last_sent_ns: int
    attempts: int


class CommandTracker:
    """Tracks in-flight commands; `due` says what to (re)send now, `on_ack` and `expire` resolve them."""

    def __init__(self, *, retries: int = 4, retry_interval_s: float = 0.5, timeout_s: float = 2.0) -> None:
        self.retries = retries
        self.retry_ns = int(retry_interval_s * NS)
        self.timeout_ns = int(timeout_s * NS)
        self._pending: dict[int, _Pending] = {}

    def submit(self, command: Command, mav_cmd: int) -> None:
        if mav_cmd in self._pending:
            log.info("command %d replaced before its ACK", mav_cmd)
        self._pending[mav_cmd] = _Pending(command, mav_cmd, -1, -1, 0)

    def due(self, t_ns: int) -> list[tuple[Command, int, int]]:
        """(command, mav_cmd, confirmation) to send now; confirmation counts retransmissions."""
        out = []
        for p in self._pending.values():
            if p.attempts == 0 or (p.attempts < self.retries and t_ns - p.last_sent_ns >= self.retry_ns):
                if p.attempts == 0:
                    p.first_sent_ns = t_ns
                out.append((p.command, p.mav_cmd, p.attempts))
                p.attempts += 1
                p.last_sent_ns = t_ns
        return out

    def on_ack(self, mav_cmd: int, result: int, t_ns: int) -> CommandOutcome | None:
        p = self._pending.get(mav_cmd)
        if p is None:
            return None
        if result == MAV_RESULT_IN_PROGRESS:
            # Long-running command: keep waiting, but stop retransmitting.
            p.attempts = self.retries
            return None
        del self._pending[mav_cmd]
        return CommandOutcome(p.command, mav_cmd, result, t_ns, p.attempts)

    def expire(self, t_ns: int) -> list[CommandOutcome]:
        out = []
        for mav_cmd, p in list(self._pending.items()):
            if p.attempts > 0 and t_ns - p.first_sent_ns >= self.timeout_ns:
                del self._pending[mav_cmd]
                out.append(CommandOutcome(p.command, mav_cmd, None, t_ns, p.attempts))
        return out

    def pending(self) -> int:
        return len(self._pending)
