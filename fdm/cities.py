"""Procedural cities of the four paper types (Fig. 3) and free-space mission sampling.

Every city is a grid of street blocks; buildings are confined to their block (or to a lot
inside it), so footprints never overlap and the streets between blocks always form a
connected network of free corridors. The types differ by footprint shape, size and spacing:

``I``
    Sparse, regular: large blocks, wide streets (30-40 m), one to four axis-aligned
    rectangles per block, some blocks left empty.
``II``
    Dense and small: blocks of 2x2 or 2x3 lots, one randomly rotated rectangle per lot,
    streets of 20-26 m.
``III``
    Large irregular blocks: L-, T- and notched footprints with chamfered corners covering
    most of a block, narrower streets (16-22 m).
``IV``
    Traps: closed courtyards (rings with a hole), C- and U-shapes (courtyards open in
    places), combs of dead-end alleys, long walls and alleys capped by a third building.

Heights are drawn from U(30 m, 200 m) for every building, so at the paper's 90 m flight
altitude about 65 % of the buildings are obstacles. All generation draws come from the
injected ``numpy.random.Generator``: the same generator state gives the same city. The
street grid and the heights are drawn in numpy, the block layouts in numba from the same
generator (numba shares its state and draws numpy's numbers), which writes them packed
(:class:`fdm.world.Footprints`).

Rings are stored in the RFC 7946 orientation of the (east, north) plane: exterior
counter-clockwise, holes clockwise (seen with east on x and north on y).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numba as nb
import numpy as np
import shapely

from fdm.world import Footprints, World

#: Procedural city types of the paper (Fig. 3).
CITY_KINDS: tuple[str, ...] = ("I", "II", "III", "IV")

#: Building height distribution of the paper, metres.
HEIGHT_RANGE_M: tuple[float, float] = (30.0, 200.0)

@dataclass(frozen=True)
class _KindParams:
    """Street grid of one city type (all metres)."""

    block_m: tuple[float, float]
    street_m: tuple[float, float]
    setback_m: tuple[float, float]


_PARAMS: dict[str, _KindParams] = {
    "I": _KindParams(block_m=(100.0, 140.0), street_m=(30.0, 40.0), setback_m=(3.0, 8.0)),
    "II": _KindParams(block_m=(80.0, 110.0), street_m=(18.0, 24.0), setback_m=(2.0, 3.5)),
    "III": _KindParams(block_m=(120.0, 180.0), street_m=(16.0, 22.0), setback_m=(1.5, 3.0)),
    "IV": _KindParams(block_m=(120.0, 170.0), street_m=(16.0, 22.0), setback_m=(1.5, 3.0)),
}


def orient_rings(rings: list[np.ndarray] | tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Return rings with the exterior CCW and holes CW in the (east, north) plane."""
    out = []
    for i, ring in enumerate(rings):
        pts = ring.tolist()  # rings are short: plain Python beats numpy call overhead
        acc = 0.0
        n_prev, e_prev = pts[-1]
        for n, e in pts:
            acc += e_prev * n - e * n_prev
            n_prev, e_prev = n, e
        ccw = acc > 0.0
        out.append(np.ascontiguousarray(ring if ccw == (i == 0) else ring[::-1]))
    return tuple(out)


# --------------------------------------------------------------------------------------
# block layouts per type (numba: one call lays out every block of a city)
# --------------------------------------------------------------------------------------
#
# The layouts draw from the city's numpy Generator inside numba, which shares its state
# and gives the same numbers as the same calls in numpy. Shapes are written into a
# packed buffer (see ``fdm.world.Footprints``): vertices ``xy`` back to back, ring and
# building offsets. A shape is drawn in its block's canonical (u, v) frame, whose "open"
# side is at v = H; ``orient`` 0..3 puts that side to the north, south, east or west
# (orient -1: the points are already north/east). Every ring is stored exterior
# counter-clockwise, holes clockwise, in the (east, north) plane.

#: Shortest side of a lot that gets a building, metres.
_MIN_LOT_M = 20.0

#: Shortest map side accepted by :func:`generate_city`, metres.
MIN_SIDE_M = 200.0

# per block at most: 9 rotated lots (type II), 2 notched lots of 12 vertices (type III)
_MAX_POINTS_PER_BLOCK = 40
_MAX_RINGS_PER_BLOCK = 9
_KIND_CODE = {"I": 0, "II": 1, "III": 2, "IV": 3}


