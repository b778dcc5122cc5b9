"""The software-in-the-loop simulation: vehicle + world + sensors + estimator + links.

:class:`WorldSensors` turns the vehicle's ground truth into a
:class:`~autopilot.snapshot.VehicleSnapshot`; the sensors themselves are fdm's
single-vehicle stack (``fdm.sensor_stack.VehicleSensors``: nine horizontal range finders
against the walls taller than the vehicle, the distance to the nearest wall, collision with
a building, noisy GPS / compass / gyro and the filterpy Kalman estimate), and the vehicle is
fdm's backend by name (``fdm.multirotor.make_multirotor``). Everything random comes from
one ``numpy.random.Generator`` seeded by the config.

Injected failures (:mod:`autopilot.faults`, MAV_CMD_INJECT_FAILURE) act on those sensors:
GPS, range finders, compass and gyro off / stuck / wrong as PX4 SITL has them.

:class:`Sitl` runs the loop: each ``control_period_s`` of simulated time it gives the
vehicle the wind of the ``SIM_WIND_*`` parameters (:mod:`autopilot.wind`), steps it,
builds the snapshot (with the battery model's reading, :mod:`autopilot.battery`), lets
:class:`~autopilot.protocol.Endpoint` react and sends the replies on the links.
``speedup`` paces simulated time against the wall clock (0 = as fast as the CPU allows).
:func:`run_sitl` is the blocking entry point used by the CLI and by tests (give it a
``threading.Event`` to stop it).
"""

from __future__ import annotations

import math
import selectors
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, TextIO

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot import FDM_CHOICES
from autopilot import faults as fl
from autopilot.battery import BatteryModel
from autopilot.faults import FaultInjector
from autopilot.modes import FlightMode
from autopilot.params import ParamTable, specs_for_world
from autopilot.protocol import HANDLED_MESSAGE_IDS, Endpoint, EndpointConfig
from autopilot.snapshot import Clock, GeoOrigin, VehicleSnapshot
from autopilot.tlog import TlogWriter
from autopilot.transport import Link, LinkSpec
from autopilot.wind import WindField, WindParams
from uav_errors import UsageError


class StopRequest(Protocol):
    """What :meth:`Sitl.run` polls after every step to stop.

    A ``threading.Event``, or the lock-free flag a signal handler sets (``autopilot.cli``).
    """

    def is_set(self) -> bool: ...


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``uav-companion sim`` takes (see :mod:`autopilot` for the defaults).

    ``world`` is a city kind (``I``..``IV``, ``mixed``) generated from ``seed``, or a
    GeoJSON path (``geojson`` wins when both are given). ``home_lat_lon_deg`` places the
    vehicle (must be inside the world and in free space); None picks a free point from the
    seed. ``links`` are link specs (``udpout:127.0.0.1:14550`` ...); ``speedup`` 0 runs
    as fast as possible. ``duration_s`` stops after that much simulated time (None: run
    until stopped). ``signing_key`` (32 bytes) turns MAVLink 2 signing on. ``params`` are
    ``(NAME, value)`` pairs written over the defaults at start, as a PX4 SITL startup script's
    ``param set`` lines are (an unknown name or out-of-range value is refused here).
    """

    world: str = "IV"
    geojson: str | None = None
    seed: int = 7
    home_lat_lon_deg: tuple[float, float] | None = None
    fdm: str = "jsbsim"
    speedup: float = 1.0
    links: tuple[str, ...] = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")
    tlog: str | None = None
    signing_key: bytes | None = None
    control_period_s: float = 0.02
    status_interval_s: float = 1.0
    duration_s: float | None = None
    sensor_noise: bool = True
    params: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.fdm not in FDM_CHOICES:
            raise UsageError(f"--fdm {self.fdm!r}: allowed {', '.join(FDM_CHOICES)}")
        if not (math.isfinite(self.speedup) and 0.0 <= self.speedup <= 1000.0):
            raise UsageError(f"--speedup {self.speedup}: must be in [0, 1000] (0 = unpaced)")
        if not (0.001 <= self.control_period_s <= 0.1):
            raise UsageError("control_period_s must be in [0.001, 0.1] s")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise UsageError("--signing-key: the key must be exactly 32 bytes")
        table = ParamTable()
        for name, value in self.params:
            why = table.check(name, value)
            if why is not None:
                raise UsageError(f"--param {name}={value:g}: {why}")


@dataclass
class SitlStatus:
    """What one status line shows, and the loop's counters."""

    sim_s: float = 0.0
    wall_s: float = 0.0
    steps: int = 0
    ready: bool = False
    ports: list[int] = field(default_factory=list)
    handler_errors: int = 0


