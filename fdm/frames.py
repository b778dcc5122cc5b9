"""WGS84 <-> the local world frame: the one conversion every package uses.

The world frame is a local tangent plane at a WGS84 origin (``World.origin_lat_deg`` /
``origin_lon_deg``): ``north_m``/``east_m`` in metres, computed with pymap3d on the
ellipsoid at height 0, so a point and its conversion back agree to well below a millimetre
at city scale (the tangent plane and the ellipsoid part by centimetres in height over a
kilometre, which moves the horizontal position by micrometres). Scalars give floats,
arrays give arrays of the same shape.
"""

from __future__ import annotations

from typing import overload

import numpy as np
import pymap3d


@overload
def geodetic_to_local(
    lat_deg: float, lon_deg: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]: ...
@overload
def geodetic_to_local(
    lat_deg: np.ndarray, lon_deg: np.ndarray, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[np.ndarray, np.ndarray]: ...
def geodetic_to_local(
    lat_deg: float | np.ndarray,
    lon_deg: float | np.ndarray,
    origin_lat_deg: float,
    origin_lon_deg: float,
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """(north_m, east_m) of WGS84 points (on the ellipsoid) in the frame at the origin."""
    zeros = np.zeros(np.shape(lat_deg)) if np.ndim(lat_deg) else 0.0
    e, n, _u = pymap3d.geodetic2enu(lat_deg, lon_deg, zeros, origin_lat_deg, origin_lon_deg, 0.0)
    if np.ndim(lat_deg):
        return np.asarray(n, dtype=np.float64), np.asarray(e, dtype=np.float64)
    return float(n), float(e)


@overload
def local_to_geodetic(
    north_m: float, east_m: float, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[float, float]: ...
@overload
def local_to_geodetic(
    north_m: np.ndarray, east_m: np.ndarray, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[np.ndarray, np.ndarray]: ...
def local_to_geodetic(
    north_m: float | np.ndarray,
    east_m: float | np.ndarray,
    origin_lat_deg: float,
    origin_lon_deg: float,
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg) of world-frame points, on the ellipsoid at the origin's height.

    A tangent-plane point lies slightly above the ellipsoid, so this is the inverse of
    :func:`geodetic_to_local` to micrometres, not exactly (``fdm.geojson`` iterates it
    where it needs an exact inverse).
    """
    zeros = np.zeros(np.shape(north_m)) if np.ndim(north_m) else 0.0
    lat, lon, _h = pymap3d.enu2geodetic(east_m, north_m, zeros, origin_lat_deg, origin_lon_deg, 0.0)
    if np.ndim(north_m):
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    return float(lat), float(lon)
