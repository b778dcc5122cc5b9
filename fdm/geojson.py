"""GeoJSON worlds: load and save building footprints as an RFC 7946 FeatureCollection.

A world file is a ``FeatureCollection`` whose features are building footprints
(``Polygon`` or ``MultiPolygon``; every polygon part becomes one :class:`~fdm.world.Building`)
in WGS84 ``[lon, lat]`` positions, with the building height in metres in the ``height``
property. OSM-style values are accepted too (the rules of :func:`fdm.osm.parse_height_m`):
``"45"``, ``"45 m"``, ``"82 ft"``, ``"3;4"`` (the largest), and ``building:levels`` times
3 m when there is no height; ``min_height`` (or ``building:min_level`` x 3 m) is kept as
the building's underside. Footprints may be non-convex and have holes.

The map area is, in this order: the saved ``uav_companion.bounds_m``; the RFC 7946
``bbox`` member ``[west, south, east, north]`` projected to the local frame; else the
buildings' extent + ``margin_m`` (100 m), a *derived* area (``World.bounds_given`` False)
that a mission grows to hold its own points (:meth:`fdm.world.World.including`).

Positions are projected to the local (north_m, east_m) frame with :mod:`fdm.frames` (geodetic ->
ENU on the ellipsoid surface, h = 0, around the origin). Files written by
:func:`save_geojson` carry a foreign member ``"uav_companion"`` with the origin, map
bounds (when given), kind, seed and name, so ``load_geojson(save_geojson(world, path))``
reproduces the world to well below a micrometre; ``"uav_companion:provenance"`` (written
by ``uav-companion world import``) says where the buildings came from and is not read.

Malformed input raises :class:`fdm.errors.UsageError` with a one-line message naming the
file and the feature (index, and ``id``/``name`` when present).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from fdm.atomic import atomic_write_text
from fdm.errors import UsageError
from fdm.frames import geodetic_to_local, local_to_geodetic
from fdm.osm import DEFAULT_HEIGHT_M, STOREY_HEIGHT_M, parse_height_m
from fdm.world import Building, World

#: Name of our foreign member (top level) and of the per-feature ring-order marker.
FOREIGN_MEMBER = "uav_companion"
_REVERSED_PROP = "uav_companion:reversed_rings"
#: Top-level member with the import provenance (source, date, counts); never read back.
PROVENANCE_MEMBER = "uav_companion:provenance"

#: Metres per storey used for ``building:levels`` (:data:`fdm.osm.STOREY_HEIGHT_M`).
LEVEL_HEIGHT_M = STOREY_HEIGHT_M
#: Free margin around the buildings (and a mission's points) of a derived map area.
MAP_MARGIN_M = 100.0


def _is_number(x: object) -> TypeGuard[int | float]:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _feature_label(index: int, feature: object) -> str:
    """``feature 3 (id=way/123, name=Town hall)`` for messages."""
    extra = []
    if isinstance(feature, dict):
        fid = feature.get("id")
        props = feature.get("properties")
        props = props if isinstance(props, dict) else {}
        if fid is None:
            fid = props.get("@id", props.get("id"))
        if fid is not None:
            extra.append(f"id={fid}")
        if props.get("name") is not None:
            extra.append(f"name={props['name']}")
    return f"feature {index}" + (f" ({', '.join(extra)})" if extra else "")


def _feature_height(props: dict[str, Any]) -> float | None:
    """Height from ``height`` or ``building:levels``; None if neither is present."""
    if props.get("height") is not None:
        return parse_height_m(props["height"], "height")
    levels = props.get("building:levels")
    if levels is not None:
        return LEVEL_HEIGHT_M * parse_height_m(levels, "building:levels", units=False)
    return None


def _feature_min_height(props: dict[str, Any], height_m: float) -> float:
    """Underside from ``min_height`` or ``building:min_level`` (0 if neither is present)."""
    if props.get("min_height") is not None:
        low = parse_height_m(props["min_height"], "min_height", allow_zero=True)
        what = "min_height"
    elif props.get("building:min_level") is not None:
        level = parse_height_m(
            props["building:min_level"], "building:min_level", units=False, allow_zero=True
        )
        low, what = LEVEL_HEIGHT_M * level, "building:min_level"
    else:
        return 0.0
    if low >= height_m:
        raise ValueError(f"{what} ({low:g} m) is not below the height ({height_m:g} m)")
    return low


def _check_ring(ring: object, where: str) -> np.ndarray:
    """Validate one GeoJSON linear ring; returns (k, 2) [lon, lat] without the closing one."""
    if not isinstance(ring, list):
        raise ValueError(f"{where} is not a list of positions")
    if len(ring) < 4:
        raise ValueError(f"{where} has {len(ring)} positions, a closed ring needs at least 4")
    pts = np.empty((len(ring), 2), dtype=np.float64)
    for k, pos in enumerate(ring):
        if not isinstance(pos, list) or len(pos) < 2 or not all(_is_number(c) for c in pos):
            raise ValueError(f"{where} position {k} is not [lon, lat] numbers: {pos!r:.60}")
        lon, lat = float(pos[0]), float(pos[1])
        if not (math.isfinite(lon) and math.isfinite(lat)):
            raise ValueError(f"{where} position {k} is not finite")
        if not -90.0 <= lat <= 90.0:
            raise ValueError(f"{where} position {k} has latitude {lat} outside [-90, 90]")
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"{where} position {k} has longitude {lon} outside [-180, 180]")
        pts[k] = (lon, lat)
    if not np.array_equal(pts[0], pts[-1]):
        raise ValueError(f"{where} is not closed (first and last positions differ)")
    return pts[:-1]


def _polygons(geometry: object) -> list[list[np.ndarray]]:
    """Rings ([lon, lat] arrays) of each polygon of a Polygon/MultiPolygon geometry."""
    if not isinstance(geometry, dict):
        raise ValueError("has no geometry")
    gtype = geometry.get("type")
    coords = geometry.get("coordinates")
    if gtype == "Polygon":
        parts = [coords]
    elif gtype == "MultiPolygon":
        if not isinstance(coords, list) or not coords:
            raise ValueError("MultiPolygon coordinates must be a non-empty list of polygons")
        parts = coords
    else:
        raise ValueError(
            f"has unsupported geometry type {gtype!r} (allowed: Polygon, MultiPolygon)"
        )
    out = []
    for p, poly in enumerate(parts):
        label = f"polygon {p} " if gtype == "MultiPolygon" else ""
        if not isinstance(poly, list) or not poly:
            raise ValueError(f"{label}coordinates must be a non-empty list of rings")
        out.append([_check_ring(r, f"{label}ring {j}") for j, r in enumerate(poly)])
    return out


def _all_polygons_fast(features: list[Any]) -> list[list[list[np.ndarray]]] | None:
    """:func:`_polygons` of every feature, validated in one pass over one array.

    Returns None when anything is unusual (a wrong type, an open ring, a coordinate out of
    range): the feature-by-feature path then names the first problem. Large imported
    cities load in seconds this way; the answer is the same.
    """
    raw: list[list[Any]] = []
    index: list[list[list[int]]] = []
    for feat in features:
        geometry = feat.get("geometry") if type(feat) is dict else None
        if type(geometry) is not dict:
            return None
        gtype, coords = geometry.get("type"), geometry.get("coordinates")
        if gtype == "Polygon":
            polys = [coords]
        elif gtype == "MultiPolygon" and type(coords) is list and coords:
            polys = coords
        else:
            return None
        ids: list[list[int]] = []
        for poly in polys:
            if type(poly) is not list or not poly:
                return None
            if any(type(ring) is not list or len(ring) < 4 for ring in poly):
                return None
            ids.append(list(range(len(raw), len(raw) + len(poly))))
            raw.extend(poly)
        index.append(ids)
    positions = [pos for ring in raw for pos in ring]
    if {type(pos) for pos in positions} - {list}:
        return None
    if {type(c) for pos in positions for c in pos} - {int, float}:
        return None
    try:
        arr = np.array(positions, dtype=np.float64)
    except ValueError:  # positions of different lengths
        return None
    if arr.ndim != 2 or arr.shape[1] < 2:
        return None
    lon, lat = arr[:, 0], arr[:, 1]
    if not (
        np.isfinite(arr).all() and (np.abs(lat) <= 90.0).all() and (np.abs(lon) <= 180.0).all()
    ):
        return None
    ends = np.cumsum([len(r) for r in raw])
    starts = ends - np.array([len(r) for r in raw])
    xy = np.ascontiguousarray(arr[:, :2])
    if len(raw) and not np.array_equal(xy[starts], xy[ends - 1]):
        return None
    rings = [xy[s : e - 1] for s, e in zip(starts.tolist(), ends.tolist(), strict=True)]
    return [[[rings[j] for j in poly] for poly in ids] for ids in index]


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(
            f"{path}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
        ) from None


def _meta_float(meta: dict[str, Any], key: str, path: Path) -> float:
    value = meta.get(key)
    if not _is_number(value) or not math.isfinite(float(value)):
        raise UsageError(f"{path}: {FOREIGN_MEMBER}.{key} must be a number, got {value!r}")
    return float(value)


def load_geojson(
    path: str | os.PathLike[str],
    *,
    default_height_m: float = DEFAULT_HEIGHT_M,
    margin_m: float = MAP_MARGIN_M,
) -> World:
    """Load a FeatureCollection of building footprints as a :class:`World`.

    Parameters
    ----------
    path:
        The GeoJSON file.
    default_height_m:
        Height given (with a ``warnings.warn``) to features with neither ``height`` nor
        ``building:levels``.
    margin_m:
        Free margin around the buildings' extent when the file gives no map area.

    Returns
    -------
    World
        Buildings in file order (each polygon part of a MultiPolygon is one building), in
        the local frame around the saved origin, else around the centre of the bbox of all
        coordinates.

    Raises
    ------
    UsageError
        The file is missing or malformed; the message names the file and the feature.

    """
    path = Path(path)
    return world_from_doc(
        _read_json(path), path, default_height_m=default_height_m, margin_m=margin_m
    )


def lonlat_centre(lonlat: np.ndarray) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the centre of the bbox of (k, 2) [lon, lat] positions."""
    lons = lonlat[:, 0]
    if lons.max() - lons.min() > 180.0:  # straddles the antimeridian
        lons = np.where(lons < 0.0, lons + 360.0, lons)
    lon0 = 0.5 * float(lons.min() + lons.max())
    lon0 = lon0 - 360.0 if lon0 >= 180.0 else lon0
    return 0.5 * float(lonlat[:, 1].min() + lonlat[:, 1].max()), lon0