#: ``autopilot.faults`` failure types as the sensor stack names them.
_FAILURE_MODES = {fl.OK: "ok", fl.OFF: "off", fl.STUCK: "stuck", fl.WRONG: "wrong"}


class WorldSensors:
    """The vehicle's sensor stack (``fdm.sensor_stack.VehicleSensors``) as the endpoint sees it.

    Adds what the autopilot owns: the injected failures of :mod:`autopilot.faults` (PX4's
    "wrong" readings) and the :class:`~autopilot.snapshot.VehicleSnapshot` it hands the
    endpoint.
    """

    def __init__(
        self,
        world: Any,
        rng: np.random.Generator,
        noise: bool = True,
    ) -> None:
        from fdm.sensor_stack import VehicleSensors, WrongReadings

        wrong = WrongReadings(
            fl.GPS_WRONG_OFFSET_DEG, fl.GPS_WRONG_VELOCITY_NE_M_S, fl.RANGE_WRONG_M
        )
        self.stack = VehicleSensors(world, rng, noise=noise, wrong=wrong)
        self.offsets_rad = self.stack.offsets_rad
        self.range_max_m = self.stack.range_max_m

    def reset(self, truth: Any) -> None:
        """Start the sensors and an unconverged estimate at the vehicle's pose."""
        self.stack.reset(truth)

    def collided(self, truth: Any) -> bool:
        """True when the move since the last call met a wall of a building taller than us."""
        return self.stack.collided(truth)

    def snapshot(
        self,
        truth: Any,
        dt_s: float,
        now_s: float | None = None,
        faults: FaultInjector | None = None,
    ) -> VehicleSnapshot:
        """Advance the sensors and estimator by ``dt_s`` and describe the vehicle now.

        ``now_s`` is the simulation time (default ``truth.time_s``; the SITL passes its own
        clock, which keeps running when the vehicle is reset after a crash). ``faults``
        are the injected sensor failures (:mod:`autopilot.faults`) in force.
        """
        from fdm.sensor_stack import NO_FAILURES, SensorFailures

        failures = NO_FAILURES
        if faults is not None and faults.active:
            mode = {unit: _FAILURE_MODES[faults.failure(unit)]
                    for unit in (fl.GYRO, fl.MAG, fl.GPS, fl.DISTANCE_SENSOR)}  # fmt: skip
            failures = SensorFailures(
                gyro=mode[fl.GYRO], compass=mode[fl.MAG], gps=mode[fl.GPS],
                ranges=mode[fl.DISTANCE_SENSOR],
            )  # fmt: skip
        t = truth.time_s if now_s is None else now_s
        r = self.stack.step(truth, dt_s, t, failures)
        g = r.gps or (truth.north_m, truth.east_m, 0.0, 0.0)
        return VehicleSnapshot(
            truth=truth,
            est_north_m=r.est_north_m,
            est_east_m=r.est_east_m,
            est_altitude_m=truth.altitude_m,
            est_velocity_ned_m_s=(
                r.est_velocity_north_m_s,
                r.est_velocity_east_m_s,
                truth.velocity_down_m_s,
            ),  # fmt: skip
            est_yaw_rad=r.est_yaw_rad,
            estimator_converged=r.estimator_converged,
            gps_north_m=g[0],
            gps_east_m=g[1],
            gps_altitude_m=truth.altitude_m,
            gps_velocity_ned_m_s=(g[2], g[3], truth.velocity_down_m_s),
            gps_fix=r.gps_fix,
            ranges_m=r.ranges_m,
            beam_offsets_rad=self.offsets_rad,
            range_max_m=self.range_max_m,
            nearest_obstacle_m=r.nearest_obstacle_m,
            collided=r.collided,
            gps_age_s=r.gps_age_s,
            range_finder_ok=r.range_finder_ok,
        )


