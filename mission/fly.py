"""Flying a mission with the companion computer through MAVSDK (``uav-companion fly``).

:func:`prepare` checks the options and loads the mission, its world and the policy;
:func:`fly` connects to the vehicle at a MAVLink URL (``udpin://0.0.0.0:14540``,
``udpout://HOST:PORT``, ``tcpout://...``, ``serial://...``), flies the mission and writes
the outputs. The vehicle is whatever answers on that link: this package reaches it only
over MAVLink. The command line and the child simulator it starts when no ``--connect`` is
given are :mod:`app.fly` and :mod:`app.child_sim`.

Outputs under ``--out`` (default ``runs/<mission>-<UTC time>/``): ``companion.tlog`` (the
companion link, both directions, recorded by the relay of :mod:`mission.link` on UDP
links), ``vehicle.tlog`` (the simulator's own log, when it is started here),
``trajectory.csv``, ``flight.png``, ``summary.json``, ``mavsdk.log``. Exit code 0 only
when the mission succeeded (every destination reached and the arrival action done);
128 + the signal's number after SIGTERM / Ctrl-C. The CSV is streamed and the summary
checkpointed during the flight, so a killed run leaves both (:mod:`mission.outputs`).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import datetime as dt
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fdm.geojson import MAP_MARGIN_M
from mission.companion import Companion
from mission.driver import (
    DriverOptions,
    Flight,
    FlightAbort,
    FlightResult,
    VehicleSession,
    _command,
    default_limits,
)
from mission.geo import Route, resolve_route
from mission.link import UdpRelay, parse_udp_url
from mission.outputs import (
    SummaryCheckpoints,
    TrajectoryStream,
    build_summary,
    previous_partial_run,
    set_aside,
    write_outputs,
    write_summary,
)
from mission.plan import items_from_mavsdk, mission_from_items
from mission.policies import load_runner
from mission.schema import Mission, WorldSpec, load_mission
from uav_errors import UsageError

#: Clearance a departure or destination needs from walls at the cruise altitude.
MIN_POINT_CLEARANCE_M = 3.0
#: Clearance from any building (of any height) for take-off and landing points.
MIN_GROUND_CLEARANCE_M = 1.0


# ----------------------------------------------------------------------------- world


def _world_spec(mission: Mission | None, args: argparse.Namespace) -> WorldSpec:
    if args.world or args.geojson:
        try:
            return WorldSpec(type=args.world, seed=args.seed, geojson=args.geojson)
        except ValueError as exc:
            first = exc.errors()[0]["msg"] if hasattr(exc, "errors") else str(exc)  # type: ignore[attr-defined]
            raise UsageError(
                f"--world/--seed/--geojson: {first.removeprefix('Value error, ')}"
            ) from None
    if mission is not None and mission.world is not None:
        return mission.world
    raise UsageError(
        "no world: the mission has none (a .plan or --from-vehicle); give --world TYPE --seed N "
        "or --geojson FILE"
    )


def load_world_for(spec: WorldSpec) -> Any:
    """The World a spec names, generated exactly as the simulator generates it."""
    from fdm.geojson import load_world

    if spec.geojson is not None:
        if not Path(spec.geojson).is_file():
            raise UsageError(f"world.geojson: file not found: {spec.geojson}")
        return load_world(spec.geojson)
    assert spec.type is not None
    return load_world(spec.type, np.random.default_rng(spec.seed))


def make_guide(
    mission: Mission, world: Any, route: Route, prior_map: str | None = None
) -> Any:
    """The companion's :class:`~mission.companion.Guide` for ``mission.guidance``.

    None for ``direct``. ``explore``: an :class:`fdm.mapping.ExploreGuide` on an empty
    onboard map, or on the map saved in ``prior_map`` (else ``mission.prior_map``);
    ``map``: the same on a prior map made from ``world``'s buildings at the cruise
    altitude, which the range finders correct. The planner stays inside ``world``'s map
    area.
    """
    if mission.guidance == "direct":
        return None
    from fdm.mapping import ExploreGuide, OnboardMap

    prior = None
    path = prior_map or mission.prior_map
    if path:
        prior = OnboardMap.load(path)
    if mission.guidance == "map":
        prior = prior or OnboardMap()
        prior.add_prior(world, mission.cruise.altitude_m)
    bounds = tuple(float(v) for v in world.bounds_m)
    return ExploreGuide(list(route.goals_m), bounds_m=bounds, prior=prior)  # type: ignore[arg-type]


def fence_world(world: Any, mission: Mission, route: Route) -> Any:
    """``world`` with the mission's map area: its geofence, else grown to hold the route.

    Without a geofence a derived map area grows to hold the mission's points (with
    ``MAP_MARGIN_M``). With one, every point must lie inside its circle around the
    departure, and the square holding the circle becomes the map area
    (:meth:`fdm.world.World.within`).
    """
    points = (route.departure_m, *route.goals_m)
    fence = mission.geofence
    if fence is None:
        return world.including(points, MAP_MARGIN_M)
    source = mission.source or mission.name
    dn, de = route.departure_m
    for i, (n, e) in enumerate(route.goals_m):
        d = math.hypot(n - dn, e - de)
        if d > fence.max_distance_m:
            raise UsageError(
                f"{source}: destinations[{i}] is {d:.0f} m from the departure, outside "
                f"geofence.max_distance_m {fence.max_distance_m:g}"
            )
    try:
        return world.within(fence.bounds_m(route.departure_m))
    except ValueError as exc:
        raise UsageError(f"{source}: geofence: {exc}") from None


def check_route(world: Any, route: Route, altitude_m: float, source: str) -> None:
    """Departure and destinations must lie in the map and in free space at the altitude."""
    from fdm.cities import clearance_at, free_mask

    names = ["departure"] + [f"destinations[{i}]" for i in range(len(route.goals_m))]
    for name, (n, e) in zip(names, (route.departure_m, *route.goals_m), strict=True):
        if not world.contains_xy(n, e):
            b = world.bounds_m
            raise UsageError(
                f"{source}: {name}: ({n:.0f}, {e:.0f}) m is outside the map "
                f"(north {b[0]:.0f}..{b[2]:.0f}, east {b[1]:.0f}..{b[3]:.0f} m)"
            )
        at = np.array([n]), np.array([e])
        if not free_mask(world, altitude_m, *at, clearance_m=MIN_POINT_CLEARANCE_M)[0]:
            clr = clearance_at(world, altitude_m, n, e)
            if clr < 0:
                where = "inside a building"
            elif clr >= MIN_POINT_CLEARANCE_M:
                where = "in a closed courtyard"
            else:
                where = f"{clr:.1f} m from a wall"
            raise UsageError(
                f"{source}: {name}: ({n:.0f}, {e:.0f}) m is {where} at {altitude_m:.0f} m "
                f"(needs >= {MIN_POINT_CLEARANCE_M:.0f} m of free space, reachable from outside)"
            )
        if not free_mask(world, 0.0, *at, clearance_m=MIN_GROUND_CLEARANCE_M)[0]:
            raise UsageError(
                f"{source}: {name}: ({n:.0f}, {e:.0f}) m is inside or within "
                f"{MIN_GROUND_CLEARANCE_M:.0f} m of a building at ground level (no take-off or "
                "landing there)"
            )
    free = _free_region_of(world, altitude_m, route.departure_m)
    if free is not None:
        import shapely

        for name, (n, e) in zip(names[1:], route.goals_m, strict=True):
            if not free.covers(shapely.Point(n, e)):
                raise UsageError(
                    f"{source}: {name}: ({n:.0f}, {e:.0f}) m cannot be reached from the departure "
                    f"at {altitude_m:.0f} m (enclosed, e.g. a closed courtyard)"
                )


def _free_region_of(world: Any, altitude_m: float, point: tuple[float, float]) -> Any:
    """The connected free space (shapely polygon) at the altitude that contains ``point``."""
    import shapely

    polys = [shapely.Polygon(b.rings[0], b.rings[1:]) for b in world.obstacles_at(altitude_m)]
    if not polys:
        return None
    free = shapely.box(*world.bounds_m).difference(shapely.union_all(polys))
    pt = shapely.Point(*point)
    for part in getattr(free, "geoms", [free]):
        if part.covers(pt):
            return part
    return None


# ----------------------------------------------------------------------------- the run


def printer(quiet: bool) -> Callable[[str], None]:
    """``say(text)``: a progress line on the terminal unless ``quiet``."""

    def say(text: str) -> None:
        if not quiet:
            print(text, flush=True)

    return say


async def _download_vehicle_mission(
    session: VehicleSession, base: Mission | None, args: argparse.Namespace, opt: DriverOptions
) -> Mission:
    c = session.cache
    start = c.mission_changed  # before the first download: an upload during it is not lost
    items = await _command(session.mission_raw.download_mission(), 20.0, "download the mission")
    if items:  # uploaded before this companion connected (PX4 keeps it until replaced)
        opt.progress(f"the vehicle holds a mission: downloaded {len(items)} items")
    else:
        opt.progress("waiting for a ground station to upload a mission to the vehicle ...")
        end = time.perf_counter() + opt.mission_wait_s
        while c.mission_changed == start:
            if time.perf_counter() > end:
                raise FlightAbort(f"no mission uploaded within {opt.mission_wait_s:.0f} s")
            await asyncio.sleep(0.05)
        items = await _command(
            session.mission_raw.download_mission(), 20.0, "download the mission"
        )
        opt.progress(f"mission changed: downloaded {len(items)} items")
    extra: dict[str, Any] = {}
    if base is not None:
        extra = {
            "policy": base.policy,
            "on_fault": base.on_fault.model_dump(),
            "acceptance_radius_m": base.acceptance_radius_m,
            "control_period_s": base.control_period_s,
        }
    if args.policy:
        extra["policy"] = args.policy
    lat = c.home_lat_deg if math.isfinite(c.home_lat_deg) else c.lat_deg
    lon = c.home_lon_deg if math.isfinite(c.home_lon_deg) else c.lon_deg
    return mission_from_items(
        items_from_mavsdk(items),
        name=(base.name if base else "vehicle-mission"),
        source="mission from the vehicle",
        home_lat_deg=lat,
        home_lon_deg=lon,
        extra=extra,
    )


async def fly_async(
    mission: Mission | None,
    world: Any,
    url: str,
    args: argparse.Namespace,
    opt: DriverOptions,
    holder: dict[str, Any],
) -> FlightResult:
    """Connect, (download,) fly; puts the mission and route used into ``holder``."""
    async with VehicleSession(url, opt) as session:
        if args.from_vehicle:
            mission = await _download_vehicle_mission(session, mission, args, opt)
        assert mission is not None
        route = resolve_route(mission, world.origin_lat_deg, world.origin_lon_deg)
        check_route(world, route, mission.cruise.altitude_m, mission.source or mission.name)
        holder["mission"], holder["route"] = mission, route
        runner, contract = load_runner(mission.policy, mission)
        limits = default_limits(opt.speedup)

        # one guide (and onboard map) for the whole flight, kept across resumed legs
        guide = make_guide(mission, world, route, getattr(args, "prior_map", None))
        holder["guide"] = guide

        def make_core(r: Route) -> Companion:
            if guide is not None:
                guide.goals = [(float(n), float(e)) for n, e in r.goals_m]
            core = Companion(
                mission, r, runner, contract, bounds_m=world.bounds_m, guide=guide, limits=limits
            )
            holder.setdefault("cores", []).append(core)
            return core

        # compile the decision's kernels on the ground (a throwaway core; the guide untouched)
        Companion(mission, route, runner, contract, bounds_m=world.bounds_m, guide=guide,
                  limits=limits).prime()  # fmt: skip
        flight = Flight(session, make_core, route, opt)
        holder["flight"] = flight
        return await flight.run()


@dataclass(frozen=True)
class FlightSetup:
    """What :func:`prepare` checked and resolved before any connection.

    ``mission`` is None with ``--from-vehicle`` and no mission file; ``route`` is None
    when the mission comes from the vehicle (resolved once it is downloaded); ``out`` is
    the output folder (created).
    """

    mission: Mission | None
    spec: WorldSpec
    world: Any
    route: Route | None
    out: Path


class Vehicle(Protocol):
    """Something started before a flight and stopped after it (the child simulator)."""

    def start(self) -> None:
        """Start it; raise :class:`FlightAbort` when it cannot be."""

    def stop(self) -> None:
        """Stop it (idempotent)."""


def prepare(args: argparse.Namespace) -> FlightSetup:
    """Check the options, load the mission, world and policy; create the output folder.

    Raises :class:`UsageError` on bad input, before anything is started.
    """
    if not math.isfinite(args.speedup) or not 0.1 <= args.speedup <= 200:
        raise UsageError(f"--speedup must be between 0.1 and 200, got {args.speedup}")
    mission: Mission | None = None
    if args.mission:
        mission = load_mission(args.mission)
        if args.policy:
            mission = mission.model_copy(update={"policy": args.policy})
    elif not args.from_vehicle:
        raise UsageError("--mission FILE is required (or --from-vehicle)")
    spec = _world_spec(mission, args)
    world = load_world_for(spec)
    route: Route | None = None
    if mission is not None and not args.from_vehicle:
        route = resolve_route(mission, world.origin_lat_deg, world.origin_lon_deg)
        world = fence_world(world, mission, route)
        check_route(world, route, mission.cruise.altitude_m, mission.source or mission.name)
        load_runner(mission.policy, mission)  # fail early: loads, agrees with the mission
    prior = getattr(args, "prior_map", None) or (mission.prior_map if mission else None)
    if prior:
        from fdm.mapping import OnboardMap

        OnboardMap.load(prior)  # fail early: a missing or corrupt map file is one line
    name = mission.name if mission else "vehicle-mission"
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else Path("runs") / f"{name}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    return FlightSetup(mission, spec, world, route, out)


def fly(
    setup: FlightSetup,
    args: argparse.Namespace,
    url: str,
    vehicle: Vehicle | None = None,
    extra: dict[str, Any] | None = None,
    ready_message: str = "",
) -> int:
    """Fly ``setup`` over the MAVLink link ``url``; write the outputs; return the exit code.

    ``vehicle`` (the child simulator, when the caller started one for this flight) is
    started once the link's relay listens and stopped when the flight ends, whatever
    the outcome; ``ready_message`` is printed once it is up. ``extra`` goes into
    ``summary.json``. SIGTERM and Ctrl-C end the flight through the same outputs (a
    partial summary; exit code 128 + the signal's number).
    """
    return FlightRun(setup, args, url, vehicle, extra or {}, ready_message).run()


class Interrupted(BaseException):
    """SIGTERM or SIGINT arrived: the run ends through its outputs (exit 128 + signum)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class FlightRun:
    """One ``fly`` run as a sequence of named steps, each of which leaves a record.

    :meth:`run`: open the link (the exclusive port first), open the record (streamed CSV,
    a first partial summary), start the vehicle, fly (SIGTERM / Ctrl-C cancel the flight),
    stop the link and vehicle, write the final outputs, print the result.
    """

    def __init__(
        self,
        setup: FlightSetup,
        args: argparse.Namespace,
        url: str,
        vehicle: Vehicle | None,
        extra: dict[str, Any],
        ready_message: str,
    ) -> None:
        """Remember what to fly; nothing is opened yet."""
        self.setup, self.args, self.url = setup, args, url
        self.vehicle, self.ready_message = vehicle, ready_message
        self.out = setup.out
        self.say = printer(args.quiet)
        self.extra: dict[str, Any] = {"speedup": args.speedup, **extra}
        self.holder: dict[str, Any] = {}
        self.relay: UdpRelay | None = None
        self.trajectory = TrajectoryStream(self.out / "trajectory.csv")
        self.checkpoints: SummaryCheckpoints | None = None
        self._log_fh: Any = None
        self._signal: int | None = None
        self._ending = False  # past the flight: a signal is remembered, not raised

    # ------------------------------------------------------------------ the sequence
    def run(self) -> int:
        """All the steps; returns the exit code."""
        t_wall = time.monotonic()
        previous = self._install_signal_handlers()
        result: FlightResult | None = None
        partial = ""
        try:
            try:
                self._open_link()  # first: a port in use fails before any file is touched
                self._open_record()
                self._start_vehicle()
                result = self._flight_result(self._fly())  # with its records after --timeout
            except FlightAbort as exc:
                result = FlightResult(exc.outcome, str(exc))
            except Interrupted as exc:
                self._signal = exc.signum
            finally:
                self._ending = True
                self._stop_link_and_vehicle()
            if self._signal is not None:
                result, partial = self._interrupted_result()
        except UsageError:  # bad input (a port in use ...): one line, no flight record
            self._ending = True
            self._stop_link_and_vehicle()
            raise
        except BaseException as exc:  # an error: leave a partial record, then raise it
            self._ending = True
            self._stop_link_and_vehicle()
            reason = f"error: {exc.__class__.__name__}: {exc}"
            self._final_outputs(self._flight_result(FlightResult("error", reason)), reason,
                                t_wall)  # fmt: skip
            raise
        finally:
            self._restore_signal_handlers(previous)
        assert result is not None
        summary = self._final_outputs(result, partial, t_wall)
        if summary is None:
            print(f"uav-companion fly: {result.outcome}: {result.message}", file=sys.stderr)
            return 128 + self._signal if self._signal is not None else 1
        self._print_result(result, summary)
        if self._signal is not None:
            return 128 + self._signal
        return 0 if result.outcome == "success" else 1

    # ------------------------------------------------------------------ steps
    def _open_record(self) -> None:
        """mavsdk.log, the streamed trajectory.csv, a first partial summary.json."""
        from mavsdk import log_subscribe

        name = self._mission_name()
        prev = previous_partial_run(self.out, name)
        if prev is not None:
            if prev.resolve() == self.out.resolve():
                self.extra["interrupted_run_files"] = str(set_aside(self.out))
            self.extra["interrupted_run"] = str(prev)
            self.say(f"the previous run of {name} ({prev}) was interrupted; this run follows it")
        self._log_fh = (self.out / "mavsdk.log").open("a", encoding="utf-8", buffering=1)
        log_fh = self._log_fh

        def on_log(level: Any, message: str, _file: Any, _line: int) -> bool:
            log_fh.write(f"{getattr(level, 'name', level)} {message}\n")
            return True

        log_subscribe(on_log)
        self.trajectory.open()
        self.checkpoints = SummaryCheckpoints(self.out / "summary.json")
        self._checkpoint("started: not connected to the vehicle yet")

    def _open_link(self) -> None:
        """The relay that records companion.tlog (UDP links), before the vehicle starts."""
        udp = parse_udp_url(self.url)
        if udp is not None:
            tlog = self.out / "companion.tlog"
            self.relay = UdpRelay(udp[0], udp[1], udp[2], tlog_path=tlog).start()
        else:
            self.say("note: companion.tlog is recorded on UDP links only")

    def _start_vehicle(self) -> None:
        if self.vehicle is not None:
            self.vehicle.start()
            if self.ready_message:
                self.say(self.ready_message)

    def _fly(self) -> FlightResult:
        """The flight itself, on an event loop that SIGTERM / SIGINT cancel."""
        # The decision loop shares the GIL with the link relay and MAVSDK's callbacks: a 5 ms
        # default switch interval would let either delay a decision by that much.
        sys.setswitchinterval(0.0005)
        opt = DriverOptions(connect_url=self.url, speedup=self.args.speedup, progress=self.say)
        opt.vehicle_label = self.url
        opt.on_row = self.trajectory.write
        opt.on_event = lambda text: self._checkpoint(f"in flight; last event: {text}")
        opt.vehicle_status = getattr(self.vehicle, "exit_reason", None)
        _inject_blackout(opt, self.relay, self.args.inject_blackout)
        mavsdk_url = self.relay.mavsdk_url if self.relay is not None else self.url
        coro = fly_async(self.setup.mission, self.setup.world, mavsdk_url, self.args, opt,
                         self.holder)  # fmt: skip
        try:
            return asyncio.run(self._cancellable(_with_timeout(coro, self.args.timeout)))
        except asyncio.CancelledError:
            if self._signal is None:
                raise
            raise Interrupted(self._signal) from None
        finally:
            self._install_signal_handlers()  # the loop's close reset them to the defaults

    async def _cancellable(self, coro: Any) -> FlightResult:
        """Run ``coro``; SIGTERM / SIGINT cancel it (its cleanup runs) and are remembered."""
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None

        def on_signal(signum: int) -> None:
            self._signal = signum
            task.cancel()

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, on_signal, sig)
        return await coro  # type: ignore[no-any-return]

    def _stop_link_and_vehicle(self) -> None:
        """Stop the vehicle, the relay (its tlog), MAVSDK's log, the streamed CSV (idempotent)."""
        if self.vehicle is not None:
            self.vehicle.stop()
        if self.relay is not None:
            self.relay.close()
            tlog = self.relay.tlog
            self.extra["companion_tlog_messages"] = tlog.messages if tlog else 0
        if self._log_fh is not None and not self._log_fh.closed:
            from mavsdk import log_unsubscribe

            log_unsubscribe()
            self._log_fh.close()
        self.trajectory.close()

    def _interrupted_result(self) -> tuple[FlightResult, str]:
        assert self._signal is not None
        name = signal.Signals(self._signal).name
        flight = self.holder.get("flight")
        phase = getattr(flight, "_phase", "starting")
        mission = self.holder.get("mission", self.setup.mission)
        action = mission.on_fault.link_loss if mission is not None else "link-loss"
        who = (
            "the simulator was stopped with it"
            if self.vehicle is not None
            else f"the vehicle's failsafe ({action}) is in charge"
        )
        reason = f"interrupted by {name} while {phase}; {who}"
        return self._flight_result(FlightResult("interrupted", reason)), reason

    def _flight_result(self, base: FlightResult) -> FlightResult:
        """``base``'s outcome and message with the records the flight made so far."""
        flight = self.holder.get("flight")
        if flight is None:
            return base
        res: FlightResult = flight.result
        res.outcome, res.message = base.outcome, base.message
        c = flight.s.cache
        res.final_mode = c.flight_mode
        if math.isfinite(flight._t0_vehicle) and math.isfinite(c.vehicle_time_s):
            res.flight_time_s = c.vehicle_time_s - flight._t0_vehicle
        return res

    def _final_outputs(
        self, result: FlightResult, partial: str, t_wall: float
    ) -> dict[str, Any] | None:
        """The final trajectory.csv, flight.png, summary.json; None without a mission."""
        if self.checkpoints is not None:
            self.checkpoints.close()
        self.extra["wall_time_s"] = round(time.monotonic() - t_wall, 2)
        # a --from-vehicle run that ended before its download flew no mission: its settings
        # file has no route (resolving it would hide why the run ended behind "departure:
        # required field is missing")
        planned = self.setup.mission if self.setup.route is not None else None
        used = self.holder.get("mission", planned)
        if used is None:
            if self.checkpoints is not None:  # keep a record of why nothing was flown
                write_summary(self.out / "summary.json", {
                    "mission": self._mission_name(), "outcome": result.outcome,
                    "success": False, "message": result.message, "partial": bool(partial),
                    "partial_reason": partial or None, **self.extra,
                })  # fmt: skip
            return None
        world = self.setup.world
        route = self.holder.get("route") or resolve_route(
            used, world.origin_lat_deg, world.origin_lon_deg
        )
        self.extra.update(self._flight_stats(used))
        return write_outputs(self.out, used, world, route, result, self.extra,
                             self.holder.get("guide"), partial_reason=partial)  # fmt: skip

    def _print_result(self, result: FlightResult, summary: dict[str, Any]) -> None:
        lat = summary["decision_latency"]
        print(
            f"{summary['mission']}: {result.outcome.upper()} - {result.message}\n"
            f"  distance flown {summary['distance_flown_m']:.0f} m "
            f"(straight {summary['straight_route_m']:.0f} m), "
            f"navigation {_fmt(summary['navigation_time_s'])} s and "
            f"flight {_fmt(summary['flight_time_s'])} s of vehicle time "
            f"({_fmt(summary['wall_time_s'])} s wall), "
            f"min clearance {_fmt(summary['min_clearance_m'])} m, "
            f"decision latency p99 {_fmt(lat['p99_ms'], 2)} ms\n"
            f"  outputs in {self.out}/",
            flush=True,
        )

    # ------------------------------------------------------------------ helpers
    def _mission_name(self) -> str:
        mission = self.holder.get("mission", self.setup.mission)
        return mission.name if mission is not None else "vehicle-mission"

    def _checkpoint(self, reason: str) -> None:
        """A partial summary.json of the run so far (written on the checkpoint thread)."""
        if self.checkpoints is None:
            return
        mission = self.holder.get("mission", self.setup.mission)
        route = self.holder.get("route", self.setup.route)
        flight = self.holder.get("flight")
        if mission is None or route is None or flight is None:
            summary: dict[str, Any] = {
                "mission": self._mission_name(), "outcome": "in_flight", "success": False,
                "message": reason, "partial": True, "partial_reason": reason, **self.extra,
            }  # fmt: skip
        else:
            res = flight.result
            now = dataclasses.replace(res, outcome="in_flight", message=reason,
                                      final_mode=flight.s.cache.flight_mode)  # fmt: skip
            summary = build_summary(mission, self.setup.world, route, now, dict(self.extra),
                                    partial_reason=reason, clearance=False)  # fmt: skip
        self.checkpoints.submit(summary)

    def _flight_stats(self, used: Mission) -> dict[str, Any]:
        """Collision prevention's share and the onboard map's size, for the summary."""
        cores = self.holder.get("cores", [])
        decided = sum(c.decisions for c in cores)
        limited = sum(c.limited_decisions for c in cores)
        stats: dict[str, Any] = {
            "collision_prevention": {
                "enabled": used.collision.enabled,
                "distance_m": used.collision.distance_m,
                "decisions_limited": limited,
                "active_share": round(limited / decided, 4) if decided else None,
            }
        }
        guide = self.holder.get("guide")
        if guide is not None:
            stats["onboard_map"] = {
                "tiles": guide.map.num_tiles,
                "memory_bytes": guide.map.memory_bytes,
                "scans": guide.map.scans,
                "replans": guide.replans,
            }
        return stats

    def _install_signal_handlers(self) -> dict[int, Any]:
        """SIGTERM and SIGINT raise :class:`Interrupted` (outside the event loop)."""

        def handler(signum: int, _frame: object) -> None:
            if self._signal is None:
                self._signal = signum
            if not self._ending:
                raise Interrupted(signum)

        if threading.current_thread() is not threading.main_thread():
            return {}
        return {sig: signal.signal(sig, handler) for sig in (signal.SIGTERM, signal.SIGINT)}

    @staticmethod
    def _restore_signal_handlers(previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _fmt(v: Any, nd: int = 1) -> str:
    return f"{v:.{nd}f}" if isinstance(v, int | float) and math.isfinite(v) else "n/a"


async def _with_timeout(coro: Any, timeout_s: float) -> FlightResult:
    if timeout_s and timeout_s > 0:
        try:
            return await asyncio.wait_for(coro, timeout_s)
        except TimeoutError:
            return FlightResult("aborted", f"the run exceeded --timeout {timeout_s:.0f} s")
    return await coro  # type: ignore[no-any-return]


def _inject_blackout(opt: DriverOptions, relay: UdpRelay | None, spec: str | None) -> None:
    """Fault injection for tests (hidden option ``--inject-blackout PHASE:SECONDS[@DELAY]``).

    Blacks the companion link out for SECONDS wall seconds, DELAY wall seconds (default 1)
    after PHASE (``navigating``, ``offboard``, ...) is reached, so link loss is tested end
    to end (``bench/bench_kills.py`` picks random delays).
    """
    if not spec:
        return
    if relay is None:
        raise UsageError("--inject-blackout needs a UDP link")
    phase, _, rest = spec.partition(":")
    seconds, _, delay = rest.partition("@")
    try:
        duration_s = float(seconds or 8.0)
        delay_s = float(delay or 1.0)
    except ValueError:
        raise UsageError(f"--inject-blackout {spec}: use PHASE:SECONDS[@DELAY]") from None
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise UsageError(f"--inject-blackout {spec}: SECONDS must be > 0")
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise UsageError(f"--inject-blackout {spec}: DELAY must be >= 0 seconds")

    def fire() -> None:
        timer = threading.Timer(delay_s, relay.blackout, args=(duration_s,))
        timer.daemon = True
        timer.start()

    opt.hooks[phase] = fire
