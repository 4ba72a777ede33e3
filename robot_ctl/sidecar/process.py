"""The sidecar itself: reads frames from stdin, publishes and records them; status on stdout.

Status lines (JSON, one per line): `{"ready": {...}}` once everything is open, or
`{"error": {"code", "message", "fix"}}`; `{"summary": {...}}` after the stream ended and every
file and session is closed. Ctrl-C and SIGTERM are ignored: the loop's process decides when the
trial ends, and the end of the stream (the loop closed it, or died) is what stops the sidecar,
so the recording is always closed properly. It keeps off the control loop's CPU.

A stream the loop closed on purpose ends with the end frame. One that ends without it, or that
began a trial (`start` event) and closed without its `stop` event, gets a last `event` of kind
`fault` from the sidecar (recorded and published) and a `trial_abort` metadata record saying why
(`reason`), so that the trial file does not look like a normal finish. When the loop's process
is gone its status pipe is too: the sidecar then says one plain line on stderr instead.

With a NatNet ingest and a recording, the sidecar waits at the end (up to MOCAP_TAIL_MAX_S) for
the frames exposed up to the stream's last message, which arrive a latency later.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robot_ctl import messages
from robot_ctl.background import polled
from robot_ctl.control.realtime import keep_process_off_loop_cpu
from robot_ctl.errors import DataError, ExitCode, RobotCtlError
from robot_ctl.record.writer import TRIAL_ABORT_METADATA
from robot_ctl.sidecar.framing import (
    CODE_KINDS,
    END_CODE,
    SPEC_CODE,
    FrameReader,
    lost_in_end_frame,
)
from robot_ctl.sidecar.spec import RecordSpec, SidecarSpec

if TYPE_CHECKING:
    from robot_ctl.record.writer import TrialRecorder

READ_CHUNK_BYTES = 1024 * 1024
ABORT_METADATA = TRIAL_ABORT_METADATA
"""Metadata record the sidecar adds when the trial did not end with the controller's stop."""
VANISHED_IN_TRIAL = "the controller process ended without a stop event (killed?)"
VANISHED = "the controller process ended without closing the stream (killed?)"
FAILED_IN_TRIAL = (
    "the controller closed the stream after the trial start without a stop event (it failed: "
    "see its messages)"
)
MOCAP_TAIL_MAX_S = 3.0
"""Longest wait (s) at the end for mocap frames exposed up to the stream's last message."""
MOCAP_QUIET_S = 0.5
"""The tail wait also ends when no mocap frame came for this long (s): the stream stopped."""
SUBSCRIBER_WAIT_S = 0.25
"""How long (s) a new telemetry session waits for a subscriber (a monitor retrying every 0.05 s
connects in that time) before the trial starts; no wait once one matches."""
WATCH_POLL_S = 0.1
"""How often (s) the sidecar checks that mocap frames still come."""
LINK_POLL_S = 0.5
"""How often (s) the sidecar checks the link to the --zenoh-connect endpoints."""


