"""A tiny batched POMDP that needs memory: the cue corridor.

An agent starts at ``x = 0`` in a 1-D corridor with exits at ``x = -goal`` and
``x = +goal``. One exit is the goal; which one is shown **only in the first observation**
(the cue), afterwards the cue reads "none". Action ``a in [-1, 1]`` moves ``x += a``.
Reaching the goal exit is a success (+1), the other exit a crash (-1), running out of steps
a stray. A small shaping reward ``0.1 * progress towards the goal`` helps credit assignment
(it is a reward, not an observation, so it leaks nothing to the actor).

A memoryless policy sees the same observation in both cases after the first step, so it
succeeds in at most half of the episodes; a recurrent one can remember the cue and solve
it. Observation: ``[cue (0 left, 1 right, 0.5 none), steps / max_steps]``.

The API mirrors ``fdm.env.CityNavVecEnv`` (same-step autoreset, ``info["final_obs"]``,
``info["outcome"]``, ``info["episode_return"]``, ``info["episode_length"]``), so the
trainer runs on it unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

OBS_DIM = 2


class CueCorridorVecEnv:
    """``num_envs`` independent cue corridors stepped together.

    Args:
        num_envs: batch size N.
        seed: seed of the goal sides (also settable by :meth:`reset`).
        goal: distance of the exits from the start.
        max_steps: step budget per episode (then "stray").

    """

    obs_dim = OBS_DIM
    act_dim = 1

    def __init__(
        self, num_envs: int, seed: int | None = None, goal: float = 2.5, max_steps: int = 8
    ) -> None:
        """Create the batch; call :meth:`reset` before stepping."""
        self.num_envs = num_envs
        self.goal = goal
        self.max_steps = max_steps
        self._rng = np.random.default_rng(seed)
        self.x = np.zeros(num_envs)
        self.side = np.ones(num_envs)
        self.t = np.zeros(num_envs, np.int64)
        self.ret = np.zeros(num_envs)

    def _obs(self) -> np.ndarray:
        cue = np.where(self.t == 0, 0.5 + 0.5 * self.side, 0.5)
        return np.stack([cue, self.t / self.max_steps], axis=1).astype(np.float32)

    def _new(self, idx: np.ndarray) -> None:
        self.x[idx] = 0.0
        self.side[idx] = self._rng.choice([-1.0, 1.0], size=idx.size)
        self.t[idx] = 0
        self.ret[idx] = 0.0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes in every lane; ``seed`` restarts the mission sequence."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._new(np.arange(self.num_envs))
        return self._obs(), {}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Advance every lane by one action (N, 1); same-step autoreset."""
        a = np.clip(np.asarray(actions, np.float64).reshape(self.num_envs), -1.0, 1.0)
        x_old = self.x.copy()
        self.x = self.x + a
        self.t += 1
        reward = 0.1 * (self.x - x_old) * self.side - 0.02
        success = self.x * self.side >= self.goal
        crash = self.x * self.side <= -self.goal
        reward = reward + np.where(success, 1.0, 0.0) - np.where(crash, 1.0, 0.0)
        terminated = success | crash
        truncated = ~terminated & (self.t >= self.max_steps)
        self.ret += reward
        done = terminated | truncated
        final_obs = self._obs()
        outcome = np.full(self.num_envs, "", dtype=object)
        outcome[success] = "success"
        outcome[crash] = "crash"
        outcome[truncated] = "stray"
        info = {
            "final_obs": final_obs,
            "outcome": outcome,
            "episode_return": np.where(done, self.ret, 0.0),
            "episode_length": np.where(done, self.t, 0),
        }
        idx = np.nonzero(done)[0]
        if idx.size:
            self._new(idx)
        return self._obs(), reward.astype(np.float32), terminated, truncated, info

    def close(self) -> None:
        """Nothing to release."""
