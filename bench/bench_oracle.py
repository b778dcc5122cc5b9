"""How flyable are the evaluation missions? A map-knowing controller on Table II's missions.

    python bench/bench_oracle.py [--world I,II,III,IV] [--episodes 300] [--seed 0]
                                 [--block-m 6] [--lookahead-m 15] [--knowledge map|sensed]
                                 [--carrot-policy NAME] [--fdm kinematic|jsbsim]

The oracle knows the whole city (the policy knows only its range finders): it follows the
geodesic distance field to the destination (``fdm.geodesic``, on a grid whose cells within
``--block-m`` of a wall are blocked, so that the path keeps a margin from walls) by steering,
every control step, towards the lowest-valued free cell within ``--lookahead-m`` of the true
position. It flies the same vehicle (heading lag, yaw-rate limit, 45 deg per step), the same
noisy estimate (the heading command is relative to the estimated yaw, as for the policy)
and the same missions (``fdm.env.make_missions``, evaluation seeds) as ``uav-companion
eval``. Its success rate bounds what a reactive policy can be asked for with this vehicle
in these cities; its failures show missions that even a map cannot fly this way.
``--knowledge sensed`` replaces the map by one built in flight from the nine range finders
(a naive optimistic planner: what is not seen is free; slow, ~2 s per mission).

``--carrot-policy NAME`` flies a learned policy instead (e.g. the shipped ``fast-rdpg-city``),
unchanged except for its goal input: the distance and bearing in its observation point at a
carrot ~80 m ahead along the map's shortest path instead of at the destination (the env's
``obs_goal: carrot``, the companion's ``guidance: map``; the route comes from the city's
footprints, every heading setpoint still from the policy). ``--fdm jsbsim`` flies either
on the JSBSim vehicle.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


class GeodesicOracle:
    """Steers every agent of a ``NavCore`` down its geodesic distance field.

    ``knowledge="map"``: the field of the whole city. ``knowledge="sensed"``: the field of
    a map built during the flight from the range finders only (each beam's hit point,
    placed with the *estimated* pose, blocks the cells within ``block_m``; cells never
    seen are free), recomputed whenever the map gains a blocked cell.
    """

    def __init__(self, core, block_m: float, lookahead_m: float, knowledge: str = "map") -> None:  # noqa: ANN001
        self.core = core
        self.block_m = block_m
        self.lookahead_m = lookahead_m
        self.knowledge = knowledge
        self.fields: list[tuple[Any, np.ndarray] | None] = [None] * core.n  # (grid, field)
        self.sensed: list[np.ndarray | None] = [None] * core.n
        self.replans = 0

    def start(self, agents: np.ndarray) -> None:
        """New missions for ``agents``: their distance fields."""
        from fdm.geodesic import OccupancyGrid

        for i in agents:
            g = self.core.pool.grid(int(self.core.slot[i]), self.block_m)
            goal = self.core.goal[i]
            if self.knowledge == "sensed":
                blank = OccupancyGrid(np.zeros_like(g.blocked), g.north0_m, g.east0_m, g.cell_m)
                self.sensed[i] = blank.blocked
                self.fields[i] = (blank, blank.distance_field(goal[0], goal[1]))
            else:
                self.fields[i] = (g, g.distance_field(goal[0], goal[1]))

    def _sense(self) -> None:
        """Add the range finders' hit points to each agent's map; replan where it grew."""
        c = self.core
        est = c.sensors.estimate
        r = max(0, int(math.ceil(self.block_m / 5.0)))
        for i in range(c.n):
            entry, blocked = self.fields[i], self.sensed[i]
            if entry is None or blocked is None:
                continue
            g = entry[0]
            ranges = c.ranges_m[i]
            hit = ranges < c.cfg.range_max_m
            if not hit.any():
                continue
            ang = float(est.yaw_rad[i]) + c.offsets_rad[hit]
            hn = float(est.north_m[i]) + ranges[hit] * np.cos(ang)
            he = float(est.east_m[i]) + ranges[hit] * np.sin(ang)
            ci, cj = g.cell_of(hn, he)
            grew = False
            nx, ny = blocked.shape
            for a, b, pn, pe in zip(ci, cj, hn, he, strict=True):
                for u in range(max(0, a - r), min(nx, a + r + 1)):
                    for v in range(max(0, b - r), min(ny, b + r + 1)):
                        if blocked[u, v]:
                            continue
                        un = g.north0_m + (u + 0.5) * g.cell_m
                        ve = g.east0_m + (v + 0.5) * g.cell_m
                        if math.hypot(un - pn, ve - pe) <= self.block_m:
                            blocked[u, v] = True
                            grew = True
            if grew:
                goal = c.goal[i]
                self.fields[i] = (g, g.distance_field(goal[0], goal[1]))
                self.replans += 1

    def act(self, obs: np.ndarray, first: np.ndarray) -> np.ndarray:  # noqa: ARG002
        """Actions rho (N, 1) for the current states (the observation is not needed)."""
        from fdm.geometry import wrap_pi

        c = self.core
        if self.knowledge == "sensed":
            self._sense()
        truth, est = c.backend.state, c.sensors.estimate
        out = np.zeros((c.n, 1), np.float32)
        for i in range(c.n):
            entry = self.fields[i]
            if entry is None:
                continue
            g, field = entry
            pos = est if self.knowledge == "sensed" else truth  # the map oracle knows all
            pn, pe = float(pos.north_m[i]), float(pos.east_m[i])
            ci, cj = g.cell_of(np.array([pn]), np.array([pe]))
            r = max(1, int(round(self.lookahead_m / g.cell_m)))
            nx, ny = field.shape
            i0, i1 = max(0, int(ci[0]) - r), min(nx, int(ci[0]) + r + 1)
            j0, j1 = max(0, int(cj[0]) - r), min(ny, int(cj[0]) + r + 1)
            win = field[i0:i1, j0:j1]
            ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
            cn = g.north0_m + (ii + 0.5) * g.cell_m
            ce = g.east0_m + (jj + 0.5) * g.cell_m
            inside = np.hypot(cn - pn, ce - pe) <= self.lookahead_m
            vals = np.where(inside & np.isfinite(win), win, np.inf)
            dn, de = c.goal[i, 0] - pn, c.goal[i, 1] - pe
            if np.isfinite(vals).any() and math.hypot(dn, de) > self.lookahead_m:
                k = np.unravel_index(int(np.argmin(vals)), vals.shape)
                dn, de = cn[k] - pn, ce[k] - pe
            want = math.atan2(de, dn)
            err = wrap_pi(want - float(est.yaw_rad[i]))
            out[i, 0] = float(np.clip(err / c.cfg.max_turn_rad, -1.0, 1.0))
        return out


class CarrotPolicy:
    """A learned policy on an env whose observation aims at the carrot (``obs_goal``)."""

    def __init__(self, name: str, n: int) -> None:
        from policy import load_policy

        self.batch = load_policy(name).batch(n, 0)

    def start(self, agents: np.ndarray) -> None:
        """Nothing to prepare: the env computes the carrot."""

    def act(self, obs: np.ndarray, first: np.ndarray) -> np.ndarray:
        """The policy's actions, its recurrent state reset where a mission starts."""
        return self.batch(obs, first)


