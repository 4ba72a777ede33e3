"""`robotctl config check FILE...`: validate robot and servo-provisioning configs.

Each FILE is a robot config, or a provisioning config when its top level has `settings:`. Prints a
summary of each valid file; the first invalid one ends the command with its error (file, key path,
value, fix) and exit code 3 (ExitCode.CONFIG). With `--gait NAME` each robot is also checked
against that gait's joint limits and self-collision envelope (exit code 4 if refused).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import yaml

from robot_ctl.config import default_robot_path, load_firmware, load_robot
from robot_ctl.config.firmware import FirmwareConfig
from robot_ctl.config.robot import RobotConfig
from robot_ctl.config.validate import ConfigLoader
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.gait import DEFAULT_FREQ_HZ, MAX_FREQ_HZ, MIN_FREQ_HZ, GaitParams, parse_gait
from robot_ctl.input_files import special_file_kind
from robot_ctl.model.friction import require_mu

FACTORY_ID = 1  # the id of every new AX-12A


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `config check` to `subparsers`."""
    parser = subparsers.add_parser("config", help="validate robot and firmware configs")
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION")
    check = sub.add_parser(
        "check",
        help="validate config files and print a summary",
        description="Validate robot configs (firmware_config/robot_n*.yaml or your own) and "
        "provisioning configs (ax12a.yaml); exit 3 with the first error.",
    )
    check.add_argument(
        "files",
        nargs="*",
        type=Path,
        metavar="FILE",
        help="robot or firmware YAML files (default: the shipped 6-module robot)",
    )
    check.add_argument(
        "--gait", metavar="NAME", help="also check this gait on each robot (e.g. body60)"
    )
    check.add_argument(
        "--freq",
        type=float,
        metavar="HZ",
        help=f"with --gait: gait frequency to check speeds at (default {DEFAULT_FREQ_HZ:g})",
    )
    check.add_argument(
        "--mu",
        type=float,
        help="with --gait: the floor's friction, to check the servo torques at (as run --mu)",
    )
    check.set_defaults(func=check_command)
    parser.set_defaults(func=lambda args: _usage(parser))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def _is_firmware_file(path: Path) -> bool:
    """A provisioning file has a top-level `settings` mapping; anything else is a robot."""
    if special_file_kind(path) is not None:
        return False  # a FIFO (`<(...)`) reads once: it is taken as a robot config
    try:
        # Undecodable bytes replaced: the loader it picks then tells where they are.
        data = yaml.load(path.read_text(encoding="utf-8", errors="replace"), Loader=ConfigLoader)
    except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
        return False  # let the robot loader report the problem with its context
    if not isinstance(data, dict) or "modules" in data:
        return False
    return any(key in data for key in ("settings", "model_number", "angle_limits_from_robot"))


def check_command(args: argparse.Namespace) -> int:
    """Validate each file and print its summary; errors propagate as ConfigError (exit 3)."""
    if args.freq is not None and args.gait is None:
        raise UsageError("--freq needs --gait", "add --gait NAME, e.g. --gait body60")
    if args.freq is not None and not (
        math.isfinite(args.freq) and MIN_FREQ_HZ <= args.freq <= MAX_FREQ_HZ
    ):
        raise UsageError(
            f"--freq {args.freq:g} is outside {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} gait cycles/s "
            "(the range `robotctl run` takes)",
            "e.g. --freq 0.5",
        )
    if args.mu is not None and args.gait is None:
        raise UsageError("--mu needs --gait", "add --gait NAME, e.g. --gait body60")
    if args.mu is not None:
        require_mu(args.mu)
    from robot_ctl.control.safety import check_rest_pose

    files = list(args.files) or [default_robot_path()]
    gait = parse_gait(args.gait) if args.gait is not None else None  # unknown or "": exit 2
    for path in files:
        if _is_firmware_file(path):
            print(_firmware_summary(load_firmware(path)))
            continue
        robot = load_robot(path)
        check_rest_pose(robot)
        gait_text, gait_warnings = (
            _gait_summary(robot, gait, args.gait, args.freq or DEFAULT_FREQ_HZ, args.mu)
            if gait is not None
            else (None, [])
        )
        print(f"{path}: OK")  # only once the gait, if any, passed too: no OK before a refusal
        where = f"{path}: " if len(files) > 1 else ""  # several robots: say whose warning it is
        print(robot.summary())
        if FACTORY_ID in robot.all_servo_ids():
            module, kind, _ = robot.joint_by_id(FACTORY_ID)
            print(
                f"warning: {where}module {module} {kind} uses servo id {FACTORY_ID}, the id "
                "every new AX-12A ships with: a new servo plugged into this bus would share it "
                "(give it another id with `robotctl firmware set-id`)",
                file=sys.stderr,
            )
        if gait_text is not None:
            print(gait_text)
        for warning in gait_warnings:  # on stderr, as run gives them and as the id warning above
            print(f"warning: {where}{warning}", file=sys.stderr)
    return ExitCode.OK


def _firmware_summary(firmware: FirmwareConfig) -> str:
    lines = [f"{firmware.source}: OK (provisioning for model {firmware.model_number})"]
    if firmware.angle_limits_from_robot:
        lines.append("  cw_angle_limit / ccw_angle_limit: each joint's min_ticks / max_ticks")
    lines += [f"  {name} = {value}" for name, value in firmware.settings]
    return "\n".join(lines)


def _gait_summary(
    robot: RobotConfig,
    params: GaitParams,
    gait_arg: str,
    freq_hz: float,
    mu: float | None,
) -> tuple[str, list[str]]:
    """The gait's safety summary on `robot` with the joint speeds at `freq_hz` (cycles/s), and
    `run`'s warnings: joint speed, and servo torque on a floor of friction `mu` when given
    (`gait_arg`: the --gait value, named in the torque warning's command)."""
    from robot_ctl.control.safety import (
        check_gait,
        double_stance_warning,
        servo_load_warning,
        servo_speed_warning,
    )
    from robot_ctl.gait import GaitGenerator

    generator = GaitGenerator(params, robot.n_modules)
    report = check_gait(robot, generator, freq_hz=freq_hz)
    warnings = [
        servo_speed_warning(report, freq_hz),
        double_stance_warning(robot, params, freq_hz),
        servo_load_warning(robot, params, mu, gait_arg=gait_arg) if mu is not None else None,
    ]
    return report.summary(), [w for w in warnings if w]
