"""The whole-robot slip path per cycle is comparable with the model's: a sum over all 2n feet when
every foot was measured, else unknown, with the measured feet beside the model's same feet."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot_ctl.analysis import SyntheticSpec, analyze_trial, write_synthetic_trial
from robot_ctl.cli import main


def _trial(tmp: Path, cycles: float) -> Path:
    path = tmp / f"body60_{cycles:g}.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=cycles))
    return path


def test_with_every_foot_measured_the_path_is_the_sum_over_all_feet(tmp_path: Path) -> None:
    report = analyze_trial(_trial(tmp_path, 3.0)).to_dict()
    slip, model = report["slip"], report["model"]["slip"]
    assert slip["feet_measured"] == slip["feet_total"] == 12
    assert slip["path_bl_per_cycle"] == slip["path_bl_per_cycle_measured_feet"]
    # The body follows the model's cycle: the measured path is the model's, within 2 %.
    assert slip["path_bl_per_cycle"] == pytest.approx(model["path_bl_per_cycle"], rel=0.02)
    per_foot = sum(foot["path_bl"] for foot in slip["feet"])
    assert slip["path_bl_per_cycle"] == pytest.approx(per_foot, rel=1e-9)


@pytest.mark.parametrize("cycles", [1.0, 2.0])
def test_with_feet_missing_the_path_is_unknown_and_compared_on_the_same_feet(
    tmp_path: Path, cycles: float
) -> None:
    result = analyze_trial(_trial(tmp_path, cycles))
    report = result.to_dict()
    slip, model = report["slip"], report["model"]["slip"]
    measured = slip["feet_measured"]
    assert 0 < measured < 12 == slip["feet_total"]
    assert slip["path_bl_per_cycle"] is None  # the sum over all feet is not known
    assert report["comparison"]["path_bl_per_cycle_difference"] is None
    # Over the feet that were measured, the path matches the model's for those same feet
    # (summing a few feet against the model's twelve made it look half of the model's).
    same = report["comparison"]["model_path_bl_per_cycle_measured_feet"]
    assert slip["path_bl_per_cycle_measured_feet"] == pytest.approx(same, rel=0.03)
    assert same < 0.9 * model["path_bl_per_cycle"]
    names = {(f["module"], f["side"]) for f in slip["feet"] if f["stance_count"]}
    assert len(names) == measured


def test_the_summary_says_how_many_feet_the_path_is_over(tmp_path: Path, capsys) -> None:
    short, full = _trial(tmp_path, 1.0), _trial(tmp_path, 3.0)
    argv = ["analyze", "--no-plots", "--out", str(tmp_path / "out")]
    assert main([*argv, str(short)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    assert "path over all 12 feet unknown: only" in line and "for the same feet" in line
    assert main([*argv, str(full)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    assert "of all 12 feet" in line and "(model 1.79)" in line
    assert main([*argv, str(short), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["slip"]["feet_measured"] < 12
