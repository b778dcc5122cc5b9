"""The navigation control step for the kinematic vehicle as one numba call.

``NavCore.step`` composes the flight backend, the sensor suite (GPS, gyro, compass and
the ``FleetEstimator``), the ray queries, the observation and the reward, each a
vectorised numpy object: that reference path serves every backend and every option. On
one agent it costs ~200 us, almost all of it the overhead of ~150 numpy calls on
1-element arrays. For the kinematic vehicle this module runs the same arithmetic per
agent in one kernel (``prange`` over agents for big batches).

It is the same step, not a second model: the random numbers are still drawn by the
caller from its ``numpy.random.Generator``, in the reference path's order and shapes
(:func:`draw_noise`), and every expression repeats the reference's operations in the
reference's order, so both paths fly the same trajectories, step for step
(``tests/test_env.py`` checks states, observations and outcomes for equality). Only the
transcendental functions numpy evaluates with its own SIMD code (``exp`` in the reward,
``arctan2`` in the bearing, ``expm1`` in the GPS dropout draw) can differ in the last
bit of a float64, which the float32 observation practically never sees.

Collision prevention (``fdm.collision``) runs inside the step too: the limiter's own
per-agent kernel on the readings, estimated heading and velocity the reference path
gives it, then the kinematic vehicle's speed state (``vehicle._speed_turn_agent``), so
``collision.enabled`` keeps the fast path (``tests/test_collision_fused.py``: both paths
fly the same trajectories and limited speeds).

What the fused step does not cover falls back to the reference path: other backends
(JSBSim), forced GPS dropouts, the geodesic progress reward, privileged entries, the
carrot goal and the revisit memory (``NavCore.fused_ok``).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numba as nb
import numpy as np

from fdm.collision import _limit_agent, beam_geometry
from fdm.geometry import PARALLEL_MIN_AGENTS, _cast_rays_agent, _crosses_agent, _nearest_agent
from fdm.geometry import wrap_pi_nb as _wrap
from fdm.vehicle import _body as _lagged_turn_agent
from fdm.vehicle import _speed_turn_agent

_PI = math.pi
_TWO_PI = 2.0 * math.pi

# float parameters, by index into ``par``
(
    P_DT,
    P_SPEED,
    P_SUBSTEP_S,
    P_TAU,
    P_RATE_MAX,
    P_MAX_TURN,
    P_GPS_SIGMA,
    P_GPS_VEL_SIGMA,
    P_GPS_PERIOD,
    P_DROPOUT_RATE,
    P_COMPASS_SIGMA,
    P_GYRO_SIGMA,
    P_QA,
    P_QB,
    P_QC,
    P_Q_YAW,
    P_Q_BIAS,
    P_VAR_GPS,
    P_VAR_GPS_VEL,
    P_VAR_COMPASS,
    P_RANGE_MAX,
    P_RANGE_SIGMA,
    P_PROXIMITY,
    P_COLLISION,
    P_GOAL_RADIUS,
    P_DIST_NORM,
    P_SIGMA,
    P_TRANSITION,
    P_ALPHA,
    P_BETA,
    P_OBSTACLE,
    P_R_FREE,
    P_R_STEP,
    P_R_SUCCESS,
    P_R_CRASH,
    P_R_LEAVE,
    P_ALTITUDE,
    P_GYRO_BIAS_SIGMA,
    P_VAR_VEL0,
    P_VAR_BIAS0,
    N_PAR,
) = range(41)

# integer parameters, by index into ``ipar``
(I_LAGGED, I_SUBSTEPS, I_AHEAD, I_MAX_STEPS, I_IDEAL_POS, I_IDEAL_HEAD, I_COLLISION,
 N_IPAR) = range(8)  # fmt: skip


def pack_params(
    cfg: Any,
    backend: Any,
    sensors: Any,
    offsets_rad: np.ndarray,
    ahead: int,
    proximity_m: float,
    collision: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(par, ipar, beam offsets) for :func:`fused_step` from the reference path's objects.

    The beam offsets are (K, 2) cosines and sines, as ``geometry.cast_rays`` turns them.
    ``collision`` (a ``fdm.collision.CollisionParams``, None = off) switches the limiter
    on; its arrays travel separately (:func:`pack_collision`).
    """
    from fdm.estimator import _cv_q

    dt = float(cfg.control_period_s)
    kp = backend.params
    gp, cp, yp = sensors.gps.params, sensors.compass.params, sensors.gyro.params
    ep = sensors.filter.params
    rw = cfg.reward
    h = dt / kp.substeps
    qa, qb, qc = _cv_q(ep.accel_sigma_m_s2**2, dt)
    par = np.zeros(N_PAR)
    par[P_DT] = dt
    par[P_SPEED] = backend.speed_m_s
    par[P_SUBSTEP_S] = h
    par[P_TAU] = max(kp.turn_time_constant_s, h)
    par[P_RATE_MAX] = kp.max_yaw_rate_rad_s
    par[P_MAX_TURN] = cfg.max_turn_rad
    par[P_GPS_SIGMA] = gp.sigma_m
    par[P_GPS_VEL_SIGMA] = gp.velocity_sigma_m_s
    par[P_GPS_PERIOD] = 1.0 / gp.rate_hz
    par[P_DROPOUT_RATE] = gp.dropout_rate_per_s
    par[P_COMPASS_SIGMA] = cp.sigma_rad
    par[P_GYRO_SIGMA] = yp.sigma_rad_s
    par[P_QA], par[P_QB], par[P_QC] = qa, qb, qc
    par[P_Q_YAW] = ep.var(ep.gyro_sigma_rad_s) * dt**2
    par[P_Q_BIAS] = ep.gyro_bias_walk_rad_s2**2 * dt
    par[P_VAR_GPS] = ep.var(ep.gps_sigma_m)
    par[P_VAR_GPS_VEL] = ep.var(ep.gps_velocity_sigma_m_s)
    par[P_VAR_COMPASS] = ep.var(ep.compass_sigma_rad)
    par[P_RANGE_MAX] = cfg.range_max_m
    par[P_RANGE_SIGMA] = cfg.range_noise_sigma_m
    par[P_PROXIMITY] = proximity_m
    par[P_COLLISION] = cfg.collision_distance_m
    par[P_GOAL_RADIUS] = cfg.goal_radius_m
    par[P_DIST_NORM] = cfg.distance_norm_m
    par[P_SIGMA] = rw.sigma
    par[P_TRANSITION] = rw.transition_scale_m
    par[P_ALPHA] = rw.alpha
    par[P_BETA] = rw.beta
    par[P_OBSTACLE] = rw.obstacle_scale_m
    par[P_R_FREE] = rw.r_free
    par[P_R_STEP] = rw.r_step
    par[P_R_SUCCESS] = rw.r_success
    par[P_R_CRASH] = rw.r_crash
    par[P_R_LEAVE] = rw.r_leave
    par[P_ALTITUDE] = backend.altitude_m
    par[P_GYRO_BIAS_SIGMA] = yp.bias_sigma_rad_s
    par[P_VAR_VEL0] = ep.var(ep.initial_velocity_sigma_m_s)
    par[P_VAR_BIAS0] = ep.gyro_bias_sigma_rad_s**2
    ipar = np.zeros(N_IPAR, dtype=np.int64)
    ipar[I_LAGGED] = kp.turn_time_constant_s > 0.0 or np.isfinite(kp.max_yaw_rate_rad_s)
    ipar[I_SUBSTEPS] = kp.substeps
    ipar[I_AHEAD] = ahead
    ipar[I_MAX_STEPS] = cfg.max_steps
    ipar[I_IDEAL_POS] = sensors.ideal_position
    ipar[I_IDEAL_HEAD] = sensors.ideal_heading
    ipar[I_COLLISION] = bool(collision is not None and collision.enabled)
    off = np.asarray(offsets_rad, dtype=np.float64)
    return par, ipar, np.ascontiguousarray(np.column_stack([np.cos(off), np.sin(off)]))


