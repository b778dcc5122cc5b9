"""Collision prevention (fdm.collision): PX4 CP_DIST semantics on our 9 beams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.collision import CollisionParams, limit_velocity, stopping_speed_m_s
from fdm.errors import UsageError
from fdm.sensors import RANGE_FINDER_OFFSETS_RAD, RANGE_MAX_M

OFF = RANGE_FINDER_OFFSETS_RAD
P = CollisionParams(
    distance_m=4.0, delay_s=0.5, guide_angle_rad=math.radians(30), brake_accel_m_s2=3.0
)


def _wall_ranges(offsets: np.ndarray, normal_rad: float, distance_m: float) -> np.ndarray:
    """Readings (B,) of beams (body frame, vehicle heading 0) against an infinite straight wall.

    The wall's nearest point is ``distance_m`` away in direction ``normal_rad``.
    """
    c = np.cos(offsets - normal_rad)
    with np.errstate(divide="ignore"):
        r = np.where(c > 1e-12, distance_m / np.where(c > 1e-12, c, 1.0), np.inf)
    return np.minimum(r, RANGE_MAX_M)


def _unit(angle_rad: float) -> np.ndarray:
    return np.array([math.cos(angle_rad), math.sin(angle_rad)])


def _assert_beam_limits(ranges, yaw, out, params):  # type: ignore[no-untyped-def]
    """Every component of ``out`` towards a valid beam is at most that beam's stopping speed."""
    vb = stopping_speed_m_s(ranges - params.distance_m, params.delay_s, params.brake_accel_m_s2)
    valid = (ranges >= 0) & (ranges <= params.range_max_m)
    heading = yaw[:, None] + OFF[None, :]
    towards = out[:, :1] * np.cos(heading) + out[:, 1:] * np.sin(heading)
    assert np.all(~valid | (towards <= vb + 1e-9))


def test_head_on_wall_speed_is_the_stopping_speed() -> None:
    ranges = _wall_ranges(OFF, 0.0, 10.0)[None, :]
    sp = np.array([[5.0, 0.0]])
    out, active = limit_velocity(ranges, OFF, 0.0, sp, P)
    v = out[0, 0]
    assert active[0] and out[0, 1] == pytest.approx(0.0, abs=1e-12)
    # the stopping distance from v, delay included, is exactly what is left before CP_DIST
    assert v * P.delay_s + v * v / (2 * P.brake_accel_m_s2) == pytest.approx(10.0 - 4.0)
    # far from the wall, nothing changes (bit for bit)
    far = _wall_ranges(OFF, 0.0, 60.0)[None, :]
    out2, active2 = limit_velocity(far, OFF, 0.0, sp, P)
    assert not active2[0] and np.array_equal(out2, sp)
    # closer than CP_DIST: no motion towards the wall, nor sideways
    near = _wall_ranges(OFF, 0.0, 3.0)[None, :]
    out3, _ = limit_velocity(near, OFF, 0.0, sp, P)
    assert np.all(out3 == 0.0)
    side = np.array([[0.0, 2.0]])
    out4, _ = limit_velocity(near, OFF, 0.0, side, P)
    assert np.all(out4 == 0.0)  # the wall 3.2 m away at 22.5 deg is ahead of the slide (PX4)
    # backing off (where no beam looks: allowed with CP_GO_NO_DATA) is never limited
    back = np.array([[-2.0, 0.5]])
    go = CollisionParams(distance_m=4.0, go_no_data=True)
    out5, active5 = limit_velocity(near, OFF, 0.0, back, go)
    assert not active5[0] and np.array_equal(out5, back)


def _fly_at_wall(params: CollisionParams, speed_m_s: float, lag_s: float, current: bool) -> float:
    """Fly at a wall 60 m ahead; the setpoint takes hold after ``lag_s``, braking at most a."""
    dt = 0.01
    wall_m, v = 60.0, speed_m_s
    pending = [v] * int(round(lag_s / dt))  # setpoints in the delay line
    for _ in range(4000):
        ranges = _wall_ranges(OFF, 0.0, wall_m)[None, :]
        sp = np.array([[speed_m_s, 0.0]])
        now = np.array([[v, 0.0]]) if current else None
        out, _ = limit_velocity(ranges, OFF, 0.0, sp, params, now)
        pending.append(out[0, 0])
        target = pending.pop(0)
        v = max(target, v - params.brake_accel_m_s2 * dt) if target < v else target
        wall_m -= v * dt
    assert v == pytest.approx(0.0, abs=1e-6)
    return wall_m


