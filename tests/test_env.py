"""The navigation environment: registration, contract, observation, reward, outcomes."""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fdm  # noqa: F401  (registers the env)
from fdm.config import RewardParams, make_config
from fdm.env import (
    OBS_DIM,
    CityNavEnv,
    CityNavVecEnv,
    build_observation,
    heading_command,
    make_missions,
)
from fdm.errors import UsageError
from fdm.world import Building, World

ENV_ID = "fdm:uav_companion/CityNav-v0"


def box(n0: float, e0: float, n1: float, e1: float, h: float = 150.0) -> Building:
    return Building((np.array([[n0, e0], [n1, e0], [n1, e1], [n0, e1]], dtype=float),), h)


def corridor_world() -> World:
    """An open 1 km square with one tall wall across the north at 300..310 m."""
    return World(
        buildings=(box(300.0, -200.0, 310.0, 200.0), box(-400, -400, -390, -300, h=50.0)),
        bounds_m=(-500.0, -500.0, 500.0, 500.0),
        name="corridor",
    )


def ideal(**kw):
    """Noise-free sensors so the estimate equals the truth (hand-checkable cases).

    Collision prevention off (the default preset brakes): these cases fly at cruise speed.
    """
    base = dict(
        collision={"enabled": False},
        gps_sigma_m=0.0,
        gps_velocity_sigma_m_s=0.0,
        compass_sigma_rad=0.0,
        gyro_sigma_rad_s=0.0,
        mission_min_distance_m=100.0,
        mission_max_distance_m=400.0,
    )
    base.update(kw)
    return base


