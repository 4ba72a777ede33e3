"""Audit findings on `robotctl model`: degenerate sweep grids, output write errors, unsettled
dynamic runs, huge phase lags and the sweep's flag limits — through the real entry point."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from robot_ctl.model.dynamic import settling

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SWEEP_FILES = ("sweep.csv", "heatmap.png", "optimum.png", "optimum.json")


def run_model(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["model", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def step_json(capsys, *argv: str) -> dict:
    code, out, err = run_model(capsys, "step", *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def sweep(tmp_path, capsys, body: str, leg: str, *extra: str) -> tuple[int, str, str]:
    return run_model(
        capsys,
        "sweep",
        "--modules",
        "4",
        "--body",
        body,
        "--leg",
        leg,
        "--phases",
        "16",
        "--out",
        str(tmp_path / "out"),
        *extra,
    )


# --- 1. sweep: degenerate grids and write errors ------------------------------------------------


@pytest.mark.parametrize(
    ("body", "leg", "cells"),
    [("10:10:5", "20:20:5", 1), ("10:10:5", "0:20:10", 3), ("0:30:15", "20", 3)],
)
def test_sweep_of_a_single_row_or_cell_writes_every_file(tmp_path, capsys, body, leg, cells):
    code, _out, err = sweep(tmp_path, capsys, body, leg)
    assert code == 0, err
    out_dir = tmp_path / "out"
    rows = list(csv.DictReader((out_dir / "sweep.csv").open()))
    assert len(rows) == cells
    for name in ("heatmap.png", "optimum.png"):
        assert (out_dir / name).read_bytes()[:8] == PNG_MAGIC
    assert json.loads((out_dir / "optimum.json").read_text())["modules"] == [4]
    assert "Traceback" not in err


@pytest.mark.parametrize("name", SWEEP_FILES)
def test_sweep_refuses_a_directory_in_place_of_an_output_file(tmp_path, capsys, name):
    (tmp_path / "out" / name).mkdir(parents=True)
    code, _out, err = sweep(tmp_path, capsys, "0:90:45", "0:30:30")
    assert code == ExitCode.USAGE
    assert f"cannot write {tmp_path / 'out' / name}" in err and "fix:" in err, err
    # refused before the sweep ran: none of the other files was written
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [name]


def test_sweep_write_failure_after_the_run_names_the_file_and_leaves_no_half_file(tmp_path, capsys):
    # a directory where the temporary file goes makes the real write fail after the sweep ran
    out_dir = tmp_path / "out"
    (out_dir / ".optimum.partial.json").mkdir(parents=True)
    code, _out, err = sweep(tmp_path, capsys, "0:90:45", "0:30:30")
    assert code == ExitCode.USAGE
    assert f"cannot write {out_dir / 'optimum.json'}" in err and "fix:" in err, err
    # the files are put in place together or not at all (review24e): none is, none half
    assert sorted(p.name for p in out_dir.iterdir()) == [".optimum.partial.json"]


def test_a_sweep_that_fails_at_its_last_file_leaves_the_earlier_sweep_whole(tmp_path, capsys):
    """review24e: a Ctrl-C (or a failure) after sweep.csv was replaced left the new CSV beside
    the earlier sweep's figures and optimum.json."""
    out_dir = tmp_path / "out"
    assert sweep(tmp_path, capsys, "0:90:45", "0:30:30")[0] == 0
    before = {name: (out_dir / name).read_bytes() for name in SWEEP_FILES}
    (out_dir / ".optimum.partial.json").mkdir()
    code, _out, err = sweep(tmp_path, capsys, "0:90:30", "0:30:15")
    assert code == ExitCode.USAGE, err
    assert {name: (out_dir / name).read_bytes() for name in SWEEP_FILES} == before
    assert sorted(p.name for p in out_dir.iterdir() if p.name.startswith(".")) == [
        ".optimum.partial.json"
    ]


def test_sweep_out_below_a_file_is_a_usage_error(tmp_path, capsys):
    (tmp_path / "plain").write_text("x")
    code, _out, err = run_model(capsys, "sweep", "--body", "0", "--out", str(tmp_path / "plain/s"))
    assert code == ExitCode.USAGE
    assert "--out" in err and "cannot create" in err, err


def test_sweep_summary_line_lists_every_file_written(tmp_path, capsys):
    code, out, err = sweep(tmp_path, capsys, "0:30:30", "0:30:30")
    assert code == 0, err
    for name in SWEEP_FILES:
        assert str(tmp_path / "out" / name) in out, out


# --- 2. dynamic: not settled is not "steady" ----------------------------------------------------


