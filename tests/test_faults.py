"""Fault injection the PX4 SITL way (issue 15, item 3): MAV_CMD_INJECT_FAILURE and wind.

A kinematic SITL without links, stepped as fast as it runs; commands go straight into its
endpoint and everything it would send is collected. Each fault is checked by its effect on
the telemetry a ground station or the companion reads.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot import faults as fl
from autopilot.modes import FlightMode
from autopilot.sitl import Sitl, SitlConfig
from autopilot.snapshot import Clock
from autopilot.wind import WindField, WindParams, mean_wind_ned
from uav_errors import UsageError

NAN = math.nan
INJECT = mavlink.MAV_CMD_INJECT_FAILURE


class Bench:
    """A SITL with a ground station that talks to its endpoint directly."""

    def __init__(self, **params: float) -> None:
        cfg = SitlConfig(
            world="I", fdm="kinematic", speedup=0.0, links=(), status_interval_s=0.0,
            params=tuple(params.items()),
        )  # fmt: skip
        self.sitl = Sitl(cfg, out=None).open()
        ep = self.sitl.endpoint
        assert ep is not None  # telemetry on sim time: counts do not depend on the CPU
        ep.config = dataclasses.replace(ep.config, streams_on_sim_clock=True)
        self.sent: list[mavlink.MAVLink_message] = []
        self.sitl._send = lambda replies: self.sent.extend(m for _lk, m in replies)  # type: ignore[method-assign]
        self.gcs = mavlink.MAVLink(None, 255, 190)
        self.parser = mavlink.MAVLink(None, 0, 0)

    @property
    def ep(self):  # noqa: ANN201 - the endpoint
        """The endpoint."""
        assert self.sitl.endpoint is not None
        return self.sitl.endpoint

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.sitl.config.control_period_s))):
            self.sitl.step()

    def command(self, command: int, *p: float) -> tuple[int, list[str]]:
        args = list(p) + [0.0] * (7 - len(p))
        msg = self.gcs.command_long_encode(1, 1, command, 0, *args)
        decoded = self.parser.parse_buffer(msg.pack(self.gcs))
        clock = Clock(self.sitl.status.sim_s, self.sitl.status.wall_s)
        replies = [m for _lk, m in self.ep.handle(decoded[0], 0, clock)]
        self.sent.extend(replies)
        acks = [m.result for m in replies if m.get_type() == "COMMAND_ACK"]
        return acks[0], [m.text for m in replies if m.get_type() == "STATUSTEXT"]

    def hover(self, altitude_m: float = 10.0) -> None:
        self.run(2.0)
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        takeoff = (mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, altitude_m)
        assert self.command(*takeoff)[0] == 0
        self.run(altitude_m / 1.5 + 3.0)
        assert self.ep.mode is FlightMode.HOLD and self.truth.altitude_m > altitude_m - 1.0

    @property
    def truth(self):  # noqa: ANN201
        """The vehicle's ground truth now."""
        return self.sitl.snapshot.truth  # type: ignore[union-attr]

    def of_type(self, name: str) -> list[mavlink.MAVLink_message]:
        return [m for m in self.sent if m.get_type() == name]

    def texts(self) -> list[str]:
        return [m.text for m in self.of_type("STATUSTEXT")]


