"""The explore guide's carrot (fdm.mapping.ExploreGuide): line of sight, the area edge, stuck."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.mapping import ExploreGuide, MapParams, OnboardMap, _read, _step_cost

OFFSETS = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
RMAX = 100.0


def wall(m: OnboardMap, a: tuple[float, float], b: tuple[float, float]) -> None:
    """Mark the cells along the segment a-b (north/east metres) occupied."""
    k = int(math.hypot(b[0] - a[0], b[1] - a[1]) / 1.0) + 1
    pts = np.linspace(a, b, k)
    cells = np.unique(np.floor(pts / m.params.cell_m).astype(np.int64), axis=0)
    m.add_evidence(cells, np.full(cells.shape[0], 3.0))


def crosses_margin(m: OnboardMap, a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether the straight line a-b passes a cell inside a wall margin (a's own cells aside)."""
    start = m.cell_of(*a)
    for t in np.linspace(0.0, 1.0, 400):
        n, e = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        i, j = m.cell_of(n, e)
        if max(abs(i - start[0]), abs(j - start[1])) <= 2:  # end_free_cells of the start
            continue
        if m.blocked(n, e):
            return True
    return False


def corner_guide(sight: bool) -> ExploreGuide:
    """A guide whose path turns the east end of a wall just north of the vehicle."""
    g = ExploreGuide([(400.0, 0.0)], params=MapParams(sight_carrot=sight))
    wall(g.map, (30.0, -200.0), (30.0, 20.0))
    return g


def test_the_carrot_is_turned_to_a_path_point_the_vehicle_sees():
    veh = (10.0, 0.0)
    blind = corner_guide(sight=False)
    q = blind.aim(0, *veh)
    # the plain carrot (80 m along the path, round the wall's end) lies across its corner
    assert crosses_margin(blind.map, veh, q)
    g = corner_guide(sight=True)
    aim = g.aim(0, *veh)
    assert np.array_equal(g.path, blind.path)  # the same plan, only the carrot differs
    assert not crosses_margin(g.map, veh, aim)
    assert aim[1] > veh[1] + 5.0  # towards the open end of the wall (east)
    # the actor sees the same distance to its goal input as with the plain carrot
    assert math.hypot(aim[0] - veh[0], aim[1] - veh[1]) == pytest.approx(
        math.hypot(q[0] - veh[0], q[1] - veh[1])
    )


def test_in_the_open_the_carrot_is_the_point_along_the_path():
    g, blind = (
        ExploreGuide([(300.0, 0.0)]),
        ExploreGuide([(300.0, 0.0)], params=MapParams(sight_carrot=False)),
    )
    assert g.aim(0, 0.0, 0.0) == pytest.approx(blind.aim(0, 0.0, 0.0))


BOUNDS = (-300.0, -300.0, 300.0, 300.0)


def test_the_area_edge_band_is_used_only_where_it_is_the_way_and_never_its_last_metres():
    # a wall from the south edge up to 35 m short of the north edge: the only way from
    # west to east is the 35 m strip along the north edge (a courtyard opening onto it)
    g = ExploreGuide([(0.0, 200.0)], bounds_m=BOUNDS)
    wall(g.map, (-300.0, 0.0), (265.0, 0.0))
    g.aim(0, 0.0, -200.0)
    path = g.path_m()
    assert path.shape[0] > 0
    assert path[:, 0].max() > 265.0  # round the wall's north end, through the band
    half = 0.5 * g.params.cell_m
    assert path[:, 0].max() + half <= BOUNDS[2] - g.params.bounds_hard_m  # never its last 10 m
    # with a margin as wide as the band (as before), there is no way at all
    old = ExploreGuide(
        [(0.0, 200.0)], bounds_m=BOUNDS, params=MapParams(bounds_hard_m=40.0, edge_cost=0.0)
    )
    wall(old.map, (-300.0, 0.0), (265.0, 0.0))
    old.aim(0, 0.0, -200.0)
    assert old.path.shape[0] == 0
    # along the edge with nothing in the way, the path keeps out of the band
    free = ExploreGuide([(260.0, 200.0)], bounds_m=BOUNDS)
    free.aim(0, 260.0, -200.0)
    p = free.path_m()
    inside = BOUNDS[2] - free.params.bounds_margin_m
    assert p.shape[0] > 0 and np.mean(p[:, 0] + half <= inside) > 0.9


