"""The loopback simulated-servo driver: `ServoBus` served in-process by AX-12A models, no pty.

Every call builds the same Protocol 1.0 bytes the real driver sends, runs them through
`Protocol1Server` and parses the status packet back, so injected faults behave as on the wire: a
corrupted reply really fails its checksum (CorruptPacket), a dropped one never arrives
(BusTimeout, raised at once: no waiting). A delayed reply is waited for in real time when shorter
than `reply_timeout_s`, otherwise it is a BusTimeout. No wire timing: calls are as fast as Python
allows (a 24-servo `read_states` takes well under 1 ms).

Servos sharing an id all execute an instruction to it, and their replies overlap on the line
(`Protocol1Server`): the bytes received are parsed as dynamixel_sdk takes a reply, one packet's
worth by the length byte after a header at the start (what follows is dropped by the next
exchange's input flush), so such replies are corrupt (CorruptPacket) with both drivers.
"""

from __future__ import annotations

import operator
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence

from robot_ctl.hal.bus import PingInfo, ReadResult, ServoBus, write_torque_each
from robot_ctl.hal.control_table import MAX_ID, item
from robot_ctl.hal.dynamixel_bus import (
    FIRMWARE_READS,
    PING_ONLY_READS,
    STATE_BLOCK_ADDRESS,
    STATE_BLOCK_SIZE,
    decode_state_block,
    reply_deadline_ms,
)
from robot_ctl.hal.errors import (
    AlarmBits,
    BusTimeout,
    CorruptPacket,
    LateReply,
    PortGone,
    ServoAlarm,
    ping_only,
    reply_error,
)
from sim_backend.faults import FaultInjector
from sim_backend.protocol1 import (
    HEADER,
    Instruction,
    PacketError,
    StatusPacket,
    build_instruction,
    build_sync_write,
    parse_instruction,
    parse_status,
)
from sim_backend.protocol_server import Protocol1Server
from sim_backend.servo_model import AX12AServo

STATE_ADDRESS = STATE_BLOCK_ADDRESS  # Torque Limit, present position .. moving: one READ
STATE_LENGTH = STATE_BLOCK_SIZE
GOAL_ADDRESS = 30
MAX_TICKS = 1023
SYNC_WRITE_MAX_PACKET = 250  # dynamixel_sdk's TXPACKET_MAX_LEN, the real driver's limit
DEFAULT_REPLY_TIMEOUT_S = reply_deadline_ms(0.01, 8, 6 + STATE_LENGTH, 1.0) / 1000.0
"""What the real driver waits for a state reply at 1 Mbps with a 1 ms latency timer (s)."""

_TIMEOUT_FIX = "check that the servo is powered, cabled, and at the bus baud rate"
_CORRUPT_FIX = "check cabling and termination; only one program may drive the bus"


def _as_int(value: object) -> int | None:
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        return None


def _checked_id(servo_id: object) -> int:
    value = _as_int(servo_id)
    if value is None or not 0 <= value <= MAX_ID:
        raise ValueError(f"servo id {servo_id!r} is not an AX-12A id; use an integer 0..{MAX_ID}")
    return value


def _checked_ids(ids: Sequence[int]) -> list[int]:
    checked = [_checked_id(i) for i in ids]
    if len(set(checked)) != len(checked):
        raise ValueError(f"duplicate servo ids in {checked}")
    return checked


def _checked_values(name: str, values: Sequence[int], top: int, n: int) -> list[int]:
    if len(values) != n:
        raise ValueError(f"{len(values)} {name} for {n} ids: lengths must be equal")
    checked = []
    for value in values:
        v = _as_int(value)
        if v is None or not 0 <= v <= top:
            raise ValueError(f"{name} value {value!r} is not an integer 0..{top}")
        checked.append(v)
    return checked


