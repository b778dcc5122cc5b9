r"""OpenStreetMap buildings in: tags -> heights (pure), and the pyosmium adapter.

``uav-companion world import`` turns an OSM extract (``.osm``, ``.osm.pbf``) or a GeoJSON
export of one into the project's GeoJSON world (:mod:`fdm.geojson`). Buildings are the
ways and ``type=multipolygon`` relations tagged ``building`` or ``building:part``
(courtyards, i.e. inner rings, are kept as holes); the areas are assembled by libosmium
through pyosmium (an optional extra: ``pip install 'uav-companion[osm]'``).

Height rules (:func:`building_height`), in this order:

1. ``height``: metres, parsed by :func:`parse_height_m`: ``"25"``, ``"25 m"``, ``"25m"``,
   ``"82 ft"``, ``"82'"``, ``"82'6\""`` (feet and inches); a ``;``-separated list
   (``"3;4"``, OSM's multiple values) takes the largest value, the conservative choice for
   an obstacle. Anything else (``"tall"``, ``"12,5"``, zero, negative) is *unparsable*: it
   is counted and the next rule applies.
2. ``building:levels`` x :data:`STOREY_HEIGHT_M` (3 m per storey).
3. :data:`DEFAULT_HEIGHT_M` (30 m, above most untagged buildings: over-estimating an
   obstacle is the safe error), counted as ``height_default``.

``min_height`` (same units), else ``building:min_level`` x 3 m, is kept as the building's
``min_height_m`` (the underside of an overhang; 2-D flight treats the whole column as
solid). A value that does not parse or is not below the height is dropped and counted.

A building way that is not closed is skipped and counted (``unclosed_ways_skipped``);
libosmium drops a relation whose rings do not close. With ``--bbox S,W,N,E`` only the
buildings whose footprint bounding box meets the box are kept, and the box becomes the
map area; without it the map area is the default of :func:`fdm.geojson.load_geojson`.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from fdm.errors import UsageError

#: Metres per storey for ``building:levels`` / ``building:min_level``.
STOREY_HEIGHT_M = 3.0
#: Height of a building with no usable height or levels tag.
DEFAULT_HEIGHT_M = 30.0
#: Metres per international foot.
FOOT_M = 0.3048

#: Tags that make a way or relation a building.
BUILDING_KEYS = ("building", "building:part")

_NUM = r"([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)"
_METRES_RE = re.compile(rf"^{_NUM}\s*(m|meters?|metres?)?$")
_FEET_RE = re.compile(rf"^{_NUM}\s*(ft|feet|foot)$")
_FEET_INCHES_RE = re.compile(rf"^{_NUM}\s*'\s*(?:{_NUM}\s*\")?$")


def _one_value(text: str, units: bool) -> float | None:
    """One value of a height/levels tag in metres (levels: a plain number), else None."""
    t = text.strip()
    if (m := _METRES_RE.match(t)) is not None:
        if m.group(2) is not None and not units:
            return None
        return float(m.group(1))
    if not units:
        return None
    if (m := _FEET_RE.match(t)) is not None:
        return float(m.group(1)) * FOOT_M
    if (m := _FEET_INCHES_RE.match(t)) is not None:
        inches = float(m.group(2)) if m.group(2) is not None else 0.0
        return (float(m.group(1)) + inches / 12.0) * FOOT_M
    return None


@functools.lru_cache(maxsize=4096)
def _text_value(text: str, units: bool) -> float | None:
    """The largest of the ``;``-separated values of a tag, or None if one does not parse.

    Cached: a city's height tags repeat a few hundred distinct values.
    """
    parts = [_one_value(p, units) for p in text.split(";")]
    if any(p is None for p in parts):
        return None
    return max(p for p in parts if p is not None)


def parse_height_m(
    value: object, what: str = "height", *, units: bool = True, allow_zero: bool = False
) -> float:
    """A positive height in metres from a number or an OSM tag value (see the module doc).

    ``units=False`` parses a storey count (``building:levels``): a plain number or a
    ``;`` list of them. ``allow_zero`` accepts 0 (an underside on the ground). Raises
    ``ValueError`` naming ``what`` and the value.
    """
    if isinstance(value, int | float) and not isinstance(value, bool):
        h = float(value)
    elif isinstance(value, str):
        parsed = _text_value(value, units)
        if parsed is None:
            allowed = "a number with an optional unit m or ft" if units else "a number"
            raise ValueError(f"{what} {value!r} is not a height ({allowed})")
        h = parsed
    else:
        raise ValueError(f"{what} {value!r} is not a number")
    if not math.isfinite(h):
        raise ValueError(f"{what} {value!r} is not finite")
    if h < 0:
        raise ValueError(f"{what} {value!r} is negative")
    if h == 0 and not allow_zero:
        raise ValueError(f"{what} {value!r} is zero")
    return h


class HeightEstimate(NamedTuple):
    """A building's vertical extent and where it came from.

    ``source`` is ``"height"``, ``"levels"`` or ``"default"``; ``unparsable`` names the
    tags that were present but could not be read (``height``, ``building:levels``,
    ``min_height``, ``building:min_level``).
    """

    height_m: float
    min_height_m: float
    source: str
    unparsable: tuple[str, ...]


def _try(
    tags: Mapping[str, Any], key: str, bad: list[str], *, units: bool, allow_zero: bool = False
) -> float | None:
    value = tags.get(key)
    if value is None:
        return None
    try:
        return parse_height_m(value, key, units=units, allow_zero=allow_zero)
    except ValueError:
        bad.append(key)
        return None


def building_height(
    tags: Mapping[str, Any], default_height_m: float = DEFAULT_HEIGHT_M
) -> HeightEstimate:
    """Height and underside of a building from its OSM tags (rules in the module doc)."""
    bad: list[str] = []
    height = _try(tags, "height", bad, units=True)
    source = "height"
    if height is None:
        levels = _try(tags, "building:levels", bad, units=False)
        if levels is not None:
            height, source = levels * STOREY_HEIGHT_M, "levels"
        else:
            height, source = float(default_height_m), "default"
    low = _try(tags, "min_height", bad, units=True, allow_zero=True)
    if low is None and "min_height" not in tags:
        level = _try(tags, "building:min_level", bad, units=False, allow_zero=True)
        low = None if level is None else level * STOREY_HEIGHT_M
    if low is not None and low >= height:
        bad.append("min_height" if "min_height" in tags else "building:min_level")
        low = None
    return HeightEstimate(height, 0.0 if low is None else low, source, tuple(bad))


@dataclass
class ImportStats:
    """What an import read, estimated and skipped (written into the provenance)."""

    buildings: int = 0
    polygons: int = 0
    multipolygon_relations: int = 0
    holes: int = 0
    height_from_tag: int = 0
    height_from_levels: int = 0
    height_default: int = 0
    unparsable_height_tags: int = 0
    min_height_kept: int = 0
    min_height_dropped: int = 0
    unclosed_ways_skipped: int = 0
    invalid_geometry_skipped: int = 0
    outside_bbox: int = 0

    def to_dict(self) -> dict[str, int]:
        """Plain dict for the provenance member."""
        return asdict(self)

    def summary(self) -> str:
        """One line for the terminal."""
        return (
            f"{self.buildings} buildings ({self.polygons} footprints, "
            f"{self.multipolygon_relations} multipolygon relations, {self.holes} holes); "
            f"heights: {self.height_from_tag} from height, {self.height_from_levels} from "
            f"building:levels, {self.height_default} default ({self.unparsable_height_tags} "
            f"unparsable tags); skipped: {self.unclosed_ways_skipped} unclosed ways, "
            f"{self.invalid_geometry_skipped} invalid, {self.outside_bbox} outside the bbox"
        )


@dataclass
class OsmBuilding:
    """One building as read: ``polygons`` of closed rings of ``[lon, lat]`` positions."""

    osm_id: str
    tags: dict[str, str]
    polygons: list[list[list[list[float]]]] = field(default_factory=list)

    def lonlat_bounds(self) -> tuple[float, float, float, float]:
        """(west, south, east, north) of the exterior rings."""
        lons = [pos[0] for poly in self.polygons for pos in poly[0]]
        lats = [pos[1] for poly in self.polygons for pos in poly[0]]
        return min(lons), min(lats), max(lons), max(lats)


def parse_bbox(text: str) -> tuple[float, float, float, float]:
    """``"S,W,N,E"`` in degrees -> (south, west, north, east); UsageError naming --bbox."""
    parts = text.split(",")
    try:
        if len(parts) != 4:
            raise ValueError
        s, w, n, e = (float(p) for p in parts)
    except ValueError:
        raise UsageError(
            f"--bbox: expected S,W,N,E in degrees (e.g. 47.37,8.53,47.38,8.55), got {text!r}"
        ) from None
    if not all(math.isfinite(x) for x in (s, w, n, e)):
        raise UsageError(f"--bbox: S,W,N,E must be finite, got {text!r}")
    if not (-90.0 <= s < n <= 90.0 and -180.0 <= w < e <= 180.0):
        raise UsageError(f"--bbox: needs -90 <= S < N <= 90 and -180 <= W < E <= 180, got {text!r}")
    return s, w, n, e


def select_buildings(
    buildings: Iterable[OsmBuilding],
    bbox: tuple[float, float, float, float] | None,
    default_height_m: float,
    stats: ImportStats,
) -> list[dict[str, Any]]:
    """Project-format GeoJSON features of the buildings in the bbox; updates ``stats``."""
    features = []
    for b in buildings:
        if not b.polygons:
            stats.invalid_geometry_skipped += 1
            continue
        if bbox is not None:
            w, s, e, n = b.lonlat_bounds()
            if w > bbox[3] or e < bbox[1] or s > bbox[2] or n < bbox[0]:
                stats.outside_bbox += 1
                continue
        est = building_height(b.tags, default_height_m)
        stats.buildings += 1
        stats.polygons += len(b.polygons)
        stats.holes += sum(len(p) - 1 for p in b.polygons)
        stats.multipolygon_relations += b.osm_id.startswith("relation/")
        stats.height_from_tag += est.source == "height"
        stats.height_from_levels += est.source == "levels"
        stats.height_default += est.source == "default"
        stats.unparsable_height_tags += sum(
            k in ("height", "building:levels") for k in est.unparsable
        )
        stats.min_height_dropped += sum(
            k in ("min_height", "building:min_level") for k in est.unparsable
        )
        stats.min_height_kept += est.min_height_m > 0
        props: dict[str, Any] = {"height": est.height_m}
        if est.min_height_m > 0:
            props["min_height"] = est.min_height_m
        coords = b.polygons
        geometry = (
            {"type": "Polygon", "coordinates": coords[0]}
            if len(coords) == 1
            else {"type": "MultiPolygon", "coordinates": coords}
        )
        features.append({"type": "Feature", "properties": props, "geometry": geometry})
    return features


# -- adapters: OSM files through pyosmium, GeoJSON exports -------------------------------


#: The tags a building's height is read from (the only ones copied out of libosmium).
HEIGHT_KEYS = ("height", "building:levels", "min_height", "building:min_level")


def read_osm(path: Path, stats: ImportStats) -> Iterator[OsmBuilding]:
    """Buildings of an ``.osm`` / ``.osm.pbf`` file (areas assembled by libosmium).

    Each area becomes WKB in libosmium, and all of them are split into rings at once with
    shapely (a Python loop over the nodes would dominate the import). Counts unclosed
    building ways in ``stats``. Raises UsageError when pyosmium is missing or the file
    cannot be read.
    """
    try:
        import osmium
    except ImportError:
        raise UsageError(
            "world import: reading OSM files needs pyosmium: pip install 'uav-companion[osm]'"
        ) from None
    import shapely

    keys = osmium.filter.KeyFilter(*BUILDING_KEYS)
    proc = osmium.FileProcessor(str(path)).with_areas(keys).with_filter(keys)
    wkb = osmium.geom.WKBFactory()
    found: list[OsmBuilding] = []
    blobs: list[str | None] = []
    try:
        for item in proc:
            obj: Any = item  # the iterator yields the union of all OSM object types
            if obj.is_way():
                if not obj.is_closed():
                    stats.unclosed_ways_skipped += 1
                continue
            if not obj.is_area():
                continue
            kind = "way" if obj.from_way() else "relation"
            tags = obj.tags
            wanted = {k: tags.get(k) for k in HEIGHT_KEYS if k in tags}
            found.append(OsmBuilding(f"{kind}/{obj.orig_id()}", wanted))
            try:
                blobs.append(wkb.create_multipolygon(obj))
            except (osmium.InvalidLocationError, RuntimeError):
                blobs.append(None)  # no polygons: counted as invalid geometry
    except RuntimeError as exc:
        raise UsageError(f"{path}: cannot read as OSM data: {exc}") from None
    geoms = shapely.from_wkb(np.array(blobs, dtype=object), on_invalid="ignore")
    polys, of_building = shapely.get_parts(geoms, return_index=True)
    rings, of_poly = shapely.get_rings(polys, return_index=True)
    coords, of_ring = shapely.get_coordinates(rings, return_index=True)
    cuts = np.flatnonzero(np.diff(of_ring)) + 1
    positions = [c.tolist() for c in np.split(coords, cuts)] if len(coords) else []
    prev_poly = -1
    for r, poly in enumerate(of_poly.tolist()):
        b = found[int(of_building[poly])]
        if poly != prev_poly:
            b.polygons.append([])
            prev_poly = poly
        b.polygons[-1].append(positions[r])
    yield from found


def read_geojson_export(path: Path, stats: ImportStats) -> Iterator[OsmBuilding]:
    """Buildings of a GeoJSON export of OSM data (osmtogeojson, Overpass, QGIS).

    Tags are the feature's properties (or their ``tags`` object); Polygon/MultiPolygon
    features are buildings, LineString features tagged as buildings are unclosed ways
    (counted), other geometries are skipped. A feature whose rings are malformed is a
    UsageError naming it.
    """
    from fdm.geojson import _feature_label, _polygons, _read_json

    doc = _read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("features"), list):
        raise UsageError(f"{path}: expected a GeoJSON FeatureCollection")
    for i, feat in enumerate(doc["features"]):
        if not isinstance(feat, dict):
            raise UsageError(f"{path}: feature {i} is not a GeoJSON Feature")
        props = feat.get("properties") or {}
        tags = props.get("tags") if isinstance(props.get("tags"), dict) else props
        tags = {str(k): v for k, v in tags.items()} if isinstance(tags, dict) else {}
        geometry = feat.get("geometry")
        gtype = geometry.get("type") if isinstance(geometry, dict) else None
        if gtype not in ("Polygon", "MultiPolygon"):
            if gtype == "LineString" and any(k in tags for k in BUILDING_KEYS):
                stats.unclosed_ways_skipped += 1
            else:
                stats.invalid_geometry_skipped += 1
            continue
        try:
            polys = _polygons(geometry)
        except ValueError as exc:
            raise UsageError(f"{path}: {_feature_label(i, feat)} {exc}") from None
        fid = feat.get("id", props.get("@id", f"feature/{i}"))
        closed = [[np.vstack([r, r[:1]]).tolist() for r in poly] for poly in polys]
        yield OsmBuilding(str(fid), tags, closed)


def import_world_doc(
    path: str | Path,
    *,
    bbox: tuple[float, float, float, float] | None = None,
    default_height_m: float = DEFAULT_HEIGHT_M,
    imported_utc: str,
) -> tuple[dict[str, Any], ImportStats]:
    """The project-format FeatureCollection (in memory) of an OSM or GeoJSON file.

    ``imported_utc`` is the provenance date (injected: the caller reads the clock). The
    document carries the origin (bbox centre, else the centre of all footprints), the map
    area as an RFC 7946 ``bbox`` member when ``bbox`` is given, and the provenance
    (:data:`fdm.geojson.PROVENANCE_MEMBER`).
    """
    from fdm.geojson import FOREIGN_MEMBER, PROVENANCE_MEMBER, lonlat_centre

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{p}: no such file")
    if not (math.isfinite(default_height_m) and default_height_m > 0):
        raise UsageError(f"--default-height: must be a positive number, got {default_height_m}")
    name = p.name.lower()
    stats = ImportStats()
    if name.endswith((".osm", ".osm.pbf", ".pbf", ".osm.bz2", ".osm.gz", ".o5m", ".opl")):
        source = read_osm(p, stats)
    elif name.endswith((".geojson", ".json")):
        source = read_geojson_export(p, stats)
    else:
        raise UsageError(
            f"{p}: unknown input format (allowed: .osm, .osm.pbf, .osm.gz, .osm.bz2, .geojson)"
        )
    features = select_buildings(source, bbox, default_height_m, stats)
    if not features and bbox is None:
        raise UsageError(f"{p}: no buildings found (ways/relations tagged building)")
    meta: dict[str, Any] = {"kind": "osm", "seed": None, "name": p.name.split(".")[0]}
    if bbox is not None:
        s, w, n, e = bbox
        meta["origin_lat_deg"], meta["origin_lon_deg"] = 0.5 * (s + n), 0.5 * (w + e)
    else:
        pts = np.array([pos for f in features for poly in _polygons_of(f) for pos in poly[0]])
        meta["origin_lat_deg"], meta["origin_lon_deg"] = lonlat_centre(pts)
    provenance = {
        "source": p.name,
        "source_bytes": p.stat().st_size,
        "imported_utc": imported_utc,
        "tool": "uav-companion world import",
        "bbox_swne_deg": list(bbox) if bbox is not None else None,
        "storey_height_m": STOREY_HEIGHT_M,
        "default_height_m": float(default_height_m),
        "counts": stats.to_dict(),
    }
    doc: dict[str, Any] = {"type": "FeatureCollection"}
    if bbox is not None:
        doc["bbox"] = [bbox[1], bbox[0], bbox[3], bbox[2]]  # RFC 7946: W, S, E, N
    doc |= {
        FOREIGN_MEMBER: meta,
        PROVENANCE_MEMBER: provenance,
        "features": features,
    }
    return doc, stats


def _polygons_of(feature: dict[str, Any]) -> list[Any]:
    geom = feature["geometry"]
    return [geom["coordinates"]] if geom["type"] == "Polygon" else geom["coordinates"]
