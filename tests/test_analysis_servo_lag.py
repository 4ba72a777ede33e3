"""The servos' lag behind their commands in the analysis (audit22 W1, M2, C1 and W2's stance
timing), on trials of the simulated world: `sim_backend.world.simulate_trial` drives the AX-12A
models and the world as `run --sim` does, and the trial file is written here from it as `run
--sim --record` writes one (a command per tick, 360 FPS module markers, the `/state` readback
at the rate asked), so the world's own history is the truth.

- W1: at 1000 Hz `run` reads one servo per 100 ms, the analysis falls back to the commanded
  joints, and the lateral fraction read 0.78 against a true 0.915 (body60, 6 modules, 1 Hz).
- W2: with the measured lift, touchdown was the first command tick past it (+3.0 ms) and
  lift-off the last one before it (−2.6 ms).
- M2: `servo_tracking.lag_ms` searched the body joints only: 0.0 for a leg gait.
- C1: `--feet markers` on a trial without foot markers was exit 8 with a fix naming the metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from world_trials import WorldTrial, stance_errors, true_slip, write_world_trial

from robot_ctl.analysis import AnalysisOptions, analyze_trial
from robot_ctl.analysis.stance import SHIFTED_LIFT
from robot_ctl.cli import main as cli_main
from robot_ctl.errors import ExitCode, UsageError
from sim_backend.synthetic_trial import (
    SyntheticSpec,
    write_synthetic_trial,
)


@pytest.fixture(scope="module")
def sparse_1000hz(tmp_path_factory: pytest.TempPathFactory) -> WorldTrial:
    """The audit's trial: body60, 6 modules, 1 Hz, 3 cycles at 1000 Hz, one servo read back
    every 100 ms."""
    path = tmp_path_factory.mktemp("servo-lag") / "body60_hz1000.mcap"
    return write_world_trial(path, "body60", 1000.0, 0.1)


def test_commanded_joints_shifted_by_the_servo_lag_give_the_true_kind_of_slip(
    sparse_1000hz: WorldTrial,
) -> None:
    result = analyze_trial(sparse_1000hz.path)
    assert result.joints is not None and result.joints.source == "commanded"  # readback sparse
    limit = {int(c) for c in result.cycles.index[result.cycles.limit]}
    fai, lat = true_slip(sparse_1000hz, limit)
    assert lat > 0.85  # body60 on 6 modules slips sideways
    # Unshifted: lateral fraction 0.78, fore-aft index 0.50 (truth 0.915, 0.455).
    assert result.robot_slip["lateral_fraction"] == pytest.approx(lat, abs=0.02)
    assert result.robot_slip["fore_aft_index"] == pytest.approx(fai, abs=0.02)
    # The stance windows are the feet's own, not 62 ms early as the commanded contacts are.
    on, off = stance_errors(result, sparse_1000hz)
    assert np.abs(on).max() < 0.005 and np.abs(off).max() < 0.005, (on, off)
    lag = result.joints.lag
    assert lag is not None
    assert dict(lag.source) == {"body": "markers", "lift": "readback", "retract": "still"}
    assert 0.02 < lag.lag_s["body"] < 0.04 and 0.025 < lag.lag_s["lift"] < 0.045
    # Both kinds' commands go through the AX-12A servo model, then the lag beyond the model's.
    late = [n for n in result.notes if "made as late as the servos' estimated lag" in n]
    assert late and "body" in late[0] and "lift" in late[0] and " ms " in late[0]
    assert "the body and lift commands passed through the AX-12A servo model" in late[0]
    for note in result.notes:  # the mocap is not blamed for what the commanded joints do
        if "re-sent old positions" in note or "from the fitted shape" in note:
            assert "the joint angles are the commands" in note, note


def test_servo_lag_unknown_is_a_caveat_on_the_slip_line(tmp_path: Path) -> None:
    # No readback, no foot markers, a body that does not move: nothing measures the lag.
    path = tmp_path / "no_state.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="leg45", cycles=2.0))
    result = analyze_trial(path)
    lag = result.joints.lag if result.joints is not None else None
    assert lag is not None and lag.source["lift"] == "model" and lag.source["retract"] == "model"
    assert any(
        n.startswith("servo lag not measured for the lift and retraction") for n in result.notes
    )
    from robot_ctl.cli.analyze import format_summary

    text = format_summary(result.to_dict())
    slip_line = next(line for line in text.splitlines() if line.lstrip().startswith("slip"))
    assert "servo lag assumed, not measured" in slip_line


def test_stance_is_timed_between_the_command_ticks(tmp_path: Path) -> None:
    trial = write_world_trial(tmp_path / "body60_hz200.mcap", "body60", 200.0, None, cycles=2.0)
    result = analyze_trial(trial.path)
    assert result.joints is not None and result.joints.source == "measured"
    on, off = stance_errors(result, trial)
    assert on.size >= 12
    # At the command ticks: +3.0 ms and -2.6 ms on average (audit22 W2), never less than 1.2.
    assert abs(on.mean()) < 0.001 and abs(off.mean()) < 0.001, (on.mean(), off.mean())
    assert np.abs(on).max() < 0.002 and np.abs(off).max() < 0.002, (on, off)


def test_servo_tracking_lag_of_a_leg_gait_is_its_legs_lag(tmp_path: Path) -> None:
    path = tmp_path / "leg30.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="leg30", cycles=2.0, state=True, servo_lag_s=0.03)
    )
    tracking = analyze_trial(path).to_dict()["trial"]["servo_tracking"]
    assert tracking["lag_ms"] == pytest.approx(30.0, abs=3.0)  # was 0.0: body joints only
    assert tracking["retract_lag_ms"] == pytest.approx(30.0, abs=3.0)
    assert tracking["body_lag_ms"] is None  # its body joints do not move


def test_feet_markers_without_foot_markers_is_a_usage_error_naming_kinematic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "no_feet.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=2.0))
    with pytest.raises(UsageError, match="no foot markers") as err:
        analyze_trial(path, AnalysisOptions(feet="markers"))
    assert "--feet kinematic" in err.value.fix
    assert cli_main(["analyze", str(path), "--feet", "markers", "--no-plots"]) == ExitCode.USAGE
    assert "--feet kinematic" in capsys.readouterr().err
    assert not (tmp_path / "no_feet.analysis").exists()  # nothing written for the bad flag
    assert cli_main(["analyze", str(path), "--no-plots"]) == ExitCode.OK
    out = capsys.readouterr().out
    assert "feet from: kinematic (module markers + commanded joint angles" in out
    # The text names the stance source in the JSON report's words (`stance_from`).
    assert f"stance from the {SHIFTED_LIFT}\n" in out


def test_a_table_with_feet_markers_lists_the_other_trials_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bare, feet = tmp_path / "bare.mcap", tmp_path / "feet.mcap"
    write_synthetic_trial(bare, SyntheticSpec(gait="leg30", cycles=2.0))
    write_synthetic_trial(feet, SyntheticSpec(gait="leg30", cycles=2.0, foot_markers="grip"))
    code = cli_main(["analyze", str(bare), str(feet), "--feet", "markers", "--table"])
    out, err = capsys.readouterr()
    assert code == ExitCode.USAGE and "--feet kinematic" in err
    assert "feet" in out and "bare" in out  # the good trial's row, and the bad one's error row


def test_without_readback_the_foot_markers_time_the_retraction_and_scale_the_lift(
    tmp_path: Path,
) -> None:
    # Servos 30 ms late, no /state, a leg gait (the body does not move): only the foot markers,
    # which follow the legs while they swing, tell the lag.
    path = tmp_path / "leg45_feet.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="leg45", cycles=2.0, servo_lag_s=0.03, foot_markers="kinematic")
    )
    result = analyze_trial(path)
    lag = result.joints.lag if result.joints is not None else None
    assert lag is not None and dict(lag.source) == {
        "body": "still",
        "retract": "feet",
        "lift": "scaled",
    }
    assert lag.lag_s["retract"] == pytest.approx(0.03, abs=0.003)
    assert not any(n.startswith("servo lag not measured") for n in result.notes)
