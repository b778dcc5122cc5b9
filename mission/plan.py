"""QGroundControl ``.plan`` files and vehicle mission items as :class:`~mission.schema.Mission`.

A ``.plan`` is JSON (``fileType: "Plan"``) whose ``mission.items`` are MAVLink mission
items (``command``, ``frame``, ``params[7]`` = param1..4, lat, lon, alt). The same
conversion serves missions downloaded from the vehicle (``fly --from-vehicle``), which
arrive as MISSION_ITEM_INT fields (``x``/``y`` in 1e-7 degrees).

Mapping (multirotor):
- departure: ``plannedHomePosition`` (a .plan) or the vehicle's home (downloaded);
- destinations: every NAV_WAYPOINT (16) and the position of a NAV_LAND (21) that has one,
  in order; NAV_TAKEOFF (22) only contributes its altitude;
- cruise altitude: the altitude of the first item that has one (relative frames only;
  the policy flies one altitude, later differing altitudes are ignored); speed:
  ``mission.hoverSpeed`` (a .plan) or the default;
- on arrival: ``land`` if the last item is NAV_LAND, ``rtl`` if it is
  NAV_RETURN_TO_LAUNCH (20), otherwise ``hold``.
Complex items (surveys, corridor scans) and other commands are rejected with a clear
error; the world is not part of a .plan and is given on the command line. Numbers must
be finite (JSON's ``1e999`` is infinity: refused), ``command`` and ``frame`` exact
integers (``16.9`` is refused, not truncated), and a waypoint's altitude above 0 m (a
negative one is refused, never replaced by the default; a take-off's 0 means "none").
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fdm.errors import UsageError
from mission.schema import Mission, mission_from_dict

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
#: Commands that only change speed/behaviour and can be skipped safely.
_IGNORED_COMMANDS = {
    178,  # DO_CHANGE_SPEED
    206,  # DO_SET_CAM_TRIGG_DIST
    2000,  # IMAGE_START_CAPTURE
    2001,  # IMAGE_STOP_CAPTURE
    530,  # SET_CAMERA_MODE
}
#: Frames whose altitude is relative to home: GLOBAL_RELATIVE_ALT(_INT), GLOBAL_TERRAIN_ALT.
_RELATIVE_FRAMES = {3, 6, 10, 11}
_GLOBAL_FRAMES = {0, 5}


@dataclass(frozen=True)
class Item:
    """One mission item in plain units (``lat_deg``/``lon_deg`` NaN when absent)."""

    command: int
    frame: int
    lat_deg: float
    lon_deg: float
    altitude_m: float


def _checked_item(it: Item, where: str) -> bool:
    """Whether the item has a position; UsageError for a bad command or position."""
    if it.command not in (
        MAV_CMD_NAV_WAYPOINT,
        MAV_CMD_NAV_LAND,
        MAV_CMD_NAV_TAKEOFF,
        MAV_CMD_NAV_RETURN_TO_LAUNCH,
    ):
        raise UsageError(
            f"{where}: unsupported command (allowed: 16 waypoint, 20 RTL, 21 land, 22 takeoff)"
        )
    has_pos = math.isfinite(it.lat_deg) and math.isfinite(it.lon_deg)
    if has_pos and (abs(it.lat_deg) > 90 or abs(it.lon_deg) > 180):
        raise UsageError(f"{where}: latitude/longitude out of range")
    return has_pos


def _item_altitude_m(it: Item, where: str) -> float | None:
    """The cruise altitude a waypoint or take-off gives (None: none); UsageError if bad."""
    if it.command not in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF):
        return None
    if not math.isfinite(it.altitude_m):
        return None
    if it.frame in _GLOBAL_FRAMES:
        raise UsageError(
            f"{where}: AMSL altitude frame {it.frame} not supported "
            "(allowed: relative-altitude frames 3, 6, 10, 11)"
        )
    # a take-off's 0 m is "no altitude given"; anything else must be above home
    takeoff_default = it.command == MAV_CMD_NAV_TAKEOFF and it.altitude_m == 0
    if it.altitude_m <= 0 and not takeoff_default:
        raise UsageError(f"{where}: altitude {it.altitude_m:g} m: must be > 0 m above home")
    return None if takeoff_default else float(it.altitude_m)


def mission_from_items(
    items: Sequence[Item],
    *,
    name: str,
    source: str,
    home_lat_deg: float | None,
    home_lon_deg: float | None,
    speed_m_s: float | None = None,
    extra: dict[str, Any] | None = None,
) -> Mission:
    """Build a validated mission from mission items (see the module docstring)."""
    destinations: list[dict[str, float]] = []
    altitude_m: float | None = None
    last_cmd: int | None = None
    for i, it in enumerate(items):
        where = f"{source}: mission item {i + 1} (command {it.command})"
        if it.command in _IGNORED_COMMANDS:
            continue
        has_pos = _checked_item(it, where)
        last_cmd = it.command
        item_altitude_m = _item_altitude_m(it, where)
        if altitude_m is None:
            altitude_m = item_altitude_m
        if it.command == MAV_CMD_NAV_WAYPOINT:
            if not has_pos:
                raise UsageError(f"{where}: waypoint without latitude/longitude")
            destinations.append({"lat_deg": it.lat_deg, "lon_deg": it.lon_deg})
        elif it.command == MAV_CMD_NAV_LAND and has_pos and (it.lat_deg or it.lon_deg):
            point = {"lat_deg": it.lat_deg, "lon_deg": it.lon_deg}
            if not destinations or destinations[-1] != point:  # "land at the last waypoint"
                destinations.append(point)
    if not destinations:
        raise UsageError(f"{source}: the mission has no waypoint with a position")
    on_arrival = {MAV_CMD_NAV_LAND: "land", MAV_CMD_NAV_RETURN_TO_LAUNCH: "rtl"}.get(
        last_cmd or 0, "hold"
    )
    data: dict[str, Any] = {
        "name": name,
        "destinations": destinations,
        "on_arrival": on_arrival,
    }
    cruise: dict[str, float] = {}
    if altitude_m is not None:
        cruise["altitude_m"] = altitude_m
    if speed_m_s is not None and speed_m_s > 0:
        cruise["speed_m_s"] = speed_m_s
    if cruise:
        data["cruise"] = cruise
    if home_lat_deg is not None and home_lon_deg is not None:
        data["departure"] = {"lat_deg": home_lat_deg, "lon_deg": home_lon_deg}
    if extra:
        data.update(extra)
    return mission_from_dict(data, source)


def _num(x: Any, what: str) -> float:
    """A finite JSON number or null as float (null -> NaN, "absent"); UsageError otherwise.

    ``what`` names the field for the message (JSON's ``1e999``, ``NaN`` and ``Infinity``
    parse as non-finite floats and are refused here).
    """
    if x is None:
        return math.nan
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise UsageError(f"{what}: must be a number or null (got {x!r:.40})")
    try:
        value = float(x)
    except OverflowError:  # an integer too large for a float
        raise UsageError(
            f"{what}: must be a finite number (got an integer too large for a float)"
        ) from None
    if not math.isfinite(value):
        raise UsageError(f"{what}: must be a finite number (got {x!r})")
    return value


def _exact_int(x: Any, what: str) -> int:
    """A JSON integer (``16`` or ``16.0``, never ``16.9``, ``true`` or ``1e999``)."""
    value = _num(x, what)
    if math.isnan(value) or value != int(value):
        raise UsageError(f"{what}: must be an integer (got {x!r:.40})")
    return int(value)


def _safe_name(stem: str) -> str:
    name = "".join(c if c.isalnum() or c in "._-" else "_" for c in stem)[:80]
    return name or "plan"


def load_plan(path: str | Path, extra: dict[str, Any] | None = None) -> Mission:
    """Load a QGroundControl ``.plan`` file as a mission (no world: give it separately).

    ``extra`` adds or overrides top-level mission fields (e.g. ``policy``).
    """
    p = Path(path)
    src = str(p)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{src}: plan file not found") from None
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError, int limits
        line = getattr(exc, "lineno", None)
        where = f" at line {line}" if line else ""
        raise UsageError(f"{src}: not a valid QGroundControl .plan (JSON error{where})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise UsageError(f'{src}: not a QGroundControl .plan (fileType must be "Plan")')
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise UsageError(f"{src}: mission.items: required list of mission items is missing")
    home = mission.get("plannedHomePosition")
    home_lat = home_lon = None
    if home is not None:
        where = f"{src}: mission.plannedHomePosition"
        if not isinstance(home, list) or len(home) < 2:
            raise UsageError(f"{where}: must be [lat_deg, lon_deg, alt_m]")
        home_lat, home_lon = _num(home[0], where), _num(home[1], where)
        if math.isnan(home_lat) or math.isnan(home_lon):
            raise UsageError(f"{where}: latitude and longitude must be numbers")
    items: list[Item] = []
    for i, raw in enumerate(_flatten(mission["items"], src)):
        where = f"{src}: mission.items[{i}]"
        params = raw.get("params")
        if "command" not in raw or not isinstance(params, list) or len(params) != 7:
            raise UsageError(
                f"{where}: a SimpleItem needs 'command', 'frame' and 'params' (7 numbers or null)"
            )
        items.append(
            Item(
                command=_exact_int(raw["command"], f"{where}.command"),
                frame=_exact_int(raw.get("frame", 3), f"{where}.frame"),
                lat_deg=_num(params[4], f"{where}.params[4] (latitude)"),
                lon_deg=_num(params[5], f"{where}.params[5] (longitude)"),
                altitude_m=_num(params[6], f"{where}.params[6] (altitude)"),
            )
        )
    speed = mission.get("hoverSpeed")
    speed_m_s = None if speed is None else _num(speed, f"{src}: mission.hoverSpeed")
    if speed_m_s is not None and math.isnan(speed_m_s):
        speed_m_s = None
    return mission_from_items(
        items,
        name=_safe_name(p.stem),
        source=src,
        home_lat_deg=home_lat,
        home_lon_deg=home_lon,
        speed_m_s=speed_m_s,
        extra=extra,
    )


def _flatten(raw_items: Iterable[Any], src: str) -> Iterable[dict[str, Any]]:
    for i, raw in enumerate(raw_items):
        if not isinstance(raw, dict):
            raise UsageError(f"{src}: mission.items[{i}]: must be an object")
        kind = raw.get("type", "SimpleItem")
        if kind != "SimpleItem":
            raise UsageError(
                f"{src}: mission.items[{i}]: item type {kind!r} not supported (allowed: SimpleItem)"
            )
        yield raw


def items_from_mavsdk(raw_items: Sequence[Any]) -> list[Item]:
    """Convert MAVSDK ``MissionRaw.MissionItem`` objects (MISSION_ITEM_INT) to :class:`Item`."""
    out: list[Item] = []
    for it in raw_items:
        # MISSION_ITEM_INT carries latitude/longitude in 1e-7 degrees for every global frame.
        out.append(
            Item(
                command=int(it.command),
                frame=int(it.frame),
                lat_deg=float(it.x) * 1e-7,
                lon_deg=float(it.y) * 1e-7,
                altitude_m=float(it.z),
            )
        )
    return out


def write_plan(
    path: str | Path,
    home_lat_deg: float,
    home_lon_deg: float,
    waypoints: Sequence[tuple[float, float]],
    altitude_m: float,
    speed_m_s: float = 5.0,
    land: bool = True,
) -> None:
    """Write a minimal QGroundControl .plan: take-off, waypoints, optional land."""
    items: list[dict[str, Any]] = []

    def simple(cmd: int, lat: float | None, lon: float | None, alt: float) -> dict[str, Any]:
        return {
            "type": "SimpleItem",
            "autoContinue": True,
            "command": cmd,
            "doJumpId": len(items) + 1,
            "frame": 3,
            "params": [0, 0, 0, None, lat, lon, alt],
            "Altitude": alt,
            "AltitudeMode": 1,
            "AMSLAltAboveTerrain": None,
        }

    items.append(simple(MAV_CMD_NAV_TAKEOFF, home_lat_deg, home_lon_deg, altitude_m))
    for lat, lon in waypoints:
        items.append(simple(MAV_CMD_NAV_WAYPOINT, lat, lon, altitude_m))
    if land:
        lat, lon = waypoints[-1]
        items.append(simple(MAV_CMD_NAV_LAND, lat, lon, 0.0))
    doc = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "cruiseSpeed": 15,
            "hoverSpeed": speed_m_s,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home_lat_deg, home_lon_deg, 0],
            "items": items,
        },
    }
    Path(path).write_text(json.dumps(doc, indent=2), encoding="utf-8")
