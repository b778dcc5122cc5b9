"""The training loop: batched env -> replay -> learner, with evaluation and checkpoints.

``Trainer`` is the adapter between a batched env (``fdm.env.CityNavVecEnv`` or the toy
:class:`policy.toy.CueCorridorVecEnv`) and :class:`policy.algos.RecurrentDPG`. One
iteration steps all N lanes once with ``mu(h_t) + U(-noise, noise)`` (or OU noise), stores the N
transitions, then updates as the config says ("step": ``updates_per_step`` updates;
"episode": ``updates_per_step`` per finished episode).

Randomness: one ``numpy.random.Generator`` (exploration noise and replay sampling) and
the env seed, both from ``TrainConfig.seed``; network initialisation from the same seed.
Identical seeds give identical runs on one machine (torch with a fixed thread count).

Resume: :meth:`state_dict` holds the learner, the replay memory, the generator state and
the counters. The episodes in flight at a kill cannot be restored (the env state is not
saved); a resumed run starts new episodes with env seed ``seed + 7919 * restarts`` and
the truncated tails stay in the replay as ordinary history (windows never reach past
them, RDPG ignores incomplete episodes).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from fdm.errors import UsageError
from policy.algos import AlgoConfig, RecurrentDPG, reset_lanes
from policy.evaluation import TRAIN_SEED_LIMIT, EpisodeRecord, VecEnv, run_missions, summarize
from policy.networks import State
from policy.replay import EpisodeReplay

#: ``make_env(num_envs) -> VecEnv``; the trainer seeds it through ``reset(seed=...)``.
EnvFactory = Callable[[int], VecEnv]


@dataclass(frozen=True)
class TrainConfig:
    """A training run.

    Attributes:
        algo: learner hyper-parameters.
        num_envs: lanes of the batched env (= replay lanes).
        episodes: stop after this many finished training episodes.
        seed: run seed (< 2**31; evaluation seeds are >= 2**31).
        eval_every_episodes: Fig. 7 evaluation period (0 = never); also at the last episode.
        eval_missions: missions per Fig. 7 evaluation (paper: 200).
        eval_num_envs: lanes of the evaluation env.
        checkpoint_every_episodes: checkpoint period (0 = only at the end).
        success_window: episodes in the running success rate.

    """

    algo: AlgoConfig = field(default_factory=AlgoConfig)
    num_envs: int = 16
    episodes: int = 1000
    seed: int = 0
    eval_every_episodes: int = 250
    eval_missions: int = 200
    eval_num_envs: int = 50
    checkpoint_every_episodes: int = 100
    success_window: int = 100

    def __post_init__(self) -> None:
        """Reject values no run could use."""
        if not 0 <= self.seed < TRAIN_SEED_LIMIT:
            raise UsageError(f"--seed must be in [0, 2**31), not {self.seed}")
        if self.num_envs < 1 or self.episodes < 1:
            raise UsageError("num_envs and episodes must be >= 1")

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict."""
        return asdict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        algo = AlgoConfig.from_dict(data.pop("algo", {}))
        try:
            return TrainConfig(algo=algo, **data)
        except TypeError as exc:
            raise UsageError(f"training config is not valid: {exc}") from None


class TrainLogger(Protocol):
    """Receives what the trainer reports (the CLI writes CSV, TensorBoard and tqdm)."""

    def episode(self, trainer: Trainer, outcome: str, ret: float, length: int) -> None: ...  # noqa: D102

    def evaluation(self, trainer: Trainer, summary: dict[str, Any]) -> None: ...  # noqa: D102

    def step(self, trainer: Trainer, losses: dict[str, float] | None) -> None: ...  # noqa: D102