class LoopbackBus(ServoBus):
    """In-process `ServoBus` over emulated AX-12A servos (ids 1..18 unless told otherwise).

    `servos` (id → model) replaces the default models, then `ids` is ignored; a key only labels
    its model (the ID register decides), so a second servo at one id takes another key. `clock`
    drives the models it creates and the `read_states` budget, so tests can run on a fake clock.
    """

    def __init__(
        self,
        ids: Iterable[int] = range(1, 19),
        servos: Mapping[int, AX12AServo] | None = None,
        faults: FaultInjector | None = None,
        clock: Callable[[], float] = time.monotonic,
        reply_timeout_s: float = DEFAULT_REPLY_TIMEOUT_S,
    ) -> None:
        if servos is None:
            servos = {i: AX12AServo(_checked_id(i), clock=clock) for i in ids}
        self.servos: dict[int, AX12AServo] = dict(servos)
        self.faults = faults if faults is not None else FaultInjector()
        self.clock = clock
        self.reply_timeout_s = reply_timeout_s
        self._reply_cap_s: float | None = None  # s: the longest wait read_states allows now
        self.server = Protocol1Server(self.servos, self.faults)
        self.is_open = False
        self._lock = threading.Lock()

    # ----------------------------------------------------------------- port
    def open(self) -> None:
        """Open the loopback port; PortGone while the fault injector says unplugged."""
        if self.faults.unplugged:
            raise PortGone(
                "cannot open the loopback bus: it is unplugged (fault injected)",
                fix="call faults.clear() to plug it back in",
            )
        self.is_open = True

    def close(self) -> None:
        """Close the port; safe to call twice."""
        self.is_open = False

    # ----------------------------------------------------------------- transactions
    def _transact(self, packet: bytes, reply_from: int | None, what: str) -> StatusPacket | None:
        if self.faults.unplugged:
            raise PortGone(
                "loopback bus unplugged (fault injected)",
                fix="call faults.clear() to plug it back in",
                servo_id=reply_from,
            )
        if not self.is_open:
            raise PortGone("loopback bus is not open", fix="call open() first or use `with bus:`")
        with self._lock:
            reply = self.server.handle(parse_instruction(packet))
        if reply_from is None:
            return None
        if reply is None or reply.extra_delay_s >= self.reply_timeout_s:
            raise BusTimeout(
                f"servo {reply_from} did not answer {what} within "
                f"{self.reply_timeout_s * 1000:.1f} ms",
                fix=_TIMEOUT_FIX,
                servo_id=reply_from,
            )
        cap = self._reply_cap_s
        if cap is not None and reply.extra_delay_s > cap:  # read_states' budget ends first
            time.sleep(max(cap, 0.0))
            raise LateReply(
                f"servo {reply_from} did not answer {what} within the read budget",
                fix=_TIMEOUT_FIX,
                servo_id=reply_from,
            )
        if reply.extra_delay_s > 0:
            time.sleep(reply.extra_delay_s)
        try:
            status = parse_status(_taken(reply.data))
        except PacketError as err:
            raise CorruptPacket(
                f"servo {reply_from}: corrupt reply to {what}: {err}",
                fix=_CORRUPT_FIX,
                servo_id=reply_from,
            ) from None
        if status.id != reply_from:
            raise CorruptPacket(
                f"reply to {what} came from id {status.id}, expected {reply_from}",
                fix=_CORRUPT_FIX,
                servo_id=reply_from,
            )
        return status

    def _read_raw(self, servo_id: int, address: int, length: int, what: str) -> StatusPacket:
        packet = build_instruction(servo_id, Instruction.READ, bytes((address, length)))
        status = self._transact(packet, servo_id, what)
        assert status is not None
        if len(status.params) != length or status.error & AlarmBits.CHECKSUM:
            if status.error:
                raise reply_error(servo_id, status.error)
            raise CorruptPacket(
                f"servo {servo_id}: reply to {what} has {len(status.params)} data bytes, "
                f"expected {length} (error byte 0x{status.error:02X})",
                fix=_CORRUPT_FIX,
                servo_id=servo_id,
            )
        return status

    # ----------------------------------------------------------------- ServoBus
    def ping(self, servo_id: int) -> PingInfo:
        """PING, READ model number (as dynamixel_sdk's ping), READ firmware version.

        BusTimeout if absent. Alarm bits do not raise here (a servo in alarm is still present;
        the next read or write reports them), as with the real driver.
        """
        servo_id = _checked_id(servo_id)
        packet = build_instruction(servo_id, Instruction.PING)
        try:
            ping = self._transact(packet, servo_id, "PING")
        except BusTimeout:  # as the real driver, ask a bare PING again before calling it absent
            ping = self._transact(packet, servo_id, "PING")
        assert ping is not None
        model = None
        for _ in range(1 + PING_ONLY_READS):  # one lost reply is noise, not Status Return Level 0
            try:
                model = self._read_raw(servo_id, 0, 2, "READ model number")
                break
            except BusTimeout:
                continue
        if model is None:
            raise ping_only(servo_id)
        firmware = None
        for _ in range(FIRMWARE_READS):  # the servo answered: a lost firmware read is noise
            try:
                firmware = self._read_raw(servo_id, 2, 1, "READ firmware version")
                break
            except (BusTimeout, CorruptPacket):
                continue
        number = model.params[0] | model.params[1] << 8
        return PingInfo(servo_id, number, firmware.params[0] if firmware else None)

    def read(self, servo_id: int, item_name: str) -> int:
        """Read one control-table item (raw units); ServoAlarm when the reply has error bits."""
        servo_id = _checked_id(servo_id)
        it = item(item_name)
        status = self._read_raw(servo_id, it.address, it.size, f"READ {it.name}")
        p = status.params
        value = p[0] | (p[1] << 8 if it.size == 2 else 0)
        if status.error:
            raise reply_error(servo_id, status.error, value)
        return value

    def write(self, servo_id: int, item_name: str, value: int) -> None:
        """Write one item (raw units) and wait for the reply; ServoAlarm (value None) on error bits.

        ValueError, with nothing sent, for a read-only item or a value outside the item's range
        (as the real driver); KeyError for an unknown item.
        """
        servo_id = _checked_id(servo_id)
        it = item(item_name)
        if it.access != "RW":
            raise ValueError(f"control-table item {it.name!r} is read-only; it cannot be written")
        v = _as_int(value)
        if v is None or not it.min <= v <= it.max:
            raise ValueError(f"value {value!r} for {it.name!r} is out of range {it.min}..{it.max}")
        data = bytes((it.address, v & 0xFF)) + (bytes((v >> 8,)) if it.size == 2 else b"")
        packet = build_instruction(servo_id, Instruction.WRITE, data)
        status = self._transact(packet, servo_id, f"WRITE {it.name}")
        if status is not None and status.error:
            raise reply_error(servo_id, status.error)

    def write_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None = None
    ) -> None:
        """One SYNC_WRITE of goal positions (and moving speeds); every argument checked first.

        ValueError, with nothing sent, on no ids, unequal lengths, bad or duplicate ids, ticks or
        speeds outside 0..1023, or more servos than one packet holds.
        """
        n = len(ids)
        if n == 0:
            raise ValueError("write_goals needs at least one servo id")
        checked_ids = _checked_ids(ids)
        goals = _checked_values("ticks", ticks, MAX_TICKS, n)
        rates = _checked_values("speeds", speeds, MAX_TICKS, n) if speeds is not None else None
        length = 2 if rates is None else 4
        if 8 + n * (length + 1) > SYNC_WRITE_MAX_PACKET:
            most = (SYNC_WRITE_MAX_PACKET - 8) // (length + 1)
            raise ValueError(
                f"write_goals for {n} servos does not fit one SYNC_WRITE packet "
                f"(at most {most} servos with {length} data bytes each)"
            )
        entries = []
        for k, servo_id in enumerate(checked_ids):
            g = goals[k]
            data = bytes((g & 0xFF, g >> 8))
            if rates is not None:
                data += bytes((rates[k] & 0xFF, rates[k] >> 8))
            entries.append((servo_id, data))
        self._transact(build_sync_write(GOAL_ADDRESS, length, entries), None, "SYNC_WRITE")

    def read_states(self, ids: Sequence[int], budget_s: float | None = None) -> ReadResult:
        """Read Torque Limit, position, speed, load, voltage, temperature and moving of each id
        in turn (the real driver's block, addresses 34..46).

        A failed servo (BusTimeout, CorruptPacket; ServoAlarm for an error reply without data)
        goes into `failed`; error bits on a full reply do not raise but set
        `ServoState.error_byte`. Once `budget_s` has passed on `clock`, the remaining ids are
        `skipped`, and a delayed reply is waited for only until then. PortGone propagates.
        """
        checked = _checked_ids(ids)
        result = ReadResult()
        start = self.clock()
        for k, servo_id in enumerate(checked):
            if budget_s is not None and self.clock() - start >= budget_s:
                result.skipped.extend(checked[k:])
                break
            if budget_s is not None:  # a delayed reply is waited for until the budget ends
                self._reply_cap_s = budget_s - (self.clock() - start)
            try:
                status = self._read_raw(servo_id, STATE_ADDRESS, STATE_LENGTH, "READ state")
                state = decode_state_block(servo_id, status.params, status.error)
            except (BusTimeout, CorruptPacket, ServoAlarm) as err:
                result.failed[servo_id] = err
                continue
            finally:
                self._reply_cap_s = None
            result.states[servo_id] = state
        return result

    def set_torque(self, ids: Sequence[int], enabled: bool) -> None:
        """Write Torque Enable to every id, past ids that fail; then raise TorqueFailed."""
        write_torque_each(self.write, _checked_ids(ids), enabled)


def _taken(data: bytes) -> bytes:
    """The bytes dynamixel_sdk takes as the reply: with a header at the start, as many as its
    length byte says; the rest stays in the port buffer until the next exchange flushes it."""
    if len(data) >= 4 and data[:2] == HEADER:
        return data[: data[3] + 4]
    return data
