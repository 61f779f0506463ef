"""The classical planner as the daemon flies it: goal attraction plus range repulsion with a speed limit.

The controller reads only the policy's observation array (edge.policy.observation.split_array), as the
networks do. In the body frame (x forward, y right) the wanted direction is

    F = attraction * (cos b, sin b) + sum_i repulsion * max(0, d0 / r_i - 1) * -(cos o_i, sin o_i)
        + escape * blocked * (0, 1)

with b the goal bearing from the heading, r_i the range of ranger i at offset o_i, d0 = influence_frac *
reach, and `blocked` = max(0, 1 - front range / d0), a push to the right that breaks the symmetric dead
end straight in front of a cylinder. The heading change is the angle of F, clipped to one step; the
speed aims at v_max * min(cruise_frac, front range / (front_frac * reach), goal distance / (goal_frac *
reach)) times max(cos(angle of F), 0) (turn before going on), reached with the largest acceleration that
does not overshoot it.

`hil.learn.nav.planner` tunes the gains (`hil train planner`: models/policy/planner_<preset>.json) and
uses the same `field_actions` as the Prior-Policy; `FieldPlannerRuntime` is that controller behind the
interface the navigation mission steps a policy file through (`step_array`, `reset`, `spec.obs`,
`source`), so the mission flies the tuned planner as the classical pipeline's controller.
`load_field_planner` refuses, naming the file and the field: a missing or unreadable file, JSON that is
not a planner file, an unknown or missing gain, a gain that is not a finite number, and a file tuned for
another preset than the one asked for.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.errors import PolicyLoadError
from edge.policy.observation import (
    ACT_DIM,
    RAY_OFFSETS_RAD,
    ObservationSpec,
    checked_array,
    split_array,
)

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


@dataclass(frozen=True, slots=True)
class FieldPlannerSpec:
    """What the navigation mission reads of a controller's spec: the observation's scales."""

    obs: ObservationSpec


class FieldPlannerRuntime:
    """The tuned planner behind the navigation mission's policy interface (it has no state)."""

    def __init__(self, params: FieldParams, obs: ObservationSpec, source: str) -> None:
        self.params = params
        self.spec = FieldPlannerSpec(obs)
        self.source = source
        self.steps = 0

    def reset(self) -> None:
        """Nothing to forget: the controller has no state."""

    def step_array(self, obs: F32) -> F32:
        """The action [2] for one observation array [OBS_DIM]; bad input raises ObservationError."""
        o = checked_array(obs, self.source)
        self.steps += 1
        return np.asarray(field_actions(o[None, :], self.spec.obs, self.params)[0], dtype=np.float32)


def read_field_params(path: Path | str, preset: str | None = None) -> tuple[FieldParams, str | None]:
    """The gains of a planner file and the preset it was tuned for; PolicyLoadError naming the file and
    field (module docstring). With `preset`, a file tuned for another one is refused."""
    path = Path(path)
    where = f"planner file {path}"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PolicyLoadError(f"{where}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PolicyLoadError(f"{where}: cannot read it: {exc}") from None
    except json.JSONDecodeError as exc:
        raise PolicyLoadError(f"{where}: not JSON: {exc}") from None
    gains = data.get("field_params") if isinstance(data, dict) else None
    if not isinstance(gains, dict):
        raise PolicyLoadError(f"{where}: field_params: expected a table of gains")
    names = [f.name for f in fields(FieldParams)]
    for k in gains:
        if k not in names:
            raise PolicyLoadError(f"{where}: field_params.{k}: unknown gain; known: {', '.join(names)}")
    values: dict[str, float] = {}
    for k in names:
        v = gains.get(k)
        if v is None:
            raise PolicyLoadError(f"{where}: field_params.{k}: missing")
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise PolicyLoadError(f"{where}: field_params.{k} = {v!r}: expected a finite number")
        values[k] = float(v)
    tuned_for = data.get("preset")
    if preset is not None and tuned_for != preset:
        raise PolicyLoadError(f"{where}: preset: tuned for {tuned_for!r}, not {preset!r}")
    return FieldParams(**values), tuned_for if isinstance(tuned_for, str) else None


def load_field_planner(
    path: Path | str, obs: ObservationSpec, preset: str | None = None
) -> FieldPlannerRuntime:
    """The planner file `path` as a controller on the observation scales `obs` (a policy file's)."""
    params, _ = read_field_params(path, preset)
    return FieldPlannerRuntime(params, obs, f"planner file {Path(path)}")
