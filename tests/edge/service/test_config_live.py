"""The optional [live] section (the live view's Foxglove WebSocket server): a good one parses, defaults are
loopback on 8765, and each bad key exits 2 from `edge check-config` naming it, every problem at once."""

from __future__ import annotations

from pathlib import Path

import pytest

from edge.cli import EXIT_OK, EXIT_USAGE, main
from edge.live.config import LiveConfig
from edge.service.config import parse_config
from tests.edge.service.configs import MINIMAL


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "edge.toml"
    p.write_text(text)
    return p


def test_a_live_section_parses_with_loopback_and_8765_as_defaults(tmp_path: Path) -> None:
    assert parse_config(MINIMAL).live is None
    assert parse_config(MINIMAL + "\n[live]\n").live == LiveConfig(port=8765, host="127.0.0.1", rate_hz=10.0)
    c = parse_config(MINIMAL + '\n[live]\nport = 9000\nhost = "0.0.0.0"\nrate_hz = 5\nname = "uav3"\n')
    assert c.live == LiveConfig(port=9000, host="0.0.0.0", rate_hz=5.0, name="uav3")
    assert main(["check-config", str(write(tmp_path, MINIMAL + "\n[live]\nport = 0\n"))]) == EXIT_OK


@pytest.mark.parametrize(
    ("table", "messages"),
    [
        ("prot = 9000", ["live.prot: unknown key (did you mean 'port'?)"]),
        ("port = 70000", ["live.port: expected a TCP port, an integer in [0, 65535], got 70000"]),
        ('port = "8765"', ["live.port: expected an integer"]),
        ('host = "localhost"', ["live.host: expected an IP address to bind"]),
        ("rate_hz = 0", ["live.rate_hz: expected a rate in [0.1, 100] Hz, got 0"]),
        (
            'port = -1\nhost = "10.0.0.300"',
            ["live.port: expected a TCP port", "live.host: expected an IP address"],
        ),
    ],
)
def test_a_bad_live_key_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], table: str, messages: list[str]
) -> None:
    assert main(["check-config", str(write(tmp_path, MINIMAL + f"\n[live]\n{table}\n"))]) == EXIT_USAGE
    err = capsys.readouterr().err
    for m in messages:
        assert m in err


def test_live_that_is_not_a_table_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", str(write(tmp_path, "live = 8765\n" + MINIMAL))]) == EXIT_USAGE
    assert "live: expected a table [live]" in capsys.readouterr().err
