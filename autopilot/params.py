"""The parameter table: every parameter with its unit, default, minimum and maximum.

Names follow PX4 where PX4 has the parameter (``MIS_TAKEOFF_ALT``, ``RTL_RETURN_ALT``,
``COM_OF_LOSS_T``, ``COM_OBL_RC_ACT``, ``GF_ACTION``, ``CP_DIST``, ...) so ground stations
and MAVSDK find them, with PX4's units, defaults and ranges (``CP_GUIDE_ANG`` in degrees,
as PX4); simulator-only ones start with ``SIM_``. Defaults that depend on the world
(``RTL_RETURN_ALT`` above its tallest building) come from :func:`specs_for_world`.
Integer parameters travel as ``MAV_PARAM_TYPE_INT32`` in PX4's byte-wise encoding (the
int's four bytes in the float field), reals as ``MAV_PARAM_TYPE_REAL32``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, replace

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter of the table.

    ``name`` (<= 16 chars), ``default``, inclusive ``[minimum, maximum]``, ``unit`` (SI,
    "" when unitless), ``is_int`` for enum/integer parameters, one-line ``description``.
    """

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str
    is_int: bool
    description: str

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")
        if not self.minimum <= self.default <= self.maximum:
            raise ValueError(f"default of {self.name} outside [{self.minimum}, {self.maximum}]")


def _f(name: str, default: float, lo: float, hi: float, unit: str, text: str) -> ParamSpec:
    return ParamSpec(name, default, lo, hi, unit, False, text)


def _i(name: str, default: int, lo: int, hi: int, text: str) -> ParamSpec:
    return ParamSpec(name, float(default), float(lo), float(hi), "", True, text)


