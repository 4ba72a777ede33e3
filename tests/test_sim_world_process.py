"""`robotctl run --sim` when the world's child process dies mid-trial (the OOM killer, a crash):
the trial stops safely with exit 8 and says so, as for a dead recorder."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from robot_ctl.errors import ExitCode


def _world_of(pid: int) -> int | None:
    """The pid of the simulated world's child (multiprocessing spawn) of process `pid`."""
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                return int(child)
    return None


def test_a_killed_world_stops_the_trial_with_exit_8_and_says_why(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body45",
            "--modules", "4", "--hz", "100", "--duration", "60", "--no-telemetry",
            "--record", str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while (world := _world_of(proc.pid)) is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert world is not None, "no world process"
        time.sleep(4.0)  # into the trial
        os.kill(world, signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == ExitCode.DATA, out + err
    assert f"the simulated world (pid {world}) ended mid-run (killed by SIGKILL" in out + err
    assert "the simulated OptiTrack sends nothing (exit 8)" in out + err
    assert "Traceback" not in err, err  # no thread's traceback, one explanation
    assert "completed" not in out, out
    assert "Motive" not in err, err  # the simulated stream stopped, not Motive's
    (trial,) = tmp_path.glob("*_body45_n4.mcap")
    with trial.open("rb") as f:  # the trial file, closed properly, holds the fault event
        events = [
            json.loads(message.data)
            for _, channel, message in make_reader(f).iter_messages(topics=["/event"])
        ]
    (fault,) = [e for e in events if e["kind"] == "fault"]
    assert "ended mid-run" in fault["reason"], fault
    assert events[-1]["kind"] == "stop", events
