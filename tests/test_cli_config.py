"""`robotctl config check`: summaries for good files, exit code 3 and the error for bad ones."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_config_robot import BAD_ROBOTS

from robot_ctl.cli import main
from robot_ctl.config import default_firmware_path, default_robot_path
from robot_ctl.errors import ExitCode


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
def test_check_shipped_robot_prints_summary(n: int, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(default_robot_path(n))]) == ExitCode.OK
    out = capsys.readouterr().out
    assert f"{default_robot_path(n)}: OK" in out
    assert f"{n} modules, {3 * n - 1} servos" in out


def test_check_firmware_file_and_default_robot(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", str(default_firmware_path())]) == ExitCode.OK
    out = capsys.readouterr().out
    assert "provisioning for model 12" in out and "return_delay_time = 0" in out
    assert main(["config", "check"]) == ExitCode.OK
    assert "centipede-n6" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [(case[1], case[2]) for case in BAD_ROBOTS],
    ids=[case[0] for case in BAD_ROBOTS],
)
def test_bad_config_exits_with_config_code_and_names_the_problem(
    tmp_path: Path, mutate: Any, expected: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    data = copy.deepcopy(yaml.safe_load(default_robot_path(6).read_text()))
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["config", "check", str(path)]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert err.startswith(f"robotctl config: error: {path}")
    for text in expected:
        assert text in err
    assert "fix: " in err


def test_missing_file_and_syntax_error_exit_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["config", "check", str(tmp_path / "absent.yaml")]) == ExitCode.CONFIG
    assert "robot config not found" in capsys.readouterr().err
    bad = tmp_path / "syntax.yaml"
    bad.write_text("name: [unclosed\n")
    assert main(["config", "check", str(bad)]) == ExitCode.CONFIG
    assert f"{bad}:2:" in capsys.readouterr().err


def test_freq_without_gait_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "check", "--freq", "1"]) == ExitCode.USAGE
    assert "--freq needs --gait" in capsys.readouterr().err


def test_an_empty_gait_is_refused_not_taken_for_no_gait(capsys: pytest.CaptureFixture[str]) -> None:
    """audit18_model 4: `--gait ""` checked no gait and exited 0, ignoring --freq and --mu."""
    with pytest.raises(SystemExit) as stopped:
        main(["config", "check", "--gait", "", "--freq", "5"])
    assert stopped.value.code == ExitCode.USAGE
    assert "argument --gait: is empty ('')" in capsys.readouterr().err


def test_installed_command_exit_codes(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("robotctl")
    good = subprocess.run([exe, "config", "check"], capture_output=True, text=True, timeout=30)
    assert good.returncode == 0, good.stderr
    data = yaml.safe_load(default_robot_path(6).read_text())
    data["modules"][3]["lift"]["servo_id"] = 300
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    bad = subprocess.run([exe, "config", "check", path], capture_output=True, text=True, timeout=30)
    assert bad.returncode == ExitCode.CONFIG == 3
    assert "modules[3].lift.servo_id = 300" in bad.stderr
    # `robotctl ... 2>&1 | head -1`: the reader of stderr has gone before the error is told;
    # the exit code stays the error's (once the broken pipe made it 1, "a bug of ours").
    gone = subprocess.Popen([exe, "config", "check", path], stderr=subprocess.PIPE)
    assert gone.stderr is not None
    gone.stderr.close()
    assert gone.wait(timeout=30) == ExitCode.CONFIG


def test_check_with_gait_reports_margins_or_refuses(capsys: pytest.CaptureFixture[str]) -> None:
    robot = str(default_robot_path(6))
    assert main(["config", "check", robot, "--gait", "hybrid45_15"]) == ExitCode.OK
    assert "gait hybrid45_15 is safe on centipede-n6" in capsys.readouterr().out
    assert main(["config", "check", robot, "--gait", "hybrid90_60"]) == ExitCode.UNSAFE
    refused = capsys.readouterr()
    assert "gait hybrid90_60 on robot centipede-n6" in refused.err
    assert "OK" not in refused.out  # once "FILE: OK", then exit 4
    assert main(["config", "check", robot, "--gait", "walk"]) == ExitCode.USAGE
    assert capsys.readouterr().out == ""
    assert main(["config", "check", robot, "--gait", "body60", "--freq", "3"]) == ExitCode.UNSAFE
    assert "lower --freq to at most" in capsys.readouterr().err


def test_check_with_gait_refuses_waves_the_robot_cannot_show(
    capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    gait = tmp_path / "xi2.yaml"
    gait.write_text("body_deg: 30\nxi: 2\n", encoding="utf-8")
    robot = str(default_robot_path(4))
    assert main(["config", "check", robot, "--gait", str(gait)]) == ExitCode.CONFIG
    assert "xi 2 spatial waves on 4 modules" in capsys.readouterr().err
    assert main(["config", "check", str(default_robot_path(6)), "--gait", str(gait)]) == 0


def test_check_with_gait_says_what_run_would_say(capsys: pytest.CaptureFixture[str]) -> None:
    """The same --freq range as `run`, and `run`'s warning when a joint cannot keep up."""
    assert main(["config", "check", "--gait", "body60", "--freq", "1.5"]) == ExitCode.OK
    out, err = capsys.readouterr()
    assert "warning: gait body60 at 1.5 Hz" in err and "at most 0.939 Hz keeps up" in err, err
    assert "warning" not in out and "OK" in out, "warnings go to stderr, as run gives them"
    for freq in ("6", "0.0009"):
        assert main(["config", "check", "--gait", "body60", "--freq", freq]) == ExitCode.USAGE
        assert "outside 0.001..5" in capsys.readouterr().err


