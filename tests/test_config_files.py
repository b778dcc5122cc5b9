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
