"""Exact ray casting and proximity queries on building walls, with a uniform-grid index.

Frames and units
----------------
Everything is in the world's local frame in metres: ``north_m`` (first coordinate) and
``east_m`` (second). Headings are radians clockwise from north, so a beam at heading
``psi`` points along ``(cos psi, sin psi)`` in (north, east). Walls are line segments
``[n0, e0, n1, e1]`` (the rows of ``World.obstacle_segments``); in 3-D every wall also
carries its building's height and buildings are prisms from the ground to that height.

Index
-----
``ObstacleIndex.build`` lays a uniform grid over a world (its bounds and every segment,
padded by one cell); each cell lists every segment whose exact traversal touches the
cell (grown by ``_CELL_PAD_M``), stored as CSR arrays ``cell_start``/``cell_items``.
``PackedIndex`` concatenates the grids of several worlds so one call serves agents that
fly in different cities; every query takes ``world_idx`` (N,) naming each agent's world.
A single world is a pack of one.

Exactness
---------
Queries are exact up to floating-point rounding (not rasterised): a beam walks the grid
cells it crosses (Amanatides-Woo DDA) and intersects every segment listed in each cell,
stopping once the nearest hit lies within the cells already walked. Each cell also
stores a lower bound on its distance to the nearest wall (a Chebyshev distance transform
of the occupied cells), and a beam in an empty cell jumps that far at once; this skips
only space proven free, so it changes speed, not results. A beam that grazes a corner
hits at the corner's distance; a beam along a wall's line hits the nearest endpoint
(distance 0 if it starts on the wall). Tolerances: segment parameter ``_S_EPS``
(relative), behind-origin ``_T_EPS_M``, parallel test ``_PAR_EPS`` (sine of the angle),
collinear offset ``_COL_EPS_M``.

3-D
---
``PackedIndex3D`` indexes every wall with its building's height and every footprint (by
bounding box); ``cast_rays_3d`` walks the same grid along the beam's horizontal track
and reports the first wall below its building's height, roof (point-in-footprint test
where a descending beam reaches the roof height) or the ground.

Threads
-------
Queries over at least ``PARALLEL_MIN_AGENTS`` agents run numba ``prange`` over agents
on ``numba.get_num_threads()`` threads (set it with ``numba.set_num_threads``; on a
machine shared with other busy processes one thread can be faster); smaller batches run
on one thread. Results do not depend on the thread count.

``cast_rays_reference`` is a brute-force numpy implementation kept for the tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, overload

import numba as nb
import numpy as np

from fdm.errors import UsageError

#: Cells are grown by this much when listing segments, so hits on cell borders are found.
_CELL_PAD_M = 1e-6
#: Tolerance on the segment parameter s in [0, 1] (corner grazes count as hits).
_S_EPS = 1e-9
#: A hit this far behind the beam's origin (rounding) still counts, at distance 0.
_T_EPS_M = 1e-9
#: Beams whose angle to a wall has |sine| below this are treated as parallel to it.
_PAR_EPS = 1e-10
#: A parallel beam within this distance of a wall's line runs along the wall.
_COL_EPS_M = 1e-9
#: Upper bound on the number of grid cells of one world (the cell grows beyond it).
_MAX_CELLS_PER_WORLD = 4_000_000


# --------------------------------------------------------------------------------------
# angles
# --------------------------------------------------------------------------------------


def _wrap_pi(angle_rad):  # type: ignore[no-untyped-def]
    """The one wrap formula: (a + pi) mod 2 pi - pi, with a floored modulo."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


#: :func:`wrap_pi` inside numba kernels (a scalar): the same formula, compiled and inlined.
wrap_pi_nb = nb.njit(cache=True, inline="always")(_wrap_pi)


@overload
def wrap_pi(angle_rad: float) -> float: ...
@overload
def wrap_pi(angle_rad: np.ndarray) -> np.ndarray: ...
def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Angles in radians wrapped to [-pi, pi) (headings: clockwise from north).

    A float gives a float; anything else an array of float64. Numba kernels call
    :data:`wrap_pi_nb`, the same arithmetic.
    """
    if isinstance(angle_rad, float):
        return float(_wrap_pi(angle_rad))
    return _wrap_pi(np.asarray(angle_rad, dtype=np.float64))  # type: ignore[no-any-return]


# --------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------


@nb.njit(cache=True, fastmath=False, inline="always")
def _ray_segment(pn, pe, dn, de, an, ae, bn, be):  # type: ignore[no-untyped-def]
    """Distance t >= 0 along the unit ray p + t d to segment ab, inf if it misses."""
    qn = bn - an
    qe = be - ae
    wn = an - pn
    we = ae - pe
    denom = dn * qe - de * qn
    if denom * denom > _PAR_EPS * _PAR_EPS * (qn * qn + qe * qe):
        inv = 1.0 / denom
        t = (wn * qe - we * qn) * inv
        if t < -_T_EPS_M:
            return np.inf
        s = (wn * de - we * dn) * inv
        if s < -_S_EPS or s > 1.0 + _S_EPS:
            return np.inf
        return max(t, 0.0)
    # parallel (or a degenerate point segment): only a collinear wall can be hit
    off = wn * de - we * dn
    if abs(off) > _COL_EPS_M:
        return np.inf
    ta = wn * dn + we * de
    tb = (bn - pn) * dn + (be - pe) * de
    lo = min(ta, tb)
    hi = max(ta, tb)
    if hi < 0.0:
        return np.inf
    if lo <= 0.0:
        return 0.0
    return lo


@nb.njit(cache=True, fastmath=False, inline="always")
def _point_segment_dist(pn, pe, an, ae, bn, be):  # type: ignore[no-untyped-def]
    """Euclidean distance from point p to segment ab."""
    qn = bn - an
    qe = be - ae
    l2 = qn * qn + qe * qe
    u = 0.0
    if l2 > 0.0:
        u = ((pn - an) * qn + (pe - ae) * qe) / l2
        u = min(1.0, max(0.0, u))
    dn = an + u * qn - pn
    de = ae + u * qe - pe
    return np.sqrt(dn * dn + de * de)


@nb.njit(cache=True, fastmath=False, inline="always")
def _seg_cell_range(sn0, se0, sn1, se1, gx0, gy0, cell):  # type: ignore[no-untyped-def]
    """Unclamped cell index range (i0, i1, j0, j1) of the segment's padded bounding box."""
    pad = _CELL_PAD_M
    inv = 1.0 / cell
    i0 = int(np.floor((min(sn0, sn1) - gx0 - pad) * inv))
    i1 = int(np.floor((max(sn0, sn1) - gx0 + pad) * inv))
    j0 = int(np.floor((min(se0, se1) - gy0 - pad) * inv))
    j1 = int(np.floor((max(se0, se1) - gy0 + pad) * inv))
    return i0, i1, j0, j1


