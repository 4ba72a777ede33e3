"""A disk that refuses the trial file, at the start or part way: exit 8, one clear line, nothing
recorded lost. The full disk is a file-size limit (RLIMIT_FSIZE: a write past it fails with
EFBIG, as one on a full disk fails with ENOSPC), so no root and no mount is needed."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

from children import bytecode_unwritten
from ports import free_udp_port

from robot_ctl.errors import ExitCode
from robot_ctl.record.info import trial_info
from robot_ctl.record.recover import recover_trial
from sim_backend.natnet_server import SimNatNetServer


def _limited(max_file_bytes: int):  # type: ignore[no-untyped-def]
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # then the write fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_file_bytes, max_file_bytes))

    return limit


def robotctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "robot_ctl.cli", *args]


def test_a_trial_file_the_disk_refuses_at_the_start_is_exit_8_and_leaves_no_file(
    tmp_path: Path,
) -> None:
    out = tmp_path / "trials"
    proc = subprocess.run(
        robotctl("run", "--sim", "--gait", "body60", "--hz", "50", "--cycles", "0.5",
                 "--no-telemetry", "--record", str(out)),
        capture_output=True, text=True, timeout=120, preexec_fn=_limited(2048),
        env=bytecode_unwritten(),
    )  # fmt: skip
    assert proc.returncode == ExitCode.DATA, proc.stderr
    assert "cannot write trial file" in proc.stderr and "free disk space" in proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert "ramp" not in proc.stdout  # refused before anything moved
    assert list(out.glob("*.mcap")) == []


def test_mocap_record_stops_at_a_write_failure_says_so_and_keeps_what_it_wrote(
    tmp_path: Path,
) -> None:
    data_port = free_udp_port()
    out = tmp_path / "mocap.mcap"
    with SimNatNetServer(fps=360, command_port=0, data_port=data_port) as server:
        start = time.monotonic()
        proc = subprocess.run(
            robotctl("mocap", "record", "--server", "127.0.0.1",
                     "--command-port", str(server.command_port), "--data-port", str(data_port),
                     "--duration", "60", "--out", str(out)),
            capture_output=True, text=True, timeout=120, preexec_fn=_limited(400_000),
            env={**bytecode_unwritten(), "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        took = time.monotonic() - start
    assert proc.returncode == ExitCode.DATA, proc.stderr
    assert f"the recorder failed writing {out}" in proc.stderr
    assert "robotctl recover" in proc.stderr and "Traceback" not in proc.stderr
    assert took < 30, f"kept going for {took:.0f} s after the disk refused the file"
    fixed = tmp_path / "fixed.mcap"
    report = recover_trial(out, fixed)
    assert report.messages_by_topic.get("/mocap", 0) > 100
    # The server's NatNet version is written when it is known, not at the end: a file cut off
    # before its end still says how to parse its /mocap/raw datagrams.
    server_info = trial_info(fixed)["other_metadata"]["natnet_server"]
    assert server_info["natnet_version"].startswith("4.1"), server_info


def test_output_a_full_disk_refuses_is_exit_8_with_one_line_not_a_traceback() -> None:
    """audit18_model 3: `gait show ... > /dev/full` (and model step, model sweep) ended in a
    Python traceback, exit 1."""
    with open("/dev/full", "w") as full:
        done = subprocess.run(
            [sys.executable, "-m", "robot_ctl.cli", "gait", "show", "body60", "--modules", "6"],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    assert done.returncode == ExitCode.DATA, done.stderr
    assert "Traceback" not in done.stderr
    assert "cannot write the output (No space left on device)" in done.stderr, done.stderr
    assert "fix:" in done.stderr


def test_an_io_error_that_is_not_stdouts_is_not_blamed_on_the_disk(monkeypatch) -> None:
    """review18 6: an EIO read error (a failing disk, a pty gone) was reported as "cannot write
    the output ... free disk space"; it is not stdout's and goes on as the error it is."""
    import errno

    import pytest

    from robot_ctl.cli import analyze as analyze_cli
    from robot_ctl.cli import main

    def fails_reading(args):  # type: ignore[no-untyped-def]
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(analyze_cli, "run_analyze", fails_reading)
    with pytest.raises(OSError) as caught:
        main(["analyze", "x.mcap"])
    assert caught.value.errno == errno.EIO