def main() -> int:
    """Run the sidecar on stdin/stdout; returns its exit code."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # a closed terminal: the loop decides
    keep_process_off_loop_cpu()  # before zenoh and the recorder start theirs (they inherit it)
    status = StatusPipe(os.dup(1))
    os.dup2(2, 1)  # anything else printed goes to stderr, not into the status stream
    sys.stdout = sys.stderr
    try:
        return _serve(status)
    except RobotCtlError as err:
        status.say({"error": _error(err.exit_code, err.message, err.fix)})
        return int(err.exit_code)
    except Exception as err:
        traceback.print_exc()
        status.say({"error": _error(ExitCode.INTERNAL, f"sidecar failed: {err!r}", "")})
        return int(ExitCode.INTERNAL)


class StatusPipe:
    """The status stream to the loop's process (JSON lines, unbuffered). Once its reader is gone
    (the loop's process died) writes are dropped: `gone` is set, nothing raises."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.gone = False

    def say(self, message: dict[str, Any]) -> bool:
        """Write one status line; False (and `gone`) when the loop's end is closed."""
        if self.gone:
            return False
        data = (json.dumps(message) + "\n").encode()
        try:
            while data:
                data = data[os.write(self.fd, data) :]
        except OSError:
            self.gone = True
            return False
        return True


@dataclass
class StreamEnd:
    """How the stream from the loop ended: whether with the end frame, whether the trial's
    `start` and `stop` events came, the last message's time (monotonic ns), and how many
    messages the loop dropped once this process was gone or too far behind (its end frame)."""

    closed: bool = False
    lost: int = 0
    started: bool = False
    stopped: bool = False
    last_ns: int = 0

    @property
    def abort_reason(self) -> str | None:
        """Why the trial did not end normally, or None when it did: its `stop` event came, or
        the loop closed a stream in which no trial started (e.g. a refused configuration)."""
        if self.stopped:
            return None
        if self.started:
            return FAILED_IN_TRIAL if self.closed else VANISHED_IN_TRIAL
        return None if self.closed else VANISHED

    def note(self, kind: str, payload: bytes, t_ns: int) -> None:
        """Follow one message of the stream (events are few: each is decoded)."""
        self.last_ns = max(self.last_ns, t_ns)
        if kind != "event":
            return
        try:
            event_kind = json.loads(payload).get("kind")
        except (ValueError, AttributeError):
            return
        if event_kind == "start":
            self.started = True
        elif event_kind == "stop":
            self.stopped = True


def _serve(status: StatusPipe) -> int:
    reader = FrameReader()
    frames = _frames(reader)
    first = next(frames, None)
    if first is None or first[0] != SPEC_CODE:
        raise RobotCtlError("the sidecar's stream did not start with its spec", "")
    spec = SidecarSpec.from_json(first[2])
    counts: Counter[str] = Counter()
    end = StreamEnd()
    tail_wait_s = 0.0
    with ExitStack() as stack:
        publisher, recorder, ingest, tail, link = _open(spec, stack)
        watch = stack.enter_context(_watched(ingest)) if ingest is not None else None
        opened = time.monotonic()
        ready: dict[str, Any] = {"pid": os.getpid()}
        if recorder is not None:
            ready["record_path"] = str(recorder.path)  # a default name may have moved on
        status.say({"ready": ready})
        publish = publisher.publish if publisher is not None else None
        log = recorder.log if recorder is not None else None
        for code, t_ns, payload in frames:
            if code == END_CODE:
                end.closed = True
                end.lost = lost_in_end_frame(bytes(payload))
                frames.close()  # the reader lets go of what it handed out: nothing is pending
                break
            kind = CODE_KINDS[code]
            counts[kind] += 1
            end.note(kind, payload, t_ns)
            if publish is not None:
                publish(kind, payload)
            if log is not None and not log(kind, payload, t_ns):
                failure = _recording_failed(recorder)
                # The file ends here: say so in it, or it reads as a trial that ended normally.
                _record_abort(failure.message, end, reader.pending_bytes, publish, recorder)
                raise failure
        reason = end.abort_reason
        if reason is not None:
            _record_abort(reason, end, reader.pending_bytes, publish, recorder)
        if tail is not None:
            tail_wait_s = tail.wait_until(end.last_ns)
        ended_ns = time.monotonic_ns()  # before closing: a blocked subscriber can hold that up
        ended_s = ended_ns / 1e9
    summary: dict[str, Any] = {"messages": dict(counts)}
    if reader.pending_bytes:
        summary["truncated_bytes"] = reader.pending_bytes
    if reason is not None:
        summary["abort_reason"] = reason
    if publisher is not None:
        summary["telemetry"] = {
            "published": publisher.published,
            "dropped": publisher.dropped,
            "put_errors": publisher.put_errors,
        }
        unlinked_s = link.unlinked_s(ended_s) if link is not None else 0.0
        if link is not None and unlinked_s > 0:
            summary["telemetry"]["unlinked_s"] = round(unlinked_s, 2)
            summary["telemetry"]["unlinked_via"] = ", ".join(link.connect)
            summary["telemetry"]["listening"] = link.listening
    if recorder is not None:
        summary["record"] = {
            "path": str(recorder.path),
            "written": recorder.written,
            "dropped": recorder.dropped,
        }
        if recorder.error is not None:  # the file did not close whole: `run` must not say so
            summary["record"]["error"] = str(recorder.error)
    if ingest is not None:
        summary["mocap"] = {
            **ingest.stats_message(),
            "tail_wait_s": round(tail_wait_s, 3),
            "simulated_server": ingest.simulated_server,
        }
        if watch is not None:
            summary["mocap"].update(watch.summary())
        problem = ingest.no_frames_problem(time.monotonic() - opened)
        if problem is not None:
            summary["mocap"]["problem"] = {"message": problem[0], "fix": problem[1]}
        elif ingest.last_frame_ns is not None:  # the stream may have stopped part way
            from robot_ctl.mocap.watch import SILENT_AT_END_S

            silent_s = (ended_ns - ingest.last_frame_ns) / 1e9 - tail_wait_s
            if silent_s > SILENT_AT_END_S:
                summary["mocap"]["silent_at_end_s"] = round(silent_s, 2)
            elif tail is not None and tail.newest_ns and end.last_ns:
                # Frames still came, but so late that the file closed before those exposed in
                # the trial's last seconds (a simulated world far behind, a stalled network).
                short_s = (end.last_ns - tail.newest_ns) / 1e9
                if short_s > SILENT_AT_END_S:
                    summary["mocap"]["recorded_short_s"] = round(short_s, 2)
    if not status.say({"summary": summary}) and not end.closed:
        where = f"; the trial file {recorder.path} is closed" if recorder is not None else ""
        torque = _torque_left_on_warning(spec) if reason == VANISHED_IN_TRIAL else ""
        _tell_stderr(f"robotctl sidecar: {reason or VANISHED}{where}{torque}")
    return 0


def _torque_left_on_warning(spec: SidecarSpec) -> str:
    """What a controller killed mid-trial left behind: nothing switched the servos' torque
    off, so they hold their last goal. Empty for `run --sim` (simulated servos)."""
    bus = spec.bus
    if bus == "sim":
        return ""
    whose = f"the servos on {bus}" if bus else "if it drove a robot, its servos"
    return (
        f"\n  warning: {whose} may still hold torque at their last goal (nothing switched it "
        "off): switch the robot's servo power off before touching it"
    )


def _record_abort(
    reason: str, end: StreamEnd, truncated_bytes: int, publish: Any, recorder: Any
) -> None:
    """Close the trial's story: a last `fault` event (recorded and published) and the
    `trial_abort` metadata record, both saying `reason`."""
    t_ns = max(time.monotonic_ns(), end.last_ns)
    detail = {"source": "sidecar", "last_message_t_ns": end.last_ns}
    if end.lost:  # the loop dropped them once this process fell behind: the ramp to rest, …
        detail["lost_messages"] = end.lost
    if truncated_bytes:
        detail["truncated_bytes"] = truncated_bytes
    payload = messages.encode("event", {"kind": "fault", "reason": reason, "detail": detail}, t_ns)
    if publish is not None:
        publish("event", payload)
    if recorder is not None:
        recorder.log("event", payload, t_ns)
        recorder.add_metadata(ABORT_METADATA, {"reason": reason, **detail})


@contextmanager
def _watched(ingest: Any) -> Iterator[Any]:
    """Watch the NatNet stream while the trial runs and tell the user on stderr, at once, when
    it falls silent and when it resumes; yields the `StreamWatch` (finished on exit)."""
    from robot_ctl.mocap.watch import StreamWatch

    watch = StreamWatch(ingest, _tell_user)
    try:
        with polled(watch.poll, WATCH_POLL_S, "mocap-watch"):
            yield watch
    finally:
        watch.finish()


def _tell_user(text: str) -> None:
    """`robotctl run: TEXT` on stderr, clearing the loop's status line on a terminal first."""
    clear = "\r\x1b[2K" if _stderr_is_a_tty() else ""
    _tell_stderr(f"{clear}robotctl run: {text}")


def _stderr_is_a_tty() -> bool:
    try:
        return os.isatty(2)
    except OSError:
        return False


def _tell_stderr(line: str) -> None:
    """One plain line on stderr, if stderr still works (the loop's terminal may be gone)."""
    with suppress(OSError):
        os.write(2, (line + "\n").encode())


def _recording_failed(recorder: Any) -> RobotCtlError:
    """The error that ends the sidecar when the recorder refused a message: nothing may be lost
    silently, so the trial stops (the file keeps everything written before)."""
    from robot_ctl.record.reader import write_failed_fix

    if recorder.error is not None:
        return DataError(
            f"the trial recorder failed writing {recorder.path}: {recorder.error}",
            write_failed_fix(recorder.path),
        )
    return DataError(
        f"the trial recorder fell behind writing {recorder.path} (its queue is full)",
        "record to a faster disk or lower --hz",
    )


def _frames(reader: FrameReader) -> Any:
    while True:
        data = os.read(0, READ_CHUNK_BYTES)
        if not data:
            return
        yield from reader.feed(data)


class MocapTail:
    """Stands between the NatNet ingest and the recorder, noting the newest frame's time, so
    that the end of the trial can wait for the frames exposed before it."""

    def __init__(self, recorder: Any) -> None:
        self.recorder = recorder
        self.newest_ns = 0
        self._arrived = time.monotonic()
        self._changed = threading.Condition()

    def log_mocap(self, payload: bytes, message: dict[str, Any], t_ns: int) -> bool:
        """`TrialRecorder.log_mocap`, noting `t_ns` (mid-exposure, monotonic ns)."""
        accepted = self.recorder.log_mocap(payload, message, t_ns)
        with self._changed:
            self.newest_ns = max(self.newest_ns, t_ns)
            self._arrived = time.monotonic()
            self._changed.notify_all()
        return bool(accepted)

    def log_raw_mocap(self, datagram: bytes, receive_ns: int, source: tuple[str, int]) -> bool:
        """`TrialRecorder.log_raw_mocap`."""
        return bool(self.recorder.log_raw_mocap(datagram, receive_ns, source))

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """`TrialRecorder.add_metadata`."""
        self.recorder.add_metadata(name, values)

    def wait_until(
        self, t_ns: int, max_s: float = MOCAP_TAIL_MAX_S, quiet_s: float = MOCAP_QUIET_S
    ) -> float:
        """Wait until a frame exposed at or after `t_ns` was recorded, no frame came for
        `quiet_s`, or `max_s` passed; returns the seconds waited."""
        start = time.monotonic()
        with self._changed:
            while self.newest_ns < t_ns:
                now = time.monotonic()
                left = min(start + max_s, self._arrived + quiet_s) - now
                if left <= 0:
                    break
                self._changed.wait(left)
        return time.monotonic() - start


def _start_recorder(spec: RecordSpec) -> TrialRecorder:
    """Create and start the trial file of `spec`. A default name another run took since the
    parent chose it (two runs started in the same second) moves on to the next free suffix;
    any other name is refused as taken (DataError), as is every other failure to create it."""
    from robot_ctl.record.writer import TrialRecorder, free_trial_name

    path = Path(spec.path)
    while True:
        recorder = TrialRecorder(path, spec.metadata, spec.attachments)
        try:
            recorder.start()
            return recorder
        except DataError as err:
            if not (spec.auto_named and isinstance(err.__cause__, FileExistsError)):
                raise
            path = free_trial_name(Path(spec.path))


def _open(spec: SidecarSpec, stack: ExitStack) -> tuple[Any, Any, Any, MocapTail | None, Any]:
    """Open the session and publisher, the recorder and the ingest the spec asks for (with the
    ingest and a recorder, the `MocapTail` between them; with --zenoh-connect, the watch on the
    link to it)."""
    publisher = recorder = ingest = tail = link = None
    if spec.telemetry is not None:
        from robot_ctl.telemetry.publisher import TelemetryPublisher
        from robot_ctl.telemetry.session import config_from_args, open_session

        t = spec.telemetry
        flags = argparse.Namespace(
            zenoh_listen=t.listen, zenoh_connect=t.connect, zenoh_config=t.config_file
        )
        config = config_from_args(flags, "robot")
        session = stack.enter_context(open_session(config))
        publisher = stack.enter_context(TelemetryPublisher(session, t.robot, t.info.encode()))
        publisher.wait_for_subscriber(SUBSCRIBER_WAIT_S)
        link = stack.enter_context(_link_watched(session, config, spec.record is not None))
    if spec.record is not None:
        recorder = _start_recorder(spec.record)
        stack.callback(recorder.close)
    if spec.mocap is not None:
        from robot_ctl.mocap.ingest import MocapIngest

        publish = publisher.publish if publisher is not None else None
        tail = MocapTail(recorder) if recorder is not None else None
        ingest = MocapIngest(spec.mocap, recorder=tail, publish=publish)
        try:
            ingest.start()
        except BaseException:
            if recorder is not None:  # the file made above holds no trial: leave none behind
                recorder.close()
                with suppress(OSError):
                    os.unlink(recorder.path)
            raise
        stack.callback(ingest.stop)
    return publisher, recorder, ingest, tail, link


@contextmanager
def _link_watched(session: Any, config: Any, recording: bool) -> Iterator[Any]:
    """Follow the link to the --zenoh-connect endpoints while the trial runs and tell the user
    on stderr, at once, when live telemetry loses its route and when it is back; yields the
    `LinkWatch` (None without a connect endpoint)."""
    from robot_ctl.telemetry.link import UNREACHED_AFTER_S, LinkWatch
    from robot_ctl.telemetry.session import endpoints, has_credentials, unreachable_reason

    connect = endpoints(config, "connect")
    if not connect:
        yield None
        return
    watch = LinkWatch(session, connect, listening=bool(endpoints(config, "listen")))
    where = ", ".join(connect)
    # A run that also listens still reaches the monitors connected to it directly.
    reaches = (
        f"no monitor through {where} (those on this run's --zenoh-listen endpoint still get it)"
        if watch.listening
        else "no monitor"
    )
    kept = (
        "the trial file still records everything"
        if recording
        else "nothing of it is recorded without --record"
    )

    def poll() -> None:
        event = watch.poll()
        if event == "unreached":
            reason = unreachable_reason(connect, has_credentials(config), open_failed=False)
            _tell_user(
                f"warning: not connected to {where} after {UNREACHED_AFTER_S:g} s ({reason}):"
                f" live telemetry reaches {reaches}; still trying ({kept})"
            )
        elif event == "lost":
            _tell_user(
                f"warning: lost the zenoh connection to {where}: live telemetry reaches "
                f"{reaches} until it is back; zenoh retries by itself ({kept})"
            )
        elif event == "back":
            _tell_user(
                f"connected again to {where} after {watch.last_outage_s:.1f} s: live "
                f"telemetry flows through it again (what was sent meanwhile did not)"
            )

    with polled(poll, LINK_POLL_S, "zenoh-link-watch"):
        yield watch


def _error(code: ExitCode, message: str, fix: str) -> dict[str, Any]:
    return {"code": int(code), "message": message, "fix": fix}