@nb.njit(cache=True, fastmath=False, inline="always")
def _segment_cells(sn0, se0, sn1, se1, gx0, gy0, cell, nx, ny, out, o):  # type: ignore[no-untyped-def]
    """Write the (ix*ny + iy) cells the segment touches into ``out[o:]``; return the count.

    A cell is touched when the segment meets
    the cell box grown by ``_CELL_PAD_M`` (bounding-box overlap plus a separating-axis
    test on the segment's normal).
    """
    pad = _CELL_PAD_M
    i0, i1, j0, j1 = _seg_cell_range(sn0, se0, sn1, se1, gx0, gy0, cell)
    i0 = max(0, i0)
    i1 = min(nx - 1, i1)
    j0 = max(0, j0)
    j1 = min(ny - 1, j1)
    k = 0
    if i0 == i1 or j0 == j1:
        # a one-cell-wide strip: the segment runs through every cell of it
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                out[o + k] = i * ny + j
                k += 1
        return k
    qn = sn1 - sn0
    qe = se1 - se0
    for i in range(i0, i1 + 1):
        bn0 = i * cell - pad + gx0 - sn0
        bn1 = (i + 1) * cell + pad + gx0 - sn0
        for j in range(j0, j1 + 1):
            be0 = j * cell - pad + gy0 - se0
            be1 = (j + 1) * cell + pad + gy0 - se0
            c00 = qn * be0 - qe * bn0
            c01 = qn * be1 - qe * bn0
            c10 = qn * be0 - qe * bn1
            c11 = qn * be1 - qe * bn1
            if (c00 > 0 and c01 > 0 and c10 > 0 and c11 > 0) or (
                c00 < 0 and c01 < 0 and c10 < 0 and c11 < 0
            ):
                continue
            out[o + k] = i * ny + j
            k += 1
    return k


@nb.njit(cache=True, fastmath=False, parallel=True)
def _build_csr(seg, seg_world, world_seg0, gx0, gy0, cell, nx, ny, cell_base, total_cells):  # type: ignore[no-untyped-def]
    """CSR (cell_start, cell_items, cell_segments) of the segments touching each cell.

    World ``w`` owns segments ``world_seg0[w]:world_seg0[w + 1]`` and cells
    ``cell_base[w]:cell_base[w] + nx[w] * ny[w]``, so worlds are processed in parallel.
    """
    m = seg.shape[0]
    nw = nx.shape[0]
    # upper bound on each segment's cells: its bounding-box cells
    upper = np.empty(m + 1, dtype=np.int64)
    upper[0] = 0
    for s in nb.prange(m):
        w = seg_world[s]
        # the same (unclamped) range _segment_cells clamps, so this is an upper bound
        i0, i1, j0, j1 = _seg_cell_range(
            seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3], gx0[w], gy0[w], cell[w]
        )
        upper[s + 1] = (i1 - i0 + 1) * (j1 - j0 + 1)
    offset = np.cumsum(upper)
    pair_cell = np.empty(offset[m], dtype=np.int64)
    got = np.empty(m, dtype=np.int64)
    for s in nb.prange(m):
        w = seg_world[s]
        o = offset[s]
        k = _segment_cells(
            seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3], gx0[w], gy0[w], cell[w], nx[w], ny[w],
            pair_cell, o,
        )  # fmt: skip
        got[s] = k
        for q in range(o, o + k):
            pair_cell[q] += cell_base[w]
    counts = np.zeros(total_cells + 1, dtype=np.int64)
    for w in nb.prange(nw):
        for s in range(world_seg0[w], world_seg0[w + 1]):
            for q in range(offset[s], offset[s] + got[s]):
                counts[pair_cell[q] + 1] += 1
    cell_start = np.cumsum(counts)
    items = np.empty(cell_start[total_cells], dtype=np.int32)
    cseg = np.empty((cell_start[total_cells], 4), dtype=np.float64)
    for w in nb.prange(nw):
        b0 = cell_base[w]
        cursor = cell_start[b0 : b0 + nx[w] * ny[w]].copy()
        for s in range(world_seg0[w], world_seg0[w + 1]):
            for q in range(offset[s], offset[s] + got[s]):
                c = pair_cell[q] - b0
                pos = cursor[c]
                cursor[c] += 1
                items[pos] = s
                for j in range(4):
                    cseg[pos, j] = seg[s, j]
    return cell_start, items, cseg


_build_csr_serial = nb.njit(cache=True, fastmath=False)(_build_csr.py_func)


@nb.njit(cache=True, fastmath=False)
def _cell_clearance(cell_start, cell, nx, ny, cell_base):  # type: ignore[no-untyped-def]
    """Free distance around every cell (inf in a world without walls).

    It is (k - 1) * cell_m with k the Chebyshev distance in cells to the nearest cell
    that lists a segment. Every point closer than that to any point of the cell is
    free of walls, so a beam may jump that far without testing anything.
    """
    out = np.empty(cell_start.shape[0] - 1, dtype=np.float64)
    big = 1 << 40
    for w in range(nx.shape[0]):
        mx = nx[w]
        my = ny[w]
        b = cell_base[w]
        d = np.empty((mx, my), dtype=np.int64)
        for i in range(mx):
            for j in range(my):
                c = b + i * my + j
                d[i, j] = 0 if cell_start[c + 1] > cell_start[c] else big
        for i in range(mx):  # forward chamfer pass (8-neighbourhood, unit weights)
            for j in range(my):
                v = d[i, j]
                if i > 0:
                    v = min(v, d[i - 1, j] + 1)
                    if j > 0:
                        v = min(v, d[i - 1, j - 1] + 1)
                    if j < my - 1:
                        v = min(v, d[i - 1, j + 1] + 1)
                if j > 0:
                    v = min(v, d[i, j - 1] + 1)
                d[i, j] = v
        for i in range(mx - 1, -1, -1):  # backward pass
            for j in range(my - 1, -1, -1):
                v = d[i, j]
                if i < mx - 1:
                    v = min(v, d[i + 1, j] + 1)
                    if j > 0:
                        v = min(v, d[i + 1, j - 1] + 1)
                    if j < my - 1:
                        v = min(v, d[i + 1, j + 1] + 1)
                if j < my - 1:
                    v = min(v, d[i, j + 1] + 1)
                d[i, j] = v
        for i in range(mx):
            for j in range(my):
                k = d[i, j]
                c = b + i * my + j
                if k >= big // 2:
                    out[c] = np.inf
                else:
                    out[c] = max(0, k - 1) * cell[w]
    return out


@nb.njit(cache=True, fastmath=False, inline="always")
def _clip_to_grid(rn, re, dn, de, t_max, nx, ny, cell):  # type: ignore[no-untyped-def]
    """Where the ray ``(rn, re) + t (dn, de)``, t in [0, t_max], is over the grid (slab test).

    Grid-relative origin, unit horizontal direction. Returns ``(t0, t1, inv_n, inv_e)``:
    the ray is inside for t in [t0, t1] (none if ``t0 > t1``); ``inv_*`` are 1/d (inf for
    a zero component), which the DDA walk reuses.
    """
    t0 = 0.0
    t1 = t_max
    inv_n = np.inf
    inv_e = np.inf
    if dn != 0.0:
        inv_n = 1.0 / dn
        ta = -rn * inv_n
        tb = (nx * cell - rn) * inv_n
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif rn < 0.0 or rn > nx * cell:
        t1 = -1.0
    if de != 0.0:
        inv_e = 1.0 / de
        ta = -re * inv_e
        tb = (ny * cell - re) * inv_e
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    elif re < 0.0 or re > ny * cell:
        t1 = -1.0
    return t0, t1, inv_n, inv_e


