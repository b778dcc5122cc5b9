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
injected ``numpy.random.Generator``: the same generator state gives the same city.

Rings are stored in the RFC 7946 orientation of the (east, north) plane: exterior
counter-clockwise, holes clockwise (seen with east on x and north on y).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from fdm.world import Building, World

#: Procedural city types of the paper (Fig. 3).
CITY_KINDS: tuple[str, ...] = ("I", "II", "III", "IV")

#: Building height distribution of the paper, metres.
HEIGHT_RANGE_M: tuple[float, float] = (30.0, 200.0)

_Ring = np.ndarray
_Shape = list[_Ring]  # exterior first, then holes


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


# --------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------


def _signed_area_en(ring: np.ndarray) -> float:
    """Shoelace area of a (k, 2) north/east ring in the (east, north) plane (CCW > 0)."""
    pts = ring.tolist()  # rings are short: plain Python beats numpy call overhead
    acc = 0.0
    n_prev, e_prev = pts[-1]
    for n, e in pts:
        acc += e_prev * n - e * n_prev
        n_prev, e_prev = n, e
    return 0.5 * acc


def orient_rings(rings: list[np.ndarray] | tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """Return rings with the exterior CCW and holes CW in the (east, north) plane."""
    out = []
    for i, ring in enumerate(rings):
        ccw = _signed_area_en(ring) > 0.0
        want_ccw = i == 0
        out.append(np.ascontiguousarray(ring if ccw == want_ccw else ring[::-1]))
    return tuple(out)


def _uv_to_ne(
    shape: _Shape, block: tuple[float, float, float, float], orient: int
) -> list[np.ndarray]:
    """Map a shape drawn in the block's canonical (u, v) frame to north/east metres.

    The canonical frame has its "open" side at v = H. ``orient`` 0..3 puts that side to
    the north, south, east or west. ``block`` is (n0, e0, n1, e1).
    """
    n0, e0, n1, e1 = block
    out = []
    for uv in shape:
        u = uv[:, 0]
        v = uv[:, 1]
        if orient == 0:
            ne = np.column_stack([n0 + v, e0 + u])
        elif orient == 1:
            ne = np.column_stack([n1 - v, e0 + u])
        elif orient == 2:
            ne = np.column_stack([n0 + u, e0 + v])
        else:
            ne = np.column_stack([n0 + u, e1 - v])
        out.append(ne)
    return out


def _canonical_size(block: tuple[float, float, float, float], orient: int) -> tuple[float, float]:
    """(W, H) of the canonical frame for a block and orientation."""
    n0, e0, n1, e1 = block
    if orient in (0, 1):
        return e1 - e0, n1 - n0
    return n1 - n0, e1 - e0


def _rect(u0: float, v0: float, u1: float, v1: float) -> np.ndarray:
    return np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]], dtype=np.float64)


def _comb(w: float, h: float, tooth_m: float, spine_m: float, k: int) -> np.ndarray:
    """A comb open at v = h: a spine of thickness ``spine_m`` and ``k`` teeth (k=2: a U)."""
    bay = (w - k * tooth_m) / (k - 1)
    starts = [j * (tooth_m + bay) for j in range(k)]
    starts[-1] = w - tooth_m
    pts: list[tuple[float, float]] = [(0.0, 0.0), (w, 0.0), (w, h)]
    for j in range(k - 1, 0, -1):
        a = starts[j]
        b = starts[j - 1] + tooth_m
        pts += [(a, h), (a, spine_m), (b, spine_m), (b, h)]
    pts.append((0.0, h))
    return np.array(pts, dtype=np.float64)


def _c_shape(w: float, h: float, t: float, gap_center: float, gap_m: float) -> np.ndarray:
    """A ring of thickness ``t`` around a courtyard, open by ``gap_m`` on the v = h side."""
    g0 = gap_center - gap_m / 2.0
    g1 = gap_center + gap_m / 2.0
    pts = [
        (0.0, 0.0),
        (w, 0.0),
        (w, h),
        (g1, h),
        (g1, h - t),
        (w - t, h - t),
        (w - t, t),
        (t, t),
        (t, h - t),
        (g0, h - t),
        (g0, h),
        (0.0, h),
    ]
    return np.array(pts, dtype=np.float64)


