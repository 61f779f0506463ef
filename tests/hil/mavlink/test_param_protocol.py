"""The parameter microservice driven by real MAVLink 2 bytes: a ground station's MAVLink object encodes the
requests, the vehicle's parser decodes them, and the vehicle's answers are decoded back from their bytes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hil.mavlink.param_protocol import NO_INDEX, ParamProtocol
from hil.mavlink.params import MavParamType, ParameterStore
from hil.sim.autopilot_api import Source

BENCH_PARM = Path(__file__).resolve().parents[3] / "firmware_configs" / "ardupilot" / "f450_bench.parm"
GCS = Source(sysid=255, compid=190)


@dataclass
class Bench:
    """One vehicle's parameter service with a ground station on the other end of a byte link."""

    store: ParameterStore
    max_per_tick: int = 10
    rate_hz: float = 1000.0
    wire: list[bytes] = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.gcs = mavlink.MAVLink(None, srcSystem=GCS.sysid, srcComponent=GCS.compid)
        self.proto = ParamProtocol(
            self.store,
            self.vehicle,
            lambda msg: self.wire.append(msg.pack(self.vehicle)),
            lambda severity, text: self.texts.append((severity, text)),
            rate_hz=self.rate_hz,
            max_per_tick=self.max_per_tick,
        )

    def request(self, msg: Any, t_s: float = 0.0) -> bool:
        """Encode at the ground station, decode at the vehicle, hand to the protocol."""
        decoded = self.vehicle.parse_char(msg.pack(self.gcs))
        assert decoded is not None and decoded.get_type() == msg.get_type()
        return self.proto.handle(decoded, Source(decoded.get_srcSystem(), decoded.get_srcComponent()), t_s)

    def received(self) -> list[Any]:
        """What the ground station decodes from everything the vehicle sent since the last call."""
        out: list[Any] = []
        for packet in self.wire:
            assert packet[0] == 0xFD  # MAVLink 2
            msg = self.gcs.parse_char(packet)
            assert msg is not None
            out.append(msg)
        self.wire.clear()
        return out


@pytest.fixture
def bench() -> Bench:
    return Bench(ParameterStore.from_parm_file(BENCH_PARM))


def read_by_name(name: str) -> Any:
    return mavlink.MAVLink_param_request_read_message(1, 1, name.encode("ascii"), -1)


def read_by_index(index: int) -> Any:
    return mavlink.MAVLink_param_request_read_message(1, 1, b"", index)


