"""GeoJSON worlds: load and save building footprints as an RFC 7946 FeatureCollection.

A world file is a ``FeatureCollection`` whose features are building footprints
(``Polygon`` or ``MultiPolygon``; every polygon part becomes one :class:`~fdm.world.Building`)
in WGS84 ``[lon, lat]`` positions, with the building height in metres in the ``height``
property. OSM-style values are accepted too: ``"45"``, ``"45 m"``, and ``building:levels``
times 3 m when there is no height. Footprints may be non-convex and have holes.

Positions are projected to the local (north_m, east_m) frame with :mod:`fdm.frames` (geodetic ->
ENU on the ellipsoid surface, h = 0, around the origin). Files written by
:func:`save_geojson` carry a foreign member ``"uav_companion"`` with the origin, map
bounds, kind, seed and name, so ``load_geojson(save_geojson(world, path))`` reproduces
the world to well below a micrometre.

Malformed input raises :class:`fdm.errors.UsageError` with a one-line message naming the
file and the feature (index, and ``id``/``name`` when present).
"""

from __future__ import annotations

import json
import math
import os
import re
import warnings
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from fdm.atomic import atomic_write_text
from fdm.errors import UsageError
from fdm.frames import geodetic_to_local, local_to_geodetic
from fdm.world import Building, World

#: Name of our foreign member (top level) and of the per-feature ring-order marker.
FOREIGN_MEMBER = "uav_companion"
_REVERSED_PROP = "uav_companion:reversed_rings"

#: Metres per storey used for ``building:levels``.
LEVEL_HEIGHT_M = 3.0

_HEIGHT_RE = re.compile(
    r"^\s*([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*(m|meters?|metres?)?\s*$"
)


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


def _parse_height(value: object, what: str) -> float:
    """A height in metres from a number or an OSM-style string; raises ValueError."""
    if _is_number(value):
        h = float(value)
    elif isinstance(value, str):
        m = _HEIGHT_RE.match(value)
        if not m:
            raise ValueError(f"{what} {value!r} is not a height in metres")
        h = float(m.group(1))
    else:
        raise ValueError(f"{what} {value!r} is not a number")
    if not math.isfinite(h):
        raise ValueError(f"{what} {value!r} is not finite")
    if h < 0:
        raise ValueError(f"{what} {value!r} is negative")
    if h == 0:
        raise ValueError(f"{what} {value!r} is zero")
    return h


