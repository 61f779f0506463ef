"""Trained torch policies to the edge's policy files: safetensors and a hand-built ONNX graph, with sha256.

The layout is edge.policy.runtime's (its module docstring). The ONNX graph is written node by node with
onnx.helper (MatMul, Add, Split, Sigmoid, Tanh, Relu, ArgMax, Where) rather than traced, so it is the
same computation as the numpy runtime and needs neither the deprecated TorchScript exporter nor
onnxscript. Opset 17 / IR 8: onnxruntime 1.20 and later load it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
from onnx import TensorProto, helper, numpy_helper
from safetensors.numpy import save as st_save
from torch import nn

from edge.policy.observation import ACT_DIM, INPUT_DIM, ObservationSpec
from edge.policy.runtime import METADATA_KEY, PolicySpec
from hil.learn.nav.networks import Actor, RecurrentBody, Selector

F32 = npt.NDArray[np.float32]
OPSET = 17
IR_VERSION = 8


def block_tensors(name: str, body: RecurrentBody, out_rows: int) -> dict[str, F32]:
    """One block's tensors: LSTM weights (biases summed), head layers, the first out_rows outputs."""
    lstm = dict(body.lstm.named_parameters())
    t: dict[str, F32] = {
        f"{name}.w_ih": lstm["weight_ih_l0"].detach().numpy().astype(np.float32),
        f"{name}.w_hh": lstm["weight_hh_l0"].detach().numpy().astype(np.float32),
        f"{name}.b": (lstm["bias_ih_l0"] + lstm["bias_hh_l0"]).detach().numpy().astype(np.float32),
    }
    linears = [m for m in body.head if isinstance(m, nn.Linear)]
    for k, lin in enumerate(linears[:-1]):
        t[f"{name}.fc{k}.w"] = lin.weight.detach().numpy().astype(np.float32)
        t[f"{name}.fc{k}.b"] = lin.bias.detach().numpy().astype(np.float32)
    out = linears[-1]
    t[f"{name}.out.w"] = out.weight.detach().numpy()[:out_rows].astype(np.float32)
    t[f"{name}.out.b"] = out.bias.detach().numpy()[:out_rows].astype(np.float32)
    return {k: np.ascontiguousarray(v) for k, v in t.items()}


def layered_tensors(evade: Actor, approach: Actor, selector: Selector) -> dict[str, F32]:
    return {
        **block_tensors("evade", evade, ACT_DIM),
        **block_tensors("approach", approach, ACT_DIM),
        **block_tensors("selector", selector, 2),
    }


def single_tensors(actor: Actor) -> dict[str, F32]:
    return block_tensors("actor", actor, ACT_DIM)


def write_safetensors(path: Path, spec: PolicySpec, tensors: dict[str, F32]) -> str:
    data = st_save(tensors, metadata={METADATA_KEY: spec.to_json()})
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


class _Graph:
    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._n = 0

    def name(self, stem: str) -> str:
        self._n += 1
        return f"{stem}_{self._n}"

    def const(self, stem: str, value: npt.NDArray[Any]) -> str:
        n = self.name(stem)
        self.inits.append(numpy_helper.from_array(value, n))
        return n

    def op(self, op: str, inputs: list[str], stem: str, n_out: int = 1, **attrs: Any) -> list[str]:
        outs = [self.name(stem) for _ in range(n_out)]
        self.nodes.append(helper.make_node(op, inputs, outs, **attrs))
        return outs

    def one(self, op: str, inputs: list[str], stem: str, **attrs: Any) -> str:
        return self.op(op, inputs, stem, **attrs)[0]


