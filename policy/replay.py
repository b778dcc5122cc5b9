"""Episode-structured replay memory that samples history windows.

Storage
-------
One ring buffer per environment lane, ``(num_lanes, capacity_per_lane, ...)``. All lanes
step together (a batched env), so one write pointer serves every lane and the steps of an
episode are contiguous in its lane. Every stored step carries ``t_in_ep`` (its index in its
episode) and ``ep_end`` (last step of its episode), so an episode's start is always known.
Steps are usable as soon as they are stored: Fast-RDPG learns from the newest experience
of episodes still in flight (Table I stores every transition before the update).

History handling (issue 4: "write down how long histories are handled")
----------------------------------------------------------------------
Histories are **truncated windows with burn-in**, recomputed from a zero LSTM state:

* A window is chosen by its *last* step ``e``, uniform over all stored steps. It reaches
  back ``min(T - 1, t_in_ep[e])`` steps (``T = burn_in + window``), so it **never crosses
  an episode boundary** (nor data already overwritten) and it never looks forward.
* If the window starts at its episode's first step, the zero state is exact (the actor's
  ``a_{-1} = 0``) and every step of the window gets a loss. If it starts mid-episode, the
  first ``burn_in`` steps only warm up the LSTM state and are masked out of the loss.
* Windows are left-aligned and padded at the end (masked; the LSTM is causal).
* Whole-episode sampling (RDPG, eq. 7) and single transitions (DDPG: ``T = 1``) are the
  same gather with other starts and lengths.

The ablation (``bench/bench_learner.py --ablation history``) compares window lengths,
burn-in and whole episodes. Stored hidden states (R2D2) are not used: the windows are
short enough that recomputing is cheap and never stale.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

from uav_errors import UsageError


class SequenceBatch(NamedTuple):
    """A minibatch of ``B`` history windows of ``T`` steps (torch tensors, float32).

    Attributes:
        obs: o_t, (B, T, obs_dim).
        act: a_t taken after o_t, (B, T, act_dim).
        prev_act: a_{t-1} (zero at an episode's first step), (B, T, act_dim).
        rew: r_t, (B, T).
        next_obs: o_{t+1} (the final observation at an episode's end), (B, T, obs_dim).
        terminated: 1 where the episode terminated at t (no bootstrap), (B, T).
        loss_mask: 1 where step t gets a loss (valid, not burn-in, not padding), (B, T).

    """

    obs: torch.Tensor
    act: torch.Tensor
    prev_act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    loss_mask: torch.Tensor


class EpisodeReplay:
    """Per-lane ring buffers of transitions; sampling of windows, episodes or transitions."""

    def __init__(self, num_lanes: int, capacity_per_lane: int, obs_dim: int, act_dim: int) -> None:
        """Allocate ``num_lanes * capacity_per_lane`` transitions."""
        if num_lanes < 1 or capacity_per_lane < 2:
            raise UsageError("replay needs at least 1 lane and a capacity of 2 per lane")
        n, c = num_lanes, capacity_per_lane
        self.num_lanes, self.capacity = n, c
        self.obs = np.zeros((n, c, obs_dim), np.float32)
        self.next_obs = np.zeros((n, c, obs_dim), np.float32)
        self.act = np.zeros((n, c, act_dim), np.float32)
        self.prev_act = np.zeros((n, c, act_dim), np.float32)
        self.rew = np.zeros((n, c), np.float32)
        self.terminated = np.zeros((n, c), np.bool_)
        self.ep_end = np.zeros((n, c), np.bool_)
        self.t_in_ep = np.zeros((n, c), np.int32)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        """Number of stored transitions over all lanes."""
        return self.size * self.num_lanes

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        prev_act: np.ndarray,
        rew: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        ep_end: np.ndarray,
        t_in_ep: np.ndarray,
    ) -> None:
        """Store one step of every lane (each argument has leading size ``num_lanes``)."""
        p = self.ptr
        self.obs[:, p] = obs
        self.act[:, p] = act
        self.prev_act[:, p] = prev_act
        self.rew[:, p] = rew
        self.next_obs[:, p] = next_obs
        self.terminated[:, p] = terminated
        self.ep_end[:, p] = ep_end
        self.t_in_ep[:, p] = t_in_ep
        self.ptr = (p + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    # -- sampling -------------------------------------------------------------------------

    def _oldest(self) -> int:
        return (self.ptr - self.size) % self.capacity

    def sample_windows(
        self,
        batch_size: int,
        window: int,
        burn_in: int,
        rng: np.random.Generator,
        loss_positions: str = "all",
    ) -> SequenceBatch:
        """``batch_size`` windows of ``burn_in + window`` steps ending at uniform steps.

        ``loss_positions="last"`` keeps only the last step of each window in the loss.
        """
        if self.size == 0:
            raise UsageError("cannot sample from an empty replay memory")
        steps = burn_in + window
        lane = rng.integers(self.num_lanes, size=batch_size)
        end_age = rng.integers(self.size, size=batch_size)  # 0 = oldest stored step
        end = (self._oldest() + end_age) % self.capacity
        back = np.minimum(np.minimum(steps - 1, self.t_in_ep[lane, end]), end_age)
        start_age = end_age - back
        length = back + 1
        starts_episode = self.t_in_ep[lane, (self._oldest() + start_age) % self.capacity] == 0
        # Burn-in only when the window starts mid-episode; the last step always gets a loss.
        first_loss = np.where(starts_episode, 0, np.minimum(burn_in, length - 1))
        if loss_positions == "last":
            first_loss = length - 1
        elif loss_positions != "all":
            raise UsageError(f"loss_positions must be 'all' or 'last', not {loss_positions!r}")
        return self._gather(lane, start_age, length, first_loss, steps)

    def complete_episodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lane, start_age, length) of every stored episode whose first step is still held."""
        ages = (np.arange(self.size) + self._oldest()) % self.capacity  # age -> index
        ends = self.ep_end[:, ages]
        lane, end_age = np.nonzero(ends)
        length = self.t_in_ep[lane, ages[end_age]] + 1
        start_age = end_age - length + 1
        keep = start_age >= 0
        return lane[keep], start_age[keep], length[keep]

    def sample_episodes(
        self, batch_size: int, rng: np.random.Generator, max_steps: int | None = None
    ) -> SequenceBatch:
        """``batch_size`` whole stored episodes (RDPG), padded to the longest one.

        ``max_steps`` caps the length (the first ``max_steps`` steps are kept).
        """
        lane, start_age, length = self.complete_episodes()
        if lane.size == 0:
            raise UsageError("no complete episode in the replay memory yet")
        pick = rng.integers(lane.size, size=batch_size)
        lane, start_age, length = lane[pick], start_age[pick], length[pick]
        if max_steps is not None:
            length = np.minimum(length, max_steps)
        steps = int(length.max())
        return self._gather(lane, start_age, length, np.zeros_like(length), steps)

    def _gather(
        self,
        lane: np.ndarray,
        start_age: np.ndarray,
        length: np.ndarray,
        first_loss: np.ndarray,
        steps: int,
    ) -> SequenceBatch:
        offs = np.arange(steps)
        valid = offs[None, :] < length[:, None]
        age = start_age[:, None] + np.minimum(offs[None, :], length[:, None] - 1)
        idx = (self._oldest() + age) % self.capacity
        ln = lane[:, None]
        mask = valid & (offs[None, :] >= first_loss[:, None])

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))

        return SequenceBatch(
            obs=t(self.obs[ln, idx]),
            act=t(self.act[ln, idx]),
            prev_act=t(self.prev_act[ln, idx]),
            rew=t(self.rew[ln, idx]),
            next_obs=t(self.next_obs[ln, idx]),
            terminated=t(self.terminated[ln, idx]),
            loss_mask=t(mask),
        )

    # -- checkpointing --------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to restore the memory exactly (only the filled part)."""
        ages = (np.arange(self.size) + self._oldest()) % self.capacity
        arrays = {
            k: getattr(self, k)[:, ages]
            for k in (
                "obs",
                "next_obs",
                "act",
                "prev_act",
                "rew",
                "terminated",
                "ep_end",
                "t_in_ep",
            )
        }
        return {"num_lanes": self.num_lanes, "capacity": self.capacity, "arrays": arrays}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (lanes and capacity must match)."""
        if state["num_lanes"] != self.num_lanes or state["capacity"] != self.capacity:
            raise UsageError(
                f"checkpoint replay has {state['num_lanes']} lanes x {state['capacity']}, "
                f"this run {self.num_lanes} x {self.capacity}: keep num_envs and replay_size"
            )
        arrays = state["arrays"]
        size = int(arrays["rew"].shape[1])
        for k, v in arrays.items():
            getattr(self, k)[:, :size] = v
        self.size = size
        self.ptr = size % self.capacity
