"""Companion benchmarks: decision latency, and the 20-mission success table.

    python bench/bench_companion.py latency [--steps 3000] [--policy NAME]
    python bench/bench_companion.py latency --mission missions/delivery.yaml
    python bench/bench_companion.py missions [--n 20] [--speedup 20] [--fdm jsbsim]
                                             [--guidance direct|map|explore]
                                             [--baseline] [--out runs/bench-companion]

``latency`` times the decision core alone (telemetry snapshot -> observation -> policy ->
setpoint) with the paper-size LSTM actor (the shipped policy when there is one, else the
same architecture with random weights); end-to-end latency (telemetry arrival in MAVSDK's
callback -> setpoint handed to MAVSDK) is in every flight's summary.json and is reported
by ``missions``. ``latency --mission FILE`` times the decision core of that mission as ``fly``
builds it (its policy, guidance and onboard map, primed) over a whole flight with no link:
the vehicle flown kinematically on the world's exact beams (:func:`offline_flight`).

``missions`` flies seeded delivery missions in worlds I-IV (n/4 each) through the full
loop -- ``uav-companion fly`` with its child ``uav-companion sim`` (JSBSim vehicle, noisy
GPS and Kalman estimate, MAVLink, MAVSDK) -- and, with ``--baseline``, the endpoint's own
Mission mode on the same missions (straight lines, no avoidance), and prints the table.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mission.schema import DEFAULT_POLICIES  # noqa: E402  (after the path set-up)


def _runner(name: str):
    from uav_errors import UsageError

    try:
        from policy import load_policy

        return load_policy(name), name
    except (ImportError, UsageError):
        import torch

        from policy.checkpoint import export_policy, load_policy
        from policy.networks import Actor
        from policy.numpy_actor import NetConfig

        torch.set_num_threads(1)
        torch.manual_seed(0)
        net = NetConfig()
        actor = Actor(net)
        tmp = Path(tempfile.mkdtemp()) / "random.npz"
        export_policy(tmp, actor.state_dict(), net, {"algo": "random"})
        return load_policy(tmp), f"random paper-size actor ({net.fc1}-{net.fc2}-LSTM{net.rnn})"


def offline_flight(
    mission_path: str | Path,
    *,
    max_steps: int = 2000,
    before_flight: Callable[[], None] | None = None,
) -> tuple[Any, Any, list[float]]:
    """Fly a mission's decision core with no link: (core, last decision, wall s of each step).

    The core is built as ``fly`` builds it (the mission's policy, guidance and onboard map)
    and primed; ``before_flight()`` (when given) runs after priming. Each step's telemetry is
    the exact pose and the world's exact beams at the cruise altitude, along the policy's
    beam directions; the vehicle then moves by the decision's velocity for one control period
    and turns to its heading setpoint. Ends when the core does not say fly (or leg).
    """
    from fdm.geometry import PackedIndex, cast_rays
    from mission.companion import Companion, Telemetry
    from mission.driver import default_limits
    from mission.fly import load_world_for, make_guide
    from mission.geo import resolve_route
    from mission.policies import load_runner
    from mission.schema import load_mission

    m = load_mission(str(mission_path))
    if m.world is None:
        raise SystemExit(f"{mission_path}: the mission names no world to fly over")
    world = load_world_for(m.world)
    route = resolve_route(m, world.origin_lat_deg, world.origin_lon_deg)
    runner, contract = load_runner(m.policy, m)
    core = Companion(m, route, runner, contract, bounds_m=world.bounds_m,
                     guide=make_guide(m, world, route), limits=default_limits(1.0))  # fmt: skip
    pack = PackedIndex.build([(world.obstacle_segments(m.cruise.altitude_m), world.bounds_m)])
    angles = np.asarray(contract.beam_angles_rad, dtype=np.float64)
    period_s = float(contract.control_period_s)

    def beams(n: float, e: float, yaw: float) -> np.ndarray:
        r = cast_rays(pack, 0, np.array([n]), np.array([e]), np.array([yaw]), angles,
                      float(contract.range_max_m))  # fmt: skip
        return np.asarray(r[0])

    (n, e), yaw, t = route.departure_m, 0.0, 0.0
    beams(n, e, yaw)  # this function's own ray caster compiles here, not in the flight
    core.prime()
    if before_flight is not None:
        before_flight()
    core.start(0.0)
    times: list[float] = []
    d = None
    for _ in range(max_steps):
        tel = Telemetry(time_s=t, north_m=n, east_m=e, altitude_m=m.cruise.altitude_m,
                        yaw_rad=yaw, ranges_m=beams(n, e, yaw))  # fmt: skip
        t0 = time.perf_counter()
        d = core.step(tel)
        times.append(time.perf_counter() - t0)
        if d.verdict not in ("fly", "leg"):
            break
        n, e = n + d.velocity_north_m_s * period_s, e + d.velocity_east_m_s * period_s
        yaw, t = d.yaw_cmd_rad, t + period_s
    return core, d, times


def bench_mission_latency(args: argparse.Namespace) -> None:
    core, last, times = offline_flight(args.mission)
    a = np.array(times) * 1e3
    replans = "" if core.guide is None else f", {core.guide.replans} replans"
    print(f"decision core over a whole flight of {args.mission} (no link, exact beams): "
          f"{len(a)} decisions, {last.outcome or last.verdict}{replans}")  # fmt: skip
    print(f"  wall p50 {np.percentile(a, 50):.3f} ms  mean {a.mean():.3f} ms  "
          f"p99 {np.percentile(a, 99):.3f} ms  max {a.max():.3f} ms")  # fmt: skip


def bench_latency(args: argparse.Namespace) -> None:
    if args.mission:
        bench_mission_latency(args)
        return
    from fdm.config import make_config
    from fdm.observation import ObservationContract
    from mission.companion import Companion, Telemetry
    from mission.geo import resolve_route
    from mission.schema import mission_from_dict

    runner, label = _runner(args.policy)
    cfg = make_config("default")
    m = mission_from_dict(
        {
            "name": "bench",
            "departure": {"north_m": 0.0, "east_m": 0.0},
            "destinations": [{"north_m": 5000.0, "east_m": 5000.0}],
            "time_limit_s": 1e6 / 100,
        },
        "bench",
    )
    contract = ObservationContract.from_env_config(cfg)
    core = Companion(m, resolve_route(m, 47.3769, 8.5417), runner, contract)
    core.start(0.0)
    rng = np.random.default_rng(0)
    times: list[float] = []
    cpu: list[float] = []
    for k in range(args.steps):
        tel = Telemetry(
            time_s=float(k),
            north_m=float(rng.uniform(-500, 500)),
            east_m=float(rng.uniform(-500, 500)),
            altitude_m=90.0,
            yaw_rad=float(rng.uniform(-math.pi, math.pi)),
            ranges_m=rng.uniform(0, 120, 9),
        )
        t0, c0 = time.perf_counter(), time.thread_time()
        d = core.step(tel)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        assert d.verdict == "fly", d
    import os

    print(f"decision core latency over {args.steps - 50} steps, policy: {label}")
    for what, vals in (("wall", times), ("thread CPU", cpu)):
        a = np.array(vals[50:]) * 1e3
        print(
            f"  {what:10s} p50 {np.percentile(a, 50):.3f} ms  p99 {np.percentile(a, 99):.3f} ms  "
            f"max {a.max():.3f} ms  (target p99 <= 5 ms)"
        )
    print(f"  load average during the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


# ------------------------------------------------------------------------------ missions


def make_missions(
    n: int, seed: int, kinds: tuple[str, ...] = ("I", "II", "III", "IV")
) -> list[dict]:
    """n delivery missions over ``kinds`` of world in turn: ends 600-1000 m apart."""
    from fdm.cities import sample_mission
    from fdm.geojson import load_world
    from mission.fly import check_route
    from mission.geo import Route, local_to_geodetic
    from uav_errors import UsageError

    out = []
    for i in range(n):
        kind = kinds[i % len(kinds)]
        world_seed = seed + i
        world = load_world(kind, np.random.default_rng(world_seed))
        rng = np.random.default_rng(10_000 + world_seed)
        for _ in range(200):  # the same checks `fly` applies (ground clearance, courtyards)
            dep, dst = sample_mission(
                world, rng, altitude_m=90.0, min_distance_m=600.0, max_distance_m=1000.0,
                clearance_m=20.0,
            )  # fmt: skip
            route = Route((float(dep[0]), float(dep[1])), ((float(dst[0]), float(dst[1])),),
                          world.origin_lat_deg, world.origin_lon_deg)  # fmt: skip
            try:
                check_route(world, route, 90.0, "bench")
                break
            except UsageError:
                continue
        else:
            raise RuntimeError(f"no valid mission found in world {kind} seed {world_seed}")
        lat, lon = local_to_geodetic(float(dep[0]), float(dep[1]), world.origin_lat_deg,
                                     world.origin_lon_deg)  # fmt: skip
        dlat, dlon = local_to_geodetic(float(dst[0]), float(dst[1]), world.origin_lat_deg,
                                       world.origin_lon_deg)  # fmt: skip
        out.append(
            {
                "name": f"bench-{i:02d}-{kind}",
                "world": {"type": kind, "seed": world_seed},
                "departure": {"lat_deg": lat, "lon_deg": lon},
                "destinations": [{"lat_deg": dlat, "lon_deg": dlon}],
                "cruise": {"altitude_m": 90.0, "speed_m_s": 5.0},
                "on_arrival": "land",
                "_distance_m": float(math.dist(dep, dst)),
            }
        )
    return out


def fly_companion(m: dict, out: Path, args: argparse.Namespace) -> dict:
    spec = {k: v for k, v in m.items() if not k.startswith("_")}
    if args.policy:
        spec["policy"] = args.policy
    if args.guidance != "direct":
        spec["guidance"] = args.guidance
    path = out / f"{m['name']}.yaml"
    path.write_text(yaml.safe_dump(spec))
    run_dir = out / m["name"]
    cmd = [sys.executable, "-m", "app.cli", "fly", "--mission", str(path),
           "--out", str(run_dir), "--speedup", str(args.speedup), "--quiet",
           "--timeout", "900"]  # fmt: skip
    if args.fdm:
        cmd += ["--fdm", args.fdm]
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1000)
    wall = time.monotonic() - t0
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        s = {"outcome": "error", "message": (r.stderr or r.stdout).strip()[-200:]}
    s["exit_code"] = r.returncode
    s["wall_s"] = wall
    return s


async def _baseline_async(m: dict, speedup: float, fdm: str | None) -> dict:
    """Fly the endpoint's Mission mode on mission m; outcome from the vehicle's reports."""
    from mavsdk.asyncio.plugins.mission_raw import MissionItem

    from app.child_sim import ChildSim
    from mission.driver import DriverOptions, FlightAbort, VehicleSession, _command, wait_until
    from mission.link import free_udp_port

    port, gcs = free_udp_port(), free_udp_port()
    lat, lon = m["departure"]["lat_deg"], m["departure"]["lon_deg"]
    argv = [sys.executable, "-m", "app.cli", "sim", "--world", m["world"]["type"],
            "--seed", str(m["world"]["seed"]), "--home", f"{lat:.8f},{lon:.8f}",
            "--speedup", f"{speedup:g}", "--companion", f"udpout:127.0.0.1:{port}",
            "--gcs", f"udpout:127.0.0.1:{gcs}"]  # fmt: skip
    if fdm:
        argv += ["--fdm", fdm]
    tmp = Path(tempfile.mkdtemp())
    sim = ChildSim(argv, tmp / "sim.log")
    sim.start()
    outcome, msg = "aborted", ""
    try:
        opt = DriverOptions(connect_url=f"udpin://127.0.0.1:{port}", speedup=speedup,
                            progress=lambda s: None)  # fmt: skip
        async with VehicleSession(f"udpin://127.0.0.1:{port}", opt) as s:
            await wait_until(s, lambda c: c.global_ok and c.home_ok, 60, "health")
            d = m["destinations"][0]

            def item(seq: int, cmd: int, la: float, lo: float, alt: float) -> MissionItem:
                return MissionItem(seq, 6, cmd, 1 if seq == 0 else 0, 1, 0.0, 0.0, 0.0,
                                   float("nan"), int(round(la * 1e7)), int(round(lo * 1e7)),
                                   alt, 0)  # fmt: skip

            items = [item(0, 22, lat, lon, 90.0), item(1, 16, d["lat_deg"], d["lon_deg"], 90.0),
                     item(2, 21, d["lat_deg"], d["lon_deg"], 0.0)]  # fmt: skip
            await _command(s.mission_raw.upload_mission(items), 20, "upload")
            await _command(s.action.arm(), 10, "arm")
            await _command(s.mission_raw.start_mission(), 10, "start the mission")
            budget = (m["_distance_m"] / 5.0 + 200.0) / speedup + 20.0
            try:
                await wait_until(s, lambda c: c.armed and c.in_air, 30, "take off")
                await wait_until(s, lambda c: not c.in_air, budget, "finish the mission")
                outcome = "crash" if s.cache.crashed else "success"
            except FlightAbort as exc:
                outcome, msg = exc.outcome, str(exc)
                if outcome == "aborted" and "timed out" in msg:
                    outcome = "stray"
            if outcome == "success":
                snap = s.snapshot(_route_for(m), speedup)
                goal = _route_for(m).goals_m[0]
                if math.dist((snap.north_m, snap.east_m), goal) > 15.0:
                    outcome = "stray"
    finally:
        sim.stop()
    return {"outcome": outcome, "message": msg}


def _route_for(m: dict):
    from fdm.geojson import load_world
    from mission.geo import resolve_route
    from mission.schema import mission_from_dict

    world = load_world(m["world"]["type"], np.random.default_rng(m["world"]["seed"]))
    mm = mission_from_dict({k: v for k, v in m.items() if not k.startswith("_")}, "bench")
    return resolve_route(mm, world.origin_lat_deg, world.origin_lon_deg)


def _table(title: str, results: list[tuple[dict, dict]]) -> None:
    print(f"\n{title}")
    print(f"{'world':>5} {'n':>3} {'success':>8} {'crash':>6} {'stray':>6} {'aborted':>8}")
    for kind in ("I", "II", "III", "IV", "all"):
        rows = [r for m, r in results if kind == "all" or m["world"]["type"] == kind]
        if not rows:
            continue
        n = len(rows)
        cnt = {k: sum(r["outcome"] == k for r in rows) for k in ("success", "crash", "stray")}
        other = n - sum(cnt.values())
        print(f"{kind:>5} {n:>3} {100 * cnt['success'] / n:7.1f}% {cnt['crash']:>6} "
              f"{cnt['stray']:>6} {other:>8}")  # fmt: skip


def bench_missions(args: argparse.Namespace) -> None:
    from mavsdk import log_subscribe

    from fdm.atomic import atomic_write_text

    log_subscribe(lambda *_a: True)  # MAVSDK's own log would drown the table
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    missions = make_missions(args.n, args.seed)
    comp: list[tuple[dict, dict]] = []
    lat_p99 = []
    for m in missions if not args.baseline_only else []:
        s = fly_companion(m, out, args)
        comp.append((m, s))
        p99 = (s.get("decision_latency") or {}).get("p99_ms")
        if isinstance(p99, float):
            lat_p99.append(p99)
        print(f"{m['name']}: {s['outcome']:8s} {s.get('distance_flown_m', float('nan')):7.0f} m "
              f"flown ({m['_distance_m']:.0f} m straight), wall {s['wall_s']:.0f} s, "
              f"decision p99 {f'{p99:.1f}' if isinstance(p99, float) else '-'} ms  "
              f"{s.get('message', '')[:80]}", flush=True)  # fmt: skip
        # rewritten after every flight: a campaign cut short keeps its rows
        rows = [{"mission": m, "result": r} for m, r in comp]
        atomic_write_text(out / "results.json", json.dumps(rows, indent=1, default=str))
    if comp:
        _table(
            f"companion (policy {args.policy or DEFAULT_POLICIES[args.guidance]}, "
            f"guidance {args.guidance}, speedup {args.speedup})",
            comp,
        )
    if lat_p99:
        print(f"end-to-end decision latency p99 per flight: max {max(lat_p99):.2f} ms, "
              f"median {float(np.median(lat_p99)):.2f} ms")  # fmt: skip
    if args.baseline or args.baseline_only:
        base: list[tuple[dict, dict]] = []
        for m in missions:
            try:
                r = asyncio.run(_baseline_async(m, args.speedup, args.fdm))
            except Exception as exc:  # noqa: BLE001
                r = {"outcome": "aborted", "message": f"{exc.__class__.__name__}: {exc}"}
            base.append((m, r))
            print(f"baseline {m['name']}: {r['outcome']} {r['message'][:80]}", flush=True)
        _table("baseline: the endpoint's Mission mode (straight line)", base)
        rows = [{"mission": m, "result": r} for m, r in base]
        (out / "baseline.json").write_text(json.dumps(rows, indent=1, default=str))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("latency")
    a.add_argument("--steps", type=int, default=3000)
    a.add_argument("--policy", default="fast-rdpg-city")
    a.add_argument("--mission", default=None, help="time this mission's core over a flight")
    b = sub.add_parser("missions")
    b.add_argument("--n", type=int, default=20)
    b.add_argument("--seed", type=int, default=100)
    b.add_argument("--speedup", type=float, default=20.0)
    b.add_argument("--fdm", default="jsbsim")
    b.add_argument("--policy", default=None)
    b.add_argument(
        "--guidance",
        choices=("direct", "map", "explore"),
        default="direct",
        help="the missions' guidance",
    )
    b.add_argument("--baseline", action="store_true", help="also fly the Mission-mode baseline")
    b.add_argument("--baseline-only", action="store_true", help="only the baseline")
    b.add_argument("--out", default="runs/bench-companion")
    args = ap.parse_args()
    {"latency": bench_latency, "missions": bench_missions}[args.cmd](args)


if __name__ == "__main__":
    main()
