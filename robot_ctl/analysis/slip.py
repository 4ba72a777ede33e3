"""Foot slip during stance: slip vectors, slip angle Ψ and magnitude per foot (paper Fig. 3).

Each stance interval is resampled at `samples` + 1 phases evenly spread from touchdown to
lift-off, less a fraction `trim` of the stance at each end (with foot markers: a position
interpolated between a swing frame and a stance frame mixes swing into stance); the foot tip's
displacement over each of the `samples` sub-intervals is its slip there (a foot that grips does
not move). The slip path of the trimmed edges is not dropped nor spread evenly over the stance:
slip peaks at touchdown and lift-off, so each edge takes the slip speed of the sub-interval
next to it (`edge_path`). Definitions follow `robot_ctl.model.slip`, so measured
and predicted figures compare key for key:

- Ψ = atan2(d · x_travel, d · medial), in (−π, π]: the angle between the slip d and the medial
  direction (toward the body's midline), in a frame whose x axis is the direction of travel of the
  interval's cycle (its CoG displacement). Ψ = 0 or ±π is sideways (medial/lateral) slip, +π/2
  slip in the direction of travel, −π/2 backward. For a left foot moving head first, medial is
  the travel frame's −y; it flips for a right foot and for a robot moving tail first.
- Ψ_module: the same against the module's own axes (x toward the head, medial = −y for a left
  foot, +y for a right one).
- magnitude: slip speed in body lengths per cycle, |d| / dτ · 2π / BL.

Mocap noise: with `smooth`, the foot path is first taken at about every mocap frame of the
stance and averaged over a centred window of one sub-interval (stance / `samples`, e.g. 7 frames
at 360 FPS and 0.5 Hz) that shrinks toward touchdown and lift-off so that it never reaches into
swing; 0.2 mm of marker noise then gives about 0.01 BL/cycle of apparent slip instead of 0.03.
A sub-interval slower than `stick_bl_per_cycle` counts as gripping: its Ψ is undefined (NaN).
Statistics weight each sub-interval by its slip distance |d|, as the model does. Only *included*
intervals count: complete, with the foot position known at every sample (no mocap gap over
`max_gap_s`), in a limit-cycle cycle (when the trial has none, the valid cycles that are not the
transient; with none of those either, no interval: the from-rest transient is never taken for
the gait's slip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.analysis.cycles import Cycles
from robot_ctl.analysis.stance import SIDES, StanceIntervals
from robot_ctl.analysis.timeseries import (
    interp_valid,
    symmetric_smooth,
)
from robot_ctl.analysis.track import BodyTrack
from robot_ctl.analysis.trial import Trial
from robot_ctl.model.slip import angle_statistics, degrees_or_nan

TWO_PI = 2.0 * math.pi
DEFAULT_SAMPLES = 48
DEFAULT_STICK_BL_PER_CYCLE = 0.02
DEFAULT_TRIM = 0.0
PROFILE_BINS = 64
STANCE_CHUNK = 256
"""Stance intervals of a foot whose fine foot path `slip_samples` interpolates at a time: its
per-sample temporaries then take a few MB however many stances the trial has."""


@dataclass(frozen=True)
class SlipSamples:
    """Slip of I stance intervals at M sub-intervals each (arrays (I, M) unless said).

    tau, t (I, M + 1): sample phases (rad) and times (s). path (I, M + 1, 2): foot tip, trial
    frame (m). tau_mid, t_mid: sub-interval midpoints. displacement (I, M, 2): slip vectors (m).
    speed_bl: BL/cycle. psi, psi_module: rad, NaN when gripping or unknown. weight: |d| (m), 0
    where unknown. valid (I,): foot known at every sample. included (I,): used in statistics.
    travel, medial (I, 2): unit vectors of the interval's travel frame. net_bl (I, 2): net slip
    over the interval along travel and medial (BL). stance_path_m (I,): slip path of the whole
    interval (m): the sub-intervals' plus the trimmed edges' (`edge_path`), NaN where unknown.
    """

    stance: StanceIntervals
    tau: np.ndarray
    t: np.ndarray
    path: np.ndarray
    tau_mid: np.ndarray
    t_mid: np.ndarray
    displacement: np.ndarray
    speed_bl: np.ndarray
    psi: np.ndarray
    psi_module: np.ndarray
    weight: np.ndarray
    valid: np.ndarray
    included: np.ndarray
    travel: np.ndarray
    medial: np.ndarray
    net_bl: np.ndarray
    stick_bl_per_cycle: float
    body_length_m: float
    trim: float
    stance_path_m: np.ndarray


def limit_or_steady(cycles: Cycles) -> np.ndarray:
    """(K,) bool: the cycles a trial's step length and slip are over: the limit cycle, else the
    valid cycles that are not the transient (none when only the from-rest transient was
    measured: its step is not the gait's)."""
    return cycles.limit if cycles.limit.any() else cycles.valid & ~cycles.transient


def edge_path(weight: np.ndarray, trim: float) -> np.ndarray:
    """(I,) slip path (m) of the two trimmed edges of each interval, from the slip distances
    `weight` (I, M) of its M sub-intervals (m) and the `trim` (stance fraction at each end).

    Each edge slips at the speed of the sub-interval next to it. Scaling the trimmed path up
    uniformly undercounts it, since slip peaks at touchdown and lift-off (audit22 W2: −4.2 % on
    body60 at 1 Hz with foot markers; this: within 0.6 % of the world's truth over the same
    windows, noise-free).
    """
    if trim <= 0.0 or weight.shape[1] == 0:
        return np.zeros(weight.shape[0])
    sub = (1.0 - 2.0 * trim) / weight.shape[1]  # one sub-interval, stance fraction
    return (weight[:, 0] + weight[:, -1]) * (trim / sub)


def travel_directions(cycles: Cycles) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Per-cycle unit travel directions (K, 2), head-first signs (K,), the overall direction (2,)
    and its sign: a cycle without a valid displacement takes the overall one (the mean limit-cycle
    displacement, else of all valid cycles, else the trial frame's x axis)."""
    use = cycles.limit if cycles.limit.any() else cycles.valid
    total = cycles.displacement[use].sum(axis=0) if use.any() else np.zeros(2)
    norm = float(np.hypot(*total))
    overall = total / norm if norm > 1e-9 else np.array([1.0, 0.0])
    mean_step = float(np.nanmean(cycles.step_length_m[use])) if use.any() else 1.0
    overall_sign = 1.0 if not mean_step < 0 else -1.0
    disp = cycles.displacement
    length = np.hypot(disp[:, 0], disp[:, 1])
    ok = cycles.valid & (length > 1e-9)
    direction = np.where(ok[:, None], disp / np.where(length > 0, length, 1.0)[:, None], overall)
    sign = np.where(ok, np.sign(np.nan_to_num(cycles.step_length_m)), overall_sign)
    sign = np.where(sign == 0, overall_sign, sign)
    return direction, sign, overall, overall_sign


def slip_samples(
    trial: Trial,
    track: BodyTrack,
    cycles: Cycles,
    stance: StanceIntervals,
    samples: int = DEFAULT_SAMPLES,
    max_gap_s: float = 0.05,
    stick_bl_per_cycle: float = DEFAULT_STICK_BL_PER_CYCLE,
    trim: float = DEFAULT_TRIM,
    smooth: bool = True,
) -> SlipSamples:
    """Resample every stance interval and compute its slip (see the module docstring)."""
    count = len(stance)
    m = int(samples)
    if not 0.0 <= trim < 0.5:
        raise ValueError(f"trim must be in [0, 0.5), got {trim}")
    per = _frames_per_sample(track, stance, m, trim) if smooth else 1
    frac = np.linspace(trim, 1.0 - trim, m * per + 1)
    span = stance.tau_off - stance.tau_on
    gait = trial.gait_mask
    phase_gait, t_gait = trial.cmd.phase[gait], trial.t_cmd_s[gait]
    # The foot path at every `per`-th of m·per + 1 phases, smoothed over its neighbours: computed
    # a foot and `STANCE_CHUNK` stances at a time, so that few full-resolution samples are held.
    path = np.full((count, m + 1, 2), np.nan)
    for i in range(trial.n_modules):
        feet = None  # the module's foot tracks, made when one of them is needed
        for side in (0, 1):
            rows = stance.of_foot(i + 1, side)
            if not rows.size:
                continue
            feet = track.module_feet(i) if feet is None else feet
            foot = feet[:, side]
            known = np.isfinite(foot).all(axis=-1) & track.valid
            t_known, foot_known = track.t[known], foot[known]
            for start in range(0, rows.size, STANCE_CHUNK):
                part = rows[start : start + STANCE_CHUNK]
                t_fine = np.interp(
                    stance.tau_on[part, None] + span[part, None] * frac, phase_gait, t_gait
                )
                fine = interp_valid(t_fine, t_known, foot_known, None, max_gap_s)
                if per > 1:
                    fine = symmetric_smooth(fine, per // 2, axis=1, every=per)
                path[part] = fine
    tau = stance.tau_on[:, None] + span[:, None] * frac[::per]
    t = np.interp(tau, phase_gait, t_gait)
    tau_mid = 0.5 * (tau[:, 1:] + tau[:, :-1])
    t_mid = 0.5 * (t[:, 1:] + t[:, :-1])
    module_heading = np.full((count, m), np.nan)
    for i in range(trial.n_modules):
        heading_rows = np.flatnonzero(stance.module == i + 1)
        if heading_rows.size:
            module_heading[heading_rows] = interp_valid(
                t_mid[heading_rows], track.t, track.module_heading[:, i], track.valid, max_gap_s
            )
    valid = np.isfinite(path).all(axis=(1, 2))
    displacement = np.diff(path, axis=1)
    dtau = np.diff(tau, axis=1)
    length = np.hypot(displacement[..., 0], displacement[..., 1])
    bl = trial.body_length_m
    speed = np.where(dtau > 0, length / np.where(dtau > 0, dtau, 1.0), np.nan) * TWO_PI / bl

    # Travel frame of each interval's cycle.
    direction, sign, overall, overall_sign = travel_directions(cycles)
    row_of_cycle = {int(c): r for r, c in enumerate(cycles.index.tolist())}
    rows_c = np.array([row_of_cycle.get(int(c), -1) for c in stance.cycle], dtype=int)
    known = rows_c >= 0
    if len(cycles) == 0:  # no complete cycle: every interval takes the overall direction
        direction, sign = overall[None, :], np.array([overall_sign])
    travel = np.where(known[:, None], direction[np.maximum(rows_c, 0)], overall)
    head_first = np.where(known, sign[np.maximum(rows_c, 0)], overall_sign)
    side_sign = np.where(stance.side == 0, 1.0, -1.0)
    left_of_travel = np.column_stack((-travel[:, 1], travel[:, 0]))
    medial = -(head_first * side_sign)[:, None] * left_of_travel
    fore = np.einsum("imk,ik->im", displacement, travel)
    med = np.einsum("imk,ik->im", displacement, medial)
    moving = np.isfinite(speed) & (speed >= stick_bl_per_cycle)
    psi = np.where(moving, np.arctan2(fore, med), np.nan)
    x_m = np.stack((np.cos(module_heading), np.sin(module_heading)), axis=-1)
    y_m = np.stack((-x_m[..., 1], x_m[..., 0]), axis=-1)
    fore_m = (displacement * x_m).sum(axis=-1)
    med_m = -side_sign[:, None] * (displacement * y_m).sum(axis=-1)
    psi_module = np.where(moving & np.isfinite(module_heading), np.arctan2(fore_m, med_m), np.nan)
    weight = np.where(np.isfinite(length), length, 0.0)
    net = path[:, -1] - path[:, 0]
    net_bl = np.column_stack(((net * travel).sum(axis=1), (net * medial).sum(axis=1))) / bl

    use_cycles = limit_or_steady(cycles)
    in_use = np.zeros(count, dtype=bool)
    in_use[known] = use_cycles[rows_c[known]]
    included = stance.complete & valid & in_use
    return SlipSamples(
        stance=stance,
        tau=tau,
        t=t,
        path=path,
        tau_mid=tau_mid,
        t_mid=t_mid,
        displacement=displacement,
        speed_bl=speed,
        psi=psi,
        psi_module=psi_module,
        weight=weight,
        valid=valid,
        included=included,
        travel=travel,
        medial=medial,
        net_bl=net_bl,
        stick_bl_per_cycle=float(stick_bl_per_cycle),
        body_length_m=bl,
        trim=float(trim),
        stance_path_m=np.where(valid, weight.sum(axis=1) + edge_path(weight, trim), np.nan),
    )


def _frames_per_sample(track: BodyTrack, stance: StanceIntervals, samples: int, trim: float) -> int:
    """Mocap frames in one sub-interval (odd, ≥ 1): the foot-path smoothing window."""
    if len(stance) == 0 or track.t.size < 2:
        return 1
    frame = float(np.median(np.diff(track.t)))
    span = float(np.median(stance.t_off - stance.t_on)) * (1.0 - 2.0 * trim) / samples
    frames = int(span / frame) if frame > 0 else 1
    return max(frames - (1 - frames % 2), 1)


def _angle_stats(psi: np.ndarray, weight: np.ndarray) -> tuple[float, float, float, float, float]:
    """`robot_ctl.model.slip.angle_statistics` (mean, fore–aft index, lateral fraction, R) and
    the circular std sqrt(−2 ln R), slip-weighted."""
    mean, fore_aft, lateral, r = angle_statistics(psi, weight)
    std = math.sqrt(-2.0 * math.log(r)) if r > 0 else (math.inf if r == 0 else math.nan)
    return mean, fore_aft, lateral, std, r


def foot_statistics(slip: SlipSamples) -> list[dict[str, object]]:
    """Slip statistics of every foot (module 1 left first), keys as `robot_ctl.model.slip`'s
    FootSlip plus stance_count, psi_std, p95 speed and the mean net slip per stance. path_bl is
    the slip path per stance (one stance per cycle), its trimmed edges included (`edge_path`)."""
    stance = slip.stance
    n = stance.stance_fraction.shape[0]
    out: list[dict[str, object]] = []
    for i in range(n):
        for side, side_name in enumerate(SIDES):
            rows = np.flatnonzero((stance.module == i + 1) & (stance.side == side) & slip.included)
            w = slip.weight[rows]
            speed = slip.speed_bl[rows]
            dtau = np.diff(slip.tau[rows], axis=1)
            psi = _angle_stats(slip.psi[rows], w)
            mod = _angle_stats(slip.psi_module[rows], w)
            have = rows.size > 0
            net = slip.net_bl[rows].mean(axis=0) if have else np.array([math.nan, math.nan])
            out.append(
                {
                    "module": i + 1,
                    "side": side_name,
                    "stance_count": int(rows.size),
                    "stance_fraction": float(stance.stance_fraction[i, side]),
                    "path_bl": (
                        float(slip.stance_path_m[rows].mean() / slip.body_length_m)
                        if have
                        else math.nan
                    ),
                    "mean_speed_bl_per_cycle": (
                        float((speed * dtau).sum() / dtau.sum()) if have else math.nan
                    ),
                    "max_speed_bl_per_cycle": float(speed.max()) if have else math.nan,
                    "p95_speed_bl_per_cycle": (
                        float(np.percentile(speed, 95)) if have else math.nan
                    ),
                    "psi_mean": psi[0],
                    "psi_std": psi[3],
                    "psi_resultant": psi[4],
                    "fore_aft_index": psi[1],
                    "lateral_fraction": psi[2],
                    "psi_module_mean": mod[0],
                    "fore_aft_index_module": mod[1],
                    "lateral_fraction_module": mod[2],
                    "net_slip_bl": [float(net[0]), float(net[1])],
                    "psi_mean_deg": degrees_or_nan(psi[0]),
                    "psi_module_mean_deg": degrees_or_nan(mod[0]),
                }
            )
    return out


def measured_feet(slip: SlipSamples) -> list[tuple[int, int]]:
    """(module 1..n, side 0/1) of every foot with at least one included stance interval."""
    return sorted(stance_counts(slip))


def stance_counts(slip: SlipSamples) -> dict[tuple[int, int], int]:
    """Included stance intervals per foot, keyed (module 1..n, side 0/1): how much each foot
    weighs in the whole-robot statistics, which pool every included stance."""
    rows = np.flatnonzero(slip.included)
    pairs = zip(slip.stance.module[rows].tolist(), slip.stance.side[rows].tolist(), strict=True)
    counts: dict[tuple[int, int], int] = {}
    for module, side in pairs:
        key = (int(module), int(side))
        counts[key] = counts.get(key, 0) + 1
    return counts


def robot_statistics(slip: SlipSamples) -> dict[str, float]:
    """Whole-robot slip statistics over the included intervals (keys of `robotctl model step`'s
    `slip`): fore–aft index and lateral fraction (travel and module axes), Ψ's circular mean and
    std, the count of intervals used, and the slip path per cycle (BL).

    The path per cycle is the sum over all 2n feet of each foot's mean path per stance, as the
    model's is. Feet slip by different amounts (head and tail modules differ), so it is only
    known when every foot has an included stance: otherwise `path_bl_per_cycle` is NaN, and
    `path_bl_per_cycle_measured_feet` is the sum over the `feet_measured` feet that have one
    (`measured_feet` lists them), to compare with the model's path over the same feet.
    """
    rows = np.flatnonzero(slip.included)
    w = slip.weight[rows]
    psi = _angle_stats(slip.psi[rows], w)
    mod = _angle_stats(slip.psi_module[rows], w)
    stance = slip.stance
    feet = measured_feet(slip)
    total_feet = 2 * int(stance.stance_fraction.shape[0])
    path = 0.0
    for module, side in feet:
        foot = rows[(stance.module[rows] == module) & (stance.side[rows] == side)]
        path += float(slip.stance_path_m[foot].mean())
    path_bl = path / slip.body_length_m if feet else math.nan
    return {
        "fore_aft_index": psi[1],
        "lateral_fraction": psi[2],
        "fore_aft_index_module": mod[1],
        "lateral_fraction_module": mod[2],
        "path_bl_per_cycle": path_bl if feet and len(feet) == total_feet else math.nan,
        "path_bl_per_cycle_measured_feet": path_bl,
        "feet_measured": len(feet),
        "feet_total": total_feet,
        "psi_mean": psi[0],
        "psi_std": psi[3],
        "psi_resultant": psi[4],
        "psi_module_mean": mod[0],
        "stance_intervals": int(rows.size),
    }


@dataclass(frozen=True)
class SlipProfile:
    """Slip over the gait cycle per foot: Ψ (slip-weighted circular mean, rad) and mean slip
    speed (BL/cycle) in B phase bins; arrays (n, 2, B), NaN where a foot is in swing."""

    phase: np.ndarray
    psi: np.ndarray
    speed_bl: np.ndarray


def phase_cell(tau: np.ndarray, bins: int) -> np.ndarray:
    """The phase bin (0..bins − 1) of each body phase τ_b (rad), taken mod 2π."""
    return np.floor(np.mod(tau, TWO_PI) / TWO_PI * bins).astype(int) % bins


def binned_slip(
    index: np.ndarray, size: int, psi: np.ndarray, weight: np.ndarray, speed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per cell 0..size − 1 of the flat `index`: the `weight`-weighted circular mean of `psi`
    (rad) and the mean of `speed`; NaN where a cell has no (finite) sample."""
    ok = np.isfinite(psi) & (weight > 0)
    c = np.bincount(index[ok], weights=weight[ok] * np.cos(psi[ok]), minlength=size)
    s = np.bincount(index[ok], weights=weight[ok] * np.sin(psi[ok]), minlength=size)
    angle = np.where((c != 0) | (s != 0), np.arctan2(s, c), np.nan)
    fin = np.isfinite(speed)
    hits = np.bincount(index[fin], minlength=size)
    total = np.bincount(index[fin], weights=speed[fin], minlength=size)
    return angle, np.where(hits > 0, total / np.maximum(hits, 1), np.nan)


def slip_profile(slip: SlipSamples, bins: int = PROFILE_BINS) -> SlipProfile:
    """Bin the included samples of every foot by cycle phase τ_b mod 2π (see `SlipProfile`)."""
    n = slip.stance.stance_fraction.shape[0]
    edges = np.linspace(0.0, TWO_PI, bins + 1)
    rows = np.flatnonzero(slip.included)
    foot = (slip.stance.module[rows] - 1) * 2 + slip.stance.side[rows]
    index = (foot[:, None] * bins + phase_cell(slip.tau_mid[rows], bins)).reshape(-1)
    angle, mean_speed = binned_slip(
        index,
        2 * n * bins,
        slip.psi[rows].reshape(-1),
        slip.weight[rows].reshape(-1),
        slip.speed_bl[rows].reshape(-1),
    )
    return SlipProfile(
        0.5 * (edges[1:] + edges[:-1]),
        angle.reshape(n, 2, bins),
        mean_speed.reshape(n, 2, bins),
    )