@nb.njit(cache=True, fastmath=False, inline="always")
def _dda_start(rn, re, dn, de, t0, inv_n, inv_e, cell, nx, ny):  # type: ignore[no-untyped-def]
    """The grid walk's start (Amanatides-Woo) for a beam entering the grid at ``t0``.

    (ix, iy) the first cell, (sx, sy) the steps, (tx, ty) the distances at which the beam
    leaves that cell along each axis (inf along an axis it does not move on). Shared by
    the 2-D and the 3-D traversal.
    """
    ix = min(nx - 1, max(0, int(np.floor((rn + t0 * dn) / cell))))
    iy = min(ny - 1, max(0, int(np.floor((re + t0 * de) / cell))))
    sx = 1 if dn > 0.0 else -1
    sy = 1 if de > 0.0 else -1
    tx = np.inf
    if dn != 0.0:
        tx = ((ix + (1 if dn > 0.0 else 0)) * cell - rn) * inv_n
    ty = np.inf
    if de != 0.0:
        ty = ((iy + (1 if de > 0.0 else 0)) * cell - re) * inv_e
    return ix, iy, sx, sy, tx, ty


@nb.njit(cache=True, fastmath=False, inline="always")
def _dda_reenter(rn, re, dn, de, t_cur, inv_n, inv_e, cell, nx, ny, tx, ty):  # type: ignore[no-untyped-def]
    """The cell at ``t_cur`` along the beam after a jump, and where it leaves that cell.

    ``tx`` / ``ty`` stay as they are along an axis the beam does not move on. Shared by
    the 2-D and the 3-D traversal.
    """
    ix = min(nx - 1, max(0, int(np.floor((rn + t_cur * dn) / cell))))
    iy = min(ny - 1, max(0, int(np.floor((re + t_cur * de) / cell))))
    if dn != 0.0:
        tx = ((ix + (1 if dn > 0.0 else 0)) * cell - rn) * inv_n
    if de != 0.0:
        ty = ((iy + (1 if de > 0.0 else 0)) * cell - re) * inv_e
    return ix, iy, tx, ty


@nb.njit(cache=True, fastmath=False, inline="always")
def _dda_next(ix, iy, sx, sy, tx, ty, rn, re, dn, de, inv_n, inv_e, cell, nx, ny):  # type: ignore[no-untyped-def]
    """Step into the next cell along the beam; the last entry False once it left the grid.

    Shared by the 2-D and the 3-D traversal.
    """
    if tx <= ty:
        ix += sx
        if ix < 0 or ix >= nx:
            return ix, iy, tx, ty, False
        tx = ((ix + (1 if dn > 0.0 else 0)) * cell - rn) * inv_n
    else:
        iy += sy
        if iy < 0 or iy >= ny:
            return ix, iy, tx, ty, False
        ty = ((iy + (1 if de > 0.0 else 0)) * cell - re) * inv_e
    return ix, iy, tx, ty, True


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_one(pn, pe, dn, de, t_max, cseg, cell_start, clear, gx0, gy0, cell, nx, ny, base):  # type: ignore[no-untyped-def]
    """Distance to the first wall along a unit ray within ``t_max``; inf if none.

    ``cseg`` holds the segments of every cell back to back (``cell_start`` CSR).
    """
    rn = pn - gx0
    re = pe - gy0
    t0, t1, inv_n, inv_e = _clip_to_grid(rn, re, dn, de, t_max, nx, ny, cell)
    if t0 > t1:
        return np.inf
    ix, iy, sx, sy, tx, ty = _dda_start(rn, re, dn, de, t0, inv_n, inv_e, cell, nx, ny)
    best = np.inf
    t_cur = t0
    while True:
        c = base + ix * ny + iy
        free = clear[c]
        if free > 0.0:
            # no wall within ``free`` of this cell: jump along the beam
            t_cur += free
            if t_cur >= t1:
                break
            ix, iy, tx, ty = _dda_reenter(rn, re, dn, de, t_cur, inv_n, inv_e, cell, nx, ny, tx, ty)
            continue
        for q in range(cell_start[c], cell_start[c + 1]):
            t = _ray_segment(pn, pe, dn, de, cseg[q, 0], cseg[q, 1], cseg[q, 2], cseg[q, 3])
            if t < best:
                best = t
        t_exit = min(tx, ty)
        if best <= t_exit or t_exit >= t1:
            break
        t_cur = t_exit
        ix, iy, tx, ty, inside = _dda_next(
            ix, iy, sx, sy, tx, ty, rn, re, dn, de, inv_n, inv_e, cell, nx, ny
        )
        if not inside:
            break
    if best > t_max:
        return np.inf
    return best


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_in_world(pn, pe, dn, de, t_max, w, grid):  # type: ignore[no-untyped-def]
    """:func:`_cast_one` in world ``w`` of the packed 2-D index ``grid``."""
    cseg, cell_start, clear, gx0, gy0, cell, nx, ny, base = grid
    return _cast_one(
        pn, pe, dn, de, t_max, cseg, cell_start, clear,
        gx0[w], gy0[w], cell[w], nx[w], ny[w], base[w],
    )  # fmt: skip


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_rays_agent(i, out, world_idx, pn, pe, yaw, offsets, max_range, grid):  # type: ignore[no-untyped-def]
    w = world_idx[i]
    cy = np.cos(yaw[i])
    sy = np.sin(yaw[i])
    for k in range(offsets.shape[0]):
        # heading yaw + offset by rotating the beam's offset direction (no trig per beam)
        co = offsets[k, 0]
        so = offsets[k, 1]
        t = _cast_in_world(pn[i], pe[i], cy * co - sy * so, sy * co + cy * so, max_range, w, grid)
        out[i, k] = t if t < max_range else max_range


@nb.njit(cache=True, fastmath=False, inline="always")
def _crosses_agent(i, out, world_idx, n0, e0, n1, e1, grid):  # type: ignore[no-untyped-def]
    w = world_idx[i]
    dn = n1[i] - n0[i]
    de = e1[i] - e0[i]
    length = np.sqrt(dn * dn + de * de)
    out[i] = False
    if length > 0.0:
        t = _cast_in_world(n0[i], e0[i], dn / length, de / length, length + _T_EPS_M, w, grid)
        out[i] = t <= length + _T_EPS_M  # ending exactly on a wall counts


