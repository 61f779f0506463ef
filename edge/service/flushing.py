"""A background thread that flushes a log writer at a fixed wall-clock interval.

The flight recorder and the tlog writer keep records in memory between flushes, so the control loop
never waits on the disk; this thread bounds how old the newest data on disk can be, even when the
records stop coming (a lost link is exactly when the last second matters).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

logger = logging.getLogger(__name__)


class PeriodicFlusher:
    """Calls `flush` every `interval_s` seconds on a daemon thread until `stop()`.

    A daemon thread, so a process that dies or forgets to close still exits; what it had flushed
    stays readable. The first exception from `flush` stops the thread and is kept in `error`, for
    the owner to raise on its next call: a logging failure must surface, not vanish in a thread.
    """

    def __init__(self, flush: Callable[[], None], interval_s: float, name: str) -> None:
        if not (isinstance(interval_s, int | float) and math.isfinite(interval_s) and interval_s > 0):
            raise ValueError(
                f"{name}: flush interval must be a positive number of seconds, got {interval_s!r}"
            )
        self._flush = flush
        self.interval_s = float(interval_s)
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self._flush()
            except Exception as exc:
                self.error = exc
                logger.exception("%s: flush failed, no more periodic flushes", self._thread.name)
                return

    def stop(self) -> None:
        """Stop and join the thread (idempotent); a flush in progress finishes first."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
