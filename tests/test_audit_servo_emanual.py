"""Audit of the emulator and the driver against the ROBOTIS AX-12A e-manual and Protocol 1.0.

Each test pins one point where the emulator and the driver, written together, shared a reading
of the real servo that CI could not contradict:

- Return Delay Time and the reply deadline: a servo replies only after it has received the whole
  instruction and waited its Return Delay Time (up to 254 × 2 µs); dynamixel_sdk arms its reply
  deadline as soon as the instruction is handed to the OS. With 1 ms of latency instead of the
  SDK's 16 ms, the driver timed out every read at 19200 and 9600 baud once the line is timed.
- Alarm Shutdown covers every error bit (e-manual: Alarm LED/Shutdown, Goal Position): an angle
  limit, range, checksum or instruction error whose bit is in Shutdown (18) makes the output 0 %
  by setting Torque Limit (34) to 0, which only a non-zero Torque Limit write undoes.
- Temperature Limit (11) takes 0..100 °C (e-manual), not 0..150.
- Recovery from a shutdown is a non-zero Torque Limit (or a power cycle), not Torque Enable.
"""

from __future__ import annotations

import pytest

from robot_ctl.hal.control_table import CONTROL_TABLE
from robot_ctl.hal.dynamixel_bus import MAX_RETURN_DELAY_S, DynamixelBus
from robot_ctl.hal.errors import AlarmBits, BusTimeout, CorruptPacket, ServoAlarm
from sim_backend.protocol1 import Instruction, InstructionFramer, build_instruction, parse_status
from sim_backend.protocol_server import Protocol1Server
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

SHUTDOWN = 18
TORQUE_LIMIT = 34


class FixedClock:
    """A clock that moves only when told (seconds)."""

    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def u16(data: bytes | bytearray, at: int = 0) -> int:
    return data[at] | data[at + 1] << 8


def exchange(server: Protocol1Server, raw: bytes) -> int:
    """Send one instruction packet; the error byte of its status reply."""
    (packet,) = InstructionFramer().feed(raw, 0.0)
    reply = server.handle(packet)
    assert reply is not None
    return parse_status(reply.data).error


# --------------------------------------------------------------------------- reply deadline
@pytest.mark.parametrize("baud", [19_200, 9_600])
def test_reads_succeed_at_low_baud_rates_on_a_timed_line(baud: int) -> None:
    """Factory Return Delay Time (250 = 0.5 ms) and the default 1 ms latency: a READ must be
    answered before the deadline, which has to cover the instruction's own wire time.

    A deadline without it timed out every read. The emulator is a thread of this process and
    paces its reply byte by byte, so a host stall of a few ms makes one reply late: at least
    half the reads must succeed (5 of 10 did under an injected 7 stalls/s of up to 25 ms), and
    any that fail must fail as a lost or cut reply."""
    servos = {2: AX12AServo(2, baud_rate=round(2_000_000 / baud - 1))}
    outcomes: list[str] = []
    with (
        VirtualU2D2(servos=servos, baud=baud, wire_timing=True) as u2d2,
        DynamixelBus(u2d2.port_path, baud=baud) as bus,
    ):
        for _ in range(5):
            try:
                outcomes.append("ok" if bus.read(2, "present_position") == 512 else "wrong")
            except (BusTimeout, CorruptPacket) as err:
                outcomes.append(type(err).__name__)
            result = bus.read_states([2])
            outcomes.append("ok" if list(result.states) == [2] else repr(result.failed))
    assert "wrong" not in outcomes and outcomes.count("ok") >= 5, outcomes


def test_reply_timeout_counts_request_wire_time_and_the_longest_return_delay() -> None:
    bus = DynamixelBus("/dev/null", baud=9_600)
    byte_s = 10 / 9_600
    # READ of the 11-byte state block: 8 bytes out, 17 back, then latency and slack.
    floor = (8 + 17) * byte_s + MAX_RETURN_DELAY_S + 2 * bus.latency_timer_ms / 1000
    assert bus.reply_timeout_s(17, request_bytes=8) == pytest.approx(floor + 0.002)
    assert pytest.approx(254 * 2e-6) == MAX_RETURN_DELAY_S


