"""The paper's reduced models: Eq. 3–6 and the Methods' 1-D dynamic model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.reduced import (
    ReducedGait,
    anterior_friction,
    body_drag,
    drag_coefficient,
    drag_slope,
    eq4_residual,
    mean_stance_force,
    obstacle_step_stats,
    optimal_stance_start,
    simulate_one_dimensional,
    steady_velocity,
)

D = math.radians
GEO6 = RobotGeometry(6)
BODY60 = ReducedGait.from_gait(D(60), 0.0, GEO6)


def test_amplitudes_follow_the_papers_formulas():
    assert BODY60.d_m == pytest.approx(6 * D(60) / (2 * math.pi) ** 2 * GEO6.body_length_m)
    assert BODY60.theta_m == pytest.approx(math.atan(6 * D(60) / (2 * math.pi)))


def test_friction_opposes_slip_unlike_the_printed_formula():
    # a foot slipping forward and to the right (v_x < 0): Coulomb pushes it back.
    assert anterior_friction(-1.0, 1.0) < 0
    assert anterior_friction(-1.0, 1.0, printed=True) > 0  # sin(atan(v_y/v_x)) loses the sign


def test_mean_stance_force_falls_with_speed_and_vanishes_at_v_ss():
    v_ss = steady_velocity(BODY60)
    v = np.linspace(-0.1, 0.2, 31)
    f = mean_stance_force(BODY60, v)
    assert np.all(np.diff(f) < 0)
    assert abs(float(mean_stance_force(BODY60, v_ss))) < 1e-9
    assert v_ss > 0, "body60 must swim head first in the reduced model too"


@pytest.mark.parametrize(("body", "leg"), [(60, 0), (0, 30)])
def test_eq4_optimum_stance_starts_at_zero(body, leg):
    gait = ReducedGait.from_gait(D(body), D(leg), GEO6)
    s1, v_best = optimal_stance_start(gait)
    offset = (s1 + math.pi) % (2 * math.pi) - math.pi
    assert abs(offset) < D(2), f"best s1 {math.degrees(s1):.2f}°, v_ss {v_best:.4f} m/rad"
    assert abs(eq4_residual(gait, 0.0, steady_velocity(gait))) < 1e-6


def test_gamma0_linearises_the_force_near_v_ss():
    v_ss = steady_velocity(BODY60)
    slope = drag_slope(BODY60, v_ss)
    delta = 0.01 * v_ss
    f_plus = float(mean_stance_force(BODY60, v_ss + delta))
    assert f_plus == pytest.approx(-slope * delta, rel=0.02), "f̄ is not locally linear"
    gamma0 = drag_coefficient(BODY60, v_ss)
    assert 0.5 < gamma0 / slope < 1.0, f"Eq. 5 γ0 {gamma0:.2f} vs exact slope {slope:.2f}"


def test_one_dimensional_dynamics_converge_to_a_limit_cycle_at_v_ss():
    run = simulate_one_dimensional(BODY60, 6, freq_hz=0.25, mu=0.6, cycles=5)
    means = run.cycle_means()
    expected = 2 * math.pi * 0.25 * steady_velocity(BODY60)
    assert abs(means[-1] / means[-2] - 1) < 1e-3, f"not settled: {means}"
    assert means[-1] == pytest.approx(expected, rel=0.02), f"limit cycle {means[-1]} vs {expected}"
    assert run.v[0] == 0.0


def test_obstacle_model_matches_sampling_its_own_distribution():
    v_ss, drag, force, n, rho, beta = 0.1, 50.0, 2.0, 6, 0.06, D(40)
    mean, std = obstacle_step_stats(v_ss, drag, force, n, rho, beta)
    rng = np.random.default_rng(3)
    y = rng.random(400_000)
    v = v_ss - force / drag * math.sin(beta) * (y < n * rho)
    assert mean == pytest.approx(v.mean(), rel=1e-3)
    assert std == pytest.approx(v.std(), rel=1e-2)
    printed_mean, _ = obstacle_step_stats(v_ss, drag, force, n, rho, beta, printed=True)
    assert printed_mean != pytest.approx(v.mean(), rel=1e-3)


def test_obstacle_model_rejects_an_impossible_density():
    with pytest.raises(ValueError, match="n·rho"):
        obstacle_step_stats(0.1, 1.0, 1.0, 8, 0.2, 0.3)


def test_body_drag_scales_with_modules():
    assert body_drag(3.0, 6) == pytest.approx(2 * body_drag(3.0, 3))
