"""RTL as PX4 flies it (issue 15, item 1): climb above the roofs first, then return, then land.

A kinematic vehicle next to a tall building with home behind it, on synthetic clocks; the
collision check is the SITL's own (:class:`autopilot.sitl.WorldSensors`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.modes import FlightMode
from autopilot.params import PARAM_SPECS, ParamTable, specs_for_world
from autopilot.protocol import Endpoint, EndpointConfig
from autopilot.sitl import WorldSensors
from autopilot.snapshot import Clock, GeoOrigin, snapshot_from_truth
from fdm.multirotor import KinematicMultirotor
from fdm.world import Building, World

NAN = math.nan
DT_S = 0.1  # the endpoint's tick; the vehicle integrates at 0.02 s inside
HOME = (100.0, 0.0)
WALL_HEIGHT_M = 80.0


def tower_world() -> World:
    """One 80 m tower between north 50 and 70 m, 20 m wide: home lies behind it."""
    ring = np.array([[50.0, -10.0], [50.0, 10.0], [70.0, 10.0], [70.0, -10.0]])
    return World((Building((ring,), WALL_HEIGHT_M),), (-300.0, -300.0, 300.0, 300.0), kind="custom")


class Flight:
    """Endpoint + vehicle + the SITL's collision check, stepped on one synthetic clock."""

    def __init__(self, params: ParamTable) -> None:
        self.world = tower_world()
        self.vehicle = KinematicMultirotor(dt_s=0.02)
        truth = self.vehicle.reset(*HOME, 0.0)
        origin = GeoOrigin(47.3769, 8.5417)
        params.set("SIM_POS_RATE", 0.0)  # no position telemetry (speed; nothing reads it)
        params.set("SIM_RNG_RATE", 0.0)
        self.ep = Endpoint(self.vehicle, EndpointConfig(origin, self.world.bounds_m, *HOME), params)
        self.sensors = WorldSensors(self.world, np.random.default_rng(0), noise=False)
        self.sensors.reset(truth)
        self.t = 0.0
        self.collided = False
        self.companion = mavlink.MAVLink(None, 1, 195)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.track: list[tuple[float, float, float]] = []
        self.texts: list[str] = []
        self.tick()  # home set here, behind the tower
        # then the vehicle stands south of the tower (as after a flight there)
        truth = self.vehicle.reset(30.0, 0.0, 0.0)
        self.sensors.reset(truth)

    def tick(self) -> None:
        truth = self.vehicle.state
        self.collided = self.collided or self.sensors.collided(truth)
        snap = snapshot_from_truth(truth, estimator_converged=True, collided=self.collided)
        for _link, msg in self.ep.tick(snap, Clock(self.t, self.t)):
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)

    def run(self, seconds: float, every=None) -> None:
        for _ in range(int(round(seconds / DT_S))):
            self.vehicle.step(DT_S)
            self.t += DT_S
            s = self.vehicle.state
            self.track.append((s.north_m, s.east_m, s.altitude_m))
            if every is not None:
                every()
            self.tick()

    def send(self, msg) -> list:
        decoded = self.parser.parse_buffer(msg.pack(self.companion))
        return self.ep.handle(decoded[0], 1, Clock(self.t, self.t))

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(self.companion.command_long_encode(1, 1, cmd, 0, *p))

    def north(self, speed_m_s: float) -> None:
        frame, mask = mavlink.MAV_FRAME_LOCAL_NED, 0x09C7
        msg = self.companion.set_position_target_local_ned_encode(
            0, 1, 1, frame, mask, 0, 0, 0, speed_m_s, 0, 0, 0, 0, 0, 0.0, 0
        )
        self.send(msg)

    def fly_at_the_wall_then_lose_the_companion(self) -> None:
        """Take off to 20 m, fly north at the tower in offboard, stop sending 8 m short."""
        param = self.ep.params
        param.set("COM_OBL_RC_ACT", 3)  # offboard loss -> RTL (the delivery's link_loss: rtl)
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 20.0)
        self.run(30.0)
        assert abs(self.vehicle.state.altitude_m - 20.0) < 0.6
        self.north(3.0)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, 129, 6, 0)
        assert self.ep.mode is FlightMode.OFFBOARD
        self.run(20.0, every=lambda: self.north(3.0) if self.vehicle.state.north_m < 42 else None)
        assert self.ep.mode is FlightMode.RTL, self.texts

    def until_disarmed(self, limit_s: float = 300.0) -> None:
        for _ in range(int(limit_s / 2.0)):
            self.run(2.0)
            if not self.ep.armed:
                return


