"""The companion link's transport helpers: a recording UDP relay and free local ports.

MAVSDK cannot write a telemetry log, so the companion puts a small relay between the
vehicle and MAVSDK: every datagram is forwarded unchanged both ways and every MAVLink
message in it is appended to a ``.tlog`` (the QGroundControl/MAVProxy format: an 8-byte
big-endian microsecond UNIX timestamp, then the raw message). The relay can also black
the link out for a while (``blackout(duration_s)``), which is how link loss is tested.

This module is the only place of the companion that opens sockets itself and reads the
wall clock; it runs in one daemon thread.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import struct
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

from fdm.errors import UsageError
from link_url import LinkUrlError, parse_link_url


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def parse_udp_url(url: str) -> tuple[str, str, int] | None:
    """``("udpin"|"udpout", host, port)`` for a MAVSDK UDP URL, None for serial/TCP.

    Accepts MAVSDK's ``udpin://HOST:PORT`` / ``udpout://HOST:PORT`` and pymavlink's
    ``udpin:HOST:PORT`` forms (``link_url.parse_link_url``). Raises :class:`UsageError` on
    a malformed UDP URL or an unknown connection.
    """
    try:
        udp = parse_link_url(url, kinds=("udpin", "udpout"))
    except LinkUrlError as exc:
        if exc.kind is not None:
            raise UsageError(
                f"--connect {url}: needs a port, e.g. {exc.kind}://0.0.0.0:14540"
            ) from None
    else:
        return udp.kind, udp.host or "0.0.0.0", udp.port
    if url.startswith(("udp://",)):
        raise UsageError(f"--connect {url}: use udpin://0.0.0.0:PORT or udpout://HOST:PORT")
    parsed = urlparse(url)
    if parsed.scheme not in ("serial", "tcpin", "tcpout", "tcp"):
        raise UsageError(
            f"--connect {url}: unknown connection (allowed: udpin://, udpout://, tcpin://, "
            "tcpout://, serial://)"
        )
    return None


def split_frames(data: bytes) -> list[bytes]:
    """Split a datagram into MAVLink 1/2 frames by their headers (no CRC check).

    A v2 frame is 0xFD, payload length, incompat flags (bit 0: signed, +13 bytes), ...:
    12 + length (+ 13) bytes; a v1 frame is 0xFE, length, ...: 8 + length bytes. Bytes
    that start no frame are skipped, a truncated frame at the end is dropped. This is a
    few operations per message, unlike a full decode, so the relay thread holds the GIL
    only briefly (the decision loop shares it).
    """
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        elif b == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            i += 1
            continue
        if i + size > n:
            break
        out.append(data[i : i + size])
        i += size
    return out


class TlogWriter:
    """Appends MAVLink frames to a .tlog, each with its arrival time.

    The file is flushed at most every ``flush_s`` seconds (of the frames' time stamps), so
    a killed companion leaves its log up to that moment.
    """

    def __init__(self, path: Path, flush_s: float = 0.5) -> None:
        self.path = Path(path)
        self._fh = self.path.open("wb")
        self.messages = 0
        self.flush_s = float(flush_s)
        self._flushed_s = -math.inf
        self._lock = threading.Lock()

    def feed(self, direction: int, data: bytes, unix_time_s: float) -> None:
        """Log the frames of ``data`` (``direction``: 0 vehicle->companion, 1 back)."""
        frames = split_frames(data)
        stamp = struct.pack(">Q", int(unix_time_s * 1e6))
        with self._lock:
            if self._fh.closed:
                return
            for f in frames:
                self._fh.write(stamp + f)
            self.messages += len(frames)
            if unix_time_s - self._flushed_s >= self.flush_s:
                self._fh.flush()
                self._flushed_s = unix_time_s

    def close(self) -> None:
        """Flush and close the file."""
        with self._lock:
            if not self._fh.closed:
                self._fh.close()


class UdpRelay:
    """Forwards MAVLink datagrams between a vehicle UDP link and a local MAVSDK port.

    ``mode`` ``"udpin"``: bind ``host:port`` and wait for the vehicle to send there (the
    vehicle's address is learnt from its datagrams; the port is bound exclusively, so a
    second companion on it fails at once); ``"udpout"``: send to the vehicle at
    ``host:port``. MAVSDK is given ``udpin://127.0.0.1:<mavsdk_port>``
    (:attr:`mavsdk_url`). Use as a context manager or call :meth:`start`/:meth:`close`.
    """

    def __init__(self, mode: str, host: str, port: int, tlog_path: Path | None = None) -> None:
        self.mode = mode
        self.host = host
        self.port = int(port)
        self.tlog_path = tlog_path
        self.mavsdk_port = free_udp_port()
        self.tlog: TlogWriter | None = None
        self.datagrams = [0, 0]
        self.dropped = 0
        self._vehicle_addr: tuple[str, int] | None = None
        self._mavsdk_addr = ("127.0.0.1", self.mavsdk_port)
        self._blackout_until = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._vsock: socket.socket | None = None
        self._msock: socket.socket | None = None

    @property
    def mavsdk_url(self) -> str:
        """The URL MAVSDK must use to talk through the relay."""
        return f"udpin://127.0.0.1:{self.mavsdk_port}"

    def start(self) -> UdpRelay:
        """Open the sockets and start forwarding."""
        self._vsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.mode == "udpin":
            # exclusive: no SO_REUSEADDR/SO_REUSEPORT (on UDP they let a second companion
            # bind the same port and take the vehicle's datagrams from the first)
            try:
                self._vsock.bind((self.host, self.port))
            except OSError as exc:
                self._vsock.close()
                if exc.errno == errno.EADDRINUSE:
                    raise UsageError(
                        f"--connect udpin://{self.host}:{self.port}: port {self.port} is in use "
                        "(another companion or program listens there; one commander at a time)"
                    ) from None
                raise UsageError(
                    f"--connect udpin://{self.host}:{self.port}: cannot bind ({exc.strerror})"
                ) from None
        else:
            self._vsock.bind(("0.0.0.0", 0))
            self._vehicle_addr = (self.host, self.port)
        self._msock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._msock.bind(("127.0.0.1", 0))
        if self.tlog_path is not None:
            self.tlog = TlogWriter(self.tlog_path)
        self._thread = threading.Thread(target=self._run, name="companion-link-relay", daemon=True)
        self._thread.start()
        return self

    def blackout(self, duration_s: float) -> None:
        """Drop every datagram in both directions for ``duration_s`` wall seconds."""
        self._blackout_until = time.monotonic() + float(duration_s)

    def _run(self) -> None:
        assert self._vsock is not None and self._msock is not None
        socks = [self._vsock, self._msock]
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(socks, [], [], 0.2)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                blacked = time.monotonic() < self._blackout_until
                if s is self._vsock:
                    if self.mode == "udpin":
                        self._vehicle_addr = addr
                    if blacked:
                        self.dropped += 1
                        continue
                    self.datagrams[0] += 1
                    if self.tlog is not None:
                        self.tlog.feed(0, data, time.time())
                    self._send(self._msock, data, self._mavsdk_addr)
                else:
                    if blacked or self._vehicle_addr is None:
                        self.dropped += 1
                        continue
                    self.datagrams[1] += 1
                    if self.tlog is not None:
                        self.tlog.feed(1, data, time.time())
                    self._send(self._vsock, data, self._vehicle_addr)

    @staticmethod
    def _send(sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        try:
            sock.sendto(data, addr)
        except OSError:
            pass  # peer not there (yet): UDP semantics, the next datagram retries

    def close(self) -> None:
        """Stop forwarding, close the sockets and the log."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for s in (self._vsock, self._msock):
            if s is not None:
                s.close()
        if self.tlog is not None:
            self.tlog.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
