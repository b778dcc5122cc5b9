"""The single-vehicle multirotor interface the autopilot flies, and a kinematic implementation.

A :class:`Multirotor` is one simulated quadrotor with a PX4-like flight controller: it takes
off, holds, lands, and follows velocity-NED + yaw (PX4 offboard), position or "cruise"
(heading + ground speed + altitude, the form the environment and the companion send)
setpoints. Time advances only through :meth:`Multirotor.step`; nothing reads the wall clock.

Frames and units (everywhere in this module): horizontal position ``north_m``/``east_m`` in
the local NED frame of the world, ``altitude_m`` above ground (up positive), NED velocities
in m/s, yaw in radians clockwise from north wrapped to [-pi, pi), rates in rad/s.

The guidance layer shared by every implementation (:class:`SetpointGuidance`) turns the
current flight phase and its targets into a velocity-NED + yaw-rate setpoint, within the
limits of :class:`ControllerLimits`; it also runs the land detector. Implementations differ
only in how the vehicle follows that setpoint: :class:`KinematicMultirotor` with a
first-order point mass, ``fdm.jsbsim_backend.JSBSimMultirotor`` with JSBSim's F450 rigid
body under an attitude/thrust controller.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

from fdm.errors import UsageError
from fdm.geometry import wrap_pi

GRAVITY_M_S2 = 9.80665

#: Kinematic-fleet parameters (``fdm.vehicle.KinematicParams``) fitted to the JSBSim vehicle
#: at cruise (90 m, 5 m/s, 1 s control period) by ``bench/bench_jsbsim.py --fit``: heading
#: lag time constant and heading-rate limit. Used by the environment's physical preset.
JSBSIM_ALIGNED_KINEMATICS: dict[str, float] = {
    "turn_time_constant_s": 0.25,
    "max_yaw_rate_rad_s": 0.56,
}


class FlightPhase(enum.Enum):
    """What the flight controller is doing.

    ``LANDED``: on the ground, motors idle. ``TAKEOFF``: climbing vertically to the takeoff
    altitude (then ``HOLD``). ``HOLD``: holding a position and altitude. ``VELOCITY``:
    following a velocity-NED + yaw setpoint (PX4 offboard). ``POSITION``: flying to a
    position setpoint and holding it. ``CRUISE``: flying nose-first at a ground speed along
    the current heading while turning to a commanded heading at a commanded altitude.
    ``LANDING``: descending at a limited rate until the land detector fires (then
    ``LANDED``).
    """

    LANDED = "landed"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    VELOCITY = "velocity"
    POSITION = "position"
    CRUISE = "cruise"
    LANDING = "landing"


@dataclass
class MultirotorState:
    """Ground truth of one multirotor (SI, local NED frame of the world).

    ``altitude_m`` is height above ground (0 when standing on the ground). ``roll_rad``,
    ``pitch_rad``, ``yaw_rad`` are Euler angles (yaw clockwise from north, wrapped to
    [-pi, pi)); ``*_rate_rad_s`` are body-axis angular rates (what a gyro and MAVLink
    ATTITUDE report; at small tilt ``yaw_rate_rad_s`` is the heading rate). ``landed`` is
    the land detector's output; ``battery_remaining`` is the charge fraction 0..1 (see
    :class:`LinearBattery`).
    """

    time_s: float
    north_m: float
    east_m: float
    altitude_m: float
    velocity_north_m_s: float
    velocity_east_m_s: float
    velocity_down_m_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    landed: bool
    phase: FlightPhase
    battery_remaining: float

    @property
    def ground_speed_m_s(self) -> float:
        """Horizontal speed over ground."""
        return math.hypot(self.velocity_north_m_s, self.velocity_east_m_s)


@runtime_checkable
class Multirotor(Protocol):
    """One simulated multirotor with a PX4-like flight controller.

    Setpoint methods only change what the controller aims for; the vehicle moves during
    :meth:`step`. ``reset`` with ``altitude_m`` 0 puts the vehicle on the ground, landed,
    motors idle; with ``altitude_m`` > 0 it starts airborne in level flight: in ``CRUISE``
    along ``yaw_rad`` at ``speed_m_s`` when the speed is positive, else in ``HOLD``.
    """

    dt_s: float

    def reset(
        self,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        altitude_m: float = 0.0,
        speed_m_s: float = 0.0,
    ) -> MultirotorState:
        """Place the vehicle and return its state."""
        ...

    def takeoff(self, altitude_m: float) -> None:
        """Climb vertically to ``altitude_m`` above ground, then hold there."""
        ...

    def land(self) -> None:
        """Descend at a limited rate where the vehicle is; ``LANDED`` once detected."""
        ...

    def hold(self) -> None:
        """Hold the current position and altitude (no-op when landed)."""
        ...

    def set_velocity_ned(
        self,
        north_m_s: float,
        east_m_s: float,
        down_m_s: float,
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None = None,
    ) -> None:
        """Follow a velocity-NED setpoint; yaw to ``yaw_rad`` or turn at ``yaw_rate_rad_s``."""
        ...

    def set_position_ned(
        self, north_m: float, east_m: float, altitude_m: float, yaw_rad: float | None
    ) -> None:
        """Fly to a position (altitude above ground) and hold it."""
        ...

    def set_cruise(self, yaw_rad: float, speed_m_s: float, altitude_m: float) -> None:
        """Fly nose-first at ``speed_m_s`` while turning to ``yaw_rad`` at ``altitude_m``."""
        ...

    def step(self, duration_s: float) -> MultirotorState:
        """Advance ``duration_s`` of simulated time (rounded to whole ``dt_s`` steps)."""
        ...

    @property
    def state(self) -> MultirotorState:
        """Current ground truth."""
        ...

    def close(self) -> None:
        """Release resources."""
        ...


@dataclass(frozen=True)
class ControllerLimits:
    """Limits and gains of the outer-loop flight controller (defaults follow PX4's).

    Limits: ``max_tilt_rad`` (roll/pitch, MPC_TILTMAX_AIR is 45 deg; we use 25 deg),
    ``max_horizontal_speed_m_s`` (MPC_XY_VEL_MAX), ``max_horizontal_accel_m_s2``
    (MPC_ACC_HOR), ``max_climb_rate_m_s`` / ``max_descent_rate_m_s`` (MPC_Z_VEL_MAX_UP/DN),
    ``max_vertical_accel_m_s2``, ``max_yaw_rate_rad_s`` (MPC_YAWRAUTO_MAX is 45 deg/s; we use
    40 deg/s, inside the 0.75 rad/s body-rate authority of the JSBSim F450's rate loops).
    Takeoff climbs at ``takeoff_speed_m_s`` (MPC_TKO_SPEED); landing descends at
    ``max_descent_rate_m_s`` down to ``land_slow_altitude_m`` and then at ``land_speed_m_s``
    (MPC_LAND_SPEED). Gains: position error to velocity ``position_gain_1_s`` (MPC_XY_P),
    altitude error to climb rate ``altitude_gain_1_s`` (MPC_Z_P), heading error to yaw rate
    ``yaw_gain_1_s``. The land detector fires after ``land_detect_time_s`` of ground contact
    while not asked to climb and with a vertical speed under 0.5 m/s; ``landed`` is true
    exactly in phase ``LANDED``.
    """

    max_tilt_rad: float = math.radians(25.0)
    max_horizontal_speed_m_s: float = 12.0
    max_horizontal_accel_m_s2: float = 3.0
    max_climb_rate_m_s: float = 3.0
    max_descent_rate_m_s: float = 1.5
    max_vertical_accel_m_s2: float = 4.0
    max_yaw_rate_rad_s: float = math.radians(40.0)
    takeoff_speed_m_s: float = 1.5
    land_speed_m_s: float = 0.7
    land_slow_altitude_m: float = 8.0
    position_gain_1_s: float = 0.95
    altitude_gain_1_s: float = 1.0
    yaw_gain_1_s: float = 2.5
    land_detect_time_s: float = 0.5

    def __post_init__(self) -> None:
        """Reject non-positive or non-finite limits."""
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0.0):
                raise UsageError(f"ControllerLimits.{name} must be a positive number, got {value}")
        if self.max_tilt_rad >= math.pi / 2:
            raise UsageError(
                f"ControllerLimits.max_tilt_rad must be < pi/2, got {self.max_tilt_rad}"
            )


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise UsageError(f"{name} must be a finite number, got {value}")
    return value


def _optional_finite(name: str, value: float | None) -> float | None:
    """Finite float, or None for None/NaN (MAVLink sends unused fields as NaN)."""
    if value is None:
        return None
    value = float(value)
    if math.isnan(value):
        return None
    return _finite(name, value)


def steps_for(duration_s: float, dt_s: float) -> int:
    """Number of whole physics steps for ``duration_s`` (rounded to nearest, halves up)."""
    duration_s = float(duration_s)
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise UsageError(f"step duration_s must be a finite number >= 0, got {duration_s}")
    return int(math.floor(duration_s / dt_s + 0.5 + 1e-9))


@dataclass(frozen=True)
class LinearBattery:
    """Battery model: the charge falls linearly while the motors run.

    ``remaining(t) = 1 - t_motors / endurance_s`` clipped at 0, where ``t_motors`` is the
    time spent with the motors running (any phase but ``LANDED``). An F450 with a 3S
    5000 mAh pack hovers about 20 minutes, the default endurance.
    """

    endurance_s: float = 1200.0

    def drain(self, remaining: float, duration_s: float) -> float:
        """Charge after running the motors for ``duration_s``."""
        return max(0.0, remaining - duration_s / self.endurance_s)


class SetpointGuidance:
    """Phase logic and outer guidance shared by every :class:`Multirotor`.

    Holds the flight phase and its targets, and turns them into a velocity-NED setpoint
    (m/s) and a yaw-rate setpoint (rad/s) within :class:`ControllerLimits`. The caller
    reports the vehicle's state to :meth:`update` at its own control rate, with the
    ``on_ground`` contact flag its physics provides; :meth:`update` also runs the land
    detector and moves between phases (``TAKEOFF`` → ``HOLD``, ``LANDING`` → ``LANDED``).
    """

    def __init__(self, limits: ControllerLimits) -> None:
        self.limits = limits
        self.phase = FlightPhase.LANDED
        self.target_north_m = 0.0
        self.target_east_m = 0.0
        self.target_altitude_m = 0.0
        self.target_yaw_rad: float | None = None
        self.command_yaw_rate_rad_s = 0.0
        self.velocity_cmd_ned_m_s = (0.0, 0.0, 0.0)
        self.cruise_speed_m_s = 0.0
        self._ground_time_s = 0.0

    @property
    def landed(self) -> bool:
        """Land detector output: true exactly in phase ``LANDED``."""
        return self.phase is FlightPhase.LANDED

    # -- commands ---------------------------------------------------------------------
    def reset(
        self, north_m: float, east_m: float, yaw_rad: float, altitude_m: float, speed_m_s: float
    ) -> None:
        """Initial phase for a vehicle placed at this pose (see :meth:`Multirotor.reset`)."""
        self.target_north_m, self.target_east_m = north_m, east_m
        self.target_altitude_m = altitude_m
        self.target_yaw_rad = yaw_rad
        self.command_yaw_rate_rad_s = 0.0
        self.velocity_cmd_ned_m_s = (0.0, 0.0, 0.0)
        self._ground_time_s = 0.0
        if altitude_m <= 0.0:
            self.phase = FlightPhase.LANDED
        elif speed_m_s > 0.0:
            self.phase = FlightPhase.CRUISE
            self.cruise_speed_m_s = min(speed_m_s, self.limits.max_horizontal_speed_m_s)
        else:
            self.phase = FlightPhase.HOLD

    def takeoff(self, north_m: float, east_m: float, yaw_rad: float, altitude_m: float) -> None:
        """Climb vertically above (north_m, east_m) to ``altitude_m``."""
        altitude_m = _finite("takeoff altitude_m", altitude_m)
        if altitude_m <= 0.0:
            raise UsageError(f"takeoff altitude_m must be > 0, got {altitude_m}")
        self.target_north_m, self.target_east_m = north_m, east_m
        self.target_altitude_m = altitude_m
        self.target_yaw_rad = yaw_rad
        self.phase = FlightPhase.TAKEOFF
        self._ground_time_s = 0.0

    def land(self, north_m: float, east_m: float, yaw_rad: float) -> None:
        """Descend above (north_m, east_m)."""
        if self.phase is FlightPhase.LANDED:
            return
        self.target_north_m, self.target_east_m = north_m, east_m
        self.target_yaw_rad = yaw_rad
        self.phase = FlightPhase.LANDING

    def hold(self, north_m: float, east_m: float, altitude_m: float, yaw_rad: float) -> None:
        """Hold this position (no-op when landed)."""
        if self.phase is FlightPhase.LANDED:
            return
        self.target_north_m, self.target_east_m = north_m, east_m
        self.target_altitude_m = altitude_m
        self.target_yaw_rad = yaw_rad
        self.phase = FlightPhase.HOLD

    def set_velocity_ned(
        self,
        north_m_s: float,
        east_m_s: float,
        down_m_s: float,
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
        current_yaw_rad: float,
    ) -> None:
        """Velocity-NED setpoint; with neither yaw nor rate given the current yaw is held."""
        vn = _finite("velocity north_m_s", north_m_s)
        ve = _finite("velocity east_m_s", east_m_s)
        vd = _finite("velocity down_m_s", down_m_s)
        yaw = _optional_finite("yaw_rad", yaw_rad)
        rate = _optional_finite("yaw_rate_rad_s", yaw_rate_rad_s)
        lim = self.limits
        h = math.hypot(vn, ve)
        if h > lim.max_horizontal_speed_m_s:
            vn, ve = vn * lim.max_horizontal_speed_m_s / h, ve * lim.max_horizontal_speed_m_s / h
        vd = min(max(vd, -lim.max_climb_rate_m_s), lim.max_descent_rate_m_s)
        self.velocity_cmd_ned_m_s = (vn, ve, vd)
        if yaw is not None:
            self.target_yaw_rad = wrap_pi(yaw)
        elif rate is not None:
            self.target_yaw_rad = None
            self.command_yaw_rate_rad_s = min(
                max(rate, -lim.max_yaw_rate_rad_s), lim.max_yaw_rate_rad_s
            )
        else:
            self.target_yaw_rad = current_yaw_rad
        self.phase = FlightPhase.VELOCITY

    def set_position_ned(
        self,
        north_m: float,
        east_m: float,
        altitude_m: float,
        yaw_rad: float | None,
        current_yaw_rad: float,
    ) -> None:
        """Position setpoint (altitude above ground)."""
        self.target_north_m = _finite("position north_m", north_m)
        self.target_east_m = _finite("position east_m", east_m)
        self.target_altitude_m = _finite("position altitude_m", altitude_m)
        yaw = _optional_finite("yaw_rad", yaw_rad)
        self.target_yaw_rad = current_yaw_rad if yaw is None else wrap_pi(yaw)
        self.phase = FlightPhase.POSITION

    def set_cruise(self, yaw_rad: float, speed_m_s: float, altitude_m: float) -> None:
        """Cruise setpoint: heading, ground speed (clipped to the limit), altitude."""
        self.target_yaw_rad = wrap_pi(_finite("cruise yaw_rad", yaw_rad))
        speed = _finite("cruise speed_m_s", speed_m_s)
        if speed < 0.0:
            raise UsageError(f"cruise speed_m_s must be >= 0, got {speed}")
        self.cruise_speed_m_s = min(speed, self.limits.max_horizontal_speed_m_s)
        self.target_altitude_m = _finite("cruise altitude_m", altitude_m)
        self.phase = FlightPhase.CRUISE

    # -- guidance ---------------------------------------------------------------------
    def update(
        self,
        north_m: float,
        east_m: float,
        altitude_m: float,
        velocity_down_m_s: float,
        yaw_rad: float,
        on_ground: bool,
        dt_s: float,
    ) -> tuple[float, float, float, float]:
        """Velocity-NED (m/s) and yaw-rate (rad/s) setpoints for the next ``dt_s``.

        Also advances the land detector by ``dt_s`` and the phase transitions. In
        ``LANDED`` the setpoint is all zeros (motors idle: the caller cuts thrust).
        """
        lim = self.limits
        phase = self.phase
        if phase is FlightPhase.LANDED:
            return 0.0, 0.0, 0.0, 0.0
        if phase is FlightPhase.CRUISE:
            vn = self.cruise_speed_m_s * math.cos(yaw_rad)
            ve = self.cruise_speed_m_s * math.sin(yaw_rad)
            vd = self._altitude_rate(altitude_m, lim.max_climb_rate_m_s)
        elif phase is FlightPhase.VELOCITY:
            vn, ve, vd = self.velocity_cmd_ned_m_s
        else:
            vn, ve = self._position_velocity(north_m, east_m)
            if phase is FlightPhase.LANDING:
                vd = lim.max_descent_rate_m_s
                if altitude_m < lim.land_slow_altitude_m:
                    vd = lim.land_speed_m_s
            elif phase is FlightPhase.TAKEOFF:
                vd = self._altitude_rate(altitude_m, lim.takeoff_speed_m_s)
                if abs(self.target_altitude_m - altitude_m) < 0.5:
                    self.phase = FlightPhase.HOLD
            else:
                vd = self._altitude_rate(altitude_m, lim.max_climb_rate_m_s)
        if self.target_yaw_rad is None:
            yaw_rate = self.command_yaw_rate_rad_s
        else:
            yaw_rate = lim.yaw_gain_1_s * wrap_pi(self.target_yaw_rad - yaw_rad)
            yaw_rate = min(max(yaw_rate, -lim.max_yaw_rate_rad_s), lim.max_yaw_rate_rad_s)
        # Land detector: ground contact while not asked to climb, for land_detect_time_s.
        if on_ground and vd >= 0.0 and abs(velocity_down_m_s) < 0.5:
            self._ground_time_s += dt_s
            if self._ground_time_s >= lim.land_detect_time_s:
                self.phase = FlightPhase.LANDED
                return 0.0, 0.0, 0.0, 0.0
        else:
            self._ground_time_s = 0.0
        return vn, ve, vd, yaw_rate

    def _altitude_rate(self, altitude_m: float, max_climb_m_s: float) -> float:
        """Down-velocity setpoint from the altitude error (negative = climb)."""
        climb = self.limits.altitude_gain_1_s * (self.target_altitude_m - altitude_m)
        return -min(max(climb, -self.limits.max_descent_rate_m_s), max_climb_m_s)

    def _position_velocity(self, north_m: float, east_m: float) -> tuple[float, float]:
        k = self.limits.position_gain_1_s
        vn = k * (self.target_north_m - north_m)
        ve = k * (self.target_east_m - east_m)
        h = math.hypot(vn, ve)
        vmax = self.limits.max_horizontal_speed_m_s
        if h > vmax:
            vn, ve = vn * vmax / h, ve * vmax / h
        return vn, ve


class _GuidedMultirotor:
    """Command methods of :class:`Multirotor` forwarded to a :class:`SetpointGuidance`."""

    guidance: SetpointGuidance

    @property
    def state(self) -> MultirotorState:
        """Current ground truth."""
        raise NotImplementedError

    def takeoff(self, altitude_m: float) -> None:
        """Climb vertically to ``altitude_m`` above ground, then hold there."""
        s = self.state
        self.guidance.takeoff(s.north_m, s.east_m, s.yaw_rad, altitude_m)

    def land(self) -> None:
        """Descend at a limited rate where the vehicle is; ``LANDED`` once detected."""
        s = self.state
        self.guidance.land(s.north_m, s.east_m, s.yaw_rad)

    def hold(self) -> None:
        """Hold the current position and altitude (no-op when landed)."""
        s = self.state
        self.guidance.hold(s.north_m, s.east_m, s.altitude_m, s.yaw_rad)

    def set_velocity_ned(
        self,
        north_m_s: float,
        east_m_s: float,
        down_m_s: float,
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None = None,
    ) -> None:
        """Follow a velocity-NED setpoint (PX4 offboard form), clipped to the limits.

        ``yaw_rad`` (None or NaN = unused) is a heading to turn to; otherwise the vehicle
        turns at ``yaw_rate_rad_s``; with neither it keeps its current heading.
        """
        self.guidance.set_velocity_ned(
            north_m_s, east_m_s, down_m_s, yaw_rad, yaw_rate_rad_s, self.state.yaw_rad
        )

    def set_position_ned(
        self, north_m: float, east_m: float, altitude_m: float, yaw_rad: float | None
    ) -> None:
        """Fly to (north_m, east_m) at ``altitude_m`` above ground and hold there."""
        self.guidance.set_position_ned(north_m, east_m, altitude_m, yaw_rad, self.state.yaw_rad)

    def set_cruise(self, yaw_rad: float, speed_m_s: float, altitude_m: float) -> None:
        """Fly nose-first at ``speed_m_s`` while turning to ``yaw_rad``, at ``altitude_m``."""
        self.guidance.set_cruise(yaw_rad, speed_m_s, altitude_m)


class KinematicMultirotor(_GuidedMultirotor):
    """A point-mass multirotor: fast, deterministic, no JSBSim.

    Each ``dt_s`` step, :class:`SetpointGuidance` gives a velocity-NED and yaw-rate
    setpoint; the horizontal velocity approaches it as a first-order lag with time constant
    ``velocity_time_constant_s`` and its acceleration clipped to
    ``min(max_horizontal_accel_m_s2, g tan(max_tilt_rad))``; the vertical velocity likewise
    with ``max_vertical_accel_m_s2``; the yaw rate approaches its setpoint with time constant
    ``yaw_rate_time_constant_s`` (already clipped to ``max_yaw_rate_rad_s``). Roll and
    pitch are the tilt that the horizontal acceleration would need (their rates are finite
    differences; the yaw rate stands for the body rate). The ground is at
    altitude 0: the vehicle cannot go below it, and while touching it does not slide.

    Wind (:meth:`set_wind_ned`) pushes the vehicle with an acceleration
    ``wind_drag_1_s * wind`` (the change of a linear drag when the air moves); the velocity
    controller's integrator learns that disturbance with time constant
    ``wind_rejection_time_constant_s`` and cancels it: the manoeuvre stays within
    ``max_horizontal_accel_m_s2`` and manoeuvre plus cancellation within the tilt limit
    (``g tan(max_tilt_rad)``, as PX4's MPC_ACC_HOR shapes the setpoints and the tilt limit
    the thrust). So a steady wind costs a transient drift and a lasting tilt, turbulence
    and gusts push the vehicle off its track, and a wind beyond the tilt's authority
    (``g tan(max_tilt) / wind_drag_1_s``, 18 m/s by default) blows it away. In
    calm air (the default) nothing of this acts.

    The defaults match the JSBSim F450 roughly (same :class:`ControllerLimits` and guidance;
    a 2 m/s velocity step reaches 90 % in ~1.1 s in both, and over a minute of cruise turns
    the two tracks stay within ~2 m), so fast tests of the autopilot can use this model.
    """

    def __init__(
        self,
        dt_s: float = 0.02,
        limits: ControllerLimits | None = None,
        velocity_time_constant_s: float = 0.45,
        yaw_rate_time_constant_s: float = 0.1,
        battery: LinearBattery | None = None,
        wind_drag_1_s: float = 0.25,
        wind_rejection_time_constant_s: float = 1.5,
    ) -> None:
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
            raise UsageError(f"KinematicMultirotor dt_s must be in (0, 0.1] s, got {dt_s}")
        self.dt_s = dt_s
        self.limits = limits or ControllerLimits()
        self.velocity_time_constant_s = float(velocity_time_constant_s)
        self.yaw_rate_time_constant_s = float(yaw_rate_time_constant_s)
        self.battery = battery or LinearBattery()
        self.wind_drag_1_s = float(wind_drag_1_s)
        self.wind_rejection_time_constant_s = float(wind_rejection_time_constant_s)
        self.wind_ned_m_s = (0.0, 0.0, 0.0)
        self._wind_comp = (0.0, 0.0)  # the integrator's disturbance estimate (m/s²)
        self.guidance = SetpointGuidance(self.limits)
        self._s = self._make_state(0.0, 0.0, 0.0, 0.0, 0.0)

    def set_wind_ned(self, north_m_s: float, east_m_s: float, down_m_s: float = 0.0) -> None:
        """The velocity of the air (NED, m/s) from now on; the vertical part is ignored."""
        wind = (_finite("wind north_m_s", north_m_s), _finite("wind east_m_s", east_m_s),
                _finite("wind down_m_s", down_m_s))  # fmt: skip
        self.wind_ned_m_s = wind

    def _make_state(
        self, north_m: float, east_m: float, yaw_rad: float, altitude_m: float, speed_m_s: float
    ) -> MultirotorState:
        return MultirotorState(
            time_s=0.0, north_m=north_m, east_m=east_m, altitude_m=altitude_m,
            velocity_north_m_s=speed_m_s * math.cos(yaw_rad),
            velocity_east_m_s=speed_m_s * math.sin(yaw_rad), velocity_down_m_s=0.0,
            roll_rad=0.0, pitch_rad=0.0, yaw_rad=yaw_rad,
            roll_rate_rad_s=0.0, pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0,
            landed=altitude_m <= 0.0, phase=self.guidance.phase, battery_remaining=1.0,
        )  # fmt: skip

    def reset(
        self,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        altitude_m: float = 0.0,
        speed_m_s: float = 0.0,
    ) -> MultirotorState:
        """Place the vehicle (see :class:`Multirotor`); time restarts at 0."""
        north_m, east_m = _finite("reset north_m", north_m), _finite("reset east_m", east_m)
        yaw_rad = wrap_pi(_finite("reset yaw_rad", yaw_rad))
        altitude_m = max(0.0, _finite("reset altitude_m", altitude_m))
        speed_m_s = _finite("reset speed_m_s", speed_m_s)
        if speed_m_s < 0.0:
            raise UsageError(f"reset speed_m_s must be >= 0, got {speed_m_s}")
        if altitude_m <= 0.0:
            speed_m_s = 0.0
        speed_m_s = min(speed_m_s, self.limits.max_horizontal_speed_m_s)
        self.guidance.reset(north_m, east_m, yaw_rad, altitude_m, speed_m_s)
        self._s = self._make_state(north_m, east_m, yaw_rad, altitude_m, speed_m_s)
        self._wind_comp = (0.0, 0.0)
        return self.state

    @property
    def state(self) -> MultirotorState:
        """A copy of the current ground truth."""
        return replace(self._s, phase=self.guidance.phase, landed=self.guidance.landed)

    def step(self, duration_s: float) -> MultirotorState:
        """Advance ``duration_s`` (rounded to whole ``dt_s`` steps) and return the state."""
        n = steps_for(duration_s, self.dt_s)
        s, g, lim, dt = self._s, self.guidance, self.limits, self.dt_s
        a_tilt = GRAVITY_M_S2 * math.tan(lim.max_tilt_rad)
        a_max = min(lim.max_horizontal_accel_m_s2, a_tilt)
        tau_v = max(self.velocity_time_constant_s, dt)
        tau_r = max(self.yaw_rate_time_constant_s, dt)
        k_w = self.wind_drag_1_s
        dist_n, dist_e = k_w * self.wind_ned_m_s[0], k_w * self.wind_ned_m_s[1]
        windy = dist_n != 0.0 or dist_e != 0.0 or self._wind_comp != (0.0, 0.0)
        learn = min(dt / max(self.wind_rejection_time_constant_s, dt), 1.0)
        for _ in range(n):
            on_ground = s.altitude_m <= 0.0
            vn_sp, ve_sp, vd_sp, r_sp = g.update(
                s.north_m, s.east_m, s.altitude_m, s.velocity_down_m_s, s.yaw_rad, on_ground, dt
            )
            if g.phase is FlightPhase.LANDED:
                s.velocity_north_m_s = s.velocity_east_m_s = s.velocity_down_m_s = 0.0
                s.roll_rad = s.pitch_rad = 0.0
                s.roll_rate_rad_s = s.pitch_rate_rad_s = s.yaw_rate_rad_s = 0.0
                s.time_s += dt
                continue
            an = (vn_sp - s.velocity_north_m_s) / tau_v
            ae = (ve_sp - s.velocity_east_m_s) / tau_v
            a = math.hypot(an, ae)
            if a > a_max:
                an, ae = an * a_max / a, ae * a_max / a
            if windy:  # the integrator cancels what it has learnt of the wind's push
                cn, ce = self._wind_comp
                cn, ce = cn + (dist_n - cn) * learn, ce + (dist_e - ce) * learn
                self._wind_comp = (cn, ce)
                an, ae = an - cn, ae - ce
                a = math.hypot(an, ae)
                if a > a_tilt:
                    an, ae = an * a_tilt / a, ae * a_tilt / a
            ad = (vd_sp - s.velocity_down_m_s) / tau_v
            ad = min(max(ad, -lim.max_vertical_accel_m_s2), lim.max_vertical_accel_m_s2)
            s.velocity_north_m_s += an * dt
            s.velocity_east_m_s += ae * dt
            s.velocity_down_m_s += ad * dt
            s.yaw_rate_rad_s += (r_sp - s.yaw_rate_rad_s) * dt / tau_r
            s.yaw_rad = wrap_pi(s.yaw_rad + s.yaw_rate_rad_s * dt)
            c, si = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
            a_fwd, a_right = an * c + ae * si, -an * si + ae * c
            pitch = -math.atan2(a_fwd, GRAVITY_M_S2)
            roll = math.atan2(a_right, GRAVITY_M_S2)
            s.pitch_rate_rad_s, s.roll_rate_rad_s = (
                (pitch - s.pitch_rad) / dt,
                (roll - s.roll_rad) / dt,
            )
            s.pitch_rad, s.roll_rad = pitch, roll
            if windy:  # the air pushes; the tilt above is the thrust's share
                s.velocity_north_m_s += dist_n * dt
                s.velocity_east_m_s += dist_e * dt
            s.altitude_m -= s.velocity_down_m_s * dt
            if s.altitude_m <= 0.0:
                s.altitude_m = 0.0
                s.velocity_down_m_s = min(s.velocity_down_m_s, 0.0)
                s.velocity_north_m_s = s.velocity_east_m_s = 0.0
            s.north_m += s.velocity_north_m_s * dt
            s.east_m += s.velocity_east_m_s * dt
            s.battery_remaining = self.battery.drain(s.battery_remaining, dt)
            s.time_s += dt
        s.phase, s.landed = g.phase, g.landed
        return self.state

    def close(self) -> None:
        """Nothing to release."""


def _make_jsbsim(**options: float) -> Multirotor:
    from fdm.jsbsim_backend import JSBSimMultirotor  # the only module that imports jsbsim

    return JSBSimMultirotor(**options)  # type: ignore[arg-type]


#: Single-vehicle backends by name (``uav-companion sim --fdm``); factories take keyword
#: options such as ``dt_s`` (the physics step: 0.02 s kinematic, 0.004 s JSBSim by default).
MULTIROTORS: dict[str, Callable[..., Multirotor]] = {
    "jsbsim": _make_jsbsim,
    "kinematic": KinematicMultirotor,
}


def make_multirotor(name: str, **options: float) -> Multirotor:
    """A :class:`Multirotor` by backend name (``MULTIROTORS``), at its default physics step."""
    factory = MULTIROTORS.get(name)
    if factory is None:
        raise UsageError(f"fdm backend {name!r}: allowed {', '.join(sorted(MULTIROTORS))}")
    return factory(**options)
