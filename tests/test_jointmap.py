"""Joint map: gait targets → servo angles (the documented leg-pair mapping) → ticks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import check_ticks
from robot_ctl.errors import UnsafeGaitError
from robot_ctl.gait.generator import GaitGenerator
from robot_ctl.gait.params import GaitParams
from robot_ctl.hal.units import RAD_PER_TICK


def gait(body_deg: float, leg_deg: float, n: int, duty: float = 0.5) -> GaitGenerator:
    params = GaitParams(f"g{body_deg}_{leg_deg}", math.radians(body_deg), math.radians(leg_deg))
    if duty != 0.5:
        params = GaitParams(params.name, params.body_amp, params.leg_amp, duty=duty)
    return GaitGenerator(params, n)


@pytest.mark.parametrize("n", [4, 6, 8])
def test_servo_order_is_module_major_body_lift_retract(n: int) -> None:
    jm = JointMap(load_robot(default_robot_path(n)))
    assert jm.size == 3 * n - 1
    assert jm.joint_names[:5] == ("m1.lift", "m1.retract", "m2.body", "m2.lift", "m2.retract")
    assert list(jm.servo_ids) == list(range(2, 3 * n + 1))
    assert list(jm.joint_modules[jm.body_index]) == list(range(2, n + 1))
    assert list(jm.joint_modules[jm.lift_index]) == list(range(1, n + 1))


@pytest.mark.parametrize("duty", [0.5, 0.3, 0.7])
def test_to_radians_maps_body_retraction_and_lift(duty: float) -> None:
    robot = load_robot(default_robot_path(6))
    jm = JointMap(robot)
    gen = gait(45, 30, 6, duty)
    lift = robot.lift_angle_rad
    seen = set()
    for tau in np.linspace(0, 2 * math.pi, 97) + 0.0123:  # off the exact contact switches
        t = gen.at(float(tau))
        q = jm.to_radians(t)
        np.testing.assert_allclose(q[jm.body_index], t.body)
        np.testing.assert_allclose(q[jm.retract_index], t.leg_l)
        for k in range(6):
            cl, cr = bool(t.contact_l[k]), bool(t.contact_r[k])
            expected = lift if (cl and not cr) else -lift if (cr and not cl) else 0.0
            assert q[jm.lift_index[k]] == pytest.approx(expected)
            seen.add((cl, cr))
    if duty == 0.5:
        assert seen == {(True, False), (False, True)}
    elif duty > 0.5:
        assert (True, True) in seen  # both feet in stance: lift 0
    else:
        assert (False, False) in seen  # both in swing: one servo cannot raise both, lift 0


def test_right_foot_of_the_rigid_pair_matches_the_paper_only_at_half_duty() -> None:
    tau = np.linspace(0, 2 * math.pi, 73)
    half = gait(0, 30, 6).sample(tau)
    np.testing.assert_allclose(-half.leg_l, half.leg_r, atol=1e-12)
    other = gait(0, 30, 6, duty=0.7).sample(tau)
    assert np.max(np.abs(-other.leg_l - other.leg_r)) > math.radians(5)


def test_sampled_targets_map_to_a_k_by_servo_array() -> None:
    jm = JointMap(load_robot(default_robot_path(5)))
    gen = gait(30, 20, 5)
    tau = np.linspace(0, 2 * math.pi, 11)
    q = jm.to_radians(gen.sample(tau))
    assert q.shape == (11, jm.size)
    for k, phase in enumerate(tau):
        np.testing.assert_allclose(q[k], jm.to_radians(gen.at(float(phase))))


def _robot_with_calibration(tmp_path: Path, zero: int, direction: int) -> Path:
    data = yaml.safe_load(default_robot_path(4).read_text())
    joint = data["modules"][1]["body"]
    joint.update(zero_offset_ticks=zero, direction=direction, min_ticks=100, max_ticks=1000)
    path = tmp_path / "calibrated.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_to_ticks_applies_zero_offset_and_direction(tmp_path: Path) -> None:
    jm = JointMap(load_robot(_robot_with_calibration(tmp_path, zero=600, direction=-1)))
    j = jm.index_of(4)  # module 2 body
    angles = np.zeros(jm.size)
    angles[j] = 0.25
    ticks = jm.to_ticks(angles)
    assert ticks.dtype == np.int64
    assert ticks[j] == round(600 - 0.25 / RAD_PER_TICK)
    others = np.delete(np.arange(jm.size), j)
    assert np.all(ticks[others] == 512)
    np.testing.assert_allclose(jm.from_ticks(ticks)[j], 0.25, atol=RAD_PER_TICK / 2)


def test_to_ticks_never_clips_and_the_guard_refuses_out_of_limit_goals() -> None:
    jm = JointMap(load_robot(default_robot_path(6)))
    angles = jm.rest_pose()
    check_ticks(jm, jm.to_ticks(angles))  # rest is inside every limit
    j = jm.index_of(8)  # module 3 lift, limits 393..631
    angles[j] = math.radians(200)
    ticks = jm.to_ticks(angles)
    assert ticks[j] == round(512 + math.radians(200) / RAD_PER_TICK) > 1023
    with pytest.raises(UnsafeGaitError) as err:
        check_ticks(jm, ticks)
    assert "module 3 lift (servo 8)" in err.value.message
    assert "393..631" in err.value.message