def test_make_in_fresh_interpreter_needs_no_other_import():
    code = (
        "import gymnasium as g; e = g.make('fdm:uav_companion/CityNav-v0', world='IV', "
        "fdm='kinematic'); o, _ = e.reset(seed=1); print(o.shape)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(12,)"


def test_check_env_passes():
    env = gymnasium.make(ENV_ID, world="mixed").unwrapped
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("world", ["I", "II", "III", "IV", "mixed"])
def test_same_seed_same_rollout(world):
    def rollout(seed):
        env = gymnasium.make(ENV_ID, world=world)
        obs, _ = env.reset(seed=seed)
        act_rng = np.random.default_rng(0)
        out = [obs]
        rewards = []
        for _ in range(60):
            obs, r, term, trunc, _ = env.step(act_rng.uniform(-1, 1, 1).astype(np.float32))
            out.append(obs)
            rewards.append(r)
            if term or trunc:
                obs, _ = env.reset()
                out.append(obs)
        return np.array(out), np.array(rewards)

    a, ra = rollout(5)
    b, rb = rollout(5)
    c, _ = rollout(6)
    assert np.array_equal(a, b) and np.array_equal(ra, rb)
    assert not np.array_equal(a[:5], c[:5])


def test_observation_in_unit_box_and_shape():
    env = gymnasium.make(ENV_ID, world="IV")
    obs, _ = env.reset(seed=3)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32
    for _ in range(50):
        obs, *_, info = env.step(np.array([0.3], dtype=np.float32))
        assert np.all(obs >= 0) and np.all(obs <= 1)
        if "outcome" in info:
            break


def test_build_observation_hand_case():
    cfg = make_config(distance_norm_m=1000.0)
    ranges = np.full((1, 9), 50.0)
    # heading north at the origin, goal 300 m east: bearing +90 deg relative
    obs = build_observation(
        np.array([0.0]),
        ranges,
        np.array([0.0]),
        np.array([0.0]),
        np.array([0.0]),
        np.array([300.0]),
        cfg,
    )
    assert obs[0, 0] == pytest.approx(0.5)
    assert np.allclose(obs[0, 1:10], 0.5)
    assert obs[0, 10] == pytest.approx(0.3)
    assert obs[0, 11] == pytest.approx(0.75)
    # heading east, goal behind-left (north-west): relative bearing -135 deg
    obs = build_observation(
        np.array([math.pi / 2]),
        ranges,
        np.array([0.0]),
        np.array([0.0]),
        np.array([100.0]),
        np.array([-100.0]),
        cfg,
    )
    assert obs[0, 11] == pytest.approx((-0.75 * math.pi + math.pi) / (2 * math.pi))


def test_heading_command_wraps_and_clips():
    mt = math.radians(45)
    assert heading_command(0.0, 1.0, mt) == pytest.approx(mt)
    assert heading_command(0.0, 5.0, mt) == pytest.approx(mt)  # clipped
    got = heading_command(math.radians(170), 1.0, mt)
    assert got == pytest.approx(math.radians(-145))
    assert heading_command(0.0, float("nan"), mt) == 0.0


def _straight_env(world: World, start, goal, yaw, **kw):
    from fdm.env import MissionSpec

    m = MissionSpec(0, "geojson", 0, start, goal, yaw)
    return CityNavEnv(world=world, missions=[m], **ideal(**kw))


def test_success_when_flying_straight_to_an_open_goal():
    env = _straight_env(corridor_world(), (0.0, 0.0), (0.0, 200.0), math.pi / 2)
    obs, _ = env.reset(seed=0)
    assert obs[11] == pytest.approx(0.5, abs=1e-3)  # goal dead ahead
    total = 0.0
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
        total += r
        if term or trunc:
            break
    assert term and info["outcome"] == "success"
    # arrival as soon as the goal circle is entered
    reach = 200.0 - env.cfg.goal_radius_m
    assert info["distance_flown_m"] == pytest.approx(reach, abs=env.cfg.step_length_m)
    assert info["steps"] == pytest.approx(reach / env.cfg.step_length_m, abs=1)


def test_crash_into_a_wall_and_penalty_near_it():
    env = _straight_env(corridor_world(), (0.0, 0.0), (450.0, 0.0), 0.0)
    env.reset(seed=0)
    rewards, infos = [], []
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            break
    assert term and info["outcome"] == "crash"
    # the wall starts at 300 m north; we crash in its first metres, never past it
    assert 285.0 <= env.trajectory[-1][0] <= 310.0
    # obstacle penalty grows as the wall approaches: last rewards lower than early ones
    assert np.mean(rewards[-3:]) < np.mean(rewards[:5]) - 1.0
    # the straight-ahead beam reads the wall distance
    first = infos[0]["ranges_m"][4]
    assert first == pytest.approx(300.0 - 5.0, abs=1.0) or first == 100.0


def test_stray_on_step_budget_and_when_leaving_the_map():
    env = _straight_env(corridor_world(), (0.0, 0.0), (0.0, 300.0), -math.pi / 2, max_steps=7)
    env.reset(seed=0)
    for _ in range(7):
        *_, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
    assert trunc and not term and info["outcome"] == "stray" and info["steps"] == 7
    # leaving the area ends the mission for good: terminated (no bootstrap), with r_leave
    env = _straight_env(corridor_world(), (0.0, 0.0), (0.0, 300.0), -math.pi / 2, r_leave=-77.0)
    env.reset(seed=0)
    for _ in range(200):
        _, rew, term, trunc, info = env.step(np.array([0.0], dtype=np.float32))
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "stray"
    assert rew < -70.0
    assert env.trajectory[-1][1] < -500.0


def test_reward_terms_match_the_equations():
    world = corridor_world()
    rw = RewardParams(
        sigma=2.0, alpha=8.0, beta=25.0, r_free=0.1, r_step=-0.6, transition_scale_m=2.5
    )
    env = _straight_env(world, (0.0, 0.0), (0.0, 300.0), math.pi / 2, reward=rw)
    env.reset(seed=0)
    _, r, *_, info = env.step(np.array([0.0], dtype=np.float32))
    # moved 5 m toward the goal; nearest wall: the low building is ignored at 90 m, the
    # tall wall 300 m away is beyond the proximity radius (36 m: penalty < 1e-3 there)
    radius = 100.0 / 25.0 * math.log(8.0 / 1e-3)
    assert env.core.proximity_radius_m == pytest.approx(radius)
    expected = 2.0 * 5.0 / 2.5 - 8.0 * math.exp(-25.0 * radius / 100.0) + 0.1 - 0.6
    assert r == pytest.approx(expected, abs=1e-6)
    # next to a wall the penalty is the equation's: start 10 m south of the tall wall
    env = _straight_env(world, (288.0, 0.0), (288.0, 300.0), math.pi / 2, reward=rw)
    env.reset(seed=0)
    _, r, *_ = env.step(np.array([0.0], dtype=np.float32))
    d_min = 300.0 - 288.0
    expected = 2.0 * 5.0 / 2.5 - 8.0 * math.exp(-25.0 * d_min / 100.0) + 0.1 - 0.6
    assert r == pytest.approx(expected, abs=1e-3)


def test_unknown_options_are_clear_errors():
    with pytest.raises(UsageError, match="unknown environment option"):
        make_config(speed=3)
    with pytest.raises(UsageError, match="speed_m_s"):
        make_config(speed_m_s=-1)
    with pytest.raises(UsageError, match="world must be"):
        CityNavEnv(world="V")
    with pytest.raises(UsageError, match="preset"):
        make_config("fast")


def test_vector_env_autoreset_same_step_and_make_vec():
    env = gymnasium.make_vec(
        ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", world="IV", max_steps=15
    )
    obs, _ = env.reset(seed=2)
    assert obs.shape == (8, OBS_DIM)
    ended = 0
    for _ in range(40):
        obs, r, term, trunc, info = env.step(np.zeros((8, 1), dtype=np.float32))
        done = term | trunc
        if done.any():
            ended += int(done.sum())
            assert set(info["outcome"][done]) <= {"success", "crash", "stray"}
            assert np.all(info["outcome"][~done] == "")
            assert np.all(info["episode_length"][done] >= 1)
            # SAME_STEP: the returned obs is the new episode's first observation
            assert not np.array_equal(obs[done], info["final_obs"][done])
    assert ended >= 8  # every agent ran out its 15-step budget at least once
    env.close()


def test_vector_env_matches_single_env_on_the_same_missions():
    missions = make_missions("III", 4, seed=11, cfg=make_config(world="III"))
    single = CityNavEnv(world="III", missions=missions)
    vec = CityNavVecEnv(4, world="III", missions=missions)
    vec.reset(seed=0)
    single.reset(seed=0)
    # the vec env's agent 0 flies mission 0 like the single env's first episode
    assert np.allclose(single.core.goal[0], vec.core.goal[0])
    assert np.allclose(single.core.backend.state.north_m[0], vec.core.backend.state.north_m[0])


def test_make_missions_reproducible_and_free():
    a = make_missions("IV", 12, seed=5)
    b = make_missions("IV", 12, seed=5)
    c = make_missions("IV", 12, seed=6)
    assert a == b and a != c
    from fdm.cities import free_mask, generate_city

    cfg = make_config()
    for m in make_missions("IV", 40, seed=5, missions_per_world=4):
        d = math.dist(m.departure_ne_m, m.destination_ne_m)
        assert cfg.mission_min_distance_m <= d <= cfg.mission_max_distance_m
        world = generate_city("IV", np.random.default_rng(m.world_seed))
        pts = np.array([m.departure_ne_m, m.destination_ne_m])
        # free at the flight altitude with the clearance, and never in a closed courtyard
        assert free_mask(world, 90.0, pts[:, 0], pts[:, 1], clearance_m=14.9).all()


def test_noisy_estimate_not_truth_in_observation():
    env = CityNavEnv(world="I", gps_sigma_m=5.0)
    env.reset(seed=1)
    for _ in range(5):
        env.step(np.array([0.0], dtype=np.float32))
    est = env.core.sensors.estimate
    truth = env.core.backend.state
    assert abs(float(est.north_m[0]) - float(truth.north_m[0])) > 1e-6


def test_paper_preset_reads_the_paper():
    cfg = make_config("paper")
    assert cfg.speed_m_s * cfg.control_period_s == 2.0
    assert cfg.max_turn_rad == pytest.approx(math.pi)
    assert (cfg.reward.sigma, cfg.reward.alpha, cfg.reward.beta) == (2.0, 8.0, 25.0)
    assert (cfg.reward.r_free, cfg.reward.r_step) == (0.1, -0.6)
    env = CityNavEnv(preset="paper", world="II")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (OBS_DIM,)


def test_kinematic_model_eq8_and_aligned_lag():
    from fdm.vehicle import KinematicFleet, KinematicParams

    ideal_fleet = KinematicFleet(1, KinematicParams(speed_m_s=2.0))
    one = np.ones(1, dtype=bool)
    ideal_fleet.reset(one, np.zeros(1), np.zeros(1), np.zeros(1))
    s = ideal_fleet.step(np.array([math.pi / 2]), 1.0)
    # eq. 8: heading jumps to the command, then one step of v along it
    assert s.yaw_rad[0] == pytest.approx(math.pi / 2)
    assert (s.north_m[0], s.east_m[0]) == pytest.approx((0.0, 2.0), abs=1e-12)
    lag = KinematicFleet(1, KinematicParams(turn_time_constant_s=0.25, max_yaw_rate_rad_s=0.5))
    lag.reset(one, np.zeros(1), np.zeros(1), np.zeros(1))
    s = lag.step(np.array([math.pi / 2]), 1.0)
    assert s.yaw_rad[0] == pytest.approx(0.5, abs=1e-9)  # rate-limited for the whole second
    for _ in range(5):
        s = lag.step(np.array([math.pi / 2]), 1.0)
    assert s.yaw_rad[0] == pytest.approx(math.pi / 2, abs=1e-3)
    # across north: from 170 deg to -170 deg turns 20 deg clockwise, not 340 back
    lag.reset(one, np.zeros(1), np.zeros(1), np.array([math.radians(170)]))
    s = lag.step(np.array([math.radians(-170)]), 1.0)
    assert abs(s.yaw_rad[0]) > math.radians(170)


def test_render_rgb_array_shows_the_flight():
    env = CityNavEnv(world="IV", render_mode="rgb_array")
    env.reset(seed=2)
    for _ in range(3):
        env.step(np.array([0.0], dtype=np.float32))
    img = env.render()
    assert img is not None and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10  # not a blank canvas


def test_weighted_world_mix():
    from fdm.env import make_missions
    from fdm.errors import UsageError

    cfg = make_config("default", world="mix:IV,IV,IV,I")
    kinds = [m.world_kind for m in make_missions("mix:IV,IV,IV,I", 64, 2**31, cfg)]
    assert set(kinds) <= {"I", "IV"} and kinds.count("IV") > kinds.count("I")
    with pytest.raises(UsageError, match="mix:"):
        make_missions("mix:IV,V", 4, 2**31, cfg)


def test_enclosed_departure_curriculum() -> None:
    from fdm.geometry import cast_rays

    env = CityNavVecEnv(32, world="IV", mission_enclosed_fraction=1.0)
    env.reset(seed=4)
    c = env.core
    s = c.backend.state
    beams = np.deg2rad(np.arange(16) * 22.5)
    r = cast_rays(c.pool.index(), c.slot, s.north_m, s.east_m, np.zeros(32), beams, 100.0)
    assert np.all((r < 100.0).sum(axis=1) >= 12)  # every departure is boxed in
    dist = np.hypot(c.goal[:, 0] - s.north_m, c.goal[:, 1] - s.east_m)
    assert np.all((dist >= 300.0 - 1e-9) & (dist <= 1000.0 + 1e-9))
    plain = CityNavVecEnv(32, world="IV")
    plain.reset(seed=4)
    p = plain.core.backend.state
    rp = cast_rays(plain.core.pool.index(), plain.core.slot, p.north_m, p.east_m,
                   np.zeros(32), beams, 100.0)  # fmt: skip
    assert np.mean((rp < 100.0).sum(axis=1) >= 12) < 0.5
    with pytest.raises(UsageError, match="mission_enclosed_fraction"):
        CityNavVecEnv(2, world="IV", mission_enclosed_fraction=1.5)


def test_configurable_range_finder_fan() -> None:
    from fdm.sensors import RANGE_FINDER_OFFSETS_RAD

    assert np.array_equal(make_config().range_finder_offsets_rad, RANGE_FINDER_OFFSETS_RAD)
    cfg = make_config(world="II", range_finder_beams=16, range_finder_fov_deg=360.0)
    deg = np.rad2deg(cfg.range_finder_offsets_rad)
    assert deg[0] == -180.0 and deg[8] == 0.0 and np.allclose(np.diff(deg), 22.5)
    env = CityNavVecEnv(3, config=cfg)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (3, 19) and env.observation_space.shape == (3, 19)
    # the beams in the observation are what the fan reads, the rear ones included
    assert np.allclose(obs[:, 1:17], np.clip(env.core.ranges_m / 100.0, 0, 1), atol=1e-6)
    assert env.core.ahead == 8
    with pytest.raises(UsageError, match="range_finder_fov_deg"):
        make_config(range_finder_fov_deg=400.0)
    with pytest.raises(UsageError, match="range_finder_beams"):
        make_config(range_finder_beams=0)


def test_revisit_memory_rises_on_a_circle_and_not_on_a_straight_line() -> None:
    cfg = make_config(world="I", obs_revisit_radius_m=25.0, gyro_sigma_rad_s=0.0,
                      gps_sigma_m=0.0, gps_velocity_sigma_m_s=0.0, compass_sigma_rad=0.0)
    assert cfg.observation_size == 13
    env = CityNavVecEnv(2, config=cfg)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, 13) and np.all(obs[:, -1] == 0.0)
    seen = []
    for _ in range(25):
        obs, _, term, trunc, _ = env.step(np.array([[1.0], [0.0]], np.float32))
        assert not (term | trunc).any()
        seen.append(obs[:, -1].copy())
    revisit = np.array(seen)
    assert revisit[-1, 0] > 0.3  # the circling lane keeps flying over its own track
    assert np.all(revisit[:, 1] == 0.0)  # the straight lane never does
    with pytest.raises(UsageError, match="obs_revisit_radius_m"):
        make_config(obs_revisit_radius_m=-1.0)


