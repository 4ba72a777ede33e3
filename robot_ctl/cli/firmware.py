"""`robotctl firmware diff|apply|verify|set-id`: provision the servos of a robot.

- `diff`: read every wanted setting back from each servo and print what differs (exit 0).
- `apply`: write only what differs (each write confirmed by a read-back), print what was written;
  `--dry-run` prints what it would write and writes nothing. A baud-rate change is confirmed by
  re-reading every servo at the new rate.
- `verify`: re-read everything; exit 0 when all match, 3 (CONFIG) listing what does not.
- `set-id --from A --to B`: renumber one servo; refused (exit 3) if B is taken or A absent
  (exit 5 when no id answers at all).

Settings come from `--firmware FILE` (default: the shipped ax12a.yaml) and each joint's angle
limits from `--robot FILE` (default: the shipped 6-module robot). Both are validated before the
port is opened. When the firmware file sets a baud rate and some servos are silent at `--baud`,
they are looked for at that rate and at 1 Mbps (an earlier apply stopped during its baud-rate
phase): each servo is then handled at the rate it answers at, so the same command finishes it.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from robot_ctl import provisioning
from robot_ctl.config import default_robot_path, load_firmware, load_robot
from robot_ctl.config.firmware import FirmwareConfig
from robot_ctl.config.robot import RobotConfig
from robot_ctl.errors import ConfigError, ExitCode, Interrupted, RobotCtlError, UsageError
from robot_ctl.hal.bus import ServoBus
from robot_ctl.hal.errors import BusError
from robot_ctl.interrupts import interrupt_cause

AREA_CHOICES = {"all": provisioning.AREAS, "eeprom": ("EEPROM",), "ram": ("RAM",)}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl firmware ...` to `subparsers`."""
    parser = subparsers.add_parser(
        "firmware", help="provision servos: diff, apply, verify settings; set ids"
    )
    sub = parser.add_subparsers(dest="firmware_command", metavar="ACTION")
    for name, func, text in (
        ("diff", diff_command, "show settings that differ from the wanted ones"),
        ("apply", apply_command, "write only the settings that differ"),
        ("verify", verify_command, "re-read every setting; exit 3 if any differs"),
    ):
        action = sub.add_parser(name, help=text, description=text)
        _add_bus_flags(action)
        action.add_argument(
            "--robot",
            type=Path,
            metavar="FILE",
            help="robot config with the servo ids and joint limits (default: robot_n6.yaml)",
        )
        action.add_argument(
            "--firmware",
            type=Path,
            metavar="FILE",
            help="provisioning settings (default: the shipped ax12a.yaml)",
        )
        action.add_argument(
            "--area",
            choices=sorted(AREA_CHOICES),
            default="all",
            help="memory area to handle: eeprom (kept at power-off), ram (reset) or all",
        )
        action.add_argument("--json", action="store_true", help="print the settings as JSON")
        if name == "apply":
            action.add_argument(
                "--dry-run",
                action="store_true",
                help="print what would be written (as diff does) and write nothing",
            )
        action.set_defaults(func=func)
    set_id = sub.add_parser(
        "set-id",
        help="renumber one servo (e.g. a new one, which ships as id 1)",
        description="Change a servo's id. Refused if --to is taken or nothing answers at --from. "
        "Connect one servo with the --from id at a time.",
    )
    _add_bus_flags(set_id)
    set_id.add_argument("--from", dest="from_id", type=int, required=True, metavar="A")
    set_id.add_argument("--to", dest="to_id", type=int, required=True, metavar="B")
    set_id.set_defaults(func=set_id_command)
    parser.set_defaults(func=lambda args: _usage(parser))


def _add_bus_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port", required=True, help="serial device path, or 'auto' to find a U2D2"
    )
    parser.add_argument(
        "--baud", type=int, default=1_000_000, help="bus speed in bit/s (default 1000000)"
    )
    parser.add_argument(
        "--latency-ms",
        type=float,
        default=1.0,
        help="USB latency the reply timeout allows for (default 1; use 16 if the FTDI latency "
        "timer cannot be lowered)",
    )


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def open_bus(args: argparse.Namespace, baud: int | None = None) -> ServoBus:
    """The DynamixelBus for `--port` at `baud` (default `--baud`), not yet opened."""
    from robot_ctl.hal.dynamixel_bus import SUPPORTED_BAUD_RATES, DynamixelBus
    from robot_ctl.hal.port_discovery import bus_latency_ms, resolve_port

    if args.baud not in SUPPORTED_BAUD_RATES:
        rates = ", ".join(str(b) for b in SUPPORTED_BAUD_RATES)
        raise UsageError(f"--baud {args.baud} is not an AX-12A baud rate", f"use one of {rates}")
    if not 0 < args.latency_ms <= 255:
        raise UsageError(
            f"--latency-ms {args.latency_ms} must be above 0 and at most 255",
            "give the FTDI latency timer in ms (1 after the fix; 16 is the Linux default)",
        )
    rate = args.baud if baud is None else baud
    port = resolve_port(args.port)
    latency = bus_latency_ms(port, args.latency_ms, loop_hz=None)
    return DynamixelBus(port, baud=rate, latency_timer_ms=latency)


