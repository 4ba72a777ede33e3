"""`robotctl` in a child process: a run that a loaded host may stop, and a run whose child process
(the recorder, the simulated world) is killed mid-trial."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from robot_ctl.errors import ExitCode

RUN_60_S = (
    "run", "--sim", "--gait", "body45", "--modules", "4", "--hz", "100", "--duration", "60",
    "--no-telemetry",
)  # fmt: skip
"""A minute-long simulated run, long enough to be killed into."""


def bytecode_unwritten() -> dict[str, str]:
    """This environment with PYTHONDONTWRITEBYTECODE set, for a child under a file-size limit:
    its bytecode writes past the limit are cut short without an error (a short write), and a
    truncated .pyc of robot_ctl.cli.run failed every later robotctl start with "EOFError:
    marshal data too short" (the suite caches the checkout's bytecode: conftest)."""
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}


def run_robotctl(args: list[str], timeout_s: float = 120) -> subprocess.CompletedProcess[str]:
    """`robotctl ARGS` to its end, output captured; once more if a loaded host stopped it with
    sustained overruns (exit 7), as `.ci/run` reruns the main job: the tests that use it check
    what the run did, not whether this shared machine held 200 Hz."""
    for _attempt in range(2):
        proc = subprocess.run(
            [sys.executable, "-m", "robot_ctl.cli", *args],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        if proc.returncode != ExitCode.OVERRUN:
            break
    return proc


def child_of(pid: int, marker: bytes) -> int | None:
    """The pid of a child of process `pid` whose command line holds `marker`, if one runs."""
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        with contextlib.suppress(OSError):
            if marker in Path(f"/proc/{child}/cmdline").read_bytes():
                return int(child)
    return None


def run_killing_child(args: list[str], marker: bytes, after_s: float) -> tuple[int, str, str, int]:
    """Run `robotctl ARGS`, SIGKILL its child holding `marker` (see `child_of`) `after_s` s
    after it appeared; (exit code, stdout, stderr, the killed child's pid)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "robot_ctl.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while (child := child_of(proc.pid, marker)) is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert child is not None, f"no child process with {marker!r}"
        time.sleep(after_s)  # into the trial
        os.kill(child, signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err, child
