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

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numba as nb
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
    ``min_height_m`` is the underside (OSM ``min_height``, an overhang or a bridge
    building; 0 = from the ground). Horizontal flight treats the whole column from the
    ground to ``height_m`` as solid; the underside is kept for 3-D navigation.
    """

    rings: tuple[np.ndarray, ...]
    height_m: float
    min_height_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.rings:
            raise ValueError("a building needs at least an exterior ring")
        for ring in self.rings:
            if ring.ndim != 2 or ring.shape[1] != 2 or ring.shape[0] < 3:
                raise ValueError(f"ring must be (k>=3, 2), got {ring.shape}")
        if not np.isfinite(self.height_m) or self.height_m <= 0:
            raise ValueError(f"building height must be positive, got {self.height_m}")
        if not (0.0 <= self.min_height_m < self.height_m):
            raise ValueError(
                f"building min height must be in [0, {self.height_m}), got {self.min_height_m}"
            )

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
        if abs(self.min_height_m - other.min_height_m) > tol_m:
            return False
        return all(
            a.shape == b.shape and bool(np.all(np.abs(a - b) <= tol_m))
            for a, b in zip(self.rings, other.rings, strict=True)
        )


@dataclass(frozen=True, eq=False)
class Footprints:
    """Every ring of a world back to back (for vectorised and numba code).

    Building ``b`` has the rings ``building_ring_start[b]:building_ring_start[b + 1]``, its
    exterior first; ring ``r`` has the vertices ``xy_m[ring_start[r]:ring_start[r + 1]]``
    (north_m, east_m), not closed. ``heights_m`` (B,) are the buildings' heights.
    """

    xy_m: np.ndarray
    ring_start: np.ndarray
    building_ring_start: np.ndarray
    heights_m: np.ndarray

    @classmethod
    def of(cls, buildings: Sequence[Building]) -> Footprints:
        """Pack ``buildings`` (the order of buildings, rings and vertices is kept)."""
        rings = [r for b in buildings for r in b.rings]
        lens = np.array([0] + [len(r) for r in rings], dtype=np.int64)
        per = np.array([0] + [len(b.rings) for b in buildings], dtype=np.int64)
        xy = np.concatenate(rings).astype(np.float64) if rings else np.zeros((0, 2))
        heights = np.array([b.height_m for b in buildings], dtype=np.float64)
        return cls(np.ascontiguousarray(xy), np.cumsum(lens), np.cumsum(per), heights)

    @property
    def num_buildings(self) -> int:
        """Number of buildings."""
        return int(self.heights_m.shape[0])

    def exterior_rings(self) -> np.ndarray:
        """Ring index of every building's exterior, (B,)."""
        return self.building_ring_start[:-1]

    def make_buildings(self) -> tuple[Building, ...]:
        """The :class:`Building` objects (rings are views into ``xy_m``)."""
        xy, rs, brs = self.xy_m, self.ring_start.tolist(), self.building_ring_start.tolist()
        return tuple(
            Building(rings=tuple(xy[rs[r] : rs[r + 1]] for r in range(brs[b], brs[b + 1])),
                     height_m=h)
            for b, h in enumerate(self.heights_m.tolist())
        )  # fmt: skip

    def segments(self, altitude_m: float) -> np.ndarray:
        """Every edge of every building taller than ``altitude_m``, (m, 4), in ring order."""
        return _segments(
            self.xy_m, self.ring_start, self.building_ring_start, self.heights_m,
            float(altitude_m),
        )  # fmt: skip


@nb.njit(cache=True)
def _segments(xy, ring_start, building_ring_start, heights, altitude_m):  # type: ignore[no-untyped-def]
    """``Footprints.segments``: ``Building.edges`` of the taller buildings, back to back."""
    m = 0
    for b in range(heights.shape[0]):
        if heights[b] > altitude_m:
            m += ring_start[building_ring_start[b + 1]] - ring_start[building_ring_start[b]]
    seg = np.empty((m, 4))
    k = 0
    for b in range(heights.shape[0]):
        if not heights[b] > altitude_m:
            continue
        for r in range(building_ring_start[b], building_ring_start[b + 1]):
            s, e = ring_start[r], ring_start[r + 1]
            for v in range(s, e):
                w = v + 1 if v + 1 < e else s  # the ring's last vertex closes to its first
                seg[k, 0], seg[k, 1] = xy[v, 0], xy[v, 1]
                seg[k, 2], seg[k, 3] = xy[w, 0], xy[w, 1]
                k += 1
    return seg


class LazyBuildings(Sequence[Building]):
    """The buildings of :class:`Footprints`, made into :class:`Building` objects on first use.

    A generated city is flown through its packed form; most never need the objects.
    """

    __slots__ = ("_footprints", "_items")

    def __init__(self, footprints: Footprints) -> None:
        self._footprints = footprints
        self._items: tuple[Building, ...] | None = None

    def _all(self) -> tuple[Building, ...]:
        if self._items is None:
            self._items = self._footprints.make_buildings()
        return self._items

    def __len__(self) -> int:
        return self._footprints.num_buildings

    def __getitem__(self, i):  # type: ignore[no-untyped-def, override]
        return self._all()[i]

    def __iter__(self) -> Iterator[Building]:
        return iter(self._all())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Sequence) and tuple(self) == tuple(other)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"LazyBuildings({len(self)} buildings)"


