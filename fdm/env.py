"""The city navigation environment: a batched pure core and its gymnasium adapters.

``NavCore`` steps N agents at once on plain arrays: the flight backend (kinematic or
JSBSim, see :mod:`fdm.vehicle`), the range finders and collision checks on the true
position (:mod:`fdm.geometry`), the noisy sensors and Kalman estimate
(:mod:`fdm.sensors`, :mod:`fdm.estimator`), the reward (eq. 9-11) and the outcomes.
``CityNavEnv`` (one agent) and ``CityNavVecEnv`` (N agents, native batched, per-agent
auto-reset) are thin gymnasium adapters over it, so both run exactly the same code.

Observation (``OBS_DIM = 12``, float32, every entry in [0, 1]), built by
:func:`build_observation` (:mod:`fdm.observation`) from the *estimate*, never from ground truth:
``[heading, d0 .. d8, d9, bearing]`` with heading = (yaw_est + pi) / 2pi, d_i = range_i /
range_max (beam i at -90 + 22.5 i degrees, negative to the left), d9 = distance to the
destination / distance_norm (clipped to 1), bearing = (bearing to the destination
relative to the heading + pi) / 2pi (0.5 = straight ahead).
Action: rho in [-1, 1]; the heading setpoint is yaw_est + rho * max_turn
(:func:`heading_command`), exactly what the companion sends over MAVLink.

Worlds: a single env generates a fresh city for every episode (seeded from the env's
RNG). The batched env flies its agents in a pool of ``world_pool_size`` cities and
replaces one city with a freshly generated one every max(``world_refresh_resets``,
N/2) episode starts, retiring old cities once no agent flies in them; this keeps the
stream of cities fresh at a cost the batched step can afford. A GeoJSON world is fixed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numba as nb
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from fdm import navstep
from fdm.config import EnvConfig, make_config
from fdm.errors import UsageError
from fdm.observation import build_observation, heading_command
from fdm.vehicle import FlightBackend, make_backend
from fdm.world import World

#: Observation size with the paper's nine beams (``EnvConfig.observation_size`` in general).
OBS_DIM = 12
OUTCOMES = ("success", "crash", "stray")
_RUNNING, _SUCCESS, _CRASH, _STRAY = 0, 1, 2, 3
_Arrays = tuple[np.ndarray, ...]
_OUTCOME_NAMES = np.array(["", "success", "crash", "stray"], dtype=object)
#: A free point is enclosed (``mission_enclosed_fraction``) when at least
#: ENCLOSURE_MIN_BLOCKED of ENCLOSURE_BEAMS beams around it meet a wall within range.
ENCLOSURE_BEAMS = 16
ENCLOSURE_MIN_BLOCKED = 12


#: Entries of ``NavCore.priv`` (geodesic distance, sin and cos of the path's direction).
PRIVILEGED_DIM = 3
PRIVILEGED_RADIUS_M = 15.0


def proximity_radius_m(cfg: EnvConfig, negligible: float = 1e-3) -> float:
    """How far to search for the nearest wall (the reward's d_min).

    Beyond this radius the obstacle penalty alpha * exp(-beta * d / scale) is below
    ``negligible`` (36 m with the paper's constants), so walls farther away are not
    searched and d_min is taken as the radius. Never more than the range-finder range.
    """
    rw = cfg.reward
    if rw.alpha <= negligible or rw.beta <= 0:
        return float(cfg.collision_distance_m) + 1.0
    r = rw.obstacle_scale_m / rw.beta * math.log(rw.alpha / negligible)
    return float(min(cfg.range_max_m, max(r, cfg.collision_distance_m + 1.0)))


@dataclass(frozen=True)
class MissionSpec:
    """One evaluation mission: a city (kind + seed, or a fixed world) and two points."""

    mission_id: int
    world_kind: str
    world_seed: int
    departure_ne_m: tuple[float, float]
    destination_ne_m: tuple[float, float]
    initial_yaw_rad: float


class _WorldPool:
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


def _sample_mission_points(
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


def _sample_mission_batch(
    pts: np.ndarray, rng: np.random.Generator, lo_m: float, hi_m: float, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """``k`` (departure, destination) pairs at once, as :func:`_sample_mission_points`."""
    dep_idx = rng.integers(len(pts), size=k)
    cand_idx = rng.integers(len(pts), size=(k, 64))
    dep, goal, missed = _first_in_band(pts, dep_idx, cand_idx, lo_m, hi_m)
    for i in np.flatnonzero(missed):
        dep[i], goal[i] = _sample_mission_points(pts, rng, lo_m, hi_m)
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


def _parse_world_spec(spec: str | World) -> tuple[str, World | None]:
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


def _draw_kind(kind: str, rng: np.random.Generator) -> str:
    """The city type of a new episode: uniform over a 'mix:...' list, else ``kind`` itself."""
    if kind.startswith("mix:"):
        kinds = kind[4:].split(",")
        return kinds[int(rng.integers(len(kinds)))]
    return kind


class NavCore:
    """N agents navigating cities: the pure batched step behind both gymnasium envs.

    State lives in arrays; randomness comes from the ``rng`` passed to ``reset``. Not
    a gymnasium object itself: ``reset_agents(mask)`` and ``step(actions)`` are all
    there is.
    """

    def __init__(
        self,
        cfg: EnvConfig,
        num_agents: int,
        *,
        pool_size: int | None = None,
        refresh_resets: int | None = None,
        missions: Sequence[MissionSpec] | None = None,
        world: World | None = None,
    ) -> None:
        from fdm.sensors import SensorSuite

        self.cfg = cfg
        self.n = int(num_agents)
        self.kind, fixed = _parse_world_spec(world if world is not None else cfg.world)
        self.pool = _WorldPool(cfg, fixed)
        self.pool_size = 1 if fixed is not None else int(pool_size or cfg.world_pool_size)
        # a big batch starts many episodes per step: scale the refresh interval with it
        self.refresh_resets = int(refresh_resets or max(cfg.world_refresh_resets, self.n // 2))
        # slots: the active cities, plus the older cities that agents not being reset still
        # fly in (at most n - 1 when one is reset); a full pool grows rather than evicts
        self.capacity = self.pool_size + self.n - 1
        self.missions = list(missions) if missions is not None else None
        self.next_mission = 0
        self.offsets_rad = cfg.range_finder_offsets_rad
        self.ahead = int(np.argmin(np.abs(self.offsets_rad)))  # the free-space reward's beam
        self.proximity_radius_m = proximity_radius_m(cfg)
        options = dict(cfg.fdm_options)
        if cfg.fdm == "kinematic":
            options.setdefault("turn_time_constant_s", cfg.kinematic_turn_time_constant_s)
            options.setdefault("max_yaw_rate_rad_s", cfg.kinematic_max_yaw_rate_rad_s)
            options.setdefault("accel_max_m_s2", cfg.kinematic_accel_max_m_s2)
            options.setdefault("lateral_accel_max_m_s2", cfg.kinematic_lateral_accel_max_m_s2)
        self.backend: FlightBackend = make_backend(
            cfg.fdm, self.n, altitude_m=cfg.altitude_m, speed_m_s=cfg.speed_m_s, **options
        )
        self.sensors = SensorSuite.from_config(cfg, self.n)
        self.rng = np.random.default_rng(0)
        n = self.n
        self.slot = np.full(n, -1, dtype=np.int64)
        self.goal = np.zeros((n, 2))
        self.steps = np.zeros(n, dtype=np.int64)
        self.left_area = np.zeros(n, dtype=bool)
        self.dist_prev = np.zeros(n)
        self.flown_m = np.zeros(n)
        self.ep_return = np.zeros(n)
        self.min_clearance_m = np.full(n, np.inf)
        self.mission_id = np.full(n, -1, dtype=np.int64)
        self.ranges_m = np.zeros((n, len(self.offsets_rad)))
        self.obs = np.zeros((n, cfg.observation_size), dtype=np.float32)
        # estimated positions flown (for the optional revisit memory of the observation)
        self.track = np.zeros((n, cfg.max_steps + 1, 2)) if cfg.obs_revisit_radius_m > 0 else None
        # per-agent geodesic distance field to its goal (the geodesic progress reward)
        self.geodesic = cfg.reward.progress_metric == "geodesic"
        self.fields: list[np.ndarray | None] = [None] * n
        self.prog_prev = np.zeros(n)
        self.priv = np.zeros((n, PRIVILEGED_DIM), dtype=np.float32)
        # per-agent field on the guidance grid, when the observation aims at a carrot
        self.carrot_fields: list[np.ndarray | None] = [None] * n
        # per-agent onboard map and its planner, when the carrot comes from exploring
        # (``map_params``: a ``fdm.mapping.MapParams``, None for its defaults;
        # ``map_prior(world)``: a fresh OnboardMap to start each mission from, or None)
        self.explorers: list[Any] = [None] * n
        self.ended_explorers: list[Any] = [None] * n  # each agent's previous mission's
        self.map_params: Any = None
        self.map_prior: Any = None
        self.time_s = 0.0
        # collision prevention (fdm.collision): where it acted at the last step, and on how
        # many steps of the current episode
        self.collision = cfg.collision.params(cfg.range_max_m, cfg.control_period_s)
        self.limiter_active = np.zeros(n, dtype=bool)
        self.limiter_steps = np.zeros(n, dtype=np.int64)
        # the fused step (fdm.navstep): parameters packed on first use, scratch arrays
        self.fused = True
        self._fused_par: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._fused_coll: tuple[np.ndarray, ...] | None = None  # navstep.pack_collision
        self._fused_config: bool | None = None  # the configuration part of fused_ok
        self._cmd, self._n0, self._e0 = np.zeros(n), np.zeros(n), np.zeros(n)
        self._crossed = np.zeros(n, dtype=bool)
        self._active: list[tuple[str, int]] = []
        self._resets_since_refresh = 0
        self._started = False

    # ------------------------------------------------------------------ worlds
    def _new_key(self) -> tuple[str, int]:
        if self.pool.fixed_world is not None:
            return ("geojson", 0)
        kind = _draw_kind(self.kind, self.rng)
        return (kind, int(self.rng.integers(2**31 - 1)))

    def _refresh(self) -> None:
        """Bring a fresh city into the pool of cities new episodes start in."""
        if self.pool.fixed_world is not None:
            if not self._active:
                self._active = [("geojson", 0)]
                self.pool.add(self._active[0], self.capacity)
            return
        while len(self._active) < self.pool_size:
            key = self._new_key()
            self.pool.add(key, self.capacity, self._active)
            self._active.append(key)
        if self._resets_since_refresh >= self.refresh_resets:
            self._resets_since_refresh = 0
            key = self._new_key()
            self._active.pop(0)
            self.pool.add(key, self.capacity, self._active)
            self._active.append(key)

    def world_of(self, agent: int) -> World:
        """The city agent ``agent`` flies in."""
        return self.pool.worlds[int(self.slot[agent])]

    # ------------------------------------------------------------------ reset
    def seed(self, seed: int | None) -> None:
        """Reseed the core's generator (mission, world and sensor randomness)."""
        self.rng = np.random.default_rng(seed)
        self._started = False

    def reset_agents(self, mask: np.ndarray) -> None:
        """Start new episodes for the agents in ``mask`` (N,) bool."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        self.limiter_steps[idx] = 0
        for i in idx:
            if self.slot[i] >= 0:
                self.pool.refcount[int(self.slot[i])] -= 1
        dep = np.zeros((self.n, 2))
        yaw0 = np.zeros(self.n)
        if self.missions is not None:
            for i in idx:
                m = self.missions[self.next_mission % len(self.missions)]
                self.mission_id[i] = m.mission_id
                self.next_mission += 1
                slot = self.pool.add((m.world_kind, m.world_seed), self.capacity)
                self.slot[i] = slot
                self.pool.refcount[slot] += 1
                dep[i] = m.departure_ne_m
                self.goal[i] = m.destination_ne_m
                yaw0[i] = m.initial_yaw_rad
            self.pool.index()
        else:
            self._resets_since_refresh += idx.size
            self._refresh()
            if len(self._active) > 1:
                choice = self.rng.integers(len(self._active), size=idx.size)
            else:  # the same: a draw from a range of one consumes no random bits
                choice = np.zeros(idx.size, dtype=np.int64)
            for i, c in zip(idx, choice, strict=True):
                slot = self.pool.add(self._active[int(c)], self.capacity, self._active)
                self.slot[i] = slot
                self.pool.refcount[slot] += 1
            self.pool.index()
            lo, hi = self.cfg.mission_min_distance_m, self.cfg.mission_max_distance_m
            slots = self.slot[idx]
            for slot in np.unique(slots):
                agents = idx[slots == slot]
                pts = self.pool.free_points[int(slot)]
                d, g = _sample_mission_batch(pts, self.rng, lo, hi, agents.size)
                dep[agents], self.goal[agents] = d, g
                if self.cfg.mission_enclosed_fraction > 0:
                    self._enclosed_departures(int(slot), agents, dep)
            yaw0[idx] = self.rng.uniform(-math.pi, math.pi, idx.size)
        if self.fused and self.fused_ok():
            self._reset_fused(idx, dep, yaw0)
            return
        self.backend.reset(mask, dep[:, 0], dep[:, 1], yaw0)
        self.sensors.reset(mask, self.backend.state, self.rng)
        self.steps[idx] = 0
        self.flown_m[idx] = 0.0
        self.ep_return[idx] = 0.0
        self.min_clearance_m[idx] = np.inf
        truth = self.backend.state
        self.dist_prev[idx] = np.hypot(
            self.goal[idx, 0] - truth.north_m[idx], self.goal[idx, 1] - truth.east_m[idx]
        )
        if self.geodesic or self.cfg.privileged_obs:
            for i in idx:
                grid = self.pool.grid(int(self.slot[i]))
                self.fields[i] = grid.distance_field(self.goal[i, 0], self.goal[i, 1])
            self.prog_prev[idx] = self._progress_distance(idx)
        if self.cfg.obs_goal == "carrot":
            from fdm.geodesic import GUIDE_BLOCK_M

            for i in idx:
                grid = self.pool.grid(int(self.slot[i]), GUIDE_BLOCK_M)
                self.carrot_fields[i] = grid.distance_field(self.goal[i, 0], self.goal[i, 1])
        if self.cfg.obs_goal == "explore":
            from fdm.mapping import ExploreGuide

            for i in idx:
                self.ended_explorers[i] = self.explorers[i]
                n0, e0, n1, e1 = (float(v) for v in self.pool.bounds_m[int(self.slot[i])])
                bounds = (n0, e0, n1, e1)
                prior = None if self.map_prior is None else self.map_prior(self.world_of(int(i)))
                self.explorers[i] = ExploreGuide(
                    [tuple(self.goal[i])], bounds_m=bounds, params=self.map_params, prior=prior
                )
        self._sense(idx)

    def _reset_fused(self, idx: np.ndarray, dep: np.ndarray, yaw0: np.ndarray) -> None:
        """The rest of ``reset_agents`` as one numba call (``fdm.navstep.reset``)."""
        par, ipar, offsets = self._fused_params()
        z = self.rng.standard_normal((4, self.n))  # gyro bias, first fix, compass
        z_range = navstep.range_noise(
            self.rng, self.cfg.range_noise_sigma_m, idx.size, len(self.offsets_rad)
        )
        self.backend.state.velocity_down_m_s[idx] = 0.0
        # KinematicFleet.reset: the speed state starts at cruise
        self.backend.ground_speed_m_s[idx] = self.backend.speed_m_s  # type: ignore[attr-defined]
        navstep.reset(
            idx, par, ipar, dep, yaw0, z, z_range, *self._fused_state(), offsets,
            self.pool.index().kernel_args,
        )  # fmt: skip

    def _fused_state(self) -> tuple[_Arrays, _Arrays, _Arrays, _Arrays, _Arrays]:
        """The state arrays the fused kernels take: (truth, sens, filt, est, nav)."""
        s, su, f = self.backend.state, self.sensors, self.sensors.filter
        e, g = su.estimate, su.gps
        return (
            (s.north_m, s.east_m, s.altitude_m, s.velocity_north_m_s, s.velocity_east_m_s,
             s.yaw_rad, s.yaw_rate_rad_s),
            (su._prev_yaw, su.gyro.bias_rad_s, g.next_fix_s, g.last_s, g.dropout_until_s),
            (f.pos, f.vel, f.p_pp, f.p_pv, f.p_vv, f.yaw, f.bias, f.h_yy, f.h_yb, f.h_bb),
            (e.north_m, e.east_m, e.velocity_north_m_s, e.velocity_east_m_s, e.yaw_rad,
             e.gps_valid, e.position_sigma_m),
            (self.goal, self.slot, self.pool.bounds_m, self.steps, self.dist_prev, self.flown_m,
             self.min_clearance_m, self.ep_return, self.ranges_m, self.obs, self._cmd,
             self._n0, self._e0),
        )  # fmt: skip

    def _enclosed_departures(self, slot: int, agents: np.ndarray, dep: np.ndarray) -> None:
        """Move a ``mission_enclosed_fraction`` share of ``agents`` to enclosed departures.

        The destination stays; the new departure is an enclosed point in the distance band
        from it when one exists (else the nearest to the band), so the mission length keeps
        its distribution.
        """
        pick = agents[self.rng.random(agents.size) < self.cfg.mission_enclosed_fraction]
        enc = self.pool.enclosed_points(slot)
        if pick.size == 0 or len(enc) == 0:
            return
        lo, hi = self.cfg.mission_min_distance_m, self.cfg.mission_max_distance_m
        for i in pick:
            cand = enc[self.rng.integers(len(enc), size=min(64, 4 * len(enc)))]
            dist = np.hypot(cand[:, 0] - self.goal[i, 0], cand[:, 1] - self.goal[i, 1])
            miss = np.maximum(lo - dist, dist - hi)
            ok = np.flatnonzero(miss <= 0.0)  # candidates are random: the first in band
            dep[i] = cand[int(ok[0]) if ok.size else int(np.argmin(miss))]

    def _sense(self, idx: np.ndarray | None = None) -> None:
        """Range finders on the true pose, observation from the estimate.

        ``idx`` restricts the update to those agents (after a partial reset).
        """
        from fdm.geometry import cast_rays

        sel = slice(None) if idx is None else idx
        truth = self.backend.state
        pack = self.pool.index()
        ranges = cast_rays(
            pack,
            self.slot[sel],
            truth.north_m[sel],
            truth.east_m[sel],
            truth.yaw_rad[sel],
            self.offsets_rad,
            self.cfg.range_max_m,
        )
        if self.cfg.range_noise_sigma_m > 0:
            noisy = ranges + self.rng.normal(0.0, self.cfg.range_noise_sigma_m, ranges.shape)
            ranges = np.clip(noisy, 0.0, self.cfg.range_max_m)
        self.ranges_m[sel] = ranges
        est = self.sensors.estimate
        if self.cfg.obs_goal == "destination":
            aim = self.goal[sel]
        elif self.cfg.obs_goal == "carrot":
            aim = self._carrots(idx)
        else:
            aim = self._explore(idx, ranges)
        base = build_observation(
            est.yaw_rad[sel],
            ranges,
            est.north_m[sel],
            est.east_m[sel],
            aim[:, 0],
            aim[:, 1],
            self.cfg,
        )
        self.obs[sel, : base.shape[1]] = base
        if self.cfg.privileged_obs:
            self._privileged(np.arange(self.n) if idx is None else idx)
        if self.track is not None:
            self.obs[sel, -1] = self._revisits(np.arange(self.n) if idx is None else idx)

    def _carrots(self, idx: np.ndarray | None) -> np.ndarray:
        """Carrot points (k, 2) of agents ``idx`` (all if None) from their estimates."""
        from fdm.geodesic import GUIDE_BLOCK_M, carrot_point

        agents = np.arange(self.n) if idx is None else idx
        est = self.sensors.estimate
        out = np.empty((agents.size, 2))
        for k, i in enumerate(agents):
            field = self.carrot_fields[i]
            assert field is not None
            grid = self.pool.grid(int(self.slot[i]), GUIDE_BLOCK_M)
            out[k] = carrot_point(grid, field, est.north_m[i], est.east_m[i], tuple(self.goal[i]))
        return out

    def _explore(self, idx: np.ndarray | None, ranges_m: np.ndarray) -> np.ndarray:
        """Onboard-map carrots (k, 2) of agents ``idx`` (all if None).

        Each agent's scan ``ranges_m`` (k, B), as its range finders report it, goes into its
        map at its *estimated* pose first (``fdm.mapping``: nothing of the world's geometry).
        """
        agents = np.arange(self.n) if idx is None else idx
        est = self.sensors.estimate
        out = np.empty((agents.size, 2))
        for k, i in enumerate(agents):
            guide = self.explorers[i]
            n, e = float(est.north_m[i]), float(est.east_m[i])
            guide.observe(n, e, float(est.yaw_rad[i]), ranges_m[k], self.offsets_rad,
                          self.cfg.range_max_m)  # fmt: skip
            out[k] = guide.aim(0, n, e)
        return out

    def _privileged(self, idx: np.ndarray) -> None:
        """``self.priv`` of agents ``idx`` from the true pose (see ``privileged_obs``)."""
        from fdm.geodesic import descent_offsets

        truth = self.backend.state
        geo = self._progress_distance(idx)
        self.priv[idx, 0] = np.minimum(
            np.nan_to_num(geo, posinf=1e9) / self.cfg.distance_norm_m, 2.0
        )
        for i in idx:
            field = self.fields[i]
            assert field is not None
            grid = self.pool.grid(int(self.slot[i]))
            pn, pe = truth.north_m[i : i + 1], truth.east_m[i : i + 1]
            d = descent_offsets(grid, field, pn, pe, PRIVILEGED_RADIUS_M)[0]
            if d[0] == 0.0 and d[1] == 0.0:
                self.priv[i, 1:] = 0.0
                continue
            rel = math.atan2(d[1], d[0]) - float(truth.yaw_rad[i])
            self.priv[i, 1] = math.sin(rel)
            self.priv[i, 2] = math.cos(rel)

    def _progress_distance(self, idx: np.ndarray) -> np.ndarray:
        """Geodesic distance to the goal of agents ``idx`` at their true position (m)."""
        truth = self.backend.state
        out = np.empty(idx.size)
        for k, i in enumerate(idx):
            grid = self.pool.grid(int(self.slot[i]))
            field = self.fields[i]
            assert field is not None
            out[k] = grid.lookup(field, truth.north_m[i : i + 1], truth.east_m[i : i + 1])[0]
        return out

    def _revisits(self, idx: np.ndarray) -> np.ndarray:
        """Revisit entry of the observation for agents ``idx`` (records their position)."""
        assert self.track is not None
        est = self.sensors.estimate
        t = np.minimum(self.steps[idx], self.track.shape[1] - 1)
        pn, pe = est.north_m[idx], est.east_m[idx]
        self.track[idx, t, 0] = pn
        self.track[idx, t, 1] = pe
        tr = self.track[idx]
        d2 = (tr[..., 0] - pn[:, None]) ** 2 + (tr[..., 1] - pe[:, None]) ** 2
        earlier = np.arange(tr.shape[1])[None, :] < (t - 10)[:, None]
        k = np.sum(earlier & (d2 < self.cfg.obs_revisit_radius_m**2), axis=1)
        return np.minimum(1.0, k / 30.0).astype(np.float32)

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fly one control period. Returns (reward (N,), outcome code (N,), clearance (N,)).

        Outcome codes: 0 running, 1 success, 2 crash, 3 stray. The caller resets ended
        agents; until then their state is that of the last step. ``left_area`` marks the
        strays that left the city (terminal); the other strays ran out of steps (truncated).
        The kinematic vehicle takes the fused step (``fdm.navstep``, the same arithmetic
        in one numba call) unless ``fused`` is set to False or an option needs the
        reference path (:meth:`fused_ok`).
        """
        if self.fused and self.fused_ok():
            return self._step_fused(actions)
        return self._step_reference(actions)

    def fused_ok(self) -> bool:
        """Whether the fused step covers this configuration (see ``fdm.navstep``)."""
        if self._fused_config is None:
            from fdm.vehicle import KinematicFleet

            cfg = self.cfg
            self._fused_config = (
                isinstance(self.backend, KinematicFleet)
                and not self.geodesic
                and not cfg.privileged_obs
                and cfg.obs_goal == "destination"
                and self.track is None
                and cfg.observation_size == 3 + len(self.offsets_rad)
            )
        return self._fused_config and not self.sensors.gps._forced

    def _fused_params(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._fused_par is None:
            self._fused_par = navstep.pack_params(
                self.cfg, self.backend, self.sensors, self.offsets_rad, self.ahead,
                self.proximity_radius_m, self.collision,
            )  # fmt: skip
            self._fused_coll = navstep.pack_collision(
                self.collision, self.backend, self.offsets_rad, self.cfg.control_period_s,
                self.n,
            )  # fmt: skip
        return self._fused_par

    def _step_fused(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg, n = self.cfg, self.n
        par, ipar, offsets = self._fused_params()
        a = np.ascontiguousarray(np.asarray(actions, dtype=np.float64).reshape(n))
        self.time_s += cfg.control_period_s
        noise = navstep.draw_noise(
            self.rng, n, len(self.offsets_rad), self.sensors, cfg.range_noise_sigma_m
        )
        pack = self.pool.index()
        # fresh output arrays every step, as the reference path returns
        reward, outcome, clearance = np.empty(n), np.empty(n, dtype=np.int64), np.empty(n)
        self.left_area = np.empty(n, dtype=bool)
        assert self._fused_coll is not None
        navstep.fused_step(
            self.time_s, par, ipar, a, *self._fused_state(), noise,
            (reward, outcome, clearance, self.left_area, self._crossed),
            offsets,
            pack.kernel_args,
            self._fused_coll,
            (self.limiter_active, self.limiter_steps),
            self.backend.ground_speed_m_s,  # type: ignore[attr-defined]
        )  # fmt: skip
        return reward, outcome, clearance

    def _step_reference(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from fdm.geometry import crosses_wall, nearest_wall

        cfg, rw = self.cfg, self.cfg.reward
        truth = self.backend.state
        n0, e0 = truth.north_m.copy(), truth.east_m.copy()
        a = np.asarray(actions, dtype=np.float64).reshape(self.n)
        cmd = heading_command(self.sensors.estimate.yaw_rad, a, cfg.max_turn_rad)
        if self.collision.enabled:
            cmd, speed_cmd = self._limit_speed(cmd)
            truth = self.backend.step(cmd, cfg.control_period_s, speed_cmd)
        else:
            truth = self.backend.step(cmd, cfg.control_period_s)
        self.time_s += cfg.control_period_s
        self.sensors.step(truth, cfg.control_period_s, self.time_s, self.rng)
        pack = self.pool.index()
        n1, e1 = truth.north_m, truth.east_m
        self.flown_m += np.hypot(n1 - n0, e1 - e0)
        self.steps += 1
        clearance = nearest_wall(pack, self.slot, n1, e1, self.proximity_radius_m)
        self.min_clearance_m = np.minimum(self.min_clearance_m, clearance)
        crashed = (clearance < cfg.collision_distance_m) | crosses_wall(
            pack, self.slot, n0, e0, n1, e1
        )
        crashed |= truth.altitude_m < 1.0  # flew into the ground
        dist = np.hypot(self.goal[:, 0] - n1, self.goal[:, 1] - e1)
        arrived = (dist <= cfg.goal_radius_m) & ~crashed
        b = self.pool.bounds_m[self.slot]
        left = (n1 < b[:, 0]) | (e1 < b[:, 1]) | (n1 > b[:, 2]) | (e1 > b[:, 3])
        self._sense()
        progress = self.dist_prev - dist
        if self.geodesic:
            geo = self._progress_distance(np.arange(self.n))
            ok = np.isfinite(geo) & np.isfinite(self.prog_prev)
            progress[ok] = self.prog_prev[ok] - geo[ok]  # straight line where unreachable
            self.prog_prev = geo
        reward = rw.sigma * progress / rw.transition_scale_m
        reward -= rw.alpha * np.exp(-rw.beta * clearance / rw.obstacle_scale_m)
        reward += np.where(self.ranges_m[:, self.ahead] >= cfg.range_max_m, rw.r_free, 0.0)
        reward += rw.r_step
        reward += np.where(arrived, rw.r_success, 0.0) + np.where(crashed, rw.r_crash, 0.0)
        self.left_area = left & ~arrived & ~crashed
        reward += np.where(self.left_area, rw.r_leave, 0.0)
        self.dist_prev = dist
        self.ep_return += reward
        outcome = np.zeros(self.n, dtype=np.int64)
        stray = self.left_area | (~arrived & ~crashed & (self.steps >= cfg.max_steps))
        outcome[arrived] = _SUCCESS
        outcome[crashed] = _CRASH
        outcome[stray] = _STRAY
        return reward.astype(np.float64), outcome, clearance

    def _limit_speed(self, yaw_cmd_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(heading, speed) commands (N,): cruise along ``yaw_cmd_rad``, collision-limited.

        The limiter (``fdm.collision.limit_velocity``) sees the current range readings, the
        estimated heading and velocity. A stopped vehicle keeps turning to the commanded
        heading (a multirotor yaws on the spot); a bent setpoint turns it the bent way.
        """
        from fdm.collision import limit_velocity

        est = self.sensors.estimate
        v = self.cfg.speed_m_s
        sp = np.column_stack([v * np.cos(yaw_cmd_rad), v * np.sin(yaw_cmd_rad)])
        now = np.column_stack([est.velocity_north_m_s, est.velocity_east_m_s])
        out, active = limit_velocity(
            self.ranges_m, self.offsets_rad, est.yaw_rad, sp, self.collision, now
        )
        speed = np.hypot(out[:, 0], out[:, 1])
        yaw = np.where(active & (speed > 0.0), np.arctan2(out[:, 1], out[:, 0]), yaw_cmd_rad)
        self.limiter_active = active
        self.limiter_steps += active
        return yaw, speed

    def episode_end(self, outcome: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(terminated, truncated) for the outcome codes of ``step``.

        Success, crash and leaving the area end a mission for good; running out of steps
        only stops it.
        """
        terminated = (outcome == _SUCCESS) | (outcome == _CRASH) | self.left_area
        return terminated, (outcome == _STRAY) & ~terminated

    def close(self) -> None:
        """Release the backend."""
        self.backend.close()


def _make_cfg(
    preset: str,
    config: EnvConfig | None,
    world: str | World | None,
    fdm: str | None,
    kw: dict[str, Any],
) -> tuple[EnvConfig, World | None]:
    """The config, and the world object when one was given instead of a spec."""
    obj = None
    if isinstance(world, World):
        obj, world = world, "custom"
    return _make_cfg_spec(preset, config, world, fdm, kw), obj


def _make_cfg_spec(
    preset: str, config: EnvConfig | None, world: str | None, fdm: str | None, kw: dict[str, Any]
) -> EnvConfig:
    if config is not None:
        if kw:
            import dataclasses

            return dataclasses.replace(config, **kw)
        return config
    if world is not None:
        kw["world"] = world
    if fdm is not None:
        kw["fdm"] = fdm
    return make_config(preset, **kw)


def _spaces(cfg: EnvConfig) -> tuple[spaces.Box, spaces.Box]:
    obs_space = spaces.Box(0.0, 1.0, shape=(cfg.observation_size,), dtype=np.float32)
    act_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return obs_space, act_space


class CityNavEnv(gym.Env[np.ndarray, np.ndarray]):
    """One UAV flying from departure to destination through a city (gymnasium API).

    ``gymnasium.make("fdm:uav_companion/CityNav-v0", world="IV", fdm="kinematic")``.
    Options: ``preset`` ("default" or "paper"), ``config`` (an :class:`EnvConfig`), or
    any :class:`EnvConfig` / reward field as a keyword. A fresh city every episode; with
    ``pool_cities=True`` episodes draw their city from a pool as the batched env's do
    (``world_pool_size`` cities, one replaced by a new one every ``world_refresh_resets``
    episode starts), which saves the ~4 ms of generating a city at most resets.
    ``info`` at every step: ``distance_to_goal_m``, ``clearance_m``, ``steps``; at the
    end also ``outcome``, ``distance_flown_m``, ``min_clearance_m``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        world: str | World | None = None,
        fdm: str | None = None,
        preset: str = "default",
        config: EnvConfig | None = None,
        render_mode: str | None = None,
        missions: Sequence[MissionSpec] | None = None,
        pool_cities: bool = False,
        **kwargs: Any,
    ) -> None:
        self.cfg, world_obj = _make_cfg(preset, config, world, fdm, kwargs)
        pool = (
            dict(pool_size=self.cfg.world_pool_size, refresh_resets=self.cfg.world_refresh_resets)
            if pool_cities
            else dict(pool_size=1, refresh_resets=1)
        )
        self.core = NavCore(self.cfg, 1, missions=missions, world=world_obj, **pool)
        self.observation_space, self.action_space = _spaces(self.cfg)
        self.render_mode = render_mode
        self._trajectory: list[tuple[float, float]] = []
        self._done = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode in a freshly generated city."""
        super().reset(seed=seed)
        if seed is not None or not self.core._started:
            self.core.seed(int(self.np_random.integers(2**63 - 1)))
            self.core._started = True
        self.core.reset_agents(np.ones(1, dtype=bool))
        self._done = False
        s = self.core.backend.state
        self._trajectory = [(float(s.north_m[0]), float(s.east_m[0]))]
        return self.core.obs[0].copy(), self._info(None)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Fly one control period with steering action rho in [-1, 1]."""
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        c = self.core
        reward, outcome, _ = c.step(np.asarray(action, dtype=np.float64).reshape(1))
        s = c.backend.state
        self._trajectory.append((float(s.north_m[0]), float(s.east_m[0])))
        code = int(outcome[0])
        # NavCore.episode_end for one agent
        terminated = code == _SUCCESS or code == _CRASH or bool(c.left_area[0])
        truncated = code == _STRAY and not terminated
        self._done = terminated or truncated
        info = self._info(code if self._done else None)
        return c.obs[0].copy(), float(reward[0]), terminated, truncated, info

    def _info(self, code: int | None) -> dict[str, Any]:
        c = self.core
        n, e = self._trajectory[-1]
        info: dict[str, Any] = {
            "distance_to_goal_m": math.hypot(float(c.goal[0, 0]) - n, float(c.goal[0, 1]) - e),
            "steps": int(c.steps[0]),
            "ranges_m": c.ranges_m[0].copy(),
        }
        if code is not None:
            info["outcome"] = _OUTCOME_NAMES[code]
            info["distance_flown_m"] = float(c.flown_m[0])
            info["min_clearance_m"] = float(c.min_clearance_m[0])
            info["episode_return"] = float(c.ep_return[0])
        return info

    @property
    def world(self) -> World:
        """The city of the current episode."""
        return self.core.world_of(0)

    @property
    def departure_goal(self) -> tuple[np.ndarray, np.ndarray]:
        """(first trajectory point, destination) of the current episode, north/east m."""
        return np.array(self._trajectory[0]), self.core.goal[0].copy()

    @property
    def trajectory(self) -> np.ndarray:
        """True positions flown this episode, (k, 2) north/east metres."""
        return np.array(self._trajectory)

    def render(self) -> np.ndarray | None:
        """Top view of the city and the flight so far as an RGB array."""
        if self.render_mode != "rgb_array":
            return None
        from fdm.render import plot_world

        dep, goal = self.departure_goal
        fig = plot_world(
            self.world,
            self.cfg.altitude_m,
            departure=dep,
            destination=goal,
            trajectories=[self.trajectory],
        )
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Release the flight backend."""
        self.core.close()


class CityNavVecEnv(gym.vector.VectorEnv):
    """N UAVs in cities, natively batched, with per-agent auto-reset (SAME_STEP).

    When agent i's episode ends, ``terminated[i]`` (success, crash, left the area) or
    ``truncated[i]`` (out of steps) is set and the returned ``obs[i]`` is already the first
    observation of its next episode; ``info`` then holds, for every agent (empty/0 for
    those that did not end): ``final_obs`` (N, obs size), ``outcome`` (N,) str, ``episode_return``,
    ``episode_length``, ``distance_flown_m``, ``min_clearance_m``, ``mission_id``, and
    ``_final_obs`` etc. masks as gymnasium's vector envs do.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 8,
        world: str | World | None = None,
        fdm: str | None = None,
        preset: str = "default",
        config: EnvConfig | None = None,
        missions: Sequence[MissionSpec] | None = None,
        **kwargs: Any,
    ) -> None:
        if num_envs < 1:
            raise UsageError(f"num_envs must be >= 1, got {num_envs}")
        self.cfg, world_obj = _make_cfg(preset, config, world, fdm, kwargs)
        self.num_envs = int(num_envs)
        self.core = NavCore(self.cfg, self.num_envs, missions=missions, world=world_obj)
        self.single_observation_space, self.single_action_space = _spaces(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._np_random: np.random.Generator | None = None

    def reset(
        self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes for all agents."""
        if isinstance(seed, Sequence):
            seed = int(seed[0]) if len(seed) else None
        if seed is not None or self._np_random is None:
            self._np_random = np.random.default_rng(seed)
            self.core.seed(int(self._np_random.integers(2**63 - 1)))
            self.core.next_mission = 0
        self.core.reset_agents(np.ones(self.num_envs, dtype=bool))
        info = {"privileged": self.core.priv.copy()} if self.cfg.privileged_obs else {}
        return self.core.obs.copy(), info

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Fly one control period for every agent; ended agents start over."""
        c = self.core
        reward, outcome, _ = c.step(np.asarray(actions, dtype=np.float64).reshape(self.num_envs))
        terminated, truncated = c.episode_end(outcome)
        done = terminated | truncated
        info: dict[str, Any] = {}
        if done.any():
            info = {
                "final_obs": c.obs.copy(),
                "_final_obs": done.copy(),
                "outcome": _OUTCOME_NAMES[outcome],
                "_outcome": done.copy(),
                "episode_return": np.where(done, c.ep_return, 0.0),
                "episode_length": np.where(done, c.steps, 0),
                "distance_flown_m": np.where(done, c.flown_m, 0.0),
                "min_clearance_m": np.where(done, c.min_clearance_m, 0.0),
                "limiter_active_steps": np.where(done, c.limiter_steps, 0),
                "mission_id": np.where(done, c.mission_id, -1),
                "world_slot": c.slot.copy(),
            }
            if self.cfg.privileged_obs:
                info["final_privileged"] = c.priv.copy()
            c.reset_agents(done)
        if self.cfg.privileged_obs:
            info["privileged"] = c.priv.copy()
        return c.obs.copy(), reward.astype(np.float32), terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """Release the flight backend."""
        self.core.close()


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
    core_kind, fixed = _parse_world_spec(world)
    rng = np.random.default_rng(seed)
    out: list[MissionSpec] = []
    lo, hi = cfg.mission_min_distance_m, cfg.mission_max_distance_m
    while len(out) < n:
        kind = _draw_kind(core_kind, rng)
        key = ("geojson", 0) if fixed is not None else (kind, int(rng.integers(2**31 - 1)))
        pool = _WorldPool(cfg, fixed)
        slot = pool.add(key, 1)
        pool.index()
        for _ in range(min(missions_per_world, n - len(out))):
            d, g = _sample_mission_points(pool.free_points[slot], rng, lo, hi)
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
