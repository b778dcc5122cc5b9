"""Fault campaign: fly N missions under each fault through the full loop, tabulate outcomes.

::

    python bench/bench_faults.py [--n 20] [--faults wind,gps,rangefinder] [--speedup 10]
                                 [--fdm kinematic] [--guidance explore] [--policy NAME] [--seed 0]
                                 [--out runs/bench-faults]
                                 [--sim-param CP_DIST=4 ...]

For each fault and each of N missions (world IV, departure and destination drawn from
``--seed``) it starts ``uav-companion sim`` itself with a ground-station link this script
drives (pymavlink), and ``uav-companion fly --connect`` for the companion. Once the
companion flies its mission (the vehicle in Offboard), after a random delay it injects:

* ``wind``: PARAM_SET ``SIM_WIND_SPD`` 8 m/s from a random direction and
  ``SIM_WIND_TURB`` 2.5 m/s (moderate turbulence's horizontal standard deviation at the
  40 m cruise height, MIL-F-8785C: :data:`autopilot.wind.TURBULENCE_SIGMA_M_S`);
* ``gps``: MAV_CMD_INJECT_FAILURE GPS off, and GPS ok 10 s (sim time) later;
* ``rangefinder``: MAV_CMD_INJECT_FAILURE distance sensor off, for good;
* ``none``: nothing (the baseline of the same missions).

The simulator starts with ``SYS_FAILURE_EN`` 1. A flight counts as a **crash** when the
companion's outcome is ``crash`` or the vehicle reported one (MAV_STATE_EMERGENCY or a
crash STATUSTEXT), **success** when the companion reached every destination, otherwise a
**safe abort**. The table names the failsafe that acted: the vehicle's ``Failsafe: ...``
STATUSTEXT, else the companion's own abort message. After an abort the simulator runs on
until the vehicle has landed and disarmed (or crashed, or 240 s of sim time passed), so a
failsafe that lands on a roof counts. Missions end holding at the destination
(``on_arrival: hold``) to keep the campaign short.

Flights run mission by mission, every fault in turn (a campaign cut short still covers
each fault), and ``results.json`` is rewritten after each. Each line ends with the flight's
wall seconds and the vehicle-time/wall-time ratio over it (the simulator's start included):
below ``--speedup`` the machine did not keep up.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FAULTS = ("wind", "gps", "rangefinder", "none")
DEFAULT_FAULTS = ("wind", "gps", "rangefinder")
WORLD_SEED = 1
CRUISE_ALT_M = 40.0
GPS_LOSS_S = 10.0
#: how long (sim s) the vehicle's failsafe may take to land after the companion gave up
AFTER_ABORT_SIM_S = 240.0


@dataclass
class Observation:
    """What the ground station saw of one flight."""

    texts: list[str] = field(default_factory=list)
    crashed: bool = False
    offboard_since: float | None = None
    injected_at_s: float | None = None
    injected: str = ""
    acks: list[int] = field(default_factory=list)
    armed: bool = False
    sim_s: float = 0.0  # the vehicle's clock (time_boot_ms of its telemetry)


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_mission(
    path: Path, world: Any, rng: np.random.Generator, index: int, guidance: str = "explore",
    policy: str | None = None,
) -> str:
    """A world-IV mission of 300-500 m between points free down to the ground.

    Returns its departure as ``LAT,LON`` (the simulator's ``--home``).
    """
    from fdm.cities import sample_mission
    from fdm.frames import local_to_geodetic

    dep, dst = sample_mission(
        world, rng, altitude_m=0.0, min_distance_m=300.0, max_distance_m=500.0,
        clearance_m=15.0,
    )  # fmt: skip
    policy_line = f"policy: {policy}\n" if policy else ""  # none: the guidance's shipped actor
    lat0, lon0 = world.origin_lat_deg, world.origin_lon_deg
    d_lat, d_lon = local_to_geodetic(float(dep[0]), float(dep[1]), lat0, lon0)
    g_lat, g_lon = local_to_geodetic(float(dst[0]), float(dst[1]), lat0, lon0)
    path.write_text(
        f"name: fault-{index}\n"
        f"world: {{type: IV, seed: {WORLD_SEED}}}\n"
        f"departure: {{lat_deg: {d_lat:.8f}, lon_deg: {d_lon:.8f}}}\n"
        f"destinations:\n  - {{lat_deg: {g_lat:.8f}, lon_deg: {g_lon:.8f}}}\n"
        f"cruise: {{altitude_m: {CRUISE_ALT_M}, speed_m_s: 5.0}}\n"
        "acceptance_radius_m: 15.0\n"
        f"{policy_line}"
        f"guidance: {guidance}\n"
        "on_arrival: hold\n"
        "time_limit_s: 600\n"
    )
    return f"{d_lat:.8f},{d_lon:.8f}"


def ground_station(
    port: int, fault: str, speedup: float, rng: np.random.Generator, stop: threading.Event,
    obs: Observation,
) -> None:  # fmt: skip
    """Listen on the sim's GCS link, heartbeat, and inject ``fault`` at a random time."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink

    from mission.driver import is_crash_statustext

    del speedup  # every time here is vehicle time (the simulator may run late)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190, dialect="common")  # fmt: skip
    delay_s = float(rng.uniform(5.0, 30.0))  # sim seconds into the navigation
    wind_from = float(rng.uniform(0.0, 360.0))
    restore_at: float | None = None
    next_hb = 0.0
    offboard = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_hb and conn.target_system:
                conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, 0)  # fmt: skip
                next_hb = now + 1.0
            msg = conn.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            kind = msg.get_type()
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None and msg.get_srcSystem() == 1:
                obs.sim_s = max(obs.sim_s, boot_ms / 1000.0)
            if kind == "STATUSTEXT":
                obs.texts.append(msg.text)
                if is_crash_statustext(msg.text):
                    obs.crashed = True
            elif kind == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_INJECT_FAILURE:
                obs.acks.append(msg.result)
            elif kind == "HEARTBEAT" and msg.get_srcSystem() == 1:
                if msg.system_status == mavlink.MAV_STATE_EMERGENCY:
                    obs.crashed = True
                obs.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                main = (msg.custom_mode >> 16) & 0xFF
                if main == offboard[1] and obs.offboard_since is None:
                    obs.offboard_since = obs.sim_s
            t0 = obs.offboard_since  # times in vehicle seconds: a late simulator stays exact
            if t0 is not None and obs.injected_at_s is None and obs.sim_s - t0 >= delay_s:
                obs.injected_at_s = obs.sim_s
                _inject(conn, fault, wind_from)
                obs.injected = fault
                if fault == "gps":
                    restore_at = obs.sim_s + GPS_LOSS_S
            if restore_at is not None and obs.sim_s >= restore_at:
                conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0,
                                           mavlink.FAILURE_UNIT_SENSOR_GPS,
                                           mavlink.FAILURE_TYPE_OK, 0, 0, 0, 0, 0)  # fmt: skip
                restore_at = None
    finally:
        conn.close()


