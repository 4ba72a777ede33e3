"""`analyze_trial`: one trial's step length, cycles, slip and the model beside them.

Pipeline: `load_trial` (arrays) → `track_body` (pose fit, CoG, heading, foot tips) →
`segment_cycles` (cycles, transient, limit cycle, step length per cycle) → `stance_intervals`
(commanded contacts) → `slip_samples` (slip vectors, Ψ, magnitude) → statistics, profiles →
`predict` (the model for the same gait and robot). `TrialAnalysis.to_dict()` is the JSON report of
`robotctl analyze --json`: `step_length_m`/`_bl` (mean over the limit cycle, signed: + is head
first), `per_cycle`, `slip`, `model` (the same keys predicted), `excluded` (what was left out and
why) and `notes`.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_ctl.analysis import cycles as cycles_mod
from robot_ctl.analysis import joints as joints_mod
from robot_ctl.analysis import slip as slip_mod
from robot_ctl.analysis import stance as stance_mod
from robot_ctl.analysis.cycles import MOCAP_ENDS, MOCAP_STARTS, Cycles, segment_cycles
from robot_ctl.analysis.markers import MarkerMap
from robot_ctl.analysis.memory import release_free_memory
from robot_ctl.analysis.prediction import ModelPrediction, predict
from robot_ctl.analysis.slip import (
    SlipProfile,
    SlipSamples,
    foot_statistics,
    robot_statistics,
    slip_profile,
    slip_samples,
    travel_directions,
)
from robot_ctl.analysis.stance import StanceIntervals, stance_intervals
from robot_ctl.analysis.timeseries import interp_valid, runs
from robot_ctl.analysis.track import SIMULATED_NO_MARKERS_FIX, BodyTrack, track_body
from robot_ctl.analysis.trial import Trial, load_trial
from robot_ctl.config import RobotConfig
from robot_ctl.errors import DataError, UsageError
from robot_ctl.gait import GaitParams

TWO_PI = 2.0 * math.pi
REPORT_SCHEMA = "robotctl.analysis/1"
GAP_FACTOR = 1.5
MAX_LISTED = 20
CONTACT_CHUNK = 16384  # commands whose gait targets `_check_contacts` computes at a time


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of the analysis (SI units; defaults are what `robotctl analyze` uses).

    up_axis: Motive's vertical ("auto", "x", "y", "z"). joints: "auto" (the `/state` readback
    when it covers every servo, else the commands), "commanded" or "measured";
    lift_threshold_rad: stance from the measured lift (`robot_ctl.analysis.joints`). feet: "auto"
    (foot markers when present), "markers" or "kinematic" (`robot_ctl.analysis.track`).
    max_gap_s: longest stretch without a pose that is bridged by interpolation.
    transient_cycles: force the transient length (None: the convergence rule of
    `robot_ctl.analysis.cycles`); rel_tol / abs_tol_bl: that rule's tolerance.
    samples_per_stance, stance_trim, stick_bl_per_cycle: slip sampling (`robot_ctl.analysis.slip`);
    stance_trim None: `auto_trim` (0 for kinematic feet; for foot markers a mocap frame with the
    stance from the measured lift, a command tick plus a frame with the commanded contacts; the
    trimmed edges' slip path is extrapolated, `robot_ctl.analysis.slip.edge_path`);
    smooth_feet: average the foot tip over one sub-interval before differencing (mocap noise).
    model: compute the model prediction; model_phases: its phases per cycle.
    profile_per_cycle: samples per cycle of the displacement/velocity profile;
    velocity_window_cycles: its differentiation window. profile_bins: phase bins of the slip
    profiles.
    """

    up_axis: str = "auto"
    joints: str = "auto"
    feet: str = "auto"
    lift_threshold_rad: float = joints_mod.DEFAULT_LIFT_THRESHOLD_RAD
    max_gap_s: float = 0.05
    transient_cycles: int | None = None
    rel_tol: float = cycles_mod.REL_TOL
    abs_tol_bl: float = cycles_mod.ABS_TOL_BL
    samples_per_stance: int = slip_mod.DEFAULT_SAMPLES
    stance_trim: float | None = None
    stick_bl_per_cycle: float = slip_mod.DEFAULT_STICK_BL_PER_CYCLE
    smooth_feet: bool = True
    model: bool = True
    model_phases: int = 256
    profile_per_cycle: int = 100
    velocity_window_cycles: float = 0.04
    profile_bins: int = slip_mod.PROFILE_BINS

    def __post_init__(self) -> None:
        """Refuse options that would give NaN figures without a word (ValueError)."""
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise ValueError(
                f"max_gap_s must be a finite number of seconds > 0, got {self.max_gap_s}"
            )
        if self.transient_cycles is not None and not (
            isinstance(self.transient_cycles, int) and self.transient_cycles >= 0
        ):
            raise ValueError(
                f"transient_cycles must be None or an int >= 0, got {self.transient_cycles}"
            )


