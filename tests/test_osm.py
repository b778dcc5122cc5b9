"""OpenStreetMap import: height tags, area assembly (holes, unclosed ways), bbox, round trip."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from app.cli import main
from fdm.errors import UsageError
from fdm.geojson import PROVENANCE_MEMBER, load_geojson, save_geojson, world_from_doc
from fdm.osm import (
    DEFAULT_HEIGHT_M,
    FOOT_M,
    STOREY_HEIGHT_M,
    building_height,
    import_world_doc,
    parse_bbox,
    parse_height_m,
)

BLOCK = Path(__file__).resolve().parent / "data" / "osm" / "kreis5_block.osm"
STAMP = "2026-12-17T00:00:00+00:00"


@pytest.mark.parametrize(
    ("value", "metres"),
    [
        ("25", 25.0),
        ("25 m", 25.0),
        ("25m", 25.0),
        (" 25.5 metres ", 25.5),
        ("82 ft", 82 * FOOT_M),
        ("82'", 82 * FOOT_M),
        ("82'6\"", 82.5 * FOOT_M),
        ("3;4", 4.0),
        ("12 m;9", 12.0),
        (31, 31.0),
        (7.5, 7.5),
    ],
)
def test_height_values(value: object, metres: float) -> None:
    assert parse_height_m(value) == pytest.approx(metres, rel=1e-12)


@pytest.mark.parametrize(
    "value", ["tall", "12,5", "", "approx. 20", "25 km", "-3", "0", "nan", "3;", True, None]
)
def test_garbage_heights_are_errors(value: object) -> None:
    with pytest.raises(ValueError, match="height"):
        parse_height_m(value)


def test_levels_take_no_units() -> None:
    assert parse_height_m("5", "building:levels", units=False) == 5.0
    with pytest.raises(ValueError, match="building:levels '5 m'"):
        parse_height_m("5 m", "building:levels", units=False)


def test_height_rules_in_order() -> None:
    assert building_height({"height": "82 ft", "building:levels": "9"}).source == "height"
    est = building_height({"building:levels": "4"})
    assert (est.height_m, est.source) == (4 * STOREY_HEIGHT_M, "levels")
    est = building_height({"height": "approx. 20", "building:levels": "6"})
    assert (est.height_m, est.source, est.unparsable) == (18.0, "levels", ("height",))
    est = building_height({"building": "yes"}, default_height_m=12.0)
    assert (est.height_m, est.source, est.unparsable) == (12.0, "default", ())
    est = building_height({"height": "tall", "building:levels": "many"})
    assert (est.height_m, est.source) == (DEFAULT_HEIGHT_M, "default")
    assert est.unparsable == ("height", "building:levels")


def test_underside_kept_or_dropped() -> None:
    assert building_height({"height": "20", "min_height": "6 m"}).min_height_m == 6.0
    est = building_height({"building:levels": "6", "building:min_level": "2"})
    assert est.min_height_m == 2 * STOREY_HEIGHT_M
    est = building_height({"height": "10", "min_height": "12"})  # not below the roof
    assert est.min_height_m == 0.0 and est.unparsable == ("min_height",)
    assert building_height({"height": "10", "min_height": "0"}).min_height_m == 0.0


@pytest.fixture(scope="module")
def block() -> tuple[dict, object]:
    pytest.importorskip("osmium")
    return import_world_doc(BLOCK, imported_utc=STAMP)


def test_block_extract_counts(block: tuple[dict, object]) -> None:
    doc, stats = block
    # 10 building ways + 2 multipolygon relations; the church way is not closed; the
    # park and the streets are not buildings
    assert stats.buildings == 12 and len(doc["features"]) == 12
    assert stats.unclosed_ways_skipped == 1
    assert stats.multipolygon_relations == 2 and stats.holes == 2
    assert (stats.height_from_tag, stats.height_from_levels, stats.height_default) == (8, 3, 1)
    assert stats.unparsable_height_tags == 1 and stats.min_height_kept == 1
    prov = doc[PROVENANCE_MEMBER]
    assert prov["source"] == BLOCK.name and prov["imported_utc"] == STAMP
    assert prov["counts"] == stats.to_dict()
    heights = sorted(f["properties"]["height"] for f in doc["features"])
    assert heights.count(DEFAULT_HEIGHT_M) == 1
    assert 82 * FOOT_M in heights and 4.0 in heights  # "82 ft" and "3;4"
    assert 64.0 not in heights  # the unclosed church


def test_block_multipolygons_keep_their_holes(block: tuple[dict, object]) -> None:
    doc, _ = block
    world = world_from_doc(doc, BLOCK)
    assert len(world.buildings) == 13  # the two-outer relation gives two footprints
    courtyards = [b for b in world.buildings if len(b.rings) == 2]
    assert len(courtyards) == 2
    areas = sorted(shapely.Polygon(b.rings[1]).area for b in courtyards)
    # the light well 21 x 16 m and the courtyard 46 x 66 m of the hand-built layout
    assert areas == pytest.approx([21 * 16, 46 * 66], rel=0.01)
    for b in courtyards:
        poly = shapely.Polygon(b.rings[0], b.rings[1:])
        assert poly.is_valid and not poly.contains(shapely.Point(*b.rings[1].mean(axis=0)))
    assert [b.min_height_m for b in world.buildings if b.min_height_m > 0] == [6.0]


def test_unclosed_way_only(tmp_path: Path) -> None:
    pytest.importorskip("osmium")
    nodes = "".join(
        f'<node id="{i}" version="1" lat="{47 + i * 1e-4}" lon="{8 + (i % 2) * 1e-4}"/>'
        for i in range(1, 5)
    )
    osm = tmp_path / "open.osm"
    osm.write_text(
        f'<osm version="0.6">{nodes}<way id="1" version="1"><nd ref="1"/><nd ref="2"/>'
        '<nd ref="3"/><nd ref="4"/><tag k="building" v="yes"/></way></osm>'
    )
    with pytest.raises(UsageError, match="open.osm: no buildings found"):
        import_world_doc(osm, imported_utc=STAMP)


def test_bbox_keeps_block_a_and_is_the_map_area(tmp_path: Path) -> None:
    pytest.importorskip("osmium")
    # block A spans 0..70 m north and 0..90 m east of the extract's SW corner
    bbox = parse_bbox("47.38695,8.52295,47.38765,8.52410")
    doc, stats = import_world_doc(BLOCK, bbox=bbox, imported_utc=STAMP)
    assert stats.buildings == 2 and stats.outside_bbox == 10  # block A and its garages
    world = world_from_doc(doc, BLOCK)
    dn, de = world.size_m
    assert dn == pytest.approx(0.0007 * 111_200, rel=0.01)
    assert de == pytest.approx(0.00115 * 75_400, rel=0.01)
    assert world.bounds_given


@pytest.mark.parametrize("text", ["1,2,3", "47.4,8.5,47.3,8.6", "a,b,c,d", "0,0,95,1"])
def test_bad_bbox(text: str) -> None:
    with pytest.raises(UsageError, match="--bbox"):
        parse_bbox(text)


def test_round_trip_import_geojson_world_geojson(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("osmium")
    first = tmp_path / "city.geojson"
    assert main(["world", "import", str(BLOCK), "-o", str(first)]) == 0
    out = capsys.readouterr().out
    assert "imported 12 buildings" in out and "1 unclosed ways" in out
    world = load_geojson(first)
    assert not world.bounds_given  # no bbox: the map area is derived again on loading
    second = save_geojson(world, tmp_path / "again.geojson")
    a, b = json.loads(first.read_text()), json.loads(second.read_text())
    assert a.pop(PROVENANCE_MEMBER)["counts"]["buildings"] == 12
    assert a["uav_companion"] == b["uav_companion"]
    assert len(a["features"]) == len(b["features"]) == 13
    for fa, fb in zip(a["features"], b["features"], strict=True):
        assert fa["properties"] == fb["properties"]
        for ra, rb in zip(
            fa["geometry"]["coordinates"], fb["geometry"]["coordinates"], strict=True
        ):
            assert np.abs(np.array(ra) - np.array(rb)).max() < 1e-12  # degrees
    assert load_geojson(second).same_as(world, tol_m=1e-6)


def test_import_a_geojson_export(tmp_path: Path) -> None:
    square = [[8.0, 47.0], [8.0003, 47.0], [8.0003, 47.0002], [8.0, 47.0002], [8.0, 47.0]]
    feats = [
        {"type": "Feature", "id": "way/1", "properties": {"tags": {"building": "yes",
         "height": "82 ft"}}, "geometry": {"type": "Polygon", "coordinates": [square]}},
        {"type": "Feature", "properties": {"building": "yes", "height": "nope"},
         "geometry": {"type": "Polygon", "coordinates": [[[x + 0.001, y] for x, y in square]]}},
        {"type": "Feature", "properties": {"building": "yes"},
         "geometry": {"type": "LineString", "coordinates": square[:3]}},
    ]  # fmt: skip
    src = tmp_path / "export.geojson"
    src.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    doc, stats = import_world_doc(src, imported_utc=STAMP, default_height_m=9.0)
    assert [f["properties"]["height"] for f in doc["features"]] == [82 * FOOT_M, 9.0]
    assert stats.unclosed_ways_skipped == 1 and stats.unparsable_height_tags == 1


def test_cli_import_errors_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    out = str(tmp_path / "x.geojson")
    cases = [
        (["world", "import", str(BLOCK), "--bbox", "1,2", "-o", out], "--bbox"),
        (["world", "import", "/no/such.osm", "-o", out], "no such file"),
        (["world", "import", str(BLOCK), "-o", "/no/dir/x.geojson"], "-o: directory"),
        (["world", "import", str(BLOCK.with_suffix(".txt")), "-o", out], "no such file"),
    ]
    for argv, message in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    monkeypatch.setitem(sys.modules, "osmium", None)  # pyosmium not installed
    assert main(["world", "import", str(BLOCK), "-o", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "uav-companion[osm]" in err
