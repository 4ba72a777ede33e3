"""The paper's claims checked on the quasi-static model (each assert message carries the figure).

Conventions (DESIGN.md): α_i > 0 turns module i counter-clockwise relative to module i − 1, left
feet on +y, excursion θ > 0 forward, τ_c = τ_b − (ξ/n + 1/2)π by default.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.gait import GaitParams
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.performance import force_velocity, phase_lag_scan
from robot_ctl.model.quasistatic import simulate_cycles
from robot_ctl.model.slip import gait_slip_summary

D = math.radians
BODY60 = GaitParams("body60", D(60), 0.0)
BODY45 = GaitParams("body45", D(45), 0.0)
LEG30 = GaitParams("leg30", 0.0, D(30))
HYBRID = GaitParams("hybrid45_15", D(45), D(15))


def test_step_length_is_independent_of_frequency_and_friction():
    """Geometric locomotion: the quasi-static step per cycle does not depend on f or μ.

    (By construction of the model; the dynamic model's test shows where it stops holding.)"""
    geo = RobotGeometry(6)
    steps = {}
    for mu in (0.1, 0.3, 0.6):
        batch = simulate_cycles([BODY60], geo, 128, mu=mu)
        for freq in (0.25, 1.0, 2.0):
            steps[(mu, freq)] = batch.velocity_m_s(freq)[0] / freq
    values = np.array(list(steps.values()))
    spread = values.max() / values.min() - 1
    assert spread < 0.01, f"step length varies by {100 * spread:.3f} % over f and μ: {steps}"


@pytest.mark.parametrize("n", [4, 6, 8])
def test_body_leg_and_hybrid_gaits_move_head_first(n):
    batch = simulate_cycles([BODY60, LEG30, HYBRID], RobotGeometry(n), 128)
    steps = dict(zip(("body60", "leg30", "hybrid45_15"), batch.step_length_bl, strict=True))
    assert all(s > 0.05 for s in steps.values()), f"n={n}: step lengths (BL/cycle) {steps}"


def test_body_and_legs_add_up_hybrid_beats_body45_at_n6():
    batch = simulate_cycles([HYBRID, BODY45], RobotGeometry(6), 256)
    hybrid, body = batch.step_length_bl
    assert hybrid > body * 1.02, f"hybrid45_15 {hybrid:.4f} vs body45 {body:.4f} BL/cycle"


@pytest.mark.parametrize("n", [4, 6, 8])
def test_default_contact_phase_is_the_speed_optimum(n):
    """The step-vs-lag curve is flat-topped; its optimum is the centre of the band within 3 % of
    the best step. The message also gives the grid argmax and the loss at the default lag."""
    scan = phase_lag_scan(BODY60, RobotGeometry(n))
    default = math.degrees(BODY60.contact_lag(n))
    offset = (scan.band_center_deg - default + 180) % 360 - 180
    assert abs(offset) <= 15.0, (
        f"n={n}: default lag {default:.1f}°, optimal band centre {scan.band_center_deg:.1f}° "
        f"(argmax {scan.argmax_deg:.1f}°, step lost at default {100 * scan.loss_at(default):.2f} %)"
    )
    assert scan.loss_at(default) < 0.03, f"n={n}: default loses {100 * scan.loss_at(default):.2f} %"


def test_force_velocity_is_locally_linear_near_steady_state():
    """Fig. 2c: a small external force changes the step length linearly (effective drag)."""
    geo = RobotGeometry(8)
    fv = force_velocity(BODY60, geo, np.linspace(-0.05, 0.05, 5))
    assert fv.slope_m_per_rel > 0, (
        f"pushing head-ward should lengthen the step, slope {fv.slope_m_per_rel}"
    )
    assert fv.linearity_error < 0.01, (
        f"step deviates from a straight line by {100 * fv.linearity_error:.2f} % of the step "
        f"(steps {np.round(fv.step_length_m, 5)} m, slope {fv.slope_m_per_rel:.4f} m per μmg)"
    )


@pytest.mark.parametrize("n", [6, 8])
def test_body_dominated_feet_slip_more_sideways_and_more_than_leg_dominated(n):
    """Fig. 3 (n = 6): body-dominated slip is (more) lateral, leg-dominated fore–aft and smaller.

    With 0.12 m legs the model reproduces the comparison at n = 6 and 8, not the paper's 'almost
    always Ψ = 0 or π', and at n = 4 body60 slips more fore–aft than leg30 (see
    tools/paper_checks.md, which also shows 0.06 m legs)."""
    batch = simulate_cycles([BODY60, LEG30], RobotGeometry(n), 128)
    s = gait_slip_summary(batch)
    body_fa, leg_fa = s["fore_aft_index"]
    body_path, leg_path = s["slip_path_bl"]
    assert body_fa < leg_fa, f"n={n}: fore-aft index body60 {body_fa:.3f} vs leg30 {leg_fa:.3f}"
    assert body_path > leg_path, (
        f"n={n}: slip path body60 {body_path:.3f} vs leg30 {leg_path:.3f} BL"
    )
