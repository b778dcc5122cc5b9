"""Messages that say what happened (issue 15 item 9): one regression test per message.

- a dying child simulator is reported as such, not as a link loss;
- times a person reads are wall seconds, vehicle time is labelled as such;
- progress never reads ``to go nan m``;
- ``--connect`` with no vehicle names the user's address, not the internal relay port;
- progress lines during take-off and landing.
"""

from __future__ import annotations

import asyncio
import math
import sys

import pytest

from mission.companion import Decision, span_text
from mission.driver import DriverOptions, Flight, FlightAbort, TelemetryCache, progress_line
from tests.test_companion_core import core, tel


def test_span_text_gives_wall_seconds_and_labels_vehicle_time():
    assert span_text(21.4, 1.0) == "21.4 s"
    assert span_text(21.4, 5.0) == "4.3 s (21.4 s of vehicle time)"


def test_link_loss_message_is_in_wall_seconds_with_vehicle_time_labelled():
    c = core()
    c.start(0.0)
    d = c.step(tel(t=30.0, position_age_s=30.0, ranges_age_s=30.0, speedup=20.0))
    assert d.verdict == "fault" and d.message.startswith("link lost"), d.message
    assert "no telemetry for 1.5 s (30.0 s of vehicle time)" in d.message


def test_stale_hold_knows_its_distance_and_progress_never_says_nan():
    c = core()
    c.start(0.0)
    d = c.step(tel(t=5.0, n=10.0, position_age_s=3.0, ranges_age_s=3.0, speedup=20.0))
    assert d.verdict == "hold" and d.distance_to_goal_m == pytest.approx(90.0)
    assert "(3.0 s of vehicle time)" in d.message
    line = progress_line(12.0, Decision("hold", 0), 2, "OFFBOARD")  # nothing known
    assert "nan" not in line.lower() and "to go    n/a m" in line
    assert line.startswith("[vehicle   12.0 s]")


class _Session:
    """What :func:`mission.driver.wait_until` and :class:`Flight` read of a session."""

    def __init__(self, opt: DriverOptions) -> None:
        self.opt = opt
        self.cache = TelemetryCache()
        self.cache.flight_mode = "OFFBOARD"
        self.url = "udpin://127.0.0.1:1"

    def link_up(self, now_s: float | None = None) -> bool:
        return True


class _Core:
    def __init__(self) -> None:
        from tests.test_companion_core import mission

        self.mission = mission()


def _flight(opt: DriverOptions) -> tuple[Flight, _Session]:
    from mission.geo import resolve_route

    s = _Session(opt)
    c = _Core()
    route = resolve_route(c.mission, 47.0, 8.0)
    return Flight(s, lambda _r: c, route, opt), s  # type: ignore[arg-type,return-value]


def test_a_dead_simulator_is_reported_as_such_not_as_link_loss():
    state = {"dead": False}
    opt = DriverOptions("udpin://0.0.0.0:14540", progress=lambda _t: None)
    opt.vehicle_status = lambda: "the simulator was killed by SIGKILL" if state["dead"] else None
    flight, _s = _flight(opt)

    async def fly_forever() -> None:
        flight._phase = "navigating"
        await asyncio.sleep(0.3)
        state["dead"] = True  # the simulator dies in flight; the link would drop seconds later
        await asyncio.sleep(30.0)
        raise FlightAbort("link lost while navigating")

    flight._fly = fly_forever  # type: ignore[method-assign]

    async def main() -> tuple[float, object]:
        t0 = asyncio.get_running_loop().time()
        res = await flight.run()
        return asyncio.get_running_loop().time() - t0, res

    took_s, res = asyncio.run(main())
    assert took_s < 2.0  # at once, not after the link-loss timeouts
    assert res.outcome == "aborted"  # type: ignore[attr-defined]
    msg = res.message  # type: ignore[attr-defined]
    assert "simulator was killed by SIGKILL" in msg and "navigating" in msg
    assert "link lost" not in msg and "failsafe" not in msg


