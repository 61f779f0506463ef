"""The install is what the README promises: CPU torch only; the base install (`pip install .`) is the edge
daemon alone, whose every module imports only the standard library and the base dependencies, and which
checks configs, runs and recovers logs in a venv holding the base install and nothing else."""

from __future__ import annotations

import ast
import importlib.metadata as md
import os
import subprocess
import sys
from collections.abc import Iterable
from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path

import pytest
from packaging.utils import canonicalize_name

from tests.lean_venv import EXTRAS_ONLY, base_closure, build_lean_venv


def test_torch_is_the_pinned_cpu_build_never_a_cuda_one():
    import torch

    assert torch.__version__.startswith("2.13.0")
    assert torch.version.cuda is None, f"a CUDA build of torch was installed: {torch.version.cuda}"


def test_the_edge_runtime_imports_without_torch():
    code = (
        "import sys\n"
        "class NoTorch:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] == 'torch': raise ImportError('torch is not for the edge runtime')\n"
        "sys.meta_path.insert(0, NoTorch())\n"
        "import edge.core.pipeline, edge.links.mavlink_endpoint, edge.links.dronecan_driver\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


# ----------------------------------------------------------------------------- the lean edge install
ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "firmware_configs" / "edge"
# What the daemon must never import: the bench, and the packages of the bench and train extras.
# matplotlib comes with the base install only as filterpy's own requirement; edge must not use it.
NOT_FOR_EDGE = frozenset({"hil", "matplotlib", "mavsdk", *EXTRAS_ONLY})


def imported_top_levels(source: Path) -> set[str]:
    """Every absolute import's top-level module in a file, function-level imports too."""
    tree = ast.parse(source.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def top_level_extension_modules(dists: Iterable[str]) -> set[str]:
    """Compiled modules a distribution installs at the top of site-packages (octomap-python's `octomap`),
    which `packages_distributions` leaves out: it infers top levels from `.py` files and folders only."""
    names = set()
    for dist in md.distributions():
        if canonicalize_name(dist.metadata["Name"]) not in dists:
            continue
        for f in dist.files or ():
            if len(f.parts) == 1 and any(f.name.endswith(suffix) for suffix in EXTENSION_SUFFIXES):
                names.add(f.name.split(".")[0])
    return names


def test_every_edge_module_imports_only_the_standard_library_and_the_base_dependencies() -> None:
    closure = base_closure()
    provided = {
        top
        for top, dists in md.packages_distributions().items()
        if closure.keys() & {canonicalize_name(d) for d in dists}
    } | top_level_extension_modules(closure.keys())
    # `compression` is the standard library's from 3.14 (zstd), imported behind a version check.
    allowed = (set(sys.stdlib_module_names) | provided | {"edge", "compression"}) - NOT_FOR_EDGE
    files = sorted((ROOT / "edge").rglob("*.py"))
    assert len(files) > 40
    wrong = {
        f"{f.relative_to(ROOT)}: {name}"
        for f in files
        for name in imported_top_levels(f)
        if name not in allowed
    }
    assert not wrong, "edge imports outside the base install:\n" + "\n".join(sorted(wrong))
    assert {"numpy", "pymavlink", "rosbags", "onnxruntime", "cv2", "zenoh"} <= provided
    assert not {"jsbsim", "ray", "gymnasium", "tqdm", "pyulog", "torch"} & provided


@pytest.fixture(scope="module")
def lean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The base install's venv; returns its bin directory."""
    return build_lean_venv(tmp_path_factory.mktemp("lean") / "venv").parent


def run_lean(lean: Path, *cmd: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    return subprocess.run(
        [str(lean / cmd[0]), *cmd[1:]], capture_output=True, text=True, timeout=timeout, check=False, env=env
    )


def test_the_lean_venv_has_the_daemon_s_packages_and_none_of_the_bench_s(lean: Path) -> None:
    code = (
        "import importlib.util, sys, edge\n"
        f"extras = {list(EXTRAS_ONLY)!r}\n"
        "print(edge.__file__)\n"
        "print(sys.flags.no_site, [m for m in extras if importlib.util.find_spec(m) is not None])\n"
        "import numpy, pymavlink, rosbags, onnxruntime, cv2, zenoh, can, dronecan, filterpy, scipy\n"
    )
    proc = run_lean(lean, "python", "-c", code)
    assert proc.returncode == 0, proc.stderr
    where, found = proc.stdout.splitlines()
    assert Path(where).resolve().is_relative_to(ROOT / "edge")
    assert found == "0 []", f"the extras' packages are importable in the lean venv: {found}"


def test_every_edge_module_imports_in_the_lean_venv_and_pulls_in_nothing_of_the_bench(lean: Path) -> None:
    code = (
        "import importlib, pkgutil, sys, edge\n"
        "mods = [m.name for m in pkgutil.walk_packages(edge.__path__, 'edge.')]\n"
        "for m in mods: importlib.import_module(m)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {sorted(NOT_FOR_EDGE)!r})\n"
        "print(len(mods), bad)\n"
    )
    proc = run_lean(lean, "python", "-c", code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    count, bad = proc.stdout.split(" ", 1)
    assert int(count) > 40
    assert bad.strip() == "[]", f"imported with the edge modules: {bad}"


@pytest.mark.parametrize("config", ["bench.toml", "bench_vision.toml", "bench_navigation.toml"])
def test_edge_check_config_passes_in_the_lean_venv(lean: Path, config: str) -> None:
    # bench_vision loads the detector in onnxruntime, bench_navigation the policy file: both at check time.
    proc = run_lean(lean, "edge", "check-config", str(CONFIGS / config))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"{config}: valid" in proc.stderr


def test_the_lean_venv_s_edge_names_a_bad_key_and_hil_names_the_extra_it_needs(
    lean: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((CONFIGS / "bench.toml").read_text().replace("climb_alt_m", "climb_alt"))
    proc = run_lean(lean, "edge", "check-config", str(bad))
    assert proc.returncode == 2 and "mission.climb_alt: unknown key" in proc.stderr
    assert run_lean(lean, "edge", "run", "--help").returncode == 0
    proc = run_lean(lean, "hil", "autopilot", "--duration", "1")
    assert proc.returncode == 2
    assert "pip install 'layered-rsac-bench[bench]'" in proc.stderr and "Traceback" not in proc.stderr


def test_the_lean_venv_s_edge_recovers_a_killed_flight_log(lean: Path, tmp_path: Path) -> None:
    out = tmp_path / "recovered"
    proc = run_lean(
        lean, "edge", "log", "recover", str(ROOT / "logs/edge_kill/flight-at-kill"), "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "metadata.yaml").is_file()


def test_the_lean_venv_s_edge_stages_the_service_into_a_root(lean: Path, tmp_path: Path) -> None:
    root = tmp_path / "image"
    root.mkdir()
    proc = run_lean(lean, "edge", "install-service", "--root", str(root), "--no-venv")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (root / "etc/systemd/system/edge.service").is_file() and (root / "etc/edge/edge.toml").is_file()
    assert run_lean(lean, "edge", "install-service", "--root", str(root), "--uninstall").returncode == 0
    assert list(root.iterdir()) == []
