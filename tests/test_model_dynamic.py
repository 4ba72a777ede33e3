"""The dynamic full model: mechanics, and its steady state against the quasi-static step length."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model import se2
from robot_ctl.model.dynamic import simulate_dynamic
from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry
from robot_ctl.model.kinematics import sample_shape
from robot_ctl.model.quasistatic import simulate_cycles

D = math.radians
BODY60 = GaitParams("body60", D(60), 0.0)
GEO6 = RobotGeometry(6)


def inertia_number(freq: float, mu: float, geo: RobotGeometry) -> float:
    """Ω = (2πf)² L / (μ g): shape accelerations over the friction deceleration."""
    return (2 * math.pi * freq) ** 2 * geo.module_length_m / (mu * GRAVITY_M_S2)


@pytest.fixture(scope="module")
def quasi_static_step() -> float:
    return float(simulate_cycles([BODY60], GEO6, 768).step_length_m[0])


def test_without_friction_the_cog_stays_and_angular_momentum_stays_zero():
    geo = RobotGeometry(5)
    gait = GaitParams("g", D(50), D(20))
    run = simulate_dynamic(gait, geo, [1.0], [1e-9], cycles=1, steps_per_cycle=1000)
    pose = run.pose[0]
    tau = np.linspace(0, 2 * math.pi, 1001)
    shape = sample_shape(GaitGenerator(gait, 5), tau, geo).shape
    centers = se2.to_world(shape.centers, pose)
    headings = shape.headings + pose[:, 2:3]
    dt = run.t[0, 1] - run.t[0, 0]
    vel = np.gradient(centers, dt, axis=0)
    spin = np.gradient(headings, dt, axis=0)
    m = geo.module_mass_kg
    rel = centers - centers.mean(axis=1, keepdims=True)
    ang = (m * (rel[..., 0] * vel[..., 1] - rel[..., 1] * vel[..., 0])).sum(1)
    ang += m * geo.module_length_m**2 / 12 * spin.sum(1)
    scale = m * geo.module_length_m**2 * 2 * math.pi * geo.n_modules
    assert np.abs(ang[3:-3]).max() < 1e-6 * scale
    assert np.abs(centers.mean(axis=1) - centers[0].mean(axis=0)).max() < 1e-12


def test_steady_state_tends_to_the_quasi_static_step_as_inertia_vanishes(quasi_static_step):
    mu = np.full(3, 0.6)
    omega = np.array([0.01, 0.05, 0.1])
    freqs = np.sqrt(omega * mu * GRAVITY_M_S2 / GEO6.module_length_m) / (2 * math.pi)
    run = simulate_dynamic(BODY60, GEO6, freqs, mu, cycles=3)
    ratio = run.steady_step_m / quasi_static_step
    assert np.all(np.abs(ratio - 1) < 0.01), (
        f"Ω {omega} → dynamic/quasi-static {np.round(ratio, 4)}"
    )
    assert abs(ratio[0] - 1) < 0.002


@pytest.fixture(scope="module")
def requested_grid(quasi_static_step):
    """μ ∈ {0.1, 0.6} × f ∈ {0.25, 0.5, 1, 2} Hz, 8 cycles from rest (one batch)."""
    freqs = [0.25, 0.5, 1.0, 2.0] * 2
    mus = [0.1] * 4 + [0.6] * 4
    run = simulate_dynamic(BODY60, GEO6, freqs, mus, cycles=8)
    return run, quasi_static_step


def test_dynamic_steady_state_against_quasi_static_on_the_requested_grid(requested_grid, capsys):
    """Prints, for each (μ, f), the steady step over the quasi-static one and the cycles it took.

    Measured (pitch 0.17 m): within 2 % where the inertia number Ω = (2πf)²L/(μg) ≲ 0.2, i.e. only
    μ = 0.6 at 0.25 Hz of this grid; 3–4 % off around Ω ~ 0.3–1.7 and at Ω = 27 (μ = 0.1, 2 Hz),
    which has not settled after 8 cycles either. See tools/paper_checks.md §3.
    """
    run, qs = requested_grid
    ratio = run.steady_step_m / qs
    to_qs = run.cycles_to_converge(qs)
    to_limit = run.cycles_to_converge(run.steady_step_m)
    rows = []
    for b in range(ratio.size):
        f, mu = run.freq_hz[b], run.mu[b]
        settled = str(to_qs[b]) if to_qs[b] <= 8 else "never"
        rows.append(
            f"mu={mu:.1f} f={f:.2f} Hz  Omega={inertia_number(f, mu, GEO6):6.2f}  "
            f"dynamic/quasi-static={ratio[b]:.4f}  cycles to within 2% of QS={settled}  "
            f"cycles to limit cycle={to_limit[b]}"
        )
    with capsys.disabled():
        print("\nbody60, n = 6, dynamic full model from rest:\n  " + "\n  ".join(rows))
    table = "\n".join(rows)
    omegas = np.array(
        [inertia_number(f, m, GEO6) for f, m in zip(run.freq_hz, run.mu, strict=True)]
    )
    small = omegas <= 0.2
    assert np.all(np.abs(ratio[small] - 1) < 0.02), table
    assert np.all(np.abs(ratio - 1) < 0.08), table
    # The comparison can fail: at the largest Ω inertia visibly shifts the step length.
    assert abs(ratio[np.argmax(omegas)] - 1) > 0.02, table


def test_low_friction_floor_reaches_its_limit_cycle_within_about_one_cycle(requested_grid):
    """Fig. 2b: on μ = 0.1 the slow gaits settle after the first cycle."""
    run, _ = requested_grid
    to_limit = run.cycles_to_converge(run.steady_step_m)
    low = (run.mu == 0.1) & (run.freq_hz <= 0.5)
    assert np.all(to_limit[low] <= 2), f"cycles to limit cycle at μ=0.1, f≤0.5 Hz: {to_limit[low]}"
    first = run.cycle_step_m[:, 0] / run.steady_step_m
    assert np.all(first[low] < 1.0), f"first cycle should be a transient from rest: {first[low]}"
