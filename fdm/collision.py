"""Collision prevention: limit a horizontal velocity setpoint from range readings (PX4 CP_DIST).

One pure, batched function, :func:`limit_velocity`, with PX4 Collision Prevention's
semantics (``CP_DIST``, ``CP_DELAY``, ``CP_GUIDE_ANG``, ``CP_GO_NO_DATA``) on our beams:

- **Per beam**, the largest speed ``v_b`` towards the beam's direction from which the
  vehicle can still stop ``distance_m`` short of the reading ``r``:
  ``v_b * delay_s + v_b**2 / (2 * brake_accel_m_s2) <= max(r - distance_m, 0)``.
  When the caller passes the vehicle's current velocity, ``v_b`` must also satisfy
  ``u * delay_s + v_b**2 / (2 a) <= r - distance_m``, ``u`` the current speed towards the
  beam (PX4 takes the delay distance from the current velocity): the vehicle flies its
  current velocity until the new setpoint takes hold. Both together bound the distance
  flown during the delay by ``max(u, v_b) * delay_s``, which keeps the distance when the
  setpoint is tracked with a real delay or held for a control period, where the first
  form alone overshoots by a good part of ``delay * v`` (``tests/test_collision.py``).
- **The setpoint keeps its direction and is scaled** so that its component towards every
  beam ``j`` it points towards (``cos(angle to beam j) > 0``) is at most ``v_b``; components
  away from a beam are never limited (the vehicle may always back off). As PX4.
- **Guidance** (``guide_angle_rad``, PX4's ``CP_GUIDE_ANG``): when the setpoint is limited,
  its direction may be bent to the direction of a beam within ``+-guide_angle_rad`` of it,
  when flying that way at the speed allowed there makes more progress along the commanded
  direction (allowed speed times the cosine of the bend) than the limited original.
- **No data**: a reading that is NaN, infinite, negative or above ``range_max_m`` is no
  data. A direction inside the sector of a beam without data is blocked (no motion that
  way); a direction outside every beam's sector (behind the vehicle: our 9 beams cover
  -101.25..+101.25 deg from the heading, each beam +-11.25 deg) is blocked unless
  ``go_no_data``. As PX4: ``CP_GO_NO_DATA`` allows motion only where no sensor looks, a
  sensor that looks and reports nothing still blocks.
- **A reading equal to range_max_m** is what ``fdm.sensors.RangeFinders`` reports when
  the beam hits nothing: "free up to the maximum range", a valid reading that limits the
  speed only as an obstacle at ``range_max_m`` would (nothing at 100 m and 5 m/s).

Differences from PX4, on purpose: PX4 spreads each reading over the 5-degree bins of the
sensor's field of view and limits against every bin; here a reading limits along its
beam's centre line only (our beams are rays), and a bent setpoint goes exactly along a
beam. PX4's velocity limit also uses the position-controller gain and jerk limit; here
the stopping distance is the delay term plus constant-deceleration braking.

``distance_m < 0`` switches the limiter off: the setpoint comes back unchanged.

Frames and units: headings in radians clockwise from north; the setpoint is (north, east)
in m/s; beam offsets are body-frame angles from the heading (positive = right), so a
beam looks along ``yaw_rad + offset``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numba as nb
import numpy as np

from fdm.errors import UsageError
from fdm.geometry import PARALLEL_MIN_AGENTS, wrap_pi
from fdm.sensors import RANGE_MAX_M

#: Projections at or below this do not count as "towards the beam" (PX4 uses 0.01).
_TOWARDS_MIN = 1e-3
#: A limited speed this close to the commanded one counts as not limited (m/s).
_ACTIVE_TOL_M_S = 1e-9


@dataclass(frozen=True)
class CollisionParams:
    """Collision-prevention parameters (PX4's ``CP_*``, in SI units).

    ``distance_m`` = ``CP_DIST`` (the distance to keep from what a beam sees; negative =
    off), ``delay_s`` = ``CP_DELAY`` (sensor plus setpoint-tracking delay),
    ``guide_angle_rad`` = ``CP_GUIDE_ANG`` (how far the setpoint may be bent towards a
    freer beam; 0 = no guidance), ``go_no_data`` = ``CP_GO_NO_DATA`` (allow motion where
    no beam looks), ``brake_accel_m_s2`` the deceleration the vehicle can brake with,
    ``range_max_m`` the beams' maximum range (readings above it are no data).
    """

    distance_m: float = -1.0
    delay_s: float = 0.4
    guide_angle_rad: float = math.radians(30.0)
    go_no_data: bool = False
    brake_accel_m_s2: float = 3.0
    range_max_m: float = RANGE_MAX_M

    def __post_init__(self) -> None:
        checks = (
            ("distance_m", math.isfinite(self.distance_m), "a finite number (negative = off)"),
            ("delay_s", math.isfinite(self.delay_s) and self.delay_s >= 0, "a number >= 0"),
            (
                "guide_angle_rad",
                math.isfinite(self.guide_angle_rad) and 0 <= self.guide_angle_rad <= math.pi,
                "in [0, pi]",
            ),
            (
                "brake_accel_m_s2",
                math.isfinite(self.brake_accel_m_s2) and self.brake_accel_m_s2 > 0,
                "a finite number > 0",
            ),
            (
                "range_max_m",
                math.isfinite(self.range_max_m) and self.range_max_m > 0,
                "a finite number > 0",
            ),
        )
        for name, ok, allowed in checks:
            if not ok:
                raise UsageError(
                    f"collision prevention: {name} must be {allowed}, got {getattr(self, name)}"
                )

    @functools.cached_property
    def _packed(self) -> np.ndarray:
        """The float parameters in the order the kernel reads them (cos of the guide angle)."""
        return np.array(
            [self.distance_m, self.delay_s, math.cos(self.guide_angle_rad) - 1e-12,
             self.brake_accel_m_s2, self.range_max_m]
        )  # fmt: skip

    @functools.cached_property
    def _flags(self) -> np.ndarray:
        """The kernel's switches: go_no_data, delay from the current velocity, guidance."""
        return np.array([self.go_no_data, False, self.guide_angle_rad > 0.0], dtype=np.int64)

    @functools.cached_property
    def _flags_current(self) -> np.ndarray:
        f = self._flags.copy()
        f[1] = 1
        return f

    @property
    def enabled(self) -> bool:
        """Whether the limiter acts (``distance_m >= 0``)."""
        return self.distance_m >= 0.0


class CollisionLimit(NamedTuple):
    """What :func:`limit_velocity` returns.

    ``velocity_ne_m_s`` (N, 2) the limited setpoint (north, east) m/s; ``active`` (N,) bool
    where it differs from the commanded one (slowed, stopped or bent).
    """

    velocity_ne_m_s: np.ndarray
    active: np.ndarray


def stopping_speed_m_s(
    free_m: np.ndarray | float, delay_s: float, brake_accel_m_s2: float
) -> np.ndarray:
    """The largest speed v with ``v * delay_s + v**2 / (2 a) <= free_m`` (free_m clipped at 0)."""
    d = np.maximum(np.asarray(free_m, dtype=np.float64), 0.0)
    ad = brake_accel_m_s2 * delay_s
    return np.asarray(np.sqrt(ad * ad + 2.0 * brake_accel_m_s2 * d) - ad)


@functools.lru_cache(maxsize=16)
def beam_geometry(offsets_bytes: bytes) -> np.ndarray:
    """The beam geometry the kernel reads, as one (B + 3, B) array.

    Rows: cos and sin of the offsets, the cos of the beam-to-beam angles (B rows), the cos
    of the sector half-width (a direction that close to a beam is covered). Each beam's
    sector reaches half-way to its nearest neighbour (pi for a single beam). One array,
    so that the kernel's call stays cheap.
    """
    off = np.frombuffer(offsets_bytes, dtype=np.float64)
    if off.size == 1:
        half = math.pi
    else:
        w = np.sort(wrap_pi(off))
        half = 0.5 * float(np.min(np.diff(np.concatenate([w, w[:1] + 2.0 * np.pi]))))
    geo = np.empty((off.size + 3, off.size))
    geo[0], geo[1] = np.cos(off), np.sin(off)
    geo[2:-1] = np.cos(off[:, None] - off[None, :])
    geo[-1] = math.cos(half) - 1e-12
    return geo


# The kernel works on cosines: the cosine of the angle between a direction (c, s) in the
# body frame and beam j is c * cos_off[j] + s * sin_off[j], no trigonometry per beam.


@nb.njit(cache=True, inline="always")
def _cap_speed(proj, valid, vb, cap):  # type: ignore[no-untyped-def]
    """Largest speed <= cap whose component towards every valid beam j is <= vb[j]."""
    v = cap
    for j in range(proj.shape[0]):
        if valid[j] and proj[j] > _TOWARDS_MIN and vb[j] < v * proj[j]:
            v = vb[j] / proj[j]
    return v


@nb.njit(cache=True, inline="always")
def _limit_agent(i, ranges, yaw, sp, cur, out, active, geo, par, flags, valid, vb, proj):  # type: ignore[no-untyped-def]
    cos_off, sin_off, cos_half = geo[0], geo[1], geo[-1, 0]
    dist, delay, cos_guide, accel, rmax = par[0], par[1], par[2], par[3], par[4]
    go_no_data, use_current, guide = flags[0] != 0, flags[1] != 0, flags[2] != 0
    vn, ve = sp[i, 0], sp[i, 1]
    out[i, 0], out[i, 1] = vn, ve
    active[i] = False
    speed = math.sqrt(vn * vn + ve * ve)
    if speed == 0.0:
        return
    cy, sy = math.cos(yaw[i]), math.sin(yaw[i])
    # the setpoint's direction in the body frame, and the current velocity's
    c0, s0 = (vn * cy + ve * sy) / speed, (ve * cy - vn * sy) / speed
    un, ue = cur[i, 0] * cy + cur[i, 1] * sy, cur[i, 1] * cy - cur[i, 0] * sy
    ad = accel * delay
    nearest, best = -1, cos_half
    for j in range(cos_off.shape[0]):
        rj = ranges[i, j]
        valid[j] = rj >= 0.0 and rj <= rmax  # False for NaN
        free = rj - dist if valid[j] else 0.0
        vb[j] = math.sqrt(ad * ad + 2.0 * accel * max(free, 0.0)) - ad
        if use_current:  # and no faster than the current velocity allows
            free -= delay * max(un * cos_off[j] + ue * sin_off[j], 0.0)
            vb[j] = min(vb[j], math.sqrt(2.0 * accel * max(free, 0.0)))
        proj[j] = c0 * cos_off[j] + s0 * sin_off[j]
        if proj[j] >= best:
            nearest, best = j, proj[j]
    if nearest < 0:
        v0 = speed if go_no_data else 0.0  # outside every sector
    else:
        v0 = speed if valid[nearest] else 0.0  # a beam looks that way and sees nothing
    v0 = _cap_speed(proj, valid, vb, v0)
    if v0 >= speed - _ACTIVE_TOL_M_S:
        return  # unconstrained: the setpoint comes back bit for bit
    bent, best_v, best_score = -1, v0, v0
    if guide:
        for k in range(cos_off.shape[0]):
            # a beam within the guidance angle, not the setpoint's own direction
            if valid[k] and proj[k] >= cos_guide and proj[k] < 1.0 - 1e-15:
                vk = _cap_speed(geo[2 + k], valid, vb, speed)
                if vk * proj[k] > best_score + 1e-12:
                    bent, best_v, best_score = k, vk, vk * proj[k]
    if bent < 0:
        scale = v0 / speed
        out[i, 0], out[i, 1] = vn * scale, ve * scale
    else:  # along beam ``bent``: its body direction rotated by the heading
        cb, sb = cos_off[bent], sin_off[bent]
        out[i, 0] = best_v * (cb * cy - sb * sy)
        out[i, 1] = best_v * (sb * cy + cb * sy)
    active[i] = True


@nb.njit(cache=True)
def _limit_serial(ranges, yaw, sp, cur, out, active, geo, par, flags):  # type: ignore[no-untyped-def]
    b = ranges.shape[1]
    valid = np.empty(b, dtype=np.bool_)
    vb, proj = np.empty(b), np.empty(b)
    for i in range(ranges.shape[0]):
        _limit_agent(i, ranges, yaw, sp, cur, out, active, geo, par, flags, valid, vb, proj)


@nb.njit(cache=True, parallel=True)
def _limit_parallel(ranges, yaw, sp, cur, out, active, geo, par, flags):  # type: ignore[no-untyped-def]
    b = ranges.shape[1]
    for i in nb.prange(ranges.shape[0]):
        valid = np.empty(b, dtype=np.bool_)
        vb, proj = np.empty(b), np.empty(b)
        _limit_agent(i, ranges, yaw, sp, cur, out, active, geo, par, flags, valid, vb, proj)


def limit_velocity(
    ranges_m: np.ndarray,
    beam_offsets_rad: np.ndarray,
    yaw_rad: np.ndarray | float,
    velocity_ne_m_s: np.ndarray,
    params: CollisionParams,
    current_velocity_ne_m_s: np.ndarray | None = None,
) -> CollisionLimit:
    """Limit horizontal velocity setpoints so that every vehicle can stop short of obstacles.

    ``ranges_m`` (N, B) readings of B horizontal beams, ``beam_offsets_rad`` (B,) their
    body-frame angles from the heading (positive = right of it), ``yaw_rad`` (N,) (or a
    scalar) the vehicles' headings clockwise from north, ``velocity_ne_m_s`` (N, 2) the
    commanded (north, east) velocity in m/s. Returns the limited setpoints and where the
    limiter acted (:class:`CollisionLimit`); see the module docstring for the semantics.
    ``current_velocity_ne_m_s`` (N, 2), when given, is the vehicle's velocity now: the
    distance flown during ``delay_s`` is then bounded with it as well as with the setpoint.
    Rows are independent: a batch gives what each row alone gives. The inputs are not
    modified; with ``params.distance_m < 0`` the output is a copy of the input.
    """
    ranges = np.ascontiguousarray(ranges_m, dtype=np.float64)
    sp = np.ascontiguousarray(velocity_ne_m_s, dtype=np.float64)
    n = ranges.shape[0]
    if ranges.ndim != 2 or sp.shape != (n, 2):
        raise ValueError(
            f"limit_velocity needs ranges (N, B) and setpoints (N, 2), got {ranges.shape} "
            f"and {sp.shape}"
        )
    out = sp.copy()
    active = np.zeros(n, dtype=bool)
    if not params.enabled or n == 0:
        return CollisionLimit(out, active)
    geo = beam_geometry(np.ascontiguousarray(beam_offsets_rad, dtype=np.float64).tobytes())
    if geo.shape[1] != ranges.shape[1]:
        raise ValueError(f"{geo.shape[1]} beam offsets for {ranges.shape[1]} readings")
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    if yaw.shape != (n,):
        yaw = np.ascontiguousarray(np.broadcast_to(yaw, (n,)))
    cur = (
        sp
        if current_velocity_ne_m_s is None
        else np.ascontiguousarray(current_velocity_ne_m_s, dtype=np.float64)
    )
    if cur.shape != sp.shape:
        raise ValueError(f"current velocity {cur.shape} does not match setpoints {sp.shape}")
    kernel = _limit_parallel if n >= PARALLEL_MIN_AGENTS else _limit_serial
    flags = params._flags_current if current_velocity_ne_m_s is not None else params._flags
    kernel(ranges, yaw, sp, cur, out, active, geo, params._packed, flags)
    return CollisionLimit(out, active)
