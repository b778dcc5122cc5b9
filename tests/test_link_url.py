"""The one link-URL parser (``link_url``) and the two sides' rules on top of it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from autopilot.transport import LinkSpec
from link_url import LinkUrl, LinkUrlError, parse_link_url
from mission.link import parse_udp_url
from uav_errors import UsageError

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("udpout:127.0.0.1:14550", LinkUrl("udpout", "127.0.0.1", 14550, False)),
        ("udpin://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540, True)),
        ("tcpin::5760", LinkUrl("tcpin", "", 5760, False)),
    ],
)
def test_parse_link_url_splits_both_forms(text, want):
    assert parse_link_url(text) == want


@pytest.mark.parametrize(
    ("text", "reason", "kwargs"),
    [
        ("udp:127.0.0.1:1", "kind", {}),
        ("udpin://0.0.0.0", "shape", {}),
        ("udpout:a:b:5", "shape", {"colon_in_host_ok": False}),
        ("udpout:h:x", "port", {}),
        ("udpout:h: 5", "port", {}),
        ("udpout:h:70000", "range", {}),
        ("udpin:h:0", "range", {}),
        ("tcpin:h:5", "kind", {"kinds": ("udpin", "udpout")}),
    ],
)
def test_parse_link_url_says_why(text, reason, kwargs):
    with pytest.raises(LinkUrlError) as info:
        parse_link_url(text, **kwargs)
    assert info.value.reason == reason


def test_port_zero_only_when_asked_and_colon_hosts_only_when_allowed():
    assert parse_link_url("udpin:h:0", port_zero_ok=True).port == 0
    assert parse_link_url("udpout:a:b:5").host == "a:b"


def test_both_sides_read_one_url_alike_and_word_their_own_errors():
    spec = LinkSpec.parse("udpin:127.0.0.1:14540")
    assert parse_udp_url("udpin:127.0.0.1:14540") == (spec.kind, spec.host, spec.port)
    with pytest.raises(UsageError, match=r"^--link 'udpout:127.0.0.1:x': port must be an integer"):
        LinkSpec.parse("udpout:127.0.0.1:x", "--link")
    with pytest.raises(UsageError, match=r"^--connect udpout://h:x: needs a port"):
        parse_udp_url("udpout://h:x")
    with pytest.raises(UsageError, match="loopback"):  # MAVSDK's form is not a sim link
        LinkSpec.parse("udpin://127.0.0.1:5")


def test_link_url_imports_only_the_standard_library():
    probe = "import sys, link_url; print(sorted(m.split('.')[0] for m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout
    loaded = set(eval(out))  # noqa: S307 - our own probe's list
    assert not loaded & {"numpy", "fdm", "autopilot", "mission", "pymavlink", "uav_errors"}
