"""``uav-companion eval``: Table II, altitude/scale sweeps and figures for one policy.

Missions come from ``fdm.env.make_missions(world, episodes, eval_seed(seed))``: the same
missions for every policy evaluated with the same seed, and all evaluation seeds are
``>= 2**31`` while training seeds are ``< 2**31`` (:mod:`policy.evaluation`).

Outputs in ``--out``: ``table2.md`` / ``table2.json`` (success / crash / stray per world
and averaged, each with a 95 % Wilson interval), ``missions.csv`` (one row per mission flown:
its city and points, outcome, stray kind, steps, distance, returns, minimum clearance and
limited steps — join two evaluations on world and mission_id to compare them mission by
mission, with ``--paired`` for an A/B test), ``trajectories.png`` (Fig. 5 style, a
few missions per world), ``failures.png`` (the last minute of the first ``--failures``
failed flights per world, zoomed: crash, orbit, left the map), ``convergence.png`` (Fig. 7,
from the run's ``eval.csv`` when the policy is a run folder/checkpoint, from
``NAME.eval.csv`` next to a shipped policy, or from ``--train-log`` files), and with
``--altitudes`` / ``--scale`` the sweeps ``altitude_sweep.{md,json,png}`` and
``scale_sweep.{md,json,png}`` (Fig. 8 / 9).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fdm.errors import UsageError
from policy.checkpoint import load_policy, resolve_policy_path
from policy.evaluation import eval_seed, run_missions, summarize

WORLDS = ("I", "II", "III", "IV")
#: A stray that ran out of steps is "orbiting" when its last ORBIT_STEPS true positions lie
#: within ORBIT_RADIUS_M of their mean (circling in a courtyard), else "other".
ORBIT_STEPS = 100
ORBIT_RADIUS_M = 60.0
#: ... and "stalled" (hovering: collision prevention holding it in front of a wall) when
#: those positions lie within STALL_RADIUS_M of their mean.
STALL_RADIUS_M = 5.0
STRAY_KINDS = ("left_map", "stalled", "orbiting", "other")
#: The columns of ``missions.csv``, one row per mission flown.
MISSION_COLUMNS = (
    "world", "mission_id", "world_kind", "world_seed", "departure_n_m", "departure_e_m",
    "destination_n_m", "destination_e_m", "outcome", "stray_kind", "steps", "distance_flown_m",
    "return", "discounted_return", "min_clearance_m", "limiter_steps",
)  # fmt: skip
#: Quantiles of the per-mission minimum clearance reported in the summary.
CLEARANCE_QUANTILES = (0.0, 0.05, 0.25, 0.5)
#: ``--guidance`` -> ``EnvConfig.obs_goal``: the mission's guidance names mean what they
#: mean in a mission file (``map``: the onboard map started from the city as a prior);
#: ``oracle`` is the exact-map carrot that no flight has (``fdm.geodesic``).
GUIDANCE_GOALS = {
    "direct": "destination",
    "map": "explore_prior",
    "explore": "explore",
    "oracle": "carrot",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``eval``."""
    p = sub.add_parser(
        "eval",
        help="evaluate a policy: Table II, altitude and scale sweeps, figures",
        description="Evaluate a policy on held-out missions (seeds >= 2**31).",
    )
    p.add_argument(
        "--policy", required=True, help="shipped name, policy .npz, checkpoint .pt, or run folder"
    )
    p.add_argument("--world", default="I,II,III,IV", help="comma-separated worlds")
    p.add_argument("--episodes", type=int, default=300, help="missions per world")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fdm", choices=["kinematic", "jsbsim"], default="kinematic")
    p.add_argument("--preset", default="default")
    p.add_argument("--out", required=True)
    p.add_argument(
        "--num-envs",
        type=int,
        default=50,
        help="lanes flown at once (default 50; the lanes share one sensor-noise stream, so "
        "the figures for a seed are those of this lane count)",
    )
    p.add_argument(
        "--paired",
        action="store_true",
        help="one lane per mission, each with noise of its own: two evaluations that differ in "
        "policy, guidance or --set differ mission by mission only by that (paired A/B "
        "tests; other figures than the default lanes', and slower)",
    )
    p.add_argument("--altitudes", default=None, help="e.g. 50,60,70,80,90 (Fig. 8)")
    p.add_argument("--scale", default=None, help="e.g. 1,2,4 (Fig. 9)")
    p.add_argument(
        "--memory",
        default=None,
        help="e.g. 1,4,16: memory sweep, the actor's state recomputed from the last N steps",
    )
    p.add_argument("--sweep-world", default="IV", help="world of the sweeps (paper: complex)")
    p.add_argument("--sweep-episodes", type=int, default=None, help="missions per sweep point")
    p.add_argument(
        "--train-log",
        default=None,
        help="comma-separated eval.csv files of training runs for Fig. 7 (default: the "
        "policy's run folder, or NAME.eval.csv next to a shipped policy)",
    )
    p.add_argument("--trajectories", type=int, default=4, help="missions drawn per world")
    p.add_argument(
        "--failures", type=int, default=4, help="failed flights drawn per world (failures.png)"
    )
    p.add_argument(
        "--guidance",
        choices=list(GUIDANCE_GOALS),
        default=None,
        help="what the policy's goal input points at, as a mission's guidance: direct (the "
        "destination, the paper), explore (a carrot on the path planned through the onboard "
        "map built in flight), map (the same, the onboard map started from the city's "
        "buildings as a prior); or oracle (a carrot on the exact shortest path in the city, "
        "which no flight knows); default: the policy's own",
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="FIELD=VALUE", help="env option override"
    )
    p.set_defaults(func=run)


