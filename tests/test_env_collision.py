"""Collision prevention in the env: the ``collision`` config block and the limited step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.config import PRESETS, CollisionConfig, make_config
from fdm.env import CityNavEnv, CityNavVecEnv, MissionSpec
from fdm.errors import UsageError
from tests.test_env import corridor_world, ideal


def _at_the_wall(**kw):  # type: ignore[no-untyped-def]
    """Fly straight north at the corridor world's wall (300 m ahead) until the episode ends."""
    m = MissionSpec(0, "geojson", 0, (0.0, 0.0), (450.0, 0.0), 0.0)
    env = CityNavEnv(world=corridor_world(), missions=[m], **ideal(max_steps=120, **kw))
    env.reset(seed=0)
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
        if term or trunc:
            return env, info
    raise AssertionError("the episode did not end")


def test_the_limiter_stops_the_vehicle_short_of_the_wall() -> None:
    env, info = _at_the_wall(collision={"enabled": False})
    assert info["outcome"] == "crash"  # off: flies into it
    d = 4.0
    env, info = _at_the_wall(collision={"enabled": True, "distance_m": d})
    assert env.core.fused_ok()  # the limited step stays on the fused path (fdm.navstep)
    assert info["outcome"] == "stray"  # hovering in front of it until the budget runs out
    north = env.trajectory[-1][0]
    assert 300.0 - 20.0 < north <= 300.0 - (d - 0.5)
    assert env.core.backend.ground_speed_m_s[0] == pytest.approx(0.0, abs=1e-9)
    assert 0 < env.core.limiter_steps[0] < 120


def test_the_collision_block_from_dicts_and_dotted_keys() -> None:
    assert make_config().collision == CollisionConfig(enabled=True)  # default preset: on
    assert not CollisionConfig().enabled
    assert not make_config("paper").collision.enabled
    assert set(PRESETS) == {"default", "paper"}
    dotted: dict[str, object] = {"collision.enabled": True, "collision.distance_m": 6}
    cfg = make_config("default", **dotted)
    assert cfg.collision.enabled and cfg.collision.distance_m == 6
    cfg = make_config(collision={"enabled": True, "guide_angle_deg": 10.0})
    assert cfg.collision.guide_angle_deg == 10.0 and cfg.collision.delay_s == 0.4
    p = cfg.collision.params(cfg.range_max_m, cfg.control_period_s)
    assert p.enabled and p.delay_s == pytest.approx(0.4 + cfg.control_period_s)
    assert p.guide_angle_rad == pytest.approx(math.radians(10.0))
    assert not make_config("paper").collision.params(100.0, 1.0).enabled


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"collision.distance": 3.0}, "unknown collision option"),
        ({"collision.enabled": "yes"}, "collision.enabled"),
        ({"collision.guide_angle_deg": 120.0}, "collision.guide_angle_deg"),
        ({"collision.brake_accel_m_s2": 0.0}, "collision.brake_accel_m_s2"),
        ({"collision": 3}, "collision must be a mapping"),
        ({"kinematic_accel_max_m_s2": 0.0}, "kinematic_accel_max_m_s2"),
    ],
)
def test_bad_collision_options_are_usage_errors(kw, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(UsageError, match=match):
        make_config(**kw)


def test_vec_env_reports_limiter_steps_per_episode() -> None:
    env = CityNavVecEnv(4, world="IV", max_steps=40, collision={"enabled": True})
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(60):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, (4, 1)).astype(np.float32))
        if "limiter_active_steps" in info:
            done = info["_outcome"]
            seen += list(info["limiter_active_steps"][done])
            assert np.all(info["limiter_active_steps"][done] <= info["episode_length"][done])
    env.close()
    assert seen
