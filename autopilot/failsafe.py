"""The failsafe checks of the endpoint, as PX4's commander/failsafe splits them out.

:class:`Failsafe` watches the conditions PX4's failsafe framework watches and says which
action to take; it never changes the mode itself (the endpoint executes the returned
:class:`FailsafeEvent`: a mode switch, a warning, or flight termination). Each check keeps
the state it needs to fire once per onset (a breach, a loss) and reads its parameters from
the :class:`~autopilot.params.ParamTable` at every call, so a PARAM_SET takes effect at
once. Time is passed in: ``wall_s`` for the ground-station link timeout (as the endpoint's
link clock), ``sim_s`` (the vehicle's clock) for flight behaviour and for the offboard-loss
timeout, which PX4 measures on its own clock (see :class:`~autopilot.snapshot.Clock`).

The checks and their PX4 parameters:

* offboard setpoint loss: ``COM_OF_LOSS_T`` of vehicle time (at least
  ``OFFBOARD_LOSS_MIN_WALL_S`` of wall time), action ``COM_OBL_RC_ACT``;
* manual control (stick) loss in Position mode, PX4's RC loss: ``COM_RC_LOSS_T``, action
  ``NAV_RCL_ACT`` (1 Hold, 2 RTL, 3 Land, 5 Terminate; 0 and 6, not modelled: Hold);
* geofence: the world's bounds, ``GF_MAX_HOR_DIST``, ``GF_MAX_VER_DIST``, ``GF_ACTION``;
* ground-station link loss: ``COM_DL_LOSS_T``, action ``NAV_DLL_ACT``;
* position loss: the estimate is valid while a GPS fix was fused within
  ``EKF2_NOAID_TOUT`` (PX4's inertial dead-reckoning limit); invalid for
  ``COM_POS_FS_DELAY`` while flying -> Descend (PX4's action when a mode that needs a
  position loses it and no RC is there to take over: a vertical landing where the vehicle
  is, reported as AUTO_LAND, as PX4 reports Descend);
* battery: ``BAT_LOW_THR`` warns, ``BAT_CRIT_THR`` / ``BAT_EMERGEN_THR`` act per
  ``COM_LOW_BAT_ACT`` (0 warn only, 2 Land at critical, 3 Return at critical and Land at
  emergency), PX4 1.14's table.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass

from autopilot.params import ParamTable

SEVERITY_CRITICAL = 2  # MAV_SEVERITY_CRITICAL
SEVERITY_WARNING = 4  # MAV_SEVERITY_WARNING


#: The least wall time (s) the offboard setpoint stream must be silent before its loss
#: counts, whatever ``COM_OF_LOSS_T`` of vehicle time has passed (see
#: :meth:`Failsafe.offboard_loss`): at ``--speedup`` 20 a silent companion flies at most
#: 2 s of vehicle time on its last setpoint, braked by collision prevention.
OFFBOARD_LOSS_MIN_WALL_S = 0.1


class FailsafeAction(enum.Enum):
    """What a failsafe asks the commander to do (values: PX4's names in STATUSTEXT)."""

    WARN = "Warning"
    HOLD = "Hold"
    RTL = "RTL"
    LAND = "Land"
    DESCEND = "Descend"
    TERMINATE = "Terminate"


@dataclass(frozen=True)
class FailsafeEvent:
    """One failsafe decision: the action, the STATUSTEXT to send and its severity."""

    action: FailsafeAction
    text: str
    severity: int = SEVERITY_WARNING


def offboard_loss_action(code: int) -> FailsafeAction:
    """``COM_OBL_RC_ACT``: 3 RTL, 4 Land, everything else (0-2, 5) Hold."""
    return {3: FailsafeAction.RTL, 4: FailsafeAction.LAND}.get(code, FailsafeAction.HOLD)


def nav_action(code: int) -> FailsafeAction:
    """``GF_ACTION`` 2/3/5 and ``NAV_DLL_ACT`` 2/3/5: Hold, RTL, Land (others: Hold)."""
    return {3: FailsafeAction.RTL, 5: FailsafeAction.LAND}.get(code, FailsafeAction.HOLD)


def rc_loss_action(code: int) -> FailsafeAction:
    """``NAV_RCL_ACT``: 2 RTL, 3 Land, 5 Terminate, everything else (0, 1, 4, 6) Hold."""
    actions = {2: FailsafeAction.RTL, 3: FailsafeAction.LAND, 5: FailsafeAction.TERMINATE}
    return actions.get(code, FailsafeAction.HOLD)


def _mode_event(action: FailsafeAction, why: str) -> FailsafeEvent:
    return FailsafeEvent(action, f"Failsafe: {why}, {action.value}")


class BatteryLevel(enum.IntEnum):
    """PX4's battery warning levels (``battery_status.warning``)."""

    OK = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


class Failsafe:
    """The failsafe state machines of one vehicle (see the module docstring)."""

    def __init__(self, params: ParamTable, world_bounds_m: tuple[float, float, float, float]):
        self.params = params
        self.world_bounds_m = world_bounds_m
        self._outside_fence = False
        self._gcs_lost = False
        self._position_invalid_since_s: float | None = None
        self._position_failsafe = False
        self.battery_level = BatteryLevel.OK
        #: the vehicle's clock as the last per-tick check saw it (see :meth:`offboard_loss`)
        self._vehicle_s: float | None = None
        self._setpoint_stamp_wall_s: float | None = None
        self._setpoint_vehicle_s = 0.0
        #: the last failsafe that acted (its STATUSTEXT), for status lines and benches
        self.last_text = ""

    def _fired(self, event: FailsafeEvent | None) -> FailsafeEvent | None:
        if event is not None:
            self.last_text = event.text
        return event

    # -- offboard
    def offboard_loss(
        self, setpoint_wall_s: float | None, wall_s: float, sim_s: float | None = None
    ) -> FailsafeEvent | None:
        """In Offboard: no new setpoint for ``COM_OF_LOSS_T`` of vehicle time (or none yet).

        PX4 times the setpoint stream on the vehicle's clock, so a simulator at
        ``--speedup`` 20 gives a silent companion 0.5 s of vehicle time, not 10 s. A
        companion's operating system does not schedule it faster when the simulation runs
        faster, so the stream must also have been silent for ``OFFBOARD_LOSS_MIN_WALL_S``
        of wall time (0.5 s of vehicle time is 25 ms of wall at 20x: one scheduling hiccup
        on a busy machine). ``setpoint_wall_s`` is the newest setpoint's arrival on the link
        clock, ``wall_s`` now on that clock; the vehicle time a setpoint was first seen at
        is ``sim_s`` when given, else the vehicle clock of the last per-tick check
        (:meth:`position_loss` runs every tick): every stamp is then one tick late, and so
        is "now", so the age is exact.
        """
        now_s = self._vehicle_s if sim_s is None else sim_s
        if setpoint_wall_s is None:
            return self._offboard_lost()
        if setpoint_wall_s != self._setpoint_stamp_wall_s or now_s is None:
            self._setpoint_stamp_wall_s = setpoint_wall_s
            self._setpoint_vehicle_s = 0.0 if now_s is None else now_s
            return None
        if (
            now_s - self._setpoint_vehicle_s > self.params["COM_OF_LOSS_T"]
            and wall_s - setpoint_wall_s > OFFBOARD_LOSS_MIN_WALL_S
        ):
            return self._offboard_lost()
        return None

    def _offboard_lost(self) -> FailsafeEvent | None:
        action = offboard_loss_action(int(self.params["COM_OBL_RC_ACT"]))
        return self._fired(_mode_event(action, "offboard setpoints lost"))

    # -- manual control
    def rc_loss(self, sticks_wall_s: float | None, wall_s: float) -> FailsafeEvent | None:
        """In Position mode: no MANUAL_CONTROL for ``COM_RC_LOSS_T`` (or none yet)."""
        if sticks_wall_s is None or wall_s - sticks_wall_s > self.params["COM_RC_LOSS_T"]:
            action = rc_loss_action(int(self.params["NAV_RCL_ACT"]))
            return self._fired(_mode_event(action, "manual control lost"))
        return None

    # -- geofence
    @property
    def outside_fence(self) -> bool:
        """True while the vehicle is outside the fence (as of the last :meth:`geofence`)."""
        return self._outside_fence

    def geofence(
        self,
        north_m: float,
        east_m: float,
        local_north_m: float,
        local_east_m: float,
        altitude_m: float,
        landed: bool,
    ) -> FailsafeEvent | None:
        """On the tick the vehicle leaves the fence (world bounds, distance, altitude)."""
        n0, e0, n1, e1 = self.world_bounds_m
        max_h, max_v = self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"]
        outside = (
            not (n0 <= north_m <= n1 and e0 <= east_m <= e1)
            or (max_h > 0 and math.hypot(local_north_m, local_east_m) > max_h)
            or (max_v > 0 and altitude_m > max_v)
        )
        was, self._outside_fence = self._outside_fence, outside
        if not outside or was or landed:
            return None
        code = int(self.params["GF_ACTION"])
        if code == 0:
            return None
        if code == 1:
            return self._fired(FailsafeEvent(FailsafeAction.WARN, "Geofence breached"))
        if code == 4:
            text = "Geofence breached: flight terminated"
            return self._fired(FailsafeEvent(FailsafeAction.TERMINATE, text, SEVERITY_CRITICAL))
        return self._fired(_mode_event(nav_action(code), "geofence breached"))

    # -- ground-station link
    def gcs_link(self, heartbeats_wall_s: Iterable[float], wall_s: float) -> FailsafeEvent | None:
        """When every ground station's last heartbeat is older than ``COM_DL_LOSS_T``."""
        code = int(self.params["NAV_DLL_ACT"])
        beats = list(heartbeats_wall_s)
        if code == 0 or not beats:
            return None
        lost = all(wall_s - t > self.params["COM_DL_LOSS_T"] for t in beats)
        was, self._gcs_lost = self._gcs_lost, lost
        if lost and not was:
            return self._fired(_mode_event(nav_action(code), "ground station link lost"))
        return None

    # -- position
    def position_valid(self, gps_age_s: float) -> bool:
        """Whether the estimate still has a position: a fix fused within EKF2_NOAID_TOUT."""
        return gps_age_s <= self.params["EKF2_NOAID_TOUT"]

    def position_loss(self, valid: bool, sim_s: float, flying: bool) -> FailsafeEvent | None:
        """Descend once the position has been invalid for ``COM_POS_FS_DELAY`` in flight."""
        self._vehicle_s = sim_s
        if valid:
            self._position_invalid_since_s = None
            self._position_failsafe = False
            return None
        if self._position_invalid_since_s is None:
            self._position_invalid_since_s = sim_s
        late = sim_s - self._position_invalid_since_s >= self.params["COM_POS_FS_DELAY"]
        if not flying or self._position_failsafe or not late:
            return None
        self._position_failsafe = True
        return self._fired(_mode_event(FailsafeAction.DESCEND, "no position estimate"))

    # -- battery
    def battery_level_of(self, remaining: float) -> BatteryLevel:
        """The warning level of a charge fraction (0..1) under the BAT_*_THR thresholds."""
        p = self.params
        if remaining <= p["BAT_EMERGEN_THR"]:
            return BatteryLevel.EMERGENCY
        if remaining <= p["BAT_CRIT_THR"]:
            return BatteryLevel.CRITICAL
        if remaining <= p["BAT_LOW_THR"]:
            return BatteryLevel.LOW
        return BatteryLevel.OK

    def battery(self, remaining: float, flying: bool) -> FailsafeEvent | None:
        """On each new (worse) battery level: PX4's warning or ``COM_LOW_BAT_ACT`` action.

        Levels only get worse (a resting battery's voltage recovering does not clear a
        warning, as in PX4). On the ground a level is recorded and warned, not acted on.
        """
        level = self.battery_level_of(remaining)
        if level <= self.battery_level:
            return None
        self.battery_level = level
        pct = f"{100.0 * remaining:.0f}%"
        code = int(self.params["COM_LOW_BAT_ACT"])
        action = FailsafeAction.WARN
        if flying and level >= BatteryLevel.CRITICAL:
            if code == 2:
                action = FailsafeAction.LAND
            elif code == 3:
                critical = level == BatteryLevel.CRITICAL
                action = FailsafeAction.RTL if critical else FailsafeAction.LAND
        name = {BatteryLevel.LOW: "low", BatteryLevel.CRITICAL: "critical"}.get(level, "emergency")
        if action is FailsafeAction.WARN:
            sev = SEVERITY_WARNING if level == BatteryLevel.LOW else SEVERITY_CRITICAL
            return self._fired(FailsafeEvent(action, f"Battery {name}: {pct} remaining", sev))
        return self._fired(_mode_event(action, f"battery {name} {pct}"))
