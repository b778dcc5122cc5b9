import math

import numpy as np
import pytest

from fdm.config import make_config
from fdm.env import build_observation
from fdm.errors import UsageError
from fdm.observation import ObservationContract
from mission.companion import Companion, CoreLimits, Telemetry
from mission.fallback import ReactivePolicy
from mission.geo import geodetic_to_local, local_to_geodetic, resolve_route
from mission.schema import mission_from_dict

CFG = make_config("default")
CONTRACT = ObservationContract.from_env_config(CFG)
FREE = np.full(9, 100.0)


def mission(**kw):
    d = {
        "name": "core",
        "world": {"type": "I", "seed": 1},
        "departure": {"north_m": 0.0, "east_m": 0.0},
        "destinations": [{"north_m": 100.0, "east_m": 0.0}, {"north_m": 100.0, "east_m": 100.0}],
    }
    d.update(kw)
    return mission_from_dict(d, "test.yaml")


class Recorder:
    def __init__(self, action=0.0):
        self.action = action
        self.resets = 0
        self.obs = []

    def reset(self):
        self.resets += 1

    def act(self, obs):
        self.obs.append(np.array(obs))
        if isinstance(self.action, Exception):
            raise self.action
        return self.action


def core(policy=None, m=None, **kw):
    m = m or mission()
    route = resolve_route(m, 47.0, 8.0)
    return Companion(m, route, policy or Recorder(), CONTRACT, **kw)


def tel(t=0.0, n=0.0, e=0.0, yaw=0.0, ranges=FREE, **kw):
    return Telemetry(
        time_s=t, north_m=n, east_m=e, altitude_m=90.0, yaw_rad=yaw, ranges_m=ranges, **kw
    )


def test_observation_is_the_env_one_and_setpoint_follows_heading_command():
    pol = Recorder(action=0.5)
    c = core(pol)
    c.start(0.0)
    ranges = np.linspace(10, 90, 9)
    d = c.step(tel(n=10.0, e=5.0, yaw=0.3, ranges=ranges))
    assert d.verdict == "fly"
    want = build_observation(
        np.array([0.3]),
        ranges[None],
        np.array([10.0]),
        np.array([5.0]),
        np.array([100.0]),
        np.array([0.0]),
        CFG,
    )[0]
    np.testing.assert_array_equal(pol.obs[0], want)
    yaw_cmd = 0.3 + 0.5 * CFG.max_turn_rad
    assert d.yaw_cmd_rad == pytest.approx(yaw_cmd)
    # nose-first, as trained: the velocity follows the current heading while it turns
    assert d.velocity_north_m_s == pytest.approx(5.0 * math.cos(0.3))
    assert d.velocity_east_m_s == pytest.approx(5.0 * math.sin(0.3))
    assert c.cruise_velocity(1.0, yaw_cmd) == pytest.approx((5 * math.cos(1.0), 5 * math.sin(1.0)))
    c.nose_first = False
    assert c.cruise_velocity(1.0, yaw_cmd) == pytest.approx(
        (5 * math.cos(yaw_cmd), 5 * math.sin(yaw_cmd))
    )
    assert d.distance_to_goal_m == pytest.approx(math.hypot(90, 5))
    assert d.nearest_obstacle_m == 10.0


def test_legs_reset_policy_and_finish_with_on_arrival():
    pol = Recorder()
    c = core(pol, mission(on_arrival="rtl"))
    c.start(0.0)
    assert pol.resets == 1
    d = c.step(tel(t=1, n=95.0))  # within 15 m of goal 1
    assert d.verdict == "leg" and d.leg == 1 and pol.resets == 2
    assert d.distance_to_goal_m == pytest.approx(math.hypot(5, 100))
    d = c.step(tel(t=2, n=100.0, e=90.0))
    assert d.verdict == "done" and d.outcome == "success" and d.safe_action == "rtl"
    with pytest.raises(RuntimeError):
        c.step(tel(t=3))


def test_missing_ranges_keep_last_value():
    c = core()
    c.start(0.0)
    r = FREE.copy()
    r[2] = 20.0
    c.step(tel(ranges=r))
    r2 = np.full(9, np.nan)
    d = c.step(tel(t=1, ranges=r2))
    assert d.verdict == "fly" and d.nearest_obstacle_m == 20.0


