"""MAVLink link URLs: the one parser both ends of the link use.

A link URL is ``KIND:HOST:PORT`` (pymavlink's form, what ``uav-companion sim --link``
takes) or ``KIND://HOST:PORT`` (MAVSDK's form, what ``uav-companion fly --connect``
takes), KIND one of ``udpin``, ``udpout``, ``tcpin``, ``tcpout``. :func:`parse_link_url`
splits it and checks the port; each side adds its own rules and words its own errors: the
simulator's links (``autopilot.transport.LinkSpec``) are loopback-only and pymavlink-form,
the companion's connection (``mission.link.parse_udp_url``) also passes serial and TCP
URLs on to MAVSDK.

Why a top-level module: ``mission/`` reaches the vehicle only over MAVLink, so it does not
import ``autopilot/``, and ``autopilot/`` does not import ``mission/``; ``fdm`` is the
world and vehicle model (and ``import fdm`` loads gymnasium). Like ``uav_errors``, this
module imports only the standard library, so the transport and the command line stay
light.
"""

from __future__ import annotations

import re
from typing import NamedTuple

#: The kinds of link a URL can name.
LINK_KINDS = ("udpout", "udpin", "tcpin", "tcpout")


class LinkUrl(NamedTuple):
    """A parsed link URL.

    ``kind`` is one of ``LINK_KINDS``, ``host`` as written (may be empty), ``port``
    0..65535, ``mavsdk_form`` True when written ``KIND://HOST:PORT``.
    """

    kind: str
    host: str
    port: int
    mavsdk_form: bool


class LinkUrlError(ValueError):
    """Why a text is not a link URL.

    ``reason`` is one of ``REASONS``; ``kind`` is the KIND found (None when none was).
    """

    #: ``kind``: no known KIND; ``shape``: no HOST:PORT after it;
    #: ``port``: PORT is not an integer; ``range``: PORT outside the allowed range.
    REASONS = ("kind", "shape", "port", "range")

    def __init__(self, text: str, reason: str, kind: str | None = None) -> None:
        super().__init__(f"{text!r}: bad link URL ({reason})")
        self.text, self.reason, self.kind = text, reason, kind


_PORT = re.compile(r"-?[0-9]+")


def parse_link_url(
    text: str,
    kinds: tuple[str, ...] = LINK_KINDS,
    port_zero_ok: bool = False,
    colon_in_host_ok: bool = True,
) -> LinkUrl:
    """Split ``text`` into a :class:`LinkUrl` with KIND in ``kinds``; :class:`LinkUrlError` if not.

    The port must be in 1..65535, or 0 (an ephemeral port) when ``port_zero_ok``. HOST is
    what stands between KIND and the last ':' (not checked: each side has its own rules;
    one holding a ':' is a ``shape`` error unless ``colon_in_host_ok``).
    """
    for kind in kinds:
        for prefix in (f"{kind}://", f"{kind}:"):
            if text.startswith(prefix):
                rest, mavsdk_form = text[len(prefix) :], prefix.endswith("//")
                host, sep, port_text = rest.rpartition(":")
                if not sep or (":" in host and not colon_in_host_ok):
                    raise LinkUrlError(text, "shape", kind)
                return LinkUrl(kind, host, _port(text, kind, port_text, port_zero_ok), mavsdk_form)
    raise LinkUrlError(text, "kind")


def _port(text: str, kind: str, port_text: str, zero_ok: bool) -> int:
    if not _PORT.fullmatch(port_text):
        raise LinkUrlError(text, "port", kind)
    port = int(port_text)
    if not (0 if zero_ok else 1) <= port <= 65535:
        raise LinkUrlError(text, "range", kind)
    return port