def _inject(conn: object, fault: str, wind_from_deg: float) -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from autopilot.wind import TURBULENCE_SIGMA_M_S

    mav = conn.mav  # type: ignore[attr-defined]
    real = mavlink.MAV_PARAM_TYPE_REAL32
    if fault == "none":
        return
    if fault == "wind":
        mav.param_set_send(1, 1, b"SIM_WIND_DIR", wind_from_deg, real)
        turb = TURBULENCE_SIGMA_M_S["moderate"]
        mav.param_set_send(1, 1, b"SIM_WIND_TURB", turb, real)
        mav.param_set_send(1, 1, b"SIM_WIND_SPD", 8.0, real)
        return
    unit = {"gps": mavlink.FAILURE_UNIT_SENSOR_GPS,
            "rangefinder": mavlink.FAILURE_UNIT_SENSOR_DISTANCE_SENSOR}[fault]  # fmt: skip
    mav.command_long_send(1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0, unit,
                          mavlink.FAILURE_TYPE_OFF, 0, 0, 0, 0, 0)  # fmt: skip


def fly_one(
    mission: Path, home: str, fault: str, args: argparse.Namespace, out: Path,
    rng: np.random.Generator,
) -> dict[str, object]:  # fmt: skip
    """One flight: sim + ground station + fly; returns its row."""
    py = sys.executable
    comp, gcs = _free_port(), _free_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    sim_cmd = [
        py, "-m", "app.cli", "sim", "--world", "IV", "--seed", str(WORLD_SEED),
        "--home", home, "--fdm", args.fdm, "--speedup", f"{args.speedup:g}",
        "--companion", f"udpout:127.0.0.1:{comp}", "--gcs", f"udpout:127.0.0.1:{gcs}",
        "--tlog", str(out / "vehicle.tlog"), "--param", "SYS_FAILURE_EN=1",
    ]  # fmt: skip
    for extra in args.sim_param:
        sim_cmd += ["--param", extra]
    obs = Observation()
    stop = threading.Event()
    gs = threading.Thread(target=ground_station, args=(gcs, fault, args.speedup, rng, stop, obs),
                          daemon=True)  # fmt: skip
    gs.start()
    with open(out / "sim.log", "w") as sim_log:
        sim = subprocess.Popen(sim_cmd, stdout=sim_log, stderr=subprocess.STDOUT, env=env,
                               stdin=subprocess.DEVNULL)  # fmt: skip
        try:
            _wait_ready(out / "sim.log", sim, 120.0)
            fly_cmd = [
                py, "-m", "app.cli", "fly", "--mission", str(mission),
                "--connect", f"udpin://127.0.0.1:{comp}", "--speedup", f"{args.speedup:g}",
                "--out", str(out / "fly"), "--quiet", "--timeout", str(args.timeout),
            ]  # fmt: skip
            with open(out / "fly.log", "w") as fly_log:
                done = subprocess.run(
                    fly_cmd, stdout=fly_log, stderr=subprocess.STDOUT, env=env,
                    stdin=subprocess.DEVNULL, timeout=args.timeout + 60,
                )  # fmt: skip
                rc = done.returncode
            # after an abort the vehicle's failsafe still flies: see it land (or crash)
            summary = out / "fly" / "summary.json"
            if not (summary.exists() and json.loads(summary.read_text()).get("success")):
                end_sim_s = obs.sim_s + AFTER_ABORT_SIM_S
                deadline = time.monotonic() + 3.0 * AFTER_ABORT_SIM_S / args.speedup
                while obs.armed and not obs.crashed and obs.sim_s < end_sim_s:
                    if time.monotonic() > deadline:
                        break
                    time.sleep(0.2)
        finally:
            stop.set()
            sim.terminate()
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                sim.kill()
            gs.join(5)
    return classify(out / "fly" / "summary.json", tlog_facts(out / "vehicle.tlog", obs), rc)


