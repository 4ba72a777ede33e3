"""User-facing error types and the process exit codes they map to.

Every error a user can cause or meet (bad config, bad flag, bus fault, servo alarm) is raised as a
subclass of `RobotCtlError`; the CLI prints `message` and `fix` and exits with `exit_code`.
"""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit codes of `robotctl`: one per failure class, so scripts can branch on them."""

    OK = 0
    INTERNAL = 1
    USAGE = 2  # bad command-line flag or value
    CONFIG = 3  # invalid robot/firmware/gait config, or bus does not match the config
    UNSAFE = 4  # gait refused by the safety checks
    BUS = 5  # bus fault: timeouts, corrupt packets, port gone
    ALARM = 6  # a servo raised an alarm (overload, overheating, voltage, ...)
    OVERRUN = 7  # scheduler overran past its threshold
    DATA = 8  # bad input file (trial, capture, packet dump)
    MOCAP = 9  # the mocap (NatNet) server cannot be reached or does not answer
    INTERRUPTED = 130  # Ctrl-C ended a command before its work was done (128 + SIGINT)


class RobotCtlError(Exception):
    """Base of every error shown to a user: what went wrong and how to fix it."""

    exit_code: ExitCode = ExitCode.INTERNAL

    def __init__(self, message: str, fix: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.fix = fix

    def __str__(self) -> str:
        return f"{self.message}\n  fix: {self.fix}" if self.fix else self.message


class UsageError(RobotCtlError):
    """A command-line flag or value is wrong."""

    exit_code = ExitCode.USAGE


class ConfigError(RobotCtlError):
    """A config file (robot, firmware, gait) is invalid; message names file, key path and value."""

    exit_code = ExitCode.CONFIG


class UnsafeGaitError(RobotCtlError):
    """A gait would break a joint limit or the self-collision envelope."""

    exit_code = ExitCode.UNSAFE


class Interrupted(RobotCtlError):
    """Ctrl-C (or SIGTERM, SIGHUP) cut a command short; the message says where it left things."""

    exit_code = ExitCode.INTERRUPTED


class DataError(RobotCtlError):
    """An input data file (trial MCAP, capture) is unreadable or inconsistent."""

    exit_code = ExitCode.DATA