def _project(lonlat: np.ndarray, lat0: float, lon0: float) -> np.ndarray:
    """(k, 2) [lon, lat] -> (k, 2) (north_m, east_m) around the origin (surface, h = 0)."""
    n, e = geodetic_to_local(lonlat[:, 1], lonlat[:, 0], lat0, lon0)
    return np.column_stack([np.asarray(n, dtype=np.float64), np.asarray(e, dtype=np.float64)])


def _bbox_bounds(bbox: object, lat0: float, lon0: float, path: Path) -> tuple[float, ...]:
    """Local bounds of an RFC 7946 ``bbox`` [west, south, east, north] (2-D or 3-D)."""
    ok = isinstance(bbox, list) and len(bbox) in (4, 6) and all(_is_number(v) for v in bbox)
    if ok:
        assert isinstance(bbox, list)
        k = len(bbox) // 2
        w, s, e, n = float(bbox[0]), float(bbox[1]), float(bbox[k]), float(bbox[k + 1])
        ok = -180.0 <= w < e <= 180.0 and -90.0 <= s < n <= 90.0
    if not ok:
        raise UsageError(
            f"{path}: bbox must be [west, south, east, north] in degrees with west < east "
            f"and south < north, got {bbox!r}"
        )
    corners = _project(np.array([[w, s], [w, n], [e, s], [e, n]]), lat0, lon0)
    mn, mx = corners.min(axis=0), corners.max(axis=0)
    return (float(mn[0]), float(mn[1]), float(mx[0]), float(mx[1]))


