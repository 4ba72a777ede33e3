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

A lost or corrupt reply is retried (`ATTEMPTS` tries: reads, pings and same-value writes are
idempotent), so one glitch can neither make a taken id look free nor stop an apply halfway. What
would stop an apply before its first write (servos missing or of another model, a Lock set,
torque on) is all looked for first and told in one `Refusal`, each problem with its fix, so that
one rerun follows one round of fixes; every stop before the first write says that nothing was
written (`Refusal`, `NothingWritten`). When an apply stops after that (a servo vanishes, Ctrl-C),
`ApplyIncomplete` says what was written, what was not and how to finish. All baud-rate writes
come after every other setting of every servo, so a stop before that phase leaves the whole bus
at its old rate.
"""

from __future__ import annotations

import contextlib
import shlex
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial

from robot_ctl.config.firmware import REQUIRED_STATUS_RETURN_LEVEL, FirmwareConfig
from robot_ctl.config.robot import RobotConfig, id_ranges
from robot_ctl.errors import ConfigError, ExitCode, Interrupted, RobotCtlError, UsageError
from robot_ctl.hal.bus import (
    EXCHANGE_ATTEMPTS,
    PingInfo,
    ServoBus,
    despite_standing_alarm,
    retrying,
)
from robot_ctl.hal.control_table import AX12A_MODEL_NUMBER, BAUD_RATES, MAX_ID, item
from robot_ctl.hal.errors import (
    BusError,
    BusTimeout,
    CorruptPacket,
    InstructionCorrupted,
    PingOnly,
)
from robot_ctl.hal.port_discovery import not_usb_fix
from robot_ctl.interrupts import interrupt_cause

AREAS = ("EEPROM", "RAM")
ATTEMPTS = EXCHANGE_ATTEMPTS
"""Tries per exchange before a servo counts as silent or garbled (a lost reply is retried)."""


def _write_id(bus: ServoBus, from_id: int, to_id: int) -> None:
    """Write id `to_id` into servo `from_id`. A lost or garbled reply is not retried (the
    write may have been carried out: the ping at the new id decides); a damaged instruction
    (the servo says it did not carry it out) is sent again, up to ATTEMPTS times."""
    for attempt in range(ATTEMPTS):
        try:
            bus.write(from_id, "id", to_id)
        except InstructionCorrupted:
            if attempt == ATTEMPTS - 1:
                raise
            continue
        except (BusTimeout, CorruptPacket):
            pass
        return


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


@dataclass(frozen=True)
class Presence:
    """Which of some servo ids answer a ping: `found` (id → ping), `silent`, `garbled` (corrupt
    replies every time: two servos sharing the id, or bad cabling)."""

    found: dict[int, PingInfo]
    silent: list[int]
    garbled: list[int]
    ping_only: list[int] = field(default_factory=list)  # answer PING, not READ: SRL 0


def probe(bus: ServoBus, ids: Iterable[int]) -> Presence:
    """Ping each id (retrying lost or corrupt replies) and sort it into found, silent, garbled."""
    found: dict[int, PingInfo] = {}
    silent: list[int] = []
    garbled: list[int] = []
    only: list[int] = []
    for servo_id in ids:
        try:
            found[servo_id] = retrying(partial(bus.ping, servo_id))
        except PingOnly:
            only.append(servo_id)
        except BusTimeout:
            silent.append(servo_id)
        except CorruptPacket:
            garbled.append(servo_id)
    return Presence(found, silent, garbled, only)


LATE_REPLIES_HINT = (
    "several servos silent or garbled at once can also be replies held back by a USB latency "
    "timer above --latency-ms (Linux's default is 16 ms): set the timer to 1 ms, or pass "
    "--latency-ms 16"
)


def no_servo_answers(
    bus: ServoBus, robot: RobotConfig, ids: Sequence[int], then: str = ""
) -> BusError:
    """The bus fault (exit 5) when none of the robot's servos `ids` answers: power, cable or
    baud rate; `then` ends the message (what was or was not done)."""
    port = getattr(bus, "port_name", None)
    baud = getattr(bus, "baud", None)
    on = f" on {port}" if port else " on the bus"
    at = f" at {baud} baud" if baud else ""
    return BusError(
        f"no servo of robot {robot.name} answers{on}{at} (ids {id_ranges(list(ids))}){then}",
        fix=(not_usb_fix(port) if port else "")
        + "check the servo power supply and the cable; a new AX-12A is at 1000000 baud: find "
        "the servos' rate with `robotctl scan --port PORT --baud RATE` and pass it as --baud; "
        + LATE_REPLIES_HINT,
    )


def first_answering(bus: ServoBus, ids: Iterable[int]) -> int | None:
    """The first of `ids` whose servo answers a PING cleanly (one try each), or None: whether
    anything at all answers on the bus at its baud rate."""
    for servo_id in ids:
        try:
            bus.ping(servo_id)
        except PingOnly:
            return servo_id  # a servo at Status Return Level 0 still answers
        except (BusTimeout, CorruptPacket):
            continue
        return servo_id
    return None


def _nothing_answers(bus: ServoBus, from_id: int) -> BusError:
    """set-id's bus fault (exit 5) when no id at all answers: power, cable or baud rate."""
    port = getattr(bus, "port_name", None)
    baud = getattr(bus, "baud", None)
    on = (f" on {port}" if port else "") + (f" at {baud} baud" if baud else "")
    port_flag = shlex.quote(port) if port else "PORT"
    return BusError(
        f"no servo answers{on} (not at id {from_id}, nor at any other id 0-{MAX_ID}); nothing "
        "was changed",
        fix=(not_usb_fix(port) if port else "")
        + "check the servo power supply and the cable; a new AX-12A is at 1000000 baud: find "
        f"the servo's rate with `robotctl scan --port {port_flag} --baud RATE` and pass it as "
        "--baud; " + LATE_REPLIES_HINT,
    )