def _notched(w: float, h: float, rng: np.random.Generator) -> np.ndarray:
    """A rectangle with 1-3 rectangular notches and chamfers at its corners (L, T, Z ...)."""
    # corner order CCW: BL, BR, TR, TL; each gets None, ("notch", a, b) or ("chamfer", c)
    n_mod = int(rng.integers(1, 4))
    corners = rng.permutation(4)[:n_mod]
    mods: list[tuple[str, float, float] | None] = [None, None, None, None]
    for c in corners:
        if rng.random() < 0.75:
            a = w * rng.uniform(0.25, 0.45)
            b = h * rng.uniform(0.25, 0.45)
            mods[int(c)] = ("notch", a, b)
        else:
            s = min(w, h) * rng.uniform(0.15, 0.3)
            mods[int(c)] = ("chamfer", s, s)
    pts: list[tuple[float, float]] = []
    # corner positions and the direction of the two edges leaving it (along u, along v)
    corner_xy = [(0.0, 0.0, 1, 1), (w, 0.0, -1, 1), (w, h, -1, -1), (0.0, h, 1, -1)]
    for idx, (x, y, du, dv) in enumerate(corner_xy):
        m = mods[idx]
        if m is None:
            pts.append((x, y))
            continue
        kind, a, b = m
        # CCW: BL comes from the left edge (going down) and leaves along the bottom edge.
        p_in_v = (x, y + dv * b)  # on the vertical edge
        p_in_u = (x + du * a, y)  # on the horizontal edge
        p_mid = (x + du * a, y + dv * b)
        if idx in (0, 2):  # BL, TR: arrive on the vertical edge side
            seq = [p_in_v, p_mid, p_in_u] if kind == "notch" else [p_in_v, p_in_u]
        else:  # BR, TL: arrive on the horizontal edge side
            seq = [p_in_u, p_mid, p_in_v] if kind == "notch" else [p_in_u, p_in_v]
        pts += seq
    return np.array(pts, dtype=np.float64)


# --------------------------------------------------------------------------------------
# block layouts per type
# --------------------------------------------------------------------------------------


#: Shortest side of a lot that gets a building, metres.
_MIN_LOT_M = 20.0

#: Shortest map side accepted by :func:`generate_city`, metres.
MIN_SIDE_M = 200.0


def _split(lo: float, hi: float, parts: int, gap_m: float) -> list[tuple[float, float]]:
    """Split [lo, hi] into ``parts`` equal intervals separated by ``gap_m``.

    Fewer parts are used when a part would be shorter than ``_MIN_LOT_M``.
    """
    while parts > 1 and (hi - lo - gap_m * (parts - 1)) / parts < _MIN_LOT_M:
        parts -= 1
    size = (hi - lo - gap_m * (parts - 1)) / parts
    return [(lo + i * (size + gap_m), lo + i * (size + gap_m) + size) for i in range(parts)]


def _blocks_type_i(block: tuple[float, float, float, float], rng: np.random.Generator) -> list:
    n0, e0, n1, e1 = block
    gap = rng.uniform(16.0, 24.0)
    parts_n = int(rng.integers(1, 3))
    parts_e = int(rng.integers(1, 3))
    shapes = []
    for a0, a1 in _split(n0, n1, parts_n, gap):
        for b0, b1 in _split(e0, e1, parts_e, gap):
            if rng.random() < 0.3:
                continue
            inset = rng.uniform(0.0, 6.0, size=4)
            ring = np.array(
                [
                    [a0 + inset[0], b0 + inset[1]],
                    [a1 - inset[2], b0 + inset[1]],
                    [a1 - inset[2], b1 - inset[3]],
                    [a0 + inset[0], b1 - inset[3]],
                ]
            )
            shapes.append([ring])
    return shapes


