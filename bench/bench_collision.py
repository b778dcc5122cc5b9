"""Cost of the collision-prevention limiter (``fdm.collision.limit_velocity``) per agent-step.

Usage: python bench/bench_collision.py [--repeats 50] [--threads 1 2] [--env 256]

Inputs: 9 beams with random readings in [0, 40] m (so most agents are limited and many
take the guidance search, the expensive branch), 2 % of them NaN, random headings and
setpoints of 5 m/s, CP_DIST 4 m, CP_DELAY 0.4 s, CP_GUIDE_ANG 30 deg, with and without
the current velocity. Prints the median and the fastest repeat in us per agent-step for
N = 1, 256, 4096 (the machine is shared: the fastest repeat is the cleaner figure).

``--env N`` also times ``CityNavVecEnv.step`` (world IV, default preset, random actions)
with N lanes: the fused step (limiter off), the composed step (off), and the composed step
with ``collision.enabled`` (the limiter needs the composed path), in us per agent-step.
"""

from __future__ import annotations

import argparse
import math
import time

import numba
import numpy as np

from fdm.collision import CollisionParams, limit_velocity
from fdm.sensors import RANGE_FINDER_OFFSETS_RAD


def main() -> None:
    """Run the benchmark and print one line per (threads, N)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--env", type=int, default=0, help="also time the env step with N lanes")
    args = ap.parse_args()
    if args.env:
        bench_env(args.env)
    params = CollisionParams(distance_m=4.0, delay_s=0.4, guide_angle_rad=math.radians(30))
    rng = np.random.default_rng(0)
    for threads in args.threads:
        numba.set_num_threads(threads)
        for n in (1, 256, 4096):
            ranges = rng.uniform(0.0, 40.0, (n, RANGE_FINDER_OFFSETS_RAD.size))
            ranges[rng.random(ranges.shape) < 0.02] = np.nan
            yaw = rng.uniform(-math.pi, math.pi, n)
            ang = yaw + rng.normal(0.0, 0.5, n)
            sp = 5.0 * np.column_stack([np.cos(ang), np.sin(ang)])
            for label, cur in (("setpoint", None), ("current", sp)):
                inner = max(1, 20000 // n)
                times = []
                limit_velocity(ranges, RANGE_FINDER_OFFSETS_RAD, yaw, sp, params, cur)  # compile
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    for _ in range(inner):
                        res = limit_velocity(ranges, RANGE_FINDER_OFFSETS_RAD, yaw, sp, params, cur)
                    times.append((time.perf_counter() - t0) / inner / n * 1e6)
                print(
                    f"threads={threads} N={n:5d} delay from {label:8s}: "
                    f"median {np.median(times):7.3f} us/agent-step, best {min(times):7.3f}"
                    f"  (limited {res.active.mean():.0%})"
                )


def bench_env(n: int, steps: int = 60) -> None:
    """Time the env step with the limiter off (fused, composed) and on (composed)."""
    from fdm.env import CityNavVecEnv

    for label, fused, on in (("fused, off", True, False), ("composed, off", False, False),
                             ("composed, on", False, True)):  # fmt: skip
        env = CityNavVecEnv(n, world="IV", collision={"enabled": on})
        env.core.fused = fused
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        acts = rng.uniform(-1, 1, (steps + 5, n, 1)).astype(np.float32)
        for k in range(5):
            env.step(acts[k])
        times = []
        for k in range(5, steps + 5):
            t0 = time.perf_counter()
            env.step(acts[k])
            times.append((time.perf_counter() - t0) / n * 1e6)
        env.close()
        print(f"env N={n} {label:14s}: median {np.median(times):7.2f} us/agent-step, "
              f"best {min(times):7.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
