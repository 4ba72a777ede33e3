"""Foot slip of a quasi-static cycle: direction Ψ and magnitude per stance foot (paper Fig. 3).

Ψ is the paper's slipping angle: the angle between a stance foot's slip velocity and the medial
direction (toward the body's midline), measured in a frame whose x axis is the direction of travel
(the paper's Fig. 3). We give it signed in (−π, π]:

    Ψ = atan2(v · x_travel, v · medial)

so Ψ = 0 is medial and ±π lateral slip (both "sideways"), +π/2 slip in the direction of travel
(anterior for a robot moving head first) and −π/2 backward. `psi_module` is the same angle taken
against the module's own axes (x toward the head, medial = −y for a left foot, +y for a right one),
which differs from Ψ when the body undulates strongly.

Magnitudes are slip speeds in body lengths per cycle (BL/cycle), as in the paper.
Statistics weight each instant by the slip distance it covers (|v| dτ), so a foot that barely
slips does not count as "sideways" or "fore–aft".
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from robot_ctl.model.quasistatic import CycleBatch
from robot_ctl.model.se2 import unit_heading

TWO_PI = 2.0 * math.pi
SIDES = ("left", "right")
# Below this slip speed (BL/cycle) a stance foot counts as not slipping: Ψ is undefined (NaN).
STICK_SPEED_BL_PER_CYCLE = 1e-6


@dataclass(frozen=True)
class SlipAngles:
    """Per-instant slip of every foot of G gaits at M interval midpoints: arrays (G, M, n, 2).

    psi, psi_module: slip angle (rad) against travel/module axes, NaN in swing or when stuck.
    speed_bl_per_cycle: slip speed (BL/cycle), NaN in swing. weight: slip distance of each
    interval (|v| dτ, m; 0 in swing), the weight of the statistics.
    """

    psi: np.ndarray
    psi_module: np.ndarray
    speed_bl_per_cycle: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class FootSlip:
    """Slip statistics of one foot over a cycle (angles in rad, lengths in BL).

    fore_aft_index: slip-weighted mean |sin Ψ| (0 = all sideways, 1 = all fore–aft).
    lateral_fraction: share of the slip distance with |cos Ψ| > |sin Ψ| (more sideways than
    fore–aft). psi_mean: slip-weighted circular mean of Ψ, meaningful only when psi_resultant
    (its mean resultant length, 0..1) is near 1 (see `angle_statistics`). Same with `_module`
    against the module's own axes. path_bl: slip path length per cycle;
    mean_speed_bl_per_cycle: mean over stance.
    """

    module: int
    side: str
    stance_fraction: float
    path_bl: float
    mean_speed_bl_per_cycle: float
    max_speed_bl_per_cycle: float
    psi_mean: float
    psi_resultant: float
    fore_aft_index: float
    lateral_fraction: float
    psi_module_mean: float
    fore_aft_index_module: float
    lateral_fraction_module: float

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON view with angles also in degrees."""
        out = asdict(self)
        out["psi_mean_deg"] = degrees_or_nan(self.psi_mean)
        out["psi_module_mean_deg"] = degrees_or_nan(self.psi_module_mean)
        return out


def slip_angles(batch: CycleBatch) -> SlipAngles:
    """Ψ, Ψ against the module axes, slip speed and weights of every foot at every midpoint."""
    v = batch.slip_world
    stance = batch.stance
    body_length = batch.geometry.body_length_m
    speed = np.linalg.norm(v, axis=-1)
    speed_bl = speed * TWO_PI / body_length
    moving = stance & (speed_bl > STICK_SPEED_BL_PER_CYCLE)
    side_sign = np.array([1.0, -1.0])  # left feet have medial = −(robot's left)

    x_t = batch.travel_dir  # (G, 2)
    head_first = np.sign(np.einsum("gk,gk->g", x_t, batch.heading_dir))
    head_first = np.where(head_first == 0, 1.0, head_first)
    y_t = np.stack((-x_t[:, 1], x_t[:, 0]), axis=-1)
    medial_t = -(head_first[:, None, None] * side_sign[None, :, None]) * y_t[:, None, :]
    fore = np.einsum("gmisk,gk->gmis", v, x_t)
    med = np.einsum("gmisk,gsk->gmis", v, medial_t)
    psi = np.where(moving, np.arctan2(fore, med), np.nan)

    module_heading = batch.pose_mid[..., 2][..., None] + batch.samples.shape.headings
    x_m = unit_heading(module_heading)  # (G, M, n, 2)
    y_m = np.stack((-x_m[..., 1], x_m[..., 0]), axis=-1)
    fore_m = np.einsum("gmisk,gmik->gmis", v, x_m)
    lat_m = np.einsum("gmisk,gmik->gmis", v, y_m)
    med_m = -side_sign * lat_m
    psi_module = np.where(moving, np.arctan2(fore_m, med_m), np.nan)

    weight = np.where(stance, speed * batch.dtau[:, :, None, None], 0.0)
    return SlipAngles(psi, psi_module, np.where(stance, speed_bl, np.nan), weight)


