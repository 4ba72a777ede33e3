"""Input files that are not files: a FIFO, a socket or a device given where a file is read.

A trial file must be a file (MCAP is read by seeking). A text input (a YAML or CSV) may be a
FIFO with a writer, the shell's `<(...)`: `read_input_text` reads it; sockets and devices
(`/dev/zero` reads without end) are refused by the loaders (`unreadable_kind`)."""

from __future__ import annotations

import os
import select
import stat
from pathlib import Path

from robot_ctl.errors import ConfigError

FIFO = "a FIFO (named pipe)"
WRITER_GRACE_S = 1.0  # how long a FIFO nobody writes to is given to get a writer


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
        return FIFO
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def unreadable_kind(path: str | Path) -> str | None:
    """What `path` is when a text loader must refuse it (a socket or a device); None for a
    regular file, a directory, a FIFO (`read_input_text` reads those) or a missing path."""
    kind = special_file_kind(path)
    return None if kind == FIFO else kind


def read_input_text(path: str | Path, encoding: str = "utf-8") -> str:
    """The text of the file `path`, as `Path.read_text` reads it, except that a FIFO is read
    only when a writer holds it (the shell's `<(...)`) or comes within WRITER_GRACE_S (one
    waiting in its own open, `cat r.yaml > fifo &`): one nobody writes to reads as empty then,
    instead of waiting for ever. Raises what `read_text` raises (OSError, UnicodeDecodeError)."""
    file = Path(path)
    if special_file_kind(file) != FIFO:
        return file.read_text(encoding=encoding)
    fd = os.open(file, os.O_RDONLY | os.O_NONBLOCK)
    try:
        chunks = []
        try:
            chunk: bytes | None = os.read(fd, 1 << 16)  # b"": no writer holds it (yet)
        except BlockingIOError:  # a writer, nothing written yet: wait for it as a file would
            chunk = None
        if chunk == b"":
            # A writer blocked in its open() joins only now that this end is open: wait for its
            # data or its close (Linux reports neither for a FIFO no writer has opened).
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            if not poller.poll(WRITER_GRACE_S * 1000):
                return ""
            chunk = None
        os.set_blocking(fd, True)
        while chunk is None or chunk:
            if chunk:
                chunks.append(chunk)
            chunk = os.read(fd, 1 << 16)
        return b"".join(chunks).decode(encoding)
    finally:
        os.close(fd)


def not_utf8_error(file: str | Path, what: str, err: UnicodeDecodeError) -> ConfigError:
    """The ConfigError for text input `file` (a `what`, e.g. "robot config") that `err` found not
    to be UTF-8: `FILE:LINE:COLUMN` of its first bad byte, and the fix to save it as UTF-8 with
    what that byte likely was (a ° typed in Latin-1 is byte 0xb0)."""
    data = bytes(err.object)
    start = err.start
    line_start = data.rfind(b"\n", 0, start) + 1
    line = data.count(b"\n", 0, start) + 1
    # Everything before the first bad byte decodes: count the column in characters.
    column = len(data[line_start:start].decode("utf-8", "replace")) + 1
    byte = data[start]
    utf16 = data.startswith((b"\xff\xfe", b"\xfe\xff"))
    if b"\0" in data and not utf16:  # no text at all: saving it as UTF-8 is no fix
        return ConfigError(
            f"{file}: {what} is not text (binary data: it holds NUL bytes)",
            f"give the {what} as a UTF-8 text file (this one is an image, archive or the like)",
        )
    where = f"line {line}, column {column} holds byte 0x{byte:02x}, not UTF-8"
    if utf16:
        hint = "; it starts with a UTF-16 byte-order mark: the file is UTF-16"
    elif byte >= 0xA0:
        hint = f"; e.g. a {bytes([byte]).decode('latin-1')} typed in Latin-1"
    else:
        try:
            hint = f"; e.g. a {bytes([byte]).decode('cp1252')} typed in Windows-1252"
        except UnicodeDecodeError:
            hint = ""
    return ConfigError(
        f"{file}:{line}:{column}: {what} is not UTF-8 text (byte 0x{byte:02x})",
        f"save {file} as UTF-8 ({where}{hint})",
    )
