"""The vehicle interface every flight-dynamics backend implements, and the kinematic model.

A backend flies a *fleet* of ``num_agents`` independent vehicles (a single vehicle is a
fleet of one), held at a fixed altitude and ground speed, each turning to a commanded
heading. The environment core talks only to this interface, so the paper's kinematic
model and the JSBSim multirotor are interchangeable (chosen by name from ``BACKENDS``).

Frames and units: horizontal position in (north_m, east_m) of the world frame, altitude
above ground in metres, velocities in m/s (NED), headings in radians clockwise from north
wrapped to [-pi, pi), rates in rad/s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numba
import numpy as np

from fdm.geometry import PARALLEL_MIN_AGENTS, wrap_pi, wrap_pi_nb


@dataclass
class FleetState:
    """Ground-truth state of every vehicle of a fleet; every field is a (N,) float64 array.

    ``yaw_rad`` is the heading (clockwise from north), ``yaw_rate_rad_s`` its rate,
    ``velocity_*_m_s`` the NED velocity, ``altitude_m`` height above ground.
    """

    north_m: np.ndarray
    east_m: np.ndarray
    altitude_m: np.ndarray
    velocity_north_m_s: np.ndarray
    velocity_east_m_s: np.ndarray
    velocity_down_m_s: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> FleetState:
        """A state of ``n`` vehicles with every field zero."""
        return cls(*(np.zeros(n) for _ in range(8)))

    def copy(self) -> FleetState:
        """Deep copy."""
        return FleetState(*(np.array(getattr(self, f)) for f in self.__dataclass_fields__))

    def select(self, idx: int) -> FleetState:
        """State of vehicle ``idx`` as a fleet of one."""
        return FleetState(
            *(np.array(getattr(self, f)[idx : idx + 1]) for f in self.__dataclass_fields__)
        )


@runtime_checkable
class FlightBackend(Protocol):
    """What the environment needs from a flight-dynamics backend.

    ``reset`` places the vehicles selected by ``mask`` (N,) bool at the given positions
    and headings, in level flight at the cruise altitude and speed. ``step`` flies every
    vehicle for ``duration_s`` seconds toward its commanded heading ``yaw_cmd_rad`` (N,)
    and returns the new ground truth; ``speed_cmd_m_s`` (N,), when given, is the ground
    speed to fly instead of the cruise speed (collision prevention braking), reached as
    fast as the vehicle can. ``state`` is the current ground truth.
    """

    num_agents: int
    altitude_m: float
    speed_m_s: float

    def reset(
        self,
        mask: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        yaw_rad: np.ndarray,
    ) -> FleetState: ...

    def step(
        self, yaw_cmd_rad: np.ndarray, duration_s: float, speed_cmd_m_s: np.ndarray | None = None
    ) -> FleetState: ...

    @property
    def state(self) -> FleetState: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class KinematicParams:
    """Parameters of the kinematic model.

    ``max_turn_rad`` bounds the heading change of one control step (the paper's eq. 8 has
    none: use pi). ``turn_time_constant_s`` and ``max_yaw_rate_rad_s`` align the model to
    a real vehicle: with a time constant tau > 0 the heading approaches the command as a
    first-order lag, and the rate is clipped to ``max_yaw_rate_rad_s``; with tau = 0 and
    an infinite rate limit the heading jumps to the command, exactly as eq. 8.
    ``substeps`` is the number of Euler substeps per control step when a lag is used.

    Speed changes (``step(..., speed_cmd_m_s=...)``, e.g. collision prevention braking):
    the ground speed is a state that moves towards the command by at most
    ``accel_max_m_s2`` (m/s^2); the yaw rate is then also limited by the lateral
    acceleration, ``|rate| <= lateral_accel_max_m_s2 / speed``, so that the vehicle turns
    tighter when slow (the turn radius is ``speed**2 / lateral_accel_max_m_s2`` where the
    yaw-rate limit does not bind), as a multirotor does. The defaults (both infinite)
    leave eq. 8 and the lag model unchanged; without a speed command the model flies at
    ``speed_m_s`` exactly as before.
    """

    speed_m_s: float = 5.0
    altitude_m: float = 90.0
    turn_time_constant_s: float = 0.0
    max_yaw_rate_rad_s: float = float("inf")
    substeps: int = 10
    accel_max_m_s2: float = float("inf")
    lateral_accel_max_m_s2: float = float("inf")


class KinematicFleet:
    """The paper's kinematic model (eq. 8), vectorised over N vehicles.

    Eq. 8: theta_{t+1} = theta_t + a_t; x_{t+1} = x_t + v cos(theta_{t+1});
    y_{t+1} = y_t + v sin(theta_{t+1}), with x north and y east, v the distance flown in
    one control step. Here a_t is the wrapped difference between the commanded and the
    current heading, so ``step(yaw_cmd, T)`` with no lag reproduces eq. 8 with v = speed*T.
    With a lag (``turn_time_constant_s`` > 0) the heading and position are integrated over
    ``substeps`` Euler steps so that the model can be aligned to the JSBSim vehicle.
    """

    def __init__(self, num_agents: int, params: KinematicParams | None = None) -> None:
        self.params = params or KinematicParams()
        self.num_agents = int(num_agents)
        self.altitude_m = self.params.altitude_m
        self.speed_m_s = self.params.speed_m_s
        self._s = FleetState.zeros(self.num_agents)
        self._s.altitude_m[:] = self.altitude_m
        #: ground speed of every vehicle (N,) m/s; ``speed_m_s`` unless a speed is commanded
        self.ground_speed_m_s = np.full(self.num_agents, float(self.speed_m_s))

    @property
    def state(self) -> FleetState:
        """Ground truth (live arrays: copy before keeping)."""
        return self._s

    def reset(
        self,
        mask: np.ndarray,
        north_m: np.ndarray,
        east_m: np.ndarray,
        yaw_rad: np.ndarray,
    ) -> FleetState:
        """Place the masked vehicles; the others keep flying."""
        s = self._s
        s.north_m[mask] = north_m[mask]
        s.east_m[mask] = east_m[mask]
        s.yaw_rad[mask] = wrap_pi(yaw_rad[mask])
        s.altitude_m[mask] = self.altitude_m
        s.yaw_rate_rad_s[mask] = 0.0
        self.ground_speed_m_s[mask] = self.speed_m_s
        s.velocity_north_m_s[mask] = self.speed_m_s * np.cos(s.yaw_rad[mask])
        s.velocity_east_m_s[mask] = self.speed_m_s * np.sin(s.yaw_rad[mask])
        s.velocity_down_m_s[mask] = 0.0
        return s

    def step(
        self,
        yaw_cmd_rad: np.ndarray,
        duration_s: float,
        speed_cmd_m_s: np.ndarray | None = None,
    ) -> FleetState:
        """Fly ``duration_s`` toward ``yaw_cmd_rad`` (N,), at ``speed_cmd_m_s`` (N,) if given.

        Without a speed command every vehicle flies at ``speed_m_s`` (the paper's model);
        with one, the speed state and the speed-dependent turn limit of
        :class:`KinematicParams` apply (always integrated over ``substeps``).
        """
        p, s = self.params, self._s
        if speed_cmd_m_s is not None:
            return self._step_speed(yaw_cmd_rad, duration_s, speed_cmd_m_s)
        v = self.speed_m_s
        if p.turn_time_constant_s <= 0.0 and not np.isfinite(p.max_yaw_rate_rad_s):
            err = wrap_pi(yaw_cmd_rad - s.yaw_rad)
            s.yaw_rad[:] = wrap_pi(s.yaw_rad + err)
            s.yaw_rate_rad_s[:] = err / duration_s
            s.north_m += v * duration_s * np.cos(s.yaw_rad)
            s.east_m += v * duration_s * np.sin(s.yaw_rad)
        else:
            _lagged_turn(
                s.north_m,
                s.east_m,
                s.yaw_rad,
                s.yaw_rate_rad_s,
                np.ascontiguousarray(yaw_cmd_rad, dtype=np.float64),
                v,
                duration_s / p.substeps,
                p.substeps,
                p.turn_time_constant_s,
                p.max_yaw_rate_rad_s,
            )
        s.velocity_north_m_s[:] = v * np.cos(s.yaw_rad)
        s.velocity_east_m_s[:] = v * np.sin(s.yaw_rad)
        return s

    def _step_speed(
        self, yaw_cmd_rad: np.ndarray, duration_s: float, speed_cmd_m_s: np.ndarray
    ) -> FleetState:
        p, s = self.params, self._s
        h = duration_s / p.substeps
        cmd_v = np.ascontiguousarray(
            np.broadcast_to(np.asarray(speed_cmd_m_s, dtype=np.float64), (self.num_agents,))
        )
        if not np.all(np.isfinite(cmd_v) & (cmd_v >= 0.0)):
            raise ValueError("speed commands must be finite and >= 0")
        kernel = (
            _speed_turn_parallel if self.num_agents >= PARALLEL_MIN_AGENTS else _speed_turn_serial
        )
        kernel(
            s.north_m,
            s.east_m,
            s.yaw_rad,
            s.yaw_rate_rad_s,
            self.ground_speed_m_s,
            np.ascontiguousarray(yaw_cmd_rad, dtype=np.float64),
            cmd_v,
            np.array(
                [
                    h,
                    max(p.turn_time_constant_s, h),
                    p.max_yaw_rate_rad_s,
                    p.accel_max_m_s2,
                    p.lateral_accel_max_m_s2,
                ]
            ),  # fmt: skip
            p.substeps,
        )
        v = self.ground_speed_m_s
        s.velocity_north_m_s[:] = v * np.cos(s.yaw_rad)
        s.velocity_east_m_s[:] = v * np.sin(s.yaw_rad)
        return s

    def close(self) -> None:
        """Nothing to release."""


@numba.njit(cache=True, inline="always")
def _speed_turn_agent(north, east, yaw, rate_out, speed, cmd, cmd_v, par, substeps, i):  # type: ignore[no-untyped-def]
    """One agent's speed, heading and motion over one control period, in place.

    The speed moves towards its command (acceleration-limited), the heading lags its
    command with a yaw-rate limit of min(max_yaw_rate, lateral_accel / speed).
    """
    h, tau, rmax, amax, alat = par[0], par[1], par[2], par[3], par[4]
    psi, v = yaw[i], speed[i]
    err = wrap_pi_nb(cmd[i] - psi)
    rate = 0.0
    for _ in range(substeps):
        dv = min(max(cmd_v[i] - v, -amax * h), amax * h)
        v_mid = v + 0.5 * dv  # the mean speed over the substep
        v += dv
        r = rmax
        if alat < r * v_mid:  # False at v_mid = 0 (and for inf * 0 = nan)
            r = alat / v_mid
        rate = min(max(err / tau, -r), r)
        psi += rate * h
        err -= rate * h
        north[i] += v_mid * h * np.cos(psi)
        east[i] += v_mid * h * np.sin(psi)
    yaw[i] = wrap_pi_nb(psi)
    rate_out[i] = rate
    speed[i] = v


@numba.njit(cache=True)
def _speed_turn_serial(north, east, yaw, rate_out, speed, cmd, cmd_v, par, substeps):  # type: ignore[no-untyped-def]
    for i in range(north.shape[0]):
        _speed_turn_agent(north, east, yaw, rate_out, speed, cmd, cmd_v, par, substeps, i)


@numba.njit(cache=True, parallel=True)
def _speed_turn_parallel(north, east, yaw, rate_out, speed, cmd, cmd_v, par, substeps):  # type: ignore[no-untyped-def]
    for i in numba.prange(north.shape[0]):
        _speed_turn_agent(north, east, yaw, rate_out, speed, cmd, cmd_v, par, substeps, i)


def _lagged_turn_body(north, east, yaw, rate_out, cmd, v, rmax, h, substeps, tau, i):  # type: ignore[no-untyped-def]
    """One agent: Euler-integrate heading lag + rate limit and the motion, in place."""
    psi = yaw[i]
    err = wrap_pi_nb(cmd[i] - psi)
    rate = 0.0
    for _ in range(substeps):
        rate = min(max(err / tau, -rmax), rmax)
        psi += rate * h
        err -= rate * h
        north[i] += v * h * np.cos(psi)
        east[i] += v * h * np.sin(psi)
    yaw[i] = wrap_pi_nb(psi)
    rate_out[i] = rate


_body = numba.njit(cache=True, inline="always")(_lagged_turn_body)


@numba.njit(cache=True)
def _lagged_turn_serial(north, east, yaw, rate_out, cmd, v, rmax, h, substeps, tau):  # type: ignore[no-untyped-def]
    for i in range(north.shape[0]):
        _body(north, east, yaw, rate_out, cmd, v, rmax, h, substeps, tau, i)


@numba.njit(cache=True, parallel=True)
def _lagged_turn_parallel(north, east, yaw, rate_out, cmd, v, rmax, h, substeps, tau):  # type: ignore[no-untyped-def]
    for i in numba.prange(north.shape[0]):
        _body(north, east, yaw, rate_out, cmd, v, rmax, h, substeps, tau, i)


def _lagged_turn(north, east, yaw, rate_out, cmd, speed, h, substeps, tau, rate_max):  # type: ignore[no-untyped-def]
    """Heading lag + rate limit and the motion over one control period, in place."""
    kernel = _lagged_turn_parallel if north.shape[0] >= PARALLEL_MIN_AGENTS else _lagged_turn_serial
    kernel(north, east, yaw, rate_out, cmd, speed, rate_max, h, substeps, max(tau, h))


BackendFactory = Callable[..., FlightBackend]

#: Backends by name. Factories take ``(num_agents, altitude_m=, speed_m_s=, **options)``.
BACKENDS: dict[str, BackendFactory] = {}


def register_backend(name: str, factory: BackendFactory) -> None:
    """Make a backend available to the environment under ``name``."""
    BACKENDS[name] = factory


def _make_kinematic(
    num_agents: int,
    altitude_m: float = 90.0,
    speed_m_s: float = 5.0,
    turn_time_constant_s: float = 0.0,
    max_yaw_rate_rad_s: float = float("inf"),
    accel_max_m_s2: float = float("inf"),
    lateral_accel_max_m_s2: float = float("inf"),
    **_: object,
) -> FlightBackend:
    return KinematicFleet(
        num_agents,
        KinematicParams(
            speed_m_s=speed_m_s,
            altitude_m=altitude_m,
            turn_time_constant_s=turn_time_constant_s,
            max_yaw_rate_rad_s=max_yaw_rate_rad_s,
            accel_max_m_s2=accel_max_m_s2,
            lateral_accel_max_m_s2=lateral_accel_max_m_s2,
        ),
    )


register_backend("kinematic", _make_kinematic)


def make_backend(name: str, num_agents: int, **options: object) -> FlightBackend:
    """Build a backend by name (``kinematic`` or ``jsbsim``)."""
    if name == "jsbsim" and name not in BACKENDS:
        from fdm import jsbsim_backend  # noqa: F401  (registers itself)
    try:
        factory = BACKENDS[name]
    except KeyError:
        raise ValueError(
            f"unknown fdm backend {name!r}; choose one of {sorted(set(BACKENDS) | {'jsbsim'})}"
        ) from None
    return factory(num_agents, **options)
