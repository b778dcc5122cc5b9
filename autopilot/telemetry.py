"""Telemetry streams: which messages the vehicle broadcasts, how often, and their encoders.

:class:`StreamScheduler` keeps one interval per message id, changeable by
``SET_MESSAGE_INTERVAL``. A stream is sent at the faster of its interval in simulated time
(PX4 in lockstep SITL runs its mavlink module on the simulation clock, so a sped-up
simulation streams proportionally more per wall second and a companion sees the same
telemetry per simulated second) and its interval in wall time (so in slow motion nothing
drops below its wall rate); the heartbeat (``WALL_CLOCK_STREAMS``) keeps to the wall clock
alone. No stream is sent more often than once per ``WALL_FLOOR_S`` of wall time (a
bandwidth cap at high speed-ups). The encoders here turn range-finder readings into
``DISTANCE_SENSOR`` / ``OBSTACLE_DISTANCE`` messages; the rest of the telemetry is built
in :mod:`autopilot.protocol`, which knows mode and home.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

# Message ids of every stream this vehicle can send.
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
DISTANCE_SENSOR = mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
OBSTACLE_DISTANCE = mavlink.MAVLINK_MSG_ID_OBSTACLE_DISTANCE

#: Default rate of each stream in Hz (0 = only on request). ATTITUDE and the two position
#: messages follow ``SIM_POS_RATE``, DISTANCE_SENSOR ``SIM_RNG_RATE`` (all nine per period).
DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 2.0,
    GPS_RAW_INT: 5.0,
    ATTITUDE: 50.0,
    LOCAL_POSITION_NED: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    MISSION_CURRENT: 1.0,
    GPS_GLOBAL_ORIGIN: 0.0,
    DISTANCE_SENSOR: 20.0,
    BATTERY_STATUS: 1.0,
    AUTOPILOT_VERSION: 0.0,
    HOME_POSITION: 0.5,
    EXTENDED_SYS_STATE: 5.0,
    OBSTACLE_DISTANCE: 10.0,
}

#: Fastest stream the vehicle agrees to (interval floor), seconds.
MIN_INTERVAL_S = 0.005

#: Streams that keep to the wall clock only: the heartbeat protects the link (peers time it
#: out in wall seconds; MAVSDK's mission-changed event was seen to stop firing when it ran
#: at the simulation's rate).
WALL_CLOCK_STREAMS = frozenset({HEARTBEAT})

#: Fastest any stream is sent on the wall clock, whatever the speed-up, seconds.
WALL_FLOOR_S = 0.005


class StreamScheduler:
    """Per-message intervals and next due times (seconds; see the module doc for the clocks).

    ``interval_s[msg_id]`` is ``math.inf`` for a stream that is off. ``due(wall_s, sim_s)``
    returns the ids to send now and schedules the next send one interval later on each
    clock (without bursts after a stall: a stream late by more than one interval restarts
    from now). Without ``sim_s`` only the wall clock counts.
    """

    def __init__(self, rates_hz: dict[int, float] | None = None) -> None:
        self._defaults = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self.interval_s: dict[int, float] = {}
        self._next_s: dict[int, float] = {}
        self._next_sim_s: dict[int, float] = {}
        self._last_wall_s: dict[int, float] = {}
        for msg_id, hz in self._defaults.items():
            self.interval_s[msg_id] = 1.0 / hz if hz > 0 else math.inf

    def supports(self, msg_id: int) -> bool:
        """True when ``msg_id`` is one of the streams."""
        return msg_id in self.interval_s

    def default_interval_s(self, msg_id: int) -> float:
        """The default interval of a stream (inf when off by default)."""
        hz = self._defaults[msg_id]
        return 1.0 / hz if hz > 0 else math.inf

    def set_interval_us(self, msg_id: int, interval_us: float) -> bool:
        """Apply SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else microseconds.

        Returns False (nothing changed) for an unknown id or an invalid interval.
        """
        if msg_id not in self.interval_s or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.interval_s[msg_id] = math.inf
        elif interval_us == 0:
            self.interval_s[msg_id] = self.default_interval_s(msg_id)
        elif interval_us > 0:
            self.interval_s[msg_id] = max(interval_us * 1e-6, MIN_INTERVAL_S)
        else:
            return False
        self._restart(msg_id)
        return True

    def _restart(self, msg_id: int) -> None:
        self._next_s.pop(msg_id, None)
        self._next_sim_s.pop(msg_id, None)

    def set_rate_hz(self, msg_ids: Iterable[int], rate_hz: float) -> None:
        """Set several streams to one rate (0 = off); used by the ``SIM_*_RATE`` params."""
        for msg_id in msg_ids:
            self.interval_s[msg_id] = (
                max(1.0 / rate_hz, MIN_INTERVAL_S) if rate_hz > 0 else math.inf
            )
            self._restart(msg_id)

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL semantics: -1 when off, else microseconds; 0 for unknown ids."""
        if msg_id not in self.interval_s:
            return 0
        iv = self.interval_s[msg_id]
        return -1 if math.isinf(iv) else int(round(iv * 1e6))

    def due(self, wall_s: float, sim_s: float | None = None) -> list[int]:
        """Streams to send at wall time ``wall_s`` (and simulated time ``sim_s``)."""
        out = []
        for msg_id, iv in self.interval_s.items():
            if math.isinf(iv):
                continue
            sim = None if msg_id in WALL_CLOCK_STREAMS else sim_s
            nxt = self._next_s.get(msg_id)
            nxt_sim = self._next_sim_s.get(msg_id)
            fire = nxt is None or wall_s >= nxt
            if sim is not None:
                fire = fire or nxt_sim is None or sim >= nxt_sim
            if not fire or wall_s - self._last_wall_s.get(msg_id, -math.inf) < WALL_FLOOR_S:
                continue
            out.append(msg_id)
            self._last_wall_s[msg_id] = wall_s
            self._next_s[msg_id] = _advance(nxt, wall_s, iv)
            if sim is not None:
                self._next_sim_s[msg_id] = _advance(nxt_sim, sim, iv)
        return out


