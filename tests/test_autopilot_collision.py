"""Collision prevention in the endpoint: CP_* parameters over MAVLink, offboard limiting."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode
from autopilot.protocol import Clock
from autopilot.sitl import Sitl, SitlConfig

NAN = math.nan


class _Gcs:
    """A ground station talking to a synchronously stepped SITL (no sockets)."""

    def __init__(self, sitl: Sitl) -> None:
        self.sitl = sitl
        self.mav, self.parser = mavlink.MAVLink(None, 245, 190), mavlink.MAVLink(None, 0, 0)

    def send(self, msg: Any) -> list[Any]:
        m = self.parser.parse_buffer(msg.pack(self.mav))[0]
        ep, st = self.sitl.endpoint, self.sitl.status
        assert ep is not None
        return [r for _link, r in ep.handle(m, 0, Clock(st.sim_s, st.wall_s))]

    def param_set(self, name: str, value: float, param_type: int = 9) -> list[Any]:
        raw = value
        if param_type == 6:  # PX4's byte-wise INT32
            (raw,) = struct.unpack("<f", struct.pack("<i", int(value)))
        return self.send(self.mav.param_set_encode(1, 1, name.encode(), raw, param_type))

    def command(self, cmd: int, *params: float) -> int:
        p = [*params, *[NAN] * (7 - len(params))]
        acks = [r for r in self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
                if r.get_type() == "COMMAND_ACK"]  # fmt: skip
        return int(acks[0].result)


def _snap(sitl: Sitl) -> Any:
    """The latest snapshot (always there once the SITL is open)."""
    assert sitl.snapshot is not None
    return sitl.snapshot


def _values(replies: list[Any]) -> dict[str, float]:
    out = {}
    for r in replies:
        if r.get_type() == "PARAM_VALUE":
            v = r.param_value
            if r.param_type == 6:
                (v,) = struct.unpack("<i", struct.pack("<f", v))
            out[r.param_id] = v
    return out


def test_cp_parameters_round_trip_and_out_of_range_is_refused() -> None:
    with Sitl(SitlConfig(fdm="kinematic", speedup=0.0, links=(), seed=4)) as sitl:
        gcs = _Gcs(sitl)
        everything = _values(gcs.send(gcs.mav.param_request_list_encode(1, 1)))
        assert everything["CP_DIST"] == -1.0 and everything["CP_DELAY"] == pytest.approx(0.4)
        assert everything["CP_GUIDE_ANG"] == 30.0 and everything["CP_GO_NO_DATA"] == 0
        assert _values(gcs.param_set("CP_DIST", 5.5)) == {"CP_DIST": 5.5}
        assert _values(gcs.param_set("CP_GO_NO_DATA", 1, param_type=6)) == {"CP_GO_NO_DATA": 1}
        read = gcs.send(gcs.mav.param_request_read_encode(1, 1, b"CP_DIST", -1))
        assert _values(read) == {"CP_DIST": 5.5}
        for name, bad in (("CP_DIST", 20.0), ("CP_DELAY", -0.1), ("CP_GUIDE_ANG", 95.0)):
            assert sitl.endpoint is not None
            before = sitl.endpoint.params[name]
            replies = gcs.param_set(name, bad)
            texts = [r.text for r in replies if r.get_type() == "STATUSTEXT"]
            assert texts and "refused" in texts[0] and name in texts[0]
            assert _values(replies) == {name: pytest.approx(before)}  # the unchanged value
        assert sitl.guard is not None and sitl.guard.params().distance_m == 5.5
        assert sitl.guard.params().go_no_data


def _fly_at_the_wall(fdm: str, speed_m_s: float, cp_delay_s: float | None) -> tuple[float, Sitl]:
    """Offboard at ``speed_m_s`` straight at the wall ahead of home (seed 4: 35 m); CP_DIST 4.

    Returns the smallest distance the straight-ahead beam read, and the SITL.
    """
    with Sitl(SitlConfig(fdm=fdm, speedup=0.0, links=(), seed=4)) as sitl:
        ep, gcs = sitl.endpoint, _Gcs(sitl)
        assert ep is not None and sitl.guard is not None
        sent: list[Any] = []
        send = sitl._send

        def record(replies: list[tuple[int | None, Any]]) -> None:
            sent.extend(m for _link, m in replies)
            send(replies)

        sitl._send = record  # type: ignore[method-assign]
        while ep.prearm_failure() is not None:
            sitl.step()
        gcs.param_set("CP_DIST", 4.0)
        gcs.param_set("COM_OF_LOSS_T", 60.0)  # a loaded machine's pauses are no setpoint loss
        if cp_delay_s is not None:
            gcs.param_set("CP_DELAY", cp_delay_s)
        assert gcs.command(400, 1) == 0
        assert gcs.command(22, *[NAN] * 6, 10.0) == 0
        while _snap(sitl).truth.altitude_m < 9.5 and sitl.status.sim_s < 60.0:
            sitl.step()
        snap = _snap(sitl)
        ahead0 = float(snap.ranges_m[4])
        assert 20.0 < ahead0 < snap.range_max_m, "seed 4 has a wall ahead of home"
        yaw = float(snap.truth.yaw_rad)
        vn, ve = speed_m_s * math.cos(yaw), speed_m_s * math.sin(yaw)

        def setpoint() -> None:
            gcs.send(gcs.mav.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0x09C7, 0, 0, 0, vn, ve, 0, 0, 0, 0, yaw, 0))  # fmt: skip

        setpoint()
        assert gcs.command(176, 129, 6, 0) == 0 and ep.mode is FlightMode.OFFBOARD
        closest, t_end = math.inf, sitl.status.sim_s + 25.0
        while sitl.status.sim_s < t_end and not ep.crashed:
            setpoint()
            sitl.step()
            closest = min(closest, float(_snap(sitl).ranges_m[4]))
        t = _snap(sitl).truth
        assert not ep.crashed and ep.mode is FlightMode.OFFBOARD
        assert math.hypot(t.velocity_north_m_s, t.velocity_east_m_s) < 0.1  # stopped
        assert sitl.guard.engagements >= 1 and sitl.guard.active
        texts = [m.text for m in sent if m.get_type() == "STATUSTEXT"]
        assert any(x.startswith("Obstacle ahead: slowing") for x in texts)  # no "collision"
        return closest, sitl


@pytest.mark.parametrize("speed_m_s", [5.0, 10.0])
def test_kinematic_vehicle_stops_short_of_the_wall(speed_m_s: float) -> None:
    # the point-mass vehicle tracks velocity with a 0.45 s lag: CP_DELAY covers it (PX4 asks
    # for CP_DELAY = sensor + tracking delay)
    closest, _ = _fly_at_the_wall("kinematic", speed_m_s, cp_delay_s=0.7)
    assert closest >= 4.0 - 0.5


def test_without_cp_dist_the_same_flight_crashes() -> None:
    with Sitl(SitlConfig(fdm="kinematic", speedup=0.0, links=(), seed=4)) as sitl:
        ep, gcs = sitl.endpoint, _Gcs(sitl)
        assert ep is not None
        while ep.prearm_failure() is not None:
            sitl.step()
        assert gcs.command(400, 1) == 0 and gcs.command(22, *[NAN] * 6, 10.0) == 0
        while _snap(sitl).truth.altitude_m < 9.5:
            sitl.step()
        yaw = float(_snap(sitl).truth.yaw_rad)
        sp = gcs.mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0x09C7, 0, 0, 0, 5 * math.cos(yaw), 5 * math.sin(yaw), 0, 0, 0, 0, yaw, 0
        )
        gcs.send(sp)
        gcs.param_set("COM_OF_LOSS_T", 60.0)
        assert gcs.command(176, 129, 6, 0) == 0
        t_end = sitl.status.sim_s + 25.0
        while sitl.status.sim_s < t_end and not ep.crashed:
            gcs.send(sp)
            sitl.step()
        assert ep.crashed and sitl.guard is not None and sitl.guard.engagements == 0


@pytest.mark.slow
@pytest.mark.parametrize("speed_m_s", [5.0, 10.0])
def test_jsbsim_vehicle_stops_short_of_the_wall_with_px4_defaults(speed_m_s: float) -> None:
    closest, _ = _fly_at_the_wall("jsbsim", speed_m_s, cp_delay_s=None)
    assert closest >= 4.0 - 0.5
