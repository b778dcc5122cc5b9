"""The PX4-compatible MAVLink protocol core: (message, vehicle state, time) → replies.

:class:`Endpoint` is the composition PX4's modules make, routing each message to the
collaborator that owns it, as PX4 splits them:

* :mod:`autopilot.commander`: arming with pre-arm checks, flight modes, the commands that
  arm, switch modes, start, land, return, reboot, terminate, inject failures; the crash
  state; executing the failsafe decisions of :mod:`autopilot.failsafe` (offboard loss,
  geofence, ground-station link loss, position loss, battery); one offboard commander at
  a time (a second source's setpoints are refused and reported by STATUSTEXT);
* :mod:`autopilot.navigator`: flying the autonomous modes (Takeoff, Hold, Land, Mission,
  RTL) and the navigation commands; the mission protocol itself is
  :mod:`autopilot.mission`;
* :mod:`autopilot.offboard`: offboard setpoints, decoded, kept and flown in Offboard;
* :mod:`autopilot.manual`: Position mode flown from a ground station's MANUAL_CONTROL;
* :mod:`autopilot.param_protocol` over :mod:`autopilot.params`: the parameter protocol;
* :mod:`autopilot.reports`: the outgoing messages and the stream commands;
  :mod:`autopilot.faults` holds the injected failures.

They share one :class:`~autopilot.status.VehicleStatus` (mode, arming, crash, home, the
newest snapshot and clock). The endpoint does no I/O and reads no clock: the caller passes

* each decoded incoming message with the id of the link it came in on to :meth:`handle`,
* the latest :class:`~autopilot.snapshot.VehicleSnapshot` and :class:`Clock` to :meth:`tick`,

and sends the returned :data:`Reply` pairs ``(link, message)``; link ``None`` means every
link. Messages are built with a pymavlink codec used only as a factory; the transport packs
them with its own per-link codec (sequence numbers, signing).

The vehicle (an ``fdm.multirotor.Multirotor``) is injected and commanded in the world
frame; its controller (and Mission/RTL guidance) closes the loops on the true state,
while everything reported (positions, heading, home) comes from the estimate. MAVLink's
local frame (LOCAL_POSITION_NED, offboard setpoints) has its origin at home, as PX4's EKF
origin is where the vehicle booted.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot import faults as fl
from autopilot import telemetry as tm
from autopilot.commander import Commander, OffboardArbiter, Source
from autopilot.failsafe import Failsafe
from autopilot.manual import ManualControl
from autopilot.mission import MissionItem, MissionProtocol, Reply
from autopilot.modes import FlightMode, mode_from_custom
from autopilot.navigator import Navigator
from autopilot.offboard import Offboard
from autopilot.param_protocol import ParamProtocol
from autopilot.params import ParamTable
from autopilot.reports import Reports
from autopilot.reports import system_status as reports_system_status
from autopilot.snapshot import Clock, GeoOrigin, VehicleSnapshot
from autopilot.status import (
    ACCEPTED,
    DENIED,
    UNSUPPORTED,
    StatusField,
    VehicleStatus,
    statustext,
)

SYSTEM_ID = 1
COMPONENT_ID = 1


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
    bad_sticks: int = 0  # MANUAL_CONTROL with out-of-range values


class Endpoint:
    """The protocol core (see the module docstring). ``vehicle`` is a ``Multirotor``."""

    def __init__(
        self, vehicle: Any, config: EndpointConfig, params: ParamTable | None = None
    ) -> None:
        self.vehicle = vehicle
        self.config = config
        self.params = params or ParamTable()
        self.mav = mavlink.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self.status = VehicleStatus(config.home_north_m, config.home_east_m)
        self.streams = tm.StreamScheduler()
        self.mission = MissionProtocol(self.mav, self._mission_changed)
        self.counters = Counters()
        self.peers: dict[int, _Peer] = {}
        self.failsafe = Failsafe(self.params, config.world_bounds_m)
        self.faults = fl.FaultInjector()
        self.param_protocol = ParamProtocol(
            self.mav, self.params, self._statustext, self._param_changed
        )
        self.offboard = Offboard(vehicle, self.status)
        self.manual = ManualControl(vehicle, self.status, self.params)
        self.navigator = Navigator(
            vehicle, self.status, self.params, self.mav, self.mission, config.origin, self
        )
        self.commander = Commander(
            vehicle, self.status, self.params, self.mav, self.failsafe, self.faults,
            self.mission, self.navigator, self.offboard, self.manual, config.origin,
        )  # fmt: skip
        self.reports = Reports(
            self.mav, self.status, config.origin, self.streams, self.failsafe, self.commander,
            self.navigator.mission_current,
        )  # fmt: skip
        self._commands = {
            **self.commander.commands(),
            **self.navigator.commands(),
            **self.reports.commands(),
        }
        self._routes = self._message_routes()
        assert self._routes.keys() == set(_MESSAGES)
        self._apply_rate_params()

    def _message_routes(self) -> dict[str, Callable[[Any, int], list[Reply]]]:
        """Who handles each message of :data:`_MESSAGES`: ``(msg, link)`` → replies."""
        mission, params = self.mission, self.param_protocol

        def now(handler: Callable[[Any, int, float], list[Reply]]) -> Callable[..., list[Reply]]:
            return lambda msg, link: handler(msg, link, self.clock.wall_s)

        return {
            "HEARTBEAT": self._on_heartbeat,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "SET_MODE": self._on_set_mode,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": params.handle_request_list,
            "PARAM_REQUEST_READ": params.handle_request_read,
            "PARAM_SET": params.handle_set,
            "MISSION_COUNT": now(mission.handle_count),
            "MISSION_ITEM_INT": now(mission.handle_item),
            "MISSION_ITEM": now(mission.handle_item),
            "MISSION_REQUEST_LIST": mission.handle_request_list,
            "MISSION_REQUEST_INT": mission.handle_request,
            "MISSION_REQUEST": mission.handle_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "MISSION_ACK": lambda msg, link: [],
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_msg,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_unflown_setpoint,
            "SET_ATTITUDE_TARGET": self._on_unflown_setpoint,
            "MANUAL_CONTROL": self._on_manual_control,
        }

    # ------------------------------------------------------------------ state
    mode = StatusField[FlightMode]("mode")
    armed = StatusField[bool]("armed")
    crashed = StatusField[bool]("crashed")
    home_set = StatusField[bool]("home_set")
    home_north_m = StatusField[float]("home_north_m")
    home_east_m = StatusField[float]("home_east_m")
    snapshot = StatusField["VehicleSnapshot | None"]("snapshot")
    clock = StatusField[Clock]("clock")
    _status_dirty = StatusField[bool]("changed")

    @property
    def arbiter(self) -> OffboardArbiter:
        """Who may send offboard setpoints (the commander's)."""
        return self.commander.arbiter

    @property
    def system_status(self) -> int:
        """MAV_STATE: EMERGENCY after a crash, ACTIVE when armed, else STANDBY."""
        return reports_system_status(self.status)

    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None when the pre-arm checks pass."""
        return self.commander.prearm_failure()

    def position_valid(self) -> bool:
        """Whether the estimate has a horizontal position (see :mod:`autopilot.failsafe`)."""
        return self.commander.position_valid()

    def battery_remaining(self) -> float:
        """Charge fraction 0..1: the battery model's, else the vehicle's own."""
        return self.commander.battery_remaining()

    # -- the navigator's mode requests go to the commander (see navigator.ModeSwitch)
    def set_mode(self, mode: FlightMode) -> None:
        """Switch mode without commanding the vehicle."""
        self.commander.set_mode(mode)

    def enter_mode(self, mode: FlightMode) -> None:
        """Switch mode and give the vehicle the matching command (when armed)."""
        self.commander.enter_mode(mode)

    # ------------------------------------------------------------------ tick
    def tick(self, snapshot: VehicleSnapshot, clock: Clock) -> list[Reply]:
        """Advance the state machines with the newest vehicle state; telemetry due now."""
        self.status.snapshot, self.status.clock = snapshot, clock
        out = self.commander.check_home()
        if snapshot.collided and not self.status.crashed:
            out += self.commander.crash("collision with a building: vehicle crashed")
        if self.status.armed:
            out += self._flight_logic(snapshot.truth)
        out += self.mission.tick(clock.wall_s)
        due = self.streams.due(
            clock.wall_s, clock.sim_s if self.config.streams_on_sim_clock else None
        )
        if self.status.changed:  # the extra heartbeat of a mode/arm/state change
            self.status.changed = False
            out.append((None, self.reports.heartbeat()))
            due = [m for m in due if m != tm.HEARTBEAT]
        for msg_id in due:
            out += [(None, m) for m in self.reports.stream_message(msg_id)]
        return out

    def _flight_logic(self, truth: Any) -> list[Reply]:
        """One armed control period: landing, the active mode's flight, the failsafes."""
        out = self.commander.detect_landing(truth, self.status.clock.sim_s)
        if not self.status.armed:
            return out  # auto-disarmed after landing
        out += self.navigator.step(truth, self.status.clock)
        if self.status.mode is FlightMode.POSCTL:
            self.manual.fly()  # the sticks are body-frame: follow the heading
        return out + self.commander.failsafe_checks(truth, self._gcs_heartbeats())

    def _gcs_heartbeats(self) -> Iterator[float]:
        """Wall times of the ground stations' last heartbeats."""
        return (
            p.last_heartbeat_wall_s for p in self.peers.values()
            if p.mav_type == mavlink.MAV_TYPE_GCS
        )  # fmt: skip

    def _mission_changed(self, uploader_link: int) -> list[Reply]:
        """Unsolicited MISSION_ACK to every other link (MAVSDK's mission-changed)."""
        self.navigator.mission_changed()
        out: list[Reply] = []
        for link, peer in self.peers.items():
            if link != uploader_link:
                ack = self.mav.mission_ack_encode(peer.sysid, peer.compid, 0, 0)
                out.append((link, ack))
        return out

    # ------------------------------------------------------------------ incoming
    def handle(self, msg: Any, link: int, clock: Clock) -> list[Reply]:
        """Process one decoded message from ``link``; returns the replies."""
        self.status.clock = clock
        self.counters.received += 1
        kind = msg.get_type()
        handler = self._routes.get(kind)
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
        return handler(msg, link)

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
        result, why = (DENIED, "unknown mode") if mode is None else self.commander.try_mode(mode)
        return self._ack_reply(msg, link, mavlink.MAVLINK_MSG_ID_SET_MODE, result, why)

    def _on_command_long(self, msg: Any, link: int) -> list[Reply]:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return self._command(msg, link, msg.command, p)

    def _on_command_int(self, msg: Any, link: int) -> list[Reply]:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        return self._command(msg, link, msg.command, p)

    def _command(self, msg: Any, link: int, command: int, p: tuple[float, ...]) -> list[Reply]:
        """Run the command's handler (its owner's); COMMAND_ACK, reason, extra replies."""
        fn = self._commands.get(command)
        extra: list[Reply] = []
        if fn is None:
            result, why = UNSUPPORTED, ""
        else:
            was_offboard = self.mode is FlightMode.OFFBOARD
            result, why, extra = fn(p)
            if not was_offboard and self.mode is FlightMode.OFFBOARD:  # who starts it commands
                self.arbiter.claim(self._source(msg, link), self.clock.wall_s)
        return self._ack_reply(msg, link, command, result, why) + [
            (link if lk == -1 else lk, m) for lk, m in extra
        ]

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
        if self.status.changed:
            self.status.changed = False
            out.append((None, self.reports.heartbeat()))
        return out

    # -- parameters (autopilot.param_protocol) and missions (autopilot.mission)
    def _param_changed(self, name: str) -> None:
        if name in ("SIM_RNG_RATE", "SIM_POS_RATE"):
            self._apply_rate_params()

    def _apply_rate_params(self) -> None:
        self.streams.set_rate_hz([tm.DISTANCE_SENSOR], self.params["SIM_RNG_RATE"])
        self.streams.set_rate_hz(
            [tm.ATTITUDE, tm.LOCAL_POSITION_NED, tm.GLOBAL_POSITION_INT],
            self.params["SIM_POS_RATE"],
        )

    def _on_mission_clear_all(self, msg: Any, link: int) -> list[Reply]:
        if self.mode is FlightMode.MISSION and self.armed:
            self.commander.enter_mode(FlightMode.HOLD)
        return self.mission.handle_clear_all(msg, link)

    def _on_mission_set_current(self, msg: Any, link: int) -> list[Reply]:
        self.navigator.set_current(msg.seq)
        return [(link, self.navigator.mission_current())]

    # -- offboard setpoints (autopilot.offboard; the commander admits their source)
    @staticmethod
    def _source(msg: Any, link: int) -> Source:
        """Who sent ``msg``: link, ids and the peer address the transport saw (if any)."""
        return (link, msg.get_srcSystem(), msg.get_srcComponent(), getattr(msg, "src_addr", None))

    def _admit_setpoint(self, msg: Any, link: int, claim: bool = True) -> list[Reply] | None:
        """None when ``msg``'s source may command; else the (maybe empty) refusal replies."""
        ok, refusal = self.commander.admit_setpoint(self._source(msg, link), claim)
        if ok:
            return None
        self.counters.foreign_setpoints += 1
        return refusal

    def _on_setpoint_msg(self, msg: Any, link: int) -> list[Reply]:
        refused = self._admit_setpoint(msg, link)
        if refused is not None:
            return refused
        if not self.offboard.receive(msg):
            self.counters.bad_setpoint += 1
        return []

    def _on_unflown_setpoint(self, msg: Any, link: int) -> list[Reply]:
        """SET_POSITION_TARGET_GLOBAL_INT / SET_ATTITUDE_TARGET: setpoints not flown here.

        A second commander sending them is still refused and reported.
        """
        refused = self._admit_setpoint(msg, link, claim=False)
        if refused is None:
            self.counters.unknown += 1
            return []
        return refused

    def _on_manual_control(self, msg: Any, link: int) -> list[Reply]:
        """MANUAL_CONTROL (its target field is ``target``): the sticks of Position mode."""
        del link
        if msg.target not in (0, SYSTEM_ID):
            self.counters.not_for_us += 1
        elif not self.manual.receive(msg):
            self.counters.bad_sticks += 1
        return []

    # ------------------------------------------------------------------ outgoing
    def _statustext(self, severity: int, text: str) -> mavlink.MAVLink_message:
        return statustext(self.mav, severity, text)

    def _stream_message(
        self, msg_id: int, requested: bool = False
    ) -> list[mavlink.MAVLink_message]:
        """The message(s) of one stream now (see :meth:`Reports.stream_message`)."""
        del requested
        return self.reports.stream_message(msg_id)


#: The messages :meth:`Endpoint.handle` acts on (routed by ``Endpoint._message_routes``).
_MESSAGES = (
    "HEARTBEAT", "PING", "TIMESYNC", "SET_MODE", "COMMAND_LONG", "COMMAND_INT",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    "MISSION_ACK",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET",
    "MANUAL_CONTROL",
)  # fmt: skip

#: Message ids :meth:`Endpoint.handle` acts on (the transport decodes only these).
HANDLED_MESSAGE_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in _MESSAGES)

__all__ = ["Clock", "Endpoint", "EndpointConfig", "MissionItem", "Reply", "VehicleSnapshot"]
