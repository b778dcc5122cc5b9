"""The cities the env flies in: world specs, the pool of cities, and mission sampling.

A world spec (``I`` .. ``IV``, ``mixed``, ``mix:LIST`` or a ``.geojson`` path) names where
missions happen (:func:`parse_world_spec`, :func:`draw_kind`). :class:`WorldPool` keeps the
cities the batched core (:class:`fdm.env.NavCore`) flies in, keyed by (kind, seed), with
reference counts, one packed ray-casting index over all of them, their free points and
their occupancy grids. :func:`make_missions` draws the fixed evaluation missions
(:class:`MissionSpec`) that every policy evaluated with the same seed flies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba as nb
import numpy as np

from fdm.config import EnvConfig, make_config
from fdm.errors import UsageError
from fdm.world import World

#: A free point is enclosed (``mission_enclosed_fraction``) when at least
#: ENCLOSURE_MIN_BLOCKED of ENCLOSURE_BEAMS beams around it meet a wall within range.
ENCLOSURE_BEAMS = 16
ENCLOSURE_MIN_BLOCKED = 12


@dataclass(frozen=True)
class MissionSpec:
    """One evaluation mission: a city (kind + seed, or a fixed world) and two points."""

    mission_id: int
    world_kind: str
    world_seed: int
    departure_ne_m: tuple[float, float]
    destination_ne_m: tuple[float, float]
    initial_yaw_rad: float


class WorldPool:
    """Cities keyed by (kind, seed), with reference counts and one packed ray index."""

    def __init__(self, cfg: EnvConfig, fixed_world: World | None) -> None:
        self.cfg = cfg
        self.fixed_world = fixed_world
        self.keys: list[tuple[str, int]] = []
        self.worlds: list[World] = []
        self.refcount: list[int] = []
        self.free_points: list[np.ndarray] = []
        self.enclosed: list[np.ndarray | None] = []
        self.single: list[Any] = []
        self.grids: list[Any] = []
        self.pack: Any = None
        self.bounds_m = np.zeros((0, 4))
        self._dirty = True

    def slot_of(self, key: tuple[str, int]) -> int | None:
        try:
            return self.keys.index(key)
        except ValueError:
            return None

    def add(
        self, key: tuple[str, int], capacity: int, protected: Sequence[tuple[str, int]] = ()
    ) -> int:
        """Slot index for ``key``, generating the city if needed.

        A new city takes the slot of a city no agent flies in (and that is not in
        ``protected``) once ``capacity`` slots exist.
        """
        slot = self.slot_of(key)
        if slot is not None:
            return slot
        world = self._make_world(key)
        free: list[int] = []
        if len(self.keys) >= capacity:
            free = [
                i for i, r in enumerate(self.refcount) if r == 0 and self.keys[i] not in protected
            ]
        if free:
            slot = free[0]
            self.keys[slot], self.worlds[slot], self.refcount[slot] = key, world, 0
            self.free_points[slot] = np.zeros((0, 2))
            self.enclosed[slot] = None
            self.single[slot] = None
            self.grids[slot] = None
        else:
            slot = len(self.keys)
            self.keys.append(key)
            self.worlds.append(world)
            self.refcount.append(0)
            self.free_points.append(np.zeros((0, 2)))
            self.enclosed.append(None)
            self.single.append(None)
            self.grids.append(None)
        self._dirty = True
        return slot

    def _make_world(self, key: tuple[str, int]) -> World:
        if self.fixed_world is not None:
            return self.fixed_world
        from fdm.cities import generate_city

        kind, seed = key
        return generate_city(kind, np.random.default_rng(seed), scale=self.cfg.world_scale)

    def index(self) -> Any:
        """The packed ray-casting index over all slots (rebuilt when slots changed).

        Each city keeps its own single-world index, built once when it enters the pool;
        a change of slots only concatenates them.
        """
        if self._dirty:
            from fdm.geometry import PackedIndex

            alt = self.cfg.altitude_m
            for slot, w in enumerate(self.worlds):
                if self.single[slot] is None:
                    self.single[slot] = PackedIndex.build([(w.obstacle_segments(alt), w.bounds_m)])
            self.pack = PackedIndex.concat(self.single)
            self.bounds_m = np.array([w.bounds_m for w in self.worlds], dtype=np.float64)
            self._dirty = False
            for slot, w in enumerate(self.worlds):
                if len(self.free_points[slot]) == 0:
                    self.free_points[slot] = self._sample_free_points(slot, w)
        return self.pack

    def grid(self, slot: int, block_m: float | None = None) -> Any:
        """The occupancy grid of ``slot`` for geodesic distances (built once per city).

        ``block_m`` other than the default wall margin gets its own grid (cached too).
        """
        from fdm.geodesic import GEODESIC_BLOCK_M, OccupancyGrid

        block = GEODESIC_BLOCK_M if block_m is None else float(block_m)
        if self.grids[slot] is None:
            self.grids[slot] = {}
        cache = self.grids[slot]
        if block not in cache:
            self.index()
            w = self.worlds[slot]
            cache[block] = OccupancyGrid.build(self.single[slot], w.bounds_m, block_m=block)
        return cache[block]

    def enclosed_points(self, slot: int) -> np.ndarray:
        """The free points of ``slot`` that are enclosed (see ``mission_enclosed_fraction``).

        At least 12 of 16 beams (every 22.5 deg) from the point meet a wall within the
        range-finder range. Computed once per city; (k, 2), possibly empty.
        """
        cached = self.enclosed[slot]
        if cached is None:
            from fdm.geometry import cast_rays

            self.index()
            pts = self.free_points[slot]
            offsets = np.deg2rad(np.arange(ENCLOSURE_BEAMS) * 360.0 / ENCLOSURE_BEAMS)
            rng_m = self.cfg.range_max_m
            ranges = cast_rays(
                self.single[slot], np.zeros(len(pts), np.int64), pts[:, 0], pts[:, 1],
                np.zeros(len(pts)), offsets, rng_m,
            )  # fmt: skip
            cached = pts[(ranges < rng_m).sum(axis=1) >= ENCLOSURE_MIN_BLOCKED]
            self.enclosed[slot] = cached
        return cached

    def _sample_free_points(self, slot: int, world: World, n: int = 1024) -> np.ndarray:
        """Points in free space at the flight altitude with the mission clearance.

        A closed courtyard of an obstacle counts as blocked (it cannot be flown into).
        """
        from fdm.cities import free_mask

        c = self.cfg.mission_clearance_m
        n0, e0, n1, e1 = world.bounds_m
        margin = max(c, 2.0 * self.cfg.goal_radius_m)
        kind, seed = self.keys[slot]
        kinds = ("I", "II", "III", "IV", "geojson")
        rng = np.random.default_rng([kinds.index(kind) if kind in kinds else 9, seed, 7])
        pts = np.column_stack(
            [rng.uniform(n0 + margin, n1 - margin, n), rng.uniform(e0 + margin, e1 - margin, n)]
        )
        ok = free_mask(
            world, self.cfg.altitude_m, pts[:, 0], pts[:, 1], clearance_m=c, margin_m=margin
        )
        free = pts[ok]
        if len(free) < 2:
            raise UsageError(
                f"world {world.name or world.kind!r} has no free space at {self.cfg.altitude_m} m"
            )
        return free


def sample_mission_points(
    pts: np.ndarray, rng: np.random.Generator, lo_m: float, hi_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Departure and destination among free points ``pts`` (k, 2), ``lo_m``..``hi_m`` apart.

    When no pair in the distance band turns up within the tries (a small map), the pair
    closest to the band is used.
    """
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for _ in range(16):
        d = pts[int(rng.integers(len(pts)))]
        cand = pts[rng.integers(len(pts), size=64)]
        dist = np.hypot(cand[:, 0] - d[0], cand[:, 1] - d[1])
        ok = np.flatnonzero((dist >= lo_m) & (dist <= hi_m))
        if ok.size:
            return d.copy(), cand[ok[0]].copy()
        miss = np.maximum(lo_m - dist, dist - hi_m)
        j = int(np.argmin(miss))
        if best is None or miss[j] < best[0]:
            best = (float(miss[j]), d.copy(), cand[j].copy())
    assert best is not None
    return best[1], best[2]


