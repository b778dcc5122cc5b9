"""End-to-end reliability checks of ``fly`` against one long-running ``sim`` (issue 15).

Real processes on free loopback ports, as in ``tests/test_fly_e2e.py`` (whose helpers these
use).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import yaml

from tests.test_fly_e2e import ROOT, SHORT, SPEEDUP, _home_of, _sim_available, _start_sim, _stop

pytestmark = [
    pytest.mark.skipif(not _sim_available(), reason="uav-companion sim is not available"),
]

#: Straight through the city from a free departure: the vehicle hits a building.
INTO_A_WALL = {
    **SHORT,
    "departure": {"north_m": -404.9, "east_m": 149.4},
    "destinations": [{"north_m": 936.0, "east_m": 159.8}],
    "policy": "direct",
    "collision": {"enabled": False},  # no brake, or it stops short of the wall
}


@pytest.mark.slow
def test_a_second_fly_after_a_crash_says_the_vehicle_crashed(tmp_path):
    from mission.link import free_udp_port

    port, gcs = free_udp_port(), free_udp_port()
    sim = _start_sim(tmp_path, port, gcs, _home_of(INTO_A_WALL))
    try:
        mpath = tmp_path / "m.yaml"
        mpath.write_text(yaml.safe_dump(INTO_A_WALL))
        base = [sys.executable, "-m", "app.cli", "fly", "--mission", str(mpath),
                "--connect", f"udpin://0.0.0.0:{port}", "--speedup", SPEEDUP]  # fmt: skip
        first = subprocess.run(base + ["--out", str(tmp_path / "first")], capture_output=True,
                               text=True, timeout=90, cwd=ROOT)  # fmt: skip
        s1 = json.loads((tmp_path / "first" / "summary.json").read_text())
        # the crash is reported as one (summary, exit code, the printed outcome)
        assert s1["outcome"] == "crash", first.stdout[-2000:]
        assert first.returncode == 1 and "crash" in s1["message"].lower()
        assert "CRASH" in first.stdout
        second = subprocess.run(base + ["--out", str(tmp_path / "second")], capture_output=True,
                                text=True, timeout=90, cwd=ROOT)  # fmt: skip
        s2 = json.loads((tmp_path / "second" / "summary.json").read_text())
        assert second.returncode != 0
        assert "has crashed" in s2["message"], s2["message"]
        assert "departure" not in s2["message"]
    finally:
        _stop(sim)