def _blocks_type_ii(block: tuple[float, float, float, float], rng: np.random.Generator) -> list:
    n0, e0, n1, e1 = block
    parts_n = int(rng.integers(2, 4))
    parts_e = int(rng.integers(2, 4))
    ln = (n1 - n0) / parts_n
    le = (e1 - e0) / parts_e
    pad = 3.0  # each side of a lot, so rotated neighbours stay >= 6 m apart
    count = parts_n * parts_e
    keep = rng.random(count) >= 0.12
    ang = rng.uniform(-math.pi / 6.0, math.pi / 6.0, count)
    a = rng.uniform(0.6, 1.0, count)  # relative side lengths (north, east before rotation)
    b = rng.uniform(0.6, 1.0, count)
    c, sn = np.cos(ang), np.sin(ang)
    s_abs = np.abs(sn)
    # scale each rotated rectangle so its bounding box fits the lot
    k = np.minimum((ln - 2 * pad) / (a * c + b * s_abs), (le - 2 * pad) / (a * s_abs + b * c))
    hn, he = 0.5 * a * k, 0.5 * b * k
    ii, jj = np.divmod(np.arange(count), parts_e)
    nc = n0 + (ii + 0.5) * ln
    ec = e0 + (jj + 0.5) * le
    # corners (+-hn, +-he) rotated by ang: counter-clockwise in the (east, north) plane
    pn = np.stack([-hn, -hn, hn, hn], axis=1)
    pe = np.stack([-he, he, he, -he], axis=1)
    corners = np.stack(
        [
            nc[:, None] + c[:, None] * pn - sn[:, None] * pe,
            ec[:, None] + sn[:, None] * pn + c[:, None] * pe,
        ],
        axis=2,
    )
    return [[corners[q]] for q in np.flatnonzero(keep)]


def _blocks_type_iii(block: tuple[float, float, float, float], rng: np.random.Generator) -> list:
    n0, e0, n1, e1 = block
    gap = rng.uniform(15.0, 20.0)
    lots: list[tuple[float, float, float, float]]
    if rng.random() < 0.4:
        if n1 - n0 >= e1 - e0:
            lots = [(a0, e0, a1, e1) for a0, a1 in _split(n0, n1, 2, gap)]
        else:
            lots = [(n0, b0, n1, b1) for b0, b1 in _split(e0, e1, 2, gap)]
    else:
        lots = [block]
    shapes = []
    for lot in lots:
        orient = int(rng.integers(0, 4))
        w, h = _canonical_size(lot, orient)
        if rng.random() < 0.15:
            uv = _rect(0.0, 0.0, w, h)
        else:
            uv = _notched(w, h, rng)
        shapes.append(_uv_to_ne([uv], lot, orient))
    return shapes