def sample_mission_batch(
    pts: np.ndarray, rng: np.random.Generator, lo_m: float, hi_m: float, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """``k`` (departure, destination) pairs at once, as :func:`sample_mission_points`."""
    dep_idx = rng.integers(len(pts), size=k)
    cand_idx = rng.integers(len(pts), size=(k, 64))
    dep, goal, missed = _first_in_band(pts, dep_idx, cand_idx, lo_m, hi_m)
    for i in np.flatnonzero(missed):
        dep[i], goal[i] = sample_mission_points(pts, rng, lo_m, hi_m)
    return dep, goal


@nb.njit(cache=True)
def _first_in_band(pts, dep_idx, cand_idx, lo_m, hi_m):  # type: ignore[no-untyped-def]
    """Per departure, its first candidate ``lo_m``..``hi_m`` away (the first one if none)."""
    k = dep_idx.shape[0]
    dep = np.empty((k, 2))
    goal = np.empty((k, 2))
    missed = np.ones(k, dtype=np.bool_)
    for i in range(k):
        d = pts[dep_idx[i]]
        dep[i, 0], dep[i, 1] = d[0], d[1]
        pick = cand_idx[i, 0]
        for j in range(cand_idx.shape[1]):
            c = pts[cand_idx[i, j]]
            dist = np.hypot(c[0] - d[0], c[1] - d[1])
            if dist >= lo_m and dist <= hi_m:
                pick = cand_idx[i, j]
                missed[i] = False
                break
        goal[i, 0], goal[i, 1] = pts[pick, 0], pts[pick, 1]
    return dep, goal, missed


def parse_world_spec(spec: str | World) -> tuple[str, World | None]:
    """Parse a world spec: ('I'..'IV'|'mix:I,IV,...', None) or ('geojson', World).

    ``mixed`` is ``mix:I,II,III,IV``. A .geojson path is loaded; a :class:`World` object is
    used as it is.
    """
    if isinstance(spec, World):
        return "geojson", spec
    s = str(spec)
    if s.upper() in ("I", "II", "III", "IV"):
        return s.upper(), None
    if s.lower() == "mixed":
        s = "mix:I,II,III,IV"
    if s.lower().startswith("mix:"):
        kinds = [k.strip().upper() for k in s[4:].split(",") if k.strip()]
        bad = [k for k in kinds if k not in ("I", "II", "III", "IV")]
        if not kinds or bad:
            raise UsageError(
                f"world {spec!r}: 'mix:' takes a comma list of I, II, III, IV (a type listed "
                "twice is drawn twice as often), e.g. mix:I,II,III,IV,IV"
            )
        return "mix:" + ",".join(kinds), None
    if s.lower().endswith((".geojson", ".json")):
        from fdm.geojson import load_geojson

        return "geojson", load_geojson(s)
    raise UsageError(
        f"world must be I, II, III, IV, mixed, mix:LIST or a .geojson path, got {spec!r}"
    )


def draw_kind(kind: str, rng: np.random.Generator) -> str:
    """The city type of a new episode: uniform over a 'mix:...' list, else ``kind`` itself."""
    if kind.startswith("mix:"):
        kinds = kind[4:].split(",")
        return kinds[int(rng.integers(len(kinds)))]
    return kind


def make_missions(
    world: str,
    n: int,
    seed: int,
    cfg: EnvConfig | None = None,
    missions_per_world: int = 10,
) -> list[MissionSpec]:
    """A reproducible list of ``n`` missions in cities of kind ``world``.

    Every ``missions_per_world`` missions share one city. Same arguments, same list,
    whatever policy flies them — so evaluations of different policies are comparable.
    """
    cfg = cfg or make_config(world=world)
    if cfg.world != world:
        import dataclasses

        cfg = dataclasses.replace(cfg, world=world)
    core_kind, fixed = parse_world_spec(world)
    rng = np.random.default_rng(seed)
    out: list[MissionSpec] = []
    lo, hi = cfg.mission_min_distance_m, cfg.mission_max_distance_m
    while len(out) < n:
        kind = draw_kind(core_kind, rng)
        key = ("geojson", 0) if fixed is not None else (kind, int(rng.integers(2**31 - 1)))
        pool = WorldPool(cfg, fixed)
        slot = pool.add(key, 1)
        pool.index()
        for _ in range(min(missions_per_world, n - len(out))):
            d, g = sample_mission_points(pool.free_points[slot], rng, lo, hi)
            out.append(
                MissionSpec(
                    mission_id=len(out),
                    world_kind=key[0],
                    world_seed=key[1],
                    departure_ne_m=(float(d[0]), float(d[1])),
                    destination_ne_m=(float(g[0]), float(g[1])),
                    initial_yaw_rad=float(rng.uniform(-math.pi, math.pi)),
                )
            )
    return out
