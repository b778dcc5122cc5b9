"""Paired evaluations: with ``paired_noise`` mission i meets the same noise whatever the
other missions' lanes do, so an A/B evaluation differs mission by mission only by its change.

Without it the lanes share one stream that every episode start draws from at the step it
ends, so a change that ends one mission sooner reshuffles the noise of all later missions.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdm.config import make_config
from fdm.gym_env import CityNavVecEnv
from fdm.world_pool import make_missions
from policy.evaluation import run_missions

MISSIONS = 6


def _records(obs_goal: str, lane0_action: float, paired: bool = True) -> list[tuple]:
    cfg = make_config(  # no brake: flown straight, mission 0 ends in a wall, circling it strays
        "default", world="IV", max_steps=60, obs_goal=obs_goal, collision={"enabled": False}
    )
    env = CityNavVecEnv(MISSIONS, config=cfg, missions=make_missions("IV", MISSIONS, 77, cfg))
    env.core.paired_noise = paired

    def policy(obs: np.ndarray, reset: np.ndarray) -> np.ndarray:
        act = np.zeros((MISSIONS, 1), dtype=np.float32)
        act[0] = lane0_action  # the change: only mission 0's lane flies otherwise
        return act

    try:
        recs = run_missions(env, policy, MISSIONS, 5)
    finally:
        env.close()
    return [(r.outcome, r.length, r.episode_return, r.distance_flown_m) for r in recs]


@pytest.mark.parametrize("obs_goal", ["destination", "explore"])  # fused and reference steps
def test_a_change_to_one_mission_leaves_every_other_mission_as_it_was(obs_goal: str) -> None:
    a, b = _records(obs_goal, 0.0), _records(obs_goal, 1.0)
    assert a[0][0] == "crash" and b[0][0] == "stray"  # mission 0 flew otherwise
    assert a[1:] == b[1:]  # and no other mission saw a different draw
    assert _records(obs_goal, 0.0) == a  # deterministic
    shared = _records(obs_goal, 0.0, paired=False), _records(obs_goal, 1.0, paired=False)
    assert shared[0][1:] != shared[1][1:]  # the shared stream: mission 0's end moved the rest


def test_lanes_that_start_again_fly_no_listed_mission() -> None:
    cfg = make_config("default", world="IV", max_steps=20)
    env = CityNavVecEnv(2, config=cfg, missions=make_missions("IV", 2, 77, cfg))
    env.core.paired_noise = True
    env.reset(seed=1)
    assert list(env.core.mission_id) == [0, 1]
    env.core.reset_agents(np.array([True, False]))  # lane 0 again: the list is out
    assert list(env.core.mission_id) == [-1, 1]
    env.close()
