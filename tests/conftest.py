"""Suite-wide settings: which tests share a worker when the suite runs in parallel.

``scripts/test.sh`` runs the suite with pytest-xdist (``-n 2 --dist loadgroup``). The
tests of the modules below fly real processes or real sockets on the wall clock (the
simulator, the companion, MAVSDK, MAVProxy, loopback links with deadlines): they are put
in one group, so they run one at a time on one worker and never race each other for
ports or for the CPU their deadlines assume; every other test runs on the other worker.
Without xdist the marker is inert.
"""

from __future__ import annotations

from pathlib import Path

import pytest

#: Test modules whose tests run on the wall clock against live processes or links.
LIVE_LINK_MODULES = frozenset(
    {
        "test_autopilot_cli",
        "test_autopilot_collision",
        "test_autopilot_protocol",
        "test_autopilot_sitl",
        "test_companion_link",
        "test_companion_messages",
        "test_failsafe",
        "test_flood",
        "test_fly_deadlines",
        "test_fly_e2e",
        "test_fly_reliability",
        "test_fuzz_endpoint",
        "test_mavproxy_gcs",
        "test_mavsdk_gcs",
        "test_mavsdk_sitl",
        "test_one_commander",
        "test_outputs",
        "test_position_mode",
    }
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if Path(str(item.fspath)).stem in LIVE_LINK_MODULES:
            item.add_marker(pytest.mark.xdist_group("live-links"))
