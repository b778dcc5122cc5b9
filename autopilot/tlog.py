"""Telemetry logs (.tlog): every MAVLink frame sent or received, timestamped.

The format is the one pymavlink's ``mavlogdump.py``, MAVProxy and QGroundControl read: for
each frame, an 8-byte big-endian count of microseconds since the Unix epoch, then the raw
frame bytes. The timestamp is passed in by the caller (the transport reads the clock).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from uav_errors import UsageError


class TlogWriter:
    """Appends frames to a .tlog file; open with :meth:`open` or use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: BinaryIO | None = None
        self.frames = 0

    def open(self) -> TlogWriter:
        """Create (truncate) the file."""
        try:
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise UsageError(f"--tlog {self.path}: cannot write ({exc.strerror})") from exc
        return self

    def write(self, unix_time_s: float, frame: bytes) -> None:
        """Log one frame received or sent at ``unix_time_s``."""
        if self._file is None:
            return
        self._file.write(struct.pack(">Q", int(unix_time_s * 1e6)) + bytes(frame))
        self.frames += 1

    def close(self) -> None:
        """Flush and close."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> TlogWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()
