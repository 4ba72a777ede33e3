"""Flag types, exit codes and signal handling shared by the benchmarks: a bad value is one
argparse line and exit 2 (not a traceback after minutes of setup), robotctl's own errors are its
message and fix, a benchmark that broke exits 3 (never 1, which means "a target was missed"), and
SIGTERM or Ctrl-C still stops the emulator processes a benchmark started.

Exit codes of every benchmark: 0 measured (and, where the benchmark judges one, every target
met), `TARGET_MISSED` (1) measured but a target missed, `BAD_FLAG` (2) a bad flag value (also an
unknown gait or a `--trial` file that is no trial), `BENCH_FAILED` (3) the benchmark itself broke
(a child process failed, an exception), `INTERRUPTED` (130) Ctrl-C, 143 SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import platform
import signal
import sys
import traceback
from collections.abc import Callable
from types import FrameType

from robot_ctl.cli.argtypes import positive_float, positive_int
from robot_ctl.errors import ExitCode, RobotCtlError

__all__ = [
    "BAD_FLAG",
    "BENCH_FAILED",
    "TARGET_MISSED",
    "BenchFailed",
    "at_least",
    "in_range",
    "int_in",
    "open_fraction",
    "positive_float",
    "positive_int",
    "run",
]

TARGET_MISSED = 1
BAD_FLAG = 2
BENCH_FAILED = 3
INTERRUPTED = 130
# robotctl's errors that mean a bad input of the benchmark (a flag, a gait, a --trial file).
_INPUT_ERRORS = (ExitCode.USAGE, ExitCode.CONFIG, ExitCode.DATA)


class BenchFailed(Exception):
    """The benchmark itself broke (a child process failed, a result that cannot be): exit 3 with
    this message, never a figure."""


def host_facts() -> dict[str, object]:
    """The machine and versions a benchmark ran on, for its JSON: CPUs, Python, numpy."""
    import numpy as np

    return {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__}


def int_in(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        value = positive_int(text) if low >= 1 else int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high}")
        return value

    return parse


def at_least(low: float, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite number ≥ `low` (> 0; `unit` for the message, e.g. " s")."""

    def parse(text: str) -> float:
        value = positive_float(text)
        if value < low:
            raise argparse.ArgumentTypeError(
                f"{text}{unit} is too short: give at least {low:g}{unit}"
            )
        return value

    return parse


def in_range(low: float, high: float, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high] (low > 0; `unit` for the message)."""

    def parse(text: str) -> float:
        value = positive_float(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text}{unit} is outside {low:g}..{high:g}{unit}")
        return value

    return parse


def open_fraction(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1 (a duty factor)."""
    value = positive_float(text)
    if not value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be strictly between 0 and 1")
    return value


def run(main: Callable[[], int]) -> None:
    """Run a benchmark's `main` and exit with its code. SIGTERM becomes SystemExit, so the
    `finally` blocks that stop child processes (the virtual U2D2, the sidecar) run; Ctrl-C
    exits 130 with one line instead of a traceback; robotctl's errors about an input exit 2
    with their message and fix; a benchmark that broke (`BenchFailed`, any other exception)
    exits 3 with one last line saying so (after the traceback of an unexpected exception)."""

    def terminate(signum: int, _frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, terminate)
    try:
        code = main()
    except KeyboardInterrupt:
        print("interrupted: nothing measured", file=sys.stderr)
        code = INTERRUPTED
    except RobotCtlError as err:  # e.g. an unknown --gait, a --trial that is no trial file
        print(f"error: {err.message}" + (f"\n  fix: {err.fix}" if err.fix else ""), file=sys.stderr)
        if err.exit_code == ExitCode.INTERRUPTED:
            code = INTERRUPTED
        else:
            code = BAD_FLAG if err.exit_code in _INPUT_ERRORS else BENCH_FAILED
    except BenchFailed as err:
        print(f"error: the benchmark failed, nothing measured: {err}", file=sys.stderr)
        code = BENCH_FAILED
    except Exception as err:  # a bug of the benchmark or of the code it measures
        traceback.print_exc()
        print(
            f"error: the benchmark failed, nothing measured: {type(err).__name__}: {err}",
            file=sys.stderr,
        )
        code = BENCH_FAILED
    sys.exit(code)
