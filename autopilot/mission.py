"""The MAVLink mission protocol (upload, download, clear, set-current) and mission flight.

:class:`MissionProtocol` is a pure state machine: each handler takes one message, the link
it came in on and the clock, and returns ``(link, message)`` replies (link ``None`` =
every link). Items are stored as ``MISSION_ITEM_INT`` fields. :class:`MissionFlight` turns
the stored items into vehicle commands, as PX4's Mission mode does: straight lines between
waypoints at their altitudes, no obstacle avoidance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

Reply = tuple[int | None, mavlink.MAVLink_message]

CMD_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
CMD_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM
CMD_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_LAND = mavlink.MAV_CMD_NAV_LAND
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CMD_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED

#: Navigation commands Mission mode flies; other NAV commands (< 100) are refused at upload,
#: DO/CONDITION commands are stored and skipped in flight (except DO_CHANGE_SPEED).
FLOWN_NAV_COMMANDS = frozenset({CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_RTL, CMD_LAND, CMD_TAKEOFF})
GLOBAL_FRAMES = frozenset({0, 3, 5, 6})  # GLOBAL, GLOBAL_RELATIVE_ALT and their _INT forms
RELATIVE_FRAMES = frozenset({3, 6})
MISSION_FRAME = 2

#: Wall-clock retransmission period and tries of a pending MISSION_REQUEST_INT.
RETRY_PERIOD_S = 0.25
MAX_RETRIES = 8


@dataclass(frozen=True)
class MissionItem:
    """One stored item (MISSION_ITEM_INT fields; x/y are degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees → degE7)."""
        if msg.get_type() == "MISSION_ITEM" and msg.frame in GLOBAL_FRAMES:
            x, y = _deg_to_e7(msg.x), _deg_to_e7(msg.y)
        else:
            x, y = _clip_int(msg.x), _clip_int(msg.y)
        return cls(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
            msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z,
        )  # fmt: skip

    def problem(self) -> int | None:
        """A MAV_MISSION_RESULT error for an item the vehicle cannot fly, else None."""
        if self.command < 100 and self.command not in FLOWN_NAV_COMMANDS:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if self.command in FLOWN_NAV_COMMANDS:
            if self.frame not in GLOBAL_FRAMES:
                return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
            if self.command in (CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_TAKEOFF) and not (
                math.isfinite(self.z)
                and abs(self.x) <= 900_000_000
                and abs(self.y) <= 1_800_000_000
            ):
                return mavlink.MAV_MISSION_INVALID_PARAM7
        if not all(math.isfinite(p) or math.isnan(p) for p in (self.param1, self.param2)):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        return None


def _deg_to_e7(deg: float) -> int:
    return _clip_int(round(deg * 1e7)) if math.isfinite(deg) else 0


def _clip_int(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return int(min(max(v, -(2**31)), 2**31 - 1))


@dataclass
class _Upload:
    link: int
    sysid: int
    compid: int
    count: int
    items: list[MissionItem]
    last_request_wall_s: float
    retries: int = 0


class MissionProtocol:
    """Mission storage and the upload/download handshakes, one upload at a time.

    ``on_changed(uploader_link)`` is called after a completed upload or a clear, so the
    core can tell the other links (MAVSDK's mission-changed event).
    """

    def __init__(self, mav: mavlink.MAVLink, on_changed: Callable[[int], list[Reply]]) -> None:
        self.mav = mav
        self.items: list[MissionItem] = []
        self.current_seq = 0
        self._upload: _Upload | None = None
        # (link, sysid, compid, count) of the last completed upload: its final item sent again
        # means our MISSION_ACK was lost, so it is answered again (as PX4 does)
        self._done: tuple[int, int, int, int] | None = None
        self._on_changed = on_changed

    # -- upload -----------------------------------------------------------------------
    def handle_count(self, msg: mavlink.MAVLink_message, link: int, wall_s: float) -> list[Reply]:
        """MISSION_COUNT: start an upload (count 0 clears the mission)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
            return [(link, self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, msg.mission_type))]
        self._done = None
        if msg.count == 0:
            self._upload = None
            self.items, self.current_seq = [], 0
            return [(link, self._ack(src, mavlink.MAV_MISSION_ACCEPTED)), *self._on_changed(link)]
        if msg.count > 1000:
            return [(link, self._ack(src, mavlink.MAV_MISSION_NO_SPACE))]
        self._upload = _Upload(link, src[0], src[1], msg.count, [], wall_s)
        return [(link, self._request(0))]

    def handle_item(self, msg: mavlink.MAVLink_message, link: int, wall_s: float) -> list[Reply]:
        """MISSION_ITEM_INT / MISSION_ITEM during an upload."""
        up = self._upload
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if up is None and self._done is not None and self._done == (link, *src, msg.seq + 1):
            return [(link, self._ack(src, mavlink.MAV_MISSION_ACCEPTED))]
        if up is None or link != up.link or src != (up.sysid, up.compid):
            return [(link, self._ack(src, mavlink.MAV_MISSION_DENIED))] if up is None else []
        expected = len(up.items)
        if msg.seq == expected - 1:  # a duplicate: our request crossed it
            return []
        if msg.seq != expected:
            return [(link, self._request(expected))]
        item = MissionItem.from_message(msg)
        err = item.problem()
        if err is not None:
            self._upload = None
            return [(link, self._ack(src, err))]
        up.items.append(item)
        up.retries, up.last_request_wall_s = 0, wall_s
        if len(up.items) < up.count:
            return [(link, self._request(len(up.items)))]
        self._upload = None
        self._done = (link, up.sysid, up.compid, up.count)
        self.items = [replace(it, current=int(i == 0)) for i, it in enumerate(up.items)]
        self.current_seq = 0
        return [(link, self._ack(src, mavlink.MAV_MISSION_ACCEPTED)), *self._on_changed(link)]

    def tick(self, wall_s: float) -> list[Reply]:
        """Retransmit a pending item request; give the upload up after MAX_RETRIES."""
        up = self._upload
        if up is None or wall_s - up.last_request_wall_s < RETRY_PERIOD_S:
            return []
        up.retries += 1
        up.last_request_wall_s = wall_s
        if up.retries > MAX_RETRIES:
            self._upload = None
            return [
                (up.link, self._ack((up.sysid, up.compid), mavlink.MAV_MISSION_OPERATION_CANCELLED))
            ]
        return [(up.link, self._request(len(up.items)))]

    # -- download, clear, current -----------------------------------------------------
    def handle_request_list(self, msg: mavlink.MAVLink_message, link: int) -> list[Reply]:
        """MISSION_REQUEST_LIST → MISSION_COUNT (0 for fence/rally: none stored)."""
        n = len(self.items) if msg.mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
        return [
            (
                link,
                self.mav.mission_count_encode(
                    msg.get_srcSystem(), msg.get_srcComponent(), n, msg.mission_type
                ),
            )
        ]

    def handle_request(self, msg: mavlink.MAVLink_message, link: int) -> list[Reply]:
        """MISSION_REQUEST_INT → MISSION_ITEM_INT; legacy MISSION_REQUEST → MISSION_ITEM."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type != mavlink.MAV_MISSION_TYPE_MISSION or not (
            0 <= msg.seq < len(self.items)
        ):
            return [(link, self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type))]
        it = self.items[msg.seq]
        cur = int(it.seq == self.current_seq)
        if msg.get_type() == "MISSION_REQUEST":
            glob = it.frame in GLOBAL_FRAMES
            x = it.x * 1e-7 if glob else float(it.x)
            y = it.y * 1e-7 if glob else float(it.y)
            out = self.mav.mission_item_encode(
                src[0], src[1], it.seq, it.frame, it.command, cur, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, x, y, it.z, 0,
            )  # fmt: skip
        else:
            out = self.mav.mission_item_int_encode(
                src[0], src[1], it.seq, it.frame, it.command, cur, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
            )  # fmt: skip
        return [(link, out)]

    def handle_clear_all(self, msg: mavlink.MAVLink_message, link: int) -> list[Reply]:
        """MISSION_CLEAR_ALL → MISSION_ACK accepted."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.mission_type not in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_ALL):
            return [(link, self._ack(src, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type))]
        self.items, self.current_seq, self._upload, self._done = [], 0, None, None
        return [(link, self._ack(src, mavlink.MAV_MISSION_ACCEPTED)), *self._on_changed(link)]

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False when out of range."""
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = seq
        return True

    def mission_current(self, mission_state: int) -> mavlink.MAVLink_message:
        """MISSION_CURRENT for the stored mission."""
        return self.mav.mission_current_encode(self.current_seq, len(self.items), mission_state, 0)

    def _request(self, seq: int) -> mavlink.MAVLink_message:
        up = self._upload
        assert up is not None
        return self.mav.mission_request_int_encode(up.sysid, up.compid, seq, 0)

    def _ack(
        self, src: tuple[int, int], result: int, mission_type: int = 0
    ) -> mavlink.MAVLink_message:
        return self.mav.mission_ack_encode(src[0], src[1], result, mission_type)


@dataclass(frozen=True)
class Target:
    """Where mission flight goes next: world-frame position, altitude above home, kind."""

    north_m: float
    east_m: float
    altitude_m: float
    kind: str  # "takeoff", "waypoint", "loiter", "land", "rtl"
    acceptance_m: float
    seq: int


def item_target(
    item: MissionItem,
    to_local: Callable[[float, float], tuple[float, float]],
    ground_amsl_m: float,
    here: tuple[float, float, float],
    acceptance_m: float,
) -> Target | None:
    """The flight target of a NAV item, or None for DO/CONDITION items.

    Global x/y are degE7; altitude is relative to home for *_RELATIVE_ALT frames, AMSL
    otherwise. A zero lat/lon on TAKEOFF and LAND means "here" (as PX4 does).
    """
    if item.command not in FLOWN_NAV_COMMANDS:
        return None
    kinds = {CMD_TAKEOFF: "takeoff", CMD_WAYPOINT: "waypoint", CMD_LOITER_UNLIM: "loiter",
             CMD_LAND: "land", CMD_RTL: "rtl"}  # fmt: skip
    kind = kinds[item.command]
    if kind == "rtl":
        return Target(here[0], here[1], here[2], kind, acceptance_m, item.seq)
    if item.x == 0 and item.y == 0 and kind in ("takeoff", "land"):
        n, e = here[0], here[1]
    else:
        n, e = to_local(item.x * 1e-7, item.y * 1e-7)
    alt = item.z if item.frame in RELATIVE_FRAMES else item.z - ground_amsl_m
    if kind == "land":
        alt = here[2]
    acc = (
        item.param2
        if (kind == "waypoint" and math.isfinite(item.param2) and item.param2 > 0)
        else acceptance_m
    )
    return Target(n, e, alt, kind, acc, item.seq)


def goto_velocity(
    here: tuple[float, float, float],
    target: tuple[float, float, float],
    speed_m_s: float,
    climb_m_s: float,
    descent_m_s: float,
    gain_1_s: float = 0.6,
) -> tuple[float, float, float, float | None]:
    """Velocity-NED setpoint (m/s) and yaw (rad, None = keep) flying straight to ``target``.

    ``here``/``target`` are (north_m, east_m, altitude_m). Full speed along the line,
    slowing proportionally (``gain_1_s``) near the end; altitude error closed at the climb
    or descent limit; the nose points along the line while more than 1 m away.
    """
    dn, de = target[0] - here[0], target[1] - here[1]
    dist = math.hypot(dn, de)
    v = min(speed_m_s, gain_1_s * dist)
    vn, ve = (dn / dist * v, de / dist * v) if dist > 1e-6 else (0.0, 0.0)
    climb = min(max(gain_1_s * 1.5 * (target[2] - here[2]), -descent_m_s), climb_m_s)
    yaw = math.atan2(de, dn) if dist > 1.0 else None
    return vn, ve, -climb, yaw
