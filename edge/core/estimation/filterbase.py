"""The plumbing the altitude and horizontal Kalman filters share: the input clock, the verdict counters,
the advance to an input's time with a capped forward gap, and the freshness of the last measurement.

A filter subclasses `TimedKalmanFilter`, gives its `name` (the log's prefix), its `_log` and its
`_predict(state_t_ns, dt_ns)`, and starts each input with `if (v := self._admit(source, t_ns)) is not
None: return v`. What it measures and how it models it stays in its own module; only the bookkeeping is
here.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from edge.core.estimation.common import NS_PER_S, InputClock, Source, Verdict, VerdictCounts
from edge.core.estimation.kalman import LinearKalman


class TimedKalmanFilter(ABC):
    """A LinearKalman of `dim_x` states driven by time-stamped inputs (see `InputClock`).

    Inputs up to `max_lag_s` behind the state are fused at the state time; older ones, and any older than
    the same source's previous input, are refused as OUT_OF_ORDER and counted. A forward gap longer than
    `max_predict_dt_s` is predicted with that capped dt (`_capped_dt`), counted in `time_jumps` and marks
    the estimate `uncertain` until the next accepted measurement (`_measured`).
    """

    name: ClassVar[str] = "filter"
    """The log's prefix ("altitude")."""
    _log: ClassVar[logging.Logger] = logging.getLogger(__name__)
    """The subclass's module logger, so its messages keep their logger name."""

    def __init__(self, dim_x: int, *, max_lag_s: float, max_predict_dt_s: float) -> None:
        self._kf = LinearKalman(np.zeros((dim_x, 1)), np.eye(dim_x))
        self._clock = InputClock(round(max_lag_s * NS_PER_S))
        self._counts = VerdictCounts()
        self._max_predict_dt_s = max_predict_dt_s
        self._initialised = False
        self._last_measured_ns: int | None = None
        self.uncertain = False
        self.time_jumps = 0

    # ------------------------------------------------------------------------------------------ inputs
    def predict_to(self, t_ns: int) -> Verdict:
        """Advance the state to `t_ns` (the core's tick) without a measurement."""
        if (refused := self._admit(Source.CLOCK, t_ns)) is not None:
            return refused
        self._advance(t_ns)
        return self._counts.add(Source.CLOCK, Verdict.ACCEPTED)

    # ------------------------------------------------------------------------------------------ output
    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def state_t_ns(self) -> int | None:
        return self._clock.state_t_ns

    def count(self, source: Source, verdict: Verdict) -> int:
        return self._counts.get(source, verdict)

    def counts(self) -> dict[tuple[Source, Verdict], int]:
        return dict(self._counts.snapshot())

    # ------------------------------------------------------------------------------------------ internals
    def _admit(self, source: Source, t_ns: int) -> Verdict | None:
        """None when the input's time stamp is admitted; else its OUT_OF_ORDER verdict, counted."""
        if self._clock.admit(source, t_ns):
            return None
        # The counter is the record; the log says it once per source so a disordered replay cannot flood it.
        if self._counts.get(source, Verdict.OUT_OF_ORDER) == 0:
            self._log.warning(
                "%s: %s time stamp %d refused (state at %s)",
                self.name,
                source.value,
                t_ns,
                self._clock.state_t_ns,
            )
        return self._counts.add(source, Verdict.OUT_OF_ORDER)

    def _measured(self, t_ns: int) -> None:
        """A measurement was accepted at `t_ns`: the estimate is fresh and no longer uncertain."""
        last = self._last_measured_ns
        self._last_measured_ns = t_ns if last is None else max(last, t_ns)
        self.uncertain = False

    def _measured_within(self, t_ns: int, timeout_s: float) -> bool:
        """Started, and a measurement was accepted within `timeout_s` before `t_ns`."""
        last = self._last_measured_ns
        return self._initialised and last is not None and t_ns - last <= timeout_s * NS_PER_S

    def _advance(self, t_ns: int) -> None:
        """Move the state time forward to `t_ns`, predicting when started; never backwards."""
        state_t = self._clock.state_t_ns
        if state_t is None:
            self._clock.state_t_ns = t_ns
            return
        if t_ns <= state_t:
            return
        if self._initialised:
            self._predict(state_t, t_ns - state_t)
        self._clock.state_t_ns = t_ns

    def _capped_dt(self, dt_ns: int) -> tuple[float, float]:
        """(dt, excess) in seconds: a gap beyond `max_predict_dt_s` is predicted with that dt (a stale
        rate is not extrapolated across it); the excess is what the covariance must still grow by."""
        dt = dt_ns / NS_PER_S
        if dt <= self._max_predict_dt_s:
            return dt, 0.0
        excess = dt - self._max_predict_dt_s
        dt = self._max_predict_dt_s
        self.time_jumps += 1
        self.uncertain = True
        self._log.warning("%s: %.3f s gap, predicted with %.3f s", self.name, dt + excess, dt)
        return dt, excess

    @abstractmethod
    def _predict(self, state_t_ns: int, dt_ns: int) -> None:
        """Propagate the state from `state_t_ns` by `dt_ns` (each filter's own motion model)."""