def _configs(args: argparse.Namespace) -> tuple[RobotConfig, FirmwareConfig]:
    robot = load_robot(args.robot if args.robot is not None else default_robot_path())
    return robot, load_firmware(args.firmware)


Action = Callable[
    [ServoBus, RobotConfig, FirmwareConfig, list[int]], list[provisioning.SettingDiff]
]


def _rates_to_try(args: argparse.Namespace, firmware: FirmwareConfig) -> list[int]:
    """Other bus rates where servos of an interrupted baud change may be: the firmware's target
    and the factory 1 Mbps (only when the firmware file sets a baud rate)."""
    if firmware.baud_rate_bps is None:
        return []
    rates = [firmware.baud_rate_bps, 1_000_000]
    return [r for i, r in enumerate(rates) if r != args.baud and r not in rates[:i]]


def _servos_by_rate(
    args: argparse.Namespace, robot: RobotConfig, firmware: FirmwareConfig
) -> dict[int, list[int]]:
    """bus rate → the robot's servo ids to handle at it (all at `--baud` unless some are silent
    there and answer at another rate a baud change would have left them at)."""
    ids = list(robot.all_servo_ids())
    groups = {args.baud: ids}
    others = _rates_to_try(args, firmware)
    if not others:
        return groups
    with open_bus(args) as bus:
        silent = provisioning.probe(bus, ids).silent
    for rate in others:
        if not silent:
            break
        with open_bus(args, rate) as bus:
            found = sorted(provisioning.probe(bus, silent).found)
        if found:
            groups[rate] = found
            silent = [i for i in silent if i not in found]
    moved = {i for rate, found in groups.items() if rate != args.baud for i in found}
    groups[args.baud] = [i for i in ids if i not in moved]
    for rate, found in groups.items():
        if rate != args.baud:
            print(
                f"servos {', '.join(map(str, found))} answer at {rate} bit/s, not --baud "
                f"{args.baud} (another rate than the rest: an interrupted baud-rate change, or "
                f"a servo set so): handling them at {rate}",
                file=sys.stderr,
            )
    # The servos already at the firmware's rate first: they need no baud change, so every
    # baud-rate write comes after their settings, and a stop leaves them where they will stay.
    target = firmware.baud_rate_bps
    order = sorted(groups, key=lambda rate: rate != target)
    return {rate: groups[rate] for rate in order if groups[rate]}


def _run(
    args: argparse.Namespace, action: Action
) -> tuple[RobotConfig, FirmwareConfig, list[provisioning.SettingDiff]]:
    """`action` (reads only) on each group of servos at its bus rate; the results joined."""
    robot, firmware = _configs(args)
    out: list[provisioning.SettingDiff] = []
    for rate, ids in _servos_by_rate(args, robot, firmware).items():
        with open_bus(args, rate) as bus:
            out += action(bus, robot, firmware, ids)
    return robot, firmware, out


def _apply_all(
    args: argparse.Namespace, areas: tuple[str, ...]
) -> tuple[RobotConfig, FirmwareConfig, list[provisioning.SettingDiff]]:
    """`provisioning.apply` on each group of servos at its bus rate. Every group is planned
    and checked (servos missing, a Lock set, torque on) before the first write at any rate, and
    the problems of every rate are told in one refusal; a stop before the first write says
    nothing was written (but the Status Return Level restores of planning), and one after it
    accounts for the writes and the settings left at every rate. Returns what was written: the
    restores, then each group's settings."""
    try:
        robot, firmware = _configs(args)
        groups = _servos_by_rate(args, robot, firmware)
    except (RobotCtlError, KeyboardInterrupt) as err:
        raise provisioning.stopped_before_writing(err) from err
    plans: dict[int, provisioning.ApplyPlan] = {}
    restored: list[provisioning.SettingDiff] = []  # planning writes Status Return Level 2
    problems: list[RobotCtlError] = []  # at every rate, told together
    for rate, ids in groups.items():
        try:
            with open_bus(args, rate) as bus:
                plans[rate] = provisioning.plan_apply(
                    bus, robot, firmware, areas, ids, restored, refuse=False
                )
        except provisioning.NothingWritten:
            raise  # its account names the restores already made
        except (RobotCtlError, KeyboardInterrupt) as err:  # the port at that rate
            raise provisioning.stopped_before_writing(err, restored) from err
        restored += plans[rate].restored
        problems += plans[rate].problems
    if problems:
        raise provisioning.refusal(problems, restored)
    to_write = {rate: provisioning.write_plan(plan.todo) for rate, plan in plans.items()}
    rates = list(groups)
    written = list(restored)
    for k, rate in enumerate(rates):
        later = [e for other in rates[k + 1 :] for e in to_write[other]]
        try:
            with open_bus(args, rate) as bus:
                provisioning.apply(bus, robot, firmware, areas, groups[rate], plans[rate])
        except provisioning.ApplyIncomplete as err:  # its account must hold every group's
            raise err.after(written, later) from err.__cause__
        except (RobotCtlError, KeyboardInterrupt) as err:  # before this group's first write
            if written == restored:  # no setting written yet
                raise provisioning.stopped_before_writing(err, restored) from err
            raise _stopped(err, [*written, *to_write[rate], *later], written) from None
        written += plans[rate].todo
    return robot, firmware, written


