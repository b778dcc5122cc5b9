"""Kill and blackout campaigns (issue 15 targets): does the vehicle stay safe on its own?

    python bench/bench_kills.py [--kills 5] [--blackouts 3] [--blackout-s 10]
                                [--speedup 20] [--fdm kinematic] [--seed 0]
                                [--policy NAME] [--guidance explore] [--out runs/bench-kills]

Each trial flies a world IV delivery mission (``bench_companion.make_missions``, ends
600-1000 m apart, 90 m cruise, the default link-loss failsafe ``rtl``) with
``uav-companion fly --connect`` against a ``uav-companion sim`` of its own, and at a
random moment of the navigation (5-80 % of its nominal length, in vehicle seconds) either

- **kill**: SIGKILLs the companion (the vehicle is left to its offboard-loss failsafe), or
- **blackout**: cuts the companion link for ``--blackout-s`` seconds of vehicle time
  (``fly --inject-blackout`` takes wall seconds: ``--blackout-s`` over the speed ratio the
  simulator kept in the trial before; the companion stays alive and watches what the
  failsafe did). The vehicle's offboard-loss timeout
  ``COM_OF_LOSS_T`` runs on the vehicle's clock, as PX4's.

Pick a ``--speedup`` the machine keeps: each trial prints the vehicle-time/wall-time
ratio it got (``x ...``). A trial whose companion never reached the navigation (a
take-off lost to the load) is ``lost``, counted apart from the outcomes.

The outcome is read from the simulator's side, on its ground-station link (pymavlink):
HEARTBEAT (armed, PX4 mode, ``system_status`` EMERGENCY = crashed), GLOBAL_POSITION_INT
and STATUSTEXT, until the vehicle has landed and disarmed, crashed, or ``--watch-s``
seconds of vehicle time have passed (then ``holding`` if it hovers, else ``flying``).
Safe outcomes: ``landed`` and ``holding``. Prints one line per trial and the table;
writes ``results.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

_MAV_STATE_EMERGENCY = 6
_ARMED = 128


@dataclass
class VehicleState:
    """The vehicle as its ground-station link shows it (latest values)."""

    armed: bool = False
    mode: str = "UNKNOWN"
    crashed: bool = False
    crash_text: str = ""
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    relative_alt_m: float = math.nan
    speed_m_s: float = math.nan
    vehicle_time_s: float = math.nan
    max_alt_m: float = 0.0
    modes: list[str] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)


class GroundStation:
    """Reads the simulator's ground-station UDP link on a thread into a VehicleState."""

    def __init__(self, port: int) -> None:
        """Bind ``udpin:0.0.0.0:port``; :meth:`start` begins reading."""
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        from mission.driver import is_crash_statustext, px4_mode_name

        self.link = mavutil.mavlink_connection(f"udpin:0.0.0.0:{port}", dialect="common")
        self.state = VehicleState()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._mode_name = px4_mode_name
        self._is_crash = is_crash_statustext

    def start(self) -> GroundStation:
        """Start the reader thread."""
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop reading and close the socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.link.close()

    def _run(self) -> None:
        s = self.state
        while not self._stop.is_set():
            m = self.link.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                s.armed = bool(m.base_mode & _ARMED)
                mode = self._mode_name(m.base_mode, m.custom_mode)
                s.mode = mode or f"custom {m.custom_mode:#x}"
                if not s.modes or s.modes[-1] != s.mode:
                    s.modes.append(s.mode)
                if m.system_status == _MAV_STATE_EMERGENCY and not s.crashed:
                    s.crashed, s.crash_text = True, s.crash_text or "status EMERGENCY"
            elif kind == "GLOBAL_POSITION_INT":
                s.lat_deg, s.lon_deg = m.lat * 1e-7, m.lon * 1e-7
                s.relative_alt_m = m.relative_alt * 1e-3
                s.speed_m_s = math.hypot(m.vx, m.vy) * 0.01
                s.vehicle_time_s = m.time_boot_ms * 1e-3
                s.max_alt_m = max(s.max_alt_m, s.relative_alt_m)
            elif kind == "STATUSTEXT":
                text = str(m.text)
                s.texts.append(text)
                if self._is_crash(text) and not s.crashed:
                    s.crashed, s.crash_text = True, text