def test_one_dynamic_cycle_is_not_called_steady(capsys):
    argv = ("step", "--gait", "body60", "--modules", "6", "--dynamic", "--cycles", "1")
    code, out, err = run_model(capsys, *argv)
    assert code == 0, err
    assert "steady" not in out
    assert "NOT settled within 1 cycle" in out and "--cycles" in out, out
    dyn = step_json(capsys, *argv[1:])["dynamic"]
    assert dyn["settled"] is False
    assert dyn["steady_step_m"] is None and dyn["first_settled_cycle"] is None
    assert dyn["last_cycle_step_m"] == pytest.approx(dyn["cycle_step_m"][0])


def test_a_settled_dynamic_run_reports_its_steady_step(capsys):
    dyn = step_json(capsys, "--gait", "body60", "--modules", "6", "--dynamic")["dynamic"]
    assert dyn["settled"] is True
    steps = dyn["cycle_step_m"]
    assert dyn["steady_step_m"] == steps[-1]
    assert abs(steps[-1] / steps[-2] - 1) < 0.02
    assert dyn["first_settled_cycle"] <= len(steps)


def test_a_slowly_converging_run_is_not_settled_and_gets_a_cycle_estimate(capsys):
    argv = ("step", "--gait", "leg90", "--modules", "3", "--dynamic", "--freq", "5", "--mu", "0.01")
    code, out, err = run_model(capsys, *argv)
    assert code == 0, err
    assert "steady" not in out and "NOT settled within 8 cycles" in out, out
    dyn = step_json(capsys, *argv[1:])["dynamic"]
    assert dyn["settled"] is False and dyn["steady_over_quasi_static"] is None
    steps = dyn["cycle_step_m"]
    assert steps[-1] > 1.1 * steps[-2]  # still growing: the old output called this steady
    assert dyn["cycles_needed_estimate"] > 8
    assert dyn["extrapolated_step_m"] > steps[-1]


def test_the_suggested_cycle_count_settles_the_run(capsys):
    argv = ("step", "--gait", "body60", "--modules", "6", "--dynamic", "--freq", "2", "--mu", "0.1")
    short = step_json(capsys, *argv[1:], "--cycles", "3")["dynamic"]
    assert short["settled"] is False
    needed = short["cycles_needed_estimate"]
    assert 3 < needed <= 20
    code, out, err = run_model(capsys, *argv, "--cycles", "3")
    assert code == 0, err
    assert f"pass --cycles {needed}" in out, out
    longer = step_json(capsys, *argv[1:], "--cycles", str(needed))["dynamic"]
    assert longer["settled"] is True


def test_settling_of_a_geometric_approach_is_estimated_exactly():
    limit, ratio = 0.1, 0.8
    steps = limit * (1 - ratio ** np.arange(1, 9))
    early = settling(steps)
    assert not early.settled
    assert early.limit_m == pytest.approx(limit)
    needed = early.cycles_needed
    full = limit * (1 - ratio ** np.arange(1, needed + 1))
    assert settling(full).settled
    assert not settling(full[:-1]).settled


@pytest.mark.parametrize(
    "steps",
    [[0.4], [0.4, 0.4], [0.1, 0.2, 0.3, 0.4], [0.3, 0.1, 0.4, -0.2]],
)
def test_settling_refuses_too_few_cycles_and_non_converging_steps(steps):
    verdict = settling(steps)
    assert not verdict.settled
    assert verdict.cycles_needed is None


def test_settling_accepts_a_constant_or_zero_step():
    assert settling([0.3, 0.3, 0.3]).settled
    assert settling([0.0, 0.0, 0.0]).settled


# --- 3. huge phase lags -------------------------------------------------------------------------


@pytest.mark.parametrize(("lag", "same_as"), [("480", "120"), ("-240", "120"), ("1e6", "280")])
def test_phase_lag_is_wrapped_modulo_360(capsys, lag, same_as):
    base = ("--gait", "body60", "--modules", "6", "--phase-lag")
    wrapped = step_json(capsys, *base, lag)
    direct = step_json(capsys, *base, same_as)
    assert wrapped["phase_lag_deg"] == pytest.approx(float(same_as), abs=1e-9)
    assert wrapped["step_length_m"] == pytest.approx(direct["step_length_m"], rel=1e-9)
    assert wrapped["slip"]["fore_aft_index"] == pytest.approx(direct["slip"]["fore_aft_index"])


@pytest.mark.parametrize("lag", ["1e20", "1e300", "-1000001"])
def test_phase_lag_too_large_to_wrap_is_a_usage_error(capsys, lag):
    code, out, err = run_model(
        capsys, "step", "--gait", "body60", "--modules", "6", "--phase-lag", lag
    )
    assert code == ExitCode.USAGE
    assert "--phase-lag" in err and "fix:" in err, err
    assert out == ""