def _stopped(
    err: RobotCtlError | KeyboardInterrupt,
    plan: list[provisioning.SettingDiff],
    written: list[provisioning.SettingDiff],
) -> provisioning.ApplyIncomplete:
    """The account of an apply that `err` stopped after `written` of `plan` were written."""
    if isinstance(err, KeyboardInterrupt):
        return provisioning.incomplete(
            f"interrupted ({interrupt_cause()})", ExitCode.INTERRUPTED, plan, written
        )
    return provisioning.incomplete(err.message, err.exit_code, plan, written, err.fix)


def diff_command(args: argparse.Namespace) -> int:
    """Print the settings that differ; exit 0 either way."""
    areas = AREA_CHOICES[args.area]
    robot, firmware, found = _run(args, lambda b, r, f, i: provisioning.diff(b, r, f, areas, i))
    n = len(robot.all_servo_ids())
    if args.json:
        print(json.dumps([d.as_dict() for d in found]))
    elif found:
        print(provisioning.format_diff_table(found))
        print(provisioning.summarize(found, n))
    else:
        print(_all_match(robot, firmware, areas))
    return ExitCode.OK


def apply_command(args: argparse.Namespace) -> int:
    """Write only what differs and print it; exit 0."""
    areas = AREA_CHOICES[args.area]
    if args.dry_run:
        return _dry_run(args, areas)
    robot, firmware, written = _apply_all(args, areas)
    n = len(robot.all_servo_ids())
    moved = firmware.baud_rate_bps is not None and any(d.item == "baud_rate" for d in written)
    # What was written is told first: the check at a new baud rate may still fail or be cut.
    if args.json:
        print(json.dumps([d.as_dict() for d in written]), flush=True)
    elif not written:
        print(f"nothing to write: {_all_match(robot, firmware, areas)}")
    else:
        print(provisioning.format_diff_table(written))
        eeprom = sum(d.area == "EEPROM" for d in written)
        servos = len({d.servo_id for d in written})
        print(
            f"wrote {len(written)} setting{'' if len(written) == 1 else 's'} (EEPROM {eeprom}, "
            f"RAM {len(written) - eeprom}) on "
            f"{servos} of {n} servos; {n - servos} already matched (robot {robot.source})",
            flush=True,
        )
    if moved:
        _confirm_new_rate(args, robot, firmware, areas)
        if not args.json:
            print(
                f"the baud rate changed: all {n} servos answer at {firmware.baud_rate_bps} "
                f"bit/s and match (re-read at that rate); from now on pass --baud "
                f"{firmware.baud_rate_bps}"
            )
    return ExitCode.OK


def _dry_run(args: argparse.Namespace, areas: tuple[str, ...]) -> int:
    """`apply --dry-run`: what apply would write, in its order; nothing is written. When apply
    would refuse (servos missing, a Lock set, torque on), every such problem is raised after
    the list, in one error."""
    problems: list[RobotCtlError] = []

    def planned(
        bus: ServoBus, robot: RobotConfig, firmware: FirmwareConfig, ids: Sequence[int]
    ) -> list[provisioning.SettingDiff]:
        found, stops = provisioning.survey(bus, robot, firmware, areas, ids)
        problems.extend(stops)
        return found

    try:
        robot, firmware, found = _run(args, planned)
    except (RobotCtlError, KeyboardInterrupt) as err:
        raise provisioning.stopped_before_writing(err) from err
    plan = provisioning.write_plan(found)
    n = len(robot.all_servo_ids())
    if args.json:
        print(json.dumps([d.as_dict() for d in plan]), flush=True)
    elif plan:
        print(provisioning.format_diff_table(plan))
        print(f"dry run: {provisioning.summarize(plan, n)}; nothing was written", flush=True)
    else:
        print(f"dry run: nothing to write: {_all_match(robot, firmware, areas)}")
    if problems:
        raise provisioning.refusal(problems, [])  # the real apply stops there, before any write
    return ExitCode.OK


