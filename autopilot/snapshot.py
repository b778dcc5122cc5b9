"""What the simulation hands the protocol core each tick, and the two injected clocks.

The protocol core (:mod:`autopilot.protocol`) never reads sensors, geometry or the wall
clock itself: the simulation loop (:mod:`autopilot.sitl`) or a test builds a
:class:`VehicleSnapshot` and a :class:`Clock` and passes them in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from autopilot.battery import BatteryReading
from fdm.frames import geodetic_to_local, local_to_geodetic


class Clock(NamedTuple):
    """Both times the core needs, in seconds.

    ``sim_s`` is simulated time since boot (flight behaviour: takeoff, landing, auto-disarm,
    ``time_boot_ms``). ``wall_s`` is a monotonic link clock (telemetry rates, offboard-loss
    and heartbeat-loss timeouts, retransmissions), so peers' watchdogs keep working at any
    ``--speedup``.
    """

    sim_s: float
    wall_s: float


@dataclass(frozen=True)
class GeoOrigin:
    """WGS84 anchor of the local frame: north_m = east_m = 0, altitude 0 (ground) there."""

    lat_deg: float
    lon_deg: float
    ground_amsl_m: float = 488.0

    def to_geodetic(
        self, north_m: float, east_m: float, altitude_m: float
    ) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, amsl_m) of a local point.

        Horizontal conversion: :func:`fdm.frames.local_to_geodetic` (the companion's too,
        so both sides agree exactly); AMSL = ground + ``altitude_m``.
        """
        lat, lon = local_to_geodetic(float(north_m), float(east_m), self.lat_deg, self.lon_deg)
        return lat, lon, self.ground_amsl_m + float(altitude_m)

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north_m, east_m) of a WGS84 point."""
        return geodetic_to_local(float(lat_deg), float(lon_deg), self.lat_deg, self.lon_deg)


@dataclass(frozen=True)
class VehicleSnapshot:
    """One instant of the simulated vehicle, in the world frame (see ``fdm.world``).

    ``truth`` is the ground truth (an ``fdm.multirotor.MultirotorState``). ``est_*`` is the
    navigation (Kalman) estimate, ``gps_*`` the last raw noisy GPS fix. ``ranges_m`` (9,)
    are the horizontal range finders at ``beam_offsets_rad`` (relative to the nose,
    clockwise), NaN or > ``range_max_m`` when nothing is hit. ``nearest_obstacle_m`` is the
    distance to the closest wall at the vehicle's altitude (inf when none). ``collided`` is
    True on the tick the vehicle touched a building. ``gps_age_s`` is the sim time since
    the estimator last fused a GPS fix (inf before the first). ``range_finder_ok`` is False
    while the range finders publish nothing (an injected failure). ``battery`` is the
    battery model's reading (None: report ``truth.battery_remaining``).
    """

    truth: object
    est_north_m: float
    est_east_m: float
    est_altitude_m: float
    est_velocity_ned_m_s: tuple[float, float, float]
    est_yaw_rad: float
    estimator_converged: bool
    gps_north_m: float
    gps_east_m: float
    gps_altitude_m: float
    gps_velocity_ned_m_s: tuple[float, float, float]
    gps_fix: bool = True
    ranges_m: np.ndarray = field(default_factory=lambda: np.full(9, np.nan))
    beam_offsets_rad: np.ndarray = field(
        default_factory=lambda: np.deg2rad(np.linspace(-90.0, 90.0, 9))
    )
    range_max_m: float = 100.0
    nearest_obstacle_m: float = math.inf
    collided: bool = False
    gps_age_s: float = 0.0
    range_finder_ok: bool = True
    battery: BatteryReading | None = None


def snapshot_from_truth(truth: object, **overrides: object) -> VehicleSnapshot:
    """A snapshot whose estimate and GPS equal the truth (tests, headless runs)."""
    s = truth
    vel = (s.velocity_north_m_s, s.velocity_east_m_s, s.velocity_down_m_s)  # type: ignore[attr-defined]
    kw: dict[str, object] = dict(
        truth=s,
        est_north_m=s.north_m,  # type: ignore[attr-defined]
        est_east_m=s.east_m,  # type: ignore[attr-defined]
        est_altitude_m=s.altitude_m,  # type: ignore[attr-defined]
        est_velocity_ned_m_s=vel,
        est_yaw_rad=s.yaw_rad,  # type: ignore[attr-defined]
        estimator_converged=True,
        gps_north_m=s.north_m,  # type: ignore[attr-defined]
        gps_east_m=s.east_m,  # type: ignore[attr-defined]
        gps_altitude_m=s.altitude_m,  # type: ignore[attr-defined]
        gps_velocity_ned_m_s=vel,
    )
    kw.update(overrides)
    return VehicleSnapshot(**kw)  # type: ignore[arg-type]