@dataclass(frozen=True, eq=False)
class World:
    """An immutable city.

    ``bounds_m`` is (north_min, east_min, north_max, east_max): the flyable map; leaving it
    ends an episode as a stray. ``origin_lat_deg``/``origin_lon_deg`` anchor the local
    frame to WGS84 (north_m = east_m = 0 there). ``kind`` names where the world came from
    (``"I"``..``"IV"`` for procedural cities, ``"geojson"`` for loaded ones) and ``seed``
    the seed that generated it, if any. ``bounds_given`` is False when the map area was
    not given but derived from the buildings (a GeoJSON file without one): such a map
    grows to take in a mission's own points (:meth:`including`).
    """

    buildings: Sequence[Building]
    bounds_m: tuple[float, float, float, float]
    origin_lat_deg: float = DEFAULT_ORIGIN_LAT_DEG
    origin_lon_deg: float = DEFAULT_ORIGIN_LON_DEG
    kind: str = "custom"
    seed: int | None = None
    name: str = ""
    bounds_given: bool = True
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

    @classmethod
    def from_footprints(cls, footprints: Footprints, **kwargs: object) -> World:
        """A world whose buildings are ``footprints`` (kept as its packed form)."""
        world = cls(buildings=LazyBuildings(footprints), **kwargs)  # type: ignore[arg-type]
        world.__dict__["footprints"] = footprints  # the cached_property's slot
        return world

    @cached_property
    def footprints(self) -> Footprints:
        """The buildings packed back to back (see :class:`Footprints`)."""
        return Footprints.of(self.buildings)

    @property
    def heights_m(self) -> np.ndarray:
        """Heights of all buildings, (B,) metres."""
        return self.footprints.heights_m

    def obstacle_segments(self, altitude_m: float) -> np.ndarray:
        """Edges of every building taller than ``altitude_m``, (m, 4) ``[n0, e0, n1, e1]``.

        These are exactly the walls a horizontal beam at that altitude can hit.
        """
        key = float(altitude_m)
        seg = self._segment_cache.get(key)
        if seg is None:
            seg = self.footprints.segments(altitude_m)
            self._segment_cache[key] = seg
        return seg

    def obstacles_at(self, altitude_m: float) -> tuple[Building, ...]:
        """Buildings taller than ``altitude_m``."""
        return tuple(b for b in self.buildings if b.height_m > altitude_m)

    def contains_xy(self, north_m: float, east_m: float) -> bool:
        """True if the point lies inside the map bounds."""
        n0, e0, n1, e1 = self.bounds_m
        return n0 <= north_m <= n1 and e0 <= east_m <= e1

    def including(self, points_m: Sequence[Sequence[float]], margin_m: float) -> World:
        """The world with its derived map area grown to hold ``points_m`` with a margin.

        ``points_m`` are (north_m, east_m). A world whose map area was given
        (``bounds_given``) is returned unchanged (a point outside it stays outside). The
        result's map area counts as given: it is now fixed.
        """
        if self.bounds_given or not len(points_m):
            return self
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        n0, e0, n1, e1 = self.bounds_m
        grown = (
            min(n0, float(pts[:, 0].min()) - margin_m),
            min(e0, float(pts[:, 1].min()) - margin_m),
            max(n1, float(pts[:, 0].max()) + margin_m),
            max(e1, float(pts[:, 1].max()) + margin_m),
        )
        return replace(self, bounds_m=grown, bounds_given=True)

    def within(self, area_m: Sequence[float]) -> World:
        """The world with the map area ``area_m`` (north_min, east_min, north_max, east_max).

        A derived map area is replaced by ``area_m``; a given one is clipped to it (the
        overlap; an empty overlap is a ValueError). Buildings are kept as they are: the map
        area bounds where the vehicle may fly, not what stands there. The result's area
        counts as given.
        """
        n0, e0, n1, e1 = (float(v) for v in area_m)
        if not (n0 < n1 and e0 < e1):
            raise ValueError(f"map area {tuple(area_m)} is empty")
        if self.bounds_given:
            b = self.bounds_m
            n0, e0, n1, e1 = max(n0, b[0]), max(e0, b[1]), min(n1, b[2]), min(e1, b[3])
            if not (n0 < n1 and e0 < e1):
                raise ValueError(f"map area {tuple(area_m)} does not overlap {tuple(b)}")
        return replace(self, bounds_m=(n0, e0, n1, e1), bounds_given=True)

    def same_as(self, other: World, tol_m: float = 1e-6) -> bool:
        """Geometric equality of buildings and bounds within ``tol_m``."""
        if len(self.buildings) != len(other.buildings):
            return False
        if any(abs(a - b) > tol_m for a, b in zip(self.bounds_m, other.bounds_m, strict=True)):
            return False
        return all(
            a.same_as(b, tol_m) for a, b in zip(self.buildings, other.buildings, strict=True)
        )
