"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED decoded, kept and flown.

PX4's offboard control mode: the newest valid setpoint (velocity, or position with any
velocity as a feed-forward only) is kept with the wall time it arrived; in Offboard mode
each one is passed to the vehicle at once. Frames LOCAL_NED (origin at home) and BODY_NED
(rotated by the vehicle's heading; a body position is an offset from the vehicle) are
accepted; values beyond :data:`MAX_SETPOINT_SPEED_M_S` / :data:`MAX_SETPOINT_DISTANCE_M`,
yaw or yaw rates beyond 100, non-finite values and other frames are dropped. Which source
may send setpoints is the commander's decision (:class:`autopilot.commander.OffboardArbiter`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode
from autopilot.status import VehicleStatus

#: Largest offboard velocity accepted (m/s) and largest position offset (m); beyond: dropped.
MAX_SETPOINT_SPEED_M_S = 30.0
MAX_SETPOINT_DISTANCE_M = 20000.0


@dataclass
class Setpoint:
    """One offboard setpoint in the world frame, with the wall time it arrived."""

    kind: str  # "velocity" or "position"
    values: tuple[float, float, float]  # world frame: (vn, ve, vd) or (n, e, altitude_m)
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    wall_s: float


def decode_setpoint(msg: Any, vehicle_state: Any, status: VehicleStatus) -> Setpoint | None:
    """The world-frame setpoint of a SET_POSITION_TARGET_LOCAL_NED, or None when invalid.

    ``vehicle_state`` (north_m, east_m, altitude_m, yaw_rad) places BODY_NED setpoints;
    ``status`` gives home (LOCAL_NED's origin) and the arrival time.
    """
    mask = int(msg.type_mask)
    pos_ignored = (mask & 0x7) == 0x7
    vel_ignored = (mask & 0x38) == 0x38
    yaw = None if mask & 0x400 else float(msg.yaw)
    rate = None if mask & 0x800 else float(msg.yaw_rate)
    if not pos_ignored:  # position (a velocity alongside is only a feed-forward)
        vel_ignored = True
    if pos_ignored and vel_ignored or msg.coordinate_frame not in (
        mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED
    ):  # fmt: skip
        return None
    if vel_ignored:
        vals = (float(msg.x), float(msg.y), float(msg.z))
        limit = MAX_SETPOINT_DISTANCE_M
    else:
        vals = (float(msg.vx), float(msg.vy), float(msg.vz))
        limit = MAX_SETPOINT_SPEED_M_S
    extra = [v for v in (yaw, rate) if v is not None]
    if not all(math.isfinite(v) and abs(v) <= limit for v in vals) or not all(
        math.isfinite(v) and abs(v) <= 100.0 for v in extra
    ):
        return None
    if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
        psi = vehicle_state.yaw_rad
        c, s = math.cos(psi), math.sin(psi)
        vals = (c * vals[0] - s * vals[1], s * vals[0] + c * vals[1], vals[2])
        if vel_ignored:
            st = vehicle_state
            vals = (st.north_m + vals[0], st.east_m + vals[1], st.altitude_m - vals[2])
    elif vel_ignored:
        vals = (vals[0] + status.home_north_m, vals[1] + status.home_east_m, -vals[2])
    kind = "position" if vel_ignored else "velocity"
    return Setpoint(kind, vals, yaw, rate, status.clock.wall_s)


class Offboard:
    """The newest offboard setpoint, flown while the vehicle is armed in Offboard mode.

    ``vehicle`` is the ``Multirotor`` (commanded in the world frame); ``status`` the shared
    :class:`~autopilot.status.VehicleStatus`.
    """

    def __init__(self, vehicle: Any, status: VehicleStatus) -> None:
        self.vehicle = vehicle
        self.status = status
        self.setpoint: Setpoint | None = None

    @property
    def last_wall_s(self) -> float | None:
        """Wall time of the newest setpoint (None before the first)."""
        return None if self.setpoint is None else self.setpoint.wall_s

    def streaming(self, window_s: float) -> bool:
        """Whether a setpoint arrived within ``window_s`` of now (Offboard may start)."""
        sp = self.setpoint
        return sp is not None and self.status.clock.wall_s - sp.wall_s <= window_s

    def receive(self, msg: Any) -> bool:
        """Keep ``msg``'s setpoint (and fly it in Offboard); False when it was invalid."""
        sp = decode_setpoint(msg, self.vehicle.state, self.status)
        if sp is None:
            return False
        self.setpoint = sp
        if self.status.mode is FlightMode.OFFBOARD:
            self.apply()
        return True

    def apply(self) -> None:
        """Command the vehicle with the newest setpoint (nothing when none or disarmed)."""
        sp = self.setpoint
        if sp is None or not self.status.armed:
            return
        if sp.kind == "velocity":
            self.vehicle.set_velocity_ned(*sp.values, sp.yaw_rad, sp.yaw_rate_rad_s)
        else:
            self.vehicle.set_position_ned(*sp.values, sp.yaw_rad)
