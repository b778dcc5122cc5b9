"""Sensors sampled from ground truth: range finders, GPS, compass, gyro; the sensor suite.

Frames and units: local north/east metres, headings in radians clockwise from north
wrapped to [-pi, pi), rates in rad/s, time in seconds (``now_s`` is injected by the
caller, randomness comes from an injected ``numpy.random.Generator``). Every model is
vectorised over N vehicles and draws the same number of random numbers on every call,
so a seed fixes a run.

Range finders (paper Fig. 2): 9 horizontal beams at ``RANGE_FINDER_OFFSETS_RAD`` from
the heading, -90 deg (left) to +90 deg (right) in 22.5 deg steps, index 4 straight
ahead, 100 m range. The 3-D set (Sec. VI-E) adds, in each of those 9 directions, 4
beams at the elevations ``RANGE_FINDER_ELEVATIONS_RAD`` = -30, -15, +15, +30 deg
(negative = down), giving (N, 9, 4) slant ranges.

``SensorSuite`` samples GPS, compass and gyro from a ``FleetState`` and runs the
``FleetEstimator``; it is what the environment calls once per control step. When every
noise is zero (the paper's ideal sensors) the estimate is the truth, exactly. The
simulator's single vehicle (at 50 Hz) samples the same models through
``fdm.sensor_stack.VehicleSensors``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from fdm.errors import UsageError
from fdm.estimator import EstimatorParams, FleetEstimator
from fdm.geometry import wrap_pi

#: Horizontal beam offsets from the heading: -90..+90 deg in 22.5 deg steps (9 beams).
RANGE_FINDER_OFFSETS_RAD = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
#: Range-finder range.
RANGE_MAX_M = 100.0
#: Index of the straight-ahead beam.
RANGE_AHEAD_INDEX = 4
#: Elevations of the 4 extra beams per direction in 3-D (negative = below the horizon).
RANGE_FINDER_ELEVATIONS_RAD = np.deg2rad(np.array([-30.0, -15.0, 15.0, 30.0]))


def _check_nonneg(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not np.isfinite(v) or v < 0:
            raise UsageError(f"{owner}: {name} must be a finite number >= 0, got {v}")


# --------------------------------------------------------------------------------------
# range finders
# --------------------------------------------------------------------------------------


class RangeFinders:
    """The horizontal (and optionally 3-D) range finders with Gaussian range noise.

    Noisy readings are clipped to [0, ``max_range_m``]; a beam that sees nothing reads
    ``max_range_m`` plus noise, clipped, so it stays at the maximum or just below.
    """

    def __init__(
        self,
        max_range_m: float = RANGE_MAX_M,
        noise_sigma_m: float = 0.0,
        offsets_rad: np.ndarray = RANGE_FINDER_OFFSETS_RAD,
        elevations_rad: np.ndarray = RANGE_FINDER_ELEVATIONS_RAD,
    ) -> None:
        _check_nonneg("range finders", noise_sigma_m=noise_sigma_m)
        if not np.isfinite(max_range_m) or max_range_m <= 0:
            raise UsageError(f"range finders: max_range_m must be > 0, got {max_range_m}")
        self.max_range_m = float(max_range_m)
        self.noise_sigma_m = float(noise_sigma_m)
        self.offsets_rad = np.asarray(offsets_rad, dtype=np.float64)
        self.elevations_rad = np.asarray(elevations_rad, dtype=np.float64)

    def _noisy(self, ranges: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        if self.noise_sigma_m == 0.0:
            return ranges
        if rng is None:
            raise ValueError("range finders with noise need an rng")
        noisy = ranges + rng.normal(0.0, self.noise_sigma_m, ranges.shape)
        return np.clip(noisy, 0.0, self.max_range_m)

    def measure(
        self,
        pack: Any,
        world_idx: np.ndarray | int,
        north_m: np.ndarray,
        east_m: np.ndarray,
        yaw_rad: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Horizontal ranges (N, 9) metres on a ``geometry.PackedIndex``."""
        from fdm.geometry import cast_rays

        r = cast_rays(pack, world_idx, north_m, east_m, yaw_rad, self.offsets_rad, self.max_range_m)
        return self._noisy(r, rng)

    def measure_3d(
        self,
        pack3d: Any,
        world_idx: np.ndarray | int,
        north_m: np.ndarray,
        east_m: np.ndarray,
        altitude_m: np.ndarray,
        yaw_rad: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Out-of-plane slant ranges (N, 9, 4) metres on a ``geometry.PackedIndex3D``."""
        from fdm.geometry import cast_rays_3d

        r = cast_rays_3d(
            pack3d,
            world_idx,
            north_m,
            east_m,
            altitude_m,
            yaw_rad,
            self.offsets_rad,
            self.elevations_rad,
            self.max_range_m,
        )
        return self._noisy(r, rng)


# --------------------------------------------------------------------------------------
# GPS, compass, gyro
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GpsParams:
    """GPS receiver: white position/velocity noise, fix rate, random dropouts.

    Dropouts start as a Poisson process of ``dropout_rate_per_s`` and last an
    exponentially distributed time of mean ``dropout_mean_s``.
    """

    sigma_m: float = 1.5
    velocity_sigma_m_s: float = 0.1
    rate_hz: float = 5.0
    dropout_rate_per_s: float = 0.0
    dropout_mean_s: float = 5.0

    def __post_init__(self) -> None:
        _check_nonneg(
            "gps",
            sigma_m=self.sigma_m,
            velocity_sigma_m_s=self.velocity_sigma_m_s,
            dropout_rate_per_s=self.dropout_rate_per_s,
            dropout_mean_s=self.dropout_mean_s,
        )
        if not np.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise UsageError(f"gps: rate_hz must be > 0, got {self.rate_hz}")


class GpsFix(NamedTuple):
    """One GPS sample per agent, (N,) arrays; values are meaningful only where ``valid``."""

    north_m: np.ndarray
    east_m: np.ndarray
    velocity_north_m_s: np.ndarray
    velocity_east_m_s: np.ndarray
    valid: np.ndarray


class GpsModel:
    """GPS over N agents; the caller passes the time of each call.

    ``valid`` is true when a new fix is due (at most one per call; the fix period is
    ``1 / rate_hz``) and the receiver is not in a dropout. A caller slower than the fix
    rate gets one (the latest) fix per call.
    """

    def __init__(self, num_agents: int, params: GpsParams | None = None) -> None:
        self.params = params or GpsParams()
        self.num_agents = int(num_agents)
        n = self.num_agents
        self.next_fix_s = np.full(n, -np.inf)
        self.last_s = np.full(n, np.nan)
        self.dropout_until_s = np.full(n, -np.inf)
        self._forced: list[tuple[float, float, np.ndarray | None]] = []

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget timing and dropouts of the agents in ``mask`` (all when None)."""
        m = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.next_fix_s[m] = -np.inf
        self.last_s[m] = np.nan
        self.dropout_until_s[m] = -np.inf

    def force_dropout(
        self, start_s: float, duration_s: float, mask: np.ndarray | None = None
    ) -> None:
        """No fixes in [start_s, start_s + duration_s) (for ``mask`` agents, default all)."""
        _check_nonneg("gps", duration_s=duration_s)
        m = None if mask is None else np.asarray(mask, dtype=bool).copy()
        self._forced.append((float(start_s), float(start_s) + float(duration_s), m))

    def in_dropout(self, now_s: float) -> np.ndarray:
        """Agents (N,) bool whose receiver has no fix at ``now_s``."""
        out = now_s < self.dropout_until_s
        for t0, t1, m in self._forced:
            if t0 <= now_s < t1:
                out = out | (True if m is None else m)
        return np.asarray(out, dtype=bool)

    def measure(
        self,
        north_m: np.ndarray,
        east_m: np.ndarray,
        velocity_north_m_s: np.ndarray,
        velocity_east_m_s: np.ndarray,
        now_s: float,
        rng: np.random.Generator,
    ) -> GpsFix:
        """Sample the receivers at time ``now_s`` from the true (N,) position/velocity."""
        p = self.params
        n = self.num_agents
        noise = rng.standard_normal((4, n))
        if p.dropout_rate_per_s > 0.0:
            u = rng.random(n)
            dur = rng.exponential(p.dropout_mean_s, n) if p.dropout_mean_s > 0 else np.zeros(n)
            elapsed = np.where(np.isnan(self.last_s), 0.0, np.maximum(now_s - self.last_s, 0.0))
            start = (u < -np.expm1(-p.dropout_rate_per_s * elapsed)) & (
                now_s >= self.dropout_until_s
            )
            self.dropout_until_s = np.where(start, now_s + dur, self.dropout_until_s)
        self.last_s[:] = now_s
        period = 1.0 / p.rate_hz
        due = now_s >= self.next_fix_s - 1e-9
        nxt = self.next_fix_s + period
        nxt = np.where(nxt > now_s + 1e-9, nxt, now_s + period)
        self.next_fix_s = np.where(due, nxt, self.next_fix_s)
        valid = due & ~self.in_dropout(now_s)
        return GpsFix(
            np.asarray(north_m) + p.sigma_m * noise[0],
            np.asarray(east_m) + p.sigma_m * noise[1],
            np.asarray(velocity_north_m_s) + p.velocity_sigma_m_s * noise[2],
            np.asarray(velocity_east_m_s) + p.velocity_sigma_m_s * noise[3],
            valid,
        )


@dataclass(frozen=True)
class CompassParams:
    """Magnetic heading with white noise."""

    sigma_rad: float = float(np.deg2rad(2.0))

    def __post_init__(self) -> None:
        _check_nonneg("compass", sigma_rad=self.sigma_rad)


class CompassModel:
    """Compass over N agents."""

    def __init__(self, params: CompassParams | None = None) -> None:
        self.params = params or CompassParams()

    def measure(self, yaw_rad: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Measured headings (N,), wrapped to [-pi, pi)."""
        yaw = np.asarray(yaw_rad, dtype=np.float64)
        return wrap_pi(yaw + self.params.sigma_rad * rng.standard_normal(yaw.shape))


@dataclass(frozen=True)
class GyroParams:
    """Yaw-rate gyro: white noise per sample plus a per-agent constant bias."""

    sigma_rad_s: float = float(np.deg2rad(0.5))
    bias_sigma_rad_s: float = float(np.deg2rad(0.1))

    def __post_init__(self) -> None:
        _check_nonneg("gyro", sigma_rad_s=self.sigma_rad_s, bias_sigma_rad_s=self.bias_sigma_rad_s)


class GyroModel:
    """Gyro over N agents; each agent's bias is drawn at ``reset``."""

    def __init__(self, num_agents: int, params: GyroParams | None = None) -> None:
        self.params = params or GyroParams()
        self.bias_rad_s = np.zeros(int(num_agents))

    def reset(self, mask: np.ndarray, rng: np.random.Generator) -> None:
        """Draw new biases for the agents in ``mask`` (N,) bool."""
        m = np.asarray(mask, dtype=bool)
        draw = rng.standard_normal(self.bias_rad_s.shape[0])
        self.bias_rad_s[m] = self.params.bias_sigma_rad_s * draw[m]

    def measure(self, rate_rad_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Measured yaw rates (N,)."""
        rate = np.asarray(rate_rad_s, dtype=np.float64)
        return rate + self.bias_rad_s + self.params.sigma_rad_s * rng.standard_normal(rate.shape)


# --------------------------------------------------------------------------------------
# the suite
# --------------------------------------------------------------------------------------


@dataclass
class EstimateState:
    """The navigation estimate of every vehicle, (N,) arrays in the local frame.

    ``gps_valid`` says whether a GPS fix was fused at the last step; ``position_sigma_m``
    is the filter's position standard deviation (0 with ideal sensors).
    """

    north_m: np.ndarray
    east_m: np.ndarray
    velocity_north_m_s: np.ndarray
    velocity_east_m_s: np.ndarray
    yaw_rad: np.ndarray
    gps_valid: np.ndarray
    position_sigma_m: np.ndarray

    def copy(self) -> EstimateState:
        """Deep copy (the suite's estimate is live and overwritten by every step)."""
        return EstimateState(*(np.array(getattr(self, f)) for f in self.__dataclass_fields__))


class SensorSuite:
    """GPS + compass + gyro sampled from ground truth, fused by a ``FleetEstimator``.

    The gyro is modelled as an integrating (delta-angle) sensor: its rate over a step is
    the wrapped heading change divided by ``dt_s`` plus bias and noise, which is what a
    real IMU delivers and keeps the prediction exact for any turn profile within the step.
    With all noises zero and no dropouts the estimate is the truth (the paper's setting);
    position and heading are handled independently, so e.g. a perfect compass with a
    noisy GPS gives the true heading and a filtered position.
    """

    def __init__(
        self,
        num_agents: int,
        gps: GpsParams | None = None,
        compass: CompassParams | None = None,
        gyro: GyroParams | None = None,
        estimator: EstimatorParams | None = None,
    ) -> None:
        self.num_agents = n = int(num_agents)
        self.gps = GpsModel(n, gps)
        self.compass = CompassModel(compass)
        self.gyro = GyroModel(n, gyro)
        gp, cp, yp = self.gps.params, self.compass.params, self.gyro.params
        if estimator is None:
            estimator = EstimatorParams(
                gps_sigma_m=gp.sigma_m,
                gps_velocity_sigma_m_s=gp.velocity_sigma_m_s,
                compass_sigma_rad=cp.sigma_rad,
                gyro_sigma_rad_s=yp.sigma_rad_s,
                gyro_bias_sigma_rad_s=yp.bias_sigma_rad_s,
            )
        self.filter = FleetEstimator(n, estimator)
        self._noiseless_gps = (
            gp.sigma_m == 0.0 and gp.velocity_sigma_m_s == 0.0 and gp.dropout_rate_per_s == 0.0
        )
        self.ideal_heading = (
            cp.sigma_rad == 0.0 and yp.sigma_rad_s == 0.0 and yp.bias_sigma_rad_s == 0.0
        )
        self._prev_yaw = np.zeros(n)
        z = np.zeros(n)
        self._estimate = EstimateState(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(),
                                       np.zeros(n, dtype=bool), z.copy())  # fmt: skip

    @classmethod
    def from_config(cls, cfg: Any, num_agents: int) -> SensorSuite:
        """Build from an ``fdm.config.EnvConfig`` (GPS/compass/gyro fields).

        The gyro bias uses ``GyroParams``' default, or 0 when the gyro noise is 0.
        """
        gyro_sigma = float(cfg.gyro_sigma_rad_s)
        return cls(
            num_agents,
            gps=GpsParams(
                sigma_m=float(cfg.gps_sigma_m),
                velocity_sigma_m_s=float(cfg.gps_velocity_sigma_m_s),
                rate_hz=float(cfg.gps_rate_hz),
                dropout_rate_per_s=float(cfg.gps_dropout_rate_per_s),
            ),
            compass=CompassParams(sigma_rad=float(cfg.compass_sigma_rad)),
            gyro=GyroParams(
                sigma_rad_s=gyro_sigma,
                bias_sigma_rad_s=GyroParams().bias_sigma_rad_s if gyro_sigma > 0 else 0.0,
            ),
        )

    @property
    def ideal_position(self) -> bool:
        """True when the position estimate is the truth (noiseless GPS that never drops)."""
        return self._noiseless_gps and not self.gps._forced

    @property
    def estimate(self) -> EstimateState:
        """The latest estimate (live arrays: copy before keeping)."""
        return self._estimate

    @property
    def converged(self) -> np.ndarray:
        """Position estimate converged (N,) bool (always true with ideal position sensors)."""
        if self.ideal_position:
            return np.ones(self.num_agents, dtype=bool)
        return self.filter.converged

    def reset(self, mask: np.ndarray, truth: Any, rng: np.random.Generator) -> EstimateState:
        """Restart the agents in ``mask`` from a first noisy GPS fix and compass reading."""
        m = np.asarray(mask, dtype=bool)
        n = self.num_agents
        self.gps.reset(m)
        self.gyro.reset(m, rng)
        gp = self.gps.params
        noise = rng.standard_normal((2, n))
        north = truth.north_m + gp.sigma_m * noise[0]
        east = truth.east_m + gp.sigma_m * noise[1]
        yaw = self.compass.measure(truth.yaw_rad, rng)
        self.filter.reset(m, north, east, yaw, truth.velocity_north_m_s, truth.velocity_east_m_s)
        self._prev_yaw[m] = np.asarray(truth.yaw_rad)[m]
        self._publish(truth, m, np.ones(n, dtype=bool))
        return self._estimate

    def step(
        self, truth: Any, dt_s: float, now_s: float, rng: np.random.Generator
    ) -> EstimateState:
        """Sample the sensors from ``truth`` (a ``FleetState``) at ``now_s`` and fuse them."""
        if not dt_s > 0:
            raise ValueError(f"sensor step needs dt_s > 0, got {dt_s}")
        fix = self.gps.measure(
            truth.north_m,
            truth.east_m,
            truth.velocity_north_m_s,
            truth.velocity_east_m_s,
            now_s,
            rng,
        )
        rate_true = wrap_pi(np.asarray(truth.yaw_rad) - self._prev_yaw) / dt_s
        self._prev_yaw = np.array(truth.yaw_rad, dtype=np.float64)
        rate = self.gyro.measure(rate_true, rng)
        heading = self.compass.measure(truth.yaw_rad, rng)
        f = self.filter
        if not (self.ideal_position and self.ideal_heading):
            f.predict(dt_s, rate)
            f.update_gps(
                fix.valid, fix.north_m, fix.east_m, fix.velocity_north_m_s, fix.velocity_east_m_s
            )
            f.update_compass(heading)
        self._publish(truth, slice(None), fix.valid)
        return self._estimate

    def _publish(self, truth: Any, mask: np.ndarray | slice, valid: np.ndarray) -> None:
        e, f = self._estimate, self.filter
        if self.ideal_position:
            e.north_m[mask] = np.asarray(truth.north_m)[mask]
            e.east_m[mask] = np.asarray(truth.east_m)[mask]
            e.velocity_north_m_s[mask] = np.asarray(truth.velocity_north_m_s)[mask]
            e.velocity_east_m_s[mask] = np.asarray(truth.velocity_east_m_s)[mask]
            e.position_sigma_m[mask] = 0.0
        else:
            e.north_m[mask] = f.north_m[mask]
            e.east_m[mask] = f.east_m[mask]
            e.velocity_north_m_s[mask] = f.velocity_north_m_s[mask]
            e.velocity_east_m_s[mask] = f.velocity_east_m_s[mask]
            e.position_sigma_m[mask] = f.position_sigma_m[mask]
        if self.ideal_heading:
            e.yaw_rad[mask] = wrap_pi(np.asarray(truth.yaw_rad)[mask])
        else:
            e.yaw_rad[mask] = f.yaw_rad[mask]
        e.gps_valid[mask] = valid[mask]
