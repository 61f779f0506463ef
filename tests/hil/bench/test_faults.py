"""Fault injection: triggers fire on the truth, the link shaper loses and delays datagrams as specified."""

from __future__ import annotations

from hil.bench.faults import FaultSchedule, LinkShaper
from hil.bench.scenario import FaultSpec
from hil.sim.state import VehicleTruth


def truth(
    t: float, ned: tuple[float, float, float], vel: tuple[float, float, float] = (0, 0, 0)
) -> VehicleTruth:
    return VehicleTruth(t, ned, vel, (0, 0, -9.8), (0, 0, 0), (0, 0, 0), ned[2] >= 0, (0, 0, 0, 0))


def test_a_fault_starts_after_its_trigger_and_ends_after_its_duration() -> None:
    sched = FaultSchedule(
        (FaultSpec("link_loss", trigger="moving", after_s=1.0, duration_s=2.0),), (8, 8), 3.0
    )
    seen = []
    for k in range(100):
        t = k * 0.1
        moving = (1.0, 0.0, 0.0) if t >= 2.0 else (0.0, 0.0, 0.0)
        seen += [(round(t, 1), what) for _, _, what in sched.step(truth(t, (0, 0, -3), moving))]
    assert seen == [(3.0, "start"), (5.0, "end")]


def test_at_target_waits_for_the_climb_height_over_the_target() -> None:
    sched = FaultSchedule((FaultSpec("gps_outage", trigger="at_target", duration_s=1.0),), (8, 8), 3.0)
    assert not list(sched.step(truth(0.0, (8, 8, -1))))  # over the target, too low
    assert [w for _, _, w in sched.step(truth(0.1, (8.1, 8, -2.9)))] == ["start"]


def shaper_with(*faults: FaultSpec, seed: int = 1) -> tuple[FaultSchedule, LinkShaper]:
    sched = FaultSchedule(faults, (0, 0), 3.0)
    list(sched.step(truth(0.0, (0, 0, 0))))
    return sched, LinkShaper(sched, seed)


def test_packet_loss_loses_about_the_given_share_each_way_and_repeats_with_the_seed() -> None:
    _, a = shaper_with(FaultSpec("packet_loss", trigger="time", probability=0.2))
    _, b = shaper_with(FaultSpec("packet_loss", trigger="time", probability=0.2))
    out_a = [a.offer("down", bytes([i % 256]), 0.0) for i in range(5000)]
    out_b = [b.offer("down", bytes([i % 256]), 0.0) for i in range(5000)]
    assert out_a == out_b
    lost = sum(x is None for x in out_a) / 5000
    assert 0.18 < lost < 0.22


def test_latency_delays_every_datagram_by_its_value_and_keeps_their_order() -> None:
    _, s = shaper_with(FaultSpec("latency", trigger="time", latency_s=0.2, duration_s=1.0))
    for i in range(10):
        assert s.offer("up", bytes([i]), i * 0.01) is None
    assert s.release("up", 0.19) == []
    assert s.release("up", 0.205) == [b"\x00"]
    assert s.release("up", 0.3) == [bytes([i]) for i in range(1, 10)]


def test_a_link_loss_drops_both_ways_only_while_it_lasts() -> None:
    sched = FaultSchedule((FaultSpec("link_loss", trigger="time", after_s=1.0, duration_s=1.0),), (0, 0), 3.0)
    s = LinkShaper(sched, 3)
    results = []
    for k in range(30):
        t = k * 0.1
        list(sched.step(truth(t, (0, 0, 0))))
        results.append((s.offer("up", b"u", t) is not None, s.offer("down", b"d", t) is not None))
    assert results[:10] == [(True, True)] * 10
    assert results[10:20] == [(False, False)] * 10
    assert results[20:] == [(True, True)] * 10
