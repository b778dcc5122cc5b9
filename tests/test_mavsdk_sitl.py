"""A real MAVSDK 4.1 client against the SITL endpoint on loopback (kinematic vehicle)."""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from autopilot.sitl import SitlConfig
from mission.link import free_udp_port
from tests.harness import run_with_sitl, waypoint

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

SPEEDUP = 10.0


@pytest.fixture(scope="module", autouse=True)
def quiet_mavsdk():
    mavsdk.log_subscribe(lambda *_a: True)
    yield


async def first(gen, pred=lambda _x: True, timeout_s: float = 10.0):
    async def inner():
        async for x in gen:
            if pred(x):
                return x
        return None

    try:
        return await asyncio.wait_for(inner(), timeout_s)
    finally:
        await gen.aclose()


async def wait_until(coro_fn, timeout_s: float, period_s: float = 0.05):
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while loop.time() < end:
        v = await coro_fn()
        if v:
            return v
        await asyncio.sleep(period_s)
    raise AssertionError("condition not reached before the deadline")


@pytest.mark.parametrize("fdm", ["kinematic", pytest.param("jsbsim", marks=pytest.mark.slow)])
def test_mavsdk_offboard_flight_end_to_end(fdm):
    port = free_udp_port()
    cfg = SitlConfig(
        fdm=fdm,
        speedup=SPEEDUP,
        links=(f"udpout:127.0.0.1:{port}",),
        seed=3,
        sensor_noise=True,
    )
    run_with_sitl(cfg, lambda sitl: _flight(port, sitl), 90.0)


async def _flight(port: int, sitl) -> None:
    from mavsdk.asyncio import ComponentType, Configuration
    from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as m:
        await m.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await m.first_autopilot(10.0)
        assert system is not None
        tel = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        direct = MavlinkDirectAsync(system)

        health = await first(
            tel.subscribe_health(),
            lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
            20.0,
        )
        assert health is not None, "health never became ok"

        await action.set_return_to_launch_altitude(15.0)
        await action.set_takeoff_altitude(12.0)
        assert abs(await action.get_takeoff_altitude() - 12.0) < 1e-3
        await action.arm()
        assert await first(tel.subscribe_armed(), lambda a: a, 5.0)
        await action.takeoff()
        pos = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 11.0, 30.0)
        assert pos is not None

        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
        await offboard.start()
        assert await offboard.is_active()
        assert await first(tel.subscribe_in_air(), lambda a: a, 5.0)
        mode = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.OFFBOARD, 5.0)
        assert mode == FlightMode.OFFBOARD
        await offboard.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 90.0))
        hdg = await first(tel.subscribe_heading(), lambda h: abs(h.heading_deg - 90.0) < 5.0, 20.0)
        assert hdg is not None, "heading did not follow the yaw setpoint"
        vel = await first(tel.subscribe_velocity_ned(), lambda v: v.east_m_s > 1.5, 20.0)
        assert vel is not None

        gen = direct.subscribe_message("DISTANCE_SENSOR")
        seen: dict[int, dict] = {}

        async def collect():
            async for msg in gen:
                d = json.loads(msg.fields_json)
                seen[int(d["id"])] = d
                if len(seen) == 9:
                    return

        try:
            await asyncio.wait_for(collect(), 10.0)
        finally:
            await gen.aclose()
        assert sorted(seen) == list(range(9))
        assert all(d["orientation"] == 100 for d in seen.values())
        for i, d in seen.items():  # the quaternion encodes each beam's yaw offset
            q = d["quaternion"]
            yaw = math.degrees(2 * math.atan2(q[3], q[0]))
            assert abs(yaw - (-90.0 + 22.5 * i)) < 0.1

        await offboard.stop()
        await action.return_to_launch()
        mode = await first(
            tel.subscribe_flight_mode(), lambda f: f == FlightMode.RETURN_TO_LAUNCH, 5.0
        )
        assert mode == FlightMode.RETURN_TO_LAUNCH
        landed = await first(tel.subscribe_armed(), lambda a: not a, 80.0)
        assert landed is not None, "did not land and disarm after RTL"
        home = sitl.endpoint
        t = sitl.vehicle.state
        assert math.hypot(t.north_m - home.home_north_m, t.east_m - home.home_east_m) < 3.0
        assert not home.crashed


def test_mavsdk_mission_flight_near_home():
    port = free_udp_port()
    cfg = SitlConfig(fdm="kinematic", speedup=SPEEDUP, links=(f"udpout:127.0.0.1:{port}",), seed=5)
    run_with_sitl(cfg, lambda sitl: _mission(port, sitl), 60.0)


async def _mission(port: int, sitl) -> None:
    from mavsdk.asyncio import ComponentType, Configuration

    config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(config) as m:
        await m.add_any_connection(f"udpin://0.0.0.0:{port}")
        system = await m.first_autopilot(10.0)
        assert system is not None
        tel, action, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
        assert await first(tel.subscribe_health(), lambda h: h.is_armable, 20.0)
        ep = sitl.endpoint
        # a small square next to home: home has 10 m of clearance, the square stays
        # within 9 m of it even with the GPS error of the home estimate
        pts = [(4.0, 0.0), (4.0, 4.0), (0.0, 4.0)]
        home_n, home_e = ep.home_north_m, ep.home_east_m  # arming re-sets home (estimate)
        items = []
        for k, (dn, de) in enumerate(pts):
            lat, lon, _ = ep.config.origin.to_geodetic(home_n + dn, home_e + de, 0)
            items.append(waypoint(k, lat, lon, 5.0, 1.0))
        await mission.upload_mission(items)
        await action.arm()
        await mission.start_mission()
        mode = await first(tel.subscribe_flight_mode(), lambda f: f == FlightMode.MISSION, 5.0)
        assert mode == FlightMode.MISSION
        prog = await first(
            mission.subscribe_mission_progress(), lambda p: p.current == p.total == 3, 40.0
        )
        assert prog is not None
        assert await wait_until(mission.is_mission_finished, 5.0)
        s = sitl.vehicle.state
        assert math.hypot(s.north_m - home_n, s.east_m - home_e - 4.0) < 1.5
        assert not ep.crashed