@dataclass
class Trial:
    """One kill or blackout and what the vehicle did."""

    kind: str
    mission: str
    #: when the kill or blackout came, in vehicle seconds after the navigation began
    at_s: float
    outcome: str = "error"
    detail: str = ""
    landed_from_home_m: float = math.nan
    modes_after: list[str] = field(default_factory=list)
    companion_outcome: str = ""
    companion_message: str = ""
    wall_s: float = 0.0
    #: vehicle seconds per wall second from the navigation's start to the trial's end
    ratio: float = math.nan
    #: a blackout's wall seconds (``fly --inject-blackout`` runs on the wall clock: the
    #: vehicle seconds asked for over the speed ratio of the trial before) and, estimated
    #: with this trial's ratio, its vehicle seconds
    blackout_wall_s: float = math.nan
    blackout_vehicle_s: float = math.nan


def classify(st: VehicleState, moving_m_s: float = 0.5) -> str:
    """crash / landed / holding / flying from the vehicle's last reports."""
    if st.crashed:
        return "crash"
    if not st.armed and st.relative_alt_m < 1.0:
        return "landed"
    return "holding" if st.speed_m_s < moving_m_s else "flying"


def _fly_cmd(path: Path, out: Path, port: int, args: argparse.Namespace) -> list[str]:
    return [sys.executable, "-m", "app.cli", "fly", "--mission", str(path), "--out", str(out),
            "--connect", f"udpin://0.0.0.0:{port}", "--speedup", f"{args.speedup:g}",
            "--timeout", "600"]  # fmt: skip


def _write_mission(m: dict, run_dir: Path, args: argparse.Namespace) -> tuple[Path, dict]:
    """The trial's mission file (RTL on link loss, the policy override); path and spec."""
    run_dir.mkdir(parents=True, exist_ok=True)
    spec = {k: v for k, v in m.items() if not k.startswith("_")}
    spec["on_fault"] = {"link_loss": "rtl"}  # the default, said out loud
    if args.policy:
        spec["policy"] = args.policy
    spec["guidance"] = args.guidance
    path = run_dir / "mission.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path, spec


def _navigating(fly: subprocess.Popen[str], log: Any, timeout_s: float) -> bool:
    """Copy ``fly``'s output to ``log`` until its first "to go" line; False if none came."""
    assert fly.stdout is not None
    end = time.monotonic() + timeout_s
    for line in fly.stdout:
        log.write(line)
        if "to go" in line:
            return True
        if time.monotonic() > end:
            break
    return False


def _kill_at(
    fly: subprocess.Popen[str], gcs: GroundStation, nav_vehicle_s: float, at_s: float
) -> None:
    """SIGKILL ``fly`` ``at_s`` vehicle seconds after navigation began (or when it stopped)."""
    wait_end = time.monotonic() + at_s + 120.0  # a vehicle clock that stopped
    while time.monotonic() < wait_end and fly.poll() is None:
        if gcs.state.vehicle_time_s - nav_vehicle_s >= at_s:
            break
        time.sleep(0.02)
    fly.kill()


def _watch(st: VehicleState, modes_before: int, deadline: float) -> None:
    """Wait until the vehicle crashed, or landed after the event, or the deadline."""
    while time.monotonic() < deadline:
        landed = not st.armed and st.relative_alt_m < 1.0
        if st.crashed or (landed and st.modes[modes_before:]):
            break
        time.sleep(0.1)


