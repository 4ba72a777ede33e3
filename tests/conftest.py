"""Fixtures shared by the test files that run `robotctl` as a user does, in other processes."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

import pytest

from robot_ctl.control.realtime import CPU_LATENCY_DEVICE

# The suite starts robotctl processes (each with its sidecar and world) hundreds of times. Where
# the environment sets PYTHONDONTWRITEBYTECODE (this workplace's machines do) every one of them
# compiled each module from source, and each pytest worker rewrote every test module's
# asserts (11 s of collection against 3 s from the cache): the checkout's bytecode is cached.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

ROBOTCTL = str(Path(sys.executable).with_name("robotctl"))


@contextmanager
def _sim_bus_process(*flags: str) -> Iterator[str]:
    """A `robotctl sim bus` process (virtual U2D2 on a pty) for the block; yields its pty path."""
    server = subprocess.Popen(
        [ROBOTCTL, "sim", "bus", *flags],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert server.stdout is not None
        port = server.stdout.readline().strip()
        assert port.startswith("/dev/pts/"), port
        yield port
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture
def sim_bus() -> Callable[..., AbstractContextManager[str]]:
    """`with sim_bus("--ids", "2-18") as port:` runs `robotctl sim bus` with those flags."""
    return _sim_bus_process


@pytest.fixture
def latency_requests_open() -> Callable[[int], int]:
    """`latency_requests_open(pid)`: how many open files of process `pid` are the CPU wake-up
    latency device. The kernel's target is the least of all open requests, and with tests in
    parallel another process may hold one: a process's own request is its open file."""

    def count(pid: int) -> int:
        total = 0
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            with contextlib.suppress(OSError):
                total += os.readlink(fd) == CPU_LATENCY_DEVICE
        return total

    return count