def presence_problems(
    bus: ServoBus,
    robot: RobotConfig,
    model: int = AX12A_MODEL_NUMBER,
    ids: Sequence[int] | None = None,
) -> tuple[dict[int, PingInfo], list[RobotCtlError]]:
    """Ping every servo of the robot (or `ids` of it): (id → ping of each servo of `model`
    that answers cleanly, every problem with the others). The problems are ConfigErrors with
    their fixes, in this order: ids whose replies are always corrupt (two servos sharing an
    id), servos answering PING only, absent ids, wrong models; when none answers at all, the
    one problem is a bus fault (BusError, exit 5: power, cable or baud rate)."""
    chosen = list(robot.all_servo_ids()) if ids is None else list(ids)
    presence = probe(bus, chosen)
    if presence.silent and len(presence.silent) == len(chosen):
        return {}, [no_servo_answers(bus, robot, chosen)]
    problems: list[RobotCtlError] = []
    if presence.garbled:
        problems.append(
            ConfigError(
                f"robot {robot.name}: servo id(s) {_labels(robot, presence.garbled)} answer "
                f"only with corrupt replies ({ATTEMPTS} tries each)",
                "two servos probably share that id (or its cable is bad): connect the servos "
                "of that id one at a time and give each its own id with `robotctl firmware "
                "set-id`",
            )
        )
    if presence.ping_only:
        problems.append(
            ConfigError(
                f"robot {robot.name}: servo(s) {_labels(robot, presence.ping_only)} answer PING "
                "but not READ: their Status Return Level is 0",
                "`robotctl firmware apply` sets it to 2 first (reply to all), then the rest; if "
                "apply itself says this, that servo's EEPROM is locked: power-cycle it, apply "
                "again",
            )
        )
    if presence.silent:
        problems.append(
            ConfigError(
                f"robot {robot.name} ({robot.source}): {len(presence.silent)} of "
                f"{len(chosen)} servos do not answer: {_labels(robot, presence.silent)}",
                "check power and cabling, the --baud rate, and the ids (robotctl scan); give a "
                "new servo its id with `robotctl firmware set-id --from 1 --to ID`",
            )
        )
    wrong = {i: info.model for i, info in presence.found.items() if info.model != model}
    if wrong:
        listed = ", ".join(f"{i} is model {m}" for i, m in sorted(wrong.items()))
        problems.append(
            ConfigError(
                f"robot {robot.name}: servos that are not AX-12A (model {model}): {listed}",
                "fit AX-12A servos, or fix the ids in the robot config",
            )
        )
    usable = {i: info for i, info in presence.found.items() if i not in wrong}
    return usable, problems