def _block_graph(
    g: _Graph, spec: PolicySpec, t: dict[str, F32], name: str, k: int, x: str = "x"
) -> tuple[str, str, str]:
    """Nodes of one block reading the value `x`; returns (output, h', c') value names."""
    h = spec.hidden
    base = 2 * h * k
    i64 = np.int64

    def sl(lo: int, hi: int) -> str:
        return g.one(
            "Slice",
            [
                "state",
                g.const("lo", np.array([lo], i64)),
                g.const("hi", np.array([hi], i64)),
                g.const("ax", np.array([1], i64)),
            ],
            f"{name}_slice",
        )

    h0, c0 = sl(base, base + h), sl(base + h, base + 2 * h)
    zx = g.one("MatMul", [x, g.const(f"{name}_wih", t[f"{name}.w_ih"].T.copy())], f"{name}_zx")
    zh = g.one("MatMul", [h0, g.const(f"{name}_whh", t[f"{name}.w_hh"].T.copy())], f"{name}_zh")
    z = g.one(
        "Add", [g.one("Add", [zx, zh], f"{name}_z"), g.const(f"{name}_b", t[f"{name}.b"])], f"{name}_zb"
    )
    gi, gf, gg, go = g.op(
        "Split", [z, g.const("split", np.array([h, h, h, h], i64))], f"{name}_gate", n_out=4, axis=1
    )
    i_, f_, o_ = (g.one("Sigmoid", [v], f"{name}_sig") for v in (gi, gf, go))
    g_ = g.one("Tanh", [gg], f"{name}_tanh")
    c1 = g.one(
        "Add", [g.one("Mul", [f_, c0], f"{name}_fc"), g.one("Mul", [i_, g_], f"{name}_ig")], f"{name}_c"
    )
    h1 = g.one("Mul", [o_, g.one("Tanh", [c1], f"{name}_tc")], f"{name}_h")
    y = h1
    for j in range(len(spec.mlp)):
        w = g.const(f"{name}_fc{j}w", t[f"{name}.fc{j}.w"].T.copy())
        y = g.one(
            "Relu",
            [g.one("Add", [g.one("MatMul", [y, w], "mm"), g.const("b", t[f"{name}.fc{j}.b"])], "add")],
            "relu",
        )
    out = g.one("MatMul", [y, g.const(f"{name}_outw", t[f"{name}.out.w"].T.copy())], f"{name}_out")
    out = g.one("Add", [out, g.const(f"{name}_outb", t[f"{name}.out.b"])], f"{name}_outb")
    return out, h1, c1


def onnx_model(spec: PolicySpec, tensors: dict[str, F32]) -> onnx.ModelProto:
    g = _Graph()
    outs: dict[str, str] = {}
    states: list[str] = []
    for k, name in enumerate(spec.blocks):
        out, h1, c1 = _block_graph(g, spec, tensors, name, k)
        outs[name] = out
        states += [h1, c1]
    g.nodes.append(helper.make_node("Concat", states, ["state_out"], axis=1))
    if spec.kind == "single":
        g.nodes.append(helper.make_node("Tanh", [outs["actor"]], ["action"]))
        g.nodes.append(
            helper.make_node(
                "Constant", [], ["choice"], value=numpy_helper.from_array(np.array([0], np.int64))
            )
        )
    else:
        g.nodes.append(helper.make_node("ArgMax", [outs["selector"]], ["choice"], axis=1, keepdims=0))
        is_evade = g.one("Equal", ["choice", g.const("zero", np.array([0], np.int64))], "is_evade")
        cond = g.one("Unsqueeze", [is_evade, g.const("axis1", np.array([1], np.int64))], "cond")
        ae = g.one("Tanh", [outs["evade"]], "a_evade")
        aa = g.one("Tanh", [outs["approach"]], "a_approach")
        g.nodes.append(helper.make_node("Where", [cond, ae, aa], ["action"]))
    return policy_model(
        g,
        f"nav_policy_{spec.kind}",
        INPUT_DIM,
        spec.state_size,
        "hil.learn.nav",
        {METADATA_KEY: spec.to_json()},
    )


def policy_model(
    g: _Graph, name: str, input_dim: int, state_size: int, producer: str, metadata: dict[str, str]
) -> onnx.ModelProto:
    """The runtimes' one ONNX signature round a built graph: (x, state) -> (action, state_out, choice),
    the metadata as model properties, checked."""
    graph = helper.make_graph(
        g.nodes,
        name,
        [
            helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, input_dim]),
            helper.make_tensor_value_info("state", TensorProto.FLOAT, [1, state_size]),
        ],
        [
            helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, ACT_DIM]),
            helper.make_tensor_value_info("state_out", TensorProto.FLOAT, [1, state_size]),
            helper.make_tensor_value_info("choice", TensorProto.INT64, [1]),
        ],
        initializer=g.inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name=producer)
    model.ir_version = IR_VERSION
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    return model


def write_onnx(path: Path, spec: PolicySpec, tensors: dict[str, F32]) -> str:
    data = onnx_model(spec, tensors).SerializeToString()
    path.write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def export_policy(
    out_dir: Path,
    stem: str,
    kind: str,
    tensors: dict[str, F32],
    hidden: int,
    mlp: tuple[int, ...],
    obs: ObservationSpec,
    info: dict[str, Any],
) -> dict[str, str]:
    """Write `stem.onnx` and `stem.safetensors`; returns {file name: sha256}."""
    spec = PolicySpec(kind, hidden, mlp, obs, info)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {
        f"{stem}.onnx": write_onnx(out_dir / f"{stem}.onnx", spec, tensors),
        f"{stem}.safetensors": write_safetensors(out_dir / f"{stem}.safetensors", spec, tensors),
    }
