"""The dynamic full model: mechanics, an independent integrator, and its steady state against the
quasi-static step length (and the Methods' 1-D model against Eq. 3's v_ss)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model import se2
from robot_ctl.model.dynamic import simulate_dynamic
from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry
from robot_ctl.model.kinematics import body_shape, sample_shape
from robot_ctl.model.quasistatic import simulate_cycles
from robot_ctl.model.reduced import (
    ReducedGait,
    one_dimensional_instant_mean,
    simulate_one_dimensional,
    steady_velocity,
)

D = math.radians
TWO_PI = 2 * math.pi
BODY60 = GaitParams("body60", D(60), 0.0)
GEO6 = RobotGeometry(6)
GRID_FREQS = [0.25, 0.5, 1.0, 2.0] * 2
GRID_MUS = [0.1] * 4 + [0.6] * 4


def inertia_number(freq: float, mu: float, geo: RobotGeometry) -> float:
    """Ω = (2πf)² L / (μ g): shape accelerations over the friction deceleration."""
    return (TWO_PI * freq) ** 2 * geo.module_length_m / (mu * GRAVITY_M_S2)


def freq_for(omega: float, mu: float, geo: RobotGeometry) -> float:
    """The gait frequency (Hz) with inertia number `omega` at friction `mu`."""
    return math.sqrt(omega * mu * GRAVITY_M_S2 / geo.module_length_m) / TWO_PI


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
    freqs = [freq_for(o, 0.6, GEO6) for o in omega]
    run = simulate_dynamic(BODY60, GEO6, freqs, mu, cycles=3)
    ratio = run.steady_step_m / quasi_static_step
    assert np.all(np.abs(ratio - 1) < 0.01), (
        f"Ω {omega} → dynamic/quasi-static {np.round(ratio, 4)}"
    )
    assert abs(ratio[0] - 1) < 0.002


def test_the_motion_depends_on_frequency_and_friction_only_through_omega():
    """Dimensional analysis: at equal Ω = (2πf)²L/(μg), μ = 0.1 and 0.6 give the same cycles."""
    omega = 0.5
    freqs = [freq_for(omega, mu, GEO6) for mu in (0.1, 0.6)]
    run = simulate_dynamic(BODY60, GEO6, freqs, [0.1, 0.6], cycles=2)
    a, b = run.cycle_step_m
    assert np.allclose(a, b, rtol=1e-7), f"Ω = {omega}: μ 0.1 steps {a}, μ 0.6 steps {b}"


# --- An independent integrator of the same equations -------------------------------------------
# World frame, explicit RK4, Newton–Euler about the body-frame origin X with a general momentum
# map (no use of "X is the CoG" or "Σ module spins = 0"): P = Σ m_i ṙ_i, L_X = Σ m_i (r_i − X) × ṙ_i
# + Σ I_i (θ̇ + φ̇_i); dP/dt = Σ F_j, dL_X/dt = Σ (p_j − X) × F_j − Ẋ × P. Shape at the exact time.


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _rot(angle: float, v: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.stack((c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]), -1)


def _perp(v: np.ndarray) -> np.ndarray:
    return np.stack((-v[..., 1], v[..., 0]), -1)


def rk4_cycle_steps(
    gait: GaitParams,
    geo: RobotGeometry,
    freq: float,
    mu: float,
    eps: float,
    cycles: int,
    steps_per_cycle: int,
) -> np.ndarray:
    """Per-cycle step lengths (m) of the regularised-Coulomb dynamics from rest, by RK4."""
    gen = GaitGenerator(gait, geo.n_modules)
    m_i = np.full(geo.n_modules, geo.module_mass_kg)
    i_i = m_i * geo.module_length_m**2 / 12
    w_rate = TWO_PI * freq
    weight = geo.mass_kg * GRAVITY_M_S2

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        theta, momentum, ang = y[2], y[3:5], y[5]
        tau = w_rate * t
        h = 1e-6
        s = gen.sample(np.array([tau, tau - h, tau + h]))
        sh = body_shape(s.body, s.leg_l, s.leg_r, geo)
        centers, feet = sh.centers, sh.feet.reshape(3, -1, 2)
        stance = np.stack((s.contact_l[0], s.contact_r[0]), -1).reshape(-1)
        rc = _rot(theta, centers[0])
        rc_dot = _rot(theta, centers[2] - centers[1]) * (w_rate / (2 * h))
        spin_dot = (sh.headings[2] - sh.headings[1]) * (w_rate / (2 * h))
        mass = np.zeros((3, 3))
        mass[0, 0] = mass[1, 1] = m_i.sum()
        mass[0:2, 2] = (m_i[:, None] * _perp(rc)).sum(0)
        mass[2, 0:2] = (m_i[:, None] * np.stack((-rc[:, 1], rc[:, 0]), -1)).sum(0)
        mass[2, 2] = (m_i * (rc**2).sum(-1) + i_i).sum()
        shape_mom = np.concatenate(
            ((m_i[:, None] * rc_dot).sum(0), [(m_i * _cross(rc, rc_dot) + i_i * spin_dot).sum()])
        )
        q = np.linalg.solve(mass, np.array([momentum[0], momentum[1], ang]) - shape_mom)
        rf = _rot(theta, feet[0])
        v = q[:2] + q[2] * _perp(rf) + _rot(theta, feet[2] - feet[1]) * (w_rate / (2 * h))
        w = np.where(stance, mu * weight / stance.sum(), 0.0)
        force = -(w / np.sqrt((v**2).sum(-1) + eps**2))[:, None] * v
        torque = _cross(rf, force).sum() - _cross(q[:2], momentum)
        return np.array([q[0], q[1], q[2], *force.sum(0), torque])

    dt = 1 / (freq * steps_per_cycle)
    y = np.zeros(6)
    traj = np.zeros((cycles * steps_per_cycle + 1, 3))
    for k in range(cycles * steps_per_cycle):
        t = k * dt
        k1 = rhs(t, y)
        k2 = rhs(t + dt / 2, y + dt / 2 * k1)
        k3 = rhs(t + dt / 2, y + dt / 2 * k2)
        k4 = rhs(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        traj[k + 1] = y[:3]
    disp = np.diff(traj[::steps_per_cycle, :2], axis=0)
    axis = se2.unit_heading(traj[1:, 2].reshape(cycles, steps_per_cycle)).mean(1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return np.einsum("ck,ck->c", disp, axis)


def slip_eps(gait: GaitParams, geo: RobotGeometry, freq: float, rel: float) -> float:
    """rel × the RMS foot shape speed at `freq` (m/s), as simulate_dynamic's default uses it."""
    tau = (np.arange(384) + 0.5) * TWO_PI / 384
    vel = sample_shape(GaitGenerator(gait, geo.n_modules), tau, geo).feet_vel
    return rel * float(np.sqrt(np.mean(np.sum(vel**2, axis=-1)))) * TWO_PI * freq


