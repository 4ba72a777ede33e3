"""`robot_ctl.model.friction.solve_twists` for the world's small batches, with less overhead.

The world solves a few dozen problems of 12 feet at a time (a batch of 1 ms intervals), so the
reference solver's time goes into numpy's per-call overhead, not arithmetic: it re-slices its
arrays for the problems still active at every Newton iteration and line-search halving, and
evaluates terms that are zero (no inertia, no external load). `solve_twists_fast` runs the same
safeguarded Newton method with ε continuation on every problem of the batch at every iteration
(masking the finished ones instead of slicing them out), with per-problem constants computed once
and the sums of the gradient and Hessian taken in one reduction.

It is the reference, bit for bit: every quantity is the same floating-point expression, evaluated
in the same order, of the same row's numbers (numpy's row reductions and the batched LAPACK solve
do not depend on the other rows of a batch), and a zero term that the reference adds (`+ 0.0`)
does not change a sum. `tests/test_sim_world.py` checks the twists against the reference on
the world's own problems, and the world's trajectories against golden values of the reference.

Units are the caller's, as for `solve_twists` (m, m/s or m/rad, N).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_ctl.model.friction import (
    QUASI_STATIC_EPS_LEVELS,
    TwistProblem,
    TwistSolution,
    newton_setup,
)

_ARMIJO = 1e-4  # as robot_ctl.model.friction
_MAX_HALVINGS = 40
_RIDGE = 1e-12
_EYE3 = np.eye(3)
_ALPHAS = 0.5 ** np.arange(_MAX_HALVINGS)
"""The line search's step fractions 1, 1/2, 1/4, … (exact powers of two, as halving gives)."""
_ALPHA_BLOCK = 4
"""Step fractions tried in one evaluation: the reference tries them one after another and takes
the first that passes Armijo's test, which is the same one (each trial is computed alone)."""
# Rows of `_Batch.sums`: gy, gx, mxy, mxx, myy, mxy again (so that rows 0:5:2 and 1:6:2 are
# the factors of px and py in the three moment rows 6, 7, 8), then H22's row 9. The gradient
# and the row-major Hessian are gathered from their sums (contiguous, as the reference's: einsum
# sums a strided row in another order).
_GRAD = np.array([1, 0, 6])
_HESS = np.array([3, 2, 7, 2, 4, 8, 7, 8, 9])

