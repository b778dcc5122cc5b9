"""Cost of the onboard map per decision, in real flights (``guidance: explore``).

    python bench/bench_mapping.py [--world IV] [--missions 20] [--scale 1,2,4] [--seed 0]

Flies held-out missions of ``world`` (at each ``--scale``, Fig. 9's larger worlds) with the
shipped actor in the kinematic env, one vehicle at a time, and times every decision's map
update + planning (``ExploreGuide.observe`` + ``aim``). Prints, per scale: success, the
mean / p99 / max cost per decision, the replans per mission, and the map's memory at the
end of each flight (mean and max), with the area flown over.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from mission.schema import DEFAULT_POLICIES


def fly(
    runner: Any,
    world: str,
    missions: int,
    seed: int,
    scale: float,
    process_time: bool = False,
    params: Any = None,
) -> dict[str, Any]:
    """Fly ``missions`` held-out missions; per-decision costs and map sizes."""
    from fdm.config import make_config
    from fdm.gym_env import CityNavEnv
    from fdm.mapping import ExploreGuide
    from fdm.world_pool import make_missions
    from policy.evaluation import eval_seed

    cfg = make_config("default", world=world, obs_goal="explore", world_scale=scale)
    specs = make_missions(world, missions, eval_seed(seed), cfg)
    costs: list[float] = []
    mem: list[float] = []
    replans: list[int] = []
    outcomes: list[str] = []
    clock = time.process_time if process_time else time.perf_counter
    observe, aim = ExploreGuide.observe, ExploreGuide.aim

    def timed_observe(self: ExploreGuide, *a: Any) -> int:
        t0 = clock()
        out = observe(self, *a)
        self._t_obs = clock() - t0  # type: ignore[attr-defined]
        return out

    def timed_aim(self: ExploreGuide, *a: Any) -> tuple[float, float]:
        t0 = clock()
        out = aim(self, *a)
        costs.append(getattr(self, "_t_obs", 0.0) + clock() - t0)
        return out

    # the kernels compiled and loaded before timing, as a flight primes its guide on the ground
    ExploreGuide([(200.0, 0.0)], bounds_m=(-650.0, -650.0, 650.0, 650.0)).prime(
        cfg.range_finder_offsets_rad, cfg.range_max_m
    )
    ExploreGuide.observe, ExploreGuide.aim = timed_observe, timed_aim  # type: ignore[method-assign,assignment]
    try:
        for spec in specs:
            env = CityNavEnv(config=cfg, missions=[spec])
            env.core.map_params = params
            obs, _ = env.reset(seed=seed)
            runner.reset()
            info: dict[str, Any] = {}
            while True:
                obs, _, term, trunc, info = env.step(np.array([runner.act(obs)], np.float32))
                if term or trunc:
                    break
            guide = env.core.explorers[0]
            mem.append(guide.map.memory_bytes / 2**20)
            replans.append(guide.replans)
            outcomes.append(str(info["outcome"]))
            env.close()
    finally:
        ExploreGuide.observe, ExploreGuide.aim = observe, aim  # type: ignore[method-assign]
    c = np.array(costs) * 1e3
    return {
        "success": outcomes.count("success") / len(outcomes),
        "mean_ms": float(c.mean()),
        "p99_ms": float(np.percentile(c, 99)),
        "max_ms": float(c.max()),
        "replans": float(np.mean(replans)),
        "mem_mean_mib": float(np.mean(mem)),
        "mem_max_mib": float(np.max(mem)),
        "area_km2": float(cfg.world_scale),
    }


def main() -> None:
    from policy.checkpoint import load_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=DEFAULT_POLICIES["explore"])
    ap.add_argument("--world", default="IV")
    ap.add_argument("--missions", type=int, default=20)
    ap.add_argument("--scale", default="1")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], help="MapParams field=value")
    ap.add_argument(
        "--cpu-time", action="store_true", help="time with the process's CPU clock (busy VM)"
    )
    args = ap.parse_args()
    import yaml

    from fdm.mapping import MapParams

    kw = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    params = MapParams(**kw)
    runner = load_policy(args.policy)
    print("| scale | success | mean ms | p99 ms | max ms | replans/mission | map MiB mean | max |")
    print("|---|---|---|---|---|---|---|---|")
    for scale in [float(s) for s in args.scale.split(",") if s.strip()]:
        r = fly(runner, args.world, args.missions, args.seed, scale, args.cpu_time, params)
        print(
            f"| {scale:g} | {100 * r['success']:.0f} % | {r['mean_ms']:.3f} | {r['p99_ms']:.2f} | "
            f"{r['max_ms']:.1f} | {r['replans']:.1f} | {r['mem_mean_mib']:.2f} | "
            f"{r['mem_max_mib']:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
