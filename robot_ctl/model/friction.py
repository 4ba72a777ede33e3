"""Batched solver for the body twist under Coulomb friction at the stance feet.

For B independent problems, foot j of problem b sits at p_j (body frame, m) and moves with the shape
velocity b_j; a body twist t = (u_x, u_y, ω) adds u + ω ẑ × p_j, so the foot slips with

    v_j(t) = A_j t + b_j,   A_j = [[1, 0, −p_y], [0, 1, p_x]].

Coulomb friction −w_j v_j/|v_j| (w_j = μN_j) is the negative gradient of the dissipation
Σ w_j |v_j|, so force and torque balance ⇔ the twist minimises

    Φ(t) = Σ_j w_j sqrt(|v_j|² + ε²) + ½ (t − t_p)ᵀ diag(k) (t − t_p) − eᵀ t,

a convex function. The quasi-static model has k = 0 and e the external load (force x, y and torque
on the body, body frame); the implicit time step of the dynamic model adds the inertial term with
k = (m, m, I)/dt and t_p the predicted twist. ε smooths the kink of |v| at zero slip: the
quasi-static solve walks it down from 10 % of the problem's speed scale to 1e-7 of it
(continuation), taking safeguarded Newton steps (ridge on a singular Hessian, Armijo backtracking)
on every problem at once.

Callers may add one more convex term to Φ (`ConvexTerm`: its value, gradient and Hessian in the
twist, smoothed with the same ε), e.g. the bricks of `sim_backend.obstacles`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from robot_ctl.errors import UsageError

MAX_MU = 10.0
"""The largest friction coefficient the commands take (rubber on rough ground is about 1)."""
MIN_MU = 1e-3
"""The smallest: below, the torques' N = μN/μ and the solve lose their digits (μ 1e-320 once
gave a step of 0 m); ice on ice is about 0.02."""


def require_mu(mu: float, flag: str = "--mu") -> float:
    """`mu` when it is a friction coefficient the commands take (`MIN_MU`..`MAX_MU`); else
    UsageError naming `flag`, the range and an example."""
    if math.isfinite(mu) and MIN_MU <= mu <= MAX_MU:
        return mu
    raise UsageError(
        f"{flag} {mu:g} is outside [{MIN_MU:g}, {MAX_MU:g}]",
        f"pass the floor's friction coefficient, e.g. {flag} 0.5",
    )


QUASI_STATIC_EPS_LEVELS = (1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-7)
_ARMIJO = 1e-4
_MAX_HALVINGS = 40
_RIDGE = 1e-12


@dataclass(frozen=True)
class TwistProblem:
    """B problems of F feet: points and shape velocities (B, F, 2), friction weights w = μN (B, F).

    Units are the caller's (m and m/rad for the quasi-static model, m and m/s for the dynamic one);
    weights are in N, zero for a foot in swing.
    """

    points: np.ndarray
    shape_vel: np.ndarray
    weights: np.ndarray

    def __post_init__(self) -> None:
        b, f, two = self.points.shape
        if two != 2 or self.shape_vel.shape != (b, f, 2) or self.weights.shape != (b, f):
            raise ValueError(
                f"points {self.points.shape}, shape_vel {self.shape_vel.shape} and weights "
                f"{self.weights.shape} must be (B, F, 2), (B, F, 2) and (B, F)"
            )


class ConvexTerm(Protocol):
    """An extra convex term of Φ for the B problems of a `solve_twists` call."""

    def evaluate(
        self, rows: np.ndarray, twist: np.ndarray, eps: np.ndarray, need_hessian: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The term's value (R,) for problems `rows` (R,) at twists (R, 3), smoothed at speeds
        `eps` (R,); when asked also its gradient (R, 3) and Hessian (R, 3, 3) (else None)."""
        ...


@dataclass(frozen=True)
class TwistSolution:
    """Twists (B, 3) with Newton iterations used and the final Newton decrement² per problem."""

    twist: np.ndarray
    iterations: int
    decrement: np.ndarray