@nb.njit(cache=True, fastmath=False, inline="always")
def _nearest_agent(i, out, world_idx, pn, pe, radius, grid):  # type: ignore[no-untyped-def]
    cseg, cell_start, clear, gx0, gy0, cell, nx, ny, base = grid
    w = world_idx[i]
    c_m = cell[w]
    rn = pn[i] - gx0[w]
    re = pe[i] - gy0[w]
    if not (abs(rn) < 1e15 and abs(re) < 1e15):
        out[i] = np.nan if rn != rn or re != re else radius
        return
    cx = int(np.floor(rn / c_m))
    cy = int(np.floor(re / c_m))
    best = radius
    if cx >= 0 and cx < nx[w] and cy >= 0 and cy < ny[w]:
        if clear[base[w] + cx * ny[w] + cy] >= radius:
            out[i] = radius
            return
    ring_max = int(np.ceil(radius / c_m)) + 1
    for ring in range(ring_max + 1):
        for ix in range(cx - ring, cx + ring + 1):
            if ix < 0 or ix >= nx[w]:
                continue
            # the first and last row of the ring are full, the others only their ends
            step = 1 if (ix == cx - ring or ix == cx + ring) else 2 * ring
            iy = cy - ring
            while iy <= cy + ring:
                if iy >= 0 and iy < ny[w]:
                    c = base[w] + ix * ny[w] + iy
                    for q in range(cell_start[c], cell_start[c + 1]):
                        d = _point_segment_dist(
                            pn[i], pe[i], cseg[q, 0], cseg[q, 1], cseg[q, 2], cseg[q, 3]
                        )
                        if d < best:
                            best = d
                iy += step
        # every cell outside this ring lies at least this far from the point
        lo_n = rn - (cx - ring) * c_m
        hi_n = (cx + ring + 1) * c_m - rn
        lo_e = re - (cy - ring) * c_m
        hi_e = (cy + ring + 1) * c_m - re
        if best <= min(min(lo_n, hi_n), min(lo_e, hi_e)):
            break
    out[i] = best


@nb.njit(cache=True, fastmath=False, inline="always")
def _inside_agent(i, out, world_idx, pn, pe, grid):  # type: ignore[no-untyped-def]
    """Even-odd count of walls crossed by a beam due north to the grid's edge."""
    cseg, cell_start, clear, gx0, gy0, cell, nx, ny, base = grid
    w = world_idx[i]
    c_m = cell[w]
    rn = pn[i] - gx0[w]
    re = pe[i] - gy0[w]
    out[i] = False
    if not (rn >= 0.0 and re >= 0.0 and rn < nx[w] * c_m and re < ny[w] * c_m):
        return  # off the grid (or NaN): no footprint there
    cx = int(np.floor(rn / c_m))
    cy = int(np.floor(re / c_m))
    count = 0
    for ix in range(cx, nx[w]):
        c = base[w] + ix * ny[w] + cy
        for q in range(cell_start[c], cell_start[c + 1]):
            an = cseg[q, 0]
            ae = cseg[q, 1]
            bn = cseg[q, 2]
            be = cseg[q, 3]
            if (ae > pe[i]) == (be > pe[i]):
                continue
            xn = an + (pe[i] - ae) * (bn - an) / (be - ae)
            if xn <= pn[i]:
                continue
            # count each wall once: in the cell of the crossing point
            row = min(nx[w] - 1, max(0, int(np.floor((xn - gx0[w]) / c_m))))
            if row == ix:
                count += 1
    out[i] = (count & 1) == 1


@nb.njit(cache=True, fastmath=False, parallel=True)
def _cast_rays_par(out, world_idx, pn, pe, yaw, offsets, max_range, grid):  # type: ignore[no-untyped-def]
    for i in nb.prange(pn.shape[0]):
        _cast_rays_agent(i, out, world_idx, pn, pe, yaw, offsets, max_range, grid)


@nb.njit(cache=True, fastmath=False)
def _cast_rays_ser(out, world_idx, pn, pe, yaw, offsets, max_range, grid):  # type: ignore[no-untyped-def]
    for i in range(pn.shape[0]):
        _cast_rays_agent(i, out, world_idx, pn, pe, yaw, offsets, max_range, grid)


@nb.njit(cache=True, fastmath=False, parallel=True)
def _crosses_par(out, world_idx, n0, e0, n1, e1, grid):  # type: ignore[no-untyped-def]
    for i in nb.prange(n0.shape[0]):
        _crosses_agent(i, out, world_idx, n0, e0, n1, e1, grid)


@nb.njit(cache=True, fastmath=False)
def _crosses_ser(out, world_idx, n0, e0, n1, e1, grid):  # type: ignore[no-untyped-def]
    for i in range(n0.shape[0]):
        _crosses_agent(i, out, world_idx, n0, e0, n1, e1, grid)


@nb.njit(cache=True, fastmath=False, parallel=True)
def _nearest_par(out, world_idx, pn, pe, radius, grid):  # type: ignore[no-untyped-def]
    for i in nb.prange(pn.shape[0]):
        _nearest_agent(i, out, world_idx, pn, pe, radius, grid)


@nb.njit(cache=True, fastmath=False)
def _nearest_ser(out, world_idx, pn, pe, radius, grid):  # type: ignore[no-untyped-def]
    for i in range(pn.shape[0]):
        _nearest_agent(i, out, world_idx, pn, pe, radius, grid)


@nb.njit(cache=True, fastmath=False, parallel=True)
def _inside_par(out, world_idx, pn, pe, grid):  # type: ignore[no-untyped-def]
    for i in nb.prange(pn.shape[0]):
        _inside_agent(i, out, world_idx, pn, pe, grid)


@nb.njit(cache=True, fastmath=False)
def _inside_ser(out, world_idx, pn, pe, grid):  # type: ignore[no-untyped-def]
    for i in range(pn.shape[0]):
        _inside_agent(i, out, world_idx, pn, pe, grid)


#: Batched kernels over fewer agents than this run on one thread (thread start-up costs
#: more): the queries here and the kinematic vehicle (``fdm.vehicle``).
PARALLEL_MIN_AGENTS = 512

#: Index builds of fewer worlds than this run on one thread (see ``PackedIndex.build``).
PARALLEL_MIN_WORLDS = 8


# --------------------------------------------------------------------------------------
# index containers
# --------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _extent(seg):  # type: ignore[no-untyped-def]
    """(north_min, east_min, north_max, east_max) over both ends of every wall."""
    nmin, emin, nmax, emax = np.inf, np.inf, -np.inf, -np.inf
    for s in range(seg.shape[0]):
        for j in (0, 2):
            nmin, nmax = min(nmin, seg[s, j]), max(nmax, seg[s, j])
            emin, emax = min(emin, seg[s, j + 1]), max(emax, seg[s, j + 1])
    return nmin, emin, nmax, emax


