"""`robotctl mocap record`: record an OptiTrack (NatNet) stream to an MCAP file, no robot needed."""

from __future__ import annotations

import argparse
import math
import signal
import socket
import sys
import threading
from pathlib import Path
from types import FrameType

from robot_ctl import __version__
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.mocap.ingest import MocapIngest, MocapTarget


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
        try:
            print(f"recording {args.server}:{args.command_port} to {args.out}", flush=True)
            done.wait(args.duration)
        finally:
            ingest.stop()
    finally:
        recorder.close()
        for s, h in previous.items():
            signal.signal(s, h)
    stats = ingest.stats_message()
    dropped = sum(recorder.dropped.values())
    print(
        f"recorded {stats['frames']} frames to {args.out}: frame gaps {stats['frame_gaps']}, "
        f"rejected packets {sum(stats['rejected'].values())}, recorder drops {dropped}",
        file=sys.stdout,
    )
    return ExitCode.OK
