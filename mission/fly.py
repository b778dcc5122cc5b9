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
when the mission succeeded (every destination reached and the arrival action done).
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import datetime as dt
import io
import json
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from fdm.atomic import atomic_write, atomic_write_text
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
    summarize_latency,
)
from mission.geo import Route, resolve_route
from mission.link import UdpRelay, parse_udp_url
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


# ----------------------------------------------------------------------------- outputs


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    fields = [
        "time_s", "phase", "north_m", "east_m", "altitude_m", "yaw_deg", "mode", "leg",
        "distance_to_goal_m", "nearest_obstacle_m", "action", "yaw_cmd_deg",
    ]  # fmt: skip
    text = io.StringIO(newline="")
    w = csv.DictWriter(text, fieldnames=fields)
    w.writeheader()
    for r in sorted(rows, key=lambda r: r["time_s"] if math.isfinite(r["time_s"]) else 0.0):
        w.writerow(r)
    atomic_write_text(path, text.getvalue())


def _track(rows: list[dict[str, Any]], phases: tuple[str, ...] | None = None) -> np.ndarray:
    pts = [
        (r["north_m"], r["east_m"])
        for r in sorted(rows, key=lambda r: r["time_s"] if math.isfinite(r["time_s"]) else 0.0)
        if math.isfinite(r["north_m"]) and (phases is None or r["phase"] in phases)
    ]
    return np.asarray(pts, dtype=float).reshape(-1, 2)


def _min_clearance(world: Any, altitude_m: float, track: np.ndarray) -> float:
    from fdm.cities import clearance_at

    if not len(track):
        return math.nan
    return float(min(clearance_at(world, altitude_m, float(n), float(e)) for n, e in track))


def write_outputs(
    out: Path,
    mission: Mission,
    world: Any,
    route: Route,
    result: FlightResult,
    extra: dict[str, Any],
    guide: Any = None,
) -> dict[str, Any]:
    """trajectory.csv, flight.png, summary.json (and onboard_map.npz); returns the summary.

    ``guide`` (an ``ExploreGuide``, for ``map`` / ``explore`` guidance): its onboard map is
    saved (a later flight can start from it: ``--prior-map``) and drawn under the flight.
    """
    _write_csv(out / "trajectory.csv", result.trajectory)
    if guide is not None:
        guide.map.save(out / "onboard_map.npz")
    nav = _track(result.trajectory, ("navigating",))
    full = _track(result.trajectory)
    dist = float(np.sum(np.hypot(*np.diff(nav, axis=0).T))) if len(nav) > 1 else 0.0
    summary: dict[str, Any] = {
        "mission": mission.name,
        "source": mission.source,
        "outcome": result.outcome,
        "success": result.outcome == "success",
        "message": result.message,
        "destinations": len(route.goals_m),
        "destinations_reached": result.legs_reached,
        "distance_flown_m": round(dist, 1),
        "straight_route_m": round(route.length_m, 1),
        "navigation_time_s": result.nav_time_s,
        "flight_time_s": result.flight_time_s,
        "min_clearance_m": _min_clearance(world, mission.cruise.altitude_m, nav),
        "min_range_finder_m": result.min_range_m if math.isfinite(result.min_range_m) else None,
        "landed": result.landed,
        "resumed": result.resumed,
        "final_mode": result.final_mode,
        "decision_latency": summarize_latency(result.latencies_s),
        "decision_compute": summarize_latency(result.compute_s),
        "telemetry_to_event_loop": summarize_latency(result.hop_s),
        "events": result.events,
    }
    summary.update(extra)
    try:
        from fdm.render import plot_world

        fig = plot_world(
            world,
            mission.cruise.altitude_m,
            departure=route.departure_m,
            destination=np.asarray(route.goals_m),
            trajectories=[full] if len(full) else [],
            labels=[mission.name],
            outcome=[result.outcome] if len(full) else None,
            title=f"{mission.name}: {result.outcome}, {dist:.0f} m flown",
        )
        if guide is not None:
            from fdm.render import plot_onboard_map

            plot_onboard_map(fig.axes[0], **guide.snapshot(world.bounds_m))
        atomic_write(
            out / "flight.png",
            lambda fh: fig.savefig(fh, format="png", dpi=110, bbox_inches="tight"),
        )
        import matplotlib.pyplot as plt

        plt.close(fig)
        summary["files"] = sorted(p.name for p in out.iterdir())
    except Exception as exc:  # noqa: BLE001 - a plot failure must not hide the flight
        summary["plot_error"] = f"{exc.__class__.__name__}: {exc}"
    summary["files"] = sorted(p.name for p in out.iterdir()) + ["summary.json"]
    text = json.dumps(_finite(summary), indent=2, default=_json_default)
    atomic_write_text(out / "summary.json", text)
    return summary


