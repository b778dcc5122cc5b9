"""Exact ray casting and proximity: hand-computed cases and brute-force agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.geometry import (
    ObstacleIndex,
    PackedIndex,
    PackedIndex3D,
    cast_rays,
    cast_rays_3d,
    cast_rays_reference,
    crosses_wall,
    inside_obstacle,
    nearest_wall,
)
from fdm.world import Building, World

BOUNDS = (-100.0, -100.0, 100.0, 100.0)


def ring_edges(*rings: list[tuple[float, float]]) -> np.ndarray:
    return Building(tuple(np.array(r, dtype=float) for r in rings), 10.0).edges()


def box(n0: float, e0: float, n1: float, e1: float) -> list[tuple[float, float]]:
    return [(n0, e0), (n1, e0), (n1, e1), (n0, e1)]


def cast1(seg: np.ndarray, n: float, e: float, yaw: float, max_range: float = 100.0) -> float:
    pack = ObstacleIndex.build(seg, BOUNDS)
    out = cast_rays(pack, 0, np.array([n]), np.array([e]), np.array([yaw]), np.zeros(1), max_range)
    ref = cast_rays_reference(seg, [n], [e], [yaw], [0.0], max_range)
    assert out[0, 0] == pytest.approx(ref[0, 0], abs=1e-9)
    return float(out[0, 0])


BOX = ring_edges(box(10, -5, 20, 5))


def test_axis_aligned_box() -> None:
    assert cast1(BOX, 0, 0, 0.0) == pytest.approx(10.0, abs=1e-9)
    # 22.5 deg hits the near face at e = 10 tan(22.5) < 5
    assert cast1(BOX, 0, 0, math.radians(22.5)) == pytest.approx(10 / math.cos(math.radians(22.5)))
    # from the east side, looking west
    assert cast1(BOX, 15, 30, -math.pi / 2) == pytest.approx(25.0, abs=1e-9)
    # looking away
    assert cast1(BOX, 0, 0, math.pi) == 100.0


def test_rotated_box() -> None:
    h = 5 * math.sqrt(2)  # diamond |n - 30| + |e| <= h (a 10 m square turned 45 deg)
    diamond = ring_edges([(30 - h, 0), (30, h), (30 + h, 0), (30, -h)])
    assert cast1(diamond, 0, 0, 0.0) == pytest.approx(30 - h, abs=1e-9)
    # at n = 25 the diamond spans |e| <= h - 5
    assert cast1(diamond, 25, -10, math.pi / 2) == pytest.approx(10 - (h - 5), abs=1e-9)
    assert cast1(diamond, 30, -20, math.pi / 2) == pytest.approx(20 - h, abs=1e-9)


L_SHAPE = ring_edges([(0, 0), (30, 0), (30, 10), (10, 10), (10, 30), (0, 30)])


def test_l_shaped_footprint() -> None:
    # from inside the notch (outside the building)
    assert cast1(L_SHAPE, 20, 20, math.pi) == pytest.approx(10.0, abs=1e-9)
    assert cast1(L_SHAPE, 20, 20, -math.pi / 2) == pytest.approx(10.0, abs=1e-9)
    # straight into the reflex corner
    assert cast1(L_SHAPE, 20, 20, -3 * math.pi / 4) == pytest.approx(10 * math.sqrt(2), abs=1e-6)
    # north out of the notch: nothing
    assert cast1(L_SHAPE, 20, 20, 0.0) == 100.0
    pack = ObstacleIndex.build(L_SHAPE, BOUNDS)
    inside = inside_obstacle(pack, 0, np.array([5.0, 20.0, 25.0, 5.0]), np.array([5.0, 20, 5, 25]))
    assert inside.tolist() == [True, False, True, True]


COURTYARD = ring_edges(box(0, 0, 40, 40), box(10, 10, 30, 30))


def test_courtyard_hole() -> None:
    assert cast1(COURTYARD, 20, 20, 0.0) == pytest.approx(10.0, abs=1e-9)
    assert cast1(COURTYARD, 20, 15, math.pi / 2) == pytest.approx(15.0, abs=1e-9)
    assert cast1(COURTYARD, -10, 20, 0.0) == pytest.approx(10.0, abs=1e-9)
    pack = ObstacleIndex.build(COURTYARD, BOUNDS)
    inside = inside_obstacle(
        pack, 0, np.array([20.0, 5.0, 35.0, 50.0]), np.array([20.0, 5, 20, 20])
    )
    assert inside.tolist() == [False, True, True, False]


def test_exact_corner_graze() -> None:
    seg = ring_edges(box(10, 0, 20, 10))
    # into the corner (10, 0) at 45 deg
    assert cast1(seg, 0, -10, math.pi / 4) == pytest.approx(10 * math.sqrt(2), abs=1e-6)
    # touching only the corner (20, 10) with the box on the other side
    assert cast1(seg, 30, 0, 3 * math.pi / 4) == pytest.approx(10 * math.sqrt(2), abs=1e-6)


def test_beam_along_wall_line() -> None:
    seg = ring_edges(box(10, 0, 20, 10))
    assert cast1(seg, 0, 0, 0.0) == pytest.approx(10.0, abs=1e-9)
    # cos(pi/2) is not exactly zero: the beam still runs along the line n = 10
    assert cast1(seg, 10, -20, math.pi / 2) == pytest.approx(20.0, abs=1e-9)
    # starting on the wall
    assert cast1(seg, 15, 0, 0.0) == 0.0


def test_out_of_range_and_outside_grid() -> None:
    seg = ring_edges(box(150, -5, 160, 5))
    assert cast1(seg, 0, 0, 0.0, max_range=100.0) == 100.0
    assert cast1(seg, 0, 0, 0.0, max_range=200.0) == pytest.approx(150.0)
    # an agent far outside the map still sees the building
    pack = ObstacleIndex.build(seg, BOUNDS)
    r = cast_rays(
        pack, 0, np.array([155.0]), np.array([-400.0]), np.array([math.pi / 2]), [0.0], 1e3
    )
    assert r[0, 0] == pytest.approx(395.0)


def test_agent_inside_building() -> None:
    seg = ring_edges(box(10, 0, 20, 10))
    pack = ObstacleIndex.build(seg, BOUNDS)
    offs = np.deg2rad([0.0, 45.0, 90.0, 180.0])
    r = cast_rays(pack, 0, np.array([15.0]), np.array([5.0]), np.zeros(1), offs, 100.0)
    np.testing.assert_allclose(r[0], [5.0, 5 * math.sqrt(2), 5.0, 5.0], atol=1e-6)
    assert inside_obstacle(pack, 0, np.array([15.0]), np.array([5.0]))[0]
    assert nearest_wall(pack, 0, np.array([15.0]), np.array([5.0]), 50.0)[0] == pytest.approx(5.0)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_nine_beams_in_a_square_room(yaw_deg: float) -> None:
    room = ring_edges(box(-50, -50, 50, 50))
    pack = ObstacleIndex.build(room, BOUNDS)
    offs = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    yaw = math.radians(yaw_deg)
    r = cast_rays(pack, 0, np.zeros(1), np.zeros(1), np.array([yaw]), offs, 100.0)[0]
    expected = []
    for off in offs:
        psi = yaw + off
        c, s = abs(math.cos(psi)), abs(math.sin(psi))
        expected.append(min(50 / c if c > 1e-12 else np.inf, 50 / s if s > 1e-12 else np.inf))
    np.testing.assert_allclose(r, expected, atol=1e-6)


def random_world(rng: np.random.Generator, count: int, size_m: float) -> np.ndarray:
    """Rotated rectangles, some L shapes, some axis-aligned boxes sharing grid lines."""
    parts = []
    for _ in range(count):
        cn, ce = rng.uniform(0, size_m, 2)
        kind = rng.integers(3)
        if kind == 0:
            a, b = rng.uniform(3, 40, 2)
            th = rng.uniform(0, np.pi)
            corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) / 2
            rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            parts.append(ring_edges((corners @ rot.T + [cn, ce]).tolist()))
        elif kind == 1:
            cn, ce = np.round([cn, ce], -1)  # on 20 m grid lines half the time
            a, b = rng.integers(1, 4, 2) * 10.0
            parts.append(ring_edges(box(cn, ce, cn + a, ce + b)))
        else:
            a, b = rng.uniform(10, 40, 2)
            parts.append(
                ring_edges(
                    [(cn, ce), (cn + a, ce), (cn + a, ce + b / 3), (cn + a / 3, ce + b / 3)]
                    + [(cn + a / 3, ce + b), (cn, ce + b)]
                )
            )
    return np.vstack(parts)


def test_random_worlds_match_brute_force() -> None:
    rng = np.random.default_rng(7)
    size = 400.0
    seg = random_world(rng, 120, size)
    pack = ObstacleIndex.build(seg, (0.0, 0.0, size, size), cell_m=20.0)
    n = 600
    pn = rng.uniform(-20, size + 20, n)
    pe = rng.uniform(-20, size + 20, n)
    # a third of the agents sit on 20 m grid lines, where DDA ties happen
    pn[: n // 3] = np.round(pn[: n // 3], -1)
    yaw = rng.uniform(-np.pi, np.pi, n)
    offs = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    got = cast_rays(pack, 0, pn, pe, yaw, offs, 100.0)
    ref = cast_rays_reference(seg, pn, pe, yaw, offs, 100.0)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    assert (got < 100.0).mean() > 0.3  # the test world is dense enough to mean something
    # beams aimed exactly at vertices (grazes and corner hits)
    k = 400
    vi = rng.integers(seg.shape[0], size=k)
    qn, qe = rng.uniform(0, size, k), rng.uniform(0, size, k)
    aim = np.arctan2(seg[vi, 1] - qe, seg[vi, 0] - qn)
    got = cast_rays(pack, 0, qn, qe, aim, np.zeros(1), 150.0)
    ref = cast_rays_reference(seg, qn, qe, aim, np.zeros(1), 150.0)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    # and axis-parallel beams (along walls on grid lines)
    ax = rng.integers(4, size=k) * (np.pi / 2) - np.pi
    got = cast_rays(pack, 0, np.round(qn, -1), qe, ax, np.zeros(1), 150.0)
    ref = cast_rays_reference(seg, np.round(qn, -1), qe, ax, np.zeros(1), 150.0)
    np.testing.assert_allclose(got, ref, atol=1e-7)


def brute_nearest(seg: np.ndarray, pn: np.ndarray, pe: np.ndarray) -> np.ndarray:
    a = seg[None, :, :2]
    q = seg[None, :, 2:] - a
    p = np.stack([pn, pe], axis=1)[:, None, :]
    u = np.clip(((p - a) * q).sum(-1) / (q * q).sum(-1), 0, 1)
    return np.linalg.norm(a + u[..., None] * q - p, axis=-1).min(axis=1)


def test_nearest_wall_hand_and_random() -> None:
    pack = ObstacleIndex.build(BOX, BOUNDS)
    d = nearest_wall(pack, 0, np.array([0.0, 25.0, 15.0, -80.0]), np.array([0.0, 10, 0, 0]), 30.0)
    np.testing.assert_allclose(d, [10.0, math.sqrt(50), 5.0, 30.0], atol=1e-9)
    rng = np.random.default_rng(3)
    seg = random_world(rng, 80, 300.0)
    pack = ObstacleIndex.build(seg, (0.0, 0.0, 300.0, 300.0), cell_m=20.0)
    pn, pe = rng.uniform(-30, 330, 2000), rng.uniform(-30, 330, 2000)
    for radius in (5.0, 37.0):
        got = nearest_wall(pack, 0, pn, pe, radius)
        np.testing.assert_allclose(got, np.minimum(brute_nearest(seg, pn, pe), radius), atol=1e-9)


def test_crosses_wall() -> None:
    wall = np.array([[10.0, -5.0, 10.0, 5.0]])  # a zero-thickness wall
    pack = ObstacleIndex.build(wall, BOUNDS)
    n0 = np.array([8.0, 8.0, 8.0, 12.0, 8.0, 10.0])
    e0 = np.array([0.0, 0.0, 6.0, 0.0, 4.0, 0.0])
    n1 = np.array([13.0, 9.9, 13.0, 7.0, 12.0, 10.0])
    e1 = np.array([0.0, 0.0, 6.0, 0.0, 6.0, 0.0])
    got = crosses_wall(pack, 0, n0, e0, n1, e1)
    # through; short of it; beside it; back through; clipping the end; zero-length move
    assert got.tolist() == [True, False, False, True, True, False]


def test_crosses_wall_matches_ray_reference() -> None:
    rng = np.random.default_rng(11)
    seg = random_world(rng, 100, 300.0)
    pack = ObstacleIndex.build(seg, (0.0, 0.0, 300.0, 300.0))
    n = 3000
    a = rng.uniform(0, 300, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    step = rng.uniform(0.1, 8.0, n)
    b = a + step[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    got = crosses_wall(pack, 0, a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    ref = cast_rays_reference(seg, a[:, 0], a[:, 1], yaw, [0.0], 100.0)[:, 0] <= step - 1e-9
    near = np.abs(cast_rays_reference(seg, a[:, 0], a[:, 1], yaw, [0.0], 100.0)[:, 0] - step) < 1e-6
    assert np.array_equal(got[~near], ref[~near])
    assert got.sum() > 20


def test_multi_world_pack() -> None:
    w0 = ring_edges(box(10, -5, 20, 5))
    w1 = ring_edges(box(30, -5, 40, 5))
    pack = PackedIndex.build(
        [(w0, BOUNDS), (w1, (0.0, 0.0, 500.0, 500.0)), (np.zeros((0, 4)), BOUNDS)]
    )
    assert pack.num_worlds == 3
    widx = np.array([0, 1, 2, 1, 0])
    z = np.zeros(5)
    r = cast_rays(pack, widx, z, z, z, np.zeros(1), 100.0)[:, 0]
    np.testing.assert_allclose(r, [10.0, 30.0, 100.0, 30.0, 10.0])
    d = nearest_wall(pack, widx, z, z, 100.0)
    np.testing.assert_allclose(d, [10.0, 30.0, 100.0, 30.0, 10.0])
    ins = inside_obstacle(pack, widx, np.full(5, 15.0), z)
    assert ins.tolist() == [True, False, False, False, True]


def test_pack_from_world_and_build_time() -> None:
    import time

    rng = np.random.default_rng(5)
    worlds = [(random_world(rng, 300, 1300.0), (0.0, 0.0, 1300.0, 1300.0)) for _ in range(16)]
    PackedIndex.build(worlds[:1])  # compile
    t0 = time.perf_counter()
    pack = PackedIndex.build(worlds)
    dt = time.perf_counter() - t0
    assert pack.segments.shape[0] == sum(w[0].shape[0] for w in worlds)
    assert dt < 0.5
    world = World((Building((np.array(box(10, -5, 20, 5), float),), 50.0),), BOUNDS)
    low = ObstacleIndex.build(world.obstacle_segments(60.0), world.bounds_m)
    hi = ObstacleIndex.build(world.obstacle_segments(30.0), world.bounds_m)
    z = np.zeros(1)
    assert cast_rays(low, 0, z, z, z, np.zeros(1), 100.0)[0, 0] == 100.0
    assert cast_rays(hi, 0, z, z, z, np.zeros(1), 100.0)[0, 0] == pytest.approx(10.0)


def test_bad_input() -> None:
    with pytest.raises(UsageError):
        ObstacleIndex.build(BOX, BOUNDS, cell_m=0.0)
    with pytest.raises(UsageError):
        ObstacleIndex.build(np.zeros((3, 3)), BOUNDS)
    with pytest.raises(UsageError):
        PackedIndex.build([])
    pack = ObstacleIndex.build(BOX, BOUNDS)
    with pytest.raises(ValueError):
        cast_rays(pack, np.array([1]), np.zeros(1), np.zeros(1), np.zeros(1), [0.0], 100.0)


# ------------------------------------------------------------------------------------ 3-D


def world_of(*blds: tuple[list[tuple[float, float]], float], bounds=BOUNDS) -> World:
    return World(tuple(Building((np.array(r, float),), h) for r, h in blds), bounds)


def cast3(world: World, n: float, e: float, alt: float, yaw: float, el_deg: float) -> float:
    pack = PackedIndex3D.build([world])
    r = cast_rays_3d(pack, 0, [n], [e], [alt], [yaw], np.zeros(1), np.deg2rad([el_deg]), 100.0)
    return float(r[0, 0, 0])


def test_3d_beam_up_over_a_low_building() -> None:
    w = world_of((box(20, -5, 30, 5), 50.0))
    t15, t30 = math.tan(math.radians(15)), math.tan(math.radians(30))
    assert 40 + 20 * t15 < 50 < 40 + 20 * t30
    assert cast3(w, 0, 0, 40, 0.0, 15.0) == pytest.approx(20 / math.cos(math.radians(15)))
    assert cast3(w, 0, 0, 40, 0.0, 30.0) == 100.0
    assert cast3(w, 0, 0, 40, 0.0, 0.0) == pytest.approx(20.0)
    assert cast3(w, 0, 0, 60, 0.0, 0.0) == 100.0  # above it


def test_3d_beam_down_to_a_roof_and_the_ground() -> None:
    w = world_of((box(20, -5, 40, 5), 60.0))
    # -30 deg from 80 m reaches 60 m at 20 / tan 30 = 34.6 m, over the roof
    assert cast3(w, 0, 0, 80, 0.0, -30.0) == pytest.approx(40.0)
    # -15 deg passes over the whole roof; the ground is 309 m away
    assert cast3(w, 0, 0, 80, 0.0, -15.0) == 100.0
    # looking away from the building: the ground at 40 / sin 30 = 80 m
    assert cast3(w, 0, 0, 40, math.pi, -30.0) == pytest.approx(80.0)
    # straight down over the roof, and beside it
    assert cast3(w, 30, 0, 80, 0.0, -90.0) == pytest.approx(20.0)
    assert cast3(w, 0, 0, 80, 0.0, -90.0) == pytest.approx(80.0)
    # flying above a big roof: the beam starts over the footprint
    big = world_of((box(-50, -50, 50, 50), 60.0))
    assert cast3(big, 0, 0, 80, 0.3, -30.0) == pytest.approx(40.0)
    # a courtyard: the descending beam falls into the hole and hits the inner wall
    yard = World((Building((np.array(box(0, 0, 60, 60), float),
                            np.array(box(10, 10, 50, 50), float)), 30.0),), BOUNDS)  # fmt: skip
    # from (30, 30) at 35 m, -30 deg northwards: roof level never reached inside the
    # yard; the inner wall n = 50 is met at s = 20 where z = 35 - 20 tan 30 = 23.5 < 30
    assert cast3(yard, 30, 30, 35, 0.0, -30.0) == pytest.approx(20 / math.cos(math.radians(30)))


def reference_3d(world: World, pn, pe, alt, yaw, az, el, max_range):
    """Brute force over every wall and roof (shapely for the footprints)."""
    import shapely

    out = np.full((len(pn), len(az), len(el)), max_range)
    polys = [shapely.Polygon(b.exterior, b.holes) for b in world.buildings]
    for j, e in enumerate(el):
        ce, te = math.cos(e), math.tan(e)
        for b, poly in zip(world.buildings, polys, strict=True):
            for seg in b.edges():  # one wall at a time: a far wall may be hit lower down
                s = cast_rays_reference(seg[None], pn, pe, yaw, az, 1e9)  # horizontal distance
                z = alt[:, None] + s * te
                wall = np.where((z >= 0) & (z < b.height_m), s / ce, np.inf)
                out[:, :, j] = np.minimum(out[:, :, j], wall)
            if e < 0:
                sr = (alt[:, None] - b.height_m) / -te
                psi = yaw[:, None] + az[None, :]
                xn, xe = pn[:, None] + sr * np.cos(psi), pe[:, None] + sr * np.sin(psi)
                hit = (sr >= 0) & shapely.contains_xy(poly, xn, xe)
                out[:, :, j] = np.minimum(out[:, :, j], np.where(hit, sr / ce, np.inf))
        if e < 0:
            out[:, :, j] = np.minimum(out[:, :, j], alt[:, None] / math.sin(-e))
    return np.minimum(out, max_range)


def test_3d_random_world_matches_brute_force_and_elevation_zero_is_2d() -> None:
    rng = np.random.default_rng(21)
    size = 300.0
    blds = []
    for k in range(40):
        n0, e0 = rng.uniform(0, size, 2)
        a, b = rng.uniform(8, 40, 2)
        h = float(rng.uniform(30, 130))
        rings = [np.array(box(n0, e0, n0 + a, e0 + b), float)]
        if k % 4 == 0:  # a courtyard building, 60 x 60 m with a 40 x 40 m hole
            rings = [np.array(box(n0, e0, n0 + 60, e0 + 60), float)]
            rings.append(np.array(box(n0 + 10, e0 + 10, n0 + 50, e0 + 50), float))
        elif k % 4 == 1:  # an L
            rings = [np.array([(n0, e0), (n0 + a, e0), (n0 + a, e0 + 8), (n0 + 8, e0 + 8),
                               (n0 + 8, e0 + b + 8), (n0, e0 + b + 8)], float)]  # fmt: skip
        blds.append(Building(tuple(rings), h))
    w = World(tuple(blds), (0.0, 0.0, size, size))
    pack = PackedIndex3D.build([w])
    n = 150
    pn, pe = rng.uniform(0, size, n), rng.uniform(0, size, n)
    alt = rng.uniform(50, 130, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    az = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    el = np.deg2rad([-30.0, -15.0, 0.0, 15.0, 30.0])
    got = cast_rays_3d(pack, 0, pn, pe, alt, yaw, az, el, 100.0)
    ref = reference_3d(w, pn, pe, alt, yaw, az, el, 100.0)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    assert (got[:, :, 0] < 100).mean() > 0.3 and (got[:, :, -1] < 100).mean() > 0.05
    # elevation 0 == 2-D at the same altitude
    for a in (60.0, 90.0):
        alt_a = np.full(n, a)
        g3 = cast_rays_3d(pack, 0, pn, pe, alt_a, yaw, az, np.zeros(1), 100.0)[:, :, 0]
        p2 = ObstacleIndex.build(w.obstacle_segments(a), w.bounds_m)
        np.testing.assert_allclose(g3, cast_rays(p2, 0, pn, pe, yaw, az, 100.0), atol=1e-12)


def test_3d_multi_world_pack() -> None:
    w0 = world_of((box(20, -5, 30, 5), 50.0))
    w1 = world_of((box(40, -5, 50, 5), 150.0))
    pack = PackedIndex3D.build([w0, w1])
    z = np.zeros(3)
    r = cast_rays_3d(pack, np.array([0, 1, 0]), z, z, np.full(3, 40.0), z, [0.0], [0.0], 100.0)
    np.testing.assert_allclose(r[:, 0, 0], [20.0, 40.0, 20.0])


def test_inside_obstacle_matches_shapely_and_odd_inputs() -> None:
    import shapely

    rng = np.random.default_rng(8)
    blds = []
    for k in range(60):
        n0, e0 = rng.uniform(0, 400, 2)
        rings = [np.array(box(n0, e0, n0 + 30, e0 + 30), float)]
        if k % 3 == 0:
            rings.append(np.array(box(n0 + 10, e0 + 10, n0 + 20, e0 + 20), float))
        elif k % 3 == 1:
            c = np.array([n0, e0])
            th = rng.uniform(0, np.pi)
            rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            rings = [np.array([[-15, -8], [15, -8], [15, 8], [-15, 8]]) @ rot.T + c]
        blds.append(Building(tuple(rings), 50.0))
    # keep footprints disjoint so that even-odd and shapely's union agree
    polys, keep = [], []
    for b in blds:
        poly = shapely.Polygon(b.exterior, b.holes)
        if all(not poly.intersects(q) for q in polys):
            polys.append(poly)
            keep.append(b)
    w = World(tuple(keep), (0.0, 0.0, 450.0, 450.0))
    pack = ObstacleIndex.build(w.obstacle_segments(10.0), w.bounds_m)
    pts = rng.uniform(-20, 470, (5000, 2))
    pts[:500] = np.round(pts[:500], -1)  # on grid lines and footprint corners' lines
    got = inside_obstacle(pack, 0, pts[:, 0], pts[:, 1])
    union = shapely.union_all(polys)
    ref = shapely.contains_xy(union, pts[:, 0], pts[:, 1])
    on_edge = shapely.distance(union.boundary, shapely.points(pts)) < 1e-9
    assert np.array_equal(got[~on_edge], ref[~on_edge])
    assert ref.sum() > 300 and len(keep) > 20
    # off-map, far away and NaN positions neither crash nor hang
    odd = np.array([np.nan, 1e18, -1e18, 5e3])
    assert not inside_obstacle(pack, 0, odd, odd).any()
    d = nearest_wall(pack, 0, odd, odd, 50.0)
    assert np.isnan(d[0]) and d[1] == 50.0 and d[2] == 50.0 and d[3] == 50.0
    r = cast_rays(pack, 0, odd, odd, np.zeros(4), np.zeros(1), 100.0)
    assert np.all(r[1:] == 100.0)


def test_grid_lists_every_segment_in_every_cell_it_touches() -> None:
    import shapely

    rng = np.random.default_rng(13)
    seg = random_world(rng, 40, 200.0)
    pack = ObstacleIndex.build(seg, (0.0, 0.0, 200.0, 200.0), cell_m=20.0)
    ny, c = int(pack.ny[0]), float(pack.cell_m[0])
    listed: set[tuple[int, int]] = set()
    for cell_id in range(int(pack.nx[0]) * ny):
        for q in range(pack.cell_start[cell_id], pack.cell_start[cell_id + 1]):
            listed.add((int(pack.cell_items[q]), cell_id))
            np.testing.assert_array_equal(pack.cell_segments[q], seg[pack.cell_items[q]])
    for s, (n0, e0, n1, e1) in enumerate(seg):
        line = shapely.LineString([(n0, e0), (n1, e1)])
        for i in range(int(pack.nx[0])):
            for j in range(ny):
                gn, ge = pack.origin_north_m[0] + i * c, pack.origin_east_m[0] + j * c
                if line.intersects(shapely.box(gn, ge, gn + c, ge + c)):
                    assert (s, i * ny + j) in listed
    # and the clearance bound holds: no wall closer to a cell than its clearance
    free = np.flatnonzero(pack.cell_clearance_m > 0)
    assert free.size > 0
    for cell_id in free[:: max(1, free.size // 40)]:
        i, j = divmod(int(cell_id), ny)
        gn, ge = pack.origin_north_m[0] + i * c, pack.origin_east_m[0] + j * c
        cell_box = shapely.box(gn, ge, gn + c, ge + c)
        d = min(cell_box.distance(shapely.LineString([(a, b), (p, q)])) for a, b, p, q in seg)
        assert d >= pack.cell_clearance_m[cell_id] - 1e-9


def test_lattice_world_degenerate_beams_match_brute_force() -> None:
    """Walls, agents and aim points on a 10 m lattice that coincides with the 20 m grid:
    beams through vertices, along walls and along cell borders everywhere."""
    rng = np.random.default_rng(17)
    parts = []
    for _ in range(50):
        n0, e0 = rng.integers(0, 30, 2) * 10.0
        a, b = rng.integers(1, 4, 2) * 10.0
        parts.append(ring_edges(box(n0, e0, n0 + a, e0 + b)))
    seg = np.vstack(parts)
    pack = ObstacleIndex.build(seg, (0.0, 0.0, 300.0, 300.0), cell_m=20.0)
    n = 3000
    p = rng.integers(0, 31, (n, 2)) * 10.0
    d = rng.integers(-3, 4, (n, 2)) * 10.0
    d[(d == 0).all(axis=1)] = (10.0, 0.0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    got = cast_rays(pack, 0, p[:, 0], p[:, 1], yaw, np.zeros(1), 150.0)
    ref = cast_rays_reference(seg, p[:, 0], p[:, 1], yaw, np.zeros(1), 150.0)
    np.testing.assert_allclose(got, ref, atol=1e-7)
    assert (got == 0.0).mean() > 0.05 and (got < 150.0).mean() > 0.5
    moved = p + d
    cross = crosses_wall(pack, 0, p[:, 0], p[:, 1], moved[:, 0], moved[:, 1])
    np.testing.assert_array_equal(cross, ref[:, 0] <= np.hypot(d[:, 0], d[:, 1]) + 1e-9)
    near = nearest_wall(pack, 0, p[:, 0], p[:, 1], 25.0)
    np.testing.assert_allclose(near, np.minimum(brute_nearest(seg, p[:, 0], p[:, 1]), 25.0))


def test_concat_equals_build_of_the_union() -> None:
    rng = np.random.default_rng(23)
    worlds = [(random_world(rng, 30, 300.0), (0.0, 0.0, 300.0, 300.0)) for _ in range(3)]
    worlds.append((np.zeros((0, 4)), (0.0, 0.0, 100.0, 100.0)))
    whole = PackedIndex.build(worlds)
    parts = PackedIndex.concat([PackedIndex.build(worlds[:2]), ObstacleIndex.build(*worlds[2]),
                                ObstacleIndex.build(*worlds[3])])  # fmt: skip
    for name in whole.__dataclass_fields__:
        a, b = getattr(whole, name), getattr(parts, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    widx = rng.integers(0, 4, 500)
    pn, pe = rng.uniform(0, 300, 500), rng.uniform(0, 300, 500)
    offs = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    np.testing.assert_array_equal(
        cast_rays(parts, widx, pn, pe, pn, offs, 100.0),
        cast_rays(whole, widx, pn, pe, pn, offs, 100.0),
    )


@pytest.mark.parametrize("shift", [(0.0, 0.0), (1234.5, -987.25), (2.0e5, 3.0e5)])
def test_translation_invariance(shift: tuple[float, float]) -> None:
    """Moving the world and the agents together (far from the origin too) changes nothing
    beyond rounding: the index's tolerances are absolute and small."""
    rng = np.random.default_rng(31)
    seg = random_world(rng, 60, 300.0)
    n = 800
    pn, pe = rng.uniform(0, 300, n), rng.uniform(0, 300, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    offs = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    base = cast_rays(
        ObstacleIndex.build(seg, (0.0, 0.0, 300.0, 300.0)), 0, pn, pe, yaw, offs, 100.0
    )
    dn, de = shift
    moved = seg + np.array([dn, de, dn, de])
    pack = ObstacleIndex.build(moved, (dn, de, dn + 300.0, de + 300.0))
    got = cast_rays(pack, 0, pn + dn, pe + de, yaw, offs, 100.0)
    np.testing.assert_allclose(got, base, atol=1e-6)
    near0 = nearest_wall(ObstacleIndex.build(seg, (0.0, 0.0, 300.0, 300.0)), 0, pn, pe, 30.0)
    np.testing.assert_allclose(nearest_wall(pack, 0, pn + dn, pe + de, 30.0), near0, atol=1e-6)


def test_obstacle_segments_are_every_obstacle_ring_edge_in_order() -> None:
    ring = np.array(box(0, 0, 40, 40), float)
    hole = np.array(box(10, 10, 20, 20), float)[::-1]
    tall = Building((ring, hole), 120.0)
    low = Building((np.array(box(100, 100, 110, 130), float),), 40.0)
    tri = Building((np.array([[200.0, 0.0], [230.0, 10.0], [210.0, 40.0]]),), 95.0)
    world = World((tall, low, tri), (-50.0, -50.0, 300.0, 300.0))
    seg = world.obstacle_segments(90.0)
    assert np.array_equal(seg, np.vstack([tall.edges(), tri.edges()]))  # the low one is left out
    assert seg.shape == (4 + 4 + 3, 4) and seg.flags.c_contiguous
    # each ring closes on itself: the last edge of the hole ends at the hole's first vertex
    assert np.array_equal(seg[7, 2:], hole[0]) and np.array_equal(seg[10, 2:], tri.exterior[0])
    assert world.obstacle_segments(500.0).shape == (0, 4)
