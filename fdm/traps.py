"""Trap worlds: the situations a memoryless policy strays in (the paper's Fig. 1).

Each function returns a :class:`Trap`: a world of tall buildings (150 m, above every
cruise altitude the project flies) with a departure and a destination, in the local frame
(north/east metres). ``bench/bench_traps.py`` writes them as GeoJSON under
``missions/worlds/traps/`` and flies them.

- :func:`u_trap`: one U-shaped building of inner width ``width_m``, open towards the
  departure, which lies inside it; its base stands between the departure and the
  destination (the A-B straying of Fig. 1).
- :func:`staggered_street`: a street closed by ``walls`` cross walls with gaps on
  alternating sides; departure at one end, destination beyond the other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fdm.world import Building, World

#: Height of every trap building (m): above any cruise altitude used here.
TRAP_HEIGHT_M = 150.0
#: Thickness of the trap walls (m).
WALL_M = 20.0
#: Free margin around the buildings inside the map (m).
MARGIN_M = 400.0


@dataclass(frozen=True)
class Trap:
    """A trap world and the mission through it."""

    world: World
    departure_ne_m: tuple[float, float]
    destination_ne_m: tuple[float, float]
    initial_yaw_rad: float = 0.0


def _box(n0: float, e0: float, n1: float, e1: float) -> Building:
    ring = np.array([[n0, e0], [n1, e0], [n1, e1], [n0, e1]], dtype=float)
    return Building((ring,), TRAP_HEIGHT_M)


def _world(buildings: tuple[Building, ...], name: str) -> World:
    pts = np.concatenate([b.rings[0] for b in buildings])
    lo, hi = pts.min(axis=0) - MARGIN_M, pts.max(axis=0) + MARGIN_M
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    return World(buildings=buildings, bounds_m=bounds, kind="geojson", name=name)


def u_trap(width_m: float) -> Trap:
    """A U of inner width ``width_m`` and depth ``width_m / 2``, open to the south.

    The departure is in the middle of the U, heading north (towards the base); the
    destination 150 m north of the base.
    """
    half = 0.5 * float(width_m)
    depth = max(100.0, half)
    base = _box(depth, -half - WALL_M, depth + WALL_M, half + WALL_M)
    west = _box(0.0, -half - WALL_M, depth, -half)
    east = _box(0.0, half, depth, half + WALL_M)
    world = _world((base, west, east), f"u-trap-{int(width_m)}m")
    return Trap(world, (0.5 * depth, 0.0), (depth + WALL_M + 150.0, 0.0), 0.0)


def staggered_street(walls: int = 5, width_m: float = 80.0, spacing_m: float = 100.0,
                     gap_m: float = 30.0) -> Trap:  # fmt: skip
    """A street running north, closed by ``walls`` cross walls with alternating gaps.

    The street is ``width_m`` wide between two long walls; cross wall k stands
    ``spacing_m * (k + 1)`` north of the entrance and leaves a ``gap_m`` gap at its west
    end (k even) or east end (k odd). Departure 50 m inside the entrance, destination
    100 m beyond the street's north end.
    """
    half = 0.5 * width_m
    length = spacing_m * (walls + 1)
    parts = [_box(0.0, -half - WALL_M, length, -half), _box(0.0, half, length, half + WALL_M)]
    for k in range(walls):
        n = spacing_m * (k + 1)
        if k % 2 == 0:
            parts.append(_box(n, -half + gap_m, n + 0.5 * WALL_M, half))
        else:
            parts.append(_box(n, -half, n + 0.5 * WALL_M, half - gap_m))
    world = _world(tuple(parts), f"staggered-street-{walls}")
    return Trap(world, (50.0, 0.0), (length + 100.0, 0.0), 0.0)


def all_traps() -> dict[str, Trap]:
    """The shipped traps by file stem: U of 200, 400 and 800 m and a 5-wall street."""
    traps = {f"u-trap-{w}m": u_trap(w) for w in (200, 400, 800)}
    traps["staggered-street-5"] = staggered_street(5)
    return traps
