"""Procedural cities (types I-IV, mixed), mission sampling and clearance."""

from __future__ import annotations

import hashlib
import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import shapely

from fdm.cities import CITY_KINDS, clearance_at, free_mask, generate_city, sample_mission
from fdm.world import Building, Footprints, World

DATA = Path(__file__).parent / "data"


def _polys(world: World, altitude_m: float | None = None) -> list[shapely.Polygon]:
    return [
        shapely.Polygon(b.rings[0], b.rings[1:])
        for b in world.buildings
        if altitude_m is None or b.height_m > altitude_m
    ]


def _concavity(poly: shapely.Polygon) -> float:
    """Fraction of the convex hull not covered by the filled footprint (U/C-shapes: large)."""
    filled = shapely.Polygon(poly.exterior)
    return 1.0 - filled.area / filled.convex_hull.area


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_city_area_heights_and_valid_disjoint_footprints(kind: str) -> None:
    w = generate_city(kind, np.random.default_rng(11))
    assert w.kind == kind
    assert w.area_km2 >= 1.5
    assert len(w.buildings) >= 50
    h = w.heights_m
    assert h.min() >= 30.0 and h.max() <= 200.0
    # roughly 65 % taller than the paper's 90 m altitude
    assert 0.5 < float(np.mean(h > 90.0)) < 0.8
    polys = _polys(w)
    assert all(p.is_valid for p in polys)
    tree = shapely.STRtree(polys)
    a, b = tree.query(polys, predicate="intersects")
    pairs = [(i, j) for i, j in zip(a, b, strict=True) if i < j]
    assert pairs == [], f"{len(pairs)} overlapping/touching footprints"
    n0, e0, n1, e1 = w.bounds_m
    for bld in w.buildings:
        bn0, be0, bn1, be1 = bld.bounds()
        assert n0 < bn0 and bn1 < n1 and e0 < be0 and be1 < e1


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_same_seed_same_world_different_seed_differs(kind: str) -> None:
    a = generate_city(kind, np.random.default_rng(5))
    b = generate_city(kind, np.random.default_rng(5))
    c = generate_city(kind, np.random.default_rng(6))
    assert a.same_as(b, tol_m=0.0)
    assert np.array_equal(a.heights_m, b.heights_m)
    assert not a.same_as(c)


def test_scale_multiplies_area() -> None:
    base = generate_city("III", np.random.default_rng(0))
    big = generate_city("III", np.random.default_rng(0), scale=4.0)
    assert big.area_km2 == pytest.approx(4.0 * base.area_km2)
    assert 3.0 < len(big.buildings) / len(base.buildings) < 5.5
    small = generate_city("I", np.random.default_rng(0), size_m=(600.0, 900.0))
    assert small.size_m == pytest.approx((600.0, 900.0))


def test_bad_kind_and_scale_raise() -> None:
    with pytest.raises(ValueError, match="unknown city kind"):
        generate_city("V", np.random.default_rng(0))
    with pytest.raises(ValueError, match="scale"):
        generate_city("I", np.random.default_rng(0), scale=0.0)


def test_type_iv_has_courtyards_and_traps_type_i_none() -> None:
    stats = {}
    for kind in CITY_KINDS:
        holes = deep = 0
        for seed in range(3):
            w = generate_city(kind, np.random.default_rng(seed))
            holes += sum(len(b.holes) for b in w.buildings)
            deep += sum(_concavity(p) > 0.3 for p in _polys(w))
        stats[kind] = (holes, deep)
    assert stats["I"] == (0, 0)
    assert stats["II"] == (0, 0)
    holes_iv, deep_iv = stats["IV"]
    assert holes_iv >= 10  # closed courtyards
    assert deep_iv >= 60  # U/C-shapes and combs: deep pockets a vehicle can fly into
    assert deep_iv > 10 * max(1, stats["III"][1])
    # type III is irregular (non-convex) but not trap-shaped
    w3 = generate_city("III", np.random.default_rng(0))
    assert sum(_concavity(p) > 0.02 for p in _polys(w3)) > 0.5 * len(w3.buildings)


