"""JSBSim multirotor backend: the F450 quadrotor under a PX4-like outer-loop controller.

This is the only module that imports ``jsbsim`` or knows JSBSim's imperial property
names; everything it returns is SI in the local NED frame of the world (see
``fdm.multirotor``).

The vehicle is the F450 quadrotor that ships in the jsbsim wheel (1.4 kg, 450 mm frame,
four DJI E305 motors with 9450 propellers, ground contacts). Its flight-control file has
body-rate loops only (PID on p, q, r; commanded through ``fcs/{aileron,elevator,rudder}-
cmd-norm`` at 0.75 rad/s per unit, so at most 0.75 rad/s about each axis) and a motor
mixer; it has no attitude, velocity or altitude hold. :class:`JSBSimMultirotor` adds
those in Python at ``CONTROL_RATE_HZ`` (50 Hz: one controller update every
``floor(0.02 / dt_s)`` physics steps) over JSBSim's rate loops:

1. guidance (``fdm.multirotor.SetpointGuidance``): flight phase → velocity-NED and
   yaw-rate setpoints within :class:`ControllerLimits`;
2. velocity loop: PI on the NED velocity error plus the setpoint's rate of change as
   feed-forward → horizontal acceleration (norm clipped to ``max_horizontal_accel_m_s2``
   and to ``g tan(max_tilt_rad)``) and vertical acceleration (clipped to
   ``max_vertical_accel_m_s2``);
3. acceleration → roll/pitch setpoints in the heading frame (each clipped to
   ``max_tilt_rad``) and collective throttle from the thrust the vertical acceleration needs
   (thrust ∝ throttle², calibrated at hover), divided by cos(roll) cos(pitch);
4. attitude loop: P on roll/pitch error → Euler rates, with the yaw-rate setpoint, turned
   into body rates and written to the rate loops.

Measured at 90 m / 5 m/s, dt 0.004 s (``python bench/bench_jsbsim.py``): a 90 deg heading
step settles within 5 deg in 2.3 s (within 1 deg in 2.7 s) with no overshoot, the yaw rate
saturating at ``max_yaw_rate_rad_s`` (40 deg/s); the course over ground follows within
5 deg after 2.6 s. Over 5 minutes of random heading commands the altitude stays within
0.3 m of the command and the steady ground speed within 2.5 %. Take-off to 90 m takes 60 s
(1.5 m/s), landing from 90 m 67 s. The airframe's aerodynamic drag is small (the F450 model
has a 0.016 m² reference area), so wind and turbulence move it mostly through the
propellers' inflow: they change the tilt the controller needs much more than the track.

Wind is JSBSim's steady wind vector; turbulence is JSBSim's MIL-F-8785C (Milspec)
model, its severity picked by name, driven by JSBSim's random generator seeded from
``seed`` at every reset, so the same seed gives the same flight.

No model XML is shipped (``fdm/models/`` stays empty): the wheel's F450 with this Python
loop meets the issue's targets, including the overhead one (the loop costs ~3.5 us per
update, i.e. the env-style step ~1.15-1.25 x the bare ``fdm.run()`` loop).

Lifecycle: the constructor does no I/O; the model is loaded (with JSBSim's C++ start-up
chatter redirected away from file descriptors 1 and 2) on :meth:`JSBSimMultirotor.open`
or the first :meth:`~JSBSimMultirotor.reset`. Every later reset is JSBSim's
``reset_to_initial_conditions`` with the controls re-applied (≈ 0.05 ms), not a reload.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import jsbsim
import numpy as np

from fdm.errors import UsageError
from fdm.geometry import wrap_pi
from fdm.multirotor import (
    GRAVITY_M_S2,
    ControllerLimits,
    FlightPhase,
    LinearBattery,
    MultirotorState,
    SetpointGuidance,
    _finite,
    _GuidedMultirotor,
    steps_for,
)
from fdm.vehicle import FleetState, register_backend

__all__ = [
    "CONTROL_RATE_HZ",
    "TURBULENCE_SEVERITY",
    "ControllerGains",
    "ControllerLimits",
    "JSBSimFleet",
    "JSBSimMultirotor",
    "quiet_fds",
]

FT_M = 0.3048
CONTROL_RATE_HZ = 50.0
MAX_DT_S = 1.0 / 120.0
MODEL = "F450"
_RATE_PER_NORM_RAD_S = 0.75  # F450 FlightControl.xml: rate reference = 0.75 * cmd-norm
_HOVER_THROTTLE = 0.4135  # measured: steady thrust equals the weight (13.73 N)
_GROUND_CG_HEIGHT_M = 0.1507  # measured: CG height above ground at rest on the contacts
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3

#: Milspec severity index and wind speed at 20 ft AGL (m/s) by name (MIL-F-8785C: light
#: ~ 7.7 m/s, moderate ~ 15.4 m/s, severe ~ 23.1 m/s at 20 ft; probability-of-exceedance
#: index 3 / 4 / 6 above 2000 ft).
TURBULENCE_SEVERITY: dict[str, tuple[int, float]] = {
    "light": (3, 7.7),
    "moderate": (4, 15.4),
    "severe": (6, 23.1),
}


class NotResetError(UsageError, AttributeError):
    """The vehicle was used before ``reset()``.

    It is an ``AttributeError`` too, so ``hasattr`` and ``isinstance(v, Multirotor)`` work
    on a fresh instance.
    """


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the velocity and attitude loops (tuned on the F450 at dt 0.004 s).

    ``velocity_p_1_s``/``velocity_i_1_s2``: horizontal velocity error (m/s) to
    acceleration (m/s²) and its integral; ``velocity_i_limit_m_s2`` bounds the integral
    (it only has to cancel drag and wind), which integrates only while the error is under
    ``velocity_i_band_m_s`` (no wind-up in turns). ``vertical_p_1_s``/``vertical_i_1_s2``: the same
    for the vertical axis. ``attitude_p_1_s``: roll/pitch error (rad) to Euler rate (rad/s).
    ``feedforward_limit_m_s2`` bounds the setpoint-derivative feed-forward.
    """

    velocity_p_1_s: float = 1.8
    velocity_i_1_s2: float = 0.4
    velocity_i_limit_m_s2: float = 1.5
    velocity_i_band_m_s: float = 0.5
    vertical_p_1_s: float = 3.0
    vertical_i_1_s2: float = 1.0
    vertical_i_limit_m_s2: float = 3.0
    attitude_p_1_s: float = 5.0
    feedforward_limit_m_s2: float = 3.0


