"""One recurrent deterministic policy gradient learner; Fast-RDPG, RDPG and DDPG are configs.

The three algorithms differ only in *what they replay* and *when they update*
(:data:`PRESETS`):

============  ===========  ===================  =====================================
algorithm     networks     replay               updates
============  ===========  ===================  =====================================
fast-rdpg     LSTM         windows of K steps   every environment step (Table I)
rdpg          LSTM         whole episodes       at each episode end (eq. 7)
ddpg          feed-fwd     single transitions   every environment step
============  ===========  ===================  =====================================

The update (:meth:`RecurrentDPG.update`), for a batch of windows, at every loss position t::

    y_t      = r_t + gamma (1 - terminated_t) Q'(h_{t+1}, mu'(h_{t+1}))
    L_critic = mean_t (Q(h_t, a_t) - y_t)^2
    L_actor  = -mean_t Q(h_t, mu(h_t))
    theta'  <- eps theta + (1 - eps) theta',   omega' <- eps omega + (1 - eps) omega'

(Table I prints ``theta' <- eps omega + ...``: a typo, corrected here.) ``Q'(h_{t+1}, .)``
and ``Q(h_t, mu(h_t))`` are one extra LSTM step from the state after ``t`` (resp. ``t-1``)
of the window unrolled on the *taken* actions, so every position of a window costs one
unroll plus one batched cell step.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from fdm.errors import UsageError
from policy.networks import Actor, Critic, NetConfig, State
from policy.replay import EpisodeReplay, SequenceBatch

ReplayMode = Literal["window", "episode"]
UpdateWhen = Literal["step", "episode"]


@dataclass(frozen=True)
class AlgoConfig:
    """Hyper-parameters of the learner (defaults: paper Sec. VI-A, Fast-RDPG).

    Attributes:
        algo: name, for logs ("fast-rdpg", "rdpg", "ddpg").
        net: network sizes and recurrent/feed-forward.
        replay: "window" (K-step histories; K=1 is a single transition) or "episode".
        update_when: "step" (every vec-env step) or "episode" (each finished episode).
        window_steps: K, steps per window that get a loss.
        burn_in_steps: steps before a mid-episode window that only warm up the LSTM.
        loss_positions: "all" (loss at every window step) or "last" (Table I literally).
        critic_layout: "fig4" (paper) or "late-action" (action enters after the LSTM,
            ~2x cheaper updates; see :class:`policy.networks.Critic`).
        batch_size: L, windows (or episodes) per minibatch.
        updates_per_step: updates per vec-env step ("step") or per finished episode.
        episode_max_steps: RDPG: cap on the replayed episode length (None: whole).
        gamma: discount factor.
        tau: soft target update rate epsilon.
        lr_actor: Adam learning rate of the actor.
        lr_critic: Adam learning rate of the critic.
        critic_weight_decay: L2 weight decay of the critic (Adam ``weight_decay``).
        grad_clip_norm: gradient norm clip (0 = none).
        noise: half-width of the uniform exploration noise U(-noise, noise).
        learning_starts: stored transitions before the first update.
        replay_size: total replay capacity in transitions.

    """

    algo: str = "fast-rdpg"
    net: NetConfig = field(default_factory=NetConfig)
    replay: ReplayMode = "window"
    update_when: UpdateWhen = "step"
    window_steps: int = 16
    burn_in_steps: int = 8
    loss_positions: Literal["all", "last"] = "all"
    critic_layout: Literal["fig4", "late-action"] = "fig4"
    batch_size: int = 64
    updates_per_step: int = 1
    episode_max_steps: int | None = None
    gamma: float = 0.99
    tau: float = 0.001
    lr_actor: float = 1e-4
    lr_critic: float = 1e-3
    critic_weight_decay: float = 1e-2
    grad_clip_norm: float = 0.0
    noise: float = 0.25
    learning_starts: int = 1000
    replay_size: int = 200_000

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict."""
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> AlgoConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        net = NetConfig.from_dict(data.pop("net", {}))
        try:
            return AlgoConfig(net=net, **data)
        except TypeError as exc:
            raise UsageError(f"algorithm config is not valid: {exc}") from None


