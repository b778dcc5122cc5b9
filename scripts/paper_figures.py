"""The paper's comparison figures and tables from training runs and ``uav-companion eval``.

    python scripts/paper_figures.py convergence --run Fast-RDPG=runs/a --run DDPG=runs/b \
        --out docs/figures/fig7.png            # Fig. 7 from each run's eval.csv
    python scripts/paper_figures.py sweep --agent Fast-RDPG=runs/eval-a \
        --agent DDPG=runs/eval-b --kind altitude --out docs/figures/fig8.png   # Fig. 8 (9: scale)
    python scripts/paper_figures.py fig10 --agent "0.1; -0.6=runs/a/policy.npz" \
        --agent "1.5; 0.0=runs/c/policy.npz" --preset paper --out docs/figures/fig10.png
    python scripts/paper_figures.py table2 --agent Fast-RDPG=runs/eval-a/table2.json ...
    python scripts/paper_figures.py table3 --agent "1.5; 0.0=runs/eval-c/table2.json" ...

``convergence`` reads the ``eval.csv`` a run writes (``uav-companion train``: one row per
Fig. 7 evaluation on fresh missions) and its ``episodes.csv`` and draws three panels, the
mean discounted return and the success rate (with a 95 % Wilson band over ``--missions``)
of the evaluations and the training success over the last 100 episodes, one curve per run,
the last point of each curve labelled with its episode. ``sweep`` overlays the
``altitude_sweep.json`` / ``scale_sweep.json`` of ``uav-companion eval --altitudes`` /
``--scale`` (a JSON file, or an eval folder and ``--kind``) in the paper's four panels
(success, stray, crash, mean flight distance of the successes), one line per agent, the
world and the missions per point in the title. ``fig10`` flies the given policies on the
same held-out missions (``--worlds``, ``--missions`` each) and draws one row per policy,
one column per world (Fig. 10: the two reward variants in worlds I and IV). ``table2``
and ``table3`` print Markdown: ours per agent (rate and 95 % Wilson interval from
``table2.json``) next to the paper's numbers (:data:`PAPER_TABLE2`, :data:`PAPER_TABLE3`).
PNGs are written atomically (``fdm.atomic``); bad input is a one-line error, exit 2.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from fdm.atomic import atomic_write  # noqa: E402
from policy.evaluation import wilson_interval  # noqa: E402
from uav_errors import UsageError  # noqa: E402

WORLDS = ("I", "II", "III", "IV")
OUTCOMES = ("success", "crash", "stray")
#: Columns of a run's eval.csv this script reads (policy/cli_train.py writes them).
EVAL_COLUMNS = ("episode", "mean_discounted_return", "success", "crash", "stray")

#: ``sweep --kind`` -> (the file ``uav-companion eval`` writes in its folder, x-axis label).
SWEEP_KINDS = {
    "altitude": ("altitude_sweep.json", "flight altitude (m)"),
    "scale": ("scale_sweep.json", "times the area of the original city"),
}

#: The paper's Table II (percent): agent -> outcome -> world (and "average").
PAPER_TABLE2: dict[str, dict[str, dict[str, float]]] = {
    "DDPG": {
        "success": {"I": 53.33, "II": 37.67, "III": 49.67, "IV": 30.00, "average": 42.67},
        "crash": {"I": 0.33, "II": 0.33, "III": 0.67, "IV": 1.00, "average": 0.58},
        "stray": {"I": 46.33, "II": 62.00, "III": 49.67, "IV": 69.00, "average": 55.75},
    },
    "RDPG": {
        "success": {"I": 78.33, "II": 82.67, "III": 86.33, "IV": 57.67, "average": 76.25},
        "crash": {"I": 1.00, "II": 0.33, "III": 0.00, "IV": 23.33, "average": 6.17},
        "stray": {"I": 20.67, "II": 17.00, "III": 13.67, "IV": 19.00, "average": 17.59},
    },
    "Fast-RDPG": {
        "success": {"I": 97.67, "II": 94.33, "III": 98.33, "IV": 99.33, "average": 97.42},
        "crash": {"I": 0.67, "II": 5.67, "III": 0.33, "IV": 0.33, "average": 1.75},
        "stray": {"I": 1.67, "II": 0.00, "III": 1.33, "IV": 0.33, "average": 0.83},
    },
}
#: The paper's Table III: "r_free; r_step" -> success / stray / crash (percent), flight (m).
PAPER_TABLE3: dict[str, dict[str, float]] = {
    "1.5; 0.0": {"success": 11.67, "stray": 86.67, "crash": 1.67, "distance_m": 1410.20},
    "0.1; -0.6": {"success": 97.67, "stray": 1.33, "crash": 1.00, "distance_m": 618.23},
}


def parse_labelled(items: list[str], option: str) -> list[tuple[str, Path]]:
    """``LABEL=PATH`` items -> (label, path); UsageError naming ``option`` otherwise."""
    out: list[tuple[str, Path]] = []
    for item in items:
        label, sep, path = item.rpartition("=")
        if not sep or not label.strip() or not path.strip():
            raise UsageError(f"{option} {item!r}: expected LABEL=PATH, e.g. Fast-RDPG=runs/a")
        out.append((label.strip(), Path(path.strip())))
    if not out:
        raise UsageError(f"{option}: give at least one LABEL=PATH")
    return out


def _read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a training log; UsageError when it cannot be read."""
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            return list(reader.fieldnames or []), rows
    except OSError as exc:
        raise UsageError(f"cannot read training log {path}: {exc.strerror}") from None


