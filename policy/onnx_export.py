"""The actor as an ONNX model for companion boards, and the onnxruntime policy runner.

``uav-companion export --policy NAME|PATH --format onnx -o actor.onnx`` writes the actor
of a shipped/exported policy (``.npz``) or a training checkpoint (``.pt``) as one ONNX
graph, built node by node from the numpy actor's weights (no torch needed):

* inputs ``obs`` (N, obs_dim) raw observations (the normalisation ``(obs - obs_offset) /
  obs_scale`` of the policy file is inside the graph), ``prev_action`` (N, act_dim) the
  previous action (0 at the start of a mission), ``h`` and ``c`` (N, rnn) the LSTM state
  (zeros at the start);
* outputs ``action`` (N, act_dim) in [-1, 1], ``h_out`` and ``c_out`` (N, rnn): the state
  to feed back at the next step. A feed-forward (DDPG) actor has only ``obs`` -> ``action``.

The graph uses ONNX opset :data:`OPSET` (17: MatMul, Add, Relu, Concat, Split, Sigmoid,
Tanh, Mul, Sub, Div), IR version 8, so onnxruntime >= 1.12 runs it (Raspberry Pi, Jetson);
``float32`` by default (``--dtype float64`` for bit-level comparisons). The model's
metadata holds ``format`` (:data:`ONNX_FORMAT`), ``net_config`` and ``meta`` (JSON, as in
the ``.npz`` policy file), so a mission with ``policy: actor.onnx`` rebuilds the trained
environment config exactly as with the ``.npz``.

:class:`OnnxPolicyRunner` has the :class:`policy.checkpoint.PolicyRunner` interface
(``reset()``, ``act(obs) -> float``, ``obs_dim``, ``meta``) and carries the state itself.
onnx and onnxruntime are the optional extra ``[onnx]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from fdm.errors import UsageError
from policy.numpy_actor import NetConfig

#: ONNX operator set the graph is written for.
OPSET = 17
#: ONNX IR version written (the one of opset 17: onnxruntime >= 1.12 reads it).
IR_VERSION = 8
#: ``format`` metadata value of an exported actor.
ONNX_FORMAT = "uav-companion/onnx-actor"
_INSTALL = "pip install 'uav-companion[onnx]'"


def _need(module: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise UsageError(f"ONNX support needs {module}: {_INSTALL}") from None


class _GraphBuilder:
    """The nodes and initialisers of an ONNX graph under construction, in one dtype."""

    def __init__(self, dtype: str) -> None:
        from onnx import TensorProto

        self.np_t = np.float32 if dtype == "float32" else np.float64
        self.elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
        self.inits: list[Any] = []
        self.nodes: list[Any] = []

    def const(self, name: str, value: np.ndarray) -> str:
        """An initialiser in the graph's dtype; its name."""
        from onnx import numpy_helper

        self.inits.append(
            numpy_helper.from_array(np.ascontiguousarray(value, dtype=self.np_t), name)
        )
        return name

    def op(self, kind: str, inputs: list[str], output: str, **attrs: Any) -> str:
        """A node with one output named ``output`` (also the node's name)."""
        from onnx import helper

        self.nodes.append(helper.make_node(kind, inputs, [output], name=output, **attrs))
        return output

    def dense(self, x: str, w: np.ndarray, b: np.ndarray, name: str) -> str:
        """``x @ w.T + b``."""
        y = self.op("MatMul", [x, self.const(f"{name}.weight_t", w.T)], f"{name}.matmul")
        return self.op("Add", [y, self.const(f"{name}.bias", b)], f"{name}.out")

    def tensor(self, name: str, width: int) -> Any:
        """A graph input or output of shape (N, ``width``)."""
        from onnx import helper

        return helper.make_tensor_value_info(name, self.elem, ["N", width])


