"""Planar rigid motions: poses (x, y, heading) in m and rad, twists (vx, vy, ω) in the body "
"frame."""

from __future__ import annotations

import numpy as np

_SMALL_ANGLE = 1e-6


def exp_twist(twist: np.ndarray) -> np.ndarray:
    """The body-frame displacement (dx, dy, dθ) of moving with constant body twist (..., 3) for
    unit time (exact SE(2) exponential; pass twist × duration)."""
    twist = np.asarray(twist, dtype=float)
    vx, vy, w = twist[..., 0], twist[..., 1], twist[..., 2]
    small = np.abs(w) < _SMALL_ANGLE
    w_safe = np.where(small, 1.0, w)
    sin_term = np.where(small, 1.0 - w * w / 6.0, np.sin(w) / w_safe)
    cos_term = np.where(small, 0.5 * w, (1.0 - np.cos(w)) / w_safe)
    dx = sin_term * vx - cos_term * vy
    dy = cos_term * vx + sin_term * vy
    return np.stack((dx, dy, w), axis=-1)


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """pose ∘ delta: apply the body-frame displacement `delta` (..., 3) at world `pose` (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    delta = np.asarray(delta, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * delta[..., 0] - s * delta[..., 1]
    y = pose[..., 1] + s * delta[..., 0] + c * delta[..., 1]
    return np.stack((x, y, pose[..., 2] + delta[..., 2]), axis=-1)


def to_world(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Body-frame points (..., P, 2) to world coordinates at `pose` (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    c = np.cos(pose[..., 2])[..., None]
    s = np.sin(pose[..., 2])[..., None]
    x, y = points[..., 0], points[..., 1]
    return np.stack(
        (pose[..., 0, None] + c * x - s * y, pose[..., 1, None] + s * x + c * y), axis=-1
    )


def rotate_vectors(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., P, 2) counter-clockwise by `angle` (...)."""
    c = np.cos(angle)[..., None]
    s = np.sin(angle)[..., None]
    x, y = vectors[..., 0], vectors[..., 1]
    return np.stack((c * x - s * y, s * x + c * y), axis=-1)


def unit_heading(heading: np.ndarray) -> np.ndarray:
    """Unit vectors (cos h, sin h) (..., 2) of headings (...) in rad."""
    heading = np.asarray(heading, dtype=float)
    return np.stack((np.cos(heading), np.sin(heading)), axis=-1)
