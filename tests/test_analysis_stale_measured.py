"""Stale mocap with measured joints: the `/state` readback is whole servo ticks, interpolated
between readbacks, so a robot that stands still while a servo's reading flickers or creeps by
under one tick is no stale stream; a stream that repeats old frames during a gait still is.

`run --sim --gait body60 --hz 33 --freq 1 --record` (noise-free simulated markers) had its
analysis leave out as stale the frames at the gait start where the servos had not started yet:
the readback 30 ms later, one tick on, interpolated to 0.9 tick of motion by then (over the
1e-4 rad taken as motion), and with them the pose at τ = 0, so cycle 1 had no CoG at its start.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from world_trials import write_world_trial

from robot_ctl.analysis import analyze_trial
from robot_ctl.analysis.track import MEASURED_STILL_RAD, frozen_frames
from robot_ctl.hal.units import RAD_PER_TICK
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def _stale(report: dict) -> list[dict]:
    return [e for e in report["excluded"] if e["what"] == "mocap frames (stale repeats)"]


def test_servos_that_have_not_started_at_the_gait_start_are_no_stale_stream(
    tmp_path: Path,
) -> None:
    path = tmp_path / "world33.mcap"
    write_world_trial(path, "body60", 33.0, None, cycles=2.0, freq=1.0)  # readback every 30 ms
    result = analyze_trial(path)
    report = result.to_dict()
    assert report["trial"]["joints"] == "measured"
    assert not _stale(report), report["excluded"]
    assert not any("stale" in note for note in report["notes"]), report["notes"]
    assert result.cycles.valid[0]  # the pose at the gait start is there


def test_a_readback_that_flickers_by_a_tick_on_a_still_robot_is_no_stale_stream(
    tmp_path: Path,
) -> None:
    path = tmp_path / "flicker.mcap"
    spec = SyntheticSpec(gait="body0", cycles=2.0, state=True, state_flicker_ticks=1)
    write_synthetic_trial(path, spec)
    report = analyze_trial(path).to_dict()
    assert report["trial"]["joints"] == "measured"
    assert not _stale(report), report["excluded"]
    assert report["step_length_m"] == pytest.approx(0.0, abs=1e-6)


def test_a_stale_stream_during_the_gait_is_left_out_with_measured_joints(tmp_path: Path) -> None:
    path = tmp_path / "stale.mcap"
    spec = SyntheticSpec(
        gait="body60",
        cycles=4.0,
        state=True,
        state_flicker_ticks=1,
        stale=((1.0, 1.03), (3.9, 4.05)),
    )
    write_synthetic_trial(path, spec)
    result = analyze_trial(path)
    report = result.to_dict()
    assert report["trial"]["joints"] == "measured"
    (stale,) = _stale(report)
    assert stale["count"] == pytest.approx((0.03 + 0.15) * 360, abs=4)
    assert [row["valid"] for row in report["per_cycle"]] == [True, False, False, True]


def test_legs_turned_in_the_ramp_are_no_motion_of_the_gait() -> None:
    """`run --sim --gait leg30 --hz 20`: the ramp-in turns the legs with every foot down and the
    body still, its markers repeating; the first gait frames, still repeats before the body
    starts, were left out as stale for the retraction the ramp had turned."""
    frames = 12
    ground = np.zeros((frames, 6, 2))
    body = np.zeros((frames, 5))
    retract = np.zeros((frames, 6))
    retract[:6, 0] = np.linspace(0.0, 10 * RAD_PER_TICK, 6)  # the ramp, then held
    retract[6:, 0] = retract[5, 0]
    walking = np.arange(frames) >= 6

    def angles_at(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return body[rows], retract[rows]

    assert not frozen_frames(ground, angles_at, walking, MEASURED_STILL_RAD).any()
    retract[9:, 0] += 2 * RAD_PER_TICK  # the legs turn in the gait: the repeats are stale
    assert (
        frozen_frames(ground, angles_at, walking, MEASURED_STILL_RAD).tolist()
        == [False] * 9 + [True] * 3
    )