def _finite(x: Any) -> Any:
    """NaN/inf -> None, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


def _json_default(x: Any) -> Any:
    if isinstance(x, float | np.floating):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return str(x)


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
    opt.progress("waiting for a ground station to upload a mission to the vehicle ...")
    start = c.mission_changed
    end = time.perf_counter() + opt.mission_wait_s
    while c.mission_changed == start:
        if time.perf_counter() > end:
            raise FlightAbort(f"no mission uploaded within {opt.mission_wait_s:.0f} s")
        await asyncio.sleep(0.05)
    items = await _command(session.mission_raw.download_mission(), 20.0, "download the mission")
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

        return await Flight(session, make_core, route, opt).run()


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
    ``summary.json``.
    """
    mission, world, out = setup.mission, setup.world, setup.out
    say = printer(args.quiet)

    from mavsdk import log_subscribe

    log_fh = (out / "mavsdk.log").open("a", encoding="utf-8")

    def on_log(level: Any, message: str, _file: Any, _line: int) -> bool:
        log_fh.write(f"{getattr(level, 'name', level)} {message}\n")
        return True

    log_subscribe(on_log)
    # The decision loop shares the GIL with the link relay and MAVSDK's callbacks: a 5 ms
    # default switch interval would let either delay a decision by that much.
    sys.setswitchinterval(0.0005)
    relay: UdpRelay | None = None
    extra = {"speedup": args.speedup, **(extra or {})}
    holder: dict[str, Any] = {}
    t_wall = time.monotonic()
    try:
        udp = parse_udp_url(url)
        if udp is not None:
            relay = UdpRelay(udp[0], udp[1], udp[2], tlog_path=out / "companion.tlog").start()
            mavsdk_url = relay.mavsdk_url
        else:
            mavsdk_url = url
            say("note: companion.tlog is recorded on UDP links only")
        if vehicle is not None:
            vehicle.start()
            if ready_message:
                say(ready_message)
        opt = DriverOptions(connect_url=url, speedup=args.speedup, progress=say)
        opt.vehicle_label = url
        _inject_blackout(opt, relay, args.inject_blackout)
        coro = fly_async(mission, world, mavsdk_url, args, opt, holder)
        result = asyncio.run(_with_timeout(coro, args.timeout))
    except FlightAbort as exc:
        result = FlightResult(exc.outcome, str(exc))
    finally:
        if vehicle is not None:
            vehicle.stop()
        if relay is not None:
            relay.close()
            extra["companion_tlog_messages"] = relay.tlog.messages if relay.tlog else 0
        from mavsdk import log_unsubscribe

        log_unsubscribe()
        log_fh.close()
    extra["wall_time_s"] = round(time.monotonic() - t_wall, 2)
    used = holder.get("mission", mission)
    if used is None:
        print(f"uav-companion fly: {result.outcome}: {result.message}", file=sys.stderr)
        return 1
    route_used = holder.get("route") or resolve_route(
        used, world.origin_lat_deg, world.origin_lon_deg
    )
    cores = holder.get("cores", [])
    decided = sum(c.decisions for c in cores)
    extra["collision_prevention"] = {
        "enabled": used.collision.enabled,
        "distance_m": used.collision.distance_m,
        "decisions_limited": sum(c.limited_decisions for c in cores),
        "active_share": round(sum(c.limited_decisions for c in cores) / decided, 4)
        if decided
        else None,
    }
    guide = holder.get("guide")
    if guide is not None:
        extra["onboard_map"] = {
            "tiles": guide.map.num_tiles,
            "memory_bytes": guide.map.memory_bytes,
            "scans": guide.map.scans,
            "replans": guide.replans,
        }
    summary = write_outputs(out, used, world, route_used, result, extra, guide)
    lat = summary["decision_latency"]
    print(
        f"{used.name}: {result.outcome.upper()} - {result.message}\n"
        f"  distance flown {summary['distance_flown_m']:.0f} m "
        f"(straight {route_used.length_m:.0f} m), "
        f"navigation {_fmt(summary['navigation_time_s'])} s, "
        f"flight {_fmt(summary['flight_time_s'])} s, "
        f"min clearance {_fmt(summary['min_clearance_m'])} m, "
        f"decision latency p99 {_fmt(lat['p99_ms'], 2)} ms\n"
        f"  outputs in {out}/",
        flush=True,
    )
    return 0 if result.outcome == "success" else 1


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
    """Fault injection for tests (hidden option ``--inject-blackout PHASE:SECONDS``).

    Blacks the companion link out for SECONDS wall seconds, one second after PHASE
    (``navigating``, ``offboard``, ...) is reached, so link loss is tested end to end.
    """
    if not spec:
        return
    if relay is None:
        raise UsageError("--inject-blackout needs a UDP link")
    phase, _, seconds = spec.partition(":")
    try:
        duration_s = float(seconds or 8.0)
    except ValueError:
        raise UsageError(f"--inject-blackout {spec}: use PHASE:SECONDS") from None

    def fire() -> None:
        threading.Timer(1.0, relay.blackout, args=(duration_s,)).start()

    opt.hooks[phase] = fire
