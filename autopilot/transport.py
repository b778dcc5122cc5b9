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
        """Parse ``kind:host:port``; UsageError names ``option`` and what is allowed."""
        parts = text.split(":")
        kinds = ("udpout", "udpin", "tcpin", "tcpout")
        if len(parts) != 3 or parts[0] not in kinds:
            raise UsageError(
                f"{option} {text!r}: expected KIND:HOST:PORT with KIND one of {', '.join(kinds)}"
            )
        kind, host, port_text = parts
        try:
            port = int(port_text)
        except ValueError:
            raise UsageError(f"{option} {text!r}: port must be an integer") from None
        if not 0 <= port <= 65535 or (port == 0 and kind in ("udpout", "tcpout")):
            raise UsageError(f"{option} {text!r}: port must be in 1..65535")
        if host == "localhost":
            host = "127.0.0.1"
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise UsageError(f"{option} {text!r}: HOST must be a loopback address (127.0.0.1)")
        return cls(kind, host, port)


@dataclass
class LinkStats:
    """Per-link counters."""

    frames_in: int = 0
    frames_out: int = 0
    bad_frames: int = 0
    bad_signature: int = 0
    flood_dropped: int = 0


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
            out += self._decode(data)
        return out

    def _decode(self, data: bytes) -> list[Any]:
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