@pytest.mark.parametrize(
    ("kw", "outcome", "safe", "text"),
    [
        ({"crashed": True}, "crash", "none", "crash"),
        ({"connected": False}, "aborted", "none", "link lost"),
        ({"position_age_s": 30.0}, "aborted", "none", "link lost"),
        ({"flight_mode": "HOLD"}, "aborted", "none", "flight mode changed to HOLD"),
        ({"armed": False}, "crash", "none", "no longer flying"),
    ],
)
def test_faults(kw, outcome, safe, text):
    c = core()
    c.start(0.0)
    d = c.step(tel(**kw))
    assert d.verdict == "fault" and d.outcome == outcome and d.safe_action == safe
    assert text in d.message


def test_altitude_hold_rate():
    c = core()
    assert c.altitude_rate(95.0) == pytest.approx(1.5)  # 0.5 1/s * 5 m, clipped
    assert c.altitude_rate(80.0) == pytest.approx(-1.5)  # clipped climb
    assert c.altitude_rate(90.0) == 0.0


def test_stale_telemetry_holds_then_recovers():
    c = core(limits=CoreLimits(stale_s=1.0, link_lost_s=5.0))
    c.start(0.0)
    d = c.step(tel(yaw=1.0, ranges_age_s=2.0))
    assert d.verdict == "hold" and d.velocity_north_m_s == 0 and d.velocity_east_m_s == 0
    assert d.yaw_cmd_rad == pytest.approx(1.0)
    assert c.step(tel(t=1)).verdict == "fly"


def test_time_limit_is_stray_with_configured_action():
    m = mission(time_limit_s=50.0, on_fault={"stray": "land"})
    c = core(m=m)
    c.start(10.0)
    assert c.step(tel(t=59.0)).verdict == "fly"
    d = c.step(tel(t=61.0))
    assert d.outcome == "stray" and d.safe_action == "land"


def test_leaving_map_is_stray():
    c = core(bounds_m=(-50.0, -50.0, 500.0, 500.0))
    c.start(0.0)
    assert c.step(tel(n=-40)).verdict == "fly"
    d = c.step(tel(t=1, n=-60))
    assert d.outcome == "stray" and "left the map" in d.message


@pytest.mark.parametrize("bad", [RuntimeError("boom"), float("nan")])
def test_policy_failure_is_a_defined_fault(bad):
    c = core(Recorder(action=bad), mission(on_fault={"policy_failure": "land"}))
    c.start(0.0)
    d = c.step(tel())
    assert d.verdict == "fault" and d.outcome == "aborted" and d.safe_action == "land"
    assert "policy failure" in d.message


def test_geodesy_roundtrip_and_route():
    lat, lon = local_to_geodetic(700.0, -300.0, 47.3769, 8.5417)
    n, e = geodetic_to_local(lat, lon, 47.3769, 8.5417)
    assert n == pytest.approx(700.0, abs=1e-3) and e == pytest.approx(-300.0, abs=1e-3)
    m = mission_from_dict(
        {
            "name": "g",
            "departure": {"lat_deg": lat, "lon_deg": lon},
            "destinations": [{"north_m": 10.0, "east_m": 20.0}],
        },
        "x",
    )
    r = resolve_route(m, 47.3769, 8.5417)
    assert r.goals_m[0] == pytest.approx((710.0, -280.0), abs=1e-3)
    assert r.length_m == pytest.approx(math.hypot(10, 20), abs=1e-3)


def test_reactive_policy_seeks_goal_and_avoids_wall():
    p = ReactivePolicy(max_turn_rad=CFG.max_turn_rad)
    goal_left = build_observation(
        np.array([0.0]),
        FREE[None],
        np.zeros(1),
        np.zeros(1),
        np.array([0.0]),
        np.array([-100.0]),
        CFG,
    )[0]
    assert p.act(goal_left) == pytest.approx(-1.0)  # goal 90 deg left: full left turn
    ahead = build_observation(
        np.array([0.0]),
        FREE[None],
        np.zeros(1),
        np.zeros(1),
        np.array([100.0]),
        np.array([0.0]),
        CFG,
    )[0]
    assert p.act(ahead) == pytest.approx(0.0, abs=1e-6)
    wall = FREE.copy()
    wall[3:6] = 8.0  # wall straight ahead, goal straight ahead
    obs = build_observation(
        np.array([0.0]),
        wall[None],
        np.zeros(1),
        np.zeros(1),
        np.array([100.0]),
        np.array([0.0]),
        CFG,
    )[0]
    assert abs(p.act(obs)) > 0.5