def check_servos_present(
    bus: ServoBus,
    robot: RobotConfig,
    model: int = AX12A_MODEL_NUMBER,
    ids: Sequence[int] | None = None,
) -> dict[int, PingInfo]:
    """Ping every servo of the robot (or `ids` of it) and return their pings; raise every
    problem `presence_problems` finds (absent ids, ids whose replies are always corrupt,
    PING-only servos, wrong models) in one error (`refusal`)."""
    found, problems = presence_problems(bus, robot, model, ids)
    if problems:
        raise refusal(problems)
    return found


def diff(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    ids: Sequence[int] | None = None,
) -> list[SettingDiff]:
    """Every (servo, item) whose current value differs from the wanted one, in write order.

    `ids` limits it to those servos of the robot (default: all of them). Servos missing, of
    another model, or not answering READ are refused first (`check_servos_present`).
    """
    found = check_servos_present(bus, robot, firmware.model_number, ids)
    return _differences(bus, robot, firmware, areas, found)


def _differences(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str],
    ids: Collection[int],
) -> list[SettingDiff]:
    """Read every wanted item of the servos `ids`; those that differ, in write order."""
    out: list[SettingDiff] = []
    for servo_id, (joint, wanted) in wanted_settings(robot, firmware, areas).items():
        if servo_id not in ids:
            continue
        for name, value in wanted.items():
            current = despite_standing_alarm(partial(bus.read, servo_id, name))
            if current != value:
                out.append(SettingDiff(servo_id, joint, name, item(name).area, current, value))
    return out


def restore_status_replies(
    bus: ServoBus,
    robot: RobotConfig,
    ids: Sequence[int] | None = None,
    done: list[SettingDiff] | None = None,
) -> list[SettingDiff]:
    """For `apply`: a servo of the robot (or of `ids`) that answers PING only (Status Return
    Level 0, so no read or write of robotctl can be confirmed) gets level 2 written blind (no
    status comes back to that write). Returns what was written, each also appended to `done`
    once written (so a stop part way still knows it); servos still at level 0 are then
    reported by `diff`."""
    chosen = list(robot.all_servo_ids()) if ids is None else list(ids)
    written = []
    for servo_id in probe(bus, chosen).ping_only:
        with contextlib.suppress(BusTimeout):
            bus.write(servo_id, "status_return_level", REQUIRED_STATUS_RETURN_LEVEL)
        entry = SettingDiff(
            servo_id,
            _joint_name(robot, servo_id),
            "status_return_level",
            "EEPROM",
            0,
            REQUIRED_STATUS_RETURN_LEVEL,
        )
        written.append(entry)
        if done is not None:
            done.append(entry)
    return written


class ApplyIncomplete(RobotCtlError):
    """An apply stopped part way: `written` were written and confirmed, `pending` were not.

    Its exit code is the cause's (5 bus fault, 6 alarm, 130 Ctrl-C).
    """

    def __init__(
        self,
        message: str,
        fix: str,
        exit_code: ExitCode,
        written: Sequence[SettingDiff],
        pending: Sequence[SettingDiff],
        cause: str = "",
        cause_fix: str = "",
    ) -> None:
        super().__init__(message, fix)
        self.exit_code = exit_code
        self.written = list(written)
        self.pending = list(pending)
        self.cause = cause
        self.cause_fix = cause_fix

    def after(
        self, earlier: Sequence[SettingDiff], later: Sequence[SettingDiff] = ()
    ) -> ApplyIncomplete:
        """The same stop, its account counting `earlier` (written before this apply began:
        the servos handled at another baud rate, Status Return Level restores) as written too,
        and `later` (what was to be written after it, at another rate) as not written."""
        return incomplete(
            self.cause,
            self.exit_code,
            [*earlier, *self.written, *self.pending, *later],
            [*earlier, *self.written],
            self.cause_fix,
        )


