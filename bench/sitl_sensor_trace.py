"""A fixed-seed trace of what the SITL's sensors produce, to compare two versions exactly.

Runs :class:`autopilot.sitl.Sitl` without links for ``--steps`` control periods (kinematic or
JSBSim vehicle, noisy sensors, a takeoff and a cruise toward the walls, and every sensor
failure of :mod:`autopilot.faults` in turn) and saves, per step, the snapshot's estimate,
GPS, ranges, nearest wall and collision flag, and the DISTANCE_SENSOR / GPS_RAW_INT /
GLOBAL_POSITION_INT fields the endpoint publishes::

    PYTHONPATH=/work/main python bench/sitl_sensor_trace.py --out before.npz
    PYTHONPATH=$PWD      python bench/sitl_sensor_trace.py --out after.npz --compare before.npz

``--compare`` exits 1 unless every array is identical (``rtol = 0``, NaN equal to NaN).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np
from trace_compare import save_and_compare

from autopilot import faults as fl
from autopilot.sitl import Sitl, SitlConfig

#: (first step, last step, unit, failure type): every sensor failure in turn.
FAULT_PLAN = (
    (300, 360, fl.GPS, fl.STUCK),
    (360, 420, fl.GPS, fl.WRONG),
    (420, 480, fl.GPS, fl.OFF),
    (480, 520, fl.MAG, fl.STUCK),
    (520, 560, fl.MAG, fl.OFF),
    (560, 600, fl.GYRO, fl.STUCK),
    (600, 640, fl.GYRO, fl.OFF),
    (640, 680, fl.DISTANCE_SENSOR, fl.STUCK),
    (680, 720, fl.DISTANCE_SENSOR, fl.WRONG),
    (720, 760, fl.DISTANCE_SENSOR, fl.OFF),
)


def trace(fdm: str, steps: int, seed: int, world: str) -> dict[str, np.ndarray]:
    """Run the SITL ``steps`` periods; per-step arrays by name."""
    cfg = SitlConfig(world=world, seed=seed, fdm=fdm, speedup=1.0, links=(), status_interval_s=0)
    rows: dict[str, list[Any]] = {}
    sent: list[Any] = []

    def put(name: str, value: Any) -> None:
        rows.setdefault(name, []).append(value)

    with Sitl(cfg, out=None) as sitl:
        sitl._send = lambda replies: sent.extend(m for _link, m in replies)  # type: ignore[method-assign]
        assert sitl.endpoint is not None
        period_s = cfg.control_period_s  # the wall clock stands still: streams on sim time
        sitl._wall = lambda: sitl._steps_since_open * period_s  # type: ignore[method-assign]
        sitl.vehicle.takeoff(12.0)
        for k in range(steps):
            if k == 150:
                sitl.vehicle.set_velocity_ned(4.0, 3.0, 0.0, 0.6)
            sitl.endpoint.faults.active = {u: t for a, b, u, t in FAULT_PLAN if a <= k < b}
            sent.clear()
            snap = sitl.step(0.0)
            truth: Any = snap.truth
            put("truth_ne", (truth.north_m, truth.east_m, truth.yaw_rad))
            put("est", (snap.est_north_m, snap.est_east_m, *snap.est_velocity_ned_m_s,
                        snap.est_yaw_rad, snap.estimator_converged))  # fmt: skip
            put("gps", (snap.gps_north_m, snap.gps_east_m, *snap.gps_velocity_ned_m_s,
                        snap.gps_fix, snap.gps_age_s))  # fmt: skip
            put("ranges", np.asarray(snap.ranges_m, dtype=float))
            put("near", (snap.nearest_obstacle_m, snap.collided, snap.range_finder_ok))
            dist = [(m.orientation, m.current_distance, m.min_distance, m.max_distance)
                    for m in sent if m.get_type() == "DISTANCE_SENSOR"]  # fmt: skip
            gps = [(m.lat, m.lon, m.fix_type, m.vel, m.cog, m.satellites_visible)
                   for m in sent if m.get_type() == "GPS_RAW_INT"]  # fmt: skip
            gpi = [(m.lat, m.lon, m.relative_alt, m.vx, m.vy, m.hdg)
                   for m in sent if m.get_type() == "GLOBAL_POSITION_INT"]  # fmt: skip
            put("msg_counts", (len(dist), len(gps), len(gpi), len(sent)))
            rows.setdefault("distance_sensor", []).extend((k, *d) for d in dist)
            rows.setdefault("gps_raw_int", []).extend((k, *g) for g in gps)
            rows.setdefault("global_position_int", []).extend((k, *g) for g in gpi)
    return {name: np.asarray(v, dtype=float) for name, v in rows.items()}


def main(argv: list[str] | None = None) -> int:
    """Write the trace; with ``--compare`` check it against an earlier one."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare", default=None)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--world", default="IV")
    ap.add_argument("--fdm", nargs="+", default=["kinematic", "jsbsim"])
    args = ap.parse_args(argv)
    arrays: dict[str, np.ndarray] = {}
    for fdm in args.fdm:
        for name, arr in trace(fdm, args.steps, args.seed, args.world).items():
            arrays[f"{fdm}/{name}"] = arr
    for name, arr in arrays.items():
        print(f"{name}: {arr.shape}")
    return save_and_compare(arrays, args.out, args.compare)


if __name__ == "__main__":
    sys.exit(main())
