"""Goal attraction plus range repulsion with a speed limit: the classical planner and the Prior-Policy.

Both read only the observation array (edge.policy.observation.split_array), as the networks do. In the
body frame (x forward, y right) the wanted direction is

    F = attraction * (cos b, sin b) + sum_i repulsion * max(0, d0 / r_i - 1) * -(cos o_i, sin o_i)
        + escape * blocked * (0, 1)

with b the goal bearing from the heading, r_i the range of ranger i at offset o_i, d0 = influence_frac *
reach, and `blocked` = max(0, 1 - front range / d0), a push to the right that breaks the symmetric dead
end straight in front of a cylinder. The heading change is the angle of F, clipped to one step; the
speed aims at v_max * min(cruise_frac, front range / (front_frac * reach), goal distance / (goal_frac *
reach)) times
max(cos(angle of F), 0) (turn before going on), reached with the largest acceleration that does not
overshoot it.

The Prior-Policy is this controller with hand-set, untuned gains (`PRIOR`), weak on purpose (the paper's
reaches 25-30%); the classical planner is the same controller with gains tuned by random search on the
planner-tuning maps (maps.TUNE_SEED_BASE), never on the evaluation maps.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.observation import ACT_DIM, RAY_OFFSETS_RAD, ObservationSpec, split_array
from hil.errors import ConfigError
from hil.learn.nav.evaluate import EvalResult, evaluate
from hil.learn.nav.maps import tune_seeds
from hil.learn.nav.presets import NavPreset

F32 = npt.NDArray[np.float32]
_OFF = np.asarray(RAY_OFFSETS_RAD)
_FRONT = [3, 4, 5]  # rangers at -22.5, 0, +22.5 deg


@dataclass(frozen=True, slots=True)
class FieldParams:
    """Gains of the potential field (module docstring); all scale-free (fractions of the preset's units)."""

    attraction: float = 1.0
    repulsion: float = 0.5
    influence_frac: float = 0.5
    escape: float = 0.5
    cruise_frac: float = 0.5
    front_frac: float = 1.5
    goal_frac: float = 0.5

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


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


def field_actions(obs: F32, spec: ObservationSpec, fp: FieldParams) -> F32:
    """Deterministic actions [N, 2] in [-1, 1] for observations [N, 13]."""
    ranges, speed, bearing, goal_d = split_array(obs, spec)
    d0 = fp.influence_frac * spec.reach_m
    push = fp.repulsion * np.maximum(d0 / np.maximum(ranges, 1e-3) - 1.0, 0.0)
    fx = fp.attraction * np.cos(bearing) - (push * np.cos(_OFF)).sum(axis=1)
    fy = fp.attraction * np.sin(bearing) - (push * np.sin(_OFF)).sum(axis=1)
    front = ranges[:, _FRONT].min(axis=1)
    fy = fy + fp.escape * np.maximum(1.0 - front / d0, 0.0)
    turn = np.arctan2(fy, fx)
    out = np.empty((obs.shape[0], ACT_DIM), dtype=np.float32)
    out[:, 0] = np.clip(turn / spec.max_heading_change_rad, -1.0, 1.0)
    limit = np.minimum(front / (fp.front_frac * spec.reach_m), goal_d / (fp.goal_frac * spec.reach_m))
    v_want = spec.max_speed_mps * np.minimum(fp.cruise_frac, limit) * np.maximum(np.cos(turn), 0.0)
    out[:, 1] = np.clip((v_want - speed) / (spec.max_accel_mps2 * spec.step_s), -1.0, 1.0)
    return out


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