def _grid_params(
    segments: np.ndarray, bounds_m: Sequence[float], cell_m: float
) -> tuple[float, float, float, int, int]:
    """(origin_n, origin_e, cell, nx, ny) of a grid covering bounds and segments + 1 cell."""
    if not np.isfinite(cell_m) or cell_m <= 0:
        raise UsageError(f"geometry: cell_m must be a positive number of metres, got {cell_m}")
    if len(bounds_m) != 4:
        raise UsageError("geometry: bounds_m must be (north_min, east_min, north_max, east_max)")
    nmin, emin, nmax, emax = (float(v) for v in bounds_m)
    if segments.shape[0]:
        sn0, se0, sn1, se1 = _extent(segments)
        nmin, emin, nmax, emax = min(nmin, sn0), min(emin, se0), max(nmax, sn1), max(emax, se1)
    if not (nmax >= nmin and emax >= emin) or not all(
        math.isfinite(v) for v in (nmin, emin, nmax, emax)
    ):
        raise UsageError(f"geometry: bounds_m {tuple(bounds_m)} are not a finite box")
    cell = float(cell_m)
    while True:
        nx = math.ceil((nmax - nmin) / cell) + 2
        ny = math.ceil((emax - emin) / cell) + 2
        if nx * ny <= _MAX_CELLS_PER_WORLD:
            break
        cell *= 2.0
    return nmin - cell, emin - cell, cell, nx, ny


def _as_segments(segments: np.ndarray) -> np.ndarray:
    seg = np.ascontiguousarray(segments, dtype=np.float64)
    if seg.size == 0:
        return np.zeros((0, 4))
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise UsageError(f"geometry: segments must be an (m, 4) array, got shape {seg.shape}")
    if not np.isfinite(seg).all():
        raise UsageError("geometry: segments contain NaN or infinite coordinates")
    return seg


