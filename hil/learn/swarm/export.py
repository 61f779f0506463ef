"""The multi-agent Layered-RSAC actor to swarm policy files: safetensors and a hand-built ONNX graph.

The layout is edge.policy.swarm_runtime's (its module docstring): each block's encoder, then the LSTM and
head of the single-vehicle format (hil.learn.nav.export writes those parts, the same code). The ONNX
graph computes the encoder node by node (Slice, Reshape, Concat, MatMul, Relu, Greater, Where,
ReduceSum, ReduceMax), so it is the same computation as the numpy runtime; its slot counts are the
file's joint-state layout (the N it was trained for). Opset 17 / IR 8.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper
from safetensors.numpy import save as st_save
from torch import nn

from edge.policy.joint_state import OWN_AT, OWN_DIM, PEER_DIM, TARGET_DIM
from edge.policy.observation import ACT_DIM
from edge.policy.swarm_runtime import BLOCKS, METADATA_KEY, SwarmPolicySpec
from hil.learn.nav.export import F32, _block_graph, _Graph, block_tensors, policy_model
from hil.learn.nav.networks import RecurrentBody
from hil.learn.swarm.encoder import DeepSetsEncoder, FlatEncoder


def _linears(seq: nn.Module, prefix: str) -> dict[str, F32]:
    lins = [m for m in seq.modules() if isinstance(m, nn.Linear)]
    out: dict[str, F32] = {}
    for k, lin in enumerate(lins):
        out[f"{prefix}.{k}.w"] = lin.weight.detach().numpy().astype(np.float32).copy()
        out[f"{prefix}.{k}.b"] = lin.bias.detach().numpy().astype(np.float32).copy()
    return out


def encoder_tensors(name: str, enc: nn.Module) -> dict[str, F32]:
    if isinstance(enc, DeepSetsEncoder):
        return {
            **_linears(enc.phi_peer, f"{name}.enc.phi_peer"),
            **_linears(enc.phi_target, f"{name}.enc.phi_target"),
            **_linears(enc.rho, f"{name}.enc.rho"),
        }
    if isinstance(enc, FlatEncoder):
        return _linears(enc.net, f"{name}.enc.net")
    raise TypeError(f"block {name}: encoder {type(enc).__name__} has no swarm policy form")


def swarm_tensors(evade: RecurrentBody, approach: RecurrentBody, selector: RecurrentBody) -> dict[str, F32]:
    """Every tensor of a swarm policy file from the three trained networks."""
    out: dict[str, F32] = {}
    for name, body, rows in (
        ("evade", evade, ACT_DIM),
        ("approach", approach, ACT_DIM),
        ("selector", selector, 2),
    ):
        if body.encoder is None:
            raise TypeError(f"block {name}: no encoder (a single-vehicle network)")
        out.update(encoder_tensors(name, body.encoder))
        out.update(block_tensors(name, body, rows))
    return out


def _first_width(seq: nn.Module) -> int:
    return next(m.out_features for m in seq.modules() if isinstance(m, nn.Linear))


def spec_of(body: RecurrentBody, n_agents: int, obs: Any, info: dict[str, Any]) -> SwarmPolicySpec:
    """The file's spec from a trained network (its encoder's layout) and the N it was trained for."""
    enc = body.encoder
    if isinstance(enc, DeepSetsEncoder):
        kind, hid, sh = "deepsets", _first_width(enc.phi_peer), enc.set_history
    elif isinstance(enc, FlatEncoder):
        kind, hid, sh = "flat", _first_width(enc.net), 1
    else:
        raise TypeError(f"encoder {type(enc).__name__} has no swarm policy form")
    layout = enc.layout
    return SwarmPolicySpec(
        hidden=body.hidden,
        mlp=tuple(body.head_sizes),
        encoder=kind,
        enc_hidden=hid,
        enc_out=int(getattr(enc, "out_dim")),  # noqa: B009
        set_history=int(sh),
        local_dim=layout.local_dim,
        joint=layout.spec,
        n_agents=n_agents,
        obs=obs,
        info=info,
    )


def _relu2(g: _Graph, t: dict[str, F32], prefix: str, x: str) -> str:
    for k in (0, 1):
        mm = g.one("MatMul", [x, g.const(f"{prefix}{k}w", t[f"{prefix}.{k}.w"].T.copy())], "mm")
        x = g.one("Relu", [g.one("Add", [mm, g.const("b", t[f"{prefix}.{k}.b"])], "add")], "relu")
    return x


def _slice(g: _Graph, x: str, lo: int, hi: int, axis: int) -> str:
    i64 = np.int64
    return g.one(
        "Slice",
        [
            x,
            g.const("lo", np.array([lo], i64)),
            g.const("hi", np.array([hi], i64)),
            g.const("ax", np.array([axis], i64)),
        ],
        "slice",
    )


def _reshape(g: _Graph, x: str, shape: list[int]) -> str:
    return g.one("Reshape", [x, g.const("shape", np.array(shape, np.int64))], "reshape")


def _encoder_graph(g: _Graph, spec: SwarmPolicySpec, t: dict[str, F32], name: str, obs: str) -> str:
    """The block's encoding [1, enc_out] of the observation value `obs` [1, obs_dim]."""
    if spec.encoder == "flat":
        return _relu2(g, t, f"{name}.enc.net", obs)
    j, h, sh = spec.joint, spec.joint.history, spec.set_history
    local = _slice(g, obs, 0, spec.local_dim, 1)
    joint = _reshape(g, _slice(g, obs, spec.local_dim, spec.obs_dim, 1), [1, h, j.step_dim])
    own = _reshape(g, _slice(g, joint, 0, OWN_AT + OWN_DIM, 2), [1, h * (OWN_AT + OWN_DIM)])
    age = np.linspace(1.0, 0.0, h, dtype=np.float32)[h - sh :]
    pools = []
    for part, lo, count, dim in (
        ("phi_peer", j.peers_at, j.k_peers, PEER_DIM),
        ("phi_target", j.targets_at, j.k_targets, TARGET_DIM),
    ):
        if count == 0:
            pools.append(g.const("empty", np.zeros((1, 2 * spec.enc_hidden), np.float32)))
            continue
        recent = _slice(g, joint, h - sh, h, 1)
        slots = _reshape(g, _slice(g, recent, lo, lo + count * dim, 2), [1, sh, count, dim])
        ages = g.const("age", np.repeat(age[None, :, None, None], count, axis=2))
        feats = g.one("Concat", [_slice(g, slots, 1, dim, 3), ages], "feats", axis=3)
        e = _reshape(g, _relu2(g, t, f"{name}.enc.{part}", feats), [1, sh * count, spec.enc_hidden])
        maskb = g.one(
            "Greater",
            [
                _reshape(g, _slice(g, slots, 0, 1, 3), [1, sh * count, 1]),
                g.const("half", np.array(0.5, np.float32)),
            ],
            "mask",
        )
        m = g.one("Cast", [maskb], "maskf", to=TensorProto.FLOAT)
        axes = g.const("axes", np.array([1], np.int64))
        total = g.one("ReduceSum", [g.one("Mul", [e, m], "em"), axes], "sum", keepdims=0)
        count_m = g.one("ReduceSum", [m, axes], "count", keepdims=0)
        mean = g.one(
            "Div", [total, g.one("Max", [count_m, g.const("one", np.array(1.0, np.float32))], "cnt")], "mean"
        )
        low = g.const("low", np.array(np.finfo(np.float32).min, np.float32))
        masked = g.one("Where", [maskb, e, low], "masked")
        mx = g.one("ReduceMax", [masked], "max", axes=[1], keepdims=0)
        has = g.one("Greater", [count_m, g.const("zero", np.array(0.0, np.float32))], "has")
        mx = g.one("Where", [has, mx, g.const("zeros", np.zeros((1, spec.enc_hidden), np.float32))], "max0")
        pools.append(g.one("Concat", [mean, mx], "pool", axis=1))
    rho_in = g.one("Concat", [local, own, *pools], "rho_in", axis=1)
    return _relu2(g, t, f"{name}.enc.rho", rho_in)


