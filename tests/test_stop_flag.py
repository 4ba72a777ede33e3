"""Stop signals set a lock-free flag (review29D 5): `router`, `monitor`, `sim bus`, `sim mocap`
and `mocap record` had set a `threading.Event` in their signal handlers. Event.set() takes the
Event's lock; a handler that runs while the main thread holds it (inside its own wait, or
inside the set() of an earlier signal: a closed terminal sends SIGHUP twice) waits for it
forever. A router hung so on near-simultaneous SIGINTs and ignored every later signal (gdb:
the main thread in a lock acquire inside the handler). With an Event in place of the flag,
the script below hung in 2 of 5 runs here."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ports import free_port

ROBOTCTL = str(Path(sys.executable).with_name("robotctl"))

# The main thread waits on the flag and clears it again and again while SIGHUPs rain on it.
BOMBARDED = """
import signal, sys, time
from robot_ctl.interrupts import StopFlag
flag = StopFlag()
signal.signal(signal.SIGHUP, lambda *_: flag.set())
print("ready", flush=True)
end = time.monotonic() + 1.5
seen = 0
while time.monotonic() < end:
    seen += flag.wait(0.0)
    flag._asked = False
print("done", seen, flush=True)
"""


def _rain_sighup(pid: int, seconds: float) -> int:
    """Send `pid` SIGHUP as fast as this process can for `seconds`; how many were sent."""
    sent = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            os.kill(pid, signal.SIGHUP)
        except ProcessLookupError:
            break
        sent += 1
    return sent


def test_a_flag_set_by_signal_handlers_never_hangs_its_waiting_thread() -> None:
    for _ in range(3):
        proc = subprocess.Popen(
            [sys.executable, "-c", BOMBARDED], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout is not None and proc.stdout.readline() == "ready\n"
        assert _rain_sighup(proc.pid, 1.0) > 1000
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0 and out.startswith("done "), out
        assert int(out.split()[1]) > 0, "the handler's set() was seen"


def test_a_flag_wait_returns_when_set_or_when_its_time_is_up() -> None:
    from robot_ctl.interrupts import StopFlag

    flag = StopFlag()
    begun = time.monotonic()
    assert flag.wait(0.1) is False and 0.09 <= time.monotonic() - begun < 1.0
    signal.signal(signal.SIGUSR1, lambda *_: flag.set())
    try:
        signal.setitimer(signal.ITIMER_REAL, 0)  # nothing else pending
        begun = time.monotonic()
        os.kill(os.getpid(), signal.SIGUSR1)
        assert flag.wait(5.0) is True and time.monotonic() - begun < 1.0
    finally:
        signal.signal(signal.SIGUSR1, signal.SIG_DFL)
    assert flag.is_set() and flag.wait() is True


def test_a_router_hung_up_twice_stops_and_exits_0() -> None:
    """A closed terminal's two SIGHUPs, back to back (the case of the hang)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [ROBOTCTL, "router", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert router.stdout is not None
        assert "robotctl router: listening on" in router.stdout.readline()
        os.kill(router.pid, signal.SIGHUP)
        os.kill(router.pid, signal.SIGHUP)
        out, err = router.communicate(timeout=30)
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()
    assert router.returncode == 0, err
    assert "robotctl router: stopped" in out
