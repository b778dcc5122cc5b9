"""The explore guide near the area's edge and the eval's flight recorder (issue 13's strays)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from fdm.mapping import ExploreGuide, MapParams
from policy.cli_eval import _FlightRecorder
from tests.test_mapping_guide import wall


# --------------------------------------------------------------------------- recorder
class _Core:
    """What the recorder reads of the env's core: states, mission ids, goals, guides."""

    def __init__(self, n: int) -> None:
        self.backend = SimpleNamespace(
            state=SimpleNamespace(north_m=np.zeros(n), east_m=np.zeros(n))
        )
        self.mission_id = np.arange(n)
        self.goal = np.zeros((n, 2))
        self.ended_explorers = [None] * n

    def world_of(self, i: int) -> str:
        return "w"


def _info(mission_ids: list[int], outcomes: list[str], lengths: list[int]) -> dict[str, Any]:
    n = len(mission_ids)
    return {
        "mission_id": np.array(mission_ids),
        "outcome": np.array(outcomes),
        "episode_length": np.array(lengths),
        "min_clearance_m": np.full(n, 5.0),
    }


def test_only_a_missions_first_flight_counts():
    # lane 0 flies mission 0 again after ending it (as run_missions lets the lanes do once
    # every mission is out): the repeat's stray must not replace the first flight's success
    env = SimpleNamespace(num_envs=2, core=_Core(2))
    rec = _FlightRecorder(env, episodes=2, trajectories=2, failures=2, max_steps=400)
    rec.begin()
    env.core.mission_id[:] = [0, 1]  # lane 0's next mission: 0 again
    rec.on_step(np.array([True, False]), _info([0, 1], ["success", "none"], [10, 10]))
    rec.on_step(np.array([True, False]), _info([0, 1], ["stray", "none"], [3, 11]))
    rec.on_step(np.array([False, True]), _info([0, 1], ["none", "stray"], [4, 12]))
    assert rec.strays == {1: "left_map"}  # not mission 0's repeat
    kept = {f["mission_id"]: f["outcome"] for f in rec.kept_flights(2, 2)}
    assert kept == {0: "success", 1: "stray"}


def corridor_guide(**kw: Any) -> ExploreGuide:
    """A vehicle heading west in an east-west street (walls 15 m either side) whose east end
    (190 m) is 10 m nearer than its west end (200 m); the goal lies north of the street."""
    g = ExploreGuide([(60.0, -2.5)], params=MapParams(unknown_cost=0.0, **kw))
    wall(g.map, (15.0, -200.0), (15.0, 190.0))
    wall(g.map, (-15.0, -200.0), (-15.0, 190.0))
    nothing = np.full(9, 100.0)  # a scan seeing nothing: only its heading (west) matters
    g.observe(2.5, 2.5, -0.5 * np.pi, nothing, np.deg2rad(np.arange(-90.0, 90.1, 22.5)), 100.0)
    return g


def test_a_replan_turns_the_vehicle_round_only_where_that_is_clearly_shorter():
    veh = (2.5, 2.5)
    old = corridor_guide(behind_m=0.0)
    old.aim(0, *veh)
    assert old.path_m()[5, 1] > veh[1]  # behind it: the 10 m shorter way, east
    g = corridor_guide(behind_m=20.0, behind_cost=3.0)
    g.aim(0, *veh)
    assert g.path_m()[5, 1] < veh[1]  # on: ahead, west
    far = corridor_guide(behind_m=20.0, behind_cost=3.0)
    wall(far.map, (-15.0, -120.0), (15.0, -120.0))  # the west way closed: round after all
    far.aim(0, *veh)
    assert far.path_m()[5, 1] > veh[1]


def hover_bearings(**kw: Any) -> tuple[ExploreGuide, list[float]]:
    """Bearings (deg) of 32 aims of a guide hovering in front of a wall (as the limiter
    holds a vehicle), the scan's nearest return 22.5 deg left, its freest beam 45 deg right."""
    p = MapParams(stuck_decisions=10, stuck_m=3.0, unstick_decisions=8, **kw)
    g = ExploreGuide([(300.0, 0.0)], params=p)
    ranges = np.full(9, 20.0)
    ranges[3:6] = [4.0, 4.5, 4.5]  # a wall ahead (beams -22.5, 0, 22.5 deg)
    ranges[6] = 100.0  # free at 45 deg to the right
    out = []
    for k in range(32):
        g.observe(0.0, 0.0, 0.0, ranges, np.deg2rad(np.arange(-90.0, 90.1, 22.5)), 100.0)
        aim = g.aim(0, 0.0, 0.01 * (k % 2))
        out.append(float(np.degrees(np.arctan2(aim[1], aim[0]))))
    return g, out


def test_stuck_again_in_one_place_the_vehicle_backs_away_from_the_nearest_wall():
    old, before = hover_bearings(unstick_away=False)
    g, after = hover_bearings(unstick_away=True)
    assert old.unsticks == g.unsticks == 2
    assert before[10:18] == pytest.approx([45.0] * 8, abs=0.5)  # first: the freest beam
    assert after[10:18] == pytest.approx([45.0] * 8, abs=0.5)
    second = [k for k in range(18, 32) if abs(before[k] - 45.0) < 0.5]
    assert len(second) == 8  # the old guide turns to the same beam again
    assert [after[k] for k in second] == pytest.approx([157.5] * 8, abs=0.5)  # away from -22.5


def test_a_seen_way_beats_a_slightly_shorter_unseen_one():
    # a wall across the way: round its south end (unseen) is 40 m shorter than round its
    # north end, along cells the vehicle has seen free (dead-end slots are unseen ways)
    def guide(unknown_cost: float) -> ExploreGuide:
        g = ExploreGuide([(0.0, 200.0)], params=MapParams(unknown_cost=unknown_cost))
        wall(g.map, (-60.0, 100.0), (80.0, 100.0))
        ii, jj = np.meshgrid(np.arange(-1, 26), np.arange(-2, 43), indexing="ij")
        seen = np.stack([ii.ravel(), jj.ravel()], axis=1)  # north -5..130, east -10..215
        seen = seen[~((seen[:, 1] >= 19) & (seen[:, 1] <= 21) & (seen[:, 0] <= 17))]
        g.map.add_evidence(seen, np.full(seen.shape[0], -1.0))
        g.aim(0, 0.0, 0.0)
        return g

    assert guide(0.0).path_m()[:, 0].min() < -60.0  # unknown = free: the shorter, south
    assert guide(0.5).path_m()[:, 0].max() > 80.0  # unknown costs more: the seen, north


def test_an_integer_given_for_a_float_map_constant_becomes_a_float():
    # YAML's `unknown_cost: 0` is an int: passed on, numba would compile the planner again
    # for the new argument types inside a flight (seconds for one decision)
    p = MapParams(unknown_cost=0, behind_m=20, tile_cells=16)
    assert type(p.unknown_cost) is float and type(p.behind_m) is float
    assert type(p.tile_cells) is int
    assert p.floats().dtype == np.float64
