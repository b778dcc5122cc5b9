"""WGS84 <-> the local world frame: the one conversion every package uses.

The world frame is a local tangent plane at a WGS84 origin (``World.origin_lat_deg`` /
``origin_lon_deg``): ``north_m``/``east_m`` in metres, computed with pymap3d on the
ellipsoid at height 0, so a point and its conversion back agree to well below a millimetre
at city scale (the tangent plane and the ellipsoid part by centimetres in height over a
kilometre, which moves the horizontal position by micrometres). Scalars give floats,
arrays give arrays of the same shape.
"""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np
import pymap3d

#: A float, or an array of floats (the outputs have the inputs' kind and shape).
T = TypeVar("T", float, np.ndarray)


def _on_ellipsoid(convert: Any, a: Any, b: Any, lat0: float, lon0: float) -> Any:
    """``convert(a, b, 0, lat0, lon0, 0)``'s first two outputs, as floats or float arrays."""
    zeros = np.zeros(np.shape(a)) if np.ndim(a) else 0.0
    x, y, _z = convert(a, b, zeros, lat0, lon0, 0.0)
    if np.ndim(a):
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return float(x), float(y)


def geodetic_to_local(
    lat_deg: T, lon_deg: T, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[T, T]:
    """(north_m, east_m) of WGS84 points (on the ellipsoid) in the frame at the origin."""
    e, n = _on_ellipsoid(pymap3d.geodetic2enu, lat_deg, lon_deg, origin_lat_deg, origin_lon_deg)
    return n, e


def local_to_geodetic(
    north_m: T, east_m: T, origin_lat_deg: float, origin_lon_deg: float
) -> tuple[T, T]:
    """(lat_deg, lon_deg) of world-frame points, on the ellipsoid at the origin's height.

    A tangent-plane point lies slightly above the ellipsoid, so this is the inverse of
    :func:`geodetic_to_local` to micrometres, not exactly (``fdm.geojson`` iterates it
    where it needs an exact inverse).
    """
    lat, lon = _on_ellipsoid(pymap3d.enu2geodetic, east_m, north_m, origin_lat_deg, origin_lon_deg)
    return lat, lon