@pytest.mark.parametrize("speed_m_s", [5.0, 10.0])
def test_flying_at_a_wall_stops_short_of_cp_dist(speed_m_s: float) -> None:
    """Tracking the limited setpoint with the delay and braking assumed, it stops in time."""
    d = 4.0
    for delay_s in (0.0, 0.3, 1.0):
        params = CollisionParams(distance_m=d, delay_s=delay_s, brake_accel_m_s2=3.0)
        # the setpoint holds at once: the self-consistent limit keeps CP_DIST
        assert _fly_at_wall(params, speed_m_s, 0.0, current=False) >= d - 0.06
        # a real delay: the limit from the current velocity keeps CP_DIST ...
        assert _fly_at_wall(params, speed_m_s, delay_s, current=True) >= d - 0.06
    # ... where the self-consistent one, blind to the velocity still being flown, gives way
    params = CollisionParams(distance_m=d, delay_s=1.0, brake_accel_m_s2=3.0)
    assert _fly_at_wall(params, speed_m_s, 1.0, current=False) < d - 0.5


def test_oblique_wall_limits_the_normal_component_and_guidance_bends_away() -> None:
    # a wall on the right, 5 m away; the setpoint 45 deg right of the heading, towards it
    ranges = _wall_ranges(OFF, math.pi / 2, 5.0)[None, :]
    sp = (4.0 * _unit(math.radians(45)))[None, :]
    straight = CollisionParams(distance_m=2.0, delay_s=0.5, guide_angle_rad=0.0)
    out0, active0 = limit_velocity(ranges, OFF, 0.0, sp, straight)
    assert active0[0]
    assert math.atan2(out0[0, 1], out0[0, 0]) == pytest.approx(math.radians(45))  # same direction
    assert np.hypot(*out0[0]) < 4.0
    _assert_beam_limits(ranges, np.zeros(1), out0, straight)
    guided = CollisionParams(distance_m=2.0, delay_s=0.5, guide_angle_rad=math.radians(30))
    out1, active1 = limit_velocity(ranges, OFF, 0.0, sp, guided)
    _assert_beam_limits(ranges, np.zeros(1), out1, guided)
    bent = math.atan2(out1[0, 1], out1[0, 0])
    assert active1[0] and math.radians(45) - math.radians(30) - 1e-9 <= bent < math.radians(45)
    # bending makes more progress along the command than slowing down in its direction
    progress = lambda v: float(v[0] @ _unit(math.radians(45)))  # noqa: E731
    assert progress(out1) > progress(out0)


def test_corridor_narrower_than_twice_cp_dist_stops_forward_motion() -> None:
    d = P.distance_m

    def corridor(half_width_m: float) -> np.ndarray:
        left = _wall_ranges(OFF, -math.pi / 2, half_width_m)
        right = _wall_ranges(OFF, math.pi / 2, half_width_m)
        return np.minimum(left, right)[None, :]

    ahead = np.array([[5.0, 0.0]])
    out, active = limit_velocity(corridor(0.8 * d), OFF, 0.0, ahead, P)
    assert active[0] and np.all(out == 0.0)
    for side in (np.array([[0.0, 2.0]]), np.array([[0.0, -2.0]])):
        assert np.all(limit_velocity(corridor(0.8 * d), OFF, 0.0, side, P).velocity_ne_m_s == 0)
    # wider than 2 CP_DIST: forward motion, slowed by the oblique beams
    wide, _ = limit_velocity(corridor(1.2 * d), OFF, 0.0, ahead, P)
    assert 0.0 < wide[0, 0] < 5.0 and wide[0, 1] == pytest.approx(0.0, abs=1e-12)
    _assert_beam_limits(corridor(1.2 * d), np.zeros(1), wide, P)