def _lstm_cell(g: _GraphBuilder, z: str, actor: Any, net: NetConfig) -> str:
    """One LSTM step from ``z`` and the inputs ``h``, ``c``: outputs ``h_out``, ``c_out``."""
    from onnx import helper, numpy_helper

    ih = g.op("MatMul", [z, g.const("cell.weight_ih_t", actor.w_ih.T)], "cell.ih")
    hh = g.op("MatMul", ["h", g.const("cell.weight_hh_t", actor.w_hh.T)], "cell.hh")
    summed = g.op("Add", [ih, hh], "cell.sum")
    gates = g.op("Add", [summed, g.const("cell.bias", actor.b_cell)], "g")
    g.inits.append(numpy_helper.from_array(np.full(4, net.rnn, np.int64), "cell.split"))
    names = ["gate.i", "gate.f", "gate.g", "gate.o"]
    g.nodes.append(helper.make_node("Split", [gates, "cell.split"], names, axis=-1))
    si = g.op("Sigmoid", ["gate.i"], "gate.i.sigmoid")
    sf = g.op("Sigmoid", ["gate.f"], "gate.f.sigmoid")
    tg = g.op("Tanh", ["gate.g"], "gate.g.tanh")
    so = g.op("Sigmoid", ["gate.o"], "gate.o.sigmoid")
    keep = g.op("Mul", [sf, "c"], "cell.keep")
    write = g.op("Mul", [si, tg], "cell.write")
    g.op("Add", [keep, write], "c_out")
    return g.op("Mul", [so, g.op("Tanh", ["c_out"], "c_out.tanh")], "h_out")


def build_model(runner: Any, dtype: str = "float32") -> Any:
    """The ``onnx.ModelProto`` of a :class:`policy.checkpoint.PolicyRunner`'s actor."""
    onnx = _need("onnx")
    from onnx import helper

    if dtype not in ("float32", "float64"):
        raise UsageError(f"--dtype: must be float32 or float64, got {dtype!r}")
    net: NetConfig = runner.net
    actor = runner._actor
    g = _GraphBuilder(dtype)
    x = g.op("Sub", ["obs", g.const("obs_offset", runner.obs_offset)], "obs.centred")
    x = g.op("Div", [x, g.const("obs_scale", runner.obs_scale)], "obs.normalised")
    inputs = [g.tensor("obs", net.obs_dim)]
    outputs = [g.tensor("action", net.act_dim)]
    if net.recurrent:
        inputs += [g.tensor("prev_action", net.act_dim), g.tensor("h", net.rnn)]
        inputs += [g.tensor("c", net.rnn)]
        x = g.op("Concat", [x, "prev_action"], "fc1.in", axis=-1)
    z = g.op("Relu", [g.dense(x, actor.w1, actor.b1, "fc1")], "fc1.relu")
    z = g.op("Relu", [g.dense(z, actor.w2, actor.b2, "fc2")], "fc2.relu")
    if net.recurrent:
        z = _lstm_cell(g, z, actor, net)
        outputs += [g.tensor("h_out", net.rnn), g.tensor("c_out", net.rnn)]
    else:
        z = g.op("Relu", [g.dense(z, actor.w3, actor.b3, "fc3")], "fc3.relu")
    g.op("Tanh", [g.dense(z, actor.wo, actor.bo, "out")], "action")
    graph = helper.make_graph(g.nodes, "uav_companion_actor", inputs, outputs, g.inits)
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="uav-companion",
        ir_version=IR_VERSION,
    )
    helper.set_model_props(
        model,
        {
            "format": ONNX_FORMAT,
            "net_config": json.dumps(net.to_dict()),
            "meta": json.dumps(getattr(runner, "meta", {}) or {}),
            "dtype": dtype,
        },
    )
    onnx.checker.check_model(model)
    return model


def export_onnx(runner: Any, path: str | Path, dtype: str = "float32") -> Path:
    """Write the actor of ``runner`` as an ONNX file (atomically); returns the path."""
    from fdm.atomic import atomic_write

    model = build_model(runner, dtype)
    data = model.SerializeToString()
    p = Path(path)
    atomic_write(p, lambda fh: fh.write(data))
    return p


