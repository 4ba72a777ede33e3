"""`--port auto`: find the U2D2 (FTDI FT232H, USB 0403:6014) and check its latency timer.

The FTDI driver on Linux buffers received bytes for `latency_timer` ms (default 16) before handing
them to the host, which adds up to 16 ms to every servo reply. 1 ms is needed; this module reads
`/sys/bus/usb-serial/devices/<tty>/latency_timer`: the reply deadlines then allow for it (or
`run` refuses), with a warning and the fix.
The pure functions take their inputs (port records, sysfs root) as arguments so they test without
hardware.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Protocol

from robot_ctl.errors import UsageError
from robot_ctl.hal.errors import BusError, PortGone

U2D2_VID = 0x0403
U2D2_PID = 0x6014
"""USB vendor and product id of the U2D2's FTDI FT232H."""
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")
SYSFS_TTY_CLASS = Path("/sys/class/tty")
"""Where sysfs lists each tty; `<tty>/device/subsystem` tells a USB adapter from a built-in port."""
USB_SUBSYSTEMS = ("usb", "usb-serial")  # cdc_acm (ttyACM*) is on "usb", FTDI on "usb-serial"
WANTED_LATENCY_MS = 1


class PortRecord(Protocol):
    """The fields of `serial.tools.list_ports_common.ListPortInfo` this module reads."""

    device: str
    vid: int | None
    pid: int | None
    description: str
    serial_number: str | None


def matching_ports(
    ports: Iterable[PortRecord], vid: int = U2D2_VID, pid: int = U2D2_PID
) -> list[PortRecord]:
    """The ports whose USB VID:PID equals `vid`:`pid`, sorted by device path."""
    return sorted((p for p in ports if p.vid == vid and p.pid == pid), key=lambda p: p.device)


def choose_u2d2(ports: Sequence[PortRecord]) -> str:
    """The device path of the single U2D2 among `ports`.

    Raises PortGone when none is plugged in, UsageError when several are (naming them).
    """
    found = matching_ports(ports)
    if not found:
        seen = ", ".join(f"{p.device} ({_usb_id(p)})" for p in ports) or "none"
        raise PortGone(
            f"no U2D2 (USB {U2D2_VID:04x}:{U2D2_PID:04x}) found; serial ports seen: {seen}",
            fix="plug in the U2D2 (check `lsusb` lists 0403:6014) or pass --port PATH",
        )
    if len(found) > 1:
        names = ", ".join(f"{p.device} (serial {p.serial_number or '?'})" for p in found)
        raise UsageError(
            f"several U2D2s found: {names}",
            fix="pass the one to use with --port PATH (e.g. a /dev/serial/by-id/ path)",
        )
    return found[0].device


def read_latency_timer_ms(device: str, sysfs_root: Path = SYSFS_USB_SERIAL) -> int | None:
    """The FTDI latency timer (ms) of serial `device`, or None where sysfs does not have it.

    `device` may be `/dev/ttyUSB0` or a symlink to it (`/dev/serial/by-id/...`).
    """
    tty = os.path.basename(os.path.realpath(device))
    try:
        text = (sysfs_root / tty / "latency_timer").read_text(encoding="ascii")
    except OSError:
        return None
    try:
        return int(text.strip())
    except ValueError:
        return None


def _print_stderr(message: str) -> None:
    print(message, file=sys.stderr)


_WARNED: set[str] = set()


def _warn_once(warn: Callable[[str], None], message: str) -> None:
    """`warn(message)` the first time this process meets `message` (a command opens its bus
    once per baud rate)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warn(message)


def latency_fix(device: str, sysfs_root: Path | None = None) -> str:
    """The commands that set `device`'s FTDI latency timer to 1 ms, now and for good."""
    tty = os.path.basename(os.path.realpath(device))
    path = (sysfs_root or SYSFS_USB_SERIAL) / tty / "latency_timer"
    return (
        f"echo {WANTED_LATENCY_MS} | sudo tee {path} (lost when the U2D2 is plugged in again: "
        f"the udev rule in the README's Servo bus section keeps it)"
    )


READ_SLACK_MS = 3.0
"""A servo read takes the adapter's latency plus up to this (wire, return delay, the host)."""
LOOP_RATES_HZ = (1000, 500, 200, 100, 50, 25, 20, 10, 5, 2, 1)