def _compare_integrators(freq: float, mu: float, cycles: int, rk_steps: int) -> None:
    eps = slip_eps(BODY60, GEO6, freq, 1e-2)  # 1e-2: RK4 is explicit, keep it affordable
    rk = rk4_cycle_steps(BODY60, GEO6, freq, mu, eps, cycles, rk_steps)
    implicit = simulate_dynamic(
        BODY60, GEO6, [freq], [mu], cycles=cycles, steps_per_cycle=768, slip_eps_m_s=eps
    ).cycle_step_m[0]
    assert np.allclose(implicit, rk, rtol=1e-3), (
        f"μ {mu}, f {freq} Hz: implicit {np.round(implicit, 5)} vs RK4 {np.round(rk, 5)}"
    )


def test_implicit_steps_agree_with_an_independent_rk4_integration():
    """Ω = 6.8 (μ 0.1, 1 Hz), where the step is 3 % below the quasi-static one."""
    _compare_integrators(1.0, 0.1, cycles=2, rk_steps=600)


@pytest.mark.slow
def test_implicit_steps_agree_with_rk4_where_the_step_is_4_percent_long():
    """Ω = 0.43 (μ 0.1, 0.25 Hz), the stiff end (RK4 needs 6000 steps per cycle; ~20 s)."""
    _compare_integrators(0.25, 0.1, cycles=3, rk_steps=6000)


