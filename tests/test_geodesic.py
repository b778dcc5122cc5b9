"""Geodesic distance fields (fdm.geodesic) and the geodesic progress reward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.config import make_config
from fdm.env import CityNavEnv, MissionSpec
from fdm.errors import UsageError
from fdm.geodesic import OccupancyGrid, _dijkstra
from fdm.geometry import PackedIndex
from fdm.world import Building, World
from tests.test_env import box, ideal  # the env tests' building and noise-free sensors


def courtyard_world() -> World:
    """A 100 m square courtyard with 10 m walls, open to the south by a 30 m gap."""
    walls = (
        box(50.0, -60.0, 60.0, 60.0),  # north wall
        box(-60.0, -60.0, 60.0, -50.0),  # west wall
        box(-60.0, 50.0, 60.0, 60.0),  # east wall
        box(-60.0, -60.0, -50.0, -15.0),  # south wall, west part
        box(-60.0, 15.0, -50.0, 60.0),  # south wall, east part
    )
    return World(buildings=walls, bounds_m=(-300.0, -300.0, 300.0, 300.0), name="courtyard")


def grid_of(world: World, altitude_m: float = 90.0) -> OccupancyGrid:
    pack = PackedIndex.build([(world.obstacle_segments(altitude_m), world.bounds_m)])
    return OccupancyGrid.build(pack, world.bounds_m)


def test_dijkstra_open_grid_is_octile_distance():
    blocked = np.zeros((11, 21), dtype=bool)
    d = _dijkstra(blocked, 0, 0, 5.0)
    assert d[0, 20] == pytest.approx(100.0)  # straight
    assert d[10, 10] == pytest.approx(10 * 5.0 * math.sqrt(2.0))  # diagonal
    assert d[10, 20] == pytest.approx(10 * 5.0 * math.sqrt(2.0) + 10 * 5.0)


def test_dijkstra_goes_around_a_wall_and_never_cuts_corners():
    blocked = np.zeros((9, 9), dtype=bool)
    blocked[4, :8] = True  # a wall with the gap at column 8
    d = _dijkstra(blocked, 0, 0, 1.0)
    # (8, 0) lies behind the wall: along row 0..3 to column 7, through the gap, back
    assert d[8, 0] > 8.0 + 7.0
    assert np.isinf(d[4, 0])  # blocked cells are never reached
    # two blocked cells touching at a corner seal the diagonal between them
    b2 = np.zeros((3, 3), dtype=bool)
    b2[0, 1] = b2[1, 0] = True
    assert np.isinf(_dijkstra(b2, 0, 0, 1.0)[1, 1])


def test_occupancy_grid_blocks_walls_and_closed_courtyards():
    closed = World(
        buildings=(
            Building(
                (
                    np.array([[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]]),
                    np.array([[-40.0, -40.0], [-40.0, 40.0], [40.0, 40.0], [40.0, -40.0]]),
                ),
                120.0,
            ),
        ),
        bounds_m=(-200.0, -200.0, 200.0, 200.0),
    )
    g = grid_of(closed)
    i, j = g.cell_of(np.array([-45.0, 0.0, 150.0]), np.array([0.0, 0.0, 150.0]))
    assert g.blocked[i[0], j[0]]  # inside the wall
    assert not g.blocked[i[1], j[1]]  # the courtyard itself is free ...
    assert not g.blocked[i[2], j[2]]
    f = g.distance_field(150.0, 150.0)
    assert np.isinf(g.lookup(f, np.array([0.0]), np.array([0.0]))[0])  # ... but unreachable
    # a low building is no obstacle at 90 m
    assert not grid_of(closed, altitude_m=130.0).blocked.any()


def test_geodesic_distance_out_of_a_courtyard_goes_through_its_gap():
    g = grid_of(courtyard_world())
    f = g.distance_field(150.0, 0.0)  # goal north of the courtyard's closed wall
    inside = g.lookup(f, np.array([0.0]), np.array([0.0]))[0]
    # out through the south gap (>= 60 m), round a corner (>= 2 x 60 m), north to the goal
    assert inside > 150.0 + 2 * 60.0
    assert inside < 150.0 + 2 * 60.0 + 2 * 150.0
    # moving south, towards the gap, brings the goal nearer along the path
    south = g.lookup(f, np.array([-30.0]), np.array([0.0]))[0]
    assert south < inside
    outside = g.lookup(f, np.array([100.0]), np.array([0.0]))[0]
    assert outside == pytest.approx(50.0, abs=5.0)


def _courtyard_env(metric: str) -> CityNavEnv:
    m = MissionSpec(0, "geojson", 0, (0.0, 0.0), (150.0, 0.0), math.pi)  # facing the gap
    kw = ideal(progress_metric=metric, r_free=0.0, r_step=0.0, alpha=0.0)
    return CityNavEnv(world=courtyard_world(), missions=[m], **kw)


def test_geodesic_progress_rewards_leaving_a_courtyard_by_its_gap():
    rewards = {}
    for metric in ("euclidean", "geodesic"):
        env = _courtyard_env(metric)
        env.reset(seed=0)
        total = 0.0
        for _ in range(8):  # 40 m south, towards the gap and away from the goal
            _, r, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
            assert not (term or trunc), info
            total += r
        rewards[metric] = total
    cfg = make_config()
    per_m = cfg.reward.sigma / cfg.reward.transition_scale_m
    assert rewards["euclidean"] == pytest.approx(-40.0 * per_m, rel=0.05)
    assert rewards["geodesic"] == pytest.approx(40.0 * per_m, rel=0.15)


def test_unknown_progress_metric_is_a_usage_error():
    with pytest.raises(UsageError, match="progress_metric"):
        make_config(progress_metric="manhattan")


def test_privileged_entries_point_along_the_shortest_path():
    from fdm.env import CityNavVecEnv

    m = MissionSpec(0, "geojson", 0, (0.0, 0.0), (150.0, 0.0), math.pi)  # facing the gap
    env = CityNavVecEnv(1, world=courtyard_world(), missions=[m], privileged_obs=True)
    obs, info = env.reset(seed=0)
    geo, sin_rel, cos_rel = info["privileged"][0]
    assert obs.shape == (1, 12)  # the actor's observation is unchanged
    assert geo * env.cfg.distance_norm_m > 150.0 + 2 * 60.0  # around the courtyard
    assert cos_rel > 0.9 and abs(sin_rel) < 0.45  # the way out is straight ahead (south)
    _, _, _, _, info = env.step(np.zeros((1, 1), np.float32))
    assert info["privileged"][0, 0] < geo  # flying towards the gap shortens the path
    plain = CityNavVecEnv(1, world=courtyard_world(), missions=[m])
    assert "privileged" not in plain.reset(seed=0)[1]


def test_route_guide_aims_along_the_path_out_of_a_courtyard():
    from fdm.geodesic import RouteGuide

    g = RouteGuide(courtyard_world(), 90.0, [(150.0, 0.0), (0.0, 200.0)], carrot_m=40.0)
    n, e = g.aim(0, 0.0, 0.0)  # inside; the destination lies beyond the closed north wall
    assert n < -20.0 and abs(e) < 15.0  # the carrot is south, towards the gap
    assert math.hypot(n, e) <= 40.0 + 15.0  # walked in steps of up to 15 m
    assert g.aim(0, 140.0, 10.0) == (150.0, 0.0)  # near the destination: the destination
    n2, e2 = g.aim(1, 150.0, 0.0)  # the second leg has its own field
    assert math.hypot(n2 - 150.0, e2) == pytest.approx(40.0, abs=10.0)


def test_carrot_observation_points_along_the_path():
    from fdm.env import CityNavVecEnv

    m = MissionSpec(0, "geojson", 0, (0.0, 0.0), (150.0, 0.0), math.pi)  # facing the gap
    bearing = {}
    for goal in ("destination", "carrot"):
        env = CityNavVecEnv(1, world=courtyard_world(), missions=[m], obs_goal=goal)
        obs, _ = env.reset(seed=0)
        bearing[goal] = float(obs[0, 11])  # (relative bearing + pi) / 2 pi
    assert min(bearing["destination"], 1 - bearing["destination"]) < 0.05  # behind
    assert abs(bearing["carrot"] - 0.5) < 0.1  # ahead, towards the gap
    with pytest.raises(UsageError, match="obs_goal"):
        make_config(obs_goal="moon")


def test_carrot_in_sight_aims_at_the_goal_or_the_farthest_visible_path_point():
    from fdm.geodesic import GUIDE_BLOCK_M, _segment_clear, carrot_point

    world = courtyard_world()
    pack = PackedIndex.build([(world.obstacle_segments(90.0), world.bounds_m)])
    grid = OccupancyGrid.build(pack, world.bounds_m, block_m=GUIDE_BLOCK_M)
    args = (grid.blocked, grid.north0_m, grid.east0_m, grid.cell_m)
    assert _segment_clear(*args, -200.0, -200.0, -200.0, 200.0, 7.5)  # open ground
    assert not _segment_clear(*args, 0.0, 0.0, 150.0, 0.0, 7.5)  # through the north wall
    assert not _segment_clear(*args, 0.0, 0.0, 0.0, 400.0, 7.5)  # off the map
    # out in the open with the goal in sight: the goal itself, however far
    far_goal = (-200.0, 250.0)
    field = grid.distance_field(*far_goal)
    assert carrot_point(grid, field, -200.0, -250.0, far_goal, 80.0, 300.0) == far_goal
    plain = carrot_point(grid, field, -200.0, -250.0, far_goal, 80.0, 0.0)
    assert math.hypot(plain[0] + 200.0, plain[1] + 250.0) == pytest.approx(80.0, abs=15.0)
    # inside the courtyard, goal beyond the north wall: the path leaves by the south gap,
    # and the farthest point in sight lies past the 80 m carrot, still in the gap's line
    goal = (150.0, 0.0)
    field = grid.distance_field(*goal)
    near = carrot_point(grid, field, 0.0, 0.0, goal, 40.0, 0.0)
    seen = carrot_point(grid, field, 0.0, 0.0, goal, 40.0, 300.0)
    assert near[0] < -20.0 and seen[0] < near[0]  # farther south, towards and past the gap
    assert _segment_clear(*args, 0.0, 0.0, seen[0], seen[1], 7.5)
