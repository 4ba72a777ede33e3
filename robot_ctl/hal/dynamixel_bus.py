"""`DynamixelBus`: the real AX-12A driver, on dynamixel_sdk (Protocol 1.0) through a U2D2.

Every packet is built, framed and checksummed by the SDK (`PortHandler`, `PacketHandler(1.0)`,
`GroupSyncWrite`); this module only bounds the SDK in time and turns its results into typed errors.
It works on any serial path, including the `/dev/pts/N` of the virtual U2D2.

How the SDK traps of ../shared/STYLE.md are handled:

- Missing-reply timeout. The SDK waits `reply bytes × byte time + 2 × LATENCY_TIMER + 2` ms for a
  reply, with `dynamixel_sdk.port_handler.LATENCY_TIMER = 16` (34 ms per absent servo). Instead of
  changing that process-wide constant, our port handler uses its own `latency_timer_ms` (default
  1 ms, matching an FTDI latency timer set to 1 ms): ~4.6 ms per missing reply at 1 Mbps, and two
  buses in one process cannot fight over a global. The SDK arms that deadline as soon as the
  instruction is handed to the OS, before it is on the wire, and a servo answers only its Return
  Delay Time (up to 254 × 2 µs) after receiving it (e-manual); the SDK's 32 ms of latency hides
  both, 2 ms does not (at 19200 baud a READ instruction alone takes 4 ms). So our deadline also
  counts the instruction's wire time and the longest Return Delay Time.
- Busy-wait receive. The SDK polls `read()` with timeout 0 in a tight loop. Our port handler
  waits in `select()` on the port's file descriptor until bytes arrive or the packet deadline
  passes (POSIX; elsewhere the SDK's polling is kept). Same packets, no spinning, no CPU stolen
  from the servo emulator or the control loop. Past the deadline it hands the SDK no more bytes,
  so every SDK loop ends: no call can hang on a chattering bus.
- Wall clock. The SDK times packets with `time.time()`; ours uses `time.monotonic()`.
- First-bit-only error decoding. The status error byte is decoded here, all bits, into
  `ServoAlarm(servo_id, error_byte, value)`; the checksum bit (our instruction arrived damaged
  and was not carried out) into `InstructionCorrupted`, retried like a garbled reply.
- `port.is_using` left set after an exception: reset after every call that raises.
- `GroupSyncWrite.addParam` accepting bad data: `write_goals` validates everything first.
- `setBaudRate` refusing 200000/250000/400000: for those rates the port is opened through the
  SDK's `setupPort` with the rate set directly (pyserial sets any rate on Linux).

Not thread-safe by design of the SDK; a lock serialises callers so a packet is never interleaved.
"""

from __future__ import annotations

import errno
import math
import operator
import os
import select
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from typing import Any

import dynamixel_sdk
import serial
from dynamixel_sdk import robotis_def as sdk_def

from robot_ctl.hal.bus import PingInfo, ReadResult, ServoBus, ServoState, write_torque_each
from robot_ctl.hal.control_table import BAUD_RATES, BROADCAST_ID, MAX_ID, ControlItem, item
from robot_ctl.hal.errors import (
    AlarmBits,
    BusError,
    BusTimeout,
    CorruptPacket,
    LateReply,
    PortGone,
    ping_only,
    reply_error,
)
from robot_ctl.hal.units import (
    load_raw_to_fraction,
    speed_raw_to_rad_s,
    ticks_to_rad,
    voltage_raw_to_v,
)

try:
    import fcntl
except ImportError:  # not POSIX: no port lock
    fcntl = None  # type: ignore[assignment]

try:  # termios errors (tcflush/tcdrain on a vanished device) are not OSError subclasses
    import termios

    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
except ImportError:  # pragma: no cover - Windows
    _TERMIOS_ERRORS = ()

_PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, serial.SerialException, *_TERMIOS_ERRORS)


def _drain(ser: serial.Serial) -> None:
    """Wait until the OS has sent what was written (tcdrain), again when a signal cut it short.

    pyserial retries its reads and writes on EINTR but `flush` does not: a Ctrl-C or SIGTERM
    whose handler returned (the trial's, which asks for the safe stop) would surface as a
    termios error, taken for a vanished port: no ramp, no torque off.
    """
    while True:
        try:
            ser.flush()
            return
        except _TERMIOS_ERRORS as err:
            if not err.args or err.args[0] != errno.EINTR:
                raise


SUPPORTED_BAUD_RATES: tuple[int, ...] = tuple(sorted(BAUD_RATES.values(), reverse=True))
"""Baud rates an AX-12A can be set to (its Baud Rate register), in bits per second."""

STATE_BLOCK_ADDRESS = item("torque_limit").address
"""First address of the block `read_states` reads: Torque Limit, present position .. moving
(34..46). Torque Limit tells a servo that reset (back at Max Torque) or shut down (0) mid-trial."""
STATE_BLOCK_SIZE = 13
GOAL_POSITION_ADDRESS = item("goal_position").address
MAX_TICKS = 1023
PING_ONLY_READS = 2
"""READs of the model number that must go unanswered, after a lost reply of the SDK's ping, before
a servo that answers a bare PING is said to be at Status Return Level 0 (one lost reply is noise
on the line or a late USB read, not a setting)."""
FIRMWARE_READS = 3
"""Tries of the firmware-version READ in a ping; the servo is found (firmware None) without it."""
MAX_JOINT_SPEED = 1023
SYNC_WRITE_MAX_PACKET = 250
"""The SDK's TXPACKET_MAX_LEN: a SYNC_WRITE longer than this is refused."""