def _flush_c_stdio() -> None:
    """Flush C stdio buffers (C++ streams write through them) so no text outlives a redirect."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - platforms without a C runtime handle
        pass


class _CollectingLogger(jsbsim.FGLogger):
    """A JSBSim log backend that keeps records in memory instead of printing them."""

    def __init__(self) -> None:
        super().__init__()
        self.records: list[str] = []

    def set_level(self, level: jsbsim.LogLevel) -> None:
        """Start a record."""
        self.records.append("")

    def file_location(self, filename: str, line: int) -> None:
        """Ignore source locations."""

    def message(self, message: str) -> None:
        """Append text to the current record."""
        if not self.records:
            self.records.append("")
        self.records[-1] += message

    def format(self, format: jsbsim.LogFormat) -> None:
        """Ignore formatting hints."""

    def flush(self) -> None:
        """Nothing buffered outside ``records``."""


@contextlib.contextmanager
def quiet_fds() -> Iterator[list[str]]:
    """Keep JSBSim's console output off the terminal while the block runs.

    JSBSim 1.3 sends its log records through a logger object (the default one prints to
    stdout) and some C++ code writes to the descriptors directly, so both are covered:
    a collecting logger is installed for the block (its records are yielded, for error
    messages), and file descriptors 1 and 2 point to /dev/null, with Python and C buffers
    flushed on the way in and out so that no buffered text escapes afterwards.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    _flush_c_stdio()
    previous = jsbsim.get_logger()
    logger = _CollectingLogger()
    jsbsim.set_logger(logger)
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield logger.records
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (devnull, *saved):
            os.close(fd)
        jsbsim.set_logger(previous)


def _check_turbulence(turbulence: str | None) -> str | None:
    if turbulence is None or turbulence == "none":
        return None
    if turbulence not in TURBULENCE_SEVERITY:
        raise UsageError(
            f"turbulence must be one of none, {', '.join(TURBULENCE_SEVERITY)}; got {turbulence!r}"
        )
    return turbulence