def test_mixed_covers_all_kinds() -> None:
    kinds = {generate_city("mixed", np.random.default_rng(s)).kind for s in range(40)}
    assert kinds == set(CITY_KINDS)


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_sample_mission_free_points_at_distance(kind: str) -> None:
    rng = np.random.default_rng(100)
    alt, clear = 90.0, 15.0
    for seed in range(4):
        w = generate_city(kind, np.random.default_rng(seed))
        obstacles = shapely.union_all([shapely.Polygon(p.exterior) for p in _polys(w, alt)])
        n0, e0, n1, e1 = w.bounds_m
        for _ in range(5):
            dep, dst = sample_mission(
                w, rng, altitude_m=alt, min_distance_m=300.0, max_distance_m=600.0
            )
            assert dep.shape == (2,) and dst.shape == (2,)
            assert 300.0 <= float(np.hypot(*(dst - dep))) <= 600.0
            for p in (dep, dst):
                assert n0 + clear <= p[0] <= n1 - clear and e0 + clear <= p[1] <= e1 - clear
                assert obstacles.distance(shapely.Point(p)) >= clear - 1e-9
                assert clearance_at(w, alt, float(p[0]), float(p[1])) >= clear - 1e-9


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_missions_are_connected_through_free_space(kind: str) -> None:
    """Departure and destination lie in one connected piece of free space (a path exists)."""
    alt, vehicle_radius_m = 90.0, 1.0
    rng = np.random.default_rng(7)
    for seed in range(3):
        w = generate_city(kind, np.random.default_rng(seed))
        blocked = shapely.union_all(_polys(w, alt)).buffer(vehicle_radius_m, quad_segs=2)
        free = shapely.box(*w.bounds_m).difference(blocked)
        parts = list(getattr(free, "geoms", [free]))
        for _ in range(4):
            dep, dst = sample_mission(
                w, rng, altitude_m=alt, min_distance_m=400.0, max_distance_m=900.0
            )
            holder = [k for k, g in enumerate(parts) if g.contains(shapely.Point(dep))]
            assert len(holder) == 1
            assert parts[holder[0]].contains(shapely.Point(dst))


def test_sample_mission_deterministic() -> None:
    w = generate_city("IV", np.random.default_rng(3))
    a = sample_mission(
        w, np.random.default_rng(9), altitude_m=90, min_distance_m=200, max_distance_m=500
    )
    b = sample_mission(
        w, np.random.default_rng(9), altitude_m=90, min_distance_m=200, max_distance_m=500
    )
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    rng = np.random.default_rng(0)
    for wi in [generate_city("II", rng) for _ in range(5)]:  # the densest type, fresh worlds
        dep, dst = sample_mission(wi, rng, altitude_m=90, min_distance_m=300, max_distance_m=800)
        pts = np.array([dep, dst])
        assert free_mask(wi, 90.0, pts[:, 0], pts[:, 1], clearance_m=15.0).all()
        assert 300.0 <= float(np.hypot(*(dst - dep))) <= 800.0


def _box_world(height_m: float = 100.0, hole: bool = False) -> World:
    ext = np.array([[0.0, 0.0], [0.0, 40.0], [40.0, 40.0], [40.0, 0.0]])
    rings = (ext,)
    if hole:
        rings = (ext, np.array([[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]]))
    return World(
        buildings=(Building(rings=rings, height_m=height_m),), bounds_m=(-100, -100, 100, 100)
    )


def test_clearance_at_known_answers() -> None:
    w = _box_world()
    assert clearance_at(w, 90.0, 50.0, 20.0) == pytest.approx(10.0)
    assert clearance_at(w, 90.0, 45.0, 45.0) == pytest.approx(math.sqrt(50.0))
    assert clearance_at(w, 90.0, 20.0, 5.0) == pytest.approx(-5.0)
    assert clearance_at(w, 90.0, 0.0, 20.0) == pytest.approx(0.0)
    # above the building: nothing to hit
    assert clearance_at(w, 120.0, 20.0, 5.0) == math.inf
    # in a courtyard: distance to the nearest courtyard wall
    wh = _box_world(hole=True)
    assert clearance_at(wh, 90.0, 20.0, 14.0) == pytest.approx(4.0)
    assert clearance_at(wh, 90.0, 5.0, 20.0) == pytest.approx(-5.0)


def test_free_mask_blocks_closed_courtyards_and_margins() -> None:
    wh = _box_world(hole=True)
    ok = free_mask(
        wh,
        90.0,
        np.array([20.0, 60.0, 20.0, 95.0]),
        np.array([20.0, 20.0, 55.0, 0.0]),
        clearance_m=10.0,
        margin_m=10.0,
    )
    # courtyard (unreachable), clear street, 15 m from the wall, inside the edge margin
    assert ok.tolist() == [False, True, True, False]


def test_sample_mission_impossible_raises() -> None:
    w = _box_world()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="diagonal"):
        sample_mission(w, rng, altitude_m=90, min_distance_m=1000, max_distance_m=2000)
    with pytest.raises(ValueError, match="min_distance_m"):
        sample_mission(w, rng, altitude_m=90, min_distance_m=50, max_distance_m=10)
    full = World(
        buildings=(
            Building(
                rings=(
                    np.array([[-100.0, -100.0], [-100.0, 100.0], [100.0, 100.0], [100.0, -100.0]]),
                ),
                height_m=150.0,
            ),
        ),
        bounds_m=(-100, -100, 100, 100),
    )
    with pytest.raises(ValueError, match="no free"):
        sample_mission(full, rng, altitude_m=90, min_distance_m=10, max_distance_m=50)
    # the same world is free above its roof
    dep, dst = sample_mission(full, rng, altitude_m=160, min_distance_m=10, max_distance_m=50)
    assert 10 <= np.hypot(*(dst - dep)) <= 50


