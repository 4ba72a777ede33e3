"""Which signal interrupted a command, for its messages: Ctrl-C (SIGINT), or SIGTERM or SIGHUP,
which `robotctl` turns into the same KeyboardInterrupt (`robot_ctl.cli.main`)."""

from __future__ import annotations

import signal
import time

_received: list[str] = []


def note_stop_signal(name: str) -> None:
    """Record that stop signal `name` (e.g. "SIGTERM") is about to raise KeyboardInterrupt."""
    _received.append(name)


def forget_stop_signals() -> None:
    """Clear the record (at the start of each `robotctl` command in one process)."""
    _received.clear()


def interrupt_cause() -> str:
    """What a KeyboardInterrupt came from: the last recorded stop signal, else "Ctrl-C"."""
    return _received[-1] if _received else "Ctrl-C"


def stop_signals() -> list[signal.Signals]:
    """The signals that ask a command to stop, as Ctrl-C does: SIGINT, SIGTERM and SIGHUP (a
    closed terminal or ssh session); SIGHUP only when it is not ignored, since under `nohup` the
    user asked for the command to outlive the terminal."""
    wanted = [signal.SIGINT, signal.SIGTERM]
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        wanted.append(signal.SIGHUP)
    return wanted


class StopFlag:
    """A stop that signal handlers ask for and a command's loop waits on, in place of a
    `threading.Event`: Event.set() takes the Event's lock, which the interrupted main thread
    may hold (inside its own wait, or inside the set() of the first of two signals, as a closed
    terminal sends SIGHUP twice), and then waits for it forever: a router hung so. Setting
    this is one store; waiting polls it."""

    POLL_S = 0.02  # how soon (s) a wait sees a stop asked from another thread or a handler

    def __init__(self) -> None:
        self._asked = False

    def set(self) -> None:
        """Ask for the stop (safe in a signal handler and from any thread)."""
        self._asked = True

    def is_set(self) -> bool:
        """Whether the stop was asked."""
        return self._asked

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait until the stop is asked or `timeout_s` seconds passed (None: no limit); returns
        whether it was asked."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._asked:
            left = self.POLL_S if deadline is None else deadline - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, self.POLL_S))
        return self._asked
