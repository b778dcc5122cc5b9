"""Geodesic (shortest flyable path) distance to a goal over a city at the flight altitude.

A training-time signal only: the observation keeps the paper's straight-line distance and
bearing (all a real vehicle knows), while the reward may measure progress along the
shortest path around the buildings (``RewardParams.progress_metric = "geodesic"``, the
distance-to-goal reward of embodied-navigation benchmarks such as Habitat's PointNav).

The city is rasterised once into an occupancy grid (``OccupancyGrid.build``): a cell is
blocked when its centre lies inside a footprint or within ``block_m`` of a wall. The
distance field to a goal is an 8-connected Dijkstra over the free cells (diagonal moves
only where both orthogonal neighbours are free, so a path never squeezes between two
blocked cells that touch at a corner). Regions the goal cannot be reached from read
``inf``; ``lookup`` returns the field at the nearest free cell within two cells of a
point, else ``inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

GEODESIC_CELL_M = 5.0  # grid resolution (one control step at the default 5 m/s)
GEODESIC_BLOCK_M = 2.5  # cells whose centre is this close to a wall are blocked


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Blocked cells of one city at one altitude.

    Cell (i, j) is centred at ``(north0_m + (i + 0.5) * cell_m, east0_m + (j + 0.5) * cell_m)``.
    """

    blocked: np.ndarray  # (nx, ny) bool
    north0_m: float
    east0_m: float
    cell_m: float

    @classmethod
    def build(
        cls,
        pack: object,
        bounds_m: tuple[float, float, float, float] | np.ndarray,
        *,
        cell_m: float = GEODESIC_CELL_M,
        block_m: float = GEODESIC_BLOCK_M,
    ) -> OccupancyGrid:
        """Rasterise the single-world ray index ``pack`` (a ``PackedIndex`` of one world)."""
        from fdm.geometry import PackedIndex, inside_obstacle, nearest_wall

        if not isinstance(pack, PackedIndex) or pack.num_worlds != 1:
            raise ValueError("OccupancyGrid.build needs the PackedIndex of one world")
        n0, e0, n1, e1 = (float(v) for v in bounds_m)
        nx = max(1, int(math.ceil((n1 - n0) / cell_m)))
        ny = max(1, int(math.ceil((e1 - e0) / cell_m)))
        cn = n0 + (np.arange(nx) + 0.5) * cell_m
        ce = e0 + (np.arange(ny) + 0.5) * cell_m
        pn = np.repeat(cn, ny)
        pe = np.tile(ce, nx)
        zero = np.zeros(pn.size, np.int64)
        near = nearest_wall(pack, zero, pn, pe, block_m + 1.0) < block_m
        inside = inside_obstacle(pack, zero, pn, pe)
        blocked = (near | inside).reshape(nx, ny)
        return cls(blocked=blocked, north0_m=n0, east0_m=e0, cell_m=float(cell_m))

    def cell_of(self, north_m: np.ndarray, east_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (clipped to the grid) of points."""
        nx, ny = self.blocked.shape
        i = np.floor((np.asarray(north_m) - self.north0_m) / self.cell_m).astype(np.int64)
        j = np.floor((np.asarray(east_m) - self.east0_m) / self.cell_m).astype(np.int64)
        return np.clip(i, 0, nx - 1), np.clip(j, 0, ny - 1)

    def distance_field(self, goal_north_m: float, goal_east_m: float) -> np.ndarray:
        """Shortest free-space path length (m) from every cell to the goal, (nx, ny) float32."""
        gi, gj = self.cell_of(np.array([goal_north_m]), np.array([goal_east_m]))
        return _dijkstra(self.blocked, int(gi[0]), int(gj[0]), self.cell_m).astype(np.float32)

    def lookup(self, field: np.ndarray, north_m: np.ndarray, east_m: np.ndarray) -> np.ndarray:
        """``field`` at points, (k,) metres.

        A point in a blocked or unreachable cell reads the best finite neighbour within
        two cells plus the step to it; ``inf`` if there is none.
        """
        i, j = self.cell_of(north_m, east_m)
        return _lookup(field, i, j, self.cell_m)


def descent_offsets(
    grid: OccupancyGrid,
    field: np.ndarray,
    north_m: np.ndarray,
    east_m: np.ndarray,
    radius_m: float,
) -> np.ndarray:
    """Where the shortest path leads from each point, (k, 2) north/east metres.

    The offset to the lowest-valued finite cell within ``radius_m`` (zeros where none is).
    """
    i, j = grid.cell_of(north_m, east_m)
    r = max(1, int(round(radius_m / grid.cell_m)))
    return _descent(field, i, j, r) * grid.cell_m


@nb.njit(cache=True)
def _descent(field, ci, cj, r):  # type: ignore[no-untyped-def]
    nx, ny = field.shape
    out = np.zeros((ci.shape[0], 2))
    for k in range(ci.shape[0]):
        best = np.inf
        for a in range(max(0, ci[k] - r), min(nx, ci[k] + r + 1)):
            for b in range(max(0, cj[k] - r), min(ny, cj[k] + r + 1)):
                di = a - ci[k]
                dj = b - cj[k]
                if di * di + dj * dj <= r * r and field[a, b] < best:
                    best = field[a, b]
                    out[k, 0] = di
                    out[k, 1] = dj
    return out


@nb.njit(cache=True)
def _dijkstra(blocked, gi, gj, cell):  # type: ignore[no-untyped-def]
    nx, ny = blocked.shape
    dist = np.full((nx, ny), np.inf)
    # binary heap of (distance, flat index); every relaxation pushes (lazy deletion)
    cap = nx * ny * 8 + 8
    hd = np.empty(cap)
    hi = np.empty(cap, np.int64)
    dist[gi, gj] = 0.0
    hd[0] = 0.0
    hi[0] = gi * ny + gj
    size = 1
    diag = cell * math.sqrt(2.0)
    di = (-1, -1, -1, 0, 0, 1, 1, 1)
    dj = (-1, 0, 1, -1, 1, -1, 0, 1)
    while size > 0:
        d = hd[0]
        flat = hi[0]
        # pop: move the last to the root and sift down
        size -= 1
        if size > 0:
            hd[0] = hd[size]
            hi[0] = hi[size]
            k = 0
            while True:
                c = 2 * k + 1
                if c >= size:
                    break
                if c + 1 < size and hd[c + 1] < hd[c]:
                    c += 1
                if hd[c] >= hd[k]:
                    break
                hd[k], hd[c] = hd[c], hd[k]
                hi[k], hi[c] = hi[c], hi[k]
                k = c
        i = flat // ny
        j = flat % ny
        if d > dist[i, j]:
            continue
        for m in range(8):
            a = i + di[m]
            b = j + dj[m]
            if a < 0 or b < 0 or a >= nx or b >= ny or blocked[a, b]:
                continue
            if di[m] != 0 and dj[m] != 0:
                if blocked[a, j] or blocked[i, b]:
                    continue  # no corner cutting
                nd = d + diag
            else:
                nd = d + cell
            if nd < dist[a, b]:
                dist[a, b] = nd
                # push and sift up
                k = size
                hd[k] = nd
                hi[k] = a * ny + b
                size += 1
                while k > 0:
                    p = (k - 1) // 2
                    if hd[p] <= hd[k]:
                        break
                    hd[k], hd[p] = hd[p], hd[k]
                    hi[k], hi[p] = hi[p], hi[k]
                    k = p
    return dist


@nb.njit(cache=True)
def _lookup(field, ci, cj, cell):  # type: ignore[no-untyped-def]
    nx, ny = field.shape
    out = np.empty(ci.shape[0])
    for k in range(ci.shape[0]):
        i = ci[k]
        j = cj[k]
        v = field[i, j]
        if not np.isfinite(v):
            best = np.inf
            for a in range(max(0, i - 2), min(nx, i + 3)):
                for b in range(max(0, j - 2), min(ny, j + 3)):
                    w = field[a, b] + cell * math.hypot(a - i, b - j)
                    if w < best:
                        best = w
            v = best
        out[k] = v
    return out


#: How far ahead along the shortest path the map-aided guidance aims (m). Chosen on the
#: validation missions (``bench/bench_oracle.py --carrot-policy ... --seed 1``: 75 / 100 /
#: 125 m gave 96.0 / 95.3 / 92.0 % in world IV).
CARROT_M = 80.0
#: Wall margin of the guidance's grid: cells within this of a wall are blocked (m).
GUIDE_BLOCK_M = 6.0


def carrot_point(
    grid: OccupancyGrid,
    field: np.ndarray,
    north_m: float,
    east_m: float,
    goal_ne_m: tuple[float, float],
    carrot_m: float = CARROT_M,
) -> tuple[float, float]:
    """The point about ``carrot_m`` ahead of (north_m, east_m) along the field's descent.

    Walked in steps to the lowest cell within 15 m, so it may overshoot by one step. The
    goal itself once it is within ``carrot_m`` (or where the field gives no way).
    """
    gn, ge = float(goal_ne_m[0]), float(goal_ne_m[1])
    pn, pe = float(north_m), float(east_m)
    if math.hypot(gn - pn, ge - pe) <= carrot_m:
        return gn, ge
    walked = 0.0
    while walked < carrot_m:
        d = descent_offsets(grid, field, np.array([pn]), np.array([pe]), 15.0)[0]
        step = math.hypot(d[0], d[1])
        if step == 0.0:
            break
        pn, pe, walked = pn + d[0], pe + d[1], walked + step
    if walked == 0.0:
        return gn, ge
    return pn, pe


class RouteGuide:
    """Map-aided guidance: where a policy should aim, leg by leg, on a known city.

    ``aim(leg, north_m, east_m)`` is the carrot (:func:`carrot_point`) on the shortest path
    to destination ``leg`` of ``goals_ne_m``. The grid and every leg's field (Dijkstra, a
    few ms each) are computed here, so that ``aim`` costs only the walk along the path.
    """

    def __init__(
        self,
        world: object,
        altitude_m: float,
        goals_ne_m: list[tuple[float, float]] | tuple[tuple[float, float], ...],
        carrot_m: float = CARROT_M,
        block_m: float = GUIDE_BLOCK_M,
    ) -> None:
        from fdm.geometry import PackedIndex

        segs = world.obstacle_segments(altitude_m)  # type: ignore[attr-defined]
        bounds = world.bounds_m  # type: ignore[attr-defined]
        pack = PackedIndex.build([(segs, bounds)])
        self.grid = OccupancyGrid.build(pack, bounds, block_m=block_m)
        self.goals = [(float(n), float(e)) for n, e in goals_ne_m]
        self.carrot_m = float(carrot_m)
        self._fields = [self.grid.distance_field(n, e) for n, e in self.goals]

    def aim(self, leg: int, north_m: float, east_m: float) -> tuple[float, float]:
        """The point the policy should head for on leg ``leg`` from its estimated position."""
        leg = min(max(int(leg), 0), len(self.goals) - 1)
        return carrot_point(
            self.grid, self._fields[leg], north_m, east_m, self.goals[leg], self.carrot_m
        )
