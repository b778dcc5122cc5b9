"""SITL pieces: world sensors on a known box, home placement, and raw pymavlink peers on
loopback (offboard-loss failsafe in wall time, crash into a building, signing, tlog)."""

from __future__ import annotations

import math
import os
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode, mode_from_custom
from autopilot.sitl import SitlConfig, WorldSensors, pick_home, start_sitl_thread
from fdm.errors import UsageError
from fdm.multirotor import KinematicMultirotor
from fdm.world import Building, World

NAN = math.nan


def box_world() -> World:
    ring = np.array([[50.0, -10.0], [50.0, 10.0], [70.0, 10.0], [70.0, -10.0]])
    return World((Building((ring,), 30.0),), (-200.0, -200.0, 200.0, 200.0), kind="custom")


def test_world_sensors_ranges_and_collision_on_a_box():
    vehicle = KinematicMultirotor(dt_s=0.02)
    truth = vehicle.reset(0.0, 0.0, 0.0, altitude_m=10.0)
    ws = WorldSensors(box_world(), np.random.default_rng(0), noise=False)
    ws.reset(truth)
    snap = ws.snapshot(truth, 0.02)
    assert snap.ranges_m[4] == pytest.approx(50.0, abs=1e-6)  # straight ahead
    assert snap.ranges_m[0] == pytest.approx(100.0)  # -90 deg: nothing within range
    assert snap.nearest_obstacle_m == pytest.approx(50.0, abs=1e-6)
    assert not snap.collided
    above = vehicle.reset(0.0, 0.0, 0.0, altitude_m=35.0)  # above the roof: no walls
    ws.reset(above)
    assert math.isinf(ws.snapshot(above, 0.02).nearest_obstacle_m)
    truth = vehicle.reset(0.0, 0.0, 0.0, altitude_m=10.0)
    ws.reset(truth)
    vehicle.set_velocity_ned(10.0, 0.0, 0.0, 0.0)
    hit_at = None
    for _k in range(1000):
        truth = vehicle.step(0.02)
        if ws.snapshot(truth, 0.02).collided:
            hit_at = truth.north_m
            break
    assert hit_at is not None and 49.5 < hit_at < 51.0


def test_home_must_be_inside_the_world_and_free():
    world = box_world()
    origin = (world.origin_lat_deg, world.origin_lon_deg)
    from autopilot.snapshot import GeoOrigin

    geo = GeoOrigin(*origin)
    inside = geo.to_geodetic(60.0, 0.0, 0.0)[:2]
    outside = geo.to_geodetic(500.0, 0.0, 0.0)[:2]
    free = geo.to_geodetic(-20.0, 30.0, 0.0)[:2]
    with pytest.raises(UsageError, match="building"):
        pick_home(world, SitlConfig(home_lat_lon_deg=inside))
    with pytest.raises(UsageError, match="outside"):
        pick_home(world, SitlConfig(home_lat_lon_deg=outside))
    n, e = pick_home(world, SitlConfig(home_lat_lon_deg=free))
    assert n == pytest.approx(-20.0, abs=0.01) and e == pytest.approx(30.0, abs=0.01)
    a = pick_home(world, SitlConfig(seed=5))
    assert a == pick_home(world, SitlConfig(seed=5))


def test_bad_config_is_a_usage_error():
    with pytest.raises(UsageError):
        SitlConfig(fdm="nope")
    with pytest.raises(UsageError):
        SitlConfig(speedup=-1)
    from autopilot.transport import LinkSpec

    for bad in (
        "udp:127.0.0.1:1",
        "udpout:10.0.0.1:14550",
        "udpout:127.0.0.1:x",
        "tcpin:1.2.3.4:5",
    ):
        with pytest.raises(UsageError):
            LinkSpec.parse(bad)