def _feature_height(props: dict[str, Any]) -> float | None:
    """Height from ``height`` or ``building:levels``; None if neither is present."""
    if props.get("height") is not None:
        return _parse_height(props["height"], "height")
    levels = props.get("building:levels")
    if levels is not None:
        return LEVEL_HEIGHT_M * _parse_height(levels, "building:levels")
    return None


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
    default_height_m: float = 30.0,
    margin_m: float = 100.0,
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
        Free margin around the buildings' extent when the file has no saved bounds.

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
    doc = _read_json(path)
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        found = doc.get("type") if isinstance(doc, dict) else type(doc).__name__
        raise UsageError(f"{path}: expected a GeoJSON FeatureCollection, got {found!r}")
    features = doc.get("features")
    if not isinstance(features, list):
        raise UsageError(f"{path}: 'features' must be a list")
    meta = doc.get(FOREIGN_MEMBER)
    if meta is not None and not isinstance(meta, dict):
        raise UsageError(f"{path}: {FOREIGN_MEMBER} must be an object")

    # (rings [lon, lat], height, reversed ring indices) per building
    parts: list[tuple[list[np.ndarray], float, set[int]]] = []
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
            polys = _polygons(feat["geometry"])
            height = _feature_height(props)
            rev = props.get(_REVERSED_PROP, [])
            reversed_rings = {int(r) for r in rev} if isinstance(rev, list) else set()
        except ValueError as exc:
            raise UsageError(f"{path}: {label} {exc}") from None
        if height is None:
            warnings.warn(
                f"{path}: {label} has no height; using {default_height_m:g} m",
                stacklevel=2,
            )
            height = float(default_height_m)
        for rings in polys:
            parts.append((rings, height, reversed_rings))

    if meta is not None:
        lat0 = _meta_float(meta, "origin_lat_deg", path)
        lon0 = _meta_float(meta, "origin_lon_deg", path)
    elif parts:
        allpts = np.vstack([r for rings, _, _ in parts for r in rings])
        lons = allpts[:, 0]
        if lons.max() - lons.min() > 180.0:  # straddles the antimeridian
            lons = np.where(lons < 0.0, lons + 360.0, lons)
        lon0 = 0.5 * float(lons.min() + lons.max())
        lon0 = lon0 - 360.0 if lon0 >= 180.0 else lon0
        lat0 = 0.5 * float(allpts[:, 1].min() + allpts[:, 1].max())
    else:
        raise UsageError(f"{path}: no buildings and no {FOREIGN_MEMBER}.origin to anchor the map")

    buildings: list[Building] = []
    if parts:
        flat = np.vstack([r for rings, _, _ in parts for r in rings])
        n, e = geodetic_to_local(flat[:, 1], flat[:, 0], lat0, lon0)
        ne = np.column_stack([n, e])
        pos = 0
        for rings, height, reversed_rings in parts:
            local = []
            for j, r in enumerate(rings):
                ring = ne[pos : pos + len(r)]
                pos += len(r)
                local.append(np.ascontiguousarray(ring[::-1] if j in reversed_rings else ring))
            buildings.append(Building(rings=tuple(local), height_m=height))

    bounds: tuple[float, float, float, float]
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
        bounds = tuple(float(b) for b in saved_bounds)  # type: ignore[assignment]
    elif buildings:
        allne = np.vstack([b.exterior for b in buildings])
        mn = allne.min(axis=0) - margin_m
        mx = allne.max(axis=0) + margin_m
        bounds = (float(mn[0]), float(mn[1]), float(mx[0]), float(mx[1]))
    else:
        raise UsageError(f"{path}: no buildings and no {FOREIGN_MEMBER}.bounds_m")

    kind, seed, name = "geojson", None, path.stem
    if meta is not None:
        kind = str(meta.get("kind") or kind)
        s = meta.get("seed")
        seed = s if isinstance(s, int) and not isinstance(s, bool) else None
        name = str(meta.get("name") or name)
    return World(
        buildings=tuple(buildings),
        bounds_m=bounds,
        origin_lat_deg=lat0,
        origin_lon_deg=lon0,
        kind=kind,
        seed=seed,
        name=name,
    )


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


def _ccw_lonlat(ring: np.ndarray) -> bool:
    """True if a (k, 2) [lon, lat] ring is counter-clockwise."""
    x, y = ring[:, 0], ring[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0.0


def save_geojson(world: World, path: str | os.PathLike[str]) -> Path:
    """Write a world as an RFC 7946 FeatureCollection, atomically; returns the path.

    One Polygon feature per building with its ``height`` in metres; rings closed, exterior
    counter-clockwise and holes clockwise (a ring stored the other way round is reversed
    and marked, so loading restores its vertex order). The foreign member
    ``"uav_companion"`` stores the origin, bounds, kind, seed and name.
    """
    path = Path(path)
    lat0, lon0 = world.origin_lat_deg, world.origin_lon_deg
    rings_all = [r for b in world.buildings for r in b.rings]
    lonlat = _ne_to_lonlat(np.vstack(rings_all), lat0, lon0) if rings_all else np.zeros((0, 2))
    features = []
    pos = 0
    for b in world.buildings:
        coords = []
        reversed_rings = []
        for j, r in enumerate(b.rings):
            ll = lonlat[pos : pos + len(r)]
            pos += len(r)
            if _ccw_lonlat(ll) != (j == 0):
                # the loader reverses marked rings back: an exact inverse
                ll = ll[::-1]
                reversed_rings.append(j)
            closed = np.vstack([ll, ll[:1]])
            coords.append(closed.tolist())
        props: dict[str, Any] = {"height": float(b.height_m)}
        if reversed_rings:
            props[_REVERSED_PROP] = reversed_rings
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Polygon", "coordinates": coords},
            }
        )
    doc = {
        "type": "FeatureCollection",
        FOREIGN_MEMBER: {
            "origin_lat_deg": lat0,
            "origin_lon_deg": lon0,
            "bounds_m": [float(x) for x in world.bounds_m],
            "kind": world.kind,
            "seed": world.seed,
            "name": world.name,
        },
        "features": features,
    }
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
