"""The core with peers: broadcasts and UWB ranges handed to `Core.handle` become tracks at the next tick,
ranges measured from the own fused position in the shared frame, and the tracks reach the separation
filter; a core flying alone refuses every peer input as unknown; no launch before every peer is heard."""

from __future__ import annotations

import dataclasses

import pymap3d
import pytest

from edge.core.estimation.altitude import isa_pressure_pa
from edge.core.estimation.common import Verdict
from edge.core.estimation.peers import PeerSource
from edge.core.pipeline import PEER_QUEUE_MAX, Core, CoreConfig
from edge.core.types import (
    AttitudeReading,
    AutopilotPosition,
    BaroReading,
    Cov3,
    GpsFix,
    PeerRange,
    PeerState,
    VehicleStatus,
)
from edge.service.config import parse_config
from tests.edge.service.configs import MINIMAL

MS = 1_000_000
COV: Cov3 = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))


def core(peer_ids: tuple[int, ...] = (2, 3), ground_above_origin_m: float = 0.0) -> tuple[Core, CoreConfig]:
    cfg = parse_config(MINIMAL)
    cc = dataclasses.replace(
        cfg.core_config(),
        vehicle_id=1,
        peer_ids=peer_ids,
        ground_alt_msl_m=cfg.core_config().origin.alt_msl_m + ground_above_origin_m,
    )
    return Core(cc, cfg.mission.build()), cc


def own_inputs(c: Core, cc: CoreConfig, t_ns: int, ned: tuple[float, float, float]) -> None:
    """A vehicle standing at `ned` (shared frame): fixes, velocity, baro, attitude."""
    o = cc.origin
    lat, lon, alt = pymap3d.ned2geodetic(*ned, o.lat_deg, o.lon_deg, o.alt_msl_m)
    c.handle(GpsFix(t_ns, lat, lon, alt, 5, 16, 0.12, 0.22, (0.0, 0.0, 0.0)))
    c.handle(AutopilotPosition(t_ns, ned, (0.0, 0.0, 0.0)))
    c.handle(BaroReading(t_ns, isa_pressure_pa(alt), 20.0))
    c.handle(AttitudeReading(t_ns, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))


def peer_state(t_ns: int, peer: int, ned: tuple[float, float, float]) -> PeerState:
    return PeerState(t_ns, t_ns, t_ns, peer, ned, (0.0, 0.0, 0.0), COV, COV, 0.0, "mission", True)


def test_broadcasts_and_ranges_become_tracks_at_the_next_tick() -> None:
    # The home ground is 2 m above the arena origin: own down in the shared frame is -2 m on the ground.
    c, cc = core(ground_above_origin_m=2.0)
    out = None
    for k in range(30):
        t = k * 100 * MS
        own_inputs(c, cc, t, (0.0, 0.0, -2.0))
        c.handle(peer_state(t, 2, (6.0, 8.0, -2.0)))
        c.handle(PeerRange(t, 2, 10.0))
        c.handle(peer_state(t, 3, (0.0, -20.0, -2.0)))
        out = c.tick(t)
    assert out is not None
    assert [t.peer_id for t in out.peers] == [2, 3]
    p2 = out.peers[0]
    assert p2.pos_ned_m == pytest.approx((6.0, 8.0, -2.0), abs=0.05)
    assert p2.last_range_t_ns == 29 * 100 * MS
    # The ranges were measured from (0, 0, -2): they agree with the broadcasts, so none was refused.
    assert c.peers.count(PeerSource.RANGE, Verdict.GATE) == 0
    assert c.peers.count(PeerSource.RANGE, Verdict.ACCEPTED) >= 25
    assert out.separation is None  # on the ground: nothing to filter


def test_ranges_before_the_own_estimate_is_healthy_wait_for_it() -> None:
    c, _ = core()
    c.handle(peer_state(0, 2, (6.0, 8.0, -2.0)))
    c.handle(PeerRange(0, 2, 10.0))
    out = c.tick(0)
    assert [t.peer_id for t in out.peers] == [2]
    assert c.peers.count(PeerSource.RANGE, Verdict.NOT_INITIALISED) == 1


def test_a_core_flying_alone_refuses_peer_inputs_as_unknown() -> None:
    c, _ = core(peer_ids=())
    c.handle(peer_state(0, 2, (6.0, 8.0, -2.0)))
    c.handle(PeerRange(0, 2, 10.0))
    out = c.tick(0)
    assert out.peers == ()
    assert c.peers.count(PeerSource.BROADCAST, Verdict.UNKNOWN_PEER) == 1
    assert c.peers.count(PeerSource.RANGE, Verdict.UNKNOWN_PEER) == 1


def test_a_flood_of_peer_inputs_between_ticks_is_bounded_and_counted() -> None:
    c, _ = core()
    for k in range(PEER_QUEUE_MAX + 10):
        c.handle(PeerRange(k, 2, 10.0))
    assert c.peer_inputs_dropped == 10
    c.tick(PEER_QUEUE_MAX + 10)
    assert c.peer_inputs_dropped == 10


def test_the_launch_waits_until_every_roster_peer_has_been_heard_from() -> None:
    # Peer 2 broadcasts from the start; peer 3 only ranges (its radio is on, its daemon is not) until 5 s.
    # Where a peer that was never heard stands is not known: the vehicle stays on the ground until then.
    c, cc = core()
    phases: list[tuple[float, str]] = []
    for k in range(80):
        t = k * 100 * MS
        own_inputs(c, cc, t, (0.0, 0.0, 0.0))
        c.handle(VehicleStatus(t, 1, 0, False, 3))
        c.handle(peer_state(t, 2, (6.0, 8.0, 0.0)))
        c.handle(PeerRange(t, 3, 20.0))
        if t >= 5_000 * MS:
            c.handle(peer_state(t, 3, (0.0, -20.0, 0.0)))
        out = c.tick(t)
        phases.append((t / 1e9, out.phase))
    waiting = [t for t, ph in phases if ph == "wait_vehicle"]
    assert waiting and max(waiting) == pytest.approx(4.9)
    assert any(ph == "set_guided" for _, ph in phases)
    assert all(t >= 5.0 for t, ph in phases if ph != "wait_vehicle")


def test_a_core_flying_alone_launches_without_waiting_for_anyone() -> None:
    c, cc = core(peer_ids=())
    phases = []
    for k in range(20):
        t = k * 100 * MS
        own_inputs(c, cc, t, (0.0, 0.0, 0.0))
        c.handle(VehicleStatus(t, 1, 0, False, 3))
        phases.append(c.tick(t).phase)
    assert "set_guided" in phases
