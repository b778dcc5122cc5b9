"""KinematicFleet's speed state: acceleration-limited speed, speed-dependent turn limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.vehicle import KinematicFleet, KinematicParams


def _fleet(n: int = 3, **kw: float) -> KinematicFleet:
    f = KinematicFleet(n, KinematicParams(**kw))  # type: ignore[arg-type]
    f.reset(np.ones(n, dtype=bool), np.zeros(n), np.zeros(n), np.zeros(n))
    return f


def test_a_cruise_speed_command_flies_the_lag_model_unchanged() -> None:
    a = _fleet(turn_time_constant_s=0.8, max_yaw_rate_rad_s=0.56)
    b = _fleet(turn_time_constant_s=0.8, max_yaw_rate_rad_s=0.56)
    cmd = np.array([0.5, -2.0, 3.0])
    for _ in range(5):
        sa = a.step(cmd, 1.0)
        sb = b.step(cmd, 1.0, speed_cmd_m_s=np.full(3, 5.0))
    for f in ("north_m", "east_m", "yaw_rad", "yaw_rate_rad_s", "velocity_north_m_s"):
        np.testing.assert_array_equal(getattr(sa, f), getattr(sb, f))
    np.testing.assert_array_equal(b.ground_speed_m_s, 5.0)


def test_braking_is_acceleration_limited() -> None:
    f = _fleet(1, accel_max_m_s2=3.0)
    s = f.step(np.zeros(1), 1.0, speed_cmd_m_s=np.zeros(1))
    assert f.ground_speed_m_s[0] == pytest.approx(2.0)
    assert s.north_m[0] == pytest.approx(5.0 - 0.5 * 3.0)  # v0 t - a t^2 / 2
    assert s.velocity_north_m_s[0] == pytest.approx(2.0)
    s = f.step(np.zeros(1), 1.0, speed_cmd_m_s=np.zeros(1))
    assert f.ground_speed_m_s[0] == 0.0
    # stops after 2/3 s, within a substep (0.1 s) of the exact stopping point
    assert s.north_m[0] == pytest.approx(3.5 + 2.0 * 2.0 / (2 * 3.0), abs=0.01)
    f.step(np.zeros(1), 1.0, speed_cmd_m_s=np.full(1, 10.0))
    assert f.ground_speed_m_s[0] == pytest.approx(3.0)  # speeding up is limited too


def test_slow_vehicles_turn_tighter() -> None:
    rmax, alat = math.radians(32.0), 2.8
    turned = []
    for v in (4.0, 8.0, 12.0):
        f = _fleet(1, speed_m_s=v, max_yaw_rate_rad_s=rmax, lateral_accel_max_m_s2=alat)
        s = f.step(np.full(1, 3.0), 1.0, speed_cmd_m_s=np.full(1, v))
        turned.append(float(s.yaw_rad[0]))
        assert s.yaw_rad[0] == pytest.approx(min(rmax, alat / v), rel=1e-9)
    assert turned[0] > turned[1] > turned[2]


def test_bad_speed_commands_are_refused() -> None:
    f = _fleet(2)
    with pytest.raises(ValueError, match="speed"):
        f.step(np.zeros(2), 1.0, speed_cmd_m_s=np.array([1.0, np.nan]))