def write_plan(differences: Sequence[SettingDiff]) -> list[SettingDiff]:
    """The order `apply` writes in: per servo status return level first, then the rest; every
    servo's baud rate only after all other settings of all servos (a stop before that phase
    leaves the whole bus at one rate)."""
    by_servo: dict[int, list[SettingDiff]] = {}
    for entry in differences:
        by_servo.setdefault(entry.servo_id, []).append(entry)
    plan: list[SettingDiff] = []
    for entries in by_servo.values():
        plan += sorted((e for e in entries if e.item != "baud_rate"), key=_write_rank)
    plan += [e for e in differences if e.item == "baud_rate"]
    return plan


@dataclass(frozen=True)
class ApplyPlan:
    """What `apply` will write to a set of servos, found by `plan_apply`: `restored` were
    already written (Status Return Level 2 to servos that answered PING only), `todo` differ
    and are written in `write_plan` order; `problems` stop the apply before its first write
    (empty unless `plan_apply` was asked not to refuse)."""

    restored: list[SettingDiff]
    todo: list[SettingDiff]
    problems: list[RobotCtlError] = field(default_factory=list)


def plan_apply(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    ids: Sequence[int] | None = None,
    earlier: Sequence[SettingDiff] = (),
    *,
    refuse: bool = True,
) -> ApplyPlan:
    """Find what `apply` would write to the robot's servos (or `ids`), writing nothing but
    Status Return Level 2 to servos that answer PING only (`restore_status_replies`: no setting
    of theirs can be read otherwise). Every problem that stops the apply (`survey`: servos
    missing or of another model, a Lock set, torque on) is raised in one error (`refusal`), or
    with `refuse=False` returned in the plan's `problems` (to be told with those of servos at
    other baud rates); a bus fault or Ctrl-C while planning is raised as NothingWritten. Both
    say what was written: nothing, or the restores of `earlier` (e.g. the planning of servos at
    another baud rate) and of this planning."""
    restored: list[SettingDiff] = []
    try:
        restore_status_replies(bus, robot, ids, done=restored)
        todo, problems = survey(bus, robot, firmware, areas, ids)
    except (RobotCtlError, KeyboardInterrupt) as err:
        raise stopped_before_writing(err, [*earlier, *restored]) from err
    if problems and refuse:
        raise refusal(problems, [*earlier, *restored])
    return ApplyPlan(restored, todo, problems)


def survey(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    ids: Sequence[int] | None = None,
) -> tuple[list[SettingDiff], list[RobotCtlError]]:
    """Reading only: (the settings that differ on the robot's servos, or `ids`, every problem
    that would stop `apply` before its first write). The problems: those of
    `presence_problems`, then servos with an EEPROM item to write whose Lock is set (EEPROMLocked)
    or that hold torque (TorqueOn). The settings are those of the servos that answer properly.
    A bus fault while reading is raised, or, after problems were found, is the last of them."""
    found, problems = presence_problems(bus, robot, firmware.model_number, ids)
    if problems and not isinstance(problems[0], ConfigError):
        return [], problems  # none answers: nothing more to look at
    todo: list[SettingDiff] = []
    try:
        todo = _differences(bus, robot, firmware, areas, found)
        plan = write_plan(todo)
        for check in (_locked, _torque_on):
            problem = check(bus, robot, plan)
            if problem is not None:
                problems.append(problem)
    except RobotCtlError as err:
        if not problems:
            raise
        problems.append(err)
    return todo, problems


class Refusal(ConfigError):
    """What stops a command before it writes anything: `problems`, each told with its fix, in
    one message, so that they can all be fixed before the next run. The exit code is the first
    problem's (3: refusals are config problems; a bus fault met while looking for more comes
    after them)."""

    def __init__(self, message: str, fix: str, problems: Sequence[RobotCtlError] = ()) -> None:
        super().__init__(message, fix)
        self.problems: list[RobotCtlError] = list(problems) or [self]
        self.exit_code = self.problems[0].exit_code


