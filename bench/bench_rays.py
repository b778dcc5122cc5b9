"""Throughput of the exact ray casting and proximity queries, and of the fleet estimator.

Usage: python bench/bench_rays.py [--repeats 20] [--threads 1 2] [--world IV|dense]

World: ``fdm.cities.generate_city("IV", rng)`` (a random dense city of ~1500 rotated
rectangles over 1.3 km x 1.3 km when ``fdm.cities`` is missing), walls at 90 m. Agents
sit at random free points with random headings; 9 beams, 100 m. Prints medians (and
the fastest repeat of cast_rays: on a shared machine the median mostly measures the load).
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from fdm.geometry import (
    ObstacleIndex,
    PackedIndex,
    PackedIndex3D,
    cast_rays,
    cast_rays_3d,
    crosses_wall,
    inside_obstacle,
    nearest_wall,
)
from fdm.sensors import RANGE_FINDER_ELEVATIONS_RAD, RANGE_FINDER_OFFSETS_RAD, SensorSuite
from fdm.vehicle import FleetState
from fdm.world import Building, World


def dense_world(rng: np.random.Generator, count: int = 1500, size_m: float = 1300.0) -> World:
    blds = []
    for _ in range(count):
        c = rng.uniform(0, size_m, 2)
        a, b = rng.uniform(8, 30, 2)
        th = rng.uniform(0, np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b]]) / 2 @ rot.T + c
        blds.append(Building((corners,), float(rng.uniform(30, 200))))
    return World(tuple(blds), (0.0, 0.0, size_m, size_m), kind="dense")


def make_world(seed: int) -> World:
    try:
        from fdm.cities import generate_city
    except ImportError:
        return dense_world(np.random.default_rng(seed))
    return generate_city("IV", np.random.default_rng(seed))


#: The fastest of the last ``median_time`` call's repeats (a shared machine is noisy).
best_time = [0.0]


def median_time(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    best_time[0] = float(np.min(times))
    return float(np.median(times))


def bench_2d(pack: PackedIndex, free: np.ndarray, rng: np.random.Generator, repeats: int) -> None:
    """cast_rays, nearest_wall and crosses_wall for 1, 256 and 4096 agents."""
    offs = RANGE_FINDER_OFFSETS_RAD
    for n in (1, 256, 4096):
        p = free[rng.integers(len(free), size=n)]
        yaw = rng.uniform(-np.pi, np.pi, n)
        widx = np.zeros(n, dtype=np.int64)
        t = median_time(
            lambda p=p, yaw=yaw, widx=widx: cast_rays(
                pack, widx, p[:, 0], p[:, 1], yaw, offs, 100.0
            ),
            repeats,
        )
        t_min = best_time[0]
        rays = n * len(offs)
        t_near = median_time(
            lambda p=p, widx=widx: nearest_wall(pack, widx, p[:, 0], p[:, 1], 100.0),
            repeats,
        )
        q = p + 5.0 * np.column_stack([np.cos(yaw), np.sin(yaw)])
        t_cross = median_time(
            lambda p=p, q=q, widx=widx: crosses_wall(
                pack, widx, p[:, 0], p[:, 1], q[:, 0], q[:, 1]
            ),
            repeats,
        )
        print(
            f"N={n:5d}: cast_rays 9x100 m {t * 1e3:8.3f} ms (min {t_min * 1e3:.3f}) = "
            f"{rays / t / 1e6:6.2f} M rays/s;"
            f" nearest_wall(100 m) {t_near * 1e3:7.3f} ms; crosses_wall(5 m) "
            f"{t_cross * 1e3:7.3f} ms"
        )


def bench_3d(
    pack3: PackedIndex3D, free: np.ndarray, rng: np.random.Generator, alt: float, repeats: int
) -> None:
    """cast_rays_3d (9 azimuths x 4 elevations) for 4096 agents."""
    n = 4096
    p = free[rng.integers(len(free), size=n)]
    yaw = rng.uniform(-np.pi, np.pi, n)
    alt_n = np.full(n, alt)
    offs, el = RANGE_FINDER_OFFSETS_RAD, RANGE_FINDER_ELEVATIONS_RAD
    t3 = median_time(
        lambda p=p, yaw=yaw, alt_n=alt_n: cast_rays_3d(
            pack3, 0, p[:, 0], p[:, 1], alt_n, yaw, offs, el, 100.0
        ),
        max(3, repeats // 4),
    )
    print(f"N= 4096: cast_rays_3d 9x4 beams {t3 * 1e3:8.3f} ms = {n * 36 / t3 / 1e6:6.2f} M rays/s")


def bench_build(alt: float, threads_list: list[int], repeats: int) -> None:
    """PackedIndex.build and .concat of 64 worlds: walls at ``alt``, all walls, dense."""
    worlds = [make_world(s) for s in range(64)]
    for label, items in (
        ("at 90 m", [(w.obstacle_segments(alt), w.bounds_m) for w in worlds]),
        ("all walls", [(w.obstacle_segments(0.0), w.bounds_m) for w in worlds]),
        (
            "dense 1500-rect",
            [
                (
                    dense_world(np.random.default_rng(s)).obstacle_segments(0.0),
                    (0.0, 0.0, 1300.0, 1300.0),
                )
                for s in range(64)
            ],
        ),  # fmt: skip
    ):
        mean_seg = np.mean([i[0].shape[0] for i in items])
        for threads in threads_list:
            numba.set_num_threads(threads)
            t_build = median_time(
                lambda items=items: PackedIndex.build(items), max(3, repeats // 4)
            )
            print(
                f"PackedIndex.build of 64 worlds, {label} (~{mean_seg:.0f} walls each), "
                f"{threads} thread(s): {t_build * 1e3:.1f} ms"
            )
        singles = [ObstacleIndex.build(*it) for it in items]
        t_cat = median_time(lambda singles=singles: PackedIndex.concat(singles), 5)
        print(f"PackedIndex.concat of the same 64 prebuilt indexes: {t_cat * 1e3:.1f} ms")


def bench_estimator(repeats: int) -> None:
    """The fleet estimator's predict + updates, and a whole SensorSuite step, 4096 agents."""
    n = 4096
    suite = SensorSuite(n)
    truth = FleetState.zeros(n)
    srng = np.random.default_rng(0)
    suite.reset(np.ones(n, bool), truth, srng)
    f = suite.filter
    z = np.zeros(n)
    valid = np.ones(n, bool)

    def fleet_step() -> None:
        f.predict(1.0, z)
        f.update_gps(valid, z, z, z, z)
        f.update_compass(z)

    t_f = median_time(fleet_step, repeats)
    clock = [0.0]

    def suite_step() -> None:
        clock[0] += 1.0
        suite.step(truth, 1.0, clock[0], srng)

    t_s = median_time(suite_step, repeats)
    print(
        f"N= 4096: FleetEstimator predict+update {t_f * 1e3:.3f} ms; "
        f"SensorSuite.step (sampling + filter) {t_s * 1e3:.3f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument(
        "--world", choices=["IV", "dense"], default="IV", help="city type IV or 1500 rectangles"
    )
    max_threads = numba.get_num_threads()
    ap.add_argument("--threads", type=int, nargs="+", default=sorted({1, max_threads}))
    args = ap.parse_args()
    alt = 90.0
    world = make_world(0) if args.world == "IV" else dense_world(np.random.default_rng(0))
    seg = world.obstacle_segments(alt)
    pack = ObstacleIndex.build(seg, world.bounds_m)
    print(
        f"world {world.kind}: {len(world.buildings)} buildings, {seg.shape[0]} walls at {alt} m, "
        f"grid {pack.nx[0]}x{pack.ny[0]} cells of {pack.cell_m[0]} m, "
        f"{pack.cell_items.shape[0]} cell entries"
    )
    rng = np.random.default_rng(1)
    n0, e0, n1, e1 = world.bounds_m
    pts = np.column_stack([rng.uniform(n0, n1, 20000), rng.uniform(e0, e1, 20000)])
    free = pts[~inside_obstacle(pack, 0, pts[:, 0], pts[:, 1])]
    pack3 = PackedIndex3D.build([world])
    for threads in args.threads:
        numba.set_num_threads(threads)
        print(f"-- numba threads: {threads}")
        bench_2d(pack, free, rng, args.repeats)
        bench_3d(pack3, free, rng, alt, args.repeats)
    bench_build(alt, args.threads, args.repeats)
    numba.set_num_threads(max_threads)
    bench_estimator(args.repeats)


if __name__ == "__main__":
    main()
