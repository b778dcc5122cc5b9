"""Cost of the collision-prevention limiter (``fdm.collision.limit_velocity``) per agent-step.

Usage: python bench/bench_collision.py [--repeats 50] [--threads 1 2] [--env 256]

Inputs: 9 beams with random readings in [0, 40] m (so most agents are limited and many
take the guidance search, the expensive branch), 2 % of them NaN, random headings and
setpoints of 5 m/s, CP_DIST 4 m, CP_DELAY 0.4 s, CP_GUIDE_ANG 30 deg, with and without
the current velocity. Prints the median and the fastest repeat in us per agent-step for
N = 1, 256, 4096 (the machine is shared: the fastest repeat is the cleaner figure).

``--env N`` (several allowed) also times ``CityNavVecEnv.step`` (world IV, default preset,
random actions) with N lanes: the fused step with the limiter off and on (the limiter runs
inside ``fdm.navstep``), and the composed step off and on, in us per agent-step; "cost" is
fused-on minus fused-off. Episode resets (mission draws) dominate the env step and the
limiter changes how often they happen (fewer crashes), so ``--env`` also times the bare
``NavCore.step`` (no resets: agents keep flying after their episode ends) with the
limiter off and on on the same missions: that difference is the limiter's own price per
agent-step in the batched step.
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
    ap.add_argument("--env", type=int, nargs="*", default=[], help="also time the env step")
    ap.add_argument("--env-only", action="store_true", help="skip the bare limiter")
    args = ap.parse_args()
    for n in args.env:
        bench_core(n)
        bench_env(n)
    if args.env_only:
        return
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


def bench_core(n: int, steps: int = 150) -> None:
    """Time ``NavCore.step`` (fused) with the limiter off and on, no resets in between."""
    from fdm.config import make_config
    from fdm.env import NavCore

    cores = []
    for on in (False, True):
        core = NavCore(make_config(world="IV", collision={"enabled": on}), n)
        assert core.fused_ok()
        core.seed(0)
        core.reset_agents(np.ones(n, dtype=bool))
        cores.append(core)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps + 5, n))
    times = np.zeros((2, steps))
    for k in range(steps + 5):
        for c, core in enumerate(cores):
            t0 = time.perf_counter()
            core.step(acts[k])
            if k >= 5:
                times[c, k - 5] = (time.perf_counter() - t0) / n * 1e6
    active = cores[1].limiter_steps.sum() / cores[1].steps.sum()
    med, best = np.median(times, axis=1), times.min(axis=1)
    print(
        f"core N={n:5d} fused step, limiter off: median {med[0]:6.2f}, best {best[0]:6.2f}; "
        f"on: median {med[1]:6.2f}, best {best[1]:6.2f}; cost median {med[1] - med[0]:+.2f}, "
        f"best {best[1] - best[0]:+.2f} us/agent-step (limiter active {active:.0%})"
    )


def bench_env(n: int, steps: int = 200) -> None:
    """Time the env step with the limiter off and on, fused and composed.

    The four envs step in turn (one step each, round after round), so that the shared
    machine's load falls on all of them alike.
    """
    from fdm.env import CityNavVecEnv

    cases = (("fused, off", True, False), ("fused, on", True, True),
             ("composed, off", False, False), ("composed, on", False, True))  # fmt: skip
    envs = []
    for _, fused, on in cases:
        env = CityNavVecEnv(n, world="IV", collision={"enabled": on})
        env.core.fused = fused
        assert env.core.fused_ok() or not fused
        env.reset(seed=0)
        envs.append(env)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps + 5, n, 1)).astype(np.float32)
    times = np.zeros((len(cases), steps))
    for k in range(steps + 5):
        for c, env in enumerate(envs):
            t0 = time.perf_counter()
            env.step(acts[k])
            if k >= 5:
                times[c, k - 5] = (time.perf_counter() - t0) / n * 1e6
    active = envs[1].core.limiter_steps.sum() / max(envs[1].core.steps.sum(), 1)
    for (label, _, _), t, env in zip(cases, times, envs, strict=True):
        env.close()
        print(f"env N={n} {label:14s}: median {np.median(t):7.2f} us/agent-step, "
              f"best {t.min():7.2f}")  # fmt: skip
    med = np.median(times, axis=1)
    print(f"env N={n} limiter cost in the fused step: median {med[1] - med[0]:+.2f}, best "
          f"{times[1].min() - times[0].min():+.2f} us/agent-step (limiter active on "
          f"{active:.0%} of the current episodes' steps)")  # fmt: skip


if __name__ == "__main__":
    main()