class OnnxPolicyRunner:
    """An exported ONNX actor flying one vehicle under onnxruntime.

    Same interface as :class:`policy.checkpoint.PolicyRunner`: :meth:`reset` per mission,
    :meth:`act` per decision (the LSTM state and previous action are carried here and fed
    back as graph inputs).
    """

    def __init__(self, path: str | Path) -> None:
        """Load ``path`` into a one-thread CPU session; UsageError if it is not an actor."""
        ort = _need("onnxruntime")
        self.path = Path(path)
        if not self.path.is_file():
            raise UsageError(f"policy file {self.path} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
            props = self._session.get_modelmeta().custom_metadata_map
            if props.get("format") != ONNX_FORMAT:
                raise ValueError("no uav-companion actor metadata")
            self.net = NetConfig.from_dict(json.loads(props["net_config"]))
            self.meta: dict[str, Any] = json.loads(props.get("meta", "{}"))
        except UsageError:
            raise
        except Exception as exc:  # noqa: BLE001 - protobuf/graph/json errors: "not an actor"
            reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ""
            raise UsageError(
                f"policy file {self.path} is corrupt or not an exported uav-companion ONNX "
                f"actor ({type(exc).__name__}{': ' + reason if reason else ''})"
            ) from None
        self._dtype = np.float32 if props.get("dtype", "float32") == "float32" else np.float64
        from policy.checkpoint import stored_contract

        #: the observation contract of the exported actor (see ``fdm.observation``)
        self.contract = stored_contract(self.meta, str(self.path))
        self.reset()

    @property
    def obs_dim(self) -> int:
        """Observation size the policy expects."""
        return self.net.obs_dim

    def reset(self) -> None:
        """Forget the history: zero LSTM state and a_{-1} = 0 (start of a mission)."""
        self._h = np.zeros((1, self.net.rnn), self._dtype)
        self._c = np.zeros((1, self.net.rnn), self._dtype)
        self._prev = np.zeros((1, self.net.act_dim), self._dtype)

    def act(self, obs: np.ndarray) -> float:
        """Steering action for observation ``obs`` (obs_dim,); updates the carried state."""
        x = np.asarray(obs, self._dtype).reshape(1, -1)
        if x.shape[1] != self.net.obs_dim:
            raise UsageError(
                f"observation has {x.shape[1]} values, the policy expects {self.net.obs_dim}"
            )
        if not self.net.recurrent:
            (a,) = self._session.run(["action"], {"obs": x})
            return float(a[0, 0])
        feeds = {"obs": x, "prev_action": self._prev, "h": self._h, "c": self._c}
        a, self._h, self._c = self._session.run(["action", "h_out", "c_out"], feeds)
        self._prev = a
        return float(a[0, 0])


def load_onnx_policy(path: str | Path) -> OnnxPolicyRunner:
    """An :class:`OnnxPolicyRunner` for an exported ``.onnx`` actor."""
    return OnnxPolicyRunner(path)


# -- uav-companion export ------------------------------------------------------------------


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``uav-companion export``."""
    p = sub.add_parser(
        "export",
        help="export a policy's actor for a companion board (ONNX)",
        description="Write the actor (LSTM state as explicit inputs/outputs, observation "
        f"normalisation inside the graph, ONNX opset {OPSET}) for onnxruntime. Needs "
        f"{_INSTALL}.",
    )
    p.add_argument("--policy", required=True, metavar="NAME|PATH", help="shipped name, .npz or .pt")
    p.add_argument("--format", default="onnx", help="output format (onnx)")
    p.add_argument("--dtype", default="float32", help="float32 (default) or float64")
    p.add_argument("-o", "--output", required=True, help="the .onnx file to write")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from policy.checkpoint import load_policy

    if args.format != "onnx":
        raise UsageError(f"--format: unknown format {args.format!r} (allowed: onnx)")
    out = Path(args.output)
    if not out.parent.is_dir():
        raise UsageError(f"-o: directory {out.parent} does not exist")
    if out.suffix.lower() != ".onnx":
        raise UsageError(f"-o: the file must end in .onnx, got {out.name!r}")
    runner = load_policy(args.policy)
    export_onnx(runner, out, args.dtype)
    n = runner.net
    kind = f"LSTM {n.rnn}" if n.recurrent else f"FC {n.rnn}"
    print(
        f"exported {args.policy}: obs {n.obs_dim} -> fc {n.fc1}, {n.fc2} -> {kind} -> "
        f"action {n.act_dim}, opset {OPSET}, {args.dtype}, {out.stat().st_size} bytes"
    )
    print(f"wrote {out}")
    return 0
