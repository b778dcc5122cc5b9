"""MAVProxy (headless, commands on stdin) as the ground station of the endpoint (issue 5).

One SITL (kinematic vehicle, speedup 5) serves one ground-station link
``udpout:127.0.0.1:PORT``; ``mavproxy.py --master=udpin:127.0.0.1:PORT`` listens there, as
it would for PX4 SITL on 14550. Every check looks at MAVProxy's printed output *and* at the
endpoint's own state (parameter table, mission store, armed flag, flight mode).

How MAVProxy 1.8.75 is driven here, and why:

* Not with ``--non-interactive``: in 1.8.75 that option makes the main thread sleep instead
  of reading stdin (``mavproxy.py``: ``if opts.daemon or opts.non_interactive:
  time.sleep(0.1)``), so commands written to stdin are never run. Without it, stdin is a
  pipe (no tty) and MAVProxy's ``input()`` loop reads one command per line; EOF on stdin
  makes it exit. Prompts (``LOITER> ``) have no newline; see PROMPT_RX.
* ``--cmd "set param_ftp false"``: MAVProxy first asks for ``@PARAM/param.pck`` over MAVFTP
  (an ArduPilot file) and falls back to PARAM_REQUEST_LIST only after a ~12 s FTP timeout,
  because the endpoint (like any vehicle without MAVFTP) does not answer
  FILE_TRANSFER_PROTOCOL. Turning FTP off keeps the test short; the MAVLink parameter
  protocol is what is under test.
* ``HOME`` is the temporary state directory, so no ``~/.mavinit.scr`` of the user runs.
  MAVProxy's timestamped transcript (with the commands sent) is kept there as
  ``mavproxy.out``, next to its ``mav.tlog``, ``mav.parm`` and ``way.txt``.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from autopilot.modes import FlightMode
from autopilot.params import PARAM_SPECS
from autopilot.sitl import Sitl, SitlConfig, start_sitl_thread
from mission.link import free_udp_port

MAVPROXY = shutil.which("mavproxy.py") or shutil.which(
    "mavproxy.py", path=os.path.dirname(sys.executable)
)
pytestmark = [
    pytest.mark.skipif(
        MAVPROXY is None,
        reason="mavproxy.py is not on PATH (MAVProxy is a dev dependency: pip install -e .[dev])",
    ),
    pytest.mark.timeout(60),
]

SPEEDUP = 5.0
#: Telemetry rates the SITL starts with (``sim --param``), Hz of simulated time. At the
#: defaults (nine DISTANCE_SENSOR at 20 Hz, three position messages at 50 Hz) SPEEDUP 5 sends
#: ~1700 datagrams/s; MAVProxy's Python loop reads ~400/s on a 2-core machine, its UDP
#: receive buffer overflows, and replies drown at random (a whole PARAM_VALUE burst, a
#: MISSION_ACK, which MAVProxy never asks for again). The streams are not under test here.
START_PARAMS = (("SIM_RNG_RATE", 2.0), ("SIM_POS_RATE", 10.0))
#: Wall-clock budget of the whole module (SITL + MAVProxy start, all tests, teardown).
MODULE_BUDGET_S = 55.0
#: MAVProxy's prompt is the flight-mode name + "> ", written without a newline whenever it
#: reads a command or the mode changes, so it lands anywhere in the output (even before the
#: newline of another line). Stripped from every line before matching.
PROMPT_RX = re.compile(
    r"(?:MAV|MANUAL|ACRO|RATTITUDE|STABILIZED|ALTCTL|POSCTL|OFFBOARD|MISSION|TAKEOFF|LOITER"
    r"|FOLLOWME|RTL|LAND|RTGS|UNKNOWN)> ?"
)


class MavProxy:
    """A ``mavproxy.py`` child: commands on stdin, stdout collected line by line."""

    def __init__(self, port: int, workdir: Path, deadline: float) -> None:
        assert MAVPROXY is not None
        self.deadline = deadline
        self.lines: list[str] = []
        self.t0 = time.monotonic()
        self.transcript = open(workdir / "mavproxy.out", "w")  # noqa: SIM115 - closed in close()
        self.eof = False
        self._cond = threading.Condition()
        env = dict(os.environ, HOME=str(workdir), PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        self.proc = subprocess.Popen(
            [
                MAVPROXY,
                f"--master=udpin:127.0.0.1:{port}",
                f"--state-basedir={workdir}",
                "--cmd=set param_ftp false",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            cwd=workdir,
            env=env,
            start_new_session=True,  # its own process group: killed as one on teardown
        )
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(PROMPT_RX.sub("", line.rstrip("\n")))
                self.transcript.write(f"{time.monotonic() - self.t0:7.3f} {line}")
                self._cond.notify_all()
        with self._cond:
            self.eof = True
            self._cond.notify_all()

    def send(self, command: str) -> int:
        """Write one command; returns the index of the first output line that can answer it."""
        with self._cond:
            mark = len(self.lines)
        assert self.proc.stdin is not None and self.proc.poll() is None, self.tail()
        self.transcript.write(f"{time.monotonic() - self.t0:7.3f} >>> {command}\n")
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def expect(self, pattern: str, since: int, timeout_s: float) -> re.Match[str]:
        """The first line from index ``since`` on matching ``pattern``; fails at the deadline."""
        return self.expect_at(pattern, since, timeout_s)[0]

    def expect_at(self, pattern: str, since: int, timeout_s: float) -> tuple[re.Match[str], int]:
        """Like :meth:`expect`, also returning the index of the matching line."""
        rx = re.compile(pattern)
        end = min(time.monotonic() + timeout_s, self.deadline)
        i = since
        with self._cond:
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i])
                    if m:
                        return m, i
                    i += 1
                left = end - time.monotonic()
                if self.eof or left <= 0:
                    why = "MAVProxy exited" if self.eof else f"nothing within {timeout_s:g} s"
                    pytest.fail(f"{why}: no line matching {pattern!r}; output:\n{self.tail(since)}")
                self._cond.wait(left)

    def lines_since(self, since: int) -> list[str]:
        with self._cond:
            return list(self.lines[since:])

    def tail(self, since: int = 0, n: int = 40) -> str:
        with self._cond:
            return "\n".join(self.lines[since:][-n:])

    def close(self, kill: bool) -> None:
        """EOF on stdin (MAVProxy then exits) unless ``kill``; SIGKILL the group if it lingers."""
        if self.proc.poll() is None and not kill:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.close()
                self.proc.wait(timeout=5.0)
            except (OSError, subprocess.TimeoutExpired):
                pass
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=5.0)
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                if stream is not None:
                    stream.close()
            except OSError:
                pass
        self._reader.join(timeout=2.0)
        self.transcript.close()


@dataclass
class Session:
    sitl: Sitl
    mp: MavProxy
    workdir: Path
    deadline: float

    @property
    def ep(self):  # noqa: ANN201 - autopilot.protocol.Endpoint
        assert self.sitl.endpoint is not None
        return self.sitl.endpoint

    def wait_for(self, what: str, pred: Callable[[], bool], timeout_s: float) -> None:
        end = min(time.monotonic() + timeout_s, self.deadline)
        while not pred():
            if time.monotonic() >= end:
                pytest.fail(f"endpoint: {what} not reached within {timeout_s:g} s; MAVProxy:\n"
                            f"{self.mp.tail()}")  # fmt: skip
            time.sleep(0.02)


@pytest.fixture(scope="module")
def gcs(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    deadline = time.monotonic() + MODULE_BUDGET_S
    workdir = tmp_path_factory.mktemp("mavproxy")
    port = free_udp_port()
    cfg = SitlConfig(
        fdm="kinematic",
        speedup=SPEEDUP,
        seed=11,
        links=(f"udpout:127.0.0.1:{port}",),
        params=START_PARAMS,
    )
    th, stop, sitl = start_sitl_thread(cfg, ready_timeout_s=20.0)
    mp: MavProxy | None = None
    failed_before = request.session.testsfailed
    ok = False
    try:
        mp = MavProxy(port, workdir, deadline)
        mp.expect(r"Detected vehicle 1:1", 0, 20.0)
        # MAVProxy downloads the parameters by itself once connected; let that finish (up to
        # the save of mav.parm) before the tests, so no line of it is taken for theirs.
        _m, i = mp.expect_at(r"Received \d+ parameters", 0, 10.0)
        mp.expect(r"Saved \d+ parameters to", i, 5.0)
        # SYS_STATUS reports the fence present and healthy: no false "fence breach"
        assert not any("fence breach" in line for line in mp.lines_since(0)), mp.tail()
        session = Session(sitl, mp, workdir, deadline)
        assert [session.ep.params[n] for n, _v in START_PARAMS] == [v for _n, v in START_PARAMS]
        yield session
        ok = request.session.testsfailed == failed_before
    finally:
        if mp is not None:
            mp.close(kill=not ok)
        stop.set()
        th.join(10.0)
    assert sitl.error is None, f"the SITL loop died: {sitl.error!r}"
    assert sitl.status.handler_errors == 0, "the endpoint raised on a MAVProxy message"


# ---------------------------------------------------------------------------- parameters
def _read_parm(path: Path) -> dict[str, float]:
    out = {}
    for line in path.read_text().splitlines():
        fields = line.split()
        if len(fields) >= 2 and not line.startswith("#"):
            out[fields[0]] = float(fields[1])
    return out


def test_param_fetch_downloads_the_whole_table(gcs: Session) -> None:
    ep, mp = gcs.ep, gcs.mp
    since = mp.send("param fetch")
    mp.expect(r"Requested parameter list", since, 5.0)
    m, i = mp.expect_at(r"Received (\d+) parameters", since, 10.0)
    assert int(m[1]) == len(ep.params) == len(PARAM_SPECS)
    saved = Path(mp.expect(r"Saved \d+ parameters to (\S+)", i, 5.0)[1])  # written by now
    values = _read_parm(saved)
    assert set(values) == {s.name for s in PARAM_SPECS}
    for spec in PARAM_SPECS:  # INT32 travel PX4-style (bytes in the float): decoded right?
        assert values[spec.name] == pytest.approx(ep.params[spec.name], abs=1e-5), spec.name
    assert values["SYS_AUTOSTART"] == 4001 and values["GF_ACTION"] == 2


def _show(gcs: Session, name: str, expected: float, timeout_s: float = 5.0) -> float:
    """``param show NAME`` until MAVProxy's copy equals ``expected`` (the PARAM_VALUE echo)."""
    end = time.monotonic() + timeout_s
    while True:
        since = gcs.mp.send(f"param show {name}")
        shown = float(gcs.mp.expect(rf"\b{name}\s+(-?[\d.]+(?:e[-+]?\d+)?)\s*$", since, 5.0)[1])
        if shown == pytest.approx(expected) or time.monotonic() > end:
            return shown
        time.sleep(0.2)