def tlog_facts(path: Path, obs: Observation) -> Observation:
    """Add what the vehicle sent (its .tlog) to the ground station's view.

    At a high ``--speedup`` the telemetry outruns this script's UDP socket, so a STATUSTEXT
    seen live may be missing; the vehicle's own log has every message it sent.
    """
    from pymavlink import mavutil

    from mission.driver import is_crash_statustext

    if not path.exists():
        return obs
    log = mavutil.mavlink_connection(str(path), dialect="common")
    texts: list[str] = []
    try:
        while (msg := log.recv_match(type=["STATUSTEXT", "HEARTBEAT"])) is not None:
            if msg.get_type() == "STATUSTEXT":
                if not texts or texts[-1] != msg.text:  # one copy per link
                    texts.append(msg.text)
                obs.crashed = obs.crashed or is_crash_statustext(msg.text)
            elif msg.get_srcSystem() == 1 and msg.system_status == 6:  # MAV_STATE_EMERGENCY
                obs.crashed = True
    finally:
        log.close()
    obs.texts = texts
    return obs


def _wait_ready(log: Path, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if "READY" in log.read_text():
            return
        if proc.poll() is not None:
            raise RuntimeError(f"sim exited {proc.returncode}: {log.read_text()[-500:]}")
        time.sleep(0.2)
    raise RuntimeError("sim not READY in time")


def classify(summary_path: Path, obs: Observation, rc: int) -> dict[str, object]:
    """success / safe abort / crash and the failsafe that acted, from summary + GCS view."""
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    outcome = str(summary.get("outcome", "no summary"))
    if outcome == "crash" or obs.crashed:
        verdict = "crash"
    elif summary.get("success"):
        verdict = "success"
    else:
        verdict = "safe abort"
    vehicle_fs = [t for t in obs.texts if t.startswith("Failsafe:")]
    acted = vehicle_fs[0] if vehicle_fs else ""
    if not acted and verdict != "success":
        acted = f"companion: {summary.get('message', outcome)}"
    return {
        "verdict": verdict, "outcome": outcome, "failsafe": acted[:90], "rc": rc,
        "injected": bool(obs.injected), "inject_acks": obs.acks,
        "flight_time_s": summary.get("flight_time_s"), "sim_s": round(obs.sim_s, 1),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the campaign; prints the table, writes results.json under ``--out``."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="missions per fault (default 20)")
    ap.add_argument(
        "--faults", default=",".join(DEFAULT_FAULTS), help="comma list of " + ",".join(FAULTS)
    )
    ap.add_argument("--speedup", type=float, default=10.0, help="sim speedup (default 10)")
    ap.add_argument("--fdm", default="kinematic", choices=("kinematic", "jsbsim"))
    ap.add_argument(
        "--guidance", default="explore", choices=("direct", "map", "explore"),
        help="the missions' guidance (default explore, as the shipped missions fly)",
    )  # fmt: skip
    ap.add_argument(
        "--policy", default=None,
        help="the missions' policy (default: the shipped actor for the guidance)",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=0, help="missions and injection times")
    ap.add_argument("--timeout", type=float, default=300.0, help="wall limit per flight (s)")
    ap.add_argument("--out", default="runs/bench-faults", help="output folder")
    ap.add_argument(
        "--sim-param", action="append", default=[], metavar="NAME=VALUE",
        help="extra vehicle parameter at start (repeatable), e.g. CP_DIST=4",
    )  # fmt: skip
    args = ap.parse_args(argv)
    faults = [f.strip() for f in args.faults.split(",") if f.strip()]
    bad = [f for f in faults if f not in FAULTS]
    if bad or args.n < 1 or not (math.isfinite(args.speedup) and args.speedup > 0):
        print(f"bench_faults: --faults from {','.join(FAULTS)}, --n >= 1, --speedup > 0",
              file=sys.stderr)  # fmt: skip
        return 2
    from fdm.atomic import atomic_write_text
    from fdm.geojson import load_world

    world = load_world("IV", np.random.default_rng(WORLD_SEED))
    out_root = Path(args.out)
    out_root.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, object]] = []
    rngs = {fault: np.random.default_rng([args.seed, FAULTS.index(fault)]) for fault in faults}
    # mission by mission, every fault in turn: a campaign cut short still covers each fault
    for i in range(args.n):
        for fault in faults:
            rng = rngs[fault]
            out = out_root / f"{fault}-{i:02d}"
            out.mkdir(parents=True, exist_ok=True)
            mission = out / "mission.yaml"
            mrng = np.random.default_rng([args.seed, i])  # the same missions for every fault
            home = write_mission(mission, world, mrng, i, args.guidance, args.policy)
            t0 = time.monotonic()
            try:
                row = fly_one(mission, home, fault, args, out, rng)
            except Exception as exc:  # noqa: BLE001 - one broken run must not stop the campaign
                row = {"verdict": "error", "failsafe": f"{exc!r}"[:90]}
            wall_s = time.monotonic() - t0
            row.update(fault=fault, mission=i, wall_s=round(wall_s, 1))
            rows.append(row)
            ratio = float(row.get("sim_s") or 0.0) / max(wall_s, 1e-6)  # type: ignore[arg-type]
            print(f"{fault:<12} #{i:02d} {row['verdict']:<11} {row.get('failsafe', '')} "
                  f"({wall_s:.0f} s, x{ratio:.1f})", flush=True)  # fmt: skip
            atomic_write_text(out_root / "results.json", json.dumps(rows, indent=1))
    print_table(rows, faults)
    return 0


def print_table(rows: list[dict[str, object]], faults: list[str]) -> None:
    """Success / safe abort / crash per fault, and the failsafes that acted."""
    print(f"\n{'fault':<12} {'n':>3} {'success':>8} {'safe abort':>11} {'crash':>6} {'error':>6}"
          "  failsafes that acted")  # fmt: skip
    for fault in faults:
        mine = [r for r in rows if r["fault"] == fault]
        c = Counter(str(r["verdict"]) for r in mine)
        acted = Counter(str(r.get("failsafe", "")) for r in mine if r.get("failsafe"))
        acted_text = "; ".join(f"{k} x{v}" for k, v in acted.most_common(3))
        print(f"{fault:<12} {len(mine):>3} {c['success']:>8} {c['safe abort']:>11} "
              f"{c['crash']:>6} {c['error']:>6}  {acted_text}")  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