def read_eval_log(path: Path) -> dict[str, np.ndarray]:
    """A run's Fig. 7 log (``eval.csv``, or a run folder holding one) as float arrays.

    Returns the :data:`EVAL_COLUMNS` (plus ``wall_s`` and ``env_steps`` where present),
    rows sorted by episode. UsageError when the file is missing, lacks a column or has no row.
    """
    if path.is_dir():
        path = path / "eval.csv"
    header, rows = _read_csv(path)
    missing = [c for c in EVAL_COLUMNS if c not in header]
    if missing:
        raise UsageError(f"training log {path}: missing column(s) {missing}")
    if not rows:
        raise UsageError(f"training log {path}: no evaluation row yet")
    cols = [c for c in (*EVAL_COLUMNS, "wall_s", "env_steps") if c in header]
    try:
        data = {c: np.array([float(r[c]) for r in rows]) for c in cols}
    except (TypeError, ValueError):
        raise UsageError(f"training log {path}: a value is not a number") from None
    order = np.argsort(data["episode"], kind="stable")
    return {c: v[order] for c, v in data.items()}


def _save(fig: Any, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    atomic_write(path, lambda fh: fh.write(buf.getvalue()), make_parents=True)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_train_log(path: Path) -> dict[str, np.ndarray]:
    """A run's ``episodes.csv``: ``episode`` and ``success_rate_100`` (the training curve).

    UsageError when the file is missing, lacks those columns or has no row.
    """
    header, rows = _read_csv(path)
    if "episode" not in header or "success_rate_100" not in header:
        raise UsageError(f"training log {path}: needs columns episode and success_rate_100")
    if not rows:
        raise UsageError(f"training log {path}: no episode yet")
    try:
        ep = np.array([float(r["episode"]) for r in rows])
        ok = np.array([float(r["success_rate_100"]) for r in rows])
    except (TypeError, ValueError):
        raise UsageError(f"training log {path}: a value is not a number") from None
    order = np.argsort(ep, kind="stable")
    return {"episode": ep[order], "success_rate_100": ok[order]}


#: One run for :func:`plot_convergence`: (label, Fig. 7 log or None, training log or None).
RunLogs = tuple[str, dict[str, np.ndarray] | None, dict[str, np.ndarray] | None]


def load_run(label: str, path: Path) -> RunLogs:
    """A run folder's ``eval.csv`` and ``episodes.csv`` (either may be empty), or one eval CSV.

    A run folder that has neither an evaluation row nor an episode is a UsageError.
    """
    if not path.is_dir():
        return label, read_eval_log(path), None
    logs: list[dict[str, np.ndarray] | None] = []
    errors: list[str] = []
    for reader, name in ((read_eval_log, "eval.csv"), (read_train_log, "episodes.csv")):
        try:
            logs.append(reader(path / name))
        except UsageError as exc:
            logs.append(None)
            errors.append(str(exc))
    if logs[0] is None and logs[1] is None:
        raise UsageError(f"run {path}: nothing to draw ({'; '.join(errors)})")
    return label, logs[0], logs[1]


def plot_convergence(runs: list[RunLogs], missions: int, path: Path, title: str = "") -> None:
    """Fig. 7: the runs' mean discounted return and success on fresh missions, and training success.

    Panels: the Fig. 7 evaluations' mean discounted return, their success rate with the 95 %
    Wilson band of ``missions`` missions, and the training episodes' success over the last
    100 (``episodes.csv``; a run that never reached an evaluation still has this curve).
    The last point of each curve is labelled with its episode.
    """
    plt = _pyplot()
    fig, (ax_ret, ax_ok, ax_train) = plt.subplots(1, 3, figsize=(16, 4.5))
    for i, (label, log, train) in enumerate(runs):
        color = f"C{i}"
        if log is not None:
            ep = log["episode"]
            ax_ret.plot(ep, log["mean_discounted_return"], marker="o", ms=3, color=color,
                        label=label)  # fmt: skip
            ok = log["success"]
            counts = np.rint(ok * missions).astype(int)
            band = np.array([wilson_interval(int(k), missions) for k in counts])
            ax_ok.plot(ep, ok, marker="o", ms=3, color=color, label=label)
            ax_ok.fill_between(ep, band[:, 0], band[:, 1], color=color, alpha=0.15)
            _label_last(ax_ok, ep, ok, color)
        if train is not None:
            ep = train["episode"]
            ax_train.plot(ep, train["success_rate_100"], color=color, label=label)
            _label_last(ax_train, ep, train["success_rate_100"], color)
    ax_ret.set_ylabel(f"mean discounted return ({missions} fresh missions)")
    ax_ok.set_ylabel(f"success rate ({missions} fresh missions, 95 % Wilson band)")
    ax_train.set_ylabel("training success (last 100 episodes)")
    for ax in (ax_ret, ax_ok, ax_train):
        ax.set_xlabel("training episodes")
        ax.grid(alpha=0.3)
        if ax.get_lines():
            ax.legend()
    for ax in (ax_ok, ax_train):
        ax.set_ylim(-0.02, 1.02)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _label_last(ax: Any, ep: np.ndarray, y: np.ndarray, color: str) -> None:
    ax.annotate(f"ep {int(ep[-1])}", (ep[-1], y[-1]), textcoords="offset points",
                xytext=(4, 4), fontsize=8, color=color)  # fmt: skip


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path`` (UsageError when missing or not an object)."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path} must hold a JSON object")
    return data


