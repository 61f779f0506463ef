"""The [perception] section: the model is checked against its sha256 and loaded at start; every bad input is
named by file and key, by `edge check-config` and `edge run` alike (exit 2, before anything opens)."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest

from edge.cli import EXIT_OK, EXIT_USAGE, main
from edge.perception.detector import read_sha256_file
from edge.perception.runtime import DEFAULT_CLASSES, DEFAULT_KNOWN_SIZES
from edge.service.config import ConfigError, load_config, parse_config
from tests.edge.service.configs import MINIMAL

ROOT = Path(__file__).resolve().parents[3]
MODEL = ROOT / "models" / "detector" / "yolov5n_bench.onnx"
SHA = read_sha256_file(MODEL.with_name(MODEL.name + ".sha256"))
VISION_EXAMPLE = ROOT / "firmware_configs" / "edge" / "bench_vision.toml"


def perception(model: str = "models/yolov5n_bench.onnx", sha: str = SHA, extra: str = "") -> str:
    src = 'source = "http://127.0.0.1:8090/stream.mjpg"\n' if "source" not in extra else ""
    return f'{MINIMAL}\n[perception]\nmodel_path = "{model}"\nmodel_sha256 = "{sha}"\n{src}{extra}'


@pytest.fixture
def config_dir(tmp_path: Path) -> Path:
    """A config directory with the committed model copied next to it, as a deployment holds it."""
    (tmp_path / "models").mkdir()
    shutil.copy(MODEL, tmp_path / "models" / MODEL.name)
    return tmp_path


def write(d: Path, text: str) -> Path:
    path = d / "edge.toml"
    path.write_text(text)
    return path


def error_of(d: Path, text: str) -> str:
    path = write(d, text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert str(path) in msg, "every error names the file"
    return msg


# ----------------------------------------------------------------------------- good configs
def test_without_a_perception_section_the_daemon_flies_without_vision(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, MINIMAL)).perception is None


def test_a_perception_section_gives_the_runtime_config_with_paths_relative_to_the_config_file(
    config_dir: Path,
) -> None:
    c = load_config(write(config_dir, perception()))
    p = c.perception
    assert p is not None
    assert p.model_path == config_dir / "models" / MODEL.name
    assert p.model_sha256 == SHA
    assert p.source == "http://127.0.0.1:8090/stream.mjpg"
    # Everything not written takes the runtime's defaults.
    assert p.class_names == DEFAULT_CLASSES
    assert p.known_size_m == dict(DEFAULT_KNOWN_SIZES)
    assert p.frame_size is None
    assert p.mount_euler_rad == (0.0, -0.35, 0.0)


def test_every_perception_key_is_read_with_its_toml_type(config_dir: Path) -> None:
    extra = """\
