"""The sidecar itself: reads frames from stdin, publishes and records them; status on stdout.

Status lines (JSON, one per line): `{"ready": {...}}` once everything is open, or
`{"error": {"code", "message", "fix"}}`; `{"summary": {...}}` after the stream ended and every
file and session is closed. Ctrl-C and SIGTERM are ignored: the loop's process decides when the
trial ends, and the end of the stream (the loop closed it, or died) is what stops the sidecar,
so the recording is always closed properly. It keeps off the control loop's CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import traceback
from collections import Counter
from contextlib import ExitStack
from typing import IO, Any

from robot_ctl.control.realtime import keep_off_loop_cpu
from robot_ctl.errors import DataError, ExitCode, RobotCtlError
from robot_ctl.sidecar.framing import CODE_KINDS, SPEC_CODE, FrameReader
from robot_ctl.sidecar.spec import SidecarSpec

READ_CHUNK_BYTES = 1024 * 1024


def main() -> int:
    """Run the sidecar on stdin/stdout; returns its exit code."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    keep_off_loop_cpu()  # before zenoh and the recorder start their threads, which inherit it
    status = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    os.dup2(2, 1)  # anything else printed goes to stderr, not into the status stream
    sys.stdout = sys.stderr
    try:
        return _serve(status)
    except RobotCtlError as err:
        _say(status, {"error": _error(err.exit_code, err.message, err.fix)})
        return int(err.exit_code)
    except Exception as err:
        traceback.print_exc()
        _say(status, {"error": _error(ExitCode.INTERNAL, f"sidecar failed: {err!r}", "")})
        return int(ExitCode.INTERNAL)


def _serve(status: IO[str]) -> int:
    reader = FrameReader()
    frames = _frames(reader)
    first = next(frames, None)
    if first is None or first[0] != SPEC_CODE:
        raise RobotCtlError("the sidecar's stream did not start with its spec", "")
    spec = SidecarSpec.from_json(first[2])
    counts: Counter[str] = Counter()
    with ExitStack() as stack:
        publisher, recorder, ingest = _open(spec, stack)
        _say(status, {"ready": {"pid": os.getpid()}})
        publish = publisher.publish if publisher is not None else None
        log = recorder.log if recorder is not None else None
        for code, t_ns, payload in frames:
            kind = CODE_KINDS[code]
            counts[kind] += 1
            if publish is not None:
                publish(kind, payload)
            if log is not None and not log(kind, payload, t_ns):
                raise _recording_failed(recorder)
    summary: dict[str, Any] = {"messages": dict(counts)}
    if reader.pending_bytes:
        summary["truncated_bytes"] = reader.pending_bytes
    if publisher is not None:
        summary["telemetry"] = {"published": publisher.published, "dropped": publisher.dropped}
    if recorder is not None:
        summary["record"] = {
            "path": str(recorder.path),
            "written": recorder.written,
            "dropped": recorder.dropped,
        }
    if ingest is not None:
        summary["mocap"] = ingest.stats_message()
    _say(status, {"summary": summary})
    return 0


def _recording_failed(recorder: Any) -> RobotCtlError:
    """The error that ends the sidecar when the recorder refused a message: nothing may be lost
    silently, so the trial stops (the file keeps everything written before)."""
    fix = (
        "free disk space or record to another disk; the trial file holds everything before "
        f"the failure (check it with `robotctl info {recorder.path}`)"
    )
    if recorder.error is not None:
        return DataError(
            f"the trial recorder failed writing {recorder.path}: {recorder.error}", fix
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


def _open(spec: SidecarSpec, stack: ExitStack) -> tuple[Any, Any, Any]:
    """Open the session and publisher, the recorder and the ingest the spec asks for."""
    publisher = recorder = ingest = None
    if spec.telemetry is not None:
        from robot_ctl.telemetry.publisher import TelemetryPublisher
        from robot_ctl.telemetry.session import config_from_args, open_session

        t = spec.telemetry
        flags = argparse.Namespace(
            zenoh_listen=t.listen, zenoh_connect=t.connect, zenoh_config=t.config_file
        )
        session = stack.enter_context(open_session(config_from_args(flags, "robot")))
        publisher = stack.enter_context(TelemetryPublisher(session, t.robot, t.info.encode()))
    if spec.record is not None:
        from robot_ctl.record.writer import TrialRecorder

        r = spec.record
        recorder = TrialRecorder(r.path, r.metadata, r.attachments)
        recorder.start()
        stack.callback(recorder.close)
    if spec.mocap is not None:
        from robot_ctl.mocap.ingest import MocapIngest

        publish = publisher.publish if publisher is not None else None
        ingest = MocapIngest(spec.mocap, recorder=recorder, publish=publish)
        ingest.start()
        stack.callback(ingest.stop)
    return publisher, recorder, ingest


def _error(code: ExitCode, message: str, fix: str) -> dict[str, Any]:
    return {"code": int(code), "message": message, "fix": fix}


def _say(status: IO[str], message: dict[str, Any]) -> None:
    status.write(json.dumps(message) + "\n")
