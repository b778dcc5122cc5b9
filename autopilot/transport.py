"""Sockets: one MAVLink link per peer (UDP or TCP, loopback only), each with its own codec.

A link spec is ``udpout:HOST:PORT`` (send to a peer that listens there, e.g. MAVSDK's
``udpin://0.0.0.0:PORT``; we bind an ephemeral loopback port and also receive on it),
``udpin:HOST:PORT`` (bind there, reply to the last sender), ``tcpin:HOST:PORT`` (listen,
serve one client at a time) or ``tcpout:HOST:PORT`` (connect, reconnecting when lost).
HOST must be a loopback address. Each link has its own pymavlink codec (MAVLink 2, system
1 component 1): its own sequence numbers and, with a key, its own signing state.

This is the only module that touches sockets and the wall clock of the links.
"""

from __future__ import annotations

import ipaddress
import selectors
import socket
import time
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from autopilot.tlog import TlogWriter
from link_url import LINK_KINDS, LinkUrlError, parse_link_url
from uav_errors import UsageError

#: At most this many datagrams / recv() calls per link per poll (flood protection).
MAX_READS_PER_POLL = 64
#: At most this many decoded messages per link per second are handed to the core.
MAX_MESSAGES_PER_S = 2000.0
_SIGNING_EPOCH_S = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps start there


@dataclass(frozen=True)
class LinkSpec:
    """A parsed link spec."""

    kind: str  # udpout, udpin, tcpin, tcpout
    host: str
    port: int

    @classmethod
    def parse(cls, text: str, option: str = "link") -> LinkSpec:
        """Parse ``kind:host:port`` (``link_url.parse_link_url``), loopback HOST only.

        UsageError names ``option`` and what is allowed.
        """
        expected = (
            f"{option} {text!r}: expected KIND:HOST:PORT with KIND one of {', '.join(LINK_KINDS)}"
        )
        try:
            url = parse_link_url(text, port_zero_ok=True, colon_in_host_ok=False)
        except LinkUrlError as exc:
            if exc.reason == "port":
                raise UsageError(f"{option} {text!r}: port must be an integer") from None
            if exc.reason == "range":
                raise UsageError(f"{option} {text!r}: port must be in 1..65535") from None
            raise UsageError(expected) from None
        kind, host, port = url.kind, url.host, url.port
        if port == 0 and kind in ("udpout", "tcpout"):
            raise UsageError(f"{option} {text!r}: port must be in 1..65535")
        if host == "localhost":
            host = "127.0.0.1"
        try:  # (a KIND://HOST:PORT URL is MAVSDK's form: refused here as a bad HOST)
            loopback = not url.mavsdk_form and ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise UsageError(f"{option} {text!r}: HOST must be a loopback address (127.0.0.1)")
        return cls(kind, host, port)


@dataclass
class LinkStats:
    """Per-link counters."""

    datagrams_in: int = 0  # UDP datagrams / TCP reads taken from the socket
    frames_in: int = 0
    frames_out: int = 0
    bad_frames: int = 0
    bad_signature: int = 0
    flood_dropped: int = 0
    unwanted: int = 0  # frames of messages the endpoint does not handle (not decoded)


