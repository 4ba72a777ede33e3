"""Audit of the trial-file commands (`info`, `recover`, `replay`, `analyze`) on bad input: a clean
error and exit code, checked before any work or network, and never a recorded file changed."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from ports import free_port

from robot_ctl import messages
from robot_ctl.analysis import analyze_trial, load_trial
from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from robot_ctl.record import TrialRecorder
from robot_ctl.record.info import format_info, trial_info
from robot_ctl.record.recover import recover_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

T0 = 5_000_000_000_000
# No zenoh session may be needed for a refusal; if one were opened it must not clash.
NO_CLASH = ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _small_trial(path: Path, *, robot: str | None = "n4", messages_s: float = 0.05) -> Path:
    """A finished trial from the project's writer: cmd at 200 Hz for `messages_s` seconds."""
    meta = {"gait": "body60"} if robot is None else {"gait": "body60", "robot": robot}
    with TrialRecorder(path, meta, fsync=False) as rec:
        for tick in range(int(messages_s * 200)):
            t = T0 + tick * 5_000_000
            body = {"tick": tick, "phase": 0.0, "cycle": 0.0, "ids": [1], "goal_rad": [0.0]}
            rec.log("cmd", messages.encode("cmd", body, t), t)
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3-cycle body60 trial that analyses cleanly."""
    path = tmp_path_factory.mktemp("synthetic") / "body60.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60"))
    return path


def test_analyze_csv_never_writes_over_a_trial_file(
    tmp_path: Path, synthetic: Path, capsys: pytest.CaptureFixture
) -> None:
    other = _small_trial(tmp_path / "other.mcap")
    before = {p: _sha(p) for p in (synthetic, other)}
    new_mcap_name = tmp_path / "table.mcap"  # the next `analyze DIR/*.mcap` would read it
    for target in (synthetic, other, tmp_path / ".." / tmp_path.name / "other.mcap", new_mcap_name):
        code, out, err = _run(["analyze", str(synthetic), "--table", "--csv", str(target)], capsys)
        assert code == ExitCode.USAGE
        assert "a trial file" in err and "fix:" in err and len(err.splitlines()) == 2
        assert out == ""  # refused before anything was analysed or printed
    assert {p: _sha(p) for p in before} == before
    assert not new_mcap_name.exists()


def test_analyze_out_that_is_a_file_is_refused_before_the_analysis(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    trial = _small_trial(tmp_path / "t.mcap")
    before = _sha(trial)
    code, out, err = _run(["analyze", str(trial), "--out", str(trial)], capsys)
    assert code == ExitCode.USAGE and "is a file, not a directory" in err and out == ""
    assert _sha(trial) == before


def test_analyze_max_gap_inf_is_refused_with_the_right_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    trial = _small_trial(tmp_path / "t.mcap")
    code, _, err = _run(["analyze", str(trial), "--max-gap-ms", "inf"], capsys)
    assert code == ExitCode.USAGE and "must be a finite number > 0" in err


@pytest.mark.parametrize("wait", ["-1", "nan", "inf"])
def test_replay_refuses_a_wait_that_is_negative_or_not_finite(tmp_path: Path, wait: str) -> None:
    trial = _small_trial(tmp_path / "t.mcap")
    argv = ["replay", str(trial), "--rate", "max", "--wait-subscriber", wait, *NO_CLASH]
    # A process with a timeout: `inf` used to wait for a subscriber for ever.
    done = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", *argv], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == ExitCode.USAGE, done.stderr
    assert "--wait-subscriber" in done.stderr and "fix:" in done.stderr
    assert "Traceback" not in done.stderr and "replaying" not in done.stderr
    assert done.stdout == ""


def test_replay_of_a_trial_without_messages_is_refused_with_exit_8(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    trial = _small_trial(tmp_path / "empty_trial.mcap", messages_s=0.0)
    before = _sha(trial)
    code, out, err = _run(["replay", str(trial), "--rate", "max", *NO_CLASH], capsys)
    assert code == ExitCode.DATA and "nothing to replay" in err and str(trial) in err
    assert out == "" and "replaying" not in err  # refused before any network was opened
    assert _sha(trial) == before


def test_replay_errors_about_the_robot_name_name_the_file_before_any_network(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    trial = _small_trial(tmp_path / "anon.mcap", robot=None)
    code, _, err = _run(["replay", str(trial), "--rate", "max", *NO_CLASH], capsys)
    assert code == ExitCode.DATA and f"{trial}: the trial file names no robot" in err
    assert "replaying" not in err and len(err.splitlines()) == 2
    argv = ["replay", str(trial), "--robot", "a/b", "--rate", "max", *NO_CLASH]
    code, _, err = _run(argv, capsys)  # a bad flag, not a bad file
    assert code == ExitCode.USAGE and "--robot 'a/b' cannot be used in a zenoh key" in err
    argv = ["replay", str(trial), "--robot", "n4", "--topics", "/nope", *NO_CLASH]
    code, _, err = _run(argv, capsys)
    assert code == ExitCode.USAGE and "not in this trial" in err and "replaying" not in err


def test_a_recovered_copy_of_a_complete_trial_is_not_called_a_crash(
    tmp_path: Path, synthetic: Path
) -> None:
    copy = tmp_path / "copy.mcap"
    recover_trial(synthetic, copy)
    assert "nothing was lost" in format_info(trial_info(copy)).splitlines()[0]
    trial = load_trial(copy)
    assert not any("crash" in note for note in trial.notes)
    excluded = analyze_trial(trial).to_dict()["excluded"]
    assert not any(item["what"] == "end of the recording" for item in excluded)
    # A copy of a file rebuilt from a cut recording still says the recording was cut.
    data = synthetic.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    recover_trial(cut, tmp_path / "cut.recovered.mcap")
    again = recover_trial(tmp_path / "cut.recovered.mcap", tmp_path / "again.mcap")
    assert again.source_was_complete and not again.recording_complete
    assert "did not finish" in format_info(trial_info(tmp_path / "again.mcap")).splitlines()[0]
    assert load_trial(tmp_path / "again.mcap").cut_by_crash


def test_a_cycle_without_any_mocap_pose_has_no_heading(tmp_path: Path) -> None:
    path = tmp_path / "gap.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", gaps=((1.9, 4.1),)))
    rows = analyze_trial(path).to_dict()["per_cycle"]
    blind = [row for row in rows if row["mocap_coverage"] == 0.0]
    assert blind, rows
    assert all(row["heading_deg"] is None and not row["valid"] for row in blind)
    assert all(row["heading_deg"] is not None for row in rows if row["valid"])


def test_recover_json_reports_whether_the_recording_is_complete(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    trial = _small_trial(tmp_path / "t.mcap")
    code, out, _ = _run(["recover", str(trial), str(tmp_path / "r.mcap"), "--json"], capsys)
    assert code == ExitCode.OK and json.loads(out)["recording_complete"] is True


def test_replay_rate_far_below_real_time_is_refused_as_a_typo() -> None:
    from robot_ctl.errors import UsageError
    from robot_ctl.record.replay import MIN_RATE, parse_rate

    assert parse_rate("0.01") == MIN_RATE
    with pytest.raises(UsageError) as refused:
        parse_rate("1e-9")
    assert "--rate 1e-9" in str(refused.value) and "at least 0.01" in refused.value.fix


def test_analyze_with_an_invalid_robot_config_is_a_config_error(
    tmp_path: Path, synthetic: Path, capsys: pytest.CaptureFixture
) -> None:
    """Exit 3, as the README's table and `run` with the same file say, not 2."""
    robot = tmp_path / "robot.yaml"
    robot.write_text("name: x\n")
    code, _out, err = _run(["analyze", str(synthetic), "--robot", str(robot)], capsys)
    assert code == ExitCode.CONFIG and f"--robot {robot}:" in err and "fix:" in err, err


def test_a_log_time_near_2_to_the_63_is_a_bad_file_for_replay_and_analyze(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """A corrupt or foreign log time once crashed replay (time.sleep) and analyze (int64)."""
    from mcap.writer import Writer

    path = tmp_path / "far.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.add_metadata("trial", {"gait": "body60", "robot": "n4"})
        schema = writer.register_schema("robotctl.cmd/1", "jsonschema", b"{}")
        channel = writer.register_channel("/cmd", "json", schema)
        for log_time in (T0, 2**63 + 5):
            body = {"tick": 0, "phase": 0.0, "cycle": 0.0, "ids": [1], "goal_rad": [0.0]}
            payload = messages.encode("cmd", body, T0)
            writer.add_message(channel, log_time=log_time, data=payload, publish_time=log_time)
        writer.finish()
    code, _out, err = _run(["replay", str(path), "--rate", "max", *NO_CLASH], capsys)
    assert code == ExitCode.DATA and "a log time is corrupt" in err, err
    code, _out, err = _run(["analyze", str(path)], capsys)
    assert code == ExitCode.DATA and "fix:" in err, err
