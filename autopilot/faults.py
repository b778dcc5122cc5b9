"""Failure injection as PX4 SITL does it: MAV_CMD_INJECT_FAILURE (420) and SYS_FAILURE_EN.

The command's ``param1`` is a MAVLink ``FAILURE_UNIT``, ``param2`` a ``FAILURE_TYPE``,
``param3`` the instance (0 = all). As in PX4, the MAVLink receiver answers DENIED while
``SYS_FAILURE_EN`` is 0; otherwise the simulator's failure-injection module answers
ACCEPTED for the combinations it implements and UNSUPPORTED for the others. Implemented
here (with PX4 SITL's semantics, ``simulation/failure_injection``):

========================  ===========================================================
unit                      types
========================  ===========================================================
GPS (4)                   ok; off (no fixes: GPS_RAW_INT reports no fix, the estimate
                          dead-reckons); stuck (the last fix, again and again); wrong
                          (+1 deg latitude and longitude, velocity +5 N / -8 E m/s)
distance sensor (7)       ok; off (no DISTANCE_SENSOR / OBSTACLE_DISTANCE, the collision
                          limiter sees no data); stuck (the last ranges); wrong (0.5 m)
mag (2), gyro (0)         ok; off (no samples to the estimator); stuck (the last sample)
motor (101)               ok; off (a quadrotor that loses a motor falls: in the air the
                          vehicle crashes; on the ground arming is refused)
========================  ===========================================================

"ok" clears every failure of the unit. :class:`FaultInjector` only holds the state; the
simulation (:mod:`autopilot.sitl`) applies the sensor failures, the endpoint the motor's.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

GYRO = mavlink.FAILURE_UNIT_SENSOR_GYRO
MAG = mavlink.FAILURE_UNIT_SENSOR_MAG
GPS = mavlink.FAILURE_UNIT_SENSOR_GPS
DISTANCE_SENSOR = mavlink.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR
MOTOR = mavlink.FAILURE_UNIT_SYSTEM_MOTOR

OK = mavlink.FAILURE_TYPE_OK
OFF = mavlink.FAILURE_TYPE_OFF
STUCK = mavlink.FAILURE_TYPE_STUCK
WRONG = mavlink.FAILURE_TYPE_WRONG

#: The failure types each unit implements (everything else: UNSUPPORTED).
SUPPORTED: dict[int, frozenset[int]] = {
    GPS: frozenset({OK, OFF, STUCK, WRONG}),
    DISTANCE_SENSOR: frozenset({OK, OFF, STUCK, WRONG}),
    MAG: frozenset({OK, OFF, STUCK}),
    GYRO: frozenset({OK, OFF, STUCK}),
    MOTOR: frozenset({OK, OFF}),
}
#: How many instances of each unit the vehicle has (command instance 1..N, 0 = all).
INSTANCES = {GPS: 1, DISTANCE_SENSOR: 1, MAG: 1, GYRO: 1, MOTOR: 4}

UNIT_NAMES = {GYRO: "gyro", MAG: "mag", GPS: "gps", DISTANCE_SENSOR: "distance_sensor",
              MOTOR: "motor"}  # fmt: skip
TYPE_NAMES = {OK: "ok", OFF: "off", STUCK: "stuck", WRONG: "wrong"}

#: PX4's "wrong" GPS: these offsets on every fix.
GPS_WRONG_OFFSET_DEG = 1.0
GPS_WRONG_VELOCITY_NE_M_S = (5.0, -8.0)
#: PX4's "wrong" distance sensor reads this range (m) on every beam.
RANGE_WRONG_M = 0.5


class FaultInjector:
    """The failures in force, by unit (absent = working)."""

    def __init__(self) -> None:
        self.active: dict[int, int] = {}

    def failure(self, unit: int) -> int:
        """The failure type in force for ``unit`` (``OK`` when none)."""
        return self.active.get(unit, OK)

    def inject(self, unit_raw: float, type_raw: float, instance_raw: float) -> tuple[str, str]:
        """Apply a command's params; ("accepted" | "unsupported" | "denied", reason)."""
        if not all(math.isfinite(v) for v in (unit_raw, type_raw, instance_raw)):
            return "denied", "INJECT_FAILURE: unit, type and instance must be finite"
        unit, ftype = int(unit_raw + 0.5), int(type_raw + 0.5)  # PX4 rounds them
        instance = int(instance_raw + 0.5)
        types = SUPPORTED.get(unit)
        if types is None or ftype not in types:
            return "unsupported", f"INJECT_FAILURE: unit {unit} type {ftype} not simulated"
        if not 0 <= instance <= INSTANCES[unit]:
            return "denied", f"INJECT_FAILURE: {UNIT_NAMES[unit]} has no instance {instance}"
        if ftype == OK:
            self.active.pop(unit, None)
        else:
            self.active[unit] = ftype
        return "accepted", f"Failure injected: {UNIT_NAMES[unit]} {TYPE_NAMES[ftype]}"

    def clear(self) -> None:
        """Every unit back to working."""
        self.active.clear()