#: The modes whose velocity setpoints collision prevention limits (see CollisionGuard).
_LIMITED_MODES = frozenset({FlightMode.OFFBOARD, FlightMode.POSCTL})


class CollisionGuard:
    """PX4 collision prevention between the endpoint and the vehicle (``CP_*`` parameters).

    The endpoint commands this object as it would the vehicle (every other attribute is
    the vehicle's). While ``CP_DIST`` >= 0 and the endpoint is in Offboard or Position mode
    (the sticks' setpoints, :mod:`autopilot.manual`), its velocity setpoints pass through
    :func:`fdm.collision.limit_velocity` with the vehicle's own range finders, its estimated
    heading and velocity, ``CP_DELAY`` (plus one control period), ``CP_GUIDE_ANG`` and
    ``CP_GO_NO_DATA``, braking at the vehicle's horizontal acceleration limit; :meth:`update`
    re-limits the standing setpoint every control period as the readings change. (PX4
    applies it in Position mode only; this endpoint limits the companion's offboard
    setpoints too.) A reading above the sensor's range is "nothing within range", as PX4
    clamps it; NaN is no data. Other commands (hold, land, position setpoints, ...) pass
    through unchanged.
    """

    def __init__(
        self,
        vehicle: Any,
        params: Any,
        offboard: Callable[[], bool],
        control_period_s: float,
    ) -> None:
        self._vehicle = vehicle
        self._params = params
        self._offboard = offboard
        self._period_s = float(control_period_s)
        self._command: tuple[float, float, float, float | None, float | None] | None = None
        self._snapshot: VehicleSnapshot | None = None
        limits = getattr(vehicle, "limits", None)
        self.brake_accel_m_s2 = float(getattr(limits, "max_horizontal_accel_m_s2", 3.0))
        #: whether the last limited setpoint differed from the commanded one
        self.active = False
        #: how many times the limiter engaged (went from idle to active)
        self.engagements = 0
        self._pending_text: str | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._vehicle, name)

    def params(self) -> Any:
        """The limiter's parameters from the table now (``enabled`` is False when off).

        The ``CP_*`` values go through :class:`fdm.config.CollisionConfig`, the env's and
        the companion's conversion (one copy: the delay plus one control period, degrees
        to radians, off as a negative distance).
        """
        from fdm.config import CollisionConfig

        p = self._params
        snap = self._snapshot
        config = CollisionConfig(
            enabled=p["CP_DIST"] >= 0.0,
            distance_m=max(p["CP_DIST"], 0.0),
            delay_s=p["CP_DELAY"],
            guide_angle_deg=p["CP_GUIDE_ANG"],
            brake_accel_m_s2=self.brake_accel_m_s2,
            go_no_data=bool(int(p["CP_GO_NO_DATA"])),
        )
        range_max_m = snap.range_max_m if snap is not None else 100.0
        return config.params(range_max_m, self._period_s)

    def set_velocity_ned(
        self,
        north_m_s: float,
        east_m_s: float,
        down_m_s: float,
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None = None,
    ) -> None:
        """Command a velocity-NED setpoint, limited while CP_DIST >= 0 (Offboard, Position)."""
        self._command = (north_m_s, east_m_s, down_m_s, yaw_rad, yaw_rate_rad_s)
        self._apply()

    def set_position_ned(self, *args: Any, **kwargs: Any) -> Any:
        """Position setpoint, unlimited (it ends any velocity setpoint)."""
        self._command = None
        return self._vehicle.set_position_ned(*args, **kwargs)

    def hold(self, *args: Any, **kwargs: Any) -> Any:
        """Hold (ends any velocity setpoint)."""
        self._command = None
        return self._vehicle.hold(*args, **kwargs)

    def land(self, *args: Any, **kwargs: Any) -> Any:
        """Land (ends any velocity setpoint)."""
        self._command = None
        return self._vehicle.land(*args, **kwargs)

    def takeoff(self, *args: Any, **kwargs: Any) -> Any:
        """Take off (ends any velocity setpoint)."""
        self._command = None
        return self._vehicle.takeoff(*args, **kwargs)

    def reset(self, *args: Any, **kwargs: Any) -> Any:
        """Reset the vehicle (ends any velocity setpoint)."""
        self._command = None
        self.active = False
        return self._vehicle.reset(*args, **kwargs)

    def prime(self, snapshot: VehicleSnapshot) -> None:
        """Run the limiter once on ``snapshot`` and forget the result.

        Its numba kernel compiles on the first call (seconds, or minutes on a loaded
        machine, when the on-disk cache is cold): here, before READY, rather than at the
        first offboard setpoint, where the stalled loop read as an offboard loss (RTL).
        """
        from fdm.collision import limit_velocity
        from fdm.config import CollisionConfig

        ranges = np.minimum(np.asarray(snapshot.ranges_m, dtype=float), snapshot.range_max_m)
        now = np.array([snapshot.est_velocity_ned_m_s[:2]], dtype=float)
        p = CollisionConfig(enabled=True, brake_accel_m_s2=self.brake_accel_m_s2).params(
            snapshot.range_max_m, self._period_s
        )
        limit_velocity(ranges[None, :], snapshot.beam_offsets_rad, snapshot.est_yaw_rad,
                       np.array([[1.0, 0.0]]), p, now)  # fmt: skip

    def update(self, snapshot: VehicleSnapshot) -> str | None:
        """Re-limit the standing velocity setpoint from ``snapshot``'s readings.

        Returns the STATUSTEXT to send when the limiter has just engaged, else None.
        """
        self._snapshot = snapshot
        if self._command is not None and (self.active or self.params().enabled):
            self._apply()  # (with CP_DIST < 0 the vehicle keeps the setpoint as sent)
        text, self._pending_text = self._pending_text, None
        return text

    def _apply(self) -> None:
        from fdm.collision import limit_velocity

        assert self._command is not None
        vn, ve, vd, yaw, rate = self._command
        snap, p = self._snapshot, self.params()
        active = False
        if p.enabled and snap is not None and self._offboard():
            ranges = np.minimum(np.asarray(snap.ranges_m, dtype=float), snap.range_max_m)
            now = np.array([snap.est_velocity_ned_m_s[:2]], dtype=float)
            out, act = limit_velocity(
                ranges[None, :], snap.beam_offsets_rad, snap.est_yaw_rad, np.array([[vn, ve]]),
                p, now,
            )  # fmt: skip
            vn, ve, active = float(out[0, 0]), float(out[0, 1]), bool(act[0])
        if active and not self.active:
            self.engagements += 1
            # (no "collision" in it: peers read that word in a STATUSTEXT as a crash)
            self._pending_text = f"Obstacle ahead: slowing, CP_DIST {p.distance_m:g} m"
        self.active = active
        self._vehicle.set_velocity_ned(vn, ve, vd, yaw, rate)


