"""Provisioning on emulated AX-12A servos: diff, write only what differs, verify, set-id."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from robot_ctl import provisioning
from robot_ctl.config import default_robot_path, load_firmware, load_robot
from robot_ctl.errors import ConfigError, ExitCode, Interrupted, UsageError
from robot_ctl.hal.bus import PingInfo, ReadResult, ServoBus
from robot_ctl.hal.control_table import CONTROL_TABLE
from robot_ctl.hal.errors import InstructionCorrupted
from sim_backend.faults import FaultInjector
from sim_backend.loopback import LoopbackBus
from sim_backend.protocol1 import Instruction
from sim_backend.servo_model import AX12AServo

ROBOT = load_robot(default_robot_path(4))
FIRMWARE = load_firmware()


class CountingBus(ServoBus):
    """A thin wrapper around a real bus that records every single-item write it passes on."""

    def __init__(self, inner: ServoBus) -> None:
        self.inner = inner
        self.writes: list[tuple[int, str, int]] = []

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def ping(self, servo_id: int) -> PingInfo:
        return self.inner.ping(servo_id)

    def read(self, servo_id: int, item: str) -> int:
        return self.inner.read(servo_id, item)

    def write(self, servo_id: int, item: str, value: int) -> None:
        self.writes.append((servo_id, item, value))
        self.inner.write(servo_id, item, value)

    def write_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None = None
    ) -> None:
        self.writes.append((-1, "goals", len(ids)))
        self.inner.write_goals(ids, ticks, speeds)

    def read_states(self, ids: Sequence[int], budget_s: float | None = None) -> ReadResult:
        return self.inner.read_states(ids, budget_s)

    def set_torque(self, ids: Sequence[int], enabled: bool) -> None:
        self.writes.append((-1, "torque", int(enabled)))
        self.inner.set_torque(ids, enabled)


def fresh_bus(**servo_overrides: dict[str, int]) -> CountingBus:
    """A counting wrapper on a loopback bus of factory-fresh servos with the robot's ids."""
    servos = {i: AX12AServo(i, **servo_overrides.get(str(i), {})) for i in ROBOT.all_servo_ids()}
    return CountingBus(LoopbackBus(servos=servos))


def test_fresh_servos_differ_exactly_in_the_non_factory_settings() -> None:
    with fresh_bus() as bus:
        found = provisioning.diff(bus, ROBOT, FIRMWARE)
    assert bus.writes == []  # diff only reads
    by_servo: dict[int, dict[str, tuple[int, int]]] = {}
    for d in found:
        by_servo.setdefault(d.servo_id, {})[d.item] = (d.current, d.wanted)
    assert sorted(by_servo) == ROBOT.all_servo_ids()
    body = ROBOT.modules[1].body
    assert body is not None
    # factory: return delay 250, angle limits 0..1023, alarm LED 36 (ax12a.yaml wants 37)
    assert by_servo[body.servo_id] == {
        "cw_angle_limit": (0, body.min_ticks),
        "ccw_angle_limit": (1023, body.max_ticks),
        "return_delay_time": (250, 0),
        "alarm_led": (36, 37),
    }
    assert {d.area for d in found if d.item == "return_delay_time"} == {"EEPROM"}


def test_apply_then_verify_is_clean_and_a_second_apply_writes_nothing() -> None:
    with fresh_bus() as bus:
        planned = provisioning.diff(bus, ROBOT, FIRMWARE)
        written = provisioning.apply(bus, ROBOT, FIRMWARE)
        assert written == planned
        assert [(d.servo_id, d.item, d.wanted) for d in written] == bus.writes
        assert provisioning.verify(bus, ROBOT, FIRMWARE) == []
        bus.writes.clear()
        assert provisioning.apply(bus, ROBOT, FIRMWARE) == []
        assert bus.writes == []


def test_only_the_differing_items_are_written_ram_included() -> None:
    with fresh_bus() as bus:
        provisioning.apply(bus, ROBOT, FIRMWARE)
        bus.inner.write(7, "punch", 100)  # a RAM item drifted on one servo
        bus.inner.write(9, "return_delay_time", 10)  # an EEPROM item on another
        bus.writes.clear()
        written = provisioning.apply(bus, ROBOT, FIRMWARE)
        assert [(d.servo_id, d.item, d.current, d.wanted) for d in written] == [
            (7, "punch", 100, 32),
            (9, "return_delay_time", 10, 0),
        ]
        assert bus.writes == [(7, "punch", 32), (9, "return_delay_time", 0)]
        ram = provisioning.verify(bus, ROBOT, FIRMWARE, areas=("RAM",))
        assert ram == []