@dataclass(frozen=True, eq=False)
class PackedIndex:
    """Uniform-grid indexes of one or more worlds, packed for numba.

    ``segments`` (S, 4) holds every world's walls back to back (``seg_world`` (S,) names
    each one's world). World ``w`` has a grid of ``nx[w]`` x ``ny[w]`` square cells of
    ``cell_m[w]`` metres whose corner is (``origin_north_m[w]``, ``origin_east_m[w]``);
    its cell (i, j) (i along north) is global cell ``cell_base[w] + i * ny[w] + j`` whose
    segment indices are ``cell_items[cell_start[c]:cell_start[c + 1]]``.
    """

    segments: np.ndarray
    seg_world: np.ndarray
    origin_north_m: np.ndarray
    origin_east_m: np.ndarray
    cell_m: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    cell_base: np.ndarray
    cell_start: np.ndarray
    cell_items: np.ndarray
    cell_segments: np.ndarray
    cell_clearance_m: np.ndarray

    @property
    def num_worlds(self) -> int:
        """Number of packed worlds."""
        return int(self.nx.shape[0])

    @classmethod
    def build(
        cls,
        worlds: Sequence[tuple[np.ndarray, Sequence[float]]],
        cell_m: float = 20.0,
    ) -> PackedIndex:
        """Index ``worlds``: a sequence of ``(segments (m, 4), bounds_m)`` pairs."""
        if len(worlds) == 0:
            raise UsageError("geometry: PackedIndex.build needs at least one world")
        segs = [_as_segments(s) for s, _ in worlds]
        params = [_grid_params(s, b, cell_m) for s, (_, b) in zip(segs, worlds, strict=True)]
        gx0, gy0, cell = (np.array([p[k] for p in params], dtype=np.float64) for k in range(3))
        nx, ny = (np.array([p[k] for p in params], dtype=np.int64) for k in (3, 4))
        ncell = nx * ny
        lens = [s.shape[0] for s in segs]
        if len(segs) == 1:  # one city (a pool adding one): the same arrays, fewer calls
            seg = segs[0]
            base = np.zeros(1, dtype=np.int64)
            seg_world = np.zeros(lens[0], dtype=np.int64)
            world_seg0 = np.array([0, lens[0]], dtype=np.int64)
        else:
            seg = np.ascontiguousarray(np.vstack(segs))
            base = np.concatenate([[0], np.cumsum(ncell)[:-1]]).astype(np.int64)
            seg_world = np.repeat(np.arange(len(segs), dtype=np.int64), lens)
            world_seg0 = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        # The kernel is parallel over worlds; for a few worlds numba's thread pool costs far
        # more than it gains (measured: one type-IV city 0.6 ms on one thread, 12-37 ms on
        # two when the other core is busy), so small builds take its serial twin.
        kernel = _build_csr if len(segs) >= PARALLEL_MIN_WORLDS else _build_csr_serial
        cell_start, items, cseg = kernel(
            seg, seg_world, world_seg0, gx0, gy0, cell, nx, ny, base, int(ncell.sum())
        )
        clear = _cell_clearance(cell_start, cell, nx, ny, base)
        return cls(seg, seg_world, gx0, gy0, cell, nx, ny, base, cell_start, items, cseg, clear)

    @classmethod
    def concat(cls, packs: Sequence[PackedIndex]) -> PackedIndex:
        """Pack already-built indexes back to back (worlds keep their order).

        Much cheaper than ``build`` on the union (no re-binning), so a caller that swaps
        worlds in and out can keep one single-world index per world and concatenate.
        """
        if len(packs) == 0:
            raise UsageError("geometry: PackedIndex.concat needs at least one index")
        if len(packs) == 1:
            return packs[0]  # immutable: nothing to copy
        seg_off = np.cumsum([0] + [p.segments.shape[0] for p in packs])
        world_off = np.cumsum([0] + [p.num_worlds for p in packs])
        cell_off = np.cumsum([0] + [p.cell_start.shape[0] - 1 for p in packs])
        item_off = np.cumsum([0] + [p.cell_items.shape[0] for p in packs])
        cell_start = np.concatenate(
            [p.cell_start[:-1] + item_off[k] for k, p in enumerate(packs)] + [item_off[-1:]]
        ).astype(np.int64)
        return cls(
            np.ascontiguousarray(np.vstack([p.segments for p in packs])),
            np.concatenate([p.seg_world + world_off[k] for k, p in enumerate(packs)]),
            np.concatenate([p.origin_north_m for p in packs]),
            np.concatenate([p.origin_east_m for p in packs]),
            np.concatenate([p.cell_m for p in packs]),
            np.concatenate([p.nx for p in packs]),
            np.concatenate([p.ny for p in packs]),
            np.concatenate([p.cell_base + cell_off[k] for k, p in enumerate(packs)]),
            cell_start,
            np.concatenate(
                [p.cell_items + np.int32(seg_off[k]) for k, p in enumerate(packs)]
            ).astype(np.int32),
            np.ascontiguousarray(np.vstack([p.cell_segments for p in packs])),
            np.concatenate([p.cell_clearance_m for p in packs]),
        )

    @classmethod
    def from_worlds(
        cls, worlds: Sequence[Any], altitude_m: float, cell_m: float = 20.0
    ) -> PackedIndex:
        """Index the walls a horizontal beam at ``altitude_m`` can hit in each ``World``."""
        return cls.build([(w.obstacle_segments(altitude_m), w.bounds_m) for w in worlds], cell_m)

    @cached_property
    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays the numba queries take, in their order."""
        return (
            self.cell_segments,
            self.cell_start,
            self.cell_clearance_m,
            self.origin_north_m,
            self.origin_east_m,
            self.cell_m,
            self.nx,
            self.ny,
            self.cell_base,
        )


class ObstacleIndex:
    """The grid index of a single world (a ``PackedIndex`` of one)."""

    @staticmethod
    def build(segments: np.ndarray, bounds_m: Sequence[float], cell_m: float = 20.0) -> PackedIndex:
        """Index the walls ``segments`` (m, 4) of a world with bounds ``bounds_m``."""
        return PackedIndex.build([(segments, bounds_m)], cell_m=cell_m)


# --------------------------------------------------------------------------------------
# queries
# --------------------------------------------------------------------------------------


def _agents(
    pack: PackedIndex, world_idx: np.ndarray | int, *arrays: np.ndarray
) -> tuple[np.ndarray, ...]:
    cols = [np.ascontiguousarray(a, dtype=np.float64).reshape(-1) for a in arrays]
    n = cols[0].shape[0]
    for c in cols[1:]:
        if c.shape[0] != n:
            raise ValueError(f"geometry: agent arrays differ in length ({c.shape[0]} != {n})")
    widx = np.ascontiguousarray(world_idx, dtype=np.int64).reshape(-1)
    if widx.shape[0] == 1 and n != 1:
        widx = np.full(n, widx[0], dtype=np.int64)
    if widx.shape[0] != n:
        raise ValueError(f"geometry: world_idx has {widx.shape[0]} entries for {n} agents")
    if n and (widx.min() < 0 or widx.max() >= pack.num_worlds):
        raise ValueError(f"geometry: world_idx outside [0, {pack.num_worlds})")
    return (widx, *cols)


def cast_rays(
    pack: PackedIndex,
    world_idx: np.ndarray | int,
    north_m: np.ndarray,
    east_m: np.ndarray,
    yaw_rad: np.ndarray,
    offsets_rad: np.ndarray,
    max_range_m: float,
) -> np.ndarray:
    """Distance to the first wall along each beam, (N, R) metres.

    Beam k of agent i points at heading ``yaw_rad[i] + offsets_rad[k]``; a beam that
    meets nothing within ``max_range_m`` reads ``max_range_m``.
    """
    widx, pn, pe, yaw = _agents(pack, world_idx, north_m, east_m, yaw_rad)
    off_rad = np.asarray(offsets_rad, dtype=np.float64).reshape(-1)
    off = np.ascontiguousarray(np.column_stack([np.cos(off_rad), np.sin(off_rad)]))
    out = np.empty((pn.shape[0], off.shape[0]))
    kernel = _cast_rays_par if pn.shape[0] >= PARALLEL_MIN_AGENTS else _cast_rays_ser
    kernel(out, widx, pn, pe, yaw, off, float(max_range_m), pack.kernel_args)
    return out


def nearest_wall(
    pack: PackedIndex,
    world_idx: np.ndarray | int,
    north_m: np.ndarray,
    east_m: np.ndarray,
    radius_m: float,
) -> np.ndarray:
    """Euclidean distance to the nearest wall, (N,) metres; ``radius_m`` if none within it."""
    widx, pn, pe = _agents(pack, world_idx, north_m, east_m)
    out = np.empty(pn.shape[0])
    kernel = _nearest_par if pn.shape[0] >= PARALLEL_MIN_AGENTS else _nearest_ser
    kernel(out, widx, pn, pe, float(radius_m), pack.kernel_args)
    return out


def crosses_wall(
    pack: PackedIndex,
    world_idx: np.ndarray | int,
    n0: np.ndarray,
    e0: np.ndarray,
    n1: np.ndarray,
    e1: np.ndarray,
) -> np.ndarray:
    """Whether the straight move from (n0, e0) to (n1, e1) meets any wall, (N,) bool.

    Touching a wall (including at either end of the move) counts.
    """
    widx, a, b, c, d = _agents(pack, world_idx, n0, e0, n1, e1)
    out = np.empty(a.shape[0], dtype=np.bool_)
    kernel = _crosses_par if a.shape[0] >= PARALLEL_MIN_AGENTS else _crosses_ser
    kernel(out, widx, a, b, c, d, pack.kernel_args)
    return out


def inside_obstacle(
    pack: PackedIndex,
    world_idx: np.ndarray | int,
    north_m: np.ndarray,
    east_m: np.ndarray,
) -> np.ndarray:
    """Whether each point lies inside a footprint of the indexed walls, (N,) bool.

    Even-odd rule: a point inside a courtyard hole is outside. Points exactly on a wall
    may go either way (use ``nearest_wall`` for contact).
    """
    widx, pn, pe = _agents(pack, world_idx, north_m, east_m)
    out = np.empty(pn.shape[0], dtype=np.bool_)
    kernel = _inside_par if pn.shape[0] >= PARALLEL_MIN_AGENTS else _inside_ser
    kernel(out, widx, pn, pe, pack.kernel_args)
    return out


def cast_rays_reference(
    segments: np.ndarray,
    north_m: np.ndarray,
    east_m: np.ndarray,
    yaw_rad: np.ndarray,
    offsets_rad: np.ndarray,
    max_range_m: float,
) -> np.ndarray:
    """Brute-force numpy ray cast against every segment, (N, R) metres (for tests)."""
    seg = _as_segments(segments)
    pn = np.asarray(north_m, dtype=np.float64).reshape(-1, 1, 1)
    pe = np.asarray(east_m, dtype=np.float64).reshape(-1, 1, 1)
    psi = np.asarray(yaw_rad, dtype=np.float64).reshape(-1, 1, 1) + np.asarray(
        offsets_rad, dtype=np.float64
    ).reshape(1, -1, 1)
    out = np.full((pn.shape[0], psi.shape[1]), float(max_range_m))
    if seg.shape[0] == 0:
        return out
    dn, de = np.cos(psi), np.sin(psi)
    an, ae, bn, be = (seg[:, k].reshape(1, 1, -1) for k in range(4))
    qn, qe = bn - an, be - ae
    wn, we = an - pn, ae - pe
    qlen = np.hypot(qn, qe)
    denom = dn * qe - de * qn
    crossing = np.abs(denom) > _PAR_EPS * qlen
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wn * qe - we * qn) / denom
        s = (wn * de - we * dn) / denom
    ok = crossing & (s >= -_S_EPS) & (s <= 1 + _S_EPS) & (t >= -_T_EPS_M)
    t_cross = np.where(ok, np.maximum(t, 0.0), np.inf)
    off = wn * de - we * dn
    ta = wn * dn + we * de
    tb = (bn - pn) * dn + (be - pe) * de
    lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
    coll = ~crossing & (np.abs(off) <= _COL_EPS_M) & (hi >= 0)
    t_coll = np.where(coll, np.maximum(lo, 0.0), np.inf)
    best = np.minimum(t_cross, t_coll).min(axis=2)
    return np.minimum(best, float(max_range_m))


# --------------------------------------------------------------------------------------
# 3-D: buildings as prisms from the ground to their height
# --------------------------------------------------------------------------------------


@nb.njit(cache=True, fastmath=False)
def _build_bbox_csr(bbox, b_world, gx0, gy0, cell, nx, ny, cell_base, total_cells):  # type: ignore[no-untyped-def]
    """CSR (start, items) of the buildings whose bounding box touches each cell."""
    pad = _CELL_PAD_M
    counts = np.zeros(total_cells + 1, dtype=np.int64)
    nb_ = bbox.shape[0]
    for p in range(2):
        if p == 1:
            start = np.cumsum(counts)
            cursor = start[:-1].copy()
            items = np.zeros(start[-1], dtype=np.int32)
        for b in range(nb_):
            w = b_world[b]
            i0 = max(0, int(np.floor((bbox[b, 0] - gx0[w] - pad) / cell[w])))
            i1 = min(nx[w] - 1, int(np.floor((bbox[b, 2] - gx0[w] + pad) / cell[w])))
            j0 = max(0, int(np.floor((bbox[b, 1] - gy0[w] - pad) / cell[w])))
            j1 = min(ny[w] - 1, int(np.floor((bbox[b, 3] - gy0[w] + pad) / cell[w])))
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    c = cell_base[w] + i * ny[w] + j
                    if p == 0:
                        counts[c + 1] += 1
                    else:
                        items[cursor[c]] = b
                        cursor[c] += 1
    return start, items


@nb.njit(cache=True, fastmath=False)
def _inside_building(pn, pe, seg, s0, s1):  # type: ignore[no-untyped-def]
    """Even-odd test of point p against the rings whose edges are seg[s0:s1]."""
    inside = False
    for s in range(s0, s1):
        ae = seg[s, 1]
        be = seg[s, 3]
        if (ae > pe) != (be > pe):
            xn = seg[s, 0] + (pe - ae) * (seg[s, 2] - seg[s, 0]) / (be - ae)
            if xn > pn:
                inside = not inside
    return inside


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_down_3d(pn, pe, alt, max_range, w, grid3):  # type: ignore[no-untyped-def]
    """A beam straight down: the roof below or the ground (inf beyond ``max_range``)."""
    (_cseg, _cseg_h, _cell_start, _clear_all, b_start, b_items, b_seg0, b_h, seg,
     gx0_, gy0_, cell_, nx_, ny_, base_, _h_max, _clear_walls) = grid3  # fmt: skip
    cell = cell_[w]
    nx = nx_[w]
    ny = ny_[w]
    base = base_[w]
    best = alt
    ix = int(np.floor((pn - gx0_[w]) / cell))
    iy = int(np.floor((pe - gy0_[w]) / cell))
    if ix >= 0 and ix < nx and iy >= 0 and iy < ny:
        c = base + ix * ny + iy
        for q in range(b_start[c], b_start[c + 1]):
            b = b_items[q]
            if b_h[b] < alt and alt - b_h[b] < best:
                if _inside_building(pn, pe, seg, b_seg0[b], b_seg0[b + 1]):
                    best = alt - b_h[b]
    return best if best <= max_range else np.inf


@nb.njit(cache=True, fastmath=False, inline="always")
def _hit_in_cell_3d(best, c, pn, pe, alt, dn, de, el, tan_el, t_cur, s_exit, grid3):  # type: ignore[no-untyped-def]
    """The nearest hit (horizontal distance) so far, after the tests in cell ``c``.

    The cell's walls where the beam passes below their tops and, for a descending beam,
    the roofs it reaches within the cell.
    """
    (cseg, cseg_h, cell_start, _clear_all, b_start, b_items, b_seg0, b_h, seg,
     _gx0, _gy0, _cell, _nx, _ny, _base, _h_max, _clear_walls) = grid3  # fmt: skip
    for q in range(cell_start[c], cell_start[c + 1]):
        t = _ray_segment(pn, pe, dn, de, cseg[q, 0], cseg[q, 1], cseg[q, 2], cseg[q, 3])
        if t < best:
            z = alt + t * tan_el
            if z >= -1e-9 and z < cseg_h[q]:
                best = t
    if el < 0.0:
        for q in range(b_start[c], b_start[c + 1]):
            b = b_items[q]
            h = b_h[b]
            if h >= alt:
                continue
            t = (alt - h) / (-tan_el)
            # test each roof once, in the cell where the beam reaches its height
            if t >= best or t < t_cur - 1e-6 or t > s_exit + 1e-6:
                continue
            if _inside_building(pn + t * dn, pe + t * de, seg, b_seg0[b], b_seg0[b + 1]):
                best = t
    return best


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_one_3d(pn, pe, alt, psi, el, max_range, w, grid3):  # type: ignore[no-untyped-def]
    """Slant range along one 3-D beam of an agent in world ``w`` (inf if none in range)."""
    (_cseg, _cseg_h, _cell_start, clear_all, _b_start, _b_items, _b_seg0, _b_h, _seg,
     gx0_, gy0_, cell_, nx_, ny_, base_, h_max_, clear_walls) = grid3  # fmt: skip
    # only a descending beam can meet a roof, so only it must stop at footprint cells
    clear = clear_all if el < 0.0 else clear_walls
    gx0 = gx0_[w]
    gy0 = gy0_[w]
    cell = cell_[w]
    nx = nx_[w]
    ny = ny_[w]
    base = base_[w]
    h_max = h_max_[w]
    ce = np.cos(el)
    tan_el = 0.0 if el == 0.0 else np.tan(el)
    rn = pn - gx0
    re = pe - gy0
    if ce < 1e-9:  # straight up or down: only a roof below or the ground
        if el > 0.0:
            return np.inf
        return _cast_down_3d(pn, pe, alt, max_range, w, grid3)
    dn = np.cos(psi)
    de = np.sin(psi)
    s_end = max_range * ce
    s_ground = np.inf
    if el < 0.0:
        s_ground = alt / (-tan_el)
        s_end = min(s_end, s_ground)
    elif el > 0.0:
        s_end = min(s_end, max(0.0, (h_max - alt) / tan_el))
    t0, t1, inv_n, inv_e = _clip_to_grid(rn, re, dn, de, s_end, nx, ny, cell)
    best = np.inf
    if t0 <= t1:
        ix, iy, sx, sy, tx, ty = _dda_start(rn, re, dn, de, t0, inv_n, inv_e, cell, nx, ny)
        t_cur = t0
        while True:
            c = base + ix * ny + iy
            free = clear[c]
            if free > 0.0:  # no wall and no footprint within ``free``: jump
                t_cur += free
                if t_cur >= t1:
                    break
                ix, iy, tx, ty = _dda_reenter(
                    rn, re, dn, de, t_cur, inv_n, inv_e, cell, nx, ny, tx, ty
                )
                continue
            s_exit = min(tx, ty)
            best = _hit_in_cell_3d(best, c, pn, pe, alt, dn, de, el, tan_el, t_cur, s_exit, grid3)
            if best <= s_exit or s_exit >= t1:
                break
            t_cur = s_exit
            ix, iy, tx, ty, inside = _dda_next(
                ix, iy, sx, sy, tx, ty, rn, re, dn, de, inv_n, inv_e, cell, nx, ny
            )
            if not inside:
                break
    best = min(best, s_ground)
    slant = best / ce
    if slant > max_range:
        return np.inf
    return slant


@nb.njit(cache=True, fastmath=False, inline="always")
def _cast_3d_agent(i, out, world_idx, pn, pe, alt, yaw, az, el, max_range, grid3):  # type: ignore[no-untyped-def]
    w = world_idx[i]
    for k in range(az.shape[0]):
        for j in range(el.shape[0]):
            t = _cast_one_3d(pn[i], pe[i], alt[i], yaw[i] + az[k], el[j], max_range, w, grid3)
            out[i, k, j] = t if t < max_range else max_range


@nb.njit(cache=True, fastmath=False, parallel=True)
def _cast_3d_par(out, world_idx, pn, pe, alt, yaw, az, el, max_range, grid3):  # type: ignore[no-untyped-def]
    for i in nb.prange(pn.shape[0]):
        _cast_3d_agent(i, out, world_idx, pn, pe, alt, yaw, az, el, max_range, grid3)


@nb.njit(cache=True, fastmath=False)
def _cast_3d_ser(out, world_idx, pn, pe, alt, yaw, az, el, max_range, grid3):  # type: ignore[no-untyped-def]
    for i in range(pn.shape[0]):
        _cast_3d_agent(i, out, world_idx, pn, pe, alt, yaw, az, el, max_range, grid3)


@dataclass(frozen=True, eq=False)
class PackedIndex3D:
    """Grid indexes of the walls and footprints of one or more worlds, for 3-D beams.

    ``walls`` is a ``PackedIndex`` over every edge of every building (whatever its
    height) with ``seg_height_m`` (S,) its building's height; building ``b`` (global
    index, ``building_world`` names its world) owns segments
    ``building_seg_start[b]:building_seg_start[b + 1]``, has height
    ``building_height_m[b]`` and is listed (by bounding box) in the cells
    ``building_cell_items[building_cell_start[c]:building_cell_start[c + 1]]``.
    """

    walls: PackedIndex
    seg_height_m: np.ndarray
    building_world: np.ndarray
    building_seg_start: np.ndarray
    building_height_m: np.ndarray
    building_cell_start: np.ndarray
    building_cell_items: np.ndarray
    world_max_height_m: np.ndarray
    cell_seg_height_m: np.ndarray
    cell_clearance_m: np.ndarray

    @property
    def num_worlds(self) -> int:
        """Number of packed worlds."""
        return self.walls.num_worlds

    @classmethod
    def build(cls, worlds: Sequence[Any], cell_m: float = 20.0) -> PackedIndex3D:
        """Index a sequence of ``fdm.world.World`` (their ``buildings`` and ``bounds_m``)."""
        if len(worlds) == 0:
            raise UsageError("geometry: PackedIndex3D.build needs at least one world")
        seg_parts: list[np.ndarray] = []
        heights: list[np.ndarray] = []
        counts: list[int] = []
        b_world: list[int] = []
        b_h: list[float] = []
        bbox: list[tuple[float, float, float, float]] = []
        per_world: list[tuple[np.ndarray, Sequence[float]]] = []
        h_max = np.zeros(len(worlds))
        for w, world in enumerate(worlds):
            parts = []
            for b in world.buildings:
                e = b.edges()
                parts.append(e)
                heights.append(np.full(e.shape[0], float(b.height_m)))
                counts.append(e.shape[0])
                b_world.append(w)
                b_h.append(float(b.height_m))
                bbox.append(b.bounds())
                h_max[w] = max(h_max[w], float(b.height_m))
            seg_w = np.vstack(parts) if parts else np.zeros((0, 4))
            seg_parts.append(seg_w)
            per_world.append((seg_w, world.bounds_m))
        walls = PackedIndex.build(per_world, cell_m=cell_m)
        seg_h = np.concatenate(heights) if heights else np.zeros(0)
        b_seg0 = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        bw = np.array(b_world, dtype=np.int64)
        bb = np.array(bbox, dtype=np.float64).reshape(-1, 4)
        b_start, b_items = _build_bbox_csr(
            bb,
            bw,
            walls.origin_north_m,
            walls.origin_east_m,
            walls.cell_m,
            walls.nx,
            walls.ny,
            walls.cell_base,
            int(walls.cell_start.shape[0] - 1),
        )
        # cells clear of walls *and* footprints (a roof can lie under a wall-free cell)
        clear = _cell_clearance(
            walls.cell_start + b_start, walls.cell_m, walls.nx, walls.ny, walls.cell_base
        )
        cell_h = np.ascontiguousarray(seg_h[walls.cell_items]) if seg_h.size else np.zeros(0)
        return cls(
            walls,
            seg_h,
            bw,
            b_seg0,
            np.array(b_h, dtype=np.float64),
            b_start,
            b_items,
            h_max,
            cell_h,
            clear,
        )

    @cached_property
    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays the numba 3-D query takes, in its order."""
        p = self.walls
        return (
            p.cell_segments,
            self.cell_seg_height_m,
            p.cell_start,
            self.cell_clearance_m,
            self.building_cell_start,
            self.building_cell_items,
            self.building_seg_start,
            self.building_height_m,
            p.segments,
            p.origin_north_m,
            p.origin_east_m,
            p.cell_m,
            p.nx,
            p.ny,
            p.cell_base,
            self.world_max_height_m,
            p.cell_clearance_m,
        )


