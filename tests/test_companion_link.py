import os
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from fdm.errors import UsageError  # noqa: E402
from mission.link import UdpRelay, free_udp_port, parse_udp_url  # noqa: E402


def _hb(sysid: int, comp: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    msg = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0)
    return bytes(msg.pack(mav))


def _recv(sock: socket.socket, timeout_s: float = 2.0) -> bytes | None:
    sock.settimeout(timeout_s)
    try:
        return sock.recvfrom(65535)[0]
    except TimeoutError:
        return None


@pytest.mark.parametrize(
    ("url", "want"),
    [
        ("udpin://0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14580", ("udpout", "127.0.0.1", 14580)),
        ("udpin:127.0.0.1:9000", ("udpin", "127.0.0.1", 9000)),
        ("serial:///dev/ttyUSB0:57600", None),
        ("tcpout://127.0.0.1:5760", None),
    ],
)
def test_parse_url(url, want):
    assert parse_udp_url(url) == want


@pytest.mark.parametrize("url", ["udpin://0.0.0.0", "udp://:14540", "bogus://x", "udpin://h:99999"])
def test_bad_urls(url):
    with pytest.raises(UsageError, match="--connect"):
        parse_udp_url(url)


def test_relay_forwards_both_ways_logs_and_blacks_out(tmp_path):
    port = free_udp_port()
    relay = UdpRelay("udpin", "127.0.0.1", port, tlog_path=tmp_path / "c.tlog").start()
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    companion.bind(("127.0.0.1", relay.mavsdk_port))
    try:
        up = _hb(1, 1)
        vehicle.sendto(up, ("127.0.0.1", port))
        got = _recv(companion)
        assert got == up
        # the reply goes to the vehicle's address, learnt from its datagram
        down = _hb(1, 195)
        companion.sendto(
            down, got and companion.getsockname() and ("127.0.0.1", _relay_port(relay))
        )
        assert _recv(vehicle) == down
        relay.blackout(0.5)
        vehicle.sendto(up, ("127.0.0.1", port))
        assert _recv(companion, 0.3) is None
        time.sleep(0.4)
        vehicle.sendto(up, ("127.0.0.1", port))
        assert _recv(companion) == up
        assert relay.dropped >= 1
    finally:
        relay.close()
        vehicle.close()
        companion.close()
    mlog = mavutil.mavlink_connection(str(tmp_path / "c.tlog"), dialect="common")
    seen = []
    while (m := mlog.recv_match()) is not None:
        seen.append((m.get_type(), m.get_srcSystem(), m.get_srcComponent()))
        assert abs(m._timestamp - time.time()) < 60
    assert seen == [("HEARTBEAT", 1, 1), ("HEARTBEAT", 1, 195), ("HEARTBEAT", 1, 1)]


def _relay_port(relay: UdpRelay) -> int:
    assert relay._msock is not None
    return int(relay._msock.getsockname()[1])


def test_split_frames_v1_v2_signed_and_garbage():
    from mission.link import split_frames

    v2 = _hb(1, 1)
    mav1 = mavlink2.MAVLink(None, srcSystem=3, srcComponent=4)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    v1 = bytes(
        mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(mav1, force_mavlink1=True)
    )
    signed = bytearray(v2)
    signed[2] |= 1  # pretend signed: 13 more bytes follow
    signed += bytes(13)
    data = b"\x00\x11" + v2 + v1 + bytes(signed) + v2[:5]
    frames = split_frames(data)
    assert frames == [v2, v1, bytes(signed)]
