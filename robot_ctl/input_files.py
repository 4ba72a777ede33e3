"""Input files that are not files: a FIFO, a socket or a device given where a file is read."""

from __future__ import annotations

import os
import stat
from pathlib import Path


def special_file_kind(path: str | Path) -> str | None:
    """What `path` is when it exists but is neither a regular file nor a directory, e.g. "a FIFO
    (named pipe)": opening a FIFO waits for ever for a writer, and a device such as /dev/zero
    reads without end. None for a regular file, a directory or a path that cannot be examined
    (the caller's own open reports those)."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"