def pack_collision(
    collision: Any, backend: Any, offsets_rad: np.ndarray, dt_s: float, num_agents: int
) -> tuple[np.ndarray, ...]:
    """The limiter's constants and scratch for :func:`fused_step` (its ``coll`` tuple).

    ``(limiter par, limiter flags, beam geometry, speed-model par)`` as
    ``fdm.collision.limit_velocity`` (given the current velocity) and
    ``KinematicFleet._step_speed`` pack them for a control period ``dt_s``, then per-agent
    scratch: setpoint, current velocity and limited setpoint (N, 2), the speed command
    (N,), and the limiter's per-beam work rows (N, B): valid, speed bound, projection.
    """
    kp = backend.params
    h = dt_s / kp.substeps
    off = np.ascontiguousarray(offsets_rad, dtype=np.float64)
    n, b = int(num_agents), off.size
    vpar = np.array(
        [h, max(kp.turn_time_constant_s, h), kp.max_yaw_rate_rad_s, kp.accel_max_m_s2,
         kp.lateral_accel_max_m_s2]
    )  # fmt: skip
    return (
        collision._packed,
        collision._flags_current,
        beam_geometry(off.tobytes()),
        vpar,
        np.zeros((n, 2)),
        np.zeros((n, 2)),
        np.zeros((n, 2)),
        np.zeros(n),
        np.zeros((n, b), dtype=np.bool_),
        np.zeros((n, b)),
        np.zeros((n, b)),
    )