def cast_rays_3d(
    pack3d: PackedIndex3D,
    world_idx: np.ndarray | int,
    north_m: np.ndarray,
    east_m: np.ndarray,
    altitude_m: np.ndarray,
    yaw_rad: np.ndarray,
    azimuth_offsets_rad: np.ndarray,
    elevation_rad: np.ndarray,
    max_range_m: float,
) -> np.ndarray:
    """Slant range to the first wall, roof or ground along each 3-D beam, (N, R, E) metres.

    Beam (k, j) of agent i points at heading ``yaw_rad[i] + azimuth_offsets_rad[k]``
    and elevation ``elevation_rad[j]`` (positive up). A wall is hit where the beam's
    altitude is in [0, the building's height); a roof where a descending beam reaches a
    building's height inside its footprint; the ground at altitude 0. Nothing within
    ``max_range_m`` reads ``max_range_m``. Elevation 0 equals ``cast_rays`` on
    ``World.obstacle_segments(altitude)``.
    """
    p = pack3d.walls
    widx, pn, pe, alt, yaw = _agents(p, world_idx, north_m, east_m, altitude_m, yaw_rad)
    az = np.ascontiguousarray(azimuth_offsets_rad, dtype=np.float64).reshape(-1)
    el = np.ascontiguousarray(elevation_rad, dtype=np.float64).reshape(-1)
    if np.any(np.abs(el) > np.pi / 2):
        raise ValueError("geometry: elevations must lie in [-pi/2, pi/2]")
    out = np.empty((pn.shape[0], az.shape[0], el.shape[0]))
    kernel = _cast_3d_par if pn.shape[0] >= PARALLEL_MIN_AGENTS else _cast_3d_ser
    kernel(out, widx, pn, pe, alt, yaw, az, el, float(max_range_m), pack3d.kernel_args)
    return out
