"""The `ServoBus` contract: ONE set of tests, run unchanged against both drivers.

- `dynamixel`: the real driver, `DynamixelBus` (dynamixel_sdk), on the pty of a `VirtualU2D2`
  whose byte-level AX-12A emulator serves it on a thread;
- `loopback`: `LoopbackBus`, the same servo models served in-process without a pty.

Both get servos 1..4 (AX-12A, firmware 24, at 512 ticks, Return Delay Time 0) and a
`FaultInjector`. Observations go through the bus itself, so a test cannot pass on one driver by
peeking at emulator internals the other lacks.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from robot_ctl.errors import ExitCode
from robot_ctl.hal.bus import TORQUE_WRITE_ATTEMPTS, ServoBus, ServoState
from robot_ctl.hal.control_table import AX12A_MODEL_NUMBER, CONTROL_TABLE
from robot_ctl.hal.dynamixel_bus import DynamixelBus, reply_deadline_ms
from robot_ctl.hal.errors import (
    AlarmBits,
    BusTimeout,
    CorruptPacket,
    InstructionCorrupted,
    LateReply,
    PingOnly,
    ServoAlarm,
    TorqueFailed,
)
from robot_ctl.hal.units import RAD_S_PER_SPEED_UNIT, ticks_to_rad
from sim_backend.faults import FaultInjector
from sim_backend.loopback import LoopbackBus
from sim_backend.protocol1 import Instruction
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

IDS = (1, 2, 3, 4)
ABSENT_ID = 9
FIRMWARE = 24
TEST_LATENCY_MS = 10.0
"""The real driver's reply timeout here is 2 × 10 + 2 = 22 ms, not the default ~4 ms: the
emulator is a thread of this process on a shared 2-core machine and may be descheduled for a few
ms. The default timeout itself is tested in test_bus_faults.py."""
CALL_BOUND_S = 0.25
"""No single-servo call may take longer than this, whatever the fault."""


@dataclass
class Rig:
    """A bus under test with its fault injector; `kind` names the driver."""

    kind: str
    bus: ServoBus
    faults: FaultInjector


def make_servos() -> dict[int, AX12AServo]:
    """Servos 1..4 at the centre, answering without return delay."""
    return {i: AX12AServo(i, firmware=FIRMWARE, return_delay_time=0) for i in IDS}


@pytest.fixture(params=["dynamixel", "loopback"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    """Each contract test runs once per driver."""
    faults = FaultInjector()
    if request.param == "dynamixel":
        with VirtualU2D2(servos=make_servos(), faults=faults) as u2d2:
            bus = DynamixelBus(u2d2.port_path, latency_timer_ms=TEST_LATENCY_MS)
            with bus:
                yield Rig("dynamixel", bus, faults)
    else:
        # the real driver's timeout for a state read here (1 Mbps: 0.01 ms per byte)
        timeout_s = reply_deadline_ms(0.01, 8, 17, TEST_LATENCY_MS) / 1000
        with LoopbackBus(servos=make_servos(), faults=faults, reply_timeout_s=timeout_s) as bus:
            yield Rig("loopback", bus, faults)


def wait_for_states(
    bus: ServoBus, ids: tuple[int, ...], done: Callable[[dict[int, ServoState]], bool]
) -> list[tuple[float, dict[int, ServoState]]]:
    """Sample `read_states(ids)` every ~5 ms until `done(states)` or 2 s; (t, states) samples.

    A sample with a failed read is left out (the emulator shares this process, and a host
    stall can cut a reply), but more than a few of them fail the test."""
    samples: list[tuple[float, dict[int, ServoState]]] = []
    failures: list[dict[int, Exception]] = []
    start = time.monotonic()
    while time.monotonic() - start < 2.0:
        result = bus.read_states(ids)
        if result.failed:
            failures.append(result.failed)
            assert len(failures) <= 3, failures
            continue
        samples.append((time.monotonic() - start, result.states))
        if done(result.states):
            return samples
        time.sleep(0.005)
    pytest.fail(f"servos {ids} never reached the expected state; last: {samples[-1]}")


# --------------------------------------------------------------------------- ping and scan
def test_ping_reports_model_and_firmware(rig: Rig) -> None:
    for servo_id in IDS:
        info = rig.bus.ping(servo_id)
        assert (info.id, info.model, info.firmware) == (servo_id, AX12A_MODEL_NUMBER, FIRMWARE)


def test_a_servo_in_alarm_or_hit_by_noise_still_pings_alike_on_both_drivers(rig: Rig) -> None:
    rig.faults.set_error_bits(2, int(AlarmBits.OVERHEATING))
    assert rig.bus.ping(2).model == AX12A_MODEL_NUMBER  # present; reads report the alarm
    rig.faults.clear()
    rig.faults.damage_instructions(1, servo_id=2, instruction=Instruction.PING)
    assert rig.bus.ping(2).model == AX12A_MODEL_NUMBER  # its answer proves it is there
    rig.faults.damage_instructions(1, servo_id=2, instruction=Instruction.READ)
    with pytest.raises(CorruptPacket):  # the model number it answered is not one
        rig.bus.ping(2)


def test_ping_of_an_absent_id_times_out_promptly(rig: Rig) -> None:
    with pytest.raises(BusTimeout) as caught:
        start = time.monotonic()
        rig.bus.ping(ABSENT_ID)
    assert time.monotonic() - start < CALL_BOUND_S
    assert caught.value.servo_id == ABSENT_ID


def test_scan_finds_exactly_the_servos_present(rig: Rig) -> None:
    found = rig.bus.scan(range(0, 12))
    assert [info.id for info in found] == list(IDS)


# --------------------------------------------------------------------------- shared ids
def share_id_1(rig: Rig) -> None:
    """Renumber servo 3 to id 1, so two servos share id 1 (as after a RESET, or a second new
    servo plugged in). Its reply comes from it alone: it is the only servo at id 3."""
    rig.bus.write(3, "id", 1)


def test_servos_sharing_an_id_never_give_a_clean_reply(rig: Rig) -> None:
    """Both servos at id 1 answer at once and their replies collide on the line."""
    share_id_1(rig)
    for call in (
        lambda: rig.bus.ping(1),
        lambda: rig.bus.read(1, "present_position"),
        lambda: rig.bus.write(1, "led", 1),
    ):
        start = time.monotonic()
        with pytest.raises(CorruptPacket) as caught:
            call()
        assert time.monotonic() - start < CALL_BOUND_S
        assert caught.value.servo_id == 1
    result = rig.bus.read_states([1, 2])
    assert isinstance(result.failed[1], CorruptPacket) and list(result.states) == [2]


def test_an_instruction_to_a_shared_id_reaches_every_servo_at_it(rig: Rig) -> None:
    share_id_1(rig)
    with pytest.raises(CorruptPacket):  # both take id 7; their replies collide
        rig.bus.write(1, "id", 7)
    with pytest.raises(BusTimeout):  # neither is left at id 1
        rig.bus.ping(1)
    with pytest.raises(CorruptPacket):  # and both answer at 7
        rig.bus.ping(7)


# --------------------------------------------------------------------------- items by name
SAFE_VALUES: dict[str, int] = {
    # a valid, non-default value per writable item that keeps the servo talking at 1 Mbps
    "baud_rate": 1,  # 1 Mbps: rewriting the bus rate keeps the servo reachable
    "return_delay_time": 10,
    "cw_angle_limit": 100,
    "ccw_angle_limit": 900,
    "temperature_limit": 80,
    "min_voltage_limit": 55,
    "max_voltage_limit": 150,
    "max_torque": 800,
    "status_return_level": 2,  # lower levels would silence WRITE replies
    "alarm_led": 4,
    "shutdown": 37,
    "torque_enable": 1,
    "led": 1,
    "cw_compliance_margin": 2,
    "ccw_compliance_margin": 3,
    "cw_compliance_slope": 64,
    "ccw_compliance_slope": 16,
    "goal_position": 530,
    "moving_speed": 300,
    "torque_limit": 700,
    "punch": 40,
    "lock": 1,  # last: it locks the EEPROM
}
WRITABLE = [name for name, it in CONTROL_TABLE.items() if it.access == "RW"]
READ_ONLY = [name for name, it in CONTROL_TABLE.items() if it.access == "R"]


def test_every_writable_item_has_a_safe_test_value() -> None:
    assert sorted(SAFE_VALUES) == sorted(set(WRITABLE) - {"id"})


def test_every_writable_item_reads_back_what_was_written(rig: Rig) -> None:
    for name, value in SAFE_VALUES.items():
        rig.bus.write(2, name, value)
        assert rig.bus.read(2, name) == value, name


def test_every_item_reads_by_name(rig: Rig) -> None:
    values = {name: rig.bus.read(1, name) for name in CONTROL_TABLE}
    assert values["model_number"] == AX12A_MODEL_NUMBER
    assert values["firmware_version"] == FIRMWARE
    assert values["id"] == 1
    assert values["present_position"] == 512
    assert values["return_delay_time"] == 0
    assert values["present_voltage"] == 112  # 11.2 V supply
    for name, value in values.items():
        it = CONTROL_TABLE[name]
        assert it.min <= value <= it.max, name


def test_writing_the_id_moves_the_servo_to_the_new_id(rig: Rig) -> None:
    rig.bus.write(3, "id", 30)
    assert rig.bus.ping(30).id == 30
    with pytest.raises(BusTimeout):
        rig.bus.ping(3)


def test_unknown_item_names_the_known_ones(rig: Rig) -> None:
    with pytest.raises(KeyError, match="goal_position"):
        rig.bus.read(1, "goal_positon")
    with pytest.raises(KeyError, match="goal_position"):
        rig.bus.write(1, "goal_positon", 10)


@pytest.mark.parametrize("name", READ_ONLY)
def test_writing_a_read_only_item_is_refused_and_changes_nothing(rig: Rig, name: str) -> None:
    before = rig.bus.read(1, name)
    new = (before + 1) % 256
    refused = _refusal(lambda: rig.bus.write(1, name, new))
    assert refused, f"write of read-only {name} was accepted"
    assert rig.bus.read(1, name) == before


@pytest.mark.parametrize(
    ("name", "value"),
    [("goal_position", 1024), ("torque_enable", 2), ("cw_compliance_slope", 255),
     ("status_return_level", 3), ("min_voltage_limit", 49), ("max_torque", 1024)],
)  # fmt: skip
def test_out_of_range_value_is_refused_and_changes_nothing(rig: Rig, name: str, value: int) -> None:
    before = rig.bus.read(1, name)
    assert _refusal(lambda: rig.bus.write(1, name, value)), f"{name}={value} was accepted"
    assert rig.bus.read(1, name) == before


def _refusal(write: Callable[[], None]) -> bool:
    """True when `write()` was refused: ValueError before sending, or the servo's range error.

    The two drivers differ here (the real one checks the control table before sending; the
    loopback one lets the emulated servo answer with its range error bit); both refuse and
    neither changes the register, which is the contract.
    """
    try:
        write()
    except ValueError:
        return True
    except ServoAlarm as alarm:
        return bool(alarm.error_byte & AlarmBits.RANGE)
    return False


def test_values_that_are_not_integers_are_refused(rig: Rig) -> None:
    with pytest.raises(ValueError):
        rig.bus.write(1, "goal_position", 512.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        rig.bus.read(300, "goal_position")


# --------------------------------------------------------------------------- sync write
def test_write_goals_moves_the_servos_toward_their_goals(rig: Rig) -> None:
    rig.bus.set_torque(IDS, True)
    goals = {1: 700, 2: 300, 3: 512, 4: 600}
    rig.bus.write_goals(list(goals), list(goals.values()))
    samples = wait_for_states(
        rig.bus,
        IDS,
        lambda states: all(
            states[i].position_ticks == g and not states[i].moving for i, g in goals.items()
        ),
    )
    # present position approaches the goal over time: monotonic, and seen in between
    trace = [states[1].position_ticks for _, states in samples]
    assert trace == sorted(trace)
    assert any(512 < p < 700 for p in trace)
    assert any(states[1].moving for _, states in samples)
    trace2 = [states[2].position_ticks for _, states in samples]
    assert trace2 == sorted(trace2, reverse=True)
    # 59 rpm no-load: 188 ticks take ~160 ms, so not instantly and not slowly
    assert 0.04 < samples[-1][0] < 0.5


def test_write_goals_with_speeds_sets_both_registers_and_limits_the_speed(rig: Rig) -> None:
    rig.bus.set_torque(IDS, True)
    rig.bus.write_goals([1, 2], [800, 800], speeds=[100, 1000])
    assert [rig.bus.read(i, "goal_position") for i in (1, 2)] == [800, 800]
    assert [rig.bus.read(i, "moving_speed") for i in (1, 2)] == [100, 1000]
    time.sleep(0.05)
    states = rig.bus.read_states([1, 2]).states
    slow, fast = states[1], states[2]
    assert slow.moving and fast.moving
    assert slow.position_ticks < fast.position_ticks
    # present speed reports the commanded rate: 100 units = 11.1 rpm, counter-clockwise (+)
    assert slow.speed_rad_s == pytest.approx(100 * RAD_S_PER_SPEED_UNIT, rel=0.05)
    assert fast.speed_rad_s > 5 * slow.speed_rad_s


def test_write_goals_leaves_servos_not_named_alone(rig: Rig) -> None:
    rig.bus.write_goals([2, 4], [100, 900])
    goals = [rig.bus.read(i, "goal_position") for i in IDS]
    assert goals == [512, 100, 512, 900]


@pytest.mark.parametrize(
    ("ids", "ticks", "speeds"),
    [
        ([1, 2], [500], None),  # unequal lengths
        ([1, 2], [500, 600], [100]),  # unequal speeds
        ([1, 1], [500, 600], None),  # duplicate id
        ([1, 254], [500, 600], None),  # broadcast id is no servo
        ([1, -1], [500, 600], None),  # negative id
        ([1, 2], [500, 1024], None),  # tick out of range
        ([1, 2], [-1, 600], None),  # negative tick
        ([1, 2], [500, 600], [100, 1024]),  # speed out of range
        ([1, 2], [500.0, 600], None),  # not an integer
    ],
)
def test_write_goals_refuses_bad_arguments_and_sends_nothing(
    rig: Rig, ids: list[int], ticks: list[int], speeds: list[int] | None
) -> None:
    with pytest.raises(ValueError):
        rig.bus.write_goals(ids, ticks, speeds)
    assert [rig.bus.read(i, "goal_position") for i in (1, 2)] == [512, 512]
    # and the bus still works: nothing half-sent, no port left busy
    rig.bus.write_goals([1, 2], [520, 530])
    assert [rig.bus.read(i, "goal_position") for i in (1, 2)] == [520, 530]


def test_write_goals_accepts_numpy_integers(rig: Rig) -> None:
    np = pytest.importorskip("numpy")
    rig.bus.write_goals(np.array([1, 2]), np.array([400, 450], dtype=np.int64))
    assert [rig.bus.read(i, "goal_position") for i in (1, 2)] == [400, 450]


# --------------------------------------------------------------------------- states and torque
def test_read_states_reports_every_field_in_si_units(rig: Rig) -> None:
    rig.bus.write(3, "torque_enable", 1)
    rig.bus.write(3, "goal_position", 100)  # clockwise: negative speed
    time.sleep(0.03)
    result = rig.bus.read_states(IDS)
    assert sorted(result.states) == list(IDS)
    assert not result.failed and not result.skipped
    for servo_id, state in result.states.items():
        assert state.id == servo_id
        assert state.position_rad == pytest.approx(ticks_to_rad(state.position_ticks))
        assert state.voltage_v == pytest.approx(11.2)
        assert 20.0 <= state.temperature_c <= 40.0
        assert state.error_byte == 0
    idle, moving = result.states[1], result.states[3]
    assert idle.position_ticks == 512 and idle.position_rad == 0.0
    assert idle.speed_rad_s == 0.0 and idle.load == 0.0 and not idle.moving
    assert moving.moving
    assert moving.position_ticks < 512 and moving.position_rad < 0.0
    # the no-load speed, 59 rpm (e-manual) = 6.18 rad/s, clockwise
    assert -6.6 < moving.speed_rad_s < -5.8
    assert -1.0 <= moving.load < 0.0


def test_read_states_and_set_torque_refuse_bad_ids_before_sending(rig: Rig) -> None:
    with pytest.raises(ValueError):
        rig.bus.read_states([1, 1])
    with pytest.raises(ValueError):
        rig.bus.set_torque([1, 300], True)
    assert rig.bus.read(1, "torque_enable") == 0


def test_torque_on_and_off(rig: Rig) -> None:
    rig.bus.set_torque([1, 2], True)
    assert [rig.bus.read(i, "torque_enable") for i in IDS] == [1, 1, 0, 0]
    rig.bus.set_torque([1], False)
    assert [rig.bus.read(i, "torque_enable") for i in IDS] == [0, 1, 0, 0]
    # torque off: the servo does not move ...
    time.sleep(0.05)
    assert rig.bus.read_states([1]).states[1].position_ticks == 512
    # ... until a goal is written: that switches an AX-12A's torque on again
    rig.bus.write_goals([1, 2], [700, 700])
    assert [rig.bus.read(i, "torque_enable") for i in (1, 2)] == [1, 1]
    time.sleep(0.05)
    states = rig.bus.read_states([1, 2]).states
    assert states[1].position_ticks > 512 and states[2].position_ticks > 512


def test_set_torque_writes_past_an_absent_servo_then_names_it(rig: Rig) -> None:
    with pytest.raises(TorqueFailed) as caught:
        rig.bus.set_torque([1, ABSENT_ID, 2], True)
    assert sorted(caught.value.failed) == [ABSENT_ID]
    assert isinstance(caught.value.failed[ABSENT_ID], BusTimeout)
    assert f"[{ABSENT_ID}]" in caught.value.message
    assert [rig.bus.read(i, "torque_enable") for i in (1, 2)] == [1, 1]


def test_torque_off_reaches_every_servo_past_an_overloaded_one(rig: Rig) -> None:
    rig.bus.set_torque(IDS, True)
    rig.faults.set_error_bits(2, int(AlarmBits.OVERLOAD))
    rig.bus.set_torque(IDS, False)  # the overloaded servo carried the write out: no error
    rig.faults.clear()
    assert [rig.bus.read(i, "torque_enable") for i in IDS] == [0, 0, 0, 0]


def test_torque_off_reports_a_servo_that_refused_the_instruction(rig: Rig) -> None:
    rig.bus.set_torque(IDS, True)
    rig.faults.set_error_bits(3, int(AlarmBits.INSTRUCTION))
    with pytest.raises(TorqueFailed) as caught:
        rig.bus.set_torque(IDS, False)
    rig.faults.clear()
    assert sorted(caught.value.failed) == [3]
    assert [rig.bus.read(i, "torque_enable") for i in (1, 2, 4)] == [0, 0, 0]


def test_a_torque_off_damaged_on_the_wire_is_sent_again(rig: Rig) -> None:
    """A servo answers a damaged instruction with the checksum bit and does not carry it out: a
    torque off that met a noisy cable must be sent again, not counted as done or as an alarm."""
    rig.bus.set_torque(IDS, True)
    rig.faults.damage_instructions(1, servo_id=2)
    rig.bus.set_torque(IDS, False)
    assert [rig.bus.read(i, "torque_enable") for i in IDS] == [0, 0, 0, 0]


def test_instructions_damaged_every_time_are_a_bus_fault_not_an_alarm(rig: Rig) -> None:
    rig.bus.set_torque(IDS, True)
    rig.faults.damage_instructions(TORQUE_WRITE_ATTEMPTS, servo_id=3)
    with pytest.raises(TorqueFailed) as caught:
        rig.bus.set_torque(IDS, False)
    assert sorted(caught.value.failed) == [3]
    assert isinstance(caught.value.failed[3], InstructionCorrupted)
    assert caught.value.exit_code is ExitCode.BUS
    assert "damaged instruction" in caught.value.message
    assert "(servo 3 received a damaged instruction" in caught.value.message  # named once
    assert "servo 3: servo 3" not in caught.value.message, caught.value.message
    assert rig.bus.read(3, "torque_enable") == 1  # truly not carried out
    rig.faults.damage_instructions(1, servo_id=1)
    with pytest.raises(InstructionCorrupted) as read_error:
        rig.bus.read(1, "present_position")
    assert read_error.value.exit_code is ExitCode.BUS and "cable" in read_error.value.fix
    rig.faults.damage_instructions(1, servo_id=1)
    result = rig.bus.read_states([1, 2])
    assert isinstance(result.failed[1], InstructionCorrupted) and 2 in result.states
    rig.bus.set_torque([3], False)  # the line is clean again


# --------------------------------------------------------------------------- alarms
ALL_ALARMS = 0x7F


def test_alarm_carries_every_error_bit(rig: Rig) -> None:
    rig.faults.set_error_bits(2, 0x25)  # input voltage + overheating + overload
    with pytest.raises(ServoAlarm) as caught:
        rig.bus.read(2, "present_temperature")
    alarm = caught.value
    assert alarm.servo_id == 2
    assert alarm.error_byte == 0x25
    assert alarm.bits == ["input_voltage", "overheating", "overload"]
    assert 20 <= (alarm.value or 0) <= 40  # the value read is kept
    with pytest.raises(ServoAlarm) as caught_write:
        rig.bus.write(2, "led", 1)
    assert caught_write.value.error_byte & 0x25 == 0x25
    assert rig.bus.read(1, "present_temperature") > 0  # other servos unaffected


def test_alarm_with_every_bit_names_every_one(rig: Rig) -> None:
    """Every bit but checksum, which says the instruction arrived damaged (a bus fault)."""
    rig.faults.set_error_bits(1, ALL_ALARMS & ~AlarmBits.CHECKSUM)
    with pytest.raises(ServoAlarm) as caught:
        rig.bus.read(1, "present_position")
    assert caught.value.bits == [
        "input_voltage", "angle_limit", "overheating", "range", "overload", "instruction",
    ]  # fmt: skip
    rig.faults.set_error_bits(1, ALL_ALARMS)
    with pytest.raises(InstructionCorrupted, match="0x7F"):
        rig.bus.read(1, "present_position")


def test_read_states_keeps_the_state_and_reports_alarm_bits(rig: Rig) -> None:
    rig.faults.set_error_bits(3, 0x20)
    result = rig.bus.read_states(IDS)
    assert sorted(result.states) == list(IDS)
    assert result.states[3].error_byte == 0x20
    assert all(result.states[i].error_byte == 0 for i in (1, 2, 4))
    rig.faults.clear()
    assert rig.bus.read_states([3]).states[3].error_byte == 0


def test_an_angle_limit_goal_raises_the_angle_limit_alarm(rig: Rig) -> None:
    rig.bus.write(1, "ccw_angle_limit", 600)
    with pytest.raises(ServoAlarm) as caught:
        rig.bus.write(1, "goal_position", 700)
    assert caught.value.bits == ["angle_limit"]


# --------------------------------------------------------------------------- partial reads
def test_one_dropped_reply_fails_only_that_servo(rig: Rig) -> None:
    rig.faults.drop_replies(count=1, servo_id=2)
    start = time.monotonic()
    result = rig.bus.read_states(IDS)
    assert time.monotonic() - start < CALL_BOUND_S
    assert sorted(result.states) == [1, 3, 4]
    assert list(result.failed) == [2]
    assert isinstance(result.failed[2], BusTimeout)
    assert result.failed[2].servo_id == 2
    assert result.skipped == []
    assert sorted(rig.bus.read_states(IDS).states) == list(IDS)  # only one reply was dropped


def test_absent_servo_in_read_states_is_failed_not_fatal(rig: Rig) -> None:
    result = rig.bus.read_states([1, ABSENT_ID, 4])
    assert sorted(result.states) == [1, 4]
    assert isinstance(result.failed[ABSENT_ID], BusTimeout)
    assert not isinstance(result.failed[ABSENT_ID], LateReply)  # it had its whole timeout


def test_zero_budget_skips_everything(rig: Rig) -> None:
    result = rig.bus.read_states(IDS, budget_s=0.0)
    assert result.states == {} and result.failed == {}
    assert result.skipped == list(IDS)


def test_a_reply_later_than_the_budget_is_not_waited_for(rig: Rig) -> None:
    rig.faults.delay_replies(0.018, count=1, servo_id=1)  # within the 22 ms reply timeout
    start = time.monotonic()
    result = rig.bus.read_states(IDS, budget_s=0.004)
    elapsed = time.monotonic() - start
    assert isinstance(result.failed[1], LateReply) and result.states == {}
    assert result.skipped == [2, 3, 4]
    # Waiting for the reply would take its 18 ms; the rest is slack for a loaded host.
    assert elapsed < 0.016, f"waited {elapsed * 1e3:.1f} ms on a 4 ms budget"
    assert sorted(rig.bus.read_states(IDS).states) == list(IDS)


def test_spent_budget_skips_the_rest_in_order(rig: Rig) -> None:
    """The best of three tries: a host stall of 6 ms (a loaded CI host) spends the budget."""
    for _ in range(3):
        rig.faults.delay_replies(0.010, count=1, servo_id=1)  # within the budget
        result = rig.bus.read_states(IDS, budget_s=0.016)
        if list(result.states)[:1] == [1]:
            break
    assert list(result.states)[:1] == [1] and result.failed == {}
    assert list(result.states) + result.skipped == list(IDS)  # read in order, the rest skipped


def test_generous_budget_reads_everything(rig: Rig) -> None:
    result = rig.bus.read_states(IDS, budget_s=1.0)
    assert sorted(result.states) == list(IDS) and result.skipped == []


def test_each_call_is_bounded_in_time_with_every_reply_dropped(rig: Rig) -> None:
    rig.faults.drop_replies(count=1000)
    for call in (
        lambda: rig.bus.ping(1),
        lambda: rig.bus.read(1, "present_position"),
        lambda: rig.bus.write(1, "led", 1),
    ):
        start = time.monotonic()
        with pytest.raises(BusTimeout):
            call()
        assert time.monotonic() - start < CALL_BOUND_S
    start = time.monotonic()
    result = rig.bus.read_states(IDS)
    assert time.monotonic() - start < len(IDS) * CALL_BOUND_S
    assert sorted(result.failed) == list(IDS)


def test_one_lost_reply_in_a_ping_is_neither_absence_nor_status_return_level_0(rig: Rig) -> None:
    """A reply lost on the line or read late over USB: the servo is found, with its model."""
    for _ in range(3):
        rig.faults.drop_replies(count=1, servo_id=2)
        assert rig.bus.ping(2).model == AX12A_MODEL_NUMBER


def test_a_servo_whose_firmware_reads_are_lost_is_still_found(rig: Rig) -> None:
    """It answered PING and the model READ: once `scan` dropped it without a word."""
    rig.faults.drop_replies(count=3, servo_id=2, after=2)  # every firmware READ of the ping
    info = rig.bus.ping(2)
    assert (info.id, info.model, info.firmware) == (2, AX12A_MODEL_NUMBER, None)
    assert rig.bus.ping(2).firmware == FIRMWARE  # the faults are used up
    rig.faults.drop_replies(count=2, servo_id=2, after=2)  # two of three lost: still read
    assert rig.bus.ping(2).firmware == FIRMWARE


def test_a_servo_at_status_return_level_0_is_told_apart_from_a_silent_one(rig: Rig) -> None:
    """Level 0: an AX-12A answers PING only. ping raises PingOnly (a BusTimeout) naming the
    setting and its fix; an absent id stays a plain BusTimeout."""
    with pytest.raises(BusTimeout):  # the write's own reply is already suppressed
        rig.bus.write(2, "status_return_level", 0)
    with pytest.raises(PingOnly) as caught:
        rig.bus.ping(2)
    assert caught.value.servo_id == 2 and "Status Return Level is 0" in caught.value.message
    assert "firmware apply" in caught.value.fix
    with pytest.raises(BusTimeout) as absent:
        rig.bus.ping(ABSENT_ID)
    assert not isinstance(absent.value, PingOnly)
    with contextlib.suppress(BusTimeout):  # written blind, as `firmware apply` does
        rig.bus.write(2, "status_return_level", 2)
    assert rig.bus.ping(2).model == AX12A_MODEL_NUMBER