@dataclass(frozen=True)
class MotionProfile:
    """CoG displacement and velocity along the direction of travel over the gait (Fig. 1d).

    t (P,): s from the gait start; tau (P,): commanded phase (rad). displacement (P,) m and
    velocity (P,) m/s along `travel` (unit, trial frame, pointing the way a head-first walk
    goes: + is head first), NaN where unknown; model_displacement,
    model_velocity: the model's, same grid (None without a model), at the commanded phase of
    t − model_delay_s: the model moves as the servos do, `model_delay_s` (s) behind their
    commands (from the report's `servo_tracking`, `model_delay`; 0 when not measured).
    """

    t: np.ndarray
    tau: np.ndarray
    displacement: np.ndarray
    velocity: np.ndarray
    travel: np.ndarray
    model_displacement: np.ndarray | None
    model_velocity: np.ndarray | None
    model_delay_s: float = 0.0
    model_delay_from: str = "not measured: the model at the commanded phase"


@dataclass(frozen=True)
class FeetLag:
    """How late the stance windows the slip is measured over follow the commanded contacts:
    mean delay (s) of touchdown and lift-off behind the commanded contact changes, and their
    mean, `delay_s`, which the slip figures delay the model by (NaN: no stance to compare)."""

    touchdown_s: float
    liftoff_s: float
    source: str

    @property
    def delay_s(self) -> float:
        """The mean of the touchdown and lift-off delays (s); 0 when unknown."""
        mean = 0.5 * (self.touchdown_s + self.liftoff_s)
        return mean if math.isfinite(mean) else 0.0


@dataclass
class TrialAnalysis:
    """Everything measured on one trial (numpy arrays inside) and the model's prediction."""

    trial: Trial
    options: AnalysisOptions
    track: BodyTrack
    cycles: Cycles
    stance: StanceIntervals
    slip: SlipSamples
    feet: list[dict[str, object]]
    robot_slip: dict[str, float]
    profile: SlipProfile
    motion: MotionProfile
    prediction: ModelPrediction | None
    model_error: str | None
    joints: joints_mod.Joints | None = None
    tracking: joints_mod.Tracking | None = None
    feet_lag: FeetLag | None = None
    excluded: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def limit_steps_m(self) -> np.ndarray:
        """Step lengths (m) of the cycles the mean is over: the limit cycle, else the valid cycles
        that are not the transient; empty when only the from-rest transient was measured (its
        step is not the gait's: `no_limit_cycle_reason`)."""
        return self.cycles.step_length_m[slip_mod.limit_or_steady(self.cycles)]

    @property
    def transient_steps_m(self) -> np.ndarray:
        """Step lengths (m) of the valid transient cycles (from rest; never the trial's step)."""
        return self.cycles.step_length_m[self.cycles.valid & self.cycles.transient]

    @property
    def no_limit_cycle_reason(self) -> str | None:
        """Why the trial has no limit-cycle step although a transient cycle was measured (None
        when it has one, or when no cycle at all was measured: `no_step_error` says why)."""
        return transient_only_reason(self.cycles)

    @property
    def step_length_m(self) -> float:
        """Mean step length over the limit-cycle cycles (m/cycle, + head first); NaN if none."""
        steps = self.limit_steps_m
        return float(steps.mean()) if steps.size else math.nan

    @property
    def step_length_std_m(self) -> float:
        """Standard deviation of the limit-cycle step lengths (m); NaN for fewer than two cycles,
        whose spread is not measured (0 had read as a perfect repeat in pooled tables)."""
        steps = self.limit_steps_m
        return float(steps.std(ddof=1)) if steps.size > 1 else math.nan

    @property
    def step_length_bl(self) -> float:
        """Mean step length in body lengths per cycle."""
        return self.step_length_m / self.trial.body_length_m

    def to_dict(self) -> dict[str, Any]:
        """The JSON report (NaN as None via `json_safe`)."""
        return json_safe(_report(self))


def _check_max_gap(trial: Trial, max_gap_s: float) -> None:
    """Refuse a `max_gap_s` (s) shorter than the interval between the recorded mocap frames,
    where then no pose between frames can be interpolated and every cycle looks like a gap.

    UsageError when the stream itself is that slow; DataError when its frame numbers show
    that it was fast enough but most of its frames are missing from the file (lost on the way).
    """
    times = trial.t_mocap_s
    if times.size < 2:
        return
    interval = float(np.median(np.diff(times)))
    if not (interval > 0 and max_gap_s < interval):
        return
    numbers = trial.mocap.frame_number
    steps = np.diff(numbers)
    numbered = (numbers[:-1] >= 0) & (steps > 0)
    if np.any(numbered):
        per_frame = float(np.median(np.diff(times)[numbered] / steps[numbered]))
        if 0 < per_frame <= max_gap_s:
            valid = numbers[numbers >= 0]
            first, last = int(valid.min()), int(valid.max())
            raise DataError(
                f"{trial.path}: only {times.size} of its {last - first + 1} mocap frames (frame "
                f"numbers {first}..{last}, {1e3 * per_frame:.2f} ms apart) are in the file: "
                f"the frames recorded are {interval * 1e3:.1f} ms apart, more than "
                f"--max-gap-ms {max_gap_s * 1e3:g} bridges, so no cycle could be tracked",
                f"`robotctl info {shlex.quote(str(trial.path))}` lists the dropped frames; record "
                "the trial again (check the network to Motive), or pass --max-gap-ms "
                f"{math.ceil(2 * interval * 1e3)} to interpolate poses across the missing frames",
            )
    raise UsageError(
        f"--max-gap-ms {max_gap_s * 1e3:g} (50 unless given) is shorter than one mocap frame "
        f"interval ({interval * 1e3:.2f} ms): no pose between frames could be bridged",
        f"pass --max-gap-ms {math.ceil(2 * interval * 1e3)} or more",
    )


