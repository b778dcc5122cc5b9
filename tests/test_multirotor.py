"""Tests of the single-vehicle protocol and the kinematic multirotor (fast, no JSBSim)."""

from __future__ import annotations

import math

import pytest

from fdm.errors import UsageError
from fdm.geometry import wrap_pi
from fdm.multirotor import (
    JSBSIM_ALIGNED_KINEMATICS,
    ControllerLimits,
    FlightPhase,
    KinematicMultirotor,
    Multirotor,
    MultirotorState,
    SetpointGuidance,
)


def fly_until(v: Multirotor, predicate, max_s: float, chunk_s: float = 0.5) -> MultirotorState:
    s = v.state
    t = 0.0
    while t < max_s:
        s = v.step(chunk_s)
        t += chunk_s
        if predicate(s):
            return s
    return s


def test_protocol_and_reset_on_ground():
    v = KinematicMultirotor()
    assert isinstance(v, Multirotor)
    s = v.reset(10.0, -5.0, 4.0)
    assert s.landed and s.phase is FlightPhase.LANDED
    assert s.altitude_m == 0.0 and s.time_s == 0.0
    assert -math.pi <= s.yaw_rad < math.pi
    assert s.yaw_rad == pytest.approx(4.0 - 2 * math.pi)
    # Landed: stepping does not move it, and hold is a no-op.
    v.hold()
    s = v.step(2.0)
    assert (s.north_m, s.east_m, s.altitude_m) == (10.0, -5.0, 0.0)
    assert s.phase is FlightPhase.LANDED
    assert s.battery_remaining == 1.0  # motors idle drain nothing
    assert s.time_s == pytest.approx(2.0)


def test_reset_airborne_cruise_and_hold():
    v = KinematicMultirotor()
    s = v.reset(0.0, 0.0, math.pi / 2, altitude_m=90.0, speed_m_s=5.0)
    assert s.phase is FlightPhase.CRUISE and not s.landed
    assert s.velocity_east_m_s == pytest.approx(5.0)
    s = v.step(10.0)
    assert s.east_m == pytest.approx(50.0, abs=1e-6)
    assert s.altitude_m == pytest.approx(90.0)
    s = v.reset(0.0, 0.0, 0.0, altitude_m=30.0)
    assert s.phase is FlightPhase.HOLD and s.ground_speed_m_s == 0.0


def test_takeoff_hold_and_land():
    lim = ControllerLimits()
    v = KinematicMultirotor(limits=lim)
    v.reset(3.0, 4.0, 0.0)
    v.takeoff(90.0)
    assert v.state.phase is FlightPhase.TAKEOFF
    s = v.step(5.0)
    assert not s.landed and s.altitude_m > 0.0
    assert -s.velocity_down_m_s <= lim.takeoff_speed_m_s + 1e-9
    s = fly_until(v, lambda s: s.phase is FlightPhase.HOLD, 120.0)
    assert s.phase is FlightPhase.HOLD
    s = v.step(10.0)
    assert s.altitude_m == pytest.approx(90.0, abs=0.1)
    assert (s.north_m, s.east_m) == pytest.approx((3.0, 4.0), abs=1e-6)
    v.land()
    assert v.state.phase is FlightPhase.LANDING
    s = v.step(10.0)
    assert 0.0 < s.velocity_down_m_s <= lim.max_descent_rate_m_s + 1e-9
    s = fly_until(v, lambda s: s.landed, 200.0)
    assert s.landed and s.phase is FlightPhase.LANDED and s.altitude_m == 0.0
    assert s.battery_remaining < 1.0


def test_velocity_setpoint_limits_and_yaw_modes():
    lim = ControllerLimits(max_horizontal_speed_m_s=8.0)
    v = KinematicMultirotor(limits=lim)
    v.reset(0.0, 0.0, 0.0, altitude_m=50.0)
    v.set_velocity_ned(20.0, 0.0, -10.0, yaw_rad=math.pi / 2)
    assert v.state.phase is FlightPhase.VELOCITY
    max_rate = 0.0
    max_accel = 0.0
    prev = v.state
    for _ in range(300):
        s = v.step(0.02)
        max_rate = max(max_rate, abs(s.yaw_rate_rad_s))
        max_accel = max(max_accel, abs(s.velocity_north_m_s - prev.velocity_north_m_s) / 0.02)
        prev = s
    assert s.velocity_north_m_s == pytest.approx(8.0, abs=0.05)  # clipped speed
    assert -s.velocity_down_m_s == pytest.approx(lim.max_climb_rate_m_s, abs=0.05)
    assert s.yaw_rad == pytest.approx(math.pi / 2, abs=1e-3)
    assert max_rate <= lim.max_yaw_rate_rad_s + 1e-9
    assert max_accel <= lim.max_horizontal_accel_m_s2 + 1e-6
    # Yaw-rate mode, then NaN yaw (MAVLink "unused") keeps the current heading.
    v.set_velocity_ned(0.0, 0.0, 0.0, yaw_rad=None, yaw_rate_rad_s=0.3)
    s = v.step(3.0)
    assert s.yaw_rate_rad_s == pytest.approx(0.3, abs=1e-3)
    v.set_velocity_ned(0.0, 0.0, 0.0, yaw_rad=float("nan"))
    yaw0 = v.state.yaw_rad
    s = v.step(5.0)
    assert abs(wrap_pi(s.yaw_rad - yaw0)) < 0.05