def test_rtl_default_clears_the_tallest_building_and_keeps_px4_s_floor():
    params = ParamTable(specs_for_world(WALL_HEIGHT_M))
    assert params["RTL_RETURN_ALT"] == WALL_HEIGHT_M + 10.0
    params.reset()
    assert params["RTL_RETURN_ALT"] == WALL_HEIGHT_M + 10.0  # the world default survives resets
    assert ParamTable(specs_for_world(12.3))["RTL_RETURN_ALT"] == 60.0  # PX4's default
    assert ParamTable(specs_for_world(198.4))["RTL_RETURN_ALT"] == 209.0
    assert ParamTable(PARAM_SPECS)["RTL_RETURN_ALT"] == 60.0


@pytest.mark.slow  # ~150 s of flight: 5-15 s
def test_offboard_loss_next_to_a_tower_climbs_over_it_returns_and_lands():
    f = Flight(ParamTable(specs_for_world(WALL_HEIGHT_M)))
    f.fly_at_the_wall_then_lose_the_companion()
    start = len(f.track)
    f.until_disarmed()
    assert not f.collided, f.texts
    s = f.vehicle.state
    assert s.landed and not f.ep.armed and not f.ep.crashed
    assert math.hypot(s.north_m - HOME[0], s.east_m - HOME[1]) < 1.5
    rtl = np.array(f.track[start:])
    over = rtl[(rtl[:, 0] > 45.0) & (rtl[:, 0] < 75.0)]  # over the tower (and 5 m either side)
    assert len(over) and over[:, 2].min() > WALL_HEIGHT_M
    # it climbed where it was: nothing moved north before the return altitude
    below = rtl[rtl[:, 2] < WALL_HEIGHT_M + 9.5]
    first_high = int(np.argmax(rtl[:, 2] >= WALL_HEIGHT_M + 9.5))
    assert rtl[:first_high, 0].max() < 50.0 and len(below)
    # descent to RTL_DESCEND_ALT (30 m) above home, then the landing
    at_home = rtl[np.hypot(rtl[:, 0] - HOME[0], rtl[:, 1] - HOME[1]) < 1.0]
    assert at_home[:, 2].max() > 30.0 and at_home[:, 2].min() < 1.0


def test_the_old_straight_line_at_cruise_altitude_hits_the_tower():
    """The defect: an RTL that does not climb first (here RTL_RETURN_ALT 0) crashes."""
    f = Flight(ParamTable(specs_for_world(WALL_HEIGHT_M)))
    f.ep.params.set("RTL_RETURN_ALT", 0.0)
    f.fly_at_the_wall_then_lose_the_companion()
    f.until_disarmed(60.0)
    assert f.collided and f.ep.crashed


@pytest.mark.slow  # ~200 s of flight: 3-6 s
def test_rtl_land_delay_minus_one_hovers_at_the_descend_altitude():
    f = Flight(ParamTable(specs_for_world(WALL_HEIGHT_M)))
    f.ep.params.set("RTL_LAND_DELAY", -1.0)
    f.ep.params.set("RTL_DESCEND_ALT", 40.0)
    f.fly_at_the_wall_then_lose_the_companion()
    f.run(150.0)
    s = f.vehicle.state
    assert f.ep.armed and f.ep.mode is FlightMode.RTL and not f.collided
    assert math.hypot(s.north_m - HOME[0], s.east_m - HOME[1]) < 1.5
    assert abs(s.altitude_m - 40.0) < 1.0