# --- The requested grid ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def requested_grid(quasi_static_step):
    """μ ∈ {0.1, 0.6} × f ∈ {0.25, 0.5, 1, 2} Hz, 12 cycles from rest (one batch)."""
    run = simulate_dynamic(BODY60, GEO6, GRID_FREQS, GRID_MUS, cycles=12)
    return run, quasi_static_step


def test_dynamic_steady_state_against_quasi_static_on_the_requested_grid(requested_grid, capsys):
    """Prints, for each (μ, f), the steady step over the quasi-static one and the cycles it took.

    Physics of the model, not a numerical error (tools/paper_checks.md §3): the ratio depends on
    Ω = (2πf)²L/(μg) alone; it is within 2 % for Ω ≤ 0.2 (μ = 0.6 at 0.25 Hz on this grid) and
    near Ω ≈ 2 (μ = 0.1 at 0.5 Hz), +3–4 % around Ω ≈ 0.3–1 (CoG momentum smooths the velocity
    and Coulomb friction is nonlinear) and −4 % for Ω ≳ 8 (yaw inertia).
    """
    run, qs = requested_grid
    ratio = run.steady_step_m / qs
    to_qs = run.cycles_to_converge(qs)
    to_limit = run.cycles_to_converge(run.steady_step_m)
    cycles = run.cycle_step_m.shape[1]
    omegas = np.array(
        [inertia_number(f, m, GEO6) for f, m in zip(GRID_FREQS, GRID_MUS, strict=True)]
    )
    rows = []
    for b in range(ratio.size):
        settled = str(to_qs[b]) if to_qs[b] <= cycles else "never"
        rows.append(
            f"mu={run.mu[b]:.1f} f={run.freq_hz[b]:.2f} Hz  Omega={omegas[b]:6.2f}  "
            f"dynamic/quasi-static={ratio[b]:.4f}  cycles to within 2% of QS={settled}  "
            f"cycles to its limit cycle (2%)={to_limit[b]}"
        )
    table = "\n".join(rows)
    with capsys.disabled():
        print(f"\nbody60, n = 6, dynamic full model from rest, {cycles} cycles:\n{table}")
    small = omegas <= 0.2
    assert np.all(np.abs(ratio[small] - 1) < 0.02), table
    assert np.all(np.abs(ratio - 1) < 0.05), table
    # Every run has reached its limit cycle (the last two cycles agree).
    last = run.cycle_step_m[:, -1] / run.cycle_step_m[:, -2]
    assert np.all(np.abs(last - 1) < 2e-3), f"{table}\nlast/previous cycle: {last}"
    # Not a tautology: inertia does move the step by more than 2 % somewhere on the grid.
    assert np.abs(ratio - 1).max() > 0.03, table


def test_translational_inertia_lengthens_the_step_and_yaw_inertia_shortens_it(quasi_static_step):
    """Decomposition at μ = 0.6: with only the CoG's momentum (yaw quasi-static) the step is
    2–3.5 % long from Ω ≈ 0.3 on; with only yaw inertia it is within 1 % up to Ω ≈ 1 and ~3 %
    short at Ω ≳ 4."""
    omegas = np.array([0.3, 1.0, 4.0])
    freqs = [freq_for(o, 0.6, GEO6) for o in omegas]
    mus = [0.6] * 3
    trans = simulate_dynamic(BODY60, GEO6, freqs, mus, cycles=3, rotational_inertia_scale=0.0)
    yaw = simulate_dynamic(BODY60, GEO6, freqs, mus, cycles=3, translational_inertia_scale=0.0)
    r_trans = trans.steady_step_m / quasi_static_step
    r_yaw = yaw.steady_step_m / quasi_static_step
    text = f"Ω {omegas}: CoG inertia only {np.round(r_trans, 4)}, yaw only {np.round(r_yaw, 4)}"
    assert np.all((r_trans > 1.015) & (r_trans < 1.04)), text
    assert np.all(np.abs(r_yaw[:2] - 1) < 0.01), text
    assert r_yaw[2] < 0.98, text


