"""Kinematics of the n-module robot: module poses, foot positions and stance feet (DESIGN.md).

Conventions (DESIGN.md, "Conventions"): module x toward the head, y to the left; modules 1..n from
the head; body joint i (i = 2..n) at the front of module i, and α_i > 0 turns module i
counter-clockwise relative to module i − 1, so heading_i = heading_{i−1} + α_i. The leg pair pivots
on the module axis at `leg_mount_x_m` from the centre (0 by default); the left foot is on the +y
side and excursion θ > 0 puts a foot forward:

    left foot  = centre + (x_mount, 0) + l (sin θ_l, +cos θ_l)      (module frame)
    right foot = centre + (x_mount, 0) + l (sin θ_r, −cos θ_r)

with θ_r = −θ_l: one servo turns the rigid leg pair (the robot's, and the paper's "pair of
rigidly connected legs"), as `robot_ctl.control.jointmap` commands it. For D = 0.5 that is the
paper's θ_l(τ_c + π) exactly; for D ≠ 0.5 the paper's θ_r would need legs that move
independently, so the model, like the simulated world, moves the feet the robot moves
(`sample_shapes`). Its contacts are the robot's too: the paper's c_r = c_l(τ_c + π), except that
where both feet would swing (D < 0.5) both stand, since one lift servo tilts the pair.

The *body frame* has its origin at the centre of geometry (CoG, the mean of the module centres,
where the mocap markers sit) and its x axis along the mean module heading. Shapes are returned in
it; the quasi-static solver finds how this frame moves in the world.

Arrays: any leading batch shape (...); modules on axis −1 (angles) or −2 (points); feet are
(..., n, 2, 2) = [module, side (0 left, 1 right), xy]. Lengths in m, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robot_ctl.gait import GaitGenerator
from robot_ctl.model.geometry import RobotGeometry

LEFT = 0
RIGHT = 1
# Central-difference half step for shape velocities, rad of phase.
SHAPE_DIFF_STEP = 1e-5


@dataclass(frozen=True)
class BodyShape:
    """The robot's shape in the body frame at a batch (...) of phases (m, rad).

    centers (..., n, 2), headings (..., n): module centres and headings in the body frame.
    feet (..., n, 2, 2): foot positions [module, side, xy]. frame_heading (...): the body frame's
    heading relative to module 1 (rad). hips (..., n, 2): the legs' pivot points.
    """

    centers: np.ndarray
    headings: np.ndarray
    feet: np.ndarray
    frame_heading: np.ndarray
    hips: np.ndarray

    @property
    def leg_hips(self) -> np.ndarray:
        """Each leg's pivot (..., n, 2, 2) [module, side, xy], laid out like `feet` (m)."""
        return np.broadcast_to(self.hips[..., :, None, :], self.feet.shape)


@dataclass(frozen=True)
class ShapeSamples:
    """Shape, shape velocity (per rad of phase) and stance feet of gaits at some phases.

    Leading axes (...) are (K,) for one gait or (G, K) for a batch. tau: body phase τ_b in rad.
    shape: `BodyShape`. center_vel (..., n, 2), heading_vel (..., n), feet_vel (..., n, 2, 2):
    d/dτ in the body frame (m/rad, rad/rad). stance (..., n, 2) bool: feet down [module, side].
    """

    tau: np.ndarray
    shape: BodyShape
    center_vel: np.ndarray
    heading_vel: np.ndarray
    feet_vel: np.ndarray
    stance: np.ndarray


def unit(angle: np.ndarray) -> np.ndarray:
    """Unit vectors (cos a, sin a) stacked on a new last axis."""
    angle = np.asarray(angle, dtype=float)
    return np.stack((np.cos(angle), np.sin(angle)), axis=-1)


