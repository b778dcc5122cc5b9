"""Acceptance tests of the JSBSim multirotor backend (issue 3); the whole file runs in seconds."""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.geometry import wrap_pi
from fdm.jsbsim_backend import JSBSimFleet, JSBSimMultirotor, quiet_fds
from fdm.multirotor import FlightPhase, KinematicMultirotor, Multirotor
from fdm.vehicle import FlightBackend, make_backend

CRUISE_ALT_M = 90.0
CRUISE_SPEED_M_S = 5.0


@pytest.fixture()
def cruiser() -> JSBSimMultirotor:
    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    yield v
    v.close()


def test_load_is_quiet_and_state_is_si(capfd):
    v = JSBSimMultirotor()
    assert isinstance(v, Multirotor)
    assert v._fdm is None  # the constructor does no I/O
    assert v.state.landed and v.state.phase is FlightPhase.LANDED
    s = v.reset(12.0, -7.0, 2.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    out, err = capfd.readouterr()
    assert out == "" and err == ""  # JSBSim's C++ start-up chatter is redirected
    assert s.phase is FlightPhase.CRUISE and not s.landed
    assert s.altitude_m == pytest.approx(CRUISE_ALT_M, abs=1e-3)
    assert (s.north_m, s.east_m) == pytest.approx((12.0, -7.0), abs=1e-6)
    assert s.yaw_rad == pytest.approx(2.0, abs=1e-6)
    assert s.ground_speed_m_s == pytest.approx(CRUISE_SPEED_M_S, rel=1e-6)
    assert s.velocity_east_m_s == pytest.approx(CRUISE_SPEED_M_S * math.sin(2.0), rel=1e-6)
    s = v.step(10.0)
    assert s.time_s == pytest.approx(10.0)
    # Flies along its heading in metres: 10 s at 5 m/s from (12, -7) toward yaw 2 rad.
    assert s.north_m == pytest.approx(12.0 + 50.0 * math.cos(2.0), abs=1.5)
    assert s.east_m == pytest.approx(-7.0 + 50.0 * math.sin(2.0), abs=1.5)


def test_altitude_and_speed_hold_over_five_minutes_of_random_headings(cruiser):
    rng = np.random.default_rng(7)
    cmd = 0.0
    alts, steady_speeds = [], []
    for k in range(300):  # 5 simulated minutes, 1 s control period
        if k % 10 == 0:  # a new heading every 10 s, up to 45 deg away per 1 s step
            cmd = wrap_pi(cmd + rng.uniform(-math.pi, math.pi))
        s = cruiser.state
        step_cmd = s.yaw_rad + max(-math.pi / 4, min(math.pi / 4, wrap_pi(cmd - s.yaw_rad)))
        cruiser.set_cruise(step_cmd, CRUISE_SPEED_M_S, CRUISE_ALT_M)
        s = cruiser.step(1.0)
        alts.append(s.altitude_m)
        if k % 10 >= 6:  # steady: the turn is long over
            steady_speeds.append(s.ground_speed_m_s)
    assert max(abs(a - CRUISE_ALT_M) for a in alts) <= 2.0
    assert all(abs(v - CRUISE_SPEED_M_S) <= 0.1 * CRUISE_SPEED_M_S for v in steady_speeds)


def heading_step(v: JSBSimMultirotor, step_rad: float) -> tuple[np.ndarray, np.ndarray]:
    v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    v.step(2.0)
    v.set_cruise(step_rad, CRUISE_SPEED_M_S, CRUISE_ALT_M)
    t, yaw = [], []
    for _ in range(300):
        s = v.step(0.02)
        t.append(s.time_s - 2.0)
        yaw.append(s.yaw_rad)
    return np.array(t), np.unwrap(np.array(yaw))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_ninety_degree_heading_step_settles_without_overshoot(sign):
    v = JSBSimMultirotor()
    target = sign * math.pi / 2
    t, yaw = heading_step(v, target)
    err = np.abs(yaw - target)
    outside = np.flatnonzero(err > math.radians(5.0))
    settle_s = t[outside[-1] + 1]
    assert settle_s <= 3.0  # documented: about 2.3 s
    overshoot = max(0.0, float(np.max(sign * yaw) - math.pi / 2)) / (math.pi / 2)
    assert overshoot <= 0.10
    rate = np.abs(np.diff(yaw)) / 0.02
    assert rate.max() <= v.limits.max_yaw_rate_rad_s * 1.15  # rate limit, small transient


def test_takeoff_hold_and_land():
    v = JSBSimMultirotor()
    s = v.reset(5.0, 6.0, 1.0)
    assert s.landed and s.phase is FlightPhase.LANDED
    assert s.altitude_m == pytest.approx(0.0, abs=0.02)
    s = v.step(2.0)  # motors idle: it stays put
    assert s.landed and s.altitude_m < 0.02
    v.takeoff(CRUISE_ALT_M)
    climb = []
    for _ in range(120):
        s = v.step(1.0)
        climb.append(-s.velocity_down_m_s)
        if s.phase is FlightPhase.HOLD:
            break
    assert s.phase is FlightPhase.HOLD and not s.landed
    assert max(climb) <= v.limits.takeoff_speed_m_s + 0.3
    s = v.step(10.0)
    assert s.altitude_m == pytest.approx(CRUISE_ALT_M, abs=0.5)
    assert math.hypot(s.north_m - 5.0, s.east_m - 6.0) < 0.5
    assert s.yaw_rad == pytest.approx(1.0, abs=0.02)
    v.land()
    descent = []
    for _ in range(200):
        s = v.step(1.0)
        descent.append(s.velocity_down_m_s)
        if s.landed:
            break
    assert s.landed and s.phase is FlightPhase.LANDED
    assert s.altitude_m < 0.05
    assert max(descent) <= v.limits.max_descent_rate_m_s + 0.3
    assert math.hypot(s.north_m - 5.0, s.east_m - 6.0) < 0.5
    assert s.battery_remaining < 1.0
    battery = s.battery_remaining
    s = v.step(5.0)
    assert s.landed and s.battery_remaining == battery  # motors idle drain nothing


def test_velocity_and_position_setpoints(cruiser):
    cruiser.set_velocity_ned(2.0, -3.0, -1.0, yaw_rad=-1.0)
    s = cruiser.step(8.0)
    assert s.phase is FlightPhase.VELOCITY
    assert (s.velocity_north_m_s, s.velocity_east_m_s) == pytest.approx((2.0, -3.0), abs=0.15)
    assert s.velocity_down_m_s == pytest.approx(-1.0, abs=0.15)
    assert s.yaw_rad == pytest.approx(-1.0, abs=0.02)
    cruiser.set_velocity_ned(0.0, 0.0, 0.0, yaw_rad=None, yaw_rate_rad_s=0.3)
    s = cruiser.step(6.0)
    assert s.yaw_rate_rad_s == pytest.approx(0.3, abs=0.05)
    target = (s.north_m + 20.0, s.east_m - 10.0, 80.0)
    cruiser.set_position_ned(*target, yaw_rad=0.5)
    s = cruiser.step(40.0)
    assert s.phase is FlightPhase.POSITION
    assert (s.north_m, s.east_m, s.altitude_m) == pytest.approx(target, abs=0.3)
    assert s.yaw_rad == pytest.approx(0.5, abs=0.02)
    assert s.ground_speed_m_s < 0.2


def test_wind_is_held_against_and_turbulence_is_seeded():
    v = JSBSimMultirotor(wind_ned_m_s=(-6.0, 3.0, 0.0))
    v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    s = v.step(30.0)
    assert s.ground_speed_m_s == pytest.approx(CRUISE_SPEED_M_S, rel=0.05)
    assert abs(s.altitude_m - CRUISE_ALT_M) < 1.0

    def flight(seed: int) -> tuple[float, float, float]:
        w = JSBSimMultirotor(turbulence="severe", seed=seed)
        w.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
        s = w.step(20.0)
        assert abs(s.altitude_m - CRUISE_ALT_M) < 2.0
        return s.north_m, s.east_m, s.altitude_m

    a, b, c = flight(1), flight(1), flight(2)
    assert a == b  # same seed, same flight
    assert a != c  # the turbulence really acts
    calm = JSBSimMultirotor()
    calm.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    assert calm.step(20.0).east_m != a[1]


def test_reset_is_fast_and_repeatable(cruiser):
    cruiser.set_cruise(1.0, CRUISE_SPEED_M_S, CRUISE_ALT_M)
    first = cruiser.step(5.0)
    times = []
    for _ in range(200):
        t0 = time.perf_counter()
        cruiser.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) <= 1e-3
    cruiser.set_cruise(1.0, CRUISE_SPEED_M_S, CRUISE_ALT_M)
    assert cruiser.step(5.0) == first  # reset restores the controls: identical flight


