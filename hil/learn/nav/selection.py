"""Choosing a run's policy file on the planner-tuning maps: its snapshots evaluated, one rule, one file.

A training curve is measured on the held-out maps, and late in a run its extra distance ratio swings by
about 0.1 from one evaluation to the next, so the last file is one draw from that swing. Picking the best
point of the curve would pick on the maps that report the result. Instead the run's snapshots (one per
evaluation, `RunDir.snapshots`) are flown on the tuning maps (`maps.tune_seeds`: kept apart from the
held-out maps, as for tuning the classical planner) and the rule is applied there:

    of the snapshots with success >= min_success, the one with the shortest mean extra distance ratio;
    when none reaches it, the most successful (then the shorter ratio).

The chosen file is written as `selected.onnx` and `selected.safetensors` beside the run's `policy.*`
(the same weights, `info.selected` saying which snapshot and why), their digests join POLICY_SUMS, and
`selection.json` keeps every candidate's figures on the tuning maps. `hil nav-eval --run DIR --selected`
then measures the chosen file on the held-out maps.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from safetensors import safe_open
from safetensors.numpy import load_file

from edge.policy.errors import PolicyLoadError
from edge.policy.runtime import METADATA_KEY, PolicySpec
from hil.errors import ConfigError
from hil.learn.nav.evaluate import evaluate
from hil.learn.nav.export import write_onnx, write_safetensors
from hil.learn.nav.maps import TUNE_SEED_BASE, tune_seeds
from hil.learn.nav.presets import preset as get_preset
from hil.learn.nav.runs import RunDir
from hil.learn.nav.runtime_policy import RuntimeBatchPolicy

SELECTED = "selected"
"""Stem of the chosen file in the run directory."""


@dataclass(frozen=True)
class SelectionRule:
    last: int = 20
    """Candidates: the run's last `last` snapshots (20 at eval_every 5,000: the last 100,000 env steps)."""
    maps: int = 200
    """Tuning maps each candidate flies (maps.tune_seeds)."""
    min_success: float = 0.98
    """Success a candidate needs on the tuning maps before its path length counts."""

    def __post_init__(self) -> None:
        if self.last < 1:
            raise ConfigError(f"nav-select --last {self.last}: expected >= 1 snapshots")
        if self.maps < 1:
            raise ConfigError(f"nav-select --maps {self.maps}: expected >= 1 tuning maps")
        if not 0.0 <= self.min_success <= 1.0:
            raise ConfigError(f"nav-select --min-success {self.min_success}: expected a rate in [0, 1]")


def choose(rows: list[dict[str, Any]], min_success: float) -> dict[str, Any]:
    """The rule (module docstring) over candidate rows with success_rate and extra_distance_ratio."""
    if not rows:
        raise ConfigError("no candidate snapshots to choose from")

    def ratio(r: dict[str, Any]) -> float:
        value = float(r["extra_distance_ratio"])
        return value if np.isfinite(value) else float("inf")

    good = [r for r in rows if r["success_rate"] >= min_success]
    if good:
        return min(good, key=lambda r: (ratio(r), -r["success_rate"], -r["env_steps"]))
    return max(rows, key=lambda r: (r["success_rate"], -ratio(r), r["env_steps"]))


def _read_snapshot(path: Path) -> tuple[PolicySpec, dict[str, npt.NDArray[np.float32]], str]:
    data = path.read_bytes()
    try:
        with safe_open(str(path), "np") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except Exception as exc:  # safetensors raises its own SafetensorError; any failure means corrupt
        raise ConfigError(f"{path}: corrupt snapshot: {exc}") from None
    if METADATA_KEY not in meta:
        raise ConfigError(f"{path}: not a policy snapshot (no {METADATA_KEY!r} metadata)")
    try:
        spec = PolicySpec.from_json(meta[METADATA_KEY], str(path))
    except PolicyLoadError as exc:
        raise ConfigError(str(exc)) from None
    return spec, tensors, hashlib.sha256(data).hexdigest()


def select(run_dir: Path, rule: SelectionRule) -> dict[str, Any]:
    """Evaluate the candidates, write selection.json and selected.{onnx,safetensors}; returns the record."""
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"nav-select --run {run_dir}: no config.json there (not a run directory)")
    run = RunDir(run_dir)
    snaps = run.snapshots()
    if not snaps:
        raise ConfigError(
            f"nav-select --run {run_dir}: no snapshots/policy_*.safetensors there (recurrent runs write one "
            "per evaluation since commit d67b8e0; SB3 runs and older runs have none)"
        )
    p = get_preset(str(run.config()["args"]["preset"]))
    seeds = tune_seeds(rule.maps)
    rows: list[dict[str, Any]] = []
    loaded: dict[int, tuple[PolicySpec, dict[str, npt.NDArray[np.float32]]]] = {}
    for step in list(snaps)[-rule.last :]:
        spec, tensors, digest = _read_snapshot(snaps[step])
        loaded[step] = (spec, tensors)
        try:
            policy = RuntimeBatchPolicy.load(snaps[step], digest)
        except PolicyLoadError as exc:
            raise ConfigError(str(exc)) from None
        res = evaluate(policy, p, seeds)
        rows.append({"env_steps": step, "file": snaps[step].name, "sha256": digest, **res.summary()})
    best = choose(rows, rule.min_success)
    spec, tensors = loaded[best["env_steps"]]
    why = {
        "env_steps": best["env_steps"],
        "maps": f"tune_seeds({rule.maps}): {TUNE_SEED_BASE} + i",
        "rule": f"success >= {rule.min_success}, then the shortest extra distance ratio",
        "candidates": len(rows),
    }
    spec = PolicySpec(spec.kind, spec.hidden, spec.mlp, spec.obs, {**spec.info, "selected": why})
    digests = {
        f"{SELECTED}.onnx": write_onnx(run_dir / f"{SELECTED}.onnx", spec, tensors),
        f"{SELECTED}.safetensors": write_safetensors(run_dir / f"{SELECTED}.safetensors", spec, tensors),
    }
    run.write_policy_sums(digests)
    record = {**why, "min_success": rule.min_success, "chosen": best, "rows": rows, "files": digests}
    (run_dir / "selection.json").write_text(json.dumps(record, indent=2) + "\n")
    return record
