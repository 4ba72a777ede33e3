"""Joint torques: what each servo must exert to hold the body against the forces on its legs.

The legs and modules are massless here (the quasi-static model's premise), so each sub-chain is
in balance. For body joint i (i = 2..n, at the front of module i), the tail side (modules i..n)
carries the forces on its legs, and the servo turns module i relative to module i − 1:

    τ_α,i = −Σ_{points on modules ≥ i} (p − J_i) × F        (J_i: joint i's position)

For module k's retraction servo, which turns the rigid leg pair so that θ > 0 swings the left foot
forward (clockwise seen from above) about the pivot H_k:

    τ_θ,k = +Σ_{points on module k's legs} (p − H_k) × F

Both are the motor's torque along its joint angle's positive sense (N·m), so τ · q̇ > 0 is work
the servo does; summed over the joints that power equals the dissipation −Σ F·v at the feet
whenever the forces balance (tests). Forces act at points (feet, or samples along a leg where a
brick touches it) in the body frame (`robot_ctl.model.kinematics`), each tagged with its module.

The lift servo tilts the pair about the module's long axis (lift > 0 presses the left foot down)
and carries the floor's normal load N on each stance foot at the foot's sideways distance from
that axis, d = (p − H_k) · (left normal of module k) (= ±l cos θ):

    τ_lift,k = Σ_{stance feet of module k} N d

(the foot's depth below the axis and the sideways friction's moment about it are not modelled:
the model is planar). It does no work in the plane. The feet move as the robot's rigid pairs
(the right foot at −θ, `robot_ctl.model.kinematics`) at every duty factor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.hal.units import STALL_TORQUE_NM
from robot_ctl.model.friction import (
    QUASI_STATIC_EPS_LEVELS,
    TwistProblem,
    friction_forces,
    speed_scale,
)
from robot_ctl.model.kinematics import BodyShape, unit
from robot_ctl.model.quasistatic import CycleBatch, body_foot_velocities, stance_weights

STABLE_LOAD_FRACTION = 0.2
"""The e-manual: "stable motions are possible with robots designed for loads with 1/5 or less of
the stall torque"."""


def percent_of_stall(fraction: float) -> str:
    """A fraction of stall as a percentage: whole percents, one decimal near the 1/5 and the
    stall limits, so that a load just past one never reads as exactly on it."""
    for limit in (STABLE_LOAD_FRACTION, 1.0):
        if abs(fraction - limit) < 0.005 and fraction != limit:  # away from it, by 0.1 %
            tenths = 1000 * fraction
            tenths = math.ceil(tenths) if fraction > limit else math.floor(tenths)
            return f"{tenths / 10:.1f}%"
    return f"{fraction:.0%}"


def load_remedy(kind: str) -> str:
    """What lowers the load of a servo of `kind` ("body", "retract" or "lift"): the lift servos
    carry the weight, the others the friction (μ m g); with Coulomb friction the amplitude does
    not lower either."""
    return "a lighter robot" if kind == "lift" else "a lighter robot or a slicker floor"


@dataclass(frozen=True)
class JointTorques:
    """Motor torques (N·m, + along the joint angle): body (..., n − 1) for α_2..α_n, retraction
    and lift (..., n) for modules 1..n (lift zero where no normal loads were given)."""

    body: np.ndarray
    retract: np.ndarray
    lift: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def joint_torques(
    shape: BodyShape,
    module_length_m: float,
    points: np.ndarray,
    forces: np.ndarray,
    modules: np.ndarray,
    normal_loads: np.ndarray | None = None,
) -> JointTorques:
    """The servo torques (N·m) that balance `forces` (..., P, 2) N acting at `points` (..., P, 2) m,
    body frame, on the legs of `modules` (P,) (0-based) of a robot in `shape` (leading shape ...),
    and, for the lift servos, the floor's `normal_loads` (..., P) N at those points."""
    n = shape.centers.shape[-2]
    onehot = (np.asarray(modules, dtype=int)[:, None] == np.arange(n)[None, :]).astype(float)
    # Per module: the force on its legs and that force's moment about the body origin; the
    # moment about any point c is then Σ p × F − c × Σ F.
    force = np.einsum("...pk,pm->...mk", forces, onehot)  # (..., n, 2)
    moment = np.einsum("...p,pm->...m", _cross(points, forces), onehot)  # (..., n)
    # Tail sides: modules m..n of joint m (0-based m = 1..n−1), by a reversed cumulative sum.
    tail_force = np.flip(np.cumsum(np.flip(force, -2), axis=-2), -2)[..., 1:, :]
    tail_moment = np.flip(np.cumsum(np.flip(moment, -1), axis=-1), -1)[..., 1:]
    # Joint m sits half a pitch ahead of module m's centre.
    joints = shape.centers[..., 1:, :] + 0.5 * module_length_m * unit(shape.headings[..., 1:])
    body = -(tail_moment - _cross(joints, tail_force))
    retract = moment - _cross(shape.hips, force)
    lift = np.zeros_like(retract)
    if normal_loads is not None:
        module_index = np.asarray(modules, dtype=int)
        headings = shape.headings[..., module_index]  # (..., P)
        offset = points - shape.hips[..., module_index, :]
        sideways = -np.sin(headings) * offset[..., 0] + np.cos(headings) * offset[..., 1]
        lift = np.einsum("...p,pm->...m", normal_loads * sideways, onehot)
    return JointTorques(body, retract, lift)