def sweep_points(results: dict[str, Any], source: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A sweep's JSON (value -> summary) -> sorted x values and per-panel arrays.

    Panels: ``success``/``stray``/``crash`` rates with their Wilson bounds (``*_lo``,
    ``*_hi``) and ``distance_m``, the mean flight distance of the successes; ``missions``:
    the missions behind each point.
    """
    try:
        xs = sorted(results, key=float)
    except ValueError:
        raise UsageError(f"{source}: sweep keys must be numbers, got {sorted(results)}") from None
    out: dict[str, list[float]] = {}
    for x in xs:
        s = results[x]
        try:
            for k in ("success", "stray", "crash"):
                out.setdefault(k, []).append(float(s[k]["rate"]))
                out.setdefault(f"{k}_lo", []).append(float(s[k]["ci95"][0]))
                out.setdefault(f"{k}_hi", []).append(float(s[k]["ci95"][1]))
            out.setdefault("distance_m", []).append(float(s["mean_success_distance_m"]))
            out.setdefault("missions", []).append(float(s["episodes"]))
        except (KeyError, TypeError, IndexError):
            raise UsageError(f"{source}: point {x} is not an eval summary") from None
    return np.array([float(x) for x in xs]), {k: np.array(v) for k, v in out.items()}


def sweep_file(path: Path, kind: str) -> Path:
    """The sweep JSON an ``--agent`` path names: the file, or ``kind``'s file in an eval folder."""
    if path.is_dir():
        return path / SWEEP_KINDS[kind][0]
    return path


def sweep_title(results: list[dict[str, Any]]) -> str:
    """A title like ``ENV IV, 100 missions per point``, naming every world and count seen."""
    worlds = sorted({str(s.get("world", "?")) for r in results for s in r.values()})
    counts = sorted({int(s["episodes"]) for r in results for s in r.values()})
    n = " / ".join(str(c) for c in counts)
    return f"ENV {', '.join(worlds)}, {n} missions per point"


def plot_sweeps(
    agents: list[tuple[str, np.ndarray, dict[str, np.ndarray]]],
    xlabel: str,
    path: Path,
    title: str = "",
) -> None:
    """Fig. 8 / 9: success, stray, crash (with Wilson bars) and flight distance per agent."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.9))
    for label, xs, pts in agents:
        for ax, key in zip(axes[:3], ("success", "stray", "crash"), strict=True):
            # clipped: at a rate of 1 the interval's top can round to 1 - 1e-16
            err = np.vstack([pts[key] - pts[f"{key}_lo"], pts[f"{key}_hi"] - pts[key]])
            err = np.maximum(err, 0.0)
            ax.errorbar(xs, pts[key], yerr=err, marker="o", capsize=3, label=label)
        axes[3].plot(xs, pts["distance_m"], marker="o", label=label)
    titles = ("success rate", "stray rate", "crash rate", "mean flight distance of successes (m)")
    for ax, name in zip(axes, titles, strict=True):
        ax.set_title(name)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


#: One panel of :func:`plot_fig10`: the flights of one policy in one world.
Fig10Panel = tuple[str, str, list[dict[str, Any]]]


def fly_same_missions(
    agents: list[tuple[str, Path]],
    worlds: list[str],
    missions: int,
    seed: int,
    env_kw: dict[str, Any],
) -> list[list[Fig10Panel]]:
    """Each policy flown on the same held-out missions: rows of (label, world, flights).

    Missions ``0 .. missions - 1`` of ``make_missions(world, missions, eval_seed(seed))`` in
    each world (``policy.cli_eval.evaluate_world``, every mission in its own lane), so
    every row flies the very same departures and goals.
    """
    from policy.checkpoint import load_policy
    from policy.cli_eval import evaluate_world

    rows: list[list[Fig10Panel]] = []
    for label, path in agents:
        runner = load_policy(path)
        row: list[Fig10Panel] = []
        for w in worlds:
            _, flights = evaluate_world(
                runner, w, missions, seed, missions, env_kw, trajectories=missions
            )
            row.append((label, w, flights))
        rows.append(row)
    return rows


def plot_fig10(rows: list[list[Fig10Panel]], altitude_m: float, path: Path) -> None:
    """Fig. 10: one row per policy, one column per world, the flights drawn on the city."""
    from fdm.render import new_figure, plot_world

    ncols = len(rows[0])  # each panel's legend sits to its right: 2.5 in of it per column
    fig, axes = new_figure(len(rows), ncols, panel_in=5.5, extra_width_in=2.5 * ncols)
    for r, row in enumerate(rows):
        for c, (label, w, flights) in enumerate(row):
            ok = sum(f["outcome"] == "success" for f in flights)
            plot_world(
                flights[0]["world"],
                altitude_m,
                ax=axes[r, c],
                departure=np.array([f["path"][0] for f in flights]),
                destination=np.array([f["goal"] for f in flights]),
                trajectories=[np.array(f["path"]) for f in flights],
                labels=[f"mission {f['mission_id']}: {f['outcome']}" for f in flights],
                outcome=[f["outcome"] for f in flights],
                title=f"{label}: ENV {w}, {ok}/{len(flights)} success",
            )
    _save(fig, path)


def _cell(summary: dict[str, Any], key: str) -> str:
    lo, hi = summary[key]["ci95"]
    return f"{100 * summary[key]['rate']:.2f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _table(data: dict[str, Any], source: str) -> dict[str, Any]:
    table = data.get("table")
    if not isinstance(table, dict) or not table:
        raise UsageError(f"{source}: no 'table' (expected uav-companion eval's table2.json)")
    return table


def table2_markdown(agents: list[tuple[str, dict[str, Any]]]) -> str:
    """Table II: per outcome and world, each agent's rate [95 % CI] (%), then the paper's.

    ``agents``: (label, ``table2.json`` content). A label naming a paper agent (DDPG,
    RDPG, Fast-RDPG; case-insensitive prefix match on the label's first word) gets the
    paper's number beside it.
    """
    tables = [(label, _table(data, label)) for label, data in agents]
    rows = [w for w in (*WORLDS, "average") if all(w in t for _, t in tables)]
    if not rows:
        raise UsageError("table2: the tables share no world")
    lines: list[str] = []
    for key in OUTCOMES:
        head = ["world"]
        for label, _ in tables:
            head += [f"{label} (ours)", f"{_paper_name(label) or label} (paper)"]
        lines += [f"**{key} rate, %** (95 % Wilson interval)", ""]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for w in rows:
            cells = [w]
            for label, t in tables:
                paper = _paper_name(label)
                cells.append(_cell(t[w], key))
                cells.append(f"{PAPER_TABLE2[paper][key][w]:.2f}" if paper else "-")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _paper_name(label: str) -> str | None:
    word = label.split()[0].lower() if label.split() else ""
    for name in PAPER_TABLE2:
        if word == name.lower():
            return name
    return None


def table3_markdown(agents: list[tuple[str, dict[str, Any]]]) -> str:
    """Table III: success / stray / crash (%, 95 % CI) and flight distance, world average.

    ``agents``: (``"r_free; r_step"`` label, ``table2.json`` content); a label that is a
    row of the paper's table gets the paper's row beside it.
    """
    lines = [
        "| r_free; r_step | success | stray | crash | flight distance (m) | paper: success / "
        "stray / crash / distance |",
        "|---|---|---|---|---|---|",
    ]
    for label, data in agents:
        t = _table(data, label)
        s = t.get("average") or next(iter(t.values()))
        paper = PAPER_TABLE3.get(label)
        ref = (
            f"{paper['success']:.2f} / {paper['stray']:.2f} / {paper['crash']:.2f} / "
            f"{paper['distance_m']:.2f} m"
            if paper
            else "-"
        )
        lines.append(
            f"| {label} | {_cell(s, 'success')} | {_cell(s, 'stray')} | {_cell(s, 'crash')} | "
            f"{s['mean_success_distance_m']:.0f} | {ref} |"
        )
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    """The command line (see the module docstring)."""
    p = argparse.ArgumentParser(description="The paper's comparison figures and tables.")
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convergence", help="Fig. 7 from runs' eval.csv")
    c.add_argument("--run", action="append", default=[], metavar="LABEL=RUN_DIR_OR_EVAL_CSV")
    c.add_argument("--missions", type=int, default=200, help="missions per evaluation")
    c.add_argument("--title", default="")
    c.add_argument("--out", required=True, help="PNG path")
    s = sub.add_parser("sweep", help="Fig. 8/9 from eval's *_sweep.json")
    s.add_argument("--agent", action="append", default=[], metavar="LABEL=SWEEP_JSON_OR_EVAL_DIR")
    s.add_argument(
        "--kind", choices=list(SWEEP_KINDS), default="altitude",
        help="which sweep of an eval folder (and the default x label)",
    )  # fmt: skip
    s.add_argument("--xlabel", default=None, help="x-axis label (default: the kind's)")
    s.add_argument("--out", required=True, help="PNG path")
    f = sub.add_parser("fig10", help="Fig. 10: policies flown on the same missions")
    f.add_argument("--agent", action="append", default=[], metavar="LABEL=POLICY")
    f.add_argument("--worlds", default="I,IV", help="comma-separated worlds (columns)")
    f.add_argument("--missions", type=int, default=4, help="missions drawn per world")
    f.add_argument("--seed", type=int, default=0, help="held-out mission seed (as eval)")
    f.add_argument("--preset", default="paper", help="env preset the policies were trained in")
    f.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="env option override"
    )
    f.add_argument("--out", required=True, help="PNG path")
    for name in ("table2", "table3"):
        t = sub.add_parser(name, help=f"{name} Markdown from eval's table2.json")
        t.add_argument("--agent", action="append", default=[], metavar="LABEL=TABLE2_JSON")
    return p


def run_fig10(args: argparse.Namespace) -> None:
    """``fig10``: check the options, fly the policies on the same missions, draw them."""
    from fdm.config import make_config
    from policy.cli_eval import WORLDS as EVAL_WORLDS
    from policy.cli_eval import _env_overrides
    from policy.evaluation import eval_seed

    agents = parse_labelled(args.agent, "--agent")
    worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
    if not worlds or any(w not in EVAL_WORLDS for w in worlds):
        raise UsageError(f"--worlds must list worlds from I, II, III, IV; got {args.worlds!r}")
    if args.missions < 1:
        raise UsageError(f"--missions must be >= 1, got {args.missions}")
    eval_seed(args.seed)  # validates
    env_kw = {"preset": args.preset, **_env_overrides(args.set)}
    kw = {k: v for k, v in env_kw.items() if k != "preset"}
    altitude_m = make_config(args.preset, **kw).altitude_m
    rows = fly_same_missions(agents, worlds, args.missions, args.seed, env_kw)
    plot_fig10(rows, altitude_m, Path(args.out))


def main(argv: list[str] | None = None) -> int:
    """Entry point; a UsageError prints one line and returns 2."""
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "convergence":
            if args.missions < 1:
                raise UsageError("--missions must be >= 1")
            runs = parse_labelled(args.run, "--run")
            plot_convergence(
                [load_run(label, p) for label, p in runs],
                args.missions,
                Path(args.out),
                args.title,
            )
        elif args.cmd == "sweep":
            files = [
                (lb, sweep_file(p, args.kind)) for lb, p in parse_labelled(args.agent, "--agent")
            ]
            results = [(lb, p, read_json(p)) for lb, p in files]
            agents = [(lb, *sweep_points(r, str(p))) for lb, p, r in results]
            xlabel = args.xlabel or SWEEP_KINDS[args.kind][1]
            title = sweep_title([r for _, _, r in results])
            plot_sweeps(agents, xlabel, Path(args.out), title)
        elif args.cmd == "fig10":
            run_fig10(args)
        else:
            tables = [(lb, read_json(p)) for lb, p in parse_labelled(args.agent, "--agent")]
            md = table2_markdown(tables) if args.cmd == "table2" else table3_markdown(tables)
            print(md, end="")
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
