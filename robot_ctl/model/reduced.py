"""The paper's reduced models: Eq. 3 (mean stance friction), Eq. 4 (best stance window), Eq. 5
(effective drag γ0), the 1-D dynamic model of the Methods and the obstacle model (Eq. 6).

Reduced kinematics ("Kinematic model" section). Each module oscillates laterally, d = d_m sin τ,
and rotates against the direction of motion, θ = θ_m cos τ, with (converted to metres)

    d_m = n Θ_body / (2πξ)² · BL        θ_m = Θ_leg + atan(n Θ_body / (2πξ)).

The paper writes d_m = nΘ_body/(2πξ)² without a length: that is d_m in body lengths (a continuous
wave of curvature amplitude Θ_body per module pitch has lateral amplitude n²Θ_body L/(2πξ)²).
x is lateral (toward the left) and y anterior here, as in the paper's Eq. 2. A right foot, at
lateral −l cos θ and anterior l sin θ from the module, slips with

    v_x = ḋ + l θ̇ sin θ,     v_y = v + l θ̇ cos θ            (Eq. 2)

and the rigid pair's left foot (lateral +l cos θ, anterior −l sin θ) with v_x = ḋ − l θ̇ sin θ,
v_y = v − l θ̇ cos θ, which half a cycle later is the right foot's mirror image. Velocities here are
per radian of phase (m/rad); times 2πf they are m/s.

Friction. The paper writes the anterior friction as −μN sin(atan(v_y/v_x)), which equals
−μN sign(v_x) v_y/|v|: the sign(v_x) would make friction push along the slip whenever the foot moves
to the right. We implement Coulomb friction, −μN v_y/|v| (what the paper's atan means as a
four-quadrant angle); `printed=True` gives the formula as printed, for comparison.

Stance: the right foot is down for s1 ≤ τ < s1 + π, the left foot the other half cycle. Eq. 3 is the
integral of the right foot's f_y over its stance (not divided by π, as printed); its root v_ss is
the steady speed, and Eq. 5's γ0 the slope −df̄/dv there (also as printed, without 1/π).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.model.geometry import GRAVITY_M_S2, RobotGeometry

TWO_PI = 2.0 * math.pi
DEFAULT_QUADRATURE_POINTS = 2048
_BISECTION_STEPS = 80


@dataclass(frozen=True)
class ReducedGait:
    """Reduced kinematics of one gait: d_m (m), θ_m (rad), leg length l (m)."""

    d_m: float
    theta_m: float
    leg_length_m: float

    @classmethod
    def from_gait(
        cls, body_amp: float, leg_amp: float, geometry: RobotGeometry, xi: float = 1.0
    ) -> ReducedGait:
        """From Θ_body, Θ_leg (rad) and ξ on `geometry`, by the paper's formulas."""
        n = geometry.n_modules
        wave = n * body_amp / (TWO_PI * xi)
        return cls(
            d_m=wave / (TWO_PI * xi) * geometry.body_length_m,
            theta_m=leg_amp + math.atan(wave),
            leg_length_m=geometry.leg_length_m,
        )

    def foot_velocity(
        self, tau: np.ndarray, v: float | np.ndarray, side: str = "right"
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v_x lateral, v_y anterior) of a foot per rad of phase at phase τ, CoG speed v (m/rad).

        side "right" is the paper's Eq. 2; "left" the other foot of the rigid pair.
        """
        tau = np.asarray(tau, dtype=float)
        theta = self.theta_m * np.cos(tau)
        theta_dot = -self.theta_m * np.sin(tau)
        d_dot = self.d_m * np.cos(tau)
        sign = 1.0 if side == "right" else -1.0
        lever = self.leg_length_m * theta_dot
        return d_dot + sign * lever * np.sin(theta), v + sign * lever * np.cos(theta)


def anterior_friction(
    vx: np.ndarray, vy: np.ndarray, mu_n: float = 1.0, printed: bool = False
) -> np.ndarray:
    """Anterior friction f_y (N) on a slipping foot: −μN v_y/|v| (or the printed sin(atan) form).

    A foot that does not slip at all (v = 0) gets 0.
    """
    vx = np.asarray(vx, dtype=float)
    vy = np.asarray(vy, dtype=float)
    if printed:
        with np.errstate(divide="ignore", invalid="ignore"):
            return -mu_n * np.sin(np.arctan(vy / vx))
    speed = np.hypot(vx, vy)
    return -mu_n * np.where(speed > 0, vy / np.where(speed > 0, speed, 1.0), 0.0)


def mean_stance_force(
    gait: ReducedGait,
    v: float | np.ndarray,
    s1: float = 0.0,
    mu_n: float = 1.0,
    printed: bool = False,
    points: int = DEFAULT_QUADRATURE_POINTS,
) -> np.ndarray:
    """Eq. 3: f̄(v) = ∫_{s1}^{s1+π} f_y(τ, v) dτ of the right foot (N·rad), for CoG speed(s) v
    in m/rad (midpoint quadrature with `points` nodes)."""
    v = np.asarray(v, dtype=float)
    tau = s1 + (np.arange(points) + 0.5) * (math.pi / points)
    vx, vy = gait.foot_velocity(tau, v[..., None])
    f = anterior_friction(vx, vy, mu_n, printed)
    return f.sum(axis=-1) * (math.pi / points)


def steady_velocity(
    gait: ReducedGait,
    s1: float = 0.0,
    printed: bool = False,
    points: int = DEFAULT_QUADRATURE_POINTS,
) -> float:
    """v_ss (m/rad): the root of Eq. 3, f̄(v_ss) = 0, by bisection (f̄ decreases with v).

    Multiply by 2π for the step length in m/cycle. With `printed` the root may not be unique.
    """
    bound = gait.d_m + gait.leg_length_m * gait.theta_m + 1e-9
    lo, hi = -2.0 * bound, 2.0 * bound
    f_lo = mean_stance_force(gait, lo, s1, printed=printed, points=points)
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        f_mid = mean_stance_force(gait, mid, s1, printed=printed, points=points)
        if (f_mid > 0) == (f_lo > 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def steady_velocity_curve(gait: ReducedGait, s1: np.ndarray, points: int = 512) -> np.ndarray:
    """v_ss(s1) (m/rad) for an array of stance starts s1 (rad), vectorised bisection."""
    s1 = np.asarray(s1, dtype=float)
    bound = gait.d_m + gait.leg_length_m * gait.theta_m + 1e-9
    lo = np.full(s1.shape, -2.0 * bound)
    hi = np.full(s1.shape, 2.0 * bound)
    frac = (np.arange(points) + 0.5) / points
    tau = s1[..., None] + math.pi * frac
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        vx, vy = gait.foot_velocity(tau, mid[..., None])
        f = anterior_friction(vx, vy).sum(axis=-1)
        positive = f > 0
        lo = np.where(positive, mid, lo)
        hi = np.where(positive, hi, mid)
    return 0.5 * (lo + hi)


def optimal_stance_start(gait: ReducedGait, samples: int = 360) -> tuple[float, float]:
    """(s1, v_ss) maximising v_ss over the stance start s1 ∈ [0, 2π) (Eq. 4's variational
    problem), by a scan refined with golden-section search; s1 in rad, v_ss in m/rad."""
    grid = np.linspace(0.0, TWO_PI, samples, endpoint=False)
    values = steady_velocity_curve(gait, grid, points=256)
    k = int(np.argmax(values))
    a, b = grid[k] - TWO_PI / samples, grid[k] + TWO_PI / samples
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(40):
        c, d = b - ratio * (b - a), a + ratio * (b - a)
        fc, fd = steady_velocity_curve(gait, np.array([c, d]))
        if fc > fd:
            b = d
        else:
            a = c
    s1 = 0.5 * (a + b)
    return float(np.mod(s1, TWO_PI)), float(steady_velocity_curve(gait, np.array([s1]))[0])


def eq4_residual(gait: ReducedGait, s1: float, v: float) -> float:
    """Eq. 4's optimality condition f_y(s1 + π, v) − f_y(s1, v) for μN = 1 (zero at an optimum)."""
    start = gait.foot_velocity(np.array(s1), v)
    end = gait.foot_velocity(np.array(s1 + math.pi), v)
    return float(anterior_friction(*end) - anterior_friction(*start))


