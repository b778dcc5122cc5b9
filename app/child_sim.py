"""``uav-companion sim`` as a child process of ``uav-companion fly``.

:func:`sim_argv` builds the simulator's command line for a world, a home and the two
local UDP ports (companion, ground station); :class:`ChildSim` starts it, waits for its
``READY`` line, pumps its output into a log file and stops it (interrupt, terminate,
kill, each with a deadline). The companion only ever talks to it over MAVLink.
:meth:`ChildSim.exit_reason` says when it has died (the flight then reports that, not a
link loss). On Linux the child is sent SIGTERM when ``fly`` dies (even by SIGKILL), so no
simulator is left flying an orphaned vehicle.
"""

from __future__ import annotations

import ctypes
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
        self._stopping = False

    def exit_reason(self) -> str | None:
        """None while the simulator runs (or was stopped by us); else why it ended."""
        p = self.proc
        if p is None or self._stopping or p.poll() is None:
            return None
        code = p.returncode
        how = f"was killed by {signal.Signals(-code).name}" if code < 0 else f"exited ({code})"
        tail = " | ".join(self._lines[-2:])
        return f"the simulator {how}" + (f" (last output: {tail})" if tail else "")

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
            preexec_fn=_child_setup if os.name == "posix" else None,  # noqa: PLW1509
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
        self._stopping = True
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


def _load_prctl() -> object | None:
    try:
        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None  # no prctl: the child outlives a killed parent, as before


#: libc's prctl, loaded in the parent (the child between fork and exec only calls it).
_PRCTL = _load_prctl() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


#: The simulator's niceness: it stands in for the autopilot and the world, which on a
#: vehicle run on other hardware than the companion. Sharing this computer, it takes the
#: CPU second whenever both want it, so a decision does not wait behind the simulator
#: (it still gets all the CPU the companion leaves, which is nearly all).
SIM_NICENESS = 10


def _child_setup() -> None:
    """In the child, before exec: its priority, and its end with the parent.

    Niceness :data:`SIM_NICENESS`; on Linux, SIGTERM when the parent dies.
    """
    try:
        os.nice(SIM_NICENESS)
    except OSError:
        pass
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGTERM))  # type: ignore[operator]
