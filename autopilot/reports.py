"""What the vehicle reports: HEARTBEAT, HOME_POSITION, AUTOPILOT_VERSION and every stream.

PX4's mavlink module's outgoing side, as a collaborator of
:class:`~autopilot.protocol.Endpoint`: :meth:`Reports.stream_message` builds a stream's
message(s) from the shared :class:`~autopilot.status.VehicleStatus` and its newest
:class:`~autopilot.snapshot.VehicleSnapshot` (positions, heading and home from the
estimate; attitude rates from the truth), and :meth:`Reports.commands` answers the
commands about streams and messages (SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION). Which streams are due when is
:class:`~autopilot.telemetry.StreamScheduler`'s business; the encoders of the range
finders are in :mod:`autopilot.telemetry`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot import telemetry as tm
from autopilot.failsafe import Failsafe
from autopilot.modes import base_mode
from autopilot.snapshot import GeoOrigin, VehicleSnapshot
from autopilot.status import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    CommandHandler,
    CommandResult,
    VehicleStatus,
)

Message: TypeAlias = mavlink.MAVLink_message

SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
    | mavlink.MAV_SYS_STATUS_GEOFENCE  # the world's bounds are always a fence; healthy inside
)

_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
)
_FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # "PX4 1.14.0 release"


def system_status(status: VehicleStatus) -> int:
    """MAV_STATE: EMERGENCY after a crash, ACTIVE when armed, else STANDBY."""
    if status.crashed:
        return mavlink.MAV_STATE_EMERGENCY
    return mavlink.MAV_STATE_ACTIVE if status.armed else mavlink.MAV_STATE_STANDBY


def heartbeat_message(mav: mavlink.MAVLink, status: VehicleStatus) -> Message:
    """HEARTBEAT: a PX4 quadrotor in ``status``'s mode, arming and state."""
    return mav.heartbeat_encode(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode(status.armed),
        status.mode.custom_mode, system_status(status), 3,
    )  # fmt: skip


def home_position_message(
    mav: mavlink.MAVLink, origin: GeoOrigin, status: VehicleStatus
) -> Message:
    """HOME_POSITION of ``status``'s home (on the ground)."""
    lat, lon, amsl = origin.to_geodetic(status.home_north_m, status.home_east_m, 0.0)
    return mav.home_position_encode(
        int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
        0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(status.clock.sim_s * 1e6),
    )  # fmt: skip


def autopilot_version_message(mav: mavlink.MAVLink) -> Message:
    """AUTOPILOT_VERSION: PX4 1.14's version and this vehicle's capabilities."""
    return mav.autopilot_version_encode(
        _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
        0, 0, 0x5549_4156_0001,
    )  # fmt: skip