def test_decision_clock_on_coarse_messages():
    from mission.companion import DecisionClock

    clk = DecisionClock(1.0)
    ts = [round(0.4 * k, 6) for k in range(40)]  # 0.4 s spacing (50 Hz wall at 20x)
    fired = [t for t in ts if clk.due(t)]
    gaps = np.diff(fired)
    assert fired[0] == 0.0
    assert abs(np.mean(gaps) - 1.0) < 0.05  # one decision per period on average
    assert gaps.min() >= 0.8 - 1e-9 and gaps.max() <= 1.2 + 1e-9
    fine = DecisionClock(1.0)
    fired = [t for t in np.arange(0, 10, 0.02) if fine.due(float(t))]
    assert np.allclose(np.diff(fired), 1.0, atol=0.021)
    # a telemetry gap restarts the grid instead of firing a burst
    gap = DecisionClock(1.0)
    assert gap.due(0.0) and not gap.due(0.5) and gap.due(1.0)
    assert gap.due(10.0) and not gap.due(10.4) and gap.due(11.0)


def test_mode_change_after_a_telemetry_gap_is_reported_as_link_loss():
    c = core(limits=CoreLimits(stale_s=1.0, link_lost_s=50.0))
    c.start(0.0)
    assert c.step(tel(t=1.0)).verdict == "fly"
    assert c.step(tel(t=1.0, position_age_s=5.0)).verdict == "hold"
    d = c.step(tel(t=8.0, flight_mode="RETURN_TO_LAUNCH"))
    assert d.verdict == "fault" and d.safe_action == "none"
    assert d.message.startswith("link lost") and "RETURN_TO_LAUNCH" in d.message


def test_gap_between_decisions_is_link_loss_even_if_no_decision_saw_it_stale():
    # the link was out between two decisions (no telemetry, so no stale step ran): the
    # first snapshot after it already shows the vehicle's failsafe mode
    c = core(limits=CoreLimits(stale_s=2.0, link_lost_s=50.0))
    c.start(0.0)
    assert c.step(tel(t=1.0)).verdict == "fly"
    assert c.step(tel(t=2.0)).verdict == "fly"
    d = c.step(tel(t=30.0, flight_mode="RETURN_TO_LAUNCH"))
    assert d.verdict == "fault" and d.message.startswith("link lost"), d.message
    # without a gap the same mode change is a mode taken away, not link loss
    c = core(limits=CoreLimits(stale_s=2.0, link_lost_s=50.0))
    c.start(0.0)
    assert c.step(tel(t=1.0)).verdict == "fly"
    d = c.step(tel(t=2.0, flight_mode="RETURN_TO_LAUNCH"))
    assert d.verdict == "fault" and d.message.startswith("flight mode changed"), d.message


def test_mode_change_just_after_a_gap_is_still_link_loss():
    # the first fresh position after the gap still shows OFFBOARD (the heartbeat with the
    # failsafe's mode comes a moment later)
    c = core(limits=CoreLimits(stale_s=2.0, link_lost_s=50.0))
    c.start(0.0)
    assert c.step(tel(t=1.0)).verdict == "fly"
    # nothing arrives after t=1: stale at t=4, fresh positions again from t=9
    assert c.step(tel(t=4.0, position_age_s=3.0, mode_age_s=3.5)).verdict == "hold"
    assert c.step(tel(t=9.0, mode_age_s=8.5)).verdict == "fly"  # the mode is from before
    d = c.step(tel(t=10.0, flight_mode="RETURN_TO_LAUNCH"))
    assert d.verdict == "fault" and d.message.startswith("link lost"), d.message
    # once a heartbeat from after the gap said OFFBOARD, a mode change is a mode taken away
    c = core(limits=CoreLimits(stale_s=2.0, link_lost_s=50.0))
    c.start(0.0)
    c.step(tel(t=1.0))
    c.step(tel(t=4.0, position_age_s=3.0, mode_age_s=3.5))
    assert c.step(tel(t=9.0, mode_age_s=0.5)).verdict == "fly"
    d = c.step(tel(t=10.0, flight_mode="RETURN_TO_LAUNCH"))
    assert d.message.startswith("flight mode changed"), d.message


def test_the_failsafe_mode_is_recognised_however_late_its_heartbeat_comes():
    # heartbeats at 1 Hz of wall time: at --speedup 20 the failsafe's mode arrives up to
    # 20-40 s of vehicle time after the positions resume; no time window decides, the
    # age of the heartbeat does
    c = core(limits=CoreLimits(stale_s=2.0, link_lost_s=50.0))
    c.start(0.0)
    c.step(tel(t=1.0))
    c.step(tel(t=4.0, position_age_s=3.0, mode_age_s=3.5))
    for t in range(9, 120):  # positions flow; the mode still comes from before the gap
        assert c.step(tel(t=float(t), mode_age_s=float(t) - 0.5)).verdict == "fly"
    d = c.step(tel(t=120.0, flight_mode="RETURN_TO_LAUNCH", mode_age_s=0.1))
    assert d.verdict == "fault" and d.message.startswith("link lost"), d.message
    assert "RETURN_TO_LAUNCH" in d.message


