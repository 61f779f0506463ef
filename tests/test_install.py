"""The install is what the README promises: CPU torch only, and an edge runtime that does not need torch."""

from __future__ import annotations

import subprocess
import sys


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