_HARD_DEADLINE_SLACK_MS = 1.0
MAX_RETURN_DELAY_S = 254 * 2e-6
"""Longest Return Delay Time an AX-12A can be set to (register 254, unit 2 µs): how long after
receiving an instruction a servo may wait before it starts its status packet."""
READ_TIME_MEMORY_S = 1.0
"""How long a state read's duration counts towards the estimate that gates new reads: one read
slowed by a stall (the OS, a busy machine) must not keep later reads from starting for good."""
READ_TIME_RANK = 0.9
"""With READ_TIME_FEW_READS or more reads in memory, the gate takes this nearest-rank quantile of
their durations, not the longest: one read slowed 4× by a host stall had stopped nearly every
budgeted readback of the next second (review25C). A read that then overruns what is left is cut
at the budget's end (a LateReply), never past the tick."""
READ_TIME_FEW_READS = 10
READ_TIMES_KEPT = 64  # at most this many recent reads inform the gate (one sort per readback)
_OS_TX_BUFFER_BYTES = 4096


def goal_write_s(n_servos: int, baud: int) -> float:
    """Wire time (s) of one goal SYNC_WRITE to `n_servos` servos at `baud` bits per second:
    8 bytes of frame plus 3 per servo, 10 bits per byte (start, 8 data, stop)."""
    return (8 + 3 * n_servos) * 10 / baud


def state_read_s(baud: int) -> float:
    """Wire time (s) of one `read_states` exchange with one servo at `baud`: the 8-byte READ and
    its 19-byte status (6 of frame, the 13-byte state block), 10 bits per byte, without the
    servo's return delay."""
    return (8 + 6 + STATE_BLOCK_SIZE) * 10 / baud


def write_timeout_s(baud: int) -> float:
    """How long a write may block (s): 0.1 s plus twice the time to drain a full 4 KiB buffer.

    A device that takes no bytes for that long has stalled; the write raises PortGone.
    """
    return 0.1 + 2 * _OS_TX_BUFFER_BYTES * 10 / baud


class _BoundedPortHandler(dynamixel_sdk.PortHandler):
    """The SDK's PortHandler with a per-port latency, a monotonic clock and a blocking wait.

    Only timing is changed; opening, writing and reading bytes stay the SDK's and pyserial's.
    """

    def __init__(self, port_name: str, latency_timer_ms: float, wait_in_select: bool) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms
        self.wait_in_select = wait_in_select
        self._deadline_ms = 0.0
        self.armed_timeout_ms = 0.0
        """The last reply timeout asked for (ms after sending), before any `reply_cap_ms`."""
        self.reply_cap_ms: float | None = None
        """When set (monotonic ms), no reply is waited for past it (`DynamixelBus.read_states`)."""
        self.capped = False
        """True when the last armed reply deadline is `reply_cap_ms`, before the packet timeout."""
        self.received = bytearray()
        """Bytes handed to the SDK since the last reply deadline was armed (one exchange)."""
        self.sent_bytes = 0
        """Length of the last instruction packet written (bytes): still on the wire when the
        SDK arms the reply deadline."""
        self.queued_ms = 0.0
        """Wire time (ms) of earlier packets still going out ahead of the last one written: a
        READ right after a SYNC_WRITE waits behind it (16 ms for 18 servos at 57600 baud; the
        OS and the U2D2 take the bytes long before the wire has carried them)."""
        self._wire_free_ms = 0.0

    # --- transmit ------------------------------------------------------------------------------
    def writePort(self, packet: list[int]) -> int:  # SDK method name
        """Write one instruction packet (the SDK's write) and remember its length in bytes and
        what is still on the wire ahead of it."""
        now = self.getCurrentTime()
        self.sent_bytes = len(packet)
        self.queued_ms = max(self._wire_free_ms - now, 0.0)
        self._wire_free_ms = now + self.queued_ms + len(packet) * self.tx_time_per_byte
        return int(super().writePort(packet) or 0)

    # --- clock and packet deadline -------------------------------------------------------------
    def getCurrentTime(self) -> float:  # SDK method name
        """Milliseconds on the monotonic clock (the SDK uses the wall clock)."""
        return time.monotonic_ns() / 1_000_000.0

    def setPacketTimeout(self, packet_length: int) -> None:  # SDK method name
        """Arm the reply deadline (ms): wire time of what is still ahead of the instruction just
        written, of that instruction and of the `packet_length`-byte reply, the longest Return
        Delay Time, and 2 × latency + 2 ms."""
        timeout_ms = reply_deadline_ms(
            self.tx_time_per_byte, self.sent_bytes, packet_length, self.latency_timer_ms
        )
        self.setPacketTimeoutMillis(timeout_ms + self.queued_ms)

    def setPacketTimeoutMillis(self, msec: float) -> None:  # SDK method name
        """Arm the reply deadline `msec` milliseconds from now (no later than `reply_cap_ms`)."""
        self.packet_start_time = self.getCurrentTime()
        deadline = self.packet_start_time + msec
        self.capped = self.reply_cap_ms is not None and self.reply_cap_ms < deadline
        if self.reply_cap_ms is not None:
            deadline = min(deadline, self.reply_cap_ms)
        self.packet_timeout = deadline - self.packet_start_time
        self.armed_timeout_ms = msec  # before the cap; the SDK zeroes packet_timeout on expiry
        self._deadline_ms = deadline
        self.received.clear()

    # --- receive -------------------------------------------------------------------------------
    def readPort(self, length: int) -> bytes:  # SDK method name
        """Up to `length` bytes: waits (select) until some arrive or the packet deadline passes.

        After the deadline (plus 1 ms) it returns nothing, which ends every SDK receive loop.
        """
        remaining_ms = self._deadline_ms - self.getCurrentTime()
        if remaining_ms < -_HARD_DEADLINE_SLACK_MS:
            return b""
        if self.wait_in_select and remaining_ms > 0:
            select.select([self.ser.fileno()], [], [], remaining_ms / 1000.0)
        data = self.ser.read(length)
        self.received += data
        return data

    def last_packet_matches(self, n_params: int) -> bool:
        """True when the packet the SDK accepted last has `n_params` parameter bytes.

        The SDK reads exactly up to the end of the packet it accepts, so that packet is the tail
        of `received`. A late reply to an earlier request (same id, other length) fails this.
        """
        size = n_params + 6
        tail = self.received[-size:]
        return len(tail) == size and tail[0] == 0xFF and tail[1] == 0xFF and tail[3] == n_params + 2


