"""Servo provisioning: read back, diff, write only what differs, verify; and renumber a servo.

The settings wanted on each servo are the provisioning config's (`firmware_config/ax12a.yaml`)
plus, per joint, its angle limits from the robot config (`FirmwareConfig.wanted_for`). Everything
goes through the `ServoBus` interface, one item at a time:

- `diff` pings every servo of the robot (refusing with the missing ids or foreign models), then
  reads every wanted item back and lists (servo id, joint, item, current, wanted).
- `apply` writes only the items that differ. EEPROM wears (limited write cycles) and even RAM
  writes are traffic, so a servo that already matches gets no write at all; a second `apply`
  writes nothing. Each written item is read back to confirm. A servo's baud rate is written last,
  after which it answers only at the new rate.
- `verify` re-reads everything and returns what still differs.
- `set_id` renumbers one servo (e.g. a new AX-12A, which ships as id 1) after checking that the
  old id answers and the new one is free.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

from robot_ctl.config.firmware import FirmwareConfig
from robot_ctl.config.robot import RobotConfig
from robot_ctl.errors import ConfigError, UsageError
from robot_ctl.hal.bus import PingInfo, ServoBus
from robot_ctl.hal.control_table import AX12A_MODEL_NUMBER, MAX_ID, item
from robot_ctl.hal.errors import BusError, BusTimeout

AREAS = ("EEPROM", "RAM")


@dataclass(frozen=True)
class SettingDiff:
    """One control-table item whose value on a servo is not the wanted one (raw units)."""

    servo_id: int
    joint: str  # e.g. "m3.body"
    item: str
    area: str  # "EEPROM" or "RAM"
    current: int
    wanted: int

    def as_dict(self) -> dict[str, object]:
        """Plain-JSON view."""
        return asdict(self)


def wanted_settings(
    robot: RobotConfig, firmware: FirmwareConfig, areas: Iterable[str] = AREAS
) -> dict[int, tuple[str, dict[str, int]]]:
    """servo id → (joint name, item → wanted value in write order), for the chosen memory areas."""
    chosen = set(areas)
    unknown = chosen - set(AREAS)
    if unknown:
        raise ValueError(f"unknown memory areas {sorted(unknown)}; use {AREAS}")
    out: dict[int, tuple[str, dict[str, int]]] = {}
    for index, kind, joint in robot.joints():
        wanted = {
            name: value
            for name, value in firmware.wanted_for(joint).items()
            if item(name).area in chosen
        }
        out[joint.servo_id] = (f"m{index}.{kind}", wanted)
    return out


def check_servos_present(
    bus: ServoBus, robot: RobotConfig, model: int = AX12A_MODEL_NUMBER
) -> dict[int, PingInfo]:
    """Ping every servo of the robot; raise ConfigError listing absent ids and wrong models."""
    found: dict[int, PingInfo] = {}
    missing: list[int] = []
    for servo_id in robot.all_servo_ids():
        try:
            found[servo_id] = bus.ping(servo_id)
        except BusTimeout:
            missing.append(servo_id)
    wrong = {i: info.model for i, info in found.items() if info.model != model}
    if missing:
        labels = ", ".join(f"{i} ({_joint_name(robot, i)})" for i in missing)
        raise ConfigError(
            f"robot {robot.name} ({robot.source}): {len(missing)} of "
            f"{len(robot.all_servo_ids())} servos do not answer: {labels}",
            "check power and cabling, the --baud rate, and the ids (robotctl scan); give a new "
            "servo its id with `robotctl firmware set-id --from 1 --to ID`",
        )
    if wrong:
        listed = ", ".join(f"{i} is model {m}" for i, m in sorted(wrong.items()))
        raise ConfigError(
            f"robot {robot.name}: servos that are not AX-12A (model {model}): {listed}",
            "fit AX-12A servos, or fix the ids in the robot config",
        )
    return found


def diff(
    bus: ServoBus, robot: RobotConfig, firmware: FirmwareConfig, areas: Iterable[str] = AREAS
) -> list[SettingDiff]:
    """Every (servo, item) whose current value differs from the wanted one, in write order."""
    check_servos_present(bus, robot, firmware.model_number)
    out: list[SettingDiff] = []
    for servo_id, (joint, wanted) in wanted_settings(robot, firmware, areas).items():
        for name, value in wanted.items():
            current = bus.read(servo_id, name)
            if current != value:
                out.append(SettingDiff(servo_id, joint, name, item(name).area, current, value))
    return out


def apply(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    differences: Sequence[SettingDiff] | None = None,
) -> list[SettingDiff]:
    """Write only the items that differ (from `differences`, else a fresh `diff`); return them.

    Per servo: status return level first (a servo that does not answer writes cannot confirm
    the rest), baud rate last. Refuses EEPROM writes to a servo whose Lock is set. Each item
    written (except the baud rate) is read back; a mismatch raises BusError.
    """
    todo = list(differences) if differences is not None else diff(bus, robot, firmware, areas)
    by_servo: dict[int, list[SettingDiff]] = {}
    for entry in todo:
        by_servo.setdefault(entry.servo_id, []).append(entry)
    for servo_id, entries in by_servo.items():
        if any(e.area == "EEPROM" for e in entries) and bus.read(servo_id, "lock"):
            raise ConfigError(
                f"servo {servo_id} ({entries[0].joint}) has its EEPROM locked (Lock = 1); "
                f"{len(entries)} settings were not written",
                "power-cycle the servo (Lock clears only at power-off), then apply again",
            )
        for entry in sorted(entries, key=_write_rank):
            _write_setting(bus, entry)
    return todo


def _write_rank(entry: SettingDiff) -> int:
    return {"status_return_level": 0, "baud_rate": 2}.get(entry.item, 1)


def _write_setting(bus: ServoBus, entry: SettingDiff) -> None:
    """Write one item and confirm it by reading it back (not for the baud rate)."""
    if entry.item == "status_return_level" and entry.current < entry.wanted:
        # The servo does not yet answer writes: the write works but its reply never comes.
        with contextlib.suppress(BusTimeout):
            bus.write(entry.servo_id, entry.item, entry.wanted)
    else:
        bus.write(entry.servo_id, entry.item, entry.wanted)
    if entry.item == "baud_rate":
        return
    readback = bus.read(entry.servo_id, entry.item)
    if readback != entry.wanted:
        raise BusError(
            f"servo {entry.servo_id} ({entry.joint}): wrote {entry.item} = {entry.wanted} but "
            f"it reads back {readback}",
            "check that no other program writes to the bus, then apply again",
            servo_id=entry.servo_id,
        )


def verify(
    bus: ServoBus, robot: RobotConfig, firmware: FirmwareConfig, areas: Iterable[str] = AREAS
) -> list[SettingDiff]:
    """Re-read every wanted item; return what still differs (empty when provisioned)."""
    return diff(bus, robot, firmware, areas)


def set_id(bus: ServoBus, from_id: int, to_id: int) -> PingInfo:
    """Renumber the servo at `from_id` to `to_id`; returns its ping at the new id.

    Raises UsageError for ids outside 0..253 or equal ids, ConfigError if nothing answers at
    `from_id` or something already answers at `to_id` (so two servos never share an id).
    Connect one servo with the id being changed at a time: every servo at `from_id` obeys.
    """
    for flag, value in (("--from", from_id), ("--to", to_id)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ID:
            raise UsageError(f"{flag} {value!r} is not a servo id", f"use an id in 0..{MAX_ID}")
    if from_id == to_id:
        raise UsageError(f"--from and --to are both {from_id}", "give the servo a different id")
    try:
        taken = bus.ping(to_id)
    except BusTimeout:
        pass
    else:
        raise ConfigError(
            f"id {to_id} is already taken by a servo on the bus (model {taken.model}); "
            "nothing was changed",
            "choose a free id (robotctl scan lists the ids in use), or renumber that servo first",
        )
    try:
        bus.ping(from_id)
    except BusTimeout:
        raise ConfigError(
            f"no servo answers at id {from_id}; nothing was changed",
            "check power, cabling and --baud; `robotctl scan` lists the ids that answer "
            "(a new AX-12A answers at id 1, 1000000 baud)",
        ) from None
    with contextlib.suppress(BusTimeout):  # the reply may come from the new id: ping decides
        bus.write(from_id, "id", to_id)
    try:
        info = bus.ping(to_id)
    except BusTimeout:
        raise BusError(
            f"servo {from_id} did not take the new id {to_id}",
            "check that its EEPROM is not locked (power-cycle it) and try again",
        ) from None
    return info


def _joint_name(robot: RobotConfig, servo_id: int) -> str:
    index, kind, _ = robot.joint_by_id(servo_id)
    return f"m{index}.{kind}"


def format_diff_table(differences: Sequence[SettingDiff]) -> str:
    """A human-readable table: servo, joint, item, memory area, current and wanted values."""
    header = f"{'servo':>5}  {'joint':<10} {'item':<22} {'area':<6} {'current':>7}  {'wanted':>6}"
    lines = [header]
    for d in differences:
        lines.append(
            f"{d.servo_id:>5}  {d.joint:<10} {d.item:<22} {d.area:<6} {d.current:>7}  {d.wanted:>6}"
        )
    return "\n".join(lines)


def summarize(differences: Sequence[SettingDiff], n_servos: int) -> str:
    """`12 settings differ on 17 of 17 servos (EEPROM 10, RAM 2)`."""
    servos = len({d.servo_id for d in differences})
    eeprom = sum(d.area == "EEPROM" for d in differences)
    return (
        f"{len(differences)} settings differ on {servos} of {n_servos} servos "
        f"(EEPROM {eeprom}, RAM {len(differences) - eeprom})"
    )
