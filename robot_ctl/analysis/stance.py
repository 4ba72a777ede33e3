"""Stance intervals of every foot, from the commanded contacts in `/cmd` (gait mode) or, with the
measured joints, from the measured lift angle at the command ticks (`robot_ctl.analysis.joints`).

A stance interval of a foot is a run of commands with its contact c = 1, from the first of them
(touchdown) to the last (lift-off). The true switches fall between commands, so the interval is
at most one command period shorter at each end than the stance, and never includes swing (a
swinging foot moves fast: one tick of it would pass for a large slip). An interval
already running at the gait start (its touchdown fell in the ramp-in, where both feet are down) or
still running at the end is *partial* and left out of the slip statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.analysis.joints import DEFAULT_LIFT_THRESHOLD_RAD, Joints, lift_contacts
from robot_ctl.analysis.timeseries import runs
from robot_ctl.analysis.trial import Trial

TWO_PI = 2.0 * math.pi
SIDES = ("left", "right")


@dataclass(frozen=True)
class StanceIntervals:
    """I stance intervals of all feet, sorted by foot then time.

    module (I,): 1..n from the head; side (I,): 0 left, 1 right. tau_on / tau_off (I,): commanded
    phase at touchdown and lift-off (rad); t_on / t_off (I,): s from the gait start. complete (I,):
    touchdown and lift-off both inside the gait. cycle (I,): gait cycle of the interval's middle.
    stance_fraction (n, 2): share of gait commands with the foot down.
    """

    module: np.ndarray
    side: np.ndarray
    tau_on: np.ndarray
    tau_off: np.ndarray
    t_on: np.ndarray
    t_off: np.ndarray
    complete: np.ndarray
    cycle: np.ndarray
    stance_fraction: np.ndarray

    def __len__(self) -> int:
        return int(self.module.size)

    def of_foot(self, module: int, side: int) -> np.ndarray:
        """Indices of the intervals of one foot (module 1..n, side 0 left / 1 right)."""
        return np.flatnonzero((self.module == module) & (self.side == side))


def stance_intervals(
    trial: Trial,
    joints: Joints | None = None,
    lift_threshold_rad: float = DEFAULT_LIFT_THRESHOLD_RAD,
) -> StanceIntervals:
    """Every foot's stance intervals (see the module docstring): from the commanded contacts, or
    with measured `joints` from the measured lift angle at the command ticks."""
    gait = trial.gait_mask
    t = trial.t_cmd_s[gait]
    phase = trial.cmd.phase[gait]
    n = trial.n_modules
    if joints is not None and joints.source == "measured":
        contacts = lift_contacts(joints, trial, t, lift_threshold_rad)
    else:
        contacts = (trial.cmd.contact_l[gait], trial.cmd.contact_r[gait])
    fields: dict[str, list[np.ndarray]] = {
        k: [] for k in ("module", "side", "on", "off", "complete")
    }
    fraction = np.zeros((n, 2))
    k = t.size
    for side, contact in enumerate(contacts):
        if contact.shape[1] != n:
            continue
        for i in range(n):
            down = contact[:, i] == 1
            known = contact[:, i] >= 0
            fraction[i, side] = down.sum() / max(known.sum(), 1)
            starts, ends = runs(down)
            fields["module"].append(np.full(starts.size, i + 1))
            fields["side"].append(np.full(starts.size, side))
            fields["on"].append(starts)
            fields["off"].append(ends - 1)  # the last command of the run
            fields["complete"].append((starts > 0) & (ends < k))
    if not fields["module"]:
        empty = np.empty(0)
        return StanceIntervals(
            empty.astype(int),
            empty.astype(int),
            empty,
            empty,
            empty,
            empty,
            empty.astype(bool),
            empty.astype(int),
            fraction,
        )
    on = np.concatenate(fields["on"])
    last = np.concatenate(fields["off"])
    tau_on, tau_off = phase[on], phase[last]
    return StanceIntervals(
        module=np.concatenate(fields["module"]).astype(int),
        side=np.concatenate(fields["side"]).astype(int),
        tau_on=tau_on,
        tau_off=tau_off,
        t_on=t[on],
        t_off=t[last],
        complete=np.concatenate(fields["complete"]).astype(bool),
        cycle=np.floor(0.5 * (tau_on + tau_off) / TWO_PI).astype(int),
        stance_fraction=fraction,
    )
