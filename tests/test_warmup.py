"""``python -m app.warmup`` (run by scripts/setup.sh) compiles every job, reports failures."""

from __future__ import annotations

import app.warmup as warmup


def test_a_job_runs_and_is_reported(capsys, monkeypatch) -> None:
    # every job runs in scripts/setup.sh (CI's first step); here the cheapest real one
    monkeypatch.setattr(warmup, "JOBS", {"city generator": warmup.JOBS["city generator"]})
    assert warmup.main(["--jobs", "1"]) == 0
    out = capsys.readouterr().out
    assert "  city generator: " in out and "FAILED" not in out and "kernels compiled" in out


def test_a_failing_job_is_named_and_exits_1(capsys, monkeypatch) -> None:
    def broken() -> None:
        raise ValueError("no such kernel")

    monkeypatch.setattr(warmup, "JOBS", {"fine": lambda: None, "broken": broken})
    assert warmup.main(["--jobs", "1"]) == 1
    out = capsys.readouterr().out
    assert "broken: FAILED (ValueError: no such kernel)" in out and "  fine: " in out
