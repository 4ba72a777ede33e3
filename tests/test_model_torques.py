"""Joint torques from the forces on the legs: signs, the tail-side rule, and the power balance."""

from __future__ import annotations

import numpy as np
import pytest

from robot_ctl.model.friction import (
    QUASI_STATIC_EPS_LEVELS,
    TwistProblem,
    friction_forces,
    friction_wrench,
    slip_velocities,
    solve_twists,
    speed_scale,
)
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import body_shape
from robot_ctl.model.torques import feet_points, joint_torques

GEOMETRY = RobotGeometry(6)


def shape_at(q: np.ndarray):
    """Body shape for q = (α_2..α_n, θ_1..θ_n) (rad), the rigid pair's right foot at −θ."""
    n = GEOMETRY.n_modules
    alpha, theta = q[..., : n - 1], q[..., n - 1 :]
    return body_shape(alpha, theta, -theta, GEOMETRY)


def torques_at(q: np.ndarray, forces: np.ndarray) -> np.ndarray:
    shape = shape_at(q)
    points, modules = feet_points(shape)
    t = joint_torques(shape, GEOMETRY.module_length_m, points, forces, modules)
    return np.concatenate((t.body, t.retract), axis=-1)


def test_a_backward_push_on_a_foot_needs_a_forward_retraction_torque() -> None:
    # Straight body, legs square: the left foot of module 3 at its centre + (0, l).
    q = np.zeros(2 * GEOMETRY.n_modules - 1)
    forces = np.zeros((2 * GEOMETRY.n_modules, 2))
    forces[2 * 2 + 0] = (-1.0, 0.0)  # module 3 (index 2), left foot, pushed toward the tail
    tau = torques_at(q, forces)
    n = GEOMETRY.n_modules
    body, retract = tau[: n - 1], tau[n - 1 :]
    # θ > 0 swings the left foot forward: the motor holds it against the push with +l × 1 N.
    assert retract == pytest.approx([0, 0, GEOMETRY.leg_length_m, 0, 0, 0])
    # Joints 2 and 3 (ahead of module 3) carry it; joints 4..6 have it on their head side.
    lever = GEOMETRY.leg_length_m
    assert body == pytest.approx([-lever, -lever, 0, 0, 0])


def test_servo_power_equals_the_work_the_feet_do_on_the_ground() -> None:
    """Massless chain: for forces that balance (zero net force and torque), Σ τ q̇ = −Σ F·ṗ for any
    joint rates, ṗ the feet's velocities in the body frame (the frame's own motion does no work)."""
    rng = np.random.default_rng(7)
    n = GEOMETRY.n_modules
    for _ in range(20):
        q = rng.uniform(-0.6, 0.6, 2 * n - 1)
        qdot = rng.normal(size=q.size)
        forces = rng.normal(size=(2 * n, 2))
        points, _ = feet_points(shape_at(q))
        # Remove the net wrench: least-norm correction of the force set.
        a = np.zeros((3, 4 * n))
        a[0, 0::2] = 1.0
        a[1, 1::2] = 1.0
        a[2, 0::2] = -points[:, 1]
        a[2, 1::2] = points[:, 0]
        flat = forces.reshape(-1)
        flat = flat - a.T @ np.linalg.solve(a @ a.T, a @ flat)
        forces = flat.reshape(-1, 2)
        h = 1e-6
        feet_plus, _ = feet_points(shape_at(q + h * qdot))
        feet_minus, _ = feet_points(shape_at(q - h * qdot))
        feet_vel = (feet_plus - feet_minus) / (2 * h)
        power = float(torques_at(q, forces) @ qdot)
        assert power == pytest.approx(-float((forces * feet_vel).sum()), rel=1e-6, abs=1e-9)