class _Consts:
    """Controller constants precomputed once (attribute access is the hot path)."""

    __slots__ = (
        "period_s", "inv_T", "kp", "ki_T", "i_lim", "i_band2", "ff_lim", "a_max", "a_max2",
        "kpz", "kiz_T", "iz_lim", "az_max", "tilt", "inv_g", "k_att", "inv_rate",
        "lat0_rad", "lon0_rad", "m_per_rad_n", "m_per_rad_e", "kz_alt", "max_descent",
        "max_climb", "k_yaw", "max_yaw_rate", "two_pi",
    )  # fmt: skip

    def __init__(self, period_s: float, limits: ControllerLimits, gains: ControllerGains) -> None:
        self.period_s = period_s
        self.inv_T = 1.0 / period_s
        self.kp = gains.velocity_p_1_s
        self.ki_T = gains.velocity_i_1_s2 * period_s
        self.i_lim = gains.velocity_i_limit_m_s2
        self.i_band2 = gains.velocity_i_band_m_s**2
        self.ff_lim = gains.feedforward_limit_m_s2
        self.a_max = min(
            limits.max_horizontal_accel_m_s2, GRAVITY_M_S2 * math.tan(limits.max_tilt_rad)
        )
        self.a_max2 = self.a_max**2
        self.kpz = gains.vertical_p_1_s
        self.kiz_T = gains.vertical_i_1_s2 * period_s
        self.iz_lim = gains.vertical_i_limit_m_s2
        self.az_max = limits.max_vertical_accel_m_s2
        self.tilt = limits.max_tilt_rad
        self.inv_g = 1.0 / GRAVITY_M_S2
        self.k_att = gains.attitude_p_1_s / _RATE_PER_NORM_RAD_S
        self.inv_rate = 1.0 / _RATE_PER_NORM_RAD_S
        self.kz_alt = limits.altitude_gain_1_s
        self.max_descent = limits.max_descent_rate_m_s
        self.max_climb = limits.max_climb_rate_m_s
        self.k_yaw = limits.yaw_gain_1_s
        self.max_yaw_rate = limits.max_yaw_rate_rad_s
        self.two_pi = 2.0 * math.pi
        self.lat0_rad = self.lon0_rad = 0.0
        self.m_per_rad_n = self.m_per_rad_e = 0.0


