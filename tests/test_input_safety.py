"""Inputs that cannot hurt (issue 15, items 5 and 6): policy files, mission files, configs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fdm.errors import UsageError
from mission.cli import main
from mission.policies import load_runner
from policy.checkpoint import export_policy, load_checkpoint, load_policy, save_checkpoint
from policy.networks import Actor
from policy.numpy_actor import NetConfig

torch.set_num_threads(1)


class _Payload:
    """Unpickling this object creates ``marker`` (what a hostile ``.pt`` would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def _crafted_checkpoint(path: Path, marker: Path) -> None:
    payload = {
        "format": "uav-companion/train-checkpoint",
        "version": 1,
        "trainer": _Payload(marker),
    }
    torch.save(payload, path)


def test_a_crafted_pickle_checkpoint_is_refused_before_it_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    _crafted_checkpoint(evil, marker)
    # what weights_only=False would have done: the file gets created
    torch.load(evil, weights_only=False)
    assert marker.exists()
    marker.unlink()
    for load in (load_policy, lambda p: load_runner(str(p), 0.5), load_checkpoint):
        with pytest.raises(UsageError, match="refused") as err:
            load(evil)
        assert "\n" not in str(err.value)
        assert not marker.exists()
    assert main(["eval", "--policy", str(evil), "--out", str(tmp_path / "ev")]) == 2
    message = capsys.readouterr().err.strip()
    assert "refused" in message and len(message.splitlines()) == 1
    assert not marker.exists()


def test_checkpoints_round_trip_with_weights_only(tmp_path: Path) -> None:
    """The trainer's state (numpy replay, rng dict, numpy scalars) survives weights_only."""
    path = tmp_path / "ck.pt"
    arrays = {"rew": np.arange(6, dtype=np.float32).reshape(2, 3), "ok": np.ones((2, 3), bool)}
    state = {
        "replay": {"arrays": arrays},
        "rng": np.random.default_rng(3).bit_generator.state,
        "eval_history": [{"rate": np.float64(0.25), "n": np.int64(4)}],
        "actor": Actor(NetConfig(obs_dim=2, fc1=4, fc2=4, rnn=4)).state_dict(),
    }
    save_checkpoint(path, state)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(str(path)) == []
    back = load_checkpoint(path)
    np.testing.assert_array_equal(np.asarray(back["replay"]["arrays"]["rew"]), arrays["rew"])
    assert back["rng"] == state["rng"]
    assert back["eval_history"][0] == {"rate": 0.25, "n": 4}
    # a checkpoint written before the rule (numpy arrays pickled as such) still loads
    old = tmp_path / "old.pt"
    torch.save({"format": "uav-companion/train-checkpoint", "version": 1, "trainer": state}, old)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(str(old)) != []
    np.testing.assert_array_equal(load_checkpoint(old)["replay"]["arrays"]["ok"], arrays["ok"])


def test_the_shipped_policy_still_loads() -> None:
    runner = load_policy("fast-rdpg-city")
    runner.reset()
    assert -1.0 <= runner.act(np.full(runner.obs_dim, 0.5)) <= 1.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["weight", "obs_scale"])
def test_non_finite_policy_values_are_refused_at_load(
    tmp_path: Path, bad: float, where: str
) -> None:
    cfg = NetConfig(fc1=8, fc2=8, rnn=8)
    state = Actor(cfg).state_dict()
    scale = np.ones(cfg.obs_dim, np.float32)
    if where == "weight":
        name = sorted(state)[1]
        state[name].view(-1)[3] = bad
    else:
        scale[2] = bad
    path = tmp_path / "p.npz"
    export_policy(path, state, cfg, obs_scale=scale)
    with pytest.raises(UsageError, match="non-finite") as err:
        load_policy(path)
    assert "\n" not in str(err.value)
    with pytest.raises(UsageError, match="non-finite"):
        load_runner(str(path), 0.5)


def test_eval_refuses_a_policy_of_another_observation_size(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = NetConfig(obs_dim=5, fc1=8, fc2=8, rnn=8)
    export_policy(tmp_path / "p5.npz", Actor(cfg).state_dict(), cfg)
    code = main(["eval", "--policy", str(tmp_path / "p5.npz"), "--episodes", "2",
                 "--world", "I", "--out", str(tmp_path / "ev")])  # fmt: skip
    assert code == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1
    assert "5 observation values" in message and "12" in message


def test_meta_of_a_policy_file_is_json(tmp_path: Path) -> None:
    """The exported file holds no pickled object (np.load(allow_pickle=False) reads it)."""
    cfg = NetConfig(fc1=8, fc2=8, rnn=8)
    export_policy(tmp_path / "p.npz", Actor(cfg).state_dict(), cfg, {"episodes": 3})
    with np.load(tmp_path / "p.npz", allow_pickle=False) as data:
        assert json.loads(str(data["meta"]))["episodes"] == 3