def _export(path, obs_dim, contract=None, meta=None):
    from policy.checkpoint import export_policy
    from policy.networks import Actor
    from policy.numpy_actor import NetConfig

    cfg = NetConfig(obs_dim=obs_dim, fc1=8, fc2=8, rnn=8)
    export_policy(path, Actor(cfg).state_dict(), cfg, meta, contract=contract)
    return str(path)


def test_a_policy_for_another_sensor_fan_is_refused(tmp_path):
    from fdm.errors import UsageError
    from mission.policies import load_runner

    fan = ObservationContract.from_env_config(
        make_config("default", range_finder_beams=16, range_finder_fov_deg=360.0)
    )
    path = _export(tmp_path / "p19.npz", 19, fan)
    with pytest.raises(UsageError, match="19 observation values from 16 range finders"):
        load_runner(path, mission())
    runner, contract = load_runner("fast-rdpg-city", mission())
    assert runner.obs_dim == 12 and contract.size == 12


def test_a_policy_without_a_contract_is_refused_not_defaulted(tmp_path):
    from fdm.errors import UsageError
    from mission.policies import load_runner

    path = _export(tmp_path / "bare.npz", 12)
    with pytest.raises(UsageError, match="carries no observation contract"):
        load_runner(path, mission())
    broken = _export(tmp_path / "broken.npz", 12, meta={"env": {"preset": "nonsense"}})
    with pytest.raises(UsageError, match="stored env config cannot be rebuilt"):
        load_runner(broken, mission())


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"cruise": {"altitude_m": 90.0, "speed_m_s": 3.0}}, "cruise.speed_m_s is 3 m/s"),
        ({"control_period_s": 0.5}, "control_period_s is 0.5 s"),
    ],
)
def test_a_mission_that_disagrees_with_the_policy_is_refused(change, field):
    from fdm.errors import UsageError
    from mission.policies import load_runner

    with pytest.raises(UsageError, match=field) as err:
        load_runner("fast-rdpg-city", mission(**change))
    assert "\n" not in str(err.value) and "was trained with" in str(err.value)


def test_a_carrot_trained_actor_needs_the_map_and_the_paper_actor_may_follow_it():
    from mission.policies import load_runner

    with pytest.raises(UsageError, match="guidance is direct but policy") as err:
        load_runner("fast-rdpg-city-explore", mission())
    assert "\n" not in str(err.value) and "choose policy: fast-rdpg-city" in str(err.value)
    for guidance in ("explore", "map"):
        _, contract = load_runner("fast-rdpg-city-explore", mission(guidance=guidance))
        assert contract.obs_goal == "explore" and contract.size == 12
        _, contract = load_runner("fast-rdpg-city", mission(guidance=guidance))
        assert contract.obs_goal == "destination"


def test_fallback_policies_fly_the_mission_speed_and_period():
    from mission.policies import load_runner

    runner, contract = load_runner("reactive", mission(control_period_s=0.5))
    assert contract.control_period_s == 0.5 and contract.speed_m_s == 5.0
    assert runner.max_turn_rad == contract.max_turn_rad == CFG.max_turn_rad
    assert contract == ObservationContract.from_env_config(make_config(control_period_s=0.5))


class FixedGuide:
    """A Guide that records its scans and always aims at one point."""

    def __init__(self, aim_ne):
        self.scans, self.calls, self.aim_ne = [], [], aim_ne

    def observe(self, n, e, yaw, ranges, offsets, range_max):
        self.scans.append((n, e, yaw, np.array(ranges), np.array(offsets), range_max))
        return 0

    def aim(self, leg, n, e):
        self.calls.append((leg, n, e))
        return self.aim_ne

    def seen_ranges(self, n, e, yaw, ranges, offsets, range_max):
        return ranges


