"""The daemon's TOML config: every section's keys come from the dataclasses; every bad input is named."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path
from typing import Any

import pytest

from edge.core.estimation import AltitudeFilterParams, HorizontalFilterParams
from edge.core.estimation.peers import PeerTrackerParams
from edge.core.missions.landing import FixedPointLanding, FixedPointLandingParams
from edge.core.safety import SafetyParams
from edge.service.config import (
    HANDOVER_MODES,
    MISSIONS,
    ConfigError,
    EdgeConfig,
    LinkConfig,
    load_config,
    parse_config,
)
from tests.edge.service.configs import MINIMAL

ROOT = Path(__file__).resolve().parents[3]
BENCH = ROOT / "firmware_configs" / "edge" / "bench.toml"


def write(tmp_path: Path, text: str, name: str = "edge.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(tmp_path: Path, text: str) -> str:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert str(path) in msg, "every error names the file"
    return msg


def toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return repr(v)


def test_the_bench_config_flies_the_virtual_autopilot_at_the_default_port_from_the_arena_origin() -> None:
    c = load_config(BENCH)
    assert c.link.url == "udpin://0.0.0.0:14540"
    assert (c.origin.lat_deg, c.origin.lon_deg, c.origin.alt_msl_m) == (44.725801, -93.075866, 285.2111)
    assert c.mission.kind == "fixed_point_landing"
    assert isinstance(c.mission.build(), FixedPointLanding)
    assert (c.mission.params.target_n_m, c.mission.params.target_e_m) == (8.0, 8.0)
    assert c.safety.on_sigterm == "LOITER"
    assert c.safety.handover_mode == 5
    assert c.log.directory == (ROOT / "runs" / "edge").resolve()
    core = c.core_config()
    assert core.origin.lat_deg == 44.725801
    assert core.ground_alt_msl_m == 285.2111
    assert core.link_timeout_s == 3.0


def test_the_config_text_and_its_sha256_are_kept_for_the_flight_log(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, MINIMAL))
    assert c.text == MINIMAL
    assert c.sha256 == hashlib.sha256(MINIMAL.encode()).hexdigest()


def test_a_minimal_config_takes_the_dataclass_defaults(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, MINIMAL))
    assert c.mission.params == FixedPointLandingParams()
    assert c.safety.params == SafetyParams()
    assert c.estimation.altitude == AltitudeFilterParams()
    assert c.estimation.horizontal == HorizontalFilterParams()
    assert c.link == LinkConfig("udpin://0.0.0.0:14540")
    assert c.origin.ground_m == 285.2111
    assert c.can is None
    assert c.log.directory == tmp_path / "flights"  # relative to the config file
    assert c.service.tick_hz == 50.0


def test_every_field_of_the_core_parameter_dataclasses_is_a_config_key(tmp_path: Path) -> None:
    """The schema is derived from the dataclasses: writing every field back changes nothing."""

    def table(params: Any) -> str:
        return "".join(
            f"{f.name} = {toml_value(getattr(params, f.name))}\n" for f in dataclasses.fields(params)
        )

    text = MINIMAL.replace(
        'kind = "fixed_point_landing"\n', 'kind = "fixed_point_landing"\n' + table(FixedPointLandingParams())
    )
    text += "[safety]\n" + table(SafetyParams()) + 'on_sigterm = "LAND"\n'
    text += "[estimation.altitude]\n" + table(AltitudeFilterParams())
    text += "[estimation.horizontal]\n" + table(HorizontalFilterParams())
    text += "[estimation.peers]\n" + table(PeerTrackerParams())
    c = load_config(write(tmp_path, text))
    assert c.mission.params == FixedPointLandingParams()
    assert c.safety.params == SafetyParams()
    assert c.safety.handover_mode == HANDOVER_MODES["LAND"] == 9
    assert c.estimation.altitude == AltitudeFilterParams()
    assert c.estimation.horizontal == HorizontalFilterParams()
    assert c.estimation.peers == PeerTrackerParams()


def test_overrides_reach_the_core_config(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        'kind = "fixed_point_landing"', 'kind = "fixed_point_landing"\nclimb_alt_m = 1.5\ntarget_n_m = 2'
    )
    text += '[estimation]\nposition_source = "raw"\n[estimation.altitude]\ngps_sigma_m = 0.5\n'
    text += "[safety]\nmax_speed_mps = 2\n"
    c = load_config(write(tmp_path, text))
    assert c.mission.params.climb_alt_m == 1.5
    assert c.mission.params.target_n_m == 2.0
    assert isinstance(c.mission.params.target_n_m, float)  # an integer in TOML is a float field's value
    core = c.core_config()
    assert core.position_source == "raw"
    assert core.altitude.gps_sigma_m == 0.5
    assert core.safety.max_speed_mps == 2.0


def test_the_peer_trackers_parameters_reach_the_core_and_bad_ones_are_named(tmp_path: Path) -> None:
    text = MINIMAL + "[estimation.peers]\nbroadcast_error_correlation_s = 1\nrange_sigma_m = 0.2\n"
    core = load_config(write(tmp_path, text)).core_config()
    assert core.peers.broadcast_error_correlation_s == 1.0 and core.peers.range_sigma_m == 0.2
    msg = error_of(tmp_path, MINIMAL + "[estimation.peers]\nbroadcast_error_corelation_s = 1\n")
    assert "estimation.peers.broadcast_error_corelation_s" in msg
    assert "did you mean 'broadcast_error_correlation_s'?" in msg
    msg = error_of(tmp_path, MINIMAL + "[estimation.peers]\nbroadcast_error_correlation_s = -1\n")
    assert "estimation.peers: PeerTrackerParams.broadcast_error_correlation_s must be >= 0, got -1.0" in msg


def test_a_file_that_does_not_parse_names_the_line(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL.replace('url = "udpin://0.0.0.0:14540"', 'url = "udpin://0.0.0.0:14540'))
    assert "not valid TOML" in msg
    assert "line 2" in msg


def test_an_unknown_key_is_named_with_its_path_and_a_did_you_mean(tmp_path: Path) -> None:
    msg = error_of(
        tmp_path,
        MINIMAL.replace('kind = "fixed_point_landing"', 'kind = "fixed_point_landing"\nclimb_alt = 3.0'),
    )
    assert "mission.climb_alt: unknown key (did you mean 'climb_alt_m'?)" in msg


def test_an_unknown_section_gets_a_did_you_mean(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL + "[safty]\nmax_speed_mps = 2.0\n")
    assert "safty: unknown section (did you mean 'safety'?)" in msg


def test_an_unknown_estimation_override_gets_a_did_you_mean(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL + "[estimation.altitude]\ngps_sigma = 0.3\n")
    assert "estimation.altitude.gps_sigma: unknown key (did you mean 'gps_sigma_m'" in msg


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ('url = "udpin://0.0.0.0:14540"', "url = 14540", "link.url: expected a string, got an integer 14540"),
        ("lat_deg = 44.725801", "lat_deg = 95.0", "origin.lat_deg: expected a value in [-90, 90], got 95.0"),
        ("lat_deg = 44.725801", 'lat_deg = "44.7"', "origin.lat_deg: expected a number, got a string '44.7'"),
        ("lat_deg = 44.725801", "lat_deg = nan", "origin.lat_deg: expected a finite number, got nan"),
        ("lat_deg = 44.725801", "lat_deg = true", "origin.lat_deg: expected a number, got a boolean True"),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\nclimb_alt_m = -1.0',
            "mission.climb_alt_m: expected a value > 0, got -1.0",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\ncommand_attempts = 2.5',
            "mission.command_attempts: expected an integer, got a float 2.5",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\nhandover_height_m = 4.0',
            "mission.handover_height_m: 4.0 must be below mission.climb_alt_m 3.0",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\ntarget_n_m = 80.0',
            "mission.target_n_m: the target (80.0, 8.0) is outside the [safety] fence",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\nprecision_landing = "yes"',
            "mission.precision_landing: expected a boolean, got a string 'yes'",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\npad_min_height_m = -0.5',
            "mission.pad_min_height_m: expected a value > 0, got -0.5",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\npad_min_height_m = 30.0',
            "mission: pad_min_height_m (30.0) must be < max_height_m (20.0)",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\ncamera_offset_body_m = [0.0, nan, 0.0]',
            "mission.camera_offset_body_m[1]: expected a finite number, got nan",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landing"\ncamera_offset_body_m = [0.0, 0.0]',
            "mission.camera_offset_body_m",
        ),
        (
            'kind = "fixed_point_landing"',
            'kind = "fixed_point_landin"',
            "did you mean 'fixed_point_landing'?",
        ),
        ('kind = "fixed_point_landing"', "kind = 3", "mission.kind: expected one of 'fixed_point_landing'"),
        (
            'directory = "flights"',
            'directory = ""',
            "log.directory: expected a path (string), got a string ''",
        ),
        (
            'directory = "flights"',
            'directory = "flights"\nflush_interval_s = 0',
            "log.flush_interval_s: expected a value > 0",
        ),
        (
            'url = "udpin://0.0.0.0:14540"',
            'url = "udpin://0.0.0.0:14540"\ncompanion_sysid = 300',
            "link.companion_sysid: expected a value in [1, 255], got 300",
        ),
        (
            'url = "udpin://0.0.0.0:14540"',
            'url = "udpin://0.0.0.0:14540"\nreconnect_min_s = 9.0',
            "link.reconnect_min_s: 9.0 is above link.reconnect_max_s 5.0",
        ),
    ],
)
def test_a_bad_value_names_the_key_path_and_what_was_expected(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    assert old in MINIMAL
    assert expected in error_of(tmp_path, MINIMAL.replace(old, new))


def test_an_unknown_link_scheme_is_named_with_a_did_you_mean(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL.replace("udpin://", "udp://"))
    assert (
        "link.url: link URL 'udp://0.0.0.0:14540': unknown scheme 'udp' (did you mean 'udpin' or 'udpout'?)"
        in msg
    )


def test_a_wrong_handover_mode_gets_a_did_you_mean(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL + '[safety]\non_sigterm = "loiter"\n')
    assert "safety.on_sigterm: expected 'LOITER' or 'LAND' (did you mean 'LOITER'?)" in msg


def test_an_estimator_parameter_its_own_class_refuses_is_named_under_its_section(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL + "[estimation.horizontal]\nfix_sigma_m = 0.0\n")
    assert "estimation.horizontal: HorizontalFilterParams.fix_sigma_m must be > 0, got 0.0" in msg


def test_missing_sections_and_keys_are_named(tmp_path: Path) -> None:
    msg = error_of(
        tmp_path,
        MINIMAL.replace("[log]\n", "")
        .replace('directory = "flights"\n', "")
        .replace("lon_deg = -93.075866\n", ""),
    )
    assert "log: missing section [log]" in msg
    assert "origin.lon_deg: missing; expected a number" in msg


def test_every_problem_in_the_file_is_reported_at_once(tmp_path: Path) -> None:
    text = MINIMAL.replace("lat_deg = 44.725801", "lat_deg = 95.0").replace("udpin://", "udp://")
    text += "[service]\ntick_hz = 0\n"
    msg = error_of(tmp_path, text)
    assert len(msg.splitlines()) == 3
    assert "origin.lat_deg" in msg
    assert "link.url" in msg
    assert "service.tick_hz" in msg


def test_a_section_that_is_not_a_table_is_named(tmp_path: Path) -> None:
    msg = error_of(tmp_path, "safety = 3\n" + MINIMAL)
    assert "safety: expected a table [safety], got an integer" in msg


def test_a_signing_key_file_is_relative_to_the_config_and_must_exist(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        'url = "udpin://0.0.0.0:14540"', 'url = "udpin://0.0.0.0:14540"\nsigning_key_file = "key.hex"'
    )
    assert f"link.signing_key_file: no such file: {tmp_path / 'key.hex'}" in error_of(tmp_path, text)
    (tmp_path / "key.hex").write_text("ab" * 32 + "\n")
    assert load_config(write(tmp_path, text)).link.signing_key_file == tmp_path / "key.hex"


def test_the_can_section_is_validated_and_exposed(tmp_path: Path) -> None:
    c = load_config(
        write(tmp_path, MINIMAL + '[can]\ninterface = "socketcan"\nchannel = "can0"\nbitrate = 1000000\n')
    )
    assert c.can is not None
    assert (c.can.interface, c.can.channel, c.can.bitrate) == ("socketcan", "can0", 1_000_000)
    msg = error_of(tmp_path, MINIMAL + '[can]\ninterface = "socketcn"\nchannel = "can0"\n')
    assert "can.interface: unsupported python-can interface 'socketcn' (did you mean 'socketcan'?)" in msg
    assert "can.channel: missing" in error_of(tmp_path, MINIMAL + '[can]\ninterface = "virtual"\n')


def test_a_file_that_is_not_utf8_or_not_there_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[link]")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(tmp_path / "missing.toml")


def test_parse_config_works_on_text_and_names_the_given_path() -> None:
    c = parse_config(MINIMAL, "/etc/edge/edge.toml")
    assert isinstance(c, EdgeConfig)
    assert c.log.directory == Path("/etc/edge/flights")
    with pytest.raises(ConfigError, match=r"^/etc/edge/edge.toml: origin.lat_deg"):
        parse_config(MINIMAL.replace("44.725801", "-91.0"), "/etc/edge/edge.toml")


def test_missions_are_a_registry_keyed_by_kind() -> None:
    assert MISSIONS["fixed_point_landing"].params_type is FixedPointLandingParams
    assert math.isfinite(FixedPointLandingParams().climb_alt_m)
