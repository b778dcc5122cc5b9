"""One commander at a time (issue 15, item 2): an exclusive companion port, and an endpoint
that refuses (and reports) offboard setpoints from a second source."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.commander import OffboardArbiter
from autopilot.modes import FlightMode
from fdm.errors import UsageError
from mission.link import UdpRelay, free_udp_port
from tests.test_autopilot_protocol import Harness, acks, of_type, take_off

VEL_YAW = 0x09C7


# -- the companion's listening port ----------------------------------------------------------


def test_a_second_relay_on_the_same_udpin_port_fails_at_once() -> None:
    port = free_udp_port()
    with UdpRelay("udpin", "0.0.0.0", port):
        t0 = time.monotonic()
        with pytest.raises(UsageError, match="in use") as err:
            UdpRelay("udpin", "0.0.0.0", port).start()
        assert time.monotonic() - t0 < 1.0
        assert "\n" not in str(err.value) and f"udpin://0.0.0.0:{port}" in str(err.value)
        with pytest.raises(UsageError, match="in use"):  # the loopback address is taken too
            UdpRelay("udpin", "127.0.0.1", port).start()


def test_the_relay_does_not_share_a_port_that_a_reuse_socket_holds() -> None:
    """SO_REUSEADDR on the other socket (as the relay once set) grants no sharing."""
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        other.bind(("127.0.0.1", port))
        with pytest.raises(UsageError, match="in use"):
            UdpRelay("udpin", "127.0.0.1", port).start()


@pytest.mark.slow  # fly builds the world first: ~5-15 s
def test_the_cli_refuses_a_taken_connect_port_with_one_line(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.cli import main

    port = free_udp_port()
    mission = tmp_path / "m.yaml"
    mission.write_text(
        "name: x\nworld: {type: IV, seed: 7}\n"
        "departure: {north_m: -591.5, east_m: 327.8}\n"
        "destinations: [{north_m: 244.9, east_m: -58.3}]\n"
        "cruise: {altitude_m: 90, speed_m_s: 5}\npolicy: reactive\n"
    )
    with UdpRelay("udpin", "0.0.0.0", port):
        code = main(["fly", "--mission", str(mission), "--connect", f"udpin://0.0.0.0:{port}",
                     "--out", str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "in use" in err[0]


# -- the arbiter (pure) -----------------------------------------------------------------------


def test_arbiter_first_source_commands_until_offboard_ends_or_it_goes_quiet() -> None:
    a, b = (1, 1, 195, ("127.0.0.1", 4000)), (1, 1, 195, ("127.0.0.1", 5000))
    arb = OffboardArbiter()
    assert arb.admit(a, 0.0, offboard=False, window_s=0.5) == (True, None)
    ok, warn = arb.admit(b, 0.1, offboard=True, window_s=0.5)
    assert not ok and warn is not None and ":5000" in warn and ":4000" in warn
    assert len(warn) <= 50  # fits a STATUSTEXT
    assert arb.admit(b, 0.2, offboard=True, window_s=0.5) == (False, None)  # warned once/s
    assert arb.admit(b, 1.2, offboard=True, window_s=0.5)[1] is not None
    # in Offboard a quiet commander keeps the vehicle (the failsafe acts, then release())
    assert not arb.admit(b, 5.0, offboard=True, window_s=0.5)[0]
    arb.release()
    assert arb.admit(b, 5.1, offboard=True, window_s=0.5) == (True, None)
    # outside Offboard, a commander quiet for longer than the window is replaced
    assert not arb.admit(a, 5.2, offboard=False, window_s=0.5)[0]
    assert arb.admit(a, 5.7, offboard=False, window_s=0.5) == (True, None)
    assert arb.refused == 5


# -- the endpoint core (bytes in / out) ------------------------------------------------------


def _setpoint(h: Harness, peer: mavlink.MAVLink, vn: float, addr=None, kind="local") -> list:
    if kind == "local":
        msg = peer.set_position_target_local_ned_encode(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VEL_YAW, 0, 0, 0, vn, 0, 0, 0, 0, 0, 0.0, 0
        )
    elif kind == "global":
        msg = peer.set_position_target_global_int_encode(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VEL_YAW,
            0, 0, 0, vn, 0, 0, 0, 0, 0, 0.0, 0,
        )  # fmt: skip
    else:
        msg = peer.set_attitude_target_encode(0, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 0.5)
    decoded = h.parser.parse_buffer(msg.pack(peer))
    assert decoded and len(decoded) == 1
    if addr is not None:
        decoded[0].src_addr = addr
    r = h.ep.handle(decoded[0], 1, h.clock)
    h.out += r
    return r


def _warnings(replies: list) -> list[str]:
    return [m.text for link, m in replies if m.get_type() == "STATUSTEXT" and link is None]


@pytest.mark.parametrize("second", ["other-ids", "same-ids-other-address"])
def test_offboard_setpoints_of_a_second_source_are_refused_and_reported(second: str) -> None:
    h = Harness()
    take_off(h, 5.0)
    first = h.companion  # 1/195
    addr_a, addr_b = ("127.0.0.1", 40000), ("127.0.0.1", 40001)
    if second == "other-ids":
        other, addr_b = mavlink.MAVLink(None, 2, 195), addr_a
    else:
        other = mavlink.MAVLink(None, 1, 195)
    _setpoint(h, first, 2.0, addr_a)
    r = h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    assert acks(r, mavlink.MAV_CMD_DO_SET_MODE) == [0] and h.ep.mode is FlightMode.OFFBOARD

    def both() -> None:
        _setpoint(h, first, 2.0, addr_a)
        _setpoint(h, other, -3.0, addr_b)

    n0 = len(h.out)
    h.run(2.0, every=both)
    s = h.vehicle.state
    assert s.velocity_north_m_s > 1.5  # the first commander's 2 m/s north, never -3
    assert h.ep.counters.foreign_setpoints == 100
    texts = _warnings(h.out[n0:])
    assert 2 <= len(texts) <= 3 and all("2nd commander" in t for t in texts)  # ~1 per second
    # the other setpoint kinds are refused from the second source too (and reported)
    for kind in ("global", "attitude"):
        h.t += 1.1
        _setpoint(h, first, 2.0, addr_a)
        r = _setpoint(h, other, 0.0, addr_b, kind=kind)
        assert _warnings(r), kind
    assert h.ep.mode is FlightMode.OFFBOARD


def test_the_second_source_may_command_once_offboard_has_ended() -> None:
    h = Harness()
    take_off(h, 5.0)
    other = mavlink.MAVLink(None, 2, 195)
    _setpoint(h, h.companion, 1.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    h.run(0.5, every=lambda: _setpoint(h, h.companion, 1.0))
    _setpoint(h, other, 0.0)
    assert h.ep.counters.foreign_setpoints == 1
    # the ground station takes the vehicle to Hold: offboard ends, the commander is released
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 4, 3), 176) == [0]
    assert h.ep.arbiter.commander is None
    assert _setpoint(h, other, 0.0) == []
    assert h.ep.arbiter.commander == (1, 2, 195, None)
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1), 176) == [0]
    before = h.ep.counters.foreign_setpoints
    h.run(0.5, every=lambda: _setpoint(h, h.companion, 1.0))  # now the first one is foreign
    assert h.ep.counters.foreign_setpoints > before
    assert of_type(h.out, "STATUSTEXT")
