"""A trial file being written is flocked by its writer, so readers can tell it from a cut one."""

from __future__ import annotations

import contextlib
import fcntl
from pathlib import Path
from typing import IO


def hold_while_recording(stream: IO[bytes]) -> None:
    """Take an exclusive advisory lock on the open trial file; it ends when the file is closed
    (or the writer dies). A filesystem without locks is no error: readers then cannot tell."""
    with contextlib.suppress(OSError):
        fcntl.flock(stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def being_recorded(path: Path | str) -> bool:
    """Whether a live writer holds the trial file at `path` (its recording has not finished)."""
    try:
        with open(path, "rb") as stream:
            fcntl.flock(stream.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False
