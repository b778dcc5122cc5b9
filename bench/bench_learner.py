"""Learner timings and the history-handling ablation (1 torch thread).

    python bench/bench_learner.py                      # ms per update for several configs
    python bench/bench_learner.py --quick              # fewer repetitions
    python bench/bench_learner.py --ablation history   # toy POMDP: windows / burn-in / episodes

The history ablation trains on a longer cue corridor (exits at +-5, 12 steps) where the cue
must be remembered for 5-11 steps, so truncated windows without burn-in are at a
disadvantage; it reports the success rate of 3 seeds per variant.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from policy.algos import RecurrentDPG, preset
from policy.replay import EpisodeReplay


def fill(replay: EpisodeReplay, steps: int, rng: np.random.Generator) -> None:
    n = replay.num_lanes
    t = np.zeros(n, np.int32)
    for _ in range(steps):
        done = rng.random(n) < 1 / 150
        obs = rng.random((n, 12)).astype(np.float32)
        replay.add(obs, rng.random((n, 1)), rng.random((n, 1)), rng.random(n), obs, done, done, t)
        t = np.where(done, 0, t + 1).astype(np.int32)


def time_update(algo: str, reps: int, **over) -> float:
    net_over = {k: over.pop(k) for k in ("fc1", "fc2", "rnn") if k in over}
    a = preset(algo)
    a = replace(a, net=replace(a.net, **net_over), **over)
    learner = RecurrentDPG(a, seed=0)
    rng = np.random.default_rng(0)
    replay = EpisodeReplay(16, 2000, 12, 1)
    fill(replay, 2000, rng)
    for _ in range(3):
        learner.update(learner.sample(replay, rng))
    t0 = time.perf_counter()
    for _ in range(reps):
        learner.update(learner.sample(replay, rng))
    return (time.perf_counter() - t0) / reps * 1e3


def history_ablation(episodes: int, seeds: tuple[int, ...]) -> None:
    from policy.evaluation import summarize
    from policy.toy import CueCorridorVecEnv
    from policy.trainer import TrainConfig, Trainer

    def env(n: int) -> CueCorridorVecEnv:
        return CueCorridorVecEnv(n, goal=5.0, max_steps=12)

    variants: list[tuple[str, dict[str, Any]]] = [
        ("windows K=8, burn-in 4 (shipped choice)", dict(window_steps=8, burn_in_steps=4)),
        ("windows K=4, burn-in 4", dict(window_steps=4, burn_in_steps=4)),
        ("windows K=4, no burn-in", dict(window_steps=4, burn_in_steps=0)),
        ("windows K=2, no burn-in", dict(window_steps=2, burn_in_steps=0)),
        (
            "windows K=8, loss at last step only",
            dict(window_steps=8, burn_in_steps=4, loss_positions="last"),
        ),
        ("whole episodes, per-step updates", dict(replay="episode")),
        (
            "RDPG: whole episodes, updates at episode end",
            dict(replay="episode", update_when="episode"),
        ),
    ]
    print(
        f"| history handling (toy, {episodes} episodes) | success per seed | mean |\n|---|---|---|"
    )
    for name, over in variants:
        rates = []
        for seed in seeds:
            a = preset("fast-rdpg", obs_dim=2)
            a = replace(
                a, net=replace(a.net, fc1=32, fc2=32, rnn=32), batch_size=32, tau=0.01,
                lr_actor=1e-3, critic_weight_decay=0.0, learning_starts=300, replay_size=40_000,
                noise=0.3, **over,
            )  # fmt: skip
            tr = Trainer(TrainConfig(algo=a, num_envs=8, episodes=episodes, seed=seed,
                                     eval_every_episodes=0), env, obs_dim=2)  # fmt: skip
            tr.run()
            rates.append(summarize(tr.evaluate(env(10), 200, 2**31))["success"]["rate"])
        cells = " / ".join(f"{r:.2f}" for r in rates)
        print(f"| {name} | {cells} | {np.mean(rates):.2f} |", flush=True)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--ablation", choices=["history"], default=None)
    p.add_argument("--episodes", type=int, default=800)
    p.add_argument("--only", default=None, help="run only rows whose name contains this")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.ablation == "history":
        history_ablation(args.episodes, (0, 1))
        return
    reps = 5 if args.quick else 20
    rows: list[tuple[str, str, dict[str, Any]]] = [
        ("fast-rdpg paper 400/300/300, L64 K16 B0", "fast-rdpg", dict(burn_in_steps=0)),
        (
            "fast-rdpg 128, L64 K16 B0",
            "fast-rdpg",
            dict(fc1=128, fc2=128, rnn=128, burn_in_steps=0),
        ),
        (
            "fast-rdpg 128, L32 K8 B8",
            "fast-rdpg",
            dict(fc1=128, fc2=128, rnn=128, batch_size=32, window_steps=8),
        ),
        (
            "fast-rdpg 64, L32 K8 B8",
            "fast-rdpg",
            dict(fc1=64, fc2=64, rnn=64, batch_size=32, window_steps=8),
        ),
        (
            "fast-rdpg 128, L16 K8 B8",
            "fast-rdpg",
            dict(fc1=128, fc2=128, rnn=128, batch_size=16, window_steps=8),
        ),
        (
            "fast-rdpg 128, L32 K8 B8, late-action critic",
            "fast-rdpg",
            dict(
                fc1=128,
                fc2=128,
                rnn=128,
                batch_size=32,
                window_steps=8,
                critic_layout="late-action",
            ),
        ),
        (
            "fast-rdpg 64, L32 K8 B8, late-action critic",
            "fast-rdpg",
            dict(
                fc1=64, fc2=64, rnn=64, batch_size=32, window_steps=8, critic_layout="late-action"
            ),
        ),
        (
            "fast-rdpg paper 400/300/300, L64 K16 B0, late-action critic",
            "fast-rdpg",
            dict(burn_in_steps=0, critic_layout="late-action"),
        ),
        ("ddpg 128, L256", "ddpg", dict(fc1=128, fc2=128, rnn=128, batch_size=256)),
        ("rdpg 128, 16 episodes (~150 steps)", "rdpg", dict(fc1=128, fc2=128, rnn=128)),
    ]
    print(f"| configuration | ms / update ({args.threads} thread) |\n|---|---|")
    if args.only:
        rows = [r for r in rows if args.only in r[0]]
    for name, algo, over in rows:
        print(f"| {name} | {time_update(algo, reps, **over):.1f} |", flush=True)


if __name__ == "__main__":
    main()