def _record_outcome(
    trial: Trial,
    st: VehicleState,
    nav: tuple[float, float, int],
    dep: dict,
) -> None:
    """Record what the vehicle did after the event.

    ``nav``: the vehicle clock, the wall clock and the number of modes seen when
    navigation began.
    """
    from mission.geo import geodetic_to_local

    nav_vehicle_s, nav_wall_s0, modes_before = nav
    trial.outcome = classify(st)
    span_wall_s = time.monotonic() - nav_wall_s0
    if span_wall_s > 0 and math.isfinite(nav_vehicle_s):
        trial.ratio = round((st.vehicle_time_s - nav_vehicle_s) / span_wall_s, 2)
        if trial.kind == "blackout":
            trial.blackout_vehicle_s = round(trial.blackout_wall_s * trial.ratio, 1)
    trial.modes_after = st.modes[modes_before:]
    if trial.outcome == "crash":
        trial.detail = st.crash_text
    if trial.outcome == "landed" and math.isfinite(st.lat_deg):
        n, e = geodetic_to_local(st.lat_deg, st.lon_deg, dep["lat_deg"], dep["lon_deg"])
        trial.landed_from_home_m = round(math.hypot(n, e), 1)


def _companion_verdict(
    trial: Trial, fly: subprocess.Popen[str], drain: threading.Thread, run_dir: Path
) -> None:
    """After a blackout: ``fly``'s own outcome and message from its summary."""
    try:
        fly.wait(60)
    except subprocess.TimeoutExpired:
        fly.kill()
    drain.join(5)
    try:
        s = json.loads((run_dir / "fly" / "summary.json").read_text())
        trial.companion_outcome, trial.companion_message = s["outcome"], s["message"]
    except (OSError, ValueError, KeyError):
        trial.companion_outcome = "no summary"


def run_trial(
    kind: str,
    m: dict,
    run_dir: Path,
    args: argparse.Namespace,
    rng: np.random.Generator,
    ratio: float,
) -> Trial:
    """Fly ``m``, kill the companion or black the link out at a random time, watch.

    The kill waits for its moment on the vehicle's clock (the ground-station link's
    ``time_boot_ms``); a blackout's delay and length are wall seconds for ``fly``, so
    they are the vehicle seconds over ``ratio``, the speed the simulator kept last.
    """
    from app.child_sim import ChildSim, sim_argv
    from mission.link import free_udp_port

    path, spec = _write_mission(m, run_dir, args)
    nav_s = m["_distance_m"] / spec["cruise"]["speed_m_s"]
    at_s = float(rng.uniform(0.05, 0.8) * nav_s)  # vehicle seconds after navigation begins
    trial = Trial(kind, m["name"], round(at_s, 1))
    port, gcs_port = free_udp_port(), free_udp_port()
    dep = m["departure"]
    home = f"{dep['lat_deg']:.8f},{dep['lon_deg']:.8f}"
    w = m["world"]
    argv = sim_argv(w["type"], w["seed"], None, home, args.speedup, port, gcs_port,
                    run_dir / "vehicle.tlog", args.fdm)  # fmt: skip
    t0 = time.monotonic()
    gcs = GroundStation(gcs_port).start()
    sim = ChildSim(argv, run_dir / "sim.log")
    fly: subprocess.Popen[str] | None = None
    try:
        sim.start()
        cmd = _fly_cmd(path, run_dir / "fly", port, args)
        if kind == "blackout":
            trial.blackout_wall_s = round(args.blackout_s / ratio, 2)
            delay_wall_s = round(at_s / ratio, 2)
            cmd += ["--inject-blackout", f"navigating:{trial.blackout_wall_s:g}@{delay_wall_s:g}"]
        log = (run_dir / "fly.log").open("w")
        fly = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               cwd=ROOT)  # fmt: skip
        if not _navigating(fly, log, 180):
            fly.kill()
            trial.outcome = "lost"
            trial.detail = "the companion never started navigating (see fly.log)"
            return trial
        nav = (gcs.state.vehicle_time_s, time.monotonic(), len(gcs.state.modes))
        drain = threading.Thread(target=lambda: log.writelines(fly.stdout), daemon=True)  # type: ignore[arg-type]
        drain.start()
        if kind == "kill":
            _kill_at(fly, gcs, nav[0], at_s)
        _watch(gcs.state, nav[2], time.monotonic() + args.watch_s / args.speedup + 30.0)
        _record_outcome(trial, gcs.state, nav, dep)
        if kind == "blackout":
            _companion_verdict(trial, fly, drain, run_dir)
        log.close()
        return trial
    finally:
        if fly is not None and fly.poll() is None:
            fly.send_signal(signal.SIGKILL)
        sim.stop()
        gcs.close()
        trial.wall_s = round(time.monotonic() - t0, 1)