class NothingWritten(RobotCtlError):
    """An apply stopped before its first write by `cause` (a bus fault, a bad flag, Ctrl-C:
    not a config problem); the message is the cause's and what was written (nothing, or only
    Status Return Level restores); the exit code is the cause's."""

    def __init__(self, cause: RobotCtlError, account: str) -> None:
        super().__init__(f"{cause.message}; {account}", cause.fix)
        self.cause = cause
        self.exit_code = cause.exit_code


def refusal(
    problems: Sequence[RobotCtlError], restored: Sequence[SettingDiff] | None = None
) -> RobotCtlError:
    """One error telling every problem of `problems` (found before any write) with its fix.

    With `restored` (an apply's Status Return Level restores, may be empty) the message ends
    in what was written (`_nothing_written`). One problem alone is itself, or with that account
    a Refusal of its class (EEPROMLocked, TorqueOn) or a NothingWritten (not a config problem).
    """
    account = None if restored is None else _nothing_written(restored)
    if len(problems) == 1:
        only = problems[0]
        if account is None:
            return only
        if not isinstance(only, ConfigError):
            return NothingWritten(only, account)
        kind = type(only) if isinstance(only, Refusal) else Refusal
        return kind(f"{only.message}; {account}", only.fix)
    listed = "".join(
        f"\n  - {p.message}" + (f"\n    fix: {p.fix}" if p.fix else "") for p in problems
    )
    return Refusal(
        f"{len(problems)} problems{'' if account is None else '; ' + account}:{listed}",
        "each problem's fix is under it; then run the same command again",
        problems,
    )


def stopped_before_writing(
    err: RobotCtlError | KeyboardInterrupt, restored: Sequence[SettingDiff] = ()
) -> RobotCtlError:
    """The error of an apply that `err` stopped before its first write: its message ending in
    what was written (nothing, or the Status Return Level restores `restored`)."""
    if isinstance(err, KeyboardInterrupt):
        err = Interrupted(f"interrupted ({interrupt_cause()})", "run the same command again")
    return refusal([err], restored)


class EEPROMLocked(Refusal):
    """Servos with EEPROM items to write have their Lock set (it clears only at power-off)."""


def _locked(bus: ServoBus, robot: RobotConfig, plan: Sequence[SettingDiff]) -> EEPROMLocked | None:
    """EEPROMLocked naming every servo with an EEPROM item in `plan` whose Lock is set (its
    EEPROM takes no write until power-off), or None."""
    locked = _eeprom_servos_reading(bus, plan, "lock")
    if not locked:
        return None
    return EEPROMLocked(
        f"servo(s) {_labels(robot, locked)} have their EEPROM locked (Lock = 1)",
        "power-cycle the robot (Lock clears only at power-off), then apply again",
    )


class TorqueOn(Refusal):
    """Servos with EEPROM items to write hold torque (changed angle limits could move them)."""


def _torque_on(bus: ServoBus, robot: RobotConfig, plan: Sequence[SettingDiff]) -> TorqueOn | None:
    """TorqueOn naming every servo with an EEPROM item in `plan` whose Torque Enable is 1, or
    None: angle limits changed under torque can move a joint (both 0 is wheel mode, where
    Moving Speed turns it), and the e-manual writes EEPROM with torque off."""
    holding = _eeprom_servos_reading(bus, plan, "torque_enable")
    if not holding:
        return None
    return TorqueOn(
        f"servo(s) {_labels(robot, holding)} have torque on, and EEPROM settings are written "
        "with torque off only (angle limits changed under torque can move a joint)",
        "power-cycle the robot (torque is off at power-on; `robotctl run --keep-torque` "
        "leaves it on), then apply again",
    )


def _eeprom_servos_reading(bus: ServoBus, plan: Sequence[SettingDiff], item: str) -> list[int]:
    """The servos with an EEPROM item in `plan` whose `item` (Lock, Torque Enable) is set."""
    ids = sorted({e.servo_id for e in plan if e.area == "EEPROM"})
    return [i for i in ids if despite_standing_alarm(partial(bus.read, i, item))]