def test_env_step_overhead_vs_bare_run(cruiser):
    """Thread CPU time (preemption on a busy machine excluded), median of adjacent pairs."""
    fdm = cruiser._fdm
    steps = int(round(1.0 / cruiser.dt_s))
    env_s, bare_s = [], []
    for rep in range(40):
        t0 = time.thread_time()
        cruiser.set_cruise(0.3 * rep, CRUISE_SPEED_M_S, CRUISE_ALT_M)
        cruiser.step(1.0)
        env_s.append(time.thread_time() - t0)
        t0 = time.thread_time()
        for _ in range(steps):
            fdm.run()
        bare_s.append(time.thread_time() - t0)
    ratios = [e / b for e, b in zip(env_s, bare_s, strict=True)]
    assert statistics.median(ratios) <= 1.3


def test_fleet_backend_contract():
    fleet = make_backend("jsbsim", 3, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S, seed=4)
    assert isinstance(fleet, JSBSimFleet) and isinstance(fleet, FlightBackend)
    mask = np.ones(3, dtype=bool)
    s = fleet.reset(mask, np.array([0.0, 10.0, 20.0]), np.zeros(3), np.array([0.0, 1.0, -2.0]))
    assert s.altitude_m == pytest.approx(np.full(3, CRUISE_ALT_M), abs=1e-3)
    assert s.yaw_rad == pytest.approx([0.0, 1.0, -2.0], abs=1e-6)
    cmd = np.array([0.5, 1.0, -2.5])
    for _ in range(5):
        s = fleet.step(cmd, 1.0)
    assert s.yaw_rad == pytest.approx(cmd, abs=math.radians(2))
    assert np.hypot(s.velocity_north_m_s, s.velocity_east_m_s) == pytest.approx(
        np.full(3, CRUISE_SPEED_M_S), rel=0.1
    )
    assert np.all(np.abs(s.altitude_m - CRUISE_ALT_M) < 2.0)
    before = s.copy()
    s = fleet.reset(
        np.array([False, True, False]), np.full(3, 100.0), np.full(3, 50.0), np.zeros(3)
    )
    assert (s.north_m[1], s.east_m[1], s.yaw_rad[1]) == pytest.approx((100.0, 50.0, 0.0))
    assert s.north_m[0] == before.north_m[0] and s.north_m[2] == before.north_m[2]
    fleet.close()