def test_a_stuck_vehicle_aims_along_the_freest_beam_for_a_while():
    p = MapParams(stuck_decisions=10, stuck_m=3.0, unstick_decisions=8)
    g = ExploreGuide([(300.0, 0.0)], params=p)
    ranges = np.full(9, 20.0)
    ranges[3:6] = 4.5  # a wall ahead (beams -22.5, 0, 22.5 deg)
    ranges[6] = RMAX  # free at 45 deg to the right
    bearings = []
    for k in range(30):
        g.observe(0.0, 0.0, 0.0, ranges, OFFSETS, RMAX)
        aim = g.aim(0, 0.0, 0.01 * (k % 2))  # hovering: the estimate jitters by 1 cm
        bearings.append(math.degrees(math.atan2(aim[1], aim[0])))
    assert g.unsticks == 2  # after 10 decisions stuck, and 10 more after the first unstick
    first = bearings[0]  # the path's carrot: about north
    assert abs(first) < 10.0 and bearings[:10] == pytest.approx([first] * 10, abs=0.5)
    assert bearings[10:18] == pytest.approx([45.0] * 8, abs=0.5)  # the freest beam
    assert bearings[18] == pytest.approx(first, abs=2.0)  # back to the path's carrot
    moving = ExploreGuide([(300.0, 0.0)], params=p)
    for k in range(30):
        moving.observe(5.0 * k, 0.0, 0.0, ranges, OFFSETS, RMAX)
        moving.aim(0, 5.0 * k, 0.0)
    assert moving.unsticks == 0


def test_bounds_hard_margin_must_lie_within_the_band():
    with pytest.raises(UsageError, match="bounds_hard_m"):
        MapParams(bounds_hard_m=50.0)


def test_prime_runs_a_throwaway_copy_and_leaves_the_guide_untouched(monkeypatch) -> None:
    import fdm.mapping as mapping

    rehashes: list[int] = []
    rehash = mapping._rehash
    monkeypatch.setattr(mapping, "_rehash", lambda *a: rehashes.append(1) or rehash(*a))
    guide = ExploreGuide([(400.0, 250.0)], bounds_m=(-650.0, -650.0, 650.0, 650.0))
    guide.prime(np.deg2rad(np.arange(-90.0, 90.1, 22.5)), 100.0)
    assert guide.replans == 0 and guide.map.num_tiles == 0 and guide.path.shape[0] == 0
    assert guide.unsticks == 0 and guide.goals == [(400.0, 250.0)]
    # the store grew once on the ground: a long flight's first growth compiles nothing
    assert rehashes and guide.map._keys.size == 64


def _along_path_reference(path, k0, cell, carrot_m, goal, pn, pe):  # type: ignore[no-untyped-def]
    """The look-ahead point by its definition, in numpy (the guide's code before 2026-12-22)."""
    need = int(math.ceil(carrot_m / cell)) + 2
    pts = (path[k0 : min(path.shape[0], k0 + need + 1)].astype(np.float64) + 0.5) * cell
    pts[0] = (pn, pe)
    seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
    walked = np.concatenate([[0.0], np.cumsum(seg)])
    last = k0 + pts.shape[0] - 1
    if walked[-1] < carrot_m:
        if k0 + need + 1 >= path.shape[0]:
            return goal[0], goal[1], last
        return pts[-1, 0], pts[-1, 1], last
    k = int(np.searchsorted(walked, carrot_m))
    t = (carrot_m - walked[k - 1]) / max(seg[k - 1], 1e-9)
    q = pts[k - 1] + t * (pts[k] - pts[k - 1])
    return q[0], q[1], k0 + k - 1


def test_the_look_ahead_kernel_gives_the_definition_bit_for_bit():
    from fdm.mapping import _along_path, _nearest_cell

    rng = np.random.default_rng(7)
    for _ in range(300):
        steps = rng.integers(-1, 2, size=(int(rng.integers(1, 60)), 2))
        path = np.cumsum(steps, axis=0) + rng.integers(-50, 50, size=2)
        k0 = int(rng.integers(0, path.shape[0]))
        pn, pe = (path[k0] + 0.5 + rng.normal(0.0, 1.5, 2)) * 5.0
        carrot = float(rng.choice([12.0, 40.0, 80.0]))
        goal = (float(rng.normal(0, 300)), float(rng.normal(0, 300)))
        got = _along_path(path, k0, 5.0, carrot, goal[0], goal[1], pn, pe)
        assert got == _along_path_reference(path, k0, 5.0, carrot, goal, pn, pe)
        d = np.hypot(
            (path[k0 : k0 + 64, 0] + 0.5) * 5.0 - pn, (path[k0 : k0 + 64, 1] + 0.5) * 5.0 - pe
        )
        assert _nearest_cell(path, k0, 5.0, pn, pe) == (k0 + int(np.argmin(d)), float(d.min()))


BEAMS_RAD = np.deg2rad(np.arange(-90.0, 90.1, 22.5))


