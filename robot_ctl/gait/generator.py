"""The paper's gait equations, vectorised over modules (Methods, "Gait prescription").

For n modules numbered 1..n from the head, spatial offset φ_i = s·2πξ(i−1)/n with s = +1 for
retrograde waves (head to tail, the default) and s = −1 for direct waves (tail to head):

- body joint i = 2..n (at the front of module i): α_i(τ_b) = Θ_body cos(τ_b − φ_i)
- contact phase τ_c = τ_b − lag, lag = `GaitParams.contact_lag(n)`, default s(ξ/n + 1/2)π
- with the wrapped phase u = mod(τ_c − φ_i, 2π):
  c_l(i) = 1 if u < 2πD else 0
  θ_l(i) = Θ_leg cos(u / (2D))                      if u < 2πD   (stance: +Θ_leg → −Θ_leg)
         = −Θ_leg cos((u − 2πD) / (2(1 − D)))       otherwise    (swing:  −Θ_leg → +Θ_leg)
- c_r(i), θ_r(i): the same at τ_c + π (the contralateral leg half a cycle later).

Applying the piecewise formula to the wrapped phase makes θ continuous at both transitions.
For D = 0.5 the right contact is taken as not c_l: the two phases, wrapped apart, round apart,
and at n = 8 one sample in ~100 had both feet of a pair in stance (or both in swing).
θ_r is exactly the paper's θ_l(τ_c + π); it equals −θ_l (one rigid leg pair, DESIGN.md) only for
D = 0.5, which is what the robot's single retraction servo can do.

`GaitGenerator.at` is the per-tick path: all (n − 1) + 2n cosines in one numpy call on
preallocated buffers. A generator keeps scratch buffers, so use one generator per thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.gait.params import GaitParams

TWO_PI = 2.0 * math.pi
# A wrapped leg phase this close to a stance/swing boundary is on it (rad). Ticks land exactly
# on boundaries (ξ = 1, D = 0.5 and the default lag at many --hz and --freq), but the phase
# 2π·f·k/hz, shifted and wrapped in floating point, can fall a rounding short of one: the
# contact would change a tick late, every cycle.
ON_BOUNDARY_RAD = 1e-9


@dataclass(frozen=True, slots=True)
class JointTargets:
    """Targets of one tick for all modules, radians (contacts are booleans).

    phase: τ_b, not wrapped (2π f t). body[k]: the joint at the front of module k + 2 (α_2..α_n),
    shape (n − 1,). leg_l, leg_r, contact_l, contact_r: shape (n,), index k is module k + 1.
    """

    phase: float
    body: np.ndarray
    leg_l: np.ndarray
    leg_r: np.ndarray
    contact_l: np.ndarray
    contact_r: np.ndarray


@dataclass(frozen=True, slots=True)
class GaitSamples:
    """Targets at K phases: the fields of `JointTargets` with a leading K axis (phase: (K,))."""

    phase: np.ndarray
    body: np.ndarray
    leg_l: np.ndarray
    leg_r: np.ndarray
    contact_l: np.ndarray
    contact_r: np.ndarray


class GaitGenerator:
    """Evaluates one gait on a robot of `n_modules` modules (n ≥ 2) at body phases τ_b in rad."""

    def __init__(self, params: GaitParams, n_modules: int) -> None:
        if isinstance(n_modules, bool) or not isinstance(n_modules, (int, np.integer)):
            raise ValueError(f"n_modules must be an integer, got {n_modules!r}")
        if n_modules < 2:
            raise ValueError(f"n_modules must be >= 2, got {n_modules}")
        n = int(n_modules)
        self.params = params
        self.n_modules = n
        self.lag = params.contact_lag(n)
        # φ_i for i = 1..n, rad: module i's waves lag module 1's by this much.
        self.module_offsets = params.wave_sign * TWO_PI * params.xi * np.arange(n) / n

        self._nb = n - 1
        self._nl = self._nb + n
        # Phase shift of each evaluated angle relative to τ_b: body, left legs, right legs.
        self._shift = np.concatenate(
            (
                -self.module_offsets[1:],
                -self.lag - self.module_offsets,
                -self.lag + math.pi - self.module_offsets,
            )
        )
        self._amp = np.concatenate(
            (np.full(self._nb, params.body_amp), np.full(2 * n, params.leg_amp))
        )
        self._stance_end = TWO_PI * params.duty
        self._half_duty = params.duty == 0.5  # then exactly one foot of a pair stands
        # The piecewise cosine as cos(w(u)): w maps stance [0, 2πD) linearly onto [0, π) and
        # swing [2πD, 2π) onto [π, 2π), since −cos(v) = cos(v + π). One np.interp call.
        self._warp_u = np.array([0.0, self._stance_end, TWO_PI])
        self._warp_w = np.array([0.0, math.pi, TWO_PI])
        self._x = np.empty(self._shift.size)
        self._x_legs = self._x[self._nb :]

    def at(self, tau_b: float) -> JointTargets:
        """Joint targets (rad) and contacts at body phase `tau_b` (rad, need not be wrapped).

        Allocates only the returned arrays (views into one float and one bool array).
        Raises ValueError for a non-finite phase.
        """
        if not math.isfinite(tau_b):
            raise ValueError(f"gait phase must be finite, got {tau_b!r}")
        x, legs = self._x, self._x_legs
        np.add(self._shift, tau_b, out=x)
        stance = self._wrap_stance(legs)
        if self._half_duty:
            np.logical_not(stance[: self.n_modules], out=stance[self.n_modules :])
        legs[...] = np.interp(legs, self._warp_u, self._warp_w)
        values = np.cos(x)
        np.multiply(values, self._amp, out=values)
        nb, nl, n = self._nb, self._nl, self.n_modules
        return JointTargets(
            float(tau_b), values[:nb], values[nb:nl], values[nl:], stance[:n], stance[n:]
        )

    def sample(self, tau_b: np.ndarray) -> GaitSamples:
        """Targets at K body phases `tau_b` (rad, 1-D or scalar) as arrays with a leading K axis.

        Raises ValueError for a phase array of more than one dimension or with non-finite values.
        """
        tau = np.asarray(tau_b, dtype=float)
        if tau.ndim > 1:
            raise ValueError(f"phases must be a 1-D array, got shape {tau.shape}")
        tau = tau.reshape(-1)
        if not np.isfinite(tau).all():
            raise ValueError("gait phases must be finite")
        x = tau[:, None] + self._shift[None, :]
        legs = x[:, self._nb :]
        stance = self._wrap_stance(legs)
        if self._half_duty:
            np.logical_not(stance[:, : self.n_modules], out=stance[:, self.n_modules :])
        legs[...] = np.interp(legs, self._warp_u, self._warp_w)
        values = np.cos(x)
        values *= self._amp
        nb, nl, n = self._nb, self._nl, self.n_modules
        return GaitSamples(
            tau.copy(),
            values[:, :nb],
            values[:, nb:nl],
            values[:, nl:],
            stance[:, :n],
            stance[:, n:],
        )

    def _wrap_stance(self, legs: np.ndarray) -> np.ndarray:
        """Wrap the leg phases `legs` (rad) into [0, 2π) in place, a phase on the boundary at
        2π to 0 (just below it, which the warp takes as 0), and return which are in stance (a
        phase on 2πD is in swing): the contact changes on the tick that reaches the boundary."""
        np.mod(legs, TWO_PI, out=legs)
        legs[legs > TWO_PI - ON_BOUNDARY_RAD] -= TWO_PI
        return legs < self._stance_end - ON_BOUNDARY_RAD

    def __repr__(self) -> str:
        return f"GaitGenerator({self.params!r}, n_modules={self.n_modules})"
