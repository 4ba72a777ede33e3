"""`robotctl info`: what a trial file holds — duration, topics with counts and rates, gait and
metadata, mocap frame drops (frame-number gaps) and time gaps, recorder drops, recovery.
"""

from __future__ import annotations

import json
import math
import re
import statistics
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from robot_ctl.errors import DataError
from robot_ctl.hal.units import rpm_to_rad_s
from robot_ctl.mocap.sanity import REORDER_WINDOW
from robot_ctl.mocap.watch import SILENT_AT_END_S
from robot_ctl.record.reader import open_trial
from robot_ctl.record.recover import recording_was_complete, recovery_losses
from robot_ctl.record.writer import (
    RECOVERY_METADATA,
    TRIAL_ABORT_METADATA,
    TRIAL_END_METADATA,
    TRIAL_METADATA,
)

MOCAP_TOPIC = "/mocap"
CONTROLLER_TOPICS = ("/cmd", "/state", "/loop", "/event")
# A mocap interval longer than this many median intervals counts as a time gap.
GAP_FACTOR = 1.5
MAX_LISTED_GAPS = 20
MAX_SHOWN_VALUE_CHARS = 120  # longer metadata values are cut in the text view

_FRAME_NUMBER = re.compile(rb'"frame_number":(-?\d+)')
_LABELED = b'"labeled_markers":['
_OCCLUDED = b'"occluded":true'
_POSITION = b'"pos":'
_TIME_METHOD = re.compile(rb'"time_method":"(\w+)"')
_RECEIVE_NS = re.compile(rb'"receive_ns":(\d+)')
# How a /mocap frame's time was found (robot_ctl.mocap.clock), for the text view.
TIME_METHOD_WORDS = {
    "echo": "by the echo clock",
    "latency": "from Motive's latency stamps (arrival minus Motive's delay)",
    "receive": "by arrival",
}


@dataclass
class _TopicStats:
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    max_interval_ns: int = 0


@dataclass
class _MocapStats:
    times: array = field(default_factory=lambda: array("q"))
    frames: array = field(default_factory=lambda: array("q"))
    receive_ns: array = field(default_factory=lambda: array("q"))  # one per frame, when all have
    time_methods: dict[str, int] = field(default_factory=dict)
    seen: bytearray = field(default_factory=bytearray)  # per frame: 1 with a measured marker

    def arrival_order(self) -> Sequence[int]:
        """The frame numbers in the order the recorder received them (its `receive_ns`), else
        in log-time order: a frame timed wrongly (log time) still arrived where it did."""
        if len(self.receive_ns) != len(self.frames):
            return self.frames
        order = sorted(range(len(self.frames)), key=self.receive_ns.__getitem__)
        return [self.frames[i] for i in order]


def _frame_number(payload: bytes) -> int | None:
    """The frame number of a `/mocap` payload; None without one, or one past int64 (a damaged
    or foreign file: NatNet's are int32)."""
    match = _FRAME_NUMBER.search(payload)
    if match:
        value: object = int(match.group(1))
    else:
        try:
            value = json.loads(payload).get("frame_number")
        except (ValueError, AttributeError):
            return None
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or not _INT64_MIN <= value <= _INT64_MAX
    ):
        return None
    return value


_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _sees_a_marker(payload: bytes) -> bool:
    """Whether a `/mocap` payload holds a measured labeled marker, one not occluded. A frame
    without any is a simulated stale frame (the world had not got there), or one whose every
    marker Motive lost; analyze has no position there. Reads the compact JSON robotctl writes
    (JSON decoding for anything else)."""
    start = payload.find(_LABELED)
    if start < 0:
        return b'"labeled_markers"' in payload and _sees_a_marker_json(payload)
    start += len(_LABELED)
    if payload[start : start + 1] == b"]":
        return False
    end = payload.find(b"}]", start)  # a marker's values hold no "}]": the list's end
    section = payload[start:end] if end >= 0 else payload[start:]
    markers = section.count(_POSITION)
    if not markers:
        return _sees_a_marker_json(payload)
    return section.count(_OCCLUDED) < markers


def _sees_a_marker_json(payload: bytes) -> bool:
    try:
        markers = json.loads(payload).get("labeled_markers") or []
    except (ValueError, AttributeError):
        return False
    if not isinstance(markers, list):  # a damaged or foreign frame
        return False
    return any(isinstance(m, dict) and not m.get("occluded", False) for m in markers)


