"""The AX-12A control table as data (ROBOTIS e-manual, AX-12A, Protocol 1.0)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

AX12A_MODEL_NUMBER = 12
BROADCAST_ID = 254
MAX_ID = 253


@dataclass(frozen=True)
class ControlItem:
    """One control-table entry: address, size in bytes, memory area, access and value range."""

    name: str
    address: int
    size: Literal[1, 2]
    area: Literal["EEPROM", "RAM"]
    access: Literal["R", "RW"]
    default: int | None
    min: int
    max: int


def _item(
    name: str,
    address: int,
    size: Literal[1, 2],
    access: Literal["R", "RW"],
    default: int | None,
    lo: int,
    hi: int,
) -> ControlItem:
    area: Literal["EEPROM", "RAM"] = "EEPROM" if address < 24 else "RAM"
    return ControlItem(name, address, size, area, access, default, lo, hi)


_ITEMS: tuple[ControlItem, ...] = (
    _item("model_number", 0, 2, "R", AX12A_MODEL_NUMBER, 0, 65535),
    _item("firmware_version", 2, 1, "R", None, 0, 255),
    _item("id", 3, 1, "RW", 1, 0, 253),
    _item("baud_rate", 4, 1, "RW", 1, 0, 254),
    _item("return_delay_time", 5, 1, "RW", 250, 0, 254),
    _item("cw_angle_limit", 6, 2, "RW", 0, 0, 1023),
    _item("ccw_angle_limit", 8, 2, "RW", 1023, 0, 1023),
    _item("temperature_limit", 11, 1, "RW", 70, 0, 100),
    _item("min_voltage_limit", 12, 1, "RW", 60, 50, 160),
    _item("max_voltage_limit", 13, 1, "RW", 140, 50, 160),
    _item("max_torque", 14, 2, "RW", 1023, 0, 1023),
    _item("status_return_level", 16, 1, "RW", 2, 0, 2),
    _item("alarm_led", 17, 1, "RW", 36, 0, 127),
    _item("shutdown", 18, 1, "RW", 36, 0, 127),
    _item("torque_enable", 24, 1, "RW", 0, 0, 1),
    _item("led", 25, 1, "RW", 0, 0, 1),
    _item("cw_compliance_margin", 26, 1, "RW", 1, 0, 255),
    _item("ccw_compliance_margin", 27, 1, "RW", 1, 0, 255),
    _item("cw_compliance_slope", 28, 1, "RW", 32, 0, 254),
    _item("ccw_compliance_slope", 29, 1, "RW", 32, 0, 254),
    _item("goal_position", 30, 2, "RW", None, 0, 1023),
    _item("moving_speed", 32, 2, "RW", 0, 0, 2047),
    _item("torque_limit", 34, 2, "RW", None, 0, 1023),
    _item("present_position", 36, 2, "R", None, 0, 1023),
    _item("present_speed", 38, 2, "R", 0, 0, 2047),
    _item("present_load", 40, 2, "R", 0, 0, 2047),
    _item("present_voltage", 42, 1, "R", None, 0, 255),
    _item("present_temperature", 43, 1, "R", None, 0, 255),
    _item("registered", 44, 1, "R", 0, 0, 1),
    _item("moving", 46, 1, "R", 0, 0, 1),
    _item("lock", 47, 1, "RW", 0, 0, 1),
    _item("punch", 48, 2, "RW", 32, 32, 1023),  # e-manual: 0x20..0x3FF
)

CONTROL_TABLE: dict[str, ControlItem] = {item.name: item for item in _ITEMS}
"""AX-12A control table by item name."""

MEMORY_SIZE = 50
"""Bytes of control-table memory (addresses 0..49); reads past the last item return 0."""

# Protocol 1.0 baud-rate register: baud = 2_000_000 / (value + 1).
BAUD_RATES: dict[int, int] = {1: 1_000_000, 3: 500_000, 4: 400_000, 7: 250_000, 9: 200_000,
                              16: 115_200, 34: 57_600, 103: 19_200, 207: 9_600}  # fmt: skip


def item(name: str) -> ControlItem:
    """The control-table item called `name`; raises KeyError naming the known items."""
    try:
        return CONTROL_TABLE[name]
    except KeyError:
        known = ", ".join(CONTROL_TABLE)
        raise KeyError(
            f"unknown AX-12A control-table item {name!r}; known items: {known}"
        ) from None
