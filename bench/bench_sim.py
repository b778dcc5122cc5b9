"""Benchmarks of the SITL endpoint (issue 5).

1. ``--headless``: simulated seconds per wall second of the SITL loop with no links,
   flying offboard velocity setpoints (JSBSim and kinematic vehicles).
2. ``--cpu``: CPU share of ``uav-companion sim --speedup 1`` (JSBSim, a child process) while a
   companion (this script, pymavlink) flies it in offboard, with the nine range finders at
   20 Hz and position/attitude at 50 Hz; also the message rates the companion receives.

    python bench/bench_sim.py            # both, ~1 minute
    python bench/bench_sim.py --headless --sim-s 60
    python bench/bench_sim.py --cpu --window-s 10

Measured on the 2-vCPU dev machine (shared with other jobs), 2026-12-13:
  headless jsbsim 52-56x, kinematic 52-81x real time (``--headless --sim-s 30``, 3 passes);
  endpoint CPU at speedup 1, JSBSim, offboard: 5.8 % and 7.8 % of one core (2 passes), receiving
  DISTANCE_SENSOR 180/s (9 x 20 Hz), GLOBAL_POSITION_INT / ATTITUDE / LOCAL_POSITION_NED
  50/s each, OBSTACLE_DISTANCE 10/s, HEARTBEAT 1/s (``--cpu --window-s 10``).
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

NAN = math.nan


def _wire(peer: mavlink.MAVLink, msg):
    parser = mavlink.MAVLink(None, 0, 0)
    return parser.parse_buffer(msg.pack(peer))[0]


def headless(fdm: str, sim_s: float) -> float:
    """Sim seconds per wall second while flying a velocity circle in offboard."""
    from autopilot.protocol import Clock
    from autopilot.sitl import Sitl, SitlConfig

    cfg = SitlConfig(fdm=fdm, speedup=0.0, links=(), status_interval_s=0.0, seed=7)
    peer = mavlink.MAVLink(None, 1, 195)
    with Sitl(cfg) as sitl:
        ep = sitl.endpoint
        assert ep is not None
        while ep.prearm_failure() is not None:
            sitl.step()

        def send(msg) -> None:
            ep.handle(_wire(peer, msg), 0, Clock(sitl.status.sim_s, sitl.status.wall_s))

        send(peer.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6))
        send(peer.command_long_encode(1, 1, 22, 0, *[NAN] * 6, 20.0))
        while sitl.vehicle.state.altitude_m < 19.0:
            sitl.step()

        def setpoint(t: float):
            psi = 0.3 * t
            return peer.set_position_target_local_ned_encode(
                0,
                1,
                1,
                1,
                0x09C7,
                0,
                0,
                0,
                1.5 * math.cos(psi),
                1.5 * math.sin(psi),
                0,
                0,
                0,
                0,
                psi,
                0,
            )

        send(setpoint(0.0))
        send(peer.command_long_encode(1, 1, 176, 0, 129, 6, 0, *[NAN] * 4))
        t0_sim, t0 = sitl.status.sim_s, time.perf_counter()
        while sitl.status.sim_s - t0_sim < sim_s:
            send(setpoint(sitl.status.sim_s))
            sitl.step()
        wall = time.perf_counter() - t0
        assert ep.mode.name == "OFFBOARD" and ep.armed and not ep.crashed, (ep.mode, ep.crashed)
        assert (
            sitl.snapshot is not None and sitl.snapshot.nearest_obstacle_m < 100.0
        )  # walls around: rays do work
        return (sitl.status.sim_s - t0_sim) / wall


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu(window_s: float) -> tuple[float, dict[str, float]]:
    """CPU fraction of one core used by the sim child, and received message rates (Hz)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.01)
    port = sock.getsockname()[1]
    tlog = tempfile.NamedTemporaryFile(suffix=".tlog", delete=False).name
    cmd = [sys.executable, "-m", "app.cli", "sim", "--fdm", "jsbsim", "--speedup", "1",
           "--gcs", "none", "--companion", f"udpout:127.0.0.1:{port}", "--tlog", tlog]  # fmt: skip
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines: list[str] = []
    out = child.stdout
    assert out is not None
    threading.Thread(target=lambda: lines.extend(out), daemon=True).start()
    peer = mavlink.MAVLink(None, 1, 195)
    addr: Any = None
    counts: collections.Counter[str] = collections.Counter()
    last: dict[str, Any] = {}  # the last message of each type

    def pump(duration_s: float, every=None) -> None:
        nonlocal addr
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            if every is not None:
                every()
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in peer.parse_buffer(data) or []:
                counts[m.get_type()] += 1
                last[m.get_type()] = m

    def send(msg) -> None:
        sock.sendto(msg.pack(peer), addr)

    try:
        deadline = time.monotonic() + 60
        while "SYS_STATUS" not in last or not (
            last["SYS_STATUS"].onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
        ):
            pump(0.2)
            if time.monotonic() > deadline:
                raise RuntimeError("sim never became armable")
        send(peer.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6))
        pump(0.2)
        send(peer.command_long_encode(1, 1, 22, 0, *[NAN] * 6, 15.0))
        nxt = [0.0]

        def stream() -> None:
            if time.monotonic() >= nxt[0]:
                nxt[0] = time.monotonic() + 0.05
                send(peer.set_position_target_local_ned_encode(
                    0, 1, 1, 1, 0x09C7, 0, 0, 0, 1.0, 0.5, 0, 0, 0, 0, 0.5, 0))  # fmt: skip

        while (
            last.get("GLOBAL_POSITION_INT") is None
            or last["GLOBAL_POSITION_INT"].relative_alt < 14000
        ):
            pump(0.2)
            if time.monotonic() > deadline + 60:
                raise RuntimeError("takeoff did not finish")
        stream()
        send(peer.command_long_encode(1, 1, 176, 0, 129, 6, 0, *[NAN] * 4))
        pump(1.0, stream)
        counts.clear()
        c0, w0 = _cpu_s(child.pid), time.monotonic()
        pump(window_s, stream)
        c1, w1 = _cpu_s(child.pid), time.monotonic()
        hb = last["HEARTBEAT"]
        assert hb.custom_mode == 6 << 16, "not in offboard during the window"
        rates = {k: v / (w1 - w0) for k, v in counts.items()}
        return (c1 - c0) / (w1 - w0), rates
    finally:
        child.terminate()
        child.wait(10)
        sock.close()
        os.unlink(tlog)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--headless", action="store_true")
    ap.add_argument("--cpu", action="store_true")
    ap.add_argument("--sim-s", type=float, default=60.0)
    ap.add_argument("--window-s", type=float, default=10.0)
    args = ap.parse_args()
    both = not (args.headless or args.cpu)
    if args.headless or both:
        for fdm in ("jsbsim", "kinematic"):
            print(f"headless {fdm:9s}: {headless(fdm, args.sim_s):6.1f}x real time", flush=True)
    if args.cpu or both:
        frac, rates = cpu(args.window_s)
        print(f"endpoint CPU at speedup 1 (jsbsim, offboard): {100 * frac:.1f} % of one core")
        for k in ("DISTANCE_SENSOR", "GLOBAL_POSITION_INT", "ATTITUDE", "LOCAL_POSITION_NED",
                  "OBSTACLE_DISTANCE", "HEARTBEAT"):  # fmt: skip
            print(f"  {k:20s} {rates.get(k, 0.0):6.1f} /s")


if __name__ == "__main__":
    main()