#: The three algorithms as configurations of one learner (paper networks and settings).
PRESETS: dict[str, AlgoConfig] = {
    "fast-rdpg": AlgoConfig(),
    "rdpg": AlgoConfig(
        algo="rdpg", replay="episode", update_when="episode", batch_size=16, burn_in_steps=0
    ),
    "ddpg": AlgoConfig(
        algo="ddpg",
        net=NetConfig(recurrent=False),
        replay="window",
        window_steps=1,
        burn_in_steps=0,
    ),
}


def preset(name: str, obs_dim: int = 12, act_dim: int = 1) -> AlgoConfig:
    """The named preset with the given observation/action sizes."""
    if name not in PRESETS:
        raise UsageError(f"--algo must be one of {', '.join(PRESETS)}, not {name!r}")
    cfg = PRESETS[name]
    return replace(cfg, net=replace(cfg.net, obs_dim=obs_dim, act_dim=act_dim))


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def _shift_state(state: State) -> State:
    """States *before* each step: zero at t=0, then the state after t-1."""
    if state is None:
        return None
    h, c = state
    pad = h.new_zeros(h.shape[0], 1, h.shape[2])
    return torch.cat([pad, h[:, :-1]], dim=1), torch.cat([pad, c[:, :-1]], dim=1)


class RecurrentDPG:
    """Actor, critic, their targets and Adam optimisers; :meth:`update` is one SGD step.

    Args:
        cfg: hyper-parameters.
        seed: seeds the network initialisation (inside ``torch.random.fork_rng``, so the
            global torch RNG is left untouched; the learner draws no other torch randomness).

    """

    def __init__(self, cfg: AlgoConfig, seed: int) -> None:
        """Build the networks from ``cfg`` with initial weights drawn from ``seed``."""
        self.cfg = cfg
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor = Actor(cfg.net)
            self.critic = Critic(cfg.net, cfg.critic_layout)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor)
        self.critic_opt = torch.optim.Adam(
            self.critic.parameters(), lr=cfg.lr_critic, weight_decay=cfg.critic_weight_decay
        )
        self.num_updates = 0

    def sample(self, replay: EpisodeReplay, rng: np.random.Generator) -> SequenceBatch:
        """A minibatch of what this algorithm replays."""
        c = self.cfg
        if c.replay == "episode":
            return replay.sample_episodes(c.batch_size, rng, c.episode_max_steps)
        return replay.sample_windows(
            c.batch_size, c.window_steps, c.burn_in_steps, rng, c.loss_positions
        )

    def update(self, batch: SequenceBatch) -> dict[str, float]:
        """One critic and one actor Adam step and the soft target update; returns losses."""
        if self.cfg.critic_layout == "late-action" and self.cfg.net.recurrent:
            return self._update_late_action(batch)
        c = self.cfg
        mask = batch.loss_mask
        with torch.no_grad():
            _, ta_state = self.actor_target.unroll(batch.obs, batch.prev_act, cell_states=True)
            a_next, _ = self.actor_target.step(batch.next_obs, batch.act, ta_state)
            _, tc_state = self.critic_target.unroll(batch.obs, batch.act)
            q_next = self.critic_target.step(batch.next_obs, a_next, tc_state)
            y = batch.rew + c.gamma * (1.0 - batch.terminated) * q_next

        q, c_state = self.critic.unroll(batch.obs, batch.act)
        critic_loss = _masked_mean((q - y) ** 2, mask)
        self._step(self.critic_opt, self.critic, critic_loss)

        mu, _ = self.actor.unroll(batch.obs, batch.prev_act)
        before = _shift_state(c_state)
        if before is not None:
            before = (before[0].detach(), before[1].detach())
        self.critic.requires_grad_(False)
        q_mu = self.critic.step(batch.obs, mu, before)
        self.critic.requires_grad_(True)
        actor_loss = -_masked_mean(q_mu, mask)
        self._step(self.actor_opt, self.actor, actor_loss)
        return self._finish(critic_loss, actor_loss, q, mask)

    def _update_late_action(self, batch: SequenceBatch) -> dict[str, float]:
        """The same update for the late-action critic: no extra LSTM steps.

        The window is extended by its next step, ``[(o_s, a_{s-1}), (o'_j, a_j) ...]``
        (``o'_j = o_{j+1}`` inside an episode), so one unroll of the targets gives
        ``mu'(h_{t+1})`` and the critic's summary of ``h_{t+1}`` for every t.
        """
        c = self.cfg
        mask = batch.loss_mask
        ext_obs = torch.cat([batch.obs[:, :1], batch.next_obs], dim=1)
        ext_prev = torch.cat([batch.prev_act[:, :1], batch.act], dim=1)
        with torch.no_grad():
            a_ext, _ = self.actor_target.unroll(ext_obs, ext_prev)
            z_ext = self.critic_target.history(ext_obs, ext_prev)
            q_next = self.critic_target.value(z_ext[:, 1:], a_ext[:, 1:])
            y = batch.rew + c.gamma * (1.0 - batch.terminated) * q_next

        z = self.critic.history(batch.obs, batch.prev_act)
        q = self.critic.value(z, batch.act)
        critic_loss = _masked_mean((q - y) ** 2, mask)
        self._step(self.critic_opt, self.critic, critic_loss)

        mu, _ = self.actor.unroll(batch.obs, batch.prev_act)
        self.critic.requires_grad_(False)
        q_mu = self.critic.value(z.detach(), mu)
        self.critic.requires_grad_(True)
        actor_loss = -_masked_mean(q_mu, mask)
        self._step(self.actor_opt, self.actor, actor_loss)
        return self._finish(critic_loss, actor_loss, q, mask)

    def _step(self, opt: torch.optim.Optimizer, net: nn.Module, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip_norm > 0:
            nn.utils.clip_grad_norm_(net.parameters(), self.cfg.grad_clip_norm)
        opt.step()

    def _finish(
        self,
        critic_loss: torch.Tensor,
        actor_loss: torch.Tensor,
        q: torch.Tensor,
        mask: torch.Tensor,
    ) -> dict[str, float]:
        self._soft_update(self.actor, self.actor_target)
        self._soft_update(self.critic, self.critic_target)
        self.num_updates += 1
        return {
            "critic_loss": float(critic_loss.detach()),
            "actor_loss": float(actor_loss.detach()),
            "q_mean": float(_masked_mean(q.detach(), mask)),
        }

    @torch.no_grad()
    def _soft_update(self, net: nn.Module, target: nn.Module) -> None:
        src: list[torch.Tensor] = list(net.parameters())
        dst: list[torch.Tensor] = list(target.parameters())
        torch._foreach_lerp_(dst, src, self.cfg.tau)

    # -- acting ---------------------------------------------------------------------------

    @torch.no_grad()
    def act(self, obs: np.ndarray, prev_act: np.ndarray, state: State) -> tuple[np.ndarray, State]:
        """Batched deterministic actions (N, act_dim) for N lanes with carried state."""
        a, state = self.actor.step(
            torch.from_numpy(np.asarray(obs, np.float32)),
            torch.from_numpy(np.asarray(prev_act, np.float32)),
            state,
        )
        return a.numpy(), state

    # -- checkpointing --------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, optimisers and the update counter."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` (same network config)."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.num_updates = int(state["num_updates"])


def reset_lanes(state: State, prev_act: np.ndarray, done: np.ndarray) -> State:
    """Zero the carried LSTM state and previous action of the lanes whose episode ended."""
    prev_act[done] = 0.0
    if state is None or not done.any():
        return state
    keep = torch.from_numpy(~done).to(state[0].dtype).unsqueeze(-1)
    return state[0] * keep, state[1] * keep
