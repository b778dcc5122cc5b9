"""scripts/paper_figures.py on tiny synthetic logs (Fig. 7 curves, sweeps, Table II/III)."""

from __future__ import annotations

import importlib.util
import json
import struct
from pathlib import Path
from typing import Any

import pytest

from uav_errors import UsageError

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location(
    "paper_figures", ROOT / "scripts" / "paper_figures.py"
)
assert _spec is not None and _spec.loader is not None
pf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pf)

HEADER = "episode,env_steps,updates,mean_discounted_return,mean_return,success,crash,stray,wall_s\n"


def _log(path: Path, rows: list[tuple[int, float, float]]) -> Path:
    """An eval.csv with (episode, discounted return, success) rows, written in that order."""
    path.mkdir(parents=True, exist_ok=True)
    body = "".join(
        f"{ep},{ep * 100},{ep * 6},{ret},{ret * 2},{ok},{(1 - ok) / 2},{(1 - ok) / 2},{ep / 10}\n"
        for ep, ret, ok in rows
    )
    (path / "eval.csv").write_text(HEADER + body)
    return path


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _summary(success: int, crash: int, n: int, distance_m: float) -> dict[str, Any]:
    from policy.evaluation import wilson_interval

    out: dict[str, Any] = {"episodes": n, "mean_success_distance_m": distance_m}
    for key, count in (("success", success), ("crash", crash), ("stray", n - success - crash)):
        out[key] = {"rate": count / n, "count": count, "ci95": list(wilson_interval(count, n))}
    return out


def test_eval_log_is_read_sorted_by_episode(tmp_path: Path) -> None:
    run = _log(tmp_path / "run", [(200, -5.0, 0.4), (100, -9.0, 0.1), (300, -2.0, 0.7)])
    log = pf.read_eval_log(run)  # a run folder resolves to its eval.csv
    assert log["episode"].tolist() == [100, 200, 300]
    assert log["mean_discounted_return"].tolist() == [-9.0, -5.0, -2.0]
    assert log["success"].tolist() == [0.1, 0.4, 0.7]
    assert log["wall_s"].tolist() == [10.0, 20.0, 30.0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "cannot read training log"),
        ("episode,success\n1,0.5\n", "missing column(s) ['mean_discounted_return'"),
        (HEADER, "no evaluation row yet"),
        (HEADER + "1,2,3,x,5,0.5,0.2,0.3,9\n", "is not a number"),
    ],
)  # fmt: skip
def test_bad_eval_logs_are_one_line_errors(tmp_path: Path, text: str | None, message: str) -> None:
    path = tmp_path / "eval.csv"
    if text is not None:
        path.write_text(text)
    with pytest.raises(UsageError) as err:
        pf.read_eval_log(path)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_convergence_cli_draws_one_png_from_several_runs(tmp_path: Path) -> None:
    a = _log(tmp_path / "a", [(100, -9.0, 0.1), (200, -5.0, 0.4)])
    b = _log(tmp_path / "b", [(100, -7.0, 0.2)])
    out = tmp_path / "figs" / "fig7.png"  # the folder is made
    rc = pf.main(["convergence", "--run", f"Fast-RDPG={a}", "--run", f"DDPG={b}/eval.csv",
                  "--out", str(out)])  # fmt: skip
    assert rc == 0
    assert _png_size(out) == (1760, 495)  # 16 x 4.5 in at 110 dpi: the three-panel figure
    assert not list(out.parent.glob(".*.tmp"))  # written atomically, nothing left behind