def feet_points(shape: BodyShape) -> tuple[np.ndarray, np.ndarray]:
    """The feet as force points: positions (..., 2n, 2) m in foot order [module, side] and their
    modules (2n,)."""
    n = shape.centers.shape[-2]
    lead = shape.feet.shape[:-3]
    return shape.feet.reshape(*lead, 2 * n, 2), np.repeat(np.arange(n), 2)


def cycle_joint_torques(batch: CycleBatch, mu: float) -> JointTorques:
    """Servo torques (N·m) at every phase midpoint of a quasi-static cycle batch, leading axes
    (G, M): the Coulomb forces of the solved twists (smoothed at the solve's last ε, so they
    balance), each stance foot carrying mg / #stance, on a floor of friction μ."""
    samples = batch.samples
    geometry = batch.geometry
    lead = batch.mid.shape
    count = int(np.prod(lead))
    weights = stance_weights(samples.stance, geometry, mu).reshape(count, -1)
    problem = TwistProblem(
        samples.shape.feet.reshape(count, -1, 2), samples.feet_vel.reshape(count, -1, 2), weights
    )
    eps = QUASI_STATIC_EPS_LEVELS[-1] * speed_scale(problem)
    forces = friction_forces(problem, batch.twist.reshape(count, 3), eps)
    points, modules = feet_points(samples.shape)
    return joint_torques(
        samples.shape,
        geometry.module_length_m,
        points,
        forces.reshape(*lead, -1, 2),
        modules,
        weights.reshape(*lead, -1) / mu,  # N = μN / μ
    )


def torque_summary(batch: CycleBatch, mu: float, gait: int = 0) -> dict[str, object]:
    """One gait's servo demand over its cycle: per joint the RMS (phase-weighted) and peak |τ|
    (N·m; body joints 2..n, retraction and lift of modules 1..n), the largest peak as a fraction
    of the AX-12A's stall torque, and the motors' work per cycle (J, = the friction's
    dissipation; the lift servos do none in the plane)."""
    torques = cycle_joint_torques(batch, mu)
    dtau = batch.dtau[gait]
    used = dtau > 0
    weights = dtau / dtau.sum()

    def stats(values: np.ndarray) -> dict[str, list[float]]:
        rms = np.sqrt((weights[:, None] * values * values).sum(axis=0))
        peak = np.abs(values[used]).max(axis=0)
        return {"rms": [float(v) for v in rms], "peak": [float(v) for v in peak]}

    kinds = {
        "body": stats(torques.body[gait]),
        "retract": stats(torques.retract[gait]),
        "lift": stats(torques.lift[gait]),
    }
    slip = body_foot_velocities(batch.samples, batch.twist)[gait]  # m per rad of phase
    friction = stance_weights(batch.stance[gait], batch.geometry, mu)
    work = float((dtau * (friction * np.linalg.norm(slip, axis=-1)).sum(axis=(-1, -2))).sum())
    peak = max(max(k["peak"], default=0.0) for k in kinds.values())
    return {
        **kinds,
        "peak_fraction_of_stall": peak / STALL_TORQUE_NM,
        "stall_nm": STALL_TORQUE_NM,
        "work_per_cycle_j": work,
    }


def peak_torques(batch: CycleBatch, mu: float) -> np.ndarray:
    """Each gait's largest servo torque |τ| (N·m) over its cycle and all joints, (G,)."""
    torques = cycle_joint_torques(batch, mu)
    used = (batch.dtau > 0)[..., None]
    body = np.where(used, np.abs(torques.body), 0.0).max(axis=(1, 2), initial=0.0)
    legs = np.maximum(np.abs(torques.retract), np.abs(torques.lift))
    return np.maximum(body, np.where(used, legs, 0.0).max(axis=(1, 2)))