def ou_step(x: np.ndarray, theta: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """One Ornstein-Uhlenbeck step in place, ``x += -theta x + sigma N(0, 1)``; returns x.

    Stationary standard deviation ``sigma / sqrt(theta (2 - theta))``, lag-1 correlation
    ``1 - theta``.
    """
    x += -theta * x + sigma * rng.standard_normal(x.shape)
    return x


@dataclass
class _Lanes:
    """What :meth:`Trainer.run` carries from one vec-env step to the next, per lane (N)."""

    obs: np.ndarray  # (N, obs) the current observations
    priv: np.ndarray | None  # (N, privileged_dim) their privileged entries, or None
    prev_act: np.ndarray  # (N, act) the previous actions (0 at an episode's start)
    t_in_ep: np.ndarray  # (N,) step within the episode
    state: State  # the actor's LSTM state
    ou: np.ndarray  # (N, act) the OU noise
    t0: float  # the speed measurement's start: clock, env steps, updates
    steps0: int
    updates0: int


class Trainer:
    """Collects experience with the current actor and updates the learner.

    Args:
        cfg: the run.
        make_env: builds the training env with N lanes.
        make_eval_env: builds an evaluation env (None: no Fig. 7 evaluation).
        obs_dim: observation size of the env.
        clock: seconds for the speed figures only (never affects learning).

    """

    def __init__(
        self,
        cfg: TrainConfig,
        make_env: EnvFactory,
        obs_dim: int,
        make_eval_env: EnvFactory | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        """Build learner and replay; no env is created until :meth:`run`."""
        self.cfg = cfg
        self.make_env = make_env
        self.make_eval_env = make_eval_env
        self.clock = clock
        a = cfg.algo
        if a.net.obs_dim != obs_dim:
            raise UsageError(f"network obs_dim {a.net.obs_dim} != env observation size {obs_dim}")
        self.learner = RecurrentDPG(a, seed=cfg.seed)
        # a privileged critic's entries are stored after the observation
        self.replay = EpisodeReplay(
            cfg.num_envs,
            max(2, a.replay_size // cfg.num_envs),
            obs_dim + a.privileged_dim,
            a.net.act_dim,
        )
        self.rng = np.random.default_rng(cfg.seed)
        self.env_steps = 0
        self.episodes = 0
        self.restarts = 0
        self.recent: deque[str] = deque(maxlen=cfg.success_window)
        self.recent_returns: deque[float] = deque(maxlen=cfg.success_window)
        self.eval_history: list[dict[str, Any]] = []
        self.last_eval_episode = 0
        self.last_ckpt_episode = 0
        self.speed = {"env_steps_s": 0.0, "updates_s": 0.0}
        self._wall_before_s = 0.0  # training seconds of the processes before (a resumed run)
        self._run_t0: float | None = None  # ``clock()`` when :meth:`run` began

    def _privileged(self, info: dict[str, Any], key: str, obs: np.ndarray) -> np.ndarray | None:
        """The privileged critic's entries ``info[key]`` (N, privileged_dim), or None if off."""
        k = self.cfg.algo.privileged_dim
        if k == 0:
            return None
        value = info.get(key)
        if value is None or np.shape(value) != (obs.shape[0], k):
            raise UsageError(
                f"learner.privileged_dim={k} needs an env that reports info[{key!r}] with "
                f"{k} entries per agent (the city env with privileged_obs)"
            )
        return np.asarray(value, dtype=np.float32)

    # -- evaluation -----------------------------------------------------------------------

    def evaluate(self, env: VecEnv, missions: int, seed: int) -> list[EpisodeRecord]:
        """Deterministic (noise-free) episodes of the current actor."""
        learner = self.learner
        state: dict[str, Any] = {"s": None, "prev": np.zeros((env.num_envs, 1), np.float32)}

        def policy(obs: np.ndarray, first: np.ndarray) -> np.ndarray:
            state["s"] = reset_lanes(state["s"], state["prev"], first)
            act, state["s"] = learner.act(obs, state["prev"], state["s"])
            state["prev"] = act.astype(np.float32)
            return act

        return run_missions(env, policy, missions, seed, learner.cfg.gamma)

    # -- training -------------------------------------------------------------------------

    def run(
        self,
        logger: TrainLogger | None = None,
        checkpoint: Callable[[Trainer], None] | None = None,
        eval_seed: int = 2**31 + 10**6,
    ) -> None:
        """Train until ``cfg.episodes`` finished episodes (continues a restored run).

        Every vec-env step: act with exploration noise, step the env, store the
        transitions, carry the lanes' state over (reset where an episode ended), count the
        finished episodes, update the learner; then measure the speed, and evaluate and
        checkpoint when due. A final checkpoint after the last episode.
        """
        self._wall_before_s, self._run_t0 = self.wall_s, self.clock()  # a second run() adds on
        env = self.make_env(self.cfg.num_envs)
        eval_env: Any = None
        try:
            lanes = self._start_lanes(env)
            while self.episodes < self.cfg.episodes:
                act = self._explore_action(lanes)
                next_obs, rew, term, trunc, info = env.step(act)
                done = np.asarray(term) | np.asarray(trunc)
                self._store(lanes, act, next_obs, rew, term, done, info)
                self._carry_over(lanes, act, next_obs, done)
                n_done = self._count_episodes(done, info, logger)
                losses = self._updates(n_done)
                self._measure_speed(lanes)
                if logger is not None:
                    logger.step(self, losses)
                eval_env = self._evaluate_if_due(eval_env, logger, eval_seed)
                self._checkpoint_if_due(checkpoint)
        finally:
            env.close()
            if eval_env is not None:
                eval_env.close()
        if checkpoint is not None:
            checkpoint(self)

    def _start_lanes(self, env: VecEnv) -> _Lanes:
        """Reset the env (a new seed on every restart) and the lanes' carried state."""
        cfg, a = self.cfg, self.cfg.algo
        obs, info = env.reset(seed=(cfg.seed + 7919 * self.restarts) % TRAIN_SEED_LIMIT)
        self.restarts += 1
        n = cfg.num_envs
        return _Lanes(
            obs=obs,
            priv=self._privileged(info, "privileged", obs),
            prev_act=np.zeros((n, a.net.act_dim), np.float32),
            t_in_ep=np.zeros(n, np.int32),
            state=None,
            ou=np.zeros((n, a.net.act_dim)),  # OU noise per lane (restarts like prev_act)
            t0=self.clock(),
            steps0=self.env_steps,
            updates0=self.learner.num_updates,
        )

    def _explore_action(self, lanes: _Lanes) -> np.ndarray:
        """The actor's actions plus exploration noise (uniform or OU), clipped to [-1, 1]."""
        a = self.cfg.algo
        mu, lanes.state = self.learner.act(lanes.obs, lanes.prev_act, lanes.state)
        if a.noise_kind == "ou":
            noise = ou_step(lanes.ou, a.noise_theta, a.noise, self.rng)
        else:
            noise = self.rng.uniform(-a.noise, a.noise, size=mu.shape)
        return np.clip(mu + noise, -1.0, 1.0).astype(np.float32)

    def _store(
        self,
        lanes: _Lanes,
        act: np.ndarray,
        next_obs: np.ndarray,
        rew: np.ndarray,
        term: np.ndarray,
        done: np.ndarray,
        info: dict[str, Any],
    ) -> None:
        """The step's transitions into the replay.

        An ended lane's next observation is its final one; the privileged entries, when
        on, follow the observation.
        """
        stored_next = next_obs
        if done.any():
            stored_next = np.where(done[:, None], info["final_obs"], next_obs)
        next_priv = self._privileged(info, "privileged", next_obs)
        if lanes.priv is not None and next_priv is not None:
            stored = np.concatenate([lanes.obs, lanes.priv], axis=1)
            stored_priv = next_priv
            if done.any():
                final = self._privileged(info, "final_privileged", next_obs)
                assert final is not None  # the env sends it with every ended episode
                stored_priv = np.where(done[:, None], final, next_priv)
            stored_next = np.concatenate([stored_next, stored_priv], axis=1)
        else:
            stored = lanes.obs
        self.replay.add(stored, act, lanes.prev_act, rew, stored_next, term, done, lanes.t_in_ep)
        lanes.priv = next_priv

    def _carry_over(
        self, lanes: _Lanes, act: np.ndarray, next_obs: np.ndarray, done: np.ndarray
    ) -> None:
        """Advance the lanes: previous action, step in episode, LSTM state, OU noise."""
        self.env_steps += self.cfg.num_envs
        lanes.prev_act = act
        lanes.t_in_ep = np.where(done, 0, lanes.t_in_ep + 1).astype(np.int32)
        lanes.state = reset_lanes(lanes.state, lanes.prev_act, done)
        lanes.ou[done] = 0.0
        lanes.obs = next_obs

    def _count_episodes(
        self, done: np.ndarray, info: dict[str, Any], logger: TrainLogger | None
    ) -> int:
        """Count (and log) the episodes that ended, up to exactly ``cfg.episodes``.

        Returns how many lanes ended this step (the episode-end updates count them all).
        """
        for i in np.nonzero(done)[0]:
            if self.episodes >= self.cfg.episodes:
                break  # exactly cfg.episodes: lanes finishing in the same step past it
            self.episodes += 1
            self.recent.append(str(info["outcome"][i]))
            self.recent_returns.append(float(info["episode_return"][i]))
            if logger is not None:
                logger.episode(
                    self,
                    str(info["outcome"][i]),
                    float(info["episode_return"][i]),
                    int(info["episode_length"][i]),
                )
        return int(done.sum())

    def _measure_speed(self, lanes: _Lanes) -> None:
        """``self.speed`` (env steps and updates per second) every 2 s of the clock."""
        now = self.clock()
        if now - lanes.t0 > 2.0:
            self.speed = {
                "env_steps_s": (self.env_steps - lanes.steps0) / (now - lanes.t0),
                "updates_s": (self.learner.num_updates - lanes.updates0) / (now - lanes.t0),
            }
            lanes.t0, lanes.steps0 = now, self.env_steps
            lanes.updates0 = self.learner.num_updates

    def _eval_due(self) -> bool:
        """Whether the Fig. 7 evaluation is due now.

        At the first vec-env step on or past each multiple of ``eval_every_episodes`` (lanes
        end episodes together, so the count can jump past one: the next is still due at the
        next multiple, not ``eval_every_episodes`` after the late one), and at the run's last
        episode when that was not evaluated yet.
        """
        cfg, every = self.cfg, self.cfg.eval_every_episodes
        if every <= 0 or self.episodes == self.last_eval_episode:
            return False
        return self.episodes // every > self.last_eval_episode // every or (
            self.episodes >= cfg.episodes
        )

    def _evaluate_if_due(self, eval_env: Any, logger: TrainLogger | None, eval_seed: int) -> Any:
        """When due (:meth:`_eval_due`): the Fig. 7 evaluation; returns the eval env."""
        cfg, make = self.cfg, self.make_eval_env
        if make is None or not self._eval_due():
            return eval_env
        self.last_eval_episode = self.episodes
        if eval_env is None:
            eval_env = make(cfg.eval_num_envs)
        summary = summarize(self.evaluate(eval_env, cfg.eval_missions, eval_seed))
        summary["episode"] = self.episodes
        summary["env_steps"] = self.env_steps
        self.eval_history.append(summary)
        if logger is not None:
            logger.evaluation(self, summary)
        return eval_env

    def _checkpoint_if_due(self, checkpoint: Callable[[Trainer], None] | None) -> None:
        """Every ``checkpoint_every_episodes``: ``checkpoint(self)``."""
        cfg = self.cfg
        if (
            checkpoint is not None
            and cfg.checkpoint_every_episodes > 0
            and self.episodes - self.last_ckpt_episode >= cfg.checkpoint_every_episodes
        ):
            self.last_ckpt_episode = self.episodes
            checkpoint(self)

    def _updates(self, n_done: int) -> dict[str, float] | None:
        a = self.cfg.algo
        if len(self.replay) < a.learning_starts:
            return None
        if a.update_when == "step":
            count = a.updates_per_step
        else:
            count = a.updates_per_step * n_done
            if count and self.replay.complete_episodes()[0].size == 0:
                return None
        losses = None
        for _ in range(count):
            losses = self.learner.update(self.learner.sample(self.replay, self.rng))
        return losses

    @property
    def wall_s(self) -> float:
        """Seconds of training so far, over every resume (to the last checkpoint of each).

        A killed process's time after its last checkpoint is not counted: its episodes are
        trained again.
        """
        now = 0.0 if self._run_t0 is None else self.clock() - self._run_t0
        return self._wall_before_s + now

    @property
    def success_rate(self) -> float:
        """Success rate over the last ``success_window`` training episodes."""
        return sum(o == "success" for o in self.recent) / max(1, len(self.recent))

    # -- checkpointing --------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything a resumed run needs (the env's in-flight episodes excepted)."""
        return {
            "config": self.cfg.to_dict(),
            "learner": self.learner.state_dict(),
            "replay": self.replay.state_dict(),
            "rng": self.rng.bit_generator.state,
            "counters": {
                "env_steps": self.env_steps,
                "episodes": self.episodes,
                "restarts": self.restarts,
                "last_eval_episode": self.last_eval_episode,
                "last_ckpt_episode": self.last_ckpt_episode,
                "wall_s": self.wall_s,
            },
            "recent": list(self.recent),
            "recent_returns": list(self.recent_returns),
            "eval_history": self.eval_history,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`."""
        self.learner.load_state_dict(state["learner"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]
        c = state["counters"]
        self.env_steps = int(c["env_steps"])
        self.episodes = int(c["episodes"])
        self.restarts = int(c["restarts"])
        self.last_eval_episode = int(c["last_eval_episode"])
        self.last_ckpt_episode = int(c["last_ckpt_episode"])
        self._wall_before_s = float(c.get("wall_s", 0.0))  # absent in older checkpoints
        self._run_t0 = None
        self.recent.extend(state["recent"])
        self.recent_returns.extend(state["recent_returns"])
        self.eval_history = list(state["eval_history"])
