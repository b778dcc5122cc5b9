"""Running the product beside a test: the command line as a child, the SITL on a thread."""

from __future__ import annotations

import asyncio
import math
import subprocess
import time
from collections.abc import Awaitable, Callable
from typing import Any


def read_until(
    proc: subprocess.Popen,
    match: Callable[[str], object],
    timeout_s: float,
    seen: list[str] | None = None,
) -> str | None:
    """Read ``proc``'s stdout line by line until ``match(line)``; return that line.

    Every line read is appended to ``seen``. None when ``timeout_s`` passes or the output
    ends first (readline blocks: the deadline is checked between lines).
    """
    assert proc.stdout is not None
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            return None
        if seen is not None:
            seen.append(line)
        if match(line):
            return line
    return None


def run_with_sitl(cfg: Any, session: Callable[[Any], Awaitable[None]], timeout_s: float) -> None:
    """Run the SITL of ``cfg`` on a thread while ``session(sitl)`` runs (deadline
    ``timeout_s``); stop it after, whatever happened."""
    from autopilot.sitl import start_sitl_thread

    th, stop, sitl = start_sitl_thread(cfg)
    try:
        asyncio.run(asyncio.wait_for(session(sitl), timeout_s))
    finally:
        stop.set()
        th.join(10.0)


def waypoint(seq: int, lat_deg: float, lon_deg: float, alt_m: float, acceptance_m: float) -> Any:
    """A MAVSDK raw mission item: NAV_WAYPOINT (16) in the global relative-altitude frame
    (6), the first one current, autocontinue, yaw free."""
    from mavsdk.asyncio.plugins.mission_raw import MissionItem

    return MissionItem(
        seq, 6, 16, int(seq == 0), 1, 0.0, acceptance_m, 0.0, math.nan,
        int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), alt_m, 0,
    )  # fmt: skip