def draw_noise(
    rng: np.random.Generator, n: int, num_beams: int, sensors: Any, range_sigma_m: float
) -> tuple[np.ndarray, ...]:
    """Random numbers of one step, drawn in the reference path's order and shapes.

    ``GpsModel.measure`` (4 normals per agent; a uniform and an exponential per agent
    with dropouts), ``GyroModel.measure``, ``CompassModel.measure``, then the range
    noise of ``NavCore._sense``. Returns (z, u, dur, ranges): the normals ``z`` (6, N)
    are GPS (rows 0-3), gyro (4) and compass (5).
    """
    gp = sensors.gps.params
    if gp.dropout_rate_per_s > 0.0:
        gps = rng.standard_normal((4, n))
        u = rng.random(n)
        dur = rng.exponential(gp.dropout_mean_s, n) if gp.dropout_mean_s > 0 else np.zeros(n)
        gyro = rng.standard_normal(n)
        compass = rng.standard_normal(n)
        z = np.concatenate([gps, gyro[None], compass[None]])
    else:  # the same normals in one call: a Generator fills arrays one draw after another
        z = rng.standard_normal((6, n))
        u = dur = _zeros(n)
    return z, u, dur, range_noise(rng, range_sigma_m, n, num_beams)


def range_noise(rng: np.random.Generator, sigma_m: float, n: int, num_beams: int) -> np.ndarray:
    """The range noise of ``n`` agents as ``NavCore._sense`` draws it (zeros when off)."""
    if sigma_m > 0:
        return rng.normal(0.0, sigma_m, (n, num_beams))
    return _zeros(n, num_beams)


@functools.lru_cache(maxsize=64)
def _zeros(*shape: int) -> np.ndarray:
    """A shared array of zeros (the draws of a switched-off noise source).

    Writeable, though nothing writes it (the kernels only read their noise): numba types a
    read-only array apart from a writeable one, and would compile every fused kernel once
    more for the settings with the noise sources off.
    """
    return np.zeros(shape)


@nb.njit(cache=True, fastmath=False, inline="always")
def _clip(x, lo, hi):  # type: ignore[no-untyped-def]
    return min(max(x, lo), hi)


@nb.njit(cache=True, fastmath=False)
def _sense_agent(i, row, par, north, east, yaw, e_n, e_e, e_yaw, goal, slot, ranges, obs,
                 z_range, offsets, grid):  # type: ignore[no-untyped-def]  # fmt: skip
    """Range finders of agent ``i`` on its true pose (noise ``z_range[row]``), observation."""
    rmax = par[P_RANGE_MAX]
    _cast_rays_agent(i, ranges, slot, north, east, yaw, offsets, rmax, grid)
    k_beams = offsets.shape[0]
    if par[P_RANGE_SIGMA] > 0:
        for k in range(k_beams):
            ranges[i, k] = _clip(ranges[i, k] + z_range[row, k], 0.0, rmax)
    dn = goal[i, 0] - e_n[i]
    de = goal[i, 1] - e_e[i]
    d_goal = np.hypot(dn, de)
    bearing = _wrap(np.arctan2(de, dn) - e_yaw[i])
    obs[i, 0] = _clip(np.float32((_wrap(e_yaw[i]) + _PI) / _TWO_PI), 0.0, 1.0)
    for k in range(k_beams):
        obs[i, 1 + k] = _clip(np.float32(_clip(ranges[i, k] / rmax, 0.0, 1.0)), 0.0, 1.0)
    obs[i, 1 + k_beams] = _clip(np.float32(_clip(d_goal / par[P_DIST_NORM], 0.0, 1.0)), 0.0, 1.0)
    obs[i, 2 + k_beams] = _clip(np.float32((bearing + _PI) / _TWO_PI), 0.0, 1.0)


