"""Every shipped training config resolves to exactly what it did when it was recorded.

``tests/data/config_digests.json`` holds, per config file, what ``uav-companion train
--config FILE`` resolves it to (the full :class:`policy.trainer.TrainConfig`, the env
options and the thread count). It was recorded from the 18 self-contained files of
``configs/`` before they were rewritten to inherit through ``base:``, so this test is the
proof that the rewrite changed no run. A new config gets its entry by the same recipe
(:func:`_resolved`); an entry changes only with a deliberate change of that run.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from app.cli import build_parser
from policy.cli_train import resolve

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = json.loads((ROOT / "tests" / "data" / "config_digests.json").read_text())
SHIPPED = "configs/shipped-fast-rdpg-city.yaml"  # the shipped policy's config


def _resolved(path: Path) -> dict[str, Any]:
    """What ``train --config path`` resolves, as plain JSON (tuples as lists)."""
    args = build_parser("train").parse_args(["train", "--config", str(path), "--out", "unused"])
    cfg, env_kwargs, threads, _raw = resolve(args)
    record = {"train": cfg.to_dict(), "env": env_kwargs, "threads": threads}
    return dict(json.loads(json.dumps(record)))


def test_every_run_config_is_recorded() -> None:
    on_disk = {
        p.relative_to(ROOT).as_posix()
        for p in (ROOT / "configs").rglob("*.yaml")
        if "base" not in p.relative_to(ROOT / "configs").parts[:-1]
    }
    assert on_disk == set(DIGESTS)


@pytest.mark.parametrize("name", sorted(DIGESTS))
def test_config_resolves_as_recorded(name: str) -> None:
    assert _resolved(ROOT / name) == DIGESTS[name]


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_base_merges_mappings_key_by_key_and_replaces_scalars_and_lists(tmp_path: Path) -> None:
    from policy.config_file import load_config

    _write(
        tmp_path / "base" / "root.yaml",
        "episodes: 100\nseed: 3\nnet: {fc1: 64, fc2: 64}\n"
        "env: {world: mixed, r_crash: -50.0, beams: [1, 2, 3]}\n",
    )
    _write(tmp_path / "mid.yaml", "base: base/root.yaml\nepisodes: 200\nenv: {r_leave: -9.0}\n")
    leaf = _write(
        tmp_path / "experiments" / "leaf.yaml",
        "base: ../mid.yaml\nnet: {fc2: 32}\nenv: {world: IV, beams: [7]}\n",
    )
    assert load_config(leaf) == {
        "episodes": 200,  # the nearer file wins
        "seed": 3,
        "net": {"fc1": 64, "fc2": 32},
        "env": {"world": "IV", "r_crash": -50.0, "beams": [7], "r_leave": -9.0},
    }


def test_a_based_config_trains_what_its_flat_copy_trains(tmp_path: Path) -> None:
    """The CLI path: a variant of a shipped config == the shipped file with the change made."""
    shipped = ROOT / SHIPPED
    variant = _write(
        tmp_path / "variant.yaml",
        f"base: {shipped}\nepisodes: 7\nlearner: {{tau: 0.01}}\nenv: {{r_leave: -5.0}}\n",
    )
    got = _resolved(variant)
    want = json.loads(json.dumps(DIGESTS[SHIPPED]))
    want["train"]["episodes"] = 7
    want["train"]["algo"]["tau"] = 0.01
    want["env"]["r_leave"] = -5.0
    assert got == want


@pytest.mark.parametrize(
    ("files", "message"),
    [
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "base: a.yaml\n"}, "cycle: {d}/a.yaml -> "
         "{d}/b.yaml -> {d}/a.yaml"),
        ({"a.yaml": "base: a.yaml\n"}, "cycle: {d}/a.yaml -> {d}/a.yaml"),
        ({"a.yaml": "base: missing.yaml\n"}, "base missing.yaml ({d}/missing.yaml) is not a file"),
        ({"a.yaml": "base: {episodes: 3}\n"}, "base must be the path of another config file"),
        ({"a.yaml": "base: ''\n"}, "base must be the path of another config file"),
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "- 1\n"}, "b.yaml must be a mapping"),
    ],
)  # fmt: skip
def test_bad_bases_are_one_line_errors(tmp_path: Path, files: dict[str, str], message: str) -> None:
    from policy.config_file import load_config
    from uav_errors import UsageError

    for name, text in files.items():
        _write(tmp_path / name, text)
    with pytest.raises(UsageError) as err:
        load_config(tmp_path / "a.yaml")
    assert message.format(d=tmp_path) in str(err.value)
    assert "\n" not in str(err.value)


def test_train_writes_the_resolved_config_without_base(tmp_path: Path) -> None:
    """``config.yaml`` of a run stands alone: ``--resume`` and ``--config run/config.yaml``."""
    import yaml

    from policy.config_file import load_config

    leaf = _write(tmp_path / "leaf.yaml", "base: root.yaml\nepisodes: 5\n")
    _write(tmp_path / "root.yaml", "episodes: 9\nenv: {world: toy}\n")
    args = build_parser("train").parse_args(["train", "--config", str(leaf), "--out", "x"])
    _cfg, _env, _threads, raw = resolve(args)
    assert "base" not in raw and raw["episodes"] == 5 and raw["env"] == {"world": "toy"}
    again = _write(tmp_path / "run" / "config.yaml", yaml.safe_dump(raw))
    assert load_config(again) == raw