def reply_deadline_ms(
    byte_ms: float, request_bytes: int, reply_bytes: int, latency_timer_ms: float
) -> float:
    """Longest wait (ms) from handing an instruction of `request_bytes` to the OS to the end of
    a `reply_bytes` status reply: both packets' wire time (`byte_ms` per byte), the longest
    Return Delay Time, the USB latency both ways and 2 ms of slack."""
    return (
        byte_ms * (request_bytes + reply_bytes)
        + MAX_RETURN_DELAY_S * 1000.0
        + 2.0 * latency_timer_ms
        + 2.0
    )


def decode_state_block(servo_id: int, data: Sequence[int], error_byte: int = 0) -> ServoState:
    """A `ServoState` (rad, rad/s, load fraction, V, °C; Torque Limit raw) from the 13 bytes at
    addresses 34..46: Torque Limit, then present position .. moving."""
    if len(data) != STATE_BLOCK_SIZE:
        raise CorruptPacket(
            f"servo {servo_id}: state reply has {len(data)} data bytes, expected "
            f"{STATE_BLOCK_SIZE}",
            fix="check cabling and that only one program drives the bus",
            servo_id=servo_id,
        )
    position = data[2] | data[3] << 8
    return ServoState(
        id=servo_id,
        position_rad=float(ticks_to_rad(position)),
        position_ticks=position,
        speed_rad_s=speed_raw_to_rad_s(data[4] | data[5] << 8),
        load=load_raw_to_fraction(data[6] | data[7] << 8),
        voltage_v=voltage_raw_to_v(data[8]),
        temperature_c=float(data[9]),
        moving=bool(data[12]),
        error_byte=error_byte,
        torque_limit=data[0] | data[1] << 8,
    )


def sync_write_packet_bytes(n_servos: int, data_length: int) -> int:
    """Bytes on the wire of one Protocol 1.0 SYNC_WRITE to `n_servos` with `data_length` each."""
    return 8 + n_servos * (1 + data_length)


def read_exchange_bytes(data_length: int) -> tuple[int, int]:
    """Bytes of a READ instruction (8) and of its status reply (6 + `data_length`)."""
    return 8, 6 + data_length


def _le_bytes(value: int, size: int) -> list[int]:
    return [(value >> (8 * i)) & 0xFF for i in range(size)]


def _as_int(value: Any) -> int | None:
    """`value` as a plain int if it is an integer (int, numpy integer), else None."""
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None


def _check_id(servo_id: Any) -> int:
    """`servo_id` as an int; raises ValueError unless it is an integer 0..253."""
    as_int = _as_int(servo_id)
    if as_int is None or not 0 <= as_int <= MAX_ID:
        raise ValueError(f"servo id {servo_id!r} is not an AX-12A id; use an integer 0..{MAX_ID}")
    return as_int