source = 0
class_names = ["uav", "landing_pad", "target", "obstacle", "obstacle_marker"]
conf_threshold = 0.4
iou_threshold = 0.5
frame_size = [320, 240]
hfov_rad = 1.2
mount_euler_rad = [0.0, -0.5, 0]
known_size_m = { landing_pad = 1.5, target = 1 }
stall_timeout_s = 0.5
read_timeout_s = 1
open_timeout_s = 3.0
reopen_min_s = 0.25
reopen_max_s = 2.0
threads = 2
max_rate_hz = 10
cpu_budget = 0.15
"""
    p = load_config(write(config_dir, perception(sha=SHA.upper(), extra=extra))).perception
    assert p is not None
    assert p.source == "0"  # a device index, as the runtime's source parser takes it
    assert p.model_sha256 == SHA  # upper-case hex is the same digest
    assert (p.conf_threshold, p.iou_threshold, p.hfov_rad) == (0.4, 0.5, 1.2)
    assert p.frame_size == (320, 240)
    assert p.mount_euler_rad == (0.0, -0.5, 0.0)
    assert all(isinstance(v, float) for v in p.mount_euler_rad)
    assert p.known_size_m == {"landing_pad": 1.5, "target": 1.0}
    assert (p.stall_timeout_s, p.read_timeout_s, p.open_timeout_s) == (0.5, 1.0, 3.0)
    assert (p.reopen_min_s, p.reopen_max_s, p.threads) == (0.25, 2.0, 2)
    assert (p.max_rate_hz, p.cpu_budget) == (10.0, 0.15)


@pytest.mark.parametrize(
    "source", ["rtsp://camera.local:554/stream", "https://10.0.0.2/video.mjpg", "/dev/video0", "3"]
)
def test_urls_device_paths_and_indices_are_taken_as_written(config_dir: Path, source: str) -> None:
    p = load_config(write(config_dir, perception(extra=f'source = "{source}"\n'))).perception
    assert p is not None and p.source == source


def test_a_video_file_source_is_relative_to_the_config_file(config_dir: Path) -> None:
    (config_dir / "clips").mkdir()
    (config_dir / "clips" / "flight.mp4").write_bytes(b"\x00" * 16)
    p = load_config(write(config_dir, perception(extra='source = "clips/flight.mp4"\n'))).perception
    assert p is not None and p.source == str(config_dir / "clips" / "flight.mp4")


def test_the_bench_vision_example_is_a_valid_config() -> None:
    c = load_config(VISION_EXAMPLE)
    assert c.perception is not None
    assert c.perception.model_path == MODEL
    assert c.perception.source.startswith("http://127.0.0.1:")


def test_the_precision_landing_example_has_a_downward_camera_and_a_pad_estimator() -> None:
    import math

    from edge.core.missions.landing import FixedPointLanding

    c = load_config(VISION_EXAMPLE.with_name("bench_precision_landing.toml"))
    assert c.perception is not None and c.perception.mount_euler_rad[1] == pytest.approx(-math.pi / 2)
    mission = c.mission.build()
    assert isinstance(mission, FixedPointLanding) and mission.pad is not None
    assert mission.pad.params.camera_offset_body_m == (0.10, 0.0, 0.05)
    assert mission.pad.expected_ne_m == (8.0, 8.0)


def test_a_recorded_config_reads_back_without_its_model_file_for_replay(tmp_path: Path) -> None:
    text = perception(model="nowhere/model.onnx", extra='source = "clips/gone.mp4"\n')
    with pytest.raises(ConfigError):
        parse_config(text, tmp_path / "edge.toml")
    c = parse_config(text, tmp_path / "edge.toml", check_files=False)
    assert c.perception is not None
    assert c.perception.model_path == tmp_path / "nowhere" / "model.onnx"


# ----------------------------------------------------------------------------- the model file
def test_a_missing_model_file_is_named_with_its_key_and_path(tmp_path: Path) -> None:
    msg = error_of(tmp_path, perception(model="models/missing.onnx"))
    assert f"perception.model_path: no such file: {tmp_path / 'models' / 'missing.onnx'}" in msg


def test_a_model_whose_sha256_does_not_match_is_refused_naming_both_digests(config_dir: Path) -> None:
    other = "0" * 64
    msg = error_of(config_dir, perception(sha=other))
    assert "perception.model_sha256:" in msg
    assert f"has sha256 {SHA}, not the configured {other}" in msg


def test_a_corrupt_model_file_fails_its_hash(config_dir: Path) -> None:
    model = config_dir / "models" / MODEL.name
    model.write_bytes(model.read_bytes()[:100_000])  # a copy cut short
    msg = error_of(config_dir, perception())
    assert "perception.model_sha256:" in msg
    assert "a corrupt or different model file" in msg


def test_a_corrupt_model_whose_hash_was_taken_as_it_is_is_refused_by_onnxruntime(config_dir: Path) -> None:
    model = config_dir / "models" / MODEL.name
    model.write_bytes(b"not an onnx model\n" * 100)
    sha = hashlib.sha256(model.read_bytes()).hexdigest()
    msg = error_of(config_dir, perception(sha=sha))
    assert "perception.model_path:" in msg
    assert "onnxruntime cannot load it" in msg


def test_a_model_with_other_classes_than_the_config_names_is_refused(config_dir: Path) -> None:
    extra = 'class_names = ["uav", "landing_pad"]\nknown_size_m = { uav = 0.65 }\n'
    msg = error_of(config_dir, perception(extra=extra))
    assert "perception.model_path:" in msg
    assert "does not fit 2 classes" in msg


def test_an_unreadable_model_path_is_named(config_dir: Path) -> None:
    msg = error_of(config_dir, perception(model="models"))  # a directory
    assert "perception.model_path: cannot read" in msg


# ----------------------------------------------------------------------------- bad keys and values
@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        ('sourc = "0"\n', "perception.sourc: unknown key (did you mean 'source'?)"),
        ("model_sha = 1\n", "perception.model_sha: unknown key (did you mean 'model_sha256'"),
        ('source = "ftp://camera/stream"\n', "perception.source: camera source 'ftp://camera/stream': "),
        ('source = "http://"\n', "perception.source: camera source 'http://': the URL has no host"),
        ("source = -1\n", "perception.source: camera source '-1': a device index must be >= 0"),
        ('source = ""\n', "perception.source: camera source '': expected a device index"),
        ('source = "clips/none.mp4"\n', "perception.source: camera source "),
        ("source = 1.5\n", "perception.source: expected a device index, a device path, a file or a URL"),
        ("conf_threshold = 1.5\n", "perception.conf_threshold: expected a value in (0, 1), got 1.5"),
        ("iou_threshold = 0\n", "perception.iou_threshold: expected a value in (0, 1), got 0"),
        ("frame_size = [320]\n", "perception.frame_size: expected an array of 2 integers, got 1 values"),
        ("frame_size = [320, 4]\n", "perception.frame_size: expected [width, height], each >= 8 pixels"),
        ('frame_size = "320x240"\n', "perception.frame_size: expected an array of 2 integers, got a string"),
        ("frame_size = [320.5, 240]\n", "perception.frame_size[0]: expected an integer, got a float 320.5"),
        ("mount_euler_rad = [0, nan, 0]\n", "perception.mount_euler_rad[1]: expected a finite number"),
        ("hfov_rad = 80.0\n", "perception.hfov_rad: expected a value in (0.05, 3), got 80.0"),
        ("class_names = []\n", "perception.class_names: expected a non-empty array of non-empty class"),
        (
            'class_names = ["uav", "uav"]\n',
            "perception.class_names: expected unique class names (repeated: uav)",
        ),
        ("known_size_m = { uav = -1.0 }\n", "perception.known_size_m: expected a table of positive sizes"),
        ('known_size_m = { uav = "big" }\n', "perception.known_size_m.uav: expected a number, got a string"),
        ("known_size_m = { tree = 3.0 }\n", "perception.known_size_m: classes 'tree' are not in perception"),
        (
            "reopen_min_s = 4.0\nreopen_max_s = 2.0\n",
            "perception.reopen_min_s: 4.0 is above perception.reopen",
        ),
        ("stall_timeout_s = 0\n", "perception.stall_timeout_s: expected a value > 0, got 0"),
        ("threads = 0\n", "perception.threads: expected a value in [1, 64], got 0"),
        ("max_rate_hz = -5\n", "perception.max_rate_hz: expected a value in [0, 120], got -5"),
        ("max_rate_hz = nan\n", "perception.max_rate_hz: expected a finite number, got nan"),
        ("cpu_budget = 2\n", "perception.cpu_budget: expected a value in [0, 1], got 2"),
        ('cpu_budget = "half"\n', "perception.cpu_budget: expected a number, got a string"),
    ],
)
def test_a_bad_perception_value_is_named_with_its_key(config_dir: Path, extra: str, expected: str) -> None:
    text = perception(extra=extra)
    if "source" in extra:
        text = text.replace('source = "http://127.0.0.1:8090/stream.mjpg"\n', "")
    assert expected in error_of(config_dir, text)


@pytest.mark.parametrize(
    ("sha", "expected"),
    [
        ("f0546e79", "perception.model_sha256: expected 64 hex digits (a sha256), got 'f0546e79'"),
        ("z" * 64, "perception.model_sha256: expected 64 hex digits (a sha256)"),
    ],
)
def test_a_sha256_that_is_not_one_is_named(config_dir: Path, sha: str, expected: str) -> None:
    assert expected in error_of(config_dir, perception(sha=sha))


def test_missing_required_perception_keys_are_each_named(tmp_path: Path) -> None:
    msg = error_of(tmp_path, MINIMAL + "\n[perception]\nthreads = 1\n")
    assert "perception.model_path: missing; expected a path (string)" in msg
    assert "perception.model_sha256: missing; expected a string" in msg
    assert "perception.source: missing; expected a device index, a device path, a file or a URL" in msg


def test_a_perception_key_that_is_not_a_table_is_named(tmp_path: Path) -> None:
    assert "perception: expected a table [perception], got a string" in error_of(
        tmp_path, 'perception = "on"\n' + MINIMAL
    )


def test_a_misspelt_perception_section_gets_a_did_you_mean(tmp_path: Path) -> None:
    assert "perseption: unknown section (did you mean 'perception'" in error_of(
        tmp_path, MINIMAL + "[perseption]\n"
    )


# ----------------------------------------------------------------------------- the commands
def test_check_config_loads_the_model_and_says_so(config_dir: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level("INFO", "edge")
    assert main(["check-config", str(write(config_dir, perception()))]) == EXIT_OK
    assert "perception: camera http://127.0.0.1:8090/stream.mjpg" in caplog.text
    assert "checked and loaded" in caplog.text


def test_check_config_and_run_exit_2_on_a_hash_mismatch_naming_the_key(
    config_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(config_dir, perception(sha="1" * 64))
    assert main(["check-config", str(path)]) == EXIT_USAGE
    assert "perception.model_sha256:" in capsys.readouterr().err
    # `edge run` stops at the same check: no link, no flight log, no camera.
    assert main(["run", "--config", str(path)]) == EXIT_USAGE
    assert "perception.model_sha256:" in capsys.readouterr().err
    assert not (config_dir / "flights").exists()


def test_run_exits_2_when_the_model_file_is_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, perception(model="models/gone.onnx"))
    assert main(["run", "--config", str(path)]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert "perception.model_path: no such file" in err
    assert not (tmp_path / "flights").exists()
