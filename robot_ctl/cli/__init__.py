"""The `robotctl` command: sub-commands are registered by one module each in this package."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from types import FrameType
from typing import Any, TextIO, cast

from robot_ctl import __version__
from robot_ctl.cli.argtypes import CommandParser
from robot_ctl.cli.terminal import narrow_encoding
from robot_ctl.errors import ExitCode, RobotCtlError
from robot_ctl.interrupts import forget_stop_signals, interrupt_cause, note_stop_signal

_Handler = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None
"""What `signal.signal` takes and returns."""

# Each module defines `register(subparsers)`, adding its sub-commands with a `func(args) -> int`.
# Keyed by the sub-command's name, so that a start imports only the module it runs: importing
# every command (zenoh, the model, the mocap stack) was half a second of every `robotctl info`.
COMMAND_MODULES = {
    "run": "run",
    "scan": "scan",
    "sim": "sim",
    "gait": "gait",
    "config": "config",
    "firmware": "firmware",
    "router": "router",
    "monitor": "monitor",
    "mocap": "mocap",
    "recover": "record",
    "info": "record",
    "replay": "record",
    "model": "model",
    "analyze": "analyze",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: with only `command`'s sub-commands registered when it names one
    (what a start needs), else with every sub-command (for the top-level help and errors)."""
    parser = CommandParser(
        prog="robotctl",
        description="Control, simulate, record and analyse AX-12A centipede robots.",
    )
    parser.add_argument("--version", action="version", version=f"robotctl {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    if command in COMMAND_MODULES:
        modules = [COMMAND_MODULES[command]]
    else:
        modules = list(dict.fromkeys(COMMAND_MODULES.values()))
    for name in modules:
        importlib.import_module(f"robot_ctl.cli.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `robotctl`; returns the exit code (see `robot_ctl.errors.ExitCode`).

    SIGTERM and SIGHUP (a closed terminal or ssh session; not under `nohup`) act as Ctrl-C in
    every command, and so does SIGINT when the command was started with it ignored (a
    script's background job), so each ends as its Ctrl-C path says (what was written, exit
    130, a finished file) instead of being killed outright or not at all; commands that run
    until stopped install their own handlers for the time they run.
    """
    # Every figure is drawn to a file (robot_ctl.figures): a MPLBACKEND naming no backend made
    # matplotlib's import raise in analyze and model sweep.
    os.environ.pop("MPLBACKEND", None)
    try:
        os.getcwd()
    except FileNotFoundError:
        _tell(
            "robotctl: error: the working directory no longer exists (deleted or moved under "
            "this shell)\n  fix: cd to an existing directory and run the command again"
        )
        return ExitCode.USAGE
    forget_stop_signals()
    previous = _signals_as_ctrl_c()
    with _printable_streams():
        given_stdout = sys.stdout
        sys.stdout = cast(TextIO, _WatchedStdout(given_stdout))
        try:
            return _main(argv)
        finally:
            sys.stdout = given_stdout
            for sig, handler in previous.items():
                signal.signal(sig, handler)


@contextlib.contextmanager
def _printable_streams() -> Iterator[None]:
    """stdout and stderr that any text can be printed to for the block: a closed one (`>&-`,
    None in Python) goes to /dev/null, and one whose encoding is not UTF-8 (PYTHONIOENCODING=ascii,
    a Latin-1 locale) writes what it cannot encode as backslash escapes (µs as \\xb5s) instead of
    raising UnicodeEncodeError in the summary of a trial that ran."""
    names = ("stdout", "stderr")
    given = {name: getattr(sys, name) for name in names}
    opened: list[TextIO] = []
    strict: list[tuple[io.TextIOWrapper, str]] = []
    for name, stream in given.items():
        if stream is None:
            sink = open(os.devnull, "w", encoding="utf-8")  # noqa: SIM115 (closed below)
            opened.append(sink)
            setattr(sys, name, sink)
        elif (
            isinstance(stream, io.TextIOWrapper)
            and stream.errors in ("strict", "surrogateescape")
            and narrow_encoding(stream) is not None
        ):
            strict.append((stream, stream.errors))
            stream.reconfigure(errors="backslashreplace")
    try:
        yield
    finally:
        for wrapper, errors in strict:
            wrapper.reconfigure(errors=errors)
        for name, original in given.items():
            setattr(sys, name, original)
        for devnull in opened:
            devnull.close()


class _WatchedStdout:
    """sys.stdout as given, remembering a write or flush that failed, so that a full disk under
    `> file` is told apart from other OSErrors (a failing serial port, a disk read)."""

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream
        self.failed: OSError | None = None

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except OSError as err:
            self.failed = err
            raise

    def flush(self) -> None:
        try:
            self._stream.flush()
        except OSError as err:
            self.failed = err
            raise

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _signals_as_ctrl_c() -> dict[signal.Signals, _Handler]:
    def interrupt(signum: int, frame: FrameType | None) -> None:
        note_stop_signal(signal.Signals(signum).name)
        raise KeyboardInterrupt

    from robot_ctl.interrupts import stop_signals

    wanted = [sig for sig in stop_signals() if sig is not signal.SIGINT]  # Python's own already
    previous: dict[signal.Signals, _Handler] = {
        sig: signal.signal(sig, interrupt) for sig in wanted
    }
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        # A script's background job (`robotctl router &`) starts with SIGINT ignored, and Python
        # then installs no handler: `kill -INT` must still stop it, also while it starts up,
        # before a command that runs until stopped installs its own.
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    return previous


def _main(argv: Sequence[str] | None) -> int:
    args_given = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(args_given[0] if args_given else None)  # imports the command
    except KeyboardInterrupt:
        _tell(f"robotctl: interrupted ({interrupt_cause()}) before it started")
        return ExitCode.INTERRUPTED
    args = parser.parse_args(args_given)
    if not getattr(args, "func", None):
        parser.print_help()
        return ExitCode.USAGE
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # a full disk under `> file` fails here, not at the exit's flush
        return code
    except RobotCtlError as err:
        _tell(f"robotctl {args.command}: error: {err}")
        return int(err.exit_code)
    except KeyboardInterrupt:
        # Commands that run until stopped (run's trial, monitor, router, sim) handle Ctrl-C
        # themselves and exit 0; anywhere else it cut the work short.
        _tell(f"robotctl {args.command}: interrupted ({interrupt_cause()}) before it finished")
        return ExitCode.INTERRUPTED
    except MemoryError:
        _tell(
            f"robotctl {args.command}: error: out of memory (the machine's, or a limit such as "
            "ulimit -v)\n  fix: close other programs or raise the limit and run it again"
            + ("; --no-plots needs less" if args.command == "analyze" else "")
        )
        return ExitCode.INTERNAL
    except BrokenPipeError:  # `robotctl ... | head`: the reader left; not an error of ours
        _silence_stdout()
        return ExitCode.OK
    except OSError as err:
        if getattr(sys.stdout, "failed", None) is not err:
            raise
        # `> /dev/full`, a full disk or quota under stdout (the files a command writes itself
        # report their own errors): the output is incomplete; say so, without a traceback.
        _silence_stdout()
        problem = RobotCtlError(
            f"cannot write the output ({err.strerror or err}): it is incomplete",
            "free disk space, or redirect the output elsewhere",
        )
        _tell(f"robotctl {args.command}: error: {problem}")
        return ExitCode.DATA


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's flush at exit cannot fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def _tell(text: str) -> None:
    """The command's last word on stderr; a reader that has gone (`2>&1 | head -1`) must not
    turn the command's exit code into 1, so a failed write silences stderr instead."""
    try:
        print(text, file=sys.stderr, flush=True)
    except OSError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stderr.fileno())