def test_fleet_same_seed_same_rollout_with_turbulence():
    def rollout(seed: int) -> np.ndarray:
        fleet = make_backend("jsbsim", 2, turbulence="moderate", wind_east_m_s=2.0, seed=seed)
        mask = np.ones(2, dtype=bool)
        out = []
        for _ in range(2):  # two episodes: the second reset draws new turbulence
            fleet.reset(mask, np.zeros(2), np.zeros(2), np.array([0.0, 1.0]))
            for k in range(4):
                s = fleet.step(np.array([0.3 * k, -0.3 * k]), 1.0)
                out.append(np.stack([s.north_m, s.east_m, s.yaw_rad]).copy())
        return np.array(out)

    a, b, c = rollout(3), rollout(3), rollout(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a[:4], a[4:])  # episodes differ (advanced seed), deterministically


def test_offboard_climb_from_the_ground_and_descent_onto_it():
    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0)
    v.set_velocity_ned(0.0, 0.0, 0.0, yaw_rad=None)  # no climb: stays landed
    s = v.step(2.0)
    assert s.landed and s.altitude_m < 0.02
    v.set_velocity_ned(1.0, 0.0, -2.0, yaw_rad=0.0)
    s = v.step(5.0)
    assert not s.landed and s.phase is FlightPhase.VELOCITY
    assert s.altitude_m > 5.0 and s.velocity_down_m_s == pytest.approx(-2.0, abs=0.2)
    v.set_velocity_ned(0.0, 0.0, 1.0, yaw_rad=None)
    for _ in range(40):
        s = v.step(0.5)
        if s.landed:
            break
    assert s.landed and s.phase is FlightPhase.LANDED and s.altitude_m < 0.05


def test_close_and_reopen():
    with JSBSimMultirotor() as v:
        v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
        a = v.step(3.0)
    assert v._fdm is None
    with pytest.raises(UsageError):
        v.step(1.0)
    v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
    assert v.step(3.0) == a  # a reload flies the same as before
    v.close()


def test_kinematic_multirotor_tracks_the_jsbsim_one():
    """The fast stand-in used by autopilot tests flies like the JSBSim vehicle."""

    def track(v: Multirotor) -> np.ndarray:
        v.reset(0.0, 0.0, 0.0, altitude_m=CRUISE_ALT_M, speed_m_s=CRUISE_SPEED_M_S)
        rng = np.random.default_rng(0)
        cmd, out = 0.0, []
        for k in range(60):
            if k % 5 == 0:
                cmd += rng.uniform(-math.pi / 4, math.pi / 4)
            v.set_cruise(cmd, CRUISE_SPEED_M_S, CRUISE_ALT_M)
            s = v.step(1.0)
            out.append((s.north_m, s.east_m, s.yaw_rad))
        return np.array(out)

    a, b = track(JSBSimMultirotor()), track(KinematicMultirotor())
    assert np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]).max() < 3.0
    heading_err = np.abs((a[:, 2] - b[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    assert np.degrees(heading_err).mean() < 1.0


def test_bad_options_raise_usage_error():
    with pytest.raises(UsageError):
        JSBSimMultirotor(dt_s=0.02)
    with pytest.raises(UsageError):
        JSBSimMultirotor(turbulence="extreme")
    with pytest.raises(UsageError):
        JSBSimMultirotor(wind_ned_m_s=(1.0, float("nan"), 0.0))
    with pytest.raises(UsageError):
        JSBSimFleet(0)
    with pytest.raises(UsageError, match="turbulance"):
        make_backend("jsbsim", 1, turbulance="light")
    make_backend("jsbsim", 1, turn_time_constant_s=0.3).close()  # kinematic-only: ignored
    v = JSBSimMultirotor()
    with pytest.raises(UsageError):
        v.step(1.0)  # before reset


def test_quiet_fds_restores_descriptors(capfd):
    import os

    with quiet_fds():
        os.write(1, b"hidden\n")
    os.write(1, b"shown\n")
    out, _ = capfd.readouterr()
    assert out == "shown\n"
