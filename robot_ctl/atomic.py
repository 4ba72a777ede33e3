"""Output files replaced whole: a write that fails or is interrupted leaves the old file."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path


def write_replacing(path: Path, write: Callable[[Path], object]) -> None:
    """Run `write(tmp)` on a hidden sibling of `path` with the same suffix (so writers that go
    by the suffix, as matplotlib's savefig, pick the format), then move it onto `path`.

    On any error, Ctrl-C included, the sibling is removed and `path` keeps what it held (a
    figure or report from an earlier run stays whole); OSError and the rest propagate.
    """
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