@pytest.mark.parametrize(("name", "value"), [("MIS_TAKEOFF_ALT", 7.5), ("COM_OBL_RC_ACT", 4)])
def test_param_set_show_round_trip(gcs: Session, name: str, value: float) -> None:
    ep, mp = gcs.ep, gcs.mp
    assert ep.params[name] != value
    since = mp.send(f"param set {name} {value}")
    gcs.wait_for(f"{name} == {value}", lambda: ep.params[name] == value, 5.0)
    assert _show(gcs, name, value) == pytest.approx(value)
    assert not any("Failed to set" in ln for ln in mp.lines_since(since))


def test_param_set_out_of_range_is_refused_and_echoes_the_old_value(gcs: Session) -> None:
    ep, mp = gcs.ep, gcs.mp
    before = ep.params["RTL_RETURN_ALT"]
    since = mp.send("param set RTL_RETURN_ALT 5000")
    mp.expect(r"AP: param refused: RTL_RETURN_ALT", since, 5.0)
    # MAVProxy retries, then reports the value the vehicle echoed back (unchanged).
    m = mp.expect(
        r"Failed to set RTL_RETURN_ALT to 5000 \(invalid returned value (\S+)\)", since, 10.0
    )
    assert float(m[1]) == pytest.approx(before)
    assert ep.params["RTL_RETURN_ALT"] == before
    assert _show(gcs, "RTL_RETURN_ALT", before) == pytest.approx(before)