def main() -> None:
    """Run the campaign and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--blackouts", type=int, default=3)
    ap.add_argument("--blackout-s", type=float, default=10.0, help="vehicle seconds")
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--fdm", choices=("kinematic", "jsbsim"), default="kinematic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--policy", help="override the missions' policy (default: the guidance's shipped actor)"
    )
    ap.add_argument(
        "--guidance", default="explore", choices=("direct", "map", "explore"),
        help="the missions' guidance (default explore, as the shipped missions fly)",
    )  # fmt: skip
    ap.add_argument("--watch-s", type=float, default=900.0, help="vehicle seconds to watch")
    ap.add_argument("--out", default="runs/bench-kills")
    args = ap.parse_args()
    from bench_companion import make_missions

    from fdm.atomic import atomic_write_text

    rng = np.random.default_rng(args.seed)
    # alternate the two kinds, so that a campaign cut short still has some of each
    n_pairs = min(args.kills, args.blackouts)
    kinds = ["kill", "blackout"] * n_pairs
    kinds += ["kill"] * (args.kills - n_pairs) + ["blackout"] * (args.blackouts - n_pairs)
    missions = make_missions(len(kinds), args.seed, kinds=("IV",))
    out = Path(args.out)
    trials: list[Trial] = []
    ratio = args.speedup  # the speed the simulator kept in the last trial
    for i, (kind, m) in enumerate(zip(kinds, missions, strict=True)):
        t = run_trial(kind, m, out / f"{i:02d}-{kind}-{m['name']}", args, rng, ratio)
        trials.append(t)
        if math.isfinite(t.ratio) and t.ratio > 0.1:
            ratio = min(t.ratio, args.speedup)
        d_home = t.landed_from_home_m
        where = "" if math.isnan(d_home) else f"{d_home:.0f} m from home "
        black = f"{t.blackout_vehicle_s:g} s " if kind == "blackout" else ""
        print(f"{i:2d} {kind:8s} {m['name']:14s} {black}at {t.at_s:5.1f} s: {t.outcome:8s} "
              f"modes {'>'.join(t.modes_after) or '-'}  {where}{t.detail} "
              f"{t.companion_outcome} ({t.wall_s:.0f} s, x{t.ratio:g})", flush=True)  # fmt: skip
        out.mkdir(parents=True, exist_ok=True)  # after every trial: a cut campaign keeps its rows
        atomic_write_text(out / "results.json", json.dumps([asdict(t) for t in trials], indent=2))
    print(f"\n{'':9s} {'n':>3s} {'landed':>7s} {'holding':>8s} {'flying':>7s} {'crash':>6s} "
          f"{'error':>6s} {'lost':>5s}")  # fmt: skip
    for kind in ("kill", "blackout"):
        ts = [t for t in trials if t.kind == kind]
        if ts:
            c = {k: sum(t.outcome == k for t in ts) for k in
                 ("landed", "holding", "flying", "crash", "error", "lost")}  # fmt: skip
            print(f"{kind:9s} {len(ts):3d} {c['landed']:7d} {c['holding']:8d} {c['flying']:7d} "
                  f"{c['crash']:6d} {c['error']:6d} {c['lost']:5d}")  # fmt: skip
    print(
        f"speed-up {args.speedup:g}, fdm {args.fdm}, seed {args.seed}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )


if __name__ == "__main__":
    main()
