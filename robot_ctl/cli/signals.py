"""The signals that ask a robotctl command to stop, as Ctrl-C does."""

from __future__ import annotations

import signal


def stop_signals() -> list[signal.Signals]:
    """SIGINT, SIGTERM and SIGHUP (a closed terminal or ssh session); SIGHUP only when it is not
    ignored, since under `nohup` the user asked for the command to outlive the terminal."""
    wanted = [signal.SIGINT, signal.SIGTERM]
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        wanted.append(signal.SIGHUP)
    return wanted
