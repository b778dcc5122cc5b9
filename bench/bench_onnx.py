"""Per-step latency of the ONNX actor (onnxruntime) next to the numpy actor.

    python bench/bench_onnx.py [--policy fast-rdpg-city] [--steps 3000] [--dtype float32]

Exports the policy to a temporary ``.onnx``, then times ``act(obs)`` (one vehicle, carried
LSTM state, normalisation included) of :class:`policy.checkpoint.PolicyRunner` and of
:class:`policy.onnx_export.OnnxPolicyRunner` (one onnxruntime thread) on the same
observations, interleaved in blocks so that both see the same machine load. Prints the
median and p99 per step and the largest action difference.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from policy.checkpoint import load_policy
from policy.onnx_export import OnnxPolicyRunner, export_onnx


def _time(act, obs: np.ndarray) -> tuple[np.ndarray, list[float]]:  # type: ignore[no-untyped-def]
    out, dt = [], []
    for x in obs:
        t0 = time.perf_counter()
        out.append(act(x))
        dt.append(time.perf_counter() - t0)
    return np.array(out), dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="fast-rdpg-city")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--dtype", default="float32")
    a = p.parse_args()
    numpy_runner = load_policy(a.policy)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(numpy_runner, Path(tmp) / "actor.onnx", a.dtype)
        size = path.stat().st_size
        onnx_runner = OnnxPolicyRunner(path)
    obs = np.random.default_rng(0).uniform(0.0, 1.0, (a.steps, numpy_runner.obs_dim))
    times: dict[str, list[float]] = {"numpy": [], "onnx": []}
    actions: dict[str, list[np.ndarray]] = {"numpy": [], "onnx": []}
    numpy_runner.reset()
    onnx_runner.reset()
    for block in np.array_split(obs, max(1, a.steps // 250)):
        for name, runner in (("numpy", numpy_runner), ("onnx", onnx_runner)):
            acts, dt = _time(runner.act, block)
            times[name] += dt
            actions[name].append(acts)
    diff = np.abs(np.concatenate(actions["numpy"]) - np.concatenate(actions["onnx"])).max()
    net = numpy_runner.net
    print(
        f"policy {a.policy}: LSTM {net.rnn}, fc {net.fc1}/{net.fc2}; onnx {a.dtype} "
        f"{size} bytes; {a.steps} steps with carried state"
    )
    for name, dt in times.items():
        ms = np.array(dt) * 1e3
        print(
            f"  {name:5s} per step: median {np.median(ms):.3f} ms, p99 "
            f"{np.percentile(ms, 99):.3f} ms"
        )
    print(f"  largest action difference {diff:.2e}")


if __name__ == "__main__":
    main()
