"""RobotGeometry: defaults, validation, and building it from a robot config."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import body_shape


def test_defaults_are_a_meter_scale_robot_with_12_cm_legs():
    geo = RobotGeometry(6)
    assert geo.leg_length_m == 0.12
    assert geo.body_length_m == pytest.approx(6 * geo.module_length_m)
    assert geo.mass_kg == pytest.approx(6 * geo.module_mass_kg)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_modules": 1},
        {"n_modules": 4, "module_length_m": 0.0},
        {"n_modules": 4, "leg_length_m": float("nan")},
        {"n_modules": 4, "mass_kg": -1.0},
        {"n_modules": 4, "leg_mount_x_m": 1.0},
    ],
)
def test_bad_dimensions_are_rejected(kwargs):
    with pytest.raises(ValueError):
        RobotGeometry(**kwargs)


@pytest.mark.parametrize("n", [4, 6, 8])
def test_built_from_the_shipped_robot_config(n):
    config = load_robot(default_robot_path(n))
    geo = RobotGeometry.from_config(config)
    assert geo.n_modules == config.n_modules == n
    assert geo.module_length_m == config.geometry.module_length_m
    assert geo.leg_length_m == config.geometry.leg_length_m
    assert geo.mass_kg == config.geometry.mass_kg
    assert geo.leg_mount_x_m == config.geometry.leg_mount_x_m


def test_built_from_any_object_with_flat_attributes():
    geo = RobotGeometry.from_config(SimpleNamespace(n=5, pitch_m=0.2, leg_length_m=0.1))
    assert (geo.n_modules, geo.module_length_m, geo.leg_length_m) == (5, 0.2, 0.1)
    with pytest.raises(ValueError, match="n_modules"):
        RobotGeometry.from_config(SimpleNamespace(pitch_m=0.2))


def test_leg_mount_offset_moves_the_feet_along_the_module():
    centred = body_shape(np.zeros(2), np.zeros(3), np.zeros(3), RobotGeometry(3))
    ahead = body_shape(np.zeros(2), np.zeros(3), np.zeros(3), RobotGeometry(3, leg_mount_x_m=0.03))
    assert np.allclose(ahead.feet[..., 0] - centred.feet[..., 0], 0.03)
    assert np.allclose(ahead.hips[:, 0] - ahead.centers[:, 0], 0.03)
