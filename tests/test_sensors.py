"""Range finders, GPS timing/dropouts/noise, compass and gyro models."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.geometry import ObstacleIndex
from fdm.sensors import (
    RANGE_AHEAD_INDEX,
    RANGE_FINDER_ELEVATIONS_RAD,
    RANGE_FINDER_OFFSETS_RAD,
    RANGE_MAX_M,
    CompassModel,
    CompassParams,
    GpsModel,
    GpsParams,
    GyroModel,
    GyroParams,
    RangeFinders,
)


def test_beam_layout() -> None:
    assert RANGE_FINDER_OFFSETS_RAD.shape == (9,)
    assert RANGE_FINDER_OFFSETS_RAD[RANGE_AHEAD_INDEX] == 0.0
    assert math.degrees(RANGE_FINDER_OFFSETS_RAD[0]) == pytest.approx(-90.0)
    assert math.degrees(RANGE_FINDER_OFFSETS_RAD[-1]) == pytest.approx(90.0)
    assert RANGE_MAX_M == 100.0
    np.testing.assert_allclose(np.rad2deg(RANGE_FINDER_ELEVATIONS_RAD), [-30, -15, 15, 30])


def test_range_finders_left_is_counter_clockwise_and_noise_clipped() -> None:
    # a wall 20 m to the west of an agent heading north: the left beam (index 0) sees it
    wall = np.array([[-50.0, -20.0, 50.0, -20.0]])
    pack = ObstacleIndex.build(wall, (-100.0, -100.0, 100.0, 100.0))
    z = np.zeros(1)
    r = RangeFinders().measure(pack, 0, z, z, z)
    assert r.shape == (1, 9)
    assert r[0, 0] == pytest.approx(20.0)
    assert r[0, 1] == pytest.approx(20.0 / math.cos(math.radians(22.5)))
    assert np.all(r[0, 4:] == 100.0)
    noisy = RangeFinders(noise_sigma_m=2.0)
    rng = np.random.default_rng(0)
    agents = np.zeros(2000)
    rn = noisy.measure(pack, 0, agents, agents, agents, rng)
    assert rn.max() <= 100.0 and rn.min() >= 0.0
    assert np.std(rn[:, 0]) == pytest.approx(2.0, rel=0.1)
    assert np.mean(rn[:, 0]) == pytest.approx(20.0, abs=0.2)
    with pytest.raises(ValueError):
        noisy.measure(pack, 0, z, z, z)
    with pytest.raises(UsageError):
        RangeFinders(noise_sigma_m=-1.0)


def test_gps_rate_at_50_hz_calls() -> None:
    gps = GpsModel(3, GpsParams(rate_hz=5.0))
    rng = np.random.default_rng(0)
    z = np.zeros(3)
    valid = [gps.measure(z, z, z, z, k * 0.02, rng).valid for k in range(500)]  # 10 s
    counts = np.sum(valid, axis=0)
    assert counts.tolist() == [50, 50, 50]
    first = np.flatnonzero(np.array(valid)[:, 0])[:3]
    assert first.tolist() == [0, 10, 20]


def test_gps_slower_caller_gets_a_fix_every_call() -> None:
    gps = GpsModel(2)
    rng = np.random.default_rng(0)
    z = np.zeros(2)
    assert all(gps.measure(z, z, z, z, float(k), rng).valid.all() for k in range(20))


def test_gps_noise_statistics() -> None:
    n = 20000
    gps = GpsModel(n, GpsParams(sigma_m=1.5, velocity_sigma_m_s=0.1))
    fix = gps.measure(np.full(n, 10.0), np.zeros(n), np.full(n, 5.0), np.zeros(n), 0.0,
                      np.random.default_rng(1))  # fmt: skip
    assert np.std(fix.north_m) == pytest.approx(1.5, rel=0.03)
    assert np.mean(fix.north_m) == pytest.approx(10.0, abs=0.05)
    assert np.std(fix.velocity_north_m_s) == pytest.approx(0.1, rel=0.03)
    assert abs(np.corrcoef(fix.north_m, fix.east_m)[0, 1]) < 0.03


def test_forced_dropout_window_and_mask() -> None:
    gps = GpsModel(2, GpsParams(rate_hz=10.0))
    gps.force_dropout(1.0, 0.5, mask=np.array([True, False]))
    rng = np.random.default_rng(0)
    z = np.zeros(2)
    t = np.arange(0, 30) * 0.1
    valid = np.array([gps.measure(z, z, z, z, float(tt), rng).valid for tt in t])
    inside = (t >= 1.0 - 1e-9) & (t < 1.5 - 1e-9)
    assert not valid[inside, 0].any()
    assert valid[~inside, 0].all()
    assert valid[:, 1].all()


def test_random_dropouts_duty_cycle() -> None:
    n = 400
    gps = GpsModel(n, GpsParams(rate_hz=10.0, dropout_rate_per_s=0.05, dropout_mean_s=5.0))
    rng = np.random.default_rng(5)
    z = np.zeros(n)
    valid = np.array([gps.measure(z, z, z, z, k * 0.1, rng).valid for k in range(3000)])
    # alternating renewal: up ~ Exp(mean 20 s), down ~ Exp(mean 5 s) -> 80 % availability
    assert valid[500:].mean() == pytest.approx(0.8, abs=0.04)


def test_compass_wraps_and_gyro_bias_is_constant_per_agent() -> None:
    rng = np.random.default_rng(2)
    yaw = np.full(5000, math.pi - 1e-3)
    meas = CompassModel(CompassParams(math.radians(2.0))).measure(yaw, rng)
    assert np.all((meas >= -math.pi) & (meas < math.pi))
    err = (meas - yaw + math.pi) % (2 * math.pi) - math.pi
    assert np.std(err) == pytest.approx(math.radians(2.0), rel=0.05)
    gyro = GyroModel(2000, GyroParams(sigma_rad_s=0.01, bias_sigma_rad_s=0.02))
    gyro.reset(np.ones(2000, bool), rng)
    bias = gyro.bias_rad_s.copy()
    assert np.std(bias) == pytest.approx(0.02, rel=0.1)
    samples = np.array([gyro.measure(np.zeros(2000), rng) for _ in range(200)])
    np.testing.assert_allclose(samples.mean(axis=0), bias, atol=0.004)
    # reset of a subset redraws only those
    mask = np.zeros(2000, bool)
    mask[:10] = True
    gyro.reset(mask, rng)
    assert np.array_equal(gyro.bias_rad_s[10:], bias[10:])
    assert not np.array_equal(gyro.bias_rad_s[:10], bias[:10])


def test_bad_params() -> None:
    with pytest.raises(UsageError):
        GpsParams(rate_hz=0.0)
    with pytest.raises(UsageError):
        GpsParams(sigma_m=-1.0)
    with pytest.raises(UsageError):
        CompassParams(sigma_rad=float("nan"))


def test_range_finders_3d_set() -> None:
    from fdm.geometry import PackedIndex, PackedIndex3D
    from fdm.world import Building, World

    # a 50 m tall slab 30 m ahead of an agent at 40 m heading north
    slab = Building((np.array([[30.0, -200], [40, -200], [40, 200], [30, 200]]),), 50.0)
    world = World((slab,), (-100.0, -300.0, 100.0, 300.0))
    finders = RangeFinders()
    z = np.zeros(1)
    r3 = finders.measure_3d(PackedIndex3D.build([world]), 0, z, z, np.array([40.0]), z)
    assert r3.shape == (1, 9, 4)
    ahead = r3[0, RANGE_AHEAD_INDEX]
    el = RANGE_FINDER_ELEVATIONS_RAD
    # down 30/15 deg: the wall (z = 40 - 30 tan(el) > 0); up 15 deg: the wall (z = 48 < 50);
    # up 30 deg: over the slab (z = 57 > 50), nothing else within 100 m
    expected = [30 / math.cos(e) for e in el[:3]] + [100.0]
    np.testing.assert_allclose(ahead, expected, atol=1e-9)
    # the horizontal set on the same world agrees with the wall distance
    pack = PackedIndex.from_worlds([world], altitude_m=40.0)
    assert finders.measure(pack, 0, z, z, z)[0, RANGE_AHEAD_INDEX] == pytest.approx(30.0)
    # left beam (-90 deg) points west along the slab: nothing
    assert r3[0, 0].tolist() == [80.0, 100.0, 100.0, 100.0]  # -30 deg sees the ground


# --------------------------------------------------------------------------------------
# the single-vehicle stack (fdm.sensor_stack) and the backend table
# --------------------------------------------------------------------------------------


def _box_stack(noise: bool = False):  # type: ignore[no-untyped-def]
    from fdm.multirotor import KinematicMultirotor
    from fdm.sensor_stack import VehicleSensors, WrongReadings
    from fdm.world import Building, World

    ring = np.array([[50.0, -10.0], [50.0, 10.0], [70.0, 10.0], [70.0, -10.0]])
    world = World((Building((ring,), 30.0),), (-200.0, -200.0, 200.0, 200.0), kind="custom")
    wrong = WrongReadings(1.0, (5.0, -8.0), 0.5)
    stack = VehicleSensors(world, np.random.default_rng(3), noise=noise, wrong=wrong)
    vehicle = KinematicMultirotor(dt_s=0.02)
    truth = vehicle.reset(0.0, 0.0, 0.0, altitude_m=10.0)
    stack.reset(truth)
    return stack, vehicle, truth


def test_vehicle_sensors_failures_act_on_the_samples() -> None:
    from fdm.sensor_stack import SensorFailures

    stack, vehicle, truth = _box_stack(noise=True)
    r = stack.step(truth, 0.02, 0.02)
    assert r.ranges_m[RANGE_AHEAD_INDEX] == pytest.approx(50.0, abs=1e-6)
    assert r.nearest_obstacle_m == pytest.approx(50.0, abs=1e-6)
    assert r.gps_fix and r.gps is not None and r.gps_age_s == 0.0 and r.range_finder_ok
    first_fix = r.gps
    vehicle.set_velocity_ned(2.0, 0.0, 0.0, 0.0)
    t = 0.02
    for _ in range(50):  # 1 s: five new fixes, all the first one again
        t += 0.02
        truth = vehicle.step(0.02)
        r = stack.step(truth, 0.02, t, SensorFailures(gps="stuck", ranges="stuck"))
    assert r.gps == first_fix and r.gps_age_s < 0.2 + 1e-9
    assert r.ranges_m[RANGE_AHEAD_INDEX] == pytest.approx(50.0, abs=1e-6)  # stuck at the start
    assert r.nearest_obstacle_m < 49.0  # the truth moved on
    r = stack.step(truth, 0.02, t + 0.02, SensorFailures(gps="off", ranges="off"))
    assert not r.gps_fix and not r.range_finder_ok and np.isnan(r.ranges_m).all()
    r = stack.step(truth, 0.02, t + 0.04, SensorFailures(ranges="wrong"))
    np.testing.assert_array_equal(r.ranges_m, np.full(9, 0.5))
    with pytest.raises(ValueError, match="compass"):
        SensorFailures(compass="wrong")


def test_vehicle_sensors_same_seed_same_samples() -> None:
    a, va, ta = _box_stack(noise=True)
    b, vb, tb = _box_stack(noise=True)
    for k in range(1, 30):
        ra, rb = a.step(ta, 0.02, 0.02 * k), b.step(tb, 0.02, 0.02 * k)
        assert ra.est_north_m == rb.est_north_m and ra.est_yaw_rad == rb.est_yaw_rad
    assert ra.est_north_m != 0.0  # the noise reached the estimate


def test_multirotor_backends_by_name_match_the_sim_choices() -> None:
    from autopilot import FDM_CHOICES
    from fdm.multirotor import MULTIROTORS, KinematicMultirotor, make_multirotor

    assert sorted(MULTIROTORS) == sorted(FDM_CHOICES)
    vehicle = make_multirotor("kinematic")
    assert isinstance(vehicle, KinematicMultirotor) and vehicle.dt_s == 0.02
    with pytest.raises(UsageError, match="allowed jsbsim, kinematic"):
        make_multirotor("nope")
