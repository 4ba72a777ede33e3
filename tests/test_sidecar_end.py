"""How the sidecar ends a trial file: a controller that vanished (SIGKILL) or failed mid-trial is
recorded as such, without a traceback; mocap frames exposed up to the last message are waited for.

Every test runs the real `python -m robot_ctl.sidecar` child and reads the real MCAP file back.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ports import free_udp_port

from robot_ctl import messages
from robot_ctl.errors import ExitCode
from robot_ctl.mocap.ingest import MocapTarget
from robot_ctl.record.info import format_info, trial_info
from robot_ctl.record.reader import open_trial
from robot_ctl.sidecar import RecordSpec, SidecarLink, SidecarSpec
from robot_ctl.sidecar.framing import frame, spec_frame
from robot_ctl.sidecar.process import (
    ABORT_METADATA,
    FAILED_IN_TRIAL,
    VANISHED,
    VANISHED_IN_TRIAL,
)
from sim_backend.natnet_server import SimNatNetServer


def event(kind: str, reason: str, t_ns: int) -> bytes:
    return messages.encode("event", {"kind": kind, "reason": reason, "detail": {}}, t_ns)


def cmd(k: int, t_ns: int) -> bytes:
    return messages.encode("cmd", {"tick": k, "mode": "gait"}, t_ns)


def events(path: Path) -> list[dict]:
    with open_trial(path) as trial:
        return [json.loads(m.payload) for m in trial.iter_messages(["/event"])]


def metadata(path: Path) -> dict[str, dict[str, str]]:
    with open_trial(path) as trial:
        return trial.metadata()


def start_sidecar() -> subprocess.Popen[bytes]:
    """`python -m robot_ctl.sidecar` with its stream, status and stderr all piped to the test."""
    return subprocess.Popen(
        [sys.executable, "-m", "robot_ctl.sidecar"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def spec_for(path: Path, bus: str = "sim") -> SidecarSpec:
    return SidecarSpec(record=RecordSpec(str(path), {"test": "sidecar end"}), bus=bus)


def _killed_controller(spec: SidecarSpec) -> tuple[int, str, int]:
    """The controller's side as a SIGKILL leaves it: the status pipe's reader is gone, the
    stream stops mid-frame without the end frame. (exit code, stderr, t0 ns of the trial)."""
    proc = start_sidecar()
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    try:
        proc.stdin.write(spec_frame(spec.to_json()))
        proc.stdin.flush()
        assert b'"ready"' in proc.stdout.readline()
        proc.stdout.close()  # the controller is gone: nobody reads the status any more
        t0 = time.monotonic_ns()
        proc.stdin.write(frame("event", event("start", "trial start", t0), t0))
        for k in range(100):
            t_ns = t0 + k * 5_000_000
            proc.stdin.write(frame("cmd", cmd(k, t_ns), t_ns))
        last = frame("cmd", cmd(100, t0 + 100 * 5_000_000), t0 + 100 * 5_000_000)
        proc.stdin.write(last[:20])  # cut mid-frame, as a kill may leave it
        proc.stdin.close()
        code = proc.wait(timeout=30)
        stderr = proc.stderr.read().decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    return code, stderr, t0


def test_a_killed_controller_leaves_one_plain_line_and_a_file_that_says_so(tmp_path: Path) -> None:
    """The sidecar prints no traceback, its line on stderr, and closes the file with a
    `fault` event and a `trial_abort` record."""
    path = tmp_path / "t.mcap"
    code, stderr, t0 = _killed_controller(spec_for(path, "/dev/ttyUSB0"))
    assert "Traceback" not in stderr and "Error" not in stderr, stderr
    assert stderr.strip().splitlines() == [
        f"robotctl sidecar: {VANISHED_IN_TRIAL}; the trial file {path} is closed",
        # Nothing switched the real servos off (review29B 2): the user must know.
        "  warning: the servos on /dev/ttyUSB0 may still hold torque at their last goal "
        "(nothing switched it off): switch the robot's servo power off before touching it",
    ]
    assert code == 0
    kinds = [(e["kind"], e["reason"]) for e in events(path)]
    assert kinds == [("start", "trial start"), ("fault", VANISHED_IN_TRIAL)]
    fault = events(path)[-1]
    assert fault["detail"]["source"] == "sidecar"
    assert fault["detail"]["truncated_bytes"] == 20
    assert fault["t_ns"] >= t0 + 99 * 5_000_000
    abort = metadata(path)[ABORT_METADATA]
    assert abort["reason"] == VANISHED_IN_TRIAL
    info = trial_info(path)
    first_line = format_info(info).splitlines()[0]  # `robotctl info` says so first
    assert "the trial did not end normally" in first_line and VANISHED_IN_TRIAL in first_line
    assert info["topics"]["/cmd"]["count"] == 100
    # Recovered (as users do after a killed run), it still says so (audit19_trials 2).
    from robot_ctl.record.recover import recover_trial

    recover_trial(path, tmp_path / "fixed.mcap")
    first_line = format_info(trial_info(tmp_path / "fixed.mcap")).splitlines()[0]
    assert "from a complete file (nothing was lost)" in first_line, first_line
    assert "the trial did not end normally" in first_line and VANISHED_IN_TRIAL in first_line


@pytest.mark.parametrize(
    ("bus", "warned"),
    [("sim", None), (None, "  warning: if it drove a robot, its servos may still hold torque")],
)
def test_the_torque_warning_of_a_killed_controller_goes_by_its_bus(
    tmp_path: Path, bus: str | None, warned: str | None
) -> None:
    """review29Q 2: the warning went by the recording's metadata, so `run --sim` with
    telemetry but no trial file warned of servos holding torque."""
    code, stderr, _ = _killed_controller(SidecarSpec(record=None, bus=bus))
    lines = stderr.strip().splitlines()
    assert code == 0 and lines[0] == f"robotctl sidecar: {VANISHED_IN_TRIAL}", stderr
    if warned is None:
        assert len(lines) == 1, stderr
    else:
        assert lines[1].startswith(warned), stderr


def test_a_stream_ended_without_the_end_frame_before_any_trial_says_the_controller_vanished(
    tmp_path: Path,
) -> None:
    path = tmp_path / "t.mcap"
    proc = start_sidecar()
    out, err = proc.communicate(spec_frame(spec_for(path).to_json()), timeout=30)
    assert proc.returncode == 0, err
    summary = json.loads(out.decode().splitlines()[-1])["summary"]
    assert summary["abort_reason"] == VANISHED
    assert b"Traceback" not in err and err == b"", err  # the status pipe worked: no stderr line
    assert [(e["kind"], e["reason"]) for e in events(path)] == [("fault", VANISHED)]


def test_a_trial_closed_after_its_stop_event_is_a_normal_finish(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    t0 = time.monotonic_ns()
    with SidecarLink(spec_for(path)) as link:
        link.send("event", event("start", "trial start", t0), t0)
        for k in range(20):
            link.send("cmd", cmd(k, t0 + k), t0 + k)
        link.send("event", event("stop", "completed", t0 + 100), t0 + 100)
    assert link.summary is not None and "abort_reason" not in link.summary
    assert [e["kind"] for e in events(path)] == ["start", "stop"]
    assert ABORT_METADATA not in metadata(path)


def test_a_link_closed_without_any_trial_is_no_abort(tmp_path: Path) -> None:
    """E.g. `run` refused the servos on the bus after opening the recording: nothing began."""
    path = tmp_path / "t.mcap"
    with SidecarLink(spec_for(path)):
        pass
    assert events(path) == []
    assert ABORT_METADATA not in metadata(path)


def test_a_controller_that_closed_mid_trial_without_stop_is_recorded_as_failed(
    tmp_path: Path,
) -> None:
    """The controller raised out of its trial (a bug) but its link still closed the stream."""
    path = tmp_path / "t.mcap"
    t0 = time.monotonic_ns()
    with SidecarLink(spec_for(path)) as link:
        link.send("event", event("start", "trial start", t0), t0)
        link.send("cmd", cmd(0, t0 + 1), t0 + 1)
    assert link.summary is not None and link.summary["abort_reason"] == FAILED_IN_TRIAL
    assert [(e["kind"], e["reason"]) for e in events(path)][-1] == ("fault", FAILED_IN_TRIAL)
    assert metadata(path)[ABORT_METADATA]["reason"] == FAILED_IN_TRIAL


def record_late_frames(
    path: Path, latency_s: float, trial_s: float
) -> tuple[SidecarLink, int, float]:
    """A trial of `trial_s` s recorded by the sidecar from a simulated OptiTrack whose frames
    leave `latency_s` after their exposure; (the closed link, the stop's t_ns, the seconds its
    close took)."""
    data_port = free_udp_port()
    server = SimNatNetServer(
        lambda t: np.zeros((3, 3)) + t, fps=120, command_port=0, data_port=data_port,
        exposure_latency_s=latency_s,
    )  # fmt: skip
    with server:
        target = MocapTarget("127.0.0.1", server.command_port, data_port)
        spec = SidecarSpec(record=RecordSpec(str(path), {"test": "late"}), mocap=target)
        with SidecarLink(spec) as link:
            t0 = time.monotonic_ns()
            link.send("event", event("start", "trial start", t0), t0)
            time.sleep(trial_s)
            t_stop = time.monotonic_ns()
            link.send("event", event("stop", "completed", t_stop), t_stop)
            closing = time.monotonic()
        waited = time.monotonic() - closing
    return link, t_stop, waited


def test_the_recording_waits_for_mocap_frames_exposed_before_the_stop(tmp_path: Path) -> None:
    """Frames reach the ingest a latency after their exposure (here 0.3 s): the sidecar keeps
    recording after the stream ended until a frame exposed at or after the last message came."""
    path = tmp_path / "t.mcap"
    link, t_stop, waited = record_late_frames(path, latency_s=0.3, trial_s=1.0)
    assert link.summary is not None
    assert 0.2 < link.summary["mocap"]["tail_wait_s"] < 1.5, link.summary
    assert waited > 0.2
    with open_trial(path) as trial:
        times = [m.log_time_ns for m in trial.iter_messages(["/mocap"])]
    assert times and max(times) >= t_stop, f"last frame {(max(times) - t_stop) / 1e6:.1f} ms"


@pytest.mark.slow
def test_sigkill_of_robotctl_run_leaves_no_traceback_and_info_tells(tmp_path: Path) -> None:
    """The audit's case: `robotctl run --sim --record` SIGKILLed mid-trial."""
    stderr_path = tmp_path / "stderr.txt"
    with open(stderr_path, "wb") as stderr:
        run = subprocess.Popen(
            [
                sys.executable, "-m", "robot_ctl.cli", "run", "--sim", "--gait", "body60",
                "--modules", "4", "--hz", "50", "--duration", "20", "--no-telemetry",
                "--record", str(tmp_path),
            ],
            stdout=subprocess.PIPE,
            stderr=stderr,
        )  # fmt: skip
    assert run.stdout is not None
    children: list[int] = []
    deadline = time.monotonic() + 30
    while not list(tmp_path.glob("*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)  # into the trial
    for tid in os.listdir(f"/proc/{run.pid}/task"):
        children += [
            int(c) for c in Path(f"/proc/{run.pid}/task/{tid}/children").read_text().split()
        ]
    os.kill(run.pid, signal.SIGKILL)
    run.wait()
    run.stdout.close()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(_alive(pid) for pid in children):
        time.sleep(0.1)
    for pid in children:  # the sidecar and the simulated world should have ended by themselves
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
            pytest.fail(f"process {pid} of the killed run did not end")
    text = stderr_path.read_text()
    assert "Traceback" not in text, text
    (trial,) = tmp_path.glob("*.mcap")
    assert text.strip().splitlines()[-1] == (
        f"robotctl sidecar: {VANISHED_IN_TRIAL}; the trial file {trial} is closed"
    )
    info = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", "info", str(trial)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert info.returncode == ExitCode.OK, info.stderr
    assert VANISHED_IN_TRIAL in info.stdout, info.stdout
    assert [e["kind"] for e in events(trial)] == ["start", "fault"]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def test_messages_dropped_once_the_sidecar_fell_behind_are_counted_in_the_trial_file(
    tmp_path: Path,
) -> None:
    """review25C: when the sidecar falls too far behind (stopped here with SIGSTOP, as a starved
    host does), the loop drops what comes after (the ramp to rest and the stop event among
    them). `run` printed that count; the file said only that the trial did not end normally."""
    from robot_ctl.sidecar.link import SidecarGone

    path = tmp_path / "behind.mcap"
    link = SidecarLink(
        SidecarSpec(record=RecordSpec(str(path), {"gait": "body30"}, {})),
        max_pending_bytes=1 << 20,
    ).start()
    pid = link._proc.pid  # type: ignore[union-attr]

    def cmd(i: int, mode: str) -> None:
        body = {"tick": i, "mode": mode, "goal_rad": [0.1234567] * 100}
        link.send("cmd", messages.encode("cmd", body), time.monotonic_ns())

    link.send("event", event("start", "start", time.monotonic_ns()), time.monotonic_ns())
    os.kill(pid, signal.SIGSTOP)
    try:
        with pytest.raises(SidecarGone):
            for i in range(100_000):
                cmd(i, "gait")
        for i in range(50):  # the ramp to rest, which the loop still commands
            cmd(i, "ramp_out")
        link.send("event", event("stop", "done", time.monotonic_ns()), time.monotonic_ns())
    finally:
        os.kill(pid, signal.SIGCONT)
        link.close()
    assert link.lost == 51
    info = trial_info(path)
    assert info["abort"]["lost_messages"] == "51"
    assert "51 later messages of the trial (its stop among them) were dropped" in format_info(info)


@pytest.mark.slow
def test_mocap_frames_too_late_for_the_file_are_said_in_the_summary(tmp_path: Path) -> None:
    """review25E: a simulated world 6.5 s behind sent its last frames after the file closed; the
    recording's mocap ended 5 s before the trial and nothing said so (the stream was not
    silent: frames kept arriving, only late). Here frames come 4.5 s after their exposure and
    the tail waits at most 3 s."""
    link, _, _ = record_late_frames(tmp_path / "t.mcap", latency_s=4.5, trial_s=0.5)
    assert link.summary is not None
    mocap = link.summary["mocap"]
    assert "silent_at_end_s" not in mocap and 1.0 < mocap["recorded_short_s"] < 2.5, mocap


def test_run_warns_when_the_files_mocap_ends_before_the_trial(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from types import SimpleNamespace

    from robot_ctl.cli.run import _print_sidecar_problems

    link = SimpleNamespace(gone=None, lost=0, summary={"mocap": {"recorded_short_s": 5.3}})
    _print_sidecar_problems(link, recording=True, simulated=True)  # type: ignore[arg-type]
    err = capsys.readouterr().err
    assert "the trial file's mocap ends 5.3 s before the trial" in err
    assert "the simulated world fell behind" in err and "fix: rerun on a quieter machine" in err