#: The table, in the order PARAM_REQUEST_LIST sends it (param_index is the position).
PARAM_SPECS: tuple[ParamSpec, ...] = (
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, "m", "takeoff altitude above home when p7 is NaN"),
    _f("RTL_RETURN_ALT", 60.0, 0.0, 1000.0, "m", "RTL climbs to this altitude above home"),
    _f("RTL_DESCEND_ALT", 30.0, 2.0, 1000.0, "m", "RTL descends to this altitude above home"),
    _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "RTL hover at RTL_DESCEND_ALT (-1 never land)"),
    _f("MPC_XY_CRUISE", 5.0, 1.0, 12.0, "m/s", "horizontal speed in Mission and RTL"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "climb rate in Mission and RTL"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "descent rate in Mission and RTL"),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "waypoint acceptance radius"),
    _f("COM_OF_LOSS_T", 0.5, 0.0, 60.0, "s", "offboard setpoint loss timeout (vehicle time)"),
    _i("COM_OBL_RC_ACT", 0, 0, 5, "offboard loss action: 0-2,5 Hold, 3 RTL, 4 Land"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "auto-disarm after landing (-1 never)"),
    _i("GF_ACTION", 2, 0, 5, "geofence action: 0 none,1 warn,2 Hold,3 RTL,4 terminate,5 Land"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "max distance from home (0 off)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 1000.0, "m", "max altitude above home (0 off)"),
    _i("NAV_DLL_ACT", 0, 0, 5, "ground-station link loss action: 0 off, 2 Hold, 3 RTL, 5 Land"),
    _f("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "s", "ground-station heartbeat loss timeout (wall)"),
    _f("CP_DIST", -1.0, -1.0, 15.0, "m", "collision prevention distance (negative: off)"),
    _f("CP_DELAY", 0.4, 0.0, 1.0, "s", "collision prevention sensor + tracking delay"),
    _f("CP_GUIDE_ANG", 30.0, 0.0, 90.0, "deg", "collision prevention guidance angle"),
    _i("CP_GO_NO_DATA", 0, 0, 1, "collision prevention: 1 moves where no sensor looks"),
    _f("SIM_RNG_RATE", 20.0, 0.0, 50.0, "Hz", "DISTANCE_SENSOR rate (each of the nine)"),
    _f("SIM_POS_RATE", 50.0, 0.0, 100.0, "Hz", "position/attitude telemetry rate"),
    _i("MAV_SYS_ID", 1, 1, 1, "system id (read-only here)"),
    _i("MAV_TYPE", 2, 2, 2, "MAV_TYPE_QUADROTOR (read-only)"),
    _i("SYS_AUTOSTART", 4001, 4001, 4001, "airframe (generic quadrotor, read-only)"),
    # failsafes on position and battery (PX4's names, units and defaults)
    _f("EKF2_NOAID_TOUT", 5.0, 0.5, 60.0, "s", "dead-reckoning limit: position lost after"),
    _f("COM_POS_FS_DELAY", 1.0, 0.0, 100.0, "s", "position loss to failsafe (Descend) delay"),
    _f("BAT1_CAPACITY", 5000.0, 1.0, 100000.0, "mAh", "battery capacity (simulated pack)"),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "", "battery low: warning at this charge fraction"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "", "battery critical: COM_LOW_BAT_ACT acts"),
    _f("BAT_EMERGEN_THR", 0.05, 0.03, 0.5, "", "battery emergency: land (act 3)"),
    _i("COM_LOW_BAT_ACT", 0, 0, 3, "battery action: 0 warn, 2 Land, 3 RTL crit/Land emerg"),
    # fault injection and simulated weather (PX4 SITL / ArduPilot SITL names)
    _i("SYS_FAILURE_EN", 0, 0, 1, "1 enables MAV_CMD_INJECT_FAILURE"),
    _f("SIM_WIND_SPD", 0.0, 0.0, 30.0, "m/s", "mean wind speed"),
    _f("SIM_WIND_DIR", 0.0, 0.0, 360.0, "deg", "direction the wind blows from (0 north)"),
    _f("SIM_WIND_TURB", 0.0, 0.0, 10.0, "m/s", "turbulence: gust velocity standard deviation"),
    _f("SIM_WIND_GUST", 0.0, 0.0, 20.0, "m/s", "discrete gusts: peak extra wind speed"),
    # Position mode flown from MANUAL_CONTROL (autopilot.manual)
    _f("MPC_VEL_MANUAL", 10.0, 3.0, 20.0, "m/s", "Position mode: full-stick horizontal speed"),
    _f("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "Position mode: full-stick yaw rate"),
    _f("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "manual control (stick) loss timeout (wall)"),
    _i("NAV_RCL_ACT", 2, 0, 6, "stick loss action: 1 Hold, 2 RTL, 3 Land, 5 term, else Hold"),
)

#: Parameters whose values must stay in this (non-decreasing) order; a write that breaks
#: the order is refused (PX4 needs emergency <= critical <= low).
ORDERED_PARAMS = ("BAT_EMERGEN_THR", "BAT_CRIT_THR", "BAT_LOW_THR")


#: Clearance above the tallest building that the world default of RTL_RETURN_ALT keeps (m).
RTL_BUILDING_MARGIN_M = 10.0


def specs_for_world(
    tallest_building_m: float, specs: tuple[ParamSpec, ...] = PARAM_SPECS
) -> tuple[ParamSpec, ...]:
    """``specs`` with the defaults a vehicle flying among buildings this tall needs.

    ``RTL_RETURN_ALT`` defaults to ``tallest_building_m + RTL_BUILDING_MARGIN_M`` (rounded
    up to the metre) or PX4's 60 m where that is higher, so an RTL started anywhere in the
    city climbs above every roof before it turns for home. Its maximum is 1000 m (PX4 1.9
    capped it at 150 m; the cities here have 200 m towers).
    """
    out = []
    for spec in specs:
        if spec.name == "RTL_RETURN_ALT":
            alt = max(spec.default, float(math.ceil(tallest_building_m + RTL_BUILDING_MARGIN_M)))
            spec = replace(spec, default=min(alt, spec.maximum))
        out.append(spec)
    return tuple(out)


def encode_value(spec: ParamSpec, value: float) -> tuple[float, int]:
    """(float field, param_type) of PARAM_VALUE for ``value``; ints are byte-wise."""
    if spec.is_int:
        (as_float,) = struct.unpack("<f", struct.pack("<i", int(value)))
        return as_float, MAV_PARAM_TYPE_INT32
    return float(value), MAV_PARAM_TYPE_REAL32


def decode_value(spec: ParamSpec, raw: float, param_type: int) -> float:
    """The value a PARAM_SET carries, for ``spec``.

    INT32 (and the other integer types) are byte-wise; a REAL32 sent for an integer
    parameter (some ground stations do) is taken as a number and must be integral.
    """
    if param_type in (1, 2, 3, 4, 5, 6):  # UINT8..INT32: PX4 byte-wise encoding
        (as_int,) = struct.unpack("<i", struct.pack("<f", raw))
        return float(as_int)
    return float(raw)


class ParamTable:
    """Current values of every parameter in :data:`PARAM_SPECS`, with validated writes."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS) -> None:
        self.specs = specs
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values = [s.default for s in specs]

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def index_of(self, name: str) -> int:
        """Position of ``name`` in the table (KeyError when unknown)."""
        return self._index[name]

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name`` (KeyError when unknown)."""
        return self.specs[self._index[name]]

    def check(self, name: str, value: float) -> str | None:
        """Why ``value`` cannot be written to ``name``, or None when it can."""
        if name not in self._index:
            return f"unknown parameter {name}"
        spec = self.spec(name)
        if not math.isfinite(value):
            return f"{name}: value must be finite"
        if not spec.minimum <= value <= spec.maximum:
            return f"{name}: {value:g} outside [{spec.minimum:g}, {spec.maximum:g}]"
        if spec.is_int and value != int(value):
            return f"{name}: must be an integer"
        if name in ORDERED_PARAMS and all(n in self._index for n in ORDERED_PARAMS):
            values = [value if n == name else self[n] for n in ORDERED_PARAMS]
            if any(a > b for a, b in zip(values, values[1:], strict=False)):
                return f"{name}: {' <= '.join(ORDERED_PARAMS)} must hold"
        return None

    def set(self, name: str, value: float) -> str | None:
        """Write ``value``; returns None on success or the reason it was refused."""
        reason = self.check(name, value)
        if reason is None:
            self._values[self._index[name]] = float(value)
        return reason

    def reset(self) -> None:
        """Back to the defaults."""
        self._values = [s.default for s in self.specs]
