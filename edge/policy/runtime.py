"""The navigation policy runtime: loads an ONNX or safetensors policy (never a pickle), checks it, steps it.

A policy file holds one recurrent policy as data. Its metadata key `nav_policy` is a JSON document:

    format "edge-nav-policy", version 1, kind "layered" (blocks evade, approach, selector) or "single"
    (block actor), hidden (LSTM width H), mlp (hidden layer widths), input_dim, act_dim, obs (the
    ObservationSpec the policy was trained with) and info (algorithm, preset, steps, commit: for people).

Each block is an LSTM cell (torch gate order i, f, g, o) followed by ReLU layers and a linear output:
tensors `{block}.w_ih` [4H, input_dim], `{block}.w_hh` [4H, H], `{block}.b` [4H] (both LSTM biases
summed), `{block}.fc{k}.w` / `.b`, `{block}.out.w` [2, last] and `{block}.out.b` [2]. An actor block's
action is tanh(out); the selector's output are two logits and the layered action is the evade action
when logit 0 is the larger, else the approach action. The recurrent state is [h, c] of every block in
block order, S = 2 H blocks floats. An ONNX file computes the same with inputs `x` [1, input_dim] and
`state` [1, S] and outputs `action` [1, act_dim], `state_out` [1, S], `choice` [1] (int64).

The runtime carries the state and the previous action across control ticks (a_{-1} = 0 after `reset`,
which a mission calls at its start). Everything wrong with a file is a PolicyLoadError at load; a
non-finite or wrongly shaped observation is an ObservationError at run time and leaves the state as it
was, so the caller can hold position and try again with the next observation.
"""

from __future__ import annotations

import hashlib
import json
import logging
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt

from edge.policy.errors import ObservationError, PolicyHashError, PolicyLoadError, PolicyOutputError
from edge.policy.observation import (
    ACT_DIM,
    INPUT_DIM,
    OBS_DIM,
    NavAction,
    NavObservation,
    ObservationSpec,
    array_to_action,
    checked_array,
    observation_to_array,
)

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

FORMAT: Final = "edge-nav-policy"
VERSION: Final = 1
METADATA_KEY: Final = "nav_policy"
BLOCKS: Final[dict[str, tuple[str, ...]]] = {
    "layered": ("evade", "approach", "selector"),
    "single": ("actor",),
}
SUFFIXES: Final = (".onnx", ".safetensors")


