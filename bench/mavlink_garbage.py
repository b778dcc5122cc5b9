"""Garbage MAVLink for the receive-path tests and the flood bench: one generator.

``valid_frame`` builds a MAVLink 2 frame of any message with a correct CRC and a random
payload (random field values); ``mutate`` damages a frame. ``bench/bench_flood.py`` and
``tests/test_fuzz_endpoint.py`` / ``tests/test_flood.py`` draw their datagrams from here.
"""

from __future__ import annotations

import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink


def valid_frame(rng: np.random.Generator, msg_id: int, seq: int) -> bytes:
    """A MAVLink 2 frame with a correct CRC and a random payload."""
    cls = mavlink.mavlink_map[msg_id]
    n = int(rng.integers(1, cls.unpacker.size + 1))
    payload = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
    sysid, compid = int(rng.integers(0, 256)), int(rng.integers(0, 256))
    hdr = struct.pack("<BBBBBBBHB", 253, n, 0, 0, seq & 0xFF, sysid, compid,
                      msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
    crc = mavlink.x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


def mutate(rng: np.random.Generator, frame: bytes) -> bytes:
    """``frame`` damaged one way: bit flips, truncated, a bad length byte or an unknown id."""
    b = bytearray(frame)
    kind = int(rng.integers(0, 4))
    if kind == 0 and len(b) > 1:  # bit flips
        for _ in range(int(rng.integers(1, 4))):
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
    elif kind == 1:  # truncation
        b = b[: int(rng.integers(0, len(b)))]
    elif kind == 2:  # bad length byte
        b[1] = int(rng.integers(0, 256))
    else:  # unknown message id
        b[7:10] = rng.integers(0, 256, 3, dtype=np.uint8).tobytes()
    return bytes(b)
