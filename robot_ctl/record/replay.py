"""`robotctl replay`: republish a trial on its original zenoh keys with its original timing.

Each message goes to `robotctl/<robot>/<kind>` (robot name from the `trial` metadata, kind = the
topic without its leading `/`, e.g. `/mocap/raw` → `robotctl/<robot>/mocap/raw`) with the very
bytes that were recorded. Send times are absolute deadlines from the first message's log time,
scaled by `rate` (`None` = as fast as possible), so a late message never shifts the rest. By
default only the live-stream topics (`/cmd /state /loop /event /mocap`) are replayed.
"""

from __future__ import annotations

import contextlib
import json
import math
import statistics
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from robot_ctl import messages
from robot_ctl.errors import DataError, UsageError
from robot_ctl.record.reader import TrialReader, open_trial
from robot_ctl.record.writer import TELEMETRY_INFO_ATTACHMENT, TRIAL_METADATA
from robot_ctl.telemetry import keys
from robot_ctl.telemetry.link import LinkWatch
from robot_ctl.telemetry.publisher import refuse_a_live_namesake

LIVE_TOPICS: tuple[str, ...] = tuple(f"/{kind}" for kind in messages.KINDS)


@dataclass
class ReplayReport:
    """What a replay sent: counts per topic, trial span and wall time (s), deadline lateness.

    unlinked_messages: those published while the session had no link to its --zenoh-connect
    endpoints (subscribers through them missed them; at least these, as a loss is seen within
    a poll), `unlinked_trial_s` the trial time they span, `unlinked_s` the wall seconds without
    a link.
    """

    robot: str
    messages: int = 0
    by_topic: dict[str, int] = field(default_factory=dict)
    trial_span_s: float = 0.0
    wall_time_s: float = 0.0
    lateness_p50_us: float | None = None
    lateness_max_us: float | None = None
    waited_for_subscriber_s: float = 0.0
    subscriber_found: bool = False
    stopped_early: bool = False
    unlinked_messages: int = 0
    unlinked_trial_s: float = 0.0
    unlinked_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the report."""
        return asdict(self)


def key_for(robot: str, topic: str) -> str:
    """The zenoh key of a trial topic: `/cmd` → `robotctl/<robot>/cmd`, `/mocap/raw` →
    `robotctl/<robot>/mocap/raw`."""
    return f"{keys.ROOT}/{keys.validate_robot_name(robot)}/{topic.strip('/')}"


MIN_RATE = 0.01  # slower than 100× real time is a typo, not a replay


def parse_rate(text: str) -> float | None:
    """`--rate` value: a time factor of at least MIN_RATE (1.0 = real time) or `max` (None: no
    waiting)."""
    if text.strip().lower() == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        rate = float("nan")
    if not rate > 0 or rate == float("inf"):
        raise UsageError(
            f"--rate {text!r} is not a positive number", "use e.g. --rate 1.0, 0.5, 4 or max"
        )
    if rate < MIN_RATE:
        raise UsageError(
            f"--rate {text} would replay {1 / rate:.3g} times slower than the trial ran",
            f"use a rate of at least {MIN_RATE:g} (e.g. --rate 0.1 for ten times slower)",
        )
    return rate


def robot_name(metadata: dict[str, dict[str, str]], override: str | None = None) -> str:
    """The robot name for zenoh keys: `override`, else `trial` metadata `robot_name`/`robot`."""
    if override is not None and not keys.is_valid_robot_name(override):  # a bad flag, not file
        raise UsageError(
            f"--robot {override!r} cannot be used in a zenoh key",
            f"give a plain robot name with --robot NAME ({keys.ROBOT_NAME_RULE})",
        )
    trial = metadata.get(TRIAL_METADATA, {})
    name = override or trial.get("robot_name") or trial.get("robot")
    if not name:
        raise DataError(
            "the trial file names no robot (metadata `trial` has no `robot`)",
            "give the robot name with --robot NAME",
        )
    if not keys.is_valid_robot_name(name):
        raise DataError(
            f"robot name {name!r} cannot be used in a zenoh key",
            f"give a plain robot name with --robot NAME ({keys.ROBOT_NAME_RULE})",
        )
    return name


def normalise_topics(requested: Sequence[str] | None, available: Iterable[str]) -> list[str]:
    """The topics to replay (`cmd` or `/cmd`); default: live-stream topics present in the file."""
    present = list(available)
    if not requested:
        return [t for t in LIVE_TOPICS if t in present]
    chosen: list[str] = []
    for name in requested:
        topic = name if name.startswith("/") else f"/{name}"
        if topic not in present:
            raise UsageError(
                f"topic {name!r} is not in this trial",
                f"choose from: {' '.join(present)}",
            )
        if topic not in chosen:
            chosen.append(topic)
    return chosen


def check_wait_for_subscriber(seconds: float) -> None:
    """UsageError unless `seconds` (how long to wait for a subscriber) is finite and >= 0."""
    if not (math.isfinite(seconds) and seconds >= 0):
        raise UsageError(
            f"--wait-subscriber {seconds:g} must be a finite number of seconds >= 0",
            "e.g. --wait-subscriber 3 (0 = do not wait)",
        )


def check_replayable(
    trial: TrialReader, topics: Sequence[str] | None = None, robot: str | None = None
) -> tuple[str, list[str]]:
    """The robot name and topics a replay of `trial` would use, checked before anything is sent.

    UsageError for a topic that is not in the trial; DataError (naming the file) when a live
    topic's schema is not robotctl's (a foreign file: its payloads would pass for a live run's),
    the trial names no usable robot, or holds no message on the chosen topics.
    """
    foreign = {
        topic: schema
        for topic in LIVE_TOPICS
        if topic in trial.topics()
        and not _robotctl_schema(schema := trial.schema_name(topic), topic)
    }
    if foreign:
        found = ", ".join(f"{topic}: {schema or 'none'}" for topic, schema in foreign.items())
        raise DataError(
            f"{trial.path} is not a robotctl trial: its topics carry foreign schemas ({found})",
            "replay a trial recorded with `robotctl run --record DIR`",
        )
    try:
        name = robot_name(trial.metadata(), robot)
    except DataError as err:
        raise DataError(f"{trial.path}: {err.message}", err.fix) from None
    counts = trial.topics()
    chosen = normalise_topics(topics, counts)
    stats_known = trial.summary.statistics is not None
    if not chosen or (stats_known and sum(counts[t] for t in chosen) == 0):
        which = " ".join(chosen) if chosen else " ".join(LIVE_TOPICS)
        raise DataError(
            f"{trial.path} holds no messages on {which}: nothing to replay",
            "replay a trial recorded with `robotctl run --record DIR` (`robotctl info` shows "
            "its topics), or name topics that have messages with --topics",
        )
    statistics = trial.summary.statistics
    if statistics is not None:
        span_s = (statistics.message_end_time - statistics.message_start_time) / 1e9
        if span_s > MAX_REPLAY_SPAN_S:
            raise DataError(
                f"{trial.path}: its messages span {span_s:.3g} s, more than a trial lasts: a log "
                "time is corrupt",
                "check the file with `robotctl info`; replay another trial",
            )
    return name, chosen


def _robotctl_schema(schema: str, topic: str) -> bool:
    """Whether `schema` is robotctl's for live `topic` (`robotctl.cmd`, or with a version)."""
    kind = f"robotctl.{topic.removeprefix('/')}"
    return schema == kind or schema.startswith(f"{kind}/")


SUBSCRIBER_SETTLE_S = 0.1
MAX_REPLAY_SPAN_S = 7 * 86400.0  # a week: a longer span is a corrupt log time, not a trial


def has_subscriber(publishers: Iterable[zenoh.Publisher]) -> bool:
    """True when some subscriber matches one of `publishers` now (`MatchingStatus.matching`; the
    status object itself is always truthy)."""
    return any(pub.matching_status.matching for pub in publishers)  # type: ignore[attr-defined]


def _wait_for_subscriber(publishers: Iterable[zenoh.Publisher], timeout_s: float) -> bool:
    """Wait up to `timeout_s` for a matching subscriber; True if one was seen."""
    deadline = time.monotonic() + timeout_s
    pubs = list(publishers)
    while True:
        if has_subscriber(pubs):
            # Matching can be reported a moment before the route carries data: in CI the first
            # message of a replay was lost once in ~10 runs. Let the route settle.
            time.sleep(SUBSCRIBER_SETTLE_S)
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def replay_trial(
    path: Path | str,
    session: zenoh.Session,
    *,
    rate: float | None = 1.0,
    topics: Sequence[str] | None = None,
    robot: str | None = None,
    wait_for_subscriber_s: float = 0.0,
    stop: threading.Event | None = None,
    declare_liveliness: bool = True,
    on_start: Callable[[], None] | None = None,
    link: LinkWatch | None = None,
) -> ReplayReport:
    """Republish the trial's messages on `session` (opened and closed by the caller).

    `rate` scales time (2.0 = twice as fast; None = as fast as possible). Waits up to
    `wait_for_subscriber_s` for a matching subscriber before the first message. Publishers use
    congestion control BLOCK so a replay loses nothing. With `declare_liveliness` it also holds
    `robotctl/<robot>/alive` and answers `robotctl/<robot>/info` with what the live run
    answered (its `telemetry_info.json` attachment; older trials: the `trial` metadata) plus
    `replay_of`. `on_start` is called once every check has passed, before the wait for a
    subscriber (the CLI says "replaying" there). Setting `stop` ends it early. `link`: the
    watch on the session's link to its --zenoh-connect endpoints, polled by the caller; what is
    published while it has none is counted in the report (`unlinked_messages`).
    """
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise UsageError(f"rate must be > 0, got {rate}", "use a positive factor or max")
    check_wait_for_subscriber(wait_for_subscriber_s)
    with open_trial(path) as trial:
        name, chosen = check_replayable(trial, topics, robot)
        report = ReplayReport(robot=name, by_topic=dict.fromkeys(chosen, 0))
        publishers = {
            topic: session.declare_publisher(
                key_for(name, topic),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            for topic in chosen
        }
        token = queryable = None
        info = _info_payload(trial)
        try:
            if declare_liveliness:
                refuse_a_live_namesake(session, name)
                queryable = session.declare_queryable(
                    keys.info_key(name), lambda query: _answer(query, keys.info_key(name), info)
                )
                token = session.liveliness().declare_token(keys.alive_key(name))
            if on_start is not None:
                on_start()
            began = time.monotonic()
            report.subscriber_found = _wait_for_subscriber(
                publishers.values(), wait_for_subscriber_s
            )
            report.waited_for_subscriber_s = time.monotonic() - began
            try:
                _send_all(trial.iter_messages(chosen), publishers, rate, stop, report, link)
            except DataError as err:  # a damaged chunk part way: say what went out before it
                raise DataError(
                    f"{err.message}; the replay stopped there, after {report.messages} messages "
                    f"({report.trial_span_s:.3f} s of the trial) had been published",
                    err.fix,
                ) from None
        finally:
            for entity in [*publishers.values(), queryable, token]:
                if entity is not None:
                    with contextlib.suppress(zenoh.ZError):
                        entity.undeclare()
    return report


def _answer(query: zenoh.Query, key: str, payload: str) -> None:
    with contextlib.suppress(zenoh.ZError):  # the querier went away
        query.reply(key, payload.encode(), encoding=zenoh.Encoding.APPLICATION_JSON)


def _send_all(
    stream: Iterable[Any],
    publishers: dict[str, zenoh.Publisher],
    rate: float | None,
    stop: threading.Event | None,
    report: ReplayReport,
    link: LinkWatch | None,
) -> None:
    lateness_ns: list[int] = []
    first_log: int | None = None
    last_log = previous_log = 0
    start = time.monotonic_ns()
    for message in stream:
        if stop is not None and stop.is_set():
            report.stopped_early = True
            break
        if first_log is None:
            first_log = previous_log = message.log_time_ns
        last_log = message.log_time_ns
        if rate is not None:
            due = start + int((message.log_time_ns - first_log) / rate)
            delay = due - time.monotonic_ns()
            if delay > 0:
                if stop is not None:
                    if stop.wait(delay / 1e9):
                        report.stopped_early = True
                        break
                else:
                    time.sleep(delay / 1e9)
            lateness_ns.append(time.monotonic_ns() - due)
        if link is not None and link.lost_since is not None:
            report.unlinked_messages += 1
            report.unlinked_trial_s += (message.log_time_ns - previous_log) / 1e9
        publishers[message.topic].put(message.payload)
        report.messages += 1
        report.by_topic[message.topic] += 1
        report.trial_span_s = (last_log - first_log) / 1e9
        previous_log = message.log_time_ns
    report.wall_time_s = (time.monotonic_ns() - start) / 1e9
    if link is not None:
        report.unlinked_s = link.unlinked_s()
    report.trial_span_s = 0.0 if first_log is None else (last_log - first_log) / 1e9
    if lateness_ns:
        report.lateness_p50_us = statistics.median(lateness_ns) / 1e3
        report.lateness_max_us = max(lateness_ns) / 1e3


def _info_payload(trial: TrialReader) -> str:
    """The `info` answer of a replay: the live run's own (recorded as an attachment), so that
    scripts read one shape, plus `replay_of`; the `trial` metadata for a trial without it."""
    for attachment in trial.attachments():
        if attachment.name == TELEMETRY_INFO_ATTACHMENT:
            try:
                live = json.loads(attachment.data)
            except ValueError:
                break
            if isinstance(live, dict):
                return json.dumps({**live, "replay_of": trial.path.name})
            break
    return json.dumps({**trial.metadata().get(TRIAL_METADATA, {}), "replay_of": trial.path.name})