def test_convergence_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert pf.main(["convergence", "--run", "no-label", "--out", str(tmp_path / "x.png")]) == 2
    assert "expected LABEL=PATH" in capsys.readouterr().err
    missing = tmp_path / "nothing.csv"
    assert pf.main(["convergence", "--run", f"A={missing}", "--out", str(tmp_path / "x.png")]) == 2
    assert "cannot read training log" in capsys.readouterr().err
    empty = tmp_path / "empty-run"  # a run folder with no evaluation and no episode yet
    empty.mkdir()
    (empty / "eval.csv").write_text("")
    assert pf.main(["convergence", "--run", f"A={empty}", "--out", str(tmp_path / "x.png")]) == 2
    assert "nothing to draw" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_a_run_without_an_evaluation_still_has_its_training_curve(tmp_path: Path) -> None:
    run = tmp_path / "slow"
    run.mkdir()
    (run / "eval.csv").write_text("")  # stopped before its first Fig. 7 evaluation
    (run / "episodes.csv").write_text(
        "episode,env_steps,updates,outcome,return,length,success_rate_100,wall_s\n"
        "2,20,1,crash,-5.0,10,0.5,2.0\n1,10,0,success,9.0,10,1.0,1.0\n"
    )
    label, log, train = pf.load_run("RDPG", run)
    assert label == "RDPG" and log is None and train is not None
    assert train["episode"].tolist() == [1, 2] and train["success_rate_100"].tolist() == [1, 0.5]
    other = _log(tmp_path / "fast", [(100, -9.0, 0.1)])  # eval rows, no episodes.csv
    _, log2, train2 = pf.load_run("Fast-RDPG", other)
    assert log2 is not None and train2 is None
    out = tmp_path / "fig7.png"
    assert pf.main(["convergence", "--run", f"RDPG={run}", "--run", f"F={other}",
                    "--out", str(out)]) == 0  # fmt: skip
    assert _png_size(out) == (1760, 495)


def test_sweep_points_sort_numerically_and_plot(tmp_path: Path) -> None:
    results = {"90": _summary(9, 1, 10, 700.0), "50": _summary(5, 3, 10, 900.0),
               "100": _summary(10, 0, 10, 650.0)}  # fmt: skip
    xs, pts = pf.sweep_points(results, "s.json")
    assert xs.tolist() == [50.0, 90.0, 100.0]
    assert pts["success"].tolist() == [0.5, 0.9, 1.0]
    assert pts["stray"].tolist() == pytest.approx([0.2, 0.0, 0.0])
    assert pts["distance_m"].tolist() == [900.0, 700.0, 650.0]
    assert all(pts["success_lo"] <= pts["success"])
    assert all(pts["success"] <= pts["success_hi"] + 1e-12)
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps(results))
    out = tmp_path / "fig8.png"
    assert pf.main(["sweep", "--agent", f"RDPG={path}", "--out", str(out)]) == 0
    assert _png_size(out) == (1870, 429)
    with pytest.raises(UsageError, match="point 50 is not an eval summary"):
        pf.sweep_points({"50": {"success": 0.5}}, "s.json")


def test_table2_puts_the_papers_numbers_beside_ours(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    table = {
        w: _summary(s, 1, 300, 600.0) for w, s in zip(pf.WORLDS, (290, 280, 270, 150), strict=True)
    }
    table["average"] = _summary(990, 4, 1200, 600.0)
    path = tmp_path / "table2.json"
    path.write_text(json.dumps({"meta": {}, "table": table}))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"table": {w: _summary(3, 0, 3, 1.0) for w in pf.WORLDS}}))
    assert pf.main(["table2", "--agent", f"Fast-RDPG s0={path}", "--agent", f"mine={other}"]) == 0
    md = capsys.readouterr().out
    iv = next(line for line in md.splitlines() if line.startswith("| IV |"))
    ours = 100 * 150 / 300
    assert f"| IV | {ours:.2f} [" in iv and "| 99.33 |" in iv  # ours, then the paper's
    assert "| average |" not in md  # only the rows both tables have
    assert "mine (paper) |" in md and md.count(" - |") == 12  # no paper number for "mine"


