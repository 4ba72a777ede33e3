"""Lines a command rewrites in place on a terminal (run's status line, a sweep's progress bar)."""

from __future__ import annotations

import codecs
import os
import shutil
from typing import TextIO


def narrow_encoding(stream: object) -> str | None:
    """The encoding of text `stream` when it is not a UTF one (ASCII, Latin-1: it cannot show
    every character, µ, Θ or ξ), else None (also for a stream without an encoding)."""
    encoding = getattr(stream, "encoding", None)
    if not isinstance(encoding, str):
        return None
    try:
        name = codecs.lookup(encoding).name
    except LookupError:
        return None
    return None if name.startswith("utf") else encoding


def redraws_in_place(out: TextIO) -> bool:
    """Whether `out` is a terminal that moves its cursor on ANSI codes: not a pipe or file, and
    not TERM=dumb (Emacs' shell, some IDE consoles), which shows the codes as they are."""
    return out.isatty() and os.environ.get("TERM") != "dumb"


def rewritten_line(text: str) -> str:
    """What to write to replace the terminal's current line with `text`: cut to the terminal's
    width, since a longer line wraps and a carriage return goes back to its last row only (a
    20-column terminal filled with leftovers); ANSI's erase-line, or spaces on a TERM=dumb
    terminal, which shows escape codes as they are."""
    columns = shutil.get_terminal_size().columns
    text = text[: max(columns - 1, 1)]
    if os.environ.get("TERM") == "dumb":
        return "\r" + text.ljust(columns - 1)
    return "\r\x1b[2K" + text
