"""Protocol 1.0 server: executes instruction packets on a set of AX-12A models, builds replies.

Transport-free: the virtual U2D2 feeds it packets framed from a pty, the loopback driver feeds it
packets it built itself. Behaviour per the ROBOTIS e-manual (Protocol 1.0, AX-12A):

- PING, READ, WRITE, REG_WRITE, ACTION, RESET (factory reset, ID becomes 1), SYNC_WRITE (0x83,
  broadcast only). Anything else (e.g. 0x82 sync read, 0x92 bulk read) is an instruction error.
- Broadcast id 254: every listening servo executes, nobody replies (PING included).
- Status Return Level: 0 replies to PING only, 1 to PING and READ, 2 to everything.
- A packet with a bad checksum is not executed; the reply (if the level allows) has the checksum
  bit. ACTION with nothing registered and malformed parameters give the instruction bit. Each
  such error bit that is in the servo's Shutdown mask also shuts it down (Torque Limit 0).
- A servo whose Baud Rate register is more than 3 % off the bus baud rate hears nothing.
- Unknown ids: no reply. The reply carries the id the instruction was sent to (so a reply to a
  WRITE of a new ID, or to RESET, still reaches the client waiting for that id).
- Servos sharing an id (e-manual: "If DYNAMIXEL with the same ID is connected, packet will
  collide"): every listening one executes the instruction (a WRITE or RESET reaches them all),
  and every one due to reply transmits at once. Servo k of them (k = 0, 1, .. in bus order)
  starts its Return Delay Time plus `COLLISION_SKEW_BITS` × k bit times after the instruction
  (two servos' clocks and firmware never start them within the same bit time; aligned exactly,
  identical replies would pass as one); the reply is what a receiver reads of their overlap
  (`protocol1.on_the_line`: wired AND, idle-high line), so the header, length or checksum
  breaks and the client sees a corrupt reply. Its `return_delay_s` is the earliest start.
  Replies whose starts differ by more than the first one's wire time (at 1 Mbps a PING reply
  takes 60 µs; a factory servo waits 500 µs) do not overlap: the first arrives whole, then the
  next, and a driver takes the first, as on a real bus. One injected reply fault (keyed by the
  id) applies to the combined reply.
- Reads past address 49 return zeros (the table's convention); a read of 0 bytes or beyond
  address 255 is a range error.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from robot_ctl.hal.errors import AlarmBits
from sim_backend.faults import NO_FAULT, FaultInjector
from sim_backend.protocol1 import (
    BITS_PER_BYTE,
    BROADCAST_ID,
    Instruction,
    InstructionPacket,
    build_status,
    on_the_line,
)
from sim_backend.servo_model import AX12AServo

BAUD_TOLERANCE = 0.03
_MAY_CHANGE_ID = (Instruction.WRITE, Instruction.ACTION, Instruction.RESET)
"""Instructions after which the ID registers are read again (a REG_WRITE takes effect on ACTION)."""
MAX_READ_LENGTH = 253  # a status packet's length byte is data + 2 <= 255
COLLISION_SKEW_BITS = 1
"""Bit times between the reply starts of servos sharing an id (on top of their return delays)."""


@dataclass(frozen=True)
class Reply:
    """A status packet ready for the wire (faults applied) and when it may leave: its Return
    Delay Time and an injected extra delay, in s. With servos sharing an id, `data` is the
    overlap of the `repliers` replies."""

    servo_id: int
    data: bytes
    return_delay_s: float
    extra_delay_s: float = 0.0
    repliers: int = 1
    span_bits: int = 0  # bit times from the first start to the last end; 0: those of `data`

    def wire_s(self, baud: float) -> float:
        """Seconds the reply occupies the line at `baud` bits/s, from its first start bit."""
        return (self.span_bits or BITS_PER_BYTE * len(self.data)) / baud


@dataclass(frozen=True)
class _Status:
    """One servo's status packet before reply faults: its error byte and data."""

    servo: AX12AServo
    error: int
    data: bytes = b""