def test_no_data_sectors_behind_the_vehicle() -> None:
    ranges = np.full((1, OFF.size), RANGE_MAX_M)
    yaw = 0.3
    plain = CollisionParams(distance_m=4.0, guide_angle_rad=0.0)
    for rel_deg, covered in ((180.0, False), (-120.0, False), (105.0, False), (95.0, True)):
        sp = (2.0 * _unit(yaw + math.radians(rel_deg)))[None, :]
        out, active = limit_velocity(ranges, OFF, yaw, sp, plain)
        if covered:
            assert not active[0] and np.array_equal(out, sp)
        else:
            assert active[0] and np.all(out == 0.0)
            go = CollisionParams(distance_m=4.0, go_no_data=True)
            out_go, active_go = limit_velocity(ranges, OFF, yaw, sp, go)
            assert not active_go[0] and np.array_equal(out_go, sp)
    # guidance bends a setpoint just outside the covered sectors onto the nearest beam
    sp = (2.0 * _unit(yaw + math.radians(-110.0)))[None, :]
    out, active = limit_velocity(ranges, OFF, yaw, sp, P)
    bent = math.atan2(out[0, 1], out[0, 0]) - yaw
    assert active[0] and bent == pytest.approx(math.radians(-90.0))
    assert np.hypot(*out[0]) == pytest.approx(2.0)


@pytest.mark.parametrize("bad", [np.nan, -1.0, np.inf, RANGE_MAX_M + 1.0])
def test_bad_readings_are_no_data(bad: float) -> None:
    ranges = np.full((1, OFF.size), RANGE_MAX_M)
    ranges[0, 4] = bad  # the beam straight ahead
    ahead = np.array([[3.0, 0.0]])
    for go_no_data in (False, True):  # a beam that looks and sees nothing blocks anyway
        params = CollisionParams(distance_m=4.0, go_no_data=go_no_data, guide_angle_rad=0.0)
        out, active = limit_velocity(ranges, OFF, 0.0, ahead, params)
        assert active[0] and np.all(out == 0.0)
    # the bad beam does not limit other directions, not even the neighbouring beam's
    right = (3.0 * _unit(OFF[5]))[None, :]
    out, active = limit_velocity(ranges, OFF, 0.0, right, P)
    assert not active[0] and np.array_equal(out, right)
    # guidance may route around a dead beam to a neighbour that sees free space
    out_g, active_g = limit_velocity(ranges, OFF, 0.0, ahead, P)
    assert active_g[0] and out_g[0] @ ahead[0] > 0.0


def test_reading_at_max_range_is_free_space() -> None:
    ranges = np.full((1, OFF.size), RANGE_MAX_M)
    sp = np.array([[5.0, 0.0]])
    out, active = limit_velocity(ranges, OFF, 0.0, sp, P)
    assert not active[0] and np.array_equal(out, sp)


def test_off_is_the_identity() -> None:
    rng = np.random.default_rng(1)
    ranges = rng.uniform(-5, 120, (50, OFF.size))
    ranges[::7, 3] = np.nan
    sp = rng.normal(0, 5, (50, 2))
    out, active = limit_velocity(ranges, OFF, rng.uniform(-3, 3, 50), sp, CollisionParams())
    assert np.array_equal(out, sp) and not active.any() and out is not sp


@pytest.mark.parametrize("n", [37, 1500])  # the serial and the parallel kernel
def test_batch_equals_per_row_and_respects_every_beam(n: int) -> None:
    rng = np.random.default_rng(n)
    ranges = rng.uniform(0.0, 30.0, (n, OFF.size))
    ranges[rng.random((n, OFF.size)) < 0.05] = np.nan
    yaw = rng.uniform(-math.pi, math.pi, n)
    sp = rng.normal(0.0, 4.0, (n, 2))
    sp[::11] = 0.0
    out, active = limit_velocity(ranges, OFF, yaw, sp, P)
    for i in range(0, n, max(1, n // 60)):
        row, row_active = limit_velocity(ranges[i : i + 1], OFF, yaw[i], sp[i : i + 1], P)
        assert np.array_equal(row[0], out[i]) and row_active[0] == active[i]
    _assert_beam_limits(ranges, yaw, out, P)
    assert np.all(np.hypot(out[:, 0], out[:, 1]) <= np.hypot(sp[:, 0], sp[:, 1]) + 1e-12)
    assert np.array_equal(out[~active], sp[~active])
    assert active.any() and (~active).any()


@pytest.mark.parametrize(
    "field,value",
    [
        ("delay_s", -0.1),
        ("brake_accel_m_s2", 0.0),
        ("guide_angle_rad", 4.0),
        ("distance_m", np.nan),
    ],
)
def test_bad_parameters_are_usage_errors(field: str, value: float) -> None:
    with pytest.raises(UsageError, match=field):
        CollisionParams(**{field: value})  # type: ignore[arg-type]