def test_guidance_moves_only_the_goal_input_and_gets_every_scan():
    guide = FixedGuide((10.0, 60.0))  # a carrot east of the vehicle
    pol = Recorder()
    c = core(pol, guide=guide)
    c.start(0.0)
    d = c.step(tel(n=10.0, e=0.0, yaw=0.0))
    assert d.verdict == "fly" and guide.calls == [(0, 10.0, 0.0)]
    n, e, yaw, ranges, offsets, rmax = guide.scans[0]
    assert (n, e, yaw, rmax) == (10.0, 0.0, 0.0, CFG.range_max_m)
    np.testing.assert_array_equal(ranges, FREE)
    np.testing.assert_allclose(offsets, CFG.range_finder_offsets_rad)
    want = build_observation(
        np.array([0.0]), FREE[None], np.array([10.0]), np.array([0.0]),
        np.array([10.0]), np.array([60.0]), CFG,
    )[0]  # fmt: skip
    np.testing.assert_array_equal(pol.obs[0], want)  # bearing +90 deg, 60 m: the carrot
    assert d.distance_to_goal_m == pytest.approx(90.0)  # progress is still to the destination
    # arrival is judged at the destination, not at the carrot
    assert c.step(tel(t=1.0, n=10.0, e=60.0)).verdict == "fly"
    d = c.step(tel(t=2.0, n=100.0, e=0.0))
    assert d.verdict == "leg" and guide.calls[-1][0] == 1


def test_silent_range_finders_end_the_mission_with_the_sensor_loss_action():
    c = core(Recorder(), guide=FixedGuide((10.0, 60.0)))
    c.start(0.0)
    assert c.step(tel(n=0.0, e=0.0)).verdict == "fly"
    for t in range(1, 6):  # positions every second, the beams silent since t = 0.5
        assert c.step(tel(t=t, n=5.0 * t, ranges_age_s=t - 0.5)).verdict in ("fly", "hold")
    d = c.step(tel(t=6.0, n=30.0, e=0.0, ranges_age_s=5.5))
    assert d.verdict == "fault" and d.safe_action == "hold"
    assert "range finders silent for 5.5 s" in d.message
    # after a link gap the positions come back before the beams: not a sensor loss
    c = core(Recorder(), guide=FixedGuide((10.0, 60.0)))
    c.start(0.0)
    c.step(tel(n=0.0, e=0.0))
    assert c.step(tel(t=3.0, position_age_s=3.0, ranges_age_s=5.5)).verdict == "hold"
    d = c.step(tel(t=8.0, n=5.0, ranges_age_s=6.0))
    assert d.verdict != "fault", d.message


def test_fly_builds_the_guides_only_when_asked(tmp_path):
    from mission.fly import load_world_for, make_guide

    m = mission(guidance="map")
    world = load_world_for(m.world)
    route = resolve_route(m, world.origin_lat_deg, world.origin_lon_deg)
    assert make_guide(mission(), world, route) is None
    guide = make_guide(m, world, route)  # the world as a prior the sensors correct
    assert guide.map.num_tiles > 0
    n, e = guide.aim(0, 0.0, 0.0)
    assert math.hypot(n - 100.0, e) < math.hypot(100.0, 0.0)  # ahead on the way to leg 0
    explore = make_guide(mission(guidance="explore"), world, route)
    assert explore.map.num_tiles == 0  # nothing known before the flight
    guide.map.save(tmp_path / "m.npz")
    again = make_guide(mission(guidance="explore"), world, route, str(tmp_path / "m.npz"))
    assert again.map.num_tiles == guide.map.num_tiles
    (tmp_path / "bad.npz").write_text("junk")
    with pytest.raises(UsageError, match="bad.npz"):
        make_guide(mission(guidance="explore"), world, route, str(tmp_path / "bad.npz"))


def test_collision_prevention_limits_every_setpoint_it_sends():
    wall = FREE.copy()
    wall[3:6] = 8.0  # a wall 8 m ahead: too close to keep 4 m at 5 m/s
    c = core(Recorder())
    c.start(0.0)
    d = c.step(tel(ranges=wall))
    assert d.verdict == "fly"
    from fdm.collision import stopping_speed_m_s

    want = float(stopping_speed_m_s(8.0 - 4.0, 0.4, 3.0))  # the mission's CP_* defaults
    assert want < 4.0
    assert math.hypot(d.velocity_north_m_s, d.velocity_east_m_s) == pytest.approx(want)
    assert c.limited_decisions == c.decisions == 1
    # between decisions the driver passes the newest readings: free again, full speed
    vn, ve = c.cruise_velocity(0.0, 0.0, FREE)
    assert math.hypot(vn, ve) == pytest.approx(5.0)
    # switched off in the mission: the setpoint is the cruise speed whatever the beams see
    off = core(Recorder(), m=mission(collision={"enabled": False}))
    off.start(0.0)
    d = off.step(tel(ranges=wall))
    assert math.hypot(d.velocity_north_m_s, d.velocity_east_m_s) == pytest.approx(5.0)
    assert off.limited_decisions == 0
