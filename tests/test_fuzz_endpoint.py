"""Fuzzing the receive path: random bytes, mutated frames and valid-CRC frames with random
payloads of every message type. Afterwards the endpoint still heartbeats and still arms."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot.protocol import Endpoint, EndpointConfig
from autopilot.snapshot import Clock, GeoOrigin, snapshot_from_truth
from autopilot.transport import Link, LinkSpec
from bench.mavlink_garbage import mutate, valid_frame
from fdm.multirotor import KinematicMultirotor

NAN = math.nan


class Rig:
    def __init__(self) -> None:
        self.vehicle = KinematicMultirotor(dt_s=0.02)
        self.vehicle.reset(0.0, 0.0, 0.0)
        self.ep = Endpoint(
            self.vehicle, EndpointConfig(GeoOrigin(47.0, 8.0), (-1e3, -1e3, 1e3, 1e3))
        )
        self.link = Link(LinkSpec.parse("udpin:127.0.0.1:0"), 0)
        self.link._budget = 1e12  # no flood limit here: every frame reaches the core
        self.t = 0.0
        self.peer = mavlink.MAVLink(None, 245, 190)

    def clock(self) -> Clock:
        return Clock(self.t, self.t)

    def feed(self, data: bytes) -> list:
        replies = []
        for m in self.link._decode(data):
            replies += self.ep.handle(m, 0, self.clock())
        for _lk, m in replies:  # every reply must be encodable
            m.pack(mavlink.MAVLink(None, 1, 1))
        return replies

    def tick(self, seconds: float) -> list:
        out = []
        for _ in range(int(round(seconds / 0.02))):
            self.vehicle.step(0.02)
            self.t += 0.02
            out += self.ep.tick(snapshot_from_truth(self.vehicle.state), self.clock())
        return out

    def command(self, cmd: int, *p: float) -> int | None:
        pp = list(p) + [NAN] * (7 - len(p))
        r = self.feed(self.peer.command_long_encode(1, 1, cmd, 0, *pp).pack(self.peer))
        acks = [m.result for _l, m in r if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        return acks[0] if acks else None


def test_fuzzed_frames_leave_the_endpoint_alive_and_commandable():
    rng = np.random.default_rng(1234)
    rig = Rig()
    rig.tick(1.0)
    ids = sorted(mavlink.mavlink_map)
    handled = [i for i in ids if mavlink.mavlink_map[i].msgname in (
        "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
        "PARAM_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
        "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT", "SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT", "PING", "TIMESYNC",
        "MISSION_ACK",
    )]  # fmt: skip
    frames = 0
    for i in range(30000):
        kind = i % 4
        if kind == 0:
            data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        elif kind == 1:
            data = mutate(rng, valid_frame(rng, int(rng.choice(ids)), i))
        elif kind == 2:
            data = valid_frame(rng, int(rng.choice(handled)), i)
        else:
            data = valid_frame(rng, int(rng.choice(ids)), i)
        rig.feed(data)
        frames += 1
        if i % 500 == 0:
            rig.tick(0.04)
    assert frames == 30000
    assert rig.link.stats.bad_frames > 1000  # CRC/length errors were seen and dropped
    assert rig.ep.counters.received > 5000  # and many decoded messages reached the core
    # still heartbeating
    out = rig.tick(2.0)
    assert len([m for _l, m in out if m.get_type() == "HEARTBEAT"]) >= 2
    # still commandable: recover from whatever the random commands did, then arm
    if rig.ep.armed:
        assert rig.command(400, 0, 21196) == 0
    if rig.ep.crashed:
        assert rig.command(246, 1) == 0
    rig.tick(0.1)
    assert rig.command(400, 1) == 0
    assert rig.ep.armed


def test_flood_is_rate_limited_and_the_vehicle_still_answers():
    vehicle = KinematicMultirotor(dt_s=0.02)
    vehicle.reset(0.0, 0.0, 0.0)
    ep = Endpoint(vehicle, EndpointConfig(GeoOrigin(47.0, 8.0), (-1e3, -1e3, 1e3, 1e3)))
    link = Link(LinkSpec.parse("udpin:127.0.0.1:0"), 0).open()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer = mavlink.MAVLink(None, 245, 190)
    try:
        ping = peer.ping_encode(0, 0, 0, 0).pack(peer)
        batch = ping * 20  # 20 frames per datagram
        target = ("127.0.0.1", link.local_port)
        got = 0
        t0 = time.monotonic()
        for _ in range(500):  # 10 000 frames as fast as the socket takes them
            sender.sendto(batch, target)
            got += len(link.poll())
        while time.monotonic() - t0 < 1.0 and (msgs := link.poll()):
            got += len(msgs)
        assert link.stats.flood_dropped > 0 and got < 10000
        ep.tick(snapshot_from_truth(vehicle.state), Clock(0.0, 0.0))
        time.sleep(0.6)  # the budget refills
        sender.sendto(peer.command_long_encode(1, 1, 400, 0, 1, *[NAN] * 6).pack(peer), target)
        deadline = time.monotonic() + 2.0
        acks = []
        while not acks and time.monotonic() < deadline:
            for m in link.poll():
                acks += [
                    r for _l, r in ep.handle(m, 0, Clock(0.1, 0.1)) if r.get_type() == "COMMAND_ACK"
                ]
        assert acks and acks[0].result == 0
    finally:
        sender.close()
        link.close()