def rotate(points: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate 2-D points (..., 2) counter-clockwise by `angle` (broadcast to points[..., 0])."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = points[..., 0], points[..., 1]
    return np.stack((c * x - s * y, s * x + c * y), axis=-1)


def module_chain(body_angles: np.ndarray, module_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Module centres (..., n, 2) and headings (..., n) in module 1's frame from joint angles.

    `body_angles` (..., n − 1) are α_2..α_n in rad. Module 1's centre is the origin and its heading
    0; consecutive centres are joined by half a pitch along each module's axis.
    """
    alpha = np.asarray(body_angles, dtype=float)
    zeros = np.zeros((*alpha.shape[:-1], 1))
    headings = np.concatenate((zeros, np.cumsum(alpha, axis=-1)), axis=-1)
    axes = unit(headings)
    half = 0.5 * module_length_m
    links = -half * (axes[..., :-1, :] + axes[..., 1:, :])
    centers = np.concatenate((np.zeros((*alpha.shape[:-1], 1, 2)), np.cumsum(links, axis=-2)), -2)
    return centers, headings


def feet_in_module(leg_l: np.ndarray, leg_r: np.ndarray, leg_length_m: float) -> np.ndarray:
    """Foot offsets (..., n, 2, 2) from the module centre, in the module frame (m)."""
    theta_l = np.asarray(leg_l, dtype=float)
    theta_r = np.asarray(leg_r, dtype=float)
    left = np.stack((np.sin(theta_l), np.cos(theta_l)), axis=-1)
    right = np.stack((np.sin(theta_r), -np.cos(theta_r)), axis=-1)
    return leg_length_m * np.stack((left, right), axis=-2)


def body_shape(
    body_angles: np.ndarray, leg_l: np.ndarray, leg_r: np.ndarray, geometry: RobotGeometry
) -> BodyShape:
    """The shape in the body frame (origin at the CoG, x along the mean heading) from joint angles.

    body_angles (..., n − 1), leg_l and leg_r (..., n), in rad (`robot_ctl.gait` targets).
    """
    centers1, headings1 = module_chain(body_angles, geometry.module_length_m)
    frame_heading = headings1.mean(axis=-1)
    cog = centers1.mean(axis=-2, keepdims=True)
    centers = rotate(centers1 - cog, -frame_heading[..., None])
    headings = headings1 - frame_heading[..., None]
    offsets = feet_in_module(leg_l, leg_r, geometry.leg_length_m)
    offsets[..., 0] += geometry.leg_mount_x_m
    feet = centers[..., :, None, :] + rotate(offsets, headings[..., :, None])
    hips = centers + geometry.leg_mount_x_m * unit(headings)
    return BodyShape(centers, headings, feet, frame_heading, hips)


def sample_shapes(
    generators: list[GaitGenerator] | tuple[GaitGenerator, ...],
    taus: np.ndarray,
    geometry: RobotGeometry,
    diff_step: float = SHAPE_DIFF_STEP,
) -> ShapeSamples:
    """Shape, phase derivative and stance feet of G gaits at K phases each: leading axes (G, K).

    `taus` (G, K) body phases in rad, row g for `generators[g]`. Derivatives are central
    differences of ±`diff_step` rad; contacts are the generator's at τ itself.
    Raises ValueError when a generator's module count differs from the geometry's.
    """
    taus = np.asarray(taus, dtype=float)
    if taus.ndim != 2 or taus.shape[0] != len(generators):
        raise ValueError(f"taus must have shape (G={len(generators)}, K), got {taus.shape}")
    n = geometry.n_modules
    g_count, k = taus.shape
    body = np.empty((3, g_count, k, n - 1))
    legs = np.empty((3, 2, g_count, k, n))
    stance = np.empty((g_count, k, n, 2), dtype=bool)
    for g, generator in enumerate(generators):
        if generator.n_modules != n:
            raise ValueError(
                f"gait {generator.params.name!r} is for {generator.n_modules} modules "
                f"but the geometry has {n}"
            )
        tau = taus[g]
        samples = generator.sample(np.concatenate((tau, tau - diff_step, tau + diff_step)))
        body[:, g] = samples.body.reshape(3, k, n - 1)
        legs[:, 0, g] = samples.leg_l.reshape(3, k, n)
        legs[:, 1, g] = -samples.leg_l.reshape(3, k, n)  # the rigid pair, not the paper's θ_r
        # The robot's contacts: one lift servo cannot raise both feet, so where the paper has
        # both in swing (D < 0.5) both stand (lift 0, as `robot_ctl.control.jointmap`).
        c_l, c_r = samples.contact_l[:k], samples.contact_r[:k]
        stance[g, :, :, LEFT] = c_l | ~c_r
        stance[g, :, :, RIGHT] = c_r | ~c_l
    shape3 = body_shape(body, legs[:, 0], legs[:, 1], geometry)
    scale = 1.0 / (2.0 * diff_step)
    shape = BodyShape(
        shape3.centers[0],
        shape3.headings[0],
        shape3.feet[0],
        shape3.frame_heading[0],
        shape3.hips[0],
    )
    return ShapeSamples(
        taus.copy(),
        shape,
        (shape3.centers[2] - shape3.centers[1]) * scale,
        (shape3.headings[2] - shape3.headings[1]) * scale,
        (shape3.feet[2] - shape3.feet[1]) * scale,
        stance,
    )


def sample_shape(
    generator: GaitGenerator,
    tau: np.ndarray,
    geometry: RobotGeometry,
    diff_step: float = SHAPE_DIFF_STEP,
) -> ShapeSamples:
    """`sample_shapes` for one gait at phases `tau` (K,) rad: arrays with a leading K axis."""
    tau = np.asarray(tau, dtype=float).reshape(1, -1)
    s = sample_shapes([generator], tau, geometry, diff_step)
    return ShapeSamples(
        s.tau[0],
        BodyShape(
            s.shape.centers[0],
            s.shape.headings[0],
            s.shape.feet[0],
            s.shape.frame_heading[0],
            s.shape.hips[0],
        ),
        s.center_vel[0],
        s.heading_vel[0],
        s.feet_vel[0],
        s.stance[0],
    )


def leg_clearance(shape: BodyShape) -> np.ndarray:
    """Smallest distance (m) between the legs of neighbouring modules on the same side, (...).

    Each leg is the segment from its pivot to its foot, in the ground plane; 0 means two
    legs cross. A planar check only (legs drawn as lines, lifted feet not raised), a rough
    stand-in for the robot's real self-collision envelope.
    """
    hips, feet = shape.leg_hips, shape.feet
    distance = segment_distances(
        hips[..., :-1, :, :],
        feet[..., :-1, :, :] - hips[..., :-1, :, :],
        hips[..., 1:, :, :],
        feet[..., 1:, :, :] - hips[..., 1:, :, :],
    ).min(axis=(-1, -2))
    return np.where(distance < 1e-12, 0.0, distance)  # crossing legs: exactly 0, not rounding


def segment_distances(
    p0: np.ndarray, d1: np.ndarray, q0: np.ndarray, d2: np.ndarray
) -> npt.NDArray[np.float64]:
    """Minimum distance between segments p0 + s·d1 and q0 + t·d2, s, t ∈ [0, 1] (m).

    Arrays of 2-D points/vectors, shape (..., 2), broadcast together; neither segment may have
    zero length. Closest points by clamped projection (Ericson, Real-Time Collision Detection).
    """
    r = p0 - q0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    b = np.einsum("...i,...i->...", d1, d2)
    c = np.einsum("...i,...i->...", d1, r)
    f = np.einsum("...i,...i->...", d2, r)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * a * e
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0, 1))
    t = (b * s + f) / e
    s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    gap = (p0 + s[..., None] * d1) - (q0 + t[..., None] * d2)
    return np.sqrt(np.einsum("...i,...i->...", gap, gap))


def modules_two_apart(n_modules: int) -> list[tuple[int, int]]:
    """The module pairs (i, j), 0-based, i < j, two or more modules apart (no shared joint)."""
    return [(i, j) for i in range(n_modules) for j in range(i + 2, n_modules)]


def body_segments(
    body_angles: np.ndarray, module_length_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each module's centre (..., n, 2), axis (..., n, 2), and body centre line as start
    (..., n, 2) + span (..., n, 2), joint to joint, in module 1's frame (m) from α_2..α_n (rad)."""
    centers, headings = module_chain(body_angles, module_length_m)
    axes = unit(headings)
    return centers, axes, centers - 0.5 * module_length_m * axes, module_length_m * axes


def body_self_crossing(
    body_angles: np.ndarray, module_length_m: float
) -> tuple[int, int, int] | None:
    """Where the body first passes through itself: (sample k, module i, module j), modules
    1-based and two or more apart, whose centre lines meet; None if it never does.

    `body_angles` (K, n − 1): α_2..α_n in rad at K phases. A long body at a high amplitude (body60
    on 16 modules) curls through itself: a shape no robot can take, though the model moves it.
    """
    _, _, starts, spans = body_segments(np.atleast_2d(body_angles), module_length_m)
    pairs = modules_two_apart(starts.shape[-2])
    if not pairs:
        return None
    first, second = (np.array(side) for side in zip(*pairs, strict=True))
    distance = segment_distances(
        starts[:, first], spans[:, first], starts[:, second], spans[:, second]
    )
    crossing = np.argwhere(distance < 1e-9)
    if crossing.size == 0:
        return None
    k, p = (int(v) for v in crossing[0])
    return k, pairs[p][0] + 1, pairs[p][1] + 1