def drag_coefficient(
    gait: ReducedGait, v_ss: float, mu_n: float = 1.0, points: int = DEFAULT_QUADRATURE_POINTS
) -> float:
    """Eq. 5: γ0 = ∫_0^π (μN / v_ss) sin(atan(v_ss / |v_x|)) dτ (N·rad per m/rad), the paper's
    linearisation for lateral slip (v_x ≫ v_y); |v_x| so friction opposes slip on both sides."""
    tau = (np.arange(points) + 0.5) * (math.pi / points)
    vx, _ = gait.foot_velocity(tau, v_ss)
    integrand = np.sin(np.arctan(v_ss / np.abs(vx))) / v_ss if v_ss != 0 else 1.0 / np.abs(vx)
    return float(mu_n * np.sum(integrand) * (math.pi / points))


def drag_slope(
    gait: ReducedGait, v_ss: float, mu_n: float = 1.0, s1: float = 0.0, rel_step: float = 1e-3
) -> float:
    """−df̄/dv at v_ss from Eq. 3 itself (central difference), the exact counterpart of γ0."""
    h = rel_step * max(abs(v_ss), gait.d_m + gait.leg_length_m * gait.theta_m)
    f_plus = mean_stance_force(gait, v_ss + h, s1, mu_n)
    f_minus = mean_stance_force(gait, v_ss - h, s1, mu_n)
    return float(-(f_plus - f_minus) / (2.0 * h))


def body_drag(gamma0: float, n_modules: int) -> float:
    """Whole-body effective drag (N per m/rad): n feet in stance, each with the stance-average
    slope γ0/π (Eq. 5 is an integral over the π-long stance, the force balance is on its mean)."""
    return n_modules * gamma0 / math.pi