def make_vehicle(fdm_name: str) -> Any:
    """A ``Multirotor`` by backend name (``fdm.multirotor.MULTIROTORS``)."""
    from fdm.multirotor import make_multirotor

    return make_multirotor(fdm_name)


def load_sitl_world(config: SitlConfig) -> Any:
    """The world of a config (procedural from the seed, or a GeoJSON file)."""
    from fdm.geojson import load_world

    spec = config.geojson or config.world
    return load_world(spec, np.random.default_rng(config.seed))


def pick_home(world: Any, config: SitlConfig) -> tuple[float, float]:
    """(north_m, east_m) of home: ``--home`` checked, or a free point drawn from the seed."""
    from fdm.cities import free_mask, sample_mission

    origin = GeoOrigin(world.origin_lat_deg, world.origin_lon_deg)
    if config.home_lat_lon_deg is not None:
        lat, lon = config.home_lat_lon_deg
        if not (math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180):
            raise UsageError(f"--home {lat},{lon}: not a valid LAT,LON in degrees")
        n, e = origin.to_local(lat, lon)
        if not world.contains_xy(n, e):
            raise UsageError(f"--home {lat},{lon}: outside the world (N {n:.0f} m, E {e:.0f} m)")
        if not free_mask(world, 0.0, np.array([n]), np.array([e]), clearance_m=1.0)[0]:
            raise UsageError(f"--home {lat},{lon}: inside or within 1 m of a building")
        return n, e
    rng = np.random.default_rng([config.seed, 0x484F4D45])
    dep, _dst = sample_mission(
        world, rng, altitude_m=0.0, min_distance_m=0.0, max_distance_m=50.0, clearance_m=10.0
    )
    return float(dep[0]), float(dep[1])