def test_solved_friction_forces_balance_and_the_servos_supply_the_dissipation() -> None:
    """At a quasi-static solution the smoothed Coulomb forces balance, and the servos' power is the
    friction's dissipation Σ μN|v| > 0 (body60-like shape rates, 6 modules)."""
    rng = np.random.default_rng(3)
    n = GEOMETRY.n_modules
    q = rng.uniform(-0.5, 0.5, 2 * n - 1)
    qdot = rng.normal(size=q.size)
    feet, _ = feet_points(shape_at(q))
    h = 1e-6
    feet_vel = (feet_points(shape_at(q + h * qdot))[0] - feet_points(shape_at(q - h * qdot))[0]) / (
        2 * h
    )
    stance = np.zeros(2 * n)
    stance[0::2] = 2.45 * 0.5  # left feet down, μN each
    problem = TwistProblem(feet[None], feet_vel[None], stance[None])
    twist = solve_twists(problem).twist
    eps = QUASI_STATIC_EPS_LEVELS[-1] * speed_scale(problem)
    forces = friction_forces(problem, twist, eps)
    wrench = friction_wrench(problem, twist, float(eps[0]))
    assert np.abs(wrench).max() < 1e-6 * stance.sum()
    power = float(torques_at(q, forces[0]) @ qdot)
    slip = slip_velocities(problem, twist)[0]
    dissipation = float((stance * np.linalg.norm(slip, axis=-1)).sum())
    assert dissipation > 0
    assert power == pytest.approx(dissipation, rel=1e-4)


@pytest.mark.parametrize("name", ["body60", "leg30", "hybrid45_15"])
def test_over_a_gait_cycle_the_servos_do_the_work_friction_dissipates(name: str) -> None:
    """Σ_joints τ dq/dτ integrated over the cycle, with the joint rates of the gait itself,
    equals Σ μN |slip| dτ (`work_per_cycle_j`): the torques are those of the model's forces."""
    from robot_ctl.gait import GaitGenerator, parse_gait
    from robot_ctl.model.quasistatic import simulate_cycles
    from robot_ctl.model.torques import cycle_joint_torques, torque_summary

    gait = parse_gait(name)
    batch = simulate_cycles([gait], GEOMETRY, mu=0.5)
    torques = cycle_joint_torques(batch, 0.5)
    generator = GaitGenerator(gait, GEOMETRY.n_modules)
    h = 1e-6
    power = []
    for tau in batch.mid[0]:
        ahead, behind = generator.at(tau + h), generator.at(tau - h)
        power.append(((ahead.body - behind.body) / (2 * h), (ahead.leg_l - behind.leg_l) / (2 * h)))
    body_rate = np.array([p[0] for p in power])
    leg_rate = np.array([p[1] for p in power])
    motor = (torques.body[0] * body_rate).sum(-1) + (torques.retract[0] * leg_rate).sum(-1)
    work = float((motor * batch.dtau[0]).sum())
    summary = torque_summary(batch, 0.5)
    assert summary["work_per_cycle_j"] > 0
    assert work == pytest.approx(summary["work_per_cycle_j"], rel=2e-3)


def test_a_lift_servo_holds_its_stance_foot_up_by_the_foot_s_sideways_distance() -> None:
    """Straight body, legs square: a left stance foot carrying N sits l to the left of the module
    axis, and lift > 0 presses the left foot down: the lift motor holds +N l. A right one: −N l."""
    n = GEOMETRY.n_modules
    q = np.zeros(2 * n - 1)
    q[n - 1 + 2] = 0.5  # module 3 retracted by 0.5 rad: its feet l cos 0.5 from the axis
    shape = shape_at(q)
    points, modules = feet_points(shape)
    normal = np.zeros(2 * n)
    normal[2 * 2 + 0] = 3.0  # module 3, left foot
    normal[2 * 4 + 1] = 2.0  # module 5, right foot
    t = joint_torques(
        shape, GEOMETRY.module_length_m, points, np.zeros((2 * n, 2)), modules, normal
    )
    leg = GEOMETRY.leg_length_m
    expected = [0, 0, 3.0 * leg * np.cos(0.5), 0, -2.0 * leg, 0]
    assert t.lift == pytest.approx(expected, abs=1e-12)
    assert not t.body.any() and not t.retract.any()
