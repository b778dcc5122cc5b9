"""The onboard map: an evidence grid built from the vehicle's own range finders.

And the guidance that plans through it (mission ``guidance: explore``).

What goes in is only what a real vehicle has: the range readings (metres, beams at fixed
body-frame angles) and its *estimated* position and heading. Never the world's geometry.

The grid (:class:`OnboardMap`) is a log-odds evidence grid at the flight altitude, in
square cells of ``cell_m`` on the world frame, allocated in tiles of ``tile_cells`` x
``tile_cells`` cells on first touch (an open-addressing hash of tile keys), so memory grows
with what was seen, not with the city. Per scan:

1. every beam with data carves free space: the cells it crosses get ``free_logodds``, up to
   ``carve_stop_m`` short of its return, or to the full range when it saw nothing;
2. every return adds ``hit_logodds`` to the cell it lies in;
3. two neighbouring beams' returns closer than ``join_m`` are one wall: the cells of the
   segment between them get ``hit_logodds`` too. The default ``join_m`` is the width the
   planner cannot pass anyway (two wall margins and a cell), so joining closes gaps in a
   sparsely seen wall and never a passage the planner would have used.

A cell is *occupied* when its log-odds exceed ``occupied_logodds``. Each cell also counts
the occupied cells within ``block_cells`` (its hard wall margin) and within ``soft_cells``
(a soft cost that keeps paths in the middle of a street); the counts change only when a cell
flips, so reading them costs nothing at planning time.

:class:`ExploreGuide` plans under the free-space assumption (unknown = passable: the
classic complete strategy for an unknown static world), a cell never seen costing
``unknown_cost`` more than one seen free (so that a seen way beats a slightly shorter unseen
one, such as the next of a row of dead-end slots): A* (8-connected, octile heuristic) over
the cells not blocked, from the vehicle to the current destination, within the box around both
padded by ``pad_m`` and, when the mission's area is given, never its last ``bounds_hard_m``
(the band out to ``bounds_margin_m`` costs ``edge_cost`` more: used where it is the only
way, e.g. a courtyard opening onto the area's edge; the heuristic counts the band cells a
destination inside it needs, so such a goal does not flood the window). The cells within
``behind_m`` behind the vehicle cost ``behind_cost`` more, so that a replan turns it round
(which it cannot do in a strip between a building and the area's edge) only where that is
clearly shorter. It
replans when a cell of the remaining path becomes blocked, when the vehicle is more than
``deviate_m`` from the path, every ``replan_every`` decisions, on a new leg, and when the
vehicle is stuck. The policy's
goal input points at the *carrot*, the point ``carrot_m`` along that path (the destination
once it is that close), as the map-aided guidance does, turned to the farthest path point
the vehicle sees in a line when the path rounds a corner (``sight_carrot``); a vehicle stuck
for ``stuck_decisions`` aims along its freest beam for ``unstick_decisions`` (stuck again in
the same place, away from its nearest return: ``unstick_away``). Every heading is still the
actor's.

Frames and units: north/east metres of the world frame; headings radians clockwise from
north; beam offsets radians relative to the heading.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from fdm.errors import UsageError
from fdm.geometry import wrap_pi

_KEY_OFFSET = 1 << 30


@dataclass(frozen=True)
class MapParams:
    """Evidence-grid and planner constants (metres, log-odds, cells)."""

    cell_m: float = 5.0
    tile_cells: int = 32
    hit_logodds: float = 2.0
    free_logodds: float = -0.4
    min_logodds: float = -2.0
    max_logodds: float = 4.0
    occupied_logodds: float = 0.5
    prior_logodds: float = 1.0
    carve_stop_m: float = 2.5
    join_m: float = 15.0
    block_cells: int = 1
    soft_cells: int = 2
    soft_cost: float = 2.0
    waived_cost: float = 10.0
    pad_m: float = 250.0
    max_expansions: int = 200_000
    carrot_m: float = 80.0
    deviate_m: float = 15.0
    replan_every: int = 0
    heuristic_weight: float = 1.5
    end_free_cells: int = 2
    retry_decisions: int = 5
    bounds_margin_m: float = 40.0
    bounds_hard_m: float = 10.0
    edge_cost: float = 3.0
    unknown_cost: float = 0.5
    sight_carrot: bool = True
    sight_step_cells: float = 0.25
    stuck_decisions: int = 10
    stuck_m: float = 3.0
    unstick_decisions: int = 8
    unstick_away: bool = True
    behind_m: float = 20.0
    behind_cost: float = 3.0
    fence_beams: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):  # an integer for a float constant would compile a second
            v = getattr(self, f.name)  # numba specialisation, seconds inside a flight
            if isinstance(f.default, float) and isinstance(v, int) and not isinstance(v, bool):
                object.__setattr__(self, f.name, float(v))
        t = self.tile_cells
        if t < 4 or t & (t - 1):
            raise UsageError(f"map tile_cells must be a power of two >= 4, got {t}")
        if not self.cell_m > 0:
            raise UsageError(f"map cell_m must be positive, got {self.cell_m}")
        if not 0 <= self.block_cells <= self.soft_cells:
            raise UsageError("map block_cells must be within 0..soft_cells")
        if not 0.0 <= self.bounds_hard_m <= self.bounds_margin_m:
            raise UsageError("map bounds_hard_m must be within 0..bounds_margin_m")

    def floats(self) -> np.ndarray:
        """The float constants the kernels read, in their order."""
        return np.array(
            [self.cell_m, self.hit_logodds, self.free_logodds, self.min_logodds,
             self.max_logodds, self.occupied_logodds, self.carve_stop_m, self.join_m],
            dtype=np.float64,
        )  # fmt: skip

    def ints(self) -> np.ndarray:
        """The integer constants the kernels read, in their order."""
        shift = int(self.tile_cells).bit_length() - 1
        return np.array([shift, self.block_cells, self.soft_cells], dtype=np.int64)


def policy_ranges(
    ranges_m: np.ndarray,
    north_m: np.ndarray,
    east_m: np.ndarray,
    yaw_rad: np.ndarray,
    offsets_rad: np.ndarray,
    bounds_m: np.ndarray,
    range_max_m: float,
) -> np.ndarray:
    """The beams the policy reads (N, B): what the range finders report, and the area's edge.

    Each reading of ``ranges_m`` (N, B) is shortened to the distance along its beam, from the
    *estimated* pose (N,) at body-frame ``offsets_rad`` (B,), to the edge of the guide's area
    (``bounds_m`` (N, 4) rows of north_min, east_min, north_max, east_max; at most
    ``range_max_m``, 0 outside the area); a NaN reading reads the edge's distance. The fence as
    a wall, as ArduPilot's fence avoidance treats it: the actor keeps away from the walls it
    sees, and no range finder sees the area's edge — without this it drifts out of the strips
    between a building and the edge (2026-12-22 notes). The onboard map gets the range
    finders' readings only.
    """
    pn = np.asarray(north_m, dtype=np.float64)[:, None]
    pe = np.asarray(east_m, dtype=np.float64)[:, None]
    ang = np.asarray(yaw_rad, dtype=np.float64)[:, None] + np.asarray(offsets_rad)[None, :]
    b = np.asarray(bounds_m, dtype=np.float64)
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore", invalid="ignore"):
        tn = np.where(c > 0, (b[:, 2:3] - pn) / c, np.where(c < 0, (b[:, 0:1] - pn) / c, np.inf))
        te = np.where(s > 0, (b[:, 3:4] - pe) / s, np.where(s < 0, (b[:, 1:2] - pe) / s, np.inf))
    t = np.clip(np.minimum(tn, te), 0.0, range_max_m)
    inside = (pn >= b[:, 0:1]) & (pn <= b[:, 2:3]) & (pe >= b[:, 1:2]) & (pe <= b[:, 3:4])
    fence = np.where(inside, t, 0.0)
    return np.fmin(np.asarray(ranges_m, dtype=np.float64), fence)


# --------------------------------------------------------------------------- tile store
# The kernels take the store as one tuple ``st = (keys, vals, lo, blk, near, meta)``: the
# hash of tile keys and their indices, the per-tile log-odds and the two counts, and
# ``meta[0]`` the number of tiles allocated.


@nb.njit(cache=True, inline="always")
def _key(ti, tj):  # type: ignore[no-untyped-def]
    return ((ti + _KEY_OFFSET) << 31) | (tj + _KEY_OFFSET)


@nb.njit(cache=True, inline="always")
def _slot(ti, tj, mask):  # type: ignore[no-untyped-def]
    return ((ti * 73856093) ^ (tj * 19349663)) & mask


@nb.njit(cache=True, inline="always")
def _probe(keys, ti, tj):  # type: ignore[no-untyped-def]
    """Hash slot of tile (ti, tj): where its key is, or the empty slot it would take."""
    mask = keys.size - 1
    key = _key(ti, tj)
    h = _slot(ti, tj, mask)
    while keys[h] != key and keys[h] != -1:
        h = (h + 1) & mask
    return h


@nb.njit(cache=True)
def _find(keys, vals, ti, tj):  # type: ignore[no-untyped-def]
    """Tile index of tile (ti, tj), -1 when never allocated."""
    h = _probe(keys, ti, tj)
    return vals[h] if keys[h] != -1 else -1


@nb.njit(cache=True)
def _add(keys, vals, meta, ti, tj):  # type: ignore[no-untyped-def]
    """Tile index of (ti, tj), allocating it (the caller guarantees the room)."""
    h = _probe(keys, ti, tj)
    if keys[h] == -1:
        keys[h] = _key(ti, tj)
        vals[h] = meta[0]
        meta[0] += 1
    return vals[h]


@nb.njit(cache=True)
def _read(st, shift, i, j):  # type: ignore[no-untyped-def]
    """(log-odds, blocking count, near count) of global cell (i, j); unknown = (0, 0, 0)."""
    keys, vals, lo, blk, near, _ = st
    t = _find(keys, vals, i >> shift, j >> shift)
    if t < 0:
        return 0.0, 0, 0
    m = (1 << shift) - 1
    return lo[t, i & m, j & m], blk[t, i & m, j & m], near[t, i & m, j & m]


@nb.njit(cache=True, inline="always")
def _tile(st, memo, ti, tj):  # type: ignore[no-untyped-def]
    """:func:`_add` through a one-entry memo (consecutive cells mostly share a tile)."""
    if memo[2] >= 0 and memo[0] == ti and memo[1] == tj:
        return memo[2]
    t = _add(st[0], st[1], st[5], ti, tj)
    memo[0] = ti
    memo[1] = tj
    memo[2] = t
    return t


@nb.njit(cache=True)
def _bump(st, memo, ipar, fpar, i, j, value):  # type: ignore[no-untyped-def]
    """Add ``value`` to the log-odds of cell (i, j); keep the counts when it flips.

    Returns +1 when the cell became occupied, -1 when it stopped being, else 0.
    """
    _, _, lo, blk, near, _ = st
    shift, rb, rs = ipar[0], ipar[1], ipar[2]
    lo_min, lo_max, thr = fpar[3], fpar[4], fpar[5]
    m = (1 << shift) - 1
    t = _tile(st, memo, i >> shift, j >> shift)
    old = lo[t, i & m, j & m]
    new = min(max(old + value, lo_min), lo_max)
    lo[t, i & m, j & m] = new
    was = old > thr
    now = new > thr
    if was == now:
        return 0
    d = 1 if now else -1
    for a in range(i - rs, i + rs + 1):
        for b in range(j - rs, j + rs + 1):
            u = _tile(st, memo, a >> shift, b >> shift)
            near[u, a & m, b & m] += d
            if abs(a - i) <= rb and abs(b - j) <= rb:
                blk[u, a & m, b & m] += d
    return d


@nb.njit(cache=True)
def _ray(st, memo, ipar, fpar, an, ae, dn, de, length, value, skip_i, skip_j):  # type: ignore[no-untyped-def]
    """Add ``value`` to every cell along the segment (an, ae) + t (dn, de), t in [0, length].

    (dn, de) is a unit vector; each cell once (in order of the walk); the cell
    (skip_i, skip_j) is left out. Returns the flips (see :func:`_bump`).
    """
    cell = fpar[0]
    flips = 0
    pi = -(1 << 40)
    pj = -(1 << 40)
    k = int(length / (0.5 * cell))
    for s in range(k + 1):
        d = s * 0.5 * cell
        i = int(math.floor((an + d * dn) / cell))
        j = int(math.floor((ae + d * de) / cell))
        if (i == pi and j == pj) or (i == skip_i and j == skip_j):
            continue
        pi, pj = i, j
        flips += _bump(st, memo, ipar, fpar, i, j, value)
    return flips


@nb.njit(cache=True)
def _update(st, fpar, ipar, pn, pe, yaw, ranges, offsets, range_max):  # type: ignore[no-untyped-def]
    """One scan into the grid (see the module docstring). Returns the net flips."""
    cell, hit, free, stop, join = fpar[0], fpar[1], fpar[2], fpar[6], fpar[7]
    nb_ = ranges.size
    memo = np.full(3, -1, dtype=np.int64)
    hn = np.empty(nb_)
    he = np.empty(nb_)
    ret = np.zeros(nb_, dtype=np.bool_)
    flips = 0
    none = -(1 << 40)
    # 1. free space along every beam with data
    for b in range(nb_):
        r = ranges[b]
        if not (r >= 0.0) or r > range_max or not math.isfinite(r):
            continue
        ang = yaw + offsets[b]
        cn, ce = math.cos(ang), math.sin(ang)
        hn[b] = pn + r * cn
        he[b] = pe + r * ce
        ret[b] = r < range_max
        reach = r - stop if ret[b] else r
        if reach > 0.0:
            flips += _ray(st, memo, ipar, fpar, pn, pe, cn, ce, reach, free, none, none)
    # 2. returns
    for b in range(nb_):
        if ret[b]:
            i = int(math.floor(hn[b] / cell))
            j = int(math.floor(he[b] / cell))
            flips += _bump(st, memo, ipar, fpar, i, j, hit)
    # 3. neighbouring returns on one wall (the far end's cell already has its hit)
    for b in range(nb_ - 1):
        if not (ret[b] and ret[b + 1]):
            continue
        dn = hn[b + 1] - hn[b]
        de = he[b + 1] - he[b]
        length = math.hypot(dn, de)
        if length > join or length <= 0.0:
            continue
        i_b = int(math.floor(hn[b + 1] / cell))
        j_b = int(math.floor(he[b + 1] / cell))
        i_a = int(math.floor(hn[b] / cell))
        j_a = int(math.floor(he[b] / cell))
        if i_a == i_b and j_a == j_b:
            continue
        # the walk starts in the near end's cell, which already has its hit: skip it by
        # starting half a cell in
        flips += _ray(st, memo, ipar, fpar, hn[b] + 0.5 * cell * dn / length,
                      he[b] + 0.5 * cell * de / length, dn / length, de / length,
                      length - 0.5 * cell, hit, i_b, j_b)  # fmt: skip
    return flips


@nb.njit(cache=True)
def _seed(st, fpar, ipar, ci, cj, value):  # type: ignore[no-untyped-def]
    """Add ``value`` to every listed cell (a prior, a loaded map)."""
    memo = np.full(3, -1, dtype=np.int64)
    for k in range(ci.size):
        _bump(st, memo, ipar, fpar, ci[k], cj[k], value[k])


# --------------------------------------------------------------------------- planner
# ``ends = (si, sj, gi, gj)``: the start (vehicle) and goal cells of a plan.


@nb.njit(cache=True)
def _passable(st, shift, thr, i, j, ends, free_cells, relaxed):  # type: ignore[no-untyped-def]
    """Whether the planner may enter cell (i, j).

    Never an occupied cell (but the goal's); outside the wall margin of every occupied cell,
    except within ``free_cells`` of the start or the goal (the vehicle may be inside a
    margin, a destination close to a wall) and everywhere when ``relaxed``.
    """
    v, nblk, _ = _read(st, shift, i, j)
    return _passable_read(v, nblk, thr, i, j, ends, free_cells, relaxed)


@nb.njit(cache=True, inline="always")
def _passable_read(v, nblk, thr, i, j, ends, free_cells, relaxed):  # type: ignore[no-untyped-def]
    """:func:`_passable` of cell (i, j) whose log-odds and blocking count were read."""
    si, sj, gi, gj = ends
    if i == gi and j == gj:
        return True
    if v > thr:
        return False
    if relaxed or nblk == 0:
        return True
    near_start = abs(i - si) <= free_cells and abs(j - sj) <= free_cells
    return near_start or (abs(i - gi) <= free_cells and abs(j - gj) <= free_cells)


@nb.njit(cache=True, inline="always")
def _outside(box, i, j):  # type: ignore[no-untyped-def]
    """Whether cell (i, j) lies outside ``box = (i_min, j_min, i_max, j_max)``."""
    return i < box[0] or j < box[1] or i > box[2] or j > box[3]


@nb.njit(cache=True, inline="always")
def _octile(i, j, gi, gj):  # type: ignore[no-untyped-def]
    """The octile distance (cells) from (i, j) to (gi, gj): A*'s heuristic."""
    hi = abs(gi - i)
    hj = abs(gj - j)
    return max(hi, hj) + (math.sqrt(2.0) - 1.0) * min(hi, hj)


@nb.njit(cache=True, inline="always")
def _depth_outside(box, i, j):  # type: ignore[no-untyped-def]
    """How many cells (i, j) lies outside ``box`` (Chebyshev; 0 inside): one step moves it by 1."""
    return max(box[0] - i, i - box[2], box[1] - j, j - box[3], 0)


@nb.njit(cache=True, inline="always")
def _step_cost(lo, nblk, nnear, costs, inner, hard, back, a, b, diagonal):  # type: ignore[no-untyped-def]
    """The cost of a step into cell (a, b), whose map values (:func:`_read`) are given.

    See :func:`_astar`.
    """
    soft_cost, waived_cost, edge_cost, unknown_cost = costs
    step = math.sqrt(2.0) if diagonal else 1.0
    if back[4] > 0.0:  # behind the vehicle, near it
        dn = a - back[0]
        de = b - back[1]
        if dn * dn + de * de <= back[4] * back[4] and dn * back[2] + de * back[3] < 0.0:
            step *= 1.0 + back[5]
    if lo == 0.0:  # never seen
        step *= 1.0 + unknown_cost
    if nnear > 0:
        step *= 1.0 + soft_cost
    if nblk > 0:  # only where the margin is waived: relaxed, or by the ends
        step *= waived_cost
    if _outside(inner, a, b):
        step *= 1.0 + edge_cost
        if _outside(hard, a, b):
            step *= waived_cost
    return step


@nb.njit(cache=True)
def _trace(parent, goal, i0, j0, ny):  # type: ignore[no-untyped-def]
    """The cells (k, 2) from the start to ``goal`` along ``parent`` (window indices)."""
    k = 0
    u = goal
    while u != -1:
        k += 1
        u = parent[u]
    out = np.empty((k, 2), dtype=np.int64)
    u = goal
    for r in range(k - 1, -1, -1):
        out[r, 0] = u // ny + i0
        out[r, 1] = u % ny + j0
        u = parent[u]
    return out


@nb.njit(cache=True)
def _astar(  # type: ignore[no-untyped-def]
    st, shift, thr, costs, hw, ends, window, inner, hard, back, free_cells, relaxed, max_exp
):
    """Cells (k, 2) of the cheapest path from the start to the goal of ``ends``.

    Within ``window = (i0, j0, nx, ny)``; 8-connected (diagonals only between two passable
    cells), a step costs its length times (1 + unknown_cost) into a cell never seen, times
    (1 + soft_cost) near a wall (and ``waived_cost`` more inside a waived margin),
    ``costs = (soft_cost, waived_cost, edge_cost, unknown_cost)``; times (1 + edge_cost) in
    a cell outside the box ``inner = (i_min, j_min, i_max, j_max)`` (the band along the
    mission area's edge) and ``waived_cost`` more outside the box ``hard`` (only the
    start's or goal's row or column can lie there); times (1 + cost) within ``radius``
    cells behind the vehicle, ``back = (si, sj, cos, sin, radius, cost)`` (its heading;
    radius 0: off). The heuristic, weighted by ``hw`` (1: optimal), is the octile distance
    plus ``edge_cost`` for each band cell a path must still enter to reach a goal in the band
    (each step changes the depth outside ``inner`` by at most one), so a goal in the band
    does not flood the window (still admissible and consistent). Empty when there
    is no path (or ``max_exp`` expansions did not find it).
    """
    si, sj, gi, gj = ends
    i0, j0, nx, ny = window
    edge_cost = costs[2]
    goal_depth = _depth_outside(inner, gi, gj)
    g = np.full(nx * ny, np.inf)
    parent = np.full(nx * ny, -1, dtype=np.int64)
    closed = np.zeros(nx * ny, dtype=np.bool_)
    s = (si - i0) * ny + (sj - j0)
    goal = (gi - i0) * ny + (gj - j0)
    g[s] = 0.0
    heap = [(0.0, s)]
    expansions = 0
    # the 3 x 3 cells round the expanded one, read once: passable, log-odds, counts
    ok = np.zeros((3, 3), dtype=np.bool_)
    r_lo = np.zeros((3, 3))
    r_blk = np.zeros((3, 3), dtype=np.int64)
    r_near = np.zeros((3, 3), dtype=np.int64)
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        if u == goal:
            return _trace(parent, goal, i0, j0, ny)
        closed[u] = True
        expansions += 1
        if expansions > max_exp:
            break
        ui = u // ny + i0
        uj = u % ny + j0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                if di != 0 or dj != 0:
                    lo, nblk, nnear = _read(st, shift, ui + di, uj + dj)
                    r_lo[di + 1, dj + 1] = lo
                    r_blk[di + 1, dj + 1] = nblk
                    r_near[di + 1, dj + 1] = nnear
                    ok[di + 1, dj + 1] = _passable_read(
                        lo, nblk, thr, ui + di, uj + dj, ends, free_cells, relaxed
                    )
        for di in range(-1, 2):
            for dj in range(-1, 2):
                a = ui + di
                b = uj + dj
                if (di == 0 and dj == 0) or _outside((i0, j0, i0 + nx - 1, j0 + ny - 1), a, b):
                    continue
                v = (a - i0) * ny + (b - j0)
                diagonal = di != 0 and dj != 0
                # a diagonal step passes the two cells beside it
                if closed[v] or not ok[di + 1, dj + 1] or (
                    diagonal and not (ok[di + 1, 1] and ok[1, dj + 1])
                ):
                    continue
                cand = g[u] + _step_cost(
                    r_lo[di + 1, dj + 1], r_blk[di + 1, dj + 1], r_near[di + 1, dj + 1], costs,
                    inner, hard, back, a, b, diagonal,
                )  # fmt: skip
                if cand < g[v]:
                    g[v] = cand
                    parent[v] = u
                    # a goal in the edge band lies at least this many band steps away
                    band = max(goal_depth - _depth_outside(inner, a, b), 0)
                    h = _octile(a, b, gi, gj) + edge_cost * band
                    heapq.heappush(heap, (cand + hw * h, v))
    return np.empty((0, 2), dtype=np.int64)


@nb.njit(cache=True)
def _path_clear(st, shift, thr, path, k0, ends, free_cells, relaxed):  # type: ignore[no-untyped-def]
    """Every cell of ``path[k0:]`` still passable (see :func:`_passable`)."""
    for k in range(k0, path.shape[0]):
        if not _passable(st, shift, thr, path[k, 0], path[k, 1], ends, free_cells, relaxed):
            return False
    return True


@nb.njit(cache=True)
def _farthest_seen(st, shift, thr, cell, step, pn, pe, pts, ends, free_cells, relaxed):  # type: ignore[no-untyped-def]
    """Index of the last of ``pts`` (k, 2) metres the vehicle at (pn, pe) sees in a line.

    "Sees": every cell the straight segment crosses (sampled every ``step`` metres) is one
    the planner may enter (see :func:`_passable`), so a carrot in that direction does not
    point the vehicle across a wall or its margin. Searched from the last point back; -1
    when none is seen.
    """
    for k in range(pts.shape[0] - 1, -1, -1):
        dn = pts[k, 0] - pn
        de = pts[k, 1] - pe
        length = math.hypot(dn, de)
        n_s = int(length / step) + 1
        seen = True
        for s in range(1, n_s + 1):
            t = min(s * step, length) / max(length, 1e-9)
            i = int(math.floor((pn + t * dn) / cell))
            j = int(math.floor((pe + t * de) / cell))
            if (i != ends[0] or j != ends[1]) and not _passable(
                st, shift, thr, i, j, ends, free_cells, relaxed
            ):
                seen = False
                break
        if seen:
            return k
    return -1


@nb.njit(cache=True)
def _nearest_cell(path, k0, cell, pn, pe):  # type: ignore[no-untyped-def]
    """The cell of ``path[k0:k0 + 64]`` nearest (pn, pe): index and distance (m).

    The first such cell on a tie, as ``np.argmin``.
    """
    best, best_d = k0, math.inf
    for k in range(k0, min(path.shape[0], k0 + 64)):
        d = math.hypot((path[k, 0] + 0.5) * cell - pn, (path[k, 1] + 0.5) * cell - pe)
        if d < best_d:
            best, best_d = k, d
    return best, best_d


@nb.njit(cache=True)
def _along_path(path, k0, cell, carrot_m, gn, ge, pn, pe):  # type: ignore[no-untyped-def]
    """The point ``carrot_m`` along the path, and the index of the last path cell before it.

    The path runs from (pn, pe) through the centres of ``path[k0 + 1:]``. Short of
    ``carrot_m``: the leg's goal (gn, ge) when the path ends within the look-ahead, else the
    last centre looked at.
    """
    n = path.shape[0]
    need = int(math.ceil(carrot_m / cell)) + 2
    k1 = min(n, k0 + need + 1)
    an, ae = pn, pe
    walked = 0.0
    for k in range(k0 + 1, k1):
        bn = (path[k, 0] + 0.5) * cell
        be = (path[k, 1] + 0.5) * cell
        seg = math.hypot(bn - an, be - ae)
        if walked + seg >= carrot_m:
            t = (carrot_m - walked) / max(seg, 1e-9)
            return an + t * (bn - an), ae + t * (be - ae), k - 1
        walked += seg
        an, ae = bn, be
    if k0 + need + 1 >= n:
        return gn, ge, k1 - 1
    return an, ae, k1 - 1


@nb.njit(cache=True)
def _sight_carrot(  # type: ignore[no-untyped-def]
    path, k0, cell, carrot_m, gn, ge, pn, pe, sight, st, shift, thr, step, ends, free_cells,
    relaxed,
):  # fmt: skip
    """The carrot ``carrot_m`` along the path, turned to a direction the vehicle sees.

    With ``sight``, where the straight line to the point along the path (:func:`_along_path`)
    is not seen (:func:`_farthest_seen`: it crosses a wall or its margin, the path turns a
    corner), the carrot keeps its distance but moves to the direction of the farthest cell
    centre of ``path[k0 + 1:]`` up to that point the vehicle sees in a line (the nearest one
    when none is seen).
    """
    qn, qe, last = _along_path(path, k0, cell, carrot_m, gn, ge, pn, pe)
    if not sight:
        return qn, qe
    q = np.empty((1, 2))
    q[0, 0], q[0, 1] = qn, qe
    if _farthest_seen(st, shift, thr, cell, step, pn, pe, q, ends, free_cells, relaxed) == 0:
        return qn, qe
    n = path.shape[0]
    k1 = min(max(k0 + 2, min(last + 1, n)), n)
    pts = np.empty((max(k1 - k0 - 1, 0), 2))
    for r in range(pts.shape[0]):
        pts[r, 0] = (path[k0 + 1 + r, 0] + 0.5) * cell
        pts[r, 1] = (path[k0 + 1 + r, 1] + 0.5) * cell
    if pts.shape[0] == 0:
        an, ae = qn, qe
    else:
        k = _farthest_seen(st, shift, thr, cell, step, pn, pe, pts, ends, free_cells, relaxed)
        an, ae = pts[max(k, 0), 0], pts[max(k, 0), 1]
    dn, de = an - pn, ae - pe
    d = math.hypot(dn, de)
    if d < 1e-6:
        return qn, qe
    reach = math.hypot(qn - pn, qe - pe)
    return pn + reach * dn / d, pe + reach * de / d


@nb.njit(cache=True)
def _cells_window(st, shift, thr, i0, j0, nx, ny):  # type: ignore[no-untyped-def]
    """(nx, ny) int8 states of a window: -1 unknown, 0 seen free, 1 occupied."""
    keys, vals, lo, _, _, _ = st
    m = (1 << shift) - 1
    out = np.full((nx, ny), -1, dtype=np.int8)
    for a in range(nx):
        for b in range(ny):
            t = _find(keys, vals, (i0 + a) >> shift, (j0 + b) >> shift)
            if t < 0:
                continue
            v = lo[t, (i0 + a) & m, (j0 + b) & m]
            if v > thr:
                out[a, b] = 1
            elif v < 0.0:
                out[a, b] = 0
    return out


# --------------------------------------------------------------------------- classes
class OnboardMap:
    """The evidence grid of one vehicle (see the module docstring)."""

    def __init__(self, params: MapParams | None = None) -> None:
        self.params = params or MapParams()
        p = self.params
        self._fpar = p.floats()
        self._ipar = p.ints()
        self._shift = int(self._ipar[0])
        t = p.tile_cells
        self._keys = np.full(64, -1, dtype=np.int64)
        self._vals = np.zeros(64, dtype=np.int64)
        self._lo = np.zeros((16, t, t), dtype=np.float32)
        self._blk = np.zeros((16, t, t), dtype=np.int16)
        self._near = np.zeros((16, t, t), dtype=np.int16)
        self._meta = np.zeros(1, dtype=np.int64)
        self.scans = 0

    @property
    def _st(self) -> tuple[np.ndarray, ...]:
        """The store tuple the kernels take (arrays are replaced when they grow)."""
        return (self._keys, self._vals, self._lo, self._blk, self._near, self._meta)

    # -- storage
    @property
    def num_tiles(self) -> int:
        """Tiles allocated so far."""
        return int(self._meta[0])

    @property
    def memory_bytes(self) -> int:
        """Bytes the grid holds (tile arrays and hash table)."""
        return sum(a.nbytes for a in (self._keys, self._vals, self._lo, self._blk, self._near))

    def _room(self, tiles: int) -> None:
        """Make room for ``tiles`` more tiles (grow the arrays, rehash)."""
        need = self.num_tiles + tiles
        if need > self._lo.shape[0]:
            cap = max(2 * self._lo.shape[0], need)
            for name in ("_lo", "_blk", "_near"):
                old = getattr(self, name)
                new = np.zeros((cap,) + old.shape[1:], dtype=old.dtype)
                new[: old.shape[0]] = old
                setattr(self, name, new)
        if 2 * need > self._keys.size:
            size = self._keys.size
            while 2 * need > size:
                size *= 2
            old_k, old_v = self._keys, self._vals
            self._keys = np.full(size, -1, dtype=np.int64)
            self._vals = np.zeros(size, dtype=np.int64)
            _rehash(old_k, old_v, self._keys, self._vals)

    def _scan_tiles(self, range_max_m: float) -> int:
        p = self.params
        reach = range_max_m + (p.soft_cells + 1) * p.cell_m + p.join_m
        side = int(math.ceil(2.0 * reach / (p.tile_cells * p.cell_m))) + 2
        return side * side

    # -- updates
    def update(
        self,
        north_m: float,
        east_m: float,
        yaw_rad: float,
        ranges_m: np.ndarray,
        offsets_rad: np.ndarray,
        range_max_m: float,
    ) -> int:
        """One range-finder scan from the estimated pose. Returns the cells newly occupied.

        ``ranges_m`` (B,) metres at body-frame angles ``offsets_rad`` (B,); a reading of
        ``range_max_m`` is "no return" (free to the maximum range); NaN, negative or larger
        readings are no data (the beam is skipped).
        """
        if not (math.isfinite(north_m) and math.isfinite(east_m) and math.isfinite(yaw_rad)):
            return 0
        self._room(self._scan_tiles(float(range_max_m)))
        self.scans += 1
        return int(
            _update(
                self._st, self._fpar, self._ipar, float(north_m), float(east_m), float(yaw_rad),
                np.ascontiguousarray(ranges_m, dtype=np.float64),
                np.ascontiguousarray(offsets_rad, dtype=np.float64), float(range_max_m),
            )
        )  # fmt: skip

    def add_evidence(self, cells_ij: np.ndarray, logodds: np.ndarray) -> None:
        """Add log-odds to cells (k, 2) of global indices (a prior or a saved map)."""
        cells = np.asarray(cells_ij, dtype=np.int64).reshape(-1, 2)
        if cells.size == 0:
            return
        p = self.params
        t = p.tile_cells
        lo_t = np.unique(
            np.stack([(cells[:, 0] >> self._shift), cells[:, 1] >> self._shift], 1), axis=0
        )
        self._room(int(lo_t.shape[0]) * 9 + 16 * (1 + (p.soft_cells // t)))
        _seed(
            self._st, self._fpar, self._ipar,
            np.ascontiguousarray(cells[:, 0]), np.ascontiguousarray(cells[:, 1]),
            np.broadcast_to(np.asarray(logodds, dtype=np.float64), (cells.shape[0],)).copy(),
        )  # fmt: skip

    def add_prior(self, world: object, altitude_m: float) -> int:
        """Mark the cells of ``world``'s buildings taller than ``altitude_m`` as a prior.

        Each gets ``prior_logodds`` (occupied, but cleared by a few beams that see
        through it). Returns the number of cells marked.
        """
        from fdm.geodesic import OccupancyGrid
        from fdm.geometry import PackedIndex

        p = self.params
        segs = world.obstacle_segments(altitude_m)  # type: ignore[attr-defined]
        bounds = world.bounds_m  # type: ignore[attr-defined]
        n0 = math.floor(bounds[0] / p.cell_m) * p.cell_m
        e0 = math.floor(bounds[1] / p.cell_m) * p.cell_m
        grid = OccupancyGrid.build(
            PackedIndex.build([(segs, bounds)]), (n0, e0, bounds[2], bounds[3]),
            cell_m=p.cell_m, block_m=0.5 * p.cell_m,
        )  # fmt: skip
        ii, jj = np.nonzero(grid.blocked)
        base_i = int(round(n0 / p.cell_m))
        base_j = int(round(e0 / p.cell_m))
        cells = np.stack([ii + base_i, jj + base_j], axis=1)
        self.add_evidence(cells, np.full(cells.shape[0], p.prior_logodds))
        return int(cells.shape[0])

    # -- reading
    def cell_of(self, north_m: float, east_m: float) -> tuple[int, int]:
        """Global cell indices of a point."""
        c = self.params.cell_m
        return int(math.floor(north_m / c)), int(math.floor(east_m / c))

    def logodds(self, north_m: float, east_m: float) -> float:
        """Log-odds of the cell containing a point (0 where unknown)."""
        i, j = self.cell_of(north_m, east_m)
        return float(_read(self._st, self._shift, i, j)[0])

    def occupied(self, north_m: float, east_m: float) -> bool:
        """Whether the cell containing a point is known to be occupied."""
        return self.logodds(north_m, east_m) > self.params.occupied_logodds

    def blocked(self, north_m: float, east_m: float) -> bool:
        """Whether the cell containing a point is within the wall margin of an occupied one."""
        i, j = self.cell_of(north_m, east_m)
        return int(_read(self._st, self._shift, i, j)[1]) > 0

    def tiles(self) -> tuple[np.ndarray, np.ndarray]:
        """Allocated tiles: their (ti, tj) (k, 2) and log-odds (k, T, T), in allocation order."""
        used = self._keys >= 0
        keys, vals = self._keys[used], self._vals[used]
        order = np.argsort(vals)
        keys, vals = keys[order], vals[order]
        ti = (keys >> 31) - _KEY_OFFSET
        tj = (keys & ((1 << 31) - 1)) - _KEY_OFFSET
        return np.stack([ti, tj], axis=1), self._lo[vals].copy()

    def window(
        self, bounds_m: tuple[float, float, float, float]
    ) -> tuple[np.ndarray, float, float]:
        """Cell states over a box: ((nx, ny) int8 -1 unknown / 0 free / 1 occupied, n0_m, e0_m)."""
        c = self.params.cell_m
        i0, j0 = self.cell_of(bounds_m[0], bounds_m[1])
        i1, j1 = self.cell_of(bounds_m[2], bounds_m[3])
        nx, ny = max(1, i1 - i0 + 1), max(1, j1 - j0 + 1)
        states = _cells_window(self._st, self._shift, self._fpar[5], i0, j0, nx, ny)
        return states, i0 * c, j0 * c

    def extent_m(self) -> tuple[float, float, float, float] | None:
        """The box (north_min, east_min, north_max, east_max) of the allocated tiles."""
        if self.num_tiles == 0:
            return None
        tij, _ = self.tiles()
        span = self.params.tile_cells * self.params.cell_m
        return (
            float(tij[:, 0].min() * span), float(tij[:, 1].min() * span),
            float((tij[:, 0].max() + 1) * span), float((tij[:, 1].max() + 1) * span),
        )  # fmt: skip

    # -- files
    def save(self, path: str | Path) -> None:
        """Write the map (its parameters and the log-odds of every tile) as .npz, atomically."""
        from fdm.atomic import atomic_write

        tij, lo = self.tiles()
        params = np.array(sorted(asdict(self.params).items()), dtype=object).astype(str)
        fmt = np.array("uav-companion onboard map v1")
        atomic_write(
            path,
            lambda fh: np.savez_compressed(fh, format=fmt, tiles=tij, logodds=lo, params=params),
        )

    @classmethod
    def load(cls, path: str | Path, params: MapParams | None = None) -> OnboardMap:
        """A map saved by :meth:`save` (one-line ``UsageError`` for a bad file)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                fmt = str(z["format"])
                tij = np.asarray(z["tiles"], dtype=np.int64)
                lo = np.asarray(z["logodds"], dtype=np.float32)
                saved = {str(k): str(v) for k, v in z["params"]}
        except FileNotFoundError:
            raise UsageError(f"map file {path}: no such file") from None
        except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
            raise UsageError(
                f"map file {path}: not an onboard map ({type(exc).__name__})"
            ) from None
        params = params or MapParams()
        t = params.tile_cells
        if fmt != "uav-companion onboard map v1":
            raise UsageError(f"map file {path}: unknown format {fmt!r}")
        if (
            float(saved.get("cell_m", "nan")) != params.cell_m
            or int(saved.get("tile_cells", -1)) != t
        ):
            raise UsageError(
                f"map file {path}: cell {saved.get('cell_m')} m / tile {saved.get('tile_cells')}"
                f" does not match this map's {params.cell_m} m / {t}"
            )
        if tij.ndim != 2 or tij.shape[1:] != (2,) or lo.shape != (tij.shape[0], t, t):
            raise UsageError(f"map file {path}: tiles and log-odds do not match")
        if not np.all(np.isfinite(lo)):
            raise UsageError(f"map file {path}: non-finite log-odds")
        out = cls(params)
        a, b = np.nonzero(np.ones((t, t), dtype=bool))
        cells, vals = [], []
        for k in range(tij.shape[0]):
            nz = lo[k][a, b] != 0.0
            cells.append(np.stack([tij[k, 0] * t + a[nz], tij[k, 1] * t + b[nz]], axis=1))
            vals.append(lo[k][a, b][nz].astype(np.float64))
        if cells:
            out.add_evidence(np.concatenate(cells), np.concatenate(vals))
        return out


@nb.njit(cache=True)
def _rehash(old_k, old_v, keys, vals):  # type: ignore[no-untyped-def]
    mask = keys.size - 1
    for h0 in range(old_k.size):
        key = old_k[h0]
        if key == -1:
            continue
        ti = (key >> 31) - _KEY_OFFSET
        tj = (key & ((1 << 31) - 1)) - _KEY_OFFSET
        h = _slot(ti, tj, mask)
        while keys[h] != -1:
            h = (h + 1) & mask
        keys[h] = key
        vals[h] = old_v[h0]


class ExploreGuide:
    """Guidance on the onboard map: where the policy should aim, leg by leg.

    Feed every scan to :meth:`observe`, then ask :meth:`aim`. ``bounds_m`` (the mission's
    area, when known) bounds the planner; ``prior`` an :class:`OnboardMap` to start from
    (a prior map the sensors correct).
    """

    def __init__(
        self,
        goals_ne_m: list[tuple[float, float]] | tuple[tuple[float, float], ...],
        *,
        params: MapParams | None = None,
        bounds_m: tuple[float, float, float, float] | None = None,
        prior: OnboardMap | None = None,
    ) -> None:
        self.map = prior if prior is not None else OnboardMap(params)
        self.params = self.map.params
        self.goals = [(float(n), float(e)) for n, e in goals_ne_m]
        self.bounds_m = None if bounds_m is None else tuple(float(v) for v in bounds_m)
        self.path = np.empty((0, 2), dtype=np.int64)  # cells, start .. goal
        self.replans = 0
        self._leg = -1
        self._k = 0
        self._since = 0
        self._relaxed = False
        self.unsticks = 0
        self._track: list[tuple[float, float]] = []  # the last estimated positions
        self._unstick = 0  # decisions left of aiming along the freest beam
        self._beams: tuple[float, np.ndarray, np.ndarray] | None = None  # yaw, ranges, offsets
        self.aim_ne_m: tuple[float, float] | None = None  # the last point :meth:`aim` gave
        self._stuck_at: tuple[float, float] | None = None  # where it last got stuck
        self._stuck_again = False  # stuck there before: unstick away from the nearest wall

    def prime(self, offsets_rad: np.ndarray, range_max_m: float) -> None:
        """Fly a throwaway copy of this guide for a few decisions; this guide is untouched.

        The map's and the planner's numba kernels compile on their first call (seconds, or
        minutes on a loaded machine, when the on-disk cache is cold): a flight calls this on
        the ground so that no decision in the air waits for the compiler. The copy sees a
        wall ahead and does not move, so the planner, the carrot and stuck handling all run.
        """
        gn, ge = self.goals[0]
        b = self.bounds_m
        g = ExploreGuide([(gn, ge)], params=self.params,
                         bounds_m=None if b is None else (b[0], b[1], b[2], b[3]))  # fmt: skip
        off = np.asarray(offsets_rad, dtype=np.float64)
        ranges = np.full(off.shape, float(range_max_m))
        ranges[np.argmin(np.abs(off))] = 0.3 * float(range_max_m)  # something ahead
        n, e = gn - 2.0 * float(range_max_m), ge
        for _ in range(2 * self.params.stuck_decisions + 2):
            g.observe(n, e, 0.0, ranges, off, float(range_max_m))
            g.aim(0, n, e)
        # and grows its store, as a long flight does (the rehash kernel compiles too)
        g.map._room(g.map._keys.size)

    def observe(
        self, north_m: float, east_m: float, yaw_rad: float, ranges_m: np.ndarray,
        offsets_rad: np.ndarray, range_max_m: float,
    ) -> int:  # fmt: skip
        """One scan into the map (see :meth:`OnboardMap.update`); its beams are kept.

        The newest reading of every beam (NaN and bad readings keep the one before) is what
        :meth:`aim` turns to when the vehicle is stuck.
        """
        r = np.asarray(ranges_m, dtype=np.float64)
        ok = np.isfinite(r) & (r >= 0.0) & (r <= range_max_m)
        if self._beams is None or self._beams[1].shape != r.shape:
            last = np.full(r.shape, np.nan)
        else:
            last = self._beams[1]
        self._beams = (float(yaw_rad), np.where(ok, r, last),
                       np.asarray(offsets_rad, dtype=np.float64))  # fmt: skip
        return self.map.update(north_m, east_m, yaw_rad, ranges_m, offsets_rad, range_max_m)

    def seen_ranges(
        self, north_m: float, east_m: float, yaw_rad: float, ranges_m: np.ndarray,
        offsets_rad: np.ndarray, range_max_m: float,
    ) -> np.ndarray:  # fmt: skip
        """The scan ``ranges_m`` (B,) as the policy reads it (see :func:`policy_ranges`).

        The readings themselves without an area (``bounds_m`` None) or ``fence_beams``.
        """
        r = np.asarray(ranges_m, dtype=np.float64)
        if self.bounds_m is None or not self.params.fence_beams:
            return r
        return policy_ranges(
            r[None, :], np.array([north_m]), np.array([east_m]), np.array([yaw_rad]),
            offsets_rad, np.array([self.bounds_m]), range_max_m,
        )[0]  # fmt: skip

    def _area_box(self, margin_m: float) -> tuple[int, int, int, int]:
        """Cells (i_min, j_min, i_max, j_max) of the mission area less ``margin_m``.

        Without a mission area, a box no path reaches.
        """
        if self.bounds_m is None:
            big = 1 << 40
            return -big, -big, big, big
        b = self.bounds_m
        i0, j0 = self.map.cell_of(b[0] + margin_m, b[1] + margin_m)
        # the last cells lying wholly ``margin_m`` or more inside the far edges
        i1, j1 = self.map.cell_of(b[2] - margin_m - 1e-6, b[3] - margin_m - 1e-6)
        return i0, j0, i1, j1

    def _window(
        self, si: int, sj: int, gi: int, gj: int, pad_cells: int
    ) -> tuple[int, int, int, int]:
        """The planning window (i0, j0, nx, ny): around start and goal, inside the area.

        The mission area less ``bounds_hard_m`` bounds it (the start's and goal's cells are
        always in); the band out to ``bounds_margin_m`` is in, at ``edge_cost``.
        """
        i0, i1 = min(si, gi) - pad_cells, max(si, gi) + pad_cells
        j0, j1 = min(sj, gj) - pad_cells, max(sj, gj) + pad_cells
        if self.bounds_m is not None:
            b0, b1, b2, b3 = self._area_box(self.params.bounds_hard_m)
            i0, j0 = max(i0, min(b0, si, gi)), max(j0, min(b1, sj, gj))
            i1, j1 = min(i1, max(b2, si, gi)), min(j1, max(b3, sj, gj))
        return i0, j0, i1 - i0 + 1, j1 - j0 + 1

    def _astar(self, si: int, sj: int, gi: int, gj: int, pad_m: float, relaxed: bool) -> np.ndarray:
        p, m = self.params, self.map
        i0, j0, nx, ny = self._window(si, sj, gi, gj, int(math.ceil(pad_m / p.cell_m)))
        return _astar(
            m._st, m._shift, m._fpar[5], (p.soft_cost, p.waived_cost, p.edge_cost, p.unknown_cost),
            p.heuristic_weight, (si, sj, gi, gj), (i0, j0, nx, ny),
            self._area_box(p.bounds_margin_m), self._area_box(p.bounds_hard_m),
            self._behind(si, sj), p.end_free_cells, relaxed, p.max_expansions,
        )  # fmt: skip

    def _behind(self, si: int, sj: int) -> tuple[float, float, float, float, float, float]:
        """The planner's cells behind the vehicle: (start cell, heading, radius cells, cost).

        Within ``behind_m`` of the vehicle and behind it (its last scan's heading), a step
        costs ``behind_cost`` more: a replan turns the vehicle round (which it cannot do in
        a narrow street or an edge strip) only where that is clearly the shorter way.
        Radius 0 (off) before the first scan.
        """
        p = self.params
        if self._beams is None or p.behind_m <= 0.0:
            return 0.0, 0.0, 1.0, 0.0, 0.0, 0.0
        yaw = self._beams[0]
        return (float(si), float(sj), math.cos(yaw), math.sin(yaw), p.behind_m / p.cell_m,
                p.behind_cost)  # fmt: skip

    def _plan(self, si: int, sj: int, gi: int, gj: int) -> tuple[np.ndarray, bool]:
        """A path and whether it needed the relaxed margin (empty if none was found).

        With the wall margin, in the window and then in one four times as wide; only where
        the map (perhaps a noisy wall) leaves no way, with the margin as a cost
        (``waived_cost``) instead.
        """
        pad = self.params.pad_m
        for pad_m, relaxed in ((pad, False), (4 * pad, False), (pad, True), (4 * pad, True)):
            path = self._astar(si, sj, gi, gj, pad_m, relaxed)
            if path.shape[0]:
                return path, relaxed
        return path, True

    def aim(self, leg: int, north_m: float, east_m: float) -> tuple[float, float]:
        """The point the policy should head for on leg ``leg`` from its estimated position."""
        p, m = self.params, self.map
        leg = min(max(int(leg), 0), len(self.goals) - 1)
        gn, ge = self.goals[leg]
        si, sj = m.cell_of(north_m, east_m)
        gi, gj = m.cell_of(gn, ge)
        self._since += 1
        if leg != self._leg:
            replan = True
        elif self.path.shape[0] == 0:
            replan = self._since >= p.retry_decisions  # none found: retry now and then
        else:
            self._k, dev = self._nearest(north_m, east_m)
            replan = (
                dev > p.deviate_m
                or (p.replan_every > 0 and self._since >= p.replan_every)
                or not _path_clear(
                    m._st,
                    m._shift,
                    m._fpar[5],
                    self.path,
                    self._k,
                    (si, sj, gi, gj),
                    p.end_free_cells,
                    self._relaxed,
                )  # fmt: skip
            )
        stuck = self._stuck(leg, north_m, east_m)
        if replan or stuck:
            self._leg = leg
            self._since = 0
            self.replans += 1
            self.path, self._relaxed = self._plan(si, sj, gi, gj)
            self._k = 0
        aim = (gn, ge) if self.path.shape[0] == 0 else self._carrot(north_m, east_m)
        if self._unstick > 0:  # no way known: aim at the destination itself (above)
            self._unstick -= 1
            aim = self._freest(north_m, east_m, aim)
        self.aim_ne_m = aim
        return aim

    def _stuck(self, leg: int, north_m: float, east_m: float) -> bool:
        """Whether the vehicle just got stuck (and so starts unsticking).

        Stuck: it moved less than ``stuck_m`` in the last ``stuck_decisions`` decisions of
        this leg (the collision limiter holding it in front of a wall the actor does not
        turn from). Starts ``unstick_decisions`` of aiming along the freest beam (see
        :meth:`_freest`).
        """
        p = self.params
        if leg != self._leg:
            self._track.clear()
        self._track.append((float(north_m), float(east_m)))
        if p.stuck_decisions <= 0 or len(self._track) <= p.stuck_decisions:
            return False
        del self._track[: -p.stuck_decisions - 1]
        n0, e0 = self._track[0]
        if self._unstick > 0 or math.hypot(north_m - n0, east_m - e0) >= p.stuck_m:
            return False
        self._unstick = p.unstick_decisions
        self.unsticks += 1
        self._track.clear()
        last = self._stuck_at
        again = last is not None and math.hypot(north_m - last[0], east_m - last[1]) < p.stuck_m
        self._stuck_again = again and not self._stuck_again  # every second time in one place
        self._stuck_at = (float(north_m), float(east_m))
        return True

    def _freest(
        self, north_m: float, east_m: float, aim: tuple[float, float]
    ) -> tuple[float, float]:
        """The carrot moved to the direction of the freest beam of the last scan.

        Of the beams that see at least half as far as the farthest, the one nearest the
        direction of ``aim``; at ``aim``'s distance. ``aim`` itself when no beam is known.
        Stuck a second time in one place (the freest beam did not free it: the limiter
        holds the vehicle at a wall's end), with ``unstick_away``: straight away from the
        nearest return instead, and the time after that the freest beam again.
        """
        if self._beams is None or not np.any(np.isfinite(self._beams[1])):
            return aim
        yaw, r, off = self._beams
        reach = max(math.hypot(aim[0] - north_m, aim[1] - east_m), self.params.cell_m)
        want = math.atan2(aim[1] - east_m, aim[0] - north_m)
        ang = yaw + off
        if self._stuck_again and self.params.unstick_away:
            b = int(np.argmin(np.where(np.isfinite(r), r, np.inf)))
            away = ang[b] + math.pi
            return north_m + reach * math.cos(away), east_m + reach * math.sin(away)
        diff = np.abs(wrap_pi(ang - want))
        rr = np.where(np.isfinite(r), r, -1.0)
        cand = rr >= 0.5 * rr.max()
        b = int(np.argmin(np.where(cand, diff, np.inf)))
        return north_m + reach * math.cos(ang[b]), east_m + reach * math.sin(ang[b])

    def _nearest(self, north_m: float, east_m: float) -> tuple[int, float]:
        """Index of the path cell nearest the vehicle (searched ahead of the last one)."""
        k, d = _nearest_cell(self.path, self._k, self.params.cell_m, north_m, east_m)
        return int(k), float(d)

    def _carrot(self, north_m: float, east_m: float) -> tuple[float, float]:
        """The carrot: ``carrot_m`` along the path, turned to a direction the vehicle sees.

        Where the straight line to the point ``carrot_m`` along the path crosses a wall or
        its margin on the map (the path turns a corner), the carrot keeps its distance but
        moves to the direction of the farthest path point the vehicle sees in a line
        (``sight_carrot``): the actor, which heads for its goal input, is not pointed across
        the corner (where the collision limiter would hold it in front of the wall). One
        numba kernel (:func:`_sight_carrot`): it runs at every decision of every lane.
        """
        p, m = self.params, self.map
        si, sj = m.cell_of(north_m, east_m)
        gn, ge = self.goals[self._leg]
        gi, gj = m.cell_of(gn, ge)
        qn, qe = _sight_carrot(
            self.path, self._k, p.cell_m, p.carrot_m, gn, ge, float(north_m), float(east_m),
            p.sight_carrot, m._st, m._shift, m._fpar[5], p.sight_step_cells * p.cell_m,
            (si, sj, gi, gj), p.end_free_cells, self._relaxed,
        )  # fmt: skip
        return float(qn), float(qe)

    def snapshot(self, bounds_m: tuple[float, float, float, float]) -> dict[str, Any]:
        """The map over ``bounds_m`` and the last path, for drawing (see ``plot_onboard_map``)."""
        cells, n0, e0 = self.map.window(bounds_m)
        return {
            "cells": cells, "north0_m": n0, "east0_m": e0, "cell_m": self.params.cell_m,
            "path_ne_m": self.path_m(),
        }  # fmt: skip

    def path_m(self) -> np.ndarray:
        """The last planned path, (k, 2) north/east metres of cell centres."""
        return (self.path.astype(np.float64) + 0.5) * self.params.cell_m
