"""End-to-end: ``uav-companion fly`` against ``uav-companion sim`` over MAVLink/MAVSDK.

Every test starts real processes on free loopback ports with ``--speedup`` so that a
flight of a few simulated minutes takes seconds. The short street mission uses the
reactive development policy (it exercises the companion, not the learned policy); the
delivery test flies ``missions/delivery.yaml`` with the shipped policy.
"""

from __future__ import annotations

import asyncio
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.harness import read_until

ROOT = Path(__file__).resolve().parent.parent
SPEEDUP = "20"

#: A 252 m flight along a street of world IV seed 7 (no building within 25 m of the line).
SHORT = {
    "name": "street",
    "world": {"type": "IV", "seed": 7},
    "departure": {"north_m": -591.5, "east_m": 327.8},
    "destinations": [{"north_m": 244.9, "east_m": -58.3}],
    "cruise": {"altitude_m": 90.0, "speed_m_s": 5.0},
    "policy": "reactive",
    "on_arrival": "land",
    "on_fault": {"link_loss": "rtl"},
}


def _sim_available() -> bool:
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "sim", "--help"], capture_output=True, text=True
    )
    return r.returncode == 0 and "--companion" in r.stdout


pytestmark = [
    pytest.mark.skipif(not _sim_available(), reason="uav-companion sim is not available"),
]


def _fly(tmp_path: Path, *extra: str, mission: dict | None = None, timeout: float = 120):
    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(mission or SHORT))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "app.cli", "fly", "--mission", str(mpath), "--out", str(out),
           "--speedup", SPEEDUP, "--fdm", "kinematic", "--timeout", str(timeout - 10),
           *extra]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    summary = (
        json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    )
    return r, out, summary


def _tlog_types(path: Path) -> set[str]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), dialect="common")
    types = set()
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        types.add(m.get_type())
    return types


def _param_sets(path: Path) -> set[tuple[str, float]]:
    """(name, value) of every PARAM_SET in a tlog (int parameters as PX4 encodes them)."""
    os.environ.setdefault("MAVLINK20", "1")
    import struct

    from pymavlink import mavutil

    mlog = mavutil.mavlink_connection(str(path), dialect="common")
    out = set()
    while True:
        m = mlog.recv_match(type="PARAM_SET")
        if m is None:
            return out
        value = m.param_value
        if m.param_type == mavutil.mavlink.MAV_PARAM_TYPE_INT32:  # the bytes of an int32
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        out.add((m.param_id, value))


def test_short_flight_end_to_end(tmp_path):
    fence = {"max_distance_m": 400.0, "max_altitude_m": 120.0, "action": "rtl"}
    r, out, s = _fly(tmp_path, mission=dict(SHORT, geofence=fence))
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert s["outcome"] == "success" and s["landed"] is True
    assert s["destinations_reached"] == 1
    assert 230.0 < s["distance_flown_m"] < 400.0  # 252 m less the 15 m acceptance radius
    assert s["min_clearance_m"] > 5.0
    assert s["decision_latency"]["count"] > 20
    # a decision never blocks for a control period (the 5 ms target is bench_companion's:
    # a loaded machine reads 50-250 ms here)
    assert 0.0 < s["decision_latency"]["p99_ms"] < 1000.0
    for name in ("companion.tlog", "vehicle.tlog", "trajectory.csv", "flight.png", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    types = _tlog_types(out / "companion.tlog")
    # both directions of the companion link are in the log
    assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "DISTANCE_SENSOR"} <= types
    assert "SET_POSITION_TARGET_LOCAL_NED" in types and "COMMAND_LONG" in types
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("time_s,phase,north_m") and len(rows) > 30
    assert "leg 1/1" in r.stdout and "to go" in r.stdout  # live progress
    # the mission's geofence went onto the vehicle as PX4's GF_* parameters
    assert "geofence set: 400 m from home, ceiling 120 m, breach -> rtl" in r.stdout
    assert _param_sets(out / "companion.tlog") >= {
        ("GF_MAX_HOR_DIST", 400.0), ("GF_MAX_VER_DIST", 120.0), ("GF_ACTION", 3.0),
        ("CP_DIST", 4.0), ("CP_GO_NO_DATA", 0.0),  # the mission's brake, also on the vehicle
    }  # fmt: skip


@pytest.mark.slow
def test_link_loss_mid_flight_vehicle_failsafe_reported(tmp_path):
    r, out, s = _fly(tmp_path, "--inject-blackout", "navigating:4")
    assert r.returncode == 1, r.stdout[-2000:]
    assert s["outcome"] == "aborted"
    assert "link lost" in s["message"] and "link back" in s["message"], s["message"]
    # the vehicle's offboard-loss failsafe (COM_OBL_RC_ACT = RTL, set from the mission) flew
    # it home and landed it: the companion watched and reported it
    assert s["landed"] is True
    m = re.search(r"landed (\d+) m from the departure", s["message"])
    assert m and int(m.group(1)) < 10, s["message"]