def test_child_sim_exit_reason(tmp_path):
    from app.child_sim import ChildSim

    code = "import os, signal; print('READY', flush=True); os.kill(os.getpid(), signal.SIGKILL)"
    sim = ChildSim([sys.executable, "-c", code], tmp_path / "sim.log")
    sim.start(timeout_s=20.0)
    assert sim.proc is not None
    sim.proc.wait(10)
    reason = sim.exit_reason()
    assert reason is not None and reason.startswith("the simulator was killed by SIGKILL")
    sim.stop()
    assert sim.exit_reason() is None  # stopped by us: not a death to report


def test_no_vehicle_names_the_users_address_not_the_relay_port(tmp_path):
    from mission.driver import VehicleSession
    from mission.link import UdpRelay, free_udp_port

    port = free_udp_port()
    user_url = f"udpin://0.0.0.0:{port}"
    relay = UdpRelay("udpin", "0.0.0.0", port).start()
    opt = DriverOptions(user_url, connect_timeout_s=1.0, progress=lambda _t: None)
    opt.vehicle_label = user_url

    async def connect() -> str:
        try:
            async with VehicleSession(relay.mavsdk_url, opt):
                return "connected?"
        except FlightAbort as exc:
            return str(exc)

    try:
        msg = asyncio.run(connect())
    finally:
        relay.close()
    assert msg.startswith(f"no autopilot heartbeat on {user_url} within 1 s"), msg
    assert f"0.0.0.0:{port}?" in msg  # says where a vehicle must send
    assert str(relay.mavsdk_port) not in msg


def test_take_off_and_landing_print_progress():
    lines: list[str] = []
    opt = DriverOptions("udpin://0.0.0.0:1", speedup=1.0, progress=lines.append)
    opt.progress_interval_s = 0.05
    flight, s = _flight(opt)
    c = s.cache
    c.relative_alt_m, c.global_ok, c.home_ok, c.in_air, c.armed = 0.0, True, True, True, True

    tasks: list[asyncio.Task[None]] = []

    async def ok() -> None:
        return None

    async def climb() -> None:
        while c.relative_alt_m < 20.0:
            await asyncio.sleep(0.02)
            c.relative_alt_m += 1.0

    async def descend() -> None:
        c.flight_mode = "LAND"
        while c.relative_alt_m > 0.5:
            await asyncio.sleep(0.02)
            c.relative_alt_m -= 1.0
        c.in_air = False
        c.armed = False

    class Action:
        def set_takeoff_altitude(self, _alt: float) -> object:
            return ok()

        def arm(self) -> object:
            return ok()

        def takeoff(self) -> object:
            tasks.append(asyncio.get_running_loop().create_task(climb()))
            return ok()

        def land(self) -> object:
            tasks.append(asyncio.get_running_loop().create_task(descend()))
            return ok()

    class Param:
        def set_param_int(self, _name: str, _v: int) -> object:
            return ok()

        def set_param_float(self, _name: str, _v: float) -> object:
            return ok()

    s.action, s.param = Action(), Param()  # type: ignore[attr-defined]

    async def main() -> None:
        await flight._takeoff(20.0)
        await tasks[0]  # the climb ends at 20 m before the landing starts
        await flight._finish(Decision("fault", 0, outcome="aborted", safe_action="land",
                                      message="test"))  # fmt: skip

    asyncio.run(main())
    takeoff = [ln for ln in lines if ln.startswith("taking off: ")]
    landing = [ln for ln in lines if ln.startswith("landing (LAND): ")]
    assert len(takeoff) >= 3 and takeoff[-1].endswith(" of 20 m"), lines
    assert len(landing) >= 3 and "above home" in landing[0], lines
    alts = [float(ln.split(": ")[1].split(" m")[0]) for ln in takeoff]
    assert alts == sorted(alts) and not math.isclose(alts[0], alts[-1])


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX niceness")
def test_the_child_simulator_yields_the_cpu_to_the_companion(tmp_path):
    import os

    from app.child_sim import SIM_NICENESS, ChildSim

    code = "import os, time; print('READY', os.nice(0), flush=True); time.sleep(30)"
    sim = ChildSim([sys.executable, "-c", code], tmp_path / "sim.log")
    sim.start(timeout_s=20.0)
    try:
        assert sim.proc is not None
        want = min(os.nice(0) + SIM_NICENESS, 19)
        assert os.getpriority(os.PRIO_PROCESS, sim.proc.pid) == want
    finally:
        sim.stop()