@nb.njit(cache=True, fastmath=False)
def _publish_agent(i, ipar, truth, filt, est, valid):  # type: ignore[no-untyped-def]
    """``SensorSuite._publish`` for agent ``i``."""
    north, east, _, vn, ve, yaw, _ = truth
    pos, vel, p_pp, _, _, f_yaw = filt[:6]
    e_n, e_e, e_vn, e_ve, e_yaw, e_valid, e_sigma = est
    if ipar[I_IDEAL_POS]:
        e_n[i] = north[i]
        e_e[i] = east[i]
        e_vn[i] = vn[i]
        e_ve[i] = ve[i]
        e_sigma[i] = 0.0
    else:
        e_n[i] = pos[0, i]
        e_e[i] = pos[1, i]
        e_vn[i] = vel[0, i]
        e_ve[i] = vel[1, i]
        e_sigma[i] = np.sqrt(max(p_pp[0, i], p_pp[1, i]))
    e_yaw[i] = _wrap(yaw[i]) if ipar[I_IDEAL_HEAD] else f_yaw[i]
    e_valid[i] = valid


@nb.njit(cache=True, fastmath=False)
def _reset_some(agents, par, ipar, dep, yaw0, z, z_range, truth, sens, filt, est, nav,
                offsets, grid):  # type: ignore[no-untyped-def]  # fmt: skip
    north, east, alt, vn, ve, yaw, rate = truth
    prev_yaw, gyro_bias, next_fix, last_s, dropout_until = sens
    pos, vel, p_pp, p_pv, p_vv, f_yaw, f_bias, h_yy, h_yb, h_bb = filt
    e_n, e_e, _, _, e_yaw, _, _ = est
    goal, slot, _, steps, dist_prev, flown, min_clear, ep_return = nav[:8]
    ranges, obs = nav[8:10]
    for row in range(agents.shape[0]):
        i = agents[row]
        # vehicle.KinematicFleet.reset
        north[i] = dep[i, 0]
        east[i] = dep[i, 1]
        yaw[i] = _wrap(yaw0[i])
        alt[i] = par[P_ALTITUDE]
        rate[i] = 0.0
        vn[i] = par[P_SPEED] * np.cos(yaw[i])
        ve[i] = par[P_SPEED] * np.sin(yaw[i])
        # sensors.SensorSuite.reset: GPS, gyro bias, first fix and compass, filter
        next_fix[i] = -np.inf
        last_s[i] = np.nan
        dropout_until[i] = -np.inf
        gyro_bias[i] = par[P_GYRO_BIAS_SIGMA] * z[0, i]
        fix_n = north[i] + par[P_GPS_SIGMA] * z[1, i]
        fix_e = east[i] + par[P_GPS_SIGMA] * z[2, i]
        heading = _wrap(yaw[i] + par[P_COMPASS_SIGMA] * z[3, i])
        pos[0, i] = fix_n
        pos[1, i] = fix_e
        vel[0, i] = vn[i]
        vel[1, i] = ve[i]
        for ax in range(2):
            p_pp[ax, i] = par[P_VAR_GPS]
            p_pv[ax, i] = 0.0
            p_vv[ax, i] = par[P_VAR_VEL0]
        f_yaw[i] = _wrap(heading)
        f_bias[i] = 0.0
        h_yy[i] = par[P_VAR_COMPASS]
        h_yb[i] = 0.0
        h_bb[i] = par[P_VAR_BIAS0]
        prev_yaw[i] = yaw[i]
        _publish_agent(i, ipar, truth, filt, est, True)
        # NavCore.reset_agents
        steps[i] = 0
        flown[i] = 0.0
        ep_return[i] = 0.0
        min_clear[i] = np.inf
        dist_prev[i] = np.hypot(goal[i, 0] - north[i], goal[i, 1] - east[i])
        _sense_agent(i, row, par, north, east, yaw, e_n, e_e, e_yaw, goal, slot, ranges, obs,
                     z_range, offsets, grid)  # fmt: skip