class RawPeer:
    """A pymavlink peer on a loopback UDP socket (the vehicle's udpout target)."""

    def __init__(self, sysid: int = 245, compid: int = 190, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.addr = None
        self.heartbeats: list = []
        self.bad: list = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        assert self.addr is not None, "vehicle not heard yet"
        self.sock.sendto(msg.pack(self.mav), self.addr)
        self.mav.seq = (self.mav.seq + 1) % 256

    def poll(self):
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        self.addr = addr
        parsed = self.mav.parse_buffer(data) or []
        self.bad += [m.reason for m in parsed if m.get_type() == "BAD_DATA"]
        msgs = [m for m in parsed if m.get_type() != "BAD_DATA"]
        self.heartbeats += [m for m in msgs if m.get_type() == "HEARTBEAT"]
        return msgs

    def drain(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                try:
                    data, self.addr = self.sock.recvfrom(65535)
                except BlockingIOError:
                    break
                self.mav.parse_buffer(data)
        finally:
            self.sock.settimeout(0.05)

    def wait(self, pred, timeout_s: float = 10.0, during=None):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if during is not None:
                during()
            for m in self.poll():
                if pred(m):
                    return m
        raise AssertionError("no matching message before the deadline")

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0, during=None):
        p = list(params) + [NAN] * (7 - len(params))
        self.drain()  # a full receive buffer would drop the ACK
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        return self.wait(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout_s, during
        ).result

    def velocity(self, vn: float, ve: float, vd: float, yaw_rad: float) -> None:
        self.send(
            self.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x09C7, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw_rad, 0
            )
        )


def _ready(peer: RawPeer, sitl) -> None:
    peer.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0)
    end = time.monotonic() + 20.0
    while sitl.endpoint.prearm_failure() is not None and time.monotonic() < end:
        peer.poll()
    assert sitl.endpoint.prearm_failure() is None


def _fly_offboard(peer: RawPeer, sitl, altitude_m: float = 4.0) -> None:
    _ready(peer, sitl)
    assert peer.command(400, 1) == 0
    assert peer.command(22, *[NAN] * 6, altitude_m) == 0
    peer.wait(
        lambda m: (
            m.get_type() == "GLOBAL_POSITION_INT" and m.relative_alt > (altitude_m - 0.5) * 1000
        ),
        20.0,
    )
    peer.velocity(0, 0, 0, 0.0)
    assert peer.command(176, 129, 6, 0) == 0


def test_offboard_loss_on_loopback_within_com_of_loss_t():
    peer = RawPeer(1, 195)
    th, stop, sitl = start_sitl_thread(
        # speed-up 1: COM_OF_LOSS_T is vehicle time (as PX4's), here also the wall time timed
        SitlConfig(fdm="kinematic", speedup=1.0, links=(f"udpout:127.0.0.1:{peer.port}",), seed=2)
    )
    try:
        _fly_offboard(peer, sitl)
        next_sp = [0.0]
        last_sent = [0.0]

        def stream() -> None:
            if time.monotonic() >= next_sp[0]:
                next_sp[0] = time.monotonic() + 0.05
                peer.velocity(0.5, 0.0, 0.0, 0.0)
                last_sent[0] = time.monotonic()

        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            stream()
            peer.poll()
        assert sitl.endpoint.mode is FlightMode.OFFBOARD
        hb = peer.wait(
            lambda m: (
                m.get_type() == "HEARTBEAT"
                and mode_from_custom(m.custom_mode) is not FlightMode.OFFBOARD
            ),
            3.0,
        )
        elapsed = time.monotonic() - last_sent[0]  # since the last setpoint
        loss_t = sitl.endpoint.params["COM_OF_LOSS_T"]
        assert mode_from_custom(hb.custom_mode) is FlightMode.HOLD  # COM_OBL_RC_ACT 0
        # the exact timing is checked on a synthetic clock (test_autopilot_protocol); over
        # loopback a shared 2-core machine adds up to a few hundred ms of scheduling
        assert loss_t - 0.01 < elapsed <= loss_t + 0.5
    finally:
        stop.set()
        th.join(10.0)
        peer.close()


