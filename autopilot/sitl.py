"""The software-in-the-loop simulation: vehicle + world + sensors + estimator + links.

:class:`WorldSensors` turns the vehicle's ground truth into a
:class:`~autopilot.snapshot.VehicleSnapshot`: nine horizontal range finders against the
walls taller than the vehicle, the distance to the nearest wall, collision with a building,
noisy GPS / compass / gyro and the filterpy Kalman estimate (``fdm.estimator``). Everything
random comes from one ``numpy.random.Generator`` seeded by the config.

Injected failures (:mod:`autopilot.faults`, MAV_CMD_INJECT_FAILURE) act here on the
sensors: GPS, range finders, compass and gyro off / stuck / wrong as PX4 SITL has them.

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
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, TextIO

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


class WorldSensors:
    """Range finders, collision and navigation sensors of one vehicle in a world."""

    def __init__(
        self,
        world: Any,
        rng: np.random.Generator,
        noise: bool = True,
    ) -> None:
        from fdm import sensors
        from fdm.estimator import EstimatorParams, NavEstimator

        self.world = world
        self.rng = rng
        self.noise = noise
        self.offsets_rad = np.asarray(sensors.RANGE_FINDER_OFFSETS_RAD, dtype=float)
        self.range_max_m = float(sensors.RANGE_MAX_M)
        self._heights = sorted(float(b.height_m) for b in world.buildings)
        self._bands: dict[int, Any] = {}
        if noise:
            self.gps = sensors.GpsModel(1)
            self.compass = sensors.CompassModel()
            self.gyro = sensors.GyroModel(1)
        else:
            self.gps = sensors.GpsModel(1, sensors.GpsParams(sigma_m=0.0, velocity_sigma_m_s=0.0))
            self.compass = sensors.CompassModel(sensors.CompassParams(sigma_rad=0.0))
            self.gyro = sensors.GyroModel(1, sensors.GyroParams(0.0, 0.0))
        self.estimator = NavEstimator(EstimatorParams())
        self._gps_last: tuple[float, float, float, float] | None = None
        self._gps_fused_s: float | None = None
        self._gyro_last = 0.0
        self._mag_last: float | None = None
        self._ranges_last: np.ndarray | None = None
        self._compass_next_s = 0.0
        self._prev: tuple[float, float, float] | None = None

    def _index(self, altitude_m: float) -> Any:
        """Grid index of the walls a vehicle at ``altitude_m`` can hit (cached per band)."""
        from fdm.geometry import PackedIndex

        band = bisect_right(self._heights, altitude_m)  # buildings taller: heights[band:]
        idx = self._bands.get(band)
        if idx is None:
            seg = self.world.obstacle_segments(altitude_m)
            idx = PackedIndex.build([(seg, self.world.bounds_m)]) if len(seg) else False
            self._bands[band] = idx
        return idx

    def reset(self, truth: Any) -> None:
        """Start the sensors and an unconverged estimate at the vehicle's pose."""
        self.gps.reset()
        self.gyro.reset(np.ones(1, dtype=bool), self.rng)
        self.estimator.reset(truth.north_m, truth.east_m, truth.yaw_rad, position_sigma_m=10.0)
        self._gps_last = None
        self._gps_fused_s = None
        self._compass_next_s = 0.0
        self._prev = (truth.north_m, truth.east_m, truth.altitude_m)

    def collided(self, truth: Any) -> bool:
        """True when the move since the last call met a wall of a building taller than us."""
        from fdm.geometry import crosses_wall, inside_obstacle

        prev = self._prev
        self._prev = (truth.north_m, truth.east_m, truth.altitude_m)
        if prev is None or truth.landed and truth.altitude_m <= 0.0 and prev[2] <= 0.0:
            return False
        idx = self._index(min(truth.altitude_m, prev[2]))
        if idx is False:
            return False
        n = np.array([truth.north_m])
        e = np.array([truth.east_m])
        hit = crosses_wall(idx, 0, np.array([prev[0]]), np.array([prev[1]]), n, e)[0]
        return bool(hit or inside_obstacle(idx, 0, n, e)[0])

    def ranges(self, truth: Any) -> tuple[np.ndarray, float]:
        """(9,) ranges (range_max_m when nothing is hit) and the nearest-wall distance."""
        from fdm.geometry import cast_rays, nearest_wall

        idx = self._index(truth.altitude_m)
        if idx is False:
            return np.full(len(self.offsets_rad), self.range_max_m), math.inf
        n, e = np.array([truth.north_m]), np.array([truth.east_m])
        r = cast_rays(idx, 0, n, e, np.array([truth.yaw_rad]), self.offsets_rad, self.range_max_m)
        near = float(nearest_wall(idx, 0, n, e, self.range_max_m)[0])
        return r[0], (near if near < self.range_max_m else math.inf)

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
        t = truth.time_s if now_s is None else now_s
        fail = faults.failure if faults is not None else (lambda _unit: fl.OK)
        est = self.estimator
        gyro = float(self.gyro.measure(np.array([truth.yaw_rate_rad_s]), self.rng)[0])
        gyro = {fl.OFF: 0.0, fl.STUCK: self._gyro_last}.get(fail(fl.GYRO), gyro)
        self._gyro_last = gyro
        est.predict(dt_s, gyro)
        gps_state = fail(fl.GPS)
        fix = self.gps.measure(
            np.array([truth.north_m]), np.array([truth.east_m]),
            np.array([truth.velocity_north_m_s]), np.array([truth.velocity_east_m_s]),
            t, self.rng,
        )  # fmt: skip
        if bool(fix.valid[0]) and gps_state != fl.OFF:
            g = (float(fix.north_m[0]), float(fix.east_m[0]),
                 float(fix.velocity_north_m_s[0]), float(fix.velocity_east_m_s[0]))  # fmt: skip
            if gps_state == fl.STUCK and self._gps_last is not None:
                g = self._gps_last
            elif gps_state == fl.WRONG:
                g = self._wrong_fix(g)
            self._gps_last = g
            self._gps_fused_s = t
            est.update_gps(*g)
        if t >= self._compass_next_s:
            self._compass_next_s = t + 0.1
            mag = float(self.compass.measure(np.array([truth.yaw_rad]), self.rng)[0])
            mag_state = fail(fl.MAG)
            if mag_state == fl.STUCK and self._mag_last is not None:
                mag = self._mag_last
            if mag_state != fl.OFF:
                self._mag_last = mag
                est.update_compass(mag)
        collided = self.collided(truth)
        ranges, near = self.ranges(truth)
        range_state = fail(fl.DISTANCE_SENSOR)
        if range_state == fl.STUCK and self._ranges_last is not None:
            ranges = self._ranges_last
        elif range_state == fl.WRONG:
            ranges = np.full(len(self.offsets_rad), fl.RANGE_WRONG_M)
        elif range_state == fl.OFF:
            ranges = np.full(len(self.offsets_rad), np.nan)
        self._ranges_last = ranges
        g = self._gps_last or (truth.north_m, truth.east_m, 0.0, 0.0)
        fused = self._gps_fused_s
        return VehicleSnapshot(
            truth=truth,
            est_north_m=est.north_m,
            est_east_m=est.east_m,
            est_altitude_m=truth.altitude_m,
            est_velocity_ned_m_s=(
                est.velocity_north_m_s,
                est.velocity_east_m_s,
                truth.velocity_down_m_s,
            ),  # fmt: skip
            est_yaw_rad=est.yaw_rad,
            estimator_converged=est.converged,
            gps_north_m=g[0],
            gps_east_m=g[1],
            gps_altitude_m=truth.altitude_m,
            gps_velocity_ned_m_s=(g[2], g[3], truth.velocity_down_m_s),
            gps_fix=self._gps_last is not None and gps_state != fl.OFF,
            ranges_m=ranges,
            beam_offsets_rad=self.offsets_rad,
            range_max_m=self.range_max_m,
            nearest_obstacle_m=near,
            collided=collided,
            gps_age_s=math.inf if fused is None else max(t - fused, 0.0),
            range_finder_ok=range_state != fl.OFF,
        )

    def _wrong_fix(self, g: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """PX4's "wrong" GPS: +1 deg latitude and longitude, velocity offsets."""
        from fdm.frames import geodetic_to_local, local_to_geodetic

        lat0, lon0 = self.world.origin_lat_deg, self.world.origin_lon_deg
        lat, lon = local_to_geodetic(g[0], g[1], lat0, lon0)
        off = fl.GPS_WRONG_OFFSET_DEG
        n, e = geodetic_to_local(lat + off, lon + off, lat0, lon0)
        dvn, dve = fl.GPS_WRONG_VELOCITY_NE_M_S
        return float(n), float(e), g[2] + dvn, g[3] + dve


class CollisionGuard:
    """PX4 collision prevention between the endpoint and the vehicle (``CP_*`` parameters).

    The endpoint commands this object as it would the vehicle (every other attribute is
    the vehicle's). While ``CP_DIST`` >= 0 and the endpoint is in Offboard, its velocity
    setpoints pass through :func:`fdm.collision.limit_velocity` with the vehicle's own range
    finders, its estimated heading and velocity, ``CP_DELAY`` (plus one control period),
    ``CP_GUIDE_ANG`` and ``CP_GO_NO_DATA``, braking at the vehicle's horizontal
    acceleration limit; :meth:`update` re-limits the standing setpoint every control
    period as the readings change. (PX4 applies it in Position mode only; this endpoint
    has no Position mode, and limits the companion's offboard setpoints instead.) A
    reading above the sensor's range is "nothing within range", as PX4 clamps it; NaN is
    no data. Other commands (hold, land, position setpoints, ...) pass through unchanged.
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
        """Command a velocity-NED setpoint, collision-limited while CP_DIST >= 0 in Offboard."""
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
    """A ``Multirotor`` by backend name."""
    if fdm_name == "kinematic":
        from fdm.multirotor import KinematicMultirotor

        return KinematicMultirotor(dt_s=0.02)
    from fdm.jsbsim_backend import JSBSimMultirotor

    return JSBSimMultirotor(dt_s=0.004)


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
            lambda: self.endpoint is not None and self.endpoint.mode is FlightMode.OFFBOARD,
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
        stop_event: threading.Event | None = None,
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
    stop_event: threading.Event | None = None,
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
