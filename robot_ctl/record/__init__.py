"""Trial recording: the MCAP trial writer, reading, recovery, inspection and replay.

`TrialRecorder` writes one trial file from a writer thread behind a bounded, non-blocking queue;
`open_trial` reads a finished file; `recover_trial` rebuilds a killed one; `trial_info` describes
one; `replay_trial` republishes one on zenoh.
"""

from __future__ import annotations

from robot_ctl.record.foxglove import foxglove_markers_payload
from robot_ctl.record.reader import TrialMessage, TrialReader, open_trial
from robot_ctl.record.writer import (
    RECORDER_KINDS,
    TOPICS,
    TrialRecorder,
    default_trial_path,
    encode_raw_mocap,
)

__all__ = [
    "RECORDER_KINDS",
    "TOPICS",
    "TrialMessage",
    "TrialReader",
    "TrialRecorder",
    "default_trial_path",
    "encode_raw_mocap",
    "foxglove_markers_payload",
    "open_trial",
]
