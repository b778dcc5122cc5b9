"""The typed observation contract: written by the trainer, read by the companion."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from fdm.config import make_config
from fdm.env import build_observation, heading_command
from fdm.observation import ObservationContract, contract_from_env, observation_layout
from uav_errors import UsageError


def _old_env_config(meta):
    """How mission/policies.py rebuilt the training config before the contract existed."""
    env = meta["env"]
    kw = {k: v for k, v in env.items() if k != "preset"}
    return make_config(str(env.get("preset", "default")), **kw)


def _inputs(rng, n=64):
    return (
        rng.uniform(-4, 4, n),
        rng.uniform(0, 130, (n, 9)),
        rng.uniform(-900, 900, n),
        rng.uniform(-900, 900, n),
        rng.uniform(-900, 900, n),
        rng.uniform(-900, 900, n),
    )


def test_shipped_policy_derives_the_same_numbers_as_before():
    from policy import load_policy

    runner = load_policy("fast-rdpg-city")
    assert "observation" not in runner.meta  # shipped before the contract: derived
    cfg = _old_env_config(runner.meta)
    c = runner.contract
    assert c == ObservationContract.from_env_config(cfg)
    assert c.range_max_m == cfg.range_max_m and c.distance_norm_m == cfg.distance_norm_m
    assert c.max_turn_rad == cfg.max_turn_rad and c.control_period_s == cfg.control_period_s
    assert c.speed_m_s == cfg.speed_m_s and c.size == cfg.observation_size == runner.obs_dim
    np.testing.assert_array_equal(c.beam_angles_rad, cfg.range_finder_offsets_rad)
    rng = np.random.default_rng(3)
    args = _inputs(rng)
    np.testing.assert_array_equal(c.observe(*args), build_observation(*args, cfg))
    action = rng.uniform(-1.5, 1.5, 64)
    np.testing.assert_array_equal(
        c.heading(args[0], action), heading_command(args[0], action, cfg.max_turn_rad)
    )


def test_contract_round_trips_through_json():
    c = ObservationContract.from_env_config(make_config("paper", obs_goal="carrot"))
    back = ObservationContract.from_dict(json.loads(json.dumps(c.to_dict())), "x")
    assert back == c and back.obs_goal == "carrot" and back.max_turn_rad == math.pi
    revisit = ObservationContract.from_env_config(make_config(obs_revisit_radius_m=20.0))
    assert revisit.layout[-1] == "revisits" and revisit.size == 13


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"format": "other"}, "not a uav-companion/observation-contract"),
        ({"version": 2}, "version 2"),
        ({"range_max_m": -1.0}, "range_max_m must be a positive number"),
        ({"layout": ["heading", "bearing"]}, "does not match 9 beams"),
        ({"obs_goal": "moon"}, "obs_goal must be one of"),
    ],
)
def test_a_bad_stored_contract_is_a_usage_error_naming_the_file(edit, message):
    data = {**ObservationContract.from_env_config(make_config()).to_dict(), **edit}
    with pytest.raises(UsageError, match=message) as err:
        ObservationContract.from_dict(data, "policy p.npz")
    assert str(err.value).startswith("policy p.npz: ")
    data.pop("speed_m_s")
    with pytest.raises(UsageError):
        ObservationContract.from_dict(data, "policy p.npz")


def test_trainer_files_carry_the_contract_and_old_files_derive_it(tmp_path):
    from policy.checkpoint import export_policy, load_policy, save_checkpoint
    from policy.networks import Actor
    from policy.trainer import TrainConfig

    env = {"preset": "default", "world": "mixed", "fdm": "kinematic", "speed_m_s": 4.0}
    contract = contract_from_env(env, "test")
    assert contract.speed_m_s == 4.0
    cfg = TrainConfig()
    actor = Actor(cfg.algo.net).state_dict()
    export_policy(tmp_path / "new.npz", actor, cfg.algo.net, {"env": env}, contract=contract)
    export_policy(tmp_path / "old.npz", actor, cfg.algo.net, {"env": env})
    state = {"config": cfg.to_dict(), "learner": {"actor": actor}, "env": env}
    save_checkpoint(tmp_path / "new.pt", {**state, "observation": contract.to_dict()})
    save_checkpoint(tmp_path / "old.pt", state)
    for name in ("new.npz", "old.npz", "new.pt", "old.pt"):
        assert load_policy(tmp_path / name).contract == contract, name
    # a stored contract wins over the env config stored beside it
    other = ObservationContract.from_env_config(make_config(control_period_s=0.5))
    export_policy(tmp_path / "o.npz", actor, cfg.algo.net, {"env": env}, contract=other)
    assert load_policy(tmp_path / "o.npz").contract == other
    toy = {"preset": "default", "world": "toy"}
    export_policy(tmp_path / "toy.npz", actor, cfg.algo.net, {"env": toy})
    assert load_policy(tmp_path / "toy.npz").contract is None


def test_layout_names_every_entry():
    assert observation_layout(2) == ("heading", "range_0", "range_1", "distance", "bearing")


def test_fly_refuses_a_mission_the_policy_was_not_trained_for(tmp_path, capsys):
    from app.cli import main

    root = Path(__file__).resolve().parents[1]
    mission = yaml.safe_load((root / "missions" / "delivery.yaml").read_text())
    mission["cruise"]["speed_m_s"] = 3.0
    path = tmp_path / "slow.yaml"
    path.write_text(yaml.safe_dump(mission))
    assert main(["fly", "--mission", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "cruise.speed_m_s is 3 m/s" in err
    assert "'fast-rdpg-city-explore' was trained with 5 m/s" in err
    assert not (tmp_path / "out").exists()  # refused before anything started
    mission["cruise"]["speed_m_s"], mission["guidance"] = 5.0, "direct"  # its actor needs the map
    path.write_text(yaml.safe_dump(mission))
    assert main(["fly", "--mission", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "guidance is direct but policy" in err
    assert not (tmp_path / "out").exists()
