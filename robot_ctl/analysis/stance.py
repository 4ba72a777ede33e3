"""Stance intervals of every foot, from the commanded contacts in `/cmd` (gait mode) or, with the
measured joints or the commanded ones made as late as the servos (`robot_ctl.analysis.joints`:
through the AX-12A servo model, or shifted by the servo lag), from the lift angle.

A stance interval of a foot is a run of commands with its contact c = 1. From the commanded
contacts it runs from the first of them (touchdown) to the last (lift-off). From the lift angle
its ends are timed between the commands: touchdown and lift-off are where the linearly
interpolated lift crosses the threshold (left foot down while lift ≥ −threshold, right while
lift ≤ +threshold), not the first and last command tick of the run, which cut 3.0 ms and 2.6 ms
off each stance at 200 Hz, where a stance's first and last 1 % hold 4–5 % of its slip (audit22
W2); where the lift jumps across the threshold between two samples (a step command, no servo's
motion) the tick inside the stance is kept. An interval already running at the gait start (its
touchdown fell in the ramp-in, where both feet are down) or still running at the end is
*partial* and left out of the slip statistics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_ctl.analysis.joints import (
    DEFAULT_LIFT_THRESHOLD_RAD,
    NO_LOAD_RAD_S,
    Joints,
    lift_contacts,
)
from robot_ctl.analysis.timeseries import runs
from robot_ctl.analysis.trial import Trial
from robot_ctl.hal.units import RAD_PER_TICK

TWO_PI = 2.0 * math.pi
SIDES = ("left", "right")
JUMP_FACTOR = 1.5
"""A lift changing faster than this many times the faster of the slew limit and the AX-12A's
no-load speed between two samples jumped (a synthetic step command): no crossing time in it."""
QUANTUM_RAD = 2 * RAD_PER_TICK  # readback quantisation allowed on top of that rate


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


MEASURED_LIFT = "measured lift angle"
SHIFTED_LIFT = "commanded lift angle, shifted by the servo lag"
MODELLED_LIFT = "commanded lift angle through the AX-12A servo model, delayed by the lag beyond it"
COMMANDED_CONTACTS = "commanded contacts"


def source(joints: Joints | None) -> str:
    """Where the stance windows come from, in the report's words (`stance_from`): the measured
    lift angle of `joints`, their commanded lift through the AX-12A servo model (and the lag
    beyond the model's) or shifted by the servo lag, or the commanded contacts."""
    if joints is not None and joints.source == "measured":
        return MEASURED_LIFT
    if joints is not None and joints.lag is not None:
        return MODELLED_LIFT if joints.lag.through_model("lift") else SHIFTED_LIFT
    return COMMANDED_CONTACTS


def from_lift(joints: Joints | None) -> bool:
    """True when stance comes from the lift angle of `joints` (measured, or commanded and made
    as late as the servos); else from the commanded contacts."""
    return source(joints) != COMMANDED_CONTACTS


def _crossing(
    joints: Joints,
    column: int,
    sign: float,
    level: float,
    span: tuple[float, float],
    down: bool,
    max_rate: float,
) -> float:
    """The time (s) in `span` (two command ticks, s) where sign × lift of servo `column` (rad,
    linear between its samples) crosses `level`: the last upward crossing for a touchdown
    (`down`), the first downward one for a lift-off. Where the lift jumps across the level
    faster than `max_rate` (rad/s; a step of the commands, no servo's motion) the crossing is
    somewhere in the jump: the tick inside the stance is kept, as with commanded contacts."""
    t_a, t_b = span
    inside_stance = t_b if down else t_a
    times = joints.times[column]
    inside = times[np.searchsorted(times, t_a, "right") : np.searchsorted(times, t_b, "left")]
    nodes = np.concatenate(([t_a], inside, [t_b]))
    g = sign * joints.at(nodes, np.array([column]))[:, 0] - level
    above = g >= 0
    change = np.flatnonzero(above[1:] != above[:-1])
    wanted = change[above[change + 1]] if down else change[~above[change + 1]]
    if wanted.size == 0:
        return inside_stance
    j = int(wanted[-1] if down else wanted[0])
    step, dt = g[j + 1] - g[j], nodes[j + 1] - nodes[j]
    if abs(step) > max_rate * dt + QUANTUM_RAD:
        return inside_stance
    return float(nodes[j] + g[j] / -step * dt)


def stance_intervals(
    trial: Trial,
    joints: Joints | None = None,
    lift_threshold_rad: float = DEFAULT_LIFT_THRESHOLD_RAD,
) -> StanceIntervals:
    """Every foot's stance intervals (see the module docstring): from the commanded contacts, or
    with measured `joints` (or commanded ones made as late as the servos) from the lift angle,
    touchdown and lift-off at its threshold crossings between the command ticks."""
    gait = trial.gait_mask
    t = trial.t_cmd_s[gait]
    phase = trial.cmd.phase[gait]
    n = trial.n_modules
    lift = joints if from_lift(joints) else None
    if lift is not None:
        contacts = lift_contacts(lift, trial, t, lift_threshold_rad)
    else:
        contacts = (trial.cmd.contact_l[gait], trial.cmd.contact_r[gait])
    fields: dict[str, list[np.ndarray]] = {k: [] for k in ("module", "side", "complete")}
    t_on: list[float] = []
    t_off: list[float] = []
    rate = JUMP_FACTOR * max(trial.robot.safety.max_joint_speed_rad_s, NO_LOAD_RAD_S)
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
            fields["complete"].append((starts > 0) & (ends < k))
            column = int(trial.jointmap.lift_index[i]) if lift is not None else -1
            # Left down while lift >= -threshold, right while -lift >= -threshold.
            sign = 1.0 if side == 0 else -1.0
            for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
                if lift is not None and a > 0:
                    span = (t[a - 1], t[a])
                    on = _crossing(lift, column, sign, -lift_threshold_rad, span, True, rate)
                else:
                    on = float(t[a])
                if lift is not None and b < k:
                    span = (t[b - 1], t[b])
                    off = _crossing(lift, column, sign, -lift_threshold_rad, span, False, rate)
                else:
                    off = float(t[b - 1])  # the last command of the run
                t_on.append(on)
                t_off.append(off)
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
    on_s, off_s = np.array(t_on), np.array(t_off)
    tau_on, tau_off = np.interp(on_s, t, phase), np.interp(off_s, t, phase)
    return StanceIntervals(
        module=np.concatenate(fields["module"]).astype(int),
        side=np.concatenate(fields["side"]).astype(int),
        tau_on=tau_on,
        tau_off=tau_off,
        t_on=on_s,
        t_off=off_s,
        complete=np.concatenate(fields["complete"]).astype(bool),
        cycle=np.floor(0.5 * (tau_on + tau_off) / TWO_PI).astype(int),
        stance_fraction=fraction,
    )
