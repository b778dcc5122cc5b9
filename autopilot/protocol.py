"""The PX4-compatible MAVLink protocol core: (message, vehicle state, time) → replies.

:class:`Endpoint` owns everything PX4's commander, navigator and mavlink modules would:
arming with pre-arm checks, flight modes (Hold, Takeoff, Mission, RTL, Land, Offboard),
commands and their COMMAND_ACKs, the parameter and mission protocols, telemetry streams
and the crash state. Its collaborators: :mod:`autopilot.failsafe` decides the failsafes
(offboard loss, geofence, ground-station link loss, position loss, battery; the endpoint
executes its decisions), :mod:`autopilot.param_protocol` answers the parameter protocol,
:mod:`autopilot.faults` holds the injected failures, and :mod:`autopilot.commander`
keeps one offboard commander at a time (a second source's setpoints are refused and
reported by STATUSTEXT). It does no I/O and reads no clock: the caller passes

* each decoded incoming message with the id of the link it came in on to :meth:`handle`,
* the latest :class:`~autopilot.snapshot.VehicleSnapshot` and :class:`Clock` to :meth:`tick`,

and sends the returned :data:`Reply` pairs ``(link, message)``; link ``None`` means every
link. Messages are built with a pymavlink codec used only as a factory; the transport packs
them with its own per-link codec (sequence numbers, signing).

The vehicle (an ``fdm.multirotor.Multirotor``) is injected and commanded in the world
frame; its controller (and Mission/RTL guidance here) closes the loops on the true state,
while everything reported (positions, heading, home) comes from the estimate. MAVLink's
local frame (LOCAL_POSITION_NED, offboard setpoints) has its origin at home, as PX4's EKF
origin is where the vehicle booted.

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
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot import faults as fl
from autopilot import telemetry as tm
from autopilot.commander import OffboardArbiter, Source
from autopilot.failsafe import Failsafe, FailsafeAction, FailsafeEvent
from autopilot.mission import (
    MissionItem,
    MissionProtocol,
    Reply,
    Target,
    goto_velocity,
    item_target,
)
from autopilot.modes import FlightMode, base_mode, mode_from_custom, mode_from_main_sub
from autopilot.param_protocol import ParamProtocol
from autopilot.params import ParamTable
from autopilot.snapshot import Clock, GeoOrigin, VehicleSnapshot

SYSTEM_ID = 1
COMPONENT_ID = 1

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

FORCE_MAGIC = 21196.0  # ARM_DISARM p2: force (disarm in air = flight termination)

#: Largest offboard velocity accepted (m/s) and largest position offset (m); beyond: dropped.
MAX_SETPOINT_SPEED_M_S = 30.0
MAX_SETPOINT_DISTANCE_M = 20000.0

_SENSORS = (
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

#: Modes that need a horizontal position estimate (refused without one, as PX4).
_NEEDS_POSITION = frozenset({FlightMode.MISSION, FlightMode.RTL, FlightMode.OFFBOARD})

#: The flight mode each failsafe action switches to (Descend flies as AUTO_LAND, as PX4).
_FAILSAFE_MODES = {
    FailsafeAction.HOLD: FlightMode.HOLD,
    FailsafeAction.RTL: FlightMode.RTL,
    FailsafeAction.LAND: FlightMode.LAND,
    FailsafeAction.DESCEND: FlightMode.LAND,
}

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


@dataclass(frozen=True)
class EndpointConfig:
    """Static facts about the simulated vehicle.

    ``origin`` anchors the world frame to WGS84; ``world_bounds_m`` (north_min, east_min,
    north_max, east_max) is the outer geofence; ``home_north_m``/``home_east_m`` is where
    the vehicle boots (and the local-frame origin). ``streams_on_sim_clock`` (see
    :mod:`autopilot.telemetry`) is off for an unpaced simulation, whose simulated time has
    no steady relation to the wall clock: its streams keep their wall rates.
    """

    origin: GeoOrigin
    world_bounds_m: tuple[float, float, float, float]
    home_north_m: float = 0.0
    home_east_m: float = 0.0
    streams_on_sim_clock: bool = True


@dataclass
class _Setpoint:
    kind: str  # "velocity" or "position"
    values: tuple[float, float, float]  # world frame: (vn, ve, vd) or (n, e, altitude_m)
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    wall_s: float


@dataclass
class _Peer:
    sysid: int
    compid: int
    mav_type: int
    last_heartbeat_wall_s: float


@dataclass
class Counters:
    """What the endpoint dropped or refused, by reason (for tests and the status line)."""

    received: int = 0
    not_for_us: int = 0
    unknown: int = 0
    bad_setpoint: int = 0
    refused_commands: int = 0
    foreign_setpoints: int = 0  # offboard setpoints of a second source (one commander)


class Endpoint:
    """The protocol core (see the module docstring). ``vehicle`` is a ``Multirotor``."""

    def __init__(
        self, vehicle: Any, config: EndpointConfig, params: ParamTable | None = None
    ) -> None:
        self.vehicle = vehicle
        self.config = config
        self.params = params or ParamTable()
        self.mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self.streams = tm.StreamScheduler()
        self.mission = MissionProtocol(self.mav, self._mission_changed)
        self.counters = Counters()
        self.mode = FlightMode.HOLD
        self.armed = False
        self.crashed = False
        self.home_set = False
        self.home_north_m = config.home_north_m
        self.home_east_m = config.home_east_m
        self.snapshot: VehicleSnapshot | None = None
        self.clock = Clock(0.0, 0.0)
        self.peers: dict[int, _Peer] = {}
        self._setpoint: _Setpoint | None = None
        self.arbiter = OffboardArbiter()
        self._status_dirty = True
        self._airborne_since_arm = False
        self._landed_since_s: float | None = None
        self.failsafe = Failsafe(self.params, config.world_bounds_m)
        self.faults = fl.FaultInjector()
        self.param_protocol = ParamProtocol(
            self.mav, self.params, self._statustext, self._param_changed
        )
        self._rtl_phase = ""
        self._rtl_entry = (config.home_north_m, config.home_east_m)
        self._rtl_alt_m = 0.0
        self._rtl_loiter_since_s: float | None = None
        self._mission_target: Target | None = None
        self._mission_speed_m_s: float | None = None
        self._takeoff_target_m = 0.0
        self._apply_rate_params()

    # ------------------------------------------------------------------ properties
    @property
    def system_status(self) -> int:
        """MAV_STATE: EMERGENCY after a crash, ACTIVE when armed, else STANDBY."""
        if self.crashed:
            return mavlink.MAV_STATE_EMERGENCY
        return mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY

    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None when the pre-arm checks pass."""
        s = self.snapshot
        if self.crashed:
            return "crashed: reboot the vehicle first"
        if s is None or not s.estimator_converged:
            return "estimator not converged"
        if not s.gps_fix:
            return "no GPS fix"
        if not self.home_set:
            return "home position not set"
        if self.faults.failure(fl.MOTOR) == fl.OFF:
            return "motor failure"
        return None

    def position_valid(self) -> bool:
        """Whether the estimate has a horizontal position (see :mod:`autopilot.failsafe`)."""
        s = self.snapshot
        return s is not None and self.failsafe.position_valid(s.gps_age_s)

    def battery_remaining(self) -> float:
        """Charge fraction 0..1: the battery model's, else the vehicle's own."""
        s = self.snapshot
        if s is None:
            return 1.0
        if s.battery is not None:
            return s.battery.remaining
        return float(s.truth.battery_remaining)  # type: ignore[attr-defined]

    def _local(self, north_m: float, east_m: float) -> tuple[float, float]:
        return north_m - self.home_north_m, east_m - self.home_east_m

    # ------------------------------------------------------------------ tick
    def tick(self, snapshot: VehicleSnapshot, clock: Clock) -> list[Reply]:
        """Advance the state machines with the newest vehicle state; telemetry due now."""
        self.snapshot, self.clock = snapshot, clock
        out: list[Reply] = []
        truth = snapshot.truth
        if not self.home_set and snapshot.estimator_converged and snapshot.gps_fix:
            self.home_set = True
            self.home_north_m, self.home_east_m = snapshot.est_north_m, snapshot.est_east_m
            out.append((None, self._statustext(mavlink.MAV_SEVERITY_INFO, "home set")))
            out.append((None, self._home_position()))
        if snapshot.collided and not self.crashed:
            out += self._crash("collision with a building: vehicle crashed")
        if self.armed:
            out += self._flight_logic(truth, clock)
        out += self.mission.tick(clock.wall_s)
        due = self.streams.due(
            clock.wall_s, clock.sim_s if self.config.streams_on_sim_clock else None
        )
        if self._status_dirty:  # the extra heartbeat of a mode/arm/state change
            self._status_dirty = False
            out.append((None, self._heartbeat()))
            due = [m for m in due if m != tm.HEARTBEAT]
        for msg_id in due:
            out += [(None, m) for m in self._stream_message(msg_id)]
        return out

    def _flight_logic(self, truth: Any, clock: Clock) -> list[Reply]:
        out: list[Reply] = []
        if not truth.landed:
            self._airborne_since_arm = True
            self._landed_since_s = None
        elif self._airborne_since_arm:
            if self._landed_since_s is None:
                self._landed_since_s = clock.sim_s
            delay = self.params["COM_DISARM_LAND"]
            if delay >= 0 and clock.sim_s - self._landed_since_s >= delay:
                self._disarm("landed: auto-disarm")
                self.mode = FlightMode.HOLD
                return [(None, self._statustext(mavlink.MAV_SEVERITY_INFO, "landed, disarmed"))]
        if self.mode is FlightMode.TAKEOFF:
            if abs(truth.altitude_m - self._takeoff_target_m) < 0.5 or truth.phase.name == "HOLD":
                self._set_mode(FlightMode.HOLD)
                self.vehicle.hold()
        elif self.mode is FlightMode.OFFBOARD:
            sp = self._setpoint
            out += self._execute(
                self.failsafe.offboard_loss(None if sp is None else sp.wall_s, clock.wall_s)
            )
        elif self.mode is FlightMode.RTL:
            out += self._rtl_step(truth, clock)
        elif self.mode is FlightMode.MISSION:
            out += self._mission_step(truth)
        out += self._fence_check(truth)
        out += self._gcs_link_check(clock)
        flying = not truth.landed
        fs = self.failsafe
        out += self._execute(fs.position_loss(self.position_valid(), clock.sim_s, flying))
        out += self._execute(fs.battery(self.battery_remaining(), flying))
        return out

    # ------------------------------------------------------------------ failsafes
    def _execute(self, event: FailsafeEvent | None) -> list[Reply]:
        """Carry out a :class:`~autopilot.failsafe.Failsafe` decision (None: nothing)."""
        if event is None:
            return []
        if event.action is FailsafeAction.TERMINATE:
            return self._crash(event.text)
        if event.action is not FailsafeAction.WARN:
            self._enter_mode(_FAILSAFE_MODES[event.action])
        return [(None, self._statustext(event.severity, event.text))]

    def _fence_check(self, truth: Any) -> list[Reply]:
        ln, le = self._local(truth.north_m, truth.east_m)
        return self._execute(
            self.failsafe.geofence(
                truth.north_m, truth.east_m, ln, le, truth.altitude_m, truth.landed
            )
        )

    def _gcs_link_check(self, clock: Clock) -> list[Reply]:
        beats = (
            p.last_heartbeat_wall_s for p in self.peers.values()
            if p.mav_type == mavlink.MAV_TYPE_GCS
        )  # fmt: skip
        return self._execute(self.failsafe.gcs_link(beats, clock.wall_s))

    def _crash(self, text: str) -> list[Reply]:
        self.crashed = True
        s = self.vehicle.state
        self.vehicle.reset(s.north_m, s.east_m, s.yaw_rad, altitude_m=0.0)
        self._disarm(text)
        return [(None, self._statustext(mavlink.MAV_SEVERITY_CRITICAL, text))]

    def _disarm(self, why: str) -> None:
        del why
        self.armed = False
        self._airborne_since_arm = False
        self._landed_since_s = None
        self._status_dirty = True

    # ------------------------------------------------------------------ modes
    def _set_mode(self, mode: FlightMode) -> None:
        if mode is not self.mode:
            if self.mode is FlightMode.OFFBOARD:
                self.arbiter.release()
            self.mode = mode
            self._status_dirty = True

    def _enter_mode(self, mode: FlightMode) -> None:
        """Switch mode and give the vehicle the matching command (when armed)."""
        self._set_mode(mode)
        if not self.armed:
            return
        truth = self.vehicle.state
        if mode is FlightMode.HOLD:
            self.vehicle.hold()
        elif mode is FlightMode.LAND:
            self.vehicle.land()
        elif mode is FlightMode.RTL:
            self._rtl_start()
        elif mode is FlightMode.MISSION:
            self._mission_target = None
        elif mode is FlightMode.OFFBOARD:
            self._apply_setpoint()
        del truth

    def _try_mode(self, mode: FlightMode) -> tuple[int, str]:
        """Result code and reason for a mode-change request (the switch happens on ACCEPTED)."""
        if self.crashed:
            return TEMPORARILY_REJECTED, "crashed"
        if mode is FlightMode.OFFBOARD:
            sp = self._setpoint
            window = max(self.params["COM_OF_LOSS_T"], 0.5)
            if sp is None or self.clock.wall_s - sp.wall_s > window:
                return TEMPORARILY_REJECTED, "Offboard: no setpoints streaming"
        if mode is FlightMode.MISSION and not self.mission.items:
            return TEMPORARILY_REJECTED, "Mission: no mission uploaded"
        if mode is FlightMode.RTL and not self.home_set:
            return TEMPORARILY_REJECTED, "RTL: no home position"
        if mode in _NEEDS_POSITION and self.snapshot is not None and not self.position_valid():
            return TEMPORARILY_REJECTED, f"{mode.label}: no position estimate"
        if mode is FlightMode.TAKEOFF:
            return self._takeoff(math.nan)
        self._enter_mode(mode)
        return ACCEPTED, ""

    def _takeoff(self, altitude_m: float) -> tuple[int, str]:
        if math.isnan(altitude_m):
            altitude_m = self.params["MIS_TAKEOFF_ALT"]
        if not (math.isfinite(altitude_m) and 0.0 < altitude_m <= 500.0):
            return DENIED, "takeoff altitude must be in (0, 500] m"
        if self.crashed:
            return TEMPORARILY_REJECTED, "crashed"
        if not self.armed:
            return TEMPORARILY_REJECTED, "takeoff: vehicle not armed"
        self._takeoff_target_m = altitude_m
        self._set_mode(FlightMode.TAKEOFF)
        self.vehicle.takeoff(altitude_m)
        return ACCEPTED, ""

    # ------------------------------------------------------------------ RTL and mission
    def _rtl_start(self) -> None:
        """Enter RTL's first phase where the vehicle is now (see :meth:`_rtl_step`)."""
        s = self.vehicle.state
        self._rtl_phase = "climb"
        self._rtl_entry = (float(s.north_m), float(s.east_m))
        self._rtl_alt_m = max(self.params["RTL_RETURN_ALT"], float(s.altitude_m))
        self._rtl_loiter_since_s = None

    def _rtl_step(self, truth: Any, clock: Clock) -> list[Reply]:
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
        home = (self.home_north_m, self.home_east_m)
        up, down = self.params["MPC_Z_VEL_MAX_UP"], self.params["MPC_Z_VEL_MAX_DN"]
        cruise = self.params["MPC_XY_CRUISE"]
        if self._rtl_phase == "climb":
            if truth.altitude_m < self._rtl_alt_m - 0.5:
                n0, e0 = self._rtl_entry
                vn, ve, vd, _ = goto_velocity(here, (n0, e0, self._rtl_alt_m), cruise, up, down)
                self.vehicle.set_velocity_ned(vn, ve, vd, None)
                return []
            self._rtl_phase = "return"
        if self._rtl_phase == "return":
            if math.hypot(home[0] - here[0], home[1] - here[1]) >= 1.0:
                vn, ve, vd, yaw = goto_velocity(
                    here, (home[0], home[1], self._rtl_alt_m), cruise, up, down
                )
                self.vehicle.set_velocity_ned(vn, ve, vd, yaw)
                return []
            self._rtl_phase = "descend"
        descend_alt = min(self.params["RTL_DESCEND_ALT"], self._rtl_alt_m)
        if self._rtl_phase == "descend":
            if truth.altitude_m > descend_alt + 0.5:
                vn, ve, vd, _ = goto_velocity(here, (*home, descend_alt), cruise, up, down)
                self.vehicle.set_velocity_ned(vn, ve, vd, None)
                return []
            self._rtl_phase = "loiter"
            self._rtl_loiter_since_s = clock.sim_s
            self.vehicle.set_position_ned(home[0], home[1], descend_alt, None)
        if self._rtl_phase == "loiter":
            delay_s = self.params["RTL_LAND_DELAY"]
            since = self._rtl_loiter_since_s if self._rtl_loiter_since_s is not None else 0.0
            if delay_s < 0 or clock.sim_s - since < delay_s:
                return []
            self._rtl_phase = "land"
            self.vehicle.land()
        return []

    def _mission_step(self, truth: Any) -> list[Reply]:
        out: list[Reply] = []
        items = self.mission.items
        here = (truth.north_m, truth.east_m, truth.altitude_m)
        tgt = self._mission_target
        if tgt is None:
            tgt = self._next_target(here)
            if tgt is None:
                return self._mission_done()
            self._mission_target = tgt
            if tgt.kind == "takeoff" or (truth.landed and tgt.kind != "land"):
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
                return out
            if tgt.kind == "land":
                self.vehicle.land()
            if tgt.kind == "rtl":
                self._enter_mode(FlightMode.RTL)
                return out
        if tgt.kind == "takeoff":
            if abs(truth.altitude_m - tgt.altitude_m) < 0.5 or truth.phase.name == "HOLD":
                out += self._reached(tgt)
            return out
        if tgt.kind == "land":
            return out  # landing; auto-disarm ends the mission
        dist = math.hypot(tgt.north_m - here[0], tgt.east_m - here[1])
        speed = self._mission_speed_m_s or self.params["MPC_XY_CRUISE"]
        if dist <= tgt.acceptance_m and abs(truth.altitude_m - tgt.altitude_m) < 1.5:
            if tgt.kind == "loiter":
                self.vehicle.set_position_ned(tgt.north_m, tgt.east_m, tgt.altitude_m, None)
                return out
            last = tgt.seq >= len(items) - 1
            out += self._reached(tgt)
            if last:
                self.vehicle.set_position_ned(tgt.north_m, tgt.east_m, tgt.altitude_m, None)
            return out
        vn, ve, vd, yaw = goto_velocity(
            here, (tgt.north_m, tgt.east_m, tgt.altitude_m), speed,
            self.params["MPC_Z_VEL_MAX_UP"], self.params["MPC_Z_VEL_MAX_DN"],
        )  # fmt: skip
        self.vehicle.set_velocity_ned(vn, ve, vd, yaw)
        return out

    def _next_target(self, here: tuple[float, float, float]) -> Target | None:
        items = self.mission.items
        while self.mission.current_seq < len(items):
            it = items[self.mission.current_seq]
            if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                self._mission_speed_m_s = float(it.param2)
            tgt = item_target(
                it, self.config.origin.to_local, self.config.origin.ground_amsl_m, here,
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
            (None, self.mission.mission_current(self._mission_state())),
        ]

    def _mission_done(self) -> list[Reply]:
        self._set_mode(FlightMode.HOLD)
        self.vehicle.hold()
        self.mission.current_seq = max(len(self.mission.items) - 1, 0)
        return [
            (None, self._statustext(mavlink.MAV_SEVERITY_INFO, "Mission finished, holding")),
            (None, self.mission.mission_current(self._mission_state())),
        ]

    def _mission_state(self) -> int:
        if not self.mission.items:
            return mavlink.MISSION_STATE_NO_MISSION
        if self.mode is FlightMode.MISSION:
            return mavlink.MISSION_STATE_ACTIVE
        if self.mission.current_seq >= len(self.mission.items) - 1 and self.mission.current_seq > 0:
            return mavlink.MISSION_STATE_COMPLETE
        return mavlink.MISSION_STATE_NOT_STARTED

    def _mission_changed(self, uploader_link: int) -> list[Reply]:
        """Unsolicited MISSION_ACK to every other link (MAVSDK's mission-changed)."""
        self._mission_target = None
        if self.mode is FlightMode.MISSION and self.armed:
            self._enter_mode(FlightMode.HOLD)
        out: list[Reply] = []
        for link, peer in self.peers.items():
            if link != uploader_link:
                ack = self.mav.mission_ack_encode(peer.sysid, peer.compid, 0, 0)
                out.append((link, ack))
        return out

    # ------------------------------------------------------------------ offboard
    def _apply_setpoint(self) -> None:
        sp = self._setpoint
        if sp is None or not self.armed:
            return
        if sp.kind == "velocity":
            self.vehicle.set_velocity_ned(*sp.values, sp.yaw_rad, sp.yaw_rate_rad_s)
        else:
            self.vehicle.set_position_ned(*sp.values, sp.yaw_rad)

    def _on_setpoint(self, msg: Any) -> list[Reply]:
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
            self.counters.bad_setpoint += 1
            return []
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
            self.counters.bad_setpoint += 1
            return []
        if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
            psi = self.vehicle.state.yaw_rad
            c, s = math.cos(psi), math.sin(psi)
            vals = (c * vals[0] - s * vals[1], s * vals[0] + c * vals[1], vals[2])
            if vel_ignored:
                st = self.vehicle.state
                vals = (st.north_m + vals[0], st.east_m + vals[1], st.altitude_m - vals[2])
        elif vel_ignored:
            vals = (vals[0] + self.home_north_m, vals[1] + self.home_east_m, -vals[2])
        kind = "position" if vel_ignored else "velocity"
        self._setpoint = _Setpoint(kind, vals, yaw, rate, self.clock.wall_s)
        if self.mode is FlightMode.OFFBOARD:
            self._apply_setpoint()
        return []

    # ------------------------------------------------------------------ incoming
    def handle(self, msg: Any, link: int, clock: Clock) -> list[Reply]:
        """Process one decoded message from ``link``; returns the replies."""
        self.clock = clock
        self.counters.received += 1
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is None:
            self.counters.unknown += 1
            return []
        target_sys = getattr(msg, "target_system", None)
        if target_sys is not None and target_sys not in (0, SYSTEM_ID):
            self.counters.not_for_us += 1
            return []
        target_comp = getattr(msg, "target_component", None)
        if target_comp is not None and target_comp not in (0, COMPONENT_ID) and kind != "PING":
            self.counters.not_for_us += 1
            return []
        return handler(self, msg, link)

    def _on_heartbeat(self, msg: Any, link: int) -> list[Reply]:
        src = msg.get_srcSystem()
        if (src, msg.get_srcComponent()) == (SYSTEM_ID, COMPONENT_ID):
            return []  # our own heartbeat echoed back
        self.peers[link] = _Peer(src, msg.get_srcComponent(), msg.type, self.clock.wall_s)
        return []

    def _on_ping(self, msg: Any, link: int) -> list[Reply]:
        if msg.target_system != 0:
            return []  # a reply to someone else's ping
        ping = self.mav.ping_encode(
            msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [(link, ping)]

    def _on_timesync(self, msg: Any, link: int) -> list[Reply]:
        if msg.tc1 != 0:
            return []
        return [(link, self.mav.timesync_encode(int(self.clock.wall_s * 1e9), msg.ts1))]

    def _on_set_mode(self, msg: Any, link: int) -> list[Reply]:
        mode = mode_from_custom(msg.custom_mode)
        result, why = (DENIED, "unknown mode") if mode is None else self._try_mode(mode)
        return self._ack_reply(msg, link, mavlink.MAVLINK_MSG_ID_SET_MODE, result, why)

    def _on_command_long(self, msg: Any, link: int) -> list[Reply]:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(msg, link, msg.command, p, is_int=False)

    def _on_command_int(self, msg: Any, link: int) -> list[Reply]:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        return self._command(msg, link, msg.command, p, is_int=True)

    def _ack_reply(self, msg: Any, link: int, command: int, result: int, why: str) -> list[Reply]:
        if result != ACCEPTED:
            self.counters.refused_commands += 1
        ack = self.mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        out: list[Reply] = [(link, ack)]
        if why:
            sev = mavlink.MAV_SEVERITY_WARNING if result != ACCEPTED else mavlink.MAV_SEVERITY_INFO
            out.append((link, self._statustext(sev, why)))
        if self._status_dirty:
            self._status_dirty = False
            out.append((None, self._heartbeat()))
        return out

    def _command(
        self, msg: Any, link: int, command: int, p: tuple[float, ...], is_int: bool
    ) -> list[Reply]:
        fn = _COMMANDS.get(command)
        extra: list[Reply] = []
        if fn is None:
            result, why = UNSUPPORTED, ""
        else:
            was_offboard = self.mode is FlightMode.OFFBOARD
            result, why, extra = fn(self, p)
            if not was_offboard and self.mode is FlightMode.OFFBOARD:  # who starts it commands
                self.arbiter.claim(self._source(msg, link), self.clock.wall_s)
        return self._ack_reply(msg, link, command, result, why) + [
            (link if lk == -1 else lk, m) for lk, m in extra
        ]

    # -- commands: each returns (MAV_RESULT, reason, extra replies with link -1 = asker)
    def _cmd_arm(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if p[0] == 1.0:
            if self.armed:
                return ACCEPTED, "", []
            why = self.prearm_failure() if p[1] != FORCE_MAGIC else None
            if self.crashed:
                why = self.prearm_failure()
            if why is not None:
                return TEMPORARILY_REJECTED, f"Arming denied: {why}", []
            self.armed = True
            self._airborne_since_arm = False
            self._status_dirty = True
            s = self.snapshot
            if s is not None and s.truth.landed:  # type: ignore[attr-defined]
                self.home_north_m, self.home_east_m = s.est_north_m, s.est_east_m
            return ACCEPTED, "", [(None, self._home_position())]
        if p[0] == 0.0:
            if not self.armed:
                return ACCEPTED, "", []
            landed = self.vehicle.state.landed
            if not landed and p[1] != FORCE_MAGIC:
                return TEMPORARILY_REJECTED, "Disarming denied: not landed", []
            if not landed:
                return ACCEPTED, "", self._crash("forced disarm in air: flight terminated")
            self._disarm("commanded")
            return ACCEPTED, "", []
        return DENIED, "arm: param1 must be 0 or 1", []

    def _cmd_takeoff(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        result, why = self._takeoff(p[6])
        return result, why, []

    def _cmd_land(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        del p
        if self.crashed:
            return TEMPORARILY_REJECTED, "crashed", []
        self._enter_mode(FlightMode.LAND)
        return ACCEPTED, "", []

    def _cmd_rtl(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        del p
        result, why = self._try_mode(FlightMode.RTL)
        return result, why, []

    def _cmd_set_mode(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not all(math.isfinite(v) for v in p[:3]) or not int(p[0]) & 1:
            return DENIED, "DO_SET_MODE: needs custom mode (p1 bit 0) and main/sub", []
        mode = mode_from_main_sub(int(p[1]), int(p[2]))
        if mode is None:
            return DENIED, f"DO_SET_MODE: mode {int(p[1])}/{int(p[2])} not supported", []
        result, why = self._try_mode(mode)
        return result, why, []

    def _cmd_mission_start(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        first = p[0]
        if math.isfinite(first) and first >= 0 and not self.mission.set_current(int(first)):
            return DENIED, "MISSION_START: first item out of range", []
        result, why = self._try_mode(FlightMode.MISSION)
        return result, why, []

    def _cmd_set_current(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not math.isfinite(p[0]) or not self.mission.set_current(int(p[0])):
            return DENIED, "DO_SET_MISSION_CURRENT: no such item", []
        self._mission_target = None
        return ACCEPTED, "", [(None, self.mission.mission_current(self._mission_state()))]

    def _cmd_change_speed(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not (math.isfinite(p[1]) and 0 < p[1] <= 20.0):
            return DENIED, "DO_CHANGE_SPEED: speed must be in (0, 20] m/s", []
        self._mission_speed_m_s = float(p[1])
        return ACCEPTED, "", []

    def _cmd_reposition(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            return DENIED, "DO_REPOSITION: bad latitude/longitude", []
        if not self.armed or self.vehicle.state.landed:
            return TEMPORARILY_REJECTED, "DO_REPOSITION: not flying", []
        n, e = self.config.origin.to_local(lat, lon)
        alt_m = (
            alt - self.config.origin.ground_amsl_m
            if math.isfinite(alt)
            else self.vehicle.state.altitude_m
        )
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else None
        self._set_mode(FlightMode.HOLD)
        self.vehicle.set_position_ned(n, e, max(alt_m, 0.5), yaw)
        return ACCEPTED, "", []

    def _cmd_set_interval(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            return DENIED, "", []
        if not self.streams.set_interval_us(int(p[0]), p[1]):
            return DENIED, "", []
        return ACCEPTED, "", []

    def _cmd_get_interval(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not math.isfinite(p[0]) or not self.streams.supports(int(p[0])):
            return DENIED, "", []
        mid = int(p[0])
        return (
            ACCEPTED,
            "",
            [(-1, self.mav.message_interval_encode(mid, self.streams.interval_us(mid)))],
        )

    def _cmd_request_message(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if not math.isfinite(p[0]):
            return DENIED, "", []
        msgs = self._stream_message(int(p[0]), requested=True)
        if not msgs:
            return DENIED, "", []
        return ACCEPTED, "", [(-1, m) for m in msgs]

    def _cmd_capabilities(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        del p
        return ACCEPTED, "", [(-1, self._autopilot_version())]

    def _cmd_get_home(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        del p
        if not self.home_set:
            return TEMPORARILY_REJECTED, "", []
        return ACCEPTED, "", [(-1, self._home_position())]

    def _cmd_reboot(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if p[0] != 1.0:
            return DENIED, "only p1=1 (reboot autopilot) is supported", []
        if self.armed:
            return TEMPORARILY_REJECTED, "reboot: disarm first", []
        self.crashed = False
        self._set_mode(FlightMode.HOLD)
        self._status_dirty = True
        return ACCEPTED, "rebooted: crash state cleared", []

    def _cmd_inject_failure(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        """MAV_CMD_INJECT_FAILURE (see :mod:`autopilot.faults`); needs SYS_FAILURE_EN 1."""
        if int(self.params["SYS_FAILURE_EN"]) != 1:
            return DENIED, "failure injection disabled (SYS_FAILURE_EN 0)", []
        verdict, why = self.faults.inject(p[0], p[1], p[2])
        if verdict != "accepted":
            return (UNSUPPORTED if verdict == "unsupported" else DENIED), why, []
        extra: list[Reply] = [(None, self._statustext(mavlink.MAV_SEVERITY_WARNING, why))]
        if self.faults.failure(fl.MOTOR) == fl.OFF and self.armed and not self.vehicle.state.landed:
            extra += self._crash("motor failure: the vehicle fell and crashed")
        return ACCEPTED, "", extra

    def _cmd_terminate(self, p: tuple[float, ...]) -> tuple[int, str, list[Reply]]:
        if p[0] < 0.5 or not math.isfinite(p[0]):
            return ACCEPTED, "", []
        if not self.armed:
            return ACCEPTED, "", []
        return ACCEPTED, "", self._crash("flight termination")

    # -- parameters (autopilot.param_protocol)
    def _on_param_request_list(self, msg: Any, link: int) -> list[Reply]:
        return self.param_protocol.handle_request_list(msg, link)

    def _on_param_request_read(self, msg: Any, link: int) -> list[Reply]:
        return self.param_protocol.handle_request_read(msg, link)

    def _on_param_set(self, msg: Any, link: int) -> list[Reply]:
        return self.param_protocol.handle_set(msg, link)

    def _param_changed(self, name: str) -> None:
        if name in ("SIM_RNG_RATE", "SIM_POS_RATE"):
            self._apply_rate_params()

    def _apply_rate_params(self) -> None:
        self.streams.set_rate_hz([tm.DISTANCE_SENSOR], self.params["SIM_RNG_RATE"])
        self.streams.set_rate_hz(
            [tm.ATTITUDE, tm.LOCAL_POSITION_NED, tm.GLOBAL_POSITION_INT],
            self.params["SIM_POS_RATE"],
        )

    # -- mission messages
    def _on_mission_count(self, msg: Any, link: int) -> list[Reply]:
        return self.mission.handle_count(msg, link, self.clock.wall_s)

    def _on_mission_item(self, msg: Any, link: int) -> list[Reply]:
        return self.mission.handle_item(msg, link, self.clock.wall_s)

    def _on_mission_request_list(self, msg: Any, link: int) -> list[Reply]:
        return self.mission.handle_request_list(msg, link)

    def _on_mission_request(self, msg: Any, link: int) -> list[Reply]:
        return self.mission.handle_request(msg, link)

    def _on_mission_clear_all(self, msg: Any, link: int) -> list[Reply]:
        if self.mode is FlightMode.MISSION and self.armed:
            self._enter_mode(FlightMode.HOLD)
        return self.mission.handle_clear_all(msg, link)

    def _on_mission_set_current(self, msg: Any, link: int) -> list[Reply]:
        if self.mission.set_current(msg.seq):
            self._mission_target = None
        return [(link, self.mission.mission_current(self._mission_state()))]

    def _on_mission_ack(self, msg: Any, link: int) -> list[Reply]:
        del msg, link
        return []

    @staticmethod
    def _source(msg: Any, link: int) -> Source:
        """Who sent ``msg``: link, ids and the peer address the transport saw (if any)."""
        return (link, msg.get_srcSystem(), msg.get_srcComponent(), getattr(msg, "src_addr", None))

    def _admit_setpoint(self, msg: Any, link: int, claim: bool = True) -> list[Reply] | None:
        """None when ``msg``'s source may command; else the (maybe empty) refusal replies."""
        window = max(self.params["COM_OF_LOSS_T"], 0.5)
        ok, warn = self.arbiter.admit(
            self._source(msg, link), self.clock.wall_s, self.mode is FlightMode.OFFBOARD,
            window, claim,
        )  # fmt: skip
        if ok:
            return None
        self.counters.foreign_setpoints += 1
        if warn is None:
            return []
        return [(None, self._statustext(mavlink.MAV_SEVERITY_WARNING, warn))]

    def _on_setpoint_msg(self, msg: Any, link: int) -> list[Reply]:
        refused = self._admit_setpoint(msg, link)
        return self._on_setpoint(msg) if refused is None else refused

    def _on_unflown_setpoint(self, msg: Any, link: int) -> list[Reply]:
        """SET_POSITION_TARGET_GLOBAL_INT / SET_ATTITUDE_TARGET: setpoints not flown here.

        A second commander sending them is still refused and reported.
        """
        refused = self._admit_setpoint(msg, link, claim=False)
        if refused is None:
            self.counters.unknown += 1
            return []
        return refused

    # ------------------------------------------------------------------ outgoing
    def _statustext(self, severity: int, text: str) -> mavlink.MAVLink_message:
        return self.mav.statustext_encode(severity, text.encode()[:50])

    def _time_boot_ms(self) -> int:
        return int(self.clock.sim_s * 1000.0) & 0xFFFFFFFF

    def _heartbeat(self) -> mavlink.MAVLink_message:
        return self.mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode(self.armed),
            self.mode.custom_mode, self.system_status, 3,
        )  # fmt: skip

    def _home_position(self) -> mavlink.MAVLink_message:
        o = self.config.origin
        lat, lon, amsl = o.to_geodetic(self.home_north_m, self.home_east_m, 0.0)
        return self.mav.home_position_encode(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
            0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(self.clock.sim_s * 1e6),
        )  # fmt: skip

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        return self.mav.autopilot_version_encode(
            _CAPABILITIES, _FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, 0x5549_4156_0001,
        )  # fmt: skip

    def _landed_state(self) -> int:
        s = self.snapshot
        if s is None or s.truth.landed:  # type: ignore[attr-defined]
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        phase = s.truth.phase.name  # type: ignore[attr-defined]
        if phase == "TAKEOFF":
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if phase == "LANDING":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def _stream_message(
        self, msg_id: int, requested: bool = False
    ) -> list[mavlink.MAVLink_message]:
        """The message(s) of one stream now; [] when it cannot be produced."""
        s = self.snapshot
        mav = self.mav
        if msg_id == tm.HEARTBEAT:
            return [self._heartbeat()]
        if msg_id == tm.AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if msg_id == tm.HOME_POSITION:
            return [self._home_position()] if self.home_set else []
        if msg_id == tm.MISSION_CURRENT:
            return [self.mission.mission_current(self._mission_state())]
        if msg_id == tm.EXTENDED_SYS_STATE:
            return [mav.extended_sys_state_encode(0, self._landed_state())]
        if msg_id == tm.GPS_GLOBAL_ORIGIN:
            o = self.config.origin
            lat, lon, amsl = o.to_geodetic(self.home_north_m, self.home_east_m, 0.0)
            return [mav.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), int(amsl * 1e3))]
        if s is None:
            return []
        truth: Any = s.truth
        tb = self._time_boot_ms()
        if msg_id == tm.SYS_STATUS:
            health = _SENSORS
            if not s.gps_fix:
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            if not s.estimator_converged:
                health &= ~mavlink.MAV_SYS_STATUS_AHRS
            if self.prearm_failure() is not None and not self.armed:
                health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if not s.range_finder_ok:
                health &= ~mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
            if self.failsafe.outside_fence:
                health &= ~mavlink.MAV_SYS_STATUS_GEOFENCE
            bat = self.battery_remaining()
            volt_mv, cur_ca = _battery_electrics(s, bat)
            return [
                mav.sys_status_encode(
                    _SENSORS,
                    _SENSORS,
                    health,
                    200,
                    volt_mv,
                    cur_ca,
                    int(round(100 * bat)),
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                )  # fmt: skip
            ]
        if msg_id == tm.BATTERY_STATUS:
            bat = self.battery_remaining()
            volt_mv, cur_ca = _battery_electrics(s, bat)
            cells = [volt_mv // 4] * 4 + [65535] * 6
            used = -1 if s.battery is None else int(round(s.battery.consumed_mah))
            state = 1 + int(self.failsafe.battery_level_of(bat))  # MAV_BATTERY_CHARGE_STATE
            return [
                mav.battery_status_encode(
                    0, 1, 3, 2500, cells, cur_ca, used, -1, int(round(100 * bat)), 0, state
                )
            ]
        if msg_id == tm.ATTITUDE:
            return [
                mav.attitude_encode(
                    tb,
                    truth.roll_rad,
                    truth.pitch_rad,
                    s.est_yaw_rad,
                    truth.roll_rate_rad_s,
                    truth.pitch_rate_rad_s,
                    truth.yaw_rate_rad_s,
                )  # fmt: skip
            ]
        vn, ve, vd = s.est_velocity_ned_m_s
        if msg_id in (tm.LOCAL_POSITION_NED, tm.GLOBAL_POSITION_INT) and not self.position_valid():
            return []  # PX4 publishes no position it does not have
        if msg_id in (tm.DISTANCE_SENSOR, tm.OBSTACLE_DISTANCE) and not s.range_finder_ok:
            return []
        if msg_id == tm.LOCAL_POSITION_NED:
            ln, le = self._local(s.est_north_m, s.est_east_m)
            return [mav.local_position_ned_encode(tb, ln, le, -s.est_altitude_m, vn, ve, vd)]
        if msg_id == tm.GLOBAL_POSITION_INT:
            lat, lon, amsl = self.config.origin.to_geodetic(
                s.est_north_m, s.est_east_m, s.est_altitude_m
            )
            hdg = int(round(math.degrees(s.est_yaw_rad) * 100)) % 36000
            return [
                mav.global_position_int_encode(
                    tb,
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
        if msg_id == tm.GPS_RAW_INT:
            lat, lon, amsl = self.config.origin.to_geodetic(
                s.gps_north_m, s.gps_east_m, s.gps_altitude_m
            )
            gvn, gve, _gvd = s.gps_velocity_ned_m_s
            cog = int(round(math.degrees(math.atan2(gve, gvn)) * 100)) % 36000
            return [
                mav.gps_raw_int_encode(
                    int(self.clock.sim_s * 1e6),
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
        if msg_id == tm.DISTANCE_SENSOR:
            return tm.distance_sensor_messages(
                mav, tb, np.asarray(s.ranges_m), np.asarray(s.beam_offsets_rad), s.range_max_m
            )
        if msg_id == tm.OBSTACLE_DISTANCE:
            return [
                tm.obstacle_distance_message(
                    mav,
                    int(self.clock.sim_s * 1e6),
                    np.asarray(s.ranges_m),
                    np.asarray(s.beam_offsets_rad),
                    s.range_max_m,
                )  # fmt: skip
            ]
        del requested
        return []


def _battery_electrics(s: VehicleSnapshot, remaining: float) -> tuple[int, int]:
    """(voltage mV, current cA) of SYS_STATUS / BATTERY_STATUS.

    From the battery model when the snapshot has its reading; else the 4S pack's linear
    voltage of the charge and a nominal 5 A.
    """
    if s.battery is not None:
        return int(round(s.battery.voltage_v * 1000)), int(round(s.battery.current_a * 100))
    return int(14800 + 2000 * remaining), 500


def _cm(v_m_s: float) -> int:
    return int(min(max(round(v_m_s * 100.0), -32768), 32767))


_HANDLERS = {
    "HEARTBEAT": Endpoint._on_heartbeat,
    "PING": Endpoint._on_ping,
    "TIMESYNC": Endpoint._on_timesync,
    "SET_MODE": Endpoint._on_set_mode,
    "COMMAND_LONG": Endpoint._on_command_long,
    "COMMAND_INT": Endpoint._on_command_int,
    "PARAM_REQUEST_LIST": Endpoint._on_param_request_list,
    "PARAM_REQUEST_READ": Endpoint._on_param_request_read,
    "PARAM_SET": Endpoint._on_param_set,
    "MISSION_COUNT": Endpoint._on_mission_count,
    "MISSION_ITEM_INT": Endpoint._on_mission_item,
    "MISSION_ITEM": Endpoint._on_mission_item,
    "MISSION_REQUEST_LIST": Endpoint._on_mission_request_list,
    "MISSION_REQUEST_INT": Endpoint._on_mission_request,
    "MISSION_REQUEST": Endpoint._on_mission_request,
    "MISSION_CLEAR_ALL": Endpoint._on_mission_clear_all,
    "MISSION_SET_CURRENT": Endpoint._on_mission_set_current,
    "MISSION_ACK": Endpoint._on_mission_ack,
    "SET_POSITION_TARGET_LOCAL_NED": Endpoint._on_setpoint_msg,
    "SET_POSITION_TARGET_GLOBAL_INT": Endpoint._on_unflown_setpoint,
    "SET_ATTITUDE_TARGET": Endpoint._on_unflown_setpoint,
}

#: Message ids :meth:`Endpoint.handle` acts on (the transport decodes only these).
HANDLED_MESSAGE_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _HANDLERS)

_COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Endpoint._cmd_arm,
    mavlink.MAV_CMD_NAV_TAKEOFF: Endpoint._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: Endpoint._cmd_land,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: Endpoint._cmd_rtl,
    mavlink.MAV_CMD_DO_SET_MODE: Endpoint._cmd_set_mode,
    mavlink.MAV_CMD_MISSION_START: Endpoint._cmd_mission_start,
    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT: Endpoint._cmd_set_current,
    mavlink.MAV_CMD_DO_CHANGE_SPEED: Endpoint._cmd_change_speed,
    mavlink.MAV_CMD_DO_REPOSITION: Endpoint._cmd_reposition,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: Endpoint._cmd_set_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: Endpoint._cmd_get_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: Endpoint._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Endpoint._cmd_capabilities,
    mavlink.MAV_CMD_GET_HOME_POSITION: Endpoint._cmd_get_home,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: Endpoint._cmd_reboot,
    mavlink.MAV_CMD_DO_FLIGHTTERMINATION: Endpoint._cmd_terminate,
    mavlink.MAV_CMD_INJECT_FAILURE: Endpoint._cmd_inject_failure,
}

__all__ = ["Clock", "Endpoint", "EndpointConfig", "MissionItem", "Reply", "VehicleSnapshot"]