def _labels(robot: RobotConfig, ids: Iterable[int]) -> str:
    return ", ".join(f"{i} ({_joint_name(robot, i)})" for i in ids)


def _nothing_written(restored: Sequence[SettingDiff]) -> str:
    if not restored:
        return "nothing was written"
    return (
        "nothing was written but Status Return Level 2 to servo(s) "
        + _ids_text(e.servo_id for e in restored)
        + " (so that they answer)"
    )


def apply(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    ids: Sequence[int] | None = None,
    planned: ApplyPlan | None = None,
) -> list[SettingDiff]:
    """Write only the items that differ (`planned`, else a fresh `plan_apply`); return them.

    Order: `write_plan`. Before the first write every problem that stops it (servos missing,
    a Lock set, torque on) is looked for and raised in one Refusal, nothing written; a fault
    then raises NothingWritten (done by `plan_apply`). Each written item (except the baud rate)
    is read back; a mismatch raises BusError. Any stop after the first write (bus fault, alarm,
    Ctrl-C) raises ApplyIncomplete listing what was and was not written. Servos that answer PING
    only get Status Return Level 2 first (returned too).
    """
    if planned is None:
        planned = plan_apply(bus, robot, firmware, areas, ids)
    plan = write_plan(planned.todo)
    written: list[SettingDiff] = []
    try:
        for entry in plan:
            _write_setting(bus, entry)
            written.append(entry)
    except KeyboardInterrupt:
        raise incomplete(
            f"interrupted ({interrupt_cause()})", ExitCode.INTERRUPTED, plan, written
        ) from None
    except RobotCtlError as err:
        raise incomplete(err.message, err.exit_code, plan, written, err.fix) from err
    return planned.restored + planned.todo


def incomplete(
    cause: str,
    exit_code: ExitCode,
    plan: Sequence[SettingDiff],
    written: Sequence[SettingDiff],
    cause_fix: str = "",
) -> ApplyIncomplete:
    """The ApplyIncomplete of an apply that `cause` stopped after the first len(`written`)
    entries of `plan`: what was written, what not, the write in progress, servos moved to a
    new baud rate, and how to finish (`cause_fix`, then the same command again)."""
    pending = list(plan[len(written) :])
    message = (
        f"apply stopped after writing {len(written)} of {len(plan)} settings "
        f"({_count_by_servo(written) or 'none'}); not written: {_count_by_servo(pending)}"
    )
    if pending:
        first = pending[0]
        message += (
            f"; the write in progress was servo {first.servo_id} ({first.joint}) "
            f"{first.item} = {first.wanted}, which may or may not have taken"
        )
    moved = [e for e in written if e.item == "baud_rate"]
    fix = (
        f"{cause_fix or 'fix the cause'}, then run the same `robotctl firmware apply` again: it "
        "re-reads every servo and writes only what still differs"
    )
    if moved:
        new_bps = BAUD_RATES.get(moved[0].wanted, moved[0].wanted)
        # The write in progress may have moved its servo: it is at one rate or the other.
        in_progress = pending[0].servo_id if pending and pending[0].item == "baud_rate" else None
        old = sorted({e.servo_id for e in pending if e.item == "baud_rate"} - {in_progress})
        message += (
            f"; servos {_ids_text([e.servo_id for e in moved])} now answer only at {new_bps} "
            "bit/s"
            + (f", servo {in_progress} at one of the two rates" if in_progress is not None else "")
            + (f", servos {_ids_text(old)} still at the old rate" if old else "")
        )
        fix += " (it finds servos at either rate and finishes the baud change)"
    return ApplyIncomplete(
        f"{message}. Cause: {cause}",
        fix,
        exit_code,
        written,
        pending,
        cause=cause,
        cause_fix=cause_fix,
    )


def _count_by_servo(entries: Sequence[SettingDiff]) -> str:
    counts: dict[int, int] = {}
    for e in entries:
        counts[e.servo_id] = counts.get(e.servo_id, 0) + 1
    return ", ".join(f"servo {i}: {n}" for i, n in counts.items())


def _ids_text(ids: Iterable[int]) -> str:
    return ", ".join(str(i) for i in sorted(set(ids))) or "none"