# ---------------------------------------------------------------------------- mission
#: (current, frame, command, p1, p2, p3, p4, d_north_m, d_east_m, z, autocontinue); None
#: offsets mean x = y = 0 (non-positional items). Item 0 is the home line QGC/MAVProxy write.
MISSION_ROWS = (
    (1, 0, 16, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 488.0, 1),
    (0, 3, 22, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 12.0, 1),
    (0, 3, 16, 1.5, 2.0, 0.0, 90.0, 4.0, 3.0, 15.5, 1),
    (0, 2, 178, 1.0, 4.0, -1.0, 0.0, None, None, 0.0, 1),
    (0, 3, 16, 0.0, 3.0, 0.0, 0.0, -3.0, 4.0, 20.25, 1),
    (0, 3, 20, 0.0, 0.0, 0.0, 0.0, None, None, 0.0, 1),
)


def _write_waypoints(gcs: Session) -> tuple[Path, list[tuple]]:
    """A QGC WPL 110 file around the vehicle's home; returns (path, parsed rows)."""
    ep = gcs.ep
    rows = []
    for seq, (cur, frame, cmd, p1, p2, p3, p4, dn, de, z, auto) in enumerate(MISSION_ROWS):
        if dn is None:
            lat = lon = 0.0
        else:
            lat, lon, _ = ep.config.origin.to_geodetic(ep.home_north_m + dn, ep.home_east_m + de, 0)
            lat, lon = round(lat, 7), round(lon, 7)
        rows.append((seq, cur, frame, cmd, p1, p2, p3, p4, lat, lon, z, auto))
    path = gcs.workdir / "mission.waypoints"
    text = "QGC WPL 110\n" + "".join(
        "\t".join([str(r[0]), str(r[1]), str(r[2]), str(r[3]), *(f"{v:.6f}" for v in r[4:8]),
                   f"{r[8]:.7f}", f"{r[9]:.7f}", f"{r[10]:.6f}", str(r[11])]) + "\n"
        for r in rows
    )  # fmt: skip
    path.write_text(text)
    return path, rows