def world_from_doc(
    doc: Any,
    path: Path,
    *,
    default_height_m: float = DEFAULT_HEIGHT_M,
    margin_m: float = MAP_MARGIN_M,
) -> World:
    """:func:`load_geojson` of an already parsed document; ``path`` names it in messages."""
    features, meta = _collection(doc, path)
    parts = _building_parts(features, path, default_height_m)
    lat0, lon0 = _origin(meta, parts, path)
    buildings = _local_buildings(parts, lat0, lon0)
    bounds, bounds_given = _map_bounds(doc, meta, buildings, lat0, lon0, margin_m, path)
    kind, seed, name = _identity(meta, path)
    return World(
        buildings=tuple(buildings),
        bounds_m=bounds,
        origin_lat_deg=lat0,
        origin_lon_deg=lon0,
        kind=kind,
        seed=seed,
        name=name,
        bounds_given=bounds_given,
    )


#: One building as read: rings [lon, lat], height, min height, indices of reversed rings.
_Part = tuple[list[np.ndarray], float, float, set[int]]


def _collection(doc: Any, path: Path) -> tuple[list[Any], dict[str, Any] | None]:
    """The FeatureCollection's features and its ``uav_companion`` member (None if absent)."""
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        found = doc.get("type") if isinstance(doc, dict) else type(doc).__name__
        raise UsageError(f"{path}: expected a GeoJSON FeatureCollection, got {found!r}")
    features = doc.get("features")
    if not isinstance(features, list):
        raise UsageError(f"{path}: 'features' must be a list")
    meta = doc.get(FOREIGN_MEMBER)
    if meta is not None and not isinstance(meta, dict):
        raise UsageError(f"{path}: {FOREIGN_MEMBER} must be an object")
    return features, meta


