"""Position mode (PX4 POSCTL) flown from a ground station's MANUAL_CONTROL sticks.

PX4's manual-control input and its Position flight task, as a collaborator of
:class:`~autopilot.protocol.Endpoint`. MANUAL_CONTROL carries the sticks as PX4 reads
them: ``x`` pitch (forward +), ``y`` roll (right +), ``r`` yaw (clockwise +), each in
[-1000, 1000], and ``z`` throttle in [0, 1000] with 500 the centre (PX4's
``throttle = 2 z/1000 - 1``). In Position mode, every control period
:func:`stick_velocity` turns them into a velocity-NED + yaw-rate setpoint:

* the horizontal stick vector (clipped to unit length) times ``MPC_VEL_MANUAL``, in the
  body frame rotated to north/east by the heading (centred sticks: hold still);
* throttle above centre climbs at up to ``MPC_Z_VEL_MAX_UP``, below descends at up to
  ``MPC_Z_VEL_MAX_DN``;
* the yaw stick turns at up to ``MPC_MAN_Y_MAX`` (deg/s).

Not modelled: PX4's stick expo and deadzone (the mapping is linear), its position lock
when the sticks are centred (the vehicle holds zero velocity instead), taking off from the
ground with the throttle (take off first, e.g. with NAV_TAKEOFF, then switch to Position;
while landed the sticks are not flown), and switching to Position by moving the sticks in
an autonomous mode (``COM_RC_OVERRIDE``). The setpoints go to the vehicle through the
simulator's collision prevention (``CP_DIST``, see ``autopilot.sitl.CollisionGuard``) as
offboard ones do. Losing the sticks for ``COM_RC_LOSS_T`` is PX4's RC loss
(:meth:`autopilot.failsafe.Failsafe.rc_loss`, action ``NAV_RCL_ACT``); Position mode is
refused while no sticks stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from autopilot.modes import FlightMode
from autopilot.params import ParamTable
from autopilot.status import VehicleStatus

STICK_FULL = 1000.0


@dataclass(frozen=True)
class Sticks:
    """One MANUAL_CONTROL input, normalised: pitch/roll/yaw in [-1, 1], throttle in [-1, 1]."""

    forward: float
    right: float
    throttle: float
    yaw: float
    wall_s: float


def decode_sticks(msg: Any, wall_s: float) -> Sticks | None:
    """The sticks of a MANUAL_CONTROL message; None when a value is out of range or not finite."""
    x, y, z, r = (float(v) for v in (msg.x, msg.y, msg.z, msg.r))
    values = (x, y, z, r)
    if not all(math.isfinite(v) and abs(v) <= STICK_FULL for v in values) or z < 0.0:
        return None
    return Sticks(
        x / STICK_FULL, y / STICK_FULL, 2.0 * z / STICK_FULL - 1.0, r / STICK_FULL, wall_s
    )


def stick_velocity(
    sticks: Sticks,
    yaw_rad: float,
    max_speed_m_s: float,
    max_up_m_s: float,
    max_down_m_s: float,
    max_yaw_rate_rad_s: float,
) -> tuple[float, float, float, float]:
    """(north, east, down velocity in m/s, yaw rate in rad/s) of the sticks at heading ``yaw_rad``.

    See the module docstring; the horizontal stick vector is clipped to unit length.
    """
    fwd, right = sticks.forward, sticks.right
    norm = math.hypot(fwd, right)
    if norm > 1.0:
        fwd, right = fwd / norm, right / norm
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    vn = max_speed_m_s * (c * fwd - s * right)
    ve = max_speed_m_s * (s * fwd + c * right)
    up = sticks.throttle * (max_up_m_s if sticks.throttle > 0.0 else max_down_m_s)
    return vn, ve, -up, sticks.yaw * max_yaw_rate_rad_s


class ManualControl:
    """The newest sticks, flown while the vehicle is armed and flying in Position mode.

    ``vehicle`` is the ``Multirotor`` (commanded in the world frame); ``status`` the shared
    :class:`~autopilot.status.VehicleStatus`.
    """

    def __init__(self, vehicle: Any, status: VehicleStatus, params: ParamTable) -> None:
        self.vehicle = vehicle
        self.status = status
        self.params = params
        self.sticks: Sticks | None = None

    @property
    def last_wall_s(self) -> float | None:
        """Wall time of the newest sticks (None before the first)."""
        return None if self.sticks is None else self.sticks.wall_s

    def streaming(self) -> bool:
        """Whether sticks arrived within ``COM_RC_LOSS_T`` of now (Position may start)."""
        last = self.last_wall_s
        window_s = self.params["COM_RC_LOSS_T"]
        return last is not None and self.status.clock.wall_s - last <= window_s

    def receive(self, msg: Any) -> bool:
        """Keep ``msg``'s sticks (and fly them in Position mode); False when invalid."""
        sticks = decode_sticks(msg, self.status.clock.wall_s)
        if sticks is None:
            return False
        self.sticks = sticks
        if self.status.mode is FlightMode.POSCTL:
            self.fly()
        return True

    def fly(self) -> None:
        """Command the vehicle with the sticks' setpoint (armed and flying only)."""
        st = self.status
        if self.sticks is None or not st.armed or self.vehicle.state.landed:
            return
        p = self.params
        yaw_rad = st.snapshot.est_yaw_rad if st.snapshot is not None else self.vehicle.state.yaw_rad
        vn, ve, vd, rate = stick_velocity(
            self.sticks, yaw_rad, p["MPC_VEL_MANUAL"], p["MPC_Z_VEL_MAX_UP"],
            p["MPC_Z_VEL_MAX_DN"], math.radians(p["MPC_MAN_Y_MAX"]),
        )  # fmt: skip
        self.vehicle.set_velocity_ned(vn, ve, vd, None, rate)
