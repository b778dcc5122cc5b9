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
from numba.core.registry import CPUDispatcher

from bench.bench_companion import offline_flight


def kernels():
    return {name: len(obj.signatures) for mod in list(sys.modules.values())
            if getattr(mod, "__name__", "").startswith(("fdm.", "mission.", "policy."))
            for name, obj in vars(mod).items() if isinstance(obj, CPUDispatcher)}


before = {}
core, last, times = offline_flight("missions/delivery.yaml",
                                   before_flight=lambda: before.update(kernels()))
after = kernels()
new = {k: after[k] - before.get(k, 0) for k in after if after[k] != before.get(k, 0)}
print(json.dumps({"new": new, "store": int(core.guide.map._keys.size), "verdict": last.verdict,
                  "replans": core.guide.replans, "decisions": len(times)}))
"""


def test_no_kernel_compiles_after_prime(tmp_path):
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["decisions"] > 100 and r["replans"] > 5  # a real flight, with replanning
    assert r["store"] > 64  # the map's store grew in flight (it starts at 64 slots)
    assert r["new"] == {}, f"kernels compiled in flight: {r['new']}"