def _read_waypoints(path: Path) -> list[tuple]:
    lines = path.read_text().splitlines()
    assert lines[0].strip() == "QGC WPL 110", lines[:1]
    out = []
    for line in lines[1:]:
        if not line.strip() or line.startswith("#"):
            continue
        f = line.split()
        out.append((*map(int, f[:4]), *map(float, f[4:11]), int(f[11])))
    return out


def _load_mission(gcs: Session) -> list[tuple]:
    mp, ep = gcs.mp, gcs.ep
    path, rows = _write_waypoints(gcs)
    since = mp.send(f"wp load {path}")
    mp.expect(rf"Loaded {len(rows)} waypoints from", since, 5.0)
    mp.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", since, 10.0)
    gcs.wait_for("mission stored", lambda: len(ep.mission.items) == len(rows), 2.0)
    return rows


def test_wp_load_then_wp_list_returns_the_same_items(gcs: Session) -> None:
    mp, ep = gcs.mp, gcs.ep
    rows = _load_mission(gcs)

    # The endpoint's store holds exactly the file's items (MISSION_ITEM_INT fields).
    assert len(ep.mission.items) == len(rows)
    for it, r in zip(ep.mission.items, rows, strict=True):
        seq, cur, frame, cmd, p1, p2, p3, p4, lat, lon, z, auto = r
        assert (it.seq, it.frame, it.command, it.autocontinue) == (seq, frame, cmd, auto)
        assert (it.x, it.y) == (round(lat * 1e7), round(lon * 1e7)), seq
        assert (it.param1, it.param2, it.param3, it.param4, it.z) == pytest.approx(
            (p1, p2, p3, p4, z)
        ), seq
    assert [it.current for it in ep.mission.items] == [1] + [0] * (len(rows) - 1)

    # Download through MAVProxy: the printed items and the file it saves.
    since = mp.send("wp list")
    mp.expect(rf"Requesting {len(rows)} waypoints", since, 5.0)
    saved = Path(mp.expect(r"Saved \d+ waypoints to (\S+)", since, 10.0)[1])
    item_rx = re.compile(
        r"(?:^|\s)(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(\S+) p2=(\S+) p3=(\S+) "
        r"p4=(\S+) cur=(\d) auto=(\d)"
    )
    printed = [m for ln in mp.lines_since(since) if (m := item_rx.search(ln))]
    assert len(printed) == len(rows), mp.tail(since)
    for m, r in zip(printed, rows, strict=True):
        seq, cur, frame, cmd, p1, p2, p3, p4, lat, lon, z, auto = r
        assert (int(m[1]), int(m[2]), int(m[10]), int(m[11])) == (cmd, frame, cur, auto), seq
        assert [float(m[k]) for k in (3, 4)] == pytest.approx([lat, lon], abs=1.5e-7), seq
        assert [float(m[k]) for k in (5, 6, 7, 8, 9)] == pytest.approx([z, p1, p2, p3, p4]), seq
    down = _read_waypoints(saved)
    assert len(down) == len(rows)
    for d, r in zip(down, rows, strict=True):
        assert d[:4] == r[:4] and d[11] == r[11]
        assert d[4:8] == pytest.approx(r[4:8]) and d[10] == pytest.approx(r[10])
        # pymavlink's mavwp.save writes "%f": degrees to 6 decimals (~0.1 m), not 7.
        assert d[8:10] == pytest.approx(r[8:10], abs=5.01e-7)