class Link:
    """One peer link. ``open()`` binds/connects; ``poll()`` returns decoded messages."""

    def __init__(
        self,
        spec: LinkSpec,
        link_id: int,
        signing_key: bytes | None = None,
        tlog: TlogWriter | None = None,
    ) -> None:
        self.spec = spec
        self.link_id = link_id
        self.stats = LinkStats()
        #: message ids worth decoding (None: all); the rest are skipped unparsed (cheap)
        self.wanted_ids: frozenset[int] | None = None
        self.codec = mavlink.MAVLink(None, 1, 1)
        self.codec.robust_parsing = True
        self._key = signing_key
        self._tlog = tlog
        self._sock: socket.socket | None = None
        self._listener: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._budget = MAX_MESSAGES_PER_S
        self._budget_t = 0.0
        self._next_connect_s = 0.0
        if signing_key is not None:
            self._setup_signing(signing_key)

    def _setup_signing(self, key: bytes) -> None:
        sg = self.codec.signing
        sg.secret_key = key
        sg.sign_outgoing = True
        sg.link_id = self.link_id & 0xFF
        sg.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 1e5)
        # Only heartbeats may come unsigned (so an unsigned peer is seen and told no).
        sg.allow_unsigned_callback = lambda _mav, msg_id: msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT

    # ------------------------------------------------------------------ lifecycle
    @property
    def local_port(self) -> int:
        """The bound local port (after open)."""
        sock = self._listener or self._sock
        return sock.getsockname()[1] if sock is not None else 0

    def open(self) -> Link:
        """Bind or connect."""
        s = self.spec
        try:
            if s.kind == "udpout":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sock.bind((s.host, 0))
                self._peer = (s.host, s.port)
            elif s.kind == "udpin":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sock.bind((s.host, s.port))
            elif s.kind == "tcpin":
                self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listener.bind((s.host, s.port))
                self._listener.listen(1)
                self._listener.setblocking(False)
            else:
                self._try_connect()
        except OSError as exc:
            raise UsageError(f"link {s.kind}:{s.host}:{s.port}: {exc.strerror}") from exc
        if self._sock is not None:
            self._sock.setblocking(False)
        return self

    def close(self) -> None:
        """Close the sockets."""
        for sock in (self._sock, self._listener):
            if sock is not None:
                sock.close()
        self._sock = self._listener = None

    def _try_connect(self) -> None:
        now = time.monotonic()
        if now < self._next_connect_s:
            return
        self._next_connect_s = now + 1.0
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(0.05)
        try:
            sock.connect((self.spec.host, self.spec.port))
        except OSError:
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def _drop_stream(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self.codec.buf = bytearray()
        self.codec.buf_index = 0

    def register(self, sel: selectors.BaseSelector) -> None:
        """Add this link's sockets to a selector (data = self)."""
        for sock in (self._sock, self._listener):
            if sock is not None:
                try:
                    sel.register(sock, selectors.EVENT_READ, self)
                except (KeyError, ValueError):
                    pass

    def unregister(self, sel: selectors.BaseSelector) -> None:
        """Remove this link's sockets from a selector."""
        for sock in (self._sock, self._listener):
            if sock is not None:
                try:
                    sel.unregister(sock)
                except (KeyError, ValueError):
                    pass

    # ------------------------------------------------------------------ I/O
    def poll(self) -> list[Any]:
        """Read what is waiting (bounded) and return the decoded, accepted messages."""
        s = self.spec
        if s.kind == "tcpin" and self._sock is None and self._listener is not None:
            try:
                conn, _addr = self._listener.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._sock = conn
            except BlockingIOError:
                return []
        if s.kind == "tcpout" and self._sock is None:
            self._try_connect()
        sock = self._sock
        if sock is None:
            return []
        out: list[Any] = []
        now = time.monotonic()
        self._budget = min(
            MAX_MESSAGES_PER_S, self._budget + (now - self._budget_t) * MAX_MESSAGES_PER_S
        )
        self._budget_t = now
        for _ in range(MAX_READS_PER_POLL):
            try:
                if s.kind.startswith("udp"):
                    data, addr = sock.recvfrom(65535)
                    if s.kind == "udpin":
                        self._peer = addr
                else:
                    data = sock.recv(65535)
                    if not data:
                        self._drop_stream()
                        break
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable on UDP, reset on TCP
                if s.kind.startswith("tcp"):
                    self._drop_stream()
                    break
                continue
            self.stats.datagrams_in += 1
            msgs = self._decode(data)
            if s.kind.startswith("udp"):
                for m in msgs:
                    m.src_addr = addr  # who sent it (the core tells commanders apart by it)
            out += msgs
        return out

    def _decode(self, data: bytes) -> list[Any]:
        if self.spec.kind.startswith("udp"):
            msgs = self._decode_datagram(data)
        else:
            try:
                msgs = self.codec.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - a hostile frame must never stop the vehicle
                self.stats.bad_frames += 1
                self.codec.buf, self.codec.buf_index = bytearray(), 0
                return []
        good = []
        wall = time.time()
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")):
                    self.stats.bad_signature += 1
                else:
                    self.stats.bad_frames += 1
                continue
            self.stats.frames_in += 1
            if self._budget < 1.0:
                self.stats.flood_dropped += 1
                continue
            self._budget -= 1.0
            if self._tlog is not None:
                self._tlog.write(wall, m.get_msgbuf())
            good.append(m)
        return good

    def _decode_datagram(self, data: bytes) -> list[Any]:
        """The frames of one UDP datagram (MAVLink never splits a frame across datagrams).

        Each datagram is parsed on its own, so garbage cannot hold a half frame that eats
        the next datagram's command. Candidate frames start at a 0xFD/0xFE byte (found by
        ``bytes.find``, not a Python loop per byte) and are checked (length, CRC,
        signature) by the codec's ``decode``; after a bad one the scan resumes one byte
        later, so a real frame behind garbage is still found. Bad candidates come back as
        BAD_DATA for the caller's counters. With :attr:`wanted_ids` set, frames of other
        messages are counted (``stats.unwanted``) and skipped without decoding: pymavlink's
        decode is the costly step of a flood (~0.1 ms a frame).
        """
        out: list[Any] = []
        codec = self.codec
        i, n = 0, len(data)
        while i < n:
            v2, v1 = data.find(b"\xfd", i), data.find(b"\xfe", i)
            j = min(v2, v1) if v2 >= 0 and v1 >= 0 else max(v2, v1)
            if j < 0 or j + 3 > n:
                break
            if data[j] == 0xFD:
                flags = data[j + 2]
                size = 12 + data[j + 1] + (13 if flags & 1 else 0)
                if flags & ~1:
                    i = j + 1
                    continue
            else:
                size = 8 + data[j + 1]
            if j + size > n:
                i = j + 1
                continue
            msg_id = (
                data[j + 5] if data[j] == 0xFE else int.from_bytes(data[j + 7 : j + 10], "little")
            )
            wanted = self.wanted_ids
            if msg_id not in (mavlink.mavlink_map if wanted is None else wanted):
                # not decoded: pymavlink takes an unknown id without a CRC check, which would
                # let garbage swallow a real frame behind it
                self.stats.unwanted += 1
                i = j + 1
                continue
            try:
                out.append(codec.decode(bytearray(data[j : j + size])))
            except Exception as exc:  # noqa: BLE001 - MAVError, struct errors: not a frame
                out.append(mavlink.MAVLink_bad_data(bytearray(data[j : j + size]), str(exc)))
                i = j + 1
                continue
            i = j + size
        if i < n and not out:
            out.append(mavlink.MAVLink_bad_data(bytearray(data[i:]), "no frame"))
        return out

    def send(self, msg: Any) -> None:
        """Pack with this link's codec and send; silently dropped when no peer is known."""
        sock = self._sock
        if sock is None:
            return
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        try:
            if self.spec.kind.startswith("udp"):
                if self._peer is None:
                    return
                sock.sendto(buf, self._peer)
            else:
                sock.send(buf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            if self.spec.kind.startswith("tcp"):
                self._drop_stream()
            return
        self.stats.frames_out += 1
        if self._tlog is not None:
            self._tlog.write(time.time(), buf)
