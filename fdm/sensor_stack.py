"""One vehicle's sensor stack in a world: range finders, collision, GPS, compass, gyro, estimate.

:class:`VehicleSensors` is what the simulator (:mod:`autopilot.sitl`) samples every control
period from the vehicle's ground truth (an ``fdm.multirotor.MultirotorState``): the nine
horizontal range finders (``fdm.sensors.RangeFinders``) against the walls taller than the
vehicle, the distance to the nearest such wall, whether the move since the last sample met
a wall, and the GPS / compass / gyro models of :mod:`fdm.sensors` at N = 1 fused by the
filterpy Kalman filter (``fdm.estimator.NavEstimator``). The fleet's version of the same
sensors is ``fdm.sensors.SensorSuite`` (and its fused numba step, ``fdm.navstep``).

Failures act on the samples as PX4 SITL's failure injection does (``SensorFailures``: each
sensor ``ok``, ``off``, ``stuck`` on its last sample, or ``wrong`` as ``WrongReadings``
says); which failures are in force is the caller's business (the MAVLink command lives in
``autopilot.faults``).

Frames and units: local north/east metres, altitude above ground, yaw clockwise from
north in radians, time ``now_s`` injected by the caller, randomness from one injected
``numpy.random.Generator`` (a seed fixes a run: every call draws the same numbers).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from fdm import sensors
from fdm.estimator import EstimatorParams, NavEstimator
from fdm.frames import geodetic_to_local, local_to_geodetic
from fdm.geometry import PackedIndex, crosses_wall, inside_obstacle, nearest_wall

#: What an injected failure can do to a sensor (``wrong`` only for GPS and range finders).
FAILURE_MODES = ("ok", "off", "stuck", "wrong")

#: (north_m, east_m, velocity_north_m_s, velocity_east_m_s) of one GPS fix.
Fix = tuple[float, float, float, float]


@dataclass(frozen=True)
class SensorFailures:
    """The failure in force on each sensor now (one of ``FAILURE_MODES``; ``ok`` = working).

    ``off``: no samples (GPS: no fixes, the estimate dead-reckons; range finders: NaN).
    ``stuck``: the last sample again and again. ``wrong``: the readings of ``WrongReadings``.
    """

    gyro: str = "ok"
    compass: str = "ok"
    gps: str = "ok"
    ranges: str = "ok"

    def __post_init__(self) -> None:
        for name in ("gyro", "compass", "gps", "ranges"):
            allowed = FAILURE_MODES if name in ("gps", "ranges") else FAILURE_MODES[:3]
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} failure {getattr(self, name)!r}: allowed {allowed}")


#: No failure anywhere.
NO_FAILURES = SensorFailures()


@dataclass(frozen=True)
class WrongReadings:
    """What a ``wrong`` sensor reads.

    GPS: every fix offset by ``gps_offset_deg`` in latitude and longitude and by
    ``gps_velocity_ne_m_s`` in velocity; range finders: every beam at ``range_m``.
    """

    gps_offset_deg: float
    gps_velocity_ne_m_s: tuple[float, float]
    range_m: float


class SensorReading(NamedTuple):
    """One sample of the stack (floats in the local frame).

    ``gps`` is the last fused fix (None before the first); ``gps_fix`` whether the receiver
    has one now; ``gps_age_s`` the time since a fix was fused (inf before the first).
    ``ranges_m`` (9,) read ``range_max_m`` when nothing is within range, NaN while the range
    finders are off (``range_finder_ok`` False). ``nearest_obstacle_m`` is inf when no wall
    is within range; ``collided`` is True when the move since the last sample met a wall.
    """

    est_north_m: float
    est_east_m: float
    est_velocity_north_m_s: float
    est_velocity_east_m_s: float
    est_yaw_rad: float
    estimator_converged: bool
    gps: Fix | None
    gps_fix: bool
    gps_age_s: float
    ranges_m: np.ndarray
    range_finder_ok: bool
    nearest_obstacle_m: float
    collided: bool


class WorldWalls:
    """The walls of a world a vehicle at some altitude can meet (a grid index per height band)."""

    def __init__(self, world: Any) -> None:
        self.world = world
        self._heights = sorted(float(b.height_m) for b in world.buildings)
        self._bands: dict[int, PackedIndex | None] = {}

    def index(self, altitude_m: float) -> PackedIndex | None:
        """Grid index of the walls of buildings taller than ``altitude_m`` (None: no walls)."""
        band = bisect_right(self._heights, altitude_m)  # buildings taller: heights[band:]
        if band not in self._bands:
            seg = self.world.obstacle_segments(altitude_m)
            pack = PackedIndex.build([(seg, self.world.bounds_m)]) if len(seg) else None
            self._bands[band] = pack
        return self._bands[band]


class VehicleSensors:
    """Range finders, collision and navigation sensors of one vehicle in a world.

    ``noise`` False makes GPS, compass and gyro exact (the filter still runs). ``wrong`` is
    needed only to apply ``wrong`` failures. ``compass_period_s`` is the compass sample
    period (the gyro and GPS models are sampled on every :meth:`step`; GPS fixes come at
    ``GpsParams.rate_hz``).
    """

    def __init__(
        self,
        world: Any,
        rng: np.random.Generator,
        noise: bool = True,
        wrong: WrongReadings | None = None,
        compass_period_s: float = 0.1,
    ) -> None:
        self.world = world
        self.rng = rng
        self.wrong = wrong
        self.compass_period_s = float(compass_period_s)
        self.range_finders = sensors.RangeFinders(sensors.RANGE_MAX_M)
        self.walls = WorldWalls(world)
        if noise:
            self.gps = sensors.GpsModel(1)
            self.compass = sensors.CompassModel()
            self.gyro = sensors.GyroModel(1)
        else:
            self.gps = sensors.GpsModel(1, sensors.GpsParams(sigma_m=0.0, velocity_sigma_m_s=0.0))
            self.compass = sensors.CompassModel(sensors.CompassParams(sigma_rad=0.0))
            self.gyro = sensors.GyroModel(1, sensors.GyroParams(0.0, 0.0))
        self.estimator = NavEstimator(EstimatorParams())
        self._gps_last: Fix | None = None
        self._gps_fused_s: float | None = None
        self._gyro_last = 0.0
        self._mag_last: float | None = None
        self._ranges_last: np.ndarray | None = None
        self._compass_next_s = 0.0
        self._prev: tuple[float, float, float] | None = None

    @property
    def offsets_rad(self) -> np.ndarray:
        """(9,) beam offsets from the nose, clockwise."""
        return self.range_finders.offsets_rad

    @property
    def range_max_m(self) -> float:
        """The range finders' range."""
        return self.range_finders.max_range_m

    def reset(self, truth: Any) -> None:
        """Start the sensors and an unconverged estimate at the vehicle's pose."""
        self.gps.reset()
        self.gyro.reset(np.ones(1, dtype=bool), self.rng)
        self.estimator.reset(truth.north_m, truth.east_m, truth.yaw_rad, position_sigma_m=10.0)
        self._gps_last = None
        self._gps_fused_s = None
        self._compass_next_s = 0.0
        self._prev = (truth.north_m, truth.east_m, truth.altitude_m)

    # ------------------------------------------------------------------ world sensing
    def collided(self, truth: Any) -> bool:
        """True when the move since the last call met a wall of a building taller than us."""
        prev = self._prev
        self._prev = (truth.north_m, truth.east_m, truth.altitude_m)
        if prev is None or truth.landed and truth.altitude_m <= 0.0 and prev[2] <= 0.0:
            return False
        idx = self.walls.index(min(truth.altitude_m, prev[2]))
        if idx is None:
            return False
        n = np.array([truth.north_m])
        e = np.array([truth.east_m])
        hit = crosses_wall(idx, 0, np.array([prev[0]]), np.array([prev[1]]), n, e)[0]
        return bool(hit or inside_obstacle(idx, 0, n, e)[0])

    def ranges(self, truth: Any) -> tuple[np.ndarray, float]:
        """(9,) true ranges (``range_max_m`` when nothing is hit) and the nearest-wall distance."""
        idx = self.walls.index(truth.altitude_m)
        if idx is None:
            return np.full(len(self.offsets_rad), self.range_max_m), math.inf
        n, e = np.array([truth.north_m]), np.array([truth.east_m])
        r = self.range_finders.measure(idx, 0, n, e, np.array([truth.yaw_rad]))
        near = float(nearest_wall(idx, 0, n, e, self.range_max_m)[0])
        return r[0], (near if near < self.range_max_m else math.inf)

    # ------------------------------------------------------------------ one sample
    def step(
        self,
        truth: Any,
        dt_s: float,
        now_s: float,
        failures: SensorFailures = NO_FAILURES,
    ) -> SensorReading:
        """Advance the sensors and the estimator by ``dt_s`` to ``now_s``; the sample."""
        self._gyro_step(truth, dt_s, failures.gyro)
        self._gps_step(truth, now_s, failures.gps)
        self._compass_step(truth, now_s, failures.compass)
        collided = self.collided(truth)
        ranges, near = self._ranges_step(truth, failures.ranges)
        est, fused = self.estimator, self._gps_fused_s
        return SensorReading(
            est_north_m=est.north_m,
            est_east_m=est.east_m,
            est_velocity_north_m_s=est.velocity_north_m_s,
            est_velocity_east_m_s=est.velocity_east_m_s,
            est_yaw_rad=est.yaw_rad,
            estimator_converged=est.converged,
            gps=self._gps_last,
            gps_fix=self._gps_last is not None and failures.gps != "off",
            gps_age_s=math.inf if fused is None else max(now_s - fused, 0.0),
            ranges_m=ranges,
            range_finder_ok=failures.ranges != "off",
            nearest_obstacle_m=near,
            collided=collided,
        )

    def _gyro_step(self, truth: Any, dt_s: float, failure: str) -> None:
        """Sample the gyro (off: 0, stuck: the last sample) and predict the estimate."""
        rate = float(self.gyro.measure(np.array([truth.yaw_rate_rad_s]), self.rng)[0])
        rate = {"off": 0.0, "stuck": self._gyro_last}.get(failure, rate)
        self._gyro_last = rate
        self.estimator.predict(dt_s, rate)

    def _gps_step(self, truth: Any, now_s: float, failure: str) -> None:
        """Sample the receiver; fuse a new fix (stuck: the last one again; wrong: offset)."""
        fix = self.gps.measure(
            np.array([truth.north_m]), np.array([truth.east_m]),
            np.array([truth.velocity_north_m_s]), np.array([truth.velocity_east_m_s]),
            now_s, self.rng,
        )  # fmt: skip
        if not bool(fix.valid[0]) or failure == "off":
            return
        g: Fix = (float(fix.north_m[0]), float(fix.east_m[0]),
                  float(fix.velocity_north_m_s[0]), float(fix.velocity_east_m_s[0]))  # fmt: skip
        if failure == "stuck" and self._gps_last is not None:
            g = self._gps_last
        elif failure == "wrong":
            g = self._wrong_fix(g)
        self._gps_last = g
        self._gps_fused_s = now_s
        self.estimator.update_gps(*g)

    def _compass_step(self, truth: Any, now_s: float, failure: str) -> None:
        """Sample and fuse the compass when due (stuck: the last sample; off: nothing)."""
        if now_s < self._compass_next_s:
            return
        self._compass_next_s = now_s + self.compass_period_s
        mag = float(self.compass.measure(np.array([truth.yaw_rad]), self.rng)[0])
        if failure == "stuck" and self._mag_last is not None:
            mag = self._mag_last
        if failure != "off":
            self._mag_last = mag
            self.estimator.update_compass(mag)

    def _ranges_step(self, truth: Any, failure: str) -> tuple[np.ndarray, float]:
        """The range finders' readings under ``failure`` and the nearest-wall distance."""
        ranges, near = self.ranges(truth)
        if failure == "stuck" and self._ranges_last is not None:
            ranges = self._ranges_last
        elif failure == "wrong":
            ranges = np.full(len(self.offsets_rad), self._wrong().range_m)
        elif failure == "off":
            ranges = np.full(len(self.offsets_rad), np.nan)
        self._ranges_last = ranges
        return ranges, near

    def _wrong(self) -> WrongReadings:
        if self.wrong is None:
            raise ValueError("a 'wrong' sensor failure needs VehicleSensors(wrong=...)")
        return self.wrong

    def _wrong_fix(self, g: Fix) -> Fix:
        """A fix offset by ``WrongReadings`` in latitude, longitude and velocity."""
        w = self._wrong()
        lat0, lon0 = self.world.origin_lat_deg, self.world.origin_lon_deg
        lat, lon = local_to_geodetic(g[0], g[1], lat0, lon0)
        n, e = geodetic_to_local(lat + w.gps_offset_deg, lon + w.gps_offset_deg, lat0, lon0)
        dvn, dve = w.gps_velocity_ne_m_s
        return float(n), float(e), g[2] + dvn, g[3] + dve
