"""`robotctl recover`, `robotctl info` and `robotctl replay`: trial files after recording."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from robot_ctl.errors import ExitCode, RobotCtlError
from robot_ctl.telemetry.session import add_zenoh_flags


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the top-level `recover`, `info` and `replay` sub-commands."""
    recover = subparsers.add_parser(
        "recover",
        help="rebuild a valid trial file from one whose recording was killed",
        description="Copy every complete record of BROKEN into a new indexed file FIXED.",
    )
    recover.add_argument("broken", type=Path, metavar="BROKEN.mcap")
    recover.add_argument("fixed", type=Path, metavar="FIXED.mcap")
    recover.add_argument("--force", action="store_true", help="overwrite FIXED if it exists")
    recover.add_argument("--json", action="store_true", help="print the report as JSON")
    recover.set_defaults(func=run_recover)

    info = subparsers.add_parser(
        "info",
        help="show what trial files hold",
        description="Duration, topics with counts and rates, gait and metadata, mocap drops/gaps "
        "of each trial file.",
    )
    info.add_argument("trials", type=Path, nargs="+", metavar="TRIAL.mcap")
    info.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object (a list of them for several files)",
    )
    info.set_defaults(func=run_info)

    replay = subparsers.add_parser(
        "replay",
        help="republish a trial on its zenoh keys with its original timing",
        description="Publish the recorded payloads, byte for byte, on robotctl/<robot>/<kind>.",
    )
    replay.add_argument("trial", type=Path, metavar="TRIAL.mcap")
    replay.add_argument(
        "--rate",
        default="1.0",
        help="time scale: 1.0 real time, 2 twice as fast, max (default 1.0)",
    )
    replay.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help="topics to replay (default: /cmd /state "
        "/loop /event /mocap); /mocap/raw and /markers only when named",
    )
    replay.add_argument("--robot", help="robot name for the keys (default: from the trial)")
    replay.add_argument(
        "--wait-subscriber",
        type=float,
        default=3.0,
        metavar="S",
        help="wait up to S seconds for a subscriber before starting (default 3; 0 = no wait)",
    )
    add_zenoh_flags(replay)
    replay.add_argument("--json", action="store_true", help="print the report as JSON")
    replay.set_defaults(func=run_replay)


def run_recover(args: argparse.Namespace) -> int:
    """Handler of `robotctl recover`."""
    from robot_ctl.record.recover import format_report, recover_trial

    report = recover_trial(args.broken, args.fixed, overwrite=args.force)
    print(json.dumps(report.to_dict()) if args.json else format_report(report))
    return ExitCode.OK


def run_info(args: argparse.Namespace) -> int:
    """Handler of `robotctl info`: every file is described; a file that cannot be read is
    reported on stderr and the others still shown (exit 8 at the end if any failed)."""
    from robot_ctl.record.info import format_info, trial_info

    if len(args.trials) == 1:
        try:
            info = trial_info(args.trials[0])
        except RobotCtlError as err:
            if args.json:  # the shape a list of files gives for it, for scripts
                print(
                    json.dumps({"path": str(args.trials[0]), "error": err.message, "fix": err.fix})
                )
            raise
        print(json.dumps(info) if args.json else format_info(info))
        return ExitCode.OK
    infos: list[dict] = []
    failed = 0
    for path in args.trials:
        try:
            info = trial_info(path)
        except RobotCtlError as err:
            failed += 1
            print(f"robotctl info: error: {err}", file=sys.stderr)
            if args.json:
                infos.append({"path": str(path), "error": err.message, "fix": err.fix})
            continue
        if args.json:
            infos.append(info)
        else:
            print(("\n" if path is not args.trials[0] else "") + format_info(info))
    if args.json:
        print(json.dumps(infos))
    if failed:
        print(f"robotctl info: {failed} of {len(args.trials)} files not read", file=sys.stderr)
        return ExitCode.DATA
    return ExitCode.OK


REPLAY_LINK_POLL_S = 0.25  # how often replay checks its link to --zenoh-connect


def _replay_says(text: str) -> None:
    print(f"robotctl replay: {text}", file=sys.stderr)


def run_replay(args: argparse.Namespace) -> int:
    """Handler of `robotctl replay`: opens a zenoh session, replays, always closes it."""
    from robot_ctl.background import polled
    from robot_ctl.record.reader import open_trial
    from robot_ctl.record.replay import (
        check_replayable,
        check_wait_for_subscriber,
        parse_rate,
        replay_trial,
    )
    from robot_ctl.telemetry.link import LinkWatch
    from robot_ctl.telemetry.session import config_from_args, endpoints, open_session

    rate = parse_rate(args.rate)
    check_wait_for_subscriber(args.wait_subscriber)
    # A bad file, topic or robot name is reported before any network is opened.
    with open_trial(args.trial) as trial:
        check_replayable(trial, args.topics, args.robot)
    config = config_from_args(args, role="robot")
    connect = endpoints(config, "connect")
    where = ", ".join(connect)
    with open_session(config) as session:
        # Without --zenoh-connect there is no link to follow: no watch, no poll thread.
        link = (
            LinkWatch(session, connect, listening=bool(endpoints(config, "listen")))
            if connect
            else None
        )

        def poll_link() -> None:
            assert link is not None
            event = link.poll()
            if event in ("lost", "unreached"):
                what = "lost the zenoh connection to" if event == "lost" else "not connected to"
                _replay_says(
                    f"warning: {what} {where}: subscribers through it miss the replay until it "
                    "is back; zenoh retries by itself"
                )
            elif event == "back":
                _replay_says(
                    f"connected again to {where} after {link.last_outage_s:.1f} s (what was "
                    "published meanwhile did not reach the subscribers through it)"
                )

        if link is not None:
            poll_link()  # the session has just reached its endpoint: a loss from now is told
        watching = (
            polled(poll_link, REPLAY_LINK_POLL_S, "zenoh-link-watch")
            if link is not None
            else contextlib.nullcontext()
        )
        with watching:
            report = replay_trial(
                args.trial,
                session,
                rate=rate,
                topics=args.topics,
                robot=args.robot,
                wait_for_subscriber_s=args.wait_subscriber,
                on_start=lambda: _replay_says(f"replaying {args.trial} (rate {args.rate})"),
                link=link,
            )
    if report.unlinked_messages:
        _replay_says(
            f"warning: {report.unlinked_messages} of {report.messages} messages "
            f"({report.unlinked_trial_s:.1f} s of the trial) were published while the link to "
            f"{where} was down ({report.unlinked_s:.1f} s): subscribers through it missed them; "
            "replay again for them"
        )
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        topics = ", ".join(f"{t}={n}" for t, n in report.by_topic.items())
        late = ""
        if report.lateness_max_us is not None:
            late = (
                f", lateness p50 {report.lateness_p50_us:.0f} µs"
                f" max {report.lateness_max_us:.0f} µs"
            )
        print(
            f"replayed {report.messages} messages as robot {report.robot!r} ({topics}) "
            f"in {report.wall_time_s:.3f} s, spanning {report.trial_span_s:.3f} s of the "
            f"recording (first to last replayed message; `robotctl info` counts every topic)"
            f"{late}" + ("" if report.subscriber_found else "; no subscriber was seen")
        )
    return ExitCode.OK
