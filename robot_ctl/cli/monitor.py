"""`robotctl monitor`: watch robots live over zenoh (a terminal view, or JSON lines)."""

from __future__ import annotations

import argparse
import queue
import signal
import sys
import threading
import time
from typing import TextIO

import zenoh

from robot_ctl.telemetry import keys
from robot_ctl.telemetry import session as zsession
from robot_ctl.telemetry.monitor import MonitorModel, alive_json_line, json_line

REFRESH_S = 0.25  # terminal view refresh period
STATUS_S = 1.0  # status-line period when stdout is not a terminal
INFO_TIMEOUT_S = 2.0
QUIET_HINT_S = 5.0  # --json: say so on stderr when nothing has arrived by then
_HOME = "\x1b[H"  # cursor to the top left
_CLEAR_LINE = "\x1b[K"  # clear to the end of the line
_CLEAR_BELOW = "\x1b[J"  # clear to the end of the screen
_CLEAR_SCREEN = "\x1b[2J"  # once, before the first view


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl monitor` to `subparsers`."""
    parser = subparsers.add_parser(
        "monitor",
        help="watch running robots live over zenoh",
        description="Show the live telemetry of running robots: loop rate, lateness, overruns, "
        "last command and state, events and faults, and whether each robot is alive. By default "
        f"connects to {zsession.DEFAULT_ENDPOINT} (a robotctl run or router on this machine).",
    )
    parser.add_argument(
        "--robot", metavar="NAME", help="only this robot (default: every robot, robotctl/*/**)"
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help='print each message as one JSON line {"key": ..., "payload": <message>} and each '
        'liveliness change as {"key": ".../alive", "alive": true|false}',
    )
    parser.add_argument(
        "--count",
        type=_positive_int,
        metavar="N",
        help="exit after N data messages (liveliness lines are not counted)",
    )
    parser.add_argument(
        "--duration", type=_positive_float, metavar="S", help="exit after S seconds"
    )
    zsession.add_zenoh_flags(parser)
    parser.set_defaults(func=run_monitor)


class _Inbox:
    """Messages from zenoh callback threads to the main thread."""

    def __init__(self) -> None:
        self.items: queue.SimpleQueue[tuple[str, str, object]] = queue.SimpleQueue()

    def on_data(self, sample: zenoh.Sample) -> None:
        self.items.put(("data", str(sample.key_expr), sample.payload.to_bytes()))

    def on_alive(self, sample: zenoh.Sample) -> None:
        self.items.put(("alive", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def on_info(self, reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            self.items.put(("info", str(reply.ok.key_expr), reply.ok.payload.to_bytes()))


def run_monitor(args: argparse.Namespace) -> int:
    """Run the monitor until Ctrl-C, SIGTERM, --count or --duration; returns 0."""
    robot = keys.validate_robot_name(args.robot, "--robot") if args.robot is not None else None
    config = zsession.config_from_args(args, role="viewer")
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda _sig, _frame: stop.set())
    try:
        with zsession.open_session(config) as session:
            return _watch(session, config, robot, args, stop, sys.stdout)
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # e.g. piped into `head`
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)


def _watch(
    session: zenoh.Session,
    config: zenoh.Config,
    robot: str | None,
    args: argparse.Namespace,
    stop: threading.Event,
    out: TextIO,
) -> int:
    inbox = _Inbox()
    model = MonitorModel(robot)
    as_json = bool(args.json)
    tty = out.isatty() and not as_json
    session.declare_subscriber(keys.data_pattern(robot), inbox.on_data)
    session.liveliness().declare_subscriber(keys.alive_pattern(robot), inbox.on_alive, history=True)
    session.get(keys.info_pattern(robot), inbox.on_info, timeout=INFO_TIMEOUT_S)
    endpoints = ", ".join(zsession.endpoints(config, "connect")) or "the network"
    # With --json, stdout carries only the JSON lines: notes for the user go to stderr.
    notes = sys.stderr if as_json else out
    print(f"robotctl monitor: watching {keys.data_pattern(robot)} via {endpoints}", file=notes)
    if tty:
        out.write(_CLEAR_SCREEN)
    start = time.monotonic()
    deadline = start + args.duration if args.duration else None
    shown = 0
    heard = False  # any sample or liveliness token yet
    quiet_hint_at = start + QUIET_HINT_S if as_json else None
    next_draw = start
    period = REFRESH_S if tty else STATUS_S
    while not stop.is_set():
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            break
        if not as_json and now >= next_draw:
            _draw(model, out, tty)
            next_draw = now + period
        if quiet_hint_at is not None and now >= quiet_hint_at:
            quiet_hint_at = None
            if not heard:
                print(
                    f"robotctl monitor: nothing from {keys.data_pattern(robot)} via {endpoints} "
                    f"in {QUIET_HINT_S:g} s: is a robotctl run (or router) reachable there?",
                    file=sys.stderr,
                    flush=True,
                )
        wait = 0.2 if as_json else min(0.2, next_draw - now)
        if deadline is not None:
            wait = min(wait, deadline - now)
        try:
            tag, key, value = inbox.items.get(timeout=max(0.0, wait))
        except queue.Empty:
            continue
        heard = True
        if tag == "data":
            assert isinstance(value, bytes)
            if model.on_sample(key, value, time.monotonic_ns()) is None:
                continue
            shown += 1
            if as_json:
                print(json_line(key, value), file=out, flush=True)
            if args.count is not None and shown >= args.count:
                break
        elif tag == "alive":
            name = model.on_alive(key, bool(value))
            if name is not None and as_json:
                print(alive_json_line(key, bool(value)), file=out, flush=True)
            if name is not None and value:
                session.get(keys.info_pattern(name), inbox.on_info, timeout=INFO_TIMEOUT_S)
        elif tag == "info":
            assert isinstance(value, bytes)
            model.on_info(key, value)
    if not as_json:
        _draw(model, out, tty)
    return 0


def _draw(model: MonitorModel, out: TextIO, tty: bool) -> None:
    if tty:  # redraw in place without clearing first (no flicker)
        body = "\n".join(line + _CLEAR_LINE for line in model.render())
        out.write(_HOME + body + "\n" + _CLEAR_BELOW)
    else:
        out.write(model.status_line() + "\n")
    out.flush()