def test_inject_failure_refused_without_sys_failure_en_and_unsupported_combinations():
    b = Bench()
    result, texts = b.command(INJECT, fl.GPS, fl.OFF, 0)
    assert result == mavlink.MAV_RESULT_DENIED and "SYS_FAILURE_EN" in texts[0]
    assert b.ep.faults.active == {}
    assert b.ep.params.set("SYS_FAILURE_EN", 1.0) is None
    assert b.command(INJECT, fl.GPS, mavlink.FAILURE_TYPE_GARBAGE, 0)[0] == (
        mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert b.command(INJECT, mavlink.FAILURE_UNIT_SENSOR_BARO, fl.OFF, 0)[0] == (
        mavlink.MAV_RESULT_UNSUPPORTED
    )
    assert b.command(INJECT, fl.MOTOR, fl.OFF, 5)[0] == mavlink.MAV_RESULT_DENIED  # 4 motors
    assert b.command(INJECT, fl.GPS, fl.OFF, NAN)[0] == mavlink.MAV_RESULT_DENIED
    assert b.ep.faults.active == {}
    assert b.command(INJECT, fl.GPS, fl.STUCK, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert b.command(INJECT, fl.GPS, fl.OK, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert b.ep.faults.active == {}


def test_bad_fault_and_wind_params_refused():
    with pytest.raises(UsageError, match="SIM_WIND_SPD"):
        SitlConfig(fdm="kinematic", params=(("SIM_WIND_SPD", 99.0),))
    with pytest.raises(UsageError, match="SYS_FAILURE_EN"):
        SitlConfig(fdm="kinematic", params=(("SYS_FAILURE_EN", 0.5),))
    b = Bench()
    assert b.ep.params.set("SIM_WIND_DIR", -1.0) is not None
    assert b.ep.params.set("SIM_WIND_TURB", NAN) is not None
    assert b.ep.params.set("BAT_CRIT_THR", 0.3) is not None  # above BAT_LOW_THR 0.15
    assert b.ep.params["BAT_CRIT_THR"] == 0.07


def test_gps_off_no_fix_position_stops_then_descend():
    b = Bench(SYS_FAILURE_EN=1)
    b.hover()
    b.sent.clear()
    b.run(1.0)
    assert {m.fix_type for m in b.of_type("GPS_RAW_INT")} == {3}
    assert b.of_type("GLOBAL_POSITION_INT") and b.of_type("LOCAL_POSITION_NED")
    assert b.command(INJECT, fl.GPS, fl.OFF, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.sent.clear()
    b.run(3.0)  # dead-reckoning (EKF2_NOAID_TOUT 5 s): position still reported
    assert {m.fix_type for m in b.of_type("GPS_RAW_INT")[2:]} == {1}  # no fix
    assert b.ep.mode is FlightMode.HOLD and b.of_type("GLOBAL_POSITION_INT")
    b.run(2.5)
    b.sent.clear()
    b.run(1.0)  # position lost at 5 s, failsafe 1 s later (COM_POS_FS_DELAY)
    assert not b.of_type("GLOBAL_POSITION_INT") and not b.of_type("LOCAL_POSITION_NED")
    assert b.ep.mode is FlightMode.LAND
    assert "Failsafe: no position estimate, Descend" in b.texts()
    result, texts = b.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "no position" in texts[0]
    assert b.command(INJECT, fl.GPS, fl.OK, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.run(1.0)
    assert b.ep.position_valid() and b.ep.mode is FlightMode.LAND  # stays landing, as PX4


def test_gps_stuck_and_wrong():
    b = Bench(SYS_FAILURE_EN=1)
    b.hover()
    assert b.command(INJECT, fl.GPS, fl.STUCK, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.run(0.5)
    b.sent.clear()
    b.ep.vehicle.set_velocity_ned(3.0, 0.0, 0.0, None)  # the vehicle moves ...
    b.run(3.0)
    fixes = {(m.lat, m.lon) for m in b.of_type("GPS_RAW_INT")}
    assert len(fixes) == 1 and b.truth.velocity_north_m_s > 2.0  # ... the GPS does not
    assert b.command(INJECT, fl.GPS, fl.WRONG, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.sent.clear()
    b.run(1.0)
    lat0 = b.ep.config.origin.lat_deg
    raw = b.of_type("GPS_RAW_INT")[-1]
    assert raw.lat * 1e-7 - lat0 == pytest.approx(1.0, abs=0.01)  # PX4's +1 deg


def test_range_finder_off_stuck_wrong():
    b = Bench(SYS_FAILURE_EN=1)
    b.run(1.0)
    assert b.of_type("DISTANCE_SENSOR")
    assert b.command(INJECT, fl.DISTANCE_SENSOR, fl.OFF, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.sent.clear()
    b.run(1.0)
    assert not b.of_type("DISTANCE_SENSOR") and not b.of_type("OBSTACLE_DISTANCE")
    assert np.isnan(b.sitl.snapshot.ranges_m).all()  # type: ignore[union-attr]
    (status,) = b.ep._stream_message(mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    assert not status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY
    assert b.command(INJECT, fl.DISTANCE_SENSOR, fl.WRONG, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.sent.clear()
    b.run(0.5)
    assert {m.current_distance for m in b.of_type("DISTANCE_SENSOR")} == {50}  # 0.5 m in cm
    assert b.command(INJECT, fl.DISTANCE_SENSOR, fl.OK, 0)[0] == mavlink.MAV_RESULT_ACCEPTED
    b.sent.clear()
    b.run(0.5)
    assert {m.current_distance for m in b.of_type("DISTANCE_SENSOR")} != {50}


def test_motor_off_in_flight_crashes_and_blocks_arming():
    b = Bench(SYS_FAILURE_EN=1)
    b.hover(5.0)
    assert b.command(INJECT, fl.MOTOR, fl.OFF, 1)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert b.ep.crashed and not b.ep.armed
    assert any("motor failure" in t for t in b.texts())
    assert b.ep.prearm_failure() is not None


def test_wind_drifts_the_vehicle_and_is_settable_mid_flight():
    b = Bench()
    b.hover()
    n0, e0 = b.truth.north_m, b.truth.east_m
    b.run(3.0)
    calm_m = math.hypot(b.truth.north_m - n0, b.truth.east_m - e0)
    assert b.ep.params.set("SIM_WIND_SPD", 8.0) is None  # from the north: pushes south
    worst_m = 0.0
    for _ in range(20):
        b.run(0.25)
        worst_m = max(worst_m, n0 - b.truth.north_m)
    assert calm_m < 0.05 and 0.3 < worst_m < 5.0  # drifts downwind, the integrator holds it
    assert b.sitl.wind_ned_m_s == pytest.approx(mean_wind_ned(8.0, 0.0))
    assert b.ep.params.set("SIM_WIND_SPD", 25.0) is None  # beyond the tilt limit (18 m/s)
    b.run(10.0)
    assert n0 - b.truth.north_m > 20.0


def test_wind_field_turbulence_and_gusts_statistics():
    rng = np.random.default_rng(3)
    field = WindField(rng)
    p = WindParams(speed_m_s=5.0, from_deg=90.0, turbulence_m_s=2.0)
    w = np.array([field.step(p, 0.1, 0.1 * k) for k in range(60_000)])  # ~170 correlation times
    assert w[:, 1].mean() == pytest.approx(-5.0, abs=0.6)  # from the east: blows west
    assert w[:, 0].std() == pytest.approx(2.0, rel=0.2)
    gust = WindField(np.random.default_rng(4))
    g = np.array([gust.step(WindParams(gust_m_s=6.0), 0.1, 0.1 * k) for k in range(6000)])
    speed = np.hypot(g[:, 0], g[:, 1])
    assert speed.max() == pytest.approx(6.0, rel=0.01) and (speed == 0.0).mean() > 0.5


def test_jsbsim_vehicle_takes_wind_mid_flight():
    pytest.importorskip("jsbsim")
    from fdm.jsbsim_backend import JSBSimMultirotor

    v = JSBSimMultirotor()
    v.reset(0.0, 0.0, 0.0, altitude_m=20.0)
    v.hold()
    v.step(2.0)
    n0 = v.state.north_m
    v.set_wind_ned(-10.0, 0.0, 0.0)
    assert v._fdm is not None and v._fdm["atmosphere/wind-north-fps"] == pytest.approx(
        -10.0 / 0.3048
    )
    v.step(3.0)
    drift = n0 - v.state.north_m
    v.close()
    assert drift > 0.05  # blown south before the position loop catches it
