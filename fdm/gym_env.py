"""Gymnasium adapters over the batched core :class:`fdm.env.NavCore`.

``CityNavEnv`` (one agent, ``gymnasium.make("fdm:uav_companion/CityNav-v0")``) and
``CityNavVecEnv`` (N agents, native batched, per-agent same-step auto-reset) declare the
spaces, seed the core from gymnasium's ``np_random``, and turn the core's outcome codes into
``terminated`` / ``truncated`` and ``info``; the step itself is the core's, so both run
exactly the same code. Observation and action: see :mod:`fdm.env`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from fdm.config import EnvConfig, make_config
from fdm.env import OUTCOME_NAMES, NavCore
from fdm.errors import UsageError
from fdm.world import World
from fdm.world_pool import MissionSpec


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
        self._seeded = False  # the core's generator drawn from np_random

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode in a freshly generated city."""
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            self.core.seed(int(self.np_random.integers(2**63 - 1)))
            self._seeded = True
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
        ended, stopped = c.episode_end(outcome)
        terminated, truncated = bool(ended[0]), bool(stopped[0])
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
            info["outcome"] = OUTCOME_NAMES[code]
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
                "outcome": OUTCOME_NAMES[outcome],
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
