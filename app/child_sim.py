"""``uav-companion sim`` as a child process of ``uav-companion fly``.

:func:`sim_argv` builds the simulator's command line for a world, a home and the two
local UDP ports (companion, ground station); :class:`ChildSim` starts it, waits for its
``READY`` line, pumps its output into a log file and stops it (interrupt, terminate,
kill, each with a deadline). The companion only ever talks to it over MAVLink.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from mission.driver import FlightAbort


def sim_argv(
    world_type: str | None,
    world_seed: int | None,
    geojson: str | None,
    home: str,
    speedup: float,
    companion_port: int,
    gcs_port: int,
    tlog: Path,
    fdm: str | None = None,
) -> list[str]:
    """The ``uav-companion sim`` command (this interpreter) for the flight's vehicle.

    ``home`` is ``LAT,LON`` in degrees; the simulator sends the companion link to
    ``udpout:127.0.0.1:companion_port`` and the ground-station link to ``gcs_port``.
    """
    argv = [sys.executable, "-m", "app.cli", "sim"]
    if geojson:
        argv += ["--geojson", geojson]
    else:
        argv += ["--world", str(world_type), "--seed", str(world_seed)]
    argv += ["--home", home, "--speedup", f"{speedup:g}"]
    argv += [
        "--companion",
        f"udpout:127.0.0.1:{companion_port}",
        "--gcs",
        f"udpout:127.0.0.1:{gcs_port}",
    ]
    argv += ["--tlog", str(tlog)]
    if fdm:
        argv += ["--fdm", fdm]
    return argv


class ChildSim:
    """``uav-companion sim`` as a child process; ``start()`` waits for its READY line."""

    def __init__(self, argv: list[str], log_path: Path) -> None:
        """Remember the command and the log file; nothing is started yet."""
        self.argv = argv
        self.log_path = log_path
        self.proc: subprocess.Popen[str] | None = None
        self._ready = threading.Event()
        self._lines: list[str] = []
        self._thread: threading.Thread | None = None

    def start(self, timeout_s: float = 90.0) -> None:
        """Start the process and wait for READY (raises FlightAbort on failure)."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()
        end = time.monotonic() + timeout_s
        while not self._ready.wait(0.1):
            if self.proc.poll() is not None:
                tail = " | ".join(self._lines[-3:]) or "no output"
                raise FlightAbort(f"the simulator exited with code {self.proc.returncode}: {tail}")
            if time.monotonic() > end:
                self.stop()
                raise FlightAbort(f"the simulator did not print READY within {timeout_s:.0f} s")

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        with self.log_path.open("w", encoding="utf-8") as log:
            for line in self.proc.stdout:
                log.write(line)
                log.flush()
                self._lines.append(line.rstrip())
                del self._lines[:-20]
                if line.strip().startswith("READY"):
                    self._ready.set()

    def stop(self) -> None:
        """Interrupt, then terminate, then kill (each with a deadline)."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        for sig, wait_s in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            try:
                p.send_signal(sig)
                p.wait(wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        if self._thread is not None:
            self._thread.join(timeout=2.0)