def _advance(nxt: float | None, now_s: float, iv: float) -> float:
    """The next due time after sending at ``now_s``: one interval on, or from now if late."""
    if nxt is None or now_s - nxt > iv:
        return now_s + iv
    return nxt + iv


def beam_quaternion(offset_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a horizontal beam turned ``offset_rad`` clockwise (about body +z down)."""
    return (math.cos(offset_rad / 2.0), 0.0, 0.0, math.sin(offset_rad / 2.0))


def range_cm(range_m: float, range_max_m: float) -> int:
    """Reading in cm; ``max + 1`` cm when nothing is in range (MAVLink's 'no obstacle').

    A beam that meets nothing reads exactly ``range_max_m`` (``fdm.geometry.cast_rays``) or
    NaN; both become ``max + 1``.
    """
    max_cm = int(round(range_max_m * 100.0))
    if not math.isfinite(range_m) or range_m >= range_max_m or range_m < 0:
        return max_cm + 1
    return min(int(round(range_m * 100.0)), max_cm)


def distance_sensor_messages(
    mav: mavlink.MAVLink,
    time_boot_ms: int,
    ranges_m: np.ndarray,
    offsets_rad: np.ndarray,
    range_max_m: float,
    min_range_m: float = 0.1,
) -> list[mavlink.MAVLink_message]:
    """Nine (or len(ranges_m)) DISTANCE_SENSOR messages, ids 0.., ROTATION_CUSTOM + quaternion."""
    max_cm = int(round(range_max_m * 100.0))
    fov_rad = math.radians(2.0)
    out = []
    for i, (r, off) in enumerate(zip(ranges_m, offsets_rad, strict=True)):
        out.append(
            mav.distance_sensor_encode(
                time_boot_ms & 0xFFFFFFFF,
                int(round(min_range_m * 100.0)),
                max_cm,
                range_cm(float(r), range_max_m),
                mavlink.MAV_DISTANCE_SENSOR_LASER,
                i,
                mavlink.MAV_SENSOR_ROTATION_CUSTOM,
                255,
                fov_rad,
                fov_rad,
                beam_quaternion(float(off)),
                100,
            )
        )
    return out


def obstacle_distance_message(
    mav: mavlink.MAVLink,
    time_usec: int,
    ranges_m: np.ndarray,
    offsets_rad: np.ndarray,
    range_max_m: float,
    min_range_m: float = 0.1,
) -> mavlink.MAVLink_message:
    """OBSTACLE_DISTANCE in MAV_FRAME_BODY_FRD: one 72-cell sweep starting at the first beam.

    Cells are ``increment_f`` = the beam spacing wide (22.5 deg for the nine beams); cells
    beyond the last beam are UINT16_MAX (unknown).
    """
    offsets = np.asarray(offsets_rad, dtype=float)
    step_deg = float(np.degrees(offsets[1] - offsets[0])) if len(offsets) > 1 else 1.0
    cells = [65535] * 72
    for i, r in enumerate(ranges_m[:72]):
        cells[i] = range_cm(float(r), range_max_m)
    return mav.obstacle_distance_encode(
        time_usec,
        mavlink.MAV_DISTANCE_SENSOR_LASER,
        cells,
        int(step_deg),
        int(round(min_range_m * 100.0)),
        int(round(range_max_m * 100.0)),
        step_deg,
        float(np.degrees(offsets[0])),
        mavlink.MAV_FRAME_BODY_FRD,
    )
