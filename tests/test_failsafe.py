"""Position-loss and battery failsafes with PX4's parameters, on synthetic clocks.

The decisions of :class:`autopilot.failsafe.Failsafe` alone, the battery model's drain,
and the endpoint carrying them out on a kinematic vehicle (the pattern of
tests/test_rtl_failsafe.py: no sockets, no wall clock).
"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.battery import BatteryModel, BatteryReading
from autopilot.failsafe import OFFBOARD_LOSS_MIN_WALL_S, BatteryLevel, Failsafe, FailsafeAction
from autopilot.modes import FlightMode
from autopilot.params import ParamTable
from autopilot.protocol import Endpoint, EndpointConfig
from autopilot.snapshot import Clock, GeoOrigin, snapshot_from_truth
from fdm.multirotor import KinematicMultirotor

BOUNDS = (-500.0, -500.0, 500.0, 500.0)


def test_position_loss_waits_com_pos_fs_delay_then_descends_once():
    params = ParamTable()
    params.set("COM_POS_FS_DELAY", 2.0)
    fs = Failsafe(params, BOUNDS)
    assert fs.position_valid(4.9) and not fs.position_valid(5.1)  # EKF2_NOAID_TOUT 5 s
    assert fs.position_loss(False, 10.0, flying=True) is None
    assert fs.position_loss(False, 11.9, flying=True) is None
    event = fs.position_loss(False, 12.0, flying=True)
    assert event is not None and event.action is FailsafeAction.DESCEND
    assert event.text == "Failsafe: no position estimate, Descend"
    assert fs.position_loss(False, 13.0, flying=True) is None  # once per loss
    assert fs.position_loss(True, 14.0, flying=True) is None
    assert fs.position_loss(False, 15.0, flying=False) is None  # on the ground: nothing
    assert fs.position_loss(False, 17.0, flying=False) is None


@pytest.mark.parametrize(
    ("act", "at_critical", "at_emergency"),
    [
        (0, FailsafeAction.WARN, FailsafeAction.WARN),
        (2, FailsafeAction.LAND, None),  # already landing: emergency changes nothing
        (3, FailsafeAction.RTL, FailsafeAction.LAND),
    ],
)
def test_battery_levels_and_com_low_bat_act(act, at_critical, at_emergency):
    params = ParamTable()
    params.set("COM_LOW_BAT_ACT", act)
    fs = Failsafe(params, BOUNDS)
    assert fs.battery(0.5, flying=True) is None
    low = fs.battery(0.15, flying=True)
    assert low is not None and low.action is FailsafeAction.WARN and "Battery low" in low.text
    assert fs.battery(0.14, flying=True) is None  # same level: once
    crit = fs.battery(0.07, flying=True)
    assert crit is not None and crit.action is at_critical
    emerg = fs.battery(0.05, flying=True)
    assert emerg is not None
    if at_emergency is not None:
        assert emerg.action is at_emergency
    assert fs.battery(0.2, flying=True) is None and fs.battery_level is BatteryLevel.EMERGENCY


def test_battery_on_the_ground_only_warns():
    params = ParamTable()
    params.set("COM_LOW_BAT_ACT", 3)
    fs = Failsafe(params, BOUNDS)
    event = fs.battery(0.06, flying=False)
    assert event is not None and event.action is FailsafeAction.WARN


def test_battery_model_drain_with_time_speed_and_capacity():
    hover = BatteryModel()
    for _ in range(600):
        r = hover.step(1.0, 5000.0, True, 0.0, 0.0)
    assert r.remaining == pytest.approx(0.5, abs=0.01)  # 5000 mAh hovers 20 min
    fast = BatteryModel()
    for _ in range(600):
        f = fast.step(1.0, 5000.0, True, 10.0, 0.0)
    assert f.remaining < r.remaining - 0.05 and f.current_a > r.current_a
    idle = BatteryModel().step(600.0, 5000.0, False, 0.0, 0.0)
    assert idle.remaining > 0.99
    assert 14.0 < r.voltage_v < 16.8 and r.voltage_v > f.voltage_v
    assert BatteryModel().step(60.0, 100.0, True, 0.0, 0.0).remaining == 0.0


class Flight:
    """Endpoint + kinematic vehicle + the battery model on one synthetic clock."""

    def __init__(self, params: ParamTable) -> None:
        self.vehicle = KinematicMultirotor(dt_s=0.02)
        self.vehicle.reset(0.0, 0.0, 0.0)
        params.set("SIM_POS_RATE", 0.0)
        params.set("SIM_RNG_RATE", 0.0)
        origin = GeoOrigin(47.3769, 8.5417)
        self.ep = Endpoint(self.vehicle, EndpointConfig(origin, BOUNDS), params)
        self.battery = BatteryModel()
        self.t = 0.0
        self.texts: list[str] = []
        self.gps_age_s = 0.0
        self.reading: BatteryReading | None = None
        self.tick(0.0)

    def tick(self, dt_s: float) -> None:
        truth = self.vehicle.state
        self.reading = self.battery.step(
            dt_s, self.ep.params["BAT1_CAPACITY"], not truth.landed, truth.ground_speed_m_s, 0.0
        )
        snap = snapshot_from_truth(truth, battery=self.reading, gps_age_s=self.gps_age_s)
        for _lk, msg in self.ep.tick(snap, Clock(self.t, self.t)):
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)

    def run(self, seconds: float, dt_s: float = 0.1) -> None:
        for _ in range(int(round(seconds / dt_s))):
            self.vehicle.step(dt_s)
            self.t += dt_s
            if math.isfinite(self.gps_age_s):
                self.gps_age_s = self.gps_age_s if self.gps_age_s == 0.0 else self.gps_age_s + dt_s
            self.tick(dt_s)

    def cmd(self, command: int, *p: float) -> int:
        args = list(p) + [0.0] * (7 - len(p))
        gcs = mavlink.MAVLink(None, 255, 190)
        msg = mavlink.MAVLink(None, 0, 0).parse_buffer(
            gcs.command_long_encode(1, 1, command, 0, *args).pack(gcs)
        )[0]
        replies = self.ep.handle(msg, 0, Clock(self.t, self.t))
        return next(m.result for _lk, m in replies if m.get_type() == "COMMAND_ACK")

    def takeoff(self, altitude_m: float) -> None:
        assert self.cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        nan = math.nan
        assert self.cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, altitude_m) == 0
        self.run(altitude_m / 1.5 + 3.0)


def test_low_battery_returns_then_lands_and_reports_battery_status():
    params = ParamTable()
    params.set("COM_LOW_BAT_ACT", 3)
    params.set("BAT1_CAPACITY", 100.0)  # 100 mAh at 15 A: 24 s of hover
    f = Flight(params)
    f.takeoff(10.0)
    assert f.ep.mode is FlightMode.HOLD
    for _ in range(300):
        f.run(0.1)
        if f.ep.mode is FlightMode.RTL:
            break
    assert "Battery low" in " ".join(f.texts) and f.ep.mode is FlightMode.RTL
    assert f.texts[-1].startswith("Failsafe: battery critical") and f.texts[-1].endswith("RTL")
    assert f.reading is not None and f.reading.remaining == pytest.approx(0.07, abs=0.01)
    status = f.ep._stream_message(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS)[0]
    assert status.battery_remaining == 7 and status.current_consumed >= 92
    assert status.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
    sys_status = f.ep._stream_message(mavlink.MAVLINK_MSG_ID_SYS_STATUS)[0]
    assert sys_status.battery_remaining == 7
    assert sys_status.current_battery >= 1500  # the 15 A of hover (cA)
    f.run(10.0)
    assert f.ep.mode is FlightMode.LAND and f.texts[-1].startswith("Failsafe: battery emergency")


def test_gps_age_past_noaid_timeout_descends_in_offboard_too():
    params = ParamTable()
    f = Flight(params)
    f.takeoff(8.0)
    f.gps_age_s = 1e-3  # starts counting: the last fix is now
    f.run(5.5)
    assert f.ep.mode is FlightMode.HOLD  # 5 s dead-reckoning + 1 s delay not yet over
    f.run(1.0)
    assert f.ep.mode is FlightMode.LAND and f.texts[-1].endswith("Descend")


def test_offboard_loss_times_the_setpoints_on_the_vehicle_clock():
    params = ParamTable()  # COM_OF_LOSS_T 0.5 s
    fs = Failsafe(params, BOUNDS)
    assert fs.offboard_loss(None, 0.0, 0.0) is not None  # Offboard without any setpoint
    assert fs.offboard_loss(1.000, 1.000, 20.0) is None  # a setpoint, seen at 20.0 s vehicle
    # a simulator 20x faster than the wall clock: 0.03 s of wall is 0.6 s of vehicle time,
    # past COM_OF_LOSS_T, but inside the wall-time floor (a companion's scheduling hiccup)
    assert fs.offboard_loss(1.000, 1.030, 20.6) is None
    event = fs.offboard_loss(1.000, 1.000 + OFFBOARD_LOSS_MIN_WALL_S + 0.01, 22.2)
    assert event is not None and event.action is FailsafeAction.HOLD
    assert event.text == "Failsafe: offboard setpoints lost, Hold"
    # a stalled simulator: 5 s of wall, 0.4 s of vehicle time since the last setpoint
    assert fs.offboard_loss(2.000, 2.000, 30.0) is None
    assert fs.offboard_loss(2.000, 7.000, 30.4) is None
    # without sim_s, the clock of the last per-tick check (position_loss) is used
    assert fs.position_loss(True, 40.0, flying=True) is None
    assert fs.offboard_loss(3.000, 3.000) is None
    assert fs.position_loss(True, 40.4, flying=True) is None
    assert fs.offboard_loss(3.000, 3.000) is None
    assert fs.position_loss(True, 40.6, flying=True) is None
    assert fs.offboard_loss(3.000, 3.000 + OFFBOARD_LOSS_MIN_WALL_S + 0.01) is not None


@pytest.mark.parametrize(("speedup", "setpoint_every_s"), [(20.0, 0.4), (0.1, 0.05)])
def test_the_endpoint_times_offboard_loss_on_the_vehicle_clock(speedup, setpoint_every_s):
    """Setpoints every 0.4 s of vehicle time at 20x (0.02 s of wall) keep Offboard; their
    end fires COM_OF_LOSS_T (0.5 s) of vehicle time later, but not before
    OFFBOARD_LOSS_MIN_WALL_S of wall (2 s of vehicle time at 20x). At 0.1x a stream 0.05 s
    of vehicle time apart (0.5 s of wall) also keeps Offboard."""
    params = ParamTable()
    params.set("COM_OBL_RC_ACT", 5)
    f = Flight(params)
    f.takeoff(8.0)
    companion = mavlink.MAVLink(None, 1, 195)
    parser = mavlink.MAVLink(None, 0, 0)

    def send(msg) -> None:
        decoded = parser.parse_buffer(msg.pack(companion))[0]
        f.ep.handle(decoded, 1, Clock(f.t, f.t / speedup))

    def setpoint() -> None:
        send(
            companion.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0
            )
        )

    def run(seconds: float, dt_s: float = 0.02) -> None:
        for _ in range(int(round(seconds / dt_s))):
            f.vehicle.step(dt_s)
            f.t += dt_s
            snap = snapshot_from_truth(f.vehicle.state)
            for _lk, msg in f.ep.tick(snap, Clock(f.t, f.t / speedup)):
                if msg.get_type() == "STATUSTEXT":
                    f.texts.append(msg.text)

    setpoint()
    send(companion.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0))
    assert f.ep.mode is FlightMode.OFFBOARD
    for _ in range(10):
        run(setpoint_every_s)
        setpoint()
    assert f.ep.mode is FlightMode.OFFBOARD
    t_last = f.t
    while f.ep.mode is FlightMode.OFFBOARD and f.t < t_last + 5.0:
        run(0.02)
    assert f.ep.mode is FlightMode.HOLD
    assert f.texts[-1] == "Failsafe: offboard setpoints lost, Hold"
    expected_s = max(0.5, OFFBOARD_LOSS_MIN_WALL_S * speedup)  # vehicle seconds
    assert expected_s < f.t - t_last <= expected_s + 0.05


@pytest.mark.parametrize("speedup", [0.1, 1.0, 3.0, 20.0, 1000.0])
def test_a_late_simulator_never_bursts_past_the_offboard_loss_timeout(speedup):
    """A paced SITL that fell behind catches up at most MAX_BURST_VEHICLE_S of vehicle
    time at once (it used to be 0.25 s of wall: 0.75 s of vehicle time at 3x, 5 s at 20x,
    past COM_OF_LOSS_T, so a streaming companion was declared lost)."""
    from autopilot.sitl import MAX_BURST_VEHICLE_S, max_backlog_wall_s

    backlog_vehicle_s = max_backlog_wall_s(speedup) * speedup
    assert backlog_vehicle_s <= MAX_BURST_VEHICLE_S + 1e-12
    assert backlog_vehicle_s < ParamTable()["COM_OF_LOSS_T"] / 4
    assert 0.0 < max_backlog_wall_s(speedup) <= 0.25
