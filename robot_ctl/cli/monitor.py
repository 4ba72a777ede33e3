"""`robotctl monitor`: watch robots live over zenoh (a terminal view, or JSON lines)."""

from __future__ import annotations

import argparse
import os
import queue
import signal
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from typing import TextIO

import zenoh

from robot_ctl.cli.argtypes import positive_float, positive_int
from robot_ctl.cli.terminal import redraws_in_place
from robot_ctl.errors import DataError, UsageError
from robot_ctl.interrupts import StopFlag, stop_signals
from robot_ctl.telemetry import keys
from robot_ctl.telemetry import session as zsession
from robot_ctl.telemetry.link import LinkWatch
from robot_ctl.telemetry.monitor import MonitorModel, alive_json_line, json_line

REFRESH_S = 0.25  # terminal view refresh period
STATUS_S = 1.0  # status-line period when stdout is not a terminal
INFO_TIMEOUT_S = 2.0
LIVE_QUERY_S = 1.0  # the quiet hint's query for robots live under other names
QUIET_HINT_S = 5.0  # say why when nothing has arrived by then (--json: on stderr)
RETRY_S = 0.05  # a client monitor retries reaching its endpoints this often (a run publishes
# its start event ~0.2 s after its listener opens: a slower retry missed it)
LINK_POLL_S = 0.25  # how often the link to the router is checked
# A robot's liveliness ends before the monitor's link to a dying router is seen to go: its end
# is shown only after this long, and not at all when the link went meanwhile.
GONE_GRACE_S = 0.5
RESETTLE_S = 2.0  # after the link is back: robots not heard alive by then are gone
_HOME = "\x1b[H"  # cursor to the top left
_CLEAR_LINE = "\x1b[K"  # clear to the end of the line
_CLEAR_BELOW = "\x1b[J"  # clear to the end of the screen
_CLEAR_SCREEN = "\x1b[2J"  # once, before the first view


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
        type=positive_int,
        metavar="N",
        help="exit after N data messages (liveliness lines are not counted)",
    )
    parser.add_argument("--duration", type=positive_float, metavar="S", help="exit after S seconds")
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
    """Run the monitor until Ctrl-C, SIGTERM, --count or --duration; returns 0.

    A monitor that only connects (a zenoh client) keeps trying to reach its endpoints until
    then, and says why nothing arrives after QUIET_HINT_S (nothing listens there, or a router
    refused the session: credentials).
    """
    robot = keys.validate_robot_name(args.robot, "--robot") if args.robot is not None else None
    config = zsession.config_from_args(args, role="viewer")
    stop = StopFlag()
    # Both signals set `stop` explicitly: a monitor started in the background by a script has
    # SIGINT ignored from birth, and Python would then never raise KeyboardInterrupt.
    previous = {
        sig: signal.signal(sig, lambda _sig, _frame: stop.set()) for sig in stop_signals()
    }  # SIGHUP too: a monitor ends when its terminal closes, with nothing left to finish
    connect = zsession.endpoints(config, "connect")
    if len(connect) > 1 and zsession.mode_of(config) == "client":
        print(
            f"robotctl monitor: warning: a zenoh client uses one of the {len(connect)} "
            f"--zenoh-connect endpoints (the first that answers), so robots behind the others "
            "are not shown\n  fix: connect every run to one router and give only it, or start "
            "one monitor per endpoint",
            file=sys.stderr,
        )
    if hasattr(sys.stdout, "reconfigure"):  # a foreign string with a lone surrogate: escaped
        sys.stdout.reconfigure(errors="backslashreplace")
    try:
        return _Monitor(config, robot, args, stop, sys.stdout).run()
    except BrokenPipeError:  # e.g. piped into `head`
        return 0
    except OSError as err:  # `--json > FILE` on a full disk: what was written stays
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second failure
        raise DataError(
            f"cannot write the monitor's output: {err.strerror or err}",
            "free disk space, or write elsewhere; the output keeps the lines written before "
            "(the last one may be cut)",
        ) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _where(config: zenoh.Config) -> str:
    """Where the monitor looks, for messages: the endpoints it connects to and/or listens on."""
    connect = ", ".join(zsession.endpoints(config, "connect"))
    listen = ", ".join(zsession.endpoints(config, "listen"))
    if connect and listen:
        return f"via {connect} (and listening on {listen})"
    if connect:
        return f"via {connect}"
    return f"listening on {listen}" if listen else "via no endpoint (check --zenoh-config)"


def _is_unreachable(err: UsageError) -> bool:
    return "unable to connect" in str(err.__cause__ or err).lower()