def _blocks_type_iv(block: tuple[float, float, float, float], rng: np.random.Generator) -> list:
    orient = int(rng.integers(0, 4))
    w, h = _canonical_size(block, orient)
    r = rng.random()
    uv_shapes: list[_Shape] = []
    if r < 0.2:  # closed courtyard: a ring with a hole
        t = rng.uniform(12.0, 22.0)
        if w - 2 * t >= 20.0 and h - 2 * t >= 20.0:
            uv_shapes.append([_rect(0.0, 0.0, w, h), _rect(t, t, w - t, h - t)[::-1]])
        else:
            uv_shapes.append([_rect(0.0, 0.0, w, h)])
    elif r < 0.55:  # C- or U-shaped courtyard open in one place
        t = rng.uniform(12.0, 20.0)
        inner = w - 2 * t
        if rng.random() < 0.4:  # U: open over the full courtyard width
            uv_shapes.append([_comb(w, h, t, t, 2)])
        else:  # C: a narrow opening somewhere along the open side
            gap = rng.uniform(18.0, min(30.0, inner - 8.0))
            lo = t + 3.0 + gap / 2.0
            hi = w - t - 3.0 - gap / 2.0
            uv_shapes.append([_c_shape(w, h, t, rng.uniform(lo, hi), gap)])
    elif r < 0.7:  # comb of dead-end alleys (E-shape or thin long walls on a spine)
        thin = rng.random() < 0.5
        tooth = rng.uniform(5.0, 8.0) if thin else rng.uniform(12.0, 18.0)
        spine = rng.uniform(8.0, 14.0)
        k_max = int((w + 18.0) // (tooth + 18.0))
        k = int(rng.integers(2, max(3, min(k_max, 4) + 1)))
        k = min(k, max(2, k_max))
        uv_shapes.append([_comb(w, h, tooth, spine, k)])
    elif r < 0.85:  # free-standing long walls with corridors of >= 18 m between them
        thick = rng.uniform(4.0, 8.0)
        k_max = int((w + 18.0) // (thick + 18.0))
        k = int(rng.integers(2, max(3, min(k_max, 4) + 1)))
        k = min(k, max(1, k_max))
        starts = [0.0] if k == 1 else list(np.linspace(0.0, w - thick, k))
        for a in starts:
            uv_shapes.append([_rect(a, 0.0, a + thick, h)])
    else:  # a dead-end alley: two rows of buildings capped by a third one
        alley = rng.uniform(16.0, 22.0)
        cap = rng.uniform(15.0, 30.0)
        side = (w - alley) / 2.0
        uv_shapes.append([_rect(0.0, cap + 2.0, side, h)])
        uv_shapes.append([_rect(w - side, cap + 2.0, w, h)])
        uv_shapes.append([_rect(0.0, 0.0, w, cap)])
    return [_uv_to_ne(s, block, orient) for s in uv_shapes]


_LAYOUTS: dict[str, Callable[[tuple[float, float, float, float], np.random.Generator], list]] = {
    "I": _blocks_type_i,
    "II": _blocks_type_ii,
    "III": _blocks_type_iii,
    "IV": _blocks_type_iv,
}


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
    out = []
    pos = streets[0]
    for i in range(n_blocks):
        out.append((float(pos), float(pos + blocks[i])))
        pos += blocks[i] + streets[i + 1]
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
    layout = _LAYOUTS[kind]
    off_n = -0.5 * len_n
    off_e = -0.5 * len_e
    shapes: list[list[np.ndarray]] = []
    setbacks = rng.uniform(*p.setback_m, size=(len(rows), len(cols))).tolist()
    for r, (a0, a1) in enumerate(rows):
        for c, (b0, b1) in enumerate(cols):
            sb = setbacks[r][c]
            block = (off_n + a0 + sb, off_e + b0 + sb, off_n + a1 - sb, off_e + b1 - sb)
            shapes.extend(layout(block, rng))
    heights = rng.uniform(*HEIGHT_RANGE_M, size=len(shapes)).tolist()
    buildings = [
        Building(rings=orient_rings(shape), height_m=h)
        for shape, h in zip(shapes, heights, strict=True)
    ]
    return World(
        buildings=tuple(buildings),
        bounds_m=(off_n, off_e, -off_n, -off_e),
        kind=kind,
    )


# --------------------------------------------------------------------------------------
# free space and mission sampling
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Obstacles:
    """Shapely view of the buildings taller than one altitude."""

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
    north_m = np.asarray(north_m, dtype=np.float64).reshape(-1)
    east_m = np.asarray(east_m, dtype=np.float64).reshape(-1)
    n0, e0, n1, e1 = world.bounds_m
    ok = (
        (north_m >= n0 + margin_m)
        & (north_m <= n1 - margin_m)
        & (east_m >= e0 + margin_m)
        & (east_m <= e1 - margin_m)
    )
    obs = _obstacles(world, altitude_m)
    if len(obs.filled) and ok.any():
        sel = np.flatnonzero(ok)
        pts = shapely.points(north_m[sel], east_m[sel])
        if clearance_m > 0:
            hits = obs.filled_tree.query(pts, predicate="dwithin", distance=clearance_m)
        else:
            hits = obs.filled_tree.query(pts, predicate="intersects")
        ok[sel[np.unique(hits[0])]] = False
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
