"""Outputs that survive (issue 15 item 4): streamed CSV, checkpointed and partial summaries.

The unit tests run on files in ``tmp_path``; the slow ones signal a real ``fly`` (child
simulator, kinematic, ``--speedup 20``) once it is in the air and read what it left.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mission.driver import FlightResult
from mission.outputs import (
    TRAJECTORY_FIELDS,
    SummaryCheckpoints,
    TrajectoryStream,
    build_summary,
    previous_partial_run,
    set_aside,
)
from tests.test_fly_e2e import ROOT, SHORT, SPEEDUP, _home_of, _sim_available


def _row(t: float, phase: str = "navigating", n: float = 0.0) -> dict:
    return {k: "" for k in TRAJECTORY_FIELDS} | {
        "time_s": t, "phase": phase, "north_m": n, "east_m": 0.0, "altitude_m": 90.0,
        "yaw_deg": 0.0, "mode": "OFFBOARD",
    }  # fmt: skip


def test_trajectory_stream_is_readable_while_open(tmp_path):
    path = tmp_path / "trajectory.csv"
    stream = TrajectoryStream(path).open()
    stream.write(_row(1.0, n=1.0))
    stream.write(_row(2.0, n=2.5))
    # another process reads it before the writer closes (as after a SIGKILL)
    rows = list(csv.DictReader(path.open()))
    assert [float(r["north_m"]) for r in rows] == [1.0, 2.5]
    stream.close()
    stream.write(_row(3.0))  # after close: ignored, no error
    assert len(list(csv.DictReader(path.open()))) == 2


def test_checkpoints_write_the_newest_summary(tmp_path):
    path = tmp_path / "summary.json"
    cp = SummaryCheckpoints(path)
    for i in range(50):
        cp.submit({"mission": "m", "partial": True, "n": i, "x": float("nan")})
    cp.close()
    s = json.loads(path.read_text())  # strict JSON: NaN became null
    assert s["n"] == 49 and s["x"] is None
    assert 1 <= cp.written <= 50
    assert not list(tmp_path.glob(".summary.json.*"))  # no temporary file left


def _summary(folder: Path, mission: str, partial: bool, mtime: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "summary.json"
    path.write_text(json.dumps({"mission": mission, "partial": partial}))
    os.utime(path, (mtime, mtime))


def test_previous_partial_run_is_the_newest_of_the_mission(tmp_path):
    now = time.time()
    _summary(tmp_path / "a", "street", True, now - 30)
    _summary(tmp_path / "b", "street", False, now - 20)
    _summary(tmp_path / "c", "other", True, now - 10)
    new = tmp_path / "d"
    new.mkdir()
    # the newest run of "street" (b) finished: nothing to link, though a is partial
    assert previous_partial_run(new, "street") is None
    _summary(tmp_path / "e", "street", True, now - 5)
    assert previous_partial_run(new, "street") == tmp_path / "e"
    assert previous_partial_run(new, "other") == tmp_path / "c"
    assert previous_partial_run(new, "nothing") is None


def test_set_aside_keeps_the_interrupted_files(tmp_path):
    _summary(tmp_path, "street", True, time.time())
    (tmp_path / "trajectory.csv").write_text("time_s\n1\n")
    dest = set_aside(tmp_path)
    assert json.loads((dest / "summary.json").read_text())["partial"] is True
    assert (dest / "trajectory.csv").read_text() == "time_s\n1\n"
    assert not (tmp_path / "summary.json").exists()


def test_build_summary_marks_partial(tmp_path):
    from mission.geo import resolve_route
    from mission.schema import load_mission

    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(SHORT))
    m = load_mission(mpath)
    route = resolve_route(m, 47.3769, 8.5417)
    res = FlightResult("in_flight", "x", trajectory=[_row(0.0), _row(1.0, n=3.0), _row(2.0, n=7.0)])
    s = build_summary(m, None, route, res, {}, partial_reason="in flight", clearance=False)
    assert s["partial"] is True and s["partial_reason"] == "in flight"
    assert s["distance_flown_m"] == 7.0 and s["min_clearance_m"] is None
    done = build_summary(m, None, route, FlightResult("success", "ok"), {}, clearance=False)
    assert done["partial"] is False and done["partial_reason"] is None


# ----------------------------------------------------------------------------- real fly runs


def _start_fly(tmp_path: Path) -> tuple[subprocess.Popen, Path, list[str]]:
    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(SHORT))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "app.cli", "fly", "--mission", str(mpath), "--out", str(out),
           "--speedup", SPEEDUP, "--fdm", "kinematic", "--timeout", "100"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=ROOT)  # fmt: skip
    assert p.stdout is not None
    seen: list[str] = []
    end = time.monotonic() + 90
    while time.monotonic() < end:
        line = p.stdout.readline()
        if not line and p.poll() is not None:
            break
        seen.append(line)
        if "taking off to" in line:  # in the air: the flight is under way
            time.sleep(1.0)
            return p, out, seen
    p.kill()
    raise AssertionError("fly did not take off: " + "".join(seen)[-2000:])


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


needs_sim = pytest.mark.skipif(not _sim_available(), reason="uav-companion sim is not available")


@pytest.mark.slow
@needs_sim
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_flight_leaves_a_partial_record(tmp_path, sig):
    p, out, seen = _start_fly(tmp_path)
    p.send_signal(sig)
    rest, _ = p.communicate(timeout=40)
    assert p.returncode == 128 + sig, "".join(seen)[-1500:] + rest[-1500:]
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and s["outcome"] == "interrupted"
    assert sig.name in s["partial_reason"] and "takeoff" in s["partial_reason"]
    assert any("taking off" in e for e in s["events"])
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert rows and {r["phase"] for r in rows} >= {"takeoff"}
    assert (out / "flight.png").stat().st_size > 0
    assert (out / "companion.tlog").stat().st_size > 0
    assert "INTERRUPTED" in rest


@pytest.mark.slow
@needs_sim
def test_a_from_vehicle_run_stopped_before_its_download_says_so(tmp_path):
    # its settings file has no departure: the final outputs must not resolve it as a route
    # (which replaced the real reason with "departure: required field is missing")
    settings = {k: v for k, v in SHORT.items() if k not in ("departure", "destinations")}
    mpath = tmp_path / "settings.yaml"
    dest = [{"north_m": 0.0, "east_m": 0.0}]
    mpath.write_text(yaml.safe_dump({**settings, "destinations": dest}))
    out = tmp_path / "out"
    home = _home_of(SHORT)
    cmd = [sys.executable, "-m", "app.cli", "fly", "--from-vehicle", "--mission", str(mpath),
           "--home", home, "--speedup", SPEEDUP, "--fdm", "kinematic", "--out", str(out),
           "--timeout", "100"]  # fmt: skip
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=ROOT)  # fmt: skip
    assert p.stdout is not None
    seen: list[str] = []
    end = time.monotonic() + 90
    while time.monotonic() < end and not any("waiting for a ground station" in x for x in seen):
        line = p.stdout.readline()
        if not line and p.poll() is not None:
            break
        seen.append(line)
    assert any("waiting for a ground station" in x for x in seen), "".join(seen)[-2000:]
    p.send_signal(signal.SIGTERM)
    rest, _ = p.communicate(timeout=40)
    assert p.returncode == 128 + signal.SIGTERM, "".join(seen)[-1500:] + rest[-1500:]
    assert "departure" not in rest, rest[-1500:]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "interrupted" and s["partial"] is True, s


@pytest.mark.slow
@needs_sim
def test_sigkill_mid_flight_leaves_csv_and_summary_and_no_orphan_sim(tmp_path):
    p, out, seen = _start_fly(tmp_path)
    sims = _children(p.pid)
    assert sims, "no child simulator found"
    time.sleep(1.0)  # a few rows and an event checkpoint later
    p.kill()
    p.wait(10)
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    assert len(rows) >= 2 and rows[-1]["phase"] == "takeoff", rows[-3:]
    s = json.loads((out / "summary.json").read_text())
    assert s["partial"] is True and s["outcome"] == "in_flight"
    assert "taking off" in s["partial_reason"], s["partial_reason"]
    assert (out / "companion.tlog").stat().st_size > 0  # flushed while flying
    # (SIGTERM from PR_SET_PDEATHSIG, then the simulator's clean stop; on a 2-core machine
    # running the other test worker that stop once took more than 15 s)
    t_kill = time.monotonic()
    while any(_alive(pid) for pid in sims) and time.monotonic() < t_kill + 45:
        time.sleep(0.2)
    left = [pid for pid in sims if _alive(pid)]
    assert not left, f"the child simulator outlived fly by {time.monotonic() - t_kill:.0f} s"


@pytest.mark.parametrize("same_folder", [False, True])
def test_a_restart_names_the_interrupted_run(tmp_path, same_folder):
    import argparse

    from mission.fly import FlightRun, FlightSetup
    from mission.schema import WorldSpec, load_mission

    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(SHORT))
    m = load_mission(mpath)
    first = tmp_path / "runs" / "first"
    _summary(first, "street", True, time.time() - 5)  # killed mid-flight
    (first / "trajectory.csv").write_text("time_s\n1\n")
    out = first if same_folder else tmp_path / "runs" / "second"
    out.mkdir(exist_ok=True)
    setup = FlightSetup(m, WorldSpec(type="IV", seed=7), None, None, out)
    args = argparse.Namespace(quiet=True, speedup=20.0, inject_blackout=None, timeout=0.0)
    run = FlightRun(setup, args, "udpin://0.0.0.0:14540", None, {}, "")
    run._open_record()
    run._stop_link_and_vehicle()
    assert run.checkpoints is not None
    run.checkpoints.close()
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted_run"] == str(first) and s["partial"] is True
    if same_folder:  # the interrupted run's files are kept, not overwritten
        kept = Path(s["interrupted_run_files"])
        assert json.loads((kept / "summary.json").read_text())["partial"] is True
        assert (kept / "trajectory.csv").read_text() == "time_s\n1\n"


def test_a_second_fly_on_a_taken_port_leaves_the_first_ones_files_alone(tmp_path):
    import argparse

    from mission.fly import FlightRun, FlightSetup
    from mission.link import UdpRelay, free_udp_port
    from mission.schema import WorldSpec, load_mission
    from uav_errors import UsageError

    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(SHORT))
    out = tmp_path / "out"  # the first fly's folder, mid-flight
    _summary(out, "street", True, time.time())
    (out / "trajectory.csv").write_text("time_s\n1\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    port = free_udp_port()
    setup = FlightSetup(load_mission(mpath), WorldSpec(type="IV", seed=7), None, None, out)
    args = argparse.Namespace(quiet=True, speedup=20.0, inject_blackout=None, timeout=0.0)
    with UdpRelay("udpin", "0.0.0.0", port):  # the first fly holds the port
        run = FlightRun(setup, args, f"udpin://0.0.0.0:{port}", None, {}, "")
        with pytest.raises(UsageError, match="in use"):
            run.run()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