def _building_parts(features: list[Any], path: Path, default_height_m: float) -> list[_Part]:
    """Every polygon of every feature, in file order, with its heights (checked)."""
    parts: list[_Part] = []
    fast = _all_polygons_fast(features)
    for i, feat in enumerate(features):
        label = _feature_label(i, feat)
        try:
            if not isinstance(feat, dict) or feat.get("type") != "Feature":
                raise ValueError("is not a GeoJSON Feature")
            if feat.get("geometry") is None:
                raise ValueError("has no geometry")
            props = feat.get("properties") or {}
            if not isinstance(props, dict):
                raise ValueError("properties must be an object")
            polys = fast[i] if fast is not None else _polygons(feat["geometry"])
            height = _feature_height(props)
            if height is None:
                warnings.warn(
                    f"{path}: {label} has no height; using {default_height_m:g} m",
                    stacklevel=4,  # the caller of load_geojson
                )
                height = float(default_height_m)
            low = _feature_min_height(props, height)
            rev = props.get(_REVERSED_PROP, [])
            reversed_rings = {int(r) for r in rev} if isinstance(rev, list) else set()
        except ValueError as exc:
            raise UsageError(f"{path}: {label} {exc}") from None
        for rings in polys:
            parts.append((rings, height, low, reversed_rings))
    return parts


def _origin(meta: dict[str, Any] | None, parts: list[_Part], path: Path) -> tuple[float, float]:
    """(lat_deg, lon_deg) of the local frame: the saved origin, else the buildings' centre."""
    if meta is not None:
        return _meta_float(meta, "origin_lat_deg", path), _meta_float(meta, "origin_lon_deg", path)
    if parts:
        return lonlat_centre(np.vstack([r for rings, *_ in parts for r in rings]))
    raise UsageError(f"{path}: no buildings and no {FOREIGN_MEMBER}.origin to anchor the map")