def _rollout(env: CityNavVecEnv, steps: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """Every step's observation, reward, end flags, outcomes, true and estimated pose."""
    env.reset(seed=seed)
    act = np.random.default_rng(seed).uniform(-1.5, 1.5, (steps, env.num_envs, 1))
    act[::7, 0], act[::11, 1] = np.nan, np.inf  # bad actions: steer straight / clipped
    core, out = env.core, []
    for t in range(steps):
        obs, rew, term, trunc, info = env.step(act[t].astype(np.float32))
        outcome = info.get("outcome", np.array([], dtype=object))
        out.append((obs, rew, term, trunc, outcome, *_state_arrays(core)))
    return out


def _state_arrays(core) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """Copies of every array of the core's state: vehicle, sensors, filter, estimate, tallies."""
    su = core.sensors
    holders = [core.backend.state, su.filter, su.estimate, su.gps, su.gyro, su]
    arrays = [v for h in holders for v in vars(h).values() if isinstance(v, np.ndarray)]
    arrays += [core.steps, core.dist_prev, core.flown_m, core.min_clearance_m, core.ep_return,
               core.ranges_m, core.goal, core.slot]  # fmt: skip
    assert len(arrays) > 30
    return [a.copy() for a in arrays]


@pytest.mark.parametrize(
    "options",
    [
        {},  # the default preset: lagged turn, noisy GPS/compass/gyro, Kalman filter
        {"preset": "paper"},  # eq. 8 without lag, ideal sensors
        {"gps_dropout_rate_per_s": 0.05, "range_noise_sigma_m": 0.5, "r_crash": -50.0},
    ],
)
def test_fused_step_flies_exactly_the_reference_step(options):
    """The one-call kinematic step (fdm.navstep) and the composed numpy step agree bit for bit."""
    runs = []
    for fused in (True, False):
        env = CityNavVecEnv(6, world="mixed", max_steps=60, **options)
        assert env.core.fused_ok()
        env.core.fused = fused
        runs.append(_rollout(env, 150, seed=4))
        env.close()
    ended = 0
    for t, (a, b) in enumerate(zip(*runs, strict=True)):
        # the reward and the return it sums take numpy's SIMD exp in the reference path and
        # libm's in the kernel: equal on some CPUs, a last-bit apart on others (AVX-512
        # numpy); it never feeds back into the flight, which must agree bit for bit
        rewards = (1, len(a) - 4)  # the step's reward, the core's ep_return
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            nan = x.dtype.kind == "f"
            if k in rewards:
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f"step {t}")
                continue
            assert np.array_equal(x, y, equal_nan=nan), f"step {t} differs in item {k}"
        ended += int((a[2] | a[3]).sum())
    assert ended >= 6  # resets in between were compared too


