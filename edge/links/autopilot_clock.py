"""The autopilot's boot clock on this companion's clock, from MAVLink TIMESYNC exchanges.

A sensor message from the autopilot says when its value was sampled on the autopilot's clock
(GPS_RAW_INT.time_usec, DISTANCE_SENSOR.time_boot_ms, ...), which is not the time it reaches the companion:
a GPS fix is typically tens of milliseconds old when it arrives. To stamp inputs with their sample time
the companion needs the offset between the two clocks. MAVLink's TIMESYNC protocol gives it (common.xml;
PX4's and ArduPilot's `Timesync`, MAVROS's `sys_time` plugin): the companion sends TIMESYNC(tc1 = 0,
ts1 = its time in ns), the autopilot answers TIMESYNC(tc1 = its time in ns, ts1 echoed). With t_rx the
answer's arrival on the companion's clock:

    rtt = t_rx - ts1            offset = tc1 - (ts1 + rtt / 2)     (autopilot minus companion, ns)

which is exact when the two legs take equally long; its error is at most rtt / 2. Of the last `window`
answers the one with the shortest round trip is used (the least queueing, so the least asymmetry), so a
delayed answer does not move the offset; a clock drift of 50 ppm moves it by 50 us a second, far below
any sensor latency, so no drift is estimated.

Each answer also bounds the offset for certain: the autopilot read tc1 between ts1 and t_rx on this
clock, so offset lies in [tc1 - t_rx, tc1 - ts1]. An older answer whose interval does not meet the newest's
describes a clock that has since moved (an autopilot's clock that stalled or slewed; on the bench, a
simulation that fell behind real time and so runs its boot clock slow): it is dropped (counted in
`moved`), so the shortest round trip is chosen among answers that still agree with the newest. Without
that, a fast old answer would hold a stale offset for the whole window and put every sample time off by
the clock's movement (seen: 0.44 s on a loaded bench, the filters refused the fixes as too old).

Sans-I/O: `request(t_ns)` is the ts1 to send, `on_reply` takes an answer, `to_local_ns` maps a stamp. An
answer that cannot be one to this companion (its echo after its arrival, or older than `max_rtt_s`) is
refused and counted. An answer whose offset is more than `jump_s` from the current one means a clock
restarted (the autopilot rebooted): the older answers are forgotten. The replay feeds a log's answers
through the same code, so its offsets are the flight's: nothing here reads a clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

NS = 1_000_000_000
_WRAP_MS = 1 << 32  # time_boot_ms is a uint32


@dataclass(slots=True)
class ClockCounters:
    requests: int = 0
    replies: int = 0
    refused: int = 0  # an echo after its own arrival, or a round trip beyond max_rtt_s
    jumps: int = 0  # answers whose offset moved by more than jump_s: the old ones were forgotten
    moved: int = 0  # older answers dropped because their offset bounds no longer meet the newest's


class AutopilotClock:
    """The offset of the autopilot's clock from this companion's, from TIMESYNC round trips."""

    def __init__(self, *, window: int = 8, max_rtt_s: float = 1.0, jump_s: float = 1.0) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        if not max_rtt_s > 0:
            raise ValueError(f"max_rtt_s must be > 0, got {max_rtt_s!r}")
        # (rtt_ns, offset_ns, lowest_ns, highest_ns): the estimate and the bounds the answer puts on it
        self._samples: deque[tuple[int, int, int, int]] = deque(maxlen=window)
        self._max_rtt_ns = round(max_rtt_s * NS)
        self._jump_ns = round(jump_s * NS)
        self._offset_ns: int | None = None
        self._rtt_ns: int | None = None
        self._remote_ns = 0  # the newest autopilot time an answer said (to unwrap time_boot_ms)
        self.counters = ClockCounters()

    @property
    def offset_ns(self) -> int | None:
        """Autopilot time minus companion time (ns); None before the first answer."""
        return self._offset_ns

    @property
    def rtt_ns(self) -> int | None:
        """The round trip of the answer the offset comes from (its error is at most half of it)."""
        return self._rtt_ns

    def request(self, t_ns: int) -> int:
        """The ts1 of a TIMESYNC request sent now (the companion's time in ns)."""
        self.counters.requests += 1
        return t_ns

    def on_reply(self, tc1_ns: int, ts1_ns: int, t_rx_ns: int) -> bool:
        """An answer (tc1 != 0) that arrived at t_rx_ns; False (counted) when it cannot be one to us."""
        rtt = t_rx_ns - ts1_ns
        if tc1_ns <= 0 or rtt < 0 or rtt > self._max_rtt_ns:
            self.counters.refused += 1
            return False
        self.counters.replies += 1
        offset = tc1_ns - (ts1_ns + rtt // 2)
        if self._offset_ns is not None and abs(offset - self._offset_ns) > self._jump_ns:
            # A clock restarted (the autopilot rebooted, the companion's clock was set): the old answers
            # describe another clock.
            self.forget()
            self.counters.jumps += 1
        lowest, highest = tc1_ns - t_rx_ns, tc1_ns - ts1_ns
        agreeing = [s for s in self._samples if s[2] <= highest and s[3] >= lowest]
        if len(agreeing) < len(self._samples):
            self.counters.moved += len(self._samples) - len(agreeing)
            self._samples.clear()
            self._samples.extend(agreeing)
        self._samples.append((rtt, offset, lowest, highest))
        self._rtt_ns, self._offset_ns = min(self._samples)[:2]
        self._remote_ns = max(self._remote_ns, tc1_ns)
        return True

    def forget(self) -> None:
        """Drop the offset (the autopilot rebooted: its clock started again); the next answer restores it."""
        self._samples.clear()
        self._offset_ns = self._rtt_ns = None
        self._remote_ns = 0

    def to_local_ns(self, remote_ns: int) -> int | None:
        """An autopilot time (ns since its boot) on this companion's clock; None before any answer."""
        if self._offset_ns is None:
            return None
        return remote_ns - self._offset_ns

    def boot_ms_to_ns(self, time_boot_ms: int) -> int:
        """A uint32 time_boot_ms as ns since boot, unwrapped (49.7 days) to the epoch nearest the clock's."""
        wraps = round((self._remote_ns / 1_000_000 - time_boot_ms) / _WRAP_MS)
        return (time_boot_ms + max(wraps, 0) * _WRAP_MS) * 1_000_000
