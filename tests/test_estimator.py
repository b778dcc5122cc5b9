"""Kalman estimate: fleet == filterpy, tracking, heading across north, GPS dropout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.estimator import EstimatorParams, FleetEstimator, NavEstimator
from fdm.geometry import wrap_pi
from fdm.sensors import CompassParams, GpsParams, GyroParams, SensorSuite
from fdm.vehicle import FleetState


def test_fleet_equals_filterpy() -> None:
    rng = np.random.default_rng(1)
    n = 6
    params = EstimatorParams(accel_sigma_m_s2=1.3)
    singles = [NavEstimator(params) for _ in range(n)]
    fleet = FleetEstimator(n, params)
    n0, e0, y0 = rng.normal(0, 50, n), rng.normal(0, 50, n), rng.uniform(-np.pi, np.pi, n)
    fleet.reset(np.ones(n, bool), n0, e0, y0)
    for i, s in enumerate(singles):
        s.reset(n0[i], e0[i], y0[i])
    for step in range(60):
        dt = float(rng.uniform(0.02, 1.0))
        rate = rng.normal(0, 0.5, n)
        fleet.predict(dt, rate)
        for i, s in enumerate(singles):
            s.predict(dt, rate[i])
        valid = rng.random(n) < 0.7
        zn, ze = rng.normal(0, 50, n), rng.normal(0, 50, n)
        zvn, zve = rng.normal(0, 5, n), rng.normal(0, 5, n)
        with_vel = step % 3 != 0
        if with_vel:
            fleet.update_gps(valid, zn, ze, zvn, zve)
        else:
            fleet.update_gps(valid, zn, ze)
        zy = rng.uniform(-np.pi, np.pi, n)
        fleet.update_compass(zy)
        for i, s in enumerate(singles):
            if valid[i]:
                s.update_gps(
                    zn[i], ze[i], zvn[i] if with_vel else None, zve[i] if with_vel else None
                )
            s.update_compass(zy[i])
    for i, s in enumerate(singles):
        np.testing.assert_allclose(fleet.P[i], s.kf.P, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fleet.P_yaw[i], s.kf_yaw.P, rtol=0, atol=1e-9)
        assert fleet.north_m[i] == pytest.approx(s.north_m, abs=1e-9)
        assert fleet.east_m[i] == pytest.approx(s.east_m, abs=1e-9)
        assert fleet.velocity_north_m_s[i] == pytest.approx(s.velocity_north_m_s, abs=1e-9)
        assert fleet.velocity_east_m_s[i] == pytest.approx(s.velocity_east_m_s, abs=1e-9)
        assert fleet.yaw_rad[i] == pytest.approx(s.yaw_rad, abs=1e-9)
        assert fleet.gyro_bias_rad_s[i] == pytest.approx(s.gyro_bias_rad_s, abs=1e-9)
        assert fleet.position_sigma_m[i] == pytest.approx(s.position_sigma_m, abs=1e-9)
        assert bool(fleet.converged[i]) == s.converged


def track(kind: str, t: np.ndarray, speed: float = 5.0) -> tuple[np.ndarray, ...]:
    """(north, east, vn, ve, yaw, yaw_rate) of a straight or circular track."""
    if kind == "straight":
        yaw = np.full_like(t, 0.6)
        rate = np.zeros_like(t)
        n, e = speed * t * np.cos(yaw), speed * t * np.sin(yaw)
    else:
        radius = 40.0
        rate = np.full_like(t, speed / radius)
        yaw = rate * t
        n, e = radius * np.sin(yaw), radius * (1 - np.cos(yaw))
    return n, e, speed * np.cos(yaw), speed * np.sin(yaw), wrap_pi(yaw), rate


def fly(kind: str, duration_s: float, dt_s: float, seed: int, dropout=None, agents: int = 8):
    """Run the sensor suite over a track; return (t, truth n/e, estimate n/e, gps n/e, valid)."""
    rng = np.random.default_rng(seed)
    suite = SensorSuite(agents)
    if dropout is not None:
        suite.gps.force_dropout(*dropout)
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    n, e, vn, ve, yaw, rate = track(kind, t)
    out = {k: np.zeros((len(t), agents)) for k in ("est_n", "est_e", "gps_n", "gps_e", "yaw")}
    out["converged"] = np.zeros((len(t), agents), bool)
    valid = np.zeros((len(t), agents), bool)

    def state(k: int) -> FleetState:
        s = FleetState.zeros(agents)
        s.north_m[:], s.east_m[:] = n[k], e[k]
        s.velocity_north_m_s[:], s.velocity_east_m_s[:] = vn[k], ve[k]
        s.yaw_rad[:], s.yaw_rate_rad_s[:] = yaw[k], rate[k]
        return s

    suite.reset(np.ones(agents, bool), state(0), rng)
    gps = suite.gps
    for k in range(1, len(t)):
        # sample the raw GPS with the suite's own noise model for the comparison
        raw = GpsParams().sigma_m * rng.standard_normal((2, agents))
        est = suite.step(state(k), dt_s, t[k], rng)
        out["est_n"][k], out["est_e"][k] = est.north_m, est.east_m
        out["gps_n"][k], out["gps_e"][k] = n[k] + raw[0], e[k] + raw[1]
        out["yaw"][k] = est.yaw_rad
        out["converged"][k] = suite.converged
        valid[k] = est.gps_valid
    assert gps is suite.gps
    return t, n, e, out, valid


@pytest.mark.parametrize("kind", ["straight", "turn"])
def test_tracking_beats_raw_gps(kind: str) -> None:
    t, n, e, out, valid = fly(kind, 60.0, 0.2, seed=4)
    sl = slice(25, None)  # after the first 5 s
    err_est = np.hypot(out["est_n"][sl] - n[sl, None], out["est_e"][sl] - e[sl, None])
    err_gps = np.hypot(out["gps_n"][sl] - n[sl, None], out["gps_e"][sl] - e[sl, None])
    rmse_est = np.sqrt(np.mean(err_est**2))
    rmse_gps = np.sqrt(np.mean(err_gps**2))
    assert valid[1:].all()  # 5 Hz GPS sampled at 5 Hz
    assert rmse_est < 0.75 * rmse_gps, (rmse_est, rmse_gps)
    assert rmse_gps == pytest.approx(1.5 * math.sqrt(2), rel=0.1)


@pytest.mark.parametrize("start_deg", [0.0, 180.0])
def test_heading_crosses_north_and_south_without_jump(start_deg: float) -> None:
    rng = np.random.default_rng(9)
    agents, dt = 16, 0.1
    suite = SensorSuite(agents)
    # swing through start_deg +- 60 deg and back at 0.4 rad/s
    t = np.arange(0.0, 20.0, dt)
    yaw_unwrapped = math.radians(start_deg) + math.radians(60) * np.sin(0.4 * t / (math.pi / 3))
    s = FleetState.zeros(agents)
    s.yaw_rad[:] = wrap_pi(yaw_unwrapped[0])
    suite.reset(np.ones(agents, bool), s, rng)
    prev = suite.estimate.yaw_rad.copy()
    max_jump = max_err = 0.0
    crossings = 0
    for k in range(1, len(t)):
        s.yaw_rad[:] = wrap_pi(yaw_unwrapped[k])
        est = suite.step(s, dt, t[k], rng)
        true_step = yaw_unwrapped[k] - yaw_unwrapped[k - 1]
        jump = np.abs(wrap_pi(est.yaw_rad - prev) - true_step).max()
        rel_now = wrap_pi(est.yaw_rad - math.radians(start_deg))
        rel_prev = wrap_pi(prev - math.radians(start_deg))
        crossings += int(np.sum(np.sign(rel_now) != np.sign(rel_prev)))
        if start_deg == 180.0:
            wrapped_jumps = np.abs(est.yaw_rad - prev) > math.pi  # the stored value wraps
            crossings_wrapped = int(wrapped_jumps.sum())
            assert crossings_wrapped == int(np.sum(np.sign(rel_now) != np.sign(rel_prev)))
        max_jump = max(max_jump, float(jump))
        if t[k] > 2.0:
            max_err = max(max_err, float(np.abs(wrap_pi(est.yaw_rad - s.yaw_rad)).max()))
        prev = est.yaw_rad.copy()
        assert np.all((est.yaw_rad >= -math.pi) & (est.yaw_rad < math.pi))
    assert crossings >= 2 * agents  # every agent's estimate crossed the start heading
    assert math.degrees(max_jump) < 3.0
    assert math.degrees(max_err) < 4.0


def test_gps_dropout_coasts_and_recovers() -> None:
    t, n, e, out, valid = fly("turn", 40.0, 0.2, seed=2, dropout=(15.0, 10.0), agents=32)
    err = np.hypot(out["est_n"] - n[:, None], out["est_e"] - e[:, None]).mean(axis=1)
    assert out["converged"][(t > 0) & (t < 15)].all()
    assert not out["converged"][(t > 20) & (t < 25)].any()  # sigma grew past 3 m coasting
    assert out["converged"][t > 27].all()
    before = (t > 10) & (t < 15)
    during = (t >= 15) & (t < 25)
    assert not valid[during].any() and valid[(t > 25.1)].all()
    assert err[during][-1] > 2 * err[before].mean()  # it grows while coasting on a turn
    assert err[during].max() < 40.0  # but stays bounded (10 s of 5 m/s at 0.125 rad/s)
    after = (t >= 28.0) & (t < 40)  # within 3 s of the fixes coming back
    assert err[after].max() < 1.5 * err[before].mean() + 0.5


def test_fleet_reset_mask_and_converged() -> None:
    f = FleetEstimator(3, EstimatorParams(converged_sigma_m=2.0))
    f.reset(
        np.array([True, False, True]), np.array([1.0, 2, 3]), np.zeros(3), np.array([4.0, 0, -4])
    )
    assert f.north_m.tolist() == [1.0, 0.0, 3.0]
    np.testing.assert_allclose(f.yaw_rad, wrap_pi(np.array([4.0, 0.0, -4.0])))
    assert f.converged.tolist() == [True, False, True]  # never-reset agent 1 knows nothing
    for _ in range(50):
        f.predict(1.0, np.zeros(3))
    assert not f.converged.any()
    for _ in range(5):
        f.predict(0.2, np.zeros(3))
        f.update_gps(
            np.array([True, False, False]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        )
    assert f.converged.tolist() == [True, False, False]


def test_ideal_sensors_give_truth_and_noise_is_seeded() -> None:
    n = 4
    s = FleetState.zeros(n)
    s.north_m[:] = [1.0, 2.0, 3.0, 4.0]
    s.yaw_rad[:] = [3.1, -3.1, 0.0, 1.0]
    ideal = SensorSuite(
        n,
        GpsParams(sigma_m=0.0, velocity_sigma_m_s=0.0),
        CompassParams(0.0),
        GyroParams(0.0, 0.0),
    )
    est = ideal.reset(np.ones(n, bool), s, np.random.default_rng(0))
    assert est.north_m.tolist() == s.north_m.tolist()
    s.north_m += 5.0
    s.yaw_rad[:] = wrap_pi(s.yaw_rad + 0.3)
    kept = est.copy()
    est = ideal.step(s, 1.0, 1.0, np.random.default_rng(0))
    assert est.north_m.tolist() == s.north_m.tolist()
    assert kept.north_m.tolist() == [1.0, 2.0, 3.0, 4.0]  # the copy did not move
    np.testing.assert_array_equal(est.yaw_rad, s.yaw_rad)

    def run(seed: int) -> np.ndarray:
        suite = SensorSuite(n)
        rng = np.random.default_rng(seed)
        suite.reset(np.ones(n, bool), s, rng)
        for k in range(5):
            suite.step(s, 0.5, 0.5 * (k + 1), rng)
        return np.concatenate([suite.estimate.north_m, suite.estimate.yaw_rad])

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_from_env_config() -> None:
    from fdm.config import make_config

    suite = SensorSuite.from_config(make_config("default"), 2)
    assert suite.gps.params.sigma_m == 1.5 and not suite.ideal_position
    paper = SensorSuite.from_config(make_config("paper"), 2)
    assert paper.ideal_position and paper.ideal_heading


def test_bad_params() -> None:
    with pytest.raises(UsageError):
        EstimatorParams(accel_sigma_m_s2=-1.0)
    with pytest.raises(UsageError):
        FleetEstimator(0)


def test_noiseless_gps_with_forced_dropout_coasts() -> None:
    n = 2
    suite = SensorSuite(n, GpsParams(sigma_m=0.0, velocity_sigma_m_s=0.0), CompassParams(0.0),
                        GyroParams(0.0, 0.0))  # fmt: skip
    suite.gps.force_dropout(2.0, 3.0)
    assert not suite.ideal_position
    rng = np.random.default_rng(0)
    s = FleetState.zeros(n)
    s.velocity_north_m_s[:] = 5.0
    suite.reset(np.ones(n, bool), s, rng)
    for k in range(1, 8):
        s.north_m[:] = 5.0 * k
        s.velocity_north_m_s[:] = 5.0 if k < 3 else 0.0  # it stops during the dropout
        if k >= 3:
            s.north_m[:] = 10.0
        est = suite.step(s, 1.0, float(k), rng)
        if k == 4:
            assert not est.gps_valid.any() and est.north_m[0] > 15.0  # coasting at 5 m/s
    assert est.gps_valid.all() and est.north_m[0] == pytest.approx(10.0, abs=1e-3)
