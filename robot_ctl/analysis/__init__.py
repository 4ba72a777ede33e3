"""robot_ctl.analysis: slip analysis of recorded trials (numpy arrays, for the CLI and notebooks).

    from robot_ctl.analysis import load_trial, analyze_trial
    trial = load_trial("trials/20260101T120000Z_body60_n6.mcap")   # arrays: trial.cmd, .mocap, ...
    result = analyze_trial(trial)                                   # or analyze_trial(path)
    result.step_length_bl, result.cycles.step_length_m, result.slip.psi, result.to_dict()

Pieces, each usable alone: `load_trial` (file → `Trial`), `choose_joints` (measured `/state`
or commanded joint angles → `Joints`), `track_body` (pose fit, CoG, heading, foot tips →
`BodyTrack`), `segment_cycles` (→ `Cycles`: transient, limit cycle, step length per cycle),
`stance_intervals`, `slip_samples` (slip vectors, Ψ, magnitude), `foot_statistics`,
`robot_statistics`, `slip_profile`, `predict` (the model for the same gait and robot), the
figures in `robot_ctl.analysis.plots` and the multi-trial table in `robot_ctl.analysis.table`.
Trials with a known answer (tests, benchmarks) come from `sim_backend.synthetic_trial`.
"""

from __future__ import annotations

from robot_ctl.analysis.analyze import (
    AnalysisOptions,
    MotionProfile,
    TrialAnalysis,
    analyze_trial,
    json_safe,
    motion_profile,
)
from robot_ctl.analysis.cycles import Cycles, segment_cycles
from robot_ctl.analysis.joints import Joints, Tracking, choose_joints
from robot_ctl.analysis.markers import MarkerMap, rigid_id
from robot_ctl.analysis.prediction import ModelPrediction, predict
from robot_ctl.analysis.slip import (
    SlipProfile,
    SlipSamples,
    foot_statistics,
    robot_statistics,
    slip_profile,
    slip_samples,
)
from robot_ctl.analysis.stance import StanceIntervals, stance_intervals
from robot_ctl.analysis.track import BodyTrack, track_body
from robot_ctl.analysis.trial import Trial, load_trial

__all__ = [
    "AnalysisOptions",
    "BodyTrack",
    "Cycles",
    "Joints",
    "MarkerMap",
    "ModelPrediction",
    "MotionProfile",
    "SlipProfile",
    "SlipSamples",
    "StanceIntervals",
    "Tracking",
    "Trial",
    "TrialAnalysis",
    "analyze_trial",
    "choose_joints",
    "foot_statistics",
    "json_safe",
    "load_trial",
    "motion_profile",
    "predict",
    "rigid_id",
    "robot_statistics",
    "segment_cycles",
    "slip_profile",
    "slip_samples",
    "stance_intervals",
    "track_body",
]
