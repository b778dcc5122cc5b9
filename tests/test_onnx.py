"""ONNX export of the actor: parity with the numpy actor, the runner, the CLI, bad files."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from fdm.errors import UsageError
from mission.policies import load_runner
from mission.schema import mission_from_dict
from policy.checkpoint import PolicyRunner, load_policy
from policy.numpy_actor import NetConfig

pytest.importorskip("onnxruntime")
from policy.onnx_export import OPSET, OnnxPolicyRunner, build_model, export_onnx  # noqa: E402

SHIPPED = "fast-rdpg-city"


def _observations(n: int, seed: int) -> np.ndarray:
    """Range readings and goal terms in [0, 1] like the env's, with a few saturated beams."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 1.0, (n, 12))
    obs[rng.uniform(size=(n, 12)) < 0.2] = 1.0
    return obs


def _parity(numpy_runner: PolicyRunner, onnx_runner: OnnxPolicyRunner, steps: int) -> float:
    numpy_runner.reset()
    onnx_runner.reset()
    worst = 0.0
    for k, x in enumerate(_observations(steps, seed=1)):
        if k == steps // 2:  # a new mission half way: both forget their state
            numpy_runner.reset()
            onnx_runner.reset()
        worst = max(worst, abs(numpy_runner.act(x) - onnx_runner.act(x)))
    return worst


@pytest.fixture(scope="module")
def shipped() -> PolicyRunner:
    return load_policy(SHIPPED)


def test_parity_over_1000_steps_with_carried_state(shipped: PolicyRunner, tmp_path: Path) -> None:
    runner = OnnxPolicyRunner(export_onnx(shipped, tmp_path / "actor.onnx"))
    assert _parity(shipped, runner, 1000) < 1e-5
    double = OnnxPolicyRunner(export_onnx(shipped, tmp_path / "actor64.onnx", "float64"))
    assert _parity(shipped, double, 1000) < 1e-12
    # the state is really carried: a runner reset every step disagrees
    shipped.reset()
    fresh = [shipped.act(x) for x in _observations(50, seed=1)]
    memoryless = []
    for x in _observations(50, seed=1):
        runner.reset()
        memoryless.append(runner.act(x))
    assert max(abs(a - b) for a, b in zip(fresh, memoryless, strict=True)) > 1e-3


def test_normalisation_is_inside_the_graph(tmp_path: Path) -> None:
    net = NetConfig(obs_dim=12, act_dim=1, fc1=16, fc2=8, rnn=6)
    rng = np.random.default_rng(2)
    shapes = {
        "body.fc1.weight": (16, 13), "body.fc1.bias": (16,), "body.fc2.weight": (8, 16),
        "body.fc2.bias": (8,), "body.cell.weight_ih": (24, 8), "body.cell.weight_hh": (24, 6),
        "body.cell.bias_ih": (24,), "body.cell.bias_hh": (24,), "out.weight": (1, 6),
        "out.bias": (1,),
    }  # fmt: skip
    weights = {k: rng.normal(0.0, 0.5, s).astype(np.float32) for k, s in shapes.items()}
    offset, scale = rng.uniform(-1, 1, 12), rng.uniform(0.5, 2.0, 12)
    numpy_runner = PolicyRunner(net, weights, offset, scale, {"algo": "test"})
    onnx_runner = OnnxPolicyRunner(export_onnx(numpy_runner, tmp_path / "small.onnx", "float64"))
    assert _parity(numpy_runner, onnx_runner, 200) < 1e-12
    assert onnx_runner.meta == {"algo": "test"} and onnx_runner.obs_dim == 12
    model = build_model(numpy_runner)
    assert [o.version for o in model.opset_import] == [OPSET]
    assert [i.name for i in model.graph.input] == ["obs", "prev_action", "h", "c"]
    assert [o.name for o in model.graph.output] == ["action", "h_out", "c_out"]


def test_feed_forward_actor(tmp_path: Path) -> None:
    net = NetConfig(obs_dim=12, act_dim=1, fc1=8, fc2=8, rnn=4, recurrent=False)
    rng = np.random.default_rng(3)
    shapes = {
        "body.fc1.weight": (8, 12), "body.fc1.bias": (8,), "body.fc2.weight": (8, 8),
        "body.fc2.bias": (8,), "body.fc3.weight": (4, 8), "body.fc3.bias": (4,),
        "out.weight": (1, 4), "out.bias": (1,),
    }  # fmt: skip
    weights = {k: rng.normal(0.0, 0.5, s).astype(np.float32) for k, s in shapes.items()}
    numpy_runner = PolicyRunner(net, weights, np.zeros(12), np.ones(12))
    onnx_runner = OnnxPolicyRunner(export_onnx(numpy_runner, tmp_path / "ff.onnx", "float64"))
    assert _parity(numpy_runner, onnx_runner, 50) < 1e-12


def _mission():
    return mission_from_dict(
        {
            "name": "onnx",
            "world": {"type": "I", "seed": 1},
            "departure": {"north_m": 0.0, "east_m": 0.0},
            "destinations": [{"north_m": 100.0, "east_m": 0.0}],
        },
        "test.yaml",
    )


def test_cli_export_and_mission_runner(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], shipped: PolicyRunner
) -> None:
    out = tmp_path / "actor.onnx"
    assert main(["export", "--policy", SHIPPED, "--format", "onnx", "-o", str(out)]) == 0
    assert f"opset {OPSET}" in capsys.readouterr().out
    runner, contract = load_runner(str(out), _mission())
    assert isinstance(runner, OnnxPolicyRunner)
    # the observation contract travels in the ONNX metadata as in the .npz
    assert shipped.contract is not None and contract == shipped.contract
    for argv, message in [
        (["export", "--policy", SHIPPED, "--format", "tflite", "-o", str(out)], "--format"),
        (["export", "--policy", SHIPPED, "-o", str(tmp_path / "a.npz")], "must end in .onnx"),
        (["export", "--policy", "no-such", "-o", str(out)], "neither a shipped policy"),
        (["export", "--policy", SHIPPED, "--dtype", "int8", "-o", str(out)], "--dtype"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize("content", [b"", b"\x08\x01garbage not a protobuf", None])
def test_corrupt_onnx_is_a_one_line_error(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "actor.onnx"
    if content is None:  # a valid ONNX model that is not an exported actor
        import onnx
        from onnx import TensorProto, helper

        graph = helper.make_graph(
            [helper.make_node("Relu", ["x"], ["y"])],
            "other",
            [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
            [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])],
        )
        onnx.save(helper.make_model(graph, ir_version=8), path)
    else:
        path.write_bytes(content)
    with pytest.raises(UsageError, match="corrupt or not an exported") as info:
        load_runner(str(path), _mission())
    assert "\n" not in str(info.value)


def test_missing_onnxruntime_is_a_one_line_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(UsageError, match=r"uav-companion\[onnx\]"):
        load_runner(str(tmp_path / "actor.onnx"), _mission())
