"""`robotctl mocap record`: record an OptiTrack (NatNet) stream to an MCAP file, no robot needed."""

from __future__ import annotations

import argparse
import ipaddress
import math
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from robot_ctl import __version__
from robot_ctl.errors import DataError, ExitCode, UsageError
from robot_ctl.interrupts import StopFlag, note_stop_signal, stop_signals
from robot_ctl.mocap.client import MocapError
from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
from robot_ctl.mocap.watch import NO_FRAMES_WARNING_S, StreamWatch

POLL_S = 0.1  # how often the recording checks on the stream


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
    rec.add_argument(
        "--multicast", metavar="GROUP", help="join this multicast group for data (default: unicast)"
    )
    rec.add_argument("--local-ip", help="interface address for --multicast")
    rec.add_argument("--out", required=True, type=Path, help="the MCAP file to write")
    rec.add_argument("--duration", type=float, help="stop after this many seconds")
    rec.set_defaults(func=record_command)


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def record_command(args: argparse.Namespace) -> int:
    """Record until --duration or a signal; prints what was recorded."""
    from robot_ctl.record.reader import write_failed_fix
    from robot_ctl.record.writer import TrialRecorder

    _check_flags(args)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(
            f"--duration {args.duration:g} must be a finite number > 0", "pass e.g. --duration 10"
        )
    if args.local_ip and not args.multicast:
        raise UsageError(
            "--local-ip without --multicast: unicast frames come to every interface",
            "add --multicast to join the group on that interface, or drop --local-ip",
        )
    if args.multicast and not args.local_ip:
        raise UsageError(
            "--multicast needs --local-ip", "pass the address of the interface facing Motive"
        )
    if args.out.is_dir():
        raise UsageError(
            f"--out {str(args.out)!r} is not a file name", "pass the new file, e.g. mocap.mcap"
        )
    if args.out.exists():
        raise UsageError(
            f"--out {args.out} exists; recordings are never overwritten",
            "pass a new file name",
        )
    parent = next((d for d in args.out.parents if d.exists()), None)
    if parent is not None and not parent.is_dir():  # missing directories are made, as by run
        raise UsageError(
            f"--out {args.out}: {parent} is not a directory", "pass a file in a directory"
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
    done = StopFlag()
    starting = threading.Event()  # inside ingest.start(), whose except removes the empty file

    def stop(signum: int, frame: FrameType | None) -> None:
        done.set()
        if starting.is_set() and not ingest.client.stats.frame_datagrams:
            # Still waiting for the server's info with nothing recorded: stop now (exit 130),
            # not after the 3 s wait as "no NAT_SERVERINFO" (audit18_mocap 2). Frames already
            # arriving (the clock check) are kept: the recording then ends as it starts.
            note_stop_signal(signal.Signals(signum).name)
            raise KeyboardInterrupt

    recorder = TrialRecorder(args.out, metadata)
    ingest = MocapIngest(target, recorder=recorder)  # bad addresses are refused here, no file
    # A recording no longer than the no-frames wait has its summary say it instead.
    short = args.duration is not None and args.duration <= NO_FRAMES_WARNING_S
    watch = StreamWatch(ingest, _say, no_frames_s=None if short else NO_FRAMES_WARNING_S)
    recorder.start()  # DataError (exit 8), leaving no file, when the disk refuses it
    previous = {s: signal.signal(s, stop) for s in stop_signals()}  # SIGHUP finishes it too
    try:
        begun = time.monotonic()  # --duration counts from here: the frames held while the
        # clock frequency is checked (ingest.start waits for it) are recorded too
        try:
            starting.set()
            ingest.start()
            starting.clear()
        except BaseException:
            starting.clear()
            recorder.close()
            args.out.unlink(missing_ok=True)  # nothing was recorded: leave no empty trial behind
            raise
        try:
            print(f"recording {args.server}:{args.command_port} to {args.out}", flush=True)
            _warn_data_port(ingest, args.data_port)
            deadline = None if args.duration is None else begun + args.duration
            _wait(done, deadline, watch, lambda: recorder.error is not None)
        finally:
            ingest.stop()
    finally:
        recorder.close()
        for s, h in previous.items():
            signal.signal(s, h)
    waited_s = time.monotonic() - begun  # as --duration: from the connect (audit18_mocap 6)
    stats = ingest.stats_message()
    if recorder.error is not None:  # nothing may be lost silently: say so, exit 8
        raise DataError(
            f"the recorder failed writing {args.out} after {waited_s:.1f} s "
            f"({stats['frames']} frames received): {recorder.error}",
            write_failed_fix(args.out),
        )
    dropped = sum(recorder.dropped.values())
    rejected = stats["rejected"]
    reasons = f" ({_reasons(rejected)})" if rejected else ""
    extra = ""
    if stats["out_of_order"]:
        extra += f", out of order {stats['out_of_order']}"
    if stats["resyncs"]:
        extra += f", stream restarts {stats['resyncs']}"
    frequency = stats["clock_frequency"]
    if frequency is not None and frequency["refuted"]:
        extra += (
            f", clock frequency {frequency['used_hz']:.0f} Hz measured from the frames (the "
            f"server said {frequency['reported_hz']:.0f})"
        )
    elif frequency is None and ingest.client.frequency_pending and stats["frames"]:
        extra += ", clock frequency unchecked (the frames' timestamps never measured it)"
    if watch.silences:
        extra += (
            f", stream silent {watch.silences} time(s) for {watch.silent_s:.1f} s in all "
            f"(longest {watch.longest_s:.1f} s)"
        )
    print(
        f"recorded {stats['frames']} frames to {args.out}: frame gaps {stats['frame_gaps']}"
        f"{extra}, rejected packets {sum(rejected.values())}{reasons}, recorder drops {dropped}",
        file=sys.stdout,
    )
    problem = ingest.no_frames_problem(waited_s)
    if problem is not None:
        message, fix = problem
        undecoded = ingest.client.stats.frame_datagrams
        if undecoded:  # their bytes are in /mocap/raw: a later decoder may read them
            raise MocapError(
                f"{message}; kept the {undecoded} undecoded frame datagrams in {args.out} "
                "(/mocap/raw)",
                fix,
            )
        args.out.unlink(missing_ok=True)  # a trial without a single datagram is no recording
        raise MocapError(f"{message}; removed the empty {args.out}", fix)
    return ExitCode.OK


def _refuse_a_port_or_url(server: str) -> None:
    """UsageError for a --server given as HOST:PORT (as `run --mocap` takes it) or a URL: it
    had been looked up as a host name, exit 9 "Name or service not known"."""
    _scheme, sep, rest = server.partition("://")
    host = rest.split("/", 1)[0] if sep else server
    host, colon, port = host.partition(":")
    if not (sep or colon or "/" in server):
        return
    example = f"--server {host}" + (f" --command-port {port}" if port.isdigit() else "")
    raise UsageError(
        f"--server {server!r} is not a host name or IP address alone"
        + (f" (it holds the port {port})" if port.isdigit() else ""),
        f"pass {example}" if host else "pass Motive's IP address, e.g. --server 192.168.0.106",
    )


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse flag values that can never work, naming the flag and the fix (UsageError)."""
    for flag, port in (("--command-port", args.command_port), ("--data-port", args.data_port)):
        if not 1 <= port <= 65535:
            raise UsageError(
                f"{flag} {port} is not a UDP port",
                f"pass {flag} 1..65535 (Motive's defaults: --command-port 1510, --data-port 1511)",
            )
    server = args.server.strip()
    if not server or any(c.isspace() for c in server):
        raise UsageError(
            f"--server {args.server!r} is not a host name or IP address",
            "pass Motive's IP address, e.g. --server 192.168.0.106",
        )
    try:
        address = ipaddress.ip_address(server)
    except ValueError:
        _refuse_a_port_or_url(server)
        return  # a host name: resolved (and checked) when connecting
    if address.version != 4:
        raise UsageError(
            f"--server {server}: NatNet runs over IPv4 only",
            "pass Motive's IPv4 address, e.g. --server 192.168.0.106",
        )
    from robot_ctl.mocap.client import check_server_ip

    check_server_ip(server, server)


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _reasons(rejected: dict[str, int]) -> str:
    return ", ".join(f"{reason} {count}" for reason, count in sorted(rejected.items()))


def _warn_data_port(ingest: MocapIngest, data_port: int) -> None:
    """Warn at once when, in multicast, the server says it streams to another port than the one
    we listen on (in unicast its frames come to our CONNECT's port whatever it reports)."""
    info = ingest.client.server_info
    multicast = ingest.target.multicast_group is not None
    if multicast and info is not None and info.data_port and info.data_port != data_port:
        print(
            f"warning: listening on data port {data_port}, but the server reports data port "
            f"{info.data_port}; pass --data-port {info.data_port} if no frames arrive",
            file=sys.stderr,
            flush=True,
        )


def _wait(
    done: StopFlag,
    deadline: float | None,
    watch: StreamWatch,
    failed: Callable[[], bool],
) -> None:
    """Wait for the end (`deadline` on the monotonic clock, signal, or `failed()`: the recorder
    can no longer write), polling `watch`: it warns once if no frame came within a few s, and
    whenever a running stream falls silent (and comes back)."""
    while True:
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            break
        if done.wait(POLL_S if left is None else min(POLL_S, left)) or failed():
            break
        watch.poll()
    watch.finish()