def test_area_filter_leaves_the_other_area_alone() -> None:
    with fresh_bus(**{"5": {"punch": 64}}) as bus:
        written = provisioning.apply(bus, ROBOT, FIRMWARE, areas=("RAM",))
        assert [(d.servo_id, d.item) for d in written] == [(5, "punch")]
        assert provisioning.diff(bus, ROBOT, FIRMWARE, areas=("RAM",)) == []
        assert provisioning.diff(bus, ROBOT, FIRMWARE, areas=("EEPROM",))


def test_status_return_level_goes_first_and_baud_rate_last() -> None:
    # A servo answering only reads (level 1) cannot confirm writes until level 2 is set.
    overrides = {"6": {"status_return_level": 1, "shutdown": 4}}
    with fresh_bus(**overrides) as bus:
        provisioning.apply(bus, ROBOT, FIRMWARE)
        items = [item for servo_id, item, _ in bus.writes if servo_id == 6]
        assert items[0] == "status_return_level"
        assert "shutdown" in items
        assert provisioning.verify(bus, ROBOT, FIRMWARE) == []
    firmware_items = [name for name, _ in FIRMWARE.settings]
    assert firmware_items.index("baud_rate") < len(firmware_items) - 1  # not last in the file
    wanted = provisioning.wanted_settings(ROBOT, FIRMWARE)
    assert all(list(items)[-1] == "baud_rate" for _, items in wanted.values())


def test_missing_servo_is_named_and_nothing_is_written() -> None:
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids() if i != 8}
    bus = CountingBus(LoopbackBus(servos=servos))
    with bus, pytest.raises(ConfigError) as err:
        provisioning.apply(bus, ROBOT, FIRMWARE)
    assert "1 of 11 servos do not answer: 8 (m3.lift)" in err.value.message
    assert "set-id" in err.value.fix
    assert bus.writes == []


def test_foreign_model_is_refused() -> None:
    with fresh_bus(**{"4": {"model_number": 29}}) as bus, pytest.raises(ConfigError) as err:
        provisioning.diff(bus, ROBOT, FIRMWARE)
    assert "4 is model 29" in err.value.message


def test_locked_eeprom_is_refused_with_the_fix() -> None:
    with fresh_bus(**{"3": {"lock": 1}}) as bus:
        with pytest.raises(ConfigError) as err:
            provisioning.apply(bus, ROBOT, FIRMWARE)
        assert "servo(s) 3 (m1.retract) have their EEPROM locked" in err.value.message
        assert "nothing was written" in err.value.message
        assert "power-cycle" in err.value.fix
        assert bus.writes == []  # checked before the first write: no servo got one


def test_eeprom_writes_to_servos_holding_torque_are_refused_before_any_write() -> None:
    """After `run --keep-torque` the joints hold: new angle limits written under torque could
    move one (both 0 is wheel mode), so nothing is written and the servos are named."""
    holding = {"torque_enable": 1, "punch": 64}  # punch: a RAM setting to write
    with fresh_bus(**{"3": holding, "7": {"torque_enable": 1}}) as bus:
        with pytest.raises(provisioning.TorqueOn) as err:
            provisioning.apply(bus, ROBOT, FIRMWARE)
        assert err.value.exit_code == ExitCode.CONFIG
        assert "servo(s) 3 (m1.retract), 7 (m3.body) have torque on" in err.value.message
        assert "nothing was written" in err.value.message
        assert "--keep-torque" in err.value.fix and "power-cycle" in err.value.fix
        assert bus.writes == []
        # RAM settings alone are written under torque, as a run does.
        ram = provisioning.apply(bus, ROBOT, FIRMWARE, areas=("RAM",))
        assert [(e.servo_id, e.item) for e in ram] == [(3, "punch")]


def test_set_id_renumbers_a_new_servo_and_refuses_collisions() -> None:
    servos = {i: AX12AServo(i) for i in [1, *ROBOT.all_servo_ids()]}  # id 1: a new servo
    with CountingBus(LoopbackBus(servos=servos)) as bus:
        with pytest.raises(ConfigError, match="id 5 is already taken"):
            provisioning.set_id(bus, 1, 5)
        with pytest.raises(ConfigError, match="no servo answers at id 40"):
            provisioning.set_id(bus, 40, 41)
        assert bus.writes == []
        with pytest.raises(UsageError):
            provisioning.set_id(bus, 1, 1)
        with pytest.raises(UsageError):
            provisioning.set_id(bus, 1, 254)
        info = provisioning.set_id(bus, 1, 13)
        assert info.id == 13 and info.model == 12
        assert bus.writes == [(1, "id", 13)]
        with pytest.raises(ConfigError, match="no servo answers at id 1"):
            provisioning.set_id(bus, 1, 14)