class DynamixelBus(ServoBus):
    """AX-12A servos on a U2D2 (or any Protocol 1.0 serial port), through dynamixel_sdk.

    `port` is a serial device path (`/dev/ttyUSB0`, `/dev/serial/by-id/...`, `/dev/pts/N`,
    `COM3`); resolve `--port auto` with `robot_ctl.hal.port_discovery.resolve_port` first.
    `baud` in bits per second must be one an AX-12A supports (`SUPPORTED_BAUD_RATES`).
    `latency_timer_ms` is the USB latency the reply timeout allows for (set the FTDI latency
    timer to match: 1 ms); a missing reply then costs 2 × latency + 2 ms plus both packets'
    wire time and the longest Return Delay Time (`reply_deadline_ms`).
    `drain_writes` makes `write_goals` return only once the OS has sent the bytes (tcdrain).
    Status Return Level must be 2 (the default): every WRITE and READ waits for its reply.
    After a lost or cut reply, the next unbudgeted exchange with that servo first waits out one
    more reply deadline, so the late reply is flushed instead of taken for that exchange's.
    """

    def __init__(
        self,
        port: str,
        baud: int = 1_000_000,
        latency_timer_ms: float = 1.0,
        *,
        drain_writes: bool = True,
        wait_in_select: bool = True,
    ) -> None:
        if baud not in SUPPORTED_BAUD_RATES:
            rates = ", ".join(str(b) for b in SUPPORTED_BAUD_RATES)
            raise ValueError(f"baud rate {baud} is not one an AX-12A supports; use one of {rates}")
        if not 0 < latency_timer_ms <= 255:
            raise ValueError(f"latency_timer_ms {latency_timer_ms} must be in (0, 255] ms")
        self.port_name = port
        self.baud = baud
        self.latency_timer_ms = latency_timer_ms
        self.drain_writes = drain_writes
        self._port = _BoundedPortHandler(port, latency_timer_ms, wait_in_select)
        self._packets = dynamixel_sdk.PacketHandler(1.0)
        self._lock = threading.Lock()
        self._last_goal_ids: list[int] = []  # the ids of the last valid write_goals
        # (monotonic s when done, duration s) of the last successful state reads
        # (done, duration) of recent reads: enough that a quantile drops more than one outlier.
        self._read_times: deque[tuple[float, float]] = deque(maxlen=READ_TIMES_KEPT)
        # servo id → monotonic s until which a reply it failed to deliver in time may still come
        self._late_reply_until: dict[int, float] = {}
        self._gone: PortGone | None = None
        self._lock_fd: int | None = None  # holds the port's flock while open (see _claim_port)

    # --- lifecycle -----------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        """True while the port is open and has not vanished."""
        return bool(self._port.is_open) and self._gone is None

    def open(self) -> None:
        """Open the serial port at `baud` (raises PortGone naming the path if it cannot)."""
        if self.is_open:
            return
        self._gone = None
        self._port.baudrate = self.baud
        self._claim_port()  # before the port is configured and its input flushed: see there
        try:
            # setupPort is what setBaudRate calls for the rates it accepts; calling it directly
            # also opens 200000, 250000 and 400000, which setBaudRate refuses.
            self._port.setupPort(self.baud)
            self._port.ser.write_timeout = write_timeout_s(self.baud)
            if not hasattr(self._port.ser, "fileno"):  # no select() on Windows serial ports
                self._port.wait_in_select = False
        except _PORT_ERRORS as err:
            self._port.is_open = False
            self._release_port()
            raise PortGone(
                f"cannot open serial port {self.port_name!r} at {self.baud} baud: {err}",
                fix=_open_fix(err),
            ) from err
        try:
            self._refuse_an_echoing_adapter()
        except BaseException:
            self.close()
            raise

    def _refuse_an_echoing_adapter(self) -> None:
        """PortGone when the adapter hands back what is sent through it (an echo, as a
        USB-serial cable with TX and RX tied does; a U2D2 does not): an instruction's echo reads
        as its servo's reply, so a scan would list a servo at every id. Sends a broadcast PING,
        which no servo answers (Protocol 1.0 returns no status to the broadcast id) and which
        changes nothing, and looks for it in what comes back within a reply's time."""
        packet = [0xFF, 0xFF, BROADCAST_ID, 2, sdk_def.INST_PING, 0]  # the SDK sets the checksum
        try:
            self._port.clearPort()
            result = self._packets.txPacket(self._port, packet)
            self._port.setPacketTimeout(len(packet))
            back = bytearray()
            while len(back) < 2 * len(packet):
                data = self._port.readPort(2 * len(packet) - len(back))
                if not data:
                    break
                back += data
        except _PORT_ERRORS as err:
            raise PortGone(
                f"serial port {self.port_name!r} vanished as it was opened: {err}",
                fix="check the U2D2's USB cable (plug it back in)",
            ) from err
        finally:
            self._port.is_using = False
        if result == sdk_def.COMM_SUCCESS and bytes(packet) in back:
            raise PortGone(
                f"the adapter on {self.port_name!r} sends back every byte written to it (an "
                "echo): each instruction would read as its servo's reply",
                fix="use a U2D2, or switch the adapter's echo off (a half-duplex circuit must "
                "not route the host's TX back to its RX)",
            )

    def _claim_port(self) -> None:
        """Take the port's exclusive lock (flock, as pyserial's `exclusive=True`), so that a
        second robotctl on the same U2D2 is refused instead of interleaving packets.

        The lock is taken on a descriptor of its own before pyserial opens the port: opening
        configures the line and flushes its input, which would throw away a reply the owner is
        waiting for (a second run on a busy U2D2 stopped the first with "port vanished").
        A path that cannot be opened here is left for pyserial to report.
        """
        if fcntl is None or os.name != "posix":
            return
        try:
            fd = os.open(self.port_name, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            raise PortGone(
                f"serial port {self.port_name!r} is in use by another process ({err.strerror})",
                fix="stop the other robotctl (run, scan, firmware) or program using this port, "
                "then try again",
            ) from err
        self._lock_fd = fd

    def _release_port(self) -> None:
        if self._lock_fd is not None:
            with suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = None

    def close(self) -> None:
        """Close the port; safe to call twice and after the device vanished."""
        if self._port.ser is not None and self._port.is_open:
            with suppress(*_PORT_ERRORS):
                self._port.closePort()
        self._port.is_open = False
        self._port.is_using = False
        self._release_port()

    def reply_timeout_s(self, reply_bytes: int = 6, request_bytes: int = 8) -> float:
        """Longest wait (s) for a status reply of `reply_bytes` bytes to an instruction of
        `request_bytes` bytes (8: a READ), counted from handing the instruction to the OS."""
        byte_ms = 10_000.0 / self.baud
        deadline_ms = reply_deadline_ms(byte_ms, request_bytes, reply_bytes, self.latency_timer_ms)
        return deadline_ms / 1000.0

    # --- single-servo operations ---------------------------------------------------------------
    def ping(self, servo_id: int) -> PingInfo:
        """PING `servo_id`, then read its model number and firmware version.

        Raises BusTimeout if no servo answers. A servo that answered but whose firmware reads
        were all lost is still found, with firmware None. Alarm bits in the replies do not raise
        here (a servo in alarm is still present); the next read or write reports them.
        """
        servo_id = _check_id(servo_id)
        with self._transaction(servo_id, "ping"):
            model, result, _error = self._packets.ping(self._port, servo_id)
            answers = result == sdk_def.COMM_RX_TIMEOUT and self._answers_bare_ping(servo_id)
        if answers:
            model = self._model_of_a_servo_that_answers_ping(servo_id)
        else:
            self._raise_for(result, servo_id, "ping")
            self._check_reply_shape(servo_id, "ping", 2)  # the SDK's ping ends with a READ of 2
        firmware = None
        for _ in range(FIRMWARE_READS):  # the servo answered: a lost firmware read is noise
            try:
                firmware, _error = self._read_raw(servo_id, item("firmware_version"))
                break
            except (BusTimeout, CorruptPacket):
                continue
        return PingInfo(id=servo_id, model=model, firmware=firmware)

    def _model_of_a_servo_that_answers_ping(self, servo_id: int) -> int:
        """The model number of a servo whose ping lost a reply but which answers a bare PING:
        read again (after its late reply's window); PingOnly only when no READ is answered."""
        self._expect_late_reply(servo_id)
        for _ in range(PING_ONLY_READS):
            try:
                model, _error = self._read_raw(servo_id, item("model_number"))
                return model
            except (BusTimeout, CorruptPacket):
                continue
        raise ping_only(servo_id)

    def _answers_bare_ping(self, servo_id: int) -> bool:
        """True when `servo_id` answers a PING alone (the SDK's ping also READs the model
        number, which a servo at Status Return Level 0 does not answer)."""
        packet = [0xFF, 0xFF, servo_id, 2, sdk_def.INST_PING, 0]  # id, length, instruction
        _reply, result, _error = self._packets.txRxPacket(self._port, packet)
        return result == sdk_def.COMM_SUCCESS

    def read(self, servo_id: int, item_name: str) -> int:
        """Read control-table item `item_name` (raw units) from `servo_id`.

        Raises KeyError for an unknown item, ServoAlarm (value = the value read) on error bits.
        """
        servo_id = _check_id(servo_id)
        control_item = item(item_name)
        value, error = self._read_raw(servo_id, control_item)
        if error:
            raise reply_error(servo_id, error, value)
        return value

    def write(self, servo_id: int, item_name: str, value: int) -> None:
        """Write `value` (raw units) to `item_name` of `servo_id` and wait for the status reply.

        Raises ValueError for a read-only item or an out-of-range value (nothing is sent),
        ServoAlarm (value = the value written) when the reply carries error bits.
        """
        servo_id = _check_id(servo_id)
        control_item = item(item_name)
        value = _check_writable(control_item, value)
        data = _le_bytes(value, control_item.size)
        with self._transaction(servo_id, f"write {item_name}"):
            result, error = self._packets.writeTxRx(
                self._port, servo_id, control_item.address, control_item.size, data
            )
        self._raise_for(result, servo_id, f"write {item_name}")
        self._check_reply_shape(servo_id, f"write {item_name}", 0)
        if error:
            raise reply_error(servo_id, error, value)

    # --- multi-servo operations ----------------------------------------------------------------
    def write_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None = None
    ) -> None:
        """Send goal positions (ticks 0..1023) and optional moving speeds (0..1023) to `ids`.

        ONE SYNC_WRITE packet from address 30 (2 bytes per servo, 4 with speeds). No servo
        replies to a sync write; with `drain_writes` the call returns once the OS has sent the
        bytes. Raises ValueError (nothing sent) on unequal lengths, duplicate or bad ids, or
        values out of range. No ids: nothing to send, nothing sent.
        """
        int_ids, int_ticks, int_speeds = self._checked_goals(ids, ticks, speeds)
        if not int_ids:
            return
        data_length = 2 if int_speeds is None else 4
        # The parameter block GroupSyncWrite would assemble (id, then data bytes LSB first),
        # built in one pass; the SDK's packet handler frames, checksums and sends it.
        param: list[int] = []
        if int_speeds is None:
            for servo_id, goal in zip(int_ids, int_ticks, strict=True):
                param += (servo_id, goal & 0xFF, goal >> 8)
        else:
            for servo_id, goal, speed in zip(int_ids, int_ticks, int_speeds, strict=True):
                param += (servo_id, goal & 0xFF, goal >> 8, speed & 0xFF, speed >> 8)
        with self._transaction(BROADCAST_ID, "sync write goals"):
            result = self._packets.syncWriteTxOnly(
                self._port, GOAL_POSITION_ADDRESS, data_length, param, len(param)
            )
            if result == sdk_def.COMM_SUCCESS and self.drain_writes:
                _drain(self._port.ser)
        self._raise_for(result, BROADCAST_ID, "sync write goals")

    def _checked_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None
    ) -> tuple[list[int], list[int], list[int] | None]:
        """`_check_goals`, with a fast path for the control loop's case: the same ids as last
        time and plain in-range int goals (checked in C by min/max over the list)."""
        if (
            speeds is None
            and type(ids) is list
            and ids == self._last_goal_ids
            and len(ticks) == len(ids)
            and all(type(goal) is int for goal in ticks)
            and (not ticks or (min(ticks) >= 0 and max(ticks) <= MAX_TICKS))
        ):
            return self._last_goal_ids, list(ticks), None
        checked = _check_goals(ids, ticks, speeds)
        self._last_goal_ids = checked[0]
        return checked

    def read_states(self, ids: Sequence[int], budget_s: float | None = None) -> ReadResult:
        """Read addresses 34..46 (Torque Limit, position .. moving) of each id in turn, one READ
        per servo.

        Returns within `budget_s` seconds: a read starts only while the recent reads' duration
        (`_expected_read_s`) still fits in what is left, and a lost reply is waited for only until
        the budget ends (ids not reached go to `skipped`). A servo that times out or sends a
        corrupt reply goes to `failed` and the others are still read; a reply with error bits
        is kept, its bits in `error_byte`. PortGone is raised, not collected: the bus is gone.
        """
        int_ids = _check_unique_ids(ids, "read_states")
        result = ReadResult()
        end = None if budget_s is None else time.monotonic() + budget_s
        self._port.reply_cap_ms = None if end is None else end * 1000.0
        expected_s = self._expected_read_s() if end is not None else 0.0
        try:
            for index, servo_id in enumerate(int_ids):
                self._wait_out_late_reply(servo_id)  # not part of how long a read takes
                t0 = time.monotonic()
                if end is not None and end - t0 < expected_s:
                    result.skipped.extend(int_ids[index:])
                    break
                try:
                    result.states[servo_id] = self._read_state(servo_id)
                    done = time.monotonic()
                    self._read_times.append((done, done - t0))
                except PortGone:
                    raise
                except BusTimeout as err:
                    result.failed[servo_id] = _late(err) if self._port.capped else err
                except BusError as err:
                    result.failed[servo_id] = err
        finally:
            self._port.reply_cap_ms = None
        return result

    def _expected_read_s(self) -> float:
        """How long a state read takes here (s), from the successful ones done within
        READ_TIME_MEMORY_S: their READ_TIME_RANK quantile when there are READ_TIME_FEW_READS or
        more, else the longest; with none, the wire time of request and reply. Forgetting old
        reads matters: while the estimate exceeds the budget no read starts, so nothing else
        would ever bring it down again."""
        horizon = time.monotonic() - READ_TIME_MEMORY_S
        while self._read_times and self._read_times[0][0] < horizon:
            self._read_times.popleft()
        if not self._read_times:
            return state_read_s(self.baud)
        durations = sorted(duration for _, duration in self._read_times)
        if len(durations) < READ_TIME_FEW_READS:
            return durations[-1]
        return durations[math.ceil(READ_TIME_RANK * len(durations)) - 1]

    def set_torque(self, ids: Sequence[int], enabled: bool) -> None:
        """Write Torque Enable (1 or 0) to every id, waiting for each reply, also past servos
        that fail; then raise TorqueFailed naming each that failed (`write_torque_each`).

        All ids are checked before the first write (ValueError: nothing sent).
        """
        write_torque_each(self.write, _check_unique_ids(ids, "set_torque"), enabled)

    # --- internals -----------------------------------------------------------------------------
    def _read_state(self, servo_id: int) -> ServoState:
        data, error = self._read_block(
            servo_id, STATE_BLOCK_ADDRESS, STATE_BLOCK_SIZE, "read state"
        )
        return decode_state_block(servo_id, data, error)

    def _read_raw(self, servo_id: int, control_item: ControlItem) -> tuple[int, int]:
        """(value, error byte) of one item; raises on communication failure."""
        data, error = self._read_block(
            servo_id, control_item.address, control_item.size, f"read {control_item.name}"
        )
        value = data[0] if control_item.size == 1 else data[0] | data[1] << 8
        return value, error

    def _read_block(
        self, servo_id: int, address: int, size: int, operation: str
    ) -> tuple[list[int], int]:
        """(`size` data bytes, error byte) of one READ; raises unless the reply is that READ's.

        A reply without data but with error bits raises ServoAlarm (value None), or
        InstructionCorrupted for the checksum bit (with data or without).
        """
        with self._transaction(servo_id, operation):
            data, result, error = self._packets.readTxRx(self._port, servo_id, address, size)
        self._raise_for(result, servo_id, operation)
        if len(data) == size and self._port.last_packet_matches(size):
            if error & AlarmBits.CHECKSUM:  # the READ arrived damaged: the data is not its answer
                raise reply_error(servo_id, error)
            return data, error
        if error and self._port.last_packet_matches(0):
            raise reply_error(servo_id, error)
        raise self._mismatched(servo_id, operation)

    def _check_reply_shape(self, servo_id: int, operation: str, n_params: int) -> None:
        """Raise CorruptPacket unless the reply the SDK accepted had `n_params` data bytes."""
        if not self._port.last_packet_matches(n_params):
            raise self._mismatched(servo_id, operation)

    @contextmanager
    def _transaction(self, servo_id: int, operation: str) -> Iterator[None]:
        """One SDK exchange: serialised, port errors → PortGone, `is_using` reset on error."""
        with self._lock:
            if self._gone is not None:
                raise PortGone(self._gone.message, self._gone.fix, servo_id)
            if not self._port.is_open:
                raise PortGone(
                    f"serial port {self.port_name!r} is not open ({operation})",
                    fix="call open() (or use the bus as a context manager) first",
                    servo_id=servo_id,
                )
            self._wait_out_late_reply(servo_id)
            try:
                yield
            except _PORT_ERRORS as err:
                self._port.is_using = False
                what = (
                    f"stopped taking bytes for {write_timeout_s(self.baud):.2f} s"
                    if isinstance(err, serial.SerialTimeoutException)
                    else "vanished"
                )
                self._gone = PortGone(
                    f"serial port {self.port_name!r} {what} during {operation} "
                    f"(servo {servo_id}): {err}",
                    fix="check the U2D2's USB cable (plug it back in)",
                    servo_id=servo_id,
                )
                self.close()
                raise self._gone from err
            except IndexError as err:  # the SDK indexes a malformed reply
                self._port.is_using = False
                self._expect_late_reply(servo_id)
                raise CorruptPacket(
                    f"servo {servo_id}: malformed reply during {operation}",
                    fix="check cabling and that only one program drives the bus",
                    servo_id=servo_id,
                ) from err
            finally:
                # The SDK clears is_using itself on every normal path; make sure, whatever
                # happened, that the next call is not refused with COMM_PORT_BUSY.
                self._port.is_using = False

    def _raise_for(self, result: int, servo_id: int, operation: str) -> None:
        """Raise the typed error for an SDK COMM_* result (nothing for COMM_SUCCESS)."""
        error = comm_result_error(result, servo_id, operation, self.port_name, self.baud)
        if error is None:
            return
        if isinstance(error, PortGone):
            self._gone = error
            self.close()
        elif isinstance(error, BusTimeout | CorruptPacket):
            self._expect_late_reply(servo_id)
        raise error

    def _mismatched(self, servo_id: int, operation: str) -> CorruptPacket:
        """The error for a reply of the wrong shape; that servo's own reply may still come."""
        self._expect_late_reply(servo_id)
        return CorruptPacket(
            f"servo {servo_id}: the reply to {operation} has the wrong length (a late reply to an "
            "earlier request, or a damaged packet); it was discarded",
            fix="if this repeats, check cabling and that only one program drives the bus",
            servo_id=servo_id,
        )

    def _expect_late_reply(self, servo_id: int) -> None:
        """Note that `servo_id`'s reply to the exchange just ended may still arrive, for as
        long again as that exchange's deadline."""
        if servo_id != BROADCAST_ID:
            window_s = max(self._port.armed_timeout_ms, 0.0) / 1000.0
            self._late_reply_until[servo_id] = time.monotonic() + window_s

    def _wait_out_late_reply(self, servo_id: int) -> None:
        """Before a new exchange with a servo whose last reply failed: wait until that reply
        would have come, so the SDK's input flush before sending drops it.

        A Protocol 1.0 status names the servo but not the instruction, so a late reply during
        the next READ of the same servo and length would be taken for that READ's. Replies of
        other servos name another id, which the SDK never accepts: no wait for them. Budgeted
        reads (`read_states` in the control loop) do not wait; they read each servo at most
        once per call and the next call starts past it.
        """
        if self._port.reply_cap_ms is not None:
            return
        until = self._late_reply_until.pop(servo_id, None)
        if until is None:
            return
        remaining = until - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)


