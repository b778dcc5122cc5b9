"""``uav-companion train``: train Fast-RDPG / RDPG / DDPG on the city env.

Writes into ``--out`` (e.g. ``runs/NAME``): ``config.yaml`` (the resolved run),
``checkpoint.pt`` (atomic; ``--resume`` continues from it), ``policy.npz`` (the exported
actor, loadable by ``load_policy``), ``episodes.csv`` (one row per training episode),
``eval.csv`` (Fig. 7: mean discounted return over fresh missions at every multiple of
``eval_every_episodes`` and at the run's last episode), ``snapshots/policy_epN.npz`` (the
actor at each of those evaluations, for model selection) and ``tb/`` (TensorBoard:
episode-indexed scalars in ``tb/``, losses by update in ``tb/updates/``, speeds by env step
in ``tb/env_steps/``).

Resume after a kill: the episodes trained after the last checkpoint are lost with the
process, so ``--resume`` first rolls ``episodes.csv`` and ``eval.csv`` back to the
checkpoint's episode (atomically) and opens each TensorBoard writer with ``purge_step`` at
the checkpoint's episode / update / env-step count, so the re-trained episodes appear
once. The run stops at exactly ``--episodes`` episodes.

``--world toy`` trains on the memory toy of :mod:`policy.toy` (for smoke tests).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from uav_errors import UsageError

if TYPE_CHECKING:  # torch is imported when the command runs, not to build its parser
    from policy.trainer import TrainConfig, Trainer

TRAIN_EVAL_SEED_OFFSET = 10**6


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``train``."""
    p = sub.add_parser(
        "train",
        help="train Fast-RDPG / RDPG / DDPG",
        description="Train a navigation policy. Precedence: preset < --config < flags < --set.",
    )
    p.add_argument("--algo", choices=["fast-rdpg", "rdpg", "ddpg"], default=None)
    p.add_argument(
        "--world", default=None,
        help="mixed (default), I, II, III, IV, mix:I,II,III,IV,IV (weighted), or toy",
    )  # fmt: skip
    p.add_argument("--fdm", choices=["kinematic", "jsbsim"], default=None)
    p.add_argument("--preset", default=None, help="env preset: default or paper")
    p.add_argument("--episodes", type=int, default=None)
    p.add_argument("--seed", type=int, default=None, help="run seed in [0, 2**31)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch and numba threads (default 1)")
    p.add_argument("--out", required=True, help="run folder, e.g. runs/NAME")
    p.add_argument("--config", default=None, help="YAML config (see configs/; base: FILE inherits)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    p.add_argument(
        "--init-from",
        default=None,
        help="start from a checkpoint's networks, or from a policy file's actor (a shipped "
        "name or .npz; the critic starts fresh)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override any config field, e.g. learner.tau=0.005 or env.max_steps=300",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    p.set_defaults(func=run)


def resolve(args: argparse.Namespace) -> tuple[TrainConfig, dict[str, Any], int, dict[str, Any]]:
    """(train config, env kwargs, threads, raw resolved mapping) from file, flags, --set."""
    from policy.config_file import apply_set, build_train_config, load_config, parse_run

    config = args.config
    if config is None and args.resume and (Path(args.out) / "config.yaml").is_file():
        config = str(Path(args.out) / "config.yaml")  # a resumed run keeps its settings
    data: dict[str, Any] = load_config(config) if config else {}
    source = config or "command line"
    for flag, key in (
        ("algo", "algo"),
        ("episodes", "episodes"),
        ("seed", "seed"),
        ("num_envs", "num_envs"),
        ("threads", "threads"),
    ):
        v = getattr(args, flag)
        if v is not None:
            data[key] = v
    env = dict(data.get("env") or {})
    for flag in ("world", "fdm", "preset"):
        v = getattr(args, flag)
        if v is not None:
            env[flag] = v
    data["env"] = env
    for assignment in args.set:
        apply_set(data, assignment)
        source = f"{source} / --set"
    run_file = parse_run(data, source)
    cfg = build_train_config(run_file)
    env_kwargs = {"preset": "default", "world": "mixed", "fdm": "kinematic", **run_file.env}
    return cfg, env_kwargs, run_file.threads, data


def env_factories(env_kwargs: dict[str, Any], cfg: TrainConfig) -> tuple[Any, Any, int]:
    """(make_env, make_eval_env, obs_dim) for the configured world."""
    kw = dict(env_kwargs)
    if kw.get("world") == "toy":
        from policy.toy import OBS_DIM, CueCorridorVecEnv

        if cfg.algo.privileged_dim:
            raise UsageError("learner.privileged_dim needs a city world (the toy has none)")

        return (lambda n: CueCorridorVecEnv(n)), (lambda n: CueCorridorVecEnv(n)), OBS_DIM
    from fdm.config import make_config
    from fdm.gym_env import CityNavVecEnv
    from fdm.world_pool import make_missions
    from policy.evaluation import eval_seed

    preset_name = kw.pop("preset", "default")
    if cfg.algo.privileged_dim:
        from fdm.env import PRIVILEGED_DIM

        if cfg.algo.privileged_dim != PRIVILEGED_DIM:
            raise UsageError(
                f"learner.privileged_dim must be 0 or {PRIVILEGED_DIM} (the city env's "
                f"privileged entries), got {cfg.algo.privileged_dim}"
            )
        kw["privileged_obs"] = True
    env_cfg = make_config(preset_name, **kw)  # validates every env option up front
    seed = eval_seed(TRAIN_EVAL_SEED_OFFSET + cfg.seed)

    def make_env(n: int) -> CityNavVecEnv:
        return CityNavVecEnv(n, config=env_cfg)

    def make_eval_env(n: int) -> CityNavVecEnv:
        missions = make_missions(env_cfg.world, cfg.eval_missions, seed, env_cfg)
        return CityNavVecEnv(n, config=env_cfg, missions=missions)

    return make_env, make_eval_env, env_cfg.observation_size


class RunLogger:
    """CSV + TensorBoard + tqdm for one run (appends when resuming)."""

    def __init__(
        self,
        out: Path,
        total: int,
        initial: int,
        progress: bool,
        on_evaluation: Callable[[Trainer, dict[str, Any]], None] | None = None,
        resume_from: Trainer | None = None,
    ) -> None:
        """Open the log files in ``out``; ``on_evaluation`` runs after each Fig. 7 row.

        ``resume_from``: the trainer just restored from the checkpoint; the logs are
        rolled back to its counters first (see the module docstring).
        """
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.out = out
        self.rolled_back = 0
        purge: dict[str, int | None] = {"episodes": None, "updates": None, "env_steps": None}
        if resume_from is not None:
            last = resume_from.episodes
            self.rolled_back = sum(
                roll_back_csv(out / name, last) for name in ("episodes.csv", "eval.csv")
            )
            purge = {
                "episodes": last + 1,
                "updates": resume_from.learner.num_updates + 1,
                "env_steps": resume_from.env_steps + 1,
            }
        new_ep = not (out / "episodes.csv").exists()
        new_ev = not (out / "eval.csv").exists()
        self._ep_fh = open(out / "episodes.csv", "a", newline="")  # noqa: SIM115
        self._ev_fh = open(out / "eval.csv", "a", newline="")  # noqa: SIM115
        self.ep = csv.writer(self._ep_fh)
        self.ev = csv.writer(self._ev_fh)
        if new_ep:
            self.ep.writerow(
                ["episode", "env_steps", "updates", "outcome", "return", "length",
                 "success_rate_100", "wall_s"]
            )  # fmt: skip
        if new_ev:
            self.ev.writerow(
                ["episode", "env_steps", "updates", "mean_discounted_return", "mean_return",
                 "success", "crash", "stray", "wall_s"]
            )  # fmt: skip
        self.tb = SummaryWriter(str(out / "tb"), purge_step=purge["episodes"])
        self.tb_updates = SummaryWriter(str(out / "tb" / "updates"), purge_step=purge["updates"])
        self.tb_steps = SummaryWriter(str(out / "tb" / "env_steps"), purge_step=purge["env_steps"])
        self.bar = tqdm(total=total, initial=initial, unit="ep", disable=not progress)
        self._last_post = 0.0
        self._on_evaluation = on_evaluation

    def episode(self, tr: Trainer, outcome: str, ret: float, length: int) -> None:
        """One finished training episode (``wall_s``: the run's, over every resume)."""
        wall = tr.wall_s
        sr = tr.success_rate
        self.ep.writerow(
            [tr.episodes, tr.env_steps, tr.learner.num_updates, outcome, f"{ret:.4f}", length,
             f"{sr:.4f}", f"{wall:.2f}"]
        )  # fmt: skip
        self.tb.add_scalar("train/return", ret, tr.episodes)
        self.tb.add_scalar("train/success_rate_100", sr, tr.episodes)
        self.bar.update(1)

    def step(self, tr: Trainer, losses: dict[str, float] | None) -> None:
        """After every vec-env step: now and then refresh the bar and flush episodes.csv."""
        now = time.perf_counter()
        if now - self._last_post < 1.0:
            return
        self._last_post = now
        self._ep_fh.flush()  # episodes.csv readable while the run goes (~1 s behind)
        ret = sum(tr.recent_returns) / max(1, len(tr.recent_returns))
        self.bar.set_postfix(
            succ=f"{tr.success_rate:.2f}",
            ret=f"{ret:.1f}",
            steps_s=f"{tr.speed['env_steps_s']:.0f}",
            upd_s=f"{tr.speed['updates_s']:.1f}",
        )
        if losses:
            for k, v in losses.items():
                self.tb_updates.add_scalar(f"loss/{k}", v, tr.learner.num_updates)
        self.tb_steps.add_scalar("speed/env_steps_s", tr.speed["env_steps_s"], tr.env_steps)
        self.tb_steps.add_scalar("speed/updates_s", tr.speed["updates_s"], tr.env_steps)

    def evaluation(self, tr: Trainer, s: dict[str, Any]) -> None:
        """One Fig. 7 evaluation."""
        wall = tr.wall_s
        self.ev.writerow(
            [tr.episodes, tr.env_steps, tr.learner.num_updates,
             f"{s['mean_discounted_return']:.4f}", f"{s['mean_return']:.4f}",
             f"{s['success']['rate']:.4f}", f"{s['crash']['rate']:.4f}",
             f"{s['stray']['rate']:.4f}", f"{wall:.2f}"]
        )  # fmt: skip
        self._ev_fh.flush()
        self.tb.add_scalar("eval/mean_discounted_return", s["mean_discounted_return"], tr.episodes)
        self.tb.add_scalar("eval/success", s["success"]["rate"], tr.episodes)
        self.tb.add_scalar("eval/crash", s["crash"]["rate"], tr.episodes)
        self.bar.write(
            f"eval @ {tr.episodes} ep: success {s['success']['rate']:.3f} crash "
            f"{s['crash']['rate']:.3f} stray {s['stray']['rate']:.3f} "
            f"disc. return {s['mean_discounted_return']:.2f}"
        )
        if self._on_evaluation is not None:
            self._on_evaluation(tr, s)

    def flush(self) -> None:
        """Flush files (at checkpoints)."""
        self._ep_fh.flush()
        self._ev_fh.flush()
        for tb in (self.tb, self.tb_updates, self.tb_steps):
            tb.flush()

    def close(self) -> None:
        """Close everything."""
        self.bar.close()
        self._ep_fh.close()
        self._ev_fh.close()
        for tb in (self.tb, self.tb_updates, self.tb_steps):
            tb.close()


def roll_back_csv(path: Path, last_episode: int) -> int:
    """Keep the header and the rows of episodes ``<= last_episode`` (atomic); rows dropped.

    The first column is the episode count; a missing file or one without rows is left
    alone. A torn last line (a kill mid-write) is dropped with the rest.
    """
    from policy.checkpoint import atomic_write

    if not path.is_file():
        return 0
    lines = path.read_text().splitlines(keepends=True)
    if not lines:
        return 0
    keep = [lines[0]]
    for line in lines[1:]:
        head = line.split(",", 1)[0]
        if line.endswith("\n") and head.isdigit() and int(head) <= last_episode:
            keep.append(line)
    dropped = len(lines) - len(keep)
    if dropped:
        atomic_write(path, lambda fh: fh.write("".join(keep).encode()))
    return dropped


def init_networks(trainer: Trainer, source: str) -> None:
    """Start ``trainer``'s networks from a checkpoint or a policy file.

    A checkpoint gives all four networks; a policy file the actor and its target (the
    critic starts fresh). UsageError when the networks do not fit this run.
    """
    import numpy as np
    import torch

    from policy.checkpoint import load_checkpoint, read_policy_file, resolve_policy_path

    path = resolve_policy_path(source)
    learner = trainer.learner
    try:
        if path.suffix == ".pt":
            init = load_checkpoint(path)["learner"]
            for name in ("actor", "critic", "actor_target", "critic_target"):
                getattr(learner, name).load_state_dict(init[name])
            return
        net, weights, offset, scale, _ = read_policy_file(path)
        if not (np.all(offset == 0) and np.all(scale == 1)):
            raise UsageError(f"--init-from {path}: a policy with an observation scaling")
        actor = {k: torch.from_numpy(np.array(v, np.float32)) for k, v in weights.items()}
        learner.actor.load_state_dict(actor)
        learner.actor_target.load_state_dict(actor)
    except (RuntimeError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(
            f"--init-from {path}: its networks do not fit this run ({first})"
        ) from None


def _on_sigterm(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _sigterm_as_interrupt() -> Any:
    """SIGTERM (``timeout``, a scheduler) ends training as Ctrl-C does: logs closed, flushed.

    Returns the previous handler (None off the main thread, where none is installed).
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _on_sigterm)


def _limit_threads(threads: int) -> None:
    """Give torch and the env's numba kernels the same thread budget.

    Both use libgomp here, and idle OpenMP workers spin, so two trainings with 2 numba
    threads each on 2 cores slowed each other from ~25 to 0.4 updates/s.
    """
    import torch

    torch.set_num_threads(threads)
    import numba

    cores = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    numba.set_num_threads(min(threads, cores))


def _start_trainer(
    args: argparse.Namespace,
    cfg: TrainConfig,
    env_kwargs: dict[str, Any],
    make_env: Any,
    make_eval_env: Any,
    obs_dim: int,
) -> Trainer:
    """The run folder checked and made; the trainer, resumed or initialised as asked."""
    from policy.checkpoint import check_compatible, load_checkpoint
    from policy.trainer import Trainer

    out = Path(args.out)
    ckpt = out / "checkpoint.pt"
    if ckpt.exists() and not args.resume:
        raise UsageError(f"{ckpt} exists: pass --resume to continue it or choose another --out")
    if args.resume and not ckpt.exists():
        raise UsageError(f"--resume: no checkpoint at {ckpt}")
    out.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(cfg, make_env, obs_dim, make_eval_env)
    if args.resume:
        state = load_checkpoint(ckpt)
        check_compatible(
            {"train": state["config"], "env": state.get("env", {})},
            {"train": cfg.to_dict(), "env": env_kwargs},
            ckpt,
        )
        trainer.load_state_dict(state)
    elif args.init_from:
        init_networks(trainer, args.init_from)
    return trainer


class RunOutputs:
    """What a run saves: the Fig. 7 snapshots, the checkpoint and the policy file.

    Every policy file carries the observation contract the companion needs to fly the
    actor (derived from the env config exactly as load_policy derives it for older files).
    """

    def __init__(
        self, out: Path, cfg: TrainConfig, env_kwargs: dict[str, Any], threads: int
    ) -> None:
        from policy.checkpoint import stored_contract

        self.out = out
        self.env_kwargs = env_kwargs
        self.threads = threads
        self.meta = {"algo": cfg.algo.algo, "env": env_kwargs, "seed": cfg.seed}
        self.contract = stored_contract({"env": env_kwargs}, "the run's env config")

    def snapshot(self, tr: Trainer, summary: dict[str, Any]) -> None:
        """Keep the actor of every Fig. 7 evaluation.

        Model selection on these missions (seeds 2**31 + 10**6 + seed) never touches the
        Table II seeds (2**31 + seed).
        """
        from policy.checkpoint import export_policy

        export_policy(
            self.out / "snapshots" / f"policy_ep{tr.episodes}.npz",
            tr.learner.actor.state_dict(),
            tr.cfg.algo.net,
            {**self.meta, "episodes": tr.episodes, "env_steps": tr.env_steps, "fig7": summary},
            contract=self.contract,
        )

    def checkpoint(self, tr: Trainer, logger: RunLogger) -> None:
        """The logs flushed, then ``checkpoint.pt`` and ``policy.npz`` (atomic writes)."""
        from policy.checkpoint import export_policy, save_checkpoint

        logger.flush()
        observation = self.contract.to_dict() if self.contract is not None else None
        state = {**tr.state_dict(), "env": self.env_kwargs, "threads": self.threads}
        save_checkpoint(self.out / "checkpoint.pt", {**state, "observation": observation})
        export_policy(
            self.out / "policy.npz",
            tr.learner.actor.state_dict(),
            tr.cfg.algo.net,
            {**self.meta, "episodes": tr.episodes, "env_steps": tr.env_steps},
            contract=self.contract,
        )


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uav-companion train``."""
    import yaml

    cfg, env_kwargs, threads, raw = resolve(args)
    _limit_threads(threads)
    make_env, make_eval_env, obs_dim = env_factories(env_kwargs, cfg)
    algo = dataclasses.replace(cfg.algo, net=dataclasses.replace(cfg.algo.net, obs_dim=obs_dim))
    cfg = dataclasses.replace(cfg, algo=algo)
    trainer = _start_trainer(args, cfg, env_kwargs, make_env, make_eval_env, obs_dim)
    out = Path(args.out)
    # the run's settings as a config file: ``--config runs/NAME/config.yaml`` repeats it
    (out / "config.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    outputs = RunOutputs(out, cfg, env_kwargs, threads)
    logger = RunLogger(
        out, cfg.episodes, trainer.episodes, not args.no_progress, outputs.snapshot,
        resume_from=trainer if args.resume else None,
    )  # fmt: skip
    if args.resume and logger.rolled_back:
        print(f"resume: dropped {logger.rolled_back} log rows after episode {trainer.episodes} "
              "(trained after the last checkpoint)")  # fmt: skip
    previous = _sigterm_as_interrupt()
    try:
        trainer.run(logger=logger, checkpoint=lambda tr: outputs.checkpoint(tr, logger))
    finally:
        logger.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    print(
        f"trained {trainer.episodes} episodes, {trainer.env_steps} env steps, "
        f"{trainer.learner.num_updates} updates in {trainer.wall_s:.0f} s; "
        f"success (last {cfg.success_window}) {trainer.success_rate:.3f} -> {out}"
    )
    return 0