class JSBSimMultirotor(_GuidedMultirotor):
    """One JSBSim F450 quadrotor implementing ``fdm.multirotor.Multirotor``.

    ``dt_s`` is JSBSim's physics step (≤ 1/120 s; 0.004 s default, stable); the outer
    controller runs every ``floor(0.02 / dt_s)`` steps (≥ 50 Hz). ``wind_ned_m_s`` is the
    steady wind (the velocity of the air, NED, m/s); ``turbulence`` one of ``None``,
    ``"light"``, ``"moderate"``, ``"severe"``; ``seed`` seeds JSBSim's random generator
    (turbulence, sensor noise) at each reset. ``limits`` bound the controller (see
    :class:`ControllerLimits`; the F450's rate loops cap every body rate at 0.75 rad/s, so
    ``max_yaw_rate_rad_s`` above that has no effect). Battery: :class:`LinearBattery`.
    """

    def __init__(
        self,
        dt_s: float = 0.004,
        wind_ned_m_s: Sequence[float] = (0.0, 0.0, 0.0),
        turbulence: str | None = None,
        seed: int = 0,
        limits: ControllerLimits | None = None,
        gains: ControllerGains | None = None,
        battery: LinearBattery | None = None,
    ) -> None:
        dt_s = float(dt_s)
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= MAX_DT_S + 1e-12):
            raise UsageError(f"JSBSim dt_s must be in (0, 1/120] s (0.004 is safe), got {dt_s}")
        wind = tuple(float(w) for w in wind_ned_m_s)
        if len(wind) != 3 or not all(math.isfinite(w) for w in wind):
            raise UsageError(f"wind_ned_m_s must be 3 finite numbers (N, E, D m/s), got {wind}")
        self.dt_s = dt_s
        self.wind_ned_m_s = wind
        self.turbulence = _check_turbulence(turbulence)
        self.seed = int(seed)
        self.limits = limits or ControllerLimits()
        self.gains = gains or ControllerGains()
        self.battery = battery or LinearBattery()
        self.guidance = SetpointGuidance(self.limits)
        self.control_every_steps = max(1, int(math.floor(1.0 / (CONTROL_RATE_HZ * dt_s) + 1e-9)))
        self.control_period_s = self.control_every_steps * dt_s
        self._c = _Consts(self.control_period_s, self.limits, self.gains)
        self._fdm: jsbsim.FGFDMExec | None = None
        self._step_count = 0
        self._battery_remaining = 1.0
        self._north0_m = 0.0
        self._east0_m = 0.0
        self._reset_controller()

    # -- lifecycle --------------------------------------------------------------------
    def open(self) -> None:
        """Load the F450 model (idempotent); JSBSim's console output is discarded."""
        if self._fdm is not None:
            return
        with quiet_fds() as log:
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            if not fdm.load_model(MODEL):
                tail = " | ".join(r.strip() for r in log[-3:] if r.strip())
                raise RuntimeError(f"JSBSim could not load the {MODEL} model: {tail}")
            fdm.load_ic("initGrnd", True)
            fdm.set_dt(self.dt_s)
            fdm["ic/h-agl-ft"] = 90.0 / FT_M
            fdm["simulation/randomseed"] = self.seed
            fdm.run_ic()
        self._fdm = fdm
        pm = fdm.get_property_manager()

        def node(name: str) -> jsbsim.FGPropertyNode:
            n = pm.get_node(name)
            if n is None:
                raise RuntimeError(f"JSBSim property {name} missing from {MODEL}")
            return n

        # Cached nodes: reads in the control loop cost ~0.1 us each.
        self._n_lat = node("position/lat-geod-rad")
        self._n_lon = node("position/long-gc-rad")
        self._n_agl = node("position/h-agl-ft")
        self._n_vn = node("velocities/v-north-fps")
        self._n_ve = node("velocities/v-east-fps")
        self._n_vd = node("velocities/v-down-fps")
        self._n_phi = node("attitude/phi-rad")
        self._n_theta = node("attitude/theta-rad")
        self._n_psi = node("attitude/psi-rad")
        self._n_p = node("velocities/p-rad_sec")
        self._n_q = node("velocities/q-rad_sec")
        self._n_r = node("velocities/r-rad_sec")
        self._n_psidot = node("velocities/psidot-rad_sec")
        self._n_wow = node("gear/wow")
        self._n_time = node("simulation/sim-time-sec")
        self._n_ail = node("fcs/aileron-cmd-norm")
        self._n_ele = node("fcs/elevator-cmd-norm")
        self._n_rud = node("fcs/rudder-cmd-norm")
        self._n_thr = node("fcs/throttle-cmd-norm")
        self._n_scas = node("fcs/ScasEngage")
        # Local flat-earth frame at the initial point (error < 1 cm over a few km).
        c = self._c
        c.lat0_rad = self._n_lat.get_double_value()
        c.lon0_rad = self._n_lon.get_double_value()
        s2 = math.sin(c.lat0_rad) ** 2
        c.m_per_rad_n = _WGS84_A_M * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s2) ** 1.5
        c.m_per_rad_e = _WGS84_A_M / math.sqrt(1 - _WGS84_E2 * s2) * math.cos(c.lat0_rad)
        self._apply_atmosphere()

    def close(self) -> None:
        """Release the JSBSim instance."""
        self._fdm = None

    def __enter__(self) -> JSBSimMultirotor:
        """Open on entering a ``with`` block."""
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        """Close on leaving a ``with`` block."""
        self.close()

    def set_wind_ned(self, north_m_s: float, east_m_s: float, down_m_s: float = 0.0) -> None:
        """The steady wind (velocity of the air, NED, m/s) from now on, mid-flight too.

        Written to JSBSim's ``atmosphere/wind-*-fps`` at once when the model is loaded (and
        at every reset); the ``turbulence`` setting is left as it is.
        """
        wind = (_finite("wind north_m_s", north_m_s), _finite("wind east_m_s", east_m_s),
                _finite("wind down_m_s", down_m_s))  # fmt: skip
        self.wind_ned_m_s = wind
        if self._fdm is not None:
            self._apply_wind()

    def _apply_wind(self) -> None:
        fdm = self._fdm
        assert fdm is not None
        wn, we, wd = self.wind_ned_m_s
        fdm["atmosphere/wind-north-fps"] = wn / FT_M
        fdm["atmosphere/wind-east-fps"] = we / FT_M
        fdm["atmosphere/wind-down-fps"] = wd / FT_M

    def _apply_atmosphere(self) -> None:
        fdm = self._fdm
        assert fdm is not None
        self._apply_wind()
        if self.turbulence is None:
            fdm["atmosphere/turb-type"] = 0
        else:
            severity, w20_m_s = TURBULENCE_SEVERITY[self.turbulence]
            fdm["atmosphere/turb-type"] = 3  # Milspec (MIL-F-8785C), Dryden form
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20_m_s / FT_M
            fdm["atmosphere/turbulence/milspec/severity"] = severity

    def _reset_controller(self) -> None:
        self._i_n = self._i_e = self._i_d = 0.0
        self._prev_vn_sp = self._prev_ve_sp = 0.0
        self._have_prev = False
        self._throttle = 0.0

    def reset(
        self,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        altitude_m: float = 0.0,
        speed_m_s: float = 0.0,
    ) -> MultirotorState:
        """Place the vehicle (see ``Multirotor.reset``) by resetting JSBSim's initial state.

        Airborne (``altitude_m`` > 0): level, at ``speed_m_s`` over ground along ``yaw_rad``,
        motors at hover throttle (JSBSim restarts the propellers from rest, so the vehicle
        sags ~0.3 m in the first second while they spin up). On the ground: resting on its
        contacts, motors idle.
        """
        north_m, east_m = _finite("reset north_m", north_m), _finite("reset east_m", east_m)
        yaw_rad = wrap_pi(_finite("reset yaw_rad", yaw_rad))
        altitude_m = max(0.0, _finite("reset altitude_m", altitude_m))
        speed_m_s = _finite("reset speed_m_s", speed_m_s)
        if speed_m_s < 0.0:
            raise UsageError(f"reset speed_m_s must be >= 0, got {speed_m_s}")
        airborne = altitude_m > 0.0
        if not airborne:
            speed_m_s = 0.0
        speed_m_s = min(speed_m_s, self.limits.max_horizontal_speed_m_s)
        self.open()
        fdm = self._fdm
        assert fdm is not None
        fdm["ic/h-agl-ft"] = (altitude_m + _GROUND_CG_HEIGHT_M) / FT_M
        fdm["ic/psi-true-rad"] = yaw_rad
        fdm["ic/phi-rad"] = 0.0
        fdm["ic/theta-rad"] = 0.0
        fdm["ic/vn-fps"] = speed_m_s * math.cos(yaw_rad) / FT_M
        fdm["ic/ve-fps"] = speed_m_s * math.sin(yaw_rad) / FT_M
        fdm["ic/vd-fps"] = 0.0
        fdm["ic/p-rad_sec"] = fdm["ic/q-rad_sec"] = fdm["ic/r-rad_sec"] = 0.0
        fdm["simulation/randomseed"] = self.seed
        fdm.reset_to_initial_conditions(0)
        # The reset zeroes fcs/ScasEngage and every *-cmd-norm: re-apply the controls.
        self._apply_atmosphere()
        self._n_scas.set_double_value(1.0 if airborne else 0.0)
        self._n_ail.set_double_value(0.0)
        self._n_ele.set_double_value(0.0)
        self._n_rud.set_double_value(0.0)
        self._n_thr.set_double_value(_HOVER_THROTTLE if airborne else 0.0)
        self._north0_m, self._east0_m = north_m, east_m
        self._step_count = 0
        self._battery_remaining = 1.0
        self._reset_controller()
        self._throttle = _HOVER_THROTTLE if airborne else 0.0
        self.guidance.reset(north_m, east_m, yaw_rad, altitude_m, speed_m_s)
        return self.state

    # -- simulation -------------------------------------------------------------------
    def step(self, duration_s: float) -> MultirotorState:
        """Advance ``duration_s`` (rounded to whole ``dt_s`` steps) and return the state."""
        fdm = self._fdm
        if fdm is None:
            raise NotResetError("JSBSimMultirotor.step called before reset()")
        n = total = steps_for(duration_s, self.dt_s)
        every = self.control_every_steps
        k = self._step_count
        run = fdm.run
        control = self._control
        while n > 0:
            into = k % every
            if into == 0:
                control()
            m = min(every - into, n)
            for _ in range(m):
                run()
            k += m
            n -= m
        self._step_count = k
        running_s = total * self.dt_s if self.guidance.phase is not FlightPhase.LANDED else 0.0
        self._battery_remaining = self.battery.drain(self._battery_remaining, running_s)
        return self.state

    def _control(self) -> None:
        """One outer-loop update: guidance → velocity PI → tilt/thrust → rate commands.

        Written for speed (it runs at 50 Hz between JSBSim steps): cached nodes, constants
        precomputed in ``_precompute``, position read only in the phases that use it.
        """
        alt = self._n_agl.get_double_value() * FT_M - _GROUND_CG_HEIGHT_M
        vn = self._n_vn.get_double_value() * FT_M
        ve = self._n_ve.get_double_value() * FT_M
        vd = self._n_vd.get_double_value() * FT_M
        psi = self._n_psi.get_double_value()
        cpsi = math.cos(psi)
        spsi = math.sin(psi)
        setpoints = self._guidance_setpoints(alt, vd, psi, cpsi, spsi)
        if setpoints is None:  # landed
            if self._throttle != 0.0:
                self._idle_motors()
            return
        vn_sp, ve_sp, vd_sp, r_sp = setpoints
        if self._throttle == 0.0:  # motors were idle: engage the rate loops at hover thrust
            self._n_scas.set_double_value(1.0)
            self._throttle = _HOVER_THROTTLE
        an, ae, ad = self._velocity_loop(vn_sp, ve_sp, vn_sp - vn, ve_sp - ve, vd_sp - vd)
        self._attitude_loop(an, ae, ad, r_sp, cpsi, spsi)

    def _guidance_setpoints(
        self, alt: float, vd: float, psi: float, cpsi: float, spsi: float
    ) -> tuple[float, float, float, float] | None:
        """Velocity NED and yaw-rate setpoints from the guidance; None once landed."""
        g = self.guidance
        c = self._c
        phase = g.phase
        if phase is FlightPhase.CRUISE and alt > 1.0:
            # Fast path, identical to SetpointGuidance.update in CRUISE when airborne.
            speed = g.cruise_speed_m_s
            climb = c.kz_alt * (g.target_altitude_m - alt)
            climb = c.max_climb if climb > c.max_climb else climb
            vd_sp = c.max_descent if climb < -c.max_descent else -climb
            tgt = g.target_yaw_rad
            if tgt is None:
                tgt = psi
            r_sp = c.k_yaw * wrap_pi(tgt - psi)
            lim_r = c.max_yaw_rate
            r_sp = lim_r if r_sp > lim_r else (-lim_r if r_sp < -lim_r else r_sp)
            g._ground_time_s = 0.0
            return speed * cpsi, speed * spsi, vd_sp, r_sp
        if phase is FlightPhase.VELOCITY:
            north = east = 0.0  # unused by guidance in this phase
        else:
            north = self._north0_m + (self._n_lat.get_double_value() - c.lat0_rad) * c.m_per_rad_n
            east = self._east0_m + (self._n_lon.get_double_value() - c.lon0_rad) * c.m_per_rad_e
        on_ground = alt < 0.05 or self._n_wow.get_double_value() > 0.5
        setpoints = g.update(north, east, alt, vd, psi, on_ground, c.period_s)
        return None if g.phase is FlightPhase.LANDED else setpoints

    def _velocity_loop(
        self, vn_sp: float, ve_sp: float, en: float, ee: float, ed: float
    ) -> tuple[float, float, float]:
        """Velocity PI + setpoint-rate feed-forward: errors → acceleration setpoints NED."""
        c = self._c
        if en * en + ee * ee < c.i_band2:  # integrate only near the setpoint
            ilim = c.i_lim
            i_n = self._i_n + c.ki_T * en
            i_e = self._i_e + c.ki_T * ee
            self._i_n = ilim if i_n > ilim else (-ilim if i_n < -ilim else i_n)
            self._i_e = ilim if i_e > ilim else (-ilim if i_e < -ilim else i_e)
        an = c.kp * en + self._i_n
        ae = c.kp * ee + self._i_e
        if self._have_prev:
            flim = c.ff_lim
            fn = (vn_sp - self._prev_vn_sp) * c.inv_T
            fe = (ve_sp - self._prev_ve_sp) * c.inv_T
            an += flim if fn > flim else (-flim if fn < -flim else fn)
            ae += flim if fe > flim else (-flim if fe < -flim else fe)
        self._prev_vn_sp = vn_sp
        self._prev_ve_sp = ve_sp
        self._have_prev = True
        a2 = an * an + ae * ae
        if a2 > c.a_max2:
            scale = c.a_max / math.sqrt(a2)
            an *= scale
            ae *= scale
        vlim = c.iz_lim
        iz = self._i_d + c.kiz_T * ed
        self._i_d = iz = vlim if iz > vlim else (-vlim if iz < -vlim else iz)
        ad = c.kpz * ed + iz
        az = c.az_max
        ad = az if ad > az else (-az if ad < -az else ad)
        return an, ae, ad

    def _attitude_loop(
        self, an: float, ae: float, ad: float, r_sp: float, cpsi: float, spsi: float
    ) -> None:
        """Acceleration → tilt and thrust → Euler rates → body-rate commands.

        Tilt in the heading frame and collective thrust from the acceleration setpoints;
        the attitude loop's Euler rates as body rates in rate-command units.
        """
        c = self._c
        phi = self._n_phi.get_double_value()
        theta = self._n_theta.get_double_value()
        up = GRAVITY_M_S2 - ad
        tilt = c.tilt
        pitch_sp = math.atan2(-(an * cpsi + ae * spsi), up)
        pitch_sp = tilt if pitch_sp > tilt else (-tilt if pitch_sp < -tilt else pitch_sp)
        roll_sp = math.atan2((ae * cpsi - an * spsi) * math.cos(pitch_sp), up)
        roll_sp = tilt if roll_sp > tilt else (-tilt if roll_sp < -tilt else roll_sp)
        cphi = math.cos(phi)
        sphi = math.sin(phi)
        cth = math.cos(theta)
        tilt_cos = cphi * cth
        ratio = up * c.inv_g / (tilt_cos if tilt_cos > 0.5 else 0.5)
        thr = _HOVER_THROTTLE * math.sqrt(ratio) if ratio > 0.0025 else 0.02
        self._throttle = thr = 0.95 if thr > 0.95 else (0.05 if thr < 0.05 else thr)
        thd = c.k_att * (pitch_sp - theta)
        rc = r_sp * c.inv_rate
        self._n_ail.set_double_value(c.k_att * (roll_sp - phi) - rc * math.sin(theta))
        self._n_ele.set_double_value(thd * cphi + rc * sphi * cth)
        self._n_rud.set_double_value(rc * cphi * cth - thd * sphi)
        self._n_thr.set_double_value(thr)

    def _idle_motors(self) -> None:
        """Landed: rate loops off, motors idle, controller state cleared."""
        self._n_scas.set_double_value(0.0)
        for n in (self._n_thr, self._n_ail, self._n_ele, self._n_rud):
            n.set_double_value(0.0)
        self._reset_controller()

    @property
    def heading_rate_rad_s(self) -> float:
        """Rate of change of the heading (Euler yaw rate; the state has the body rate)."""
        return self._n_psidot.get_double_value() if self._fdm is not None else 0.0

    @property
    def state(self) -> MultirotorState:
        """Current ground truth, in SI (reads JSBSim); before ``reset``: landed at the origin."""
        if self._fdm is None:
            return MultirotorState(
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                landed=True, phase=FlightPhase.LANDED, battery_remaining=1.0,
            )  # fmt: skip
        c = self._c
        g = self.guidance
        return MultirotorState(
            time_s=self._step_count * self.dt_s,
            north_m=self._north0_m + (self._n_lat.get_double_value() - c.lat0_rad) * c.m_per_rad_n,
            east_m=self._east0_m + (self._n_lon.get_double_value() - c.lon0_rad) * c.m_per_rad_e,
            altitude_m=max(0.0, self._n_agl.get_double_value() * FT_M - _GROUND_CG_HEIGHT_M),
            velocity_north_m_s=self._n_vn.get_double_value() * FT_M,
            velocity_east_m_s=self._n_ve.get_double_value() * FT_M,
            velocity_down_m_s=self._n_vd.get_double_value() * FT_M,
            roll_rad=self._n_phi.get_double_value(),
            pitch_rad=self._n_theta.get_double_value(),
            yaw_rad=wrap_pi(self._n_psi.get_double_value()),
            roll_rate_rad_s=self._n_p.get_double_value(),
            pitch_rate_rad_s=self._n_q.get_double_value(),
            yaw_rate_rad_s=self._n_r.get_double_value(),
            landed=g.landed,
            phase=g.phase,
            battery_remaining=self._battery_remaining,
        )