def onnx_model(spec: SwarmPolicySpec, tensors: dict[str, F32]) -> onnx.ModelProto:
    g = _Graph()
    lstm_spec = spec.lstm_spec()
    obs = _slice(g, "x", 0, spec.obs_dim, 1)
    prev = _slice(g, "x", spec.obs_dim, spec.input_dim, 1)
    outs: dict[str, str] = {}
    states: list[str] = []
    for k, name in enumerate(BLOCKS):
        xin = g.one("Concat", [_encoder_graph(g, spec, tensors, name, obs), prev], f"{name}_in", axis=1)
        out, h1, c1 = _block_graph(g, lstm_spec, tensors, name, k, xin)
        outs[name] = out
        states += [h1, c1]
    g.nodes.append(helper.make_node("Concat", states, ["state_out"], axis=1))
    g.nodes.append(helper.make_node("ArgMax", [outs["selector"]], ["choice"], axis=1, keepdims=0))
    is_evade = g.one("Equal", ["choice", g.const("zero", np.array([0], np.int64))], "is_evade")
    cond = g.one("Unsqueeze", [is_evade, g.const("axis1", np.array([1], np.int64))], "cond")
    ae = g.one("Tanh", [outs["evade"]], "a_evade")
    aa = g.one("Tanh", [outs["approach"]], "a_approach")
    g.nodes.append(helper.make_node("Where", [cond, ae, aa], ["action"]))
    return policy_model(
        g,
        "swarm_policy_layered",
        spec.input_dim,
        spec.state_size,
        "hil.learn.swarm",
        {METADATA_KEY: spec.to_json()},
    )


def export_swarm_policy(
    out_dir: Path, stem: str, spec: SwarmPolicySpec, tensors: dict[str, F32]
) -> dict[str, str]:
    """Write `stem.onnx` and `stem.safetensors`; returns {file name: sha256}."""
    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_bytes = onnx_model(spec, tensors).SerializeToString()
    st_bytes = st_save(tensors, metadata={METADATA_KEY: spec.to_json()})
    (out_dir / f"{stem}.onnx").write_bytes(onnx_bytes)
    (out_dir / f"{stem}.safetensors").write_bytes(st_bytes)
    return {
        f"{stem}.onnx": hashlib.sha256(onnx_bytes).hexdigest(),
        f"{stem}.safetensors": hashlib.sha256(st_bytes).hexdigest(),
    }