@nb.njit(cache=True)
def _signed_area_en(xy, s, e):  # type: ignore[no-untyped-def]
    """Shoelace area of ring ``xy[s:e]`` in the (east, north) plane (CCW > 0)."""
    acc = 0.0
    n_prev, e_prev = xy[e - 1, 0], xy[e - 1, 1]
    for k in range(s, e):
        n, ea = xy[k, 0], xy[k, 1]
        acc += e_prev * n - ea * n_prev
        n_prev, e_prev = n, ea
    return 0.5 * acc


@nb.njit(cache=True)
def _emit_ring(out, sc, k, block, orient, hole):  # type: ignore[no-untyped-def]
    """Append the ``k`` points of scratch ``sc`` as one ring of the current building."""
    xy, ring_start, _, cnt = out
    n0, e0, n1, e1 = block
    p = cnt[0]
    for j in range(k):
        u, v = sc[j, 0], sc[j, 1]
        if orient == 0:
            xy[p + j, 0], xy[p + j, 1] = n0 + v, e0 + u
        elif orient == 1:
            xy[p + j, 0], xy[p + j, 1] = n1 - v, e0 + u
        elif orient == 2:
            xy[p + j, 0], xy[p + j, 1] = n0 + u, e0 + v
        elif orient == 3:
            xy[p + j, 0], xy[p + j, 1] = n0 + u, e1 - v
        else:
            xy[p + j, 0], xy[p + j, 1] = u, v
    if (_signed_area_en(xy, p, p + k) > 0.0) == hole:  # exterior CCW, holes CW
        for j in range(k // 2):
            a, b = p + j, p + k - 1 - j
            t0, t1 = xy[a, 0], xy[a, 1]
            xy[a, 0], xy[a, 1] = xy[b, 0], xy[b, 1]
            xy[b, 0], xy[b, 1] = t0, t1
    cnt[0] += k
    cnt[1] += 1
    ring_start[cnt[1]] = cnt[0]


@nb.njit(cache=True)
def _end_building(out):  # type: ignore[no-untyped-def]
    _, _, building_ring_start, cnt = out
    cnt[2] += 1
    building_ring_start[cnt[2]] = cnt[1]


@nb.njit(cache=True)
def _rect(sc, u0, v0, u1, v1):  # type: ignore[no-untyped-def]
    sc[0, 0], sc[0, 1] = u0, v0
    sc[1, 0], sc[1, 1] = u1, v0
    sc[2, 0], sc[2, 1] = u1, v1
    sc[3, 0], sc[3, 1] = u0, v1
    return 4


@nb.njit(cache=True)
def _rect_building(out, sc, block, orient, u0, v0, u1, v1):  # type: ignore[no-untyped-def]
    _emit_ring(out, sc, _rect(sc, u0, v0, u1, v1), block, orient, False)
    _end_building(out)


@nb.njit(cache=True)
def _put(sc, k, u, v):  # type: ignore[no-untyped-def]
    sc[k, 0], sc[k, 1] = u, v
    return k + 1


@nb.njit(cache=True)
def _comb(sc, w, h, tooth_m, spine_m, k):  # type: ignore[no-untyped-def]
    """A comb open at v = h: a spine of thickness ``spine_m`` and ``k`` teeth (k=2: a U)."""
    bay = (w - k * tooth_m) / (k - 1)
    starts = np.empty(k)
    for j in range(k):
        starts[j] = j * (tooth_m + bay)
    starts[k - 1] = w - tooth_m
    m = _put(sc, 0, 0.0, 0.0)
    m = _put(sc, m, w, 0.0)
    m = _put(sc, m, w, h)
    for j in range(k - 1, 0, -1):
        a = starts[j]
        b = starts[j - 1] + tooth_m
        m = _put(sc, m, a, h)
        m = _put(sc, m, a, spine_m)
        m = _put(sc, m, b, spine_m)
        m = _put(sc, m, b, h)
    return _put(sc, m, 0.0, h)


@nb.njit(cache=True)
def _c_shape(sc, w, h, t, gap_center, gap_m):  # type: ignore[no-untyped-def]
    """A ring of thickness ``t`` around a courtyard, open by ``gap_m`` on the v = h side."""
    g0 = gap_center - gap_m / 2.0
    g1 = gap_center + gap_m / 2.0
    m = _put(sc, 0, 0.0, 0.0)
    m = _put(sc, m, w, 0.0)
    m = _put(sc, m, w, h)
    m = _put(sc, m, g1, h)
    m = _put(sc, m, g1, h - t)
    m = _put(sc, m, w - t, h - t)
    m = _put(sc, m, w - t, t)
    m = _put(sc, m, t, t)
    m = _put(sc, m, t, h - t)
    m = _put(sc, m, g0, h - t)
    m = _put(sc, m, g0, h)
    return _put(sc, m, 0.0, h)


@nb.njit(cache=True)
def _notched(sc, w, h, rng):  # type: ignore[no-untyped-def]
    """A rectangle with 1-3 rectangular notches and chamfers at its corners (L, T, Z ...)."""
    # corner order CCW: BL, BR, TR, TL; each gets nothing (0), a notch (1) or a chamfer (2)
    n_mod = rng.integers(1, 4)
    corners = rng.permutation(4)[:n_mod]
    mod = np.zeros(4, np.int64)
    mod_a = np.zeros(4)
    mod_b = np.zeros(4)
    for c in corners:
        if rng.random() < 0.75:
            mod[c] = 1
            mod_a[c] = w * rng.uniform(0.25, 0.45)
            mod_b[c] = h * rng.uniform(0.25, 0.45)
        else:
            mod[c] = 2
            s = min(w, h) * rng.uniform(0.15, 0.3)
            mod_a[c] = s
            mod_b[c] = s
    m = 0
    for idx in range(4):
        # the corner and the direction of the two edges leaving it (along u, along v)
        x = w if idx == 1 or idx == 2 else 0.0
        y = h if idx >= 2 else 0.0
        du = 1 if idx == 0 or idx == 3 else -1
        dv = 1 if idx <= 1 else -1
        if mod[idx] == 0:
            m = _put(sc, m, x, y)
            continue
        a, b = mod_a[idx], mod_b[idx]
        # CCW: BL comes from the left edge (going down) and leaves along the bottom edge
        vn_u, vn_v = x, y + dv * b  # on the vertical edge
        hz_u, hz_v = x + du * a, y  # on the horizontal edge
        if idx == 0 or idx == 2:  # BL, TR: arrive on the vertical edge side
            m = _put(sc, m, vn_u, vn_v)
            if mod[idx] == 1:
                m = _put(sc, m, x + du * a, y + dv * b)
            m = _put(sc, m, hz_u, hz_v)
        else:  # BR, TL: arrive on the horizontal edge side
            m = _put(sc, m, hz_u, hz_v)
            if mod[idx] == 1:
                m = _put(sc, m, x + du * a, y + dv * b)
            m = _put(sc, m, vn_u, vn_v)
    return m


@nb.njit(cache=True)
def _split_parts(lo, hi, parts, gap_m):  # type: ignore[no-untyped-def]
    """Split [lo, hi] into equal intervals separated by ``gap_m``: (count, size).

    Fewer parts are used when a part would be shorter than ``_MIN_LOT_M``.
    """
    while parts > 1 and (hi - lo - gap_m * (parts - 1)) / parts < _MIN_LOT_M:
        parts -= 1
    return parts, (hi - lo - gap_m * (parts - 1)) / parts


@nb.njit(cache=True)
def _canonical(block, orient):  # type: ignore[no-untyped-def]
    """(W, H) of the canonical frame for a block and orientation."""
    n0, e0, n1, e1 = block
    if orient == 0 or orient == 1:
        return e1 - e0, n1 - n0
    return n1 - n0, e1 - e0


@nb.njit(cache=True)
def _blocks_type_i(out, sc, block, rng):  # type: ignore[no-untyped-def]
    n0, e0, n1, e1 = block
    gap = rng.uniform(16.0, 24.0)
    pn, sn = _split_parts(n0, n1, rng.integers(1, 3), gap)
    pe, se = _split_parts(e0, e1, rng.integers(1, 3), gap)
    for i in range(pn):
        a0 = n0 + i * (sn + gap)
        a1 = n0 + i * (sn + gap) + sn
        for j in range(pe):
            b0 = e0 + j * (se + gap)
            b1 = e0 + j * (se + gap) + se
            if rng.random() < 0.3:
                continue
            inset = rng.uniform(0.0, 6.0, 4)
            _put(sc, 0, a0 + inset[0], b0 + inset[1])
            _put(sc, 1, a1 - inset[2], b0 + inset[1])
            _put(sc, 2, a1 - inset[2], b1 - inset[3])
            _put(sc, 3, a0 + inset[0], b1 - inset[3])
            _emit_ring(out, sc, 4, block, -1, False)
            _end_building(out)


@nb.njit(cache=True)
def _blocks_type_ii(out, sc, block, rng):  # type: ignore[no-untyped-def]
    n0, e0, n1, e1 = block
    parts_n = rng.integers(2, 4)
    parts_e = rng.integers(2, 4)
    ln = (n1 - n0) / parts_n
    le = (e1 - e0) / parts_e
    pad = 3.0  # each side of a lot, so rotated neighbours stay >= 6 m apart
    count = parts_n * parts_e
    keep = rng.random(count) >= 0.12
    ang = rng.uniform(-np.pi / 6.0, np.pi / 6.0, count)
    a_rel = rng.uniform(0.6, 1.0, count)  # relative side lengths (north, east before rotation)
    b_rel = rng.uniform(0.6, 1.0, count)
    for q in range(count):
        if not keep[q]:
            continue
        c, s = np.cos(ang[q]), np.sin(ang[q])
        a, b, s_abs = a_rel[q], b_rel[q], abs(s)
        # scale the rotated rectangle so its bounding box fits the lot
        k = min((ln - 2 * pad) / (a * c + b * s_abs), (le - 2 * pad) / (a * s_abs + b * c))
        hn, he = 0.5 * a * k, 0.5 * b * k
        ii, jj = q // parts_e, q % parts_e
        nc = n0 + (ii + 0.5) * ln
        ec = e0 + (jj + 0.5) * le
        # corners (+-hn, +-he) rotated by ang: counter-clockwise in the (east, north) plane
        for m, (pn, pe) in enumerate(((-hn, -he), (-hn, he), (hn, he), (hn, -he))):
            _put(sc, m, nc + c * pn - s * pe, ec + s * pn + c * pe)
        _emit_ring(out, sc, 4, block, -1, False)
        _end_building(out)


@nb.njit(cache=True)
def _blocks_type_iii(out, sc, block, rng):  # type: ignore[no-untyped-def]
    n0, e0, n1, e1 = block
    gap = rng.uniform(15.0, 20.0)
    lots = np.empty((2, 4))
    n_lots = 1
    lots[0, 0], lots[0, 1], lots[0, 2], lots[0, 3] = n0, e0, n1, e1
    if rng.random() < 0.4:
        along_north = n1 - n0 >= e1 - e0
        lo, hi = (n0, n1) if along_north else (e0, e1)
        n_lots, size = _split_parts(lo, hi, 2, gap)
        for i in range(n_lots):
            a0 = lo + i * (size + gap)
            a1 = lo + i * (size + gap) + size
            if along_north:
                lots[i, 0], lots[i, 1], lots[i, 2], lots[i, 3] = a0, e0, a1, e1
            else:
                lots[i, 0], lots[i, 1], lots[i, 2], lots[i, 3] = n0, a0, n1, a1
    for i in range(n_lots):
        lot = (lots[i, 0], lots[i, 1], lots[i, 2], lots[i, 3])
        orient = rng.integers(0, 4)
        w, h = _canonical(lot, orient)
        k = _rect(sc, 0.0, 0.0, w, h) if rng.random() < 0.15 else _notched(sc, w, h, rng)
        _emit_ring(out, sc, k, lot, orient, False)
        _end_building(out)


@nb.njit(cache=True)
def _blocks_type_iv(out, sc, block, rng):  # type: ignore[no-untyped-def]
    orient = rng.integers(0, 4)
    w, h = _canonical(block, orient)
    r = rng.random()
    if r < 0.2:  # closed courtyard: a ring with a hole
        t = rng.uniform(12.0, 22.0)
        _emit_ring(out, sc, _rect(sc, 0.0, 0.0, w, h), block, orient, False)
        if w - 2 * t >= 20.0 and h - 2 * t >= 20.0:
            _rect(sc, t, t, w - t, h - t)
            for j in range(2):  # the hole's vertices in reverse order
                t0, t1 = sc[j, 0], sc[j, 1]
                sc[j, 0], sc[j, 1] = sc[3 - j, 0], sc[3 - j, 1]
                sc[3 - j, 0], sc[3 - j, 1] = t0, t1
            _emit_ring(out, sc, 4, block, orient, True)
        _end_building(out)
    elif r < 0.55:  # C- or U-shaped courtyard open in one place
        t = rng.uniform(12.0, 20.0)
        inner = w - 2 * t
        if rng.random() < 0.4:  # U: open over the full courtyard width
            k = _comb(sc, w, h, t, t, 2)
        else:  # C: a narrow opening somewhere along the open side
            gap = rng.uniform(18.0, min(30.0, inner - 8.0))
            lo = t + 3.0 + gap / 2.0
            hi = w - t - 3.0 - gap / 2.0
            k = _c_shape(sc, w, h, t, rng.uniform(lo, hi), gap)
        _emit_ring(out, sc, k, block, orient, False)
        _end_building(out)
    elif r < 0.7:  # comb of dead-end alleys (E-shape or thin long walls on a spine)
        thin = rng.random() < 0.5
        tooth = rng.uniform(5.0, 8.0) if thin else rng.uniform(12.0, 18.0)
        spine = rng.uniform(8.0, 14.0)
        k_max = int((w + 18.0) // (tooth + 18.0))
        k = rng.integers(2, max(3, min(k_max, 4) + 1))
        k = min(k, max(2, k_max))
        _emit_ring(out, sc, _comb(sc, w, h, tooth, spine, k), block, orient, False)
        _end_building(out)
    elif r < 0.85:  # free-standing long walls with corridors of >= 18 m between them
        thick = rng.uniform(4.0, 8.0)
        k_max = int((w + 18.0) // (thick + 18.0))
        k = rng.integers(2, max(3, min(k_max, 4) + 1))
        k = min(k, max(1, k_max))
        step = (w - thick - 0.0) / (k - 1) if k > 1 else 0.0  # numpy.linspace(0, w - thick, k)
        for j in range(k):
            a = j * step + 0.0 if j < k - 1 else (w - thick if k > 1 else 0.0)
            _rect_building(out, sc, block, orient, a, 0.0, a + thick, h)
    else:  # a dead-end alley: two rows of buildings capped by a third one
        alley = rng.uniform(16.0, 22.0)
        cap = rng.uniform(15.0, 30.0)
        side = (w - alley) / 2.0
        _rect_building(out, sc, block, orient, 0.0, cap + 2.0, side, h)
        _rect_building(out, sc, block, orient, w - side, cap + 2.0, w, h)
        _rect_building(out, sc, block, orient, 0.0, 0.0, w, cap)


@nb.njit(cache=True)
def _layout_city(kind, rows, cols, setbacks, off_n, off_e, rng):  # type: ignore[no-untyped-def]
    """Lay out every block, row by row: (xy, ring_start, building_ring_start)."""
    n_blocks = rows.shape[0] * cols.shape[0]
    xy = np.empty((n_blocks * _MAX_POINTS_PER_BLOCK, 2))
    ring_start = np.zeros(n_blocks * _MAX_RINGS_PER_BLOCK + 1, np.int64)
    building_ring_start = np.zeros(n_blocks * _MAX_RINGS_PER_BLOCK + 1, np.int64)
    cnt = np.zeros(3, np.int64)  # points, rings, buildings so far
    out = (xy, ring_start, building_ring_start, cnt)
    sc = np.empty((64, 2))
    for r in range(rows.shape[0]):
        for c in range(cols.shape[0]):
            sb = setbacks[r, c]
            block = (
                off_n + rows[r, 0] + sb,
                off_e + cols[c, 0] + sb,
                off_n + rows[r, 1] - sb,
                off_e + cols[c, 1] - sb,
            )
            if kind == 0:
                _blocks_type_i(out, sc, block, rng)
            elif kind == 1:
                _blocks_type_ii(out, sc, block, rng)
            elif kind == 2:
                _blocks_type_iii(out, sc, block, rng)
            else:
                _blocks_type_iv(out, sc, block, rng)
    return (
        xy[: cnt[0]].copy(),
        ring_start[: cnt[1] + 1].copy(),
        building_ring_start[: cnt[2] + 1].copy(),
    )


def _street_grid(
    length_m: float, p: _KindParams, rng: np.random.Generator
) -> list[tuple[float, float]]:
    """Block intervals along one axis of [0, length_m], with a street at both map edges."""
    mean = 0.5 * (p.block_m[0] + p.block_m[1]) + 0.5 * (p.street_m[0] + p.street_m[1])
    n_blocks = max(1, int(round((length_m - p.street_m[1]) / mean)))
    blocks = rng.uniform(*p.block_m, size=n_blocks)
    streets = rng.uniform(*p.street_m, size=n_blocks + 1)
    streets[0] = streets[-1] = p.street_m[1]  # wide ring road along the map edge
    free = length_m - streets.sum()
    blocks *= free / blocks.sum()
    b, s = blocks.tolist(), streets.tolist()  # the same doubles, without numpy scalars
    out = []
    pos = s[0]
    for i in range(n_blocks):
        out.append((pos, pos + b[i]))
        pos += b[i] + s[i + 1]
    return out


def generate_city(
    kind: str,
    rng: np.random.Generator,
    *,
    size_m: tuple[float, float] = (1300.0, 1300.0),
    scale: float = 1.0,
) -> World:
    """Generate a random city of one paper type.

    Parameters
    ----------
    kind:
        ``"I"``, ``"II"``, ``"III"``, ``"IV"`` or ``"mixed"`` (one of the four drawn
        uniformly from ``rng``; the returned world's ``kind`` is the drawn type).
    rng:
        Source of all randomness; the same state gives the same city.
    size_m:
        (north, east) extent of the map at ``scale`` 1, metres.
    scale:
        Multiplies the map *area* (Fig. 9 sweep): both sides grow by ``sqrt(scale)`` with
        the same block statistics.

    Returns
    -------
    World
        Bounds centred on the origin, ``(-N/2, -E/2, N/2, E/2)``; heights U(30, 200) m.

    """
    if kind == "mixed":
        kind = CITY_KINDS[int(rng.integers(0, len(CITY_KINDS)))]
    if kind not in _PARAMS:
        raise ValueError(f"unknown city kind {kind!r}; allowed: {', '.join(CITY_KINDS)}, mixed")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    p = _PARAMS[kind]
    side = math.sqrt(scale)
    len_n = float(size_m[0]) * side
    len_e = float(size_m[1]) * side
    if not (len_n >= MIN_SIDE_M and len_e >= MIN_SIDE_M):
        raise ValueError(
            f"map sides must be >= {MIN_SIDE_M:g} m, got {len_n:g} x {len_e:g} m "
            f"(size_m={tuple(size_m)}, scale={scale})"
        )
    rows = _street_grid(len_n, p, rng)
    cols = _street_grid(len_e, p, rng)
    off_n = -0.5 * len_n
    off_e = -0.5 * len_e
    setbacks = rng.uniform(*p.setback_m, size=(len(rows), len(cols)))
    xy, ring_start, building_ring_start = _layout_city(
        _KIND_CODE[kind], np.array(rows), np.array(cols), setbacks, off_n, off_e, rng
    )
    heights = rng.uniform(*HEIGHT_RANGE_M, size=len(building_ring_start) - 1)
    return World.from_footprints(
        Footprints(xy, ring_start, building_ring_start, heights),
        bounds_m=(off_n, off_e, -off_n, -off_e),
        kind=kind,
    )


# --------------------------------------------------------------------------------------
# free space and mission sampling
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Obstacles:
    """Shapely view of the buildings taller than one altitude (for ``clearance_at``)."""

    filled: np.ndarray  # exteriors without holes (a point in a closed courtyard is trapped)
    filled_tree: shapely.STRtree
    full_index: np.ndarray  # building indices of the obstacles
    full: list  # lazily built polygons with holes (for clearance_at)


_CACHE: weakref.WeakKeyDictionary[World, dict[float, _Obstacles]] = weakref.WeakKeyDictionary()


def _obstacles(world: World, altitude_m: float) -> _Obstacles:
    per_alt = _CACHE.setdefault(world, {})
    key = float(altitude_m)
    obs = per_alt.get(key)
    if obs is None:
        idx = np.array(
            [i for i, b in enumerate(world.buildings) if b.height_m > altitude_m], dtype=np.int64
        )
        if idx.size:
            exts = [world.buildings[i].exterior for i in idx]
            coords = np.vstack([np.vstack([r, r[:1]]) for r in exts])
            ring_id = np.repeat(np.arange(len(exts)), [len(r) + 1 for r in exts])
            filled = shapely.polygons(shapely.linearrings(coords, indices=ring_id))
        else:
            filled = np.empty(0, dtype=object)
        obs = _Obstacles(filled, shapely.STRtree(filled), idx, [])
        per_alt[key] = obs
    return obs


#: Cell of the grid that lists the obstacles near each point in ``free_mask``, metres.
_FREE_CELL_M = 50.0


@nb.njit(cache=True, error_model="numpy")
def _free_kernel(xy, ring_start, exteriors, pn, pe, clearance_m, ok):  # type: ignore[no-untyped-def]
    """Clear ``ok[i]`` where point i is inside or within ``clearance_m`` of an exterior."""
    n_ext = exteriors.shape[0]
    box = np.empty((n_ext, 4))  # each exterior's bounding box grown by the clearance
    for k in range(n_ext):
        s, e = ring_start[exteriors[k]], ring_start[exteriors[k] + 1]
        box[k, 0], box[k, 1] = xy[s:e, 0].min() - clearance_m, xy[s:e, 1].min() - clearance_m
        box[k, 2], box[k, 3] = xy[s:e, 0].max() + clearance_m, xy[s:e, 1].max() + clearance_m
    # a grid over the boxes lists, per cell, the exteriors whose box meets it
    g_n, g_e = box[:, 0].min(), box[:, 1].min()
    cell = _FREE_CELL_M
    nx = int(np.floor((box[:, 2].max() - g_n) / cell)) + 1
    ny = int(np.floor((box[:, 3].max() - g_e) / cell)) + 1
    counts = np.zeros(nx * ny + 1, np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            counts = np.cumsum(counts)
            items = np.empty(counts[-1], np.int64)
            cursor = counts[:-1].copy()
        for k in range(n_ext):
            i0 = int(np.floor((box[k, 0] - g_n) / cell))
            i1 = int(np.floor((box[k, 2] - g_n) / cell))
            j0 = int(np.floor((box[k, 1] - g_e) / cell))
            j1 = int(np.floor((box[k, 3] - g_e) / cell))
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if pass_ == 0:
                        counts[i * ny + j + 1] += 1
                    else:
                        items[cursor[i * ny + j]] = k
                        cursor[i * ny + j] += 1
    c2 = clearance_m * clearance_m
    for i in range(pn.shape[0]):
        if not ok[i]:
            continue
        p, q = pn[i], pe[i]
        ci, cj = np.floor((p - g_n) / cell), np.floor((q - g_e) / cell)
        if not (ci >= 0 and cj >= 0 and ci < nx and cj < ny):  # (NaN: outside too)
            continue
        c0 = int(ci) * ny + int(cj)
        for t in range(counts[c0], counts[c0 + 1]):
            k = items[t]
            if p < box[k, 0] or q < box[k, 1] or p > box[k, 2] or q > box[k, 3]:
                continue
            s, e = ring_start[exteriors[k]], ring_start[exteriors[k] + 1]
            # inside the filled exterior (crossings of a ray towards +north), or within
            # the clearance of one of its edges a-b; few branches (points are random)
            crossings = 0
            d2_min = np.inf
            an, ae = xy[e - 1, 0], xy[e - 1, 1]
            for m in range(s, e):
                bn, be = xy[m, 0], xy[m, 1]
                dn, de = bn - an, be - ae
                un, ue = p - an, q - ae
                straddles = (ae > q) != (be > q)
                crossings += straddles and p < an + ue * dn / de
                along = un * dn + ue * de
                len2 = dn * dn + de * de
                f = min(max(along / len2, 0.0), 1.0) if len2 > 0.0 else 0.0
                rn, re = un - f * dn, ue - f * de
                d2_min = min(d2_min, rn * rn + re * re)
                an, ae = bn, be
            inside = crossings % 2 == 1
            near = d2_min <= c2
            if inside or near:
                ok[i] = False
                break


def free_mask(
    world: World,
    altitude_m: float,
    north_m: np.ndarray,
    east_m: np.ndarray,
    *,
    clearance_m: float = 0.0,
    margin_m: float = 0.0,
) -> np.ndarray:
    """Which points are in free space at ``altitude_m``; (k,) bool.

    Free means inside the map bounds shrunk by ``margin_m`` and farther than
    ``clearance_m`` from every building taller than the altitude (measured to its filled
    exterior, so a closed courtyard of an obstacle counts as blocked: it cannot be reached).
    """
    north_m = np.ascontiguousarray(north_m, dtype=np.float64).reshape(-1)
    east_m = np.ascontiguousarray(east_m, dtype=np.float64).reshape(-1)
    n0, e0, n1, e1 = world.bounds_m
    ok = (
        (north_m >= n0 + margin_m)
        & (north_m <= n1 - margin_m)
        & (east_m >= e0 + margin_m)
        & (east_m <= e1 - margin_m)
    )
    fp = world.footprints
    exteriors = fp.exterior_rings()[fp.heights_m > altitude_m]
    if exteriors.size and ok.any():
        _free_kernel(
            fp.xy_m, fp.ring_start, exteriors, north_m, east_m, max(float(clearance_m), 0.0), ok
        )
    return ok


def sample_mission(
    world: World,
    rng: np.random.Generator,
    *,
    altitude_m: float,
    min_distance_m: float,
    max_distance_m: float,
    clearance_m: float = 15.0,
    max_tries: int = 1000,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw a departure and a destination in free space at ``altitude_m``.

    Both points are inside the bounds with a margin of ``clearance_m``, at least
    ``clearance_m`` from every building taller than the altitude (see :func:`free_mask`),
    and their straight-line distance lies in ``[min_distance_m, max_distance_m]``.

    Returns
    -------
    (departure, destination)
        Two float64 arrays of shape (2,), (north_m, east_m).

    Raises
    ------
    ValueError
        If the distances are inconsistent or no such pair is found in ``max_tries``
        candidate points.

    """
    if not (0.0 <= min_distance_m <= max_distance_m) or not np.isfinite(max_distance_m):
        raise ValueError(
            f"need 0 <= min_distance_m <= max_distance_m, got {min_distance_m}, {max_distance_m}"
        )
    n0, e0, n1, e1 = world.bounds_m
    m = clearance_m
    if n1 - n0 <= 2 * m or e1 - e0 <= 2 * m:
        raise ValueError("map too small for the requested clearance")
    if math.hypot(n1 - n0 - 2 * m, e1 - e0 - 2 * m) < min_distance_m:
        raise ValueError(f"min_distance_m={min_distance_m} exceeds the map diagonal")
    tries = 0
    batch = 32
    while tries < max_tries:
        dn = rng.uniform(n0 + m, n1 - m, size=batch)
        de = rng.uniform(e0 + m, e1 - m, size=batch)
        tries += batch
        ok = free_mask(world, altitude_m, dn, de, clearance_m=clearance_m, margin_m=m)
        for i in np.flatnonzero(ok):
            # uniform over the annulus area
            r = np.sqrt(rng.uniform(min_distance_m**2, max_distance_m**2, size=batch))
            th = rng.uniform(-math.pi, math.pi, size=batch)
            gn = dn[i] + r * np.cos(th)
            ge = de[i] + r * np.sin(th)
            tries += batch
            good = free_mask(world, altitude_m, gn, ge, clearance_m=clearance_m, margin_m=m)
            if good.any():
                j = int(np.flatnonzero(good)[0])
                return np.array([dn[i], de[i]]), np.array([gn[j], ge[j]])
            if tries >= max_tries:
                break
    raise ValueError(
        f"no free departure/destination pair at {altitude_m} m with distance in "
        f"[{min_distance_m}, {max_distance_m}] m after {max_tries} tries"
    )


def clearance_at(world: World, altitude_m: float, north_m: float, east_m: float) -> float:
    """Distance in metres from a point to the nearest wall of an obstacle at ``altitude_m``.

    Positive in free space (a closed courtyard is free space here), negative inside a
    building taller than the altitude (minus the distance to its nearest wall), 0 on a
    wall, ``inf`` when nothing is taller than the altitude.
    """
    obs = _obstacles(world, altitude_m)
    if not len(obs.filled):
        return math.inf
    if not obs.full:
        for i in obs.full_index:
            rings = world.buildings[int(i)].rings
            obs.full.append(shapely.Polygon(rings[0], rings[1:]))
    pt = shapely.Point(north_m, east_m)
    holders = obs.filled_tree.query(pt, predicate="intersects")
    for k in holders:
        poly = obs.full[int(k)]
        if poly.contains(pt):
            return -float(poly.boundary.distance(pt))
    if len(holders):  # on a wall, or in a courtyard: walls of the holder bound the answer
        best = min(float(obs.full[int(k)].boundary.distance(pt)) for k in holders)
        near = obs.filled_tree.query(pt, predicate="dwithin", distance=best)
        return min([best] + [float(obs.full[int(k)].boundary.distance(pt)) for k in near])
    _, dist = obs.filled_tree.query_nearest(pt, return_distance=True)
    return float(np.min(dist))
