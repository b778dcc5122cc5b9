"""The collision limiter inside the fused kinematic step flies exactly the composed step."""

from __future__ import annotations

import numpy as np
import pytest

from fdm.env import CityNavVecEnv
from tests.test_env import _state_arrays


def _limited_rollout(env: CityNavVecEnv, steps: int, seed: int) -> list[list[np.ndarray]]:
    """Per step: observation, reward, end flags, the core's state (``tests.test_env``), the
    speed state and the limiter's tallies (where it acted, on how many steps)."""
    env.reset(seed=seed)
    act = np.random.default_rng(seed).uniform(-1.5, 1.5, (steps, env.num_envs, 1))
    act[::7, 0], act[::11, 1] = np.nan, np.inf  # bad actions: steer straight / clipped
    core, out = env.core, []
    for t in range(steps):
        obs, rew, term, trunc, _ = env.step(act[t].astype(np.float32))
        out.append([obs, rew, term, trunc, *_state_arrays(core),
                    core.backend.ground_speed_m_s.copy(),  # type: ignore[attr-defined]
                    core.limiter_active.copy(), core.limiter_steps.copy()])  # fmt: skip
    return out


@pytest.mark.parametrize(
    "options",
    [
        {},  # default preset: lagged turn, noisy sensors, the Kalman estimate
        {"range_noise_sigma_m": 0.5, "gps_dropout_rate_per_s": 0.05},
        {
            "collision.guide_angle_deg": 0.0,
            "collision.go_no_data": True,
            "collision.distance_m": 8.0,
        },  # fmt: skip
    ],
)
def test_fused_limited_step_flies_exactly_the_composed_step(options) -> None:  # type: ignore[no-untyped-def]
    """Same states, observations, speeds and limiter tallies on both paths."""
    runs = []
    for fused in (True, False):
        kw = {"collision.enabled": True, **options}
        env = CityNavVecEnv(6, world="IV", max_steps=80, **kw)  # type: ignore[arg-type]
        assert env.core.fused_ok()  # the limiter no longer forces the composed path
        env.core.fused = fused
        runs.append(_limited_rollout(env, 160, seed=2))
        env.close()

    for t, (a, b) in enumerate(zip(*runs, strict=True)):
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            if x.dtype.kind == "f":
                # numpy's SIMD exp/cos/arctan2 may differ from libm's in the last bit
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f"step {t} {k}")
            else:
                assert np.array_equal(x, y), f"step {t} differs in item {k}"
    speeds = np.array([r[-3] for r in runs[0]])
    active = np.array([r[-2] for r in runs[0]])
    assert active.mean() > 0.02  # the limiter acted, so the comparison covered it
    assert speeds.min() < 0.5 * 5.0  # and slowed vehicles well below cruise


def test_fused_step_with_the_limiter_off_keeps_cruise_speed() -> None:
    env = CityNavVecEnv(4, world="IV", max_steps=50, collision={"enabled": False})
    assert env.core.fused_ok() and not env.core.collision.enabled  # (on by default)
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.zeros((4, 1), np.float32))
    assert np.all(env.core.backend.ground_speed_m_s == 5.0)  # type: ignore[attr-defined]
    assert not env.core.limiter_steps.any()
    env.close()