def reset(agents: np.ndarray, par: np.ndarray, ipar: np.ndarray, departure: np.ndarray,
          yaw0: np.ndarray, z: np.ndarray, z_range: np.ndarray, truth: tuple, sens: tuple,
          filt: tuple, est: tuple, nav: tuple, offsets: np.ndarray,
          grid: tuple) -> None:  # fmt: skip
    """The reset of ``agents`` after their missions are drawn (``NavCore.reset_agents``).

    ``departure`` (N, 2) and ``yaw0`` (N,) are indexed by agent; ``z`` (4, N) holds the
    normals of the gyro bias, first fix (2) and compass reading of every agent, drawn in
    that order as the reference path draws them; ``z_range`` the range noise of
    ``agents`` in order. Argument tuples as :func:`fused_step`.
    """
    _reset_some(agents, par, ipar, departure, yaw0, z, z_range, truth, sens, filt, est, nav,
                offsets, grid)  # fmt: skip


@nb.njit(cache=True, fastmath=False, inline="always")
def _limit_command(i, par, ipar, est, nav, coll, lim):  # type: ignore[no-untyped-def]
    """``NavCore._limit_speed`` for agent ``i``: limit its cruise along ``cmd[i]``, in place.

    Writes the (possibly bent) heading command into ``cmd[i]``, the speed command into the
    scratch ``cmd_v[i]``; marks and counts the step in ``lim`` (active, steps).
    """
    _, _, e_vn, e_ve, e_yaw, _, _ = est
    ranges, cmd = nav[8], nav[10]
    cpar, cflags, geo, _, sp, cur, lo, cmd_v, valid, vb, proj = coll
    active, lsteps = lim
    v = par[P_SPEED]
    sp[i, 0] = v * np.cos(cmd[i])
    sp[i, 1] = v * np.sin(cmd[i])
    cur[i, 0] = e_vn[i]
    cur[i, 1] = e_ve[i]
    _limit_agent(i, ranges, e_yaw, sp, cur, lo, active, geo, cpar, cflags, valid[i], vb[i],
                 proj[i])  # fmt: skip
    speed = np.hypot(lo[i, 0], lo[i, 1])
    if active[i] and speed > 0.0:
        cmd[i] = np.arctan2(lo[i, 1], lo[i, 0])
    cmd_v[i] = speed
    if active[i]:
        lsteps[i] += 1


@nb.njit(cache=True, fastmath=False, inline="always")
def _command_heading(i, par, act, e_yaw, cmd):  # type: ignore[no-untyped-def]
    """``env.heading_command`` for agent ``i`` from the estimate before the step, into ``cmd``."""
    a = act[i]
    if a != a:
        a = 0.0
    a = _clip(a, -1.0, 1.0)
    cmd[i] = _wrap(e_yaw[i] + a * par[P_MAX_TURN])


@nb.njit(cache=True, fastmath=False, inline="always")
def _gps_sample(i, now, par, truth, sens, noise):  # type: ignore[no-untyped-def]
    """``sensors.GpsModel.measure`` for agent ``i``: (valid, north, east, v north, v east)."""
    north, east, _, vn, ve, _, _ = truth
    _, _, next_fix, last_s, dropout_until = sens
    z, z_u, z_dur, _ = noise
    if par[P_DROPOUT_RATE] > 0.0:
        elapsed = 0.0 if last_s[i] != last_s[i] else max(now - last_s[i], 0.0)
        if z_u[i] < -np.expm1(-par[P_DROPOUT_RATE] * elapsed) and now >= dropout_until[i]:
            dropout_until[i] = now + z_dur[i]
    last_s[i] = now
    period = par[P_GPS_PERIOD]
    due = now >= next_fix[i] - 1e-9
    nxt = next_fix[i] + period
    if not nxt > now + 1e-9:
        nxt = now + period
    if due:
        next_fix[i] = nxt
    valid = due and not (now < dropout_until[i])
    fix_n = north[i] + par[P_GPS_SIGMA] * z[0, i]
    fix_e = east[i] + par[P_GPS_SIGMA] * z[1, i]
    fix_vn = vn[i] + par[P_GPS_VEL_SIGMA] * z[2, i]
    fix_ve = ve[i] + par[P_GPS_VEL_SIGMA] * z[3, i]
    return valid, fix_n, fix_e, fix_vn, fix_ve


