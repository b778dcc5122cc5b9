"""PX4 flight modes as MAVLink custom modes.

PX4 packs its mode into ``HEARTBEAT.custom_mode`` as ``main << 16 | sub << 24`` with
``base_mode`` carrying ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``. Only the modes this simulated
vehicle flies are listed; ``DO_SET_MODE`` / ``SET_MODE`` into any other mode is refused.
"""

from __future__ import annotations

import enum

#: PX4 main modes (px4_custom_mode.h).
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_OFFBOARD = 6
#: PX4 AUTO sub modes.
SUB_TAKEOFF = 2
SUB_LOITER = 3
SUB_MISSION = 4
SUB_RTL = 5
SUB_LAND = 6

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128


class FlightMode(enum.Enum):
    """The flight modes of the simulated vehicle; values are PX4 (main, sub) pairs."""

    HOLD = (MAIN_AUTO, SUB_LOITER)
    TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
    MISSION = (MAIN_AUTO, SUB_MISSION)
    RTL = (MAIN_AUTO, SUB_RTL)
    LAND = (MAIN_AUTO, SUB_LAND)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    POSCTL = (MAIN_POSCTL, 0)

    @property
    def custom_mode(self) -> int:
        """The 32-bit ``HEARTBEAT.custom_mode`` value PX4 sends for this mode."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def label(self) -> str:
        """Human-readable name (as QGroundControl shows it)."""
        return _LABELS[self]


_LABELS = {
    FlightMode.HOLD: "Hold",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.MISSION: "Mission",
    FlightMode.RTL: "Return",
    FlightMode.LAND: "Land",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.POSCTL: "Position",
}


def mode_from_main_sub(main: int, sub: int) -> FlightMode | None:
    """The mode for a PX4 (main, sub) pair, or None when this vehicle does not fly it.

    Offboard ignores ``sub``; AUTO needs one of the listed sub modes.
    """
    if main == MAIN_OFFBOARD:
        return FlightMode.OFFBOARD
    for mode in FlightMode:
        if mode.value == (main, sub):
            return mode
    return None


def mode_from_custom(custom_mode: int) -> FlightMode | None:
    """Decode a ``HEARTBEAT.custom_mode`` / ``SET_MODE.custom_mode`` value."""
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    return mode_from_main_sub(main, sub)


def base_mode(armed: bool) -> int:
    """``HEARTBEAT.base_mode``: custom mode enabled, plus SAFETY_ARMED when armed."""
    return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