def test_flying_into_a_building_crashes(tmp_path):
    peer = RawPeer(1, 195)
    tlog = tmp_path / "crash.tlog"
    th, stop, sitl = start_sitl_thread(
        SitlConfig(
            fdm="kinematic",
            speedup=20.0,
            links=(f"udpout:127.0.0.1:{peer.port}",),
            seed=4,
            tlog=str(tlog),
            # a crash test: the 20 Hz stream is 1 s of vehicle time apart at 20x
            params=(("COM_OF_LOSS_T", 5.0),),
        )  # fmt: skip
    )
    try:
        _fly_offboard(peer, sitl, 4.0)
        snap = sitl.snapshot
        k = int(np.argmin(snap.ranges_m))
        assert snap.ranges_m[k] < snap.range_max_m, "no building within range of home"
        heading = snap.truth.yaw_rad + snap.beam_offsets_rad[k]
        vn, ve = 5.0 * math.cos(heading), 5.0 * math.sin(heading)
        nxt = [0.0]

        def stream() -> None:
            if time.monotonic() >= nxt[0]:
                nxt[0] = time.monotonic() + 0.05
                peer.velocity(vn, ve, 0.0, heading)

        text = peer.wait(
            lambda m: m.get_type() == "STATUSTEXT" and "crash" in m.text, 20.0, during=stream
        )
        assert text.severity == mavlink.MAV_SEVERITY_CRITICAL
        hb = peer.wait(lambda m: m.get_type() == "HEARTBEAT", 3.0)
        assert hb.system_status == mavlink.MAV_STATE_EMERGENCY
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert sitl.endpoint.crashed
        # the simulation clock keeps running after the vehicle was reset, the estimator and
        # GPS keep working: after a reboot command the vehicle arms again
        t_crash = sitl.status.sim_s
        assert peer.command(400, 1) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        # the wreck falls to the ground first (a reboot while it still scrapes the wall would
        # crash it again), and simulated time goes on meanwhile
        peer.wait(
            lambda m: (
                m.get_type() == "EXTENDED_SYS_STATE"
                and m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            ),
            10.0,
        )
        peer.wait(
            lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms > t_crash * 1e3,
            5.0,
        )
        assert peer.command(246, 1) == 0
        _ready(peer, sitl)
        assert peer.command(400, 1) == 0
        assert sitl.status.sim_s > t_crash
    finally:
        stop.set()
        th.join(10.0)
        peer.close()
    # the session's tlog is readable by pymavlink (what mavlogdump uses)
    log = mavutil.mavlink_connection(str(tlog))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "STATUSTEXT", "DISTANCE_SENSOR"} <= kinds


def test_signing_rejects_unsigned_and_wrongly_signed_commands():
    key = os.urandom(32)
    good = RawPeer(245, 190, key=key)
    bad_key = RawPeer(246, 190, key=os.urandom(32))
    bad_key.mav.signing.allow_unsigned_callback = lambda _mav, _msg_id: True  # hear anything
    unsigned = RawPeer(247, 190)
    links = tuple(f"udpout:127.0.0.1:{p.port}" for p in (good, bad_key, unsigned))
    th, stop, sitl = start_sitl_thread(
        SitlConfig(fdm="kinematic", speedup=5.0, links=links, seed=1, signing_key=key)
    )
    try:
        for p in (good, bad_key, unsigned):
            p.wait(lambda m: m.get_type() == "HEARTBEAT", 10.0)
        _ready(good, sitl)
        for p in (bad_key, unsigned):
            with pytest.raises(AssertionError):
                p.command(400, 1, timeout_s=0.5)
        assert not sitl.endpoint.armed
        try:
            result = good.command(400, 1)
        except AssertionError:
            sg = good.mav.signing
            raise AssertionError(
                f"no ack: {sitl.links[0].stats} {sitl.endpoint.counters} peer bad={sg.badsig_count}"
                f" good={sg.goodsig_count} rej={sg.reject_count} {good.bad[-3:]}"
                f" armed={sitl.endpoint.armed} alive={th.is_alive()} error={sitl.error!r}"
            ) from None
        assert result == 0 and sitl.endpoint.armed
        rejected = sum(lk.stats.bad_signature for lk in sitl.links)
        assert rejected >= 2
        assert good.mav.signing.goodsig_count > 0  # the vehicle signs what it sends
    finally:
        stop.set()
        th.join(10.0)
        for p in (good, bad_key, unsigned):
            p.close()