def _floats(text: str, option: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{option} must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise UsageError(f"{option} is empty")
    return vals


def _env_overrides(items: list[str]) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected field=value")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def evaluate_world(
    runner: Any,
    world: str,
    episodes: int,
    seed: int,
    num_envs: int,
    env_kw: dict[str, Any],
    trajectories: int = 0,
    history_steps: int = 0,
    failures: int = 0,
    recorder: type[_FlightRecorder] | None = None,
    map_params: Any = None,
    paired: bool = False,
    missions_out: list[dict[str, Any]] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Summary of ``episodes`` held-out missions in ``world``, and flights.

    The flights are those of missions ``0 .. trajectories - 1`` plus the first ``failures``
    failed missions (by mission id), each a dict with ``mission_id``, ``world``, ``goal``,
    ``path`` (true positions), ``outcome``, ``first`` (one of the first ``trajectories``)
    and, for the failures, ``failure`` and (strays) ``stray``, the stray's kind.
    ``recorder``: a :class:`_FlightRecorder` subclass that samples more per step (default
    the class itself); ``map_params``: the explore guide's ``fdm.mapping.MapParams`` (None:
    its defaults). ``paired``: one lane per mission, each meeting noise of its own
    (``NavCore.paired_noise``; ``num_envs`` is then ignored), so two evaluations that differ
    in policy, guide or limiter differ mission by mission only by that. ``missions_out``:
    a list the missions' rows (:data:`MISSION_COLUMNS`) are appended to.
    """
    from fdm.gym_env import CityNavVecEnv
    from fdm.world_pool import make_missions

    cfg = _world_config(runner, world, env_kw)
    missions = make_missions(world, episodes, eval_seed(seed), cfg)
    n = max(1, episodes if paired else min(num_envs, episodes))
    env = CityNavVecEnv(n, config=cfg, missions=missions)
    env.core.paired_noise = paired
    env.core.map_params = map_params  # read when the missions start (run_missions resets)
    rec = (recorder or _FlightRecorder)(env, episodes, trajectories, failures, cfg.max_steps)
    batch = runner.batch(n, history_steps)

    def policy(obs: np.ndarray, reset: np.ndarray) -> np.ndarray:
        rec.begin()
        return batch(obs, reset)

    try:
        records = run_missions(env, policy, episodes, eval_seed(seed), on_step=rec.on_step)
    finally:
        env.close()
    summary = _world_summary(records, world, cfg, rec)
    if missions_out is not None:
        missions_out.extend(_mission_rows(world, missions, records, rec))
    return summary, rec.kept_flights(trajectories, failures)


def _mission_rows(
    world: str, missions: Any, records: Any, rec: _FlightRecorder
) -> list[dict[str, Any]]:
    """One :data:`MISSION_COLUMNS` row per mission, in mission-id order."""
    rows = []
    for m, r in zip(missions, records, strict=True):
        mid = m.mission_id
        rows.append({
            "world": world, "mission_id": mid, "world_kind": m.world_kind,
            "world_seed": m.world_seed,
            "departure_n_m": m.departure_ne_m[0], "departure_e_m": m.departure_ne_m[1],
            "destination_n_m": m.destination_ne_m[0], "destination_e_m": m.destination_ne_m[1],
            "outcome": r.outcome, "stray_kind": rec.strays.get(mid, ""), "steps": r.length,
            "distance_flown_m": r.distance_flown_m, "return": r.episode_return,
            "discounted_return": r.discounted_return,
            "min_clearance_m": rec.clearance.get(mid, math.nan),
            "limiter_steps": rec.limiter.get(mid, (0, 0))[0],
        })  # fmt: skip
    return rows


def _world_config(runner: Any, world: str, env_kw: dict[str, Any]) -> Any:
    """The env config of ``world`` (``env_kw``: ``preset`` plus fields), checked.

    The policy must read as many observation values as the env gives.
    """
    from fdm.config import make_config

    kw = dict(env_kw)
    preset = kw.pop("preset", "default")
    cfg = make_config(preset, world=world, **kw)
    policy_obs = getattr(runner, "obs_dim", cfg.observation_size)
    if policy_obs != cfg.observation_size:
        raise UsageError(
            f"--policy reads {policy_obs} observation values, but the env (preset {preset!r}, "
            f"world {world}) gives {cfg.observation_size}: evaluate it with the env it was "
            "trained in (--preset/--set)"
        )
    _check_contract(runner, cfg, preset)
    return cfg


#: Contract fields an evaluation must keep as trained (the goal input is --guidance's).
_CONTRACT_FIELDS = (
    "beam_angles_rad", "range_max_m", "distance_norm_m", "max_turn_rad", "control_period_s",
    "speed_m_s",
)  # fmt: skip


def _check_contract(runner: Any, cfg: Any, preset: str) -> None:
    """UsageError when the env differs from the policy's observation contract.

    A policy of the ``paper`` preset (2 m per step) reads the same number of values as one
    of the ``default`` preset (5 m per step), so only the contract tells them apart.
    """
    from fdm.observation import ObservationContract

    trained = getattr(runner, "contract", None)
    if trained is None:
        return
    env = ObservationContract.from_env_config(cfg)
    for name in _CONTRACT_FIELDS:
        a, b = getattr(trained, name), getattr(env, name)
        if not np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=0, atol=1e-9):
            hint = (getattr(runner, "meta", {}).get("env") or {}).get("preset")
            use = f" (it was trained in preset {hint!r}: --preset {hint})" if hint else ""
            raise UsageError(
                f"--policy was trained with {name} {_fmt(a)}, the env (preset {preset!r}) has "
                f"{_fmt(b)}: evaluate it in the env it was trained in{use}"
            )


def _fmt(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    return f"{value:g}"


class _FlightRecorder:
    """What an evaluation keeps of its flights, step by step, per lane of ``env``.

    The drawn flights (paths, outcome, the onboard map flown with), the last
    ``ORBIT_STEPS`` true positions of every lane to tell strays apart, and per mission its
    minimum clearance and collision-limited steps.
    """

    def __init__(
        self, env: Any, episodes: int, trajectories: int, failures: int, max_steps: int
    ) -> None:
        n = env.num_envs
        self.env, self.episodes, self.max_steps = env, episodes, max_steps
        self.drawn = max(trajectories, episodes if failures else 0)  # missions recorded
        self.flights: dict[int, dict[str, Any]] = {}
        self.current: list[dict[str, Any] | None] = [None] * n
        self.ring = np.zeros((n, ORBIT_STEPS, 2))
        self.count = np.zeros(n, dtype=np.int64)
        self.strays: dict[int, str] = {}
        self.clearance: dict[int, float] = {}
        self.limiter: dict[int, tuple[int, int]] = {}  # mission -> (limited steps, steps)
        self.lanes = np.arange(n)
        self.started = False

    def begin(self) -> None:
        """At the first decision: start recording every lane's first mission."""
        if self.started:
            return
        self.started = True
        for i in self.lanes:
            self.start(int(i))
        self.remember()

    def remember(self) -> None:
        """Push every lane's true position into its ring of the last positions."""
        s = self.env.core.backend.state
        slot = self.count % ORBIT_STEPS
        self.ring[self.lanes, slot, 0] = s.north_m
        self.ring[self.lanes, slot, 1] = s.east_m
        self.count[:] += 1

    def classify(self, i: int, info: dict[str, Any]) -> None:
        """The kind of stray that lane ``i``'s ended mission was (left the map, stalled, ...)."""
        mid = int(info["mission_id"][i])
        if str(info["outcome"][i]) != "stray" or not 0 <= mid < self.episodes or self.ended(mid):
            return
        if int(info["episode_length"][i]) < self.max_steps:
            self.strays[mid] = "left_map"
            return
        pts = self.ring[i, : min(int(self.count[i]), ORBIT_STEPS)]
        spread = float(np.max(np.hypot(*(pts - pts.mean(axis=0)).T)))
        full = self.count[i] >= ORBIT_STEPS
        if full and spread < STALL_RADIUS_M:
            self.strays[mid] = "stalled"
        else:
            self.strays[mid] = "orbiting" if full and spread < ORBIT_RADIUS_M else "other"

    def ended(self, mid: int) -> bool:
        """Whether mission ``mid`` ended before.

        Lanes fly missions again once all are out; only a mission's first flight counts, as
        in ``run_missions``.
        """
        return mid in self.clearance

    def start(self, i: int) -> None:
        """Begin recording the mission lane ``i`` now flies, when it is one to draw."""
        c = self.env.core
        mid = int(c.mission_id[i])
        if 0 <= mid < self.drawn:
            fl: dict[str, Any] = {
                "mission_id": mid,
                "world": c.world_of(i),
                "goal": c.goal[i].copy(),
                "path": [],
            }
            self.current[i] = fl
            self.sample(i, fl)
        else:
            self.current[i] = None

    def sample(self, i: int, fl: dict[str, Any]) -> None:
        """Extend lane ``i``'s recorded flight ``fl`` by the current step (its true position)."""
        s = self.env.core.backend.state
        fl["path"].append((float(s.north_m[i]), float(s.east_m[i])))

    def tally(self, i: int, info: dict[str, Any]) -> None:
        """Minimum clearance and limited steps of lane ``i``'s ended mission."""
        mid = int(info["mission_id"][i])
        if 0 <= mid < self.episodes and not self.ended(mid):
            self.clearance[mid] = float(info["min_clearance_m"][i])
            active = info.get("limiter_active_steps")
            limited = int(active[i]) if active is not None else 0
            self.limiter[mid] = (limited, int(info["episode_length"][i]))

    def on_step(self, done: np.ndarray, info: dict[str, Any]) -> None:
        """After every env step: ended missions classified and stored, paths extended."""
        for j in np.flatnonzero(done):
            self.classify(int(j), info)
            self.tally(int(j), info)
        self.count[done] = 0
        self.remember()
        for i in range(len(self.current)):
            fl = self.current[i]
            if fl is not None:
                if done[i]:
                    fl["outcome"] = str(info["outcome"][i])
                    guide = self.env.core.ended_explorers[i]  # explore: the map it flew with
                    if guide is not None:
                        fl["map"] = guide.snapshot(fl["world"].bounds_m)
                    self.flights.setdefault(fl["mission_id"], fl)  # its first flight
                else:
                    self.sample(i, fl)
            if done[i]:
                self.start(i)

    def kept_flights(self, trajectories: int, failures: int) -> list[dict[str, Any]]:
        """Missions ``0 .. trajectories - 1`` and the first ``failures`` failed ones, marked."""
        flights = self.flights
        failed = [k for k in sorted(flights) if flights[k]["outcome"] != "success"][:failures]
        for k in failed:
            flights[k]["failure"] = True
            if k in self.strays:
                flights[k]["stray"] = self.strays[k]
        for k in flights:
            flights[k]["first"] = k < trajectories
        keep = sorted(set(range(trajectories)) | set(failed))
        return [flights[k] for k in keep if k in flights]