def _start_sim(tmp_path: Path, port: int, gcs: int, home: str) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "sim", "--world", "IV", "--seed", "7", "--home", home,
         "--speedup", SPEEDUP, "--fdm", "kinematic", "--companion", f"udpout:127.0.0.1:{port}",
         "--gcs", f"udpout:127.0.0.1:{gcs}", "--tlog", str(tmp_path / "v.tlog")],  # fmt: skip
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
    )  # fmt: skip
    if read_until(p, lambda line: line.startswith("READY"), 60):
        return p
    p.kill()
    raise AssertionError("simulator did not start")


def _home_of(mission: dict) -> str:
    from mission.geo import local_to_geodetic

    dep = mission["departure"]
    lat, lon = local_to_geodetic(dep["north_m"], dep["east_m"], 47.3769, 8.5417)
    return f"{lat:.8f},{lon:.8f}"


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.mark.slow
def test_companion_restart_mid_flight_resumes(tmp_path):
    from mission.link import free_udp_port

    port, gcs = free_udp_port(), free_udp_port()
    sim = _start_sim(tmp_path, port, gcs, _home_of(SHORT))
    try:
        mpath = tmp_path / "m.yaml"
        # offboard loss -> Hold: the vehicle hovers where the killed companion left it
        mpath.write_text(yaml.safe_dump({**SHORT, "on_fault": {"link_loss": "hold"}}))
        base = [sys.executable, "-m", "app.cli", "fly", "--mission", str(mpath),
                "--connect", f"udpin://0.0.0.0:{port}", "--speedup", SPEEDUP]  # fmt: skip
        first = subprocess.Popen(base + ["--out", str(tmp_path / "first")], stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, cwd=ROOT)  # fmt: skip
        seen: list[str] = []

        def a_third_of_the_way(line: str) -> bool:
            m = re.search(r"to go\s+(\d+) m", line)
            return bool(m and int(m.group(1)) < 190)

        read_until(first, a_third_of_the_way, 60, seen)  # then kill the companion hard
        first.kill()
        first.wait(5)
        assert any("to go" in ln for ln in seen), "".join(seen)[-2000:]
        time.sleep(1.0)
        r = subprocess.run(base + ["--out", str(tmp_path / "second")], capture_output=True,
                           text=True, timeout=90, cwd=ROOT)  # fmt: skip
        s = json.loads((tmp_path / "second" / "summary.json").read_text())
        assert s["resumed"] is True, r.stdout[-2000:]
        assert "resuming the mission" in r.stdout
        assert r.returncode == 0 and s["outcome"] == "success" and s["landed"], r.stdout[-2000:]
        assert s["distance_flown_m"] < 200.0  # only the rest of the leg was flown
    finally:
        _stop(sim)


