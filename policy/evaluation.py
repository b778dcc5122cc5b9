"""Deterministic evaluation of a policy on a batched env, and Wilson intervals.

Seeds: training envs are seeded with values below ``2**31``; every evaluation seed is
``EVAL_SEED_BASE + s`` with ``EVAL_SEED_BASE = 2**31`` (``policy.evaluation.eval_seed``),
so evaluation missions never come from a training seed. The Fig. 7 evaluation during
training uses ``eval_seed(10**6 + seed)`` so that the missions differ from the held-out
Table II seeds (``eval_seed(seed)``) as well.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from uav_errors import UsageError

EVAL_SEED_BASE = 2**31
TRAIN_SEED_LIMIT = 2**31


def eval_seed(seed: int) -> int:
    """The env seed used to evaluate with user seed ``seed`` (always >= 2**31)."""
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, not {seed}")
    return EVAL_SEED_BASE + seed


class VecEnv(Protocol):
    """What the trainer and the evaluation need from a batched env (same-step autoreset)."""

    num_envs: int

    def reset(  # noqa: D102
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(  # noqa: D102
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]: ...

    def close(self) -> None: ...  # noqa: D102


#: ``act(obs (N, obs_dim), done (N,) bool) -> actions (N, act_dim)``; ``done`` marks lanes
#: whose previous episode just ended (the policy resets their memory first).
BatchPolicy = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished evaluation episode."""

    outcome: str
    episode_return: float
    discounted_return: float
    length: int
    distance_flown_m: float


def run_missions(
    env: VecEnv,
    policy: BatchPolicy,
    episodes: int,
    seed: int,
    gamma: float = 0.99,
    on_step: Callable[[np.ndarray, dict[str, Any]], None] | None = None,
) -> list[EpisodeRecord]:
    """The first ``episodes`` episodes after ``env.reset(seed=seed)``, deterministic policy.

    If the env reports ``info["mission_id"]`` (an env built with a mission list), the
    result is one record per mission id ``0 .. episodes - 1`` in id order. Otherwise lane
    ``i`` contributes its first ``episodes // N (+1 for i < episodes % N)`` episodes. Either
    way the result depends only on the seed and the env's number of lanes (the lanes
    share the env's sensor-noise stream), not on which episodes end first.
    ``on_step(done, info)`` is called after every env step (for trajectory recording).
    """
    n = env.num_envs
    quota = np.full(n, episodes // n) + (np.arange(n) < episodes % n)
    done_count = np.zeros(n, np.int64)
    disc = np.zeros(n)
    ret = np.zeros(n)
    k = np.zeros(n, np.int64)
    by_lane: list[list[EpisodeRecord]] = [[] for _ in range(n)]
    by_mission: dict[int, EpisodeRecord] = {}
    use_missions = False
    obs, _ = env.reset(seed=seed)
    first = np.ones(n, bool)
    while (len(by_mission) < episodes) if use_missions else (done_count < quota).any():
        act = policy(obs, first)
        obs, rew, term, trunc, info = env.step(act)
        disc += (gamma**k) * rew
        ret += rew
        k += 1
        done = np.asarray(term) | np.asarray(trunc)
        if on_step is not None:
            on_step(done, info)
        mission_id = info.get("mission_id")
        for i in np.nonzero(done)[0]:
            d = info.get("distance_flown_m")
            rec = EpisodeRecord(
                outcome=str(info["outcome"][i]),
                episode_return=float(ret[i]),
                discounted_return=float(disc[i]),
                length=int(k[i]),
                distance_flown_m=float(d[i]) if d is not None else float("nan"),
            )
            if mission_id is not None and int(mission_id[i]) >= 0:
                use_missions = True
                mid = int(mission_id[i])
                if mid < episodes and mid not in by_mission:
                    by_mission[mid] = rec
            elif done_count[i] < quota[i]:
                by_lane[i].append(rec)
            done_count[i] += 1
        disc[done] = 0.0
        ret[done] = 0.0
        k[done] = 0
        first = done
    if use_missions:
        return [by_mission[m] for m in sorted(by_mission)]
    return [r for lane in by_lane for r in lane]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion (``(0, 1)`` when ``n == 0``)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # the interval holds p exactly (rounding put the upper bound of k = n at 1 - 1e-16)
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def summarize(records: list[EpisodeRecord]) -> dict[str, Any]:
    """Rates of success / crash / stray with Wilson intervals, mean returns and lengths."""
    n = len(records)
    res: dict[str, Any] = {"episodes": n}
    for outcome in ("success", "crash", "stray"):
        k = sum(r.outcome == outcome for r in records)
        lo, hi = wilson_interval(k, n)
        res[outcome] = {"rate": k / n if n else 0.0, "count": k, "ci95": [lo, hi]}
    res["mean_return"] = float(np.mean([r.episode_return for r in records])) if n else 0.0
    res["mean_discounted_return"] = (
        float(np.mean([r.discounted_return for r in records])) if n else 0.0
    )
    res["mean_length"] = float(np.mean([r.length for r in records])) if n else 0.0
    succ = [r.distance_flown_m for r in records if r.outcome == "success"]
    res["mean_success_distance_m"] = float(np.mean(succ)) if succ else float("nan")
    return res
