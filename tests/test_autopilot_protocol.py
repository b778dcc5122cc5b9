"""Protocol core tests without sockets: MAVLink messages in, replies out, synthetic clocks."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode, mode_from_custom
from autopilot.protocol import Endpoint, EndpointConfig
from autopilot.snapshot import Clock, GeoOrigin, snapshot_from_truth
from fdm.multirotor import KinematicMultirotor

ORIGIN = GeoOrigin(47.3769, 8.5417)
BOUNDS = (-500.0, -500.0, 500.0, 500.0)
NAN = math.nan


class Harness:
    """An endpoint flying a kinematic vehicle on synthetic sim and wall clocks (speedup 1)."""

    def __init__(self, converged: bool = True, bounds=BOUNDS) -> None:
        self.vehicle = KinematicMultirotor(dt_s=0.02)
        self.vehicle.reset(10.0, 20.0, 0.0)
        self.ep = Endpoint(self.vehicle, EndpointConfig(ORIGIN, bounds, 10.0, 20.0))
        self.t = 0.0
        self.converged = converged
        self.collide = False
        self.gcs = mavlink.MAVLink(None, 245, 190)
        self.companion = mavlink.MAVLink(None, 1, 195)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.out: list[tuple[int | None, object]] = []
        self.tick()

    @property
    def clock(self) -> Clock:
        return Clock(self.t, self.t)

    def snapshot(self):
        return snapshot_from_truth(
            self.vehicle.state, estimator_converged=self.converged, collided=self.collide
        )

    def tick(self) -> list:
        r = self.ep.tick(self.snapshot(), self.clock)
        self.out += r
        return r

    def run(self, seconds: float, every=None) -> list:
        replies = []
        for _ in range(int(round(seconds / 0.02))):
            self.vehicle.step(0.02)
            self.t += 0.02
            if every is not None:
                every()
            replies += self.tick()
        return replies

    def send(self, msg, link: int = 0, peer=None) -> list:
        peer = peer or (self.gcs if link == 0 else self.companion)
        buf = msg.pack(peer)
        decoded = self.parser.parse_buffer(buf)
        assert decoded and len(decoded) == 1
        r = self.ep.handle(decoded[0], link, self.clock)
        self.out += r
        return r

    def command(self, cmd: int, *params: float, link: int = 0, target=(1, 1)) -> list:
        p = list(params) + [NAN] * (7 - len(params))
        peer = self.gcs if link == 0 else self.companion
        return self.send(peer.command_long_encode(target[0], target[1], cmd, 0, *p), link)

    def heartbeat_peer(self, link: int = 0) -> None:
        peer = self.gcs if link == 0 else self.companion
        mav_type = mavlink.MAV_TYPE_GCS if link == 0 else mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        self.send(peer.heartbeat_encode(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0), link)

    def setpoint_velocity(self, vn: float, ve: float, vd: float, yaw_rad: float, link: int = 1):
        msg = self.companion.set_position_target_local_ned_encode(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09C7, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw_rad, 0
        )
        return self.send(msg, link)


def acks(replies, command: int) -> list[int]:
    return [m.result for _l, m in replies if m.get_type() == "COMMAND_ACK" and m.command == command]


def of_type(replies, name: str) -> list:
    return [m for _l, m in replies if m.get_type() == name]


def take_off(h: Harness, altitude_m: float = 10.0) -> None:
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 400) == [0]
    assert acks(h.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, altitude_m), 22) == [0]
    h.run(altitude_m / 1.0 + 5.0)
    assert abs(h.vehicle.state.altitude_m - altitude_m) < 0.6
    assert h.ep.mode is FlightMode.HOLD


def test_heartbeat_identity_and_px4_custom_mode():
    h = Harness()
    hb = of_type(h.out, "HEARTBEAT")[0]
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO / LOITER = Hold
    assert mode_from_custom(hb.custom_mode) is FlightMode.HOLD
    # heartbeats keep coming at 1 Hz of wall time
    assert len(of_type(h.run(3.0), "HEARTBEAT")) == 3


def test_arm_needs_converged_estimator_and_sends_extra_heartbeat():
    h = Harness(converged=False)
    r = h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert acks(r, 400) == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    assert any(b"estimator" in m.text.encode() for m in of_type(r, "STATUSTEXT"))
    sys_status = of_type(h.run(1.0), "SYS_STATUS")[-1]
    assert not sys_status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    h.converged = True
    h.run(0.6)
    r = h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert acks(r, 400) == [0]
    hb = of_type(r, "HEARTBEAT")
    assert hb and hb[0].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert h.ep.system_status == mavlink.MAV_STATE_ACTIVE


def test_ack_targets_the_sender_and_refusals_are_never_silent():
    h = Harness()
    r = h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack = of_type(r, "COMMAND_ACK")[0]
    assert (ack.target_system, ack.target_component) == (245, 190)
    wire = mavlink.MAVLink(None, 0, 0).parse_buffer(ack.pack(mavlink.MAVLink(None, 1, 1)))
    assert wire[0].get_srcSystem() == 1 and wire[0].get_srcComponent() == 1
    assert acks(h.command(31337, 1), 31337) == [mavlink.MAV_RESULT_UNSUPPORTED]
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 9, 0), 176) == [mavlink.MAV_RESULT_DENIED]
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7), 400) == [
        mavlink.MAV_RESULT_DENIED
    ]
    assert acks(h.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, -3.0), 22) == [
        mavlink.MAV_RESULT_DENIED
    ]
    # target component 0 is accepted (MAVProxy), other systems/components are not ours
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(1, 0)), 400) == [0]
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(2, 1)) == []
    assert h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 100)) == []
    assert not h.ep.armed


def test_takeoff_uses_mis_takeoff_alt_when_p7_is_nan():
    h = Harness()
    h.send(h.gcs.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 7.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert acks(h.command(mavlink.MAV_CMD_NAV_TAKEOFF), 22) == [
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    ]  # not armed
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    r = h.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert acks(r, 22) == [0] and h.ep.mode is FlightMode.TAKEOFF
    states = of_type(h.run(1.0), "EXTENDED_SYS_STATE")
    assert states[-1].landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    h.run(10.0)
    assert abs(h.vehicle.state.altitude_m - 7.0) < 0.6
    assert h.ep.mode is FlightMode.HOLD
    assert of_type(h.run(0.5), "EXTENDED_SYS_STATE")[-1].landed_state == 2  # IN_AIR


def test_disarm_in_air_refused_unless_forced():
    h = Harness()
    take_off(h, 5.0)
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0), 400) == [
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    ]
    assert h.ep.armed
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), 400) == [0]
    assert not h.ep.armed and h.ep.crashed


def test_offboard_needs_streaming_setpoints():
    h = Harness()
    take_off(h, 5.0)
    r = h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    assert acks(r, 176) == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    h.setpoint_velocity(0, 0, 0, 0.0)
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1), 176) == [0]
    hb = of_type(h.out, "HEARTBEAT")[-1]
    assert mode_from_custom(hb.custom_mode) is FlightMode.OFFBOARD


def test_offboard_velocity_and_yaw_are_flown():
    h = Harness()
    take_off(h, 5.0)
    h.setpoint_velocity(0, 0, 0, 0.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    e0 = h.vehicle.state.east_m
    h.run(6.0, every=lambda: h.setpoint_velocity(0.0, 3.0, 0.0, math.pi / 2))
    s = h.vehicle.state
    assert abs(s.yaw_rad - math.pi / 2) < 0.05
    assert s.east_m - e0 > 10.0 and abs(s.velocity_east_m_s - 3.0) < 0.3
    gpi = of_type(h.out, "GLOBAL_POSITION_INT")[-1]
    assert abs(gpi.hdg - 9000) < 300 and abs(gpi.vy - 300) < 40


@pytest.mark.parametrize(
    ("action", "expected"),
    [(5, FlightMode.HOLD), (4, FlightMode.LAND), (3, FlightMode.RTL), (0, FlightMode.HOLD)],
)
def test_offboard_loss_triggers_com_obl_rc_act_in_time(action, expected):
    h = Harness()
    h.send(h.gcs.param_set_encode(1, 1, b"COM_OBL_RC_ACT", _int_as_float(action), 6))
    assert h.ep.params["COM_OBL_RC_ACT"] == action
    take_off(h, 5.0)
    h.setpoint_velocity(0, 0, 0, 0.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    h.run(1.0, every=lambda: h.setpoint_velocity(1.0, 0.0, 0.0, 0.0))
    assert h.ep.mode is FlightMode.OFFBOARD
    t_last = h.t
    replies = []
    while h.ep.mode is FlightMode.OFFBOARD and h.t < t_last + 2.0:
        replies += h.run(0.02)
    loss_t = h.ep.params["COM_OF_LOSS_T"]
    assert h.ep.mode is expected
    assert loss_t < h.t - t_last <= loss_t + 0.2
    texts = [m.text for m in of_type(replies, "STATUSTEXT")]
    assert any("offboard" in t.lower() for t in texts)
    hb = of_type(replies, "HEARTBEAT")[-1]
    assert mode_from_custom(hb.custom_mode) is expected


def _int_as_float(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


def test_parameter_protocol():
    h = Harness()
    values = of_type(h.send(h.gcs.param_request_list_encode(1, 1)), "PARAM_VALUE")
    n = len(h.ep.params)
    assert len(values) == n and {v.param_index for v in values} == set(range(n))
    assert all(v.param_count == n for v in values)
    names = {v.param_id for v in values}
    assert {
        "MIS_TAKEOFF_ALT",
        "RTL_RETURN_ALT",
        "COM_OF_LOSS_T",
        "COM_OBL_RC_ACT",
        "GF_ACTION",
    } <= names
    r = h.send(h.gcs.param_set_encode(1, 1, b"RTL_RETURN_ALT", 35.0, 9))
    assert (
        of_type(r, "PARAM_VALUE")[0].param_value == 35.0 and h.ep.params["RTL_RETURN_ALT"] == 35.0
    )
    # out of range and NaN are refused: the echo carries the unchanged value
    for bad in (1e6, NAN):
        r = h.send(h.gcs.param_set_encode(1, 1, b"RTL_RETURN_ALT", bad, 9))
        assert of_type(r, "PARAM_VALUE")[0].param_value == 35.0
        assert of_type(r, "STATUSTEXT")
    r = h.send(h.gcs.param_request_read_encode(1, 1, b"COM_OBL_RC_ACT", -1))
    pv = of_type(r, "PARAM_VALUE")[0]
    assert pv.param_type == 6 and struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
    r = h.send(h.gcs.param_request_read_encode(1, 1, b"", 0))
    assert of_type(r, "PARAM_VALUE")[0].param_id == h.ep.params.specs[0].name


def _item(peer, seq: int, lat: float, lon: float, alt: float, cmd: int = 16, target=(1, 1)):
    return peer.mission_item_int_encode(
        target[0], target[1], seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
        0, 0, 0, NAN, int(lat * 1e7), int(lon * 1e7), alt, 0,
    )  # fmt: skip


def upload(h: Harness, points: list[tuple[float, float, float]]) -> list:
    replies = []
    h.heartbeat_peer(0)
    h.heartbeat_peer(1)
    r = h.send(h.gcs.mission_count_encode(1, 1, len(points), 0))
    replies += r
    for i, (lat, lon, alt) in enumerate(points):
        req = of_type(r, "MISSION_REQUEST_INT")
        assert req and req[0].seq == i and req[0].target_system == 245
        r = h.send(_item(h.gcs, i, lat, lon, alt))
        replies += r
    return replies


def test_mission_upload_download_and_mission_changed_on_other_link():
    h = Harness()
    pts = [ORIGIN.to_geodetic(30.0 * k, 20.0, 0.0)[:2] + (15.0 + k,) for k in range(3)]
    replies = upload(h, pts)
    final = [(lk, m) for lk, m in replies if m.get_type() == "MISSION_ACK"]
    assert (final[0][0], final[0][1].type, final[0][1].target_system) == (0, 0, 245)
    assert [(lk, m.type, m.target_system, m.target_component) for lk, m in final[1:]] == [
        (1, 0, 1, 195)
    ]  # unsolicited, to the companion
    r = h.send(h.gcs.mission_request_list_encode(1, 1, 0))
    assert of_type(r, "MISSION_COUNT")[0].count == 3
    for i, (lat, lon, alt) in enumerate(pts):
        it = of_type(h.send(h.gcs.mission_request_int_encode(1, 1, i, 0)), "MISSION_ITEM_INT")[0]
        assert (it.seq, it.command, it.x, it.y) == (i, 16, int(lat * 1e7), int(lon * 1e7))
        assert it.z == pytest.approx(alt)
    bad = h.send(h.gcs.mission_request_int_encode(1, 1, 9, 0))
    assert of_type(bad, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    r = h.send(h.gcs.mission_clear_all_encode(1, 1, 0))
    assert of_type(r, "MISSION_ACK")[0].type == 0 and h.ep.mission.items == []


def test_a_repeated_final_item_gets_the_lost_ack_again():
    """A GCS that missed the MISSION_ACK sends the last item again: PX4 acks it again."""
    h = Harness()
    pts = [ORIGIN.to_geodetic(30.0 * k, 20.0, 0.0)[:2] + (15.0 + k,) for k in range(2)]
    upload(h, pts)
    lat, lon, alt = pts[-1]
    again = h.send(_item(h.gcs, 1, lat, lon, alt))
    assert [m.type for m in of_type(again, "MISSION_ACK")] == [mavlink.MAV_MISSION_ACCEPTED]
    assert len(h.ep.mission.items) == 2
    # any other stray item outside an upload is still denied
    stray = h.send(_item(h.gcs, 0, lat, lon, alt))
    assert [m.type for m in of_type(stray, "MISSION_ACK")] == [mavlink.MAV_MISSION_DENIED]
    h.send(h.gcs.mission_clear_all_encode(1, 1, 0))  # a clear forgets the finished upload
    late = h.send(_item(h.gcs, 1, lat, lon, alt))
    assert [m.type for m in of_type(late, "MISSION_ACK")] == [mavlink.MAV_MISSION_DENIED]


def test_mission_upload_retransmits_and_refuses_unsupported_items():
    h = Harness()
    h.send(h.gcs.mission_count_encode(1, 1, 2, 0))
    r = h.run(0.3)
    assert [m.seq for m in of_type(r, "MISSION_REQUEST_INT")] == [0]
    lat, lon, _ = ORIGIN.to_geodetic(0.0, 0.0, 0.0)
    r = h.send(_item(h.gcs, 0, lat, lon, 10.0, cmd=mavlink.MAV_CMD_NAV_VTOL_TAKEOFF))
    assert of_type(r, "MISSION_ACK")[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    assert h.ep.mission.items == []


def test_mission_mode_flies_waypoints_in_straight_lines():
    h = Harness()
    here = h.vehicle.state
    wps = [
        (here.north_m + 40.0, here.east_m, 12.0),
        (here.north_m + 40.0, here.east_m + 30.0, 12.0),
    ]
    upload(h, [ORIGIN.to_geodetic(n, e, 0.0)[:2] + (a,) for n, e, a in wps])
    h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 4, 4), 176) == [0]
    reached = []
    for _ in range(60):
        r = h.run(1.0)
        reached += [m.seq for m in of_type(r, "MISSION_ITEM_REACHED")]
        if len(reached) == 2:
            break
    assert reached == [0, 1]
    s = h.vehicle.state
    assert math.hypot(s.north_m - wps[1][0], s.east_m - wps[1][1]) < 3.0
    assert abs(s.altitude_m - 12.0) < 1.5
    h.run(1.0)
    assert h.ep.mode is FlightMode.HOLD


def test_rtl_climbs_returns_and_lands():
    h = Harness()
    h.send(h.gcs.param_set_encode(1, 1, b"RTL_RETURN_ALT", 15.0, 9))
    take_off(h, 5.0)
    h.setpoint_velocity(0, 0, 0, 0.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    h.run(5.0, every=lambda: h.setpoint_velocity(4.0, 0.0, 0.0, 0.0))
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 4, 5), 176) == [0]
    max_alt = 0.0
    for _ in range(120):
        h.run(0.5)
        max_alt = max(max_alt, h.vehicle.state.altitude_m)
        if not h.ep.armed:
            break
    s = h.vehicle.state
    assert not h.ep.armed and s.landed
    assert max_alt > 14.0
    assert math.hypot(s.north_m - 10.0, s.east_m - 20.0) < 1.5
    assert h.ep.mode is FlightMode.HOLD


def test_collision_crashes_disarms_and_reports_emergency():
    h = Harness()
    take_off(h, 5.0)
    h.collide = True
    r = h.run(0.1)
    assert h.ep.crashed and not h.ep.armed
    assert any(m.severity == mavlink.MAV_SEVERITY_CRITICAL for m in of_type(r, "STATUSTEXT"))
    assert of_type(r, "HEARTBEAT")[0].system_status == mavlink.MAV_STATE_EMERGENCY
    assert h.vehicle.state.altitude_m == 0.0
    h.collide = False
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 400) == [
        mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    ]
    assert acks(h.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1), 246) == [0]
    assert acks(h.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 400) == [0]


def test_geofence_breach_runs_gf_action():
    h = Harness()
    h.send(h.gcs.param_set_encode(1, 1, b"GF_MAX_HOR_DIST", 20.0, 9))
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    inside = of_type(h.run(1.0), "SYS_STATUS")[-1]  # a ground station sees a healthy fence
    assert inside.onboard_control_sensors_present & fence
    assert inside.onboard_control_sensors_enabled & fence
    assert inside.onboard_control_sensors_health & fence
    take_off(h, 5.0)
    h.setpoint_velocity(0, 0, 0, 0.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    r = h.run(10.0, every=lambda: h.setpoint_velocity(5.0, 0.0, 0.0, 0.0))
    assert h.ep.mode is FlightMode.HOLD  # GF_ACTION 2 = Hold
    assert any("geofence" in m.text.lower() for m in of_type(r, "STATUSTEXT"))
    assert not of_type(r, "SYS_STATUS")[-1].onboard_control_sensors_health & fence  # breached


def test_set_message_interval_and_request_message():
    h = Harness()
    r = h.command(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100000
    )
    assert acks(r, 511) == [0]
    assert 9 <= len(of_type(h.run(1.0), "EXTENDED_SYS_STATE")) <= 11
    h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, -1)
    assert of_type(h.run(1.0), "EXTENDED_SYS_STATE") == []
    assert acks(h.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 77777, 1000), 511) == [2]
    r = h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    av = of_type(r, "AUTOPILOT_VERSION")[0]
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    r = h.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    home = of_type(r, "HOME_POSITION")[0]
    lat, lon, _ = ORIGIN.to_geodetic(10.0, 20.0, 0.0)
    assert home.latitude == round(lat * 1e7) and home.longitude == round(lon * 1e7)


def test_telemetry_rates_and_range_finders():
    h = Harness()
    r = h.run(1.0)
    assert 48 <= len(of_type(r, "GLOBAL_POSITION_INT")) <= 51
    assert 48 <= len(of_type(r, "ATTITUDE")) <= 51
    ds = of_type(r, "DISTANCE_SENSOR")
    assert 9 * 19 <= len(ds) <= 9 * 21 and {m.id for m in ds} == set(range(9))
    assert all(m.orientation == mavlink.MAV_SENSOR_ROTATION_CUSTOM for m in ds)
    od = of_type(r, "OBSTACLE_DISTANCE")
    assert od and od[0].frame == mavlink.MAV_FRAME_BODY_FRD and od[0].increment_f == 22.5
    ss = of_type(r, "SYS_STATUS")[0]
    gps = mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert ss.onboard_control_sensors_present & gps and ss.onboard_control_sensors_health & gps
    assert ss.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    lp = of_type(r, "LOCAL_POSITION_NED")[-1]
    assert abs(lp.x) < 1e-6 and abs(lp.y) < 1e-6  # local origin = home


def test_bad_setpoints_are_dropped():
    h = Harness()
    take_off(h, 5.0)
    h.setpoint_velocity(NAN, 0, 0, 0.0)
    h.setpoint_velocity(1e9, 0, 0, 0.0)
    assert h.ep.counters.bad_setpoint == 2
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1), 176) == [1]


def test_snapshot_copy_is_independent():
    h = Harness()
    s = h.snapshot()
    s2 = replace(s, collided=True)
    assert not s.collided and s2.collided


def test_offboard_position_setpoint_is_relative_to_home():
    h = Harness()
    take_off(h, 5.0)
    msg = h.companion.set_position_target_local_ned_encode(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x09F8, 15.0, -5.0, -8.0, 0, 0, 0, 0, 0, 0, 0.0, 0
    )
    h.send(msg, 1)
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1), 176) == [0]
    h.run(15.0, every=lambda: h.send(msg, 1))
    s = h.vehicle.state
    assert (s.north_m, s.east_m, s.altitude_m) == pytest.approx((25.0, 15.0, 8.0), abs=0.5)
    lp = of_type(h.out, "LOCAL_POSITION_NED")[-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((15.0, -5.0, -8.0), abs=0.5)


def test_ground_station_heartbeat_loss_runs_nav_dll_act():
    h = Harness()
    h.send(h.gcs.param_set_encode(1, 1, b"NAV_DLL_ACT", _int_as_float(3), 6))
    h.heartbeat_peer(0)
    take_off(h, 5.0)  # ~10 s without GCS heartbeats, still below COM_DL_LOSS_T = 10 s
    assert h.ep.mode is FlightMode.HOLD
    h.heartbeat_peer(0)
    h.run(9.0)
    assert h.ep.mode is FlightMode.HOLD
    r = h.run(1.5)
    assert h.ep.mode is FlightMode.RTL
    assert any("link lost" in m.text for m in of_type(r, "STATUSTEXT"))


def test_leaving_the_world_is_a_geofence_breach():
    h = Harness(bounds=(-40.0, -40.0, 40.0, 40.0))
    h.send(h.gcs.param_set_encode(1, 1, b"GF_ACTION", _int_as_float(3), 6))  # RTL
    take_off(h, 5.0)
    h.setpoint_velocity(0, 0, 0, 0.0)
    h.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0, link=1)
    r = []
    for _ in range(300):
        r += h.run(0.1, every=lambda: h.setpoint_velocity(5.0, 0.0, 0.0, 0.0))
        if h.ep.mode is not FlightMode.OFFBOARD:
            break
    assert h.ep.mode is FlightMode.RTL
    assert 40.0 <= h.vehicle.state.north_m < 42.0
    assert any("geofence" in m.text.lower() for m in of_type(r, "STATUSTEXT"))


def test_do_reposition_command_int_flies_to_the_point():
    h = Harness()
    take_off(h, 5.0)
    lat, lon, amsl = ORIGIN.to_geodetic(40.0, 10.0, 9.0)
    msg = h.gcs.command_int_encode(
        1, 1, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
        -1, 0, 0, NAN, int(round(lat * 1e7)), int(round(lon * 1e7)), amsl,
    )  # fmt: skip
    assert acks(h.send(msg), mavlink.MAV_CMD_DO_REPOSITION) == [0]
    h.run(20.0)
    s = h.vehicle.state
    assert (s.north_m, s.east_m, s.altitude_m) == pytest.approx((40.0, 10.0, 9.0), abs=0.5)
    assert h.ep.mode is FlightMode.HOLD


def test_range_encoding_and_beam_quaternions():
    from autopilot.telemetry import beam_quaternion, range_cm

    assert range_cm(12.34, 100.0) == 1234
    assert range_cm(100.0, 100.0) == 10001  # nothing hit within range
    assert range_cm(NAN, 100.0) == 10001
    assert range_cm(0.0, 100.0) == 0
    w, x, y, z = beam_quaternion(math.radians(90.0))
    assert (x, y) == (0.0, 0.0) and w == pytest.approx(z) == pytest.approx(math.sqrt(0.5))


def test_state_change_heartbeat_does_not_eat_the_other_streams():
    h = Harness()
    h.run(1.0)
    counts: dict[str, int] = {}

    def dirty() -> None:  # as if every tick changed mode/arm state
        h.ep._status_dirty = True

    for _lk, m in h.run(1.0, every=dirty):
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert 48 <= counts["GLOBAL_POSITION_INT"] <= 51
    assert counts["HEARTBEAT"] == 50


def test_streams_follow_the_faster_clock_with_a_wall_floor():
    from autopilot import telemetry as tm

    pos = tm.GLOBAL_POSITION_INT
    sched = tm.StreamScheduler({pos: 10.0, tm.HEARTBEAT: 1.0})

    def count(msg_id, wall_dt, sim_dt, seconds_wall):
        n, k = 0, 0
        while k * wall_dt < seconds_wall:
            n += msg_id in sched.due(k * wall_dt, k * sim_dt)
            k += 1
        return n

    # speed-up 20: the 10 Hz position stream is 10 Hz of simulated time (200 per wall second)
    assert 190 <= count(pos, 0.001, 0.02, 1.0) <= 201
    # speed-up 100: capped by the wall floor (at most one per WALL_FLOOR_S)
    sched = tm.StreamScheduler({pos: 10.0, tm.HEARTBEAT: 1.0})
    assert count(pos, 0.001, 0.1, 1.0) <= 1.0 / tm.WALL_FLOOR_S + 1
    # slow motion (speed-up 0.1): the position stream keeps 10 Hz on the wall clock
    sched = tm.StreamScheduler({pos: 10.0, tm.HEARTBEAT: 1.0})
    assert 49 <= count(pos, 0.01, 0.001, 5.0) <= 51
    # the heartbeat keeps 1 Hz on the wall clock at any speed-up
    for sim_dt in (0.001, 0.05):
        sched = tm.StreamScheduler({pos: 10.0, tm.HEARTBEAT: 1.0})
        assert 4 <= count(tm.HEARTBEAT, 0.01, sim_dt, 5.0) <= 6
    # without a simulated time, only the wall clock counts
    sched = tm.StreamScheduler({pos: 10.0})
    assert sum(pos in sched.due(k * 0.001) for k in range(1000)) in (10, 11)
