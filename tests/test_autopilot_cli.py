"""``uav-companion sim`` on the command line."""

from __future__ import annotations

import subprocess
import sys

from pymavlink import mavutil

from app.cli import main
from tests.harness import read_until


def test_bad_options_exit_2_with_one_line(capsys):
    for argv in (
        ["sim", "--home", "91,0", "--fdm", "kinematic", "--no-tlog"],
        ["sim", "--home", "nonsense", "--no-tlog"],
        ["sim", "--gcs", "udpout:8.8.8.8:14550", "--fdm", "kinematic", "--no-tlog"],
        ["sim", "--speedup", "-2", "--no-tlog"],
        ["sim", "--signing-key", "/nonexistent/key", "--no-tlog"],
        ["sim", "--param", "NO_SUCH_PARAM=1", "--no-tlog"],
        ["sim", "--param", "SIM_RNG_RATE=500", "--no-tlog"],
        ["sim", "--param", "SIM_RNG_RATE", "--no-tlog"],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("uav-companion: error:")


def test_sim_prints_ready_and_status_and_writes_a_tlog(tmp_path):
    tlog = tmp_path / "s.tlog"
    cmd = [sys.executable, "-m", "app.cli", "sim", "--fdm", "kinematic", "--speedup", "4",
           "--duration", "6", "--companion", "udpout:127.0.0.1:9", "--gcs", "none",
           "--tlog", str(tlog), "--param", "sim_rng_rate=0"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith(("READY", "t="))]
    assert lines[0].startswith("READY ports=")
    assert len(lines) >= 2 and "mode=Hold" in lines[1] and "armed=no" in lines[1]
    log = mavutil.mavlink_connection(str(tlog))
    hb = log.recv_match(type="HEARTBEAT")
    assert hb is not None and hb.autopilot == 12
    # --param SIM_RNG_RATE=0 held from the start: attitude streams, the range finders do not
    assert log.recv_match(type="ATTITUDE") is not None
    log = mavutil.mavlink_connection(str(tlog))
    assert log.recv_match(type="DISTANCE_SENSOR") is None


def test_sigint_and_sigterm_stop_the_sim_cleanly(tmp_path):
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        tlog = tmp_path / f"{sig}.tlog"
        cmd = [sys.executable, "-m", "app.cli", "sim", "--fdm", "kinematic", "--gcs", "none",
               "--companion", "udpout:127.0.0.1:9", "--tlog", str(tlog)]  # fmt: skip
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            assert read_until(p, lambda line: line.startswith("READY"), 60)
            p.send_signal(sig)
            assert p.wait(10) == 0
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(5)
        log = mavutil.mavlink_connection(str(tlog))
        assert log.recv_match(type="HEARTBEAT") is not None


def test_a_burst_of_sigterms_still_stops_the_sim():
    """Signals arriving inside the handler must not deadlock it (``threading.Event.set``
    takes a lock: nested in itself it waited for ever; a SIGKILLed ``fly``'s parent-death
    SIGTERM hung its simulator that way, 2026-12-22). Hung 4 of 5 times before the fix."""
    import os
    import signal

    cmd = [sys.executable, "-m", "app.cli", "sim", "--fdm", "kinematic", "--gcs", "none",
           "--companion", "udpout:127.0.0.1:9", "--no-tlog", "--speedup", "20"]  # fmt: skip
    for _ in range(2):
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            assert read_until(p, lambda line: line.startswith("READY"), 60)
            for _ in range(2000):
                if p.poll() is not None:
                    break
                os.kill(p.pid, signal.SIGTERM)
            # stopped, not hung: 0, or SIGTERM's own code when the burst's last signals
            # arrive after the clean stop has put the default handlers back
            assert p.wait(15) in (0, -signal.SIGTERM)
        finally:
            if p.poll() is None:
                p.kill()
                p.wait(5)
