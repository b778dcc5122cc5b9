"""GeoJSON worlds with OSM-style properties, the map area, and missions over real cities."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.geojson import MAP_MARGIN_M, load_geojson, save_geojson
from fdm.osm import FOOT_M
from mission.fly import check_route, load_world_for
from mission.geo import resolve_route
from mission.schema import load_mission

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "kreis5_low.yaml"
SQUARE = [[8.0, 47.0], [8.0004, 47.0], [8.0004, 47.0003], [8.0, 47.0003], [8.0, 47.0]]


def _write(path: Path, props: list[dict], **top: object) -> Path:
    feats = [
        {
            "type": "Feature",
            "properties": p,
            "geometry": {
                "type": "Polygon",
                "coordinates": [[[x + k * 1e-3, y] for x, y in SQUARE]],
            },
        }
        for k, p in enumerate(props)
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats, **top}))
    return path


def test_osm_style_properties(tmp_path: Path) -> None:
    path = _write(
        tmp_path / "w.geojson",
        [
            {"height": "82 ft"},
            {"height": "3;4"},
            {"building:levels": "5", "building:min_level": "1"},
            {"height": 20, "min_height": "6 m"},
        ],
    )
    w = load_geojson(path)
    assert [b.height_m for b in w.buildings] == pytest.approx([82 * FOOT_M, 4.0, 15.0, 20.0])
    assert [b.min_height_m for b in w.buildings] == [0.0, 0.0, 3.0, 6.0]
    back = load_geojson(save_geojson(w, tmp_path / "back.geojson"))
    assert back.same_as(w) and [b.min_height_m for b in back.buildings] == [0.0, 0.0, 3.0, 6.0]


def test_underside_above_roof_is_an_error(tmp_path: Path) -> None:
    path = _write(tmp_path / "w.geojson", [{"height": 10, "min_height": 12}])
    with pytest.raises(UsageError, match=r"feature 0 min_height \(12 m\) is not below"):
        load_geojson(path)


def test_map_area_from_bbox_member(tmp_path: Path) -> None:
    path = _write(tmp_path / "w.geojson", [{"height": 9}], bbox=[7.99, 46.99, 8.01, 47.01])
    w = load_geojson(path)
    assert w.bounds_given
    dn, de = w.size_m
    assert dn == pytest.approx(0.02 * 111_170, rel=0.01) and de == pytest.approx(
        0.02 * 75_850, rel=0.01
    )
    bad = _write(tmp_path / "bad.geojson", [{"height": 9}], bbox=[8.01, 46.99, 7.99, 47.01])
    with pytest.raises(UsageError, match="bad.geojson: bbox must be"):
        load_geojson(bad)


def test_derived_map_area_grows_to_hold_points(tmp_path: Path) -> None:
    w = load_geojson(_write(tmp_path / "w.geojson", [{"height": 9}]))
    assert not w.bounds_given
    ext = np.vstack([b.exterior for b in w.buildings])
    assert w.bounds_m[0] == pytest.approx(ext[:, 0].min() - MAP_MARGIN_M)
    far = (w.bounds_m[0] - 250.0, w.bounds_m[3] + 40.0)
    grown = w.including([far], 100.0)
    assert grown.contains_xy(*far) and grown.bounds_given
    assert grown.bounds_m[0] == pytest.approx(far[0] - 100.0)
    assert grown.bounds_m[3] == pytest.approx(far[1] + 100.0)
    assert grown.bounds_m[1:3] == w.bounds_m[1:3]
    assert grown.buildings == w.buildings
    # a given map area is kept: the point stays outside
    given = grown.including([(far[0] - 500.0, far[1])], 100.0)
    assert given is grown and not given.contains_xy(far[0] - 500.0, far[1])


def test_demo_mission_outside_the_built_area_is_accepted(tmp_path: Path) -> None:
    cwd = os.getcwd()
    os.chdir(tmp_path)  # the mission's paths resolve against its own folder
    try:
        mission = load_mission(DEMO)
        world = load_world_for(mission.world)  # type: ignore[arg-type]
    finally:
        os.chdir(cwd)
    assert Path(mission.world.geojson).is_absolute()  # type: ignore[union-attr]
    route = resolve_route(mission, world.origin_lat_deg, world.origin_lon_deg)
    alt = mission.cruise.altitude_m
    assert not world.contains_xy(*route.departure_m)  # the depot is outside the built area
    with pytest.raises(UsageError, match="departure: .* is outside the map"):
        check_route(world, route, alt, mission.source)
    flown = world.including((route.departure_m, *route.goals_m), MAP_MARGIN_M)
    check_route(flown, route, alt, mission.source)
    # ... and the buildings matter at that altitude
    assert 0 < len(flown.obstacles_at(alt)) < len(flown.buildings)


def test_mission_paths_relative_to_the_mission_file(tmp_path: Path) -> None:
    sub = tmp_path / "m"
    sub.mkdir()
    (sub / "a.yaml").write_text(
        "name: a\nworld: {geojson: city.geojson}\npolicy: actors/actor.onnx\n"
        "departure: {north_m: 0, east_m: 0}\ndestinations: [{north_m: 100, east_m: 0}]\n"
    )
    (sub / "b.yaml").write_text(
        f"name: b\nworld: {{geojson: {tmp_path / 'abs.geojson'}}}\npolicy: fast-rdpg-city\n"
        "departure: {north_m: 0, east_m: 0}\ndestinations: [{north_m: 100, east_m: 0}]\n"
    )
    a = load_mission(sub / "a.yaml")
    assert a.world.geojson == str(sub / "city.geojson")  # type: ignore[union-attr]
    assert a.policy == str(sub / "actors" / "actor.onnx")
    assert a.source == str(sub / "a.yaml")
    b = load_mission(sub / "b.yaml")
    assert b.world.geojson == str(tmp_path / "abs.geojson")  # type: ignore[union-attr]
    assert b.policy == "fast-rdpg-city"


def _fenced(tmp_path: Path, world: str, fence: dict, dest_m: tuple[float, float]):
    from mission.fly import fence_world

    (tmp_path / "m.yaml").write_text(
        f"name: f\nworld: {world}\npolicy: reactive\ngeofence: {json.dumps(fence)}\n"
        "departure: {north_m: 0, east_m: 0}\n"
        f"destinations: [{{north_m: {dest_m[0]}, east_m: {dest_m[1]}}}]\n"
    )
    mission = load_mission(tmp_path / "m.yaml")
    w = load_world_for(mission.world)  # type: ignore[arg-type]
    route = resolve_route(mission, w.origin_lat_deg, w.origin_lon_deg)
    return w, fence_world(w, mission, route), route


def test_geofence_is_the_map_area(tmp_path: Path) -> None:
    geo = _write(tmp_path / "w.geojson", [{"height": 9}])
    # a derived area (buildings + 100 m) is replaced by the square around the fence circle
    w, fenced, route = _fenced(tmp_path, f"{{geojson: {geo}}}", {"max_distance_m": 700}, (500, 0))
    assert not w.bounds_given and fenced.bounds_given
    n, e = route.departure_m
    assert fenced.bounds_m == pytest.approx((n - 700, e - 700, n + 700, e + 700))
    assert fenced.buildings == w.buildings
    # a given area (a procedural city) is clipped to the square: never grown by it
    w, fenced, route = _fenced(tmp_path, "{type: IV, seed: 3}", {"max_distance_m": 9000}, (300, 0))
    assert fenced.bounds_m == pytest.approx(w.bounds_m)
    w, fenced, route = _fenced(tmp_path, "{type: IV, seed: 3}", {"max_distance_m": 400}, (300, 0))
    n, e = route.departure_m
    assert fenced.bounds_m == pytest.approx((n - 400, e - 400, n + 400, e + 400))
    # every destination must lie inside the circle
    with pytest.raises(UsageError, match=r"destinations\[0\] is 500 m from the departure, outside "
                       r"geofence.max_distance_m 400"):  # fmt: skip
        _fenced(tmp_path, "{type: IV, seed: 3}", {"max_distance_m": 400}, (300, 400))


def test_geofence_fields_are_checked(tmp_path: Path) -> None:
    base = "name: f\npolicy: reactive\ndestinations: [{north_m: 100, east_m: 0}]\n"
    for extra, why in (
        ("geofence: {max_distance_m: 0}", r"geofence.max_distance_m: input should be greater"),
        ("geofence: {max_distance_m: 500, action: fly}", r"geofence.action: must be one of"),
        ("geofence: {radius: 5}", r"geofence.max_distance_m: required field is missing"),
        (
            "cruise: {altitude_m: 90}\ngeofence: {max_distance_m: 500, max_altitude_m: 60}",
            r"cruise.altitude_m 90 must be below geofence.max_altitude_m 60",
        ),
    ):
        (tmp_path / "m.yaml").write_text(base + extra + "\n")
        with pytest.raises(UsageError, match=why):
            load_mission(tmp_path / "m.yaml")
