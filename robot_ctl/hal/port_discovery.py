"""`--port auto`: find the U2D2 (FTDI FT232H, USB 0403:6014) and check its latency timer.

The FTDI driver on Linux buffers received bytes for `latency_timer` ms (default 16) before handing
them to the host, which adds up to 16 ms to every servo reply. 1 ms is needed; this module reads
`/sys/bus/usb-serial/devices/<tty>/latency_timer` and returns a warning with the one-line fix.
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
from robot_ctl.hal.errors import PortGone

U2D2_VID = 0x0403
U2D2_PID = 0x6014
"""USB vendor and product id of the U2D2's FTDI FT232H."""
SYSFS_USB_SERIAL = Path("/sys/bus/usb-serial/devices")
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


def latency_warning(device: str, sysfs_root: Path = SYSFS_USB_SERIAL) -> str | None:
    """A warning with the one-line fix when `device`'s latency timer is above 1 ms, else None."""
    latency = read_latency_timer_ms(device, sysfs_root)
    if latency is None or latency <= WANTED_LATENCY_MS:
        return None
    tty = os.path.basename(os.path.realpath(device))
    path = sysfs_root / tty / "latency_timer"
    return (
        f"warning: FTDI latency timer of {device} is {latency} ms (wanted {WANTED_LATENCY_MS} ms); "
        f"every servo reply waits up to {latency} ms. fix: "
        f"echo {WANTED_LATENCY_MS} | sudo tee {path}"
    )


def _usb_id(port: PortRecord) -> str:
    if port.vid is None or port.pid is None:
        return "not USB"
    return f"{port.vid:04x}:{port.pid:04x}"


def _print_stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _system_ports() -> list[PortRecord]:
    from serial.tools import list_ports

    return list(list_ports.comports())


def resolve_port(
    spec: str,
    *,
    list_ports: Callable[[], Sequence[PortRecord]] = _system_ports,
    sysfs_root: Path = SYSFS_USB_SERIAL,
    warn: Callable[[str], None] = _print_stderr,
) -> str:
    """The serial path for a `--port` value: `auto` finds the U2D2, anything else is a path.

    Either way, on Linux, warns (through `warn`) when the FTDI latency timer is above 1 ms.
    """
    if not spec:
        raise UsageError("--port is empty", fix="pass --port PATH or --port auto")
    device = choose_u2d2(list_ports()) if spec == "auto" else spec
    message = latency_warning(device, sysfs_root)
    if message:
        warn(message)
    return device