def _late(err: BusTimeout) -> LateReply:
    """The timeout `err` of a read whose wait the time budget cut short, as a LateReply."""
    return LateReply(
        f"{err.message} before the tick's read budget ran out",
        fix=err.fix,
        servo_id=err.servo_id,
    )


def comm_result_error(
    result: int, servo_id: int, operation: str, port_name: str = "", baud: int = 0
) -> BusError | None:
    """The typed error for a dynamixel_sdk COMM_* result code, or None for COMM_SUCCESS."""
    where = f"servo {servo_id}" if servo_id != BROADCAST_ID else "broadcast"
    if result == sdk_def.COMM_SUCCESS:
        return None
    if result == sdk_def.COMM_RX_TIMEOUT:
        return BusTimeout(
            f"{where}: no reply to {operation} on {port_name} at {baud} baud",
            fix="check the servo's power, cable, id and baud rate (robotctl scan)",
            servo_id=servo_id,
        )
    if result == sdk_def.COMM_RX_CORRUPT:
        return CorruptPacket(
            f"{where}: corrupt or incomplete reply to {operation} on {port_name}",
            fix="check cabling, that no two servos share an id, and that only one program "
            "drives the bus",
            servo_id=servo_id,
        )
    if result in (sdk_def.COMM_TX_FAIL, sdk_def.COMM_PORT_BUSY):
        return PortGone(
            f"{where}: could not send {operation} on {port_name} (dynamixel_sdk result {result})",
            fix="check the U2D2's USB cable (plug it back in)",
            servo_id=servo_id,
        )
    return BusError(
        f"{where}: {operation} failed with dynamixel_sdk result {result}",
        fix="this is a driver bug; report it with the command that triggered it",
        servo_id=servo_id,
    )


