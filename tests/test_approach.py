"""The hover onto the destination before landing flies where the range finders look.

``fly`` of missions/kreis5_low.yaml with ``fast-rdpg-city`` (2026-12-25) reached the
destination's radius facing 80 deg with the destination at ~208 deg: the approach, flown at
a fixed yaw, went backwards, where the vehicle's collision prevention (``CP_GO_NO_DATA`` 0)
allows no motion, and it timed out ("timed out approaching the destination before landing").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdm.collision import CollisionParams, limit_velocity
from fdm.geometry import wrap_pi
from mission.companion import BEAM_ANGLES_RAD
from mission.driver import APPROACH_TURN_RAD, approach_velocity, approach_yaw

CP = CollisionParams(distance_m=4.0, range_max_m=100.0)  # no motion where no beam looks
FREE = np.full((1, len(BEAM_ANGLES_RAD)), 100.0)


def _speed_let_through(goal: tuple[float, float], yaw_rad: float) -> float:
    v = np.array([approach_velocity(0.0, 0.0, goal, 2.0)])
    out = limit_velocity(FREE, np.array(BEAM_ANGLES_RAD), yaw_rad, v, CP)
    return float(np.hypot(*out.velocity_ne_m_s[0]))


@pytest.mark.parametrize("bearing_deg", [0.0, 45.0, 80.0, 140.0, 180.0, 208.0, -100.0])
def test_the_approach_faces_a_destination_off_its_nose_and_the_limiter_lets_it_fly(
    bearing_deg: float,
) -> None:
    yaw0, b = math.radians(80.0), math.radians(bearing_deg)
    goal = (9.0 * math.cos(b), 9.0 * math.sin(b))
    yaw = approach_yaw(0.0, 0.0, goal, yaw0)
    if abs(float(wrap_pi(b - yaw0))) <= APPROACH_TURN_RAD:
        assert yaw == yaw0  # near the nose: no turn
    else:
        assert float(wrap_pi(yaw - b)) == pytest.approx(0.0, abs=1e-12)
    assert _speed_let_through(goal, yaw) > 1.9  # 2 m/s asked, the way ahead is free


def test_a_fixed_yaw_approach_backwards_is_held_by_the_limiter() -> None:
    goal = (9.0 * math.cos(math.radians(208.0)), 9.0 * math.sin(math.radians(208.0)))
    assert _speed_let_through(goal, math.radians(80.0)) == 0.0  # what timed out


def test_at_the_destination_the_yaw_is_kept() -> None:
    assert approach_yaw(5.0, 5.0, (5.0, 5.0), 1.25) == 1.25
