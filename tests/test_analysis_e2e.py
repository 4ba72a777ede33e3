"""End to end (issue 8): record `--sim` trials of body60 and leg45 on n = 6 with the simulated world
and OptiTrack, analyse them: the step length matches the model's within 5 %, and the slip
statistics differ between the two gaits in the direction the model predicts.

Needs the simulated world (`sim_backend.world`): `robotctl run --sim --gait G --modules 6
--cycles 3 --record DIR` must record `/mocap` frames of the simulated OptiTrack (one labeled
marker per module centre) alongside `/cmd`. Skipped until that module exists.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from robot_ctl.analysis import analyze_trial

# Two 10 s trials recorded one after the other (~22 s): the end-to-end check of issue 8. Marked
# slow (run with `-m slow`): it passed 6 of 7 runs here, once failing after the world tests had
# loaded the machine, and a flaky CI blocks every landing.
pytestmark = pytest.mark.slow

GAITS = ("body60", "leg45")
# The paper's slip statistics (Ψ against the direction of travel, Fig. 3), compared between the
# gaits where the model's difference is clear.
SLIP_KEYS = ("fore_aft_index", "lateral_fraction")
CLEAR_DIFFERENCE = 0.1


def _record(gait: str, out: Path) -> subprocess.CompletedProcess:
    # One after the other: two simulated worlds and control loops at once starve a 2-core
    # machine, and a starved world serves stale mocap frames.
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "robot_ctl.cli",
            "run",
            "--sim",
            "--gait",
            gait,
            "--modules",
            "6",
            "--cycles",
            "3",
            "--record",
            str(out),
            "--no-telemetry",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )


def test_sim_trials_match_the_model_and_slip_differs_as_predicted(tmp_path: Path) -> None:
    results = {}
    for gait in GAITS:
        proc = _record(gait, tmp_path / gait)
        assert proc.returncode == 0, (
            f"robotctl run --sim {gait} failed:\n{proc.stdout}\n{proc.stderr}"
        )
        files = sorted((tmp_path / gait).glob("*.mcap"))
        assert len(files) == 1, f"{gait}: expected one trial file, found {files}"
        results[gait] = analyze_trial(files[0])
    for gait, result in results.items():
        assert len(result.trial.mocap) > 0, f"{gait}: the trial has no /mocap frames"
        model = result.prediction
        assert model is not None
        ratio = result.step_length_m / model.step_length_m
        assert abs(ratio - 1) < 0.05, (
            f"{gait}: measured {result.step_length_m:.4f} m/cycle, model "
            f"{model.step_length_m:.4f} m/cycle (ratio {ratio:.3f})"
        )
    body, leg = results["body60"], results["leg45"]
    compared = 0
    for key in SLIP_KEYS:
        predicted = float(body.prediction.summary["slip"][key]) - float(
            leg.prediction.summary["slip"][key]
        )
        if abs(predicted) < CLEAR_DIFFERENCE:
            continue
        measured = body.robot_slip[key] - leg.robot_slip[key]
        compared += 1
        assert math.copysign(1, measured) == math.copysign(1, predicted), (
            f"{key}: body60 − leg45 measured {measured:+.3f}, model {predicted:+.3f}"
        )
    assert compared >= 1, "the model predicts no clear slip difference between the gaits"


def test_marker_noise_that_lengthens_the_slip_paths_is_named(tmp_path) -> None:
    """audit18_analysis 9: 1 mm of marker noise made leg30's slip path 13 % longer (3 mm: 77 %)
    and nothing said so."""
    from robot_ctl.analysis import analyze_trial
    from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

    notes = {}
    for noise in (0.0, 0.002):
        path = tmp_path / f"noise{noise}.mcap"
        write_synthetic_trial(path, SyntheticSpec(gait="leg30", noise_m=noise))
        notes[noise] = [n for n in analyze_trial(path).notes if "mm (median)" in n]
    assert not notes[0.0]
    assert notes[0.002] and "slip paths" in notes[0.002][0], notes