class Sitl:
    """The simulation loop. ``open()`` builds everything and binds the links."""

    def __init__(self, config: SitlConfig, out: TextIO | None = None) -> None:
        self.config = config
        self.out = out
        self.status = SitlStatus()
        self.links: list[Link] = []
        self.endpoint: Endpoint | None = None
        self.vehicle: Any = None
        self.guard: CollisionGuard | None = None
        self.sensors: WorldSensors | None = None
        self.world: Any = None
        self._tlog: TlogWriter | None = None
        self._sel: selectors.BaseSelector | None = None
        self._snapshot: VehicleSnapshot | None = None
        self._wall0 = 0.0
        self._steps_since_open = 0
        self.error: BaseException | None = None  # set when a background run died
        self.battery = BatteryModel()
        self.wind = WindField(np.random.default_rng([config.seed, 0x57494E44]))
        #: the horizontal wind (north, east m/s) the vehicle flies in now
        self.wind_ned_m_s = (0.0, 0.0)

    def open(self) -> Sitl:
        """Load the world, place the vehicle, open the tlog and the links."""
        cfg = self.config
        specs = [LinkSpec.parse(s, "link") for s in cfg.links]
        self.world = load_sitl_world(cfg)
        home = pick_home(self.world, cfg)
        self.vehicle = make_vehicle(cfg.fdm)
        yaw = 0.0
        truth = self.vehicle.reset(home[0], home[1], yaw, altitude_m=0.0)
        self.sensors = WorldSensors(
            self.world, np.random.default_rng([cfg.seed, 0x53454E53]), noise=cfg.sensor_noise
        )
        self.sensors.reset(truth)
        tallest_m = max((b.height_m for b in self.world.buildings), default=0)
        params = ParamTable(specs_for_world(tallest_m))
        for name, value in cfg.params:
            why = params.set(name, value)
            if why is not None:  # a world default can narrow nothing, but never start silently
                raise UsageError(f"--param {name}={value:g}: {why}")
        self.guard = CollisionGuard(
            self.vehicle,
            params,
            lambda: self.endpoint is not None and self.endpoint.mode in _LIMITED_MODES,
            cfg.control_period_s,
        )
        self.endpoint = Endpoint(
            self.guard,
            EndpointConfig(
                GeoOrigin(self.world.origin_lat_deg, self.world.origin_lon_deg),
                tuple(self.world.bounds_m),
                home[0],
                home[1],
                streams_on_sim_clock=cfg.speedup > 0,
            ),
            params,
        )
        if cfg.tlog:
            self._tlog = TlogWriter(cfg.tlog).open()
        self._sel = selectors.DefaultSelector()
        for i, spec in enumerate(specs):
            link = Link(spec, i, cfg.signing_key, self._tlog).open()
            link.wanted_ids = HANDLED_MESSAGE_IDS  # a flood of other messages costs ~nothing
            self.links.append(link)
        self.status.ports = [lk.local_port for lk in self.links]
        self._snapshot = self.sensors.snapshot(truth, 0.0, 0.0)
        self.guard.prime(self._snapshot)
        self._wall0 = time.monotonic()
        return self

    def close(self) -> None:
        """Close links, tlog and the vehicle."""
        for link in self.links:
            link.close()
        self.links = []
        if self._tlog is not None:
            self._tlog.close()
        if self.vehicle is not None:
            self.vehicle.close()
        if self._sel is not None:
            self._sel.close()

    def __enter__(self) -> Sitl:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ loop pieces
    def _send(self, replies: list[tuple[int | None, Any]]) -> None:
        for link_id, msg in replies:
            if link_id is None:
                for link in self.links:
                    link.send(msg)
            elif 0 <= link_id < len(self.links):
                self.links[link_id].send(msg)

    def _service_links(self, timeout_s: float, clock: Clock) -> None:
        """Wait up to ``timeout_s`` for traffic, handle every message that arrived."""
        sel = self._sel
        assert sel is not None and self.endpoint is not None
        for link in self.links:
            link.register(sel)
        ready = sel.select(timeout=max(timeout_s, 0.0)) if self.links else []
        if not self.links and timeout_s > 0:
            time.sleep(timeout_s)
        ready_links = {key.data for key, _ in ready}
        for link in self.links:
            if link in ready_links or link.spec.kind.startswith("tcp"):
                for msg in link.poll():
                    try:
                        replies = self.endpoint.handle(msg, link.link_id, clock)
                    except Exception as exc:  # noqa: BLE001 - one bad message must not stop the vehicle
                        self.status.handler_errors += 1
                        if self.status.handler_errors <= 5:
                            self._print(f"warning: dropped {msg.get_type()}: {exc!r}")
                        continue
                    self._send(replies)
            link.unregister(sel)

    def status_line(self) -> str:
        """One human-readable line: time, mode, armed, position, altitude, nearest wall."""
        ep, snap = self.endpoint, self._snapshot
        assert ep is not None and snap is not None
        t: Any = snap.truth
        near = snap.nearest_obstacle_m
        near_text = f"{near:5.1f}m" if math.isfinite(near) else "  none"
        flags = " CRASHED" if ep.crashed else ""
        dropped = sum(lk.stats.bad_frames + lk.stats.flood_dropped for lk in self.links)
        if dropped:
            flags += f" link-drops={dropped}"  # unparsable or over the rate budget
        wn, we = self.wind_ned_m_s
        if wn or we:
            flags += f" wind={math.hypot(wn, we):.1f}m/s"
        if ep.faults.active:
            flags += " faults=" + ",".join(
                f"{fl.UNIT_NAMES[u]}:{fl.TYPE_NAMES[t]}"
                for u, t in sorted(ep.faults.active.items())
            )
        armed = "yes" if ep.armed else "no "
        return (
            f"t={self.status.sim_s:8.2f}s mode={ep.mode.label:<8} armed={armed} "
            f"N={t.north_m:8.1f} E={t.east_m:8.1f} alt={t.altitude_m:6.1f}m "
            f"nearest={near_text}{flags}"
        )

    def _print(self, text: str) -> None:
        if self.out is not None:
            print(text, file=self.out, flush=True)

    def step(self, link_timeout_s: float = 0.0) -> VehicleSnapshot:
        """One control period: serve the links, step the vehicle, tick the endpoint."""
        ep, sensors = self.endpoint, self.sensors
        assert ep is not None and sensors is not None
        sim_s = self.status.sim_s
        self._service_links(link_timeout_s, Clock(sim_s, self._wall()))
        self._apply_wind(sim_s)
        truth = self.vehicle.step(self.config.control_period_s)
        self._steps_since_open += 1  # own clock: a vehicle reset (crash) restarts truth.time_s
        sim_s = self._steps_since_open * self.config.control_period_s
        dt_s = self.config.control_period_s
        snap = sensors.snapshot(truth, dt_s, sim_s, ep.faults)
        reading = self.battery.step(
            dt_s, ep.params["BAT1_CAPACITY"], not truth.landed, truth.ground_speed_m_s,
            -truth.velocity_down_m_s,
        )  # fmt: skip
        self._snapshot = replace(snap, battery=reading)
        wall = self._wall()
        engaged = self.guard.update(self._snapshot) if self.guard is not None else None
        if engaged is not None:
            self._send([(None, ep.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING,
                                                        engaged.encode()[:50]))])  # fmt: skip
        self._send(ep.tick(self._snapshot, Clock(sim_s, wall)))
        self.status.sim_s, self.status.wall_s = sim_s, wall
        self.status.steps += 1
        return self._snapshot

    def _apply_wind(self, now_s: float) -> None:
        """Give the vehicle the wind of the ``SIM_WIND_*`` parameters for the next period."""
        assert self.endpoint is not None
        p = WindParams.from_table(self.endpoint.params)
        if p.calm and self.wind_ned_m_s == (0.0, 0.0):
            return  # calm air stays calm at no cost
        self.wind_ned_m_s = self.wind.step(p, self.config.control_period_s, now_s)
        self.vehicle.set_wind_ned(*self.wind_ned_m_s, 0.0)

    @property
    def snapshot(self) -> VehicleSnapshot | None:
        """The latest vehicle snapshot (truth, estimate, ranges)."""
        return self._snapshot

    def _wall(self) -> float:
        return time.monotonic() - self._wall0

    def run(
        self,
        stop_event: StopRequest | None = None,
        on_ready: Callable[[Sitl], None] | None = None,
    ) -> SitlStatus:
        """Run until ``stop_event`` is set or ``duration_s`` of simulated time has passed.

        With ``speedup`` > 0 simulated time is paced against the wall clock (a loop that
        falls behind by more than :func:`max_backlog_wall_s` drops the backlog instead of
        bursting); with 0 it runs as fast as it can. Incoming traffic is served while waiting.
        """
        cfg = self.config
        next_status = 0.0
        self.status.ready = True
        self._print(f"READY ports={','.join(str(p) for p in self.status.ports)}")
        if on_ready is not None:
            on_ready(self)
        # the stop request is checked after each step, so a run stopped as soon as it is
        # READY has still stepped once (its .tlog holds a HEARTBEAT and the first telemetry)
        while True:
            if cfg.duration_s is not None and self.status.sim_s >= cfg.duration_s - 1e-9:
                break
            if cfg.speedup > 0:
                target = self.status.sim_s / cfg.speedup
                wall = self._wall()
                backlog_s = max_backlog_wall_s(cfg.speedup)
                if wall > target + backlog_s:
                    self._wall0 += wall - target - backlog_s
                while (wall := self._wall()) < target:
                    self._service_links(target - wall, Clock(self.status.sim_s, wall))
            self.step(0.0)
            if cfg.status_interval_s > 0 and self.status.wall_s >= next_status:
                next_status = self.status.wall_s + cfg.status_interval_s
                self._print(self.status_line())
            if stop_event is not None and stop_event.is_set():
                break
        return self.status


