"""The edge policy runtime as a batch policy, so evaluations run the exact code and file the daemon flies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from edge.policy.observation import ACT_DIM
from edge.policy.runtime import PolicyRuntime, load_policy

F32 = npt.NDArray[np.float32]


class RuntimeBatchPolicy:
    """N episodes through one loaded PolicyRuntime: each env keeps its own recurrent state and a_{t-1}."""

    def __init__(self, runtime: PolicyRuntime) -> None:
        self.runtime = runtime
        self.states: list[F32] = []
        self.prevs: list[F32] = []

    @classmethod
    def load(cls, path: Path, sha256: str) -> RuntimeBatchPolicy:
        return cls(load_policy(path, sha256))

    def reset(self, n: int) -> None:
        rt = self.runtime
        rt.reset()
        self.states = [rt.state.copy() for _ in range(n)]
        self.prevs = [rt.prev_action.copy() for _ in range(n)]

    def act(self, obs: F32) -> F32:
        rt = self.runtime
        out = np.zeros((obs.shape[0], ACT_DIM), np.float32)
        for i in range(obs.shape[0]):
            rt.state, rt.prev_action = self.states[i], self.prevs[i]
            out[i] = rt.step_array(obs[i])
            self.states[i], self.prevs[i] = rt.state, rt.prev_action
        return out