def _open_fix(err: BaseException) -> str:
    text = str(err)
    if "ermission" in text:
        return "add your user to the 'dialout' group (sudo usermod -aG dialout $USER), log in again"
    if "Inappropriate ioctl" in text:
        return "that path is not a serial device: pass the U2D2 port (/dev/ttyUSB0, --port auto)"
    if "No such file" in text or "could not open" in text:
        return "check the path (robotctl scan --port auto finds a U2D2) and the USB cable"
    return "check that no other program has the port open and that the U2D2 is plugged in"


def _check_unique_ids(ids: Sequence[Any], operation: str) -> list[int]:
    """`ids` as ints; ValueError on a bad or repeated id."""
    int_ids = [_check_id(servo_id) for servo_id in ids]
    if len(set(int_ids)) != len(int_ids):
        duplicates = sorted({i for i in int_ids if int_ids.count(i) > 1})
        raise ValueError(f"{operation} got duplicate servo ids {duplicates}; give each id once")
    return int_ids


def _check_writable(control_item: ControlItem, value: Any) -> int:
    """`value` as an int; raises ValueError for a read-only item or a value out of range."""
    if control_item.access != "RW":
        raise ValueError(
            f"control-table item {control_item.name!r} is read-only; it cannot be written"
        )
    as_int = _as_int(value)
    if as_int is None:
        raise ValueError(f"value for {control_item.name!r} must be an integer, got {value!r}")
    if not control_item.min <= as_int <= control_item.max:
        raise ValueError(
            f"value {value} for {control_item.name!r} is out of range "
            f"{control_item.min}..{control_item.max}"
        )
    return as_int


