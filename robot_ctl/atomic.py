"""Output files replaced whole: a write that fails or is interrupted leaves the old file."""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import stat
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from robot_ctl.interrupts import stop_signals

Write = Callable[[Path], object]
"""Writes one output to the path it is given."""


def write_replacing(path: Path, write: Write) -> None:
    """Run `write(tmp)` on a hidden sibling of `path` with the same suffix (so writers that go
    by the suffix, as matplotlib's savefig, pick the format), then move it onto `path`.

    On any error, Ctrl-C included, the sibling is removed and `path` keeps what it held (a
    figure or report from an earlier run stays whole); OSError and the rest propagate. A symlink
    is written through (its target is replaced, the link kept), an existing file keeps its
    mode, and where no sibling can be made (a directory that is not writable, the file itself
    is) the file is written in place as before; so is a pipe or device (/dev/stdout).
    """
    write_all_replacing([(path, write)])


def write_all_replacing(writes: Sequence[tuple[Path, Write]]) -> None:
    """Write each (path, write) of `writes` as `write_replacing` writes one, but move them onto
    their paths only once all are written (`replaced_together`)."""
    with replaced_together() as outputs:
        for path, write in writes:
            outputs.write(path, write)


class Outputs:
    """Files written to hidden siblings now and moved onto their paths together later
    (`replaced_together`)."""

    def __init__(self) -> None:
        self._staged: list[tuple[Path, Path]] = []  # (written sibling, target)

    def write(self, path: Path, write: Write) -> Path:
        """Run `write(tmp)` on a hidden sibling of `path` with the same suffix (so writers that
        go by the suffix, as matplotlib's savefig, pick the format); returns `path`. Where no
        sibling can be made, `path` itself is written now, as is a special file (a pipe, a
        terminal, /dev/stdout, /dev/null), which a move would replace with a plain file."""
        if _is_special(path):
            sys.stdout.flush()  # /dev/stdout: what was printed before comes before
            write(path)
            return path
        target = Path(os.path.realpath(path))
        tmp = partial_of(target)
        self._staged.append((tmp, target))  # before it exists: a Ctrl-C now leaves no stray
        if not _made(tmp):
            self._staged.pop()
            write(target)
            return path
        write(tmp)
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp, stat.S_IMODE(target.stat().st_mode))
        return path

    def _move_all(self) -> None:
        for _tmp, target in self._staged:  # what would stop a move part way, before any move
            if target.is_dir():
                raise IsADirectoryError(errno.EISDIR, "a directory is in the way", str(target))
        with _stop_signals_held():
            while self._staged:
                tmp, target = self._staged[0]
                os.replace(tmp, target)
                self._staged.pop(0)

    def _discard(self) -> None:
        for tmp, _target in self._staged:
            with contextlib.suppress(OSError):
                tmp.unlink()
        self._staged.clear()


@contextlib.contextmanager
def replaced_together() -> Iterator[Outputs]:
    """The `Outputs` to write a set of files into; once the block ends they are moved onto
    their paths one after another with the stop signals held off. An error or a Ctrl-C in the
    block, or a directory in the way of one of them, removes what was written and leaves every
    path as it was, so outputs that belong together (a sweep's CSV, figures and summary; a
    trial's figures and report) are not left mixed with an earlier run's. (Only a move that
    fails for another reason, the directory's permissions changed meanwhile, leaves those
    moved before it new.)"""
    outputs = Outputs()
    try:
        yield outputs
        outputs._move_all()
    except BaseException:
        outputs._discard()
        raise


def partial_of(path: Path) -> Path:
    """The hidden sibling an output is written to before it is moved onto `path`."""
    return path.with_name(f".{path.stem}.partial{path.suffix}")


def failed_output(err: OSError, paths: Sequence[Path]) -> Path | None:
    """Which of `paths` the OSError `err` (raised writing or moving them) is about: the one it
    names, or whose hidden sibling it names; None if none."""
    if not err.filename:
        return None
    failed = Path(os.fsdecode(err.filename)).name
    return next((p for p in paths if failed in (p.name, partial_of(p).name)), None)


def _is_special(path: Path) -> bool:
    """Whether `path` (followed through symlinks) is there and neither a plain file nor a
    directory: a FIFO, a character device, a socket."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def _made(tmp: Path) -> bool:
    """Create the hidden sibling `tmp` (empty; one an earlier crash left is reused); False
    where none can be made (a directory that is not writable)."""
    try:
        with open(tmp, "xb"):
            pass
    except FileExistsError:
        pass  # a partial one an earlier crash left: written over
    except OSError:
        return False
    return True


@contextlib.contextmanager
def _stop_signals_held() -> Iterator[None]:
    """Hold off Ctrl-C, SIGTERM and SIGHUP while the block runs (off the main thread, where no
    handler can be set, nothing is held); one that came is acted on at its end."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, _frame: came.append(signum))
        for sig in stop_signals()
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if came:
            signal.raise_signal(came[0])  # its own handler acts on it now