# --------------------------------------------------------------------------- shutdown
def test_angle_limit_error_in_the_shutdown_mask_makes_the_output_zero() -> None:
    clock = FixedClock()
    mask = 36 | AlarmBits.ANGLE_LIMIT
    servo = AX12AServo(1, clock=clock, ccw_angle_limit=600, shutdown=mask)
    assert servo.write_memory(24, b"\x01") == 0  # torque on
    error = servo.write_memory(30, (700).to_bytes(2, "little"))
    assert error & AlarmBits.ANGLE_LIMIT
    assert u16(servo.read_memory(TORQUE_LIMIT, 2)) == 0  # e-manual: motor output 0 %
    clock.t += 1.0
    assert servo.present_position == 512  # limp: it does not move to the clamped goal
    assert servo.write_memory(24, b"\x01") == 0  # torque enable alone does not restore it
    clock.t += 1.0
    assert servo.present_position == 512
    assert servo.write_memory(TORQUE_LIMIT, (1023).to_bytes(2, "little")) == 0
    clock.t += 1.0
    assert servo.present_position == 600  # a non-zero Torque Limit restores the output


def test_angle_limit_error_outside_the_shutdown_mask_keeps_the_torque() -> None:
    servo = AX12AServo(1, clock=FixedClock(), ccw_angle_limit=600)  # factory Shutdown 36
    assert servo.write_memory(30, (700).to_bytes(2, "little")) & AlarmBits.ANGLE_LIMIT
    assert u16(servo.read_memory(TORQUE_LIMIT, 2)) == 1023


@pytest.mark.parametrize(
    ("bit", "packet"),
    [
        (AlarmBits.RANGE, build_instruction(1, Instruction.WRITE, bytes((24, 2)))),
        (AlarmBits.INSTRUCTION, build_instruction(1, Instruction.ACTION)),
        (
            AlarmBits.CHECKSUM,
            build_instruction(1, Instruction.WRITE, bytes((25, 1)))[:-1] + b"\x00",
        ),
    ],
    ids=["range", "instruction", "checksum"],
)
def test_instruction_errors_in_the_shutdown_mask_shut_the_servo_down(
    bit: AlarmBits, packet: bytes
) -> None:
    servo = AX12AServo(1, clock=FixedClock(), shutdown=36 | bit)
    server = Protocol1Server({1: servo})
    assert exchange(server, packet) & bit
    assert u16(servo.read_memory(TORQUE_LIMIT, 2)) == 0
    # Outside the mask the same error leaves Torque Limit alone.
    other = AX12AServo(1, clock=FixedClock())
    assert exchange(Protocol1Server({1: other}), packet) & bit
    assert u16(other.read_memory(TORQUE_LIMIT, 2)) == 1023


def test_alarm_fix_names_torque_limit_not_torque_enable_as_the_recovery() -> None:
    for bits in (AlarmBits.OVERLOAD, AlarmBits.OVERHEATING):
        fix = ServoAlarm(3, int(bits)).fix
        assert "Torque Limit" in fix and "power-cycle" in fix
        assert "or re-enable torque" not in fix


# --------------------------------------------------------------------------- control table
def test_temperature_limit_range_is_the_e_manuals_0_to_100() -> None:
    item = CONTROL_TABLE["temperature_limit"]
    assert (item.min, item.max, item.default) == (0, 100, 70)
    servo = AX12AServo(1, clock=FixedClock())
    assert servo.write_memory(11, bytes((101,))) & AlarmBits.RANGE
    assert servo.memory[11] == 70
    with pytest.raises(ValueError, match=r"0\.\.100"):
        DynamixelBus("/dev/null").write(1, "temperature_limit", 120)


def test_punch_below_0x20_is_a_range_error() -> None:
    """e-manual, Punch (48): values from 0x20 to 0x3FF; a lower write is refused, memory kept."""
    servo = AX12AServo(1)
    assert servo.write_memory(48, bytes((31, 0))) & AlarmBits.RANGE
    assert servo.memory[48] == 32
    assert servo.write_memory(48, bytes((32, 0))) == 0