def _world_summary(records: Any, world: str, cfg: Any, rec: _FlightRecorder) -> dict[str, Any]:
    """``summarize(records)`` plus stray kinds, limiter shares and clearance quantiles."""
    summary = summarize(records)
    summary["world"] = world
    kinds = list(rec.strays.values())
    summary["strays"] = {k: kinds.count(k) for k in STRAY_KINDS}
    summary["collision_prevention"] = cfg.collision.enabled
    steps = sum(t for _, t in rec.limiter.values())
    summary["limiter_active_steps"] = sum(a for a, _ in rec.limiter.values())
    summary["steps"] = steps
    summary["limiter_active_share"] = summary["limiter_active_steps"] / steps if steps else 0.0
    clear = np.array(sorted(rec.clearance.values()))
    summary["min_clearance_m"] = {
        f"q{round(100 * q):02d}": float(np.quantile(clear, q)) if clear.size else float("nan")
        for q in CLEARANCE_QUANTILES
    }
    return summary


def table_markdown(per_world: dict[str, dict[str, Any]], title: str) -> str:
    """Table II as Markdown: rate and 95 % Wilson interval per outcome and world."""

    def cell(s: dict[str, Any], k: str) -> str:
        lo, hi = s[k]["ci95"]
        return f"{100 * s[k]['rate']:.2f} % [{100 * lo:.1f}, {100 * hi:.1f}]"

    lines = [
        f"### {title}",
        "",
        "| world | missions | success | crash | stray | mean success distance (m) |",
        "|---|---|---|---|---|---|",
    ]
    for w, s in per_world.items():
        lines.append(
            f"| {w} | {s['episodes']} | {cell(s, 'success')} | {cell(s, 'crash')} | "
            f"{cell(s, 'stray')} | {s['mean_success_distance_m']:.0f} |"
        )
    if all("strays" in s for s in per_world.values()):
        lines += [
            "",
            f"Strays: left the map; out of steps while orbiting (the last {ORBIT_STEPS} "
            f"positions within {ORBIT_RADIUS_M:g} m of their mean); out of steps otherwise.",
            "",
            f"Stalled: out of steps hovering (the last {ORBIT_STEPS} positions within "
            f"{STALL_RADIUS_M:g} m).",
            "",
            "| world | strays | left the map | stalled | orbiting | other |",
            "|---|---|---|---|---|---|",
        ]
        for w, s in per_world.items():
            k = s["strays"]
            lines.append(
                f"| {w} | {s['stray']['count']} | {k['left_map']} | {k.get('stalled', 0)} | "
                f"{k['orbiting']} | {k['other']} |"
            )
    limited = {w: s for w, s in per_world.items() if "min_clearance_m" in s}
    if limited:
        qs = list(next(iter(limited.values()))["min_clearance_m"])
        lines += [
            "",
            "Collision prevention (fdm.collision): share of steps the limiter changed the "
            "setpoint; quantiles of the per-mission minimum clearance to a wall (m).",
            "",
            "| world | limiter | active share | " + " | ".join(f"clearance {q}" for q in qs) + " |",
            "|---|---|---|" + "---|" * len(qs),
        ]
        for w, s in limited.items():
            on = "on" if s.get("collision_prevention") else "off"
            cells = " | ".join(f"{s['min_clearance_m'][q]:.1f}" for q in qs)
            lines.append(f"| {w} | {on} | {100 * s['limiter_active_share']:.1f} % | {cells} |")
    return "\n".join(lines) + "\n"


