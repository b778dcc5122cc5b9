"""Atomic file writes: the one helper every package writes its files with.

A file is written to a temporary file in the same folder, flushed to disk and moved into
place with ``os.replace``, so a reader (or a kill) never sees half a file. The file gets
the usual mode (``0o666 & ~umask``; ``mkstemp`` alone would leave it ``0o600``).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from uav_errors import UsageError


def atomic_write(
    path: str | os.PathLike[str],
    write: Callable[[BinaryIO], Any],
    *,
    make_parents: bool = False,
) -> Path:
    """Write ``path`` atomically: ``write(fh)`` fills a binary file handle; returns the path.

    ``make_parents`` creates missing folders; otherwise a missing folder is a
    :class:`UsageError` naming it. The temporary file is removed on any failure.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if make_parents:
        parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except FileNotFoundError:
        raise UsageError(f"{path}: directory {parent} does not exist") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(
    path: str | os.PathLike[str], text: str, *, make_parents: bool = False
) -> Path:
    """:func:`atomic_write` of ``text`` in UTF-8."""
    data = text.encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(data), make_parents=make_parents)