@dataclass(frozen=True, slots=True)
class PolicySpec:
    """The architecture and observation scales a policy file declares."""

    kind: str
    hidden: int
    mlp: tuple[int, ...]
    obs: ObservationSpec
    info: dict[str, Any]

    @property
    def blocks(self) -> tuple[str, ...]:
        return BLOCKS[self.kind]

    @property
    def state_size(self) -> int:
        return 2 * self.hidden * len(self.blocks)

    def to_json(self) -> str:
        return json.dumps(
            {
                "format": FORMAT,
                "version": VERSION,
                "kind": self.kind,
                "hidden": self.hidden,
                "mlp": list(self.mlp),
                "input_dim": INPUT_DIM,
                "act_dim": ACT_DIM,
                "obs": self.obs.to_dict(),
                "info": self.info,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str, where: str) -> PolicySpec:
        d = metadata_document(text, where, METADATA_KEY, FORMAT, VERSION)
        if d.get("kind") not in BLOCKS:
            raise PolicyLoadError(f"{where}: kind {d.get('kind')!r}: expected one of {sorted(BLOCKS)}")
        for key, want in (("input_dim", INPUT_DIM), ("act_dim", ACT_DIM)):
            if d.get(key) != want:
                raise PolicyLoadError(
                    f"{where}: {key} {d.get(key)!r}: this runtime feeds {want} "
                    f"(observation {OBS_DIM} + previous action {ACT_DIM})"
                )
        hidden, mlp = d.get("hidden"), d.get("mlp")
        if not isinstance(hidden, int) or hidden <= 0:
            raise PolicyLoadError(f"{where}: hidden {hidden!r}: expected a positive integer")
        if not isinstance(mlp, list) or not all(isinstance(m, int) and m > 0 for m in mlp):
            raise PolicyLoadError(f"{where}: mlp {mlp!r}: expected a list of positive integers")
        try:
            obs = ObservationSpec.from_dict(d.get("obs"), where)
        except ObservationError as exc:
            raise PolicyLoadError(str(exc)) from None
        info = d.get("info", {})
        return cls(str(d["kind"]), hidden, tuple(mlp), obs, info if isinstance(info, dict) else {})

    def tensor_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor a safetensors policy of this spec must hold, with its shape."""
        h = self.hidden
        shapes: dict[str, tuple[int, ...]] = {}
        for b in self.blocks:
            shapes[f"{b}.w_ih"] = (4 * h, INPUT_DIM)
            shapes[f"{b}.w_hh"] = (4 * h, h)
            shapes[f"{b}.b"] = (4 * h,)
            prev = h
            for k, m in enumerate(self.mlp):
                shapes[f"{b}.fc{k}.w"] = (m, prev)
                shapes[f"{b}.fc{k}.b"] = (m,)
                prev = m
            shapes[f"{b}.out.w"] = (2, prev)
            shapes[f"{b}.out.b"] = (2,)
        return shapes


def file_sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def metadata_document(text: str, where: str, key: str, fmt: str, version: int) -> dict[str, Any]:
    """The JSON document of a policy file's metadata `key`, checked to be of format `fmt`, `version`."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PolicyLoadError(f"{where}: metadata {key!r} is not JSON: {exc}") from None
    if not isinstance(d, dict) or d.get("format") != fmt:
        got = d.get("format") if isinstance(d, dict) else d
        raise PolicyLoadError(f"{where}: metadata format {got!r}: expected {fmt!r}")
    if d.get("version") != version:
        raise PolicyLoadError(f"{where}: policy format version {d.get('version')!r}: expected {version}")
    return d


def read_policy_file(path: Path, sha256: str, where: str) -> tuple[bytes, str]:
    """The bytes of the policy file `path` and their sha256, which must be `sha256` (hex): a file of
    another suffix than SUFFIXES (never a pickle), an unreadable one or another hash is refused."""
    want = sha256.strip().lower()
    if len(want) != 64 or any(ch not in "0123456789abcdef" for ch in want):
        raise PolicyHashError(f"{where}: sha256 {sha256!r} is not 64 hex digits")
    if path.suffix not in SUFFIXES:
        raise PolicyLoadError(f"{where}: suffix {path.suffix!r}: expected one of {SUFFIXES} (never a pickle)")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise PolicyLoadError(f"{where}: no such file") from None
    except OSError as exc:
        raise PolicyLoadError(f"{where}: cannot read: {exc}") from None
    got = file_sha256(data)
    if got != want:
        raise PolicyHashError(f"{where}: sha256 {got} does not match the configured {want}")
    return data, got


def metadata_entry(meta: dict[str, str], key: str, where: str, container: str, hint: str = "") -> str:
    """The file metadata's `key` (`container` names where it was looked for: "metadata" of a safetensors
    file, "ONNX metadata"), or a PolicyLoadError listing the keys there are, with `hint` after them."""
    if key not in meta:
        raise PolicyLoadError(f"{where}: {container} has no {key!r} key (keys: {sorted(meta)}){hint}")
    return meta[key]


def check_onnx_io(session: Any, where: str, input_dim: int, state_size: int) -> None:
    """Refuse an ONNX policy whose inputs and outputs are not x [1, input_dim], state [1, state_size] ->
    action [1, ACT_DIM], state_out [1, state_size], choice [1]."""
    want_in = {"x": [1, input_dim], "state": [1, state_size]}
    want_out = {"action": [1, ACT_DIM], "state_out": [1, state_size], "choice": [1]}
    got_in = {i.name: list(i.shape) for i in session.get_inputs()}
    got_out = {o.name: list(o.shape) for o in session.get_outputs()}
    if got_in != want_in or got_out != want_out:
        raise PolicyLoadError(
            f"{where}: ONNX inputs {got_in} and outputs {got_out}: expected {want_in} and {want_out}"
        )


class _Backend(Protocol):
    def step(self, x: F32, state: F32) -> tuple[F32, F32, int]: ...


def _sigmoid(z: F32) -> F32:
    return np.asarray(0.5 * (np.tanh(0.5 * z) + 1.0), dtype=np.float32)


class NumpyBackend:
    """The policy's forward step in numpy over safetensors weights (no torch, no onnxruntime)."""

    def __init__(self, spec: PolicySpec, tensors: dict[str, F32]) -> None:
        self.spec = spec
        self.t = tensors

    def _block(self, name: str, x: F32, h: F32, c: F32) -> tuple[F32, F32, F32]:
        t = self.t
        z = t[f"{name}.w_ih"] @ x + t[f"{name}.w_hh"] @ h + t[f"{name}.b"]
        i, f, g, o = np.split(z, 4)
        c2 = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
        h2 = _sigmoid(o) * np.tanh(c2)
        y = h2
        for k in range(len(self.spec.mlp)):
            y = np.maximum(t[f"{name}.fc{k}.w"] @ y + t[f"{name}.fc{k}.b"], 0.0)
        return t[f"{name}.out.w"] @ y + t[f"{name}.out.b"], h2, c2

    def step(self, x: F32, state: F32) -> tuple[F32, F32, int]:
        hid = self.spec.hidden
        new_state = np.empty_like(state)
        outs: dict[str, F32] = {}
        for k, name in enumerate(self.spec.blocks):
            base = 2 * hid * k
            out, h2, c2 = self._block(name, x, state[base : base + hid], state[base + hid : base + 2 * hid])
            outs[name] = out
            new_state[base : base + hid] = h2
            new_state[base + hid : base + 2 * hid] = c2
        if self.spec.kind == "single":
            return np.tanh(outs["actor"]).astype(np.float32), new_state, 0
        choice = self.choose(outs["selector"], x)
        action = outs["evade"] if choice == 0 else outs["approach"]
        return np.tanh(action).astype(np.float32), new_state, choice

    def choose(self, selector_logits: F32, x: F32) -> int:
        """Which block flies this step, 0 evade or 1 approach: the Integrated network's argmax (the bench's
        ablations override this to fly a file with another selector)."""
        return int(np.argmax(selector_logits))


class OnnxBackend:
    """The same step through onnxruntime (CPU provider, one thread: a control tick is tiny)."""

    def __init__(self, session: Any) -> None:
        self.session = session

    def step(self, x: F32, state: F32) -> tuple[F32, F32, int]:
        action, state_out, choice = self.session.run(
            ["action", "state_out", "choice"], {"x": x[None, :], "state": state[None, :]}
        )
        return (
            np.asarray(action[0], dtype=np.float32),
            np.asarray(state_out[0], dtype=np.float32),
            int(choice[0]),
        )


def _safetensors_metadata(data: bytes, where: str) -> dict[str, str]:
    """The `__metadata__` of a safetensors file, read from its header (8-byte length, then JSON)."""
    if len(data) < 8:
        raise PolicyLoadError(f"{where}: {len(data)} bytes is too short for a safetensors file")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise PolicyLoadError(f"{where}: safetensors header of {n} bytes runs past the file's end")
    try:
        header = json.loads(data[8 : 8 + n])
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyLoadError(f"{where}: safetensors header is not JSON: {exc}") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict):
        raise PolicyLoadError(f"{where}: safetensors file has no __metadata__ (not a navigation policy)")
    return {str(k): str(v) for k, v in meta.items()}


