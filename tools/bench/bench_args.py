"""Flag types and signal handling shared by the benchmarks: a bad value is one argparse line
and exit 2 (not a traceback after minutes of setup), robotctl's own errors are its message and
fix, and SIGTERM or Ctrl-C still stops the emulator processes a benchmark started."""

from __future__ import annotations

import argparse
import os
import platform
import signal
import sys
from collections.abc import Callable
from types import FrameType

from robot_ctl.cli.argtypes import positive_float, positive_int
from robot_ctl.errors import RobotCtlError

__all__ = ["int_in", "open_fraction", "positive_float", "positive_int", "run"]

INTERRUPTED = 130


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


def open_fraction(text: str) -> float:
    """An argparse type: a number strictly between 0 and 1 (a duty factor)."""
    value = positive_float(text)
    if not value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be strictly between 0 and 1")
    return value


def run(main: Callable[[], int]) -> None:
    """Run a benchmark's `main` and exit with its code. SIGTERM becomes SystemExit, so the
    `finally` blocks that stop child processes (the virtual U2D2, the sidecar) run; Ctrl-C
    exits 130 with one line instead of a traceback."""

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
        code = int(err.exit_code)
    sys.exit(code)