def test_fused_step_not_used_where_it_does_not_apply():
    assert CityNavVecEnv(2, world="I").core.fused_ok()
    assert not CityNavVecEnv(2, world="I", progress_metric="geodesic").core.fused_ok()
    assert not CityNavVecEnv(2, world="I", obs_revisit_radius_m=25.0).core.fused_ok()
    env = CityNavVecEnv(2, world="I")
    env.core.sensors.gps.force_dropout(5.0, 10.0)
    assert not env.core.fused_ok()


def test_single_env_city_per_episode_or_from_a_pool():
    fresh = CityNavEnv(world="II")
    fresh.reset(seed=0)
    seen = [fresh.world]
    for _ in range(3):
        fresh.reset()
        seen.append(fresh.world)
    assert len({id(w) for w in seen}) == 4  # a new city every episode
    pooled = CityNavEnv(world="II", pool_cities=True, world_pool_size=2, world_refresh_resets=4)
    pooled.reset(seed=0)
    worlds = [pooled.world]
    for _ in range(11):
        pooled.reset()
        worlds.append(pooled.world)
    distinct = len({id(w) for w in worlds})
    assert 2 < distinct < 12  # cities are reused, and new ones keep entering the pool
    again = CityNavEnv(world="II", pool_cities=True, world_pool_size=2, world_refresh_resets=4)
    obs, _ = again.reset(seed=0)
    first, _ = CityNavEnv(world="II", pool_cities=True, world_pool_size=2,
                          world_refresh_resets=4).reset(seed=0)  # fmt: skip
    assert np.array_equal(obs, first)