class JSBSimFleet:
    """``fdm.vehicle.FlightBackend`` over one :class:`JSBSimMultirotor` per agent.

    Every vehicle cruises at ``altitude_m`` and ``speed_m_s``; ``step`` gives each its
    heading command through ``set_cruise`` and flies ``duration_s``. Options: ``dt_s``,
    ``wind_north_m_s``, ``wind_east_m_s``, ``wind_down_m_s``, ``turbulence``, ``seed``
    (vehicle ``i`` uses ``seed + i``; each reset of a vehicle advances its seed so episodes
    differ, deterministically), ``limits``, ``gains``.
    """

    def __init__(
        self,
        num_agents: int,
        altitude_m: float = 90.0,
        speed_m_s: float = 5.0,
        dt_s: float = 0.004,
        wind_north_m_s: float = 0.0,
        wind_east_m_s: float = 0.0,
        wind_down_m_s: float = 0.0,
        turbulence: str | None = None,
        seed: int = 0,
        limits: ControllerLimits | None = None,
        gains: ControllerGains | None = None,
    ) -> None:
        if int(num_agents) < 1:
            raise UsageError(f"num_agents must be >= 1, got {num_agents}")
        self.num_agents = int(num_agents)
        self.altitude_m = _finite("altitude_m", altitude_m)
        if self.altitude_m <= 0.0:
            raise UsageError(f"altitude_m must be > 0 for the JSBSim fleet, got {altitude_m}")
        self.speed_m_s = _finite("speed_m_s", speed_m_s)
        if self.speed_m_s < 0.0:
            raise UsageError(f"speed_m_s must be >= 0, got {speed_m_s}")
        wind = (float(wind_north_m_s), float(wind_east_m_s), float(wind_down_m_s))
        self.vehicles = [
            JSBSimMultirotor(
                dt_s=dt_s,
                wind_ned_m_s=wind,
                turbulence=turbulence,
                seed=int(seed) + i,
                limits=limits,
                gains=gains,
            )
            for i in range(self.num_agents)
        ]
        self._resets = np.zeros(self.num_agents, dtype=np.int64)
        self._base_seed = int(seed)
        self._s = FleetState.zeros(self.num_agents)
        self._s.altitude_m[:] = self.altitude_m

    @property
    def state(self) -> FleetState:
        """Ground truth (live arrays: copy before keeping)."""
        return self._s

    def _store(self, i: int, st: MultirotorState) -> None:
        """Copy vehicle ``i``'s state into the fleet arrays (heading rate, not body rate)."""
        s = self._s
        s.north_m[i], s.east_m[i], s.altitude_m[i] = st.north_m, st.east_m, st.altitude_m
        s.velocity_north_m_s[i] = st.velocity_north_m_s
        s.velocity_east_m_s[i] = st.velocity_east_m_s
        s.velocity_down_m_s[i] = st.velocity_down_m_s
        s.yaw_rad[i] = st.yaw_rad
        s.yaw_rate_rad_s[i] = self.vehicles[i].heading_rate_rad_s

    def reset(
        self,
        mask: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        yaw_rad: np.ndarray,
    ) -> FleetState:
        """Reset the masked vehicles airborne at cruise altitude and speed; others fly on."""
        mask = np.asarray(mask, dtype=bool)
        for i in (int(j) for j in np.flatnonzero(mask)):
            v = self.vehicles[i]
            v.seed = self._base_seed + i + self.num_agents * int(self._resets[i])
            self._resets[i] += 1
            st = v.reset(
                float(north_m[i]),
                float(east_m[i]),
                float(yaw_rad[i]),
                altitude_m=self.altitude_m,
                speed_m_s=self.speed_m_s,
            )
            self._store(i, st)
        return self._s

    def step(
        self, yaw_cmd_rad: np.ndarray, duration_s: float, speed_cmd_m_s: np.ndarray | None = None
    ) -> FleetState:
        """Fly every vehicle ``duration_s`` toward its heading command ``yaw_cmd_rad`` (N,).

        ``speed_cmd_m_s`` (N,) replaces the cruise speed when given (collision prevention).
        """
        cmd = np.asarray(yaw_cmd_rad, dtype=float)
        speed = np.broadcast_to(
            self.speed_m_s if speed_cmd_m_s is None else np.asarray(speed_cmd_m_s, float),
            cmd.shape,
        )
        for i, v in enumerate(self.vehicles):
            v.set_cruise(float(cmd[i]), float(speed[i]), self.altitude_m)
            self._store(i, v.step(duration_s))
        return self._s

    def close(self) -> None:
        """Release every JSBSim instance."""
        for v in self.vehicles:
            v.close()


