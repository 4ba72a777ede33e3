"""The whole-robot slip path per cycle is comparable with the model's: a sum over all 2n feet when
every foot was measured, else unknown, with the measured feet beside the model's same feet."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robot_ctl.analysis import AnalysisOptions, analyze_trial
from robot_ctl.cli import main
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

# The synthetic trials start in the gait's steady motion: a trial of one complete cycle takes it
# with --transient 0 (by default its cycle 1, the from-rest transient, is no step nor slip of the
# gait: audit22 M3).
STEADY = AnalysisOptions(transient_cycles=0)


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
    result = analyze_trial(_trial(tmp_path, cycles), STEADY if cycles < 2 else None)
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
    assert main([*argv, str(short), "--transient", "0"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    assert "path over all 12 feet unknown: only" in line and "for the same feet" in line
    assert main([*argv, str(full)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    assert "of all 12 feet" in line and "(model 1.79)" in line
    assert main([*argv, str(short), "--json", "--transient", "0"]) == 0
    assert json.loads(capsys.readouterr().out)["slip"]["feet_measured"] < 12


def test_the_slip_kind_is_compared_with_the_model_over_the_same_feet(tmp_path: Path) -> None:
    """Fore-aft index and lateral fraction pool every included stance, weighted by its slip
    distance; the model's are taken over the same feet, each foot's own statistics weighted by
    its slip path × its included stances. With every foot measured once that is the model's
    whole-robot figure; with feet missing or measured twice, it is the like-for-like one, which
    the measured values then match, and the report's differences and the table's model columns
    use it."""
    from robot_ctl.analysis import slip as slip_mod
    from robot_ctl.analysis.table import trial_row

    once = analyze_trial(_trial(tmp_path, 2.5))  # all 12 feet, one stance each
    assert set(slip_mod.stance_counts(once.slip).values()) == {1}
    report = once.to_dict()
    model = report["model"]["slip"]
    comparison = report["comparison"]
    for key in ("fore_aft_index", "lateral_fraction", "fore_aft_index_module"):
        assert comparison[f"model_{key}_measured_feet"] == pytest.approx(model[key], rel=1e-6)

    twice = analyze_trial(_trial(tmp_path, 3.0))  # all 12 feet, some with two stances
    assert set(slip_mod.stance_counts(twice.slip).values()) == {1, 2}
    report = twice.to_dict()
    slip, model, comparison = report["slip"], report["model"]["slip"], report["comparison"]
    same = comparison["model_fore_aft_index_measured_feet"]
    # measured 0.4482; the model over those stances 0.4496, over one stance per foot 0.4531
    assert abs(slip["fore_aft_index"] - same) < 0.5 * abs(
        slip["fore_aft_index"] - model["fore_aft_index"]
    )

    short = analyze_trial(_trial(tmp_path, 1.5), STEADY)  # 8 of 12 feet have a whole stance
    report = short.to_dict()
    slip, model, comparison = report["slip"], report["model"]["slip"], report["comparison"]
    assert slip["feet_measured"] == 8
    row = trial_row(short)
    for key in ("fore_aft_index", "lateral_fraction"):
        same = comparison[f"model_{key}_measured_feet"]
        assert row[f"model_{key}"] == pytest.approx(same)
        assert comparison[f"{key}_difference"] == pytest.approx(slip[key] - same)
        assert slip[key] == pytest.approx(same, abs=0.003), key
    # Those 8 feet slip more fore-aft than all 12 (0.462 against 0.453): the measured 0.461 is
    # the model's for them, not 0.008 off the model as the all-feet comparison made it.
    same = comparison["model_fore_aft_index_measured_feet"]
    assert same - model["fore_aft_index"] > 0.005
    assert abs(slip["fore_aft_index"] - same) < 0.3 * abs(
        slip["fore_aft_index"] - model["fore_aft_index"]
    )


def test_the_summary_names_the_feet_the_model_slip_is_over(tmp_path: Path, capsys) -> None:
    argv = ["analyze", "--no-plots", "--out", str(tmp_path / "out")]
    assert main([*argv, str(_trial(tmp_path, 1.5)), "--transient", "0"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    # Said of both models, not of the first only (review29R 8).
    assert "fore-aft index 0.46 (model 0.46), lateral fraction " in line, line
    assert "(both models for the same 8 feet), path" in line, line
    assert main([*argv, str(_trial(tmp_path, 3.0))]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "slip:" in x)
    assert "for the same" not in line.split("path")[0]
