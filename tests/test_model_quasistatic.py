"""The batched Coulomb solver and the quasi-static cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.gait import GaitParams
from robot_ctl.model.friction import TwistProblem, solve_twists, speed_scale
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.quasistatic import simulate_cycles

RNG = np.random.default_rng(7)


def random_problem(b: int, f: int, stance_prob: float = 0.7) -> TwistProblem:
    points = RNG.normal(0, 0.2, (b, f, 2))
    vel = RNG.normal(0, 0.1, (b, f, 2))
    weights = np.where(RNG.random((b, f)) < stance_prob, RNG.uniform(0.5, 2.0, (b, f)), 0.0)
    weights[:, :3] = 1.0  # at least three feet down
    return TwistProblem(points, vel, weights)


def dissipation(problem: TwistProblem, twist: np.ndarray) -> np.ndarray:
    p, v = problem.points, problem.shape_vel
    vx = v[..., 0] + twist[:, None, 0] - twist[:, None, 2] * p[..., 1]
    vy = v[..., 1] + twist[:, None, 1] + twist[:, None, 2] * p[..., 0]
    return (problem.weights * np.hypot(vx, vy)).sum(axis=1)


def reference_irls(problem: TwistProblem, iterations: int = 4000) -> np.ndarray:
    """Independent solver: iteratively reweighted least squares (Weiszfeld) per problem."""
    out = []
    for b in range(problem.points.shape[0]):
        p, v, w = problem.points[b], problem.shape_vel[b], problem.weights[b]
        a = np.zeros((p.shape[0], 2, 3))
        a[:, 0, 0] = a[:, 1, 1] = 1.0
        a[:, 0, 2], a[:, 1, 2] = -p[:, 1], p[:, 0]
        t = np.zeros(3)
        for _ in range(iterations):
            slip = np.einsum("fij,j->fi", a, t) + v
            c = w / np.maximum(np.linalg.norm(slip, axis=1), 1e-12)
            h = np.einsum("f,fki,fkj->ij", c, a, a)
            g = np.einsum("f,fki,fk->i", c, a, v)
            t = -np.linalg.solve(h + 1e-15 * np.eye(3), g)
        out.append(t)
    return np.array(out)


def test_newton_matches_an_independent_irls_solver():
    problem = random_problem(12, 7)
    newton = solve_twists(problem).twist
    irls = reference_irls(problem)
    d_newton, d_irls = dissipation(problem, newton), dissipation(problem, irls)
    assert np.all(d_newton <= d_irls * (1 + 1e-7)), (
        f"Newton worse than IRLS by {np.max(d_newton - d_irls)}"
    )
    assert np.allclose(newton, irls, atol=1e-5), (
        f"max twist difference {np.abs(newton - irls).max()}"
    )


def coulomb_equilibrium_error(
    problem: TwistProblem, twist: np.ndarray, external: np.ndarray
) -> float:
    """Largest violation of Coulomb equilibrium, relative to Σ μN: slipping feet push −μN v/|v|;
    feet that do not slip may push anything inside their friction disc |f| ≤ μN."""
    worst = 0.0
    scale = speed_scale(problem)
    for b in range(problem.points.shape[0]):
        p, v0, w = problem.points[b], problem.shape_vel[b], problem.weights[b]
        t = twist[b]
        v = v0 + np.column_stack((t[0] - t[2] * p[:, 1], t[1] + t[2] * p[:, 0]))
        speed = np.linalg.norm(v, axis=1)
        down = w > 0
        slipping = down & (speed > 1e-5 * scale[b])
        stuck = down & ~slipping
        f = np.zeros_like(v)
        f[slipping] = -(w[slipping] / speed[slipping])[:, None] * v[slipping]
        wrench = np.array(
            [f[:, 0].sum(), f[:, 1].sum(), (p[:, 0] * f[:, 1] - p[:, 1] * f[:, 0]).sum()]
        )
        wrench += external[b]
        if stuck.any():
            cols = []
            for j in np.flatnonzero(stuck):
                cols += [[1.0, 0.0, -p[j, 1]], [0.0, 1.0, p[j, 0]]]
            a = np.array(cols).T
            lam = np.linalg.lstsq(a, -wrench, rcond=None)[0].reshape(-1, 2)
            wrench = wrench + a @ lam.reshape(-1)
            excess = np.linalg.norm(lam, axis=1) - w[stuck]
            worst = max(worst, float(excess.max()) / w.sum())
        worst = max(worst, float(np.abs(wrench).max()) / w.sum())
    return worst


def test_solution_is_a_coulomb_equilibrium():
    problem = random_problem(50, 8)
    twist = solve_twists(problem).twist
    error = coulomb_equilibrium_error(problem, twist, np.zeros((50, 3)))
    assert error < 1e-4, f"equilibrium violated by {error:.2e} of the friction budget"


def test_external_force_is_balanced_by_friction():
    problem = random_problem(20, 6)
    external = np.zeros((20, 3))
    external[:, 0] = 0.3 * problem.weights.sum(axis=1)  # 30 % of the total friction budget
    twist = solve_twists(problem, external=external).twist
    error = coulomb_equilibrium_error(problem, twist, external)
    assert error < 1e-4, f"equilibrium violated by {error:.2e} of the friction budget"


def test_twist_is_covariant_under_rotating_and_shifting_the_problem():
    problem = random_problem(10, 6)
    twist = solve_twists(problem).twist
    angle, shift = 0.7, np.array([0.3, -0.2])
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    moved = TwistProblem(problem.points @ rot.T + shift, problem.shape_vel @ rot.T, problem.weights)
    twist2 = solve_twists(moved).twist
    u = twist[:, :2] @ rot.T
    # moving the origin by `shift` changes the translational part by −ω ẑ × shift
    u_expected = u - twist[:, 2:3] * np.array([-shift[1], shift[0]])
    assert np.allclose(twist2[:, 2], twist[:, 2], atol=1e-6)
    assert np.allclose(twist2[:, :2], u_expected, atol=1e-6)


def test_standing_still_gait_does_not_move():
    batch = simulate_cycles([GaitParams("still", 0.0, 0.0)], RobotGeometry(5), 32)
    assert np.abs(batch.displacement_m).max() < 1e-12
    assert abs(batch.heading_change_rad[0]) < 1e-12


def test_symmetric_gaits_go_straight():
    gaits = [GaitParams("a", 1.0, 0.0), GaitParams("b", 0.5, 0.4), GaitParams("c", 0.0, 0.5)]
    batch = simulate_cycles(gaits, RobotGeometry(6), 64)
    assert np.abs(np.degrees(batch.heading_change_rad)).max() < 1e-6


def test_leg_gait_steps_about_twice_the_foot_stroke():
    """Pure legs: each half cycle one foot per module strokes 2 l sin Θ; with little slip the body
    advances about 4 l sin Θ per cycle."""
    geo = RobotGeometry(6)
    batch = simulate_cycles([GaitParams("leg30", 0.0, math.radians(30))], geo, 128)
    stroke = 4 * geo.leg_length_m * math.sin(math.radians(30))
    assert batch.step_length_m[0] == pytest.approx(stroke, rel=0.05), (
        f"leg30 step {batch.step_length_m[0]:.4f} m vs no-slip stroke {stroke:.4f} m"
    )


def test_step_length_converges_with_phase_resolution():
    gaits = [GaitParams("body60", math.radians(60), 0.0)]
    geo = RobotGeometry(6)
    coarse = simulate_cycles(gaits, geo, 128).step_length_m[0]
    fine = simulate_cycles(gaits, geo, 1024).step_length_m[0]
    assert coarse == pytest.approx(fine, rel=2e-3), f"K=128 {coarse:.5f} vs K=1024 {fine:.5f}"
