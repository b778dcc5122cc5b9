"""Simulated wind: a mean wind, turbulence and discrete gusts, set by parameters.

The parameters are ArduPilot SITL's (PX4's Gazebo wind plugin has the same three ideas):
``SIM_WIND_SPD`` (m/s) and ``SIM_WIND_DIR`` (degrees, the direction the wind blows *from*,
0 = from the north), ``SIM_WIND_TURB`` (m/s, the standard deviation of the turbulent
part) and ``SIM_WIND_GUST`` (m/s, the peak of discrete gusts). They are read every control
period, so a ground station's PARAM_SET changes the wind mid-flight.

:class:`WindField` is a pure core: :meth:`WindField.step` takes the parameters, ``dt_s``
and ``now_s`` and returns the horizontal wind (the velocity of the air, NED, m/s), with
every random draw from the injected ``numpy.random.Generator``:

* turbulence: a first-order Gauss-Markov process per axis (the Dryden model's low-order
  form) with standard deviation ``SIM_WIND_TURB``, frozen turbulence of scale length
  :data:`TURBULENCE_LENGTH_M` carried past the vehicle by the mean wind: correlation time
  ``L / max(SIM_WIND_SPD, 1 m/s)``. The length is MIL-F-8785C's low-altitude
  ``L_u = h / (0.177 + 0.000823 h)^1.2`` (feet) at the cities' cruise height (~40 m: 180 m);
  the same formulas give a horizontal standard deviation of ~2.5 m/s there for "moderate"
  turbulence (``W20`` = 15.4 m/s), ~1.3 m/s for "light";
* gusts: a Poisson process of mean interval :data:`GUST_MEAN_INTERVAL_S`; each gust is a
  "1 - cos" pulse of :data:`GUST_DURATION_S` along the mean wind (a random direction in calm
  air) peaking at ``SIM_WIND_GUST`` (MIL-F-8785C's discrete gust shape).

The vehicles take the result through ``set_wind_ned`` (``fdm.multirotor`` and
``fdm.jsbsim_backend``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

TURBULENCE_LENGTH_M = 180.0
#: MIL-F-8785C horizontal gust standard deviation near 40 m (m/s), by severity name
TURBULENCE_SIGMA_M_S = {"light": 1.3, "moderate": 2.5, "severe": 3.8}
GUST_MEAN_INTERVAL_S = 20.0
GUST_DURATION_S = 4.0


@dataclass(frozen=True)
class WindParams:
    """The wind parameters in SI (see the module docstring); all zero is calm air."""

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    turbulence_m_s: float = 0.0
    gust_m_s: float = 0.0

    @classmethod
    def from_table(cls, params: Any) -> WindParams:
        """From a :class:`~autopilot.params.ParamTable` (``SIM_WIND_*``)."""
        return cls(
            params["SIM_WIND_SPD"],
            params["SIM_WIND_DIR"],
            params["SIM_WIND_TURB"],
            params["SIM_WIND_GUST"],
        )

    @property
    def calm(self) -> bool:
        """True when no wind of any kind is set."""
        return self.speed_m_s == 0.0 and self.turbulence_m_s == 0.0 and self.gust_m_s == 0.0


def mean_wind_ned(speed_m_s: float, from_deg: float) -> tuple[float, float]:
    """(north, east) air velocity of a wind of ``speed_m_s`` blowing from ``from_deg``."""
    a = math.radians(from_deg)
    return -speed_m_s * math.cos(a), -speed_m_s * math.sin(a)


class WindField:
    """Mean wind + Gauss-Markov turbulence + discrete gusts (see the module docstring)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._turbulence = np.zeros(2)
        self._gust_start_s: float | None = None
        self._gust_dir_rad = 0.0
        self._next_gust_s: float | None = None

    def step(self, p: WindParams, dt_s: float, now_s: float) -> tuple[float, float]:
        """The wind (north_m_s, east_m_s) at ``now_s``, after advancing ``dt_s``."""
        wn, we = mean_wind_ned(p.speed_m_s, p.from_deg)
        if p.turbulence_m_s > 0.0:
            tau_s = TURBULENCE_LENGTH_M / max(p.speed_m_s, 1.0)
            a = math.exp(-dt_s / tau_s)
            noise = self.rng.standard_normal(2)
            self._turbulence = (
                a * self._turbulence + p.turbulence_m_s * math.sqrt(1 - a * a) * noise
            )
            wn += float(self._turbulence[0])
            we += float(self._turbulence[1])
        else:
            self._turbulence[:] = 0.0
        if p.gust_m_s > 0.0:
            g = self._gust(p, now_s)
            wn += g * math.cos(self._gust_dir_rad)
            we += g * math.sin(self._gust_dir_rad)
        else:
            self._gust_start_s = self._next_gust_s = None
        return wn, we

    def _gust(self, p: WindParams, now_s: float) -> float:
        if self._next_gust_s is None:
            self._next_gust_s = now_s + float(self.rng.exponential(GUST_MEAN_INTERVAL_S))
        if self._gust_start_s is None and now_s >= self._next_gust_s:
            self._gust_start_s = now_s
            if p.speed_m_s > 0.0:  # along the mean wind (the direction it blows to)
                self._gust_dir_rad = math.radians(p.from_deg) + math.pi
            else:
                self._gust_dir_rad = float(self.rng.uniform(-math.pi, math.pi))
        if self._gust_start_s is None:
            return 0.0
        t = now_s - self._gust_start_s
        if t >= GUST_DURATION_S:
            self._gust_start_s = None
            self._next_gust_s = now_s + float(self.rng.exponential(GUST_MEAN_INTERVAL_S))
            return 0.0
        return 0.5 * p.gust_m_s * (1.0 - math.cos(2.0 * math.pi * t / GUST_DURATION_S))