def test_small_and_odd_map_sizes_stay_valid() -> None:
    sizes = np.random.default_rng(42).uniform(200.0, 700.0, size=(24, 2))
    for t, (sn, se) in enumerate(sizes):
        kind = CITY_KINDS[t % 4]
        w = generate_city(kind, np.random.default_rng(t), size_m=(float(sn), float(se)))
        polys = _polys(w)
        assert polys and all(p.is_valid and p.area > 1.0 for p in polys)
        a, b = shapely.STRtree(polys).query(polys, predicate="intersects")
        assert int(np.sum(a < b)) == 0, (kind, sn, se)
    with pytest.raises(ValueError, match="map sides"):
        generate_city("IV", np.random.default_rng(0), size_m=(150.0, 1000.0))


def _digest(world: World) -> str:
    h = hashlib.sha256()
    for b in world.buildings:
        h.update(np.float64(b.height_m).tobytes())
        h.update(np.int64(len(b.rings)).tobytes())
        for r in b.rings:
            h.update(np.ascontiguousarray(r, dtype=np.float64).tobytes())
    h.update(np.array(world.bounds_m, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


def test_cities_are_those_of_the_recorded_seeds() -> None:
    """Every seed keeps its city (digests recorded from the generator the results used)."""
    recorded = json.loads((DATA / "city_digests.json").read_text())
    assert len(recorded) > 200
    for key, want in recorded.items():
        kind, seed, scale = key.split("/")
        rng = np.random.default_rng(int(seed))
        w = generate_city(kind, rng, scale=float(scale))
        got = (w.kind, len(w.buildings), _digest(w), rng.random())
        assert got == (want["kind"], want["buildings"], want["digest"], want["next_random"]), key


def test_mission_free_points_are_those_of_the_recorded_seeds() -> None:
    from fdm.config import make_config
    from fdm.world_pool import WorldPool

    recorded = json.loads((DATA / "free_point_digests.json").read_text())
    cfg = make_config(world="IV")
    for key, want in recorded.items():
        kind, seed = key.split("/")
        pool = WorldPool(cfg, None)
        slot = pool.add((kind, int(seed)), 1)
        pool.index()
        pts = np.ascontiguousarray(pool.free_points[slot])
        assert len(pts) == want["count"], key
        assert hashlib.sha256(pts.tobytes()).hexdigest()[:32] == want["digest"], key


@pytest.mark.parametrize("kind", CITY_KINDS)
def test_free_mask_agrees_with_shapely(kind: str) -> None:
    """The numba free-space test against shapely's on the filled exteriors (the oracle)."""
    rng = np.random.default_rng(CITY_KINDS.index(kind))
    for seed in range(3):
        w = generate_city(kind, np.random.default_rng(seed))
        alt = float(rng.uniform(40.0, 160.0))
        filled = [shapely.Polygon(b.exterior) for b in w.buildings if b.height_m > alt]
        tree = shapely.STRtree(filled)
        n0, e0, n1, e1 = w.bounds_m
        pn, pe = rng.uniform(n0 - 20, n1 + 20, 3000), rng.uniform(e0 - 20, e1 + 20, 3000)
        # and points right on walls and vertices
        verts = np.vstack([b.exterior for b in w.buildings if b.height_m > alt])[:300]
        pn, pe = np.concatenate([pn, verts[:, 0]]), np.concatenate([pe, verts[:, 1]])
        for clearance in (0.0, 4.0, 15.0):
            got = free_mask(w, alt, pn, pe, clearance_m=clearance, margin_m=5.0)
            inside = (pn >= n0 + 5) & (pn <= n1 - 5) & (pe >= e0 + 5) & (pe <= e1 - 5)
            pts = shapely.points(pn, pe)
            if clearance > 0:
                hit = tree.query(pts, predicate="dwithin", distance=clearance)[0]
            else:
                hit = tree.query(pts, predicate="intersects")[0]
            want = inside.copy()
            want[np.unique(hit)] = False
            assert np.array_equal(got, want), (kind, seed, clearance, np.flatnonzero(got != want))
            assert 0.2 < got.mean() < 0.9


def test_footprints_pack_the_buildings_and_make_them_on_demand() -> None:
    w = generate_city("IV", np.random.default_rng(2))
    fp = w.footprints
    again = Footprints.of(w.buildings)  # packing the objects gives the generator's arrays
    for name in ("xy_m", "ring_start", "building_ring_start", "heights_m"):
        assert np.array_equal(getattr(fp, name), getattr(again, name)), name
    assert len(w.buildings) == fp.num_buildings == len(list(w.buildings))
    assert w.buildings[3].same_as(list(w.buildings)[3], tol_m=0.0)
    assert any(len(b.holes) for b in w.buildings)  # closed courtyards keep their hole
    edges = np.vstack([b.edges() for b in w.buildings if b.height_m > 90.0])
    assert np.array_equal(w.obstacle_segments(90.0), edges)
    back = pickle.loads(pickle.dumps(w))
    assert back.same_as(w, tol_m=0.0) and back.kind == w.kind
