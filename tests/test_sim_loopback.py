"""The loopback driver: the ServoBus contract served in-process, with injected faults."""

from __future__ import annotations

import time

import pytest

from robot_ctl.errors import ExitCode
from robot_ctl.hal.bus import PingInfo
from robot_ctl.hal.errors import (
    AlarmBits,
    BusTimeout,
    CorruptPacket,
    PortGone,
    ServoAlarm,
    TorqueFailed,
)
from robot_ctl.hal.units import (
    load_raw_to_fraction,
    speed_raw_to_rad_s,
    ticks_to_rad,
    voltage_raw_to_v,
)
from sim_backend.faults import FaultInjector
from sim_backend.loopback import LoopbackBus
from sim_backend.protocol1 import Instruction, parse_instruction

IDS = list(range(1, 19))


class FakeClock:
    """Moves `step` seconds on every reading, plus whatever the test adds."""

    def __init__(self, step: float = 0.0) -> None:
        self.t = 0.0
        self.step = step

    def __call__(self) -> float:
        self.t += self.step
        return self.t

    def tick(self, seconds: float) -> None:
        self.t += seconds


def spy_packets(bus: LoopbackBus) -> list[bytes]:
    """Record the raw bytes of every instruction packet the bus sends from now on."""
    sent: list[bytes] = []
    handle = bus.server.handle

    def recording(packet):  # type: ignore[no-untyped-def]
        sent.append(packet.raw)
        return handle(packet)

    bus.server.handle = recording  # type: ignore[method-assign]
    return sent


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def bus(clock: FakeClock):
    with LoopbackBus(ids=IDS, clock=clock) as b:
        yield b


def test_ping_scan_and_missing_ids(bus: LoopbackBus) -> None:
    assert bus.ping(5) == PingInfo(id=5, model=12, firmware=24)
    with pytest.raises(BusTimeout) as err:
        bus.ping(42)
    assert err.value.servo_id == 42
    assert [p.id for p in bus.scan(range(0, 25))] == IDS


def test_read_and_write_items_by_name(bus: LoopbackBus) -> None:
    assert bus.read(3, "model_number") == 12
    assert bus.read(3, "return_delay_time") == 250
    bus.write(3, "return_delay_time", 0)
    assert bus.read(3, "return_delay_time") == 0
    assert bus.servos[3].memory[5] == 0
    bus.write(3, "goal_position", 700)
    assert bus.read(3, "goal_position") == 700


def test_programming_errors_are_value_errors_and_send_nothing(bus: LoopbackBus) -> None:
    sent = spy_packets(bus)
    with pytest.raises(KeyError, match="goal_position"):
        bus.read(1, "goal")
    for call in (
        lambda: bus.write(1, "present_position", 3),  # read-only
        lambda: bus.write(1, "torque_enable", 2),  # out of range
        lambda: bus.write(1, "goal_position", 512.0),  # not an integer
        lambda: bus.ping(254),
        lambda: bus.write_goals([1, 2], [512]),
        lambda: bus.write_goals([1, 2], [512, 1024]),
        lambda: bus.write_goals([1, 1], [512, 512]),
        lambda: bus.write_goals([1, 254], [512, 512]),
        lambda: bus.write_goals([1, True], [512, 512]),
        lambda: bus.write_goals([1, 2], [512, 512], [100]),
        lambda: bus.write_goals([], []),
        lambda: bus.write_goals(list(range(60)), [512] * 60, [0] * 60),
        lambda: bus.read_states([1, 300]),
    ):
        with pytest.raises(ValueError):
            call()
    assert sent == []
    assert all(s.goal_position == 512 for s in bus.servos.values())


def test_write_goals_is_one_sync_write_and_the_servos_move(
    bus: LoopbackBus, clock: FakeClock
) -> None:
    sent = spy_packets(bus)
    bus.set_torque(IDS, True)
    sent.clear()
    ticks = [200 + 10 * i for i in range(len(IDS))]
    bus.write_goals(IDS, ticks, [200] * len(IDS))
    assert len(sent) == 1
    assert parse_instruction(sent[0]).instruction == Instruction.SYNC_WRITE
    clock.tick(0.05)
    moving = bus.read_states(IDS)
    assert not moving.failed and not moving.skipped
    assert all(s.moving for s in moving.states.values())
    clock.tick(2.0)
    result = bus.read_states(IDS)
    assert [result.states[i].position_ticks for i in IDS] == ticks
    assert not any(s.moving for s in result.states.values())


def test_read_states_decodes_like_the_units_module(bus: LoopbackBus, clock: FakeClock) -> None:
    bus.set_torque([4], True)
    bus.write_goals([4], [100], [500])
    clock.tick(0.1)
    state = bus.read_states([4]).states[4]
    raw = bus.servos[4].read_memory(36, 11)
    assert state.position_ticks == raw[0] | raw[1] << 8
    assert state.position_rad == pytest.approx(ticks_to_rad(state.position_ticks))
    assert state.speed_rad_s == pytest.approx(speed_raw_to_rad_s(raw[2] | raw[3] << 8))
    assert state.speed_rad_s < 0  # clockwise, toward tick 100
    assert state.load == pytest.approx(load_raw_to_fraction(raw[4] | raw[5] << 8))
    assert state.voltage_v == pytest.approx(voltage_raw_to_v(raw[6])) == pytest.approx(11.2)
    assert state.temperature_c == raw[7]
    assert state.moving and state.error_byte == 0


