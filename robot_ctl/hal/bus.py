"""The `ServoBus` interface shared by the real U2D2 driver and the loopback simulated driver."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import TypeVar, cast

from robot_ctl.hal.errors import (
    NOT_EXECUTED_BITS,
    BusError,
    BusTimeout,
    CorruptPacket,
    PortGone,
    ServoAlarm,
    TorqueFailed,
)


@dataclass(frozen=True)
class PingInfo:
    """What a servo says about itself: id, model number (12 for AX-12A) and firmware version
    (None when the servo answered but its firmware reads were lost)."""

    id: int
    model: int
    firmware: int | None


@dataclass(frozen=True)
class ServoState:
    """One servo's readback, in SI units (rad, rad/s, V, °C); `position_ticks` kept for logs.

    `torque_limit` is the Torque Limit register (0..1023), kept raw:
    it is compared with the servo's Max Torque to tell a power-on reset (the two equal) and an
    alarm shutdown (0) apart from the value the trial set.
    """

    id: int
    position_rad: float
    position_ticks: int
    speed_rad_s: float
    load: float  # signed fraction of max torque, -1..1, positive counter-clockwise
    voltage_v: float
    temperature_c: float
    moving: bool
    torque_limit: int
    error_byte: int = 0  # the status packet's error bits; non-zero means an alarm


@dataclass
class ReadResult:
    """Result of `read_states`: what was read, which ids failed and why, which were not reached."""

    states: dict[int, ServoState] = field(default_factory=dict)
    failed: dict[int, BusError] = field(default_factory=dict)
    skipped: list[int] = field(default_factory=list)  # not attempted: the time budget ran out


class ServoBus(ABC):
    """A Dynamixel Protocol 1.0 bus of AX-12A servos.

    Every method raises a `BusError` subclass on failure (`BusTimeout`, `CorruptPacket`,
    `ServoAlarm`, `PortGone`); none fails silently. Values are raw control-table units at this
    interface except where the method says otherwise; SI conversion lives in `robot_ctl.hal.units`.
    """

    @abstractmethod
    def open(self) -> None:
        """Open the port (raises PortGone if it cannot be opened)."""

    @abstractmethod
    def close(self) -> None:
        """Close the port; safe to call twice."""

    def __enter__(self) -> ServoBus:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @abstractmethod
    def ping(self, servo_id: int) -> PingInfo:
        """Ping one servo; returns its model and firmware, raises BusTimeout if absent."""

    def scan(self, ids: Iterable[int] = range(254)) -> list[PingInfo]:
        """Ping each id in `ids` and return the servos that answered, in id order."""
        found: list[PingInfo] = []
        for servo_id in ids:
            try:
                found.append(self.ping(servo_id))
            except BusTimeout:
                continue
        return found

    @abstractmethod
    def read(self, servo_id: int, item: str) -> int:
        """Read one control-table item (by name, raw units) from one servo."""

    @abstractmethod
    def write(self, servo_id: int, item: str, value: int) -> None:
        """Write one control-table item (by name, raw units) and wait for the status reply."""

    @abstractmethod
    def write_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None = None
    ) -> None:
        """Send goal positions (ticks 0..1023), optionally with moving speeds, as ONE SYNC_WRITE."""

    @abstractmethod
    def read_states(self, ids: Sequence[int], budget_s: float | None = None) -> ReadResult:
        """Read Torque Limit, position, speed, load, voltage, temperature and moving from each
        id in turn.

        The call returns within `budget_s` seconds (None: no limit): a driver with wire timing
        starts a read only when a normal reply fits in what is left and stops waiting for a
        lost one when the budget ends. Ids not reached are listed in `skipped`. A servo that
        fails goes into `failed` and the others are still read.
        """

    @abstractmethod
    def set_torque(self, ids: Sequence[int], enabled: bool) -> None:
        """Enable or disable torque on every id, also past ids that fail (`write_torque_each`);
        then raises TorqueFailed naming each that failed (PortGone at once if the port is gone).
        """


TORQUE_WRITE_ATTEMPTS = 3  # tries per servo before a Torque Enable write counts as failed


_T = TypeVar("_T")
EXCHANGE_ATTEMPTS = 3
"""Tries of one exchange before a servo counts as silent or garbled (a lost reply is noise)."""


def retrying(exchange: Callable[[], _T], attempts: int = EXCHANGE_ATTEMPTS) -> _T:
    """`exchange()`, tried up to `attempts` times while it times out or gets a corrupt reply
    (only for exchanges that are safe to repeat: reads, and writes of the same value)."""
    for attempt in range(attempts):
        try:
            return exchange()
        except (BusTimeout, CorruptPacket):
            if attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


def despite_standing_alarm(exchange: Callable[[], _T]) -> _T:
    """`retrying(exchange)`, taking a reply whose error bits report only a standing condition
    (input voltage, overheating, overload: the servo carried the instruction out) as the answer.
    Those alarms must not stop the reads and writes that clear them: a min_voltage_limit above
    the supply raised the alarm that refused the write fixing it (audit18_servos 3)."""
    try:
        return retrying(exchange)
    except ServoAlarm as err:
        if err.error_byte & NOT_EXECUTED_BITS or err.value is None:
            raise
        return cast(_T, err.value)


def write_torque_each(
    write: Callable[[int, str, int], None], ids: Sequence[int], enabled: bool
) -> None:
    """Write Torque Enable (1 or 0) to every id with `write(id, item, value)`, continuing past
    servos that fail, so that one dead or alarmed servo never leaves the others energised. A
    servo whose reply is lost or garbled is asked again, up to TORQUE_WRITE_ATTEMPTS times.

    A reply with alarm bits counts as written when turning torque off (the servo carried the
    write out and reports a standing overload or heat), unless its bits say it refused the
    instruction. Raises TorqueFailed for the ids that failed; PortGone as soon as the port is gone.
    """
    failed: dict[int, BusError] = {}
    for servo_id in ids:
        for attempt in range(TORQUE_WRITE_ATTEMPTS):
            try:
                write(servo_id, "torque_enable", 1 if enabled else 0)
            except PortGone:
                raise
            except ServoAlarm as err:
                if enabled or err.error_byte & NOT_EXECUTED_BITS:
                    failed[servo_id] = err
            except BusError as err:  # a lost or garbled reply: the write is safe to repeat
                if attempt + 1 < TORQUE_WRITE_ATTEMPTS:
                    continue
                failed[servo_id] = err
            break
    if failed:
        raise TorqueFailed(enabled, failed)
