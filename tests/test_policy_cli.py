"""The train / eval command lines (toy world for train; a few real missions for eval)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from policy import load_policy
from policy.checkpoint import export_policy
from policy.networks import Actor
from policy.numpy_actor import NetConfig

torch.set_num_threads(1)

SMALL = ["--set", "net.fc1=16", "--set", "net.fc2=16", "--set", "net.rnn=16"]


def test_train_toy_then_resume_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    args = ["train", "--world", "toy", "--episodes", "40", "--num-envs", "4", "--out", str(out)]
    args += SMALL + ["--set", "learner.learning_starts=50", "--set", "eval_every_episodes=20"]
    assert main(args + ["--no-progress"]) == 0
    for name in ("checkpoint.pt", "policy.npz", "episodes.csv", "eval.csv", "config.yaml"):
        assert (out / name).is_file(), name
    rows = (out / "episodes.csv").read_text().splitlines()
    assert len(rows) >= 41
    assert len((out / "eval.csv").read_text().splitlines()) >= 3
    # an existing run is not overwritten by accident
    assert main(args + ["--no-progress"]) == 2
    assert "--resume" in capsys.readouterr().err
    # resume keeps the run's settings and continues the counters
    assert main(["train", "--out", str(out), "--resume", "--episodes", "60", "--no-progress"]) == 0
    rows2 = (out / "episodes.csv").read_text().splitlines()
    assert int(rows2[-1].split(",")[0]) >= 60
    assert int(rows2[-1].split(",")[0]) > int(rows[-1].split(",")[0])
    # a changed learner setting does not silently resume
    assert main(["train", "--out", str(out), "--resume", "--set", "learner.tau=0.5"]) == 2
    assert "does not match" in capsys.readouterr().err
    runner = load_policy(out / "policy.npz")
    runner.reset()
    assert -1.0 <= runner.act([0.5, 0.0]) <= 1.0


def test_train_init_from_a_policy_file_with_the_actor_frozen(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    base = ["train", "--world", "toy", "--num-envs", "4", "--no-progress", *SMALL]
    base += ["--set", "learner.learning_starts=50"]
    src = tmp_path / "src"
    assert main([*base, "--episodes", "10", "--out", str(src)]) == 0
    # a fine-tune from the exported actor, the critic learning alone: the actor stays put
    tuned = tmp_path / "tuned"
    frozen = ["--set", "learner.actor_frozen_updates=1000000", "--episodes", "20"]
    assert main([*base, *frozen, "--init-from", str(src / "policy.npz"), "--out", str(tuned)]) == 0
    with np.load(src / "policy.npz") as a, np.load(tuned / "policy.npz") as b:
        names = [k for k in a.files if k.startswith("w/")]
        assert names and all(np.array_equal(a[k], b[k]) for k in names)
    # an actor of another size does not fit: one line, exit 2
    other = [*base, "--set", "net.rnn=8", "--episodes", "2", "--out", str(tmp_path / "x")]
    capsys.readouterr()
    assert main([*other, "--init-from", str(src / "policy.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "do not fit" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "learner.tau=2"], "learner.tau"),
        (["--set", "learner.privileged_dim=1"], "privileged_dim"),
        (["--set", "learner.bogus=1"], "learner.bogus"),
        (["--seed", "-1"], "seed"),
        (["--config", "/nonexistent.yaml"], "cannot read config"),
    ],
)
def test_train_rejects_bad_values_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture, extra: list[str], message: str
) -> None:
    code = main(["train", "--world", "toy", "--out", str(tmp_path / "r"), *extra])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_eval_writes_table_ii_and_figures(tmp_path: Path) -> None:
    cfg = NetConfig(fc1=16, fc2=16, rnn=16)
    export_policy(tmp_path / "p.npz", Actor(cfg).state_dict(), cfg)
    out = tmp_path / "ev"
    code = main(
        ["eval", "--policy", str(tmp_path / "p.npz"), "--world", "I,IV", "--episodes", "4",
         "--num-envs", "4", "--out", str(out), "--trajectories", "2"]
    )  # fmt: skip
    assert code == 0
    table = json.loads((out / "table2.json").read_text())["table"]
    assert set(table) == {"I", "IV", "average"}
    for s in table.values():
        total = s["success"]["count"] + s["crash"]["count"] + s["stray"]["count"]
        assert total == s["episodes"]
        lo, hi = s["success"]["ci95"]
        assert 0.0 <= lo <= s["success"]["rate"] <= hi <= 1.0
    assert table["average"]["episodes"] == 8
    for s in table.values():  # every stray is one of the three kinds
        assert sum(s["strays"].values()) == s["stray"]["count"]
    assert "| average |" in (out / "table2.md").read_text()
    md = (out / "table2.md").read_text()
    assert "| world | strays | left the map | stalled | orbiting | other |" in md
    assert (out / "trajectories.png").stat().st_size > 1000
    # one row per mission, agreeing with the table (an A/B test joins two of these)
    with (out / "missions.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["world"], int(r["mission_id"])) for r in rows] == [
        (w, k) for w in ("I", "IV") for k in range(4)
    ]
    for w in ("I", "IV"):
        mine = [r for r in rows if r["world"] == w]
        assert {r["world_kind"] for r in mine} == {w}  # the city: kind + world_seed
        for kind in ("success", "crash", "stray"):
            assert sum(r["outcome"] == kind for r in mine) == table[w][kind]["count"]
        kinds = [r["stray_kind"] for r in mine if r["outcome"] == "stray"]
        assert all(kinds) and {k: kinds.count(k) for k in table[w]["strays"]} == table[w]["strays"]
        assert sum(int(r["steps"]) for r in mine) == table[w]["steps"]
        assert sum(int(r["limiter_steps"]) for r in mine) == table[w]["limiter_active_steps"]
    # the failed flights (an untrained actor has some) get their own zoomed panels
    failed = table["average"]["crash"]["count"] + table["average"]["stray"]["count"]
    assert (out / "failures.png").is_file() == (failed > 0)


def test_eval_memory_sweep(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mem"
    code = main(
        ["eval", "--policy", "fast-rdpg-city", "--world", "IV", "--episodes", "4",
         "--num-envs", "4", "--out", str(out), "--trajectories", "0", "--memory", "1,64"]
    )  # fmt: skip
    assert code == 0
    res = json.loads((out / "memory_sweep.json").read_text())
    assert set(res) == {"1", "64", "carried"}
    for s in res.values():
        assert s["episodes"] == 4
        assert s["success"]["count"] + s["crash"]["count"] + s["stray"]["count"] == 4
    assert (out / "memory_sweep.png").stat().st_size > 1000
    assert main(["eval", "--policy", "fast-rdpg-city", "--out", str(out), "--memory", "0"]) == 2
    assert "--memory" in capsys.readouterr().err


def test_eval_paired_flies_one_lane_per_mission_and_says_so(tmp_path: Path) -> None:
    tables = []
    for lanes in ("1", "3"):  # --num-envs does not matter when paired
        out = tmp_path / lanes
        code = main(
            ["eval", "--policy", "fast-rdpg-city-explore", "--guidance", "explore", "--world",
             "IV", "--episodes", "3", "--num-envs", lanes, "--paired", "--trajectories", "0",
             "--out", str(out)]
        )  # fmt: skip
        assert code == 0
        doc = json.loads((out / "table2.json").read_text())
        assert doc["meta"]["paired"] is True
        tables.append(doc["table"])
    assert tables[0] == tables[1]


def test_eval_same_seed_same_table(tmp_path: Path) -> None:
    cfg = NetConfig(fc1=16, fc2=16, rnn=16)
    torch.manual_seed(3)
    export_policy(tmp_path / "p.npz", Actor(cfg).state_dict(), cfg)
    tables = []
    for k in range(2):
        out = tmp_path / f"ev{k}"
        args = ["eval", "--policy", str(tmp_path / "p.npz"), "--world", "II", "--episodes", "3"]
        assert main(args + ["--num-envs", "2", "--out", str(out), "--trajectories", "0"]) == 0
        tables.append(json.loads((out / "table2.json").read_text())["table"])
    assert tables[0] == tables[1]


def test_strays_of_a_circling_policy_are_orbits(tmp_path: Path) -> None:
    # an actor that always turns fully one way circles where it starts: with the step
    # budget cut to 120 its strays are orbits (or it crashes/leaves the map first)
    cfg = NetConfig(fc1=4, fc2=4, rnn=4)
    sd = Actor(cfg).state_dict()
    sd = {k: torch.zeros_like(v) for k, v in sd.items()}
    out_bias = [k for k in sd if k.endswith("bias") and sd[k].numel() == 1]
    sd[out_bias[-1]] = torch.full_like(sd[out_bias[-1]], 5.0)  # tanh(5) ~ 1: full turn
    export_policy(tmp_path / "circle.npz", sd, cfg)
    out = tmp_path / "ev"
    code = main(
        ["eval", "--policy", str(tmp_path / "circle.npz"), "--world", "I", "--episodes", "6",
         "--num-envs", "6", "--out", str(out), "--trajectories", "0", "--set", "max_steps=120"]
    )  # fmt: skip
    assert code == 0
    s = json.loads((out / "table2.json").read_text())["table"]["I"]
    assert s["strays"]["orbiting"] >= 1
    assert sum(s["strays"].values()) == s["stray"]["count"]


def test_a_straight_flyer_with_collision_prevention_stalls_at_walls(tmp_path: Path) -> None:
    # an actor that never turns flies straight until a wall: off, it crashes there; with the
    # limiter on (and no guidance to bend it along the wall) it hovers in front of the wall,
    # a "stalled" stray, and never crashes
    cfg = NetConfig(fc1=4, fc2=4, rnn=4)
    sd = {k: torch.zeros_like(v) for k, v in Actor(cfg).state_dict().items()}
    export_policy(tmp_path / "straight.npz", sd, cfg)
    tables = {}
    for mode in ("false", "true"):
        out = tmp_path / mode
        code = main(
            ["eval", "--policy", str(tmp_path / "straight.npz"), "--world", "IV", "--episodes",
             "6", "--num-envs", "6", "--out", str(out), "--trajectories", "0", "--failures",
             "0", "--set", "max_steps=200", "--set", f"collision.enabled={mode}", "--set",
             "collision.guide_angle_deg=0"]
        )  # fmt: skip
        assert code == 0
        tables[mode] = json.loads((out / "table2.json").read_text())["table"]["IV"]
    off, on = tables["false"], tables["true"]
    assert off["crash"]["count"] >= 1 and off["limiter_active_share"] == 0.0
    assert on["crash"]["count"] == 0 and on["strays"]["stalled"] >= 1
    assert 0.0 < on["limiter_active_share"] < 1.0
    assert on["min_clearance_m"]["q00"] > 1.5  # never within the crash distance
    assert "| IV | on |" in (tmp_path / "true" / "table2.md").read_text()


def test_eval_guidance_names_mean_what_a_mission_means() -> None:
    from fdm.config import make_config
    from policy.cli_eval import GUIDANCE_GOALS

    assert GUIDANCE_GOALS == {
        "direct": "destination",
        "map": "explore_prior",
        "explore": "explore",
        "oracle": "carrot",
    }
    for goal in GUIDANCE_GOALS.values():
        assert make_config("default", obs_goal=goal).obs_goal == goal


def test_sigterm_ends_training_like_ctrl_c() -> None:
    import os
    import signal
    import time

    from policy.cli_train import _sigterm_as_interrupt

    previous = _sigterm_as_interrupt()
    try:
        with pytest.raises(KeyboardInterrupt):  # run()'s finally then closes the logs
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)  # the handler runs here
    finally:
        signal.signal(signal.SIGTERM, previous)