def _check_goals(
    ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None
) -> tuple[list[int], list[int], list[int] | None]:
    """Validate write_goals arguments; returns them as plain int lists."""
    if len(ticks) != len(ids):
        raise ValueError(f"write_goals got {len(ids)} ids but {len(ticks)} goal positions")
    if speeds is not None and len(speeds) != len(ids):
        raise ValueError(f"write_goals got {len(ids)} ids but {len(speeds)} speeds")
    int_ids = _check_unique_ids(ids, "write_goals")
    int_ticks = _check_range("goal position", int_ids, ticks, MAX_TICKS)
    int_speeds = None
    if speeds is not None:
        int_speeds = _check_range("moving speed", int_ids, speeds, MAX_JOINT_SPEED)
    data_length = 2 if speeds is None else 4
    if sync_write_packet_bytes(len(int_ids), data_length) > SYNC_WRITE_MAX_PACKET:
        most = (SYNC_WRITE_MAX_PACKET - 8) // (1 + data_length)
        raise ValueError(
            f"write_goals for {len(int_ids)} servos does not fit one sync-write packet "
            f"(at most {most} servos with {data_length} data bytes each)"
        )
    return int_ids, int_ticks, int_speeds


def _check_range(what: str, ids: Sequence[int], values: Sequence[Any], top: int) -> list[int]:
    checked = []
    for servo_id, value in zip(ids, values, strict=True):
        as_int = _as_int(value)
        if as_int is None or not 0 <= as_int <= top:
            raise ValueError(f"{what} {value!r} for servo {servo_id} is out of range 0..{top}")
        checked.append(as_int)
    return checked
