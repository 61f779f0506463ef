"""The swarm policy runtime: one collaborative Layered-RSAC file, run per vehicle on its own joint state.

A swarm policy file (ONNX or safetensors, never a pickle) holds the shared actor of the multi-agent
trainer (hil.learn.swarm.layered_rsac). Its metadata key `swarm_policy` is a JSON document:

    format "edge-swarm-policy", version 1, kind "layered" (blocks evade, approach, selector), hidden,
    mlp, encoder {kind "deepsets" or "flat", hidden, out_dim, set_history}, local_dim (rangers, speed,
    SINR history), joint (the JointStateSpec of the joint state it reads), n_agents (the N it was trained
    for), input_dim (local_dim + history * step_dim + act_dim), act_dim, obs (the ObservationSpec of the
    vehicle model: reach and speed scales) and info (algorithm, preset, steps, commit, and target_order:
    how its target slots were filled in training, edge.policy.joint_state.TARGET_ORDERS; a file without
    it was trained before the order was recorded and reads 'nearest').

The observation of one vehicle is [local, flat(joint state)] (edge.policy.joint_state, oldest step
first), as hil.learn.swarm.env builds it; the input of each block is [encoder(observation), a_{t-1}].
Each block's encoder: DeepSets (phi_peer and phi_target: two ReLU layers on each filled slot of the newest
set_history steps without its mask plus the step's age in the history; masked mean and max pooled; rho:
two ReLU layers on [local, every step's step_valid and own block, peer pool, target pool]) with tensors
`{block}.enc.phi_peer.{0,1}.{w,b}`, `{block}.enc.phi_target.{0,1}.{w,b}`, `{block}.enc.rho.{0,1}.{w,b}`,
or flat (`{block}.enc.net.{0,1}.{w,b}`: two ReLU layers on the observation). Then the LSTM and head of
edge.policy.runtime's format (`{block}.w_ih` [4H, out_dim + act_dim], ...), the same choice rule and
the same state layout; an ONNX file has the same inputs `x`, `state` and outputs `action`, `state_out`,
`choice`.

The daemon builds each vehicle's joint-state steps with edge.policy.joint_state.joint_step(...,
target_order=spec.target_order): the file's order, so the target slots read as in training.

`load_swarm_policy` refuses at load, with an error naming the file and the field: a file that is not a
swarm policy (a single-vehicle file included), a bad sha256, bad metadata (an unknown target_order
too), missing or misshapen tensors, non-finite weights, and, when the daemon gives its own layout, a
file for another joint-state layout or local size. At run time a wrongly shaped, non-finite or
malformed observation (a mask that is not 0 or 1, a masked slot holding values) is an ObservationError
that leaves the state as it was, and a non-finite output a PolicyOutputError: the caller's safety layer
holds position and logs why.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from edge.policy.errors import ObservationError, PolicyLoadError
from edge.policy.joint_state import (
    OWN_AT,
    OWN_DIM,
    PEER_DIM,
    TARGET_DIM,
    TARGET_ORDERS,
    JointStateSpec,
)
from edge.policy.observation import ACT_DIM, N_RAYS, ObservationSpec
from edge.policy.runtime import (
    NumpyBackend,
    OnnxBackend,
    PolicySpec,
    RecurrentRuntime,
    _Backend,
    _safetensors_metadata,
    check_onnx_io,
    checked_tensors,
    metadata_document,
    metadata_entry,
    onnx_session,
    read_policy_file,
)

log = logging.getLogger(__name__)

F32 = npt.NDArray[np.float32]

FORMAT: Final = "edge-swarm-policy"
VERSION: Final = 1
METADATA_KEY: Final = "swarm_policy"
BLOCKS: Final = ("evade", "approach", "selector")
ENCODERS: Final = ("deepsets", "flat")


@dataclass(frozen=True, slots=True)
class SwarmPolicySpec:
    """What a swarm policy file declares (module docstring)."""

    hidden: int
    mlp: tuple[int, ...]
    encoder: str
    enc_hidden: int
    enc_out: int
    set_history: int
    local_dim: int
    joint: JointStateSpec
    n_agents: int
    obs: ObservationSpec
    info: dict[str, Any]

    @property
    def obs_dim(self) -> int:
        return self.local_dim + self.joint.history * self.joint.step_dim

    @property
    def input_dim(self) -> int:
        return self.obs_dim + ACT_DIM

    @property
    def state_size(self) -> int:
        return 2 * self.hidden * len(BLOCKS)

    @property
    def target_order(self) -> str:
        """How training filled the target slots (info's target_order; 'nearest' for older files): the
        order to build this policy's joint state in (edge.policy.joint_state.joint_step)."""
        return str(self.info.get("target_order", "nearest"))

    def lstm_spec(self) -> PolicySpec:
        """The LSTM-and-head part as edge.policy.runtime describes it (its NumpyBackend steps it)."""
        return PolicySpec("layered", self.hidden, self.mlp, self.obs, self.info)

    def to_json(self) -> str:
        return json.dumps(
            {
                "format": FORMAT,
                "version": VERSION,
                "kind": "layered",
                "hidden": self.hidden,
                "mlp": list(self.mlp),
                "encoder": {
                    "kind": self.encoder,
                    "hidden": self.enc_hidden,
                    "out_dim": self.enc_out,
                    "set_history": self.set_history,
                },
                "local_dim": self.local_dim,
                "joint": self.joint.to_dict(),
                "n_agents": self.n_agents,
                "input_dim": self.input_dim,
                "act_dim": ACT_DIM,
                "obs": self.obs.to_dict(),
                "info": self.info,
            },
            sort_keys=True,
        )

    @classmethod
    def from_json(cls, text: str, where: str) -> SwarmPolicySpec:
        d = metadata_document(text, where, METADATA_KEY, FORMAT, VERSION)
        if d.get("kind") != "layered":
            raise PolicyLoadError(f"{where}: kind {d.get('kind')!r}: expected 'layered'")

        def positive(key: str, value: Any) -> int:
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise PolicyLoadError(f"{where}: {key} {value!r}: expected a positive integer")
            return value

        hidden = positive("hidden", d.get("hidden"))
        mlp = d.get("mlp")
        if not isinstance(mlp, list) or not all(isinstance(m, int) and m > 0 for m in mlp):
            raise PolicyLoadError(f"{where}: mlp {mlp!r}: expected a list of positive integers")
        enc = d.get("encoder")
        if not isinstance(enc, dict) or enc.get("kind") not in ENCODERS:
            got = enc.get("kind") if isinstance(enc, dict) else enc
            raise PolicyLoadError(f"{where}: encoder {got!r}: expected one of {list(ENCODERS)}")
        try:
            joint = JointStateSpec.from_dict(d.get("joint"), where)
            obs = ObservationSpec.from_dict(d.get("obs"), where)
        except ObservationError as exc:
            raise PolicyLoadError(str(exc)) from None
        local_dim = positive("local_dim", d.get("local_dim"))
        if local_dim < N_RAYS + 1:
            raise PolicyLoadError(
                f"{where}: local_dim {local_dim}: expected >= {N_RAYS + 1} (rangers, speed)"
            )
        set_history = positive("encoder.set_history", enc.get("set_history"))
        if set_history > joint.history:
            raise PolicyLoadError(
                f"{where}: encoder.set_history {set_history}: more than the joint history {joint.history}"
            )
        info = d.get("info", {})
        if isinstance(info, dict) and info.get("target_order", "nearest") not in TARGET_ORDERS:
            raise PolicyLoadError(
                f"{where}: info.target_order {info['target_order']!r}: expected one of {list(TARGET_ORDERS)}"
            )
        spec = cls(
            hidden,
            tuple(mlp),
            str(enc["kind"]),
            positive("encoder.hidden", enc.get("hidden")),
            positive("encoder.out_dim", enc.get("out_dim")),
            set_history,
            local_dim,
            joint,
            positive("n_agents", d.get("n_agents")),
            obs,
            info if isinstance(info, dict) else {},
        )
        for key, want in (("input_dim", spec.input_dim), ("act_dim", ACT_DIM)):
            if d.get(key) != want:
                raise PolicyLoadError(f"{where}: {key} {d.get(key)!r}: its layout makes {want}")
        return spec

    def tensor_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor a safetensors swarm policy of this spec holds, with its shape."""
        shapes: dict[str, tuple[int, ...]] = {}
        eh, w, j = self.enc_hidden, self.enc_out, self.joint
        if self.encoder == "deepsets":
            rho_in = self.local_dim + j.history * (OWN_AT + OWN_DIM) + 4 * eh
            layers = {
                "phi_peer": (PEER_DIM, eh, eh),
                "phi_target": (TARGET_DIM, eh, eh),
                "rho": (rho_in, w, w),
            }
        else:
            layers = {"net": (self.obs_dim, eh, w)}
        lstm = {
            k.removeprefix("evade."): v
            for k, v in self.lstm_spec().tensor_shapes().items()
            if k.startswith("evade.")
        }
        lstm["w_ih"] = (4 * self.hidden, w + ACT_DIM)
        for b in BLOCKS:
            for name, (a, h1, h2) in layers.items():
                shapes[f"{b}.enc.{name}.0.w"], shapes[f"{b}.enc.{name}.0.b"] = (h1, a), (h1,)
                shapes[f"{b}.enc.{name}.1.w"], shapes[f"{b}.enc.{name}.1.b"] = (h2, h1), (h2,)
            for k, v in lstm.items():
                shapes[f"{b}.{k}"] = v
        return shapes


def _relu_layers(t: dict[str, F32], prefix: str, x: F32) -> F32:
    for k in (0, 1):
        x = np.maximum(x @ t[f"{prefix}.{k}.w"].T + t[f"{prefix}.{k}.b"], 0.0)
    return x


def _pool(e: F32, mask: npt.NDArray[np.bool_]) -> F32:
    """Masked mean and max over the elements [E, F] -> [2F]; an empty set gives zeros."""
    if not mask.any():
        return np.zeros(2 * e.shape[-1], np.float32)
    sel = e[mask]
    return np.concatenate([sel.mean(axis=0), sel.max(axis=0)]).astype(np.float32)


class SwarmNumpyBackend:
    """The swarm policy's forward step in numpy over safetensors weights."""

    def __init__(self, spec: SwarmPolicySpec, tensors: dict[str, F32]) -> None:
        self.spec = spec
        self.t = tensors
        self.lstm = NumpyBackend(spec.lstm_spec(), tensors)

    def encode(self, block: str, obs: F32) -> F32:
        """The block's encoding [enc_out] of one observation [obs_dim]."""
        s, j = self.spec, self.spec.joint
        if s.encoder == "flat":
            return _relu_layers(self.t, f"{block}.enc.net", obs)
        local = obs[: s.local_dim]
        joint = obs[s.local_dim :].reshape(j.history, j.step_dim)
        own = joint[:, : OWN_AT + OWN_DIM].reshape(-1)
        h, sh = j.history, s.set_history
        age = np.linspace(1.0, 0.0, h, dtype=np.float32)[h - sh :]
        pools = []
        for name, lo, hi, dim in (
            ("phi_peer", j.peers_at, j.targets_at, PEER_DIM),
            ("phi_target", j.targets_at, j.step_dim, TARGET_DIM),
        ):
            slots = joint[h - sh :, lo:hi].reshape(sh, -1, dim)
            k = slots.shape[1]
            feats = np.concatenate([slots[..., 1:], np.repeat(age[:, None, None], k, axis=1)], axis=-1)
            e = _relu_layers(self.t, f"{block}.enc.{name}", feats.reshape(sh * k, dim))
            pools.append(_pool(e, (slots[..., 0] > 0.5).reshape(-1)))
        return _relu_layers(
            self.t, f"{block}.enc.rho", np.concatenate([local, own, *pools]).astype(np.float32)
        )

    def step(self, x: F32, state: F32) -> tuple[F32, F32, int]:
        obs, prev = x[: self.spec.obs_dim], x[self.spec.obs_dim :]
        hid = self.spec.hidden
        new_state = np.empty_like(state)
        outs: dict[str, F32] = {}
        for k, name in enumerate(BLOCKS):
            base = 2 * hid * k
            xin = np.concatenate([self.encode(name, obs), prev]).astype(np.float32)
            h, c = state[base : base + hid], state[base + hid : base + 2 * hid]
            out, h2, c2 = self.lstm._block(name, xin, h, c)
            outs[name] = out
            new_state[base : base + hid], new_state[base + hid : base + 2 * hid] = h2, c2
        choice = int(np.argmax(outs["selector"]))
        action = outs["evade"] if choice == 0 else outs["approach"]
        return np.tanh(action).astype(np.float32), new_state, choice


NOT_SWARM: Final = ": not a swarm policy"


def _load_safetensors(data: bytes, where: str) -> tuple[SwarmPolicySpec, _Backend]:
    meta = _safetensors_metadata(data, where)
    spec = SwarmPolicySpec.from_json(metadata_entry(meta, METADATA_KEY, where, "metadata", NOT_SWARM), where)
    return spec, SwarmNumpyBackend(spec, checked_tensors(data, spec.tensor_shapes(), where))


def _load_onnx(data: bytes, where: str) -> tuple[SwarmPolicySpec, _Backend]:
    session, meta = onnx_session(data, where)
    entry = metadata_entry(meta, METADATA_KEY, where, "ONNX metadata", NOT_SWARM)
    spec = SwarmPolicySpec.from_json(entry, where)
    check_onnx_io(session, where, spec.input_dim, spec.state_size)
    return spec, OnnxBackend(session)


class SwarmPolicyRuntime(RecurrentRuntime):
    """One vehicle's copy of a swarm policy: its recurrent state and previous action (module docstring)."""

    def __init__(self, spec: SwarmPolicySpec, backend: _Backend, source: str, sha256: str) -> None:
        self.spec = spec
        super().__init__(spec.state_size, backend, source, sha256)

    def check_observation(self, obs: F32) -> F32:
        """The observation as float32 [obs_dim], or an ObservationError naming what is wrong."""
        s, j = self.spec, self.spec.joint
        o = np.asarray(obs, dtype=np.float32)
        if o.shape != (s.obs_dim,):
            raise ObservationError(
                f"{self.source}: observation of shape {o.shape}, expected ({s.obs_dim},) (local {s.local_dim}"
                f" + joint state {j.history} x {j.step_dim}: k_peers {j.k_peers}, k_targets {j.k_targets})"
            )
        if not np.all(np.isfinite(o)):
            bad = [i for i in range(s.obs_dim) if not math.isfinite(float(o[i]))][:10]
            raise ObservationError(f"{self.source}: observation elements {bad} are not finite")
        joint = o[s.local_dim :].reshape(j.history, j.step_dim)
        for what, lo, count, dim in (
            ("peer", j.peers_at, j.k_peers, PEER_DIM),
            ("target", j.targets_at, j.k_targets, TARGET_DIM),
        ):
            slots = joint[:, lo : lo + count * dim].reshape(j.history, count, dim)
            mask = slots[..., 0]
            odd = np.argwhere((mask != 0.0) & (mask != 1.0))
            if len(odd):
                t, i = (int(v) for v in odd[0])
                raise ObservationError(
                    f"{self.source}: joint state step {t} {what} slot {i} mask {float(mask[t, i])!r}: "
                    "expected 0 or 1"
                )
            ghost = np.argwhere((mask == 0.0) & np.any(slots[..., 1:] != 0.0, axis=-1))
            if len(ghost):
                t, i = (int(v) for v in ghost[0])
                raise ObservationError(
                    f"{self.source}: joint state step {t} {what} slot {i} is masked but holds values"
                )
        return o

    def step_array(self, obs: F32) -> F32:
        """The action for one observation [local, flat joint state]; bad input raises, changes nothing."""
        return self._advance(self.check_observation(obs))

    def step_parts(self, local: F32, joint: F32) -> F32:
        """The action from the local block [local_dim] and the joint state [history, step_dim]."""
        s, j = self.spec, self.spec.joint
        lo, jo = np.asarray(local, dtype=np.float32), np.asarray(joint, dtype=np.float32)
        if lo.shape != (s.local_dim,):
            raise ObservationError(
                f"{self.source}: local block of shape {lo.shape}, expected ({s.local_dim},)"
            )
        if jo.shape != (j.history, j.step_dim):
            raise ObservationError(
                f"{self.source}: joint state of shape {jo.shape}, expected ({j.history}, {j.step_dim})"
            )
        return self.step_array(np.concatenate([lo, jo.reshape(-1)]))

    def step_vehicle(
        self,
        ranges_m: Sequence[float] | F32,
        speed_mps: float,
        joint: F32,
        sinr_history: Sequence[float] | F32 = (),
    ) -> F32:
        """The action from what one vehicle's daemon has: its N_RAYS ranger distances (m), its speed
        (m/s), its joint state [history, step_dim] (edge.policy.joint_state.JointStateHistory.array) and,
        for a file trained with a radio history, the last local_dim - N_RAYS - 1 normalised SINR readings
        (hil.learn.nav.link's scale); scaled as the training env scales them (the file's obs spec)."""
        s = self.spec
        r = np.asarray(ranges_m, dtype=np.float64)
        if r.shape != (N_RAYS,):
            raise ObservationError(f"{self.source}: ranges of shape {r.shape}, expected ({N_RAYS},)")
        bad = [i for i in range(N_RAYS) if not math.isfinite(float(r[i]))]
        if bad:
            raise ObservationError(f"{self.source}: ranges {bad} are not finite: {r.tolist()}")
        if not math.isfinite(speed_mps):
            raise ObservationError(f"{self.source}: speed {speed_mps!r} is not finite")
        sinr = np.asarray(sinr_history, dtype=np.float32).reshape(-1)
        if sinr.shape != (s.local_dim - N_RAYS - 1,):
            raise ObservationError(
                f"{self.source}: SINR history of {sinr.shape[0]} readings, the file reads "
                f"{s.local_dim - N_RAYS - 1}"
            )
        local = np.concatenate(
            [
                np.clip(r / s.obs.reach_m, 0.0, 1.0),
                [min(max(speed_mps / s.obs.max_speed_mps, 0.0), 1.0)],
                sinr,
            ]
        ).astype(np.float32)
        return self.step_parts(local, joint)


def load_swarm_policy(
    path: Path | str,
    sha256: str,
    joint: JointStateSpec | None = None,
    local_dim: int | None = None,
) -> SwarmPolicyRuntime:
    """Load the swarm policy file `path`, which must hash to `sha256`; with the daemon's own `joint`
    layout and `local_dim`, refuse a file made for others (module docstring). One probe step from zeros."""
    path = Path(path)
    where = f"swarm policy file {path}"
    data, got = read_policy_file(path, sha256, where)
    spec, backend = _load_onnx(data, where) if path.suffix == ".onnx" else _load_safetensors(data, where)
    if joint is not None and joint != spec.joint:
        diff = [k for k, v in joint.to_dict().items() if spec.joint.to_dict()[k] != v]
        field = diff[0]
        raise PolicyLoadError(
            f"{where}: joint.{field} {spec.joint.to_dict()[field]!r} (trained for N = {spec.n_agents}), "
            f"the vehicle's joint state has {joint.to_dict()[field]!r}"
        )
    if local_dim is not None and local_dim != spec.local_dim:
        raise PolicyLoadError(
            f"{where}: local_dim {spec.local_dim}, the vehicle's observation has {local_dim}"
        )
    runtime = SwarmPolicyRuntime(spec, backend, where, got)
    runtime.probe(spec.obs_dim, where)
    log.info("loaded %s (N = %d, sha256 %s)", where, spec.n_agents, got)
    return runtime
