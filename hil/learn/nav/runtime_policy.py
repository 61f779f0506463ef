"""The edge policy runtime as a batch policy, so evaluations run the exact code and file the daemon flies.

For a layered file it also counts which block flew each step (Evade or Approach), split by whether the
nearest ray read at least `OPEN_AIR_FRAC` of reach ("open air") or less ("near an obstacle"). A layered
safetensors file can be flown with its selector overridden (`with_selector`): Approach or Evade on every
step, or the ablation's rule (Evade when a ray reads under a fraction of reach, `rsac.rule_choice`), to
measure what the Integrated network's choices cost or buy on the same maps (`hil nav-eval --selector`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.observation import ACT_DIM, N_RAYS
from edge.policy.runtime import NumpyBackend, PolicyRuntime, load_policy
from hil.errors import ConfigError

F32 = npt.NDArray[np.float32]

OPEN_AIR_FRAC = 0.3
"""A step is in open air when its nearest ray reads at least this fraction of reach (the v1 reward's safe
distance: no proximity penalty there)."""

SELECTORS = ("learned", "approach", "evade", "rule:F")


class _ForcedSelector(NumpyBackend):
    """A layered file's blocks with the Integrated network's choice replaced (module docstring)."""

    def __init__(self, base: NumpyBackend, selector: str) -> None:
        super().__init__(base.spec, base.t)
        self.fixed: int | None = None
        self.rule_below = 0.0
        if selector in ("approach", "evade"):
            self.fixed = 1 if selector == "approach" else 0
        else:
            try:
                self.rule_below = float(selector.removeprefix("rule:"))
            except ValueError:
                self.rule_below = float("nan")
            if not (selector.startswith("rule:") and 0.0 < self.rule_below <= 1.0):
                raise ConfigError(
                    f"selector {selector!r}: expected one of {list(SELECTORS)} (F: a fraction of reach in "
                    "(0, 1])"
                )

    def choose(self, selector_logits: F32, x: F32) -> int:
        if self.fixed is not None:
            return self.fixed
        return 0 if float(np.min(x[:N_RAYS])) < self.rule_below else 1


class RuntimeBatchPolicy:
    """N episodes through one loaded PolicyRuntime: each env keeps its own recurrent state and a_{t-1}."""

    def __init__(self, runtime: PolicyRuntime) -> None:
        self.runtime = runtime
        self.states: list[F32] = []
        self.prevs: list[F32] = []
        self.near: list[list[bool]] = []
        """Per env, per step asked: whether the nearest ray read under OPEN_AIR_FRAC of reach."""
        self.evade: list[list[bool]] = []
        """Per env, per step asked: whether Evade flew it (layered files)."""

    @classmethod
    def load(cls, path: Path, sha256: str, selector: str = "learned") -> RuntimeBatchPolicy:
        """The file checked against its digest; `selector` other than "learned" overrides a layered file's."""
        runtime = load_policy(path, sha256)
        if selector != "learned":
            backend = runtime.backend
            if runtime.spec.kind != "layered" or not isinstance(backend, NumpyBackend):
                raise ConfigError(
                    f"{path}: selector {selector!r} needs a layered .safetensors file "
                    f"(this is a {runtime.spec.kind!r} {path.suffix} file)"
                )
            runtime.backend = _ForcedSelector(backend, selector)
        return cls(runtime)

    def reset(self, n: int) -> None:
        rt = self.runtime
        rt.reset()
        self.states = [rt.state.copy() for _ in range(n)]
        self.prevs = [rt.prev_action.copy() for _ in range(n)]
        self.near = [[] for _ in range(n)]
        self.evade = [[] for _ in range(n)]

    def act(self, obs: F32) -> F32:
        rt = self.runtime
        out = np.zeros((obs.shape[0], ACT_DIM), np.float32)
        near = obs[:, :N_RAYS].min(axis=1) < OPEN_AIR_FRAC
        for i in range(obs.shape[0]):
            rt.state, rt.prev_action = self.states[i], self.prevs[i]
            out[i] = rt.step_array(obs[i])
            self.states[i], self.prevs[i] = rt.state, rt.prev_action
            self.near[i].append(bool(near[i]))
            self.evade[i].append(rt.last_choice == 0)
        return out

    def choice_summary(self, steps: list[int]) -> dict[str, float]:
        """The share of flown steps on which Evade flew: all, in open air, near an obstacle (layered
        files; {} for others). `steps[i]`: the steps env i flew (EvalResult.steps); an evaluation keeps
        asking for actions of finished envs until every env is done, and those are not counted."""
        if self.runtime.spec.kind != "layered":
            return {}
        near = np.concatenate([np.asarray(self.near[i][:k], bool) for i, k in enumerate(steps)])
        evade = np.concatenate([np.asarray(self.evade[i][:k], bool) for i, k in enumerate(steps)])

        def share(rows: npt.NDArray[np.bool_]) -> float:
            return float(evade[rows].mean()) if rows.any() else float("nan")

        return {
            "evade_share": share(np.ones_like(near)),
            "evade_share_open_air": share(~near),
            "evade_share_near": share(near),
        }
