"""Navigation estimate: a Kalman filter on GPS, compass and gyro, single and fleet.

Two independent filters, both in the world's local frame (metres, radians clockwise
from north, SI rates):

* position/velocity, state ``[north_m, east_m, velocity_north_m_s, velocity_east_m_s]``,
  constant-velocity process model driven by white acceleration noise of standard
  deviation ``accel_sigma_m_s2`` (per axis, discrete white-noise model
  ``Q = q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]``), updated with GPS position and (when
  given) GPS velocity;
* heading, state ``[yaw_rad, gyro_bias_rad_s]``, predicted with the measured yaw rate
  (``yaw += (rate - bias) dt``, per-sample gyro noise ``gyro_sigma_rad_s`` gives a yaw
  variance ``(sigma dt)^2`` per step, the bias is a slow random walk), updated with the
  compass. The compass innovation is wrapped to [-pi, pi) and the yaw state is wrapped
  after every step, so the estimate never jumps when the heading crosses north or south.

``NavEstimator`` is one vehicle on filterpy's ``KalmanFilter``; ``FleetEstimator`` is the
same equations written out element-wise in numpy over N vehicles (the north and east
axes are stacked, each a 2x2 position/velocity block; ``P`` assembles the (N, 4, 4)
covariances on demand). The tests check that both agree to 1e-9.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from fdm.errors import UsageError
from fdm.geometry import wrap_pi


@dataclass(frozen=True)
class EstimatorParams:
    """Tuning of the navigation filters (SI units).

    ``gps_sigma_m``/``gps_velocity_sigma_m_s``/``compass_sigma_rad``/``gyro_sigma_rad_s``
    are the measurement noise the filter assumes (floored at ``min_sigma`` so that a
    noiseless sensor never makes the innovation covariance singular).
    ``gyro_bias_sigma_rad_s`` is the initial bias uncertainty and
    ``gyro_bias_walk_rad_s2`` the bias random walk. ``converged_sigma_m`` is the
    position standard deviation below which the estimate counts as converged.
    """

    accel_sigma_m_s2: float = 2.0
    gps_sigma_m: float = 1.5
    gps_velocity_sigma_m_s: float = 0.1
    compass_sigma_rad: float = float(np.deg2rad(2.0))
    gyro_sigma_rad_s: float = float(np.deg2rad(0.5))
    gyro_bias_sigma_rad_s: float = float(np.deg2rad(0.1))
    gyro_bias_walk_rad_s2: float = 1e-5
    initial_velocity_sigma_m_s: float = 5.0
    converged_sigma_m: float = 3.0
    min_sigma: float = 1e-4

    def __post_init__(self) -> None:
        for name in (
            "accel_sigma_m_s2",
            "gps_sigma_m",
            "gps_velocity_sigma_m_s",
            "compass_sigma_rad",
            "gyro_sigma_rad_s",
            "gyro_bias_sigma_rad_s",
            "gyro_bias_walk_rad_s2",
            "initial_velocity_sigma_m_s",
            "converged_sigma_m",
        ):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise UsageError(f"estimator: {name} must be a finite number >= 0, got {v}")
        if not self.min_sigma > 0:
            raise UsageError(f"estimator: min_sigma must be > 0, got {self.min_sigma}")

    def var(self, sigma: float) -> float:
        """Variance of a (floored) standard deviation."""
        return max(float(sigma), self.min_sigma) ** 2


def _cv_q(q: float, dt: float) -> tuple[float, float, float]:
    """(pos-pos, pos-vel, vel-vel) of the white-acceleration process noise of one axis."""
    return q * dt**4 / 4.0, q * dt**3 / 2.0, q * dt**2


class NavEstimator:
    """Single-vehicle position/velocity and heading filters on filterpy ``KalmanFilter``."""

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        self.kf = KalmanFilter(dim_x=4, dim_z=4)
        self.kf_yaw = KalmanFilter(dim_x=2, dim_z=1)
        self.kf_yaw.H = np.array([[1.0, 0.0]])
        self.reset(0.0, 0.0, 0.0)

    def reset(
        self,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        velocity_north_m_s: float = 0.0,
        velocity_east_m_s: float = 0.0,
        position_sigma_m: float | None = None,
        velocity_sigma_m_s: float | None = None,
        yaw_sigma_rad: float | None = None,
    ) -> None:
        """Start from a known pose; sigmas default to the GPS/compass noise."""
        p = self.params
        ps = p.gps_sigma_m if position_sigma_m is None else position_sigma_m
        vs = p.initial_velocity_sigma_m_s if velocity_sigma_m_s is None else velocity_sigma_m_s
        ys = p.compass_sigma_rad if yaw_sigma_rad is None else yaw_sigma_rad
        self.kf.x = np.array([[north_m], [east_m], [velocity_north_m_s], [velocity_east_m_s]])
        self.kf.P = np.diag([p.var(ps), p.var(ps), p.var(vs), p.var(vs)])
        self.kf_yaw.x = np.array([[float(wrap_pi(yaw_rad))], [0.0]])
        self.kf_yaw.P = np.diag([p.var(ys), p.gyro_bias_sigma_rad_s**2])

    def predict(self, dt_s: float, gyro_rate_rad_s: float) -> None:
        """Propagate both filters by ``dt_s`` with the measured yaw rate."""
        p = self.params
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt_s
        a, b, c = _cv_q(p.accel_sigma_m_s2**2, dt_s)
        q = np.array([[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]])
        self.kf.predict(F=f, Q=q)
        fy = np.array([[1.0, -dt_s], [0.0, 1.0]])
        by = np.array([[dt_s], [0.0]])
        qy = np.diag([p.var(p.gyro_sigma_rad_s) * dt_s**2, p.gyro_bias_walk_rad_s2**2 * dt_s])
        self.kf_yaw.predict(u=gyro_rate_rad_s, B=by, F=fy, Q=qy)
        self.kf_yaw.x[0, 0] = float(wrap_pi(self.kf_yaw.x[0, 0]))

    def update_gps(
        self,
        north_m: float,
        east_m: float,
        vn: float | None = None,
        ve: float | None = None,
    ) -> None:
        """Fuse a GPS fix (position, and velocity when both ``vn`` and ``ve`` are given)."""
        p = self.params
        if vn is None or ve is None:
            h = np.eye(4)[:2]
            r = np.eye(2) * p.var(p.gps_sigma_m)
            z = np.array([[north_m], [east_m]])
        else:
            h = np.eye(4)
            r = np.diag([p.var(p.gps_sigma_m)] * 2 + [p.var(p.gps_velocity_sigma_m_s)] * 2)
            z = np.array([[north_m], [east_m], [vn], [ve]])
        self.kf.update(z, R=r, H=h)

    def update_compass(self, yaw_rad: float) -> None:
        """Fuse a compass heading; the innovation is wrapped to [-pi, pi)."""
        yaw = self.kf_yaw.x[0, 0]
        z = np.array([[yaw + float(wrap_pi(yaw_rad - yaw))]])
        self.kf_yaw.update(z, R=np.array([[self.params.var(self.params.compass_sigma_rad)]]))
        self.kf_yaw.x[0, 0] = float(wrap_pi(self.kf_yaw.x[0, 0]))

    @property
    def north_m(self) -> float:
        """Estimated north position."""
        return float(self.kf.x[0, 0])

    @property
    def east_m(self) -> float:
        """Estimated east position."""
        return float(self.kf.x[1, 0])

    @property
    def velocity_north_m_s(self) -> float:
        """Estimated north velocity."""
        return float(self.kf.x[2, 0])

    @property
    def velocity_east_m_s(self) -> float:
        """Estimated east velocity."""
        return float(self.kf.x[3, 0])

    @property
    def yaw_rad(self) -> float:
        """Estimated heading, [-pi, pi)."""
        return float(self.kf_yaw.x[0, 0])

    @property
    def gyro_bias_rad_s(self) -> float:
        """Estimated gyro bias."""
        return float(self.kf_yaw.x[1, 0])

    @property
    def position_sigma_m(self) -> float:
        """Standard deviation of the position along its worse axis."""
        return float(np.sqrt(max(self.kf.P[0, 0], self.kf.P[1, 1])))

    @property
    def converged(self) -> bool:
        """Position sigma below ``params.converged_sigma_m``."""
        return self.position_sigma_m < self.params.converged_sigma_m


class FleetEstimator:
    """The ``NavEstimator`` equations over N vehicles, in numpy.

    Arrays: ``pos``/``vel`` (2, N) (row 0 north, row 1 east), position/velocity
    covariance blocks ``p_pp``/``p_pv``/``p_vv`` (2, N) per axis (the axes are
    uncorrelated in this model), heading ``yaw``/``bias`` (N,) with covariance
    ``h_yy``/``h_yb``/``h_bb`` (N,).
    """

    def __init__(self, num_agents: int, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        n = int(num_agents)
        if n < 1:
            raise UsageError(f"estimator: num_agents must be >= 1, got {num_agents}")
        self.num_agents = n
        self.pos = np.zeros((2, n))
        self.vel = np.zeros((2, n))
        # until reset, an agent knows nothing (and is not converged)
        self.p_pp = np.full((2, n), 1e6)
        self.p_pv = np.zeros((2, n))
        self.p_vv = np.full((2, n), 1e4)
        self.yaw = np.zeros(n)
        self.bias = np.zeros(n)
        self.h_yy = np.full(n, np.pi**2)
        self.h_yb = np.zeros(n)
        self.h_bb = np.full(n, self.params.gyro_bias_sigma_rad_s**2)

    def reset(
        self,
        mask: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        yaw_rad: np.ndarray,
        velocity_north_m_s: np.ndarray | None = None,
        velocity_east_m_s: np.ndarray | None = None,
        position_sigma_m: float | None = None,
        velocity_sigma_m_s: float | None = None,
        yaw_sigma_rad: float | None = None,
    ) -> None:
        """Restart the agents in ``mask`` (N,) bool from the given (N,) pose arrays."""
        p = self.params
        m = np.asarray(mask, dtype=bool)
        ps = p.gps_sigma_m if position_sigma_m is None else position_sigma_m
        vs = p.initial_velocity_sigma_m_s if velocity_sigma_m_s is None else velocity_sigma_m_s
        ys = p.compass_sigma_rad if yaw_sigma_rad is None else yaw_sigma_rad
        self.pos[0, m] = np.asarray(north_m)[m]
        self.pos[1, m] = np.asarray(east_m)[m]
        self.vel[0, m] = 0.0 if velocity_north_m_s is None else np.asarray(velocity_north_m_s)[m]
        self.vel[1, m] = 0.0 if velocity_east_m_s is None else np.asarray(velocity_east_m_s)[m]
        self.p_pp[:, m] = p.var(ps)
        self.p_pv[:, m] = 0.0
        self.p_vv[:, m] = p.var(vs)
        self.yaw[m] = wrap_pi(np.asarray(yaw_rad)[m])
        self.bias[m] = 0.0
        self.h_yy[m] = p.var(ys)
        self.h_yb[m] = 0.0
        self.h_bb[m] = p.gyro_bias_sigma_rad_s**2

    def predict(self, dt_s: float, gyro_rate_rad_s: np.ndarray) -> None:
        """Propagate every agent by ``dt_s`` with its measured yaw rate (N,)."""
        p = self.params
        dt = float(dt_s)
        qa, qb, qc = _cv_q(p.accel_sigma_m_s2**2, dt)
        self.pos += self.vel * dt
        pv = self.p_pv
        self.p_pp += dt * (2.0 * pv + dt * self.p_vv) + qa
        self.p_pv = pv + dt * self.p_vv + qb
        self.p_vv = self.p_vv + qc
        self.yaw = wrap_pi(self.yaw + dt * (np.asarray(gyro_rate_rad_s) - self.bias))
        yb = self.h_yb
        self.h_yy = self.h_yy - dt * (2.0 * yb - dt * self.h_bb) + p.var(p.gyro_sigma_rad_s) * dt**2
        self.h_yb = yb - dt * self.h_bb
        self.h_bb = self.h_bb + p.gyro_bias_walk_rad_s2**2 * dt

    def update_gps(
        self,
        valid: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        vn: np.ndarray | None = None,
        ve: np.ndarray | None = None,
    ) -> None:
        """Fuse GPS fixes where ``valid`` (N,) bool; velocity too when ``vn``/``ve`` given."""
        p = self.params
        v = np.asarray(valid, dtype=bool)
        if not v.any():
            return
        z_pos = np.stack([np.asarray(north_m), np.asarray(east_m)])
        a, b, c = self.p_pp, self.p_pv, self.p_vv
        y0 = z_pos - self.pos
        if vn is None or ve is None:
            s = a + p.var(p.gps_sigma_m)
            k0 = a / s
            k1 = b / s
            new_pos = self.pos + k0 * y0
            new_vel = self.vel + k1 * y0
            na, nb, nc = a - k0 * a, b - k0 * b, c - k1 * b
        else:
            y1 = np.stack([np.asarray(vn), np.asarray(ve)]) - self.vel
            s00 = a + p.var(p.gps_sigma_m)
            s11 = c + p.var(p.gps_velocity_sigma_m_s)
            det = s00 * s11 - b * b
            k00 = (a * s11 - b * b) / det
            k01 = (b * s00 - a * b) / det
            k10 = (b * s11 - c * b) / det
            k11 = (c * s00 - b * b) / det
            new_pos = self.pos + k00 * y0 + k01 * y1
            new_vel = self.vel + k10 * y0 + k11 * y1
            na = a - (k00 * a + k01 * b)
            nb = b - (k00 * b + k01 * c)
            nc = c - (k10 * b + k11 * c)
        if v.all():
            self.pos, self.vel, self.p_pp, self.p_pv, self.p_vv = new_pos, new_vel, na, nb, nc
        else:
            self.pos = np.where(v, new_pos, self.pos)
            self.vel = np.where(v, new_vel, self.vel)
            self.p_pp = np.where(v, na, a)
            self.p_pv = np.where(v, nb, b)
            self.p_vv = np.where(v, nc, c)

    def update_compass(self, yaw_rad: np.ndarray, valid: np.ndarray | None = None) -> None:
        """Fuse compass headings (N,) (where ``valid``); innovation wrapped to [-pi, pi)."""
        r = self.params.var(self.params.compass_sigma_rad)
        y = wrap_pi(np.asarray(yaw_rad) - self.yaw)
        s = self.h_yy + r
        k0 = self.h_yy / s
        k1 = self.h_yb / s
        yaw = wrap_pi(self.yaw + k0 * y)
        bias = self.bias + k1 * y
        yy = self.h_yy - k0 * self.h_yy
        yb = self.h_yb - k0 * self.h_yb
        bb = self.h_bb - k1 * self.h_yb
        if valid is None:
            self.yaw, self.bias, self.h_yy, self.h_yb, self.h_bb = yaw, bias, yy, yb, bb
        else:
            v = np.asarray(valid, dtype=bool)
            self.yaw = np.where(v, yaw, self.yaw)
            self.bias = np.where(v, bias, self.bias)
            self.h_yy = np.where(v, yy, self.h_yy)
            self.h_yb = np.where(v, yb, self.h_yb)
            self.h_bb = np.where(v, bb, self.h_bb)

    @property
    def north_m(self) -> np.ndarray:
        """Estimated north positions (N,)."""
        return self.pos[0]

    @property
    def east_m(self) -> np.ndarray:
        """Estimated east positions (N,)."""
        return self.pos[1]

    @property
    def velocity_north_m_s(self) -> np.ndarray:
        """Estimated north velocities (N,)."""
        return self.vel[0]

    @property
    def velocity_east_m_s(self) -> np.ndarray:
        """Estimated east velocities (N,)."""
        return self.vel[1]

    @property
    def yaw_rad(self) -> np.ndarray:
        """Estimated headings (N,), [-pi, pi)."""
        return self.yaw

    @property
    def gyro_bias_rad_s(self) -> np.ndarray:
        """Estimated gyro biases (N,)."""
        return self.bias

    @property
    def position_sigma_m(self) -> np.ndarray:
        """Position standard deviation along the worse axis (N,)."""
        return np.sqrt(np.maximum(self.p_pp[0], self.p_pp[1]))

    @property
    def converged(self) -> np.ndarray:
        """Position sigma below ``params.converged_sigma_m`` (N,) bool."""
        return self.position_sigma_m < self.params.converged_sigma_m

    @property
    def P(self) -> np.ndarray:  # noqa: N802  (the usual Kalman name)
        """Position/velocity covariances (N, 4, 4) in state order [n, e, vn, ve]."""
        out = np.zeros((self.num_agents, 4, 4))
        for ax in range(2):
            out[:, ax, ax] = self.p_pp[ax]
            out[:, ax, ax + 2] = out[:, ax + 2, ax] = self.p_pv[ax]
            out[:, ax + 2, ax + 2] = self.p_vv[ax]
        return out

    @property
    def P_yaw(self) -> np.ndarray:  # noqa: N802
        """Heading covariances (N, 2, 2) in state order [yaw, bias]."""
        return np.stack(
            [np.stack([self.h_yy, self.h_yb], -1), np.stack([self.h_yb, self.h_bb], -1)], -2
        )