def test_explore_prior_starts_from_the_city_as_the_map_prior_hook_does():
    """``obs_goal: explore_prior`` (eval --guidance map) = explore from the exact prior."""
    from fdm.mapping import OnboardMap
    from fdm.world_pool import MissionSpec

    spec = MissionSpec(0, "geojson", 0, (0.0, 0.0), (450.0, 0.0), 0.0)

    def fly(obs_goal: str, hook: bool) -> tuple[np.ndarray, np.ndarray]:
        env = CityNavEnv(world=corridor_world(), missions=[spec], obs_goal=obs_goal)
        if hook:

            def exact(world: World) -> OnboardMap:
                m = OnboardMap()
                m.add_prior(world, env.cfg.altitude_m)
                return m

            env.core.map_prior = exact
        obs = [env.reset(seed=2)[0]]
        path = env.core.explorers[0].path_m()  # planned at reset
        for _ in range(15):
            obs.append(env.step(np.zeros(1, dtype=np.float32))[0])
        assert env.core.explorers[0].map.scans == 16
        return np.array(obs), path

    prior, prior_path = fly("explore_prior", False)
    hooked, hooked_path = fly("explore", True)
    assert np.array_equal(prior, hooked) and np.array_equal(prior_path, hooked_path)
    # the wall across the straight line (east -200..200) is known from the start: the first
    # plan goes round its end; from an empty map it runs straight at it
    _, empty_path = fly("explore", False)
    assert np.max(np.abs(prior_path[:, 1])) > 190.0
    assert np.max(np.abs(empty_path[:, 1])) < 20.0


def test_adapters_live_apart_from_the_core_and_use_only_its_public_face():
    import inspect

    import fdm.env
    import fdm.gym_env
    import fdm.world_pool

    # the old import path still gives the same objects
    assert fdm.env.CityNavEnv is fdm.gym_env.CityNavEnv
    assert fdm.env.CityNavVecEnv is fdm.gym_env.CityNavVecEnv
    assert fdm.env.make_missions is fdm.world_pool.make_missions
    assert fdm.env.MissionSpec is fdm.world_pool.MissionSpec
    src = inspect.getsource(fdm.gym_env)
    assert "core._" not in src and "c._" not in src  # no private state of NavCore
    assert "class NavCore" not in src and "class WorldPool" not in src
