"""Write the demo missions the way a user picks a route: the first that fits, not the best.

    python scripts/pick_missions.py [--out missions]

For each mission below: the city ``(type, seed)``, then mission seeds 0, 1, 2, ... of
``fdm.cities.sample_mission`` (free points at the cruise altitude, the distance band
given) until the first pair whose straight line crosses a building taller than the cruise
altitude and that ``uav-companion fly`` accepts (both ends free at ground level too). A
two-destination mission takes the next such pair's destination as its second stop. The
policy is never flown to choose.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

ALTITUDE_M = 90.0
#: name -> (city type, city seed, min distance m, max distance m, destinations, comment)
MISSIONS = {
    "delivery": ("IV", 1, 800.0, 1200.0, 1, "a parcel across a type IV city"),
    "hospital-run": ("III", 1, 800.0, 1200.0, 1, "a sample run across a type III city"),
    "two-drops": ("IV", 2, 600.0, 1000.0, 2, "two parcels, one after the other, type IV"),
}


def _blocked(world, a, b) -> bool:
    from fdm.geometry import PackedIndex, crosses_wall

    pack = PackedIndex.build([(world.obstacle_segments(ALTITUDE_M), world.bounds_m)])
    z = np.zeros(1, dtype=np.int64)
    return bool(crosses_wall(pack, z, *(np.array([v]) for v in (a[0], a[1], b[0], b[1])))[0])


def _accepted(world, route) -> bool:
    from mission.fly import check_route
    from uav_errors import UsageError

    try:
        check_route(world, route, ALTITUDE_M, "pick")
    except UsageError:
        return False
    return True


def pick(kind: str, seed: int, lo: float, hi: float, stops: int) -> tuple[list, int, Any]:
    """The first accepted pairs (departure + ``stops`` destinations) and the seeds used."""
    from fdm.cities import generate_city, sample_mission
    from mission.geo import Route

    world = generate_city(kind, np.random.default_rng(seed))
    points: list[np.ndarray] = []
    s = 0
    while len(points) < stops + 1:
        dep, dst = sample_mission(
            world, np.random.default_rng(s), altitude_m=ALTITUDE_M, min_distance_m=lo,
            max_distance_m=hi,
        )  # fmt: skip
        s += 1
        start = points[-1] if points else dep
        if points and not lo <= float(np.hypot(*(dst - start))) <= 2 * hi:
            continue
        if not _blocked(world, start, dst):
            continue
        pts = [*(points or [dep]), dst]
        route = Route(
            (float(pts[0][0]), float(pts[0][1])),
            tuple((float(p[0]), float(p[1])) for p in pts[1:]),
            world.origin_lat_deg,
            world.origin_lon_deg,
        )
        if _accepted(world, route):
            points = pts
    return points, s - 1, world


def main() -> None:
    import pymap3d

    from mission.schema import DEFAULT_POLICIES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="missions")
    args = ap.parse_args()
    for name, (kind, seed, lo, hi, stops, what) in MISSIONS.items():
        pts, last, world = pick(kind, seed, lo, hi, stops)
        geo = []
        for n, e in pts:
            lat, lon, _ = pymap3d.ned2geodetic(
                n, e, 0.0, world.origin_lat_deg, world.origin_lon_deg, 0.0
            )
            geo.append((float(lat), float(lon), float(n), float(e)))
        dests = "\n".join(
            f"  - {{lat_deg: {la:.7f}, lon_deg: {lo_:.7f}}}   # world frame ({n:.0f}, {e:.0f}) m"
            for la, lo_, n, e in geo[1:]
        )
        text = (
            f"# {what}.\n"
            "# Written by scripts/pick_missions.py: the first sampled pair(s) of\n"
            f"# {lo:.0f}-{hi:.0f} m (mission seeds 0..{last}) with buildings taller than the\n"
            "# cruise altitude on the straight line that fly accepts; never chosen by flying.\n"
            f"name: {name}\n"
            f"world: {{type: {kind}, seed: {seed}}}\n"
            f"departure: {{lat_deg: {geo[0][0]:.7f}, lon_deg: {geo[0][1]:.7f}}}"
            f"   # world frame ({geo[0][2]:.0f}, {geo[0][3]:.0f}) m\n"
            f"destinations:\n{dests}\n"
            f"cruise: {{altitude_m: {ALTITUDE_M:.1f}, speed_m_s: 5.0}}\n"
            "acceptance_radius_m: 15.0\n"
            f"policy: {DEFAULT_POLICIES['explore']}\n"
            "guidance: explore\n"
            "on_arrival: land\n"
            "on_fault: {link_loss: rtl, policy_failure: hold, stray: hold, sensor_loss: hold}\n"
        )
        path = Path(args.out) / f"{name}.yaml"
        path.write_text(text)
        print(f"{path}: {len(pts) - 1} destination(s), mission seeds 0..{last}")


if __name__ == "__main__":
    main()