class Health(Protocol):
    """The commander's view of the vehicle's health, as the reports need it."""

    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None."""

    def position_valid(self) -> bool:
        """Whether the estimate has a horizontal position."""

    def battery_remaining(self) -> float:
        """Charge fraction 0..1."""


class Reports:
    """Builds the outgoing messages (see the module docstring).

    ``health`` is the commander; ``mission_current`` builds MISSION_CURRENT now.
    """

    def __init__(
        self,
        mav: mavlink.MAVLink,
        status: VehicleStatus,
        origin: GeoOrigin,
        streams: tm.StreamScheduler,
        failsafe: Failsafe,
        health: Health,
        mission_current: Callable[[], Message],
    ) -> None:
        self.mav = mav
        self.status = status
        self.origin = origin
        self.streams = streams
        self.failsafe = failsafe
        self.health = health
        self.mission_current = mission_current

    def commands(self) -> dict[int, CommandHandler]:
        """The MAV_CMDs about streams and messages."""
        return {
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            mavlink.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

    def heartbeat(self) -> Message:
        """HEARTBEAT now."""
        return heartbeat_message(self.mav, self.status)

    def home_position(self) -> Message:
        """HOME_POSITION now."""
        return home_position_message(self.mav, self.origin, self.status)

    # ------------------------------------------------------------------ streams
    def stream_message(self, msg_id: int) -> list[Message]:
        """The message(s) of one stream now; [] when it cannot be produced.

        Messages about the vehicle's identity, home and mission need no snapshot; the rest
        are built from the newest one (none before the first). Positions are not sent
        without a position estimate, ranges not while the range finders are down.
        """
        about = self._status_message(msg_id)
        if about is not None:
            return about
        s = self.status.snapshot
        if s is None:
            return []
        if (
            msg_id in (tm.LOCAL_POSITION_NED, tm.GLOBAL_POSITION_INT)
            and not self.health.position_valid()
        ):
            return []  # PX4 publishes no position it does not have
        if msg_id in (tm.DISTANCE_SENSOR, tm.OBSTACLE_DISTANCE) and not s.range_finder_ok:
            return []
        build = _SNAPSHOT_MESSAGES.get(msg_id)
        return [] if build is None else build(self, s)

    def _status_message(self, msg_id: int) -> list[Message] | None:
        """The messages needing no snapshot; None when ``msg_id`` is not one of them."""
        st, mav = self.status, self.mav
        if msg_id == tm.HEARTBEAT:
            return [self.heartbeat()]
        if msg_id == tm.AUTOPILOT_VERSION:
            return [autopilot_version_message(mav)]
        if msg_id == tm.HOME_POSITION:
            return [self.home_position()] if st.home_set else []
        if msg_id == tm.MISSION_CURRENT:
            return [self.mission_current()]
        if msg_id == tm.EXTENDED_SYS_STATE:
            return [mav.extended_sys_state_encode(0, self._landed_state())]
        if msg_id == tm.GPS_GLOBAL_ORIGIN:
            lat, lon, amsl = self.origin.to_geodetic(st.home_north_m, st.home_east_m, 0.0)
            return [mav.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(amsl * 1e3))]
        return None

    def _landed_state(self) -> int:
        s = self.status.snapshot
        if s is None or s.truth.landed:  # type: ignore[attr-defined]
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        phase = s.truth.phase.name  # type: ignore[attr-defined]
        if phase == "TAKEOFF":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if phase == "LANDING":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _time_boot_ms(self) -> int:
        return int(self.status.clock.sim_s * 1000.0) & 0xFFFFFFFF

    def _sys_status(self, s: VehicleSnapshot) -> list[Message]:
        health = SENSORS
        if not s.gps_fix:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if not s.estimator_converged:
            health &= ~mavlink.MAV_SYS_STATUS_AHRS
        if self.health.prearm_failure() is not None and not self.status.armed:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not s.range_finder_ok:
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
        if self.failsafe.outside_fence:
            health &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
        bat = self.health.battery_remaining()
        volt_mv, cur_ca = battery_electrics(s, bat)
        pct = int(round(100 * bat))
        return [
            self.mav.sys_status_encode(
                SENSORS, SENSORS, health, 200, volt_mv, cur_ca, pct, 0, 0, 0, 0, 0, 0
            )
        ]

    def _battery_status(self, s: VehicleSnapshot) -> list[Message]:
        bat = self.health.battery_remaining()
        volt_mv, cur_ca = battery_electrics(s, bat)
        cells = [volt_mv // 4] * 4 + [65535] * 6
        used = -1 if s.battery is None else int(round(s.battery.consumed_mah))
        state = 1 + int(self.failsafe.battery_level_of(bat))  # MAV_BATTERY_CHARGE_STATE
        return [
            self.mav.battery_status_encode(
                0, 1, 3, 2500, cells, cur_ca, used, -1, int(round(100 * bat)), 0, state
            )
        ]

    def _attitude(self, s: VehicleSnapshot) -> list[Message]:
        truth: Any = s.truth
        return [
            self.mav.attitude_encode(
                self._time_boot_ms(),
                truth.roll_rad,
                truth.pitch_rad,
                s.est_yaw_rad,
                truth.roll_rate_rad_s,
                truth.pitch_rate_rad_s,
                truth.yaw_rate_rad_s,
            )  # fmt: skip
        ]

    def _local_position(self, s: VehicleSnapshot) -> list[Message]:
        vn, ve, vd = s.est_velocity_ned_m_s
        ln, le = self.status.local(s.est_north_m, s.est_east_m)
        tb = self._time_boot_ms()
        return [self.mav.local_position_ned_encode(tb, ln, le, -s.est_altitude_m, vn, ve, vd)]

    def _global_position(self, s: VehicleSnapshot) -> list[Message]:
        vn, ve, vd = s.est_velocity_ned_m_s
        lat, lon, amsl = self.origin.to_geodetic(s.est_north_m, s.est_east_m, s.est_altitude_m)
        hdg = int(round(math.degrees(s.est_yaw_rad) * 100)) % 36000
        return [
            self.mav.global_position_int_encode(
                self._time_boot_ms(),
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(amsl * 1e3)),
                int(round(s.est_altitude_m * 1e3)),
                _cm(vn),
                _cm(ve),
                _cm(vd),
                hdg,
            )  # fmt: skip
        ]

    def _gps_raw(self, s: VehicleSnapshot) -> list[Message]:
        lat, lon, amsl = self.origin.to_geodetic(s.gps_north_m, s.gps_east_m, s.gps_altitude_m)
        gvn, gve, _gvd = s.gps_velocity_ned_m_s
        cog = int(round(math.degrees(math.atan2(gve, gvn)) * 100)) % 36000
        return [
            self.mav.gps_raw_int_encode(
                int(self.status.clock.sim_s * 1e6),
                3 if s.gps_fix else 1,
                int(round(lat * 1e7)),
                int(round(lon * 1e7)),
                int(round(amsl * 1e3)),
                80,
                120,
                int(round(math.hypot(gvn, gve) * 100)),
                cog,
                12,
            )  # fmt: skip
        ]

    def _distance_sensors(self, s: VehicleSnapshot) -> list[Message]:
        return tm.distance_sensor_messages(
            self.mav, self._time_boot_ms(), np.asarray(s.ranges_m),
            np.asarray(s.beam_offsets_rad), s.range_max_m,
        )  # fmt: skip

    def _obstacle_distance(self, s: VehicleSnapshot) -> list[Message]:
        return [
            tm.obstacle_distance_message(
                self.mav,
                int(self.status.clock.sim_s * 1e6),
                np.asarray(s.ranges_m),
                np.asarray(s.beam_offsets_rad),
                s.range_max_m,
            )  # fmt: skip
        ]

    # ------------------------------------------------------------------ commands
    def _cmd_set_interval(self, p: tuple[float, ...]) -> CommandResult:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return DENIED, "", []
        if not self.streams.set_interval_us(int(p[0]), p[1]):
            return DENIED, "", []
        return ACCEPTED, "", []

    def _cmd_get_interval(self, p: tuple[float, ...]) -> CommandResult:
        if not math.isfinite(p[0]) or not self.streams.supports(int(p[0])):
            return DENIED, "", []
        mid = int(p[0])
        return (
            ACCEPTED,
            "",
            [(-1, self.mav.message_interval_encode(mid, self.streams.interval_us(mid)))],
        )

    def _cmd_request_message(self, p: tuple[float, ...]) -> CommandResult:
        if not math.isfinite(p[0]):
            return DENIED, "", []
        msgs = self.stream_message(int(p[0]))
        if not msgs:
            return DENIED, "", []
        return ACCEPTED, "", [(-1, m) for m in msgs]

    def _cmd_capabilities(self, p: tuple[float, ...]) -> CommandResult:
        del p
        return ACCEPTED, "", [(-1, autopilot_version_message(self.mav))]

    def _cmd_get_home(self, p: tuple[float, ...]) -> CommandResult:
        del p
        if not self.status.home_set:
            return TEMPORARILY_REJECTED, "", []
        return ACCEPTED, "", [(-1, self.home_position())]


#: The builders of the messages made from a snapshot, by message id.
_SNAPSHOT_MESSAGES: dict[int, Callable[[Reports, VehicleSnapshot], list[Message]]] = {
    tm.SYS_STATUS: Reports._sys_status,
    tm.BATTERY_STATUS: Reports._battery_status,
    tm.ATTITUDE: Reports._attitude,
    tm.LOCAL_POSITION_NED: Reports._local_position,
    tm.GLOBAL_POSITION_INT: Reports._global_position,
    tm.GPS_RAW_INT: Reports._gps_raw,
    tm.DISTANCE_SENSOR: Reports._distance_sensors,
    tm.OBSTACLE_DISTANCE: Reports._obstacle_distance,
}


def battery_electrics(s: VehicleSnapshot, remaining: float) -> tuple[int, int]:
    """(voltage mV, current cA) of SYS_STATUS / BATTERY_STATUS.

    From the battery model when the snapshot has its reading; else the 4S pack's linear
    voltage of the charge and a nominal 5 A.
    """
    if s.battery is not None:
        return int(round(s.battery.voltage_v * 1000)), int(round(s.battery.current_a * 100))
    return int(14800 + 2000 * remaining), 500


def _cm(v_m_s: float) -> int:
    return int(min(max(round(v_m_s * 100.0), -32768), 32767))