def _longest_without_markers_s(times: Sequence[int], seen: bytearray) -> float:
    """The longest time (s) the frames (log times, ns, in order) went without a measured
    marker: from the last frame with one to the next (from the first frame before any, to
    the last after the last)."""
    longest = 0
    last_seen: int | None = None
    run_start: int | None = None  # the first frame without a marker of the current run
    for t, ok in zip(times, seen, strict=True):
        if ok:
            if run_start is not None:
                longest = max(longest, t - (run_start if last_seen is None else last_seen))
                run_start = None
            last_seen = t
        elif run_start is None:
            run_start = t
    if run_start is not None:
        longest = max(longest, times[-1] - (run_start if last_seen is None else last_seen))
    return longest / 1e9


def frame_number_accounting(frames: Sequence[int]) -> dict[str, int]:
    """Drops, repeats and restarts in a file's mocap frame numbers (in arrival order).

    A number more than `REORDER_WINDOW` below the newest one starts a new numbering (Motive
    restarted, a take looped: `restarts`); within one numbering, numbers that never came are
    `dropped_frames` (in `drop_events` runs), numbers that came twice `repeated`, and numbers
    that came after a higher one `out_of_order` (reordered, not lost). `first_frame` is the
    lowest number of the first numbering, `last_frame` the highest of the last.
    """
    dropped = events = repeated = reordered = restarts = 0
    seen: set[int] = set()
    newest = frames[0]
    first_frame: int | None = None

    def close(numbers: set[int]) -> tuple[int, int]:
        ordered = sorted(numbers)
        holes = [b - a - 1 for a, b in pairwise(ordered) if b - a > 1]
        return sum(holes), len(holes)

    for number in frames:
        if number < newest - REORDER_WINDOW:
            first_frame = min(seen) if first_frame is None else first_frame
            lost, runs = close(seen)
            dropped, events, restarts = dropped + lost, events + runs, restarts + 1
            seen, newest = set(), number
        if number in seen:
            repeated += 1
            continue
        if number < newest:
            reordered += 1
        seen.add(number)
        newest = max(newest, number)
    lost, runs = close(seen)
    return {
        "first_frame": min(seen) if first_frame is None else first_frame,
        "last_frame": max(seen),
        "dropped_frames": dropped + lost,
        "drop_events": events + runs,
        "repeated": repeated,
        "out_of_order": reordered,
        "restarts": restarts,
    }


def _short(value: str, limit: int = MAX_SHOWN_VALUE_CHARS) -> str:
    """A metadata value for the text view: long ones (every echo round trip) are cut."""
    if len(value) <= limit:
        return value
    return f"{value[:limit]}… ({len(value)} characters; --json shows all)"


def _before_natnet_3(version: str) -> bool:
    """Whether a recorded `natnet_version` ("2.9.0.0") is older than 3.0 (no frame stamps)."""
    major = version.split(".", 1)[0]
    return major.isdigit() and int(major) < 3


def _mocap_summary(
    mocap: _MocapStats, start_ns: int, silence: tuple[tuple[int, int], tuple[int, int]] | None
) -> dict[str, Any]:
    """Frame and time accounting of `/mocap` (gap times from `start_ns`, the file's start).

    `silence` is ((trial start, end), (first, last frame time)) in ns, like measured with
    like (`_silence_spans`): a stream that began late or stopped early shows as silence at
    the trial's start or end."""
    frames, times = mocap.frames, mocap.times
    out: dict[str, Any] = {"frames": len(times)}
    if times:
        out["frames_without_markers"] = len(times) - sum(mocap.seen)
        if out["frames_without_markers"]:
            out["longest_without_markers_s"] = _longest_without_markers_s(times, mocap.seen)
    if mocap.time_methods:
        out["time_methods"] = dict(mocap.time_methods)
    if frames:
        out.update(frame_number_accounting(mocap.arrival_order()))
    if silence is not None:
        (trial_start, trial_end), (first, last) = silence
        for key, silent_ns in (
            ("silent_at_start_s", first - trial_start),
            ("silent_at_end_s", trial_end - last),
        ):
            if silent_ns > SILENT_AT_END_S * 1e9:
                out[key] = silent_ns / 1e9
    if len(times) >= 3:
        intervals = [b - a for a, b in pairwise(times)]
        median = statistics.median(intervals)
        threshold = GAP_FACTOR * median
        gaps = [(times[i] - start_ns, d) for i, d in enumerate(intervals) if d > threshold]
        out.update(
            median_interval_s=median / 1e9,
            rate_hz=1e9 / median if median > 0 else None,
            gap_threshold_s=threshold / 1e9,
            gaps=len(gaps),
            gap_time_s=sum(d for _, d in gaps) / 1e9,
            max_interval_s=max(intervals) / 1e9,
            listed_gaps=[
                {"at_s": at / 1e9, "length_s": d / 1e9} for at, d in gaps[:MAX_LISTED_GAPS]
            ],
        )
    return out


