"""`robotctl sim`: simulators. `sim bus` serves emulated AX-12A servos on a virtual U2D2 (pty);
`sim mocap` runs the simulated world and streams it as a simulated OptiTrack (NatNet, unicast).

The world's flags and `run --sim`'s simulator are `robot_ctl.cli.sim_world`. Nothing here imports
`sim_backend` until a simulator is asked for.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import signal
import sys
from types import FrameType
from typing import Any

from robot_ctl.cli.servo_ids import parse_id_ranges
from robot_ctl.cli.sim_world import add_world_flags, sampler_warning, sim_setup
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.gait import DEFAULT_FREQ_HZ, MAX_FREQ_HZ, MIN_FREQ_HZ
from robot_ctl.interrupts import StopFlag, stop_signals

DEFAULT_IDS = "1-18"
# `sim mocap` says when more of the world's servo samples were late: a quiet 0.5 s run has ~2 %
# from its start-up, a starved sampler (a gait and a recorder on 2 busy CPUs) had 18 %.


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `sim` with its nested sub-commands (`sim bus`; others add theirs to `sim_commands`)."""
    sim = subparsers.add_parser("sim", help="run simulators (virtual servo bus, ...)")
    sim.set_defaults(func=lambda args: _print_help(sim))
    sim_commands = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    register_bus(sim_commands)
    register_mocap(sim_commands)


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
        "--robot",
        metavar="FILE",
        help="the servos of a robot config YAML, each at its zero offset (the rest pose)",
    )
    bus.add_argument(
        "--wire-timing",
        action="store_true",
        help="delay replies by the real wire time at --baud plus each servo's return delay",
    )
    bus.add_argument("--baud", default="1000000", help="bus baud rate (default 1000000)")
    bus.add_argument(
        "--usb-latency-ms",
        default="0",
        help="hold each reply until a latency timer of this period (ms) expires, as the U2D2's "
        "FTDI chip does (Linux default 16; default 0: none)",
    )
    bus.add_argument("--drop-rate", default="0", help="probability 0..1 of dropping each reply")
    bus.add_argument(
        "--corrupt-rate", default="0", help="probability 0..1 of corrupting each reply"
    )
    bus.add_argument("--seed", default=None, help="random seed for --drop-rate/--corrupt-rate")
    bus.set_defaults(func=run_bus, command="sim bus")  # errors say `robotctl sim bus: error:`


def _parse_rate(text: str, flag: str) -> float:
    try:
        rate = float(text)
    except ValueError:
        rate = -1.0
    if not 0.0 <= rate <= 1.0:
        raise UsageError(f"{flag}: {text!r} is not a probability", f"give {flag} a number 0..1")
    return rate


