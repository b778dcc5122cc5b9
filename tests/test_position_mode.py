"""Position mode (POSCTL) from MANUAL_CONTROL: stick mapping, stick loss, collision prevention."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.failsafe import FailsafeAction, rc_loss_action
from autopilot.manual import Sticks, decode_sticks, stick_velocity
from autopilot.modes import FlightMode, mode_from_custom
from autopilot.sitl import SitlConfig, start_sitl_thread
from tests.test_autopilot_protocol import Harness, acks, of_type, take_off
from tests.test_autopilot_sitl import RawPeer, _ready

NAN = math.nan
POSCTL = (1, 3, 0)  # DO_SET_MODE: custom, main mode 3 (POSCTL), sub 0


def _sticks(forward: float = 0.0, right: float = 0.0, throttle: float = 0.0, yaw: float = 0.0):
    return Sticks(forward, right, throttle, yaw, 0.0)


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_sticks_are_body_frame_velocity_up_to_the_limits(yaw_deg: float) -> None:
    yaw = math.radians(yaw_deg)
    vn, ve, vd, rate = stick_velocity(_sticks(forward=1.0), yaw, 10.0, 3.0, 1.5, 2.0)
    assert (vn, ve) == pytest.approx((10 * math.cos(yaw), 10 * math.sin(yaw)))
    assert vd == 0.0 and rate == 0.0
    vn, ve, _, _ = stick_velocity(_sticks(right=0.5), yaw, 10.0, 3.0, 1.5, 2.0)
    assert (vn, ve) == pytest.approx((-5 * math.sin(yaw), 5 * math.cos(yaw)))  # to the right
    vn, ve, _, _ = stick_velocity(_sticks(forward=1.0, right=1.0), yaw, 10.0, 3.0, 1.5, 2.0)
    assert math.hypot(vn, ve) == pytest.approx(10.0)  # the stick vector is clipped to 1
    assert stick_velocity(_sticks(throttle=1.0), yaw, 10.0, 3.0, 1.5, 2.0)[2] == -3.0  # climb
    assert stick_velocity(_sticks(throttle=-0.5), yaw, 10.0, 3.0, 1.5, 2.0)[2] == 0.75
    assert stick_velocity(_sticks(yaw=-0.25), yaw, 10.0, 3.0, 1.5, 2.0)[3] == -0.5


def test_manual_control_decoding_and_range_checks() -> None:
    mav = mavlink.MAVLink(None, 245, 190)
    s = decode_sticks(mav.manual_control_encode(1, 1000, -500, 500, 250, 0), 3.0)
    assert s == Sticks(1.0, -0.5, 0.0, 0.25, 3.0)  # z 500 is the throttle centre
    low = decode_sticks(mav.manual_control_encode(1, 0, 0, 0, 0, 0), 0.0)
    assert low is not None and low.throttle == -1.0  # z 0: throttle fully down
    for bad in ((1001, 0, 500, 0), (0, -1001, 500, 0), (0, 0, -1, 0), (0, 0, 500, 2000)):
        assert decode_sticks(mav.manual_control_encode(1, *bad, 0), 0.0) is None
    assert rc_loss_action(2) is FailsafeAction.RTL and rc_loss_action(3) is FailsafeAction.LAND
    assert rc_loss_action(1) is FailsafeAction.HOLD and rc_loss_action(0) is FailsafeAction.HOLD


def _stick_msg(h: Harness, x: int = 0, y: int = 0, z: int = 500, r: int = 0, target: int = 1):
    return h.gcs.manual_control_encode(target, x, y, z, r, 0)


def test_position_mode_needs_sticks_and_flies_them_along_the_heading() -> None:
    h = Harness()
    take_off(h, 10.0)
    h.ep.params.set("MPC_VEL_MANUAL", 4.0)
    replies = h.command(mavlink.MAV_CMD_DO_SET_MODE, *POSCTL)
    assert acks(replies, mavlink.MAV_CMD_DO_SET_MODE) == [mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    assert "Position: no manual control input" in [m.text for m in of_type(replies, "STATUSTEXT")]
    h.send(_stick_msg(h, x=1000, target=7))  # for another system: not taken
    h.send(_stick_msg(h, x=5000))  # out of range: dropped
    assert h.ep.counters.not_for_us == 1 and h.ep.counters.bad_sticks == 1
    assert h.ep.mode is FlightMode.HOLD
    h.send(_stick_msg(h, x=1000))
    replies = h.command(mavlink.MAV_CMD_DO_SET_MODE, *POSCTL)
    assert acks(replies, mavlink.MAV_CMD_DO_SET_MODE) == [mavlink.MAV_RESULT_ACCEPTED]
    assert h.ep.mode is FlightMode.POSCTL
    assert mode_from_custom(of_type(replies, "HEARTBEAT")[-1].custom_mode) is FlightMode.POSCTL
    alt0, yaw0 = h.vehicle.state.altitude_m, h.vehicle.state.yaw_rad
    h.run(4.0, every=lambda: h.send(_stick_msg(h, x=1000)))
    st = h.vehicle.state
    assert math.hypot(st.velocity_north_m_s, st.velocity_east_m_s) == pytest.approx(4.0, abs=0.2)
    assert math.atan2(st.velocity_east_m_s, st.velocity_north_m_s) == pytest.approx(yaw0, abs=0.05)
    assert abs(st.altitude_m - alt0) < 0.5  # throttle centred: altitude held
    h.run(4.0, every=lambda: h.send(_stick_msg(h)))  # sticks centred: the vehicle stops
    st = h.vehicle.state
    assert math.hypot(st.velocity_north_m_s, st.velocity_east_m_s) < 0.2
    assert h.ep.mode is FlightMode.POSCTL


@pytest.mark.parametrize(("action", "mode"), [(2, FlightMode.RTL), (3, FlightMode.LAND)])
def test_stick_loss_is_rc_loss_after_com_rc_loss_t(action: int, mode: FlightMode) -> None:
    h = Harness()
    take_off(h, 10.0)
    h.ep.params.set("NAV_RCL_ACT", action)
    h.ep.params.set("COM_RC_LOSS_T", 1.0)
    h.send(_stick_msg(h, x=300))
    assert acks(h.command(mavlink.MAV_CMD_DO_SET_MODE, *POSCTL), 176) == [0]
    h.run(0.9)  # (the synthetic wall clock: 0.9 s since the last sticks)
    assert h.ep.mode is FlightMode.POSCTL
    replies = h.run(0.2)
    assert h.ep.mode is mode
    texts = [m.text for m in of_type(replies, "STATUSTEXT")]
    assert any(t.startswith("Failsafe: manual control lost") for t in texts)


# -- over a loopback link, against a wall --------------------------------------------------
def _param_set(peer: RawPeer, name: str, value: float, during) -> None:
    peer.send(peer.mav.param_set_encode(1, 1, name.encode(), value, 9))
    got = peer.wait(
        lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 5.0, during
    ).param_value
    assert got == pytest.approx(value)


class _StickPusher:
    """A ground station's full-forward stick and what it hears back over the link."""

    def __init__(self, peer: RawPeer) -> None:
        self.peer = peer
        self.seen: dict[str, list] = {
            k: [] for k in ("ahead_m", "speed_m_s", "ne", "boot_ms", "texts", "states")
        }
        self._sticks_due = 0.0

    def stream(self) -> None:
        """Full forward, throttle centred, at 20 Hz of wall time."""
        if time.monotonic() >= self._sticks_due:
            self._sticks_due = time.monotonic() + 0.05
            self.peer.send(self.peer.mav.manual_control_encode(1, 1000, 0, 500, 0, 0))

    def watch(self, m) -> bool:
        """Record the forward beam, position, texts and states; never a match."""
        seen, kind = self.seen, m.get_type()
        if kind == "DISTANCE_SENSOR" and m.id == 4:  # the beam along the nose
            seen["ahead_m"].append(m.current_distance / 100.0)
        elif kind == "LOCAL_POSITION_NED":
            seen["speed_m_s"].append(math.hypot(m.vx, m.vy))
            seen["ne"].append((m.x, m.y))
            seen["boot_ms"].append(m.time_boot_ms)
        elif kind == "STATUSTEXT":
            seen["texts"].append(m.text)
        elif kind == "HEARTBEAT":
            seen["states"].append(m.system_status)
        return False

    def push(self, sim_s: float) -> None:
        """Stream the sticks for ``sim_s`` of the vehicle's time (LOCAL_POSITION_NED's clock)."""
        boot_ms = self.seen["boot_ms"]
        start_ms, end = boot_ms[-1], time.monotonic() + 10.0 * sim_s + 5.0
        while boot_ms[-1] - start_ms < sim_s * 1000 and time.monotonic() < end:
            self.stream()
            for m in self.peer.poll():
                self.watch(m)
        assert boot_ms[-1] - start_ms >= sim_s * 1000, "the SITL stalled"


