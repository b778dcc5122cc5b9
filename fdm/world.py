"""The world model: a city of extruded building footprints in a local horizontal frame.

Frames and units
----------------
All geometry is in a local tangent plane at the world's origin, in metres:
``north_m`` (x, first coordinate) and ``east_m`` (y, second coordinate), altitude up
positive above ground level. Headings are radians clockwise from north (the NED/compass
convention MAVLink uses), so a vehicle at heading ``yaw_rad`` moves along
``(cos(yaw_rad), sin(yaw_rad))`` in (north, east).

A building is a footprint polygon (one exterior ring, any number of hole rings; rings are
``(k, 2)`` arrays of (north_m, east_m) vertices, not closed: the last vertex connects to
the first) extruded from the ground to ``height_m``. Footprints may be non-convex.

The world is immutable; ``obstacle_segments(altitude_m)`` gives the building edges that
a horizontal range finder at that altitude can hit (every edge of every building taller
than the altitude), which is all the geometry the sensors and collision checks need.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

#: WGS84 origin used when a procedural world is exported without a home position
#: (a point in central Zurich; any point works, only the local frame matters).
DEFAULT_ORIGIN_LAT_DEG = 47.3769
DEFAULT_ORIGIN_LON_DEG = 8.5417


@dataclass(frozen=True, eq=False)
class Building:
    """One extruded footprint.

    ``rings[0]`` is the exterior ring, ``rings[1:]`` are holes (courtyards open to the
    sky). Each ring is a float64 ``(k, 2)`` array of (north_m, east_m), k >= 3, not closed.
    """

    rings: tuple[np.ndarray, ...]
    height_m: float

    def __post_init__(self) -> None:
        if not self.rings:
            raise ValueError("a building needs at least an exterior ring")
        for ring in self.rings:
            if ring.ndim != 2 or ring.shape[1] != 2 or ring.shape[0] < 3:
                raise ValueError(f"ring must be (k>=3, 2), got {ring.shape}")
        if not np.isfinite(self.height_m) or self.height_m <= 0:
            raise ValueError(f"building height must be positive, got {self.height_m}")

    @property
    def exterior(self) -> np.ndarray:
        """Exterior ring, (k, 2) north/east metres."""
        return self.rings[0]

    @property
    def holes(self) -> tuple[np.ndarray, ...]:
        """Hole rings (possibly empty)."""
        return self.rings[1:]

    def edges(self) -> np.ndarray:
        """All edges of all rings as an (m, 4) array ``[n0, e0, n1, e1]`` in metres."""
        parts = []
        for ring in self.rings:
            nxt = np.roll(ring, -1, axis=0)
            parts.append(np.hstack([ring, nxt]))
        return np.vstack(parts)

    def bounds(self) -> tuple[float, float, float, float]:
        """(north_min, east_min, north_max, east_max) of the exterior ring."""
        ext = self.exterior
        return (
            float(ext[:, 0].min()),
            float(ext[:, 1].min()),
            float(ext[:, 0].max()),
            float(ext[:, 1].max()),
        )

    def same_as(self, other: Building, tol_m: float = 1e-6) -> bool:
        """Geometric equality within ``tol_m`` (ring order and vertex order as stored)."""
        if len(self.rings) != len(other.rings) or abs(self.height_m - other.height_m) > tol_m:
            return False
        return all(
            a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol_m))
            for a, b in zip(self.rings, other.rings, strict=True)
        )


@dataclass(frozen=True, eq=False)
class World:
    """An immutable city.

    ``bounds_m`` is (north_min, east_min, north_max, east_max): the flyable map; leaving it
    ends an episode as a stray. ``origin_lat_deg``/``origin_lon_deg`` anchor the local
    frame to WGS84 (north_m = east_m = 0 there). ``kind`` names where the world came from
    (``"I"``..``"IV"`` for procedural cities, ``"geojson"`` for loaded ones) and ``seed``
    the seed that generated it, if any.
    """

    buildings: tuple[Building, ...]
    bounds_m: tuple[float, float, float, float]
    origin_lat_deg: float = DEFAULT_ORIGIN_LAT_DEG
    origin_lon_deg: float = DEFAULT_ORIGIN_LON_DEG
    kind: str = "custom"
    seed: int | None = None
    name: str = ""
    _segment_cache: dict[float, np.ndarray] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @property
    def size_m(self) -> tuple[float, float]:
        """(north extent, east extent) of the map in metres."""
        n0, e0, n1, e1 = self.bounds_m
        return (n1 - n0, e1 - e0)

    @property
    def area_km2(self) -> float:
        """Map area in square kilometres."""
        dn, de = self.size_m
        return dn * de / 1e6

    @cached_property
    def heights_m(self) -> np.ndarray:
        """Heights of all buildings, (B,) metres."""
        return np.array([b.height_m for b in self.buildings], dtype=np.float64)

    def obstacle_segments(self, altitude_m: float) -> np.ndarray:
        """Edges of every building taller than ``altitude_m``, (m, 4) ``[n0, e0, n1, e1]``.

        These are exactly the walls a horizontal beam at that altitude can hit.
        """
        key = float(altitude_m)
        seg = self._segment_cache.get(key)
        if seg is None:
            # Building.edges of every obstacle, back to back, in one pass over all rings
            rings = [r for b in self.buildings if b.height_m > altitude_m for r in b.rings]
            if rings:
                pts = np.concatenate(rings).astype(np.float64, copy=False)
                lens = np.array([len(r) for r in rings])
                ends = np.cumsum(lens)
                nxt = np.arange(1, len(pts) + 1)
                nxt[ends - 1] = ends - lens  # each ring's last vertex closes to its first
                seg = np.ascontiguousarray(np.hstack([pts, pts[nxt]]))
            else:
                seg = np.zeros((0, 4))
            self._segment_cache[key] = seg
        return seg

    def obstacles_at(self, altitude_m: float) -> tuple[Building, ...]:
        """Buildings taller than ``altitude_m``."""
        return tuple(b for b in self.buildings if b.height_m > altitude_m)

    def contains_xy(self, north_m: float, east_m: float) -> bool:
        """True if the point lies inside the map bounds."""
        n0, e0, n1, e1 = self.bounds_m
        return n0 <= north_m <= n1 and e0 <= east_m <= e1

    def same_as(self, other: World, tol_m: float = 1e-6) -> bool:
        """Geometric equality of buildings and bounds within ``tol_m``."""
        if len(self.buildings) != len(other.buildings):
            return False
        if any(abs(a - b) > tol_m for a, b in zip(self.bounds_m, other.bounds_m, strict=True)):
            return False
        return all(
            a.same_as(b, tol_m) for a, b in zip(self.buildings, other.buildings, strict=True)
        )
