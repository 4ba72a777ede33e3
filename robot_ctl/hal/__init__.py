"""Hardware abstraction: the `ServoBus` interface, typed errors, the AX-12A control table."""

from __future__ import annotations

from robot_ctl.hal.bus import PingInfo, ReadResult, ServoBus, ServoState
from robot_ctl.hal.errors import (
    AlarmBits,
    BusError,
    BusTimeout,
    CorruptPacket,
    LateReply,
    PingOnly,
    PortGone,
    ServoAlarm,
    decode_alarm_bits,
)

__all__ = [
    "AlarmBits",
    "BusError",
    "BusTimeout",
    "CorruptPacket",
    "LateReply",
    "PingInfo",
    "PingOnly",
    "PortGone",
    "ReadResult",
    "ServoAlarm",
    "ServoBus",
    "ServoState",
    "decode_alarm_bits",
]