def test_dropped_and_corrupted_replies_fail_only_that_servo_then_recover(
    bus: LoopbackBus,
) -> None:
    bus.faults.drop_replies(1, servo_id=3)
    bus.faults.corrupt_replies(1, servo_id=7)
    result = bus.read_states(IDS)
    assert set(result.failed) == {3, 7}
    assert isinstance(result.failed[3], BusTimeout)
    assert isinstance(result.failed[7], CorruptPacket)
    assert set(result.states) == set(IDS) - {3, 7}
    again = bus.read_states(IDS)
    assert not again.failed and set(again.states) == set(IDS)


def test_faults_on_single_calls(bus: LoopbackBus) -> None:
    bus.faults.drop_replies(1)
    with pytest.raises(BusTimeout):
        bus.read(1, "id")
    bus.faults.corrupt_replies(1)
    with pytest.raises(CorruptPacket):
        bus.write(1, "led", 1)
    assert bus.read(1, "led") == 1  # the write was executed; only its reply was corrupted
    bus.faults.delay_replies(0.002)  # shorter than the 4 ms reply timeout: just slower
    started = time.perf_counter()
    assert bus.read(1, "id") == 1
    assert time.perf_counter() - started >= 0.002
    bus.faults.delay_replies(0.05, count=2)  # longer: a timeout (a ping asks PING twice)
    with pytest.raises(BusTimeout):
        bus.ping(1)
    assert bus.ping(1).id == 1


def test_error_bits_raise_servo_alarm_but_read_states_keeps_the_state(
    bus: LoopbackBus,
) -> None:
    bus.faults.set_error_bits(2, AlarmBits.OVERLOAD | AlarmBits.OVERHEATING)
    with pytest.raises(ServoAlarm) as err:
        bus.read(2, "present_position")
    assert err.value.servo_id == 2
    assert err.value.bits == ["overheating", "overload"]
    assert err.value.value == 512
    with pytest.raises(TorqueFailed) as failed:
        bus.set_torque([1, 2, 3], True)
    assert isinstance(failed.value.failed[2], ServoAlarm) and sorted(failed.value.failed) == [2]
    assert failed.value.exit_code is ExitCode.ALARM
    result = bus.read_states([1, 2, 3])
    assert result.states[2].error_byte == 0x24
    assert result.states[1].error_byte == 0
    bus.faults.clear()
    assert bus.read(2, "present_position") == 512


def test_servo_side_alarms_reach_the_driver(bus: LoopbackBus, clock: FakeClock) -> None:
    bus.set_torque([5], True)
    bus.servos[5].inject_overload()
    with pytest.raises(ServoAlarm) as err:
        bus.read(5, "torque_limit")
    assert err.value.bits == ["overload"] and err.value.value == 0  # shutdown: limit 0
    with pytest.raises(ServoAlarm):  # every reply carries the latched alarm
        bus.write(5, "led", 1)
    bus.write(6, "cw_angle_limit", 300)
    with pytest.raises(ServoAlarm) as err:
        bus.write(6, "goal_position", 200)
    assert err.value.bits == ["angle_limit"]
    assert bus.read(6, "goal_position") == 300  # clamped to the limit


def test_budget_skips_the_rest() -> None:
    clock = FakeClock(step=0.001)  # every clock reading costs 1 ms
    with LoopbackBus(ids=IDS, clock=clock) as bus:
        result = bus.read_states(IDS, budget_s=0.0055)
        assert result.states and result.skipped and not result.failed
        assert list(result.states) + result.skipped == IDS
        assert bus.read_states(IDS, budget_s=0.0).skipped == IDS


def test_unplug_gives_port_gone_everywhere_until_cleared() -> None:
    faults = FaultInjector()
    bus = LoopbackBus(ids=[1, 2], faults=faults)
    bus.open()
    faults.unplug()
    for call in (
        lambda: bus.ping(1),
        lambda: bus.read(1, "id"),
        lambda: bus.write(1, "led", 1),
        lambda: bus.write_goals([1], [512]),
        lambda: bus.read_states([1, 2]),
        lambda: bus.set_torque([1], True),
        bus.open,
    ):
        with pytest.raises(PortGone):
            call()
    faults.clear()
    bus.open()
    assert bus.ping(2).id == 2
    bus.close()
    with pytest.raises(PortGone, match="not open"):
        bus.ping(2)


def test_status_return_level_zero_leaves_only_ping(bus: LoopbackBus) -> None:
    with pytest.raises(BusTimeout):  # the new level already applies to this write's reply
        bus.write(6, "status_return_level", 0)
    assert bus.servos[6].status_return_level == 0
    with pytest.raises(BusTimeout):
        bus.read(6, "id")
    with pytest.raises(BusTimeout):
        bus.ping(6)  # the PING is answered, its follow-up READ of the model number is not
    sent = spy_packets(bus)
    bus.write_goals([6], [600])  # no reply expected: still works
    assert bus.servos[6].goal_position == 600 and len(sent) == 1


def test_shared_servo_models_and_a_changed_id() -> None:
    faults = FaultInjector()
    with LoopbackBus(ids=[1, 2], faults=faults) as bus:
        bus.write(2, "id", 9)
        with pytest.raises(BusTimeout):
            bus.ping(2)
        assert bus.ping(9).id == 9
        assert bus.servos[2].servo_id == 9  # keyed by the id it was created with