def run_bus(args: argparse.Namespace) -> int:
    """Serve the virtual U2D2 until SIGINT/SIGTERM; the pty path is the first stdout line."""
    from robot_ctl.hal.control_table import BAUD_RATES
    from sim_backend.faults import FaultInjector
    from sim_backend.virtual_u2d2 import VirtualU2D2, baud_register_for

    robot = None
    if args.robot:
        from robot_ctl.config import load_robot

        robot = load_robot(args.robot)
        ids = robot.all_servo_ids()
    else:
        ids = parse_id_ranges(DEFAULT_IDS if args.ids is None else args.ids)
    try:
        baud = int(args.baud)
        register = baud_register_for(baud)
        rates = sorted(BAUD_RATES.values(), reverse=True)  # those scan, run and firmware take
        if baud not in rates:
            raise ValueError(f"robotctl takes {', '.join(map(str, rates))}")
    except ValueError as err:
        raise UsageError(
            f"--baud: {args.baud!r} is not an AX-12A baud rate ({err})",
            "use 1000000 (the AX-12A default), 500000, 115200, 57600, ...",
        ) from None
    drop = _parse_rate(args.drop_rate, "--drop-rate")
    corrupt = _parse_rate(args.corrupt_rate, "--corrupt-rate")
    try:
        usb_latency_ms = float(args.usb_latency_ms)
    except ValueError:
        usb_latency_ms = math.nan
    if not 0.0 <= usb_latency_ms <= 255.0:
        raise UsageError(
            f"--usb-latency-ms: {args.usb_latency_ms!r} is not a latency in 0..255 ms",
            "e.g. --usb-latency-ms 16 (the FTDI default on Linux)",
        )
    try:
        seed = int(args.seed) if args.seed is not None else None
    except ValueError:
        raise UsageError(f"--seed: {args.seed!r} is not an integer", "e.g. --seed 1") from None
    faults = FaultInjector()
    if drop or corrupt:
        faults.set_rates(drop=drop, corrupt=corrupt, seed=seed)
    servos = None
    if robot is not None:  # the robot's servos stand at its rest pose, not all at 512
        from sim_backend.world import robot_servos

        servos = robot_servos(robot, baud_register=register)

    stop = StopFlag()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in stop_signals()}  # SIGHUP too
    try:
        with VirtualU2D2(
            ids=ids,
            servos=servos,
            baud=baud,
            wire_timing=args.wire_timing,
            faults=faults,
            off_loop_cpu=True,
            usb_latency_ms=usb_latency_ms,
        ) as u2d2:
            print(u2d2.port_path, flush=True)
            latency = f", USB latency {usb_latency_ms:g} ms" if usb_latency_ms else ""
            print(
                f"robotctl sim bus: serving {len(ids)} AX-12A servo(s) (ids {_ranges(ids)}) at "
                f"{baud} baud{', wire timing' if args.wire_timing else ''}{latency}; "
                "Ctrl-C to stop",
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


# ---------------------------------------------------------------------------- sim mocap


def register_mocap(sim_commands: argparse._SubParsersAction) -> None:
    """Add `sim mocap` to the `sim` sub-parsers."""
    m = sim_commands.add_parser(
        "mocap",
        help="simulated OptiTrack streaming the simulated world (NatNet over UDP unicast)",
        description=(
            "Run the simulated world (servo models moving a body over a floor with friction mu, "
            "optionally a Lego field) and stream it as OptiTrack Motive does: NatNet frames with "
            "one labeled marker and one rigid body per module, SERVERINFO, MODELDEF and echo "
            "replies on the command port, frames unicast to each client that connects, at the "
            "address its CONNECT came from, as Motive's unicast. The first stdout line says "
            "where; with --serve-bus the second is the pty of the world's servos (drive them "
            "with `robotctl run --port PTY`); --gait drives them itself. Runs until "
            "Ctrl-C/SIGTERM or --duration, then prints a JSON summary."
        ),
    )
    robot = m.add_mutually_exclusive_group()
    robot.add_argument("--robot", metavar="FILE", help="robot config YAML (default robot_n6)")
    robot.add_argument("--modules", type=int, help="use the shipped robot_n<N>.yaml (4..8)")
    m.add_argument("--fps", type=float, default=360.0, help="frames per second (360)")
    m.add_argument(
        "--natnet",
        default="4.1",
        choices=("4.1", "4.2", "4.0", "3.1", "3.0"),
        help="NatNet version",
    )
    m.add_argument("--command-port", type=int, default=1510, help="command port (1510; 0 free)")
    m.add_argument(
        "--data-port",
        type=int,
        default=1511,
        help="the data port its server info reports (1511); frames go to each client's address",
    )
    m.add_argument(
        "--client",
        default="127.0.0.1",
        help="loopback host served (127.0.0.1): its clients connect on this computer",
    )
    drive = m.add_mutually_exclusive_group()
    drive.add_argument(
        "--serve-bus", action="store_true", help="serve the world's servos on a virtual U2D2"
    )
    drive.add_argument("--gait", help="drive the world's servos with this gait (e.g. body60)")
    m.add_argument(
        "--freq",
        type=float,
        help=f"gait cycles per second for --gait (default {DEFAULT_FREQ_HZ:g})",
    )
    m.add_argument("--duration", type=float, help="stop after this many seconds")
    add_world_flags(m, for_run=False)
    m.set_defaults(func=run_mocap, command="sim mocap")  # `robotctl sim mocap: error:`


def _mocap_robot(args: argparse.Namespace) -> Any:
    from robot_ctl.config import default_robot_path, load_robot

    if args.robot:
        return load_robot(args.robot)
    if args.modules is not None:
        if not 4 <= args.modules <= 8:
            raise UsageError(
                f"--modules {args.modules}: robots ship for 4..8 modules",
                "pass --modules 4..8 or --robot FILE",
            )
        return load_robot(default_robot_path(args.modules))
    return load_robot(default_robot_path())


def _check_mocap_flags(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise UsageError(f"--fps {args.fps:g} is outside (0, 1000]", "e.g. --fps 360")
    for flag in ("command_port", "data_port"):
        port = getattr(args, flag)
        lowest = 0 if flag == "command_port" else 1
        if not lowest <= port < 65536:
            raise UsageError(
                f"--{flag.replace('_', '-')} {port} is not a UDP port",
                f"pass {lowest}..65535",
            )
    if args.command_port == args.data_port:  # a server info no NatNet client can follow
        raise UsageError(
            f"--command-port and --data-port are both {args.data_port}",
            "give two ports, e.g. --command-port 1510 --data-port 1511",
        )
    _check_client(args.client)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(
            f"--duration {args.duration:g} must be a finite number > 0", "e.g. --duration 10"
        )
    if args.freq is not None and args.gait is None:
        raise UsageError(
            "--freq without --gait: nothing here drives the servos at a gait frequency",
            "add --gait NAME (e.g. --gait body60 --freq 1), or drop --freq (with --serve-bus "
            "the `robotctl run --freq` that drives the servos sets it)",
        )
    if args.freq is not None and not (
        math.isfinite(args.freq) and MIN_FREQ_HZ <= args.freq <= MAX_FREQ_HZ
    ):
        raise UsageError(
            f"--freq {args.freq:g} is outside {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} Hz (as run takes)",
            "e.g. --freq 0.5",
        )


def _check_client(client: str) -> None:
    """Refuse a `sim mocap --client` frames cannot reach: not unicast (a broadcast address as
    far as this computer's kernel knows them, `natnet_server.broadcast_addresses`), or not this
    computer. The command port is on 127.0.0.1 only and the stream starts at a client's
    CONNECT there, so the client is on this computer, and robotctl's recorders connected to
    127.0.0.1 take frames on 127.0.0.1."""
    from sim_backend.natnet_server import is_unicast, unicast_problem

    try:
        address = ipaddress.IPv4Address(client)
    except ValueError:
        raise UsageError(
            f"--client {client!r} is not an IPv4 address", "e.g. --client 127.0.0.1"
        ) from None
    broadcast = is_unicast(address) and unicast_problem(client) is not None
    if not is_unicast(address) or broadcast:
        note = " (a broadcast address of one of this computer's networks)" if broadcast else ""
        raise UsageError(
            f"--client {client}: the simulated OptiTrack sends unicast only{note}",
            "pass the receiving host's address, e.g. --client 127.0.0.1",
        )
    if not address.is_loopback:
        raise UsageError(
            f"--client {client} is not a loopback address: the simulated OptiTrack takes "
            "commands on 127.0.0.1 only and starts streaming when a client connects there, so "
            "its client is on this computer, and robotctl's recorders there take frames on "
            "127.0.0.1 (a client elsewhere would never get a frame)",
            "drop --client (frames go to 127.0.0.1) and record on this computer, e.g. "
            "`robotctl mocap record --server 127.0.0.1 --data-port PORT`",
        )


def run_mocap(args: argparse.Namespace) -> int:
    """Serve the simulated OptiTrack until SIGINT/SIGTERM or --duration; JSON summary at the end."""
    _check_mocap_flags(args)
    robot = _mocap_robot(args)
    setup = sim_setup(args, robot.n_modules)
    from robot_ctl.gait import parse_gait, require_resolved_wave
    from sim_backend.loopback import LoopbackBus
    from sim_backend.sim_mocap import GaitDriver, MocapOptions, SimProcess
    from sim_backend.virtual_u2d2 import VirtualU2D2
    from sim_backend.world import robot_servos

    gait = parse_gait(args.gait) if args.gait else None
    freq = DEFAULT_FREQ_HZ if args.freq is None else args.freq
    if gait is not None:
        require_resolved_wave(gait, robot.n_modules)
        lag = _gait_speed_warning(robot, gait, freq, setup.servo_rpm)
        if lag:
            print(f"robotctl sim mocap: warning: {lag}", file=sys.stderr, flush=True)
    servos = robot_servos(robot, no_load_rpm=setup.servo_rpm)
    mocap = MocapOptions(
        fps=args.fps,
        natnet=args.natnet,
        command_port=args.command_port,
        client_host=args.client,
        data_port=args.data_port,
        markers=setup.markers,
    )
    stop = StopFlag()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    u2d2 = VirtualU2D2(servos=servos, off_loop_cpu=True) if args.serve_bus else None
    bus = LoopbackBus(servos=servos)
    driver = GaitDriver(bus, robot, gait, freq) if gait is not None else None
    lock = u2d2.lock if u2d2 is not None else (getattr(bus, "lock", None) or bus._lock)
    # With --serve-bus the servos stand in for hardware that answers at once: the world yields.
    process = SimProcess(robot, servos, lock, setup.world, mocap, yield_to_servos=u2d2 is not None)
    previous = {sig: signal.signal(sig, on_signal) for sig in stop_signals()}  # SIGHUP too
    try:
        try:
            process.start()
        except RuntimeError as err:
            raise UsageError(
                f"the simulated OptiTrack did not start: {err}",
                f"check that command port {args.command_port} is free (--command-port 0 picks one)",
            ) from None
        try:
            print(
                f"NatNet {args.natnet} server on 127.0.0.1:{process.command_port}, "
                f"{args.fps:g} FPS to each client that connects from {args.client}",
                flush=True,
            )
            if u2d2 is not None:
                u2d2.start()
                print(u2d2.port_path, flush=True)
            bus.open()
            if driver is not None:
                driver.start()
            print(
                f"robotctl sim mocap: {robot.name}, {setup.world.model} world, mu "
                f"{setup.world.mu:g}"
                + (", Lego field" if setup.world.field else "")
                + (f", gait {gait.name} at {freq:g} Hz" if gait else "")
                + "; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            stop.wait(args.duration)
        finally:
            if driver is not None:
                driver.stop()
            if u2d2 is not None:
                u2d2.stop()
            result = process.stop()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    import numpy as np

    history = result.history
    pose = history.pose[-1] if history.t.size else np.zeros(3)
    print(
        json.dumps(
            {
                **result.server_stats,
                "marker_frames": result.marker_frames,
                "occluded_marker_frames": result.occluded_marker_frames,
                "world_samples": int(history.t.size),
                "distance_m": float(np.linalg.norm(history.pose[-1, :2] - history.pose[0, :2]))
                if history.t.size
                else 0.0,
                # as --start gives it: x, y (m), heading (deg)
                "end_pose_m_m_deg": [
                    round(float(pose[0]), 6),
                    round(float(pose[1]), 6),
                    round(math.degrees(float(pose[2])), 4),
                ],
                "sampler_late": result.samples_late,
                "long_gap_s": round(result.long_gap_s, 4),
                "frames_stale": result.frames_stale,
                "frames_waited": result.frames_waited,
                "max_stale_s": round(result.max_stale_s, 4),
            }
        ),
        flush=True,
    )
    from sim_backend.sim_mocap import stale_frames_warning

    stale = stale_frames_warning(result, in_run=False)
    if stale is not None:
        print(f"robotctl sim mocap: {stale}", file=sys.stderr, flush=True)
    starved = sampler_warning(result, setup.world.step_s)
    if starved is not None:
        print(f"robotctl sim mocap: warning: {starved}", file=sys.stderr, flush=True)
    return ExitCode.OK


def _gait_speed_warning(
    robot: Any, gait: Any, freq_hz: float, servo_rpm: float | None
) -> str | None:
    """`run`'s joint-speed warning for `gait` at `freq_hz` (cycles/s) on the simulated servos
    (`servo_rpm`, None: the AX-12A's no-load speed), or None when every joint keeps up; an
    unsafe gait raises here, before anything starts, as `run` refuses it."""
    from robot_ctl.control.safety import check_gait, servo_speed_warning
    from robot_ctl.gait import GaitGenerator

    report = check_gait(robot, GaitGenerator(gait, robot.n_modules), freq_hz=freq_hz)
    return servo_speed_warning(report, freq_hz, servo_rpm)