@nb.njit(cache=True, fastmath=False, inline="always")
def _heading_sensors(i, par, truth, sens, z):  # type: ignore[no-untyped-def]
    """Gyro and compass of agent ``i`` (``sensors.SensorSuite.step``): (rate, heading)."""
    yaw = truth[5]
    prev_yaw, gyro_bias = sens[0], sens[1]
    rate_true = _wrap(yaw[i] - prev_yaw[i]) / par[P_DT]
    prev_yaw[i] = yaw[i]
    gyro = rate_true + gyro_bias[i] + par[P_GYRO_SIGMA] * z[4, i]
    heading = _wrap(yaw[i] + par[P_COMPASS_SIGMA] * z[5, i])
    return gyro, heading


@nb.njit(cache=True, fastmath=False, inline="always")
def _predict(i, par, filt, gyro):  # type: ignore[no-untyped-def]
    """``estimator.FleetEstimator.predict`` for agent ``i``, in place."""
    pos, vel, p_pp, p_pv, p_vv, f_yaw, f_bias, h_yy, h_yb, h_bb = filt
    dt = par[P_DT]
    for ax in range(2):
        pos[ax, i] += vel[ax, i] * dt
        pv = p_pv[ax, i]
        p_pp[ax, i] += dt * (2.0 * pv + dt * p_vv[ax, i]) + par[P_QA]
        p_pv[ax, i] = pv + dt * p_vv[ax, i] + par[P_QB]
        p_vv[ax, i] = p_vv[ax, i] + par[P_QC]
    f_yaw[i] = _wrap(f_yaw[i] + dt * (gyro - f_bias[i]))
    yb = h_yb[i]
    h_yy[i] = h_yy[i] - dt * (2.0 * yb - dt * h_bb[i]) + par[P_Q_YAW]
    h_yb[i] = yb - dt * h_bb[i]
    h_bb[i] = h_bb[i] + par[P_Q_BIAS]


@nb.njit(cache=True, fastmath=False, inline="always")
def _update_gps(i, par, filt, fix_n, fix_e, fix_vn, fix_ve):  # type: ignore[no-untyped-def]
    """``FleetEstimator.update_gps`` with velocity for agent ``i``, in place."""
    pos, vel, p_pp, p_pv, p_vv = filt[:5]
    for ax in range(2):
        za = fix_n if ax == 0 else fix_e
        zv = fix_vn if ax == 0 else fix_ve
        pa = p_pp[ax, i]
        pb = p_pv[ax, i]
        pc = p_vv[ax, i]
        y0 = za - pos[ax, i]
        y1 = zv - vel[ax, i]
        s00 = pa + par[P_VAR_GPS]
        s11 = pc + par[P_VAR_GPS_VEL]
        det = s00 * s11 - pb * pb
        k00 = (pa * s11 - pb * pb) / det
        k01 = (pb * s00 - pa * pb) / det
        k10 = (pb * s11 - pc * pb) / det
        k11 = (pc * s00 - pb * pb) / det
        pos[ax, i] = pos[ax, i] + k00 * y0 + k01 * y1
        vel[ax, i] = vel[ax, i] + k10 * y0 + k11 * y1
        p_pp[ax, i] = pa - (k00 * pa + k01 * pb)
        p_pv[ax, i] = pb - (k00 * pb + k01 * pc)
        p_vv[ax, i] = pc - (k10 * pb + k11 * pc)


