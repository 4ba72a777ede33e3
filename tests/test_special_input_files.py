"""A FIFO (named pipe) nobody writes to, given where robotctl reads a file, makes
the command wait for ever: `open()` of a FIFO blocks until a writer comes. It is no trial file
and no config: the README's contract is a clear error and the documented exit code (8 for a
trial file, as for a directory: "is a directory, not a trial file"; 3 for a robot, gait or world
config, as for a directory: "is a directory, not a ... file"). `robotctl run --sim --robot FIFO`
waits the same way (before anything moves). Each case here is killed after 3.5 s.

Reproduction: `mkfifo x.mcap; robotctl info x.mcap` (never returns; same for `analyze`,
`recover`, `config check x.yaml`, `gait show x.yaml -n 6`, `analyze T.mcap --robot x.yaml`,
`sim mocap --world x.yaml`, `sim mocap --field x.csv`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_port, free_udp_port

CASES = {
    "info": (["info", "{fifo}.mcap"], 8),
    "analyze": (["analyze", "{fifo}.mcap", "--no-plots", "--out", "{tmp}/o"], 8),
    "recover": (["recover", "{fifo}.mcap", "{tmp}/fixed.mcap"], 8),
    "config check": (["config", "check", "{fifo}.yaml"], 3),
    "gait show": (["gait", "show", "{fifo}.yaml", "--modules", "6"], 3),
    "sim mocap --world": (
        [
            "sim",
            "mocap",
            "--world",
            "{fifo}.yaml",
            "--duration",
            "0.3",
            "--command-port",
            "{udp1}",
            "--data-port",
            "{udp2}",
        ],
        3,
    ),
    "sim mocap --field": (
        [
            "sim",
            "mocap",
            "--field",
            "{fifo}.csv",
            "--duration",
            "0.3",
            "--command-port",
            "{udp1}",
            "--data-port",
            "{udp2}",
        ],
        3,
    ),
    "router --auth": (
        ["router", "--auth", "{fifo}.txt", "--zenoh-listen", "tcp/127.0.0.1:{tcp}"],
        3,
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_fifo_given_as_an_input_file_is_refused_not_waited_on(tmp_path: Path, case: str) -> None:
    argv, expected = CASES[case]
    fifo = tmp_path / "x"
    for suffix in (".mcap", ".yaml", ".csv", ".txt"):
        os.mkfifo(f"{fifo}{suffix}")
    ports = {"udp1": free_udp_port(), "udp2": free_udp_port(), "tcp": free_port()}
    argv = [a.format(fifo=fifo, tmp=tmp_path, **ports) for a in argv]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    try:
        done = subprocess.run(
            [sys.executable, "-m", "robot_ctl", *argv],
            capture_output=True,
            text=True,
            timeout=3.5,
            cwd=tmp_path,
            env=env,
        )
    except subprocess.TimeoutExpired:
        pytest.fail(f"robotctl {case} with a FIFO for its file still waits after 3.5 s")
    assert "Traceback" not in done.stderr
    assert done.returncode == expected, done.stderr
    assert "x." in done.stderr