class _Monitor:
    """One monitor run: reach the endpoints, subscribe, show what arrives."""

    def __init__(
        self,
        config: zenoh.Config,
        robot: str | None,
        args: argparse.Namespace,
        stop: StopFlag,
        out: TextIO,
    ) -> None:
        self.config = config
        self.robot = robot
        self.args = args
        self.stop = stop
        self.out = out
        self.inbox = _Inbox()
        self.model = MonitorModel(robot)
        self.as_json = bool(args.json)
        self.tty = redraws_in_place(out) and not self.as_json
        # With --json, stdout carries only the JSON lines: notes for the user go to stderr.
        self.notes = sys.stderr if self.as_json else out
        self.pattern = keys.data_pattern(robot)
        self.where = _where(config)
        self.client = zsession.mode_of(config) == "client"
        self.session: zenoh.Session | None = None  # once open: the quiet hint asks it
        self.start = time.monotonic()
        self.deadline = self.start + args.duration if args.duration else None
        self.hint: str | None = None  # shown in the terminal view while nothing has arrived
        self.hint_at: float | None = self.start + QUIET_HINT_S
        self.unreachable = ""  # why the last attempt to reach the endpoints failed
        self.link: LinkWatch | None = None  # the link to a router, once open
        self.next_link_poll = self.start
        self.gone_at: dict[str, float] = {}  # liveliness ends held back: key -> when to show
        self.resettle_at: float | None = None
        self.next_draw = self.start
        self.period = REFRESH_S if self.tty else STATUS_S

    def run(self) -> int:
        """Reach the endpoints, then watch; returns 0."""
        print(f"robotctl monitor: watching {self.pattern} {self.where}", file=self.notes)
        if self.tty:
            self.out.write(_CLEAR_SCREEN)
        with ExitStack() as stack:
            session = self._open(stack)
            if session is not None:
                self._watch(session)
        if not self.as_json:
            self._draw()
        return 0

    def _time_left(self, now: float) -> bool:
        return not self.stop.is_set() and (self.deadline is None or now < self.deadline)

    def _open(self, stack: ExitStack) -> zenoh.Session | None:
        """The open session, or None when stopped before any endpoint could be reached."""
        while True:
            try:
                session = stack.enter_context(zsession.open_session(self.config))
            except UsageError as err:
                if not (self.client and _is_unreachable(err)):
                    raise
                self.unreachable = err.fix
            else:
                if self.hint is not None:  # reached at last: the next hint, if any, says why
                    self.hint = None
                    self.hint_at = time.monotonic() + QUIET_HINT_S
                return session
            retry_at = time.monotonic() + RETRY_S
            while True:
                now = time.monotonic()
                if not self._time_left(now):
                    return None
                if now >= retry_at:
                    break
                self._tick(now, self._unreachable_hint)
                time.sleep(min(0.05, retry_at - now))

    def _unreachable_hint(self) -> str:
        return f"{self.unreachable}; still trying"

    def _quiet_hint(self) -> str:
        others = self._other_live_robots()
        if others:
            named = ", ".join(others)
            return (
                f"robot(s) {named} {'is' if len(others) == 1 else 'are'} live there, not "
                f"{self.robot}: check --robot (the `name:` in the robot's YAML), or leave it "
                "out to watch every robot"
            )
        if self.client:
            return (
                "connected, but no robot publishes there: is a robotctl run up and connected "
                "to it (--zenoh-connect)?"
            )
        if not zsession.endpoints(self.config, "connect"):
            listen = ", ".join(zsession.endpoints(self.config, "listen"))
            return f"no robot connected: start robotctl run --zenoh-connect {listen}"
        if self.session is not None and list(self.session.info.routers_zid()):
            # Measured with zenoh 1.x: a router relays peer↔client and client↔client, not
            # peer↔peer, and a run that listens and connects is a peer.
            return (
                "this monitor is a zenoh peer connected to a router, and a router does not relay "
                'between peers: drop --zenoh-listen (or set mode: "client" in the '
                "--zenoh-config file) here and on the robot"
            )
        return "is a robotctl run (or router) reachable there?"

    def _other_live_robots(self) -> list[str]:
        """With --robot, the names of the robots whose liveliness tokens are up where this
        monitor is connected (their runs are up under other names); else none."""
        if self.robot is None or self.session is None:
            return []
        try:
            replies = list(
                self.session.liveliness().get(keys.alive_pattern(None), timeout=LIVE_QUERY_S)
            )
        except zenoh.ZError:
            return []
        names = {
            parsed[0]
            for reply in replies
            if reply.ok is not None and (parsed := keys.parse_key(str(reply.ok.key_expr)))
        }
        return sorted(names - {self.robot})

    def _tick(self, now: float, hint: Callable[[], str]) -> None:
        """Redraw when due, and give the quiet hint once when it is due."""
        if self.hint_at is not None and now >= self.hint_at:
            self.hint_at = None
            self.hint = (
                f"robotctl monitor: nothing from {self.pattern} {self.where} in "
                f"{QUIET_HINT_S:g} s: {hint()}"
            )
            if not self.tty:
                print(self.hint, file=self.notes, flush=True)
        if not self.as_json and now >= self.next_draw:
            self._draw()
            self.next_draw = now + self.period

    def _watch(self, session: zenoh.Session) -> None:
        self.session = session
        inbox, model, args, out = self.inbox, self.model, self.args, self.out
        robot = self.robot
        session.declare_subscriber(self.pattern, inbox.on_data)
        session.liveliness().declare_subscriber(
            keys.alive_pattern(robot), inbox.on_alive, history=True
        )
        session.get(keys.info_pattern(robot), inbox.on_info, timeout=INFO_TIMEOUT_S)
        connect = zsession.endpoints(self.config, "connect")
        if connect:
            self.link = LinkWatch(session, connect, count_peers=False, unreached_after_s=1e9)
        if self.hint_at is not None:  # give the liveliness history a moment to arrive
            self.hint_at = max(self.hint_at, time.monotonic() + 1.0)
        shown = 0
        while True:
            now = time.monotonic()
            if not self._time_left(now):
                break
            self._follow_link(now)
            self._tick(now, self._quiet_hint)
            wait = 0.2 if self.as_json else min(0.2, self.next_draw - now)
            for due in (self.hint_at, self.resettle_at, *self.gone_at.values()):
                if due is not None:
                    wait = min(wait, due - now)
            if self.link is not None:
                wait = min(wait, self.next_link_poll - now)
            if self.deadline is not None:
                wait = min(wait, self.deadline - now)
            try:
                tag, key, value = inbox.items.get(timeout=max(0.0, wait))
            except queue.Empty:
                continue
            self.hint_at = self.hint = None  # something arrived: no hint any more
            if tag == "data":
                assert isinstance(value, bytes)
                if model.on_sample(key, value, time.monotonic_ns()) is None:
                    continue
                shown += 1
                if self.as_json:
                    # Flushed once what has arrived is written: line by line it cannot keep up
                    # with a `replay --rate max`.
                    print(json_line(key, value), file=out, flush=inbox.items.empty())
                if args.count is not None and shown >= args.count:
                    break
            elif tag == "alive":
                if not value and self.link is not None and self.link.ever_linked:
                    self.gone_at[key] = time.monotonic() + GONE_GRACE_S
                else:
                    self.gone_at.pop(key, None)
                    self._alive(key, bool(value))
            elif tag == "info":
                assert isinstance(value, bytes)
                model.on_info(key, value)
        out.flush()
        behind = sum(1 for tag, _, _ in _drain(inbox.items) if tag == "data")
        if behind and self.stop.is_set():
            print(
                f"robotctl monitor: stopped with {behind} messages received but not yet shown "
                "(it was behind the publisher)",
                file=self.notes,
                flush=True,
            )

    def _alive(self, key: str, alive: bool) -> None:
        """Show one liveliness change (and ask a robot that came alive for its info)."""
        name = self.model.on_alive(key, alive)
        if name is not None and self.as_json:
            print(alive_json_line(key, alive), file=self.out, flush=True)
        if name is not None and alive and self.session is not None:
            self.session.get(keys.info_pattern(name), self.inbox.on_info, timeout=INFO_TIMEOUT_S)

    def _follow_link(self, now: float) -> None:
        """Follow the link to the router: say when it is lost and when it is back; a robot whose
        liveliness ended as the link went is unknown, not gone."""
        link = self.link
        if link is None:
            return
        if now >= self.next_link_poll or any(due <= now for due in self.gone_at.values()):
            self.next_link_poll = now + LINK_POLL_S
            event = link.poll(now)
            if event == "lost":
                self.model.link_lost = True
                self.model.forget_liveliness()  # what comes after says again who is alive
                print(
                    f"robotctl monitor: lost the connection to {', '.join(link.connect)}; still "
                    "trying (the robots may still be running: their state is unknown until it "
                    "is back)",
                    file=self.notes,
                    flush=True,
                )
            elif event == "back":
                self.model.link_lost = False
                self.resettle_at = now + RESETTLE_S
                print(
                    f"robotctl monitor: connected again to {', '.join(link.connect)} after "
                    f"{link.last_outage_s:.1f} s; what the robots sent meanwhile is not shown",
                    file=self.notes,
                    flush=True,
                )
        for key, due in list(self.gone_at.items()):
            if due <= now:
                del self.gone_at[key]
                if link.lost_since is None:
                    self._alive(key, False)
        if self.resettle_at is not None and now >= self.resettle_at:
            self.resettle_at = None
            for name in self.model.unknown_liveliness():
                self._alive(keys.alive_key(name), False)

    def _draw(self) -> None:
        hint = self.hint
        link = self.link
        if link is not None and link.lost_since is not None:
            hint = (
                f"robotctl monitor: connection to {', '.join(link.connect)} lost "
                f"{time.monotonic() - link.lost_since:.0f} s ago; still trying"
            )
        _draw(self.model, self.out, self.tty, hint)


def _drain(items: queue.SimpleQueue[tuple[str, str, object]]) -> list[tuple[str, str, object]]:
    """Everything waiting in `items` now."""
    out = []
    while True:
        try:
            out.append(items.get_nowait())
        except queue.Empty:
            return out


def _draw(model: MonitorModel, out: TextIO, tty: bool, hint: str | None = None) -> None:
    if tty:  # redraw in place without clearing first (no flicker)
        lines = model.render() + (["", hint] if hint else [])
        body = "\n".join(line + _CLEAR_LINE for line in lines)
        out.write(_HOME + body + "\n" + _CLEAR_BELOW)
    else:
        out.write(model.status_line() + "\n")
    out.flush()
