"""`robotctl run --sim` when the world's child process dies mid-trial (the OOM killer, a crash):
the trial stops safely with exit 8 and says so, as for a dead recorder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from children import RUN_60_S, run_killing_child
from mcap.reader import make_reader

from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from robot_ctl.record.info import trial_info


def test_a_killed_world_stops_the_trial_with_exit_8_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err, world = run_killing_child(
        [*RUN_60_S, "--record", str(tmp_path)], b"spawn_main", after_s=4.0
    )
    assert code == ExitCode.DATA, out + err
    assert f"the simulated world (pid {world}) ended mid-run (killed by SIGKILL" in out + err
    assert "the simulated OptiTrack sends nothing (exit 8)" in out + err
    assert "Traceback" not in err, err  # no thread's traceback, one explanation
    assert "completed" not in out, out
    assert "Motive" not in err, err  # the simulated stream stopped, not Motive's
    (trial,) = tmp_path.glob("*_body45_n4.mcap")
    with trial.open("rb") as f:  # the trial file, closed properly, holds the fault event
        events = [
            json.loads(message.data)
            for _, channel, message in make_reader(f).iter_messages(topics=["/event"])
        ]
    (fault,) = [e for e in events if e["kind"] == "fault"]
    assert "ended mid-run" in fault["reason"], fault
    assert events[-1]["kind"] == "stop", events
    # info had called it "finished normally" and left the stop out (review29B 3).
    info = trial_info(trial)["stop"]
    assert info["exit_code"] == ExitCode.DATA and "ended mid-run" in info["reason"], info
    assert info["torque_off"] is True
    assert main(["info", str(trial)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{trial}: file finished, but the trial stopped with exit 8", lines[0]
    assert lines[2].startswith("  trial: the simulated world (pid ") and lines[2].endswith(
        "(exit 8); torque off"
    ), lines[:4]