def fly(world: str, episodes: int, seed: int, fdm: str, make_controller, **env_kw) -> dict:  # noqa: ANN001
    """Success / crash / stray rates of ``make_controller(core)`` on the eval missions."""
    from fdm.config import make_config
    from fdm.gym_env import CityNavVecEnv
    from fdm.world_pool import make_missions
    from policy.evaluation import eval_seed

    cfg = make_config("default", world=world, fdm=fdm, **env_kw)
    missions = make_missions(world, episodes, eval_seed(seed), cfg)
    n = min(50 if fdm == "kinematic" else 25, episodes)
    env = CityNavVecEnv(n, config=cfg, missions=missions)
    obs, _ = env.reset(seed=eval_seed(seed))
    ctl = make_controller(env.core)
    ctl.start(np.arange(n))
    first = np.ones(n, bool)
    outcomes: dict[int, str] = {}
    while len(outcomes) < episodes:
        mids = env.core.mission_id.copy()
        obs, _, term, trunc, info = env.step(ctl.act(obs, first))
        done = np.asarray(term) | np.asarray(trunc)
        for i in np.flatnonzero(done):
            if 0 <= mids[i] < episodes and int(mids[i]) not in outcomes:
                outcomes[int(mids[i])] = str(info["outcome"][i])
        if done.any():
            ctl.start(np.flatnonzero(done))
        first = done
    env.close()
    vals = list(outcomes.values())
    return {k: vals.count(k) / len(vals) for k in ("success", "crash", "stray")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="I,II,III,IV")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--block-m", type=float, default=6.0)
    ap.add_argument("--lookahead-m", type=float, default=15.0)
    ap.add_argument("--knowledge", choices=("map", "sensed"), default="map")
    ap.add_argument(
        "--carrot-policy",
        default=None,
        help="fly this policy instead, its goal input moved along the map's shortest path",
    )
    ap.add_argument("--fdm", choices=("kinematic", "jsbsim"), default="kinematic")
    args = ap.parse_args()
    if args.carrot_policy:
        what = f"policy {args.carrot_policy} with a carrot ~80 m along the map's path (obs_goal)"
    else:
        what = f"geodesic oracle ({args.knowledge}), look-ahead {args.lookahead_m:g} m"
    print(f"{what}, block {args.block_m:g} m, {args.episodes} missions per world, seed {args.seed}")
    print("| world | success | crash | stray | wall-clock (s) |\n|---|---|---|---|---|")
    rows = []
    for w in args.world.split(","):
        t0 = time.perf_counter()
        if args.carrot_policy:
            r = fly(
                w.strip(), args.episodes, args.seed, args.fdm,
                lambda core: CarrotPolicy(args.carrot_policy, core.n),
                obs_goal="carrot",
            )  # fmt: skip
        else:
            r = fly(
                w.strip(), args.episodes, args.seed, args.fdm,
                lambda core: GeodesicOracle(core, args.block_m, args.lookahead_m, args.knowledge),
            )  # fmt: skip
        rows.append(r)
        print(
            f"| {w} | {100 * r['success']:.2f} % | {100 * r['crash']:.2f} % | "
            f"{100 * r['stray']:.2f} % | {time.perf_counter() - t0:.0f} |",
            flush=True,
        )
    if len(rows) > 1:
        avg = {k: float(np.mean([r[k] for r in rows])) for k in ("success", "crash", "stray")}
        print(
            f"| average | {100 * avg['success']:.2f} % | {100 * avg['crash']:.2f} % | "
            f"{100 * avg['stray']:.2f} % | |"
        )


if __name__ == "__main__":
    main()