def _average(per_world: dict[str, dict[str, Any]]) -> dict[str, Any]:
    from policy.evaluation import wilson_interval

    n = sum(s["episodes"] for s in per_world.values())
    avg: dict[str, Any] = {"episodes": n}
    for k in ("success", "crash", "stray"):
        count = sum(s[k]["count"] for s in per_world.values())
        lo, hi = wilson_interval(count, n)
        avg[k] = {"rate": count / n if n else 0.0, "count": count, "ci95": [lo, hi]}
    if all("strays" in s for s in per_world.values()):
        avg["strays"] = {
            k: sum(s["strays"].get(k, 0) for s in per_world.values()) for k in STRAY_KINDS
        }
    if all("steps" in s for s in per_world.values()):
        steps = sum(s["steps"] for s in per_world.values())
        active = sum(s["limiter_active_steps"] for s in per_world.values())
        avg["limiter_active_share"] = active / steps if steps else 0.0
    dists = [d for s in per_world.values() if np.isfinite(d := s["mean_success_distance_m"])]
    avg["mean_success_distance_m"] = float(np.mean(dists)) if dists else float("nan")
    return avg


def plot_trajectories(
    flights: dict[str, list[dict[str, Any]]], altitude_m: float, path: Path
) -> None:
    """Fig. 5 style: one panel per world with its first missions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fdm.render import plot_onboard_map, plot_world

    firsts = {w: [f for f in fl if f.get("first", True)] for w, fl in flights.items()}
    worlds = [w for w in firsts if firsts[w]]
    if not worlds:
        return
    fig, axes = plt.subplots(1, len(worlds), figsize=(6 * len(worlds), 6), squeeze=False)
    for ax, w in zip(axes[0], worlds, strict=True):
        fl = [f for f in firsts[w] if f["world"] is firsts[w][0]["world"]]
        plot_world(
            fl[0]["world"],
            altitude_m,
            ax=ax,
            departure=np.array([f["path"][0] for f in fl]),
            destination=np.array([f["goal"] for f in fl]),
            trajectories=[np.array(f["path"]) for f in fl],
            labels=[f"mission {f['mission_id']}: {f['outcome']}" for f in fl],
            title=f"ENV {w}",
        )
        if "map" in fl[0]:  # the first flight's onboard map (explore)
            plot_onboard_map(ax, **fl[0]["map"])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FAILURE_TAIL_STEPS = 60  # the last minute of a failed flight at the 1 s control period


def plot_failures(flights: dict[str, list[dict[str, Any]]], altitude_m: float, path: Path) -> bool:
    """The failed flights, one panel each, zoomed on their last ``FAILURE_TAIL_STEPS`` steps.

    One row per world, the end of each flight marked by its outcome. False if no flight
    failed (no file written).
    """
    from fdm.render import new_figure, save_png

    rows = [(w, [f for f in fl if f.get("failure")]) for w, fl in flights.items()]
    rows = [(w, fl) for w, fl in rows if fl]
    if not rows:
        return False
    ncols = max(len(fl) for _, fl in rows)
    fig, axes = new_figure(len(rows), ncols, panel_in=3.6)
    for r, (w, fl) in enumerate(rows):
        for c in range(ncols):
            if c >= len(fl):
                axes[r, c].axis("off")
                continue
            draw_failure(axes[r, c], fl[c], w, altitude_m)
    save_png(fig, path)
    return True


def draw_failure(ax: Any, f: dict[str, Any], world: str, altitude_m: float) -> np.ndarray:
    """One failed flight ``f`` (see :func:`evaluate_world`) on ``ax``, zoomed on its end.

    The city, the true track, the onboard map and last plan (explore); the view spans the
    last ``FAILURE_TAIL_STEPS`` positions. Returns the track (k, 2).
    """
    from fdm.render import plot_onboard_map, plot_world

    p = np.array(f["path"])
    tail = p[-FAILURE_TAIL_STEPS:]
    what = f.get("stray", f["outcome"]).replace("_", " ")
    plot_world(
        f["world"],
        altitude_m,
        ax=ax,
        departure=p[0],
        destination=f["goal"],
        trajectories=[p],
        title=f"ENV {world}, mission {f['mission_id']}: {what}",
        outcome=[f["outcome"]],
        legend=False,
        scale_bar=False,
    )
    if "map" in f:
        plot_onboard_map(ax, **f["map"])
    span = max(float(np.ptp(tail[:, 0])), float(np.ptp(tail[:, 1])), 60.0) / 2 + 60.0
    mid = (tail.max(axis=0) + tail.min(axis=0)) / 2
    ax.set_xlim(mid[1] - span, mid[1] + span)
    ax.set_ylim(mid[0] - span, mid[0] + span)
    ax.title.set_fontsize(8)
    return p


def plot_convergence(csv_paths: list[Path], path: Path) -> bool:
    """Fig. 7: mean discounted return of the periodic evaluations vs training episodes."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    drawn = False
    for p in csv_paths:
        if not p.is_file():
            continue
        rows = list(csv.DictReader(p.open()))
        if not rows:
            continue
        ep = [int(r["episode"]) for r in rows]
        ret = [float(r["mean_discounted_return"]) for r in rows]
        label = p.name.removesuffix(".eval.csv") if p.name != "eval.csv" else p.parent.name
        ax.plot(ep, ret, marker="o", label=label)
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xlabel("training episodes")
    ax.set_ylabel("mean discounted return (200 missions)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _scaled_missions(env_kw: dict[str, Any], scale: float) -> dict[str, Any]:
    """Mission lengths and step budget for a map ``scale`` times the area (Fig. 9).

    The paper extends the city; its missions grow with it (its flight distances rise with
    the area). Both sides of the map grow by sqrt(scale), so do the mission distance band
    and ``max_steps``.
    """
    from fdm.config import make_config

    kw = dict(env_kw)
    base = make_config(kw.pop("preset", "default"), **kw)
    side = math.sqrt(scale)
    return {
        "mission_min_distance_m": base.mission_min_distance_m * side,
        "mission_max_distance_m": base.mission_max_distance_m * side,
        "max_steps": int(math.ceil(base.max_steps * side)),
    }


def _sweep(
    runner: Any,
    args: argparse.Namespace,
    env_kw: dict[str, Any],
    field: str,
    values: list[float],
    name: str,
    out: Path,
) -> dict[str, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episodes = args.sweep_episodes or args.episodes
    results: dict[str, Any] = {}
    for v in values:
        kw = {**env_kw, field: v}
        if field == "world_scale":
            kw.update(_scaled_missions(env_kw, v))
        s, _ = evaluate_world(
            runner, args.sweep_world, episodes, args.seed, args.num_envs, kw, paired=args.paired
        )
        results[f"{v:g}"] = s
        print(f"{name} {field}={v:g}: success {s['success']['rate']:.3f}", flush=True)
    (out / f"{name}.json").write_text(json.dumps(results, indent=1))
    (out / f"{name}.md").write_text(
        table_markdown(
            {f"{field}={k}": s for k, s in results.items()}, f"{name} (ENV {args.sweep_world})"
        )
    )
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    xs = values
    for ax, key in zip(axes[:3], ("success", "stray", "crash"), strict=True):
        r = [results[f"{v:g}"][key] for v in values]
        rate = [x["rate"] for x in r]
        err = np.array([[x["rate"] - x["ci95"][0], x["ci95"][1] - x["rate"]] for x in r]).T
        ax.errorbar(xs, rate, yerr=err, marker="o", capsize=3)
        ax.set_title(f"{key} rate")
        ax.set_xlabel(field)
        ax.grid(alpha=0.3)
    axes[3].plot(xs, [results[f"{v:g}"]["mean_success_distance_m"] for v in values], marker="o")
    axes[3].set_title("mean flight distance of successes (m)")
    axes[3].set_xlabel(field)
    axes[3].grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / f"{name}.png", dpi=110)
    plt.close(fig)
    return results


def _memory_sweep(
    runner: Any, args: argparse.Namespace, env_kw: dict[str, Any], steps: list[int], out: Path
) -> dict[str, Any]:
    """How much of its history the policy uses (success rate per history length).

    At every decision the LSTM state is recomputed from only the last N steps; the
    reference is the state carried over the whole flight.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    episodes = args.sweep_episodes or args.episodes
    results: dict[str, Any] = {}
    for k in [*steps, 0]:
        s, _ = evaluate_world(
            runner, args.sweep_world, episodes, args.seed, args.num_envs, env_kw, 0, k,
            paired=args.paired,
        )
        key = str(k) if k else "carried"
        results[key] = s
        label = f"last {k} steps" if k else "whole flight"
        print(f"memory_sweep {label}: success {s['success']['rate']:.3f}", flush=True)
    (out / "memory_sweep.json").write_text(json.dumps(results, indent=1))
    (out / "memory_sweep.md").write_text(
        table_markdown(
            {
                (f"last {k} steps" if k != "carried" else "whole flight"): v
                for k, v in results.items()
            },
            f"memory_sweep (ENV {args.sweep_world})",
        )
    )
    fig, ax = plt.subplots(figsize=(6, 4))
    rates = [results[str(k)]["success"]["rate"] for k in steps]
    ax.plot(steps, rates, marker="o", label="state from the last N steps")
    ax.axhline(results["carried"]["success"]["rate"], color="k", ls="--", label="whole flight")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("history steps N")
    ax.set_ylabel(f"success rate (ENV {args.sweep_world})")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "memory_sweep.png", dpi=110)
    plt.close(fig)
    return results


def _checked_worlds_and_memory(args: argparse.Namespace) -> tuple[list[str], list[int]]:
    """The worlds and the memory sweep's step counts; UsageError on bad options."""
    worlds = [w.strip() for w in args.world.split(",") if w.strip()]
    bad = [w for w in worlds if w not in (*WORLDS, "mixed")]
    if bad or not worlds:
        raise UsageError(f"--world must list worlds from I, II, III, IV, mixed; got {args.world!r}")
    if args.episodes < 1:
        raise UsageError("--episodes must be >= 1")
    eval_seed(args.seed)  # validates
    memory_steps: list[int] = []
    if args.memory:
        try:
            memory_steps = sorted({int(x) for x in args.memory.split(",") if x.strip()})
        except ValueError:
            raise UsageError(
                f"--memory must list step counts, e.g. 1,4,16; got {args.memory!r}"
            ) from None
        if not memory_steps or memory_steps[0] < 1:
            raise UsageError(f"--memory step counts must be >= 1; got {args.memory!r}")
    return worlds, memory_steps


def _evaluate_worlds(
    runner: Any,
    worlds: list[str],
    args: argparse.Namespace,
    env_kw: dict[str, Any],
    missions_out: list[dict[str, Any]],
) -> tuple[dict[str, dict[str, Any]], dict[str, list[dict[str, Any]]]]:
    """Each world's summary and drawn flights, a line printed per world; rows appended."""
    per_world: dict[str, dict[str, Any]] = {}
    flights: dict[str, list[dict[str, Any]]] = {}
    for w in worlds:
        s, fl = evaluate_world(
            runner,
            w,
            args.episodes,
            args.seed,
            args.num_envs,
            env_kw,
            args.trajectories,
            failures=args.failures,
            paired=args.paired,
            missions_out=missions_out,
        )
        per_world[w] = s
        flights[w] = fl
        print(
            f"ENV {w}: success {s['success']['rate']:.3f} crash {s['crash']['rate']:.3f} "
            f"stray {s['stray']['rate']:.3f} ({s['episodes']} missions)",
            flush=True,
        )
    return per_world, flights


def _write_table2(
    out: Path,
    args: argparse.Namespace,
    env_kw: dict[str, Any],
    per_world: dict[str, Any],
    rows: list[dict[str, Any]],
) -> None:
    """``table2.md``, ``table2.json`` (the average over several worlds too) and ``missions.csv``."""
    import csv
    import io

    from fdm.atomic import atomic_write_text

    table = dict(per_world)
    if len(per_world) > 1:
        table["average"] = _average(per_world)
    title = (
        f"Table II: {args.policy} ({args.fdm}, seed {args.seed}, {args.episodes} missions/world)"
    )
    md = table_markdown(table, title)
    (out / "table2.md").write_text(md)
    meta = {"policy": str(args.policy), "fdm": args.fdm, "seed": args.seed, "env": env_kw}
    if args.paired:
        meta["paired"] = True
    (out / "table2.json").write_text(json.dumps({"meta": meta, "table": table}, indent=1))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=MISSION_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / "missions.csv", buf.getvalue())
    print(md)


