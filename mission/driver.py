"""The async MAVSDK driver: connects, takes off, runs the decision core, lands, reports.

Everything here is an adapter around :class:`mission.companion.Companion`. It uses the
native MAVSDK 4 binding through ``mavsdk.asyncio``; every wait has a deadline (wall
seconds; flight phases scale theirs by the simulator's speed-up) and every failure ends in
a :class:`FlightResult` with an outcome and a one-line message, never in a hang.

Telemetry sources (see ``shared/notes/mavsdk-px4-facts.md``):
- GLOBAL_POSITION_INT (the vehicle's Kalman estimate: position, ``hdg`` heading, vehicle
  clock ``time_boot_ms``) and the nine DISTANCE_SENSOR beams (ids 0..8) and HEARTBEAT
  (``system_status`` EMERGENCY = crashed) through ``MavlinkDirect``, time-stamped in the
  MAVSDK callback thread so the decision latency is measured from arrival;
- flight mode, armed, in-air, health, home and STATUSTEXT through ``Telemetry``;
- connection state from ``System``.
Setpoints go out with ``Offboard.set_velocity_ned``; MAVSDK re-sends the last one at
20 Hz while the policy decides once per control period.
"""

from __future__ import annotations

import asyncio
import collections
import functools
import gc
import json
import math
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from fdm.geometry import wrap_pi
from mission.companion import (
    NUM_BEAMS,
    Companion,
    CoreLimits,
    Decision,
    DecisionClock,
    Telemetry,
)
from mission.geo import Route, geodetic_to_local
from mission.schema import GEOFENCE_ACTION

T = TypeVar("T")

#: MAVLink MAV_STATE_EMERGENCY (the endpoint reports a crash with it).
_MAV_STATE_EMERGENCY = 6
#: The STATUSTEXTs the vehicle (``autopilot.protocol.Endpoint``) sends when it crashes or
#: its flight is terminated, exactly; the HEARTBEAT's MAV_STATE_EMERGENCY says it too. Other
#: texts that mention a collision ("collision prevention engaged", PX4's "Obstacle ahead")
#: are warnings of a vehicle still flying.
CRASH_STATUSTEXTS = frozenset({
    "collision with a building: vehicle crashed",
    "motor failure: the vehicle fell and crashed",
    "forced disarm in air: flight terminated",
    "flight termination",
    "Geofence breached: flight terminated",
})  # fmt: skip


def is_crash_statustext(text: str) -> bool:
    """Whether a vehicle STATUSTEXT reports a crash (one of :data:`CRASH_STATUSTEXTS`)."""
    return text.strip() in CRASH_STATUSTEXTS