@nb.njit(cache=True, fastmath=False, inline="always")
def _update_compass(i, par, filt, heading):  # type: ignore[no-untyped-def]
    """``FleetEstimator.update_compass`` for agent ``i``, in place."""
    f_yaw, f_bias, h_yy, h_yb, h_bb = filt[5:]
    y = _wrap(heading - f_yaw[i])
    s = h_yy[i] + par[P_VAR_COMPASS]
    k0 = h_yy[i] / s
    k1 = h_yb[i] / s
    f_yaw[i] = _wrap(f_yaw[i] + k0 * y)
    f_bias[i] = f_bias[i] + k1 * y
    yy = h_yy[i] - k0 * h_yy[i]
    ybn = h_yb[i] - k0 * h_yb[i]
    bb = h_bb[i] - k1 * h_yb[i]
    h_yy[i] = yy
    h_yb[i] = ybn
    h_bb[i] = bb


@nb.njit(cache=True, fastmath=False, inline="always")
def _reward(i, par, ipar, nav, out, crashed, arrived, left, dist):  # type: ignore[no-untyped-def]
    """Reward eq. 9-11, the terminal terms and the outcome code of agent ``i``, in place."""
    steps, dist_prev, _, _, ep_return, ranges = nav[3:9]
    reward, outcome, clearance, left_area, _ = out
    rmax = par[P_RANGE_MAX]
    progress = dist_prev[i] - dist
    r = par[P_SIGMA] * progress / par[P_TRANSITION]
    r -= par[P_ALPHA] * np.exp(-par[P_BETA] * clearance[i] / par[P_OBSTACLE])
    r += par[P_R_FREE] if ranges[i, ipar[I_AHEAD]] >= rmax else 0.0
    r += par[P_R_STEP]
    r += (par[P_R_SUCCESS] if arrived else 0.0) + (par[P_R_CRASH] if crashed else 0.0)
    gone = left and not arrived and not crashed
    left_area[i] = gone
    r += par[P_R_LEAVE] if gone else 0.0
    dist_prev[i] = dist
    ep_return[i] += r
    reward[i] = r
    code = 0
    if arrived:
        code = 1
    if crashed:
        code = 2
    if gone or (not arrived and not crashed and steps[i] >= ipar[I_MAX_STEPS]):
        code = 3
    outcome[i] = code


