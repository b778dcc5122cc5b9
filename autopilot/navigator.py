"""The navigator: the flight of the autonomous modes (Takeoff, Hold, Land, Mission, RTL).

PX4's navigator module, as a collaborator of :class:`~autopilot.protocol.Endpoint`: the
commander picks the mode (:mod:`autopilot.commander`), the navigator flies it. Each control
period :meth:`Navigator.step` advances the active mode's guidance on the true state; the
mission items come from :class:`~autopilot.mission.MissionProtocol` and are turned into
targets by :func:`~autopilot.mission.item_target`. It also answers the navigation commands
DO_CHANGE_SPEED, DO_REPOSITION and DO_SET_MISSION_CURRENT.

RTL is PX4's multicopter Return mode with the home return type (``RTL_TYPE`` 0): climb
where the vehicle is to ``RTL_RETURN_ALT`` (keep the altitude when already higher), fly the
straight line home at that altitude, descend to ``RTL_DESCEND_ALT``, hover
``RTL_LAND_DELAY`` s (-1: for ever), land. The simulator sets ``RTL_RETURN_ALT``'s default
above its world's tallest building (:func:`autopilot.params.specs_for_world`), so every
RTL failsafe (offboard loss, link loss, geofence) returns above the roofs. Not modelled:
PX4's return cone (``RTL_CONE_ANG``), rally points, returning along the flown path.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from autopilot.mission import MissionProtocol, Reply, Target, goto_velocity, item_target
from autopilot.modes import FlightMode
from autopilot.params import ParamTable
from autopilot.snapshot import Clock, GeoOrigin
from autopilot.status import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    CommandHandler,
    CommandResult,
    VehicleStatus,
    statustext,
)


class ModeSwitch(Protocol):
    """How the navigator asks for a mode change (the commander's two ways)."""

    def set_mode(self, mode: FlightMode) -> None:
        """Switch mode without commanding the vehicle."""

    def enter_mode(self, mode: FlightMode) -> None:
        """Switch mode and give the vehicle the matching command (when armed)."""


class Navigator:
    """Flies the autonomous modes (see the module docstring).

    ``vehicle`` is the ``Multirotor`` (commanded in the world frame), ``status`` the shared
    :class:`~autopilot.status.VehicleStatus`, ``modes`` the commander.
    """

    def __init__(
        self,
        vehicle: Any,
        status: VehicleStatus,
        params: ParamTable,
        mav: mavlink.MAVLink,
        mission: MissionProtocol,
        origin: GeoOrigin,
        modes: ModeSwitch,
    ) -> None:
        self.vehicle = vehicle
        self.status = status
        self.params = params
        self.mav = mav
        self.mission = mission
        self.origin = origin
        self.modes = modes
        self._rtl_phase = ""
        self._rtl_entry = (status.home_north_m, status.home_east_m)
        self._rtl_alt_m = 0.0
        self._rtl_loiter_since_s: float | None = None
        self._mission_target: Target | None = None
        self._mission_speed_m_s: float | None = None
        self._takeoff_target_m = 0.0

    def commands(self) -> dict[int, CommandHandler]:
        """The MAV_CMDs the navigator answers."""
        return {
            mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_current,
            mavlink.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            mavlink.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
        }

    # ------------------------------------------------------------------ modes
    def activate(self, mode: FlightMode) -> None:
        """``mode`` was just entered while armed: start flying it."""
        if mode is FlightMode.HOLD:
            self.vehicle.hold()
        elif mode is FlightMode.LAND:
            self.vehicle.land()
        elif mode is FlightMode.RTL:
            self._rtl_start()
        elif mode is FlightMode.MISSION:
            self._mission_target = None

    def takeoff(self, altitude_m: float) -> tuple[int, str]:
        """Take off to ``altitude_m`` (NaN: ``MIS_TAKEOFF_ALT``) in Takeoff mode."""
        if math.isnan(altitude_m):
            altitude_m = self.params["MIS_TAKEOFF_ALT"]
        if not (math.isfinite(altitude_m) and 0.0 < altitude_m <= 500.0):
            return DENIED, "takeoff altitude must be in (0, 500] m"
        if self.status.crashed:
            return TEMPORARILY_REJECTED, "crashed"
        if not self.status.armed:
            return TEMPORARILY_REJECTED, "takeoff: vehicle not armed"
        self._takeoff_target_m = altitude_m
        self.modes.set_mode(FlightMode.TAKEOFF)
        self.vehicle.takeoff(altitude_m)
        return ACCEPTED, ""

    def step(self, truth: Any, clock: Clock) -> list[Reply]:
        """One control period of the active autonomous mode (armed only)."""
        mode = self.status.mode
        if mode is FlightMode.TAKEOFF:
            if abs(truth.altitude_m - self._takeoff_target_m) < 0.5 or truth.phase.name == "HOLD":
                self.modes.set_mode(FlightMode.HOLD)
                self.vehicle.hold()
        elif mode is FlightMode.RTL:
            self._rtl_step(truth, clock)
        elif mode is FlightMode.MISSION:
            return self._mission_step(truth)
        return []

    # ------------------------------------------------------------------ RTL
    def _rtl_start(self) -> None:
        """Enter RTL's first phase where the vehicle is now (see :meth:`_rtl_step`)."""
        s = self.vehicle.state
        self._rtl_phase = "climb"
        self._rtl_entry = (float(s.north_m), float(s.east_m))
        self._rtl_alt_m = max(self.params["RTL_RETURN_ALT"], float(s.altitude_m))
        self._rtl_loiter_since_s = None

    def _rtl_step(self, truth: Any, clock: Clock) -> None:
        """PX4's multicopter RTL (``RTL_TYPE`` 0, home return; no cone, no rally points).

        1. **climb**: hold the point where RTL began and climb to ``RTL_RETURN_ALT`` (or keep
           the current altitude when already higher): a straight line home is only clear
           above the buildings, so nothing moves horizontally before that altitude.
        2. **return**: fly the straight line home at that altitude.
        3. **descend**: above home, descend to ``RTL_DESCEND_ALT`` (never climb again: to
           ``min(RTL_DESCEND_ALT, return altitude)``).
        4. **loiter**: hold there ``RTL_LAND_DELAY`` seconds of sim time (-1: for ever).
        5. **land**: land at home; the auto-disarm ends RTL.
        """
        here = (truth.north_m, truth.east_m, truth.altitude_m)
        home = (self.status.home_north_m, self.status.home_east_m)
        if self._rtl_phase == "climb":
            if truth.altitude_m < self._rtl_alt_m - 0.5:
                self._goto(here, (*self._rtl_entry, self._rtl_alt_m), keep_yaw=True)
                return
            self._rtl_phase = "return"
        if self._rtl_phase == "return":
            if math.hypot(home[0] - here[0], home[1] - here[1]) >= 1.0:
                self._goto(here, (*home, self._rtl_alt_m), keep_yaw=False)
                return
            self._rtl_phase = "descend"
        descend_alt = min(self.params["RTL_DESCEND_ALT"], self._rtl_alt_m)
        if self._rtl_phase == "descend":
            if truth.altitude_m > descend_alt + 0.5:
                self._goto(here, (*home, descend_alt), keep_yaw=True)
                return
            self._rtl_phase = "loiter"
            self._rtl_loiter_since_s = clock.sim_s
            self.vehicle.set_position_ned(home[0], home[1], descend_alt, None)
        if self._rtl_phase == "loiter":
            delay_s = self.params["RTL_LAND_DELAY"]
            since = self._rtl_loiter_since_s if self._rtl_loiter_since_s is not None else 0.0
            if delay_s < 0 or clock.sim_s - since < delay_s:
                return
            self._rtl_phase = "land"
            self.vehicle.land()

    def _goto(
        self,
        here: tuple[float, float, float],
        target: tuple[float, float, float],
        keep_yaw: bool,
        speed_m_s: float | None = None,
    ) -> None:
        """Velocity setpoint towards ``target`` (n, e, altitude_m) at ``MPC_*`` limits.

        ``speed_m_s`` None: ``MPC_XY_CRUISE``; ``keep_yaw``: no yaw setpoint (else face the
        direction of flight).
        """
        speed = self.params["MPC_XY_CRUISE"] if speed_m_s is None else speed_m_s
        up, down = self.params["MPC_Z_VEL_MAX_UP"], self.params["MPC_Z_VEL_MAX_DN"]
        vn, ve, vd, yaw = goto_velocity(here, target, speed, up, down)
        self.vehicle.set_velocity_ned(vn, ve, vd, None if keep_yaw else yaw)

    # ------------------------------------------------------------------ mission
    def _mission_step(self, truth: Any) -> list[Reply]:
        """One period of Mission mode: pick the next target, then fly to it."""
        here = (truth.north_m, truth.east_m, truth.altitude_m)
        tgt = self._mission_target
        if tgt is None:
            tgt = self._next_target(here)
            if tgt is None:
                return self._mission_done()
            self._mission_target = tgt
            if self._start_target(tgt, here, truth.landed):
                return []
        if tgt.kind == "takeoff":
            if abs(truth.altitude_m - tgt.altitude_m) < 0.5 or truth.phase.name == "HOLD":
                return self._reached(tgt)
            return []
        if tgt.kind == "land":
            return []  # landing; auto-disarm ends the mission
        return self._fly_to(tgt, here, truth.altitude_m)

    def _start_target(self, tgt: Target, here: tuple[float, float, float], landed: bool) -> bool:
        """Start a new target; True when that is all for this period.

        A take-off item (or any flying item while landed: a take-off to its altitude, at
        least ``MIS_TAKEOFF_ALT``, is inserted first) takes off; a land item lands; an RTL
        item switches to RTL.
        """
        if tgt.kind == "takeoff" or (landed and tgt.kind != "land"):
            alt = (
                tgt.altitude_m
                if tgt.kind == "takeoff"
                else max(tgt.altitude_m, self.params["MIS_TAKEOFF_ALT"])
            )
            self._takeoff_target_m = max(alt, 0.5)
            self.vehicle.takeoff(self._takeoff_target_m)
            if tgt.kind != "takeoff":
                self._mission_target = Target(
                    here[0], here[1], self._takeoff_target_m, "takeoff", 0.0, -1
                )
            return True
        if tgt.kind == "land":
            self.vehicle.land()
        if tgt.kind == "rtl":
            self.modes.enter_mode(FlightMode.RTL)
            return True
        return False

    def _fly_to(self, tgt: Target, here: tuple[float, float, float], alt_m: float) -> list[Reply]:
        """Fly towards a waypoint / loiter target; report it reached within its radius."""
        dist = math.hypot(tgt.north_m - here[0], tgt.east_m - here[1])
        if dist <= tgt.acceptance_m and abs(alt_m - tgt.altitude_m) < 1.5:
            if tgt.kind == "loiter":
                self.vehicle.set_position_ned(tgt.north_m, tgt.east_m, tgt.altitude_m, None)
                return []
            last = tgt.seq >= len(self.mission.items) - 1
            out = self._reached(tgt)
            if last:
                self.vehicle.set_position_ned(tgt.north_m, tgt.east_m, tgt.altitude_m, None)
            return out
        target = (tgt.north_m, tgt.east_m, tgt.altitude_m)
        self._goto(here, target, keep_yaw=False, speed_m_s=self._mission_speed_m_s or None)
        return []

    def _next_target(self, here: tuple[float, float, float]) -> Target | None:
        items = self.mission.items
        while self.mission.current_seq < len(items):
            it = items[self.mission.current_seq]
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                self._mission_speed_m_s = float(it.param2)
            tgt = item_target(
                it, self.origin.to_local, self.origin.ground_amsl_m, here,
                self.params["NAV_ACC_RAD"],
            )  # fmt: skip
            if tgt is not None:
                return tgt
            self.mission.current_seq += 1
        return None

    def _reached(self, tgt: Target) -> list[Reply]:
        self._mission_target = None
        if tgt.seq < 0:  # the inserted takeoff
            return []
        self.mission.current_seq = min(tgt.seq + 1, len(self.mission.items))
        return [
            (None, self.mav.mission_item_reached_encode(tgt.seq)),
            (None, self.mission.mission_current(self.mission_state())),
        ]

    def _mission_done(self) -> list[Reply]:
        self.modes.set_mode(FlightMode.HOLD)
        self.vehicle.hold()
        self.mission.current_seq = max(len(self.mission.items) - 1, 0)
        return [
            (None, statustext(self.mav, mavlink.MAV_SEVERITY_INFO, "Mission finished, holding")),
            (None, self.mission.mission_current(self.mission_state())),
        ]

    def mission_state(self) -> int:
        """MISSION_CURRENT's MISSION_STATE now."""
        items, seq = self.mission.items, self.mission.current_seq
        if not items:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.status.mode is FlightMode.MISSION:
            return mavlink.MISSION_STATE_ACTIVE
        if seq >= len(items) - 1 and seq > 0:
            return mavlink.MISSION_STATE_COMPLETE
        return mavlink.MISSION_STATE_NOT_STARTED

    def mission_current(self) -> mavlink.MAVLink_message:
        """MISSION_CURRENT now."""
        return self.mission.mission_current(self.mission_state())

    def mission_changed(self) -> None:
        """A new mission (or none) was stored: forget the target, leave Mission for Hold."""
        self._mission_target = None
        if self.status.mode is FlightMode.MISSION and self.status.armed:
            self.modes.enter_mode(FlightMode.HOLD)

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item (MISSION_SET_CURRENT); False when out of range."""
        if not self.mission.set_current(seq):
            return False
        self._mission_target = None
        return True

    # ------------------------------------------------------------------ commands
    def _cmd_set_current(self, p: tuple[float, ...]) -> CommandResult:
        if not math.isfinite(p[0]) or not self.set_current(int(p[0])):
            return DENIED, "DO_SET_MISSION_CURRENT: no such item", []
        return ACCEPTED, "", [(None, self.mission_current())]

    def _cmd_change_speed(self, p: tuple[float, ...]) -> CommandResult:
        if not (math.isfinite(p[1]) and 0 < p[1] <= 20.0):
            return DENIED, "DO_CHANGE_SPEED: speed must be in (0, 20] m/s", []
        self._mission_speed_m_s = float(p[1])
        return ACCEPTED, "", []

    def _cmd_reposition(self, p: tuple[float, ...]) -> CommandResult:
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return DENIED, "DO_REPOSITION: bad latitude/longitude", []
        if not self.status.armed or self.vehicle.state.landed:
            return TEMPORARILY_REJECTED, "DO_REPOSITION: not flying", []
        n, e = self.origin.to_local(lat, lon)
        alt_m = (
            alt - self.origin.ground_amsl_m if math.isfinite(alt) else self.vehicle.state.altitude_m
        )
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
        self.modes.set_mode(FlightMode.HOLD)
        self.vehicle.set_position_ned(n, e, max(alt_m, 0.5), yaw)
        return ACCEPTED, "", []