def _controller_stats(stats: dict[str, _TopicStats]) -> list[_TopicStats]:
    """The controller's topics (`run`) that have messages."""
    return [stats[t] for t in CONTROLLER_TOPICS if t in stats and stats[t].count]


def _int_or(values: dict[str, str] | None, key: str, default: int) -> int:
    try:
        return int(values[key]) if values else default
    except (KeyError, ValueError):
        return default


def _silence_spans(
    stats: dict[str, _TopicStats], mocap: _MocapStats, start_ns: int, end_ns: int
) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """((trial start, end), (first, last frame)) ns for `_mocap_summary`; None without frames.

    Frames count by their `/mocap` time (mid-exposure on the controller's clock), so frames that
    arrived late are no silence. With the controller's topics (`run`) the trial is their span:
    the raw datagrams received after the trial's last message do not lengthen it. Without them
    (`mocap record`) the recording is `start_ns`..`end_ns`, to when it was stopped."""
    if not mocap.times:
        return None
    exposures = (min(mocap.times), max(mocap.times))
    controller = _controller_stats(stats)
    if controller:
        trial = (min(s.first_ns for s in controller), max(s.last_ns for s in controller))
        return trial, exposures
    return (start_ns, end_ns), exposures


def _decode_json_values(values: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in values.items():
        try:
            out[key] = json.loads(value) if value[:1] in "{[" else value
        except ValueError:
            out[key] = value
    return out


def trial_info(path: Path | str) -> dict[str, Any]:
    """Everything `robotctl info` shows about a finished trial file, as a JSON-ready dict.

    Times are seconds; `start_time_ns`/`end_time_ns` are MCAP log times (controller monotonic
    ns). Raises DataError (with the fix) for a missing, non-MCAP or unfinished file.
    """
    path = Path(path)
    with open_trial(path) as trial:
        metadata = trial.metadata()
        attachments = [
            {"name": a.name, "media_type": a.media_type, "bytes": len(a.data)}
            for a in trial.attachments()
        ]
        schema_by_topic = {topic: trial.schema_name(topic) for topic in trial.topics()}
        stats: dict[str, _TopicStats] = {topic: _TopicStats() for topic in schema_by_topic}
        mocap = _MocapStats()
        readback: dict[str, int] | None = None
        stop: dict[str, Any] | None = None
        for message in trial.iter_messages():
            topic_stats = stats.setdefault(message.topic, _TopicStats())
            t = message.log_time_ns
            if topic_stats.count == 0:
                topic_stats.first_ns = t
            else:
                topic_stats.max_interval_ns = max(
                    topic_stats.max_interval_ns, t - topic_stats.last_ns
                )
            topic_stats.last_ns = t
            topic_stats.count += 1
            if message.topic == "/event" and b'"stop"' in message.payload:
                body = _stop_event(message.payload)
                if body is not None:
                    readback = _readback_of_stop(body) or readback
                    stop = _stop_of(body) or stop
            if message.topic == MOCAP_TOPIC:
                if t > _INT64_MAX:  # MCAP's log times are u64; robotctl's are monotonic ns
                    raise DataError(
                        f"{path}: a {MOCAP_TOPIC} message has a log time past 2^63 ns: the file "
                        "is corrupt or not a robotctl trial",
                        "inspect a trial recorded with `robotctl run --record DIR`",
                    )
                mocap.times.append(t)
                mocap.seen.append(_sees_a_marker(message.payload))
                frame = _frame_number(message.payload)
                if frame is not None:
                    mocap.frames.append(frame)
                    received = _RECEIVE_NS.search(message.payload)
                    if received is not None and int(received.group(1)) <= _INT64_MAX:
                        mocap.receive_ns.append(int(received.group(1)))
                method = _TIME_METHOD.search(message.payload)
                if method is not None:
                    key = method.group(1).decode("ascii")
                    mocap.time_methods[key] = mocap.time_methods.get(key, 0) + 1

    active = [s for s in stats.values() if s.count]
    start_ns = min((s.first_ns for s in active), default=0)
    end_ns = max((s.last_ns for s in active), default=0)
    end_meta = metadata.get(TRIAL_END_METADATA)
    if active and not _controller_stats(stats):
        # A recording of mocap alone ends when it was stopped, not with its last frame: a
        # stream that died early is silence to the end (a trial ends with its own messages).
        end_ns = max(end_ns, _int_or(end_meta, "stop_mono_ns", end_ns))
    topics: dict[str, Any] = {}
    for topic, s in stats.items():
        span = (s.last_ns - s.first_ns) / 1e9
        topics[topic] = {
            "count": s.count,
            "rate_hz": (s.count - 1) / span if s.count > 1 and span > 0 else None,
            "max_interval_s": s.max_interval_ns / 1e9 if s.count > 1 else None,
            "schema": schema_by_topic.get(topic, ""),
        }
    trial_meta = metadata.get(TRIAL_METADATA, {})
    recovery = metadata.get(RECOVERY_METADATA)
    recorder_dropped: dict[str, int] | None = None
    if end_meta and "dropped" in end_meta:
        try:
            recorder_dropped = {k: int(v) for k, v in json.loads(end_meta["dropped"]).items()}
        except (ValueError, AttributeError):
            recorder_dropped = None
    return {
        "path": str(path),
        "finished": end_meta is not None,
        "recovered": recovery is not None,
        "recovery": recovery,
        "abort": metadata.get(TRIAL_ABORT_METADATA),
        "readback": readback,
        "stop": stop,
        "duration_s": (end_ns - start_ns) / 1e9,
        "start_time_ns": start_ns,
        "end_time_ns": end_ns,
        "message_count": sum(s.count for s in stats.values()),
        "gait": trial_meta.get("gait"),
        "robot": trial_meta.get("robot"),
        "start_wall_utc": trial_meta.get("start_wall_utc"),
        "metadata": _decode_json_values(trial_meta),
        "other_metadata": {
            name: values
            for name, values in metadata.items()
            if name
            not in (TRIAL_METADATA, TRIAL_END_METADATA, RECOVERY_METADATA, TRIAL_ABORT_METADATA)
        },
        "topics": topics,
        "mocap": _mocap_summary(mocap, start_ns, _silence_spans(stats, mocap, start_ns, end_ns)),
        "recorder_dropped": recorder_dropped,
        "attachments": attachments,
    }


def _fmt(value: float | None, spec: str, unit: str) -> str:
    return "-" if value is None else f"{value:{spec}} {unit}"


def _sim_world_lines(world: dict[str, Any]) -> list[str]:
    """The text view of a `run --sim` trial's `sim_world` metadata (SI inside; shown in the
    units of the flags: ms, deg, rpm, mm)."""

    def number(value: Any, scale: float = 1.0) -> str:
        return f"{value * scale:.4g}" if isinstance(value, int | float) else "-"

    start = world.get("start_pose") or {}
    lines = [
        f"  sim world: {world.get('model', '-')}, mu {number(world.get('mu'))}, start "
        f"{number(start.get('x_m'))}, {number(start.get('y_m'))} m heading "
        f"{number(start.get('heading_rad'), 180 / math.pi)} deg, step "
        f"{number(world.get('step_s'), 1e3)} ms, servos at most "
        f"{number(world.get('servo_no_load_rad_s'), 1 / rpm_to_rad_s(1.0))} rpm"
        + (f", world file {world['world_file']}" if world.get("world_file") else "")
    ]
    board = world.get("field")
    if isinstance(board, dict):
        origin = board.get("origin_m") or [None, None]
        lines.append(
            f"  sim field: {board.get('csv', '-')}, {board.get('bricks', '-')} bricks on "
            f"{board.get('rows', '-')} x {board.get('cols', '-')} cells of "
            f"{number(board.get('cell_m'), 100)} cm, corner at {number(origin[0])}, "
            f"{number(origin[1])} m, turned {number(board.get('turn_deg'))} deg, climb ratio "
            f"{number(board.get('climb_ratio'))}"
        )
    else:
        lines.append("  sim field: none (a flat floor)")
    markers = world.get("markers")
    if isinstance(markers, dict):
        lines.append(
            f"  sim markers: noise {number(markers.get('noise_m'), 1e3)} mm, dropout "
            f"{number(markers.get('dropout_rate'))} per frame for "
            f"{number(markers.get('dropout_frames'))} frames, seed {markers.get('seed')}, "
            f"foot markers {'yes' if markers.get('foot_markers') else 'no'}"
        )
    attached = world.get("attachments") or {}
    if attached:
        what = {"field_csv": "the field", "world_file": "the world file"}
        lines.append(
            "  sim files attached: "
            + ", ".join(f"{name} ({what.get(key, key)})" for key, name in sorted(attached.items()))
        )
    return lines


def format_info(info: dict[str, Any]) -> str:
    """The human-readable `robotctl info` text for a `trial_info` dict."""
    abort = info.get("abort")
    ended_early = f"the trial did not end normally: {abort['reason']}" if abort else ""
    lost = _int_or(abort, "lost_messages", 0) if abort else 0
    if lost:
        ended_early += (
            f"; {lost} later messages of the trial (its stop among them) were dropped by the "
            "controller once the recording fell behind: not in this file"
        )
    if info["recovered"] and recording_was_complete(info["recovery"]):
        state = "copied by `robotctl recover` from a complete file (nothing was lost)"
        state += f"; {ended_early}" if ended_early else ""
    elif info["recovered"]:
        state = f"recovered by `robotctl recover` ({recovery_losses(info['recovery'])})"
        state += f"; {ended_early}" if ended_early else ""
    elif ended_early:
        state = f"recording closed, but {ended_early}"
    elif info["finished"] and (info.get("stop") or {}).get("exit_code", 0) != 0:
        # The file is whole; the trial it holds stopped on a fault (its line below says which).
        state = f"file finished, but the trial stopped with exit {info['stop']['exit_code']}"
    elif info["finished"]:
        state = "finished normally"
    else:
        state = "closed without a trial_end record"
    lines = [
        f"{info['path']}: {state}",
        f"  gait: {info['gait'] or '-'}   robot: {info['robot'] or '-'}   "
        f"start: {info['start_wall_utc'] or '-'}   duration: {info['duration_s']:.3f} s   "
        f"messages: {info['message_count']}",
    ]
    stop = info.get("stop")
    if stop is not None:
        torque = {True: "torque off", False: "torque left on", None: "torque: not recorded"}
        lines.append(
            f"  trial: {stop['reason']} (exit {stop['exit_code']}); {torque[stop['torque_off']]}"
        )
    shown = {"gait", "robot", "start_wall_utc", "sim_world"}
    meta = {k: v for k, v in info["metadata"].items() if k not in shown}
    if meta:
        lines.append("  metadata:")
        lines.extend(
            f"    {key}: {value if isinstance(value, str) else json.dumps(value)}"
            for key, value in sorted(meta.items())
        )
    world = info["metadata"].get("sim_world")
    if isinstance(world, dict):
        lines.extend(_sim_world_lines(world))
    for name, values in sorted(info["other_metadata"].items()):
        lines.append(
            f"  metadata {name}: " + ", ".join(f"{k}={_short(v)}" for k, v in values.items())
        )
    lines.append("  topics:")
    width = max((len(t) for t in info["topics"]), default=6)
    for topic, t in info["topics"].items():
        lines.append(
            f"    {topic:<{width}}  {t['count']:>8} msgs  {_fmt(t['rate_hz'], '8.2f', 'Hz'):>11}"
            f"  max interval {_fmt(t['max_interval_s'], '.4f', 's'):>10}  {t['schema']}"
        )
    m = info["mocap"]
    if m.get("frames"):
        text = f"  mocap: {m['frames']} frames"
        if "first_frame" in m:
            text += (
                f" ({m['first_frame']}..{m['last_frame']}), {m['dropped_frames']} dropped "
                f"in {m['drop_events']} gaps of frame number"
            )
            for key, what in (
                ("out_of_order", "out of order"),
                ("repeated", "repeated"),
                ("restarts", "numbering restarts"),
            ):
                if m.get(key):
                    text += f", {m[key]} {what}"
        lines.append(text)
        if m.get("frames_without_markers"):
            lines.append(
                f"  mocap frames without any marker: {m['frames_without_markers']} of "
                f"{m['frames']} ({m['frames_without_markers'] / m['frames']:.1%}), the longest "
                f"time without one {m['longest_without_markers_s']:.3f} s (no labeled marker, "
                "or every one occluded: a simulated world that fell behind, or markers Motive "
                "lost; analyze has no position there)"
            )
        if "gaps" in m:
            lines.append(
                f"  mocap time gaps (> {m['gap_threshold_s'] * 1e3:.2f} ms): {m['gaps']}, "
                f"total {m['gap_time_s']:.4f} s, longest interval {m['max_interval_s']:.4f} s"
            )
            lines.extend(
                f"    at {g['at_s']:.3f} s: {g['length_s'] * 1e3:.2f} ms" for g in m["listed_gaps"]
            )
        methods = m.get("time_methods", {})
        if set(methods) - {"echo"}:
            counts = sorted(methods.items(), key=lambda kv: -kv[1])
            natnet = str(info["other_metadata"].get("natnet_server", {}).get("natnet_version", ""))
            if _before_natnet_3(natnet):
                why = (
                    f"NatNet {natnet} frames carry no server clock stamp, so they are timed by "
                    "their arrival, with the network's delay and jitter: time gaps may be false"
                )
            else:
                why = (
                    "frames are timed by the echo clock only while echo round trips to Motive "
                    "take under 10 ms; the other times carry the network's delay"
                )
            lines.append(
                "  mocap frame times: "
                + ", ".join(f"{n} {TIME_METHOD_WORDS.get(k, k)}" for k, n in counts)
                + f" ({why})"
            )
        if "silent_at_start_s" in m:
            lines.append(
                f"  mocap silent at the start: no frame in the first {m['silent_at_start_s']:.1f} s"
            )
        if "silent_at_end_s" in m:
            lines.append(
                f"  mocap silent at the end: no frame in the last {m['silent_at_end_s']:.1f} s "
                "(the stream stopped before the trial did)"
            )
    else:
        lines.append("  mocap: no frames")
    readback = info.get("readback")
    if readback is not None:
        unread, ticks = readback["unread_ticks"], readback["ticks"]
        lines.append(
            f"  readback: {unread} of {ticks} ticks read no servo back (too little of the tick "
            "was left, or the reads failed): no position of theirs in /state, not messages lost"
            if unread
            else f"  readback: every one of {ticks} ticks read servos back"
        )
    dropped = info["recorder_dropped"]
    if dropped is None:
        lines.append("  recorder drops: unknown (no trial_end record)")
    else:
        nonzero = {k: v for k, v in dropped.items() if v}
        lines.append(
            "  recorder drops: "
            + (", ".join(f"{k}={v}" for k, v in nonzero.items()) if nonzero else "none")
        )
    if info["recovery"]:
        r = info["recovery"]
        lines.append(
            f"  recovery: {r.get('messages', '?')} messages from {r.get('source', '?')}; "
            f"{r.get('stop_reason', '')}"
        )
    for a in info["attachments"]:
        lines.append(f"  attachment: {a['name']} ({a['bytes']} B, {a['media_type']})")
    return "\n".join(lines)


def _stop_event(payload: bytes) -> dict[str, Any] | None:
    """The decoded body of an `/event` payload that is a stop event, else None."""
    try:
        body = json.loads(payload)
    except ValueError:
        return None
    return body if isinstance(body, dict) and body.get("kind") == "stop" else None


def _stop_of(body: dict[str, Any]) -> dict[str, Any] | None:
    """{"reason", "exit_code", "torque_off"} of a stop event's body (`robot_ctl.control.trial`:
    why the trial ended, the run's exit code, and whether every servo's torque went off), None
    for one without them."""
    try:
        detail = body.get("detail") or {}
        torque = detail.get("torque_off")
        return {
            "reason": str(body["reason"]),
            "exit_code": int(detail["exit_code"]),
            "torque_off": torque if isinstance(torque, bool) else None,
        }
    except (ValueError, KeyError, TypeError, AttributeError, OverflowError):
        return None


def _readback_of_stop(body: dict[str, Any]) -> dict[str, int] | None:
    """{"ticks", "unread_ticks"} from a stop event body's detail (`robot_ctl.control.trial`:
    ticks whose readback was tried, and those that read no servo), None for a file from
    before the counts."""
    try:
        detail = body["detail"]
        return {"ticks": int(detail["readback_ticks"]), "unread_ticks": int(detail["unread_ticks"])}
    except (ValueError, KeyError, TypeError, AttributeError, OverflowError):
        return None  # OverflowError: a count of Infinity, in a damaged or foreign file