def _train_logs(args: argparse.Namespace) -> list[Path]:
    """The training runs' eval.csv files for Fig. 7 (``--train-log`` or the policy's own)."""
    if args.train_log:
        return [Path(x) for x in args.train_log.split(",") if x.strip()]
    p = resolve_policy_path(args.policy)
    logs = [p.with_suffix(".eval.csv") if p.suffix == ".npz" else p.parent / "eval.csv"]
    if not logs[0].is_file():
        logs = [p.parent / "eval.csv"]
    return logs


def _run_sweeps(
    runner: Any,
    args: argparse.Namespace,
    env_kw: dict[str, Any],
    memory_steps: list[int],
    out: Path,
) -> None:
    """The altitude (Fig. 8), map scale (Fig. 9) and memory sweeps that were asked for."""
    if args.altitudes:
        altitudes = _floats(args.altitudes, "--altitudes")
        _sweep(runner, args, env_kw, "altitude_m", altitudes, "altitude_sweep", out)
    if args.scale:
        _sweep(
            runner, args, env_kw, "world_scale", _floats(args.scale, "--scale"), "scale_sweep", out
        )
    if args.memory:
        _memory_sweep(runner, args, env_kw, memory_steps, out)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``uav-companion eval``."""
    from fdm.config import make_config

    worlds, memory_steps = _checked_worlds_and_memory(args)
    runner = load_policy(args.policy)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kw = {"preset": args.preset, "fdm": args.fdm, **_env_overrides(args.set)}
    if args.guidance is not None:
        env_kw["obs_goal"] = GUIDANCE_GOALS[args.guidance]
    rows: list[dict[str, Any]] = []
    per_world, flights = _evaluate_worlds(runner, worlds, args, env_kw, rows)
    _write_table2(out, args, env_kw, per_world, rows)
    altitude_m = make_config(
        args.preset, **{k: v for k, v in env_kw.items() if k != "preset"}
    ).altitude_m
    if args.trajectories:
        plot_trajectories(flights, altitude_m, out / "trajectories.png")
    if args.failures:
        plot_failures(flights, altitude_m, out / "failures.png")
    plot_convergence(_train_logs(args), out / "convergence.png")
    _run_sweeps(runner, args, env_kw, memory_steps, out)
    return 0
