"""Why explore flights fail: the eval's missions, one picture per failed flight.

    python bench/bench_explore_failures.py [--world IV] [--episodes 200] [--seed 1000000]
        [--policy fast-rdpg-city-explore] [--guidance explore] [--set FIELD=VALUE ...] --out DIR

Flies the missions ``uav-companion eval --world W --episodes N --seed S`` flies (the same
env, lanes and flight recorder, so the same outcomes) and records, per step of every flight,
the true and the estimated position, the carrot the actor's goal input pointed at, the
ground speed and whether the collision limiter changed the setpoint; at the end, the
guide's map and last plan. Writes ``DIR/failures.md`` (the summary, each failure with its
stray kind as the eval classifies it: left the map / stalled / orbiting / other) and
``DIR/mission_<id>_<kind>.png`` per failure: the eval's failure panel (city, track, map,
plan) with the estimated track and the last carrots over it, and speed / limiter / distance
to the carrot against time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mission.schema import DEFAULT_POLICIES  # noqa: E402
from policy.cli_eval import (  # noqa: E402
    GUIDANCE_GOALS,
    _env_overrides,
    _FlightRecorder,
    draw_failure,
    evaluate_world,
)

CARROT_TAIL_STEPS = 30  # the last carrots drawn, as lines from the estimated position


class DetailRecorder(_FlightRecorder):
    """The eval's recorder, every flight also with estimate, carrot, speed and limiter."""

    def sample(self, i: int, fl: dict[str, Any]) -> None:
        super().sample(i, fl)
        c = self.env.core
        est = c.sensors.estimate
        guide = c.explorers[i]
        aim = None if guide is None else guide.aim_ne_m
        speed = getattr(c.backend, "ground_speed_m_s", None)
        fl.setdefault("est", []).append((float(est.north_m[i]), float(est.east_m[i])))
        fl.setdefault("carrot", []).append(
            (np.nan, np.nan) if aim is None else (float(aim[0]), float(aim[1]))
        )
        fl.setdefault("speed", []).append(np.nan if speed is None else float(speed[i]))
        fl.setdefault("limited", []).append(bool(c.limiter_active[i]))