def test_position_setpoint_reaches_target():
    v = KinematicMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=20.0)
    v.set_position_ned(30.0, -40.0, 25.0, yaw_rad=1.0)
    s = fly_until(v, lambda s: math.hypot(s.north_m - 30.0, s.east_m + 40.0) < 0.1, 120.0)
    assert s.phase is FlightPhase.POSITION
    s = v.step(5.0)
    assert math.hypot(s.north_m - 30.0, s.east_m + 40.0) < 0.1
    assert s.altitude_m == pytest.approx(25.0, abs=0.1)
    assert s.yaw_rad == pytest.approx(1.0, abs=1e-3)


def test_cruise_heading_step_is_rate_limited_and_settles():
    lim = ControllerLimits()
    v = KinematicMultirotor(limits=lim)
    v.reset(0.0, 0.0, 0.0, altitude_m=90.0, speed_m_s=5.0)
    v.set_cruise(math.pi / 2, 5.0, 90.0)
    yaws = [v.step(0.1).yaw_rad for _ in range(60)]
    rates = [abs(b - a) / 0.1 for a, b in zip(yaws, yaws[1:], strict=False)]
    assert max(rates) <= lim.max_yaw_rate_rad_s * 1.001
    assert max(yaws) <= math.pi / 2 * 1.10  # <= 10 % overshoot
    assert yaws[-1] == pytest.approx(math.pi / 2, abs=math.radians(1))
    s = v.state
    assert s.ground_speed_m_s == pytest.approx(5.0, rel=0.02)


def test_descending_velocity_onto_ground_is_detected_landed():
    v = KinematicMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=2.0)
    v.set_velocity_ned(0.0, 0.0, 1.0, yaw_rad=None)
    s = fly_until(v, lambda s: s.landed, 20.0, chunk_s=0.1)
    assert s.landed and s.phase is FlightPhase.LANDED and s.altitude_m == 0.0


def test_step_rounding_and_determinism():
    a, b = KinematicMultirotor(dt_s=0.02), KinematicMultirotor(dt_s=0.02)
    for v in (a, b):
        v.reset(0.0, 0.0, 0.0, altitude_m=90.0, speed_m_s=5.0)
        v.set_cruise(1.0, 5.0, 90.0)
    sa = a.step(0.031)  # rounds to 2 steps
    assert sa.time_s == pytest.approx(0.04)
    sb = b.step(0.04)
    assert sa == sb


def test_bad_input_raises_usage_error():
    v = KinematicMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=10.0)
    with pytest.raises(UsageError):
        v.set_velocity_ned(float("nan"), 0.0, 0.0, None)
    with pytest.raises(UsageError):
        v.set_cruise(0.0, -1.0, 90.0)
    with pytest.raises(UsageError):
        v.takeoff(-3.0)
    with pytest.raises(UsageError):
        v.step(-1.0)
    with pytest.raises(UsageError):
        KinematicMultirotor(dt_s=0.0)
    with pytest.raises(UsageError):
        ControllerLimits(max_tilt_rad=2.0)


def test_guidance_is_pure_of_time():
    g = SetpointGuidance(ControllerLimits())
    g.reset(0.0, 0.0, 0.0, 90.0, 5.0)
    out1 = g.update(0.0, 0.0, 89.0, 0.0, 0.0, False, 0.02)
    out2 = g.update(0.0, 0.0, 89.0, 0.0, 0.0, False, 0.02)
    assert out1 == out2
    assert out1[0] == pytest.approx(5.0) and out1[2] == pytest.approx(-1.0)


def test_aligned_kinematics_constant_is_usable():
    from fdm.vehicle import KinematicParams

    p = KinematicParams(**JSBSIM_ALIGNED_KINEMATICS)
    assert p.turn_time_constant_s > 0.0 and math.isfinite(p.max_yaw_rate_rad_s)
