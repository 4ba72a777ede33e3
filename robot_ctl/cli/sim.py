"""`robotctl sim`: simulators. `sim bus` serves emulated AX-12A servos on a virtual U2D2 (pty)."""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
from types import FrameType

from robot_ctl.errors import ExitCode, UsageError

DEFAULT_IDS = "1-18"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `sim` with its nested sub-commands (`sim bus`; others add theirs to `sim_commands`)."""
    sim = subparsers.add_parser("sim", help="run simulators (virtual servo bus, ...)")
    sim.set_defaults(func=lambda args: _print_help(sim))
    sim_commands = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    register_bus(sim_commands)


def _print_help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def register_bus(sim_commands: argparse._SubParsersAction) -> None:
    """Add `sim bus` to the `sim` sub-parsers."""
    bus = sim_commands.add_parser(
        "bus",
        help="emulate AX-12A servos behind a virtual U2D2 (prints the pty path first)",
        description=(
            "Open a pseudo-terminal with emulated AX-12A servos (Protocol 1.0) and print its path "
            "as the first line of stdout; serve until SIGINT or SIGTERM. Use the path as --port."
        ),
    )
    which = bus.add_mutually_exclusive_group()
    which.add_argument(
        "--ids",
        default=None,
        help=f"servo ids, ranges and lists like 1-18 or 1,2,5-7 (default {DEFAULT_IDS})",
    )
    which.add_argument(
        "--robot", metavar="FILE", help="take the servo ids from a robot config YAML"
    )
    bus.add_argument(
        "--wire-timing",
        action="store_true",
        help="delay replies by the real wire time at --baud plus each servo's return delay",
    )
    bus.add_argument("--baud", default="1000000", help="bus baud rate (default 1000000)")
    bus.add_argument("--drop-rate", default="0", help="probability 0..1 of dropping each reply")
    bus.add_argument(
        "--corrupt-rate", default="0", help="probability 0..1 of corrupting each reply"
    )
    bus.add_argument("--seed", default=None, help="random seed for --drop-rate/--corrupt-rate")
    bus.set_defaults(func=run_bus)


def parse_ids(text: str, flag: str = "--ids") -> list[int]:
    """Servo ids from `1-18` / `1,2,5-7` syntax, sorted; UsageError naming `flag` if invalid."""
    ids: set[int] = set()
    fix = f"give ids 0..253 as a list and/or ranges, e.g. {flag} 1-18 or {flag} 1,2,5-7"
    for part in text.split(","):
        part = part.strip()
        lo_text, dash, hi_text = part.partition("-")
        try:
            lo = int(lo_text)
            hi = int(hi_text) if dash else lo
        except ValueError:
            raise UsageError(f"{flag}: {part!r} is not an id or a range in {text!r}", fix) from None
        if not 0 <= lo <= hi <= 253:
            raise UsageError(f"{flag}: {part!r} is not within 0..253 (low to high)", fix)
        ids.update(range(lo, hi + 1))
    return sorted(ids)


def _parse_rate(text: str, flag: str) -> float:
    try:
        rate = float(text)
    except ValueError:
        rate = -1.0
    if not 0.0 <= rate <= 1.0:
        raise UsageError(f"{flag}: {text!r} is not a probability", f"give {flag} a number 0..1")
    return rate


def _ids_from_robot(path: str) -> list[int]:
    config = importlib.import_module("robot_ctl.config")
    load_robot = getattr(config, "load_robot", None)
    if load_robot is None:
        raise UsageError(
            "--robot needs robot_ctl.config, not yet available",
            "use --ids for now, e.g. --ids 1-18",
        )
    return sorted(load_robot(path).all_servo_ids())


def run_bus(args: argparse.Namespace) -> int:
    """Serve the virtual U2D2 until SIGINT/SIGTERM; the pty path is the first stdout line."""
    from sim_backend.faults import FaultInjector
    from sim_backend.virtual_u2d2 import VirtualU2D2, baud_register_for

    ids = (
        _ids_from_robot(args.robot)
        if args.robot
        else parse_ids(DEFAULT_IDS if args.ids is None else args.ids)
    )
    try:
        baud = int(args.baud)
        baud_register_for(baud)
    except ValueError as err:
        raise UsageError(
            f"--baud: {args.baud!r} is not an AX-12A baud rate ({err})",
            "use 1000000 (the AX-12A default), 500000, 115200, 57600, ...",
        ) from None
    drop = _parse_rate(args.drop_rate, "--drop-rate")
    corrupt = _parse_rate(args.corrupt_rate, "--corrupt-rate")
    try:
        seed = int(args.seed) if args.seed is not None else None
    except ValueError:
        raise UsageError(f"--seed: {args.seed!r} is not an integer", "e.g. --seed 1") from None
    faults = FaultInjector()
    if drop or corrupt:
        faults.set_rates(drop=drop, corrupt=corrupt, seed=seed)

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with VirtualU2D2(ids=ids, baud=baud, wire_timing=args.wire_timing, faults=faults) as u2d2:
            print(u2d2.port_path, flush=True)
            print(
                f"robotctl sim bus: serving {len(ids)} AX-12A servo(s) (ids {_ranges(ids)}) at "
                f"{baud} baud{', wire timing' if args.wire_timing else ''}; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            while not stop.wait(0.2):
                if not u2d2.running:
                    break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return ExitCode.OK


def _ranges(ids: list[int]) -> str:
    """`1-18` style text for sorted ids."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{lo}-{hi}" if hi > lo else f"{lo}" for lo, hi in runs) or "none"