def checked_tensors(data: bytes, want: dict[str, tuple[int, ...]], where: str) -> dict[str, F32]:
    """The safetensors file's tensors, exactly the names and shapes of `want`, finite, as float32."""
    from safetensors.numpy import load as st_load

    try:
        raw = st_load(data)
    except Exception as exc:  # safetensors raises its own SafetensorError; any failure means corrupt
        raise PolicyLoadError(f"{where}: corrupt safetensors data: {exc}") from None
    missing, extra = sorted(want.keys() - raw.keys()), sorted(raw.keys() - want.keys())
    if missing or extra:
        raise PolicyLoadError(f"{where}: tensors missing {missing}, unexpected {extra}")
    tensors: dict[str, F32] = {}
    for name, shape in want.items():
        arr = raw[name]
        if arr.shape != shape:
            raise PolicyLoadError(f"{where}: tensor {name} has shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise PolicyLoadError(f"{where}: tensor {name} holds NaN or infinite values")
        tensors[name] = np.ascontiguousarray(arr, dtype=np.float32)
    return tensors


def onnx_session(data: bytes, where: str) -> tuple[Any, dict[str, str]]:
    """A one-thread CPU onnxruntime session of the model and its custom metadata."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(data, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises several unrelated types for a bad model
        raise PolicyLoadError(f"{where}: not a loadable ONNX model: {exc}") from None
    return session, dict(session.get_modelmeta().custom_metadata_map)


def _load_safetensors(data: bytes, where: str) -> tuple[PolicySpec, _Backend]:
    meta = _safetensors_metadata(data, where)
    spec = PolicySpec.from_json(metadata_entry(meta, METADATA_KEY, where, "metadata"), where)
    return spec, NumpyBackend(spec, checked_tensors(data, spec.tensor_shapes(), where))


def _load_onnx(data: bytes, where: str) -> tuple[PolicySpec, _Backend]:
    session, meta = onnx_session(data, where)
    spec = PolicySpec.from_json(metadata_entry(meta, METADATA_KEY, where, "ONNX metadata"), where)
    check_onnx_io(session, where, INPUT_DIM, spec.state_size)
    return spec, OnnxBackend(session)


class RecurrentRuntime:
    """A loaded recurrent policy's state across control ticks: the LSTM state, the previous action (fed
    back with the next observation), the last choice of block and the step count."""

    def __init__(self, state_size: int, backend: _Backend, source: str, sha256: str) -> None:
        self.state_size = state_size
        self.backend = backend
        self.source = source
        self.sha256 = sha256
        self.reset()

    def reset(self) -> None:
        """Zero state and a_{-1} = 0: what every training episode starts from."""
        self.state = np.zeros(self.state_size, dtype=np.float32)
        self.prev_action = np.zeros(ACT_DIM, dtype=np.float32)
        self.last_choice: int | None = None
        self.steps = 0

    def _advance(self, obs: F32) -> F32:
        """One step on a checked observation: the action; a non-finite output raises, changing nothing."""
        x = np.concatenate([obs, self.prev_action]).astype(np.float32)
        action, state, choice = self.backend.step(x, self.state)
        if not (np.all(np.isfinite(action)) and np.all(np.isfinite(state))):
            raise PolicyOutputError(
                f"{self.source}: non-finite output {action.tolist()} at step {self.steps}"
            )
        self.state, self.prev_action, self.last_choice = state, action, choice
        self.steps += 1
        return action

    def probe(self, obs_dim: int, where: str) -> None:
        """One step from a zero observation, then reset: a file that cannot step is refused at load."""
        try:
            self._advance(np.zeros(obs_dim, dtype=np.float32))
        except PolicyOutputError as exc:
            raise PolicyLoadError(f"{where}: probe step failed: {exc}") from None
        except Exception as exc:  # a shape error deep in a backend is still the file's fault
            raise PolicyLoadError(f"{where}: probe step failed: {type(exc).__name__}: {exc}") from None
        self.reset()


class PolicyRuntime(RecurrentRuntime):
    """One loaded policy with its recurrent state and previous action, stepped once per control tick."""

    def __init__(self, spec: PolicySpec, backend: _Backend, source: str, sha256: str) -> None:
        self.spec = spec
        super().__init__(spec.state_size, backend, source, sha256)

    def step_array(self, obs: F32) -> F32:
        """The action array for one observation array; bad input raises and changes nothing."""
        o = checked_array(obs, self.source)
        return self._advance(o)

    def act(self, obs: NavObservation) -> NavAction:
        arr = observation_to_array(obs, self.spec.obs, where=self.source)
        return array_to_action(self.step_array(arr), self.spec.obs, where=self.source)


def load_policy(path: Path | str, sha256: str) -> PolicyRuntime:
    """Load the policy file `path`, which must hash to `sha256` (hex), and probe one step from zeros."""
    path = Path(path)
    where = f"policy file {path}"
    data, got = read_policy_file(path, sha256, where)
    spec, backend = _load_onnx(data, where) if path.suffix == ".onnx" else _load_safetensors(data, where)
    runtime = PolicyRuntime(spec, backend, where, got)
    runtime.probe(OBS_DIM, where)
    log.info("loaded %s (%s, sha256 %s)", where, spec.kind, got)
    return runtime