def test_gcs_in_position_mode_pushed_at_a_wall_is_stopped_by_cp_dist() -> None:
    """A pymavlink GCS holds full forward stick towards the wall ahead of home (seed 4).

    With CP_DIST 4 m the vehicle stops at least CP_DIST - 0.5 m short of it (the forward
    DISTANCE_SENSOR and LOCAL_POSITION_NED, read from the link); with CP_DIST set to -1
    in the air, the same stick takes it closer than CP_DIST (or into the wall). The SITL
    runs unpaced (``speedup`` 0: as fast as the CPU allows, streams at their wall rates);
    the flight is timed on the vehicle's clock as the link reports it (``time_boot_ms``).
    """
    peer = RawPeer(245, 190)
    cfg = SitlConfig(fdm="kinematic", speedup=0.0, links=(f"udpout:127.0.0.1:{peer.port}",), seed=4)
    th, stop, sitl = start_sitl_thread(cfg)
    gcs = _StickPusher(peer)
    seen = gcs.seen
    try:
        _ready(peer, sitl)
        for name, value in (("CP_DIST", 4.0), ("CP_DELAY", 0.7), ("COM_RC_LOSS_T", 5.0)):
            _param_set(peer, name, value, None)  # (CP_DELAY: the point mass's 0.45 s lag)
        assert peer.command(400, 1) == 0
        assert peer.command(22, *[NAN] * 6, 10.0) == 0
        peer.wait(
            lambda m: gcs.watch(m) or m.get_type() == "LOCAL_POSITION_NED" and m.z < -9.5, 20.0
        )
        first = peer.wait(lambda m: m.get_type() == "DISTANCE_SENSOR" and m.id == 4, 5.0)
        assert 20.0 < first.current_distance / 100.0 < 60.0, "seed 4 has a wall ahead of home"
        gcs.push(0.5)  # the sticks stream before Position is asked for
        assert peer.command(176, *POSCTL, during=gcs.stream) == 0
        gcs.push(10.0)  # 35 m at up to 10 m/s and the stop
        ep = sitl.endpoint
        assert ep is not None and ep.mode is FlightMode.POSCTL and not ep.crashed
        seen["ahead_m"].clear()
        seen["speed_m_s"].clear()
        seen["ne"].clear()
        gcs.push(3.0)  # still pushing: stopped, short of the wall
        stopped_m = min(seen["ahead_m"])
        assert stopped_m >= 4.0 - 0.5
        assert max(seen["speed_m_s"]) < 0.5  # (the estimate's velocity; noisy)
        (n0, e0), (n1, e1) = seen["ne"][0], seen["ne"][-1]
        assert math.hypot(n1 - n0, e1 - e0) < 1.0
        assert any(t.startswith("Obstacle ahead: slowing") for t in seen["texts"])
        assert mavlink.MAV_STATE_EMERGENCY not in seen["states"]

        _param_set(peer, "CP_DIST", -1.0, gcs.stream)  # collision prevention off: it goes on
        seen["ahead_m"].clear()
        gcs.push(5.0)
        crashed = mavlink.MAV_STATE_EMERGENCY in seen["states"]
        closest_m = min(seen["ahead_m"], default=math.inf)
        print(f"CP_DIST 4: stopped {stopped_m:.2f} m short; off: {closest_m:.2f} m, {crashed=}")
        assert crashed or closest_m < 4.0
    finally:
        stop.set()
        th.join(10.0)
        peer.close()