def slip_velocities(problem: TwistProblem, twist: np.ndarray) -> np.ndarray:
    """Foot slip velocities v_j = A_j t + b_j, shape (B, F, 2)."""
    p = problem.points
    t = np.asarray(twist, dtype=float)
    vx = problem.shape_vel[..., 0] + t[:, None, 0] - t[:, None, 2] * p[..., 1]
    vy = problem.shape_vel[..., 1] + t[:, None, 1] + t[:, None, 2] * p[..., 0]
    return np.stack((vx, vy), axis=-1)


def friction_forces(
    problem: TwistProblem, twist: np.ndarray, eps: float | np.ndarray = 0.0
) -> np.ndarray:
    """Each foot's friction −w_j v_j / sqrt(|v_j|² + ε²), shape (B, F, 2), for the twists (B, 3).

    ε (scalar or (B,), the problem's speed unit): exact Coulomb for ε = 0 (zero where a foot does
    not slip at all); with the ε a solve ended at, the forces of its twists balance.
    """
    v = slip_velocities(problem, twist)
    e = np.broadcast_to(np.asarray(eps, dtype=float), problem.weights.shape[:1])
    speed = np.sqrt(np.einsum("bfk,bfk->bf", v, v) + (e * e)[:, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(speed > 0, problem.weights / np.where(speed > 0, speed, 1.0), 0.0)
    return -scale[..., None] * v


def friction_wrench(problem: TwistProblem, twist: np.ndarray, eps: float = 0.0) -> np.ndarray:
    """Net friction force (x, y) and torque about the body origin, (B, 3), for the given twists
    (`friction_forces` summed)."""
    f = friction_forces(problem, twist, eps)
    p = problem.points
    torque = (p[..., 0] * f[..., 1] - p[..., 1] * f[..., 0]).sum(axis=-1)
    return np.concatenate((f.sum(axis=1), torque[:, None]), axis=1)


def speed_scale(problem: TwistProblem) -> np.ndarray:
    """Weighted RMS shape speed of the stance feet per problem (B,), the unit for ε and tolerances;
    falls back to the RMS over all feet, then to 1, where that is zero."""
    w = problem.weights
    sq = np.einsum("bfk,bfk->bf", problem.shape_vel, problem.shape_vel)
    w_sum = w.sum(axis=1)
    rms_stance = np.sqrt((w * sq).sum(axis=1) / np.where(w_sum > 0, w_sum, 1.0))
    rms_all = np.sqrt(sq.mean(axis=1))
    scale = np.where(rms_stance > 0, rms_stance, rms_all)
    return np.where(scale > 0, scale, 1.0)


def least_squares_twist(problem: TwistProblem) -> np.ndarray:
    """The twist minimising Σ w_j |v_j|² (viscous friction), a good start for Newton, (B, 3)."""
    hess, grad = _quadratic_parts(problem, np.zeros((problem.points.shape[0], 3)))
    return -_solve(hess, grad)


@dataclass
class NewtonSetup:
    """What `solve_twists` starts from: the ε levels (each (B,)), the inertial stiffness `k`,
    predicted twist `tp` and external load `ext` (each (B, 3), zeros when not given), the
    starting twists `t` (B, 3) and the per-problem stopping tolerance `tol` (B,)."""

    levels: list[np.ndarray]
    k: np.ndarray
    tp: np.ndarray
    ext: np.ndarray
    t: np.ndarray
    tol: np.ndarray


def newton_setup(
    problem: TwistProblem,
    eps: float | np.ndarray | None,
    stiffness: np.ndarray | None,
    twist_pred: np.ndarray | None,
    external: np.ndarray | None,
    start: np.ndarray | None,
    eps_levels: Sequence[float],
    rel_tol: float,
) -> NewtonSetup:
    """The inputs of `solve_twists` turned into its starting state (`NewtonSetup`); shared by
    every implementation of the method (`sim_backend.twist_solver`), so that they agree."""
    b = problem.points.shape[0]
    scale = speed_scale(problem)
    if eps is None:
        levels = [scale * lvl for lvl in eps_levels]
    else:
        levels = [np.broadcast_to(np.asarray(eps, dtype=float), (b,)).copy()]
    k = np.zeros((b, 3)) if stiffness is None else np.asarray(stiffness, dtype=float)
    tp = np.zeros((b, 3)) if twist_pred is None else np.asarray(twist_pred, dtype=float)
    ext = np.zeros((b, 3)) if external is None else np.asarray(external, dtype=float)
    if start is not None:
        t = np.array(start, dtype=float)
    elif twist_pred is not None:
        t = tp.copy()
    else:
        t = least_squares_twist(problem)
    w_sum = problem.weights.sum(axis=1) + (k[:, :2].sum(axis=1) * scale)
    tol = rel_tol * np.maximum(w_sum, 1e-300) * scale
    return NewtonSetup(levels, k, tp, ext, t, tol)


def solve_twists(
    problem: TwistProblem,
    *,
    eps: float | np.ndarray | None = None,
    stiffness: np.ndarray | None = None,
    twist_pred: np.ndarray | None = None,
    external: np.ndarray | None = None,
    start: np.ndarray | None = None,
    extra: ConvexTerm | None = None,
    eps_levels: Sequence[float] = QUASI_STATIC_EPS_LEVELS,
    max_iter_per_level: int = 40,
    rel_tol: float = 1e-13,
) -> TwistSolution:
    """Minimise Φ (module docstring) for every problem at once; returns the twists (B, 3).

    eps: smoothing speed (scalar or (B,)); None runs the continuation over `eps_levels` (relative
    to `speed_scale`; the quasi-static 1e-1 … 1e-7 by default). extra: one more convex term of Φ
    (`ConvexTerm`), None for none. stiffness (B, 3) and twist_pred (B, 3): the inertial term
    (None for none).
    external (B, 3): external force and torque on the body (body frame). start: initial twists
    (default: twist_pred, else the least-squares twist). Stops a problem when its Newton decrement²
    falls below rel_tol × Σw × scale (or after `max_iter_per_level` steps per ε level).
    """
    b = problem.points.shape[0]
    setup = newton_setup(problem, eps, stiffness, twist_pred, external, start, eps_levels, rel_tol)
    levels, k, tp, ext, t, tol = setup.levels, setup.k, setup.tp, setup.ext, setup.t, setup.tol
    decrement = np.zeros(b)
    total_iter = 0
    for eps_level in levels:
        active = np.arange(b)
        for _ in range(max_iter_per_level):
            if active.size == 0:
                break
            total_iter += 1
            sub = TwistProblem(
                problem.points[active], problem.shape_vel[active], problem.weights[active]
            )
            e_a, k_a, tp_a, ext_a = eps_level[active], k[active], tp[active], ext[active]
            t_a = t[active]
            value, grad, hess = _objective(
                sub, t_a, e_a, k_a, tp_a, ext_a, extra, active, need_hessian=True
            )
            assert grad is not None and hess is not None  # asked for
            step = -_solve(hess, grad)
            slope = np.einsum("bi,bi->b", grad, step)
            decrement[active] = -slope
            done = -slope <= tol[active]
            alpha = np.ones(active.size)
            pending = ~done
            for _ in range(_MAX_HALVINGS):
                if not pending.any():
                    break
                idx = np.flatnonzero(pending)
                trial = t_a[idx] + alpha[idx, None] * step[idx]
                sub_p = TwistProblem(sub.points[idx], sub.shape_vel[idx], sub.weights[idx])
                new_value = _objective(
                    sub_p,
                    trial,
                    e_a[idx],
                    k_a[idx],
                    tp_a[idx],
                    ext_a[idx],
                    extra,
                    active[idx],
                    need_hessian=False,
                )[0]
                ok = new_value <= value[idx] + _ARMIJO * alpha[idx] * slope[idx]
                t_a[idx[ok]] = trial[ok]
                pending[idx[ok]] = False
                alpha[idx[~ok]] *= 0.5
            # A problem whose line search failed cannot improve further at this level.
            done |= pending
            t[active] = t_a
            active = active[~done]
    return TwistSolution(t, total_iter, decrement)


def _objective(
    problem: TwistProblem,
    twist: np.ndarray,
    eps: np.ndarray,
    stiffness: np.ndarray,
    twist_pred: np.ndarray,
    external: np.ndarray,
    extra: ConvexTerm | None,
    rows: np.ndarray,
    *,
    need_hessian: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Φ (B,), and when asked its gradient (B, 3) and Hessian (B, 3, 3); `rows` are the problems'
    indices in the caller's batch (for `extra`)."""
    v = slip_velocities(problem, twist)
    e2 = (eps * eps)[:, None]
    s = np.sqrt(np.einsum("bfk,bfk->bf", v, v) + e2)
    w = problem.weights
    dt = twist - twist_pred
    value = (w * s).sum(axis=1) + 0.5 * np.einsum("bi,bi,bi->b", stiffness, dt, dt)
    value -= np.einsum("bi,bi->b", external, twist)
    extra_parts = extra.evaluate(rows, twist, eps, need_hessian) if extra is not None else None
    if extra_parts is not None:
        value = value + extra_parts[0]
    if not need_hessian:
        return value, None, None
    p = problem.points
    px, py = p[..., 0], p[..., 1]
    ws = w / s
    gx, gy = ws * v[..., 0], ws * v[..., 1]
    grad = np.stack((gx.sum(1), gy.sum(1), (px * gy - py * gx).sum(1)), axis=1)
    grad += stiffness * dt - external
    ws3 = ws / (s * s)
    mxx = ws - ws3 * v[..., 0] ** 2
    myy = ws - ws3 * v[..., 1] ** 2
    mxy = -ws3 * v[..., 0] * v[..., 1]
    hess = np.empty((twist.shape[0], 3, 3))
    hess[:, 0, 0] = mxx.sum(1)
    hess[:, 1, 1] = myy.sum(1)
    hess[:, 0, 1] = hess[:, 1, 0] = mxy.sum(1)
    hess[:, 0, 2] = hess[:, 2, 0] = (px * mxy - py * mxx).sum(1)
    hess[:, 1, 2] = hess[:, 2, 1] = (px * myy - py * mxy).sum(1)
    hess[:, 2, 2] = (py * py * mxx - 2.0 * px * py * mxy + px * px * myy).sum(1)
    hess[:, 0, 0] += stiffness[:, 0]
    hess[:, 1, 1] += stiffness[:, 1]
    hess[:, 2, 2] += stiffness[:, 2]
    if extra_parts is not None:
        _, extra_grad, extra_hess = extra_parts
        assert extra_grad is not None and extra_hess is not None  # asked for
        grad += extra_grad
        hess += extra_hess
    return value, grad, hess


def _quadratic_parts(problem: TwistProblem, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hessian (B, 3, 3) and gradient (B, 3) of ½ Σ w |v|² at `twist`."""
    p = problem.points
    px, py = p[..., 0], p[..., 1]
    w = problem.weights
    v = slip_velocities(problem, twist)
    gx, gy = w * v[..., 0], w * v[..., 1]
    grad = np.stack((gx.sum(1), gy.sum(1), (px * gy - py * gx).sum(1)), axis=1)
    hess = np.zeros((p.shape[0], 3, 3))
    hess[:, 0, 0] = hess[:, 1, 1] = w.sum(1)
    hess[:, 0, 2] = hess[:, 2, 0] = -(w * py).sum(1)
    hess[:, 1, 2] = hess[:, 2, 1] = (w * px).sum(1)
    hess[:, 2, 2] = (w * (px * px + py * py)).sum(1)
    return hess, grad


def _solve(hess: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve H x = rhs per problem, with a small ridge so a singular H (fewer than two stance
    feet, no inertia) gives the least-norm-like step instead of failing."""
    trace = np.trace(hess, axis1=1, axis2=2)
    ridge = _RIDGE * np.where(trace > 0, trace, 1.0) + 1e-300
    h = hess + ridge[:, None, None] * np.eye(3)
    return np.linalg.solve(h, rhs[..., None])[..., 0]