def _write_rank(entry: SettingDiff) -> int:
    return {"status_return_level": 0, "baud_rate": 2}.get(entry.item, 1)


def _write_setting(bus: ServoBus, entry: SettingDiff) -> None:
    """Write one item and confirm it by reading it back (the baud rate: by the servo falling
    silent at the old rate, or reading the new value); a lost reply is retried."""
    if entry.item == "baud_rate":
        _write_baud_rate(bus, entry)
        return
    if entry.item == "status_return_level" and entry.current < entry.wanted:
        # The servo does not yet answer writes: the write works but its reply never comes.
        with contextlib.suppress(BusTimeout):
            bus.write(entry.servo_id, entry.item, entry.wanted)
    else:
        despite_standing_alarm(lambda: bus.write(entry.servo_id, entry.item, entry.wanted))
    readback = despite_standing_alarm(lambda: bus.read(entry.servo_id, entry.item))
    if readback != entry.wanted:
        raise BusError(
            f"servo {entry.servo_id} ({entry.joint}): wrote {entry.item} = {entry.wanted} but "
            f"it reads back {readback}",
            "check that no other program writes to the bus, then apply again",
            servo_id=entry.servo_id,
        )


def _write_baud_rate(bus: ServoBus, entry: SettingDiff) -> None:
    """Write the Baud Rate register; if its reply is lost, tell whether it took: a servo that
    took it is silent at the old rate (confirmed later at the new one)."""
    for _ in range(ATTEMPTS):
        try:
            bus.write(entry.servo_id, entry.item, entry.wanted)
            return
        except (BusTimeout, CorruptPacket):
            pass
        try:
            now = retrying(lambda: bus.read(entry.servo_id, entry.item))
        except BusTimeout:
            return  # silent at the old rate: it runs at the new one
        if now == entry.wanted:
            return
    raise BusTimeout(
        f"servo {entry.servo_id} ({entry.joint}): no confirmed write of baud_rate = "
        f"{entry.wanted} after {ATTEMPTS} tries, and it still answers at the old rate",
        "check its cable and power, then apply again",
        servo_id=entry.servo_id,
    )


def verify(
    bus: ServoBus,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: Iterable[str] = AREAS,
    ids: Sequence[int] | None = None,
) -> list[SettingDiff]:
    """Re-read every wanted item; return what still differs (empty when provisioned)."""
    return diff(bus, robot, firmware, areas, ids)


def check_set_id_args(from_id: int, to_id: int) -> None:
    """Raise UsageError for ids outside 0..253 or equal ids (before any port is opened)."""
    for flag, value in (("--from", from_id), ("--to", to_id)):
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_ID:
            raise UsageError(f"{flag} {value!r} is not a servo id", f"use an id in 0..{MAX_ID}")
    if from_id == to_id:
        raise UsageError(f"--from and --to are both {from_id}", "give the servo a different id")


