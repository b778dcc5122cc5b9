"""A flood of garbage must not starve commands (issue 15, item 8)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.protocol import HANDLED_MESSAGE_IDS
from autopilot.transport import Link, LinkSpec

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
from bench_flood import garbage, measure  # noqa: E402

NAN = math.nan


def _command(peer: mavlink.MAVLink) -> bytes:
    return peer.command_long_encode(1, 1, 520, 0, *[NAN] * 7).pack(peer)


def test_garbage_cannot_swallow_the_next_datagram_s_command() -> None:
    """A datagram ending in a frame header that promises 255 bytes, then the command."""
    link = Link(LinkSpec.parse("udpin:127.0.0.1:0"), 0)
    peer = mavlink.MAVLink(None, 245, 190)
    cmd = _command(peer)
    assert link._decode(b"\x00\x13\xfd\xff\x00") == []
    got = link._decode(cmd)
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    # a real frame behind garbage with a magic byte in the same datagram is still found
    got = link._decode(b"\xfd\x20\x00garbage" + cmd + b"\xfe\x09tail")
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    assert link.stats.bad_frames + link.stats.unwanted >= 2  # the garbage was counted


def test_20000_garbage_datagrams_then_a_command_is_decoded_and_cheap() -> None:
    link = Link(LinkSpec.parse("udpin:127.0.0.1:0"), 0)
    link.wanted_ids = HANDLED_MESSAGE_IDS
    link._budget = 1e12  # the rate budget is not under test here
    peer = mavlink.MAVLink(None, 245, 190)
    decoded = sum(len(link._decode(d)) for d in garbage(np.random.default_rng(5), 20000))
    assert link.stats.unwanted > 2000 and link.stats.bad_frames > 2000 and decoded > 2000
    assert [m.get_type() for m in link._decode(_command(peer))] == ["COMMAND_LONG"]


@pytest.mark.slow  # 10 s of flood at 2000 datagrams/s against a running SITL
def test_a_flooded_link_answers_a_command_within_a_second_and_the_other_link_is_served() -> None:
    r = measure(20000, 2000.0, seed=3)
    assert r["send_rate_hz"] >= 1900
    assert r["answer_s"] < 1.0, r
    assert r["gcs_heartbeats"] >= 8 and r["gcs_acks"] >= 8, r  # ~10 s: 1 Hz, 9-10 commands


def test_the_datagram_decoder_reads_what_pymavlink_reads() -> None:
    """Valid frames of every message, one to five per datagram: the same messages come out."""
    from bench_flood import valid_frame

    rng = np.random.default_rng(11)
    ids = sorted(mavlink.mavlink_map)
    link = Link(LinkSpec.parse("udpin:127.0.0.1:0"), 0)
    link._budget = 1e12
    for k in range(600):
        data = b"".join(valid_frame(rng, int(rng.choice(ids)), k) for _ in range(1 + k % 5))
        ref = mavlink.MAVLink(None, 0, 0)
        want = [m.get_msgbuf() for m in ref.parse_buffer(data) or []]
        got = [m.get_msgbuf() for m in link._decode(data)]
        assert got == want
