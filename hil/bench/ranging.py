"""UWB two-way ranging in a lockstep run: the run's radios, and each core fed its ranges as a daemon is.

A scenario declares ranging with a `[uwb]` table (`UwbSpec`: the `hil.sim.uwb.UwbParams` of its radios,
every key optional, and `compare_trackers`); the run plan carries it with its seed (`UwbPlan`). In
lockstep, `RunRanging` steps one `UwbNetwork` with every vehicle's true position after each physics step
(before the cores tick), writes each range its radio publishes as the radio's serial frame
(`hil.sim.uwb.encode_range`, stamped on the radio's own clock: `RADIO_CLOCK_BASE_S` + 10 s x sysid ahead
of sim time) and feeds the bytes to that vehicle's `edge.links.uwb.UwbFrameDecoder` at the vehicle's own
companion clock, as the daemon's driver reads its serial port. So the `PeerRange`s that reach the core are
on the core's clock by the same offset estimate a live daemon uses, and the bench exercises the frame
format and the driver's checks. A vehicle whose daemon is dead is fed nothing (its radio still ranges: the
others hear it). The `uwb_nlos_burst` fault makes every exchange of one vehicle's radio read
non-line-of-sight for its duration (`UwbNetwork.nlos_burst`).

Process mode has no ranging yet (a scenario with `[uwb]` is refused there).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Final

from edge.core.types import PeerRange
from edge.links.uwb import UwbFrameDecoder
from edge.service.bagcodec import UwbStatsSample
from edge.service.logsink import FlightLogSink
from edge.service.validation import Validator
from hil.errors import ConfigError
from hil.sim.state import Vec3
from hil.sim.uwb import UwbNetwork, UwbParams, encode_range
from hil.sim.world import World

NS: Final = 1_000_000_000
#: Each radio's clock is this many seconds (plus 10 s x its sysid) ahead of sim time: radios boot at their
#: own moment, so the driver must estimate every offset.
RADIO_CLOCK_BASE_S: Final = 1000.0
STATS_PERIOD_NS: Final = NS


@dataclass(frozen=True, slots=True)
class UwbSpec:
    """A scenario's `[uwb]` table: the radios' parameters, and whether each vehicle also runs the two
    comparison trackers (broadcast-only, ranges + vision only) beside its core's (`hil.bench.peer_tracks`)."""

    params: UwbParams = field(default_factory=UwbParams)
    compare_trackers: bool = False


@dataclass(frozen=True, slots=True)
class UwbPlan:
    """The run plan's ranging: the radios, their seed, the comparison trackers."""

    params: UwbParams
    seed: int
    compare_trackers: bool = False


UWB_KEYS: Final = (*(f.name for f in fields(UwbParams)), "compare_trackers")


def parse_uwb(r: Validator, table: Mapping[str, Any] | None, where: str = "uwb") -> UwbSpec | None:
    """The `[uwb]` table as a UwbSpec (None when it is absent or wrong): UwbParams overrides and
    compare_trackers, read through the scenario's validator (each problem reported at its key path)."""
    if table is None:
        return None
    r.check_keys(table, UWB_KEYS, where)
    compare = r.get(table, "compare_trackers", bool, where, False)
    # UwbParams complains "UwbParams.sigma_m: ...": reported at uwb.sigma_m.
    params: UwbParams | None = r.construct(UwbParams, r.fill(UwbParams, table, where), where, (ConfigError,))
    if params is None or compare is None:
        return None
    return UwbSpec(params, compare)


@dataclass(slots=True)
class RangeSink:
    """Where one vehicle's ranges go: its core, on its clock, while its daemon lives."""

    now_ns: Callable[[], int]
    handle: Callable[[PeerRange], None]
    alive: Callable[[], bool]
    log: FlightLogSink | None = None


class RunRanging:
    """The radios of one lockstep run and each vehicle's driver decoder."""

    def __init__(self, plan: UwbPlan, world: World, sysids: Sequence[int], sinks: Mapping[int, RangeSink]):
        self.params = plan.params
        self.net = UwbNetwork(plan.params, world, list(sysids), plan.seed)
        self.sinks = dict(sinks)
        self.decoders = {
            i: UwbFrameDecoder(i, sysids, plan.params.max_range_m) for i in sysids if i in self.sinks
        }
        self.offsets_s = {i: RADIO_CLOCK_BASE_S + 10.0 * i for i in sysids}
        self.delivered = dict.fromkeys(sysids, 0)
        self.nlos = dict.fromkeys(sysids, 0)  # of the delivered, those the truth says were NLOS
        self._next_stats_ns: dict[int, int] = {}

    def step(self, t_s: float, positions: Mapping[int, Vec3]) -> None:
        """After a physics step: the ranges published now, to the living daemons (before they tick)."""
        for r in self.net.step(t_s, positions):
            sink = self.sinks.get(r.radio_id)
            if sink is None or not sink.alive():
                continue
            now = sink.now_ns()
            for pr in self.decoders[r.radio_id].feed(encode_range(r, self.offsets_s[r.radio_id]), now):
                sink.handle(pr)
                self.delivered[r.radio_id] += 1
                self.nlos[r.radio_id] += r.nlos
        for i, sink in self.sinks.items():
            self._stats(i, sink)

    def nlos_burst(self, sysid: int, until_t_s: float) -> None:
        """Every exchange of this vehicle's radio reads non-line-of-sight until until_t_s (sim)."""
        self.net.nlos_burst(until_t_s, [pair for pair in self.net.pairs if sysid in pair])

    def _stats(self, sysid: int, sink: RangeSink) -> None:
        """The driver's counters once a second in the flight log, as the daemon logs them."""
        if sink.log is None or not sink.alive():
            return
        now = sink.now_ns()
        due = self._next_stats_ns.get(sysid)
        if due is not None and now < due:
            return
        self._next_stats_ns[sysid] = now + STATS_PERIOD_NS
        c = self.decoders[sysid].counters
        sink.log.uwb_stats(
            UwbStatsSample(
                now, c.frames, c.ranges, c.garbage_bytes, c.bad_length, c.bad_crc, c.impossible_range,
                c.unknown_radio, 0,
            )
        )  # fmt: skip

    def note(self, sysid: int) -> str:
        c = self.decoders[sysid].counters
        return (
            f"uwb: {self.delivered[sysid]} ranges to the core ({self.nlos[sysid]} non-line-of-sight by the "
            f"truth), {c.frames} frames, {c.bad_crc + c.bad_length + c.impossible_range + c.unknown_radio} "
            "dropped by the driver"
        )