try:  # np.linalg.solve's kernel without its wrapper (40 µs a call); same LAPACK routine
    from numpy.linalg import _umath_linalg

    def _lapack_solve(h: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        return np.asarray(_umath_linalg.solve(h, rhs, signature="dd->d"))

except ImportError:  # pragma: no cover - numpy without the private module

    def _lapack_solve(h: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        return np.linalg.solve(h, rhs)


@dataclass(frozen=True)
class BrickArrays:
    """The bricks' convex term (`sim_backend.obstacles.BrickTerm`) as arrays: a (B, C, 3) how
    the twist moves contact c along its normal, g0 (B, C) the shape's part of that speed (the
    caller's speed unit), limit (B, C) the most each brick pushes (N).

    `compact` keeps only the contacts that can push (limit > 0), in their order: the others add
    exact zeros to every sum, and einsum sums over contacts one after another, so dropping them
    changes nothing there. The value's sum (numpy's pairwise sum, whose grouping depends on the
    positions) is taken over the terms put back at their columns `flat` of a (B, `width`) row.
    """

    a: np.ndarray
    g0: np.ndarray
    limit: np.ndarray
    flat: np.ndarray | None = None
    width: int = 0

    @classmethod
    def compact(cls, a: np.ndarray, g0: np.ndarray, limit: np.ndarray) -> BrickArrays:
        """The term of contacts a, g0, limit (B, C, ...) without those of zero limit, when at
        most half of them are left (else as given)."""
        b, c = limit.shape
        keep = max(int((limit != 0).sum(axis=1).max(initial=0)), 1)
        if 2 * keep > c:
            return cls(a, g0, limit)
        cols = np.argsort(limit == 0, axis=1, kind="stable")[:, :keep]  # pushing ones first
        flat = (cols + c * np.arange(b)[:, None]).reshape(-1)
        return cls(
            np.ascontiguousarray(np.take_along_axis(a, cols[..., None], axis=1)),
            np.take_along_axis(g0, cols, axis=1),
            np.take_along_axis(limit, cols, axis=1),
            flat,
            c,
        )

    def tiled(self, reps: int) -> BrickArrays:
        """The same term for `reps` copies of the batch, one after another."""
        rows = self.limit.shape[0]
        flat = None
        if self.flat is not None:
            shift = self.width * rows * np.arange(reps)[:, None]
            flat = (self.flat[None, :] + shift).reshape(-1)
        return BrickArrays(
            np.tile(self.a, (reps, 1, 1)),
            np.tile(self.g0, (reps, 1)),
            np.tile(self.limit, (reps, 1)),
            flat,
            self.width,
        )

    def value_sum(self, terms: np.ndarray) -> np.ndarray:
        """Σ over each problem's contacts of `terms` (B, C'), as over all C of them (B,)."""
        if self.flat is None:
            return terms.sum(axis=1)
        full = np.zeros(terms.shape[0] * self.width)
        full[self.flat] = terms.reshape(-1)
        return full.reshape(terms.shape[0], self.width).sum(axis=1)


class _Batch:
    """Per-problem constants of B problems of F feet, and Φ (with its gradient and Hessian) at
    twists (B, 3). Every expression is the reference's (`robot_ctl.model.friction._objective`,
    `BrickTerm.evaluate`), in its order; x + (−y) is x − y and t·(−p) is −(t·p) exactly. Foot
    arrays are kept component first, (2, B, F), so that each component is contiguous."""

    def __init__(
        self,
        points: np.ndarray,
        shape_vel: np.ndarray,
        weights: np.ndarray,
        inertia: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
        bricks: BrickArrays | None,
    ) -> None:
        px = np.ascontiguousarray(points[..., 0])
        py = np.ascontiguousarray(points[..., 1])
        self.points = np.stack((px, py), axis=-1)
        self.rot = np.stack((-py, px))  # ω ẑ × p per unit ω
        self.sv = np.stack((shape_vel[..., 0], shape_vel[..., 1]))
        self.w = weights
        self.px, self.py = px, py
        self.pyy = py * py
        self.pxy2 = 2.0 * px * py
        self.pxx = px * px
        self.inertia = inertia  # stiffness, predicted twist, external load (B, 3) or None
        self.bricks = bricks
        self.half_limit = None if bricks is None else bricks.limit * 0.5
        self.sums = np.empty((10, *weights.shape))

    def tiled(self, reps: int) -> _Batch:
        """The batch repeated `reps` times (for trying several steps in one evaluation)."""
        inertia = None
        if self.inertia is not None:
            k, tp, ext = self.inertia
            inertia = (np.tile(k, (reps, 1)), np.tile(tp, (reps, 1)), np.tile(ext, (reps, 1)))
        return _Batch(
            np.tile(self.points, (reps, 1, 1)),
            np.tile(np.moveaxis(self.sv, 0, -1), (reps, 1, 1)),
            np.tile(self.w, (reps, 1)),
            inertia,
            None if self.bricks is None else self.bricks.tiled(reps),
        )

    def _slip(self, twist: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slip velocities (2, B, F), their squares and the smoothed speeds s (B, F)."""
        t = twist.T
        v = (self.sv + t[:2, :, None]) + t[2][:, None] * self.rot
        vv = v * v
        return v, vv, np.sqrt(vv[0] + vv[1] + e2)

    def _value(self, twist: np.ndarray, s: np.ndarray) -> np.ndarray:
        value = (self.w * s).sum(axis=1)
        if self.inertia is not None:
            k, tp, ext = self.inertia
            dt = twist - tp
            value = value + 0.5 * np.einsum("bi,bi,bi->b", k, dt, dt)
            value -= np.einsum("bi,bi->b", ext, twist)
        return value

    def _into(self, twist: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each brick contact's speed into its brick (B, C) and its smoothing root."""
        assert self.bricks is not None
        into = -(self.bricks.g0 + np.einsum("bfi,bi->bf", self.bricks.a, twist))
        return into, np.sqrt(into * into + e2)

    def value(self, twist: np.ndarray, e2: np.ndarray) -> np.ndarray:
        """Φ (B,) at twists (B, 3), ε² (B, 1)."""
        value = self._value(twist, self._slip(twist, e2)[2])
        if self.bricks is not None:
            into, root = self._into(twist, e2)
            value = value + 0.5 * self.bricks.value_sum(self.bricks.limit * (into + root))
        return value

    def full(self, twist: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Φ (B,), its gradient (B, 3) and Hessian (B, 3, 3) at twists (B, 3), ε² (B, 1)."""
        v, vv, s = self._slip(twist, e2)
        value = self._value(twist, s)
        ws = self.w / s
        ws3 = ws / (s * s)
        m = self.sums
        np.multiply(ws, v[::-1], out=m[0:2])  # gy, gx
        np.subtract(ws, ws3 * vv, out=m[3:5])  # mxx, myy
        np.multiply(-ws3 * v[0], v[1], out=m[2])  # mxy
        m[5] = m[2]
        np.subtract(self.px * m[0:5:2], self.py * m[1:6:2], out=m[6:9])
        np.add(self.pyy * m[3] - self.pxy2 * m[2], self.pxx * m[4], out=m[9])
        total = m.sum(axis=2)
        grad = np.ascontiguousarray(total[_GRAD].T)
        hess = np.ascontiguousarray(total[_HESS].T).reshape(-1, 3, 3)
        if self.inertia is not None:
            k, tp, ext = self.inertia
            grad += k * (twist - tp) - ext
            hess[:, 0, 0] += k[:, 0]
            hess[:, 1, 1] += k[:, 1]
            hess[:, 2, 2] += k[:, 2]
        if self.bricks is not None:
            a = self.bricks.a
            into, root = self._into(twist, e2)
            value = value + 0.5 * self.bricks.value_sum(self.bricks.limit * (into + root))
            slope = self.half_limit * (1.0 + into / root)
            grad += -np.einsum("bf,bfi->bi", slope, a)
            curvature = self.half_limit * e2 / (root * root * root)
            hess += np.einsum("bf,bfi,bfj->bij", curvature, a, a)
        return value, grad, hess


def _newton_step(hess: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """−H⁻¹ g per problem with the reference's small ridge (`friction._solve`), so a singular H
    (fewer than two stance feet, no inertia) gives the least-norm-like step."""
    trace = np.trace(hess, axis1=1, axis2=2)
    ridge = _RIDGE * np.where(trace > 0, trace, 1.0) + 1e-300
    return -_lapack_solve(hess + ridge[:, None, None] * _EYE3, grad[..., None])[..., 0]


def solve_twists_fast(
    problem: TwistProblem,
    *,
    eps: float | np.ndarray | None = None,
    stiffness: np.ndarray | None = None,
    twist_pred: np.ndarray | None = None,
    external: np.ndarray | None = None,
    start: np.ndarray | None = None,
    bricks: BrickArrays | None = None,
    eps_levels: Sequence[float] = QUASI_STATIC_EPS_LEVELS,
    max_iter_per_level: int = 40,
    rel_tol: float = 1e-13,
) -> TwistSolution:
    """`robot_ctl.model.friction.solve_twists` with the same arguments and results (module
    docstring); the optional convex term is the bricks' (`bricks`), not any `ConvexTerm`."""
    b = problem.points.shape[0]
    setup = newton_setup(problem, eps, stiffness, twist_pred, external, start, eps_levels, rel_tol)
    levels, t, tol = setup.levels, setup.t, setup.tol
    # Inertia and load only where given: the reference adds exact zeros otherwise.
    given = stiffness is not None or twist_pred is not None or external is not None
    inertia = (setup.k, setup.tp, setup.ext) if given else None
    batch = _Batch(problem.points, problem.shape_vel, problem.weights, inertia, bricks)
    trials = batch.tiled(_ALPHA_BLOCK)
    decrement = np.zeros(b)
    total_iter = 0
    rows = np.arange(b)
    for eps_level in levels:
        e2 = (eps_level * eps_level)[:, None]
        e2_trials = np.tile(e2, (_ALPHA_BLOCK, 1))
        active = np.ones(b, dtype=bool)
        for _ in range(max_iter_per_level):
            if not active.any():
                break
            total_iter += 1
            value, grad, hess = batch.full(t, e2)
            step = _newton_step(hess, grad)
            slope = np.einsum("bi,bi->b", grad, step)
            np.copyto(decrement, -slope, where=active)
            done = -slope <= tol
            pending = active & ~done
            for first in range(0, _MAX_HALVINGS, _ALPHA_BLOCK):
                if not pending.any():
                    break
                alpha = _ALPHAS[first : first + _ALPHA_BLOCK, None]
                trial = t + alpha[:, :, None] * step
                tried = trials.value(trial.reshape(-1, 3), e2_trials).reshape(_ALPHA_BLOCK, b)
                ok = tried <= value + _ARMIJO * alpha * slope
                took = pending & ok.any(axis=0)
                t[took] = trial[ok.argmax(axis=0)[took], rows[took]]
                pending &= ~took
            # A problem whose line search failed cannot improve further at this level.
            active &= ~(done | pending)
    return TwistSolution(t, total_iter, decrement)
