"""Compile the numba kernels once, into numba's on-disk cache (``python -m app.warmup``).

Every kernel in ``fdm`` is ``cache=True``: the first call in a fresh clone compiles it
(the fused navigation step alone takes a minute or more on a 2-core machine), later
processes load it from ``__pycache__`` in milliseconds. ``scripts/setup.sh`` runs this
module so that neither the first ``fly`` / ``eval`` / ``train`` nor the test suite pays
the compile. Each job exercises the kernels of one path of the product on a tiny
workload; jobs run in parallel processes (one per core), each compiling into the shared
cache. Nothing is written besides the cache; a failure is reported and exits non-zero.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np


def _cities() -> None:
    """The procedural city generator (all four types) and the free-space sampler."""
    from fdm.cities import generate_city

    for kind in ("I", "II", "III", "IV"):
        generate_city(kind, np.random.default_rng(0))


def _env(n: int, fused: bool, **options: object) -> None:
    from fdm.env import CityNavVecEnv

    env = CityNavVecEnv(n, world="IV", max_steps=20, **options)  # type: ignore[arg-type]
    env.core.fused = fused and env.core.fused_ok()
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros((n, 1), np.float32))
    env.close()


def _env_fused() -> None:
    """The fused step on small batches (serial kernel), limiter on and off, noisy ranges."""
    _env(6, True)
    _env(6, True, **{"collision.enabled": False})
    _env(6, True, range_noise_sigma_m=0.5, gps_dropout_rate_per_s=0.05)


def _env_composed() -> None:
    """The composed numpy/numba step the fused one is checked against, and explore."""
    _env(6, False)
    _env(6, False, range_noise_sigma_m=0.5, gps_dropout_rate_per_s=0.05)
    _env(2, True, obs_goal="explore")


def _env_parallel() -> None:
    """The ``prange`` kernels of big batches."""
    _env(600, True)
    _env(600, False)


def _rays_3d() -> None:
    """The 3-D beams (serial and ``prange``) of the range finders tilted off the horizontal."""
    from fdm.cities import generate_city
    from fdm.geometry import PackedIndex3D, cast_rays_3d

    pack = PackedIndex3D.build([generate_city("II", np.random.default_rng(0))])
    for n in (1, 600):
        z = np.zeros(n)
        cast_rays_3d(pack, 0, z, z, z + 40.0, z, np.zeros(1), np.zeros(1), 100.0)


def _simulator_and_companion() -> None:
    """The simulator's start (its sensors, the collision guard) and a flight's decision."""
    from autopilot.sitl import Sitl, SitlConfig
    from fdm.collision import limit_velocity
    from fdm.config import CollisionConfig
    from fdm.mapping import ExploreGuide

    for world in ("IV", "II"):
        Sitl(SitlConfig(world=world, fdm="kinematic", links=())).open().close()
    beams = np.deg2rad(np.arange(-90.0, 90.1, 22.5))
    ExploreGuide([(400.0, 250.0)], bounds_m=(-650.0, -650.0, 650.0, 650.0)).prime(beams, 100.0)
    # the companion's own limiter call (mission.companion.Companion._limited)
    limit_velocity(np.full((1, beams.size), 50.0), beams, 0.0, np.array([[5.0, 0.0]]),
                   CollisionConfig(enabled=True).params(100.0, 1.0))  # fmt: skip


JOBS: dict[str, Callable[[], None]] = {
    "fused step": _env_fused,
    "composed step": _env_composed,
    "city generator": _cities,
    "batched step": _env_parallel,
    "3-D beams": _rays_3d,
    "simulator and companion": _simulator_and_companion,
}


def _run(name: str) -> tuple[str, float]:
    t0 = time.perf_counter()
    JOBS[name]()
    return name, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """Run every job; print one line per finished job."""
    p = argparse.ArgumentParser(prog="python -m app.warmup", description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="parallel processes (1: in this process)")  # fmt: skip
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    print(f"compiling the numba kernels into the cache ({len(JOBS)} jobs, "
          f"{args.jobs} at a time; a few minutes on a fresh clone, seconds when cached)",
          flush=True)  # fmt: skip
    failed = 0

    def report(name: str, result: tuple[str, float] | BaseException) -> None:
        nonlocal failed
        if isinstance(result, BaseException):
            failed += 1
            print(f"  {name}: FAILED ({type(result).__name__}: {result})", flush=True)
        else:
            print(f"  {name}: {result[1]:.0f} s", flush=True)

    if args.jobs <= 1:  # in this process, one after the other
        for name in JOBS:
            try:
                report(name, _run(name))
            except Exception as exc:  # noqa: BLE001 - report, keep compiling the rest
                report(name, exc)
    else:  # fresh interpreters: forking a process whose numba threads run is unsafe
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            futures = {pool.submit(_run, name): name for name in JOBS}
            for fut in as_completed(futures):
                err = fut.exception()
                report(futures[fut], err if err is not None else fut.result())
    print(f"kernels compiled in {time.perf_counter() - t0:.0f} s", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
