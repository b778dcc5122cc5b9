"""Explore with a prior map: none, exact, and wrong (buildings missing and phantom ones).

    python bench/bench_prior.py [--world IV|I,II,III,IV] [--missions 100] [--seed 0] [--error 0.1]
        [--priors none,exact,wrong]

Flies the held-out missions of ``world`` with the shipped actor (kinematic env,
``guidance: explore``) three times: from an empty onboard map; from a prior made of the
city's own buildings (``OnboardMap.add_prior``); and from a wrong prior, where a share
``--error`` of the buildings taller than the flight altitude is left out and as many
phantom ones (copies of random tall buildings moved to random places) are added. The range
finders correct the prior in flight. Prints success / crash / stray per mode.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from mission.schema import DEFAULT_POLICIES


def wrong_world(world: Any, altitude_m: float, share: float, rng: np.random.Generator) -> Any:
    """``world`` with ``share`` of its tall buildings removed and as many phantoms added."""
    from fdm.world import Building, World

    tall = [b for b in world.buildings if b.height_m > altitude_m]
    low = [b for b in world.buildings if b.height_m <= altitude_m]
    k = int(round(share * len(tall)))
    keep = [b for i, b in enumerate(tall) if i not in set(rng.choice(len(tall), k, replace=False))]
    n0, e0, n1, e1 = world.bounds_m
    phantoms = []
    for i in rng.choice(len(tall), k, replace=True):
        b = tall[int(i)]
        centre = b.rings[0].mean(axis=0)
        to = np.array([rng.uniform(n0, n1), rng.uniform(e0, e1)])
        phantoms.append(Building(tuple(r - centre + to for r in b.rings), b.height_m))
    return World(
        buildings=tuple(low + keep + phantoms),
        bounds_m=world.bounds_m,
        origin_lat_deg=world.origin_lat_deg,
        origin_lon_deg=world.origin_lon_deg,
    )


def run(runner: Any, world: str, missions: int, seed: int, prior: Any) -> dict[str, int]:
    """Outcome counts of the missions flown with ``prior(world) -> OnboardMap | None``."""
    from fdm.config import make_config
    from fdm.gym_env import CityNavVecEnv
    from fdm.world_pool import make_missions
    from policy.evaluation import eval_seed, run_missions

    cfg = make_config("default", world=world, obs_goal="explore")
    specs = make_missions(world, missions, eval_seed(seed), cfg)
    n = min(50, missions)
    env = CityNavVecEnv(n, config=cfg, missions=specs)
    env.core.map_prior = prior
    batch = runner.batch(n)
    try:
        records = run_missions(env, batch, missions, eval_seed(seed))
    finally:
        env.close()
    out = {"success": 0, "crash": 0, "stray": 0}
    for r in records:
        out[r.outcome] += 1
    return out


def main() -> None:
    from fdm.mapping import OnboardMap
    from policy.checkpoint import load_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=DEFAULT_POLICIES["explore"])
    ap.add_argument("--world", default="IV", help="comma-separated worlds, e.g. I,II,III,IV")
    ap.add_argument("--priors", default="none,exact,wrong", help="which of none, exact, wrong")
    ap.add_argument("--missions", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--error", type=float, default=0.1)
    ap.add_argument("--altitude", type=float, default=90.0)
    args = ap.parse_args()
    runner = load_policy(args.policy)
    alt = args.altitude

    def exact(w: Any) -> OnboardMap:
        m = OnboardMap()
        m.add_prior(w, alt)
        return m

    def wrong(w: Any) -> OnboardMap:
        m = OnboardMap()
        rng = np.random.default_rng([args.seed, int(w.seed or 0)])
        m.add_prior(wrong_world(w, alt, args.error, rng), alt)
        return m

    modes = {"none": None, "exact": exact, "wrong": wrong}
    chosen = [m.strip() for m in args.priors.split(",") if m.strip()]
    if not chosen or any(m not in modes for m in chosen):
        raise SystemExit(f"bench_prior: --priors takes none, exact, wrong; got {args.priors!r}")
    worlds = [w.strip() for w in args.world.split(",") if w.strip()]
    print(f"| prior ({args.missions} missions per world) | world | success | crash | stray |")
    print("|---|---|---|---|---|")
    for name in chosen:
        label = f"wrong ({args.error:.0%})" if name == "wrong" else name
        total = {"success": 0, "crash": 0, "stray": 0}
        for world in worlds:
            c = run(runner, world, args.missions, args.seed, modes[name])
            for k in total:
                total[k] += c[k]
            _row(label, world, c)
        if len(worlds) > 1:
            _row(label, "all", total)


def _row(label: str, world: str, c: dict[str, int]) -> None:
    tot = sum(c.values())
    print(
        f"| {label} | {world} | {100 * c['success'] / tot:.2f} % | "
        f"{100 * c['crash'] / tot:.2f} % | {100 * c['stray'] / tot:.2f} % |",
        flush=True,
    )


if __name__ == "__main__":
    main()