def _upload_short_mission(gcs: int) -> None:
    """A ground station (MAVSDK) uploads SHORT's destination as a two-item mission."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync

    from mission.geo import local_to_geodetic

    dep, dst = SHORT["departure"], SHORT["destinations"][0]
    goal = (dep["north_m"] + dst["north_m"], dep["east_m"] + dst["east_m"])
    lat, lon = local_to_geodetic(*goal, 47.3769, 8.5417)

    def item(seq: int, cmd: int, la: float, lo: float, alt: float) -> MissionItem:
        return MissionItem(seq, 6, cmd, 1 if seq == 0 else 0, 1, 0.0, 0.0, 0.0, 0.0,
                           int(round(la * 1e7)), int(round(lo * 1e7)), alt, 0)  # fmt: skip

    async def upload() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as gs:
            await gs.add_any_connection(f"udpin://0.0.0.0:{gcs}")
            system = await gs.first_autopilot(timeout_s=60)
            assert system is not None
            mr = MissionRawAsync(system)
            items = [item(0, 16, lat, lon, 90.0), item(1, 21, lat, lon, 0.0)]
            await asyncio.wait_for(mr.upload_mission(items), 30)
            mr.destroy()

    asyncio.run(upload())


def _settings_file(tmp_path: Path) -> Path:
    """SHORT without its route: what a --from-vehicle run takes from the mission file."""
    base = {k: v for k, v in SHORT.items() if k not in ("departure", "destinations")}
    mpath = tmp_path / "settings.yaml"
    mpath.write_text(yaml.safe_dump({**base, "destinations": [{"north_m": 0.0, "east_m": 0.0}]}))
    return mpath


@pytest.mark.slow
def test_from_vehicle_ground_station_upload(tmp_path):
    from mission.link import free_udp_port

    gcs = free_udp_port()
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "app.cli", "fly", "--from-vehicle", "--mission",
           str(_settings_file(tmp_path)), "--home", _home_of(SHORT), "--gcs-port", str(gcs),
           "--speedup", SPEEDUP, "--fdm", "kinematic", "--out", str(out),
           "--timeout", "100"]  # fmt: skip
    fly = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=ROOT)  # fmt: skip
    try:
        # upload only once the companion waits for it (subscribed to mission changes): a
        # fixed head start lost the race on a loaded machine and the change went unseen
        seen: list[str] = []
        read_until(fly, lambda line: "waiting for a ground station" in line, 90, seen)
        _upload_short_mission(gcs)
        rest, _ = fly.communicate(timeout=100)
        stdout = "".join(seen) + rest
    finally:
        if fly.poll() is None:
            fly.kill()
    s = json.loads((out / "summary.json").read_text())
    assert "downloaded 2 items" in stdout, stdout[-2000:]
    assert fly.returncode == 0 and s["outcome"] == "success", stdout[-2000:]
    assert s["source"] == "mission from the vehicle"


@pytest.mark.slow
def test_from_vehicle_flies_a_mission_uploaded_before_it_connected(tmp_path):
    from mission.link import free_udp_port

    port, gcs = free_udp_port(), free_udp_port()
    sim = _start_sim(tmp_path, port, gcs, _home_of(SHORT))
    try:
        _upload_short_mission(gcs)  # the ground station first, the companion later
        out = tmp_path / "out"
        r = subprocess.run(
            [sys.executable, "-m", "app.cli", "fly", "--from-vehicle", "--mission",
             str(_settings_file(tmp_path)), "--connect", f"udpin://0.0.0.0:{port}",
             "--speedup", SPEEDUP, "--out", str(out), "--timeout", "100"],  # fmt: skip
            capture_output=True, text=True, timeout=110, cwd=ROOT,
        )  # fmt: skip
        s = json.loads((out / "summary.json").read_text())
        assert "the vehicle holds a mission: downloaded 2 items" in r.stdout, r.stdout[-2000:]
        assert r.returncode == 0 and s["outcome"] == "success", r.stdout[-2000:]
        assert s["source"] == "mission from the vehicle"
    finally:
        _stop(sim)


@pytest.mark.slow
def test_delivery_mission_with_shipped_policy(tmp_path):
    from mission.schema import load_mission

    m = load_mission(ROOT / "missions" / "delivery.yaml")
    try:
        from policy import load_policy

        load_policy(m.policy)
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"the shipped policy {m.policy!r} is not loadable: {exc}")
    out = tmp_path / "delivery"
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "fly", "--mission", "missions/delivery.yaml",
         "--speedup", SPEEDUP, "--out", str(out), "--timeout", "170"],  # fmt: skip
        capture_output=True, text=True, timeout=180, cwd=ROOT,
    )  # fmt: skip
    s = json.loads((out / "summary.json").read_text())
    # the mission is the first sampled route (scripts/pick_missions.py), not one picked for
    # the policy: the test checks the flight, not the policy's success rate (bench/, eval)
    assert s["outcome"] in ("success", "stray", "crash", "aborted"), r.stdout[-3000:]
    assert r.returncode == (0 if s["outcome"] == "success" else 1)
    assert s["distance_flown_m"] > 300.0, r.stdout[-3000:]
    assert s["onboard_map"]["scans"] > 100 and s["onboard_map"]["replans"] >= 1
    assert (out / "onboard_map.npz").is_file() and (out / "flight.png").is_file()
    assert s["collision_prevention"]["enabled"] is True
    # decisions keep the policy's 1 s period in vehicle time even at --speedup 20 (with
    # wall-rate telemetry they alternated 0.8 / 1.2 s, which the policy never saw in training)
    with (out / "trajectory.csv").open() as f:
        t = [float(row["time_s"]) for row in csv.DictReader(f) if row["phase"] == "navigating"]
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    near = sum(abs(g - 1.0) <= 0.15 for g in gaps) / len(gaps)
    assert near >= 0.8, f"{near:.0%} of decision intervals within 1.0 +- 0.15 s"


@pytest.mark.slow
def test_ground_station_takes_the_mode_companion_stops(tmp_path):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync

    from mission.link import free_udp_port

    gcs = free_udp_port()
    mpath = tmp_path / "m.yaml"
    mpath.write_text(yaml.safe_dump(SHORT))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "app.cli", "fly", "--mission", str(mpath), "--gcs-port",
           str(gcs), "--speedup", SPEEDUP, "--fdm", "kinematic", "--out", str(out),
           "--timeout", "80"]  # fmt: skip
    fly = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=ROOT)  # fmt: skip
    lines: list[str] = []
    try:

        async def take_over() -> None:
            cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(cfg) as gs:
                await gs.add_any_connection(f"udpin://0.0.0.0:{gcs}")
                system = await gs.first_autopilot(timeout_s=60)
                assert system is not None
                loop = asyncio.get_running_loop()
                await loop.run_in_executor(
                    None, read_until, fly, lambda line: "to go" in line, 60, lines
                )
                action = ActionAsync(system)
                await asyncio.wait_for(action.hold(), 10)  # the ground station takes over
                action.destroy()

        asyncio.run(take_over())
        rest, _ = fly.communicate(timeout=60)
        lines.append(rest)
    finally:
        if fly.poll() is None:
            fly.kill()
    s = json.loads((out / "summary.json").read_text())
    assert fly.returncode == 1, "".join(lines)[-2000:]
    assert s["outcome"] == "aborted"
    assert "flight mode changed to HOLD" in s["message"], s["message"]
    assert s["final_mode"] == "HOLD"