def fly(
    runner: Any,
    world: str,
    episodes: int,
    seed: int,
    env_kw: dict[str, Any],
    num_envs: int,
    map_params: Any = None,
    paired: bool = False,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The eval's missions of ``world``: its summary and every failed flight, detailed.

    ``map_params``: the guide's ``fdm.mapping.MapParams`` (None: its defaults, as eval).
    """
    return evaluate_world(
        runner, world, episodes, seed, num_envs, env_kw, failures=episodes,
        recorder=DetailRecorder, map_params=map_params, paired=paired,
    )  # fmt: skip


def describe(f: dict[str, Any], tail: int = 100) -> str:
    """One line: mission, kind, steps, and the last ``tail`` steps' speed and limiter share."""
    speed = np.asarray(f["speed"][-tail:], dtype=float)
    limited = np.asarray(f["limited"][-tail:], dtype=bool)
    p, e = np.asarray(f["path"]), np.asarray(f["est"])
    err = float(np.max(np.hypot(*(p - e).T)))
    return (
        f"mission {f['mission_id']}: {f.get('stray', f['outcome'])}, {len(f['path'])} steps, "
        f"last {len(speed)} steps: mean speed {np.nanmean(speed):.2f} m/s, limiter "
        f"{100 * limited.mean():.0f} %, max estimate error {err:.1f} m"
    )


def draw(f: dict[str, Any], world: str, altitude_m: float, path: Path) -> None:
    """The eval's failure panel with the estimate and carrots, and the flight's signals."""
    from fdm.render import new_figure, save_png

    fig, axes = new_figure(1, 2, panel_in=6.0)
    ax, sig = axes[0, 0], axes[0, 1]
    draw_failure(ax, f, world, altitude_m)
    est, car = np.asarray(f["est"]), np.asarray(f["carrot"])
    ax.plot(est[:, 1], est[:, 0], lw=0.8, ls=":", color="k", zorder=5, label="estimate")
    for k in range(max(0, len(est) - CARROT_TAIL_STEPS), len(est)):
        if np.all(np.isfinite(car[k])):
            ax.plot([est[k, 1], car[k, 1]], [est[k, 0], car[k, 0]], lw=0.4, color="tab:red",
                    alpha=0.5, zorder=5)  # fmt: skip
    if np.all(np.isfinite(car[-1])):
        ax.plot(car[-1, 1], car[-1, 0], "x", color="tab:red", ms=8, zorder=6, label="carrot")
    ax.legend(fontsize=6, loc="lower left")
    t = np.arange(len(est))
    sig.plot(t, f["speed"], lw=0.8, label="ground speed (m/s)")
    sig.fill_between(t, 0, np.asarray(f["limited"], dtype=float) * 6.0, step="mid",
                     color="tab:orange", alpha=0.3, label="limiter active")  # fmt: skip
    dist = np.hypot(*(car - est).T) / 20.0
    sig.plot(t, dist, lw=0.8, color="tab:red", label="distance to carrot / 20 (m)")
    sig.set_xlabel("step")
    sig.set_title(describe(f), fontsize=7)
    sig.legend(fontsize=6)
    save_png(fig, path)


def map_params(items: list[str]) -> Any:
    """``MapParams`` with the ``--map FIELD=VALUE`` fields changed (None when none are)."""
    from dataclasses import fields

    from fdm.errors import UsageError
    from fdm.mapping import MapParams

    if not items:
        return None
    known = {f.name for f in fields(MapParams)}
    kw = _env_overrides(items)
    bad = sorted(set(kw) - known)
    if bad:
        raise UsageError(f"--map: no MapParams field {bad[0]!r}")
    return MapParams(**kw)


def save_flight(f: dict[str, Any], path: Path) -> None:
    """The flight's signals and the guide's map and plan as ``.npz`` (to look at numbers)."""
    keys = ("path", "est", "carrot", "speed", "limited", "goal")
    arrays: dict[str, Any] = {k: np.asarray(f[k]) for k in keys}
    arrays.update({f"map_{k}": np.asarray(v) for k, v in f.get("map", {}).items()})
    np.savez_compressed(path, **arrays)


def main() -> int:
    from fdm.config import make_config
    from fdm.errors import UsageError
    from policy.checkpoint import load_policy
    from policy.evaluation import eval_seed

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=DEFAULT_POLICIES["explore"])
    ap.add_argument("--world", default="IV")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1000000)
    ap.add_argument("--guidance", choices=list(GUIDANCE_GOALS), default="explore")
    ap.add_argument("--num-envs", type=int, default=50, help="as eval's (same missions, noise)")
    ap.add_argument("--paired", action="store_true", help="as eval's --paired")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--map", action="append", default=[], metavar="FIELD=VALUE",
                    help="a fdm.mapping.MapParams field for the guide (tuning)")  # fmt: skip
    ap.add_argument("--no-png", action="store_true", help="the summary only")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    try:
        if args.episodes < 1:
            raise UsageError("--episodes must be >= 1")
        eval_seed(args.seed)
        env_kw = {"preset": "default", **_env_overrides(args.set)}
        env_kw["obs_goal"] = GUIDANCE_GOALS[args.guidance]
        params = map_params(args.map)
        runner = load_policy(args.policy)
        summary, failed = fly(runner, args.world, args.episodes, args.seed, env_kw,
                              args.num_envs, params, args.paired)  # fmt: skip
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kw = {k: v for k, v in env_kw.items() if k != "preset"}
    altitude_m = make_config("default", **kw).altitude_m
    lines = [
        f"world {args.world}, {args.episodes} missions, seed {args.seed}, {args.guidance}, "
        f"set {args.set}, map {args.map}: success {100 * summary['success']['rate']:.1f} %, crash "
        f"{100 * summary['crash']['rate']:.1f} %, stray {100 * summary['stray']['rate']:.1f} % "
        f"(left map / stalled / orbiting / other: "
        + " / ".join(str(v) for v in summary["strays"].values()) + ")",
        "",
    ]  # fmt: skip
    for f in failed:
        lines.append("- " + describe(f))
        if not args.no_png:
            kind = f.get("stray", f["outcome"])
            stem = out / f"mission_{f['mission_id']:03d}_{kind}"
            draw(f, args.world, altitude_m, stem.with_suffix(".png"))
            save_flight(f, stem.with_suffix(".npz"))
    text = "\n".join(lines) + "\n"
    (out / "failures.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