def test_check_with_gait_and_mu_warns_of_the_servo_torque_as_run_does(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["config", "check", "--gait", "body60", "--mu", "0.5"]) == ExitCode.OK
    err = capsys.readouterr().err
    assert "warning: gait body60 on a floor of mu 0.5 asks module 4 body (servo 10)" in err, err
    assert main(["config", "check", "--gait", "body60", "--mu", "0.3"]) == ExitCode.OK
    assert "N·m" not in capsys.readouterr().err
    n6, n8 = default_robot_path(6), default_robot_path(8)
    argv = ["config", "check", str(n6), str(n8), "--gait", "body60", "--mu", "0.8"]
    assert main(argv) == ExitCode.OK
    err = capsys.readouterr().err
    assert f"warning: {n6}: gait body60" in err and f"warning: {n8}: gait body60" in err, err
    for argv, message in (
        (["--mu", "0.5"], "--mu needs --gait"),
        (["--gait", "body60", "--mu", "0"], "--mu 0 is outside [0.001, 10]"),
        (["--gait", "body60", "--mu", "nan"], "--mu nan is outside"),
    ):
        assert main(["config", "check", *argv]) == ExitCode.USAGE
        assert message in capsys.readouterr().err


def test_a_firmware_file_without_settings_is_checked_as_firmware(
    capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    """Once checked as a robot config: 'unknown key model_number, did you mean modules?'."""
    path = tmp_path / "fw.yaml"
    path.write_text("model_number: 12\n", encoding="utf-8")
    assert main(["config", "check", str(path)]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "missing key `settings`" in err and "modules" not in err, err


def test_a_robot_using_the_factory_id_is_warned_about(
    capsys: pytest.CaptureFixture[str], tmp_path
) -> None:
    """Every new AX-12A answers at id 1: one plugged into the robot's bus would share it."""
    data = yaml.safe_load(default_robot_path(6).read_text())
    data["modules"][2]["lift"]["servo_id"] = 1
    path = tmp_path / "id1.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["config", "check", str(path)]) == ExitCode.OK
    err = capsys.readouterr().err
    assert "module 3 lift uses servo id 1, the id every new AX-12A ships with" in err, err
    assert main(["config", "check", str(default_robot_path(6))]) == ExitCode.OK
    assert "warning" not in capsys.readouterr().err


def test_config_check_gait_checks_speeds_at_runs_default_frequency(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review24d: without --freq it called 'safe' a gait that `run` (default --freq 0.5)
    refuses for the joint speed limit."""
    gait = tmp_path / "long_stance.yaml"
    gait.write_text("leg_deg: 20\nduty: 0.999\n", encoding="utf-8")
    robot = str(default_robot_path(6))
    assert main(["run", "--sim", "--robot", robot, "--gait", str(gait), "--no-telemetry"]) == 4
    capsys.readouterr()
    assert main(["config", "check", robot, "--gait", str(gait)]) == 4
    err = capsys.readouterr().err
    assert "at 0.5 Hz on robot centipede-n6" in err and "above the max joint speed" in err


@pytest.mark.parametrize(
    ("key", "value"), [("leg_mount_x_m", 0.06), ("body_width_m", 0.16)], ids=["mount", "width"]
)
@pytest.mark.parametrize("gait", [None, "body0"])
def test_a_geometry_that_collides_standing_straight_is_blamed_on_the_geometry(
    tmp_path: Path, key: str, value: float, gait: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    """review26R: legs mounted 6 cm ahead (inside the ±pitch/2 allowed) or 16 cm bodies on a
    17 cm pitch collide with every joint at 0. It was accepted; then every gait, body0 too, was
    refused with "lower the body or leg amplitude"."""
    data = yaml.safe_load(default_robot_path(6).read_text())
    data["geometry"][key] = value
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    argv = ["config", "check", str(path), *(["--gait", gait] if gait else [])]
    assert main(argv) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert "standing straight, with every joint at 0" in err and "overlap by" in err, err
    assert f"{key} {value:g}" in err and "amplitude" not in err, err
    # review26H: an overlap is no matter of the clearance margin (it goes no lower than 0).
    assert "collision_clearance_m" not in err.split("fix:", 1)[1], err


@pytest.mark.parametrize(
    ("duty", "freq", "warned"), [(0.6, 0.5, True), (0.6, 0.1, False), (0.5, 2.0, False)]
)
def test_a_double_stance_the_lift_servo_shortens_is_warned_about(
    tmp_path: Path, duty: float, freq: float, warned: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    """review26R: at D > 0.5 the lift servo takes ~56 ms (20 deg at 354 deg/s) to set the raised
    foot down, so each commanded double stance is shorter on the robot, and the model (commanded
    contacts) was 4-24 % off the simulated world's step (body30, D 0.6, n 3, 0.1-0.5 Hz)."""
    gait = tmp_path / "gait.yaml"
    gait.write_text(f"name: body30_d\nbody_deg: 30\nleg_deg: 0\nduty: {duty}\n")
    argv = ["config", "check", "--gait", str(gait), "--freq", str(freq)]
    assert main(argv) == ExitCode.OK
    err = capsys.readouterr().err
    assert ("a lift servo takes about 56 ms" in err) is warned, err
    if warned:
        assert "200 ms each" in err and "at most 0.177 Hz keeps the loss under 10%" in err, err
