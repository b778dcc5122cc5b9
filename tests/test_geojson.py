"""GeoJSON world files: loading, saving, round trips, OSM-style input and malformed files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from fdm.cities import CITY_KINDS, generate_city
from fdm.errors import UsageError
from fdm.geojson import load_geojson, load_world, save_geojson
from fdm.world import Building, World

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "missions" / "worlds" / "old_town.geojson"
FIXTURE = Path(__file__).resolve().parent / "data" / "nonconvex_hole.geojson"


def _ring_ccw_lonlat(ring: list[list[float]]) -> bool:
    return shapely.LinearRing(ring).is_ccw


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_round_trip_every_kind(kind: str, tmp_path: Path) -> None:
    w = generate_city(kind, np.random.default_rng(4))
    w = World(buildings=w.buildings, bounds_m=w.bounds_m, kind=w.kind, seed=4, name="t")
    path = save_geojson(w, tmp_path / "city.geojson")
    back = load_geojson(path)
    assert w.same_as(back, tol_m=1e-6)
    assert (back.kind, back.seed, back.name) == (kind, 4, "t")
    assert (back.origin_lat_deg, back.origin_lon_deg) == (w.origin_lat_deg, w.origin_lon_deg)
    assert np.array_equal(back.heights_m, w.heights_m)
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    assert len(doc["features"]) == len(w.buildings)
    for feat in doc["features"]:
        assert isinstance(feat["properties"]["height"], float)
        rings = feat["geometry"]["coordinates"]
        for j, ring in enumerate(rings):
            assert ring[0] == ring[-1] and len(ring) >= 4
            assert _ring_ccw_lonlat(ring) == (j == 0)  # RFC 7946 orientation
    assert [p.name for p in tmp_path.iterdir()] == ["city.geojson"]  # no temp file left


def test_round_trip_restores_non_rfc_vertex_order(tmp_path: Path) -> None:
    ext_cw = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 20.0], [0.0, 20.0]])  # CW in (e, n)
    hole_ccw = np.array([[5.0, 5.0], [5.0, 10.0], [10.0, 10.0], [10.0, 5.0]])
    w = World(
        buildings=(Building(rings=(ext_cw, hole_ccw), height_m=70.0),),
        bounds_m=(-50.0, -60.0, 80.0, 90.0),
        origin_lat_deg=-33.9,
        origin_lon_deg=151.2,
    )
    path = save_geojson(w, tmp_path / "w.json")
    rings = json.loads(path.read_text())["features"][0]["geometry"]["coordinates"]
    assert _ring_ccw_lonlat(rings[0]) and not _ring_ccw_lonlat(rings[1])
    back = load_geojson(path)
    assert w.same_as(back, tol_m=1e-6)
    assert back.origin_lat_deg == -33.9


def test_save_overwrites_atomically_and_empty_world(tmp_path: Path) -> None:
    target = tmp_path / "w.geojson"
    target.write_text("old content")
    w = World(buildings=(), bounds_m=(-10.0, -10.0, 10.0, 10.0))
    save_geojson(w, target)
    back = load_geojson(target)
    assert back.buildings == () and back.bounds_m == (-10.0, -10.0, 10.0, 10.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.geojson"]
    with pytest.raises(UsageError, match="does not exist"):
        save_geojson(w, tmp_path / "missing_dir" / "w.geojson")


def test_example_file_loads_and_round_trips(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match=r"feature 3 \(id=way/1004, name=Kiosk\) has no height"):
        w = load_geojson(EXAMPLE)
    # 8 features, one MultiPolygon with two parts
    assert len(w.buildings) == 9
    heights = [b.height_m for b in w.buildings]
    assert heights == [45.0, 62.0, 120.0, 120.0, 30.0, 24.0, 95.0, 54.5, 180.0]
    areas = [shapely.Polygon(b.rings[0], b.rings[1:]).area for b in w.buildings]
    assert areas[:8] == pytest.approx([1800, 2700, 400, 400, 48, 1200, 1440, 3700], rel=2e-4)
    assert [len(b.holes) for b in w.buildings] == [0, 1, 0, 0, 0, 0, 0, 1, 0]
    assert w.kind == "geojson" and w.name == "old_town"
    # no saved bounds: building extent plus the 100 m default margin
    ext = np.vstack([b.exterior for b in w.buildings])
    assert w.bounds_m[0] == pytest.approx(ext[:, 0].min() - 100.0)
    assert w.bounds_m[3] == pytest.approx(ext[:, 1].max() + 100.0)
    back = load_geojson(save_geojson(w, tmp_path / "town.geojson"))
    assert w.same_as(back, tol_m=1e-6)


def test_nonconvex_footprint_with_hole_area_and_origin() -> None:
    w = load_geojson(FIXTURE, margin_m=25.0)
    (b,) = w.buildings
    assert b.height_m == 54.5  # from "54.5 m"
    poly = shapely.Polygon(b.rings[0], b.rings[1:])
    assert poly.is_valid
    # L-shape 80x30 + 40x40 minus a 15x20 courtyard
    assert poly.area == pytest.approx(80 * 30 + 40 * 40 - 15 * 20, rel=1e-4)
    assert poly.convex_hull.area > 1.15 * shapely.Polygon(b.rings[0]).area
    # origin is the centre of the coordinates' bbox: the footprint is centred on 0, 0
    n0, e0, n1, e1 = b.bounds()
    assert n0 + n1 == pytest.approx(0.0, abs=0.01) and e0 + e1 == pytest.approx(0.0, abs=0.01)
    assert n1 - n0 == pytest.approx(70.0, abs=0.01) and e1 - e0 == pytest.approx(80.0, abs=0.01)
    assert w.bounds_m == pytest.approx((n0 - 25, e0 - 25, n1 + 25, e1 + 25))


def _fc(*features: dict, **extra: object) -> dict:
    return {"type": "FeatureCollection", "features": list(features), **extra}


def _square(lon: float = 8.54, lat: float = 47.37, d: float = 1e-4) -> list:
    return [[[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]]


def _feat(props: dict | None = None, geometry: object = "square", fid: object = None) -> dict:
    f: dict = {"type": "Feature", "properties": props if props is not None else {"height": 50}}
    f["geometry"] = (
        {"type": "Polygon", "coordinates": _square()} if geometry == "square" else geometry
    )
    if fid is not None:
        f["id"] = fid
    return f


def test_osm_style_heights_levels_and_default(tmp_path: Path) -> None:
    feats = [
        _feat({"height": "45"}),
        _feat({"height": "45.5 m"}),
        _feat({"height": "12m", "building:levels": "4"}),
        _feat({"building:levels": 7}),
        _feat({"building": "yes"}, fid="way/9"),
    ]
    path = tmp_path / "osm.geojson"
    path.write_text(json.dumps(_fc(*feats)))
    with pytest.warns(UserWarning, match=r"feature 4 \(id=way/9\) has no height; using 33 m"):
        w = load_geojson(path, default_height_m=33.0)
    assert [b.height_m for b in w.buildings] == [45.0, 45.5, 12.0, 21.0, 33.0]


def test_projection_scale_is_metres(tmp_path: Path) -> None:
    lat0 = 47.37
    d = 1e-3
    coords = [
        [[8.54, lat0], [8.54 + d, lat0], [8.54 + d, lat0 + d], [8.54, lat0 + d], [8.54, lat0]]
    ]
    path = tmp_path / "one.geojson"
    path.write_text(json.dumps(_fc(_feat(geometry={"type": "Polygon", "coordinates": coords}))))
    (b,) = load_geojson(path).buildings
    n0, e0, n1, e1 = b.bounds()
    # WGS84 radii of curvature at 47.37 deg: meridian ~6.3700e6 m, prime vertical ~6.3893e6 m
    assert n1 - n0 == pytest.approx(math.radians(d) * 6.3700e6, rel=2e-4)
    assert e1 - e0 == pytest.approx(
        math.radians(d) * 6.3893e6 * math.cos(math.radians(lat0)), rel=2e-4
    )


def test_multipolygon_parts_become_buildings(tmp_path: Path) -> None:
    geom = {"type": "MultiPolygon", "coordinates": [_square(), _square(lon=8.541)]}
    path = tmp_path / "mp.geojson"
    path.write_text(json.dumps(_fc(_feat({"height": 80}, geometry=geom))))
    w = load_geojson(path)
    assert len(w.buildings) == 2 and all(b.height_m == 80.0 for b in w.buildings)
    assert w.buildings[1].bounds()[1] - w.buildings[0].bounds()[1] == pytest.approx(75.5, rel=0.01)


MALFORMED: list[tuple[str, object, str]] = [
    ("bad_json", "{not json", r"not valid JSON \(line 1"),
    ("not_fc", {"type": "Feature", "geometry": None}, "expected a GeoJSON FeatureCollection"),
    ("a_list", [1, 2], "expected a GeoJSON FeatureCollection, got 'list'"),
    ("features_not_list", {"type": "FeatureCollection", "features": {}}, "'features' must be"),
    (
        "no_geometry",
        _fc(_feat(), _feat(geometry=None, fid="way/5")),
        r"feature 1 \(id=way/5\) has no geometry",
    ),
    (
        "point",
        _fc(
            _feat({"height": 9, "name": "Mast"}, geometry={"type": "Point", "coordinates": [8, 47]})
        ),
        r"feature 0 \(name=Mast\) has unsupported geometry type 'Point'",
    ),
    (
        "short_ring",
        _fc(_feat(geometry={"type": "Polygon", "coordinates": [[[8, 47], [8.1, 47], [8, 47]]]})),
        "feature 0 ring 0 has 3 positions",
    ),
    (
        "open_ring",
        _fc(
            _feat(geometry={"type": "Polygon", "coordinates": [_square()[0][:-1] + [[8.6, 47.4]]]})
        ),
        "feature 0 ring 0 is not closed",
    ),
    (
        "string_coord",
        _fc(_feat(), _feat(geometry={"type": "Polygon", "coordinates": [[["8.5", 47.0]] * 4]})),
        "feature 1 ring 0 position 0 is not",
    ),
    (
        "lat_range",
        _fc(_feat(geometry={"type": "Polygon", "coordinates": _square(lat=91.0)})),
        r"feature 0 ring 0 position 0 has latitude 91.0 outside \[-90, 90\]",
    ),
    (
        "negative_height",
        _fc(_feat({"height": -3}, fid=12)),
        r"feature 0 \(id=12\) height -3 is negative",
    ),
    ("bad_height", _fc(_feat({"height": "tall"})), "feature 0 height 'tall' is not a height"),
    ("negative_levels", _fc(_feat({"building:levels": "-2"})), "building:levels '-2' is negative"),
    ("not_feature", _fc({"type": "Thing"}), "feature 0 is not a GeoJSON Feature"),
    (
        "empty_multi",
        _fc(_feat(geometry={"type": "MultiPolygon", "coordinates": []})),
        "feature 0 MultiPolygon coordinates must be a non-empty list",
    ),
    (
        "bad_bounds",
        _fc(
            _feat(),
            uav_companion={"origin_lat_deg": 47.0, "origin_lon_deg": 8.0, "bounds_m": [1, 2]},
        ),
        "uav_companion.bounds_m must be",
    ),
]


@pytest.mark.parametrize(("name", "content", "message"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_files_raise_usage_error(
    name: str, content: object, message: str, tmp_path: Path
) -> None:
    path = tmp_path / f"{name}.geojson"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(UsageError, match=message) as info:
        load_geojson(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(str(path))


def test_missing_file() -> None:
    with pytest.raises(UsageError, match="nope.geojson: no such file"):
        load_geojson("/definitely/nope.geojson")


def test_load_world_specs(tmp_path: Path) -> None:
    w = load_world("IV", np.random.default_rng(2))
    assert w.same_as(generate_city("IV", np.random.default_rng(2)))
    assert load_world("II").same_as(load_world("II"))  # no rng: fixed seed, deterministic
    assert load_world("mixed", np.random.default_rng(1)).kind in CITY_KINDS
    path = save_geojson(w, tmp_path / "w.geojson")
    assert load_world(str(path)).same_as(w)
    with pytest.warns(UserWarning, match="Kiosk"):
        assert load_world(str(EXAMPLE)).name == "old_town"
    with pytest.raises(UsageError, match="allowed: I, II, III, IV, mixed"):
        load_world("V")
    with pytest.raises(UsageError, match="no such file"):
        load_world(str(tmp_path / "missing.json"))


@pytest.mark.parametrize(("lat0", "lon0"), [(0.0, 0.0), (-80.0, 170.0), (64.0, 179.999)])
def test_round_trip_at_other_origins(lat0: float, lon0: float, tmp_path: Path) -> None:
    base = generate_city("III", np.random.default_rng(1))
    w = World(
        buildings=base.buildings, bounds_m=base.bounds_m, origin_lat_deg=lat0, origin_lon_deg=lon0
    )
    assert w.same_as(load_geojson(save_geojson(w, tmp_path / "w.geojson")), tol_m=1e-6)


def test_foreign_file_across_the_antimeridian(tmp_path: Path) -> None:
    d = 2e-4
    ring = [[179.9999, 10.0], [-179.9999, 10.0], [-179.9999, 10.0 + d], [179.9999, 10.0 + d]]
    geom = {"type": "Polygon", "coordinates": [ring + [ring[0]]]}
    path = tmp_path / "am.geojson"
    path.write_text(json.dumps(_fc(_feat(geometry=geom))))
    w = load_geojson(path)
    assert abs(w.origin_lon_deg) == pytest.approx(180.0)
    n0, e0, n1, e1 = w.buildings[0].bounds()
    assert e1 - e0 == pytest.approx(21.9, abs=0.2)  # 2e-4 deg of longitude at 10 deg N
    assert n1 - n0 == pytest.approx(22.1, abs=0.2)