@pytest.mark.slow
def test_low_friction_fast_gait_reaches_its_true_limit_cycle(quasi_static_step, capsys):
    """μ = 0.1 at 2 Hz (Ω = 27), 30 cycles: the limit cycle is 3.8 % short of quasi-static."""
    run = simulate_dynamic(BODY60, GEO6, [2.0], [0.1], cycles=30)
    steps = run.cycle_step_m[0] / quasi_static_step
    to_limit = int(run.cycles_to_converge(run.steady_step_m)[0])
    with capsys.disabled():
        print(
            f"\nμ 0.1, 2 Hz: cycles/QS {np.round(steps, 4)}; "
            f"within 2 % of its limit from cycle {to_limit}"
        )
    assert abs(steps[-1] / steps[-2] - 1) < 1e-6
    assert 0.95 < steps[-1] < 0.975
    assert to_limit <= 8


def test_low_friction_floor_reaches_its_limit_cycle_within_about_one_cycle(requested_grid):
    """Fig. 2b: on μ = 0.1 the slow gaits settle after the first cycle."""
    run, _ = requested_grid
    to_limit = run.cycles_to_converge(run.steady_step_m)
    low = (run.mu == 0.1) & (run.freq_hz <= 0.5)
    assert np.all(to_limit[low] <= 2), f"cycles to limit cycle at μ=0.1, f≤0.5 Hz: {to_limit[low]}"
    first = run.cycle_step_m[:, 0] / run.steady_step_m
    assert np.all(first[low] < 1.0), f"first cycle should be a transient from rest: {first[low]}"


# --- The Methods' 1-D dynamic model against its own v_ss ---------------------------------------


def test_one_dimensional_model_meets_eq3_within_2_percent_on_the_grid(capsys):
    """The Methods' 1-D model: its limit cycle is 2πf·v_ss (Eq. 3, the balance at constant speed)
    as Ω → ∞ and the mean of the instantaneous balance (2 % faster) as Ω → 0; on the grid
    (Ω ≥ 0.07) it stays within 2 % of v_ss."""
    red = ReducedGait.from_gait(D(60), 0.0, GEO6)
    v_ss = steady_velocity(red)
    rows, ratios = [], []
    for f, mu in zip(GRID_FREQS, GRID_MUS, strict=True):
        cycles = 16 if inertia_number(f, mu, GEO6) > 10 else 4
        run = simulate_one_dimensional(red, 6, f, mu, cycles=cycles, steps_per_cycle=200)
        means = run.cycle_means() / (TWO_PI * f * v_ss)
        bad = np.flatnonzero(np.abs(means - 1) > 0.02)
        within = (
            "never" if bad.size and bad[-1] == cycles - 1 else str(bad[-1] + 2 if bad.size else 1)
        )
        ratios.append(means[-1])
        rows.append(
            f"mu={mu:.1f} f={f:.2f} Hz  Omega={inertia_number(f, mu, GEO6):6.2f}  "
            f"1-D limit cycle/(2 pi f v_ss)={means[-1]:.4f}  cycles to within 2%={within}"
        )
    instant = one_dimensional_instant_mean(red, 6) / v_ss
    slow = simulate_one_dimensional(
        red, 6, freq_for(0.02, 0.6, GEO6), 0.6, cycles=2, steps_per_cycle=4000
    )
    slow_ratio = slow.cycle_means()[-1] / (TWO_PI * slow.freq_hz * v_ss)
    table = "\n".join(rows)
    with capsys.disabled():
        print(
            f"\nMethods' 1-D model, body60 n = 6:\n{table}\n"
            f"Omega = 0.02: {slow_ratio:.4f}; instantaneous balance mean {instant:.4f}"
        )
    assert np.all(np.abs(np.array(ratios) - 1) < 0.02), table
    assert abs(ratios[3] - 1) < 0.002, table  # Ω = 27: the constant-speed balance, Eq. 3
    assert instant > 1.015 and abs(slow_ratio / instant - 1) < 0.003, (slow_ratio, instant)
