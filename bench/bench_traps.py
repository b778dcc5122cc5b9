"""Fly the trap worlds (fdm.traps) in the kinematic env with each guidance mode.

    python bench/bench_traps.py [--policy NAME] [--guidance direct,explore[,map]]
                                [--collision off,on] [--write missions/worlds/traps] [--seeds 3]

Prints one row per trap, mode and collision prevention (off / on in the loop): outcome of
each sensor-noise seed, steps, distance flown, and the onboard map's size and replans
(explore). Each mode flies the shipped actor made for it (``mission.schema.DEFAULT_POLICIES``)
unless ``--policy`` names one for all. ``--write DIR`` also writes each trap
world as GeoJSON and a mission YAML flying it (``uav-companion fly --mission DIR/NAME.yaml``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from fdm.traps import Trap, all_traps
from mission.schema import DEFAULT_POLICIES
from policy.cli_eval import GUIDANCE_GOALS


def fly_trap(
    runner: Any,
    trap: Trap,
    obs_goal: str,
    seed: int = 0,
    max_steps: int = 800,
    collision: bool = False,
) -> dict[str, Any]:
    """One flight of ``trap`` by ``runner`` (a PolicyRunner); outcome, steps, metres, map.

    ``collision``: collision prevention in the loop (off, as the traps were measured; the
    default preset turns it on).
    """
    from fdm.gym_env import CityNavEnv
    from fdm.world_pool import MissionSpec

    m = MissionSpec(
        0, "geojson", 0, trap.departure_ne_m, trap.destination_ne_m, trap.initial_yaw_rad
    )
    env = CityNavEnv(
        world=trap.world,
        missions=[m],
        obs_goal=obs_goal,
        max_steps=max_steps,
        collision={"enabled": collision},
    )
    obs, _ = env.reset(seed=seed)
    runner.reset()
    info: dict[str, Any] = {}
    for _ in range(max_steps + 1):
        obs, _, term, trunc, info = env.step(np.array([runner.act(obs)], dtype=np.float32))
        if term or trunc:
            break
    guide = env.core.explorers[0]
    out = {
        "outcome": str(info["outcome"]),
        "steps": int(info["steps"]),
        "flown_m": float(info["distance_flown_m"]),
        "path": np.array(env.trajectory),
    }
    if guide is not None:
        out["map_kib"] = guide.map.memory_bytes / 1024
        out["replans"] = guide.replans
        out["guide"] = guide
    env.close()
    return out


def write_missions(out_dir: Path, traps: dict[str, Trap], altitude_m: float = 90.0) -> None:
    """GeoJSON world + mission YAML per trap (guidance: explore)."""
    import pymap3d

    from fdm.geojson import save_geojson

    out_dir.mkdir(parents=True, exist_ok=True)
    for name, trap in traps.items():
        w = trap.world
        save_geojson(w, out_dir / f"{name}.geojson")
        pts = []
        for n, e in (trap.departure_ne_m, trap.destination_ne_m):
            lat, lon, _ = pymap3d.ned2geodetic(n, e, 0.0, w.origin_lat_deg, w.origin_lon_deg, 0.0)
            pts.append((round(float(lat), 7), round(float(lon), 7)))
        (out_dir / f"{name}.yaml").write_text(
            f"# {name}: a trap of fdm.traps (written by bench/bench_traps.py --write)\n"
            f"name: {name}\n"
            f"world: {{geojson: {name}.geojson}}\n"
            f"departure: {{lat_deg: {pts[0][0]}, lon_deg: {pts[0][1]}}}\n"
            f"destinations:\n  - {{lat_deg: {pts[1][0]}, lon_deg: {pts[1][1]}}}\n"
            f"cruise: {{altitude_m: {altitude_m}, speed_m_s: 5.0}}\n"
            "time_limit_s: 900.0   # the way out of a trap is far longer than the straight line\n"
            f"acceptance_radius_m: 15.0\npolicy: {DEFAULT_POLICIES['explore']}\nguidance: explore\n"
            "on_arrival: land\non_fault: {link_loss: rtl, policy_failure: hold, stray: hold}\n"
        )


def main() -> None:
    from policy.checkpoint import load_policy

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None, help="one policy for every mode")
    ap.add_argument("--guidance", default="direct,explore")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=800)
    ap.add_argument("--collision", default="off,on", help="collision prevention: off, on or both")
    ap.add_argument("--write", default=None, help="write GeoJSON worlds and missions here")
    args = ap.parse_args()
    modes = [c.strip() for c in args.collision.split(",") if c.strip()]
    if not modes or any(c not in ("off", "on") for c in modes):
        ap.error(f"--collision must list off and/or on, got {args.collision!r}")
    traps = all_traps()
    if args.write:
        write_missions(Path(args.write), traps)
    guidances = [g.strip() for g in args.guidance.split(",") if g.strip()]
    if not guidances or any(g not in DEFAULT_POLICIES for g in guidances):
        ap.error(f"--guidance must list {', '.join(DEFAULT_POLICIES)}, got {args.guidance!r}")
    runners = {g: load_policy(args.policy or DEFAULT_POLICIES[g]) for g in guidances}
    cols = "trap | guidance | collision | outcomes | steps | flown (m) | map (KiB) | replans | s"
    print(f"| {cols} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, trap in traps.items():
        for mode in guidances:
            for cp in modes:
                t0 = time.perf_counter()
                runs = [
                    fly_trap(
                        runners[mode], trap, GUIDANCE_GOALS[mode], s, args.max_steps, cp == "on"
                    )
                    for s in range(args.seeds)
                ]
                dt = time.perf_counter() - t0
                outs = ",".join(r["outcome"] for r in runs)
                kib = max((r.get("map_kib", math.nan) for r in runs), default=math.nan)
                rep = max((r.get("replans", 0) for r in runs), default=0)
                print(
                    f"| {name} | {mode} | {cp} | {outs} | "
                    f"{np.mean([r['steps'] for r in runs]):.0f} | "
                    f"{np.mean([r['flown_m'] for r in runs]):.0f} | {kib:.0f} | {rep} | {dt:.1f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