@dataclass(frozen=True)
class OneDimensionalRun:
    """The Methods' 1-D dynamic model integrated from rest: times (s), CoG speed v (m/s)."""

    t: np.ndarray
    v: np.ndarray
    freq_hz: float
    steps_per_cycle: int

    def cycle_means(self) -> np.ndarray:
        """Mean speed of each complete cycle (m/s)."""
        k = self.steps_per_cycle
        cycles = (self.v.size - 1) // k
        v = self.v[1 : cycles * k + 1].reshape(cycles, k)
        return v.mean(axis=1)


def simulate_one_dimensional(
    gait: ReducedGait,
    n_modules: int,
    freq_hz: float,
    mu: float,
    cycles: int = 10,
    xi: float = 1.0,
    s1: float = 0.0,
    steps_per_cycle: int = 400,
) -> OneDimensionalRun:
    """Integrate m v̇ = Σ_i f_y of module i's stance foot from v = 0 (RK4, fixed step).

    The Methods' equation with N = mg/n: v̇ = −(μg/n) Σ_{i=0}^{n−1} v_y/|v| of the foot in stance on
    module i at phase 2πft + 2πξi/n. As printed the right side has a + sign (f_y^all = −m v̇), which
    makes the equilibrium unstable; we use Newton's law m v̇ = f_y^all. Speeds in m/s.
    """
    if freq_hz <= 0 or mu <= 0:
        raise ValueError(f"freq_hz and mu must be > 0, got {freq_hz}, {mu}")
    omega = TWO_PI * freq_hz
    offsets = TWO_PI * xi * np.arange(n_modules) / n_modules
    dt = 1.0 / (freq_hz * steps_per_cycle)

    def accel(t: float, v: float) -> float:
        phase = omega * t + offsets
        right = np.mod(phase - s1, TWO_PI) < math.pi
        vx_r, vy_r = gait.foot_velocity(phase, v / omega, "right")
        vx_l, vy_l = gait.foot_velocity(phase, v / omega, "left")
        vx = np.where(right, vx_r, vx_l)
        vy = np.where(right, vy_r, vy_l)
        return float(anterior_friction(vx, vy).sum() * mu * GRAVITY_M_S2 / n_modules)

    steps = cycles * steps_per_cycle
    t = np.arange(steps + 1) * dt
    v = np.zeros(steps + 1)
    for k in range(steps):
        tk, vk = t[k], v[k]
        k1 = accel(tk, vk)
        k2 = accel(tk + 0.5 * dt, vk + 0.5 * dt * k1)
        k3 = accel(tk + 0.5 * dt, vk + 0.5 * dt * k2)
        k4 = accel(tk + dt, vk + dt * k3)
        v[k + 1] = vk + dt * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    return OneDimensionalRun(t, v, freq_hz, steps_per_cycle)


def one_dimensional_instant_mean(gait: ReducedGait, n: int, points: int = 2048) -> float:
    """Cycle mean (m/rad) of the speed at which the 1-D model's n stance feet balance at every
    instant: the Methods' dynamic model's limit as inertia vanishes (Ω → 0). Vectorised
    bisection over `points` phases."""
    tau = (np.arange(points) + 0.5) * TWO_PI / points
    phase = tau[:, None] + TWO_PI * np.arange(n)[None, :] / n
    right = np.mod(phase, TWO_PI) < math.pi
    lo, hi = np.full(points, -1.0), np.full(points, 1.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        vx_r, vy_r = gait.foot_velocity(phase, mid[:, None], "right")
        vx_l, vy_l = gait.foot_velocity(phase, mid[:, None], "left")
        force = anterior_friction(np.where(right, vx_r, vx_l), np.where(right, vy_r, vy_l))
        push = force.sum(axis=1) > 0
        lo, hi = np.where(push, mid, lo), np.where(push, hi, mid)
    return float(np.mean(0.5 * (lo + hi)))


def obstacle_step_stats(
    v_ss: float,
    drag: float,
    force_n: float,
    n_modules: int,
    density: float,
    beta: float,
    printed: bool = False,
) -> tuple[float, float]:
    """Eq. 6: mean and standard deviation of the speed among obstacles (units of v_ss).

    An obstacle pushes back with F sin β (β = atan(Θ_leg/Θ_body) stands in for the slip angle), when
    at least one leg meets one, which happens with probability nρ (h(y) = 1 for y < nρ, y ~ U(0,1)).
    The speed is v_ss − F sin β h / γ, so its mean is v_ss − (F/γ) sin β · nρ and its standard
    deviation (F/γ) sin β · sqrt(nρ(1 − nρ)). The paper prints the mean with (1 − nρ), which would
    be the chance of meeting *no* obstacle; `printed=True` reproduces that. `drag` is the
    whole-body γ (force per unit of v_ss, e.g. `body_drag`). Raises ValueError unless 0 ≤ nρ ≤ 1.
    """
    p = n_modules * density
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"n·rho must lie in [0, 1] (a probability), got {p}")
    if drag <= 0:
        raise ValueError(f"drag must be > 0, got {drag}")
    push = force_n / drag * math.sin(beta)
    mean = v_ss - push * ((1.0 - p) if printed else p)
    return mean, push * math.sqrt(p * (1.0 - p))