def set_id(
    bus: ServoBus, from_id: int, to_id: int, on_note: Callable[[str], None] | None = None
) -> PingInfo:
    """Renumber the servo at `from_id` to `to_id`; returns its ping at the new id. `on_note`
    hears of any other setting it had to write.

    Raises UsageError for ids outside 0..253 or equal ids, ConfigError (nothing written) if
    nothing answers at `from_id` while another servo does, if anything answers at `to_id`, or
    if either id gets only corrupt replies (two servos sharing it); BusError (nothing written)
    if no id at all answers (power, cable or baud rate). A servo at `from_id` at Status Return
    Level 0 (it answers PING only) first gets level 2 written blind, as `firmware apply` does.
    Each check retries lost replies, so one lost reply never makes a taken id look free. After
    the write, the servo must answer at `to_id` and nothing at `from_id` (else a second servo
    had `from_id`: BusError saying so).
    Connect one servo with the id being changed at a time: every servo at `from_id` obeys.
    """
    check_set_id_args(from_id, to_id)
    target = probe(bus, [to_id])
    if target.found:
        raise ConfigError(
            f"id {to_id} is already taken by a servo on the bus (model "
            f"{target.found[to_id].model}); nothing was changed",
            "choose a free id (robotctl scan lists the ids in use), or renumber that servo first",
        )
    if target.garbled:
        raise ConfigError(
            f"something answers at id {to_id}, with corrupt replies ({ATTEMPTS} tries): the id "
            "is taken, perhaps by two servos; nothing was changed",
            "choose a free id (robotctl scan), or connect the servos one at a time",
        )
    if target.ping_only:
        raise ConfigError(
            f"id {to_id} is already taken by a servo at Status Return Level 0 (it answers PING "
            "only); nothing was changed",
            "choose a free id (robotctl scan names that servo), or renumber it first",
        )
    source = probe(bus, [from_id])
    if source.ping_only:  # no write could be confirmed: give it status replies back first
        with contextlib.suppress(BusTimeout):
            bus.write(from_id, "status_return_level", REQUIRED_STATUS_RETURN_LEVEL)
        source = probe(bus, [from_id])
        if source.ping_only:
            raise ConfigError(
                f"servo {from_id} is at Status Return Level 0 (it answers PING only) and did "
                f"not take level {REQUIRED_STATUS_RETURN_LEVEL}, so a new id could not be "
                "confirmed; nothing else was changed",
                "check that its EEPROM is not locked (power-cycle it) and try again",
            )
        if on_note is not None:
            on_note(
                f"servo {from_id} was at Status Return Level 0 (it answered PING only): wrote "
                f"level {REQUIRED_STATUS_RETURN_LEVEL}, so it now answers every instruction"
            )
    if source.garbled:
        raise ConfigError(
            f"servo id {from_id} answers only with corrupt replies ({ATTEMPTS} tries): two or "
            "more servos probably share it (new AX-12A all ship as id 1); nothing was changed",
            f"connect only the servo to renumber (one servo at id {from_id}), then try again",
        )
    if not source.found:
        if (
            first_answering(bus, (i for i in range(MAX_ID + 1) if i not in (from_id, to_id)))
            is None
        ):
            raise _nothing_answers(bus, from_id)
        raise ConfigError(
            f"no servo answers at id {from_id}; nothing was changed",
            "check power, cabling and --baud; `robotctl scan` lists the ids that answer "
            "(a new AX-12A answers at id 1, 1000000 baud)",
        )
    if retrying(lambda: bus.read(from_id, "lock")):  # the id write would be refused
        raise ConfigError(
            f"servo {from_id} has its EEPROM locked (Lock = 1), so it cannot take a new id; "
            "nothing was changed",
            "power-cycle it (the lock clears at power-up), then run set-id again",
        )
    where = f"run `robotctl scan --ids {min(from_id, to_id)},{max(from_id, to_id)}` to see which"
    try:
        _write_id(bus, from_id, to_id)
    except KeyboardInterrupt:
        raise Interrupted(
            f"interrupted ({interrupt_cause()}) while writing id {to_id} to servo {from_id}: it "
            "answers at one of the two ids",
            where,
        ) from None
    try:
        moved = probe(bus, [to_id])
        left = probe(bus, [from_id])
    except KeyboardInterrupt:
        raise Interrupted(
            f"interrupted ({interrupt_cause()}) while confirming that servo {from_id} took id "
            f"{to_id}: it answers at one of the two ids (likely {to_id}: set-id would now call "
            f"{to_id} taken)",
            where,
        ) from None
    if not moved.found:
        raise BusError(
            f"servo {from_id} did not take the new id {to_id}"
            + (" (corrupt replies at the new id)" if moved.garbled else ""),
            "check that its EEPROM is not locked (power-cycle it) and try again; "
            f"`robotctl scan --ids {from_id},{to_id}` shows where it answers",
        )
    if left.found or left.garbled:
        raise BusError(
            f"servo {from_id} now answers at id {to_id}, but something still answers at id "
            f"{from_id}: there were two servos at id {from_id}, and now both {from_id} and "
            f"{to_id} may be shared",
            f"connect one servo at a time and check each with `robotctl scan --ids "
            f"{from_id},{to_id}`; renumber with set-id until every id is unique",
        )
    return moved.found[to_id]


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
