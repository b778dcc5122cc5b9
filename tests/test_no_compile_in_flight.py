"""Once ``Companion.prime`` has run on the ground, no decision in the air compiles a kernel.

A numba kernel compiles (or loads from the on-disk cache) at its first call with new
argument types: seconds cold, milliseconds warm, either way a decision that misses its
setpoint. The check runs in a fresh interpreter (another test may already have called a
kernel in this one) and flies the delivery mission's companion kinematically on the world's
exact beams; its map's store grows on the way (where ``_rehash`` once compiled in flight).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, sys
import numpy as np
from numba.core.registry import CPUDispatcher

from fdm.config import make_config
from fdm.geometry import PackedIndex, cast_rays
from fdm.mapping import ExploreGuide, MapParams
from mission.companion import Companion, Telemetry
from mission.driver import default_limits
from mission.fly import load_world_for
from mission.geo import resolve_route
from mission.policies import load_runner
from mission.schema import load_mission

m = load_mission("missions/delivery.yaml")
world = load_world_for(m.world)
route = resolve_route(m, world.origin_lat_deg, world.origin_lon_deg)
runner, contract = load_runner(m.policy, m)
guide = ExploreGuide(list(route.goals_m), params=MapParams(),
                     bounds_m=tuple(float(v) for v in world.bounds_m))
core = Companion(m, route, runner, contract, bounds_m=world.bounds_m, guide=guide,
                 limits=default_limits(10.0))
pack = PackedIndex.build([(world.obstacle_segments(m.cruise.altitude_m), world.bounds_m)])
cfg = make_config("default")
n, e = route.departure_m


def beams(n, e, yaw):
    return cast_rays(pack, 0, np.array([n]), np.array([e]), np.array([yaw]),
                     cfg.range_finder_offsets_rad, cfg.range_max_m)[0]


beams(n, e, 0.0)  # the test's own ray caster compiles here, not in the flight
core.prime()


def kernels():
    return {name: len(obj.signatures) for mod in list(sys.modules.values())
            if getattr(mod, "__name__", "").startswith(("fdm.", "mission.", "policy."))
            for name, obj in vars(mod).items() if isinstance(obj, CPUDispatcher)}


before = kernels()
sizes = [guide.map._keys.size]
core.start(0.0)
yaw, t, d = 0.0, 0.0, None
for _ in range(600):
    tel = Telemetry(time_s=t, north_m=n, east_m=e, altitude_m=m.cruise.altitude_m,
                    yaw_rad=yaw, ranges_m=beams(n, e, yaw))
    d = core.step(tel)
    if d.verdict not in ("fly", "leg"):
        break
    n, e = n + d.velocity_north_m_s, e + d.velocity_east_m_s
    yaw, t = d.yaw_cmd_rad, t + 1.0
    if guide.map._keys.size != sizes[-1]:
        sizes.append(guide.map._keys.size)
after = kernels()
new = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
print(json.dumps({"new": new, "sizes": sizes, "verdict": d.verdict, "replans": guide.replans,
                  "unsticks": guide.unsticks, "decisions": core.decisions}))
"""


def test_no_kernel_compiles_after_prime(tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["decisions"] > 100 and r["replans"] > 5  # a real flight, with replanning
    assert len(r["sizes"]) >= 2  # the map's store grew in flight
    assert r["new"] == {}, f"kernels compiled in flight: {r['new']}"
