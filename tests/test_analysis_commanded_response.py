"""Commanded joints as late as the servos follow them (review23b F1–F3).

When the `/state` readback is sparse (`run --hz 1000` reads one servo per 100 ms) or absent, the
analysis takes the joints from the commands, made as late as the servos (`joints.commanded_joints`,
`ServoLag`). It moved every command of a kind later by one delay, which no servo follows:

- F1: at a duty factor above 0.5 the lift steps ±20° → 0° → ∓20°; a foot lifts 1° into a 20°
  step (the AX-12A ~9 ms behind the commands) but lands 19° into one (~68 ms), so one delay put
  every stance window ~29 ms early at touchdown and ~29 ms late at lift-off, in swing.
- F2: at 2 Hz and above the servos fall short of their commands as well as lagging them.
- F3: the body lag fitted to the module markers took in the stale (repeated) frames that
  `track_body` leaves out, an earlier shape, so it came out long.

Now each kind's commands pass through the AX-12A servo model and then the lag beyond the
model's own, unless the measured lag is under half the model's (joints that follow faster than
an AX-12A can: a synthetic trial with no servo in it stays exact).

The world trials are the simulated world's (`sim_backend.world.simulate_trial`, the AX-12A
models `run --sim` drives), written as `run --sim --record --hz 1000` records them: one command
per tick, 360 FPS module markers, one servo read back every 100 ms (so the analysis falls back
to the commanded joints). The world's own history is the truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from world_trials import WorldTrial, stance_errors, true_slip, write_world_trial

from robot_ctl.analysis import analyze_trial, load_trial
from robot_ctl.analysis import joints as joints_mod
from robot_ctl.analysis.stance import SHIFTED_LIFT
from robot_ctl.gait import GaitParams, parse_gait
from sim_backend.synthetic_trial import (
    SyntheticSpec,
    write_synthetic_trial,
)

HZ = 1000.0
STATE_EVERY_S = 0.1  # `run --hz 1000` reads one servo per 100 ms


def _world_trial(path: Path, gait: GaitParams, freq: float, cycles: float) -> WorldTrial:
    """`gait` on 6 modules in the simulated world, written as `run --sim --record --hz 1000`."""
    return write_world_trial(path, gait, HZ, STATE_EVERY_S, cycles=cycles, freq=freq)


def test_duty_0_6_stance_windows_from_the_commanded_lift_are_the_feet_own(
    tmp_path: Path,
) -> None:
    # leg30 at duty 0.6 (a gait the robot runs: 0.5 <= D < 1), 1 Hz, 1000 Hz, sparse readback.
    gait = GaitParams("leg30_d06", 0.0, math.radians(30.0), duty=0.6)
    path = tmp_path / "leg30_d06_hz1000.mcap"
    truth = _world_trial(path, gait, 1.0, 2.0)
    result = analyze_trial(path)
    assert result.joints is not None and result.joints.source == "commanded"
    assert result.joints.lag is not None and result.joints.lag.source["lift"] == "readback"
    on, off = stance_errors(result, truth)
    limit = {int(c) for c in result.cycles.index[result.cycles.limit]}
    fai, lat = true_slip(truth, limit)
    measured = result.robot_slip["lateral_fraction"], result.robot_slip["fore_aft_index"]
    # Shifted by one delay: touchdown -28.8 ms, lift-off +29.0 ms (the windows took in 29 ms of
    # swing at each end), lateral fraction 0.152 for a true 0.194, fore-aft 0.864 for 0.838.
    assert np.abs(on).max() < 0.005 and np.abs(off).max() < 0.005, (
        f"touchdown {1e3 * on.mean():+.1f} ms, lift-off {1e3 * off.mean():+.1f} ms; "
        f"lateral fraction {measured[0]:.3f} (true {lat:.3f}), fore-aft {measured[1]:.3f} "
        f"(true {fai:.3f})"
    )
    assert measured[0] == pytest.approx(lat, abs=0.01)
    assert result.joints.lag.through_model("lift")
    stance_from = result.to_dict()["trial"]["stance_from"]
    assert (
        stance_from
        == "commanded lift angle through the AX-12A servo model, delayed by the lag beyond it"
    )


def test_a_2_hz_gait_at_1000_hz_gives_the_true_kind_of_slip(tmp_path: Path) -> None:
    # hybrid30_15 at 2 Hz: the servos lag ~27 ms (a 20th of the cycle) and fall short at speed.
    path = tmp_path / "hybrid30_15_f2_hz1000.mcap"
    truth = _world_trial(path, parse_gait("hybrid30_15"), 2.0, 4.0)
    result = analyze_trial(path)
    assert result.joints is not None and result.joints.source == "commanded"
    limit = {int(c) for c in result.cycles.index[result.cycles.limit]}
    fai, lat = true_slip(truth, limit)
    # Shifted commands: lateral fraction 0.592 for a true 0.633, fore-aft 0.695 for 0.675.
    assert result.robot_slip["lateral_fraction"] == pytest.approx(lat, abs=0.02)
    assert result.robot_slip["fore_aft_index"] == pytest.approx(fai, abs=0.02)
    notes = [n for n in result.notes if "made as late as the servos' estimated lag" in n]
    assert notes and "commands passed through the AX-12A servo model" in notes[0], notes


def test_joints_that_follow_their_commands_at_once_stay_the_commands(tmp_path: Path) -> None:
    # A synthetic trial whose markers follow the commands with no lag has no servo in it: its
    # lag (0) is under half the AX-12A model's, so the commands are not passed through it.
    path = tmp_path / "body60_no_lag.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=2.0))
    result = analyze_trial(path)
    joints = result.joints
    assert joints is not None and joints.source == "commanded" and joints.lag is not None
    trial = result.trial
    assert np.array_equal(joints.at(trial.t_cmd_s), trial.cmd.goal_rad)
    assert result.to_dict()["trial"]["stance_from"] == SHIFTED_LIFT
    for kind in ("body", "lift"):
        assert joints.lag.lag_s[kind] == pytest.approx(0.0, abs=1e-3)
        assert joints.lag.model_s[kind] > 0.01 and not joints.lag.through_model(kind)
    notes = [n for n in result.notes if "made as late as the servos' estimated lag" in n]
    assert notes and "the body and lift commands shifted by their lag" in notes[0], notes


def test_the_servo_model_run_in_windows_is_the_whole_run(tmp_path: Path) -> None:
    # `servo_model_track` runs the model over 2 s windows side by side, each warmed up on the
    # 0.5 s before: it must give the response of one run over all the commands.
    path = tmp_path / "hybrid45_15_hz1000.mcap"
    _world_trial(path, parse_gait("hybrid45_15"), 1.0, 6.0)
    trial = load_trial(path)
    index = np.concatenate([joints_mod.kind_index(trial, k) for k in ("body", "lift")])
    goal = trial.cmd.goal_rad[:, index].T
    whole = joints_mod.servo_model_response(trial.t_cmd_s, goal)
    windows = joints_mod.servo_model_track(trial.t_cmd_s, goal)
    assert trial.t_cmd_s[-1] - trial.t_cmd_s[0] > 2 * joints_mod.MODEL_CHUNK_S  # 3 windows
    assert windows.shape == whole.shape
    assert np.abs(windows - whole).max() < 1e-6  # rad: a tick is 5e-3


LAG_S = 0.03
# 30 ms of every 100 ms re-sends the frame before (bridged: shorter than --max-gap-ms 50).
STALE = tuple((a, a + 0.03) for a in np.arange(0.0, 6.0, 0.1))


def test_stale_frames_do_not_pull_the_body_lag(tmp_path: Path) -> None:
    # F3: a stale frame shows the shape of an earlier time, so it pulled the fitted delay up;
    # the lift's lag, scaled by the body's measured over its model lag when no readback tells
    # it, followed.
    clean, stale = tmp_path / "clean.mcap", tmp_path / "stale.mcap"
    spec = {"gait": "body60", "cycles": 3.0, "servo_lag_s": LAG_S}  # no /state: commanded
    write_synthetic_trial(clean, SyntheticSpec(**spec))  # type: ignore[arg-type]
    write_synthetic_trial(stale, SyntheticSpec(**spec, stale=STALE))  # type: ignore[arg-type]
    a, b = analyze_trial(clean), analyze_trial(stale)
    assert a.joints is not None and a.joints.lag is not None
    assert b.joints is not None and b.joints.lag is not None
    assert b.track.frozen > 0.15 * b.track.t.size  # the analysis knows those frames are stale
    assert a.joints.lag.lag_s["body"] == pytest.approx(LAG_S, abs=0.001)
    # With the stale frames: body 35.2 ms (true 30), so the scaled lift 71.5 ms for 61.0.
    assert b.joints.lag.source["body"] == "markers"
    assert b.joints.lag.lag_s["body"] == pytest.approx(LAG_S, abs=0.002)
    assert b.joints.lag.lag_s["lift"] == pytest.approx(a.joints.lag.lag_s["lift"], abs=0.004)