def _local_buildings(parts: list[_Part], lat0: float, lon0: float) -> list[Building]:
    """The parts as :class:`Building` objects in the local frame (one projection call)."""
    buildings: list[Building] = []
    if not parts:
        return buildings
    ne = _project(np.vstack([r for rings, *_ in parts for r in rings]), lat0, lon0)
    pos = 0
    for rings, height, low, reversed_rings in parts:
        local = []
        for j, r in enumerate(rings):
            ring = ne[pos : pos + len(r)]
            pos += len(r)
            local.append(np.ascontiguousarray(ring[::-1] if j in reversed_rings else ring))
        buildings.append(Building(rings=tuple(local), height_m=height, min_height_m=low))
    return buildings


def _map_bounds(
    doc: dict[str, Any],
    meta: dict[str, Any] | None,
    buildings: list[Building],
    lat0: float,
    lon0: float,
    margin_m: float,
    path: Path,
) -> tuple[tuple[float, float, float, float], bool]:
    """(map area, whether the file gave it).

    The saved ``bounds_m``, else the ``bbox``, else the buildings' extent grown by
    ``margin_m``.
    """
    saved_bounds = meta.get("bounds_m") if meta is not None else None
    if saved_bounds is not None:
        if (
            not isinstance(saved_bounds, list)
            or len(saved_bounds) != 4
            or not all(_is_number(b) for b in saved_bounds)
            or not (saved_bounds[0] < saved_bounds[2] and saved_bounds[1] < saved_bounds[3])
        ):
            raise UsageError(
                f"{path}: {FOREIGN_MEMBER}.bounds_m must be [north_min, east_min, north_max, "
                f"east_max] with min < max, got {saved_bounds!r}"
            )
        return tuple(float(b) for b in saved_bounds), True  # type: ignore[return-value]
    if doc.get("bbox") is not None:
        return _bbox_bounds(doc["bbox"], lat0, lon0, path), True  # type: ignore[return-value]
    if buildings:
        allne = np.vstack([b.exterior for b in buildings])
        mn = allne.min(axis=0) - margin_m
        mx = allne.max(axis=0) + margin_m
        return (float(mn[0]), float(mn[1]), float(mx[0]), float(mx[1])), False
    raise UsageError(f"{path}: no buildings and no {FOREIGN_MEMBER}.bounds_m or bbox")


def _identity(meta: dict[str, Any] | None, path: Path) -> tuple[str, int | None, str]:
    """(kind, seed, name) of the world: saved ones, else ``geojson``, none, the file's stem."""
    kind, seed, name = "geojson", None, path.stem
    if meta is not None:
        kind = str(meta.get("kind") or kind)
        s = meta.get("seed")
        seed = s if isinstance(s, int) and not isinstance(s, bool) else None
        name = str(meta.get("name") or name)
    return kind, seed, name


def _ne_to_lonlat(ne: np.ndarray, lat0: float, lon0: float) -> np.ndarray:
    """Inverse of the loader's projection (h = 0 surface points), (k, 2) -> (k, 2) [lon, lat].

    :func:`fdm.frames.local_to_geodetic` maps a tangent-plane point, which lies above the
    ellipsoid; the loader reads surface points (h = 0). A few fixed-point corrections make
    the two exact inverses (error < 1e-9 m).
    """
    tgt_e = ne[:, 1].astype(np.float64)
    tgt_n = ne[:, 0].astype(np.float64)
    e, n = tgt_e.copy(), tgt_n.copy()
    for _ in range(4):
        lat, lon = local_to_geodetic(n, e, lat0, lon0)
        n2, e2 = geodetic_to_local(lat, lon, lat0, lon0)
        de = tgt_e - e2
        dn = tgt_n - n2
        if (
            max(float(np.max(np.abs(de), initial=0.0)), float(np.max(np.abs(dn), initial=0.0)))
            < 1e-10
        ):
            break
        e = e + de
        n = n + dn
    return np.column_stack([lon, lat])


