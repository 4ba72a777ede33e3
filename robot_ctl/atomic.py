"""Output files replaced whole: a write that fails or is interrupted leaves the old file."""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Callable
from pathlib import Path


def write_replacing(path: Path, write: Callable[[Path], object]) -> None:
    """Run `write(tmp)` on a hidden sibling of `path` with the same suffix (so writers that go
    by the suffix, as matplotlib's savefig, pick the format), then move it onto `path`.

    On any error, Ctrl-C included, the sibling is removed and `path` keeps what it held (a
    figure or report from an earlier run stays whole); OSError and the rest propagate. A symlink
    is written through (its target is replaced, the link kept), an existing file keeps its
    mode, and where no sibling can be made (a directory that is not writable, the file itself
    is) the file is written in place as before.
    """
    target = Path(os.path.realpath(path))
    tmp = target.with_name(f".{target.stem}.partial{target.suffix}")
    try:
        with open(tmp, "xb"):
            pass
    except FileExistsError:
        pass  # a partial one an earlier crash left: written over below
    except OSError:
        write(target)
        return
    try:
        write(tmp)
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp, stat.S_IMODE(target.stat().st_mode))
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
