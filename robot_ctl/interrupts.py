"""Which signal interrupted a command, for its messages: Ctrl-C (SIGINT), or SIGTERM or SIGHUP,
which `robotctl` turns into the same KeyboardInterrupt (`robot_ctl.cli.main`)."""

from __future__ import annotations

import signal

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
