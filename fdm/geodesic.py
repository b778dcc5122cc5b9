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
    return _descent(field, i, j, _cells(radius_m, grid.cell_m)) * grid.cell_m


def _cells(radius_m: float, cell_m: float) -> int:
    """A search radius in whole cells (at least one)."""
    return max(1, int(round(radius_m / cell_m)))


@nb.njit(cache=True, inline="always")
def _lowest_near(field, ci, cj, r):  # type: ignore[no-untyped-def]
    """(di, dj) cells to the lowest-valued cell within ``r`` cells of (ci, cj); (0, 0) if none."""
    nx, ny = field.shape
    best = np.inf
    out_i = 0
    out_j = 0
    for a in range(max(0, ci - r), min(nx, ci + r + 1)):
        for b in range(max(0, cj - r), min(ny, cj + r + 1)):
            di = a - ci
            dj = b - cj
            if di * di + dj * dj <= r * r and field[a, b] < best:
                best = field[a, b]
                out_i = di
                out_j = dj
    return out_i, out_j


@nb.njit(cache=True)
def _descent(field, ci, cj, r):  # type: ignore[no-untyped-def]
    out = np.zeros((ci.shape[0], 2))
    for k in range(ci.shape[0]):
        out[k, 0], out[k, 1] = _lowest_near(field, ci[k], cj[k], r)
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
#: The carrot's walk steps to the lowest cell within this distance (m).
CARROT_STEP_M = 15.0
#: Wall margin of the guidance's grid: cells within this of a wall are blocked (m).
GUIDE_BLOCK_M = 6.0
#: How far along the path the guidance looks for the farthest point in sight (m); 0: it
#: does not (the default). Aiming at the farthest point in sight within 300 m, the goal
#: whenever it is in sight, measured the same as the plain carrot on the validation
#: missions (``--seed 1``: 96.75 vs 96.67 % average; world I 98.67 vs 97.67 %, world IV
#: 93.67 vs 94.67 %), so the simpler carrot stays.
VISIBLE_M = 0.0
#: Blocked cells this close to the vehicle do not block its sight (it may fly inside the
#: wall margin; walls beyond still block, with their margin on the far side).
SIGHT_SKIP_M = 7.5


def carrot_point(
    grid: OccupancyGrid,
    field: np.ndarray,
    north_m: float,
    east_m: float,
    goal_ne_m: tuple[float, float],
    carrot_m: float = CARROT_M,
    visible_m: float = VISIBLE_M,
) -> tuple[float, float]:
    """Where to aim from (north_m, east_m) on the field's shortest path to the goal.

    The goal itself when it is within ``carrot_m`` or in sight. Otherwise the path is
    walked down the field (steps to the lowest cell within ``CARROT_STEP_M``) up to
    ``visible_m``, and
    the aim is the farthest point of it in sight, if that lies at least ``carrot_m`` along
    the path; else the point ``carrot_m`` along the path (the goal where the field gives
    no way). "In sight": the straight segment to it crosses no blocked cell of ``grid``
    beyond the first ``SIGHT_SKIP_M`` (the vehicle itself may be within the wall margin).
    ``visible_m = 0`` turns sight off: always the point ``carrot_m`` along the path.
    """
    gn, ge = _carrot(
        grid.blocked, field, grid.north0_m, grid.east0_m, grid.cell_m,
        _cells(CARROT_STEP_M, grid.cell_m), float(north_m), float(east_m),
        float(goal_ne_m[0]), float(goal_ne_m[1]), float(carrot_m), float(visible_m),
        SIGHT_SKIP_M,
    )  # fmt: skip
    return float(gn), float(ge)


@nb.njit(cache=True)
def _segment_clear(blocked, north0, east0, cell, an, ae, bn, be, skip_m):  # type: ignore[no-untyped-def]
    """No blocked cell (nor the map's edge) on the segment beyond ``skip_m`` from a."""
    nx, ny = blocked.shape
    dn = bn - an
    de = be - ae
    length = math.hypot(dn, de)
    if length <= skip_m:
        return True
    step = 0.5 * cell
    k = int(length / step) + 1
    for s in range(k + 1):
        t = min(s * step, length)
        if t < skip_m:
            continue
        i = int(math.floor((an + dn * t / length - north0) / cell))
        j = int(math.floor((ae + de * t / length - east0) / cell))
        if i < 0 or j < 0 or i >= nx or j >= ny or blocked[i, j]:
            return False
    return True


@nb.njit(cache=True)
def _carrot(blocked, field, north0, east0, cell, r, pn, pe, gn, ge, carrot_m, visible_m, skip_m):  # type: ignore[no-untyped-def]
    if math.hypot(gn - pn, ge - pe) <= carrot_m:
        return gn, ge
    if visible_m > 0.0 and _segment_clear(blocked, north0, east0, cell, pn, pe, gn, ge, skip_m):
        return gn, ge
    nx, ny = field.shape
    qn, qe = pn, pe
    walked = 0.0
    cn, ce, have_carrot = pn, pe, False
    vn, ve, seen = pn, pe, 0.0
    while walked < max(carrot_m, visible_m):
        ci = min(max(int(math.floor((qn - north0) / cell)), 0), nx - 1)
        cj = min(max(int(math.floor((qe - east0) / cell)), 0), ny - 1)
        di, dj = _lowest_near(field, ci, cj, r)
        if di == 0 and dj == 0:
            break
        qn += di * cell
        qe += dj * cell
        walked += math.hypot(di * cell, dj * cell)
        if walked >= carrot_m and not have_carrot:
            cn, ce, have_carrot = qn, qe, True
        if (
            visible_m > 0.0
            and walked <= visible_m
            and _segment_clear(blocked, north0, east0, cell, pn, pe, qn, qe, skip_m)
        ):
            vn, ve, seen = qn, qe, walked
    if walked == 0.0:
        return gn, ge
    if seen >= carrot_m:
        return vn, ve
    if have_carrot:
        return cn, ce
    return qn, qe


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
        visible_m: float = VISIBLE_M,
    ) -> None:
        from fdm.geometry import PackedIndex

        segs = world.obstacle_segments(altitude_m)  # type: ignore[attr-defined]
        bounds = world.bounds_m  # type: ignore[attr-defined]
        pack = PackedIndex.build([(segs, bounds)])
        self.grid = OccupancyGrid.build(pack, bounds, block_m=block_m)
        self.goals = [(float(n), float(e)) for n, e in goals_ne_m]
        self.carrot_m = float(carrot_m)
        self.visible_m = float(visible_m)
        self._fields = [self.grid.distance_field(n, e) for n, e in self.goals]

    def aim(self, leg: int, north_m: float, east_m: float) -> tuple[float, float]:
        """The point the policy should head for on leg ``leg`` from its estimated position."""
        leg = min(max(int(leg), 0), len(self.goals) - 1)
        return carrot_point(
            self.grid,
            self._fields[leg],
            north_m,
            east_m,
            self.goals[leg],
            self.carrot_m,
            self.visible_m,
        )
