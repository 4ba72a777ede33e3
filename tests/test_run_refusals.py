"""`robotctl run` against `robotctl sim bus` in other processes, as a user runs them: refusals
leave nothing behind, one U2D2 has one owner, and a lossy bus is a bus problem, not an overrun."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path

import pytest

from robot_ctl.errors import ExitCode

ROBOTCTL = str(Path(sys.executable).with_name("robotctl"))
SimBus = Callable[..., AbstractContextManager[str]]  # the `sim_bus` fixture of conftest.py


def wait_until_open(pid: int, path: str, timeout_s: float) -> bool:
    """True once process `pid` has `path` open (seen in /proc, without touching the port)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    if os.readlink(fd) == path:
                        return True
        time.sleep(0.05)
    return False


# The servos are another process on a shared test machine: a 10 ms latency (22 ms reply
# timeout) keeps load spikes from looking like missing servos (as in tests/test_cli_scan.py).
LATENCY = ("--latency-ms", "10")


def run(*flags: str, timeout: float = 90) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [ROBOTCTL, "run", "--no-telemetry", *LATENCY, *flags],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_refused_run_leaves_no_trial_file(tmp_path: Path, sim_bus: SimBus) -> None:
    trials = tmp_path / "trials"
    with sim_bus("--ids", "2-10,12-18") as port:  # robot_n6 needs 2..18: servo 11 is missing
        done = run("--port", port, "--gait", "body60", "--cycles", "1", "--record", str(trials))
    assert done.returncode == ExitCode.CONFIG, done.stderr
    assert "servo 11" in done.stderr and "never without a servo" in done.stderr
    assert list(trials.glob("*.mcap")) == [], "a refused trial must not leave an empty file"


def test_a_run_at_a_baud_rate_no_servo_hears_is_a_bus_fault(sim_bus: SimBus) -> None:
    """No servo at all is the bus (power, cable, baud), as `scan` says, not a config mismatch;
    and the fix must not suggest the rate that was just tried."""
    with sim_bus("--ids", "2-18") as port:
        done = run(
            "--port", port, "--baud", "57600", "--hz", "50", "--gait", "body60", "--cycles", "1"
        )  # fmt: skip
    assert done.returncode == ExitCode.BUS, done.stderr
    assert "no servo of robot" in done.stderr and "at 57600 baud" in done.stderr
    fix = done.stderr.split("error:", 1)[1].split("fix:", 1)[1]  # the error's, not a warning's
    assert "57600" not in fix and "1000000" in fix and "robotctl scan" in fix


def test_a_rate_whose_goal_writes_do_not_fit_a_tick_at_the_baud_is_refused_first() -> None:
    """Audit20 bus 2: at 57600 baud one goal SYNC_WRITE to 17 servos is 10.2 ms, longer than a
    200 Hz tick: the run skipped over half its set points and exited 0. Refused as a bad flag
    before any port is looked for, with the rate that fits."""
    done = run("--port", "/dev/no-such-u2d2", "--baud", "57600", "--hz", "200", "--gait", "body60")
    assert done.returncode == ExitCode.USAGE, done.stderr
    assert "--hz 200" in done.stderr and "10.2 ms on the wire at --baud 57600" in done.stderr
    assert "lower --hz to at most 62" in done.stderr  # a goal write + a 13-byte read
    # review20 2: the refusal and the rate it suggests are one rule (90 Hz was let through).
    done = run("--port", "/dev/no-such-u2d2", "--baud", "57600", "--hz", "90", "--gait", "body60")
    assert done.returncode == ExitCode.USAGE and "at most 62" in done.stderr, done.stderr
    done = run("--port", "/dev/no-such-u2d2", "--baud", "57600", "--hz", "62", "--gait", "body60")
    assert done.returncode == ExitCode.BUS and "no-such-u2d2" in done.stderr, done.stderr


def test_an_unsafe_gait_is_refused_before_any_u2d2_is_looked_for() -> None:
    """Audit20 gaits 6: `--port auto` without a U2D2 said "no U2D2 found" (exit 5) for a gait
    that could never run; the safety checks come first, as the README says."""
    done = run("--port", "auto", "--gait", "hybrid60_15", "--hz", "50", "--cycles", "1")
    assert done.returncode == ExitCode.UNSAFE, done.stderr
    assert "overlap" in done.stderr and "U2D2" not in done.stderr


def test_a_second_run_on_the_same_u2d2_is_refused_and_the_first_is_undisturbed(
    sim_bus: SimBus,
) -> None:
    with sim_bus("--ids", "2-18") as port:
        flags = ["--port", port, "--gait", "body30", "--hz", "50", "--duration", "60"]
        first = subprocess.Popen(
            [ROBOTCTL, "run", "--no-telemetry", *LATENCY, *flags],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert wait_until_open(first.pid, port, timeout_s=30), "the first run never opened"
            second = run("--port", port, "--gait", "body30", "--hz", "50", "--duration", "1")
            if first.poll() is not None:
                raise AssertionError(f"the first run ended early: {first.communicate()}")
            first.send_signal(signal.SIGINT)  # a normal end: ramp to rest, torque off
            out, err = first.communicate(timeout=60)
        finally:
            if first.poll() is None:
                first.kill()
    assert second.returncode == ExitCode.BUS, second.stderr
    assert "in use by another process" in second.stderr, second.stderr
    assert first.returncode == ExitCode.OK, out + err
    assert "stopped: SIGINT" in out, out


@pytest.mark.slow
def test_a_lossy_bus_at_200_hz_completes(sim_bus: SimBus) -> None:
    """1 % of replies lost: each costs what is left of its tick, never an overrun (before, a
    lost reply cost a whole reply timeout and this ended in "sustained overruns" within 2 s).
    Slow: a loaded machine overruns at 200 Hz on its own; tests/test_bus_faults.py checks the
    read budget itself."""
    with sim_bus("--ids", "2-18", "--drop-rate", "0.01", "--seed", "2") as port:
        done = run("--port", port, "--gait", "body60", "--hz", "200", "--duration", "4")
    assert done.returncode == ExitCode.OK, done.stdout + done.stderr


def test_record_must_name_a_directory(tmp_path: Path) -> None:
    afile = tmp_path / "a.txt"
    afile.write_text("x")
    cases = (("", "argument --record: is empty"), (str(afile), "is a file, not a directory"))
    for value, needle in cases:
        done = run("--sim", "--gait", "body30", "--cycles", "0.3", "--record", value)
        assert done.returncode == ExitCode.USAGE, (value, done.stderr)
        assert needle in done.stderr, done.stderr
