"""The onboard map (fdm.mapping): evidence from synthetic beams, planning, replanning, priors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.errors import UsageError
from fdm.mapping import ExploreGuide, MapParams, OnboardMap
from fdm.world import World
from tests.test_env import box

OFFSETS = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
RMAX = 100.0


def scan(m: OnboardMap, n: float, e: float, yaw: float, ranges) -> int:
    return m.update(n, e, yaw, np.asarray(ranges, dtype=float), OFFSETS, RMAX)


def test_hit_marks_the_end_cell_and_the_beam_before_it_free():
    m = OnboardMap()
    r = np.full(9, RMAX)
    r[4] = 42.0  # straight ahead (north): a return at 42 m
    assert scan(m, 0.0, 0.0, 0.0, r) == 1
    assert m.occupied(42.0, 0.0)
    assert m.logodds(20.0, 0.0) < 0  # carved free
    assert not m.occupied(20.0, 0.0)
    assert m.logodds(60.0, 0.0) == 0.0  # beyond the return: unknown
    # no return: free to the maximum range, nothing occupied
    assert m.logodds(0.0, 95.0) < 0  # the +90 deg beam (east)
    assert m.logodds(0.0, 105.0) == 0.0


def test_bad_readings_are_no_data():
    m = OnboardMap()
    r = np.array([np.nan, -1.0, np.inf, 250.0, np.nan, np.nan, np.nan, np.nan, np.nan])
    assert scan(m, 0.0, 0.0, 0.0, r) == 0
    assert m.logodds(0.0, -50.0) == 0.0  # the -90 deg beam said nothing
    assert m.num_tiles == 0
    # a non-finite pose is ignored as well
    assert m.update(math.nan, 0.0, 0.0, np.full(9, 10.0), OFFSETS, RMAX) == 0


def test_noisy_repeated_returns_win_over_grazing_misses():
    rng = np.random.default_rng(0)
    m = OnboardMap()
    for _ in range(30):  # a wall at 42 m north, seen through a noisy estimate
        n, e = rng.normal(0.0, 1.5, 2)
        yaw = rng.normal(0.0, math.radians(2.0))
        r = np.full(9, RMAX)
        r[3:6] = (42.0 - n) / np.cos(OFFSETS[3:6])
        scan(m, n, e, yaw, r)
    assert m.occupied(42.0, 0.0)
    assert not m.occupied(20.0, 0.0)


def test_neighbouring_returns_on_one_wall_are_joined_not_across_a_passage():
    m = OnboardMap()
    # two beams 22.5 deg apart hitting at 30 m: 11.7 m apart (< join_m) -> one wall
    r = np.full(9, RMAX)
    r[4] = r[5] = 30.0
    scan(m, 0.0, 0.0, 0.0, r)
    mid = 0.5 * (
        np.array([30.0, 0.0]) + 30.0 * np.array([math.cos(OFFSETS[5]), math.sin(OFFSETS[5])])
    )
    assert m.occupied(*mid)
    # at 80 m they are 31 m apart: a possible passage stays open
    m2 = OnboardMap()
    r = np.full(9, RMAX)
    r[4] = r[5] = 80.0
    scan(m2, 0.0, 0.0, 0.0, r)
    mid = 0.5 * (
        np.array([80.0, 0.0]) + 80.0 * np.array([math.cos(OFFSETS[5]), math.sin(OFFSETS[5])])
    )
    assert not m2.occupied(*mid)


def wall(m: OnboardMap, n: float, e0: float, e1: float) -> None:
    c = m.params.cell_m
    js = np.arange(math.floor(e0 / c), math.floor(e1 / c) + 1)
    cells = np.stack([np.full(js.size, math.floor(n / c)), js], axis=1)
    m.add_evidence(cells, np.full(js.size, 3.0))


def test_plan_goes_around_a_mapped_wall_and_straight_through_unknown_space():
    g = ExploreGuide([(300.0, 0.0)])
    first = g.aim(0, 0.0, 0.0)
    assert first[1] == pytest.approx(0.0, abs=5.0)  # unknown = free: straight north
    assert first[0] == pytest.approx(80.0, abs=5.0)
    wall(g.map, 150.0, -100.0, 60.0)
    aim = g.aim(0, 0.0, 0.0)  # replans: the path is blocked now
    assert g.replans == 2
    path = g.path_m()
    assert np.all(path[:, 1] > 55.0) or np.all(path[:, 1] < -95.0) or path[:, 1].max() > 60.0
    assert not any(g.map.blocked(n, e) for n, e in path[1:-1])
    assert aim[1] > 5.0  # the carrot leads east, around the wall's open end


def test_replans_when_a_wall_appears_across_the_path_from_scans():
    g = ExploreGuide([(400.0, 0.0)])
    g.aim(0, 0.0, 0.0)
    assert g.replans == 1
    r = np.full(9, RMAX)
    r[3:6] = 60.0 / np.cos(OFFSETS[3:6])  # a wall 60 m ahead across the path
    for _ in range(3):
        g.observe(0.0, 0.0, 0.0, r, OFFSETS, RMAX)
    g.aim(0, 0.0, 0.0)
    assert g.replans == 2
    assert not any(g.map.blocked(n, e) for n, e in g.path_m()[1:-1])


def test_prior_missing_and_extra_buildings_are_corrected_by_what_is_seen():
    prior_world = World(buildings=(box(60.0, -20.0, 80.0, 20.0),), bounds_m=(-300, -300, 300, 300))
    m = OnboardMap()
    assert m.add_prior(prior_world, 90.0) > 0
    assert m.occupied(70.0, 0.0)
    # the prior's building is not there: beams straight through it clear it
    r = np.full(9, RMAX)
    for _ in range(6):
        scan(m, 0.0, 0.0, 0.0, r)
    assert not m.occupied(70.0, 0.0)
    # a building the prior lacks: mapped from returns
    r = np.full(9, RMAX)
    r[0] = 30.0  # west, where the scans above had seen free space
    scan(m, 0.0, 0.0, 0.0, r)
    scan(m, 0.0, 0.0, 0.0, r)
    assert m.occupied(0.0, -30.0)


def test_memory_grows_with_what_was_seen_not_with_the_city():
    m = OnboardMap()
    r = np.full(9, RMAX)
    scan(m, 0.0, 0.0, 0.0, r)
    one = m.memory_bytes
    for k in range(200):  # a 10 km straight flight east
        scan(m, 0.0, 50.0 * k, math.pi / 2, r)
    assert m.num_tiles < 250  # a strip of tiles along the track, not (10 km)^2
    assert m.memory_bytes < 40 * 1024 * 1024
    assert m.memory_bytes > one


def test_save_and_load_round_trip_and_bad_files(tmp_path):
    m = OnboardMap()
    r = np.full(9, 40.0)
    scan(m, 10.0, -20.0, 0.3, r)
    p = tmp_path / "map.npz"
    m.save(p)
    back = OnboardMap.load(p)
    a, b = m.tiles(), back.tiles()
    order_a, order_b = np.lexsort(a[0].T), np.lexsort(b[0].T)
    assert np.array_equal(a[0][order_a], b[0][order_b])
    assert np.allclose(a[1][order_a], b[1][order_b])
    assert back.blocked(10.0 + 40.0, -20.0 + 40.0 * math.tan(0.3)) == m.blocked(
        10.0 + 40.0, -20.0 + 40.0 * math.tan(0.3)
    )
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a map")
    with pytest.raises(UsageError, match="bad.npz"):
        OnboardMap.load(bad)
    with pytest.raises(UsageError, match="no such file"):
        OnboardMap.load(tmp_path / "missing.npz")
    with pytest.raises(UsageError, match="does not match"):
        OnboardMap.load(p, MapParams(cell_m=2.5))


def test_env_map_equals_a_map_fed_the_same_beams():
    from fdm.env import CityNavEnv, MissionSpec
    from tests.test_env import corridor_world

    mission = MissionSpec(0, "geojson", 0, (0.0, 0.0), (450.0, 0.0), 0.0)
    env = CityNavEnv(world=corridor_world(), missions=[mission], obs_goal="explore")
    env.reset(seed=3)
    core = env.core
    mine = OnboardMap()
    est = core.sensors.estimate

    def feed() -> None:
        mine.update(float(est.north_m[0]), float(est.east_m[0]), float(est.yaw_rad[0]),
                    core.ranges_m[0], core.offsets_rad, core.cfg.range_max_m)  # fmt: skip

    feed()
    for _ in range(50):
        env.step(np.zeros(1, dtype=np.float32))
        feed()
    theirs = core.explorers[0].map
    assert theirs.scans == mine.scans == 51
    a, b = theirs.tiles(), mine.tiles()
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    states, n0, _ = theirs.window((280.0, -300.0, 320.0, 300.0))
    rows = n0 + 5.0 * np.nonzero(states == 1)[0]
    assert rows.size and np.all((rows >= 290.0) & (rows < 315.0))  # the wall, and only it


def test_explore_escapes_a_u_trap_in_the_env():
    from bench.bench_traps import fly_trap
    from fdm.traps import u_trap
    from mission.schema import DEFAULT_POLICIES
    from policy.checkpoint import load_policy

    runner, trap = load_policy(DEFAULT_POLICIES["explore"]), u_trap(200.0)  # what missions fly
    for collision in (False, True):  # and with collision prevention, as the product flies
        out = fly_trap(runner, trap, "explore", seed=0, collision=collision)
        assert out["outcome"] == "success", (collision, out["outcome"])
        assert out["replans"] >= 2  # the base wall was discovered and planned around


def lockstep(env, comp, steps):  # type: ignore[no-untyped-def]
    """Feed the companion core ``comp`` each scan of a one-lane ``env``, at its estimate.

    Yields the decision's index after each companion step (the env stands still at 0 and
    steps with a zero action before every later one); each decision must be to fly.
    """
    from mission.companion import Telemetry

    c, est = env.core, env.core.sensors.estimate
    for k in range(steps):
        if k:
            env.step(np.zeros(1, dtype=np.float32))
        tel = Telemetry(
            time_s=float(k), north_m=float(est.north_m[0]), east_m=float(est.east_m[0]),
            altitude_m=90.0, yaw_rad=float(est.yaw_rad[0]), ranges_m=c.ranges_m[0].copy(),
        )  # fmt: skip
        assert comp.step(tel).verdict == "fly"
        yield k


def test_companion_builds_the_same_map_as_the_env_from_the_same_beams():
    from fdm.env import CityNavEnv, MissionSpec
    from tests.test_companion_core import Recorder, core, mission
    from tests.test_env import corridor_world

    spec = MissionSpec(0, "geojson", 0, (0.0, 0.0), (450.0, 0.0), 0.0)
    env = CityNavEnv(world=corridor_world(), missions=[spec], obs_goal="explore")
    env.reset(seed=5)
    guide = ExploreGuide([(5000.0, 0.0)])
    comp = core(Recorder(), m=mission(destinations=[{"north_m": 5000.0, "east_m": 0.0}]),
                guide=guide)  # fmt: skip
    comp.start(0.0)
    for _ in lockstep(env, comp, 56):  # the scan at reset and after each of 55 steps
        pass
    theirs = env.core.explorers[0].map
    assert guide.map.scans == theirs.scans == 56
    a, b = theirs.tiles(), guide.map.tiles()
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    states, _, _ = guide.map.window((-500.0, -500.0, 500.0, 500.0))
    assert (states == 1).sum() > 10  # the wall ahead was seen
