"""`robotctl mocap record`: record an OptiTrack (NatNet) stream to an MCAP file, no robot needed."""

from __future__ import annotations

import argparse
import math
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from types import FrameType

from robot_ctl import __version__
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.mocap.client import MocapError
from robot_ctl.mocap.ingest import MocapIngest, MocapTarget

NO_FRAMES_WARNING_S = 2.0  # warn on stderr when no usable frame came within this long


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl mocap record`."""
    mocap = subparsers.add_parser("mocap", help="OptiTrack (NatNet) tools")
    mocap.set_defaults(func=lambda args: _help(mocap))
    commands = mocap.add_subparsers(dest="mocap_command", metavar="MOCAP_COMMAND")
    rec = commands.add_parser(
        "record",
        help="record a NatNet stream to an MCAP file",
        description="Connect to Motive (or `robotctl sim mocap`), record every frame to /mocap, "
        "every datagram to /mocap/raw, and the server info and clock sync as metadata. Stops "
        "at --duration or on Ctrl-C/SIGTERM, always finishing the file.",
    )
    rec.add_argument("--server", required=True, help="Motive's IP address")
    rec.add_argument("--command-port", type=int, default=1510, help="Motive's command port")
    rec.add_argument("--data-port", type=int, default=1511, help="local port data arrives on")
    how = rec.add_mutually_exclusive_group()
    how.add_argument("--multicast", metavar="GROUP", help="join this multicast group for data")
    how.add_argument("--unicast", action="store_true", help="unicast data (the default)")
    rec.add_argument("--local-ip", help="interface address for --multicast")
    rec.add_argument("--out", required=True, type=Path, help="the MCAP file to write")
    rec.add_argument("--duration", type=float, help="stop after this many seconds")
    rec.set_defaults(func=record_command)


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def record_command(args: argparse.Namespace) -> int:
    """Record until --duration or a signal; prints what was recorded."""
    from robot_ctl.record.writer import TrialRecorder

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration {args.duration:g} must be > 0", "pass e.g. --duration 10")
    if args.multicast and not args.local_ip:
        raise UsageError(
            "--multicast needs --local-ip", "pass the address of the interface facing Motive"
        )
    if args.out.exists():
        raise UsageError(
            f"--out {args.out} exists; recordings are never overwritten",
            "pass a new file name",
        )
    if not args.out.parent.is_dir():
        raise UsageError(
            f"--out {args.out}: directory {args.out.parent} does not exist", "create it first"
        )
    target = MocapTarget(
        args.server, args.command_port, args.data_port, args.multicast, args.local_ip
    )
    metadata = {
        "kind": "mocap",
        "natnet_server": f"{args.server}:{args.command_port}",
        "software_version": __version__,
        "host": socket.gethostname(),
    }
    done = threading.Event()

    def stop(signum: int, frame: FrameType | None) -> None:
        done.set()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    recorder = TrialRecorder(args.out, metadata)
    ingest = MocapIngest(target, recorder=recorder)
    recorder.start()
    try:
        try:
            ingest.start()
        except BaseException:
            recorder.close()
            args.out.unlink(missing_ok=True)  # nothing was recorded: leave no empty trial behind
            raise
        started = time.monotonic()
        try:
            print(f"recording {args.server}:{args.command_port} to {args.out}", flush=True)
            _warn_data_port(ingest, args.data_port)
            _wait(done, args.duration, ingest)
        finally:
            ingest.stop()
    finally:
        recorder.close()
        for s, h in previous.items():
            signal.signal(s, h)
    waited_s = time.monotonic() - started
    stats = ingest.stats_message()
    dropped = sum(recorder.dropped.values())
    rejected = stats["rejected"]
    reasons = f" ({_reasons(rejected)})" if rejected else ""
    print(
        f"recorded {stats['frames']} frames to {args.out}: frame gaps {stats['frame_gaps']}, "
        f"rejected packets {sum(rejected.values())}{reasons}, recorder drops {dropped}",
        file=sys.stdout,
    )
    problem = ingest.no_frames_problem(waited_s)
    if problem is not None:
        args.out.unlink(missing_ok=True)  # a trial without a single frame is no recording
        message, fix = problem
        raise MocapError(f"{message}; removed the empty {args.out}", fix)
    return ExitCode.OK


def _reasons(rejected: dict[str, int]) -> str:
    return ", ".join(f"{reason} {count}" for reason, count in sorted(rejected.items()))


def _warn_data_port(ingest: MocapIngest, data_port: int) -> None:
    """Warn at once when the server says it streams to another port than the one we listen on."""
    info = ingest.client.server_info
    if info is not None and info.data_port and info.data_port != data_port:
        print(
            f"warning: listening on data port {data_port}, but the server reports data port "
            f"{info.data_port}; pass --data-port {info.data_port} if no frames arrive",
            file=sys.stderr,
            flush=True,
        )


def _wait(done: threading.Event, duration: float | None, ingest: MocapIngest) -> None:
    """Wait for the end (duration or signal); warns once if no frame came within a few s."""
    if duration is not None and duration <= NO_FRAMES_WARNING_S:
        done.wait(duration)  # too short for a warning: the summary says what went wrong
        return
    deadline = None if duration is None else time.monotonic() + duration
    first = NO_FRAMES_WARNING_S
    if done.wait(first):
        return
    problem = ingest.no_frames_problem(first)
    if problem is not None:
        message, fix = problem
        print(f"warning: {message}\n  fix: {fix}", file=sys.stderr, flush=True)
    done.wait(None if deadline is None else max(0.0, deadline - time.monotonic()))
