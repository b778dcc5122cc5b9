"""Which vehicle STATUSTEXTs mean a crash (issue 15: only the crash, not a warning).

The texts come from the endpoint itself (a collision, a flight termination), so the
companion's and the benches' matcher cannot drift from what the vehicle really sends.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from mission.driver import CRASH_STATUSTEXTS, is_crash_statustext
from tests.test_autopilot_protocol import Harness, of_type, take_off


def _texts(replies) -> list[str]:
    return [m.text for m in of_type(replies, "STATUSTEXT")]


def test_the_vehicle_s_crash_texts_are_crashes():
    h = Harness()
    take_off(h, 5.0)
    h.collide = True
    texts = _texts(h.run(0.1))
    assert h.ep.crashed
    crash = [t for t in texts if is_crash_statustext(t)]
    assert crash == ["collision with a building: vehicle crashed"]
    h = Harness()
    take_off(h, 5.0)
    texts = _texts(h.command(mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 1) + h.run(0.1))
    assert h.ep.crashed and any(is_crash_statustext(t) for t in texts)
    assert {t for t in texts if is_crash_statustext(t)} <= CRASH_STATUSTEXTS


def test_collision_prevention_and_other_warnings_are_not_crashes():
    for text in (
        "collision prevention engaged",
        "Collision prevention: obstacle ahead",
        "Obstacle ahead: slowing, CP_DIST 4 m",
        "Failsafe: offboard setpoints lost, RTL",
        "crash detection armed",
        "",
    ):
        assert not is_crash_statustext(text), text