def foot_slips(batch: CycleBatch, gait_index: int = 0) -> list[FootSlip]:
    """Slip statistics of every foot of gait `gait_index`, module 1 left first."""
    angles = slip_angles(batch)
    g = gait_index
    dtau = batch.dtau[g]
    out: list[FootSlip] = []
    n = batch.geometry.n_modules
    for i in range(n):
        for s, side in enumerate(SIDES):
            stance = batch.stance[g, :, i, s]
            w = angles.weight[g, :, i, s]
            speed = angles.speed_bl_per_cycle[g, :, i, s]
            stance_time = float(dtau[stance].sum())
            psi_stats = angle_statistics(angles.psi[g, :, i, s], w)
            mod_stats = angle_statistics(angles.psi_module[g, :, i, s], w)
            out.append(
                FootSlip(
                    module=i + 1,
                    side=side,
                    stance_fraction=stance_time / TWO_PI,
                    path_bl=float(w.sum()) / batch.geometry.body_length_m,
                    mean_speed_bl_per_cycle=(
                        float((np.nan_to_num(speed) * dtau).sum() / stance_time)
                        if stance_time > 0
                        else 0.0
                    ),
                    max_speed_bl_per_cycle=float(np.nanmax(speed)) if stance.any() else 0.0,
                    psi_mean=psi_stats[0],
                    psi_resultant=psi_stats[3],
                    fore_aft_index=psi_stats[1],
                    lateral_fraction=psi_stats[2],
                    psi_module_mean=mod_stats[0],
                    fore_aft_index_module=mod_stats[1],
                    lateral_fraction_module=mod_stats[2],
                )
            )
    return out


def gait_slip_summary(batch: CycleBatch) -> dict[str, np.ndarray]:
    """Whole-robot slip statistics per gait (G,): fore–aft index and lateral fraction (travel and
    module axes), and the slip path per cycle summed over all feet (BL)."""
    angles = slip_angles(batch)
    w = angles.weight
    total = w.sum(axis=(1, 2, 3))
    safe = np.where(total > 0, total, 1.0)

    def weighted(values: np.ndarray) -> np.ndarray:
        return np.where(total > 0, (np.nan_to_num(values) * w).sum(axis=(1, 2, 3)) / safe, np.nan)

    return {
        "fore_aft_index": weighted(np.abs(np.sin(angles.psi))),
        "lateral_fraction": weighted(
            (np.abs(np.cos(angles.psi)) > np.abs(np.sin(angles.psi))).astype(float)
        ),
        "fore_aft_index_module": weighted(np.abs(np.sin(angles.psi_module))),
        "lateral_fraction_module": weighted(
            (np.abs(np.cos(angles.psi_module)) > np.abs(np.sin(angles.psi_module))).astype(float)
        ),
        "slip_path_bl": total / batch.geometry.body_length_m,
    }


def angle_statistics(psi: np.ndarray, weight: np.ndarray) -> tuple[float, float, float, float]:
    """Slip-weighted statistics of slip angles Ψ (rad): (circular mean, fore–aft index = mean
    |sin Ψ|, lateral fraction = share with |cos Ψ| > |sin Ψ|, mean resultant length R in 0..1).
    NaN where no angle is finite with a positive weight.

    The circular mean means something only when R is near 1: a foot slipping now medially
    (Ψ ≈ 0) and now laterally (Ψ ≈ π) has R near 0 and a mean near ±π/2 that is no direction
    of its slip; the fore–aft index and the lateral fraction say what kind of slip it is.
    """
    ok = np.isfinite(psi) & np.isfinite(weight) & (weight > 0)
    if not ok.any():
        return math.nan, math.nan, math.nan, math.nan
    a, w = psi[ok], weight[ok]
    total = float(w.sum())
    c, s = float((w * np.cos(a)).sum()), float((w * np.sin(a)).sum())
    fore_aft = float((w * np.abs(np.sin(a))).sum() / total)
    lateral = float(w[np.abs(np.cos(a)) > np.abs(np.sin(a))].sum() / total)
    return math.atan2(s, c), fore_aft, lateral, min(math.hypot(c, s) / total, 1.0)


def degrees_or_nan(angle: float) -> float:
    """`angle` (rad) in degrees for display; NaN (no slip to measure) stays NaN."""
    return math.degrees(angle) if math.isfinite(angle) else math.nan