def test_the_policy_reads_the_area_edge_as_a_wall_and_the_map_does_not():
    from fdm.mapping import policy_ranges

    bounds = np.array([[-500.0, -500.0, 500.0, 500.0]])
    ranges = np.full((1, 9), 100.0)
    ranges[0, 3] = 10.0  # a real return left of ahead
    ranges[0, 8] = np.nan  # no data on the right
    got = policy_ranges(ranges, np.array([470.0]), np.array([0.0]), np.array([0.0]),
                        BEAMS_RAD, bounds, 100.0)[0]  # fmt: skip
    assert got[4] == pytest.approx(30.0)  # 30 m to the northern edge straight ahead
    assert got[5] == pytest.approx(30.0 / math.cos(math.radians(22.5)))
    assert got[3] == 10.0 and got[0] == 100.0 and got[8] == 100.0  # edge beyond range
    outside = policy_ranges(ranges, np.array([510.0]), np.array([0.0]), np.array([0.0]),
                            BEAMS_RAD, bounds, 100.0)  # fmt: skip
    assert np.all(outside == 0.0)
    g = ExploreGuide([(0.0, 0.0)], bounds_m=(-500.0, -500.0, 500.0, 500.0))
    np.testing.assert_array_equal(g.seen_ranges(470.0, 0.0, 0.0, ranges[0], BEAMS_RAD, 100.0), got)
    g.observe(470.0, 0.0, 0.0, ranges[0], BEAMS_RAD, 100.0)
    assert not g.map.occupied(499.0, 0.0)  # the edge is not a wall on the map
    off = ExploreGuide([(0.0, 0.0)], bounds_m=(-500.0, -500.0, 500.0, 500.0),
                       params=MapParams(fence_beams=False))  # fmt: skip
    free = ExploreGuide([(0.0, 0.0)])
    for h in (off, free):
        r = h.seen_ranges(470.0, 0.0, 0.0, ranges[0], BEAMS_RAD, 100.0)
        np.testing.assert_array_equal(r, ranges[0])


def test_env_and_companion_give_the_policy_the_same_beams_near_the_area_edge():
    from fdm.env import CityNavEnv, MissionSpec
    from tests.test_companion_core import Recorder, core, mission
    from tests.test_env import corridor_world
    from tests.test_mapping import lockstep

    spec = MissionSpec(0, "geojson", 0, (0.0, 460.0), (-400.0, 460.0), 0.0)  # along the edge
    env = CityNavEnv(world=corridor_world(), missions=[spec], obs_goal="explore")
    env.reset(seed=3)
    c = env.core
    guide = ExploreGuide([(-400.0, 460.0)], bounds_m=c.explorers[0].bounds_m)
    pol = Recorder()
    comp = core(pol, m=mission(destinations=[{"north_m": -400.0, "east_m": 460.0}]),
                guide=guide)  # fmt: skip
    comp.start(0.0)
    shortened = 0
    for _ in lockstep(env, comp, 30):
        np.testing.assert_array_equal(pol.obs[-1][1:10], c.obs[0, 1:10])
        shortened += int(np.sum(c.obs[0, 1:10] < np.clip(c.ranges_m[0] / 100.0, 0, 1) - 1e-6))
    assert shortened > 0  # the edge 40 m east was in the beams


def path_cost(g: ExploreGuide, path: np.ndarray) -> float:
    """What the planner's cost model charges for ``path`` (its own step cost, cell by cell)."""
    p, m = g.params, g.map
    si, sj = path[0]
    costs = (p.soft_cost, p.waived_cost, p.edge_cost, p.unknown_cost)
    inner, hard = g._area_box(p.bounds_margin_m), g._area_box(p.bounds_hard_m)
    total = 0.0
    for (a0, b0), (a, b) in zip(path[:-1], path[1:], strict=True):
        diagonal = bool(a != a0 and b != b0)
        cell = _read(m._st, m._shift, a, b)
        total += _step_cost(*cell, costs, inner, hard, g._behind(si, sj), a, b, diagonal)
    return total


def test_a_destination_in_the_edge_band_is_planned_to_without_flooding_the_window():
    # 15 m inside the north edge (the band is 40 m): the plain octile heuristic ignores the
    # band's cost and A* floods the window (2,878 expansions here); the band-aware one
    # walks straight there (about 105), within a budget the flood exceeds
    goal = (285.0, 0.0)
    g = ExploreGuide([goal], bounds_m=BOUNDS, params=MapParams(max_expansions=1000))
    g.aim(0, -250.0, 0.0)
    assert g.path.shape[0] > 0
    assert tuple(g.path[-1]) == g.map.cell_of(*goal)
    # still admissible: unweighted, the path costs what Dijkstra's costs, round a wall too
    got = {}
    for hw in (1.0, 0.0):
        h = ExploreGuide([goal], bounds_m=BOUNDS, params=MapParams(heuristic_weight=hw))
        wall(h.map, (200.0, -100.0), (200.0, 60.0))
        h.aim(0, -250.0, 0.0)
        got[hw] = path_cost(h, h.path)
    assert got[1.0] == pytest.approx(got[0.0])
