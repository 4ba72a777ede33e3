"""Fault injection shared by the virtual U2D2 and the loopback driver (thread-safe).

Faults act on status packets (replies): drop, corrupt one byte so the checksum fails, delay, add
error bits; and on instructions: damaged on the way, so the servo finds their checksum wrong,
does not carry them out and answers with the checksum error bit. Counted faults (`count`
packets, optionally of one servo) are consumed in the order they were added; random rates apply
to every reply. `unplug()` tells every listener (the virtual U2D2 closes its pty; the loopback
driver raises PortGone on every call) until `clear()`.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable
from contextlib import suppress
from dataclasses import dataclass


@dataclass(frozen=True)
class ReplyFault:
    """What happens to one status packet: dropped, corrupted, delayed (s), extra error bits."""

    drop: bool = False
    corrupt: bool = False
    delay_s: float = 0.0
    error_bits: int = 0


NO_FAULT = ReplyFault()


@dataclass
class _Counted:
    remaining: int
    servo_id: int | None
    delay_s: float = 0.0
    skip: int = 0  # matching replies to let through before the fault starts
    instruction: int | None = None  # only instructions of this code (damaged instructions)

    def matches(self, servo_id: int) -> bool:
        return self.remaining > 0 and (self.servo_id is None or self.servo_id == servo_id)


def _check_count(count: int) -> None:
    if count < 1:
        raise ValueError(f"fault count must be at least 1, got {count}")


class FaultInjector:
    """Scriptable reply faults; `reply_fault(servo_id)` decides (and consumes) per reply."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._drops: list[_Counted] = []
        self._corrupts: list[_Counted] = []
        self._delays: list[_Counted] = []
        self._damaged: list[_Counted] = []
        self._error_bits: dict[int, int] = {}
        self._drop_rate = 0.0
        self._corrupt_rate = 0.0
        self._rng = random.Random(0)
        self._unplugged = False
        self._listeners: list[Callable[[], None]] = []
        self._active = False

    # ----------------------------------------------------------------- scripting
    def drop_replies(self, count: int = 1, servo_id: int | None = None, after: int = 0) -> None:
        """Drop `count` replies (of `servo_id`, or of any servo when None), after letting the
        next `after` of them through."""
        _check_count(count)
        if after < 0:
            raise ValueError(f"after must be >= 0, got {after}")
        with self._lock:
            self._drops.append(_Counted(count, servo_id, skip=after))
            self._active = True

    def corrupt_replies(self, count: int = 1, servo_id: int | None = None) -> None:
        """Corrupt one byte (the checksum) of the next `count` replies so their checksum fails."""
        _check_count(count)
        with self._lock:
            self._corrupts.append(_Counted(count, servo_id))
            self._active = True

    def damage_instructions(
        self, count: int = 1, servo_id: int | None = None, instruction: int | None = None
    ) -> None:
        """Damage the next `count` instructions addressed to `servo_id` (any servo when None),
        of one instruction code when given (e.g. WRITE), on the way, as a noisy cable does: the
        servo finds their checksum wrong. A damaged broadcast (a SYNC_WRITE; `servo_id` None or
        254) is dropped by every servo, without a reply."""
        _check_count(count)
        with self._lock:
            self._damaged.append(_Counted(count, servo_id, instruction=instruction))
            self._active = True

    def instruction_damaged(self, servo_id: int, instruction: int) -> bool:
        """True (consuming a counted fault) when the instruction (code `instruction`) now
        reaching `servo_id` was damaged on the way."""
        if not self._active:
            return False
        with self._lock:
            rules = [r for r in self._damaged if r.instruction in (None, instruction)]
            rule = _consume(rules, servo_id)
            if rule is not None and rule.remaining == 0:
                self._damaged.remove(rule)
            return rule is not None

    def delay_replies(self, seconds: float, count: int = 1, servo_id: int | None = None) -> None:
        """Delay the next `count` replies by `seconds` (on top of any wire timing)."""
        _check_count(count)
        if seconds < 0:
            raise ValueError(f"delay must be >= 0 s, got {seconds}")
        with self._lock:
            self._delays.append(_Counted(count, servo_id, seconds))
            self._active = True

    def set_error_bits(self, servo_id: int, error_byte: int) -> None:
        """OR `error_byte` into every status packet of `servo_id` until `clear()`."""
        if not 0 <= error_byte <= 0x7F:
            raise ValueError(f"error byte 0x{error_byte:X} outside 0x00..0x7F")
        with self._lock:
            self._error_bits[servo_id] = error_byte
            self._active = True

    def set_rates(self, drop: float = 0.0, corrupt: float = 0.0, seed: int | None = None) -> None:
        """Drop / corrupt each reply at random with these probabilities (0..1), seeded."""
        for name, p in (("drop", drop), ("corrupt", corrupt)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} rate {p} outside 0..1")
        with self._lock:
            self._drop_rate, self._corrupt_rate = drop, corrupt
            self._rng = random.Random(seed)
            self._active = True

    def unplug(self) -> None:
        """Simulate pulling the USB cable: listeners close the port; calls raise PortGone."""
        with self._lock:
            self._unplugged = True
            listeners = list(self._listeners)
        for listener in listeners:
            listener()

    def clear(self) -> None:
        """Remove every fault (and the unplugged state of the loopback driver)."""
        with self._lock:
            self._drops.clear()
            self._corrupts.clear()
            self._delays.clear()
            self._damaged.clear()
            self._error_bits.clear()
            self._drop_rate = self._corrupt_rate = 0.0
            self._unplugged = False
            self._active = False

    # ----------------------------------------------------------------- used by the emulators
    @property
    def unplugged(self) -> bool:
        """True after `unplug()` until `clear()`."""
        return self._unplugged

    def add_unplug_listener(self, listener: Callable[[], None]) -> None:
        """Call `listener()` (no arguments) on every `unplug()`."""
        with self._lock:
            self._listeners.append(listener)

    def remove_unplug_listener(self, listener: Callable[[], None]) -> None:
        """Stop calling `listener` on `unplug()`; unknown listeners are ignored."""
        with self._lock, suppress(ValueError):
            self._listeners.remove(listener)

    def reply_fault(self, servo_id: int) -> ReplyFault:
        """The fault for the next reply of `servo_id`, consuming counted faults."""
        if not self._active:
            return NO_FAULT
        with self._lock:
            bits = self._error_bits.get(servo_id, 0)
            if _consume(self._drops, servo_id) or self._roll(self._drop_rate):
                return ReplyFault(drop=True, error_bits=bits)
            corrupt = _consume(self._corrupts, servo_id) is not None or self._roll(
                self._corrupt_rate
            )
            delay = _consume(self._delays, servo_id)
            return ReplyFault(
                corrupt=corrupt, delay_s=delay.delay_s if delay else 0.0, error_bits=bits
            )

    def _roll(self, rate: float) -> bool:
        return rate > 0.0 and self._rng.random() < rate


def _consume(rules: list[_Counted], servo_id: int) -> _Counted | None:
    for rule in rules:
        if rule.matches(servo_id):
            if rule.skip:
                rule.skip -= 1
                continue
            rule.remaining -= 1
            if rule.remaining == 0:
                rules.remove(rule)
            return rule
    return None