#: The most vehicle time a late loop may catch up on in one burst (s). A burst runs the
#: vehicle faster than any peer can answer; it must stay well inside the vehicle-time
#: timeouts of the peers' streams (``COM_OF_LOSS_T`` 0.5 s: a 0.75 s burst at speed-up 3
#: fired the offboard-loss failsafe on a companion that was streaming, 2026-12-17).
MAX_BURST_VEHICLE_S = 0.1


def max_backlog_wall_s(speedup: float) -> float:
    """Wall seconds a paced loop may lag before it drops the backlog (at most 0.25 s).

    At most :data:`MAX_BURST_VEHICLE_S` of vehicle time: the simulation runs late rather
    than bursting (as a lockstep simulator under load does).
    """
    return min(0.25, MAX_BURST_VEHICLE_S / speedup)


def run_sitl(
    config: SitlConfig,
    stop_event: StopRequest | None = None,
    out: TextIO | None = sys.stdout,
    on_ready: Callable[[Sitl], None] | None = None,
) -> SitlStatus:
    """Build, run and close a :class:`Sitl`; blocks until stopped (see the module doc)."""
    with Sitl(config, out=out) as sitl:
        return sitl.run(stop_event, on_ready)


def start_sitl_thread(
    config: SitlConfig, ready_timeout_s: float = 60.0
) -> tuple[threading.Thread, threading.Event, Sitl]:
    """Run a SITL in a daemon thread; returns (thread, stop_event, sitl) once it is READY.

    Set ``stop_event`` and join the thread to stop it. Raises RuntimeError when the loop
    does not come up within ``ready_timeout_s`` (or dies while starting).
    """
    stop = threading.Event()
    ready = threading.Event()
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            sitl = Sitl(config, out=None)
            box["sitl"] = sitl
            with sitl:
                sitl.run(stop, on_ready=lambda _s: ready.set())
        except BaseException as exc:  # noqa: BLE001 - reported to the starter
            box["error"] = exc
            if "sitl" in box:
                box["sitl"].error = exc
            ready.set()

    th = threading.Thread(target=target, name="uav-companion-sitl", daemon=True)
    th.start()
    if not ready.wait(ready_timeout_s) or "error" in box:
        stop.set()
        raise RuntimeError(f"SITL did not start: {box.get('error', 'timeout')}")
    return th, stop, box["sitl"]