def analyze_trial(
    trial: Trial | Path | str,
    options: AnalysisOptions | None = None,
    *,
    robot: Path | str | RobotConfig | None = None,
    gait: str | GaitParams | None = None,
    markers: MarkerMap | str | None = None,
) -> TrialAnalysis:
    """Analyse a trial (a `Trial` or a path, loaded with `robot`/`gait`/`markers`, see
    `load_trial`). Raises DataError for a file that cannot be analysed at all; missing or bad
    data inside a readable trial is left out and listed in `excluded`."""
    options = options or AnalysisOptions()
    if not isinstance(trial, Trial):
        trial = load_trial(trial, robot=robot, gait=gait, markers=markers)
    _check_max_gap(trial, options.max_gap_s)
    notes = list(trial.notes)
    try:
        joints = joints_mod.choose_joints(trial, options.joints)
    except ValueError as err:
        raise DataError(f"{trial.path}: {err}", "use --joints auto or --joints commanded") from None
    if joints.source == "commanded" and options.joints == "auto":
        shifted = (
            "made as late as the servos follow them, as the next note says: an error in that lag"
            if joints.lag is not None
            else "not shifted: the servos' lag"
        )
        notes.append(
            f"joint angles and stance from the commands ({joints.reason}), {shifted} shows up "
            "as slip"
        )
    servo_tracking = joints_mod.tracking(trial, joints) if joints.source == "measured" else None
    track = track_body(trial, options.up_axis, options.max_gap_s, joints, options.feet)
    release_free_memory()  # its frame-chunk temporaries' heap pages
    notes.extend(track.notes)
    cycles = segment_cycles(
        trial,
        track,
        options.max_gap_s,
        options.transient_cycles,
        options.rel_tol,
        options.abs_tol_bl,
    )
    if len(cycles) == 0:
        raise no_cycle_error(trial, cycles)
    given = options.transient_cycles
    limit = int(cycles.limit.sum())
    if given is not None and limit < 2:
        which = "the step length is that one cycle's" if limit else "no limit-cycle step length"
        notes.append(
            f"--transient {given} leaves {limit} limit cycle(s) of the trial's {len(cycles)}: "
            f"{which}; pass --transient {max(len(cycles) - 2, 0)} or less"
        )
    transient_only = transient_only_reason(cycles)
    if transient_only is not None:
        notes.append(transient_only)
    stance = stance_intervals(trial, joints, options.lift_threshold_rad)
    trim = options.stance_trim
    if trim is None:
        trim = auto_trim(trial, track, stance, joints.source == "measured")
    slip = slip_samples(
        trial,
        track,
        cycles,
        stance,
        options.samples_per_stance,
        options.max_gap_s,
        options.stick_bl_per_cycle,
        trim,
        options.smooth_feet,
    )
    release_free_memory()
    complete = int(slip.stance.complete.sum())
    unknown = int((slip.stance.complete & ~slip.valid).sum())
    if track.feet_from_markers and options.feet == "auto" and unknown >= max(1, complete // 10):
        notes.append(
            f"{unknown} of {complete} stance intervals lost to foot-marker gaps over "
            f"{1000 * options.max_gap_s:g} ms: `--feet kinematic` takes the feet from the module "
            "markers and the joint angles instead, and keeps those in which the module markers "
            "were seen"
        )
    prediction, model_error = None, None
    if options.model:
        try:
            prediction = predict(trial.gait, trial.robot, trial.freq_hz, options.model_phases)
        except (ImportError, ValueError, AttributeError) as err:
            model_error = f"no model prediction: {err}"
            notes.append(model_error)
    delay, delay_from = model_delay(servo_tracking, joints.lag)
    motion = motion_profile(trial, track, cycles, prediction, options, delay, delay_from)
    analysis = TrialAnalysis(
        trial=trial,
        options=options,
        track=track,
        cycles=cycles,
        stance=stance,
        slip=slip,
        feet=foot_statistics(slip),
        robot_slip=robot_statistics(slip),
        profile=slip_profile(slip, options.profile_bins),
        motion=motion,
        prediction=prediction,
        model_error=model_error,
        joints=joints,
        tracking=servo_tracking,
        feet_lag=feet_lag(trial, stance, stance_mod.source(joints)),
        notes=notes,
    )
    analysis.excluded = _exclusions(analysis)
    _check_contacts(analysis)
    _check_direction(analysis)
    release_free_memory()  # the stages' temporaries, before the report and figures
    return analysis


def _check_direction(analysis: TrialAnalysis) -> None:
    """Note a trial measured going the other way than its model, which a marker map in the
    wrong order gives without any other sign on a leg gait (review25E): the markers of a
    straight body fit it as well tail first, so head and tail, left and right trade places."""
    prediction, measured = analysis.prediction, analysis.step_length_m
    if prediction is None or not math.isfinite(measured):
        return
    model = prediction.step_length_m
    if measured * model < 0 and abs(measured) > 0.25 * abs(model):
        analysis.notes.append(
            f"the robot went the other way than the model ({100 * measured:+.2f} against "
            f"{100 * model:+.2f} cm/cycle): check that the marker map runs head first (module 1 "
            "is the head; `--markers ID1,…,IDn`) and the robot config's direction signs"
        )


def no_cycle_error(trial: Trial, cycles: Cycles) -> DataError:
    """DataError for a trial whose gait did not run one whole cycle."""
    ran = cycles.commanded_cycles
    return DataError(
        f"{trial.path}: no whole gait cycle: the gait ran {ran:.2f} cycle"
        f"{'' if ran == 1 else 's'} ({ran / trial.freq_hz:.2f} s at {trial.freq_hz:g} Hz); step "
        "length and slip are measured per whole cycle",
        "record a trial of at least 2 gait cycles (e.g. `robotctl run --cycles 3 --record DIR`)",
    )


def _cycle_list(cycles: Cycles, mask: np.ndarray) -> tuple[str, str]:
    """("cycle 1", "has") / ("cycles 2, 3", "have") (1-based) for the cycles in `mask`."""
    numbers = [str(int(cycles.index[k]) + 1) for k in np.flatnonzero(mask)]
    one = len(numbers) == 1
    return f"cycle{'' if one else 's'} {', '.join(numbers)}", "has" if one else "have"


def transient_only_reason(cycles: Cycles) -> str | None:
    """Why a trial whose only measured cycles are the transient (from rest) has no limit-cycle
    step length and no slip; None when it has a limit-cycle step, or no measured cycle at all."""
    measured = cycles.valid & cycles.transient
    if slip_mod.limit_or_steady(cycles).any() or not measured.any():
        return None
    steps = ", ".join(f"{100 * s:+.2f}" for s in cycles.step_length_m[measured])
    names, verb = _cycle_list(cycles, measured)
    later = ~cycles.transient
    rest = (
        "the later {} {} no step (excluded)".format(*_cycle_list(cycles, later))
        if later.any()
        else f"the trial has no later complete cycle ({len(cycles)} in all)"
    )
    return (
        f"no limit-cycle step length (transient only): only the transient {names} (from rest: "
        f"{steps} cm) {verb} a step, and {rest}; the transient is not the gait's step length, "
        "nor are its stances the gait's slip"
    )


def no_step_error(analysis: TrialAnalysis) -> DataError | None:
    """DataError saying why no limit-cycle step length could be measured (None when there is
    one): which cycles failed and the likely cause (stale mocap frames, markers not seen, gaps,
    or a trial whose only measured cycles are the from-rest transient)."""
    if math.isfinite(analysis.step_length_m):
        return None
    trial, track, cycles = analysis.trial, analysis.track, analysis.cycles
    reasons: dict[str, int] = {}
    for reason in cycles.reason:
        if reason:
            reasons[reason] = reasons.get(reason, 0) + 1
    why = "; ".join(f"{count} × {reason}" for reason, count in reasons.items())
    frames = max(track.t.size, 1)
    transient_only = transient_only_reason(cycles)
    if transient_only is not None and not why:
        given = analysis.options.transient_cycles
        fix = (
            f"pass --transient {max(len(cycles) - 2, 0)} or less: --transient {given} makes "
            f"all {len(cycles)} complete cycles the transient"
            if given
            else "record more cycles (e.g. `robotctl run --cycles 4 --record DIR`); for a trial "
            "that started in the gait's steady motion, --transient 0 takes its first cycle"
        )
        return DataError(f"{trial.path}: {transient_only}", fix)
    if transient_only is not None:
        names, verb = _cycle_list(cycles, cycles.valid & cycles.transient)
        what = (
            f"{trial.path}: no limit-cycle step length (transient only): of the {len(cycles)} "
            f"complete cycles only the transient {names} (from rest) {verb} mocap poses at both "
            f"ends and over half of it ({why})"
        )
    else:
        what = (
            f"{trial.path}: no step length: none of the {len(cycles)} complete cycles has mocap "
            f"poses at both ends and over half of it ({why})"
        )
    if track.frozen >= 0.1 * frames:
        cause = (
            f"{track.frozen} of {track.t.size} mocap frames are stale repeats of the frame before"
        )
        fix = (
            "the mocap stream re-sent old frames: check Motive's streaming and the network "
            "to it (`robotctl info FILE` shows the frame rate), then record again"
        )
    elif track.no_markers >= 0.1 * frames:
        cause = (
            f"{track.no_markers} of {track.t.size} mocap frames show fewer than two module markers"
        )
        fix = (
            SIMULATED_NO_MARKERS_FIX
            if trial.mocap_simulated
            else "check that Motive tracked every module marker and the marker map "
            f"({trial.marker_map.source}; --markers ID1,...,IDn), then record again"
        )
    elif all(r.startswith((MOCAP_ENDS, MOCAP_STARTS)) for r in cycles.reason if r):
        edges = [
            f"{which} {t:.2f} s into the gait"
            for which, t, prefix in (
                ("start", track.t[0], MOCAP_STARTS),
                ("end", track.t[-1], MOCAP_ENDS),
            )
            if any(r.startswith(prefix) for r in cycles.reason)
        ]
        cause = (
            f"the recording's mocap frames {' and '.join(edges)}: no whole cycle has them at "
            "both ends"
        )
        fix = (
            "nothing to bridge: the mocap stream started late or stopped early, or the "
            "recording was cut (`robotctl info FILE` says which); record again and let the "
            "trial run its cycles"
        )
    else:
        cause = "mocap gaps at the cycle ends"
        fix = (
            "`robotctl info FILE` lists the mocap gaps; bridge longer ones with --max-gap-ms, "
            "or record again with a steady mocap stream"
        )
    return DataError(f"{what}; {cause}", fix)


def auto_trim(
    trial: Trial, track: BodyTrack, stance: StanceIntervals, measured_lift: bool = False
) -> float:
    """Stance fraction trimmed at each end (the edges' slip path is extrapolated, not lost:
    `robot_ctl.analysis.slip.edge_path`). 0 for feet from the module markers and the joint
    angles (continuous by construction). For foot markers the foot between two mocap frames is
    interpolated, so a sample less than a frame from touchdown or lift-off mixes in swing: with
    stance from the measured lift (`measured_lift`; its windows lie inside the stance) one mocap
    frame, with the commanded contacts one command tick plus one mocap frame (the foot lands
    and lifts between the ticks)."""
    if len(stance) == 0 or not track.feet_from_markers:
        return 0.0
    duration = float(np.median(stance.t_off - stance.t_on))
    if duration <= 0:
        return 0.0
    tick = float(np.median(np.diff(trial.t_cmd_s))) if len(trial.cmd) > 1 else 0.0
    frame = float(np.median(np.diff(track.t))) if track.t.size > 1 else 0.0
    return min((frame if measured_lift else tick + frame) / duration, 0.2)


def model_delay(
    tracking: joints_mod.Tracking | None, lag: joints_mod.ServoLag | None = None
) -> tuple[float, str]:
    """The delay (s) the model's motion curves are drawn with, and where it came from: from the
    report's `servo_tracking`, the mean lag of the body and retraction joints (the ones that
    move the body in the plane; the lift only tilts the legs), else its `lag_ms`; with
    commanded joints, the same mean of the lags they were shifted by (`lag`); else 0."""
    if tracking is None:
        kinds = [lag.shift_s(k) for k in ("body", "retract")] if lag is not None else []
        kinds = [k for k in kinds if k > 0]
        if kinds:
            return float(np.mean(kinds)), "the servo lag the commanded joints were shifted by"
        return 0.0, "not measured (commanded joints): the model at the commanded phase"
    report = tracking.to_dict()
    kinds = [
        float(v)
        for key in ("body_lag_ms", "retract_lag_ms")
        if isinstance(v := report.get(key), int | float) and math.isfinite(v)
    ]
    if kinds:
        return 1e-3 * float(np.mean(kinds)), "servo_tracking: the body and retraction joints' lag"
    lag_ms = report.get("lag_ms")
    if isinstance(lag_ms, int | float) and math.isfinite(lag_ms):
        return 1e-3 * float(lag_ms), "servo_tracking.lag_ms: the measured joints' lag"
    return 0.0, "servo lag unknown: the model at the commanded phase"


def feet_lag(trial: Trial, stance: StanceIntervals, source: str) -> FeetLag:
    """Mean delay (s) of the complete stance windows' touchdown and lift-off behind the nearest
    commanded contact change of the same foot (first and last command down, as `stance`'s);
    `source` names where the windows came from (the commanded contacts: delay 0)."""
    gait = trial.gait_mask
    t = trial.t_cmd_s[gait]
    on_lags: list[float] = []
    off_lags: list[float] = []
    for side, contact in enumerate((trial.cmd.contact_l[gait], trial.cmd.contact_r[gait])):
        if contact.ndim != 2 or contact.shape[1] != trial.n_modules:
            continue
        for i in range(trial.n_modules):
            starts, ends = runs(contact[:, i] == 1)
            rows = stance.of_foot(i + 1, side)
            rows = rows[stance.complete[rows]]
            if not starts.size or not rows.size:
                continue
            for commanded, measured, out in (
                (t[starts], stance.t_on[rows], on_lags),
                (t[ends - 1], stance.t_off[rows], off_lags),
            ):
                out.extend((measured - commanded[_nearest(commanded, measured)]).tolist())
    return FeetLag(
        float(np.mean(on_lags)) if on_lags else math.nan,
        float(np.mean(off_lags)) if off_lags else math.nan,
        source,
    )


def _nearest(ascending: np.ndarray, times: np.ndarray) -> np.ndarray:
    """For each of `times` (s) the index of the nearest of `ascending` (s, sorted), the earlier
    of two as near: the argmin of their distances, without the (times × ascending) matrix of
    them (a stance per foot and cycle against as many contact changes: 26 MB for an hour)."""
    after = np.searchsorted(ascending, times)
    before = np.maximum(after - 1, 0)
    after = np.minimum(after, ascending.size - 1)
    earlier = np.abs(times - ascending[before]) <= np.abs(times - ascending[after])
    return np.where(earlier, before, after)


def motion_profile(
    trial: Trial,
    track: BodyTrack,
    cycles: Cycles,
    prediction: ModelPrediction | None,
    options: AnalysisOptions,
    model_delay_s: float = 0.0,
    model_delay_from: str = "not measured: the model at the commanded phase",
) -> MotionProfile:
    """CoG displacement and velocity on a regular grid (Fig. 1d), along the travel direction
    signed so that + is head first, as every step figure (a tail-first walk read +77 cm under a
    title of -25.8 cm/cycle; audit18_analysis 4). The model's curves are at the commanded phase
    of t − `model_delay_s` (s): the servos' lag behind their commands (audit22 M1: drawn
    undelayed, body60 at 1 Hz differed from the measured velocity by 54 mm/s RMS, 15 delayed)."""
    gait = trial.gait_mask
    t_gait, phase = trial.t_cmd_s[gait], trial.cmd.phase[gait]
    period = 1.0 / trial.freq_hz
    dt = period / options.profile_per_cycle
    t = np.arange(0.0, t_gait[-1] + 0.5 * dt, dt)
    tau = np.interp(t, t_gait, phase)
    _, _, direction, head_first = travel_directions(cycles)
    travel = head_first * direction
    h = 0.5 * options.velocity_window_cycles * period

    def along(points: np.ndarray) -> np.ndarray:
        return points @ travel

    def measured(times: np.ndarray) -> np.ndarray:
        return along(interp_valid(times, track.t, track.cog, track.valid, options.max_gap_s))

    disp = measured(t)
    vel = (measured(t + h) - measured(t - h)) / (2 * h)
    # Within half a window of the gait's ends the difference mixes in the ramps: left out.
    edge = (t < h) | (t > t_gait[-1] - h)
    vel[edge] = np.nan
    model_disp = model_vel = None
    if prediction is not None:

        def model(times: np.ndarray) -> np.ndarray:
            taus = np.interp(times - model_delay_s, t_gait, phase)
            return along(prediction.pose_at(np.maximum(taus, 0.0))[..., :2])

        model_disp = model(t)
        model_vel = (model(t + h) - model(t - h)) / (2 * h)
        model_vel[edge] = np.nan
    return MotionProfile(
        t, tau, disp, vel, travel, model_disp, model_vel, model_delay_s, model_delay_from
    )


def _check_contacts(analysis: TrialAnalysis) -> None:
    """Note when the recorded contacts disagree with the gait the metadata names."""
    from robot_ctl.gait import GaitGenerator

    trial = analysis.trial
    gait = trial.gait_mask
    recorded = trial.cmd.contact_l[gait]
    if recorded.size == 0 or recorded.shape[1] != trial.n_modules:
        return
    generator = GaitGenerator(trial.gait, trial.n_modules)
    phase = trial.cmd.phase[gait]
    known = recorded >= 0
    differ = 0  # known contacts unlike the gait's, a few commands at a time (its samples are big)
    for start in range(0, phase.size, CONTACT_CHUNK):
        rows = slice(start, start + CONTACT_CHUNK)
        expected = generator.sample(phase[rows]).contact_l
        differ += int((((recorded[rows] == 1) != expected) & known[rows]).sum())
    total = int(known.sum())
    mismatch = differ / total if total else 0.0
    if mismatch > 0.02:
        analysis.notes.append(
            f"{100 * mismatch:.0f}% of the recorded contacts differ from gait {trial.gait.name} "
            "of the metadata: the model prediction may not be for the gait that ran"
        )


def _gaps(track: BodyTrack) -> list[dict[str, float]]:
    t = track.t
    if t.size < 3:
        return []
    step = np.diff(t)
    median = float(np.median(step))
    at = np.flatnonzero(step > GAP_FACTOR * median)
    return [
        {
            "at_s": float(t[i]),
            "length_s": float(step[i]),
            "frames_missing": round(step[i] / median) - 1,
        }
        for i in at
    ]


def _exclusions(a: TrialAnalysis) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    trial, cycles, slip = a.trial, a.cycles, a.slip
    if cycles.partial_cycles > 1e-6:
        nxt = int(cycles.index[-1]) + 2 if len(cycles) else 1
        out.append(
            {
                "what": "partial cycle",
                "count": 1,
                "reason": f"the gait stopped {cycles.partial_cycles:.2f} cycle into cycle {nxt}",
            }
        )
    for k in np.flatnonzero(~cycles.valid):
        out.append(
            {
                "what": "cycle",
                "cycle": int(cycles.index[k]) + 1,
                "count": 1,
                "reason": cycles.reason[k],
            }
        )
    transient = np.flatnonzero(cycles.transient)
    if transient.size:
        out.append(
            {
                "what": "transient cycles (not in the mean step length)",
                "count": int(transient.size),
                "cycles": [int(cycles.index[k]) + 1 for k in transient],
                "reason": cycles.rule,
            }
        )
    st = slip.stance
    partial = int((~st.complete).sum())
    if partial:
        out.append(
            {"what": "stance intervals", "count": partial, "reason": "cut by the gait start or end"}
        )
    unknown = int((st.complete & ~slip.valid).sum())
    if unknown:
        out.append(
            {
                "what": "stance intervals",
                "count": unknown,
                "reason": f"foot position unknown (mocap gap or pose missing > "
                f"{1000 * a.options.max_gap_s:g} ms)",
            }
        )
    outside = int((st.complete & slip.valid & ~slip.included).sum())
    if outside:
        out.append(
            {
                "what": "stance intervals",
                "count": outside,
                "reason": "outside the limit cycle (transient or invalid cycle)",
            }
        )
    if a.track.frozen:
        out.append(
            {
                "what": "mocap frames (stale repeats)",
                "count": a.track.frozen,
                "reason": "every marker exactly as in the previous frame while the robot walks",
            }
        )
    if a.track.rejected:
        out.append(
            {
                "what": "module marker samples (outliers)",
                "count": a.track.rejected,
                "reason": "more than 2 cm from the fitted shape: label swap, ghost marker, or the "
                "joints not where assumed",
            }
        )
    no_pose = a.track.no_markers
    if no_pose:
        out.append(
            {
                "what": "mocap frames",
                "count": no_pose,
                "reason": "fewer than two module markers visible: no pose",
            }
        )
    filled = a.track.filled.sum(axis=0)
    if filled.any():
        out.append(
            {
                "what": "occluded module markers (filled from the pose fit)",
                "count": int(filled.sum()),
                "per_module": [int(x) for x in filled],
            }
        )
    gaps = _gaps(a.track)
    if gaps:
        bridged = sum(g["length_s"] <= a.options.max_gap_s for g in gaps)
        out.append(
            {
                "what": "mocap gaps",
                "count": len(gaps),
                "bridged": bridged,
                "frames_missing": int(sum(g["frames_missing"] for g in gaps)),
                "gaps": gaps[:MAX_LISTED],
                "reason": f"frame interval over {GAP_FACTOR:g}× the median; {bridged} of them "
                f"bridged by interpolation (up to --max-gap-ms {1000 * a.options.max_gap_s:g}), "
                "the rest leave no pose",
            }
        )
    if trial.cut_by_crash:
        out.append(
            {
                "what": "end of the recording",
                "count": 1,
                "reason": "the file was recovered after a crash; the recording ends where it "
                "was cut (stop_reason: "
                + str((trial.recovery or {}).get("stop_reason", "?"))
                + ")",
            }
        )
    return out


def _cycle_rows(a: TrialAnalysis) -> list[dict[str, Any]]:
    c = a.cycles
    bl = a.trial.body_length_m
    rows = []
    for k in range(len(c)):
        step = float(c.step_length_m[k])
        period = float(c.t_end[k] - c.t_start[k])
        rows.append(
            {
                "cycle": int(c.index[k]) + 1,
                "t_start_s": float(c.t_start[k]),
                "t_end_s": float(c.t_end[k]),
                "step_length_m": step,
                "step_length_cm": 100.0 * step,
                "step_length_bl": step / bl,
                "velocity_m_s": step / period if period > 0 else math.nan,
                "lateral_drift_m": float(c.lateral_m[k]),
                "heading_deg": math.degrees(float(c.heading[k])),
                "heading_change_deg": math.degrees(float(c.heading_change[k])),
                "mocap_coverage": float(c.coverage[k]),
                "valid": bool(c.valid[k]),
                "phase": "transient" if c.transient[k] else ("limit" if c.limit[k] else "-"),
                "excluded_reason": c.reason[k] or None,
            }
        )
    return rows


def _report(a: TrialAnalysis) -> dict[str, Any]:
    trial = a.trial
    bl = trial.body_length_m
    steps = a.limit_steps_m
    step = a.step_length_m
    std = a.step_length_std_m
    slip = {
        **a.robot_slip,
        "feet": a.feet,
        "stick_bl_per_cycle": a.slip.stick_bl_per_cycle,
        "samples_per_stance": int(a.slip.displacement.shape[1]) if len(a.stance) else 0,
        "stance_trim": a.slip.trim,
    }
    report: dict[str, Any] = {
        "schema": REPORT_SCHEMA,
        "trial": {
            "path": str(trial.path),
            "name": trial.name,
            "gait": trial.gait.to_dict(trial.n_modules),
            "n_modules": trial.n_modules,
            "robot": trial.robot.name,
            "robot_source": trial.robot_source,
            "body_length_m": bl,
            "freq_hz": trial.freq_hz,
            "hz": trial.metadata.get("hz"),
            "surface": trial.surface,
            "mu": trial.mu,
            "recovered": trial.recovered,
            "marker_map": trial.marker_map.to_dict(),
            "up_axis": a.track.up_axis,
            "joints": a.joints.source if a.joints else "commanded",
            "joints_reason": a.joints.reason if a.joints else "",
            "stance_from": stance_mod.source(a.joints),
            "servo_lag": a.joints.lag.to_dict() if a.joints and a.joints.lag else None,
            "feet_from": "foot markers"
            if a.track.feet_from_markers
            else f"module markers + {a.joints.source if a.joints else 'commanded'} retraction "
            "+ geometry",
            "servo_tracking": a.tracking.to_dict() if a.tracking else None,
            "mocap_frames": len(trial.mocap),
            "commands": len(trial.cmd),
        },
        "step_length_m": step,
        "step_length_cm": 100.0 * step,
        "step_length_bl": step / bl,
        "step_length_std_m": std,
        "step_length_std_bl": std / bl,
        "velocity_m_s": step * trial.freq_hz,
        "cycles": {
            "complete": len(a.cycles),
            "commanded": a.cycles.commanded_cycles,
            "valid": int(a.cycles.valid.sum()),
            "transient": [int(a.cycles.index[k]) + 1 for k in np.flatnonzero(a.cycles.transient)],
            "limit": [int(a.cycles.index[k]) + 1 for k in np.flatnonzero(a.cycles.limit)],
            "limit_cycle_reached": bool(a.cycles.limit.any()),
            "converged": a.cycles.converged,
            "used_for_mean": int(steps.size),
            "rule": a.cycles.rule,
            "step_from": step_from(a),
            "transient_step_length_m": float(a.transient_steps_m.mean())
            if a.transient_steps_m.size
            else None,
            "no_limit_cycle_reason": a.no_limit_cycle_reason,
        },
        "per_cycle": _cycle_rows(a),
        "slip": slip,
        "model": a.prediction.summary if a.prediction is not None else None,
        "comparison": _comparison(a),
        "quality": {
            "fit_residual_median_m": float(np.nanmedian(a.track.residual))
            if a.track.valid.any()
            else None,
            "frames_with_pose": int(a.track.valid.sum()),
            "decoder": {"cmd": trial.cmd.decoder, "mocap": trial.mocap.decoder},
        },
        "excluded": a.excluded,
        "notes": a.notes,
        "figures": _figure_alignment(a),
    }
    if a.model_error:
        report["model_error"] = a.model_error
    return report


def _figure_alignment(a: TrialAnalysis) -> dict[str, object]:
    """How the figures align the model with the measurement in time (ms): the motion figure's
    model delayed by the servos' lag, the slip figure's by the feet's (stance windows' lag)."""
    lag = a.feet_lag
    return {
        "motion_model_delay_ms": 1e3 * a.motion.model_delay_s,
        "motion_model_delay_from": a.motion.model_delay_from,
        "slip_model_delay_ms": 1e3 * lag.delay_s if lag else 0.0,
        "slip_model_delay_from": "the stance windows' touchdown and lift-off behind the "
        f"commanded contact changes (stance from the {lag.source})"
        if lag
        else "none",
        "feet_touchdown_lag_ms": 1e3 * lag.touchdown_s if lag else None,
        "feet_liftoff_lag_ms": 1e3 * lag.liftoff_s if lag else None,
    }


def step_from(a: TrialAnalysis) -> str:
    """What the trial's step length is over: "limit cycle", "valid cycles after the transient"
    (no limit cycle was found among them), "transient only" (no step length: only the from-rest
    transient was measured) or "none" (no cycle measured)."""
    if a.cycles.limit.any():
        return "limit cycle"
    if a.limit_steps_m.size:
        return "valid cycles after the transient"
    return "transient only" if a.transient_steps_m.size else "none"


def _comparison(a: TrialAnalysis) -> dict[str, object] | None:
    p = a.prediction
    if p is None:
        return None
    step = a.step_length_m
    out: dict[str, object] = {
        "step_length_ratio": step / p.step_length_m if p.step_length_m else None,
        "step_length_error_pct": 100.0 * (step - p.step_length_m) / abs(p.step_length_m)
        if p.step_length_m
        else None,
    }
    model_slip = p.summary["slip"]
    assert isinstance(model_slip, dict)
    same_feet = model_slip_of_feet(p, slip_mod.stance_counts(a.slip))
    # Slip kind like for like: against the model over the feet that were measured (all of them
    # when every foot has a whole stance). The path over all feet only when all were measured.
    for key in ANGLE_KEYS:
        out[f"{key}_difference"] = a.robot_slip[key] - same_feet[key]
        out[f"model_{key}_measured_feet"] = same_feet[key]
    out["path_bl_per_cycle_difference"] = a.robot_slip["path_bl_per_cycle"] - float(
        model_slip["path_bl_per_cycle"]
    )
    out["model_path_bl_per_cycle_measured_feet"] = same_feet["path_bl_per_cycle"]
    return out


ANGLE_KEYS = (
    "fore_aft_index",
    "lateral_fraction",
    "fore_aft_index_module",
    "lateral_fraction_module",
)
"""The slip-kind statistics the report compares with the model's (slip-distance weighted)."""


def model_slip_of_feet(
    prediction: ModelPrediction, feet: dict[tuple[int, int], int]
) -> dict[str, float]:
    """The model's slip statistics over the measured `feet` ((module 1..n, side 0/1) → included
    stance intervals), like for like with the measured ones, which pool every included stance
    weighted by its slip distance: `ANGLE_KEYS` as the mean of the feet's own statistics, each
    weighted by its slip path per stance (the model's per cycle) × its stance count; and
    `path_bl_per_cycle`, the measured feet's paths summed (each foot's mean, as measured). Over
    all feet with equal counts this is the model's whole-robot figure. NaN for no feet (or, for
    the angles, no slip)."""
    model_slip = prediction.summary["slip"]
    assert isinstance(model_slip, dict)
    counts = {(module, slip_mod.SIDES[side]): n for (module, side), n in feet.items()}
    chosen = [
        (foot, counts[foot_key])
        for foot in model_slip["feet"]
        if (foot_key := (int(foot["module"]), str(foot["side"]))) in counts
    ]
    paths = [float(foot["path_bl"]) for foot, _ in chosen]
    out = {"path_bl_per_cycle": float(sum(paths)) if chosen else math.nan}
    for key in ANGLE_KEYS:
        pairs = [
            (float(foot["path_bl"]) * n, float(foot[key]))
            for foot, n in chosen
            if foot.get(key) is not None and math.isfinite(float(foot[key]))
        ]
        total = sum(w for w, _ in pairs)
        out[key] = sum(w * v for w, v in pairs) / total if total > 0 else math.nan
    return out


def json_safe(value: object) -> Any:
    """`value` with NaN/inf floats as None and numpy scalars as Python numbers, recursively."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value