def highest_rate_for_latency(latency_ms: float) -> int:
    """The highest of the usual loop rates (Hz) whose tick (1/rate) holds a servo read through
    an adapter that holds replies up to `latency_ms`."""
    return next(
        (hz for hz in LOOP_RATES_HZ if 1000.0 / hz >= latency_ms + READ_SLACK_MS), LOOP_RATES_HZ[-1]
    )


def bus_latency_ms(
    device: str,
    requested_ms: float,
    *,
    loop_hz: float | None,
    sysfs_root: Path | None = None,
    warn: Callable[[str], None] = _print_stderr,
) -> float:
    """The USB latency (ms) the reply deadlines of `device` must allow for: `requested_ms`
    (`--latency-ms`), or the FTDI latency timer read from sysfs when that is longer, since
    every reply is then held that long and would otherwise be taken for a lost servo.

    For a control loop at `loop_hz` (`run`; None for the other commands) a timer above
    `requested_ms`, or one whose held replies do not fit in a tick, raises BusError instead,
    before anything moves. Warns (through `warn`) whenever the timer is above 1 ms. Where sysfs
    has no timer (a pty, not an FTDI device) returns `requested_ms`.
    """
    measured = read_latency_timer_ms(device, sysfs_root or SYSFS_USB_SERIAL)
    if measured is None or measured <= WANTED_LATENCY_MS:
        return requested_ms
    fix = latency_fix(device, sysfs_root)
    fitting_hz = highest_rate_for_latency(measured)
    if loop_hz is not None and (measured > requested_ms or loop_hz > fitting_hz):
        raise BusError(
            f"the FTDI latency timer of {device} is {measured} ms: the USB adapter holds every "
            f"servo reply up to {measured} ms, "
            + (
                f"longer than --latency-ms {requested_ms:g} allows, so healthy servos would look "
                "lost"
                if measured > requested_ms
                else f"so the servos cannot be read back within a {loop_hz:g} Hz tick"
            ),
            fix=f"{fix}; or run with it: --latency-ms {measured} --hz {fitting_hz} (at most)",
        )
    _warn_once(
        warn,
        f"warning: the FTDI latency timer of {device} is {measured} ms (wanted "
        f"{WANTED_LATENCY_MS} ms): robotctl waits up to {max(measured, requested_ms):g} ms for "
        f"each servo reply. fix: {fix}",
    )
    return max(float(measured), requested_ms)


def is_non_usb_serial_port(device: str, sysfs_root: Path | None = None) -> bool:
    """True when sysfs shows `device` as a serial port of this computer that is not on USB (a
    built-in UART such as /dev/ttyS0: no U2D2 can be behind it); False for USB adapters, ptys
    and anything sysfs does not describe."""
    tty = os.path.basename(os.path.realpath(device))
    subsystem = (sysfs_root or SYSFS_TTY_CLASS) / tty / "device" / "subsystem"
    try:
        name = os.path.basename(os.path.realpath(subsystem, strict=True))
    except OSError:
        return False
    return name not in USB_SUBSYSTEMS


def not_usb_fix(device: str, sysfs_root: Path | None = None) -> str:
    """The first words of a fix for a bus where nothing answers when `device` is not a USB
    adapter ("" when it is one, or sysfs cannot tell)."""
    if not is_non_usb_serial_port(device, sysfs_root):
        return ""
    return (
        f"{device} is not a USB adapter (no U2D2, USB {U2D2_VID:04x}:{U2D2_PID:04x}, is behind "
        "it: sysfs lists it as a built-in serial port): pass the U2D2's port (e.g. "
        "/dev/ttyUSB0) or --port auto; "
    )


def _usb_id(port: PortRecord) -> str:
    if port.vid is None or port.pid is None:
        return "not USB"
    return f"{port.vid:04x}:{port.pid:04x}"


def _system_ports() -> list[PortRecord]:
    from serial.tools import list_ports

    return list(list_ports.comports())


def resolve_port(
    spec: str,
    *,
    list_ports: Callable[[], Sequence[PortRecord]] = _system_ports,
) -> str:
    """The serial path for a `--port` value: `auto` finds the U2D2, anything else is a path
    (then `bus_latency_ms` gives the latency its replies need)."""
    if not spec:
        raise UsageError("--port is empty", fix="pass --port PATH or --port auto")
    return choose_u2d2(list_ports()) if spec == "auto" else spec
