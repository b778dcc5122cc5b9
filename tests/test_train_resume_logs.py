"""Training logs on resume (issue 15, item 7): a run killed past its last checkpoint resumes
without duplicate episodes in its CSV or TensorBoard logs, and trains exactly --episodes."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from app.cli import main
from policy import cli_train
from policy.cli_train import roll_back_csv

torch.set_num_threads(1)

SMALL = ["--set", "net.fc1=16", "--set", "net.fc2=16", "--set", "net.rnn=16"]


def _episodes(path: Path) -> list[int]:
    with path.open() as fh:
        return [int(row["episode"]) for row in csv.DictReader(fh)]


def _tb_steps(logdir: Path, tag: str | None = None) -> list[int]:
    """Steps of ``tag`` (default: the first scalar tag) as TensorBoard shows them."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    acc.Reload()
    tag = tag or sorted(acc.Tags()["scalars"])[0]
    return [e.step for e in acc.Scalars(tag)]


def test_resume_after_a_kill_past_the_checkpoint_logs_each_episode_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "run"
    args = ["train", "--world", "toy", "--episodes", "42", "--num-envs", "4", "--out", str(out),
            "--no-progress", *SMALL, "--set", "learner.learning_starts=50",
            "--set", "eval_every_episodes=10", "--set", "checkpoint_every_episodes=20"]  # fmt: skip
    real_episode = cli_train.RunLogger.episode

    def killed_at_37(self, tr, outcome, ret, length):  # type: ignore[no-untyped-def]
        real_episode(self, tr, outcome, ret, length)
        if tr.episodes == 37:
            raise KeyboardInterrupt  # the kill: after the checkpoint at 20+, before the next

    monkeypatch.setattr(cli_train.RunLogger, "episode", killed_at_37)
    assert main(args) == 130
    monkeypatch.setattr(cli_train.RunLogger, "episode", real_episode)
    logged = _episodes(out / "episodes.csv")
    assert logged[-1] == 37  # rows past the checkpoint were written before the kill
    from policy.checkpoint import load_checkpoint

    ckpt_episode = load_checkpoint(out / "checkpoint.pt")["counters"]["episodes"]
    assert 20 <= ckpt_episode < 37
    assert any(e > ckpt_episode for e in _episodes(out / "eval.csv"))

    assert main(["train", "--out", str(out), "--resume", "--episodes", "62", "--no-progress"]) == 0
    episodes = _episodes(out / "episodes.csv")
    assert episodes == list(range(1, 63))  # each once, in order, exactly 62
    evals = _episodes(out / "eval.csv")
    assert evals == sorted(set(evals)) and evals[-1] <= 62
    assert load_checkpoint(out / "checkpoint.pt")["counters"]["episodes"] == 62
    with (out / "episodes.csv").open() as fh:  # the run's wall clock goes on after a resume
        wall = [float(row["wall_s"]) for row in csv.DictReader(fh)]
    assert wall == sorted(wall)
    # TensorBoard: the re-trained episodes replace the lost ones (purge_step)
    assert _tb_steps(out / "tb", "train/return") == list(range(1, 63))
    for axis in ("updates", "env_steps"):
        steps = _tb_steps(out / "tb" / axis)
        assert steps and steps == sorted(set(steps)), axis


def test_a_run_stops_at_exactly_the_requested_episode_count(tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = ["train", "--world", "toy", "--episodes", "9", "--num-envs", "4", "--out", str(out),
            "--no-progress", *SMALL, "--set", "learner.learning_starts=10000"]  # fmt: skip
    assert main(args) == 0
    assert _episodes(out / "episodes.csv") == list(range(1, 10))


def test_roll_back_csv_keeps_the_header_and_drops_rows_after_the_episode(tmp_path: Path) -> None:
    path = tmp_path / "e.csv"
    path.write_text("episode,x\n1,a\n2,b\n3,c\n4,d\n5,tor")  # a torn last line
    assert roll_back_csv(path, 3) == 2
    assert path.read_text() == "episode,x\n1,a\n2,b\n3,c\n"
    assert roll_back_csv(path, 3) == 0
    assert roll_back_csv(tmp_path / "missing.csv", 3) == 0


def test_episodes_csv_is_on_disk_before_the_first_checkpoint(tmp_path: Path) -> None:
    """A run watched in its first minutes shows its episodes (not only after a checkpoint)."""
    from types import SimpleNamespace

    logger = cli_train.RunLogger(tmp_path, total=10, initial=0, progress=False)
    tr = SimpleNamespace(episodes=1, env_steps=12, learner=SimpleNamespace(num_updates=3),
                         success_rate=0.0, recent_returns=[1.5], wall_s=0.5,
                         speed={"env_steps_s": 100.0, "updates_s": 1.0})  # fmt: skip
    try:
        logger.episode(tr, "crash", 1.5, 12)  # type: ignore[arg-type]
        logger.step(tr, None)  # type: ignore[arg-type]
        assert _episodes(tmp_path / "episodes.csv") == [1]
    finally:
        logger.close()