def _ccw_rings(lonlat: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Counter-clockwise flag of each ring packed back to back in (k, 2) [lon, lat]."""
    if not len(lengths):
        return np.zeros(0, dtype=bool)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    nxt = np.arange(len(lonlat)) + 1
    nxt[starts + lengths - 1] = starts  # each ring's last vertex closes to its first
    x, y = lonlat[:, 0], lonlat[:, 1]
    twice_area = np.add.reduceat(x * y[nxt] - x[nxt] * y, starts)
    return twice_area > 0.0


def save_geojson(
    world: World, path: str | os.PathLike[str], *, provenance: dict[str, Any] | None = None
) -> Path:
    """Write a world as an RFC 7946 FeatureCollection, atomically; returns the path.

    One Polygon feature per building with its ``height`` in metres (and ``min_height``
    when above the ground); rings closed, exterior counter-clockwise and holes clockwise
    (a ring stored the other way round is reversed and marked, so loading restores its
    vertex order). The foreign member ``"uav_companion"`` stores the origin, the bounds
    (only when the map area was given: a derived one is derived again on loading), kind,
    seed and name; ``provenance`` goes into :data:`PROVENANCE_MEMBER`.
    """
    path = Path(path)
    lat0, lon0 = world.origin_lat_deg, world.origin_lon_deg
    rings_all = [r for b in world.buildings for r in b.rings]
    lonlat = _ne_to_lonlat(np.vstack(rings_all), lat0, lon0) if rings_all else np.zeros((0, 2))
    lengths = np.array([len(r) for r in rings_all], dtype=np.int64)
    ccw = _ccw_rings(lonlat, lengths).tolist()
    positions = lonlat.tolist()
    features = []
    pos = 0
    ring = 0
    for b in world.buildings:
        coords = []
        reversed_rings = []
        for j, r in enumerate(b.rings):
            ll = positions[pos : pos + len(r)]
            pos += len(r)
            if ccw[ring] != (j == 0):
                # the loader reverses marked rings back: an exact inverse
                ll = ll[::-1]
                reversed_rings.append(j)
            ring += 1
            ll.append(ll[0])
            coords.append(ll)
        props: dict[str, Any] = {"height": float(b.height_m)}
        if b.min_height_m > 0:
            props["min_height"] = float(b.min_height_m)
        if reversed_rings:
            props[_REVERSED_PROP] = reversed_rings
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Polygon", "coordinates": coords},
            }
        )
    meta: dict[str, Any] = {"origin_lat_deg": lat0, "origin_lon_deg": lon0}
    if world.bounds_given:
        meta["bounds_m"] = [float(x) for x in world.bounds_m]
    meta |= {"kind": world.kind, "seed": world.seed, "name": world.name}
    doc: dict[str, Any] = {"type": "FeatureCollection", FOREIGN_MEMBER: meta}
    if provenance is not None:
        doc[PROVENANCE_MEMBER] = provenance
    doc["features"] = features
    text = json.dumps(doc, separators=(",", ":"), allow_nan=False)
    return atomic_write_text(path, text + "\n")


def load_world(spec: str, rng: np.random.Generator | None = None) -> World:
    """A world from a spec: a city type (``I``..``IV``, ``mixed``) or a GeoJSON file.

    ``rng`` drives procedural generation; when it is None a fixed seed 0 is used so the
    result stays deterministic. File specs must end in ``.geojson`` or ``.json``.
    """
    from fdm.cities import CITY_KINDS, generate_city

    if spec in CITY_KINDS or spec == "mixed":
        return generate_city(spec, rng if rng is not None else np.random.default_rng(0))
    if spec.lower().endswith((".geojson", ".json")):
        return load_geojson(spec)
    raise UsageError(
        f"unknown world {spec!r}; allowed: {', '.join(CITY_KINDS)}, mixed, "
        "or a path ending in .geojson/.json"
    )