#: PX4 custom modes (main, sub) of the HEARTBEAT -> the names MAVSDK's ``FlightMode`` uses.
PX4_MODE_NAMES = {
    (1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (4, 1): "READY", (4, 2): "TAKEOFF",
    (4, 3): "HOLD", (4, 4): "MISSION", (4, 5): "RETURN_TO_LAUNCH", (4, 6): "LAND",
    (5, 0): "ACRO", (6, 0): "OFFBOARD", (7, 0): "STABILIZED",
}  # fmt: skip
_MAV_AUTOPILOT_PX4 = 12
_MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def px4_mode_name(base_mode: int, custom_mode: int) -> str | None:
    """The flight mode a PX4 HEARTBEAT reports (None when it is not one of the table's)."""
    if not base_mode & _MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    return PX4_MODE_NAMES.get(((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF))


#: PX4's upper limit of MIS_TAKEOFF_ALT; higher cruise altitudes are reached in offboard.
TAKEOFF_ALT_MAX_M = 80.0
#: PX4 COM_OBL_RC_ACT values for the mission's link-loss action.
OFFBOARD_LOSS_ACTION = {"rtl": 3, "land": 4, "hold": 5}

#: Between decisions, the nose-first velocity setpoint is refreshed at most this often
#: (vehicle seconds).
NOSE_FIRST_PERIOD_S = 0.1


class FlightAbort(Exception):
    """Ends a flight early with an outcome and a one-line reason."""

    def __init__(self, message: str, outcome: str = "aborted") -> None:
        super().__init__(message)
        self.outcome = outcome


@dataclass
class DriverOptions:
    """How the driver talks to the vehicle.

    ``speedup`` is the vehicle's simulated-time factor (1 for a real vehicle): flight
    deadlines and the control period are divided by it. ``progress`` receives one-line
    status strings. ``hooks`` maps a phase name (``"connected"``, ``"offboard"``,
    ``"navigating"``) to a callback run when it is reached (tests inject faults there).
    ``vehicle_label`` is the address the user gave (messages name it, not an internal
    relay port). The flight's record streams out through ``on_row`` (each trajectory
    row) and ``on_event`` (each flight event: take-off, a leg, ...). ``vehicle_status``
    (a vehicle process this run started: the child simulator) returns None while it
    lives and a one-line reason once it has died; the flight then ends at once with it.
    """

    connect_url: str
    speedup: float = 1.0
    connect_timeout_s: float = 30.0
    health_timeout_s: float = 60.0
    command_timeout_s: float = 10.0
    mission_wait_s: float = 600.0
    relink_wait_s: float = 15.0
    link_grace_s: float = 4.0
    vehicle_label: str = ""
    progress_interval_s: float = 1.0
    progress: Callable[[str], None] = print
    hooks: dict[str, Callable[[], None]] = field(default_factory=dict)
    on_row: Callable[[dict[str, Any]], None] | None = None
    on_event: Callable[[str], None] | None = None
    vehicle_status: Callable[[], str | None] | None = None

    @property
    def label(self) -> str:
        """The vehicle's address as the user gave it."""
        return self.vehicle_label or self.connect_url


@dataclass
class FlightResult:
    """What happened: outcome (success/crash/stray/aborted), message and the records."""

    outcome: str
    message: str
    trajectory: list[dict[str, Any]] = field(default_factory=list)
    latencies_s: list[float] = field(default_factory=list)
    compute_s: list[float] = field(default_factory=list)
    hop_s: list[float] = field(default_factory=list)
    legs_reached: int = 0
    final_mode: str = ""
    landed: bool = False
    resumed: bool = False
    nav_time_s: float = math.nan
    flight_time_s: float = math.nan
    min_range_m: float = math.inf
    events: list[str] = field(default_factory=list)


@dataclass
class TelemetryCache:
    """Latest values from the vehicle, with wall arrival times (``time.perf_counter``)."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    relative_alt_m: float = math.nan
    heading_rad: float = math.nan
    vehicle_time_s: float = math.nan
    pos_rx_s: float = -math.inf
    pos_handled_s: float = -math.inf
    ranges_m: np.ndarray = field(default_factory=lambda: np.full(NUM_BEAMS, np.nan))
    range_rx_s: np.ndarray = field(default_factory=lambda: np.full(NUM_BEAMS, -np.inf))
    flight_mode: str = "UNKNOWN"
    mode_rx_s: float = -math.inf  # arrival of the autopilot HEARTBEAT that said flight_mode
    armed: bool = False
    in_air: bool = False
    armed_known: bool = False  # an armed / in-air value has arrived (defaults are not facts)
    in_air_known: bool = False
    landed_state: str = "UNKNOWN"
    connected: bool = True
    disconnected_since_s: float = math.inf
    crashed: bool = False
    crash_text: str = ""
    status_known: bool = False  # an autopilot heartbeat (its system_status) has arrived
    global_ok: bool = False
    home_ok: bool = False
    home_lat_deg: float = math.nan
    home_lon_deg: float = math.nan
    status_texts: list[str] = field(default_factory=list)
    mission_changed: int = 0


def _json(msg: Any) -> dict[str, Any]:
    try:
        out = json.loads(msg.fields_json)
    except (TypeError, ValueError):
        return {}
    return out if isinstance(out, dict) else {}


class CacheUpdater:
    """What each subscribed message or telemetry value writes into the cache.

    Every method takes the value and its wall arrival time ``t`` (``time.perf_counter``),
    and runs on the event loop's thread.
    """

    def __init__(
        self,
        cache: TelemetryCache,
        position_event: asyncio.Event,
        progress: Callable[[str], None],
    ) -> None:
        self.c = cache
        self.position_event = position_event
        self.progress = progress

    def global_position_int(self, msg: Any, t: float) -> None:
        f = _json(msg)
        if not f:
            return
        c = self.c
        c.lat_deg = f.get("lat", 0) * 1e-7
        c.lon_deg = f.get("lon", 0) * 1e-7
        c.relative_alt_m = f.get("relative_alt", 0) * 1e-3
        hdg = f.get("hdg")
        if hdg is not None and hdg != 65535:
            c.heading_rad = math.radians(hdg / 100.0)
        c.vehicle_time_s = f.get("time_boot_ms", 0) * 1e-3
        c.pos_rx_s = t
        c.pos_handled_s = time.perf_counter()
        self.position_event.set()

    def distance_sensor(self, msg: Any, t: float) -> None:
        f = _json(msg)
        i = f.get("id")
        if not isinstance(i, int) or not 0 <= i < NUM_BEAMS:
            return
        cur, mx = f.get("current_distance"), f.get("max_distance")
        if cur is None:
            return
        r = cur * 0.01
        if mx and cur >= mx:
            r = mx * 0.01
        self.c.ranges_m[i] = r
        self.c.range_rx_s[i] = t

    def heartbeat(self, msg: Any, t: float) -> None:
        f = _json(msg)
        if msg.component_id not in (0, 1) and f.get("autopilot") == 8:
            return  # MAV_AUTOPILOT_INVALID: another peer's heartbeat
        c = self.c
        c.status_known = True
        if f.get("autopilot") == _MAV_AUTOPILOT_PX4:
            # the mode straight from the heartbeat, stamped with its arrival: the core
            # must know whether the mode it reads came before or after a link gap
            mode = px4_mode_name(int(f.get("base_mode", 0)), int(f.get("custom_mode", 0)))
            if mode is not None:
                c.flight_mode = mode
            c.mode_rx_s = t
        if f.get("system_status") == _MAV_STATE_EMERGENCY and not c.crashed:
            c.crashed = True
            c.crash_text = c.crash_text or "vehicle status EMERGENCY"

    def flight_mode(self, mode: Any, _t: float) -> None:
        self.c.flight_mode = getattr(mode, "name", str(mode))

    def armed(self, armed: Any, _t: float) -> None:
        self.c.armed = bool(armed)
        self.c.armed_known = True

    def in_air(self, v: Any, _t: float) -> None:
        self.c.in_air = bool(v)
        self.c.in_air_known = True

    def landed_state(self, v: Any, _t: float) -> None:
        self.c.landed_state = getattr(v, "name", str(v))

    def health(self, h: Any, _t: float) -> None:
        self.c.global_ok = bool(h.is_global_position_ok)
        self.c.home_ok = bool(h.is_home_position_ok)

    def home(self, h: Any, _t: float) -> None:
        self.c.home_lat_deg = float(h.latitude_deg)
        self.c.home_lon_deg = float(h.longitude_deg)

    def status_text(self, s: Any, _t: float) -> None:
        text = str(getattr(s, "text", ""))
        c = self.c
        c.status_texts.append(text)
        self.progress(f"vehicle: {text}")
        if is_crash_statustext(text) and not c.crashed:
            c.crashed = True
            c.crash_text = text

    def connection(self, v: Any, t: float) -> None:
        self.c.connected = bool(v)
        self.c.disconnected_since_s = math.inf if self.c.connected else t

    def mission_changed(self, _v: Any, _t: float) -> None:
        self.c.mission_changed += 1


class Inbox:
    """Values from MAVSDK's threads, handed to the event loop in batches, in arrival order.

    At ``--speedup 10`` some 2,000 messages a second arrive (nine DISTANCE_SENSOR per
    sensor cycle); one ``call_soon_threadsafe`` each wakes the loop's thread, and takes and
    gives back the GIL around its self-pipe write, that often. Here a message only
    queues, and the first of a batch wakes the loop, which runs the handlers of all that
    arrived by then. A handler's exception goes to the loop's exception handler (as
    ``call_soon_threadsafe``'s would) and the rest of the batch still runs.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._lock = threading.Lock()
        self._items: collections.deque[tuple[Callable[[Any, float], None], Any, float]] = (
            collections.deque()
        )
        self._woken = False
        self.batches = 0

    def post(self, handler: Callable[[Any, float], None], data: Any, t: float) -> None:
        """Queue ``handler(data, t)`` for the loop (any thread)."""
        with self._lock:
            self._items.append((handler, data, t))
            wake, self._woken = not self._woken, True
        if wake:
            try:
                self._loop.call_soon_threadsafe(self._drain)
            except RuntimeError:  # the loop has closed: nobody is listening any more
                pass

    def _drain(self) -> None:
        self.batches += 1
        while True:
            with self._lock:
                if not self._items:
                    self._woken = False
                    return
                handler, data, t = self._items.popleft()
            try:
                handler(data, t)
            except Exception as exc:  # noqa: BLE001 - reported as asyncio reports callbacks
                self._loop.call_exception_handler(
                    {"message": f"telemetry handler {handler.__name__} failed", "exception": exc}
                )


class VehicleSession:
    """One MAVSDK connection to one autopilot, with telemetry feeding a cache.

    ``open()`` connects (with deadlines) and starts the subscriptions; ``close()`` ends
    them and destroys MAVSDK. Use ``async with``.
    """

    def __init__(self, url: str, options: DriverOptions) -> None:
        self.url = url
        self.opt = options
        self.cache = TelemetryCache()
        self.position_event = asyncio.Event()
        self._unsubs: list[Callable[[], None]] = []
        self._tasks: list[asyncio.Task[None]] = []
        self.mavsdk: Any = None
        self.system: Any = None
        self.action: Any = None
        self.offboard: Any = None
        self.telemetry: Any = None
        self.param: Any = None
        self.mission_raw: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def __aenter__(self) -> VehicleSession:
        try:
            await self.open()
        except BaseException:
            # ``__aexit__`` does not run when entering fails: destroy MAVSDK here, or the
            # garbage collector does it later on whatever thread collects (once an executor
            # thread of the closing event loop, where mavsdk_destroy aborted the process)
            await self.close()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> None:
        """Connect and subscribe; raises :class:`FlightAbort` on a deadline."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.param import ParamAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self._loop = asyncio.get_running_loop()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self.mavsdk = Mavsdk(cfg)
        try:
            await _deadline(self.mavsdk.add_any_connection(self.url), 10.0, "add the connection")
        except FlightAbort:
            raise
        except Exception as exc:  # noqa: BLE001 - MAVSDK raises its own types
            raise FlightAbort(f"cannot open {self.opt.label or self.url}: {exc}") from None
        system = await self.mavsdk.first_autopilot(timeout_s=self.opt.connect_timeout_s)
        if system is None:
            raise FlightAbort(no_vehicle_message(self.opt.label or self.url,
                                                 self.opt.connect_timeout_s))  # fmt: skip
        self.system = system
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.telemetry = TelemetryAsync(system)
        self.param = ParamAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self._subscribe_all()

    def _subscribe_all(self) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mission_raw import MissionRaw
        from mavsdk.plugins.telemetry import Telemetry as RawTelemetry

        raw_sys = self.system._system
        direct = MavlinkDirect(raw_sys)
        tel = RawTelemetry(raw_sys)
        mraw = MissionRaw(raw_sys)
        self._plugins = (direct, tel, mraw)
        loop = self._loop
        assert loop is not None
        up = CacheUpdater(self.cache, self.position_event, self.opt.progress)

        inbox = Inbox(loop)

        def stamped(handler: Callable[[Any, float], None]) -> Callable[[Any, Any], None]:
            def cb(data: Any, _ud: Any = None) -> None:
                inbox.post(handler, data, time.perf_counter())

            return cb

        def direct_sub(name: str) -> Callable[[Any], Any]:
            return lambda cb: direct.subscribe_message(name, cb)

        un_direct = direct.unsubscribe_message
        subs: list[tuple[Callable[..., Any], Callable[..., Any], Callable[[Any, float], None]]] = [
            (direct_sub("GLOBAL_POSITION_INT"), un_direct, up.global_position_int),
            (direct_sub("DISTANCE_SENSOR"), un_direct, up.distance_sensor),
            (direct_sub("HEARTBEAT"), un_direct, up.heartbeat),
            (tel.subscribe_flight_mode, tel.unsubscribe_flight_mode, up.flight_mode),
            (tel.subscribe_armed, tel.unsubscribe_armed, up.armed),
            (tel.subscribe_in_air, tel.unsubscribe_in_air, up.in_air),
            (tel.subscribe_landed_state, tel.unsubscribe_landed_state, up.landed_state),
            (tel.subscribe_health, tel.unsubscribe_health, up.health),
            (tel.subscribe_home, tel.unsubscribe_home, up.home),
            (tel.subscribe_status_text, tel.unsubscribe_status_text, up.status_text),
            (mraw.subscribe_mission_changed, mraw.unsubscribe_mission_changed, up.mission_changed),
        ]
        self._callbacks: list[Callable[[Any, Any], None]] = []  # kept alive for ctypes
        for sub, unsub, handler in subs:
            cb = stamped(handler)
            self._callbacks.append(cb)
            self._unsubs.append(functools.partial(unsub, sub(cb)))
        cb = stamped(up.connection)
        self._callbacks.append(cb)
        self._unsubs.append(
            functools.partial(raw_sys.unsubscribe_is_connected, raw_sys.subscribe_is_connected(cb))
        )

    def snapshot(self, route: Route, speedup: float) -> Telemetry:
        """The cache as a :class:`Telemetry` in the world frame (ages in vehicle seconds)."""
        c = self.cache
        now = time.perf_counter()
        n, e = (math.nan, math.nan)
        if math.isfinite(c.lat_deg):
            n, e = geodetic_to_local(
                c.lat_deg, c.lon_deg, route.origin_lat_deg, route.origin_lon_deg
            )
        ranges = np.where(np.isfinite(c.range_rx_s), c.ranges_m, np.nan)
        newest_range = float(np.max(c.range_rx_s))
        return Telemetry(
            time_s=c.vehicle_time_s,
            north_m=n,
            east_m=e,
            altitude_m=c.relative_alt_m,
            yaw_rad=c.heading_rad if math.isfinite(c.heading_rad) else 0.0,
            ranges_m=ranges,
            position_age_s=(now - c.pos_rx_s) * speedup,
            ranges_age_s=(now - newest_range) * speedup,
            flight_mode=c.flight_mode,
            mode_age_s=(now - c.mode_rx_s) * speedup,
            armed=c.armed,
            in_air=c.in_air,
            connected=self.link_up(now),
            speedup=speedup,
            crashed=c.crashed,
        )

    def link_up(self, now_s: float | None = None) -> bool:
        """False once MAVSDK has reported the link down for longer than the grace time."""
        c = self.cache
        now = time.perf_counter() if now_s is None else now_s
        return c.connected or now - c.disconnected_since_s < self.opt.link_grace_s

    async def close(self) -> None:
        """End the subscriptions and MAVSDK."""
        for unsub in self._unsubs:
            try:
                unsub()
            except Exception:  # noqa: BLE001, S110 - best effort on shutdown
                pass
        self._unsubs.clear()
        for plugin in (self.action, self.offboard, self.telemetry, self.param, self.mission_raw):
            if plugin is not None:
                try:
                    plugin.destroy()
                except Exception:  # noqa: BLE001, S110
                    pass
        for p in getattr(self, "_plugins", ()):
            try:
                p.destroy()
            except Exception:  # noqa: BLE001, S110
                pass
        if self.mavsdk is not None:
            self.mavsdk.destroy()
            self.mavsdk = None


def no_vehicle_message(url: str, timeout_s: float) -> str:
    """What to say when no autopilot answered at ``url`` (the address the user gave)."""
    hint = ""
    if url.startswith("udpin://"):
        hint = f" (is a vehicle sending MAVLink to {url.removeprefix('udpin://')}?)"
    elif url.startswith(("udpout://", "tcpout://", "tcp://")):
        hint = " (is a vehicle listening there?)"
    return f"no autopilot heartbeat on {url} within {timeout_s:.0f} s{hint}"


async def _deadline(aw: Awaitable[T], timeout_s: float, what: str) -> T:
    """Await with a deadline; a timeout becomes a :class:`FlightAbort` naming ``what``."""
    try:
        return await asyncio.wait_for(aw, timeout=timeout_s)
    except TimeoutError:
        raise FlightAbort(f"timed out after {timeout_s:.1f} s waiting to {what}") from None


async def _command(aw: Awaitable[T], timeout_s: float, what: str) -> T:
    """A MAVSDK command with a deadline; its error becomes a :class:`FlightAbort`."""
    from mavsdk.asyncio import MavsdkError

    try:
        return await _deadline(aw, timeout_s, what)
    except MavsdkError as exc:
        raise FlightAbort(f"could not {what}: {exc}") from None


async def wait_until(
    session: VehicleSession,
    cond: Callable[[TelemetryCache], bool],
    timeout_s: float,
    what: str,
    *,
    watch_crash: bool = True,
    watch_link: bool = True,
    report: Callable[[TelemetryCache], str] | None = None,
    vehicle_timeout_s: float | None = None,
) -> None:
    """Poll the cache until ``cond`` holds; deadline, crash and link loss end it.

    ``report`` (e.g. the altitude during take-off and landing) gives a progress line,
    printed through ``session.opt.progress`` every ``progress_interval_s`` wall seconds.
    ``vehicle_timeout_s`` (a flight phase): the deadline is that many seconds of the
    vehicle's clock (GLOBAL_POSITION_INT), so a simulator slower than its nominal speed-up
    (a loaded machine) is given the time it needs; ``timeout_s`` (wall) still caps it.
    """
    end = time.perf_counter() + timeout_s
    c = session.cache
    t0_vehicle_s = c.vehicle_time_s
    next_report = time.perf_counter() + session.opt.progress_interval_s
    while not cond(c):
        if vehicle_timeout_s is not None and c.vehicle_time_s - t0_vehicle_s > vehicle_timeout_s:
            raise FlightAbort(
                f"timed out after {vehicle_timeout_s:.0f} s of vehicle time waiting to {what}"
            )
        if report is not None and time.perf_counter() >= next_report:
            next_report = time.perf_counter() + session.opt.progress_interval_s
            session.opt.progress(report(c))
        if watch_crash and c.crashed:
            raise FlightAbort(f"crash while waiting to {what}: {c.crash_text}", "crash")
        if watch_link and not session.link_up():
            raise FlightAbort(f"link lost while waiting to {what}")
        if time.perf_counter() > end:
            raise FlightAbort(f"timed out after {timeout_s:.1f} s waiting to {what}")
        await asyncio.sleep(0.02)


@dataclass
class _NavLoop:
    """The navigation loop's state between position messages (wall and vehicle seconds)."""

    period_wall_s: float
    clock: DecisionClock
    t0_s: float
    last_wall_s: float
    now_wall_s: float = 0.0
    seen_t_s: float = math.nan
    nose_t_s: float = -math.inf
    fresh: bool = False
    last: Decision | None = None


class Flight:
    """One flight of one mission over one session (the sequence, not the policy)."""

    def __init__(
        self,
        session: VehicleSession,
        make_core: Callable[[Route], Companion],
        route: Route,
        options: DriverOptions,
    ) -> None:
        self.s = session
        self.make_core = make_core
        self.route = route
        self.opt = options
        self.result = FlightResult("aborted", "")
        self.core: Companion | None = None
        self.mission = make_core(route).mission
        self._phase = "connect"
        self._last_decision: Decision | None = None
        self._last_progress = -math.inf
        self._t0_vehicle = math.nan
        self._nav_t0 = math.nan

    # ------------------------------------------------------------------ helpers
    def _hook(self, name: str) -> None:
        self._phase = name
        fn = self.opt.hooks.get(name)
        if fn is not None:
            fn()

    def _event(self, text: str) -> None:
        self.result.events.append(text)
        self.opt.progress(text)
        if self.opt.on_event is not None:
            self.opt.on_event(text)

    def _flight_s(self, v: float) -> float:
        """Wall deadline for ``v`` vehicle seconds (plus a margin for the link)."""
        return v / max(self.opt.speedup, 1e-6) + 5.0

    async def _wait_flight(
        self,
        cond: Callable[[TelemetryCache], bool],
        vehicle_s: float,
        what: str,
        report: Callable[[TelemetryCache], str] | None = None,
    ) -> None:
        """Wait up to ``vehicle_s`` of vehicle time (at most 10x its nominal wall time)."""
        wall_cap_s = 10.0 * self._flight_s(vehicle_s)
        await wait_until(self.s, cond, wall_cap_s, what, report=report,
                         vehicle_timeout_s=vehicle_s)  # fmt: skip

    def _record(self, tel: Telemetry, d: Decision | None) -> None:
        row: dict[str, Any] = {
            "time_s": round(tel.time_s, 3),
            "phase": self._phase,
            "north_m": round(tel.north_m, 3),
            "east_m": round(tel.east_m, 3),
            "altitude_m": round(tel.altitude_m, 3),
            "yaw_deg": round(math.degrees(tel.yaw_rad), 2),
            "mode": tel.flight_mode,
            "leg": d.leg if d else "",
            "distance_to_goal_m": round(d.distance_to_goal_m, 2) if d else "",
            "nearest_obstacle_m": round(d.nearest_obstacle_m, 2) if d else "",
            "action": round(d.action, 4) if d and math.isfinite(d.action) else "",
            "yaw_cmd_deg": round(math.degrees(d.yaw_cmd_rad), 2) if d else "",
        }
        self.result.trajectory.append(row)
        if self.opt.on_row is not None:
            self.opt.on_row(row)

    async def _recorder(self) -> None:
        """Log the position every 0.5 vehicle seconds outside navigation."""
        while True:
            await asyncio.sleep(0.5 / max(self.opt.speedup, 1e-6))
            if self._phase != "navigating" and math.isfinite(self.s.cache.lat_deg):
                self._record(self.s.snapshot(self.route, self.opt.speedup), None)

    async def _setpoint(self, vn: float, ve: float, vd: float, yaw_rad: float) -> None:
        """Hand a velocity + yaw setpoint to MAVSDK (it streams it at 20 Hz).

        MAVSDK's ``set_velocity_ned`` only stores and queues the message (it waits for
        nothing), so it is called directly rather than through the executor: that thread
        hop was the largest part of the decision latency on a loaded machine.
        """
        from mavsdk.asyncio import MavsdkError
        from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

        sp = VelocityNedYaw(vn, ve, vd, math.degrees(yaw_rad))
        try:
            self.s.offboard._plugin.set_velocity_ned(sp)
        except MavsdkError as exc:
            raise FlightAbort(f"could not send a setpoint: {exc}") from None

    # ------------------------------------------------------------------ phases
    async def run(self) -> FlightResult:
        """Fly: returns a result whatever happens (never raises FlightAbort).

        A vehicle process that dies (``DriverOptions.vehicle_status``) ends the flight at
        once with its own message, not as a link loss.
        """
        rec = asyncio.create_task(self._recorder())
        flight = asyncio.create_task(self._fly())
        watch = asyncio.create_task(self._watch_vehicle(flight))
        try:
            await flight
        except FlightAbort as exc:
            self.result.outcome = exc.outcome
            self.result.message = str(exc)
            gone = self._vehicle_gone()
            if gone:
                self._vehicle_died(gone)
            else:
                await self._after_fault(exc)
        except asyncio.CancelledError:
            gone = self._vehicle_gone()
            if not gone or not flight.cancelled() or self._cancelled_from_outside():
                raise  # SIGTERM / Ctrl-C / a --timeout: the caller handles it
            self._vehicle_died(gone)
        finally:
            for task in (rec, watch):
                task.cancel()
                try:
                    await task
                except asyncio.CancelledError:
                    pass
        self.result.final_mode = self.s.cache.flight_mode
        c = self.s.cache
        if math.isfinite(self._t0_vehicle) and math.isfinite(c.vehicle_time_s):
            self.result.flight_time_s = c.vehicle_time_s - self._t0_vehicle
        return self.result

    def _vehicle_gone(self) -> str | None:
        fn = self.opt.vehicle_status
        return fn() if fn is not None else None

    @staticmethod
    def _cancelled_from_outside() -> bool:
        task = asyncio.current_task()
        return task is not None and task.cancelling() > 0

    def _vehicle_died(self, reason: str) -> None:
        self.result.outcome = "aborted"
        self.result.message = (
            f"{reason} (while {self._phase}): the vehicle is gone, not out of reach"
        )
        self._event(self.result.message)

    async def _watch_vehicle(self, flight: asyncio.Task[None]) -> None:
        """Cancel ``flight`` as soon as the vehicle process this run started has died."""
        if self.opt.vehicle_status is None:
            return
        while not flight.done():
            if self._vehicle_gone():
                flight.cancel()
                return
            await asyncio.sleep(0.25)

    async def _after_fault(self, exc: FlightAbort) -> None:
        """After an abort on link loss: wait for the link, then report what the failsafe did."""
        c = self.s.cache
        if "link lost" not in str(exc):
            return
        self._event("link lost: waiting for the vehicle to come back to report its failsafe")
        t0 = time.perf_counter()
        try:
            await wait_until(
                self.s,
                lambda c: c.connected and c.pos_rx_s > time.perf_counter() - 1.0,
                self.opt.relink_wait_s,
                "see the vehicle again",
                watch_crash=False,
                watch_link=False,
            )
        except FlightAbort:
            self.result.message += (
                f"; the link did not come back within {self.opt.relink_wait_s:.0f} s "
                "(the vehicle's failsafe is in charge)"
            )
            return
        await asyncio.sleep(0.3)
        mode = c.flight_mode
        text = f"; link back after {time.perf_counter() - t0:.1f} s: vehicle in {mode}"
        if c.in_air and mode in ("RETURN_TO_LAUNCH", "LAND"):
            self._event(f"link back: the vehicle's failsafe is flying {mode}; watching it land")
            try:
                here = self.s.snapshot(self.route, self.opt.speedup)
                d_home = math.dist((here.north_m, here.east_m), self.route.departure_m)
                budget = d_home / 2.0 + 2.0 * max(here.altitude_m, 1.0) / 0.5 + 60.0
                await self._wait_flight(lambda c: not c.in_air, budget, "land", _landing_report)
            except FlightAbort as exc2:
                text += f" ({exc2})"
        if not c.in_air:
            here = self.s.snapshot(self.route, self.opt.speedup)
            d_home = math.dist((here.north_m, here.east_m), self.route.departure_m)
            self.result.landed = True
            text += f", landed {d_home:.0f} m from the departure"
            if mode not in ("RETURN_TO_LAUNCH", "LAND"):
                text += f" (failsafe {self.mission.on_fault.link_loss} done)"
        self.result.message += text
        self._event(text.removeprefix("; "))

    async def _fly(self) -> None:
        s, c, opt = self.s, self.s.cache, self.opt
        self._hook("connected")
        self._event(f"connected to the autopilot on {opt.vehicle_label or s.url}")
        await wait_until(
            s,
            lambda c: c.global_ok and c.home_ok and math.isfinite(c.lat_deg),
            opt.health_timeout_s,
            "get a global position and home (health)",
            watch_crash=False,  # an old crash is reported below, after the system state
        )
        # health can arrive before the armed / in-air state: deciding "on the ground" from the
        # defaults would abort a companion restarted mid-flight
        await wait_until(
            s,
            lambda c: (
                c.armed_known and c.in_air_known and c.flight_mode != "UNKNOWN" and c.status_known
            ),
            opt.health_timeout_s,
            "learn the vehicle's armed, in-air, mode and system state",
            watch_crash=False,
        )
        if c.crashed:  # a crash before this companion started: the vehicle says so
            raise FlightAbort(
                f"the vehicle has crashed ({c.crash_text}): reboot it "
                "(MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) before flying a mission"
            )
        tel = s.snapshot(self.route, opt.speedup)
        self._t0_vehicle = tel.time_s
        alt = self.mission.cruise.altitude_m
        resumed = c.armed and c.in_air
        if resumed and c.flight_mode in ("RETURN_TO_LAUNCH", "LAND"):
            # someone (a failsafe, a ground station) is bringing it down: do not fight it
            self._event(f"vehicle already flying in {c.flight_mode}: not taking over; watching it")
            here = s.snapshot(self.route, opt.speedup)
            budget = math.dist((here.north_m, here.east_m), self.route.departure_m) / 2.0
            budget += 2.0 * max(here.altitude_m, 1.0) / 0.5 + 60.0
            await self._wait_flight(lambda c: not c.in_air, budget, "land", _landing_report)
            self.result.landed = True
            raise FlightAbort(
                f"the vehicle was in {c.flight_mode} when the companion started; it landed "
                "without the mission being resumed"
            )
        if resumed:
            self.result.resumed = True
            self._event(
                f"vehicle already flying ({c.flight_mode}, {tel.altitude_m:.0f} m): "
                "resuming the mission"
            )
        else:
            dep = self.route.departure_m
            off = math.hypot(tel.north_m - dep[0], tel.east_m - dep[1])
            if off > 30.0:
                raise FlightAbort(
                    f"the vehicle is {off:.0f} m from the mission's departure; "
                    "move it or fix the mission"
                )
            await self._takeoff(alt)
        await self._navigate()

    async def _set_param(self, name: str, value: float | int) -> None:
        """One vehicle parameter (an ``int`` value as PX4's INT32, else FLOAT); FlightAbort."""
        s, opt = self.s, self.opt
        call = s.param.set_param_int if isinstance(value, int) else s.param.set_param_float
        await _command(call(name, value), opt.command_timeout_s, f"set {name}")

    async def _set_geofence(self) -> None:
        """The mission's geofence onto the vehicle (PX4 ``GF_*``); a fence not set aborts.

        A mission without one turns the vehicle's circle and ceiling off, so no fence of an
        earlier flight is left behind.
        """
        fence = self.mission.geofence
        hor, ver = (0.0, 0.0)
        if fence is not None:
            hor, ver = fence.max_distance_m, fence.max_altitude_m or 0.0
        try:
            await self._set_param("GF_MAX_HOR_DIST", hor)
            await self._set_param("GF_MAX_VER_DIST", ver)
            if fence is not None:
                await self._set_param("GF_ACTION", GEOFENCE_ACTION[fence.action])
        except FlightAbort as exc:
            if fence is not None:
                raise FlightAbort(f"the mission's geofence could not be set ({exc})") from None
            self._event(f"warning: the vehicle's geofence not cleared ({exc})")
            return
        if fence is not None:
            top = f", ceiling {fence.max_altitude_m:g} m" if fence.max_altitude_m else ""
            self._event(f"geofence set: {fence.max_distance_m:g} m from home{top}, "
                        f"breach -> {fence.action}")  # fmt: skip

    async def _set_collision_prevention(self) -> None:
        """The mission's ``collision`` block onto the vehicle as PX4's ``CP_*`` parameters.

        The companion limits every setpoint it sends; the vehicle's own limiter then also
        brakes on the last setpoint it holds when the companion goes silent (until
        ``COM_OF_LOSS_T`` fires its failsafe). Values beyond PX4's ranges are clamped to
        them; a refusal is a warning (the companion's own limiting stays on).
        """
        cp = self.mission.collision
        values = (
            ("CP_DIST", min(cp.distance_m, 15.0) if cp.enabled else -1.0),
            ("CP_DELAY", min(cp.delay_s, 1.0)),
            ("CP_GUIDE_ANG", min(cp.guide_angle_deg, 90.0)),
        )
        try:
            for name, value in values:
                await self._set_param(name, float(value))
            await self._set_param("CP_GO_NO_DATA", int(cp.go_no_data))
        except FlightAbort as exc:
            self._event(f"warning: the vehicle's collision prevention not set ({exc})")

    async def _takeoff(self, alt: float) -> None:
        s, opt = self.s, self.opt
        mission = self.mission
        loss = OFFBOARD_LOSS_ACTION[mission.on_fault.link_loss]
        try:
            await self._set_param("COM_OBL_RC_ACT", loss)
        except FlightAbort as exc:
            self._event(f"warning: link-loss action not set on the vehicle ({exc})")
        await self._set_geofence()
        await self._set_collision_prevention()
        self._hook("takeoff")
        takeoff_alt = min(alt, TAKEOFF_ALT_MAX_M)
        try:
            await _command(s.action.set_takeoff_altitude(float(takeoff_alt)), opt.command_timeout_s,
                           "set the take-off altitude")  # fmt: skip
        except FlightAbort as exc:
            self._event(f"warning: {exc}; taking off to the vehicle's own MIS_TAKEOFF_ALT")
            takeoff_alt = min(alt, 5.0)
        await wait_until(s, lambda c: c.global_ok and c.home_ok, opt.health_timeout_s, "be armable")
        await _command(s.action.arm(), opt.command_timeout_s, "arm")
        self._event("armed")
        await _command(s.action.takeoff(), opt.command_timeout_s, "take off")
        self._event(f"taking off to {takeoff_alt:.0f} m")
        await self._wait_flight(
            lambda c: c.relative_alt_m >= takeoff_alt - 2.0,
            takeoff_alt / 0.5 + 30.0,
            f"reach the take-off altitude {takeoff_alt:.0f} m",
            report=lambda c: f"taking off: {_alt(c)} of {takeoff_alt:.0f} m",
        )

    async def _climb(self, alt: float) -> None:
        """In offboard, climb (or descend) vertically to the cruise altitude."""
        s = self.s
        self._phase = "climb"
        end = time.perf_counter() + self._flight_s(abs(alt - s.cache.relative_alt_m) / 0.5 + 30.0)
        yaw = s.cache.heading_rad if math.isfinite(s.cache.heading_rad) else 0.0
        while abs(s.cache.relative_alt_m - alt) > 1.5:
            if s.cache.crashed:
                raise FlightAbort(f"crash while climbing: {s.cache.crash_text}", "crash")
            if not s.link_up():
                raise FlightAbort("link lost while climbing to the cruise altitude")
            if s.cache.flight_mode != "OFFBOARD":
                raise FlightAbort(f"flight mode changed to {s.cache.flight_mode} while climbing")
            if time.perf_counter() > end:
                raise FlightAbort(f"timed out climbing to the cruise altitude {alt:.0f} m")
            v_down = float(np.clip(0.8 * (s.cache.relative_alt_m - alt), -2.0, 2.0))
            await self._setpoint(0.0, 0.0, v_down, yaw)
            await asyncio.sleep(0.1 / max(self.opt.speedup, 1.0))

    async def _start_offboard(self) -> None:
        s, opt = self.s, self.opt
        yaw = s.cache.heading_rad if math.isfinite(s.cache.heading_rad) else 0.0
        await self._setpoint(0.0, 0.0, 0.0, yaw)
        await _command(s.offboard.start(), opt.command_timeout_s, "start offboard")
        await wait_until(s, lambda c: c.flight_mode == "OFFBOARD", 5.0, "see OFFBOARD mode")
        self._event("offboard: the policy is flying")
        self._hook("offboard")

    async def _navigate(self) -> None:
        """Offboard, climb, then one decision per control period until the mission ends.

        Between decisions the nose-first velocity is refreshed as the vehicle turns.
        """
        core = await self._begin_navigation()
        period_s = core.mission.control_period_s
        nav = _NavLoop(period_wall_s=period_s / max(self.opt.speedup, 1e-6),
                       clock=DecisionClock(period_s), t0_s=self._nav_t0,
                       last_wall_s=time.perf_counter())  # fmt: skip
        while True:
            await self._wait_position(nav.period_wall_s)
            if not self._decision_due(nav):
                await self._between_decisions(core, nav)
                continue
            d, tel = await self._decide(core, nav)
            self._report(d, tel, nav)
            if d.verdict in ("done", "fault"):
                self.result.nav_time_s = tel.time_s - nav.t0_s
                await self._finish(d)
                return

    async def _begin_navigation(self) -> Companion:
        """Offboard, the decision core, the climb to cruise altitude; the core started."""
        await self._start_offboard()
        core = self.make_core(self.route)
        await self._climb(core.mission.cruise.altitude_m)
        self.core = core
        tel = self.s.snapshot(self.route, self.opt.speedup)
        core.start(tel.time_s)
        self._nav_t0 = tel.time_s
        self._phase = "navigating"
        self._hook("navigating")
        # Everything allocated so far becomes permanent, so no full collection walks it
        # in flight. (No gc.collect() here: on a big heap it holds the GIL long enough to
        # stall the link relay past the vehicle's 0.5 s offboard-loss timeout.)
        gc.freeze()
        return core

    async def _wait_position(self, period_wall_s: float) -> None:
        """Until the next position message (or a period of wall time, at least 0.25 s)."""
        try:
            await asyncio.wait_for(self.s.position_event.wait(), timeout=max(period_wall_s, 0.25))
        except TimeoutError:
            pass
        self.s.position_event.clear()

    def _decision_due(self, nav: _NavLoop) -> bool:
        """A decision is due on the vehicle's clock, or on the wall clock without positions."""
        nav.now_wall_s = time.perf_counter()
        t_vehicle = self.s.cache.vehicle_time_s
        nav.fresh = t_vehicle != nav.seen_t_s
        nav.seen_t_s = t_vehicle
        if nav.fresh and math.isfinite(t_vehicle):
            return nav.clock.due(t_vehicle)
        # no new position: decide on the wall clock so staleness is acted on
        return nav.now_wall_s - nav.last_wall_s >= 2.0 * nav.period_wall_s

    async def _between_decisions(self, core: Companion, nav: _NavLoop) -> None:
        """Keep the velocity on the nose as it turns (nose-first).

        At most every NOSE_FIRST_PERIOD_S of vehicle time: a sped-up vehicle streams
        positions at up to 200 Hz of wall time; one setpoint each would load both ends.
        """
        c, last = self.s.cache, nav.last
        t_vehicle = nav.seen_t_s
        recent = nav.fresh and t_vehicle - nav.nose_t_s < NOSE_FIRST_PERIOD_S
        if last is None or last.verdict not in ("fly", "leg") or not core.nose_first or recent:
            return
        if not (math.isfinite(c.heading_rad) and math.isfinite(c.relative_alt_m)):
            return
        if nav.fresh:
            nav.nose_t_s = t_vehicle
        seen = np.where(np.isfinite(c.range_rx_s), c.ranges_m, np.nan)
        vn, ve = core.cruise_velocity(c.heading_rad, last.yaw_cmd_rad, seen)
        await self._setpoint(vn, ve, core.altitude_rate(c.relative_alt_m), last.yaw_cmd_rad)

    async def _decide(self, core: Companion, nav: _NavLoop) -> tuple[Decision, Telemetry]:
        """One decision of the core, its setpoint sent, its latencies and row recorded."""
        res = self.result
        nav.last_wall_s = nav.now_wall_s
        if nav.fresh:
            nav.nose_t_s = nav.seen_t_s
        rx = self.s.cache.pos_rx_s
        res.hop_s.append(self.s.cache.pos_handled_s - rx)
        t_c0 = time.perf_counter()
        tel = self.s.snapshot(self.route, self.opt.speedup)
        d = core.step(tel)
        res.compute_s.append(time.perf_counter() - t_c0)
        if d.verdict in ("fly", "leg", "hold"):
            await self._setpoint(d.velocity_north_m_s, d.velocity_east_m_s, d.velocity_down_m_s,
                                 d.yaw_cmd_rad)  # fmt: skip
            if d.verdict != "hold" and math.isfinite(rx):
                res.latencies_s.append(time.perf_counter() - rx)
        self._record(tel, d)
        nav.last = d
        return d, tel

    def _report(self, d: Decision, tel: Telemetry, nav: _NavLoop) -> None:
        """The decision's events and the progress line (at most every progress interval)."""
        res, opt = self.result, self.opt
        n_goals = len(self.route.goals_m)
        if math.isfinite(d.nearest_obstacle_m):
            res.min_range_m = min(res.min_range_m, d.nearest_obstacle_m)
        if d.verdict == "leg":
            res.legs_reached = d.leg
            self._event(f"{d.message}; on to destination {d.leg + 1}/{n_goals}")
        if d.verdict == "hold" and d.message:
            opt.progress(d.message)
        if nav.now_wall_s - self._last_progress >= opt.progress_interval_s:
            self._last_progress = nav.now_wall_s
            opt.progress(progress_line(tel.time_s - nav.t0_s, d, n_goals, tel.flight_mode))

    async def _approach(self, goal_m: tuple[float, float], tol_m: float = 1.5) -> None:
        """Before landing: hover onto the destination itself (not just its radius).

        The acceptance radius ends navigation up to 15 m away, where lower buildings may
        stand under the vehicle; the destination was checked free down to the ground. The
        nose turns towards the destination when it lies far off it (:func:`approach_yaw`).
        """
        s = self.s
        self._phase = "approach"
        end = time.perf_counter() + self._flight_s(60.0)
        yaw = s.cache.heading_rad if math.isfinite(s.cache.heading_rad) else 0.0
        while True:
            here = s.snapshot(self.route, self.opt.speedup)
            if math.dist((here.north_m, here.east_m), goal_m) <= tol_m:
                break
            if s.cache.crashed or not s.link_up() or s.cache.flight_mode != "OFFBOARD":
                raise FlightAbort("could not approach the destination (crash, link or mode)")
            if time.perf_counter() > end:
                raise FlightAbort("timed out approaching the destination before landing")
            yaw = approach_yaw(here.north_m, here.east_m, goal_m, yaw)
            vn, ve = approach_velocity(here.north_m, here.east_m, goal_m, 2.0)
            await self._setpoint(vn, ve, 0.0, yaw)
            await asyncio.sleep(0.1 / max(self.opt.speedup, 1.0))
        await self._setpoint(0.0, 0.0, 0.0, yaw)

    async def _finish(self, d: Decision) -> None:
        res, s, opt = self.result, self.s, self.opt
        res.message = d.message
        if d.verdict == "done":
            res.legs_reached = len(self.route.goals_m)
        if d.outcome == "crash" and s.cache.crash_text:
            res.message += f" ({s.cache.crash_text})"
        res.outcome = d.outcome
        action = d.safe_action
        if action in ("", "none"):
            if d.verdict == "fault" and "link lost" in d.message:
                raise FlightAbort(d.message)
            return
        self._phase = action
        self._event(
            f"{'arrived' if d.verdict == 'done' else 'fault'}: {d.message}; {action.upper()}"
        )
        alt = max(s.cache.relative_alt_m, 1.0)
        try:
            if action == "hold":
                await self._setpoint(0.0, 0.0, 0.0, s.cache.heading_rad)
                await _command(s.action.hold(), opt.command_timeout_s, "hold")
                return
            if action == "land":
                if d.verdict == "done":
                    await self._approach(self.route.goals_m[-1])
                await _command(s.action.land(), opt.command_timeout_s, "land")
                budget = alt / 0.5 + 30.0
            else:
                await _command(
                    s.action.return_to_launch(), opt.command_timeout_s, "return to launch"
                )
                here = s.snapshot(self.route, opt.speedup)
                d_home = math.dist((here.north_m, here.east_m), self.route.departure_m)
                budget = d_home / 2.0 + 2 * alt / 0.5 + 60.0
            await self._wait_flight(lambda c: not c.in_air, budget, "land", _landing_report)
            res.landed = True
            self._event("landed")
            await wait_until(s, lambda c: not c.armed, 5.0 + 5.0 / opt.speedup, "disarm",
                             watch_crash=False)  # fmt: skip
        except FlightAbort as exc:
            if res.outcome == "success":
                res.outcome = exc.outcome if exc.outcome != "aborted" else "aborted"
            res.message += f"; then: {exc}"


def progress_line(nav_vehicle_s: float, d: Decision, n_goals: int, mode: str) -> str:
    """The navigation progress line (times on the vehicle's clock, labelled so)."""
    to_go = _num(d.distance_to_goal_m, 6, 0)
    nearest = _num(d.nearest_obstacle_m, 5, 1)
    return (
        f"[vehicle {nav_vehicle_s:6.1f} s] leg {d.leg + 1}/{n_goals}  to go {to_go} m  "
        f"nearest obstacle {nearest} m  mode {mode}"
    )


def _num(v: float, width: int, digits: int) -> str:
    """``v`` formatted, or ``n/a`` (never ``nan``) when it is not known."""
    return f"{v:{width}.{digits}f}" if math.isfinite(v) else "n/a".rjust(width)


def _alt(c: TelemetryCache) -> str:
    return f"{c.relative_alt_m:.0f} m" if math.isfinite(c.relative_alt_m) else "altitude n/a"


def _landing_report(c: TelemetryCache) -> str:
    return f"landing ({c.flight_mode}): {_alt(c)} above home"


def approach_velocity(
    north_m: float, east_m: float, goal_m: tuple[float, float], max_speed_m_s: float
) -> tuple[float, float]:
    """Velocity (north, east) m/s toward ``goal_m``: 0.5 1/s times the error, clipped."""
    dn, de = goal_m[0] - north_m, goal_m[1] - east_m
    dist = math.hypot(dn, de)
    speed = min(0.5 * dist, max_speed_m_s)
    return (speed * dn / dist, speed * de / dist) if dist > 1e-6 else (0.0, 0.0)


#: The approach turns the nose to the destination when it lies more than this off the nose.
APPROACH_TURN_RAD = math.radians(60.0)


def approach_yaw(
    north_m: float, east_m: float, goal_m: tuple[float, float], yaw_rad: float
) -> float:
    """The approach's yaw: ``yaw_rad``, or the bearing to ``goal_m`` if far off the nose.

    Far: more than :data:`APPROACH_TURN_RAD`. The range finders look -90..+90 deg from
    the nose, and the vehicle's collision prevention (PX4's default ``CP_GO_NO_DATA`` 0)
    allows no motion where none looks: an approach flown sideways or backwards is held in
    place until it times out.
    """
    dn, de = goal_m[0] - north_m, goal_m[1] - east_m
    if math.hypot(dn, de) < 1e-6:
        return yaw_rad
    bearing = math.atan2(de, dn)
    return bearing if abs(float(wrap_pi(bearing - yaw_rad))) > APPROACH_TURN_RAD else yaw_rad


def summarize_latency(values_s: list[float]) -> dict[str, float]:
    """p50/p99/max in milliseconds (NaN when empty)."""
    if not values_s:
        return {"p50_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "count": 0}
    a = np.asarray(values_s) * 1e3
    return {
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
        "count": int(a.size),
    }


def default_limits(speedup: float) -> CoreLimits:
    """Core thresholds in vehicle seconds that tolerate wall-clock jitter at ``speedup``."""
    return CoreLimits(stale_s=max(2.0, 0.3 * speedup), link_lost_s=max(10.0, 4.0 * speedup))