_FLEET_OPTIONS = (
    "dt_s",
    "wind_north_m_s",
    "wind_east_m_s",
    "wind_down_m_s",
    "turbulence",
    "seed",
    "limits",
    "gains",
)
#: Options of the kinematic backend, accepted and ignored so a config can switch backends.
_KINEMATIC_ONLY_OPTIONS = ("turn_time_constant_s", "max_yaw_rate_rad_s")


def _make_jsbsim(
    num_agents: int,
    altitude_m: float = 90.0,
    speed_m_s: float = 5.0,
    **options: Any,
) -> JSBSimFleet:
    """Backend-table factory: ``JSBSimFleet`` from the environment's fdm options."""
    unknown = sorted(set(options) - set(_FLEET_OPTIONS) - set(_KINEMATIC_ONLY_OPTIONS))
    if unknown:
        allowed = ", ".join(_FLEET_OPTIONS)
        raise UsageError(f"unknown jsbsim fdm option(s) {', '.join(unknown)}; allowed: {allowed}")
    kwargs = {k: v for k, v in options.items() if k in _FLEET_OPTIONS}
    return JSBSimFleet(num_agents, altitude_m=altitude_m, speed_m_s=speed_m_s, **kwargs)


register_backend("jsbsim", _make_jsbsim)
