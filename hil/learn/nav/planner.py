"""Goal attraction plus range repulsion with a speed limit: the classical planner and the Prior-Policy.

The controller (`FieldParams`, `field_actions`) lives in edge.policy.field_planner, where the daemon flies
it; this module tunes its gains and holds the Prior-Policy's.

Both read only the observation array, as the networks do (the field and its speed limit: that module's
docstring).

The Prior-Policy is this controller with hand-set, untuned gains (`PRIOR`), weak on purpose (the paper's
reaches 25-30%); the classical planner is the same controller with gains tuned by random search on the
planner-tuning maps (maps.TUNE_SEED_BASE), never on the evaluation maps.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.field_planner import FieldParams, field_actions
from edge.policy.observation import ObservationSpec
from hil.errors import ConfigError
from hil.learn.nav.evaluate import EvalResult, evaluate
from hil.learn.nav.maps import tune_seeds
from hil.learn.nav.presets import NavPreset

__all__ = [
    "PRIOR",
    "FieldParams",
    "FieldPolicy",
    "field_actions",
    "load_field_params",
    "save_field_params",
    "tune_planner",
]

F32 = npt.NDArray[np.float32]


#: The Prior-Policy: gains set by hand once, fast and short-sighted, not tuned on any map.
PRIOR = FieldParams(
    attraction=1.0,
    repulsion=0.3,
    influence_frac=0.35,
    escape=0.0,
    cruise_frac=0.8,
    front_frac=0.5,
    goal_frac=0.2,
)


class FieldPolicy:
    """A FieldParams controller as a BatchPolicy (it has no state)."""

    def __init__(self, spec: ObservationSpec, params: FieldParams) -> None:
        self.spec = spec
        self.params = params

    def reset(self, n: int) -> None:
        del n

    def act(self, obs: F32) -> F32:
        return field_actions(obs, self.spec, self.params)


def _score(r: EvalResult) -> float:
    """Success first; among equals a shorter path (a 0.1 higher ratio costs as much as 1% success)."""
    ratio = r.mean_extra_ratio if np.isfinite(r.mean_extra_ratio) else 10.0
    return r.success_rate - 0.1 * ratio


def tune_planner(
    preset: NavPreset, *, maps: int = 200, candidates: int = 60, seed: int = 0
) -> tuple[FieldParams, list[tuple[FieldParams, dict[str, float]]]]:
    """Random search around the defaults on the tuning maps; returns the best gains and every trial."""
    rng = np.random.default_rng(seed)
    seeds = tune_seeds(maps)
    spec = preset.obs_spec
    base = FieldParams()
    trials: list[tuple[FieldParams, dict[str, float]]] = []
    best, best_score = base, -np.inf
    for k in range(candidates):
        fp = (
            base
            if k == 0
            else replace(
                base,
                attraction=1.0,
                repulsion=float(rng.uniform(0.1, 2.0)),
                influence_frac=float(rng.uniform(0.2, 0.9)),
                escape=float(rng.uniform(0.0, 2.0)),
                cruise_frac=float(rng.uniform(0.2, 1.0)),
                front_frac=float(rng.uniform(0.3, 4.0)),
                goal_frac=float(rng.uniform(0.05, 1.5)),
            )
        )
        res = evaluate(FieldPolicy(spec, fp), preset, seeds)
        trials.append((fp, res.summary()))
        if _score(res) > best_score:
            best, best_score = fp, _score(res)
    return best, trials


def save_field_params(path: Path, params: FieldParams, extra: dict[str, object]) -> None:
    path.write_text(json.dumps({"field_params": params.to_dict(), **extra}, indent=2, sort_keys=True) + "\n")


def load_field_params(path: Path, preset: str | None = None) -> FieldParams:
    """The gains in a `train planner` file; with `preset`, refused unless they were tuned for it."""
    try:
        data = json.loads(path.read_text())
        params = FieldParams(**data["field_params"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"planner parameters {path}: {exc}") from None
    tuned_for = data.get("preset")
    if preset is not None and tuned_for != preset:
        raise ConfigError(f"planner parameters {path}: tuned for preset {tuned_for!r}, not {preset!r}")
    return params
