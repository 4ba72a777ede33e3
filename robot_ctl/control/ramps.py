"""Smooth moves between poses: into the gait's start pose and out of the gait to rest.

`minimum_jerk`, `ramp_duration_s` and `ramp_between` (poses in rad); the trial
(`robot_ctl.control.trial`) drives the bus with them.

A ramp follows the minimum-jerk profile s(u) = 10u³ − 15u⁴ + 6u⁵ (u = t/T ∈ [0, 1]): zero velocity
and acceleration at both ends. Its peak speed is 1.875·|Δq|/T, so the duration is chosen as
T = 1.875·max_j(|Δq_j| / v_max,j), the shortest time in which no joint exceeds its max speed.
Poses are radians in the joint map's servo order.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

MIN_JERK_PEAK_SPEED = 1.875
"""Peak of ds/du for the minimum-jerk profile (at u = 1/2)."""


def minimum_jerk(u: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Minimum-jerk progress s(u) ∈ [0, 1] for normalised time u (clipped to [0, 1])."""
    x = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
    return x**3 * (10.0 + x * (-15.0 + 6.0 * x))


def ramp_duration_s(
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    min_duration_s: float = 0.0,
) -> float:
    """Shortest minimum-jerk duration (s) from `start_rad` to `end_rad` within the max speeds."""
    speeds = np.asarray(max_speed_rad_s, dtype=np.float64)
    if not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
        raise ValueError(f"max joint speeds must be finite and > 0 rad/s, got {max_speed_rad_s!r}")
    delta = np.abs(np.asarray(end_rad, dtype=np.float64) - np.asarray(start_rad, dtype=np.float64))
    if not np.all(np.isfinite(delta)):
        raise ValueError("ramp poses must be finite")
    needed = MIN_JERK_PEAK_SPEED * float(np.max(delta / speeds, initial=0.0))
    return max(needed, float(min_duration_s))


def ramp_between(
    start_rad: npt.ArrayLike,
    end_rad: npt.ArrayLike,
    max_speed_rad_s: float | npt.ArrayLike,
    rate_hz: float,
    min_duration_s: float = 0.0,
) -> Iterator[npt.NDArray[np.float64]]:
    """Yield poses (rad) at `rate_hz` moving smoothly from `start_rad` to `end_rad`.

    The first pose is one tick after the start, the last is exactly `end_rad` (yielded once even
    when the poses are equal). No joint exceeds its `max_speed_rad_s`: the duration comes from
    `ramp_duration_s`, rounded up to whole ticks.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"ramp rate must be > 0 Hz, got {rate_hz!r}")
    start = np.asarray(start_rad, dtype=np.float64)
    end = np.asarray(end_rad, dtype=np.float64)
    if start.shape != end.shape:
        raise ValueError(f"ramp poses differ in shape: {start.shape} vs {end.shape}")
    duration = ramp_duration_s(start, end, max_speed_rad_s, min_duration_s)
    ticks = max(1, math.ceil(duration * rate_hz - 1e-9))
    delta = end - start
    for k in range(1, ticks):
        yield start + float(minimum_jerk(k / ticks)) * delta
    yield end.copy()