def param_set(name: str, value: float, mav_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> Any:
    return mavlink.MAVLink_param_set_message(1, 1, name.encode("ascii"), value, mav_type)


REQUEST_LIST = mavlink.MAVLink_param_request_list_message(1, 1)


# -- PARAM_REQUEST_LIST -----------------------------------------------------------------------------------


def test_request_list_streams_every_parameter_exactly_once_in_index_order(bench: Bench) -> None:
    assert bench.request(REQUEST_LIST, t_s=10.0)
    n = len(bench.store)
    got: list[Any] = []
    t = 10.0
    while bench.proto.streaming:
        bench.proto.tick(t)
        got += bench.received()
        t += 0.004
        assert t < 20.0
    assert [m.param_index for m in got] == list(range(n))
    assert [m.param_id for m in got] == list(bench.store.names)
    assert all(m.param_count == n for m in got)
    for m in got:
        entry = bench.store.by_index(m.param_index)
        assert m.param_value == entry.value
        assert m.param_type == int(entry.mav_type)


def test_request_list_is_paced_over_ticks_not_sent_in_one_burst(bench: Bench) -> None:
    bench.request(REQUEST_LIST, t_s=0.0)
    per_tick: list[int] = []
    t = 0.0
    while bench.proto.streaming:
        per_tick.append(bench.proto.tick(t))
        t += 0.004  # a 250 Hz loop: 4 parameters per tick at 1000/s
    assert sum(per_tick) == len(bench.store)
    assert max(per_tick) <= bench.max_per_tick
    assert per_tick[0] == 1  # the first tick sends one at once
    assert set(per_tick[1:-1]) == {4}


def test_the_stream_rate_follows_simulated_time() -> None:
    bench = Bench(ParameterStore.from_parm_file(BENCH_PARM), rate_hz=100.0, max_per_tick=5)
    bench.request(REQUEST_LIST, t_s=0.0)
    t = 0.0
    sent = 0
    while bench.proto.streaming:
        sent += bench.proto.tick(t)
        t += 0.001
    # 100 per second: the whole table takes (n - 1) / 100 s of simulated time after the first.
    assert math.isclose(t, (len(bench.store) - 1) / 100.0, abs_tol=0.003)
    assert sent == len(bench.store)


def test_a_late_tick_does_not_become_a_burst(bench: Bench) -> None:
    bench.request(REQUEST_LIST, t_s=0.0)
    assert bench.proto.tick(0.0) == 1
    assert bench.proto.tick(60.0) == bench.max_per_tick


def test_a_second_request_list_restarts_the_stream_from_index_zero(bench: Bench) -> None:
    bench.request(REQUEST_LIST, t_s=0.0)
    for k in range(5):
        bench.proto.tick(0.01 * k)
    first = bench.received()
    assert first and first[-1].param_index > 0
    bench.request(REQUEST_LIST, t_s=1.0)
    bench.proto.tick(1.0)
    assert [m.param_index for m in bench.received()] == [0]


def test_tick_without_a_request_sends_nothing(bench: Bench) -> None:
    assert bench.proto.tick(0.0) == 0
    assert bench.proto.tick(5.0) == 0
    assert bench.received() == []


# -- PARAM_REQUEST_READ -----------------------------------------------------------------------------------


def test_read_by_name_answers_with_value_type_count_and_index_minus_one(bench: Bench) -> None:
    assert bench.request(read_by_name("RTL_ALT"))
    [answer] = bench.received()
    assert answer.get_type() == "PARAM_VALUE"
    assert answer.param_id == "RTL_ALT"
    assert answer.param_value == 1500.0
    assert answer.param_type == MavParamType.INT32
    assert answer.param_count == len(bench.store)
    assert answer.param_index == NO_INDEX  # ArduPilot echoes the request's -1


def test_read_by_index_answers_with_that_parameter_and_its_index(bench: Bench) -> None:
    i = bench.store.index("GUID_TIMEOUT")
    bench.request(read_by_index(i))
    [answer] = bench.received()
    assert (answer.param_id, answer.param_index, answer.param_value) == ("GUID_TIMEOUT", i, 3.0)
    assert answer.param_type == MavParamType.REAL32


def test_read_by_index_ignores_the_name(bench: Bench) -> None:
    bench.request(mavlink.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", 0))
    [answer] = bench.received()
    assert answer.param_id == bench.store.names[0]


@pytest.mark.parametrize(
    "request_msg",
    [
        read_by_name("NO_SUCH_PARAM"),
        read_by_index(10_000),
        mavlink.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -2),
    ],
)
def test_a_read_of_an_unknown_parameter_gets_no_answer_like_ardupilot(bench: Bench, request_msg: Any) -> None:
    assert bench.request(request_msg)
    assert bench.received() == []
    assert bench.texts == []
    assert bench.proto.unanswered_reads == 1


def test_param_ids_are_nul_padded_on_the_wire_and_sixteen_characters_fit() -> None:
    store = ParameterStore({"ABCDEFGHIJKLMNOP": 1.0, "AB": 2.0})
    bench = Bench(store)
    bench.request(read_by_name("ABCDEFGHIJKLMNOP"))
    bench.request(read_by_name("AB"))
    long_packet, short_packet = bench.wire
    # PARAM_VALUE payload: value f32, count u16, index u16, then param_id char[16] at offset 8.
    assert long_packet[10 + 8 : 10 + 24] == b"ABCDEFGHIJKLMNOP"
    assert short_packet[10 + 8 : 10 + 24] == b"AB" + b"\x00" * 14
    assert [m.param_id for m in bench.received()] == ["ABCDEFGHIJKLMNOP", "AB"]


# -- PARAM_SET --------------------------------------------------------------------------------------------


def test_a_valid_set_changes_the_store_and_answers_with_the_new_value(bench: Bench) -> None:
    heard: list[tuple[str, float]] = []
    bench.store.on_change(lambda name, value: heard.append((name, value)))
    assert bench.request(param_set("GUID_TIMEOUT", 2.5))
    [answer] = bench.received()
    assert (answer.param_id, answer.param_value, answer.param_type) == ("GUID_TIMEOUT", 2.5, 9)
    assert answer.param_index == NO_INDEX
    assert bench.store.get("GUID_TIMEOUT") == 2.5
    assert heard == [("GUID_TIMEOUT", 2.5)]
    assert bench.texts == []


def test_an_integer_set_takes_the_cast_float_and_answers_with_the_integer_type(bench: Bench) -> None:
    bench.request(param_set("RTL_ALT", 2000.0, mavlink.MAV_PARAM_TYPE_INT32))
    [answer] = bench.received()
    assert (answer.param_value, answer.param_type) == (2000.0, MavParamType.INT32)
    assert bench.store.get("RTL_ALT") == 2000


def test_a_set_outside_the_range_answers_the_unchanged_value_and_a_warning(bench: Bench) -> None:
    bench.request(param_set("GUID_TIMEOUT", 9.0))
    [answer] = bench.received()
    assert (answer.param_id, answer.param_value) == ("GUID_TIMEOUT", 3.0)
    assert bench.store.get("GUID_TIMEOUT") == 3.0
    assert bench.texts == [
        (mavlink.MAV_SEVERITY_WARNING, "Param write denied: GUID_TIMEOUT value 9 outside 0.1..5")
    ]


def test_a_nan_set_answers_the_unchanged_value_and_a_warning(bench: Bench) -> None:
    bench.request(param_set("WPNAV_SPEED", math.nan))
    [answer] = bench.received()
    assert answer.param_value == 500.0
    [(severity, text)] = bench.texts
    assert severity == mavlink.MAV_SEVERITY_WARNING
    assert "WPNAV_SPEED" in text and "not finite" in text


def test_a_set_of_an_unknown_name_gets_a_warning_and_no_value(bench: Bench) -> None:
    bench.request(param_set("NO_SUCH_PARAM", 1.0))
    assert bench.received() == []
    [(severity, text)] = bench.texts
    assert severity == mavlink.MAV_SEVERITY_WARNING
    assert text.startswith("Param write failed: unknown parameter 'NO_SUCH_PARAM'")


# -- everything else --------------------------------------------------------------------------------------


def test_other_messages_are_left_to_the_caller(bench: Bench) -> None:
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    assert not bench.request(heartbeat)
    assert bench.received() == []


@pytest.mark.parametrize(("rate_hz", "max_per_tick"), [(0.0, 5), (math.nan, 5), (10.0, 0)])
def test_pacing_settings_are_validated(rate_hz: float, max_per_tick: int) -> None:
    with pytest.raises(ValueError):
        ParamProtocol(
            ParameterStore({"A": 1.0}),
            mavlink.MAVLink(None, 1, 1),
            lambda msg: None,
            lambda severity, text: None,
            rate_hz=rate_hz,
            max_per_tick=max_per_tick,
        )
