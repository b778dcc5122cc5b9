"""Flight-phase deadlines are in vehicle time: a simulator slower than its speed-up waits.

Under load the child simulator ran at about 2x instead of 20x, and take-off timed out on a
wall deadline scaled by the nominal speed-up (bench/bench_kills.py, 2026-12-17).
"""

from __future__ import annotations

import asyncio

import pytest

from mission.driver import DriverOptions, FlightAbort, TelemetryCache, wait_until


class _Session:
    def __init__(self) -> None:
        self.opt = DriverOptions("udpin://0.0.0.0:1", progress=lambda _t: None)
        self.cache = TelemetryCache()
        self.cache.vehicle_time_s = 0.0
        self.cache.relative_alt_m = 0.0

    def link_up(self, now_s: float | None = None) -> bool:
        return True


async def _climb(c: TelemetryCache, vehicle_s_per_tick: float, m_per_tick: float) -> None:
    while True:
        await asyncio.sleep(0.01)
        c.vehicle_time_s += vehicle_s_per_tick
        c.relative_alt_m += m_per_tick


def _wait(wall_s: float, vehicle_timeout_s: float | None, m_per_tick: float = 0.1) -> None:
    """Climb 10 m at ``m_per_tick`` per 10 ms tick, each tick 0.1 s of vehicle time."""
    s = _Session()

    async def main() -> None:
        task = asyncio.create_task(_climb(s.cache, 0.1, m_per_tick))
        try:
            await wait_until(s, lambda c: c.relative_alt_m >= 10.0, wall_s, "climb",  # type: ignore[arg-type]
                             vehicle_timeout_s=vehicle_timeout_s)  # fmt: skip
        finally:
            task.cancel()

    asyncio.run(main())


def test_a_slow_simulator_gets_the_vehicle_time_it_needs():
    # the climb takes 10 s of vehicle time and >= 1 s of wall time: a wall deadline of
    # 0.3 s (10 s at a nominal speed-up of 50) fails, a 20 s vehicle deadline does not
    with pytest.raises(FlightAbort, match="timed out after 0.3 s waiting to climb"):
        _wait(wall_s=0.3, vehicle_timeout_s=None)
    _wait(wall_s=30.0, vehicle_timeout_s=20.0)


def test_a_stuck_climb_times_out_on_the_vehicle_clock():
    with pytest.raises(FlightAbort, match="after 1 s of vehicle time waiting to climb"):
        _wait(wall_s=30.0, vehicle_timeout_s=1.0, m_per_tick=0.0)
