"""A gait's commands over one period of the schedule, computed before the loop starts.

At `hz` set points/s and `freq_hz` gait cycles/s, tick i commands the gait at τ = 2π·freq·i/hz.
When hz/freq is a ratio p/q of integers (p ≤ MAX_ROWS), tick i + p has the targets of tick i
(q cycles later; the gait is 2π-periodic). The slew limiter then settles into a periodic
sequence of commands too: the lift joints step at every contact change and are ramped over a
few ticks, the same way every cycle. The table holds that steady sequence — the limiter run
over the targets until one period repeats the one before — as joint angles, limit-checked goal
ticks and the text of the `cmd` message. The loop serves row k only when it commanded row k − 1
on the tick before; the limiter, given that command and row k's target, would return row k.
Rows equal the loop's own computation to floating-point rounding of the phase (≤ 1e-12 rad;
the goal ticks are the same).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import numpy.typing as npt

from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import SlewLimiter
from robot_ctl.gait import GaitGenerator
from robot_ctl.messages import cmd_arrays_text

MAX_ROWS = 20_000
MAX_SETTLING_PERIODS = 8
MATCH_RAD = 1e-9
_RATIO_TOLERANCE = 1e-12
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class CycleTable:
    """Row k holds the steady command of every tick i with i mod `period_ticks` = k.

    pose_rad (P, J) slew-limited joint angles (rad, servo order); goal_ticks: per row, the
    ticks as ints; arrays_text: per row, the `cmd` message's array members
    (`messages.cmd_arrays_text`).
    """

    period_ticks: int
    pose_rad: npt.NDArray[np.float64]
    goal_ticks: list[list[int]]
    arrays_text: list[str]

    def row(self, index: int) -> int:
        """The row of schedule slot `index`."""
        return index % self.period_ticks

    def matches(self, index: int, pose_rad: npt.NDArray[np.float64]) -> bool:
        """True when `pose_rad` is row `index`'s command (to 1e-9 rad)."""
        return bool(np.abs(self.pose_rad[self.row(index)] - pose_rad).max() <= MATCH_RAD)


def period_ticks(hz: float, freq_hz: float) -> int | None:
    """Ticks after which the commands repeat (p of hz/freq = p/q), or None beyond MAX_ROWS."""
    ratio = hz / freq_hz
    fraction = Fraction(ratio).limit_denominator(MAX_ROWS)
    if fraction.numerator > MAX_ROWS:
        return None
    if abs(float(fraction) - ratio) > _RATIO_TOLERANCE * ratio:
        return None
    return fraction.numerator


def build_cycle_table(
    generator: GaitGenerator,
    jointmap: JointMap,
    slew: SlewLimiter,
    hz: float,
    freq_hz: float,
) -> CycleTable | None:
    """The table for this gait at `hz` (set points/s) and `freq_hz` (cycles/s).

    None when the commands do not repeat within MAX_ROWS ticks or a row breaks a joint limit
    (the loop then computes every tick, and its own checks report the problem).
    """
    rows = period_ticks(hz, freq_hz)
    if rows is None:
        return None
    omega = TWO_PI * freq_hz
    samples = generator.sample(omega * np.arange(rows) / hz)
    pose = jointmap.to_radians(samples)
    steady = _steady_commands(slew, pose, 1.0 / hz)
    if steady is None:
        return None
    ticks = jointmap.to_ticks(steady)
    if (ticks < jointmap.min_ticks).any() or (ticks > jointmap.max_ticks).any():
        return None
    contact_l = samples.contact_l.astype(int).tolist()
    contact_r = samples.contact_r.astype(int).tolist()
    rad = np.round(steady, 6).tolist()
    tick_lists = ticks.tolist()
    text = [cmd_arrays_text(rad[k], tick_lists[k], contact_l[k], contact_r[k]) for k in range(rows)]
    return CycleTable(rows, steady, tick_lists, text)


def _steady_commands(
    slew: SlewLimiter, targets: npt.NDArray[np.float64], dt_s: float
) -> npt.NDArray[np.float64] | None:
    """The limiter's periodic commands for periodic `targets` (P, J), or None if they do not
    settle within MAX_SETTLING_PERIODS (a gait the joints cannot follow)."""
    rows = targets.shape[0]
    counter = slew.limited_ticks
    previous = targets[-1]
    last = None
    for _ in range(MAX_SETTLING_PERIODS):
        period = np.empty_like(targets)
        for k in range(rows):
            previous = period[k] = slew.limit(previous, targets[k], dt_s)
        if last is not None and np.array_equal(period, last):
            slew.limited_ticks = counter  # building the table is not the loop's limiting
            return period
        last = period
    slew.limited_ticks = counter
    return None
