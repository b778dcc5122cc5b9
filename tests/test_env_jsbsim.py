"""The navigation environment over the JSBSim multirotor (issue 3, 'The environment on it')."""

from __future__ import annotations

import math

import gymnasium
import numpy as np

import fdm  # noqa: F401
from fdm.env import CityNavEnv, CityNavVecEnv, MissionSpec
from tests.test_env import corridor_world, ideal


def test_make_with_jsbsim_runs_same_world_and_outcomes():
    env = gymnasium.make("fdm:uav_companion/CityNav-v0", world="IV", fdm="jsbsim")
    obs, _ = env.reset(seed=4)
    core = env.unwrapped.core
    assert type(core.backend).__name__ == "JSBSimFleet"
    outcomes = []
    for _ in range(120):
        obs, r, term, trunc, info = env.step(np.array([0.3], dtype=np.float32))
        assert np.all((obs >= 0) & (obs <= 1))
        assert abs(core.backend.state.altitude_m[0] - 90.0) < 2.0
        if term or trunc:
            outcomes.append(info["outcome"])
            env.reset()
    assert set(outcomes) <= {"success", "crash", "stray"}


def test_collision_judged_on_true_jsbsim_position():
    mission = MissionSpec(0, "geojson", 0, (0.0, 0.0), (450.0, 0.0), 0.0)
    env = CityNavEnv(world=corridor_world(), fdm="jsbsim", missions=[mission], **ideal())
    env.reset(seed=0)
    for _ in range(120):
        *_, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
        if term or trunc:
            break
    assert info["outcome"] == "crash"
    north = env.core.backend.state.north_m[0]
    # the wall's face is at 300 m north: the true position is at the wall, not past it
    assert 290.0 <= north <= 310.0


def test_action_is_the_heading_setpoint_the_companion_sends():
    mission = MissionSpec(0, "geojson", 0, (0.0, 0.0), (-400.0, 0.0), 0.0)
    env = CityNavEnv(world=corridor_world(), fdm="jsbsim", missions=[mission], **ideal())
    env.reset(seed=0)
    # full right turn for 4 s: the vehicle turns clockwise, rate-limited (no teleport)
    yaws = []
    for _ in range(4):
        env.step(np.array([1.0], dtype=np.float32))
        yaws.append(env.core.backend.state.yaw_rad[0])
    assert all(b > a for a, b in zip(yaws, yaws[1:], strict=False))
    assert yaws[0] < math.radians(45.0)  # finite turn rate: less than the full command


def test_vector_env_accepts_jsbsim():
    env = CityNavVecEnv(3, world="I", fdm="jsbsim")
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.zeros((3, 1), dtype=np.float32))
    alt = env.core.backend.state.altitude_m
    assert obs.shape == (3, 12) and np.all(np.abs(alt - 90.0) < 2.0)
    env.close()
