"""Slew limiting and minimum-jerk ramps (the trial's use of them on a bus: test_run_lifecycle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.ramps import (
    minimum_jerk,
    ramp_between,
    ramp_duration_s,
)
from robot_ctl.control.safety import SlewLimiter


def test_slew_limiter_caps_each_joint_step_and_passes_small_moves() -> None:
    limiter = SlewLimiter(2.0)
    prev = np.array([0.0, 0.0, 1.0])
    out = limiter.limit(prev, np.array([1.0, 0.001, 0.0]), 0.01)
    np.testing.assert_allclose(out, [0.02, 0.001, 0.98])
    assert limiter.limited_ticks == 1
    assert np.array_equal(limiter.limit(out, out + 0.01, 0.01), out + 0.01)
    assert limiter.limited_ticks == 1


def test_slew_limiter_per_joint_speeds_and_bad_input() -> None:
    limiter = SlewLimiter([1.0, 10.0])
    np.testing.assert_allclose(limiter.limit([0, 0], [5, -5], 0.1), [0.1, -1.0])
    with pytest.raises(ValueError):
        limiter.limit([0, 0], [1, 1], 0.0)
    with pytest.raises(ValueError):
        SlewLimiter(0.0)
    robot = load_robot(default_robot_path(4))
    assert SlewLimiter.for_robot(robot).max_rad_s == pytest.approx(math.radians(600))


def test_minimum_jerk_profile() -> None:
    u = np.linspace(0, 1, 101)
    s = minimum_jerk(u)
    assert s[0] == 0 and s[-1] == 1 and s[50] == pytest.approx(0.5)
    assert np.all(np.diff(s) >= 0)
    np.testing.assert_allclose(s + s[::-1], 1.0, atol=1e-12)  # symmetric
    assert np.max(np.diff(s)) / 0.01 == pytest.approx(1.875, rel=1e-3)


def test_ramp_respects_speed_ends_exactly_and_has_the_planned_length() -> None:
    start = np.array([0.0, 1.0, -0.5])
    end = np.array([1.0, 1.0, 0.5])
    speed, rate = 2.0, 200.0
    poses = np.array(list(ramp_between(start, end, speed, rate)))
    duration = ramp_duration_s(start, end, speed)
    assert duration == pytest.approx(1.875 * 1.0 / 2.0)
    assert len(poses) == math.ceil(duration * rate)
    np.testing.assert_array_equal(poses[-1], end)
    steps = np.abs(np.diff(np.vstack([start, poses]), axis=0))
    assert steps.max() <= speed / rate + 1e-12
    assert steps[0].max() < 0.01 * speed / rate * 10  # starts gently (zero velocity)
    np.testing.assert_allclose(poses[:, 1], 1.0)  # a joint already there stays


def test_ramp_between_equal_poses_yields_the_pose_once_and_checks_input() -> None:
    assert [p.tolist() for p in ramp_between([0.3], [0.3], 1.0, 100)] == [[0.3]]
    with pytest.raises(ValueError):
        list(ramp_between([0.0], [1.0], 1.0, 0.0))
    with pytest.raises(ValueError):
        list(ramp_between([0.0, 1.0], [1.0], 1.0, 100))
    assert ramp_duration_s([0], [1], 1.0, min_duration_s=5.0) == 5.0
