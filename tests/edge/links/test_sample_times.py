"""Sensor inputs are stamped with the autopilot's sample time on the companion's clock (MAVLink TIMESYNC),
through the real MAVLink endpoint; against the bench's virtual autopilot, whose GPS_RAW_INT.time_usec is
the fix's sample time, the profile's 50 ms GPS latency before it is sent."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from edge.core.types import AttitudeReading, GpsFix, ImuReading, RangeReading
from edge.links.autopilot_clock import AutopilotClock
from edge.links.mavlink_endpoint import MavlinkEndpoint
from hil.lockstep import LockstepWorld
from hil.sim.sensors import POSITIONING_PAPER
from hil.sim.vehicle import VehicleConfig
from hil.sim.world import load_world

WORLD = Path(__file__).resolve().parents[3] / "hil" / "worlds" / "empty.toml"
MS = 1_000_000
OFFSET_NS = 7_300_000_000  # the companion's clock reads this much more than the autopilot's boot clock


def autopilot(sysid: int = 1) -> Any:
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def pack(mav: Any, msg: Any) -> bytes:
    return bytes(msg.pack(mav))


def heartbeat(mav: Any) -> bytes:
    return pack(
        mav,
        mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mavlink.MAV_STATE_ACTIVE
        ),
    )


def gps(mav: Any, time_usec: int) -> bytes:
    return pack(mav, mav.gps_raw_int_encode(time_usec, 3, 447258010, -930758660, 285_211, 12, 20, 0, 0, 14))


def synced(rtt_ns: int = 2 * MS) -> tuple[MavlinkEndpoint, Any]:
    """An endpoint whose autopilot (boot clock = companion - OFFSET_NS) answered one TIMESYNC."""
    ep, ap = MavlinkEndpoint(sysid=191, target_sysid=1), autopilot()
    ep.feed(heartbeat(ap), OFFSET_NS, "a")
    sent = 10 * 1_000_000_000 + OFFSET_NS
    ep.timesync_request(sent)
    remote = sent - OFFSET_NS + rtt_ns // 2
    ep.feed(pack(ap, ap.timesync_encode(remote, sent)), sent + rtt_ns, "a")
    assert ep.clock.offset_ns == -OFFSET_NS
    return ep, ap


# ----------------------------------------------------------------------------------------- the clock
def test_the_offset_is_the_answer_of_the_shortest_round_trip_and_half_its_asymmetry_is_its_error() -> None:
    c = AutopilotClock(window=4)
    assert c.to_local_ns(5) is None
    # Autopilot = companion - 1 s. A slow answer (the reply leg 30 ms, the request leg 10 ms) first.
    assert c.on_reply(tc1_ns=100_010 * MS - 1000 * MS, ts1_ns=100_000 * MS, t_rx_ns=100_040 * MS)
    assert c.offset_ns == -1000 * MS - 10 * MS  # (30 - 10) / 2 ms off
    assert c.on_reply(tc1_ns=101_001 * MS - 1000 * MS, ts1_ns=101_000 * MS, t_rx_ns=101_002 * MS)
    assert (c.offset_ns, c.rtt_ns) == (-1000 * MS, 2 * MS)
    assert c.to_local_ns(200_000 * MS) == 201_000 * MS


def test_a_clock_that_stalls_is_followed_at_the_next_answer_not_held_by_a_faster_old_one() -> None:
    c = AutopilotClock(window=8)
    # Autopilot = companion - 1 s; a fast answer (1 ms round trip), then slower ones (20 ms) a second apart.
    assert c.on_reply(tc1_ns=99_000 * MS + MS // 2, ts1_ns=100_000 * MS, t_rx_ns=100_001 * MS)
    assert c.on_reply(tc1_ns=100_010 * MS, ts1_ns=101_000 * MS, t_rx_ns=101_020 * MS)
    assert (c.offset_ns, c.rtt_ns) == (-1000 * MS, MS) and c.counters.moved == 0  # both still agree
    # The autopilot's clock stalls for 0.3 s (a simulation behind real time): the fast old answer's bounds
    # (-1000.5 .. -999.5 ms) and the next one's (-1010 .. -990) no longer meet
    # the new one's (-1320 .. -1300 ms): both are dropped.
    assert c.on_reply(tc1_ns=101_700 * MS, ts1_ns=103_000 * MS, t_rx_ns=103_020 * MS)
    assert c.offset_ns == -1310 * MS and c.counters.moved == 2 and c.counters.jumps == 0
    assert c.to_local_ns(102_000 * MS) == 103_310 * MS


def test_answers_that_cannot_be_ours_are_refused_and_counted() -> None:
    c = AutopilotClock(max_rtt_s=1.0)
    assert not c.on_reply(tc1_ns=5 * MS, ts1_ns=2_000 * MS, t_rx_ns=1_000 * MS)  # echo after its arrival
    assert not c.on_reply(tc1_ns=5 * MS, ts1_ns=1_000 * MS, t_rx_ns=3_000 * MS)  # 2 s round trip
    assert not c.on_reply(tc1_ns=0, ts1_ns=1_000 * MS, t_rx_ns=1_001 * MS)  # a request, not an answer
    assert c.counters.refused == 3 and c.offset_ns is None


def test_an_autopilot_reboot_forgets_the_old_answers() -> None:
    c = AutopilotClock()
    assert c.on_reply(tc1_ns=600_000 * MS, ts1_ns=1_000 * MS, t_rx_ns=1_001 * MS)
    # Rebooted: its clock reads 2 s where it read 600 s; the old answer's shorter round trip must not win.
    assert c.on_reply(tc1_ns=2_000 * MS, ts1_ns=2_000 * MS, t_rx_ns=2_004 * MS)
    assert c.offset_ns == 2_000 * MS - 2_002 * MS and c.counters.jumps == 1


def test_time_boot_ms_is_unwrapped_to_the_clocks_epoch() -> None:
    c = AutopilotClock()
    wrap_ms = 1 << 32
    c.on_reply(tc1_ns=(wrap_ms + 500) * MS, ts1_ns=1_000 * MS, t_rx_ns=1_001 * MS)
    assert c.boot_ms_to_ns(400) == (wrap_ms + 400) * MS
    assert c.boot_ms_to_ns(wrap_ms - 100) == (wrap_ms - 100) * MS


# -------------------------------------------------------------------------------------- the endpoint
def test_before_the_first_answer_a_fix_is_stamped_at_its_arrival_after_it_with_its_sample_time() -> None:
    ep, ap = MavlinkEndpoint(sysid=191, target_sysid=1), autopilot()
    ep.feed(heartbeat(ap), OFFSET_NS, "a")
    (fix,) = ep.feed(gps(ap, 9_950_000), 10 * 1_000_000_000 + OFFSET_NS, "a")
    assert isinstance(fix, GpsFix) and fix.t_ns == 10 * 1_000_000_000 + OFFSET_NS
    assert ep.counters.stamped_on_arrival == 1
    ep, ap = synced()
    arrival = 20 * 1_000_000_000 + OFFSET_NS
    (fix,) = ep.feed(gps(ap, 20_000_000 - 50_000), arrival, "a")
    assert isinstance(fix, GpsFix) and fix.t_ns == arrival - 50 * MS


def test_boot_ms_stamped_sensor_messages_get_their_sample_times() -> None:
    ep, ap = synced()
    arrival = 30 * 1_000_000_000 + OFFSET_NS
    msgs = [
        ap.distance_sensor_encode(29_920, 20, 765, 300, 1, 0, mavlink.MAV_SENSOR_ROTATION_PITCH_270, 255),
        ap.attitude_encode(29_990, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0),
        ap.scaled_imu_encode(29_995, 0, 0, -1000, 0, 0, 0, 0, 0, 0),
    ]
    out = [x for m in msgs for x in ep.feed(pack(ap, m), arrival, "a")]
    assert [type(x) for x in out] == [RangeReading, AttitudeReading, ImuReading]
    assert [arrival - x.t_ns for x in out] == [80 * MS, 10 * MS, 5 * MS]


@pytest.mark.parametrize(
    ("time_usec", "why"),
    [
        (0, "not filled"),
        (1_766_534_400_000_000, "a Unix time"),
        (20_000_000 + 500_000, "sampled 0.5 s after it arrived"),
        (20_000_000 - 3_000_000, "3 s old"),
    ],
)
def test_a_stamp_that_cannot_be_the_sample_time_gives_way_to_the_arrival(time_usec: int, why: str) -> None:
    ep, ap = synced()
    arrival = 20 * 1_000_000_000 + OFFSET_NS
    (fix,) = ep.feed(gps(ap, time_usec), arrival, "a")
    assert isinstance(fix, GpsFix) and fix.t_ns == arrival, why
    assert ep.counters.stamped_on_arrival + ep.counters.implausible_stamps == 1


def test_a_stamp_just_after_the_arrival_is_the_syncs_own_error_and_set_to_the_arrival() -> None:
    ep, ap = synced(rtt_ns=2 * MS)
    arrival = 20 * 1_000_000_000 + OFFSET_NS
    (fix,) = ep.feed(gps(ap, 20_000_000 + 1_000), arrival, "a")
    assert isinstance(fix, GpsFix) and fix.t_ns == arrival and ep.counters.implausible_stamps == 0


# ---------------------------------------------------------------------- against the virtual autopilot
def test_the_bench_autopilots_fixes_arrive_their_profiles_latency_after_their_sample_time() -> None:
    """The real server behind an in-memory link, the companion's clock offset and drifting (50 ppm): the
    endpoint's TIMESYNC puts every fix at its sample time, 50 ms (the paper profile's latency) before it
    arrived, and the autopilot filled time_usec with that sample time, not the send time."""
    bench = LockstepWorld(load_world(WORLD), [VehicleConfig(sysid=1, sensor_profile="paper", seed=3)])
    end = bench.connect(1, "edge")
    ep = MavlinkEndpoint(sysid=191, target_sysid=1)

    def local(sim_s: float) -> int:
        return OFFSET_NS + round(sim_s * 1e9 * (1.0 + 50e-6))

    fixes: list[tuple[int, GpsFix]] = []
    next_sync = 0.0
    for _ in range(round(8.0 / bench.dt_s)):
        bench.step()
        now = local(bench.t_s)
        for datagram in end.drain():
            fixes += [(now, x) for x in ep.feed(datagram, now, datagram=True) if isinstance(x, GpsFix)]
        if bench.t_s >= next_sync:
            end.send(ep.heartbeat())
            end.send(ep.timesync_request(now))
            next_sync += 1.0
    assert ep.clock.counters.replies >= 7 and ep.clock.counters.refused == 0
    late = [(arrival - fix.t_ns) / 1e9 for arrival, fix in fixes[5:]]
    assert len(late) > 50
    # Within a physics step of the latency (the first step at or after it is when it is published).
    assert min(late) >= POSITIONING_PAPER.latency_s - 0.0005
    assert max(late) <= POSITIONING_PAPER.latency_s + bench.dt_s + 0.0005
