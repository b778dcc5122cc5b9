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
import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from policy.networks import Actor, Critic, NetConfig, State
from policy.replay import EpisodeReplay, SequenceBatch
from uav_errors import UsageError

ReplayMode = Literal["window", "episode"]
UpdateWhen = Literal["step", "episode"]

#: The bounds of the learner's numeric fields, in pydantic's words (``ge``: >=, ``gt``: >,
#: ``le``: <=): the one copy. :meth:`AlgoConfig.validate` checks them, and the training
#: file's ``learner:`` model (``policy.config_file.LearnerSection``) is built from them.
FIELD_BOUNDS: dict[str, dict[str, float]] = {
    "window_steps": {"ge": 1},
    "burn_in_steps": {"ge": 0},
    "batch_size": {"ge": 1},
    "updates_per_step": {"ge": 1},
    "episode_max_steps": {"ge": 1},
    "gamma": {"gt": 0, "le": 1},
    "tau": {"gt": 0, "le": 1},
    "lr_actor": {"gt": 0},
    "lr_critic": {"gt": 0},
    "critic_weight_decay": {"ge": 0},
    "grad_clip_norm": {"ge": 0},
    "noise": {"ge": 0, "le": 2},
    "noise_theta": {"gt": 0, "le": 1},
    "learning_starts": {"ge": 0},
    "replay_size": {"ge": 2},
    "target_noise": {"ge": 0},
    "target_noise_clip": {"ge": 0},
    "actor_delay": {"ge": 1},
    "actor_frozen_updates": {"ge": 0},
    "privileged_dim": {"ge": 0},
    "bc_weight": {"ge": 0},
    "bc_turn_rad": {"gt": 0},
}
_BOUND_TESTS = {
    "ge": (">=", lambda v, b: v >= b),
    "gt": (">", lambda v, b: v > b),
    "le": ("<=", lambda v, b: v <= b),
}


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
        noise: half-width of the uniform exploration noise U(-noise, noise), or the
            per-step sigma of the Ornstein-Uhlenbeck noise.
        noise_kind: "uniform" (paper: white U(-noise, noise)) or "ou" (DDPG's temporally
            correlated x <- x - theta x + noise N(0, 1), restarted at 0 every episode).
        noise_theta: mean reversion of the OU noise per step (correlation ~1/theta steps).
        learning_starts: stored transitions before the first update.
        replay_size: total replay capacity in transitions.
        twin_critics: TD3's clipped double Q: two critics, the target is the smaller of
            their target values (off in the paper; counters the over-estimation that lets
            a greedy actor drift into traps).
        target_noise: TD3's target policy smoothing: N(0, target_noise) clipped to
            +-target_noise_clip is added to mu'(h_{t+1}) in the target (0 = off).
        target_noise_clip: clip of that noise.
        actor_delay: update the actor and the target networks every ``actor_delay``
            critic updates (TD3: 2; paper: 1).
        actor_frozen_updates: the first this many updates train the critic only (the
            actor and its target stay as they are; the critic's target follows the
            critic): a fresh critic learns the values of a given actor before that actor
            moves, as when fine-tuning a shipped actor. 0 (paper): off.
        privileged_dim: entries of privileged state the critic reads after the
            observation (an asymmetric critic; the city env's ``privileged_obs``: geodesic
            distance and the shortest path's direction). The actor never sees them, so
            the trained policy flies on the observation alone. 0 (paper): off.
        bc_weight: with ``privileged_dim`` 3, a behaviour-cloning term towards the map's
            shortest path in the actor loss (as TD3+BC, scaled by the batch's mean |Q|):
            ``-Q + bc_weight * mean|Q| * (mu - a*)^2`` where ``a*`` steers along the path's
            direction (privileged entries 1-2), ``clip(angle / bc_turn_rad, -1, 1)``.
            The actor still sees only the observation. 0 (paper): off.
        bc_turn_rad: the env's maximum turn per step, to turn that angle into an action.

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
    noise_kind: Literal["uniform", "ou"] = "uniform"
    noise_theta: float = 0.15
    learning_starts: int = 1000
    replay_size: int = 200_000
    twin_critics: bool = False
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    actor_delay: int = 1
    actor_frozen_updates: int = 0
    privileged_dim: int = 0
    bc_weight: float = 0.0
    bc_turn_rad: float = math.pi / 4

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict."""
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> AlgoConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        net = NetConfig.from_dict(data.pop("net", {}))
        try:
            cfg = AlgoConfig(net=net, **data)
        except TypeError as exc:
            raise UsageError(f"algorithm config is not valid: {exc}") from None
        cfg.validate()
        return cfg

    def validate(self) -> None:
        """Raise :class:`UsageError` on values the learner cannot use.

        Every field in :data:`FIELD_BOUNDS` within its bounds (None where allowed), then
        the rules that tie fields together.
        """
        if self.noise_kind not in ("uniform", "ou"):
            raise UsageError(f"learner.noise_kind must be uniform or ou, not {self.noise_kind!r}")
        for name, bounds in FIELD_BOUNDS.items():
            value = getattr(self, name)
            if value is None and name == "episode_max_steps":
                continue
            for kind, bound in bounds.items():
                word, ok = _BOUND_TESTS[kind]
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise UsageError(f"learner.{name} must be a number, got {value!r}")
                if not ok(value, bound):
                    raise UsageError(f"learner.{name} must be {word} {bound:g}, got {value!r}")
        for name in ("privileged_dim", "actor_delay", "actor_frozen_updates"):
            if not isinstance(getattr(self, name), int):
                raise UsageError(f"learner.{name} must be an integer")
        if self.bc_weight > 0 and self.privileged_dim != 3:
            raise UsageError("learner.bc_weight needs learner.privileged_dim: 3 (the path)")
        if (self.twin_critics or self.target_noise > 0) and self.critic_layout != "fig4":
            raise UsageError("twin_critics and target_noise need critic_layout: fig4")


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
            extra = cfg.privileged_dim
            self.critic = Critic(cfg.net, cfg.critic_layout, extra)
            # TD3's second critic (drawn after the first, so single-critic runs keep
            # their initial weights)
            self.critic2 = Critic(cfg.net, cfg.critic_layout, extra) if cfg.twin_critics else None
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.critic2_target = (
            copy.deepcopy(self.critic2).requires_grad_(False) if self.critic2 is not None else None
        )
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor)
        critic_params = list(self.critic.parameters())
        if self.critic2 is not None:
            critic_params += list(self.critic2.parameters())
        self.critic_opt = torch.optim.Adam(
            critic_params, lr=cfg.lr_critic, weight_decay=cfg.critic_weight_decay
        )
        # target policy smoothing draws from its own generator (checkpointed)
        self.noise_gen = torch.Generator().manual_seed(int(seed) + 7919)
        self.num_updates = 0
        self._last_actor_loss = torch.zeros(())

    def sample(self, replay: EpisodeReplay, rng: np.random.Generator) -> SequenceBatch:
        """A minibatch of what this algorithm replays."""
        c = self.cfg
        if c.replay == "episode":
            return replay.sample_episodes(c.batch_size, rng, c.episode_max_steps)
        return replay.sample_windows(
            c.batch_size, c.window_steps, c.burn_in_steps, rng, c.loss_positions
        )

    def update(self, batch: SequenceBatch) -> dict[str, float]:
        """One critic step; every ``actor_delay`` updates an actor step and the target update.

        Returns the losses. The steps are the same for both critic layouts; how the targets,
        the critic's values and the actor's value are computed is the layout's part.
        """
        c = self.cfg
        mask = batch.loss_mask
        with torch.no_grad():
            y = self._td_targets(batch)
        q, memory, critic_loss = self._critic_loss(batch, y)
        self._step(self.critic_opt, critic_loss)

        if self.num_updates < c.actor_frozen_updates:  # the critic learns the given actor
            self._soft_update(self.critic, self.critic_target)
            if self.critic2 is not None and self.critic2_target is not None:
                self._soft_update(self.critic2, self.critic2_target)
            self.num_updates += 1
            return self._losses(critic_loss, self._last_actor_loss, q, mask)
        if self.num_updates % c.actor_delay != 0:  # TD3: the actor waits for the critic
            self.num_updates += 1  # targets move with the actor, as in TD3
            return self._losses(critic_loss, self._last_actor_loss, q, mask)
        mu, _ = self.actor.unroll(batch.obs, batch.prev_act)
        self.critic.requires_grad_(False)
        q_mu = self._actor_value(batch, mu, memory)
        self.critic.requires_grad_(True)
        actor_loss = -_masked_mean(q_mu, mask) + self._bc_term(batch, mu, q_mu, mask)
        self._step(self.actor_opt, actor_loss)
        return self._finish(critic_loss, actor_loss, q, mask)

    @property
    def _late_action(self) -> bool:
        """Whether the critic is the recurrent late-action one (no extra LSTM steps)."""
        return self.cfg.critic_layout == "late-action" and self.cfg.net.recurrent

    def _td_targets(self, batch: SequenceBatch) -> torch.Tensor:
        """``y_t = r_t + gamma (1 - terminated_t) Q'(h_{t+1}, mu'(h_{t+1}))`` (no grad).

        Fig. 4 critic: ``mu'`` and ``Q'`` take one extra step from the windows' states
        (with TD3's target smoothing and the smaller of twin critics when enabled).
        Late-action critic: the window is extended by its next step,
        ``[(o_s, a_{s-1}), (o'_j, a_j) ...]`` (``o'_j = o_{j+1}`` inside an episode), so one
        unroll of the targets gives ``mu'(h_{t+1})`` and the critic's summary of
        ``h_{t+1}`` for every t.
        """
        c = self.cfg
        if self._late_action:
            ext_obs = torch.cat([batch.obs[:, :1], batch.next_obs], dim=1)
            ext_prev = torch.cat([batch.prev_act[:, :1], batch.act], dim=1)
            a_ext, _ = self.actor_target.unroll(ext_obs, ext_prev)
            z_ext = self.critic_target.history(ext_obs, ext_prev)
            q_next = self.critic_target.value(z_ext[:, 1:], a_ext[:, 1:])
        else:
            _, ta_state = self.actor_target.unroll(batch.obs, batch.prev_act, cell_states=True)
            a_next, _ = self.actor_target.step(batch.next_obs, batch.act, ta_state)
            if c.target_noise > 0:
                eps = torch.randn(a_next.shape, generator=self.noise_gen) * c.target_noise
                eps = eps.clamp(-c.target_noise_clip, c.target_noise_clip)
                a_next = (a_next + eps).clamp(-1.0, 1.0)
            q_next = self._target_value(self.critic_target, batch, a_next)
            if self.critic2_target is not None:
                q_next = torch.minimum(
                    q_next, self._target_value(self.critic2_target, batch, a_next)
                )
        return batch.rew + c.gamma * (1.0 - batch.terminated) * q_next

    def _critic_loss(
        self, batch: SequenceBatch, y: torch.Tensor
    ) -> tuple[torch.Tensor, Any, torch.Tensor]:
        """(Q(h_t, a_t), the critic's memory of the window, the masked TD loss).

        The memory is what the actor's value reuses: the LSTM states after each step (Fig.
        4) or the history summaries ``z_t`` (late-action).
        """
        mask = batch.loss_mask
        if self._late_action:
            z = self.critic.history(batch.obs, batch.prev_act)
            q = self.critic.value(z, batch.act)
            return q, z, _masked_mean((q - y) ** 2, mask)
        q, c_state = self.critic.unroll(batch.obs, batch.act)
        critic_loss = _masked_mean((q - y) ** 2, mask)
        if self.critic2 is not None:
            q2, _ = self.critic2.unroll(batch.obs, batch.act)
            critic_loss = critic_loss + _masked_mean((q2 - y) ** 2, mask)
        return q, c_state, critic_loss

    def _actor_value(self, batch: SequenceBatch, mu: torch.Tensor, memory: Any) -> torch.Tensor:
        """``Q(h_t, mu(h_t))`` from the critic's (detached) memory of the window."""
        if self._late_action:
            return self.critic.value(memory.detach(), mu)
        before = _shift_state(memory)
        if before is not None:
            before = (before[0].detach(), before[1].detach())
        return self.critic.step(batch.obs, mu, before)

    def _bc_term(
        self, batch: SequenceBatch, mu: torch.Tensor, q_mu: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """``bc_weight * mean|Q| * (mu - a*)^2`` towards the privileged path direction."""
        c = self.cfg
        if c.bc_weight <= 0:
            return mu.new_zeros(())
        k = c.net.obs_dim
        angle = torch.atan2(batch.obs[..., k + 1 : k + 2], batch.obs[..., k + 2 : k + 3])
        target = (angle / c.bc_turn_rad).clamp(-1.0, 1.0)
        scale = _masked_mean(q_mu.abs(), mask).detach()
        return c.bc_weight * scale * _masked_mean(((mu - target) ** 2).sum(-1), mask)

    @staticmethod
    def _target_value(critic: Critic, batch: SequenceBatch, a_next: torch.Tensor) -> torch.Tensor:
        """``Q'(h_{t+1}, a_next)`` at every window position."""
        _, state = critic.unroll(batch.obs, batch.act)
        return critic.step(batch.next_obs, a_next, state)

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip_norm > 0:
            params = [p for g in opt.param_groups for p in g["params"]]
            nn.utils.clip_grad_norm_(params, self.cfg.grad_clip_norm)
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
        if self.critic2 is not None and self.critic2_target is not None:
            self._soft_update(self.critic2, self.critic2_target)
        self.num_updates += 1
        self._last_actor_loss = actor_loss.detach()
        return self._losses(critic_loss, actor_loss, q, mask)

    @staticmethod
    def _losses(
        critic_loss: torch.Tensor, actor_loss: torch.Tensor, q: torch.Tensor, mask: torch.Tensor
    ) -> dict[str, float]:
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
        twin = {}
        if self.critic2 is not None and self.critic2_target is not None:
            twin = {
                "critic2": self.critic2.state_dict(),
                "critic2_target": self.critic2_target.state_dict(),
            }
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "num_updates": self.num_updates,
            "noise_gen": self.noise_gen.get_state(),
            **twin,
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
        if "noise_gen" in state:
            self.noise_gen.set_state(state["noise_gen"])
        if self.critic2 is not None and self.critic2_target is not None:
            self.critic2.load_state_dict(state["critic2"])
            self.critic2_target.load_state_dict(state["critic2_target"])


def reset_lanes(state: State, prev_act: np.ndarray, done: np.ndarray) -> State:
    """Zero the carried LSTM state and previous action of the lanes whose episode ended."""
    prev_act[done] = 0.0
    if state is None or not done.any():
        return state
    keep = torch.from_numpy(~done).to(state[0].dtype).unsqueeze(-1)
    return state[0] * keep, state[1] * keep