def test_set_id_sends_an_id_write_the_servo_received_damaged_again() -> None:
    """The checksum error bit says the write was not carried out: sending it again is safe
    (a lost reply is not: the servo may have taken the id, and the ping at the new id decides)."""
    faults = FaultInjector()
    with CountingBus(LoopbackBus(servos={1: AX12AServo(1)}, faults=faults)) as bus:
        faults.damage_instructions(1, servo_id=1, instruction=Instruction.WRITE)
        info = provisioning.set_id(bus, 1, 7)
        assert info.id == 7 and bus.writes == [(1, "id", 7), (1, "id", 7)]
        faults.damage_instructions(provisioning.ATTEMPTS, servo_id=7, instruction=Instruction.WRITE)
        with pytest.raises(InstructionCorrupted) as caught:
            provisioning.set_id(bus, 7, 8)
        assert caught.value.exit_code is ExitCode.BUS and "cable" in caught.value.fix
        assert bus.ping(7).id == 7  # not carried out


def test_set_id_never_gives_a_servo_the_id_of_one_at_status_return_level_0() -> None:
    """A level-0 servo answers PING only: its id is taken all the same (two servos on one id
    would collide on every later reply)."""
    servos = {1: AX12AServo(1), 4: AX12AServo(4, status_return_level=0)}
    with CountingBus(LoopbackBus(servos=servos)) as bus:
        with pytest.raises(ConfigError, match="id 4 is already taken by a servo at Status"):
            provisioning.set_id(bus, 1, 4)
        assert bus.writes == []


class CtrlCAfterTheIdWrite(CountingBus):
    """The user's Ctrl-C lands as set-id pings the new id to confirm it."""

    def ping(self, servo_id: int) -> PingInfo:
        if any(item == "id" for _, item, _ in self.writes):
            raise KeyboardInterrupt
        return super().ping(servo_id)


def test_ctrl_c_while_set_id_confirms_says_where_the_servo_may_answer() -> None:
    """Once a bare 'interrupted', and the same set-id again called the new id 'taken'."""
    bus = CtrlCAfterTheIdWrite(LoopbackBus(servos={1: AX12AServo(1)}))
    with bus, pytest.raises(Interrupted, match="while confirming that servo 1 took id 9") as err:
        provisioning.set_id(bus, 1, 9)
    assert "robotctl scan --ids 1,9" in err.value.fix


def test_set_id_on_a_locked_servo_says_locked_and_writes_nothing() -> None:
    """The id write of a locked servo gets a range error: once exit 6, 'check cabling'."""
    servos = {1: AX12AServo(1)}
    servos[1].memory[CONTROL_TABLE["lock"].address] = 1
    with CountingBus(LoopbackBus(servos=servos)) as bus:
        with pytest.raises(ConfigError, match="servo 1 has its EEPROM locked") as err:
            provisioning.set_id(bus, 1, 9)
        assert "power-cycle" in err.value.fix and bus.writes == []


def test_set_id_gives_a_servo_at_status_return_level_0_its_replies_back_first() -> None:
    """Once set-id refused it and sent the user to `firmware apply`, which reaches only a
    robot's ids: a new servo at id 1 and level 0 could not be renumbered at all."""
    servos = {1: AX12AServo(1, status_return_level=0)}
    with CountingBus(LoopbackBus(servos=servos)) as bus:
        info = provisioning.set_id(bus, 1, 9)
        assert info.id == 9 and info.model == 12
        assert bus.writes == [(1, "status_return_level", 2), (1, "id", 9)]
        assert bus.read(9, "status_return_level") == 2
    locked = {1: AX12AServo(1, status_return_level=0)}
    locked[1].memory[CONTROL_TABLE["lock"].address] = 1  # level 2 cannot take: nothing else

    with CountingBus(LoopbackBus(servos=locked)) as bus:
        with pytest.raises(ConfigError, match="did not take level 2") as err:
            provisioning.set_id(bus, 1, 9)
        assert "locked" in err.value.fix
        assert [w[1] for w in bus.writes] == ["status_return_level"]


def test_diff_table_and_summary() -> None:
    with fresh_bus() as bus:
        found = provisioning.diff(bus, ROBOT, FIRMWARE)
    table = provisioning.format_diff_table(found)
    assert table.splitlines()[0].split() == ["servo", "joint", "item", "area", "current", "wanted"]
    assert "    2  m1.lift    cw_angle_limit         EEPROM       0     393" in table
    assert (
        provisioning.summarize(found, 11)
        == "44 settings differ on 11 of 11 servos (EEPROM 44, RAM 0)"
    )