def _agent_body(i, now, par, ipar, act, truth, sens, filt, est, nav, noise, out, offsets, grid,
                coll, lim, gspeed):  # type: ignore[no-untyped-def]  # fmt: skip
    """One control period of agent ``i``: the reference step's stages, in its order.

    The vehicle and the outcome checks stay in this body (not helpers of their own): they
    call the vehicle's, limiter's and ray index's inlined kernels, and a numba call that
    passes this many arrays costs ~15 % of the step, an inlined one ~30 % more compile time.
    """
    north, east, alt, vn, ve, yaw, rate = truth
    e_n, e_e, e_yaw = est[0], est[1], est[4]
    goal, slot, bounds, steps, _, flown, min_clear = nav[:7]
    ranges, obs, cmd, n0, e0 = nav[8:]
    clearance, crossed = out[2], out[4]
    dt = par[P_DT]
    v = par[P_SPEED]

    _command_heading(i, par, act, e_yaw, cmd)

    # the kinematic vehicle (vehicle.KinematicFleet.step)
    n0[i] = north[i]
    e0[i] = east[i]
    if ipar[I_COLLISION]:
        # collision-limited (NavCore._limit_speed), then the speed model
        # (KinematicFleet._step_speed, always integrated over the substeps)
        _limit_command(i, par, ipar, est, nav, coll, lim)
        _speed_turn_agent(north, east, yaw, rate, gspeed, cmd, coll[7], coll[3],
                          ipar[I_SUBSTEPS], i)  # fmt: skip
        v = gspeed[i]
    elif ipar[I_LAGGED]:
        _lagged_turn_agent(
            north, east, yaw, rate, cmd, v, par[P_RATE_MAX], par[P_SUBSTEP_S],
            ipar[I_SUBSTEPS], par[P_TAU], i,
        )  # fmt: skip
    else:
        err = _wrap(cmd[i] - yaw[i])
        yaw[i] = _wrap(yaw[i] + err)
        rate[i] = err / dt
        north[i] += v * dt * np.cos(yaw[i])
        east[i] += v * dt * np.sin(yaw[i])
    vn[i] = v * np.cos(yaw[i])
    ve[i] = v * np.sin(yaw[i])

    # sensors and the estimate (sensors.SensorSuite.step)
    valid, fix_n, fix_e, fix_vn, fix_ve = _gps_sample(i, now, par, truth, sens, noise)
    gyro, heading = _heading_sensors(i, par, truth, sens, noise[0])
    if not (ipar[I_IDEAL_POS] and ipar[I_IDEAL_HEAD]):
        _predict(i, par, filt, gyro)
        if valid:
            _update_gps(i, par, filt, fix_n, fix_e, fix_vn, fix_ve)
        _update_compass(i, par, filt, heading)
    _publish_agent(i, ipar, truth, filt, est, valid)

    # outcome checks (NavCore.step)
    n1 = north[i]
    e1 = east[i]
    flown[i] += np.hypot(n1 - n0[i], e1 - e0[i])
    steps[i] += 1
    _nearest_agent(i, clearance, slot, north, east, par[P_PROXIMITY], grid)
    min_clear[i] = min(min_clear[i], clearance[i])
    _crosses_agent(i, crossed, slot, n0, e0, north, east, grid)
    crashed = clearance[i] < par[P_COLLISION] or crossed[i]
    crashed = crashed or alt[i] < 1.0
    dist = np.hypot(goal[i, 0] - n1, goal[i, 1] - e1)
    arrived = dist <= par[P_GOAL_RADIUS] and not crashed
    b = slot[i]
    left = n1 < bounds[b, 0] or e1 < bounds[b, 1] or n1 > bounds[b, 2] or e1 > bounds[b, 3]

    # range finders on the true pose, observation from the estimate (NavCore._sense)
    _sense_agent(i, i, par, north, east, yaw, e_n, e_e, e_yaw, goal, slot, ranges, obs,
                 noise[3], offsets, grid)  # fmt: skip
    _reward(i, par, ipar, nav, out, crashed, arrived, left, dist)


_agent = nb.njit(cache=True, fastmath=False)(_agent_body)


@nb.njit(cache=True, fastmath=False)
def _step_serial(now, par, ipar, act, truth, sens, filt, est, nav, noise, out, offsets, grid,
                 coll, lim, gspeed):  # type: ignore[no-untyped-def]  # fmt: skip
    for i in range(act.shape[0]):
        _agent(i, now, par, ipar, act, truth, sens, filt, est, nav, noise, out, offsets, grid,
               coll, lim, gspeed)  # fmt: skip


@nb.njit(cache=True, fastmath=False, parallel=True)
def _step_parallel(now, par, ipar, act, truth, sens, filt, est, nav, noise, out, offsets, grid,
                   coll, lim, gspeed):  # type: ignore[no-untyped-def]  # fmt: skip
    for i in nb.prange(act.shape[0]):
        _agent(i, now, par, ipar, act, truth, sens, filt, est, nav, noise, out, offsets, grid,
               coll, lim, gspeed)  # fmt: skip


def fused_step(now_s: float, par: np.ndarray, ipar: np.ndarray, actions: np.ndarray,
               truth: tuple, sens: tuple, filt: tuple, est: tuple, nav: tuple,
               noise: tuple, out: tuple, offsets: np.ndarray, grid: tuple,
               coll: tuple, lim: tuple, ground_speed_m_s: np.ndarray) -> None:  # fmt: skip
    """One control period for every agent, in place (argument tuples: see ``NavCore``).

    ``coll`` is :func:`pack_collision`'s tuple, ``lim`` the limiter's (active (N,) bool,
    active steps (N,) int64), ``ground_speed_m_s`` the speed state (N,) of the vehicles;
    all three are only read and written when ``ipar[I_COLLISION]`` is set.
    """
    kernel = _step_parallel if actions.shape[0] >= PARALLEL_MIN_AGENTS else _step_serial
    kernel(now_s, par, ipar, actions, truth, sens, filt, est, nav, noise, out, offsets, grid,
           coll, lim, ground_speed_m_s)  # fmt: skip
