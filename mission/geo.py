"""WGS84 <-> local world frame, and the mission's route in that frame.

The world frame is a local tangent plane at the world's WGS84 origin (``World``'s
``origin_lat_deg``/``origin_lon_deg``): ``north_m``/``east_m`` in metres, computed with
pymap3d on the ellipsoid at height 0 (so a point and its conversion back agree to well
below a millimetre at city scale: the tangent plane and the ellipsoid part by
centimetres in height over a kilometre, which moves the horizontal position by micrometres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pymap3d

from mission.schema import Mission, Point
from uav_errors import UsageError


def geodetic_to_local(
    lat_deg: float, lon_deg: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]:
    """(north_m, east_m) of a WGS84 point in the world frame at the given origin."""
    n, e, _d = pymap3d.geodetic2ned(lat_deg, lon_deg, 0.0, origin_lat_deg, origin_lon_deg, 0.0)
    return float(n), float(e)


def local_to_geodetic(
    north_m: float, east_m: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a world-frame point (on the ellipsoid at the origin's height)."""
    lat, lon, _h = pymap3d.ned2geodetic(north_m, east_m, 0.0, origin_lat_deg, origin_lon_deg, 0.0)
    return float(lat), float(lon)


@dataclass(frozen=True)
class Route:
    """A mission's positions in the world frame (metres from the world origin).

    ``departure_m`` is (north_m, east_m) of the take-off point; ``goals_m`` the
    destinations in flight order. ``origin_*`` is the world's WGS84 origin.
    """

    departure_m: tuple[float, float]
    goals_m: tuple[tuple[float, float], ...]
    origin_lat_deg: float
    origin_lon_deg: float

    @property
    def length_m(self) -> float:
        """Length of the straight route departure -> goal 1 -> goal 2 -> ..."""
        pts = (self.departure_m, *self.goals_m)
        return sum(math.dist(a, b) for a, b in zip(pts[:-1], pts[1:], strict=True))

    @property
    def departure_geodetic(self) -> tuple[float, float]:
        """(lat_deg, lon_deg) of the departure."""
        return local_to_geodetic(*self.departure_m, self.origin_lat_deg, self.origin_lon_deg)


def _point_world(p: Point, origin: tuple[float, float], offset_m: tuple[float, float]):
    if p.is_geodetic:
        assert p.lat_deg is not None and p.lon_deg is not None
        return geodetic_to_local(p.lat_deg, p.lon_deg, *origin)
    assert p.north_m is not None and p.east_m is not None
    return (p.north_m + offset_m[0], p.east_m + offset_m[1])


def resolve_route(
    mission: Mission,
    origin_lat_deg: float,
    origin_lon_deg: float,
    default_departure_m: tuple[float, float] | None = None,
) -> Route:
    """Resolve the mission's departure and destinations in the world frame.

    The departure in metres is relative to the world origin; destinations in metres are
    relative to the departure. Without a departure, ``default_departure_m`` is used (the
    vehicle's current position, for a mission downloaded from it).
    """
    origin = (origin_lat_deg, origin_lon_deg)
    if mission.departure is not None:
        dep = _point_world(mission.departure, origin, (0.0, 0.0))
    elif default_departure_m is not None:
        dep = (float(default_departure_m[0]), float(default_departure_m[1]))
    else:
        raise UsageError(f"{mission.source or mission.name}: departure: required field is missing")
    goals = tuple(_point_world(p, origin, dep) for p in mission.destinations)
    return Route(dep, goals, origin_lat_deg, origin_lon_deg)
