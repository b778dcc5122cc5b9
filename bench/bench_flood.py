"""Flood one link of a running SITL with garbage, then time a COMMAND_LONG's answer.

    PYTHONPATH=. python bench/bench_flood.py --frames 20000 --rate 2000

A raw UDP peer sends ``--frames`` datagrams at ``--rate`` per second to the companion link
(a quarter each: random bytes, mutated frames, valid-CRC frames with random payloads of any
message, and of the messages the endpoint handles), then one COMMAND_LONG
(REQUEST_AUTOPILOT_CAPABILITIES) and waits for its COMMAND_ACK. Meanwhile a second peer on
the ground-station link checks that its heartbeats and a command keep being answered.
Printed: the send rate reached, the ingest rate (datagrams/s the endpoint drained), the
drop counts, and the command's answer time after the flood.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mavlink_garbage import valid_frame  # noqa: E402

from autopilot.sitl import SitlConfig, start_sitl_thread  # noqa: E402

NAN = math.nan
CAPABILITIES = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
_HANDLED = (
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
    "PARAM_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT",
    "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL", "SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT",
    "PING", "TIMESYNC",
)  # fmt: skip


def garbage(rng: np.random.Generator, count: int) -> list[bytes]:
    """``count`` datagrams of the four kinds, in turn."""
    ids = sorted(mavlink.mavlink_map)
    handled = [i for i in ids if mavlink.mavlink_map[i].msgname in _HANDLED]
    out: list[bytes] = []
    for i in range(count):
        kind = i % 4
        if kind == 0:
            out.append(rng.integers(0, 256, int(rng.integers(1, 280)), dtype=np.uint8).tobytes())
            continue
        frame = valid_frame(rng, int(rng.choice(handled if kind == 3 else ids)), i)
        if kind == 1:
            b = bytearray(frame)
            b[int(rng.integers(1, len(b)))] ^= 1 << int(rng.integers(0, 8))
            frame = bytes(b)
        out.append(frame)
    return out


class Peer:
    """A raw pymavlink peer on a UDP socket."""

    def __init__(self, port: int, sysid: int, compid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.target = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)

    def recv(self) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return out
            out += [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def command(self, cmd: int) -> None:
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *[NAN] * 7))


def measure(frames: int, rate_hz: float, seed: int = 0, timeout_s: float = 10.0) -> dict:
    """Flood, then time the answer; returns the figures (see the module docstring)."""
    comp_port, gcs_port = _free(), _free()
    cfg = SitlConfig(fdm="kinematic", speedup=1.0, seed=seed, sensor_noise=False,
                     links=(f"udpin:127.0.0.1:{comp_port}", f"udpin:127.0.0.1:{gcs_port}"),
                     status_interval_s=0.0)  # fmt: skip
    th, stop, sitl = start_sitl_thread(cfg, ready_timeout_s=60.0)
    comp, gcs = Peer(comp_port, 1, 195), Peer(gcs_port, 245, 190)
    try:
        hb = mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        gcs.send(gcs.mav.heartbeat_encode(*hb))
        comp.send(comp.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, 8, 0, 0, 0))
        time.sleep(0.5)
        comp.recv()
        gcs.recv()
        data = garbage(np.random.default_rng(seed), frames)
        link = sitl.links[0]
        gcs_hb = gcs_acks = 0
        t0 = time.monotonic()
        for i, d in enumerate(data):
            comp.sock.sendto(d, comp.target)
            if i % 64 == 63:
                ahead_s = (i + 1) / rate_hz - (time.monotonic() - t0)
                if ahead_s > 0:
                    time.sleep(ahead_s)  # never spin: the SITL thread needs the GIL
                for m in gcs.recv():  # the ground station's view during the flood
                    gcs_hb += m.get_type() == "HEARTBEAT"
                    gcs_acks += m.get_type() == "COMMAND_ACK" and m.command == CAPABILITIES
                if i % 2048 == 2047:  # and it keeps commanding
                    gcs.command(CAPABILITIES)
                comp.recv()  # keep our own receive buffer empty
        send_s = time.monotonic() - t0
        t_cmd = time.monotonic()
        comp.command(CAPABILITIES)
        answer_s = math.inf
        while time.monotonic() - t_cmd < timeout_s:
            if any(m.get_type() == "COMMAND_ACK" and m.command == CAPABILITIES
                   for m in comp.recv()):  # fmt: skip
                answer_s = time.monotonic() - t_cmd
                break
            time.sleep(0.001)
        for m in gcs.recv():
            gcs_hb += m.get_type() == "HEARTBEAT"
            gcs_acks += m.get_type() == "COMMAND_ACK" and m.command == CAPABILITIES
        st = link.stats
        if not hasattr(st, "datagrams_in"):  # an older transport (baseline runs)
            st.datagrams_in = -1
        return {
            "frames": frames,
            "send_rate_hz": frames / send_s,
            "send_s": send_s,
            "ingest_datagrams": st.datagrams_in,
            "ingest_rate_hz": st.datagrams_in / max(send_s, 1e-9),
            "bad_frames": st.bad_frames,
            "flood_dropped": st.flood_dropped,
            "kernel_dropped": frames + 1 - st.datagrams_in,
            "answer_s": answer_s,
            "gcs_heartbeats": gcs_hb,
            "gcs_acks": gcs_acks,
        }
    finally:
        stop.set()
        th.join(5.0)
        comp.sock.close()
        gcs.sock.close()


def _free() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> None:
    """Run the bench and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--rate", type=float, default=2000.0, help="datagrams per second")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    r = measure(a.frames, a.rate, a.seed)
    print(
        f"flood {r['frames']} datagrams at {r['send_rate_hz']:.0f}/s ({r['send_s']:.1f} s); "
        f"endpoint drained {r['ingest_datagrams']} ({r['ingest_rate_hz']:.0f}/s), "
        f"bad frames {r['bad_frames']}, flood-dropped {r['flood_dropped']}, "
        f"lost in the kernel {r['kernel_dropped']}; COMMAND_ACK after the flood in "
        f"{r['answer_s'] * 1e3:.0f} ms; ground-station link during it: "
        f"{r['gcs_heartbeats']} heartbeats, {r['gcs_acks']} command ACKs"
    )


if __name__ == "__main__":
    main()
