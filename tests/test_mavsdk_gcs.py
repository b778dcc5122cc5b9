"""A ground station (MAVSDK in GROUND_STATION mode) and a companion on two links at once."""

from __future__ import annotations

import asyncio

import pytest

from autopilot.params import PARAM_SPECS
from autopilot.sitl import SitlConfig
from mission.link import free_udp_port
from tests.harness import run_with_sitl, waypoint

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def quiet_mavsdk():
    mavsdk.log_subscribe(lambda *_a: True)
    yield


def test_gcs_params_and_mission_with_companion_mission_changed():
    gcs_port, comp_port = free_udp_port(), free_udp_port()
    cfg = SitlConfig(
        fdm="kinematic", speedup=5.0, seed=11,
        links=(f"udpout:127.0.0.1:{gcs_port}", f"udpout:127.0.0.1:{comp_port}"),
    )  # fmt: skip
    run_with_sitl(cfg, lambda sitl: _session(gcs_port, comp_port, sitl), 60.0)


async def _session(gcs_port: int, comp_port: int, sitl) -> None:
    gcs_cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    comp_cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
    async with Mavsdk(gcs_cfg) as gcs, Mavsdk(comp_cfg) as comp:
        await gcs.add_any_connection(f"udpin://0.0.0.0:{gcs_port}")
        await comp.add_any_connection(f"udpin://0.0.0.0:{comp_port}")
        gsys = await gcs.first_autopilot(10.0)
        csys = await comp.first_autopilot(10.0)
        assert gsys is not None and csys is not None

        params = await ParamAsync(gsys).get_all_params()
        names = {p.name for p in params.int_params} | {p.name for p in params.float_params}
        assert names == {s.name for s in PARAM_SPECS}
        floats = {p.name: p.value for p in params.float_params}
        assert floats["MIS_TAKEOFF_ALT"] == pytest.approx(2.5)
        ints = {p.name: p.value for p in params.int_params}
        assert ints["GF_ACTION"] == 2

        changed = asyncio.Event()
        cmission = MissionRawAsync(csys)

        async def watch():
            async for flag in cmission.subscribe_mission_changed():
                if flag:
                    changed.set()
                    return

        watcher = asyncio.create_task(watch())
        await asyncio.sleep(0.3)  # let the subscription register

        ep = sitl.endpoint
        origin = ep.config.origin
        items = []
        for k in range(4):
            lat, lon, _ = origin.to_geodetic(ep.home_north_m + 25.0 * k, ep.home_east_m, 0.0)
            items.append(waypoint(k, lat, lon, 20.0 + k, 2.0))
        gmission = MissionRawAsync(gsys)
        await gmission.upload_mission(items)
        await asyncio.wait_for(changed.wait(), 10.0)
        watcher.cancel()

        down = await gmission.download_mission()
        assert len(down) == 4
        for a, b in zip(items, down, strict=True):
            assert (a.seq, a.frame, a.command, a.x, a.y) == (b.seq, b.frame, b.command, b.x, b.y)
            assert a.z == pytest.approx(b.z)
            assert a.param2 == pytest.approx(b.param2)
        assert len(ep.mission.items) == 4
