"""Recording integrity ("nothing recorded is ever lost", review23e), against the real parts:
the real `python -m robot_ctl.sidecar` child, real MCAP files, `robotctl run --sim`."""

from __future__ import annotations

import resource
import signal
import subprocess
import sys
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from children import child_of

from robot_ctl import messages
from robot_ctl.cli.run import unfinished_recording_fails
from robot_ctl.control.trial import TrialResult
from robot_ctl.errors import DataError, ExitCode
from robot_ctl.record.reader import open_trial
from robot_ctl.record.writer import TrialRecorder
from robot_ctl.sidecar import RecordSpec, SidecarLink, SidecarSpec


def _event(kind: str, t_ns: int) -> bytes:
    return messages.encode("event", {"kind": kind, "reason": "", "detail": {}}, t_ns)


def test_a_trial_file_whose_close_fails_is_not_reported_as_recorded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk fills at the trial's end (the last chunk, trial_end, summary, footer): the file
    has no footer, so the sidecar's summary must not say that it recorded it. `robotctl run`
    takes "record" in the summary for "the trial file is closed" (closed=True): it prints
    "trial recorded to FILE" and exits 0 for a file every reader refuses."""
    path = tmp_path / "t.mcap"
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")  # its writes are limited: children.py
    link = SidecarLink(SidecarSpec(record=RecordSpec(str(path), {"gait": "x"}))).start()
    try:
        head = path.stat().st_size  # header, metadata, attachments: flushed before `ready`
        # As a disk with 200 bytes left: the writes at the close fail (EFBIG; ENOSPC alike).
        limit = head + 200
        resource.prlimit(link.ready["ready"]["pid"], resource.RLIMIT_FSIZE, (limit, limit))
        t0 = time.monotonic_ns()
        link.send("event", _event("start", t0), t0)
        for k in range(50):  # well inside the first 0.5 s: all in the chunk written at close
            t = time.monotonic_ns()
            link.send("cmd", messages.encode("cmd", {"tick": k, "pad": f"{k:040d}" * 3}, t), t)
        t = time.monotonic_ns()
        link.send("event", _event("stop", t), t)
    finally:
        summary = link.close()
    with pytest.raises(DataError, match="no valid footer"):
        open_trial(path).close()
    # robotctl run takes a summary with "record" for a closed trial file (run_command:
    # closed = "record" in summary) and then prints "trial recorded to FILE", exit 0.
    record = (summary or {}).get("record")
    closed = record is not None and not record.get("error")
    result = unfinished_recording_fails(
        TrialResult(exit_code=ExitCode.OK, reason="completed"), recording=True, closed=closed
    )
    assert result.exit_code is ExitCode.DATA, (
        f"a trial file without a footer is reported closed (summary {summary}): "
        "`robotctl run` says 'trial recorded to' and exits 0"
    )


def _a_finished_trial_file(path: Path) -> bytes:
    with TrialRecorder(path, {"gait": "other", "robot": "other-run"}, fsync=False) as rec:
        t = time.monotonic_ns()
        rec.log("cmd", messages.encode("cmd", {"tick": 0}, t), t)
    return path.read_bytes()


def test_a_run_whose_trial_name_is_taken_meanwhile_removes_no_one_elses_file(
    tmp_path: Path,
) -> None:
    """Two runs started together (two robots, two terminals) into one --record DIR pick one
    name in one second: the name is chosen before the world and the sidecar start, the file
    created (exclusively) by the sidecar a second later. The run that finds the name taken is
    refused, and on its way out it unlinks record.path, which is the other run's trial file.
    Here the other run's file appears in that window (a finished trial's bytes under every
    name this run could have chosen); every one must still be there afterwards."""
    out = tmp_path / "trials"
    out.mkdir()
    blob = _a_finished_trial_file(tmp_path / "other.mcap")
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body45",
            "--modules", "4", "--hz", "100", "--duration", "0.5", "--no-telemetry",
            "--record", str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20
        # Its first child (the world) starts after the name was chosen, before the sidecar.
        while child_of(proc.pid, b"python") is None and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.002)
        now = datetime.now(UTC)
        others = [
            out / f"{now - timedelta(seconds=s):%Y%m%dT%H%M%SZ}_body45_n4.mcap" for s in range(3)
        ]
        for other in others:
            if not other.exists():
                other.write_bytes(blob)
        # Until it gave up, or (once it takes a name of its own) its trial started: then Ctrl-C
        # twice ends it at once (no ramp to rest), so that the test stays short either way.
        deadline = time.monotonic() + 20
        while proc.poll() is None and time.monotonic() < deadline:
            if set(out.glob("*.mcap")) - set(others):
                proc.send_signal(signal.SIGINT)
                time.sleep(0.3)
                proc.send_signal(signal.SIGINT)
                break
            time.sleep(0.01)
        _out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    missing = [p.name for p in others if not p.exists() or p.read_bytes() != blob]
    assert not missing, (
        f"robotctl run (exit {proc.returncode}) deleted another run's trial file {missing}: "
        f"{err.strip()[-600:]}"
    )
    # The run went on under the next free name (README: "a `_2`, `_3`, … suffix if the name is
    # taken"), not refused as "already exists".
    assert "already exists" not in err, err
    assert len(set(out.glob("*.mcap")) - set(others)) == 1, sorted(out.glob("*.mcap"))


def test_a_stream_closed_whole_is_not_recorded_as_truncated(tmp_path: Path) -> None:
    """The controller closed the stream with its end frame after a trial start without a stop
    (it failed): every frame arrived whole, yet the `fault` event and `trial_abort` record say
    `truncated_bytes` (the bytes of the last read, still held by FrameReader because the
    sidecar broke out of `feed()` at the end frame), as if the stream had been cut mid-frame."""
    path = tmp_path / "t.mcap"
    t0 = time.monotonic_ns()
    with SidecarLink(SidecarSpec(record=RecordSpec(str(path), {"gait": "x"}))) as link:
        link.send("event", _event("start", t0), t0)
        link.send("cmd", messages.encode("cmd", {"tick": 0}, t0 + 1), t0 + 1)
    with open_trial(path) as trial:
        abort = trial.metadata()["trial_abort"]
    assert link.summary is not None
    assert "truncated_bytes" not in abort and "truncated_bytes" not in link.summary, (
        abort,
        link.summary,
    )
