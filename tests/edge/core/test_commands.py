"""Commands are delivered like MAVSDK does: up to 4 sends 0.5 s apart, a timeout 2 s after the first."""

from __future__ import annotations

from edge.core.commands import CommandTracker
from edge.core.types import Command, CommandKind

S = 1_000_000_000


def test_a_command_is_sent_at_once_then_retried_every_half_second_up_to_four_times():
    tr = CommandTracker()
    tr.submit(Command(0, CommandKind.ARM), 400)
    sends = []
    for t in range(0, 2 * S, S // 10):
        sends += [(t, conf) for _, _, conf in tr.due(t)]
    assert sends == [(0, 0), (S // 2, 1), (S, 2), (3 * S // 2, 3)]


def test_an_ack_resolves_the_command_and_stops_retries():
    tr = CommandTracker()
    tr.submit(Command(0, CommandKind.TAKEOFF, 3.0), 22)
    tr.due(0)
    outcome = tr.on_ack(22, 0, S // 4)
    assert outcome is not None and outcome.accepted and outcome.attempts == 1
    assert tr.due(S) == [] and tr.pending() == 0


def test_a_refusal_is_reported_with_its_result():
    tr = CommandTracker()
    tr.submit(Command(0, CommandKind.ARM), 400)
    tr.due(0)
    outcome = tr.on_ack(400, 4, S // 10)
    assert outcome is not None and not outcome.accepted and outcome.result == 4


def test_no_ack_times_out_two_seconds_after_the_first_send():
    tr = CommandTracker()
    tr.submit(Command(0, CommandKind.LAND), 21)
    tr.due(0)
    assert tr.expire(S) == []
    out = tr.expire(2 * S)
    assert len(out) == 1 and out[0].result is None and tr.pending() == 0


def test_in_progress_keeps_waiting_without_retransmitting():
    tr = CommandTracker()
    tr.submit(Command(0, CommandKind.TAKEOFF, 3.0), 22)
    tr.due(0)
    assert tr.on_ack(22, 5, S // 10) is None
    assert tr.due(S) == []
    assert tr.on_ack(22, 0, S + 1) is not None


def test_an_ack_for_a_command_never_sent_is_ignored():
    assert CommandTracker().on_ack(400, 0, 0) is None
