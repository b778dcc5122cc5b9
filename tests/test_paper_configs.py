"""The paper-preset configs validate and compare the three algorithms at one budget."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.cli import build_parser
from policy.cli_train import resolve

ROOT = Path(__file__).resolve().parents[1]
PAPER = sorted(
    p.relative_to(ROOT).as_posix()
    for p in [*ROOT.glob("configs/paper-*.yaml"), *ROOT.glob("configs/experiments/paper-*.yaml")]
)
TABLE2 = ("configs/paper-fast-rdpg.yaml", "configs/paper-rdpg.yaml", "configs/paper-ddpg.yaml")


def _resolve(name: str) -> tuple[Any, dict[str, Any]]:
    args = build_parser("train").parse_args(["train", "--config", str(ROOT / name), "--out", "x"])
    cfg, env_kwargs, _threads, _raw = resolve(args)
    return cfg, env_kwargs


def test_the_table2_configs_exist() -> None:
    assert set(TABLE2) <= set(PAPER)


@pytest.mark.parametrize("name", PAPER)
def test_every_paper_config_validates_with_its_env(name: str) -> None:
    from fdm.config import make_config

    cfg, env_kwargs = _resolve(name)
    kw = dict(env_kwargs)
    env = make_config(kw.pop("preset"), **{k: v for k, v in kw.items() if k != "fdm"})
    cfg.algo.validate()
    assert cfg.episodes >= 1 and cfg.eval_every_episodes >= 1
    if "table3-default" not in name:
        assert env.preset == "paper" and env.speed_m_s == 2.0 and env.gps_sigma_m == 0.0


def test_table2_runs_share_one_budget_and_env() -> None:
    """Only the algorithm and its minibatch differ: episodes, envs, nets, evaluation agree."""
    runs = [_resolve(n) for n in TABLE2]
    assert [c.algo.algo for c, _ in runs] == ["fast-rdpg", "rdpg", "ddpg"]
    for field in ("episodes", "num_envs", "seed", "eval_every_episodes", "eval_missions"):
        assert len({getattr(c, field) for c, _ in runs}) == 1, field
    assert len({(c.algo.net.fc1, c.algo.net.fc2, c.algo.net.rnn) for c, _ in runs}) == 1
    for field in ("tau", "lr_actor", "lr_critic", "gamma", "noise", "learning_starts"):
        assert len({getattr(c.algo, field) for c, _ in runs}) == 1, field
    assert all(env == runs[0][1] for _, env in runs)


def test_the_table3_variant_changes_only_the_reward() -> None:
    base_cfg, base_env = _resolve("configs/paper-fast-rdpg.yaml")
    cfg, env = _resolve("configs/experiments/paper-fast-rdpg-rfree.yaml")
    assert cfg == base_cfg
    assert env == {**base_env, "r_free": 1.5, "r_step": 0.0}
