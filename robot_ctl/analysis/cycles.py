"""Gait cycles from the commanded phase, step length per cycle, transient and limit cycle.

Cycle k (0-based) is the interval of commanded body phase τ_b ∈ [2πk, 2π(k + 1)), its times found
by interpolating the `/cmd` phase (gait mode only). Only complete cycles count: a trial stopped
mid-cycle (Ctrl-C, a fault, a crash) leaves its last partial cycle out, and the report says so.

Per cycle: the CoG displacement between its two ends, the cycle-mean body heading (circular mean
over its valid frames), the step length = displacement · heading direction (m/cycle, signed: + is
head first, as in `robot_ctl.model`; |displacement| with that sign for a cycle whose frames leave
out more than `LONG_GAP_SHARE` of it in one piece) and in body lengths per cycle, the lateral
drift, the turn.
A cycle is *valid* when the CoG is known at both ends (a mocap gap of more than `max_gap_s` at a
cycle end makes it unknown) and at least `MIN_COVERAGE` of its frames have a pose.

Transient vs limit cycle (documented rule, also in the report):
1. With `transient_cycles` = N given, cycles 0..N−1 are the transient and the rest the limit cycle.
2. Otherwise cycle 0 is always transient (the robot starts from rest after the ramp-in), and the
   limit cycle starts at the first valid cycle k ≥ 1 from which every later valid cycle's step
   length lies within `tolerance` of their median, tolerance = max(`rel_tol` × |median|,
   `abs_tol_bl` body lengths) — the convergence of per-cycle step length. That always exists
   (the last valid cycle alone qualifies); `converged` is True when at least two cycles qualify.
A trial of a single complete cycle has no limit cycle, and no step length: that cycle is the
transient from rest (`TrialAnalysis.no_limit_cycle_reason`; `--transient 0` takes it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.analysis.track import BodyTrack
from robot_ctl.analysis.trial import Trial

TWO_PI = 2.0 * math.pi
MIN_COVERAGE = 0.5
LONG_GAP_SHARE = 0.1
"""A cycle whose frames leave out more than this share of it in one piece has a mean heading of
the phases it has (the body's heading swings ±9° in a body60 cycle at n = 6): its step is then
the displacement's length, signed by that heading, not its projection on it (review25E: −0.4 %
for 0.9 s of 1 s lost). Frames lost a few at a time leave the mean whole (review25H)."""
REL_TOL = 0.10
ABS_TOL_BL = 0.01


MOCAP_ENDS = "the mocap frames end"  # a cycle reason: the recording's mocap stops inside it
MOCAP_STARTS = "the mocap frames start"


@dataclass(frozen=True)
class Cycles:
    """Complete gait cycles of a trial (K of them) and the transient / limit-cycle split.

    index (K,): cycle number from 0. t_start, t_end (K,): s from the gait start. cog_start,
    cog_end, displacement (K, 2): trial frame (m). heading (K,): cycle-mean heading (rad).
    step_length_m (K,), lateral_m (K,): along / across that heading (NaN if invalid);
    heading_change (K,): turn over the cycle (rad). coverage (K,): share of frames with a pose.
    valid, transient, limit (K,) bool. reason: why each invalid cycle is invalid ('' if valid).
    partial_cycles: the commanded gait beyond the last complete cycle (cycles, < 1).
    """

    index: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    cog_start: np.ndarray
    cog_end: np.ndarray
    displacement: np.ndarray
    heading: np.ndarray
    step_length_m: np.ndarray
    lateral_m: np.ndarray
    heading_change: np.ndarray
    coverage: np.ndarray
    valid: np.ndarray
    transient: np.ndarray
    limit: np.ndarray
    reason: tuple[str, ...]
    converged: bool
    rule: str
    partial_cycles: float
    commanded_cycles: float

    def __len__(self) -> int:
        return int(self.index.size)


def segment_cycles(
    trial: Trial,
    track: BodyTrack,
    max_gap_s: float = 0.05,
    transient_cycles: int | None = None,
    rel_tol: float = REL_TOL,
    abs_tol_bl: float = ABS_TOL_BL,
) -> Cycles:
    """Cut the trial into complete gait cycles and measure each (see the module docstring)."""
    gait = trial.gait_mask
    t_gait = trial.t_cmd_s[gait]
    phase = trial.cmd.phase[gait]
    first = math.ceil(phase[0] / TWO_PI - 1e-9)
    last = math.floor(phase[-1] / TWO_PI + 1e-9)
    bounds_k = np.arange(first, last + 1)
    commanded = float((phase[-1] - phase[0]) / TWO_PI)
    partial = float(phase[-1] / TWO_PI - last) if last >= first else commanded
    count = max(int(bounds_k.size) - 1, 0)
    t_bounds = np.interp(bounds_k * TWO_PI, phase, t_gait)
    pose_bounds = track.pose_at(t_bounds, max_gap_s) if count else np.empty((0, 3))
    t_start, t_end = t_bounds[:-1], t_bounds[1:]
    cog_start = pose_bounds[:-1, :2] if count else np.empty((0, 2))
    cog_end = pose_bounds[1:, :2] if count else np.empty((0, 2))
    heading_change = pose_bounds[1:, 2] - pose_bounds[:-1, 2] if count else np.empty(0)

    # Cycle-mean heading and coverage from the frames inside each cycle.
    if count:
        which = np.searchsorted(t_bounds, track.t, side="right") - 1
    else:  # no complete cycle: no frame is inside one
        which = np.full(track.t.shape, -1, dtype=int)
    inside = (which >= 0) & (which < count)
    ok = inside & track.valid
    w = np.bincount(which[ok], minlength=count).astype(float)
    frames = np.bincount(which[inside], minlength=count).astype(float)
    cos_sum = np.bincount(which[ok], weights=np.cos(track.heading[ok]), minlength=count)
    sin_sum = np.bincount(which[ok], weights=np.sin(track.heading[ok]), minlength=count)
    # A cycle without a single pose has no heading (NaN), not arctan2(0, 0) = 0.
    heading = np.where(w > 0, np.arctan2(sin_sum, cos_sum), np.nan)
    rate = _frame_rate(track.t)
    expected = np.maximum((t_end - t_start) * rate, 1.0)
    coverage = np.minimum(w / expected, 1.0)
    displacement = cog_end - cog_start
    u = np.column_stack((np.cos(heading), np.sin(heading)))
    step = (displacement * u).sum(axis=1)
    uneven = _longest_gaps(track.t[track.valid], t_start, t_end) > LONG_GAP_SHARE * (
        t_end - t_start
    )
    step[uneven] = np.copysign(np.hypot(*displacement[uneven].T), step[uneven])
    lateral = u[:, 0] * displacement[:, 1] - u[:, 1] * displacement[:, 0]
    reasons = []
    for k in range(count):
        # A bound outside the frames cannot be bridged, whatever --max-gap-ms allows.
        if track.t.size and t_end[k] > track.t[-1]:
            reasons.append(f"{MOCAP_ENDS} {t_end[k] - track.t[-1]:.2f} s before the cycle does")
        elif track.t.size and t_start[k] < track.t[0]:
            reasons.append(f"{MOCAP_STARTS} {track.t[0] - t_start[k]:.2f} s after the cycle does")
        elif not np.isfinite(cog_start[k]).all() or not np.isfinite(cog_end[k]).all():
            reasons.append("no CoG at a cycle end (mocap gap or too few markers)")
        elif coverage[k] < MIN_COVERAGE:
            reasons.append(f"only {100 * coverage[k]:.0f}% of the cycle has mocap poses")
        elif frames[k] == 0:
            reasons.append("no mocap frames in the cycle")
        else:
            reasons.append("")
    valid = np.array([r == "" for r in reasons], dtype=bool)
    step = np.where(valid, step, np.nan)
    lateral = np.where(valid, lateral, np.nan)
    transient, limit, converged, rule = _split(
        step, valid, transient_cycles, rel_tol, abs_tol_bl * trial.body_length_m
    )
    return Cycles(
        index=bounds_k[:-1] if count else np.empty(0, int),
        t_start=t_start,
        t_end=t_end,
        cog_start=cog_start,
        cog_end=cog_end,
        displacement=displacement,
        heading=heading,
        step_length_m=step,
        lateral_m=lateral,
        heading_change=heading_change,
        coverage=coverage,
        valid=valid,
        transient=transient,
        limit=limit,
        reason=tuple(reasons),
        converged=converged,
        rule=rule,
        partial_cycles=partial,
        commanded_cycles=commanded,
    )


def _longest_gaps(t_valid: np.ndarray, t_start: np.ndarray, t_end: np.ndarray) -> np.ndarray:
    """(K,) the longest time (s) within each cycle [t_start, t_end) without a frame with a pose
    (`t_valid`, sorted), its two ends counted."""
    out = np.empty(t_start.shape)
    lo = np.searchsorted(t_valid, t_start, side="left")
    hi = np.searchsorted(t_valid, t_end, side="left")
    for k in range(t_start.size):
        times = np.concatenate(([t_start[k]], t_valid[lo[k] : hi[k]], [t_end[k]]))
        out[k] = float(np.diff(times).max())
    return out


def _frame_rate(t: np.ndarray) -> float:
    """Median mocap frame rate (frames/s) from frame times (s)."""
    if t.size < 2:
        return 1.0
    step = float(np.median(np.diff(t)))
    return 1.0 / step if step > 0 else 1.0


def _split(
    step: np.ndarray,
    valid: np.ndarray,
    transient_cycles: int | None,
    rel_tol: float,
    abs_tol_m: float,
) -> tuple[np.ndarray, np.ndarray, bool, str]:
    count = step.size
    transient = np.zeros(count, dtype=bool)
    limit = np.zeros(count, dtype=bool)
    if transient_cycles is not None:
        n = max(int(transient_cycles), 0)
        transient[: min(n, count)] = True
        limit[n:] = valid[n:]
        rule = f"given: the first {n} cycle(s) are the transient"
        return transient, limit, bool(limit.sum() >= 2), rule
    rule = (
        "cycle 1 is the transient; the limit cycle starts at the first later cycle from which "
        f"every cycle's step length is within max({100 * rel_tol:g}% of their median, "
        f"{abs_tol_m * 100:.2g} cm) of that median"
    )
    if count == 0:
        return transient, limit, False, rule
    transient[0] = True
    candidates = [k for k in range(1, count) if valid[k]]
    start = None
    for k in candidates:
        later = step[k:][valid[k:]]
        median = float(np.median(later))
        tolerance = max(rel_tol * abs(median), abs_tol_m)
        if np.all(np.abs(later - median) <= tolerance):
            start = k
            break
    if start is None:
        return transient, limit, False, rule
    transient[1:start] = True
    limit[start:] = valid[start:]
    return transient, limit, bool(limit.sum() >= 2), rule
