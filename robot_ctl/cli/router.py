"""`robotctl router`: a zenoh router for labs where the robot PC and the monitors are apart.

There is no `zenohd` on PyPI or Debian; a Python zenoh session opened in router mode routes
between clients and peers. `--auth FILE` makes it accept only clients that present one of the
`user:password` pairs in FILE (zenoh user/password authentication: it authenticates, it does not
encrypt). Runs until Ctrl-C or SIGTERM and exits 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

import zenoh

from robot_ctl.interrupts import StopFlag, stop_signals
from robot_ctl.telemetry import session as zsession
from robot_ctl.telemetry.link import UNREACHED_AFTER_S, LinkWatch


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl router` to `subparsers`."""
    parser = subparsers.add_parser(
        "router",
        help="run a zenoh router so robots and monitors on different machines find each other",
        description="Run a zenoh router (a Python session in router mode). Robots and monitors "
        "then use --zenoh-connect tcp/<router-host>:7447 without --zenoh-listen (zenoh clients: "
        "a router does not relay between peers). Default: listen on "
        f"{zsession.DEFAULT_ENDPOINT} only; pass --listen tcp/0.0.0.0:7447 for a lab network.",
    )
    zsession.add_zenoh_flags(parser, listen_aliases=("--listen",))
    parser.add_argument(
        zsession.AUTH_FLAG,
        dest="auth",
        metavar="FILE",
        help="accept only clients with one of the user:password lines of FILE "
        "(# comments allowed); clients put transport.auth.usrpwd.user/password in "
        "their --zenoh-config file",
    )
    parser.set_defaults(func=run_router)


def run_router(args: argparse.Namespace) -> int:
    """Run the router until SIGINT/SIGTERM; returns exit code 0."""
    config = zsession.config_from_args(args, role="router")
    stop = StopFlag()
    # Both signals set `stop` explicitly: a router started in the background by a script has
    # SIGINT ignored from birth, and Python would then never raise KeyboardInterrupt.
    previous = {
        sig: signal.signal(sig, lambda _sig, _frame: stop.set()) for sig in stop_signals()
    }  # SIGHUP too: a router ends when its terminal closes, with nothing left to finish
    try:
        with zsession.open_session(config, auth_file=args.auth) as session:
            listen = ", ".join(zsession.endpoints(config, "listen")) or "nothing"
            connect = zsession.endpoints(config, "connect")
            auth = (
                f"; user/password required ({len(zsession.read_auth_file(args.auth))} users "
                f"from {args.auth})"
                if args.auth
                else "; no authentication"
            )
            print(
                f"robotctl router: listening on {listen}"
                + (f"; connecting to {', '.join(connect)}" if connect else "")
                + auth
                + " (Ctrl-C to stop)",
                flush=True,
            )
            watch = _ConnectWatch(session, connect, zsession.has_credentials(config))
            while not stop.wait(0.5):
                watch.check()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("robotctl router: stopped", flush=True)
    return 0


class _ConnectWatch:
    """Says on stderr when the router's --zenoh-connect endpoints are not reached after
    UNREACHED_AFTER_S seconds or the link to them is lost (zenoh keeps retrying silently), and
    on stdout once they are reached."""

    def __init__(self, session: zenoh.Session, connect: Sequence[str], credentials: bool) -> None:
        self.watch = LinkWatch(session, connect, listening=True)
        self.where = ", ".join(connect)
        self.credentials = credentials

    def check(self) -> None:
        """Call periodically: prints what changed since the last call."""
        event = self.watch.poll()
        if event == "unreached":
            reason = zsession.unreachable_reason(
                self.watch.connect, self.credentials, open_failed=False
            )
            _warn(
                f"not connected to {self.where} after {UNREACHED_AFTER_S:g} s: {reason}; "
                "still trying"
            )
        elif event == "lost":
            _warn(f"lost the connection to {self.where}; still trying")
        elif event == "back":
            print(f"robotctl router: connected to {self.where}", flush=True)


def _warn(text: str) -> None:
    print(f"robotctl router: warning: {text}", file=sys.stderr, flush=True)