def test_table3_rows_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"table": {"average": _summary(36, 6, 1200, 1234.4)}}))
    assert pf.main(["table3", "--agent", f"1.5; 0.0={path}"]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert row.startswith("| 1.5; 0.0 | 3.00 [") and "| 1234 |" in row
    assert "11.67 / 86.67 / 1.67 / 1410.20 m" in row
    bad = tmp_path / "bad.json"
    bad.write_text("[1, 2]")
    assert pf.main(["table3", "--agent", f"x={bad}"]) == 2
    assert "must hold a JSON object" in capsys.readouterr().err


def test_sweep_reads_an_eval_folder_and_names_world_and_missions(tmp_path: Path) -> None:
    for name, agent_n in (("fast", 10), ("ddpg", 10)):
        folder = tmp_path / name
        folder.mkdir()
        res = {x: {**_summary(k, 1, agent_n, 800.0), "world": "IV"}
               for x, k in (("1", 8), ("2", 6), ("4", 3))}  # fmt: skip
        (folder / "scale_sweep.json").write_text(json.dumps(res))
    results = [pf.read_json(pf.sweep_file(tmp_path / n, "scale")) for n in ("fast", "ddpg")]
    assert pf.sweep_title(results) == "ENV IV, 10 missions per point"
    results[1]["4"]["episodes"] = 20  # a different count is named too, not hidden
    assert pf.sweep_title(results) == "ENV IV, 10 / 20 missions per point"
    assert pf.sweep_file(tmp_path / "x.json", "scale") == tmp_path / "x.json"  # a file: as is
    out = tmp_path / "fig9.png"
    agents = [
        "--agent",
        f"Fast-RDPG s1={tmp_path / 'fast'}",
        "--agent",
        f"DDPG s1={tmp_path / 'ddpg'}",
    ]
    rc = pf.main(["sweep", *agents, "--kind", "scale", "--out", str(out)])
    assert rc == 0 and _png_size(out) == (1870, 429)
    # an eval folder without that sweep is a one-line error, exit 2
    assert pf.main(["sweep", "--agent", f"A={tmp_path / 'fast'}", "--out", str(out)]) == 2


def _tiny_actor(path: Path, turn: float) -> Path:
    """An exported 4-wide actor with zero weights whose output is tanh(``turn``)."""
    import torch

    from policy.checkpoint import export_policy
    from policy.networks import Actor
    from policy.numpy_actor import NetConfig

    cfg = NetConfig(fc1=4, fc2=4, rnn=4)
    sd = {k: torch.zeros_like(v) for k, v in Actor(cfg).state_dict().items()}
    out_bias = [k for k in sd if k.endswith("bias") and sd[k].numel() == 1]
    sd[out_bias[-1]] = torch.full_like(sd[out_bias[-1]], turn)
    export_policy(path, sd, cfg)
    return path


@pytest.mark.slow  # flies 8 short missions and draws 4 city panels: ~10 s of CPU
def test_fig10_flies_every_policy_on_the_same_missions(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    straight, circle = _tiny_actor(tmp_path / "s.npz", 0.0), _tiny_actor(tmp_path / "c.npz", 5.0)
    flown: list[Any] = []
    fly = pf.fly_same_missions

    def spy(*a: Any) -> Any:
        flown.append(fly(*a))
        return flown[-1]

    monkeypatch.setattr(pf, "fly_same_missions", spy)
    out = tmp_path / "fig10.png"
    args = ["fig10", "--agent", f"straight={straight}", "--agent", f"circle={circle}",
            "--preset", "default", "--missions", "2", "--set", "max_steps=30",
            "--out", str(out)]  # fmt: skip
    assert pf.main(args) == 0
    assert _png_size(out) == (1760, 1210)  # 2 x 2 panels of 5.5 in + 2.5 in legends, 110 dpi
    (rows,) = flown
    assert [[(lb, w) for lb, w, _ in row] for row in rows] == [
        [("straight", "I"), ("straight", "IV")], [("circle", "I"), ("circle", "IV")]
    ]  # fmt: skip
    for (_, _, a), (_, _, b) in zip(rows[0], rows[1], strict=True):
        assert [f["mission_id"] for f in a] == [f["mission_id"] for f in b] == [0, 1]
        for fa, fb in zip(a, b, strict=True):  # the same departure and goal ...
            assert fa["path"][0] == fb["path"][0] and list(fa["goal"]) == list(fb["goal"])
            assert fa["path"][1:] != fb["path"][1:]  # ... flown differently
    for bad, message in ((["--worlds", "I,V"], "--worlds"), (["--missions", "0"], "--missions")):
        assert pf.main([*args, *bad]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert len(flown) == 1  # bad input flies nothing
