"""Throughput of the navigation environment (issue 2 §7): agent-steps/s, rays included.

    python bench/bench_env.py [--agents 256,4096] [--seconds 5] [--world IV] [--threads 2]

Measures the native batched env (``CityNavVecEnv``) at each batch size and the single
gymnasium env (through ``gymnasium.make``, with its wrappers) twice: generating a city
for every episode (its default) and drawing cities from a pool as the batched env does
(``pool_cities=True``); on random actions, with auto-resets (new missions, and new
cities entering the pool) included in the timing.
Prints one line per configuration. Targets on the 2-core dev machine: >= 500 k
agent-steps/s at 4096 agents, >= 20 k steps/s for one env.
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium
import numba
import numpy as np

import fdm  # noqa: F401
from fdm.env import CityNavVecEnv


def bench_vec(n: int, world: str, seconds: float, fdm_name: str) -> tuple[float, int]:
    env = CityNavVecEnv(n, world=world, fdm=fdm_name)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (64, n, 1)).astype(np.float32)
    for i in range(5):  # warm-up (numba compile, pool fill)
        env.step(acts[i])
    steps, ended = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, term, trunc, _ = env.step(acts[steps % 64])
        ended += int((term | trunc).sum())
        steps += 1
    dt = time.perf_counter() - t0
    env.close()
    return steps * n / dt, ended


def bench_single(world: str, seconds: float, fdm_name: str, pool: bool) -> dict[str, float]:
    """Steps/s of one env with its resets, and where the time goes (step vs reset)."""
    env = gymnasium.make(
        "fdm:uav_companion/CityNav-v0", world=world, fdm=fdm_name, pool_cities=pool
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (64, 1)).astype(np.float32)
    for i in range(5):
        env.step(acts[i])
    steps, episodes = 0, 0
    step_s = reset_s = 0.0
    clock = time.perf_counter
    t0 = clock()
    while clock() - t0 < seconds:
        t = clock()
        _, _, term, trunc, _ = env.step(acts[steps % 64])
        t1 = clock()
        step_s += t1 - t
        steps += 1
        if term or trunc:
            env.reset()
            reset_s += clock() - t1
            episodes += 1
    dt = clock() - t0
    env.close()
    return {
        "rate": steps / dt,
        "episodes": episodes,
        "step_us": 1e6 * step_s / steps,
        "reset_ms": 1e3 * reset_s / max(episodes, 1),
        "steps_per_episode": steps / max(episodes, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="256,4096")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--world", default="IV")
    ap.add_argument("--fdm", default="kinematic")
    ap.add_argument("--threads", type=int, default=0, help="numba threads (0 = all cores)")
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    cores = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    print(
        f"machine: {platform.machine()} cores={cores} numba_threads={numba.get_num_threads()}"
        f" world={args.world} fdm={args.fdm}"
    )
    for n in (int(x) for x in args.agents.split(",") if x):
        rate, ended = bench_vec(n, args.world, args.seconds, args.fdm)
        rate_k = rate / 1e3
        print(f"vector env  agents={n:5d}  {rate_k:8.1f} k agent-steps/s  ({ended} episodes ended)")
    for pool, what in ((False, "a new city each"), (True, "cities from a pool")):
        r = bench_single(args.world, args.seconds, args.fdm, pool)
        print(
            f"single env  (gymnasium.make{', pool_cities' if pool else ''})"
            f"  {r['rate'] / 1e3:8.1f} k steps/s  ({r['episodes']} episodes of "
            f"{r['steps_per_episode']:.0f} steps; step {r['step_us']:.0f} us = "
            f"{1e3 / r['step_us']:.1f} k steps/s without resets; reset "
            f"{r['reset_ms']:.2f} ms, {what})"
        )


if __name__ == "__main__":
    main()