# ---------------------------------------------------------------------------- arm and modes
def _set_mode(gcs: Session, sub: int, mode: FlightMode, label: str) -> int:
    since = gcs.mp.send(f"long DO_SET_MODE 129 4 {sub}")
    gcs.mp.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", since, 5.0)
    # MAVProxy decodes the heartbeat's custom_mode (pymavlink's PX4 table) to the same mode.
    gcs.mp.expect(rf"Mode {label}\b", since, 5.0)
    assert gcs.ep.mode is mode
    return since


def test_arm_throttle_and_do_set_mode_change_the_px4_mode(gcs: Session) -> None:
    mp, ep = gcs.mp, gcs.ep
    if not ep.mission.items:
        _load_mission(gcs)
    gcs.wait_for("pre-arm checks pass", lambda: ep.prearm_failure() is None, 10.0)
    assert not ep.armed and ep.mode is FlightMode.HOLD

    since = mp.send("arm throttle")
    mp.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", since, 5.0)
    mp.expect(r"(?:^|\s)ARMED\b", since, 5.0)  # from the heartbeat's SAFETY_ARMED flag
    assert ep.armed

    _set_mode(gcs, 4, FlightMode.MISSION, "MISSION")
    _set_mode(gcs, 5, FlightMode.RTL, "RTL")
    _set_mode(gcs, 6, FlightMode.LAND, "LAND")
    _set_mode(gcs, 3, FlightMode.HOLD, "LOITER")  # PX4 Hold = AUTO.LOITER

    # Refusals come back as ACKs with a reason, and leave the mode alone.
    since = mp.send("long DO_SET_MODE 129 4 9")
    mp.expect(r"Got COMMAND_ACK: DO_SET_MODE: DENIED", since, 5.0)
    mp.expect(r"AP: DO_SET_MODE: mode 4/9 not supported", since, 5.0)
    since = mp.send("long DO_SET_MODE 129 6 0")
    mp.expect(r"Got COMMAND_ACK: DO_SET_MODE: TEMPORARILY_REJECTED", since, 5.0)
    mp.expect(r"AP: Offboard: no setpoints streaming", since, 5.0)
    assert ep.mode is FlightMode.HOLD and ep.armed and not ep.crashed

    # Land, and the auto-disarm after touchdown (COM_DISARM_LAND) reaches the ground station.
    since_land = _set_mode(gcs, 6, FlightMode.LAND, "LAND")
    gcs.wait_for("auto-disarm after landing", lambda: not ep.armed, 25.0)
    mp.expect(r"DISARMED", since_land, 5.0)
    assert not ep.crashed