class Protocol1Server:
    """Executes Protocol 1.0 instructions on `servos`; `handle()` returns the reply, if any."""

    def __init__(
        self,
        servos: Iterable[AX12AServo] | Mapping[int, AX12AServo],
        faults: FaultInjector | None = None,
        baud: int = 1_000_000,
    ) -> None:
        values = servos.values() if isinstance(servos, Mapping) else servos
        self.servos: list[AX12AServo] = list(values)
        self.faults = faults
        self.baud = 0
        self._baud_registers: frozenset[int] = frozenset()
        self.set_line_baud(baud)
        self._by_id: dict[int, list[AX12AServo]] = {}
        self.refresh_ids()

    def set_line_baud(self, baud: int) -> None:
        """The line's baud rate (bits/s): servos hear it when their Baud Rate register is within
        the UART tolerance of it."""
        if baud != self.baud:
            self.baud = baud
            self._baud_registers = frozenset(
                r for r in range(255) if abs(2_000_000 / (r + 1) - baud) <= BAUD_TOLERANCE * baud
            )

    def refresh_ids(self) -> None:
        """Re-read every servo's ID register (call after changing `memory` directly)."""
        by_id: dict[int, list[AX12AServo]] = {}
        for servo in self.servos:
            by_id.setdefault(servo.servo_id, []).append(servo)
        self._by_id = by_id

    def listening(self, servo: AX12AServo) -> bool:
        """True when the servo's baud rate matches the bus within the UART tolerance."""
        return servo.baud_register in self._baud_registers

    def _listeners(self, servo_id: int) -> list[AX12AServo]:
        """The servos at `servo_id` that hear the line, in bus order."""
        return [s for s in self._by_id.get(servo_id, ()) if self.listening(s)]

    def handle(self, packet: InstructionPacket) -> Reply | None:
        """Execute one instruction packet; return the status packet to send, or None.

        Every listening servo at the packet's id executes it; their replies overlap."""
        if packet.id == BROADCAST_ID:
            self._handle_broadcast(packet)
            return None
        servos = self._listeners(packet.id)
        if not servos:
            return None
        damaged = self.faults is not None and self.faults.instruction_damaged(
            packet.id, packet.instruction
        )
        statuses = [self._execute(servo, packet, damaged) for servo in servos]
        if packet.instruction in _MAY_CHANGE_ID:
            self.refresh_ids()
        return self._reply(packet, [st for st in statuses if st is not None])

    def _execute(
        self, servo: AX12AServo, packet: InstructionPacket, damaged: bool
    ) -> _Status | None:
        """Execute `packet` on one servo; its status (None when its level allows no reply)."""
        if damaged or not packet.checksum_ok:
            return self._refused(servo, packet, AlarmBits.CHECKSUM)
        code, params = packet.instruction, packet.params
        if code == Instruction.PING:
            servo.advance()
            return self._status(servo, packet, servo.error_byte)
        if code == Instruction.READ:
            return self._read(servo, packet)
        if code in (Instruction.WRITE, Instruction.REG_WRITE):
            if len(params) < 2:
                return self._refused(servo, packet, AlarmBits.INSTRUCTION)
            write = servo.write_memory if code == Instruction.WRITE else servo.register_write
            error = write(params[0], params[1:])
            return self._status(servo, packet, error)
        if code == Instruction.ACTION:
            done = servo.action()
            return self._status(
                servo, packet, servo.instruction_error(0 if done else AlarmBits.INSTRUCTION)
            )
        if code == Instruction.RESET:
            servo.factory_reset()
            return self._status(servo, packet, servo.error_byte)
        return self._refused(servo, packet, AlarmBits.INSTRUCTION)

    def _refused(self, servo: AX12AServo, packet: InstructionPacket, bits: int) -> _Status | None:
        """The status for an instruction the servo refuses with error `bits` (after advancing
        it, and shutting it down when a bit is in its Shutdown mask)."""
        servo.advance()
        return self._status(servo, packet, servo.instruction_error(bits))

    def _read(self, servo: AX12AServo, packet: InstructionPacket) -> _Status | None:
        params = packet.params
        if len(params) != 2:
            return self._refused(servo, packet, AlarmBits.INSTRUCTION)
        address, length = params
        if length == 0 or length > MAX_READ_LENGTH or address + length > 256:
            return self._refused(servo, packet, AlarmBits.RANGE)
        data = servo.read_memory(address, length)
        return self._status(servo, packet, servo.error_byte, data)

    def _handle_broadcast(self, packet: InstructionPacket) -> None:
        if not packet.checksum_ok:
            return
        if self.faults is not None and self.faults.instruction_damaged(
            packet.id, packet.instruction
        ):
            return  # every servo finds the checksum wrong, and none replies to a broadcast
        code, params = packet.instruction, packet.params
        targets = [s for s in self.servos if self.listening(s)]
        if code == Instruction.SYNC_WRITE:
            self._sync_write(params)
        elif code in (Instruction.WRITE, Instruction.REG_WRITE) and len(params) >= 2:
            for servo in targets:
                if code == Instruction.WRITE:
                    servo.write_memory(params[0], params[1:])
                else:
                    servo.register_write(params[0], params[1:])
        elif code == Instruction.ACTION:
            for servo in targets:
                servo.action()
        elif code == Instruction.RESET:
            for servo in targets:
                servo.factory_reset()
        else:
            return
        self.refresh_ids()

    def _sync_write(self, params: bytes) -> None:
        if len(params) < 2:
            return
        address, length = params[0], params[1]
        block = length + 1
        body = params[2:]
        if length == 0 or len(body) % block:
            return  # malformed: a servo cannot tell where the entries start
        entries = [
            (body[start], body[start + 1 : start + block]) for start in range(0, len(body), block)
        ]
        for servo_id, data in entries:  # ids as they were before any of these writes
            for servo in self._listeners(servo_id):
                servo.write_memory(address, data)

    @staticmethod
    def _status(
        servo: AX12AServo, packet: InstructionPacket, error: int, data: bytes = b""
    ) -> _Status | None:
        """The servo's status for `packet`, or None when its Status Return Level forbids one."""
        level = servo.status_return_level
        code = packet.instruction
        allowed = (
            code == Instruction.PING or level >= 2 or (level == 1 and code == Instruction.READ)
        )
        return _Status(servo, error, data) if allowed else None

    def _reply(self, packet: InstructionPacket, statuses: list[_Status]) -> Reply | None:
        """The reply on the line: the one status packet, or the overlap of several (faults
        applied once to what the client receives)."""
        if not statuses:
            return None
        fault = self.faults.reply_fault(packet.id) if self.faults is not None else NO_FAULT
        if fault.drop:
            return None
        raws = [
            build_status(packet.id, int(st.error) | fault.error_bits, st.data) for st in statuses
        ]
        starts = [
            st.servo.return_delay_s + k * COLLISION_SKEW_BITS / self.baud
            for k, st in enumerate(statuses)
        ]
        first = min(starts)
        offsets = [round((t - first) * self.baud) for t in starts]  # in bit times
        span = max(at + BITS_PER_BYTE * len(r) for at, r in zip(offsets, raws, strict=True))
        raw = raws[0] if len(raws) == 1 else on_the_line(list(zip(offsets, raws, strict=True)))
        if fault.corrupt:
            raw = raw[:-1] + bytes((raw[-1] ^ 0xFF,))
        return Reply(packet.id, raw, first, fault.delay_s, len(raws), span)
