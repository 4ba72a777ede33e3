"""`robotctl analyze`'s model prediction is of the robot in the trial, its leg mount included.

review25E: `robot_ctl.analysis.prediction.predict` built `RobotGeometry(n, pitch, leg, mass)` and so
modelled every robot with its legs on the module centre, while the measured feet
(`track._kinematic_feet`), the simulated world and `robotctl model step --robot FILE` all use the
config's `leg_mount_x_m`. For a robot whose retraction axis sits 3 cm ahead of its marker, body60
on six modules: world and `model step --robot` +45.78 cm/cycle, lateral fraction 0.84, slip path
1.94 BL/cycle; analyze's "model" +45.43, 0.91, 1.79, so a correct measurement is reported 11 %
off the model in slip path (and the table's/heat map's model columns were the wrong robot's).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_ctl.analysis.prediction import predict
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.gait import parse_gait
from robot_ctl.model import RobotGeometry
from robot_ctl.model.quasistatic import simulate_cycles
from robot_ctl.model.slip import gait_slip_summary


def _robot_with_mount(tmp_path: Path, mount_m: float):
    text = Path(default_robot_path(6)).read_text()
    assert "leg_mount_x_m: 0.0 " in text
    path = tmp_path / "robot_n6_mount.yaml"
    path.write_text(text.replace("leg_mount_x_m: 0.0 ", f"leg_mount_x_m: {mount_m} "))
    return load_robot(path)


def test_analyze_model_uses_the_robot_configs_leg_mount(tmp_path: Path) -> None:
    robot = _robot_with_mount(tmp_path, 0.03)
    assert robot.geometry.leg_mount_x_m == pytest.approx(0.03)
    gait = parse_gait("body60")
    truth = simulate_cycles([gait], RobotGeometry.from_config(robot), 256)
    truth_slip = gait_slip_summary(truth)
    p = predict(gait, robot, 0.5, 256)
    # the model of this robot, as `robotctl model step --robot FILE` and the simulated world
    assert p.step_length_m == pytest.approx(float(truth.step_length_m[0]), rel=1e-6)
    assert p.summary["slip"]["path_bl_per_cycle"] == pytest.approx(
        float(truth_slip["slip_path_bl"][0]), rel=1e-6
    )


@pytest.mark.parametrize("name", ["my_n4.YAML", "my_n4.conf", "my_n4"])
def test_a_trial_that_does_not_name_its_robot_attachment_still_finds_it(
    tmp_path: Path, name: str
) -> None:
    """review26R: trials from before the metadata named the robot's attachment (here the
    synthetic writer's) took the first one ending in .yaml: my_n4.YAML, .conf or no suffix fell
    back to the shipped robot_n4.yaml and another geometry."""
    from robot_ctl.analysis import analyze_trial
    from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

    shipped = default_robot_path(4).read_text(encoding="utf-8")
    path = tmp_path / name
    path.write_text(shipped.replace("module_length_m: 0.17 ", "module_length_m: 0.21 "))
    trial = tmp_path / "trial.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body45", robot=load_robot(path), cycles=2))
    result = analyze_trial(trial)
    assert result.trial.robot.geometry.module_length_m == 0.21, result.notes


def test_an_older_trial_whose_robot_gave_one_modules_mass_still_analyses(tmp_path: Path) -> None:
    """review26H: a robot config giving one module's mass, accepted before the mass check, was
    refused when its trial was analysed, with a fix naming the very file refused."""
    from robot_ctl.analysis import analyze_trial
    from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

    robot_file = tmp_path / "mine.yaml"
    text = default_robot_path(4).read_text(encoding="utf-8")
    assert "mass_kg: 1.00" in text
    robot_file.write_text(text)
    robot = load_robot(robot_file)
    robot_file.write_text(text.replace("mass_kg: 1.00", "mass_kg: 0.25"))  # as it was recorded
    trial = tmp_path / "old.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body45", robot=robot, cycles=2))
    result = analyze_trial(trial)  # DataError: "... mass_kg = 0.25: lighter than ..."
    assert result.trial.robot.n_modules == 4
    assert any("mass_kg 0.25" in note for note in result.notes), result.notes