def _all_match(robot: RobotConfig, firmware: FirmwareConfig, areas: tuple[str, ...]) -> str:
    """`all N servos of NAME match FILE`, naming the area when only one was compared."""
    what = "" if len(areas) > 1 else f"the {areas[0]} settings of "
    return f"{what}all {len(robot.all_servo_ids())} servos of {robot.name} match {firmware.source}"


def _confirm_new_rate(
    args: argparse.Namespace,
    robot: RobotConfig,
    firmware: FirmwareConfig,
    areas: tuple[str, ...],
) -> None:
    """After a baud-rate change: every servo must answer at the new rate and match there."""
    rate = firmware.baud_rate_bps
    assert rate is not None
    again = (
        "run the same `robotctl firmware apply` again: it looks for the servos at both rates; "
        f"`robotctl scan --baud {rate}` and `--baud {args.baud}` show where each is"
    )
    try:
        with open_bus(args, rate) as bus:
            left = provisioning.verify(bus, robot, firmware, areas)
    except KeyboardInterrupt:
        raise Interrupted(
            f"interrupted ({interrupt_cause()}) while checking the servos at the new baud rate "
            f"{rate} bit/s: the settings above were written and the baud-rate change sent",
            again,
        ) from None
    except RobotCtlError as err:
        raise BusError(
            f"the baud-rate change was sent, but the servos do not all answer at {rate} "
            f"bit/s: {err.message}",
            again,
        ) from err
    if left:
        raise ConfigError(
            "after the baud-rate change: "
            + provisioning.summarize(left, len(robot.all_servo_ids())),
            f"run `robotctl firmware apply --baud {rate}` with the same --robot and --firmware",
        )


def verify_command(args: argparse.Namespace) -> int:
    """Re-read everything; exit 0 when all match, raise ConfigError (exit 3) otherwise."""
    areas = AREA_CHOICES[args.area]
    robot, firmware, left = _run(args, lambda b, r, f, i: provisioning.verify(b, r, f, areas, i))
    n = len(robot.all_servo_ids())
    if args.json:
        print(json.dumps([d.as_dict() for d in left]))
    if not left:
        if not args.json:
            print(f"verified: {_all_match(robot, firmware, areas)}")
        return ExitCode.OK
    if not args.json:
        print(provisioning.format_diff_table(left))
    areas_left = {d.area for d in left}
    why = (
        " (RAM settings reset at every power-up)"
        if areas_left == {"RAM"}
        else " (EEPROM settings differ: they were never written, or a write was cut short)"
    )
    raise ConfigError(
        f"verify failed: {provisioning.summarize(left, n)}",
        f"run `{_apply_command(args)}`{why}",
    )


def _apply_command(args: argparse.Namespace) -> str:
    """The `firmware apply` command for the bus, robot and settings these flags name."""
    words = ["robotctl firmware apply", f"--port {shlex.quote(args.port)}"]
    if args.baud != 1_000_000:
        words.append(f"--baud {args.baud}")
    if args.latency_ms != 1.0:
        words.append(f"--latency-ms {args.latency_ms:g}")
    words.append(f"--robot {shlex.quote(str(args.robot or default_robot_path()))}")
    if args.firmware is not None:
        words.append(f"--firmware {shlex.quote(str(args.firmware))}")
    if args.area != "all":
        words.append(f"--area {args.area}")
    return " ".join(words)


def set_id_command(args: argparse.Namespace) -> int:
    """Renumber one servo; print its ping at the new id."""
    provisioning.check_set_id_args(args.from_id, args.to_id)  # before the port is opened
    with open_bus(args) as bus:
        info = provisioning.set_id(bus, args.from_id, args.to_id, on_note=print)
    model = "AX-12A" if info.model == 12 else f"model {info.model}"
    print(
        f"servo {args.from_id} is now id {info.id} ({model}, firmware "
        f"{'?' if info.firmware is None else info.firmware}); "
        "if it drives a joint, its servo_id in the robot YAML must be this id"
    )
    if info.id == FACTORY_ID:
        print(
            f"robotctl firmware: warning: id {FACTORY_ID} is the id every new AX-12A ships with: "
            "a robot servo there answers together with the next new servo plugged in (and "
            "`set-id --from 1` would renumber both); keep it for spares",
            file=sys.stderr,
        )
    return ExitCode.OK


FACTORY_ID = 1  # a new AX-12A's id; the shipped robots leave it free