def test_mission_mode_flies_straight_through_the_city_and_crashes():
    """The PX4 baseline: Mission mode has no obstacle avoidance."""
    from autopilot.protocol import Clock
    from autopilot.sitl import Sitl

    with Sitl(SitlConfig(fdm="kinematic", speedup=0.0, links=(), seed=4)) as sitl:
        ep = sitl.endpoint
        while ep.prearm_failure() is not None:
            sitl.step()
        snap = sitl.snapshot
        k = int(np.argmin(snap.ranges_m))
        assert snap.ranges_m[k] < snap.range_max_m
        heading = snap.truth.yaw_rad + snap.beam_offsets_rad[k]
        d = snap.ranges_m[k] + 40.0
        n = snap.truth.north_m + d * math.cos(heading)
        e = snap.truth.east_m + d * math.sin(heading)
        lat, lon, _ = ep.config.origin.to_geodetic(n, e, 0.0)
        gcs, parser = mavlink.MAVLink(None, 245, 190), mavlink.MAVLink(None, 0, 0)

        def send(msg):
            m = parser.parse_buffer(msg.pack(gcs))[0]
            return ep.handle(m, 0, Clock(sitl.status.sim_s, sitl.status.wall_s))

        send(gcs.mission_count_encode(1, 1, 1, 0))
        r = send(
            gcs.mission_item_int_encode(
                1, 1, 0, 6, 16, 1, 1, 0, 0, 0, NAN, int(lat * 1e7), int(lon * 1e7), 3.0, 0
            )
        )
        assert [m.type for _l, m in r if m.get_type() == "MISSION_ACK"] == [0]
        r = send(gcs.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6))
        r += send(gcs.command_long_encode(1, 1, 300, 0, 0, 0, *[NAN] * 5))  # MISSION_START
        assert [m.result for _l, m in r if m.get_type() == "COMMAND_ACK"] == [0, 0]
        while not ep.crashed and sitl.status.sim_s < 120.0:
            sitl.step()
        assert ep.crashed and not ep.armed


def test_tcp_link_serves_a_client():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    th, stop, sitl = start_sitl_thread(
        SitlConfig(fdm="kinematic", speedup=5.0, links=(f"tcpin:127.0.0.1:{port}",), seed=1)
    )
    client = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    client.settimeout(0.1)
    mav = mavlink.MAVLink(None, 245, 190)
    mav.robust_parsing = True
    try:

        def wait(pred, timeout_s):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                try:
                    data = client.recv(65535)
                except TimeoutError:
                    continue
                for m in mav.parse_buffer(data) or []:
                    if pred(m):
                        return m
            raise AssertionError("nothing before the deadline")

        hb = wait(lambda m: m.get_type() == "HEARTBEAT", 10.0)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        end = time.monotonic() + 20.0
        while sitl.endpoint.prearm_failure() is not None and time.monotonic() < end:
            time.sleep(0.05)
        client.sendall(mav.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6).pack(mav))
        ack = wait(lambda m: m.get_type() == "COMMAND_ACK", 5.0)
        assert ack.result == 0 and sitl.endpoint.armed
    finally:
        client.close()
        stop.set()
        th.join(10.0)
