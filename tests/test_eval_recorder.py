"""The evaluation's flight recorder keeps each mission's first flight, as the records do."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from policy.cli_eval import _FlightRecorder


def _info(outcome: str, mission_id: int, length: int) -> dict:
    return {
        "mission_id": np.array([mission_id]),
        "outcome": np.array([outcome]),
        "episode_length": np.array([length]),
        "min_clearance_m": np.array([5.0]),
    }


def test_a_mission_flown_again_after_the_list_wraps_keeps_its_first_outcome() -> None:
    rec = _FlightRecorder(SimpleNamespace(num_envs=1), episodes=3, trajectories=0, failures=0,
                          max_steps=400)  # fmt: skip
    rec.classify(0, _info("success", 1, 120))  # mission 1's record: a success
    rec.classify(0, _info("stray", 1, 30))  # the same mission flown again later: not counted
    assert rec.strays == {}
    rec.classify(0, _info("stray", 2, 30))  # a first flight that strays off the map
    assert rec.strays == {2: "left_map"}
    rec.classify(0, _info("stray", 7, 30))  # not one of the evaluated missions
    assert rec.strays == {2: "left_map"}
