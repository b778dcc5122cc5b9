"""The commander: arming, flight modes, failsafe actions and who may command the vehicle.

PX4's commander module, as a collaborator of :class:`~autopilot.protocol.Endpoint`.
:class:`Commander` owns the pre-arm checks, arming and disarming (auto-disarm after
landing, ``COM_DISARM_LAND``), the crash state, the mode switches (refused with a reason
when a mode cannot fly now) and the execution of the failsafe decisions of
:class:`~autopilot.failsafe.Failsafe` (a mode switch, a warning or flight termination); it
answers the commands that arm, take off, land, return, switch modes, start the mission,
reboot, terminate and inject failures. The active mode is flown by the navigator
(:mod:`autopilot.navigator`), from offboard setpoints (:mod:`autopilot.offboard`) or from
the sticks (Position mode, :mod:`autopilot.manual`).

One commander at a time (:class:`OffboardArbiter`): a *source* is ``(link id, system id,
component id, peer address)``; the address is what the transport saw the datagram come
from (None where it does not tell, e.g. TCP or a test). The first source whose setpoint
arrives while no one commands (or that starts Offboard, see :meth:`OffboardArbiter.claim`)
becomes the commanding source. Setpoints from any
other source are refused while the commander holds the vehicle, and each refused source
is reported (a STATUSTEXT to every link, so both the ground station and the companions
see it) at most once per ``warn_every_s`` of wall time.

That source is released when Offboard ends (:meth:`OffboardArbiter.release`, called on
every mode change away from Offboard) or, outside Offboard, when its setpoints stop for longer than
the offboard-loss window (``COM_OF_LOSS_T``, at least 0.5 s). Pure: times are passed in.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot import faults as fl
from autopilot.failsafe import Failsafe, FailsafeAction, FailsafeEvent
from autopilot.mission import MissionProtocol, Reply
from autopilot.modes import FlightMode, mode_from_main_sub
from autopilot.params import ParamTable
from autopilot.reports import home_position_message
from autopilot.snapshot import GeoOrigin
from autopilot.status import (
    ACCEPTED,
    DENIED,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    CommandHandler,
    CommandResult,
    VehicleStatus,
    statustext,
)

if TYPE_CHECKING:
    from autopilot.manual import ManualControl
    from autopilot.navigator import Navigator
    from autopilot.offboard import Offboard

#: (link id, system id, component id, peer address or None)
Source = tuple[int, int, int, object]


def describe(source: Source) -> str:
    """Short text for a source: ``sys/comp:port``, or ``sys/comp Llink`` without an address.

    Short because a STATUSTEXT holds 50 characters.
    """
    link, sysid, compid, addr = source
    if isinstance(addr, tuple) and len(addr) == 2:
        return f"{sysid}/{compid}:{addr[1]}"
    return f"{sysid}/{compid} L{link}"


@dataclass
class OffboardArbiter:
    """Decides per setpoint whether its source is the commander (see the module docstring)."""

    warn_every_s: float = 1.0
    commander: Source | None = None
    last_setpoint_wall_s: float = float("-inf")
    refused: int = 0
    _warned_s: dict[Source, float] = field(default_factory=dict)

    def claim(self, source: Source, now_wall_s: float) -> None:
        """``source`` starts Offboard: it commands unless another source already does."""
        if self.commander is None:
            self.commander = source
            self.last_setpoint_wall_s = now_wall_s

    def release(self) -> None:
        """Offboard ended: the next setpoint source may command."""
        self.commander = None

    def admit(
        self,
        source: Source,
        now_wall_s: float,
        offboard: bool,
        window_s: float,
        claim: bool = True,
    ) -> tuple[bool, str | None]:
        """(accepted, warning or None) for a setpoint from ``source`` at ``now_wall_s``.

        ``offboard``: the vehicle is in Offboard now; ``window_s``: the setpoint-loss window;
        ``claim`` False (a setpoint type the endpoint does not fly): an accepted source does
        not become the commander, a foreign one is still refused and reported.
        """
        cmd = self.commander
        stale = now_wall_s - self.last_setpoint_wall_s > window_s
        if cmd is None or cmd == source or (not offboard and stale):
            if claim:
                self.commander = source
                self.last_setpoint_wall_s = now_wall_s
            return True, None
        self.refused += 1
        last = self._warned_s.get(source, float("-inf"))
        if now_wall_s - last < self.warn_every_s:
            return False, None
        self._warned_s[source] = now_wall_s
        return False, f"2nd commander {describe(source)} refused ({describe(cmd)})"


FORCE_MAGIC = 21196.0  # ARM_DISARM p2: force (disarm in air = flight termination)

#: Modes that need a horizontal position estimate (refused without one, as PX4).
_NEEDS_POSITION = frozenset(
    {FlightMode.MISSION, FlightMode.RTL, FlightMode.OFFBOARD, FlightMode.POSCTL}
)

#: The flight mode each failsafe action switches to (Descend flies as AUTO_LAND, as PX4).
_FAILSAFE_MODES = {
    FailsafeAction.HOLD: FlightMode.HOLD,
    FailsafeAction.RTL: FlightMode.RTL,
    FailsafeAction.LAND: FlightMode.LAND,
    FailsafeAction.DESCEND: FlightMode.LAND,
}


class Commander:
    """Arming, modes and failsafe actions (see the module docstring).

    ``vehicle`` is the ``Multirotor``; ``status`` the shared
    :class:`~autopilot.status.VehicleStatus`, whose mode, arming and crash state only the
    commander writes; ``navigator``, ``offboard`` and ``manual`` fly the modes it enters.
    """

    def __init__(
        self,
        vehicle: Any,
        status: VehicleStatus,
        params: ParamTable,
        mav: mavlink.MAVLink,
        failsafe: Failsafe,
        faults: fl.FaultInjector,
        mission: MissionProtocol,
        navigator: Navigator,
        offboard: Offboard,
        manual: ManualControl,
        origin: GeoOrigin,
    ) -> None:
        self.vehicle, self.status, self.params, self.mav = vehicle, status, params, mav
        self.failsafe, self.faults, self.mission = failsafe, faults, mission
        self.navigator, self.offboard, self.manual = navigator, offboard, manual
        self.origin = origin
        self.arbiter = OffboardArbiter()
        self._airborne_since_arm = False
        self._landed_since_s: float | None = None

    def commands(self) -> dict[int, CommandHandler]:
        """The MAV_CMDs the commander answers."""
        return {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_MISSION_START: self._cmd_mission_start,
            mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
            mavlink.MAV_CMD_DO_FLIGHTTERMINATION: self._cmd_terminate,
            mavlink.MAV_CMD_INJECT_FAILURE: self._cmd_inject_failure,
        }

    # ------------------------------------------------------------------ health
    def prearm_failure(self) -> str | None:
        """Why arming is refused now, or None when the pre-arm checks pass."""
        s = self.status.snapshot
        if self.status.crashed:
            return "crashed: reboot the vehicle first"
        if s is None or not s.estimator_converged:
            return "estimator not converged"
        if not s.gps_fix:
            return "no GPS fix"
        if not self.status.home_set:
            return "home position not set"
        if self.faults.failure(fl.MOTOR) == fl.OFF:
            return "motor failure"
        return None

    def position_valid(self) -> bool:
        """Whether the estimate has a horizontal position (see :mod:`autopilot.failsafe`)."""
        s = self.status.snapshot
        return s is not None and self.failsafe.position_valid(s.gps_age_s)

    def battery_remaining(self) -> float:
        """Charge fraction 0..1: the battery model's, else the vehicle's own."""
        s = self.status.snapshot
        if s is None:
            return 1.0
        if s.battery is not None:
            return s.battery.remaining
        return float(s.truth.battery_remaining)  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ arming
    def check_home(self) -> list[Reply]:
        """Set home once, where the estimate is when it first converges with a GPS fix."""
        st, s = self.status, self.status.snapshot
        if st.home_set or s is None or not (s.estimator_converged and s.gps_fix):
            return []
        st.home_set = True
        st.home_north_m, st.home_east_m = s.est_north_m, s.est_east_m
        return [
            (None, statustext(self.mav, mavlink.MAV_SEVERITY_INFO, "home set")),
            (None, home_position_message(self.mav, self.origin, st)),
        ]

    def detect_landing(self, truth: Any, sim_s: float) -> list[Reply]:
        """Auto-disarm ``COM_DISARM_LAND`` s (sim time) after landing (armed only)."""
        if not truth.landed:
            self._airborne_since_arm = True
            self._landed_since_s = None
        elif self._airborne_since_arm:
            if self._landed_since_s is None:
                self._landed_since_s = sim_s
            delay = self.params["COM_DISARM_LAND"]
            if delay >= 0 and sim_s - self._landed_since_s >= delay:
                self._disarm()
                self.status.mode = FlightMode.HOLD
                return [(None, statustext(self.mav, mavlink.MAV_SEVERITY_INFO, "landed, disarmed"))]
        return []

    def crash(self, text: str) -> list[Reply]:
        """The vehicle is lost (collision, termination): on the ground, disarmed, EMERGENCY."""
        self.status.crashed = True
        s = self.vehicle.state
        self.vehicle.reset(s.north_m, s.east_m, s.yaw_rad, altitude_m=0.0)
        self._disarm()
        return [(None, statustext(self.mav, mavlink.MAV_SEVERITY_CRITICAL, text))]

    def _arm(self) -> CommandResult:
        self.status.armed = True
        self._airborne_since_arm = False
        self.status.changed = True
        s = self.status.snapshot
        if s is not None and s.truth.landed:  # type: ignore[attr-defined]
            self.status.home_north_m, self.status.home_east_m = s.est_north_m, s.est_east_m
        return ACCEPTED, "", [(None, home_position_message(self.mav, self.origin, self.status))]

    def _disarm(self) -> None:
        self.status.armed = False
        self._airborne_since_arm = False
        self._landed_since_s = None
        self.status.changed = True

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: FlightMode) -> None:
        """Switch mode without commanding the vehicle (leaving Offboard frees its source)."""
        if mode is not self.status.mode:
            if self.status.mode is FlightMode.OFFBOARD:
                self.arbiter.release()
            self.status.mode = mode
            self.status.changed = True

    def enter_mode(self, mode: FlightMode) -> None:
        """Switch mode and give the vehicle the matching command (when armed)."""
        self.set_mode(mode)
        if not self.status.armed:
            return
        if mode is FlightMode.OFFBOARD:
            self.offboard.apply()
        elif mode is FlightMode.POSCTL:
            self.manual.fly()
        else:
            self.navigator.activate(mode)

    def try_mode(self, mode: FlightMode) -> tuple[int, str]:
        """Result code and reason for a mode-change request (the switch happens on ACCEPTED)."""
        if self.status.crashed:
            return TEMPORARILY_REJECTED, "crashed"
        if mode is FlightMode.OFFBOARD and not self.offboard.streaming(self.offboard_window_s()):
            return TEMPORARILY_REJECTED, "Offboard: no setpoints streaming"
        if mode is FlightMode.POSCTL and not self.manual.streaming():
            return TEMPORARILY_REJECTED, "Position: no manual control input"
        if mode is FlightMode.MISSION and not self.mission.items:
            return TEMPORARILY_REJECTED, "Mission: no mission uploaded"
        if mode is FlightMode.RTL and not self.status.home_set:
            return TEMPORARILY_REJECTED, "RTL: no home position"
        if (
            mode in _NEEDS_POSITION
            and self.status.snapshot is not None
            and not self.position_valid()
        ):
            return TEMPORARILY_REJECTED, f"{mode.label}: no position estimate"
        if mode is FlightMode.TAKEOFF:
            return self.navigator.takeoff(math.nan)
        self.enter_mode(mode)
        return ACCEPTED, ""

    def offboard_window_s(self) -> float:
        """How long offboard setpoints may pause and still count as a stream (s, wall)."""
        return max(self.params["COM_OF_LOSS_T"], 0.5)

    # ------------------------------------------------------------------ failsafes
    def execute(self, event: FailsafeEvent | None) -> list[Reply]:
        """Carry out a :class:`~autopilot.failsafe.Failsafe` decision (None: nothing)."""
        if event is None:
            return []
        if event.action is FailsafeAction.TERMINATE:
            return self.crash(event.text)
        if event.action is not FailsafeAction.WARN:
            self.enter_mode(_FAILSAFE_MODES[event.action])
        return [(None, statustext(self.mav, event.severity, event.text))]

    def failsafe_checks(self, truth: Any, gcs_heartbeats_wall_s: Iterable[float]) -> list[Reply]:
        """One period of the failsafe checks (armed only), each decision executed.

        Offboard setpoint loss (in Offboard), stick loss (in Position), geofence,
        ground-station link (from the wall times of the ground stations' last heartbeats),
        position loss, battery.
        """
        fs, clock, out = self.failsafe, self.status.clock, []
        if self.status.mode is FlightMode.OFFBOARD:
            out += self.execute(
                fs.offboard_loss(self.offboard.last_wall_s, clock.wall_s, clock.sim_s)
            )
        elif self.status.mode is FlightMode.POSCTL:
            out += self.execute(fs.rc_loss(self.manual.last_wall_s, clock.wall_s))
        ln, le = self.status.local(truth.north_m, truth.east_m)
        out += self.execute(
            fs.geofence(truth.north_m, truth.east_m, ln, le, truth.altitude_m, truth.landed)
        )
        out += self.execute(fs.gcs_link(gcs_heartbeats_wall_s, clock.wall_s))
        flying = not truth.landed
        out += self.execute(fs.position_loss(self.position_valid(), clock.sim_s, flying))
        out += self.execute(fs.battery(self.battery_remaining(), flying))
        return out

    # ------------------------------------------------------------------ offboard sources
    def admit_setpoint(self, source: Source, claim: bool = True) -> tuple[bool, list[Reply]]:
        """(whether ``source`` may send setpoints now, the replies of a refusal)."""
        ok, warn = self.arbiter.admit(
            source, self.status.clock.wall_s, self.status.mode is FlightMode.OFFBOARD,
            self.offboard_window_s(), claim,
        )  # fmt: skip
        if ok or warn is None:
            return ok, []
        return ok, [(None, statustext(self.mav, mavlink.MAV_SEVERITY_WARNING, warn))]

    # ------------------------------------------------------------------ commands
    def _cmd_arm(self, p: tuple[float, ...]) -> CommandResult:
        if p[0] == 1.0:
            if self.status.armed:
                return ACCEPTED, "", []
            why = self.prearm_failure() if p[1] != FORCE_MAGIC else None
            if self.status.crashed:
                why = self.prearm_failure()
            if why is not None:
                return TEMPORARILY_REJECTED, f"Arming denied: {why}", []
            return self._arm()
        if p[0] == 0.0:
            if not self.status.armed:
                return ACCEPTED, "", []
            landed = self.vehicle.state.landed
            if not landed and p[1] != FORCE_MAGIC:
                return TEMPORARILY_REJECTED, "Disarming denied: not landed", []
            if not landed:
                return ACCEPTED, "", self.crash("forced disarm in air: flight terminated")
            self._disarm()
            return ACCEPTED, "", []
        return DENIED, "arm: param1 must be 0 or 1", []

    def _cmd_takeoff(self, p: tuple[float, ...]) -> CommandResult:
        result, why = self.navigator.takeoff(p[6])
        return result, why, []

    def _cmd_land(self, p: tuple[float, ...]) -> CommandResult:
        del p
        if self.status.crashed:
            return TEMPORARILY_REJECTED, "crashed", []
        self.enter_mode(FlightMode.LAND)
        return ACCEPTED, "", []

    def _cmd_rtl(self, p: tuple[float, ...]) -> CommandResult:
        del p
        result, why = self.try_mode(FlightMode.RTL)
        return result, why, []

    def _cmd_set_mode(self, p: tuple[float, ...]) -> CommandResult:
        if not all(math.isfinite(v) for v in p[:3]) or not int(p[0]) & 1:
            return DENIED, "DO_SET_MODE: needs custom mode (p1 bit 0) and main/sub", []
        mode = mode_from_main_sub(int(p[1]), int(p[2]))
        if mode is None:
            return DENIED, f"DO_SET_MODE: mode {int(p[1])}/{int(p[2])} not supported", []
        result, why = self.try_mode(mode)
        return result, why, []

    def _cmd_mission_start(self, p: tuple[float, ...]) -> CommandResult:
        first = p[0]
        if math.isfinite(first) and first >= 0 and not self.mission.set_current(int(first)):
            return DENIED, "MISSION_START: first item out of range", []
        result, why = self.try_mode(FlightMode.MISSION)
        return result, why, []

    def _cmd_reboot(self, p: tuple[float, ...]) -> CommandResult:
        if p[0] != 1.0:
            return DENIED, "only p1=1 (reboot autopilot) is supported", []
        if self.status.armed:
            return TEMPORARILY_REJECTED, "reboot: disarm first", []
        self.status.crashed = False
        self.set_mode(FlightMode.HOLD)
        self.status.changed = True
        return ACCEPTED, "rebooted: crash state cleared", []

    def _cmd_inject_failure(self, p: tuple[float, ...]) -> CommandResult:
        """MAV_CMD_INJECT_FAILURE (see :mod:`autopilot.faults`); needs SYS_FAILURE_EN 1."""
        if int(self.params["SYS_FAILURE_EN"]) != 1:
            return DENIED, "failure injection disabled (SYS_FAILURE_EN 0)", []
        verdict, why = self.faults.inject(p[0], p[1], p[2])
        if verdict != "accepted":
            return (UNSUPPORTED if verdict == "unsupported" else DENIED), why, []
        extra: list[Reply] = [(None, statustext(self.mav, mavlink.MAV_SEVERITY_WARNING, why))]
        if (
            self.faults.failure(fl.MOTOR) == fl.OFF
            and self.status.armed
            and not self.vehicle.state.landed
        ):
            extra += self.crash("motor failure: the vehicle fell and crashed")
        return ACCEPTED, "", extra

    def _cmd_terminate(self, p: tuple[float, ...]) -> CommandResult:
        if p[0] < 0.5 or not math.isfinite(p[0]):
            return ACCEPTED, "", []
        if not self.status.armed:
            return ACCEPTED, "", []
        return ACCEPTED, "", self.crash("flight termination")