# --- 4. sweep limits as `model step` ------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--body", "0:180:45"], "--body"),
        (["--body", "91"], "--body"),
        (["--leg", "0:95:5"], "--leg"),
        (["--modules", "4,4"], "--modules"),
        (["--modules", "4,,8"], "--modules"),
        (["--modules", "4,"], "--modules"),
    ],
)
def test_sweep_refuses_what_model_step_refuses(tmp_path, capsys, argv, flag):
    out_dir = tmp_path / "out"
    code, _out, err = run_model(capsys, "sweep", *argv, "--out", str(out_dir))
    assert code == ExitCode.USAGE
    assert flag in err and "fix:" in err, err
    assert not out_dir.exists()


def test_sweep_accepts_the_gait_range_edge_of_90_degrees(tmp_path, capsys):
    code, _out, err = sweep(tmp_path, capsys, "90", "0:90:90")
    assert code == 0, err
    rows = list(csv.DictReader((tmp_path / "out" / "sweep.csv").open()))
    assert [(r["body_deg"], r["leg_deg"]) for r in rows] == [("90", "0"), ("90", "90")]


def test_a_gait_file_lag_is_wrapped_and_a_huge_one_refused(tmp_path, capsys):
    wrapped_file = tmp_path / "wrapped.yaml"
    wrapped_file.write_text("name: wide\nbody_deg: 60\nphase_lag_deg: 480\n")
    huge_file = tmp_path / "huge.yaml"
    huge_file.write_text("name: huge\nbody_deg: 60\nphase_lag_deg: 1.0e+20\n")
    wrapped = step_json(capsys, "--gait", str(wrapped_file), "--modules", "6")
    direct = step_json(capsys, "--gait", "body60", "--modules", "6", "--phase-lag", "120")
    assert wrapped["phase_lag_deg"] == pytest.approx(120)
    assert wrapped["step_length_m"] == pytest.approx(direct["step_length_m"], rel=1e-9)
    code, out, err = run_model(capsys, "step", "--gait", str(huge_file), "--modules", "6")
    assert code == ExitCode.CONFIG  # a bad gait file is a config error
    assert "phase_lag_deg" in err and str(huge_file) in err, err
    assert out == ""


def test_a_sweep_grid_too_fine_to_hold_is_refused_before_it_is_built(tmp_path, capsys):
    """A typo'd STEP once asked numpy for 671 GiB (MemoryError, a traceback)."""
    code, _out, err = sweep(tmp_path, capsys, "0:90:1e-9", "0:60:30")
    assert code == ExitCode.USAGE
    assert "--body 0:90:1e-9: 90000000001 values" in err and "fix:" in err, err


def test_a_friction_coefficient_no_floor_has_is_refused(capsys):
    code, _out, err = run_model(
        capsys, "step", "--gait", "body60", "--modules", "6", "--mu", "1e300", "--json"
    )
    assert code == ExitCode.USAGE
    assert "--mu 1e+300 is outside [0.001, 10]" in err and "fix:" in err, err


@pytest.mark.parametrize(
    ("flag", "value", "named"),
    [
        ("--pitch", "1e308", "--pitch 1e308 m is above 1 m"),
        ("--leg-length", "5", "--leg-length 5 m is above 1 m"),
        ("--freq", "1e308", "--freq 1e308 Hz is above 5 Hz"),
        ("--freq", "1e-9", "--freq 1e-9 Hz is below 0.001 Hz"),
        ("--freq", "0", "--freq: must be a positive finite number"),
    ],
)
@pytest.mark.parametrize("command", ["step", "sweep"])
def test_geometry_and_frequency_take_what_a_robot_config_and_run_take(
    tmp_path, capsys, command, flag, value, named
):
    """audit18_model 2: --pitch 1e308 gave NaN steps and numpy warnings with exit 0; a robot
    config refuses a pitch or leg above 1 m, and `run` a frequency outside 0.001..5 Hz."""
    if command == "step":
        argv = ["step", "--gait", "body60", "--modules", "6", flag, value]
    else:
        argv = ["sweep", "--modules", "4", "--body", "0:60:60", "--leg", "0", "--out"]
        argv += [str(tmp_path / "out"), flag, value]
    code, out, err = run_model(capsys, *argv)
    assert code == ExitCode.USAGE, err
    assert named in err and "fix: pass" in err, err
    assert "nan" not in out and "Warning" not in err


def test_cycles_without_dynamic_is_refused_not_ignored(capsys):
    """audit18_model 8: `model step --cycles 50` without --dynamic ran and ignored it."""
    code, _, err = run_model(capsys, "step", "--gait", "body60", "--modules", "6", "--cycles", "50")
    assert code == ExitCode.USAGE and "add --dynamic" in err, err


def test_an_unsettled_run_prints_no_extrapolated_limit(capsys):
    """audit18_model 6: far from settling the "extrapolated limit" was 40 % off; the text gives
    the last cycle and the cycles needed only."""
    argv = ("step", "--gait", "body60", "--modules", "6", "--dynamic", "--mu", "0.005")
    code, out, err = run_model(capsys, *argv, "--cycles", "3")
    assert code == 0, err
    assert "NOT settled within 3 cycles" in out and "extrapolated" not in out, out
