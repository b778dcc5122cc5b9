"""The city navigation environment's batched pure core, ``NavCore``.

``NavCore`` steps N agents at once on plain arrays: the flight backend (kinematic or
JSBSim, see :mod:`fdm.vehicle`), the range finders and collision checks on the true
position (:mod:`fdm.geometry`), the noisy sensors and Kalman estimate
(:mod:`fdm.sensors`, :mod:`fdm.estimator`), the reward (eq. 9-11) and the outcomes.
The gymnasium adapters ``CityNavEnv`` (one agent) and ``CityNavVecEnv`` (N agents, native
batched, per-agent auto-reset) live in :mod:`fdm.gym_env`; the cities and the mission
sampling in :mod:`fdm.world_pool`. Both adapters and ``make_missions`` are importable from
here too.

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
from typing import Any

import numpy as np

from fdm import navstep
from fdm.config import EnvConfig
from fdm.observation import build_observation, heading_command
from fdm.vehicle import FlightBackend, make_backend
from fdm.world import World
from fdm.world_pool import (
    MissionSpec,
    WorldPool,
    draw_kind,
    make_missions,
    parse_world_spec,
    sample_mission_batch,
)

__all__ = [
    "OBS_DIM",
    "OUTCOMES",
    "OUTCOME_NAMES",
    "PRIVILEGED_DIM",
    "MissionSpec",
    "NavCore",
    "build_observation",
    "heading_command",
    "make_missions",
    "proximity_radius_m",
]

#: Observation size with the paper's nine beams (``EnvConfig.observation_size`` in general).
OBS_DIM = 12
OUTCOMES = ("success", "crash", "stray")
_RUNNING, _SUCCESS, _CRASH, _STRAY = 0, 1, 2, 3
_Arrays = tuple[np.ndarray, ...]
#: The outcome name of each outcome code of ``NavCore.step`` ("" while running).
OUTCOME_NAMES = np.array(["", *OUTCOMES], dtype=object)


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


def _fleet_backend(cfg: EnvConfig, n: int) -> FlightBackend:
    """The flight backend of ``cfg.fdm`` for ``n`` agents (kinematic limits from ``cfg``)."""
    options = dict(cfg.fdm_options)
    if cfg.fdm == "kinematic":
        options.setdefault("turn_time_constant_s", cfg.kinematic_turn_time_constant_s)
        options.setdefault("max_yaw_rate_rad_s", cfg.kinematic_max_yaw_rate_rad_s)
        options.setdefault("accel_max_m_s2", cfg.kinematic_accel_max_m_s2)
        options.setdefault("lateral_accel_max_m_s2", cfg.kinematic_lateral_accel_max_m_s2)
    return make_backend(cfg.fdm, n, altitude_m=cfg.altitude_m, speed_m_s=cfg.speed_m_s, **options)


class NavCore:
    """N agents navigating cities: the pure batched step behind both gymnasium envs.

    State lives in arrays; randomness comes from the ``rng`` passed to ``reset``. Not
    a gymnasium object itself: ``reset_agents(mask)`` and ``step(actions)`` are all
    there is.

    ``paired_noise`` (set before the seeded reset; for evaluations with a mission list, one
    lane per mission): the starts of episodes draw from a generator of their own, so the
    step's draws -- the same shapes every step, all lanes -- give lane ``i`` the same noise
    at step ``t`` whatever the other lanes did. Mission ``i`` flown from the first reset in
    lane ``i`` then meets the same noise under any policy or guide: two evaluations differ
    mission by mission only by what they change (paired A/B tests). Lanes that start again
    after the list is out fly it again with mission id -1 (not a listed mission).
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
        self.kind, fixed = parse_world_spec(world if world is not None else cfg.world)
        self.pool = WorldPool(cfg, fixed)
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
        self.backend: FlightBackend = _fleet_backend(cfg, self.n)
        self.sensors = SensorSuite.from_config(cfg, self.n)
        self.rng = np.random.default_rng(0)
        self.paired_noise = False
        self._reset_rng = np.random.default_rng(1)  # the episode starts' (``paired_noise``)
        self._init_agent_state()
        self._init_step_state()

    def _init_agent_state(self) -> None:
        """Per-agent episode arrays: mission, counters, observation, guidance."""
        cfg, n = self.cfg, self.n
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

    def _init_step_state(self) -> None:
        """The clock, collision prevention's counters and the fused step's scratch."""
        cfg, n = self.cfg, self.n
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

    # ------------------------------------------------------------------ worlds
    def _new_key(self) -> tuple[str, int]:
        if self.pool.fixed_world is not None:
            return ("geojson", 0)
        kind = draw_kind(self.kind, self.rng)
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
        self._reset_rng = np.random.default_rng(None if seed is None else [seed, 1])

    def reset_agents(self, mask: np.ndarray) -> None:
        """Start new episodes for the agents in ``mask`` (N,) bool."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        if self.paired_noise:  # the starts draw from their own generator (class docstring)
            steps_rng, self.rng = self.rng, self._reset_rng
            try:
                self._reset_agents(mask, idx)
            finally:
                self.rng = steps_rng
        else:
            self._reset_agents(mask, idx)

    def _reset_agents(self, mask: np.ndarray, idx: np.ndarray) -> None:
        self.limiter_steps[idx] = 0
        for i in idx:
            if self.slot[i] >= 0:
                self.pool.refcount[int(self.slot[i])] -= 1
        dep = np.zeros((self.n, 2))
        yaw0 = np.zeros(self.n)
        if self.missions is not None:
            self._next_fixed_missions(idx, dep, yaw0)
        else:
            self._draw_missions(idx, dep, yaw0)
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
        self._start_guidance(idx)
        self._sense(idx)

    def _next_fixed_missions(self, idx: np.ndarray, dep: np.ndarray, yaw0: np.ndarray) -> None:
        """The agents ``idx`` take the next missions of the fixed list, in turn."""
        assert self.missions is not None
        for i in idx:
            m = self.missions[self.next_mission % len(self.missions)]
            again = self.paired_noise and self.next_mission >= len(self.missions)
            self.mission_id[i] = -1 if again else m.mission_id
            self.next_mission += 1
            slot = self.pool.add((m.world_kind, m.world_seed), self.capacity)
            self.slot[i] = slot
            self.pool.refcount[slot] += 1
            dep[i] = m.departure_ne_m
            self.goal[i] = m.destination_ne_m
            yaw0[i] = m.initial_yaw_rad
        self.pool.index()

    def _draw_missions(self, idx: np.ndarray, dep: np.ndarray, yaw0: np.ndarray) -> None:
        """The agents ``idx`` draw a city of the pool, a mission in it and a heading."""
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
            d, g = sample_mission_batch(pts, self.rng, lo, hi, agents.size)
            dep[agents], self.goal[agents] = d, g
            if self.cfg.mission_enclosed_fraction > 0:
                self._enclosed_departures(int(slot), agents, dep)
        yaw0[idx] = self.rng.uniform(-math.pi, math.pi, idx.size)

    def _start_guidance(self, idx: np.ndarray) -> None:
        """Start the per-mission guidance state of the agents ``idx``.

        The geodesic fields (progress reward, privileged inputs), the oracle's carrot
        field, or a fresh explorer.
        """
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
        if self.cfg.obs_goal in ("explore", "explore_prior"):
            from fdm.mapping import ExploreGuide

            for i in idx:
                self.ended_explorers[i] = self.explorers[i]
                n0, e0, n1, e1 = (float(v) for v in self.pool.bounds_m[int(self.slot[i])])
                bounds = (n0, e0, n1, e1)
                prior = self._map_prior(self.world_of(int(i)))
                self.explorers[i] = ExploreGuide(
                    [tuple(self.goal[i])], bounds_m=bounds, params=self.map_params, prior=prior
                )

    def _map_prior(self, world: World) -> Any:
        """The onboard map a mission in ``world`` starts from (None: an empty one).

        ``map_prior(world)`` when set; else, for ``obs_goal: explore_prior``, a map made of
        ``world``'s buildings at the flight altitude (the mission's ``guidance: map``).
        """
        if self.map_prior is not None:
            return self.map_prior(world)
        if self.cfg.obs_goal != "explore_prior":
            return None
        from fdm.mapping import OnboardMap

        prior = OnboardMap()
        prior.add_prior(world, self.cfg.altitude_m)
        return prior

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
        seen = ranges  # the beams the policy reads
        if self.cfg.obs_goal == "destination":
            aim = self.goal[sel]
        elif self.cfg.obs_goal == "carrot":
            aim = self._carrots(idx)
        else:
            aim, seen = self._explore(idx, ranges)
        base = build_observation(
            est.yaw_rad[sel],
            seen,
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

    def _explore(
        self, idx: np.ndarray | None, ranges_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Onboard-map carrots (k, 2) of agents ``idx`` (all if None), and the beams they read.

        Each agent's scan ``ranges_m`` (k, B), as its range finders report it, goes into its
        map at its *estimated* pose first (``fdm.mapping``: nothing of the world's geometry).
        The policy reads the scan with the area's edge as a wall (``MapParams.fence_beams``:
        :func:`fdm.mapping.policy_ranges`, as the companion's guide), the map does not.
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
        if agents.size == 0 or not self.explorers[agents[0]].params.fence_beams:
            return out, ranges_m
        from fdm.mapping import policy_ranges

        seen = policy_ranges(
            ranges_m, est.north_m[agents], est.east_m[agents], est.yaw_rad[agents],
            self.offsets_rad, self.pool.bounds_m[self.slot[agents]], self.cfg.range_max_m,
        )  # fmt: skip
        return out, seen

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


def __getattr__(name: str) -> Any:
    """``CityNavEnv`` / ``CityNavVecEnv`` from :mod:`fdm.gym_env` (imported on first use)."""
    if name in ("CityNavEnv", "CityNavVecEnv"):
        from fdm import gym_env

        return getattr(gym_env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
