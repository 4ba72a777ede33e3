"""`robotctl analyze`: the JSON report's keys, the multi-trial table and CSV, flag errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.errors import ExitCode
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

SLIP_KEYS = {
    "fore_aft_index",
    "lateral_fraction",
    "fore_aft_index_module",
    "lateral_fraction_module",
    "path_bl_per_cycle",
    "feet",
}
FOOT_KEYS = {
    "module",
    "side",
    "stance_fraction",
    "path_bl",
    "mean_speed_bl_per_cycle",
    "max_speed_bl_per_cycle",
    "psi_mean",
    "fore_aft_index",
    "lateral_fraction",
    "psi_module_mean",
    "fore_aft_index_module",
    "lateral_fraction_module",
}


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("analysis-cli") / "trials"
    for name, gait, extra in (
        ("a_body60", "body60", {}),
        ("b_leg45", "leg45", {"surface": "wood", "mu": 0.6}),
        ("c_body60", "body60", {"cycles": 2.5}),
    ):
        write_synthetic_trial(folder / f"{name}.mcap", SyntheticSpec(gait=gait, **extra))
    (folder / "d_broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)
    return folder


def test_json_report_has_step_length_per_cycle_slip_and_the_model_keys(trials, capsys) -> None:
    assert (
        main(
            [
                "analyze",
                str(trials / "b_leg45.mcap"),
                "--json",
                "--no-plots",
                "--out",
                str(trials.parent / "out"),
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    for key in ("step_length_m", "step_length_bl", "per_cycle", "slip", "model", "excluded"):
        assert key in report
    assert report["step_length_bl"] == pytest.approx(report["step_length_m"] / 1.02)
    assert [row["cycle"] for row in report["per_cycle"]] == [1, 2, 3]
    assert set(report["slip"]) >= SLIP_KEYS
    assert len(report["slip"]["feet"]) == 12
    assert set(report["slip"]["feet"][0]) >= FOOT_KEYS
    model = report["model"]
    assert {"step_length_m", "step_length_bl", "velocity_m_s", "slip"} <= set(model)
    assert set(model["slip"]) >= SLIP_KEYS
    assert set(model["slip"]["feet"][0]) >= FOOT_KEYS
    assert report["step_length_m"] == pytest.approx(model["step_length_m"], rel=0.005)
    assert report["trial"]["surface"] == "wood" and report["trial"]["mu"] == 0.6


def test_text_summary_names_cycles_model_and_exclusions(trials, capsys) -> None:
    assert (
        main(
            [
                "analyze",
                str(trials / "c_body60.mcap"),
                "--no-plots",
                "--out",
                str(trials.parent / "out"),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "body60 on 6 modules" in text
    assert "cycle 2:" in text and "[limit]" in text and "[transient]" in text
    assert "model:" in text and "measured/model" in text
    assert "excluded: 1 partial cycle: the gait stopped 0.50 cycle into cycle 3" in text


def test_table_and_csv_one_row_per_trial_bad_ones_reported(trials, tmp_path: Path, capsys) -> None:
    out_csv = tmp_path / "table.csv"
    code = main(["analyze", str(trials / "*.mcap"), "--table", "--csv", str(out_csv)])
    captured = capsys.readouterr()
    assert code == ExitCode.DATA  # one file could not be analysed
    lines = captured.out.splitlines()
    assert lines[0].split()[:3] == ["trial", "gait", "n"]
    assert any(line.startswith("a_body60 ") for line in lines)
    header = lines[0].split()
    leg_line = next(line.split() for line in lines if line.startswith("b_leg45 "))
    surface = header.index("surface")
    assert header[surface + 1] == "μ" and leg_line[surface : surface + 2] == ["wood", "0.60"]
    assert any("d_broken: not analysed" in line for line in lines)
    with open(out_csv, newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [r["trial"] for r in rows] == ["a_body60", "b_leg45", "c_body60", "d_broken"]
    leg = rows[1]
    assert (leg["gait"], leg["n_modules"], leg["surface"], leg["mu"]) == (
        "leg45",
        "6",
        "wood",
        "0.6",
    )
    assert float(leg["body_deg"]) == 0 and float(leg["leg_deg"]) == pytest.approx(45)
    assert float(leg["step_ratio"]) == pytest.approx(1.0, abs=0.005)
    assert rows[3]["error"] and not rows[3]["step_cm_mean"]


def test_heatmap_files_are_written(trials, tmp_path: Path, capsys) -> None:
    code = main(
        [
            "analyze",
            str(trials / "a_body60.mcap"),
            str(trials / "b_leg45.mcap"),
            "--heatmap",
            "--out",
            str(tmp_path),
            "--json",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert sorted(Path(f).name for f in report["files"]) == ["heatmap.png", "heatmap.svg"]
    assert len(report["rows"]) == 2


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--csv", "x.csv"], "--csv needs --table"),
        (["--foot", "left2"], "--foot"),
        (["--max-gap-ms", "-1"], "--max-gap-ms"),
        (["--markers", "1,two"], "--markers"),
        (["--table", "--out", "reports"], "the table writes no files there"),
        (["--table", "--csv", "-"], "--csv /dev/stdout prints the CSV"),  # had made a file "-"
    ],
)
def test_bad_flags_are_usage_errors(trials, flags, message, capsys) -> None:
    assert main(["analyze", str(trials / "a_body60.mcap"), "--no-plots", *flags]) == ExitCode.USAGE
    assert message in capsys.readouterr().err


def test_a_glob_that_matches_nothing_is_a_usage_error(tmp_path: Path, capsys) -> None:
    assert main(["analyze", str(tmp_path / "*.mcap"), "--table"]) == ExitCode.USAGE
    assert "no trial file matches" in capsys.readouterr().err


def test_a_transient_longer_than_the_trial_is_named_in_the_notes(trials, capsys) -> None:
    out = str(trials.parent / "out")
    argv = ["analyze", str(trials / "a_body60.mcap"), "--json", "--no-plots", "--out", out]
    # No limit cycle left: no step length (the transient is not the gait's; audit22 M3), exit 8.
    assert main([*argv, "--transient", "99"]) == 8
    report = json.loads(capsys.readouterr().out)
    notes = report["notes"]
    assert any("--transient 99 leaves 0 limit cycle(s) of the trial's 3" in n for n in notes)
    assert any("pass --transient 1 or less" in n for n in notes), notes
    assert report["step_length_m"] is None and "pass --transient 1 or less" in report["fix"]
    assert main([*argv, "--transient", "1"]) == 0
    assert not any("--transient" in n for n in json.loads(capsys.readouterr().out)["notes"])


def test_a_step_length_from_one_cycle_shows_no_spread(tmp_path: Path, capsys) -> None:
    """One limit-cycle cycle printed "± 0.00", which reads as a perfect repeat."""
    trial = tmp_path / "two_cycles.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body60", cycles=2.0))
    assert main(["analyze", str(trial), "--no-plots", "--out", str(tmp_path / "out")]) == 0
    (line,) = [s for s in capsys.readouterr().out.splitlines() if "step length" in s]
    assert "step length +45.43 cm/cycle" in line and "±" not in line, line


def test_the_table_says_which_trial_files_recover_rebuilt(tmp_path: Path, capsys) -> None:
    """A batch of trials mixed recovered files in among recorded ones without a word."""
    from robot_ctl.record.recover import recover_trial

    whole = tmp_path / "src" / "whole.mcap"
    whole.parent.mkdir()
    write_synthetic_trial(whole, SyntheticSpec(gait="body60", cycles=4.0))
    trials = tmp_path / "trials"
    trials.mkdir()
    recover_trial(whole, trials / "copied.mcap")  # from a complete file
    cut = tmp_path / "src" / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: int(whole.stat().st_size * 0.8)])
    recover_trial(cut, trials / "cut.mcap")
    (trials / "recorded.mcap").write_bytes(whole.read_bytes())
    out_csv = tmp_path / "table.csv"
    assert main(["analyze", str(trials / "*.mcap"), "--table", "--csv", str(out_csv)]) == 0
    text = capsys.readouterr().out
    with open(out_csv, newline="") as stream:
        states = {r["trial"]: r["recording"] for r in csv.DictReader(stream)}
    assert states == {"copied": "recovered", "cut": "recovered, cut", "recorded": "complete"}
    assert any(line.startswith("copied * ") for line in text.splitlines()), text
    assert any(line.startswith("recorded ") for line in text.splitlines()), text
    assert "* file rebuilt by robotctl recover: copied (recovered), cut (recovered, cut)" in text


def test_a_failed_report_write_leaves_the_earlier_figures_and_report_whole(
    trials, tmp_path: Path, capsys
) -> None:
    """review24e (as for model sweep): the figures and the report replace an earlier analysis's
    together; a Ctrl-C or a failed write between them left new figures beside an old report."""
    trial = trials / "a_body60.mcap"
    out = tmp_path / "out"
    assert main(["analyze", str(trial), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert len(before) == 5  # motion and slip, PNG and SVG, and the report
    (out / ".a_body60.analysis.partial.json").mkdir()  # the report's sibling cannot be written
    capsys.readouterr()
    assert main(["analyze", str(trial), "--out", str(out), "--foot", "3R"]) == ExitCode.USAGE
    assert "cannot write the report" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == [
        ".a_body60.analysis.partial.json"
    ]


def test_a_figure_path_in_the_way_leaves_the_earlier_analysis_whole(
    trials, tmp_path: Path, capsys
) -> None:
    """review24g: the figures moved into place one by one, so a directory where the last one
    goes left the new motion figures beside the earlier slip figure and report."""
    trial = trials / "a_body60.mcap"
    out = tmp_path / "out"
    assert main(["analyze", str(trial), "--out", str(out)]) == 0
    (out / "a_body60_slip.svg").unlink()
    (out / "a_body60_slip.svg").mkdir()
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(["analyze", str(trial), "--out", str(out), "--foot", "3R"]) == ExitCode.USAGE
    assert "cannot write the report" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_a_heatmap_that_cannot_be_written_leaves_the_earlier_table_whole(
    trials, tmp_path: Path, capsys
) -> None:
    """review24g: `--table --csv T --heatmap` replaced T before the heat map was drawn and
    written, so a failure (or a Ctrl-C) there left this batch's table beside an earlier map."""
    table, maps = tmp_path / "table.csv", tmp_path / "maps"
    argv = ["--table", "--csv", str(table), "--heatmap", "--out", str(maps)]
    body, leg = str(trials / "a_body60.mcap"), str(trials / "b_leg45.mcap")
    assert main(["analyze", body, leg, *argv]) == 0
    before = table.read_bytes()
    (maps / ".heatmap.partial.png").mkdir()  # the map's new file cannot be written
    capsys.readouterr()
    assert main(["analyze", body, *argv]) == ExitCode.USAGE
    assert "cannot write the heatmap" in capsys.readouterr().err
    assert table.read_bytes() == before


def test_the_table_csv_can_go_to_stdout(tmp_path: Path) -> None:
    """`--csv /dev/stdout` had failed ("No such file or directory", exit 2): the CSV was to be
    written beside /dev/stdout's real path and moved there."""
    import subprocess
    import sys

    trial = tmp_path / "a.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body60", cycles=3.0))
    robotctl = str(Path(sys.executable).with_name("robotctl"))
    done = subprocess.run(
        [robotctl, "analyze", str(trial), "--table", "--csv", "/dev/stdout"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("a,")]
    assert len(rows) == 1, done.stdout
    lines = done.stdout.splitlines()
    assert lines[0].startswith("trial,gait,n_modules,"), "the CSV, written before the table"
    assert lines[2].split()[:3] == ["trial", "gait", "n"] and lines[-1] == "wrote /dev/stdout"
    # Redirected to a file (review29Q 1): the CSV had replaced the file, the table was lost.
    out = tmp_path / "out.txt"
    with out.open("w") as stream:
        argv = [robotctl, "analyze", str(trial), "--table", "--csv", "/dev/stdout"]
        done = subprocess.run(argv, stdout=stream, stderr=subprocess.PIPE, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert out.read_text().splitlines() == lines


def test_the_table_replaces_an_earlier_table_but_no_other_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--csv robot.yaml` (a slip of the shell's completion) had replaced the robot YAML with
    the table, also when no trial could be analysed."""
    trial = tmp_path / "a.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body60", cycles=3.0))
    table = tmp_path / "table.csv"
    argv = ["analyze", str(trial), "--table", "--csv"]
    assert main([*argv, str(table)]) == 0
    assert main([*argv, str(table)]) == 0, "an earlier table is written over"
    empty = tmp_path / "empty.csv"
    empty.write_bytes(b"")
    assert main([*argv, str(empty)]) == 0
    capsys.readouterr()
    robot = tmp_path / "robot.yaml"
    robot.write_text("name: mine\nn_modules: 6\n", encoding="utf-8")
    assert main([*argv, str(robot)]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert f"--csv {robot} exists and is not a table analyze wrote (it begins 'name: mine')" in err
    assert "or delete" in err
    assert robot.read_text(encoding="utf-8") == "name: mine\nn_modules: 6\n"
    blank_first = tmp_path / "blank_first.yaml"  # review29Q 3: a blank first line let it through
    blank_first.write_text("\n# my robot\nname: x\n", encoding="utf-8")
    assert main([*argv, str(blank_first)]) == ExitCode.USAGE
    assert "(it begins '# my robot')" in capsys.readouterr().err
    assert blank_first.read_text(encoding="utf-8") == "\n# my robot\nname: x\n"


def test_a_robot_given_that_is_not_the_trials_is_told_to_drop_the_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`analyze T --robot robot_n4.yaml` of an n = 6 trial had been told to "pass the robot YAML
    of the run with --robot FILE" (exit 8), which the trial holds."""
    from robot_ctl.config import default_robot_path

    trials = tmp_path / "trials"
    run = ["run", "--sim", "--gait", "body15", "--cycles", "0.5", "--freq", "2", "--no-telemetry"]
    assert main([*run, "--record", str(trials)]) == 0
    (trial,) = trials.glob("*.mcap")
    capsys.readouterr()
    n4 = default_robot_path(4)
    assert main(["analyze", str(trial), "--no-plots", "--robot", str(n4)]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert f"--robot {n4}: {trial}: /cmd drives servos [2, 3," in err, err
    assert "fix: drop --robot: the trial holds the robot YAML of its run (robot_n6.yaml)" in err


def test_one_cycle_has_no_spread_and_amplitudes_keep_their_decimals(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review29R 3, 6: a mean over one cycle had std 0 in the JSON, the CSV and the table
    ("28.1 ± 0.0"), read as a perfect repeat when pooled; the table showed leg37.5 as 38 and
    hybrid22.5_7.5 as 22 and 8."""
    one = tmp_path / "one.mcap"
    write_synthetic_trial(one, SyntheticSpec(gait="hybrid22.5_7.5", cycles=2.0))
    argv = ["analyze", str(one), "--no-plots", "--out", str(tmp_path / "out"), "--json"]
    assert main([*argv, "--transient", "1"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["cycles"]["used_for_mean"] == 1 and report["step_length_m"] is not None
    assert report["step_length_std_m"] is None and report["step_length_std_bl"] is None
    table = tmp_path / "table.csv"
    argv = ["analyze", str(one), "--table", "--transient", "1", "--csv", str(table)]
    assert main(argv) == 0
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[3:5] == ["22.5", "7.5"], row
    assert "±" not in row[9:11], row
    with open(table, newline="") as stream:
        (cells,) = list(csv.DictReader(stream))
    assert cells["step_cm_std"] == "" and cells["step_cm_mean"] != ""


def test_a_trial_without_a_step_keeps_its_gait_and_robot_in_the_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review29R 2: the CLI's CSV row of an analysed trial with no step length held only its
    name and error (gait, n, μ, freq and step_from lost), where the Python API's held them."""
    short = tmp_path / "short.mcap"
    write_synthetic_trial(short, SyntheticSpec(gait="leg30", n_modules=4, cycles=1.0))
    table = tmp_path / "table.csv"
    assert main(["analyze", str(short), "--table", "--csv", str(table)]) == ExitCode.DATA
    capsys.readouterr()
    with open(table, newline="") as stream:
        (row,) = list(csv.DictReader(stream))
    assert (row["gait"], row["n_modules"], row["step_from"]) == ("leg30", "4", "transient only")
    assert row["mu"] == "0.5" and row["freq_hz"] and "transient only" in row["error"], row


def test_the_table_stays_aligned_on_a_terminal_that_cannot_show_greek(tmp_path: Path) -> None:
    """review29R 5: on an ASCII stdout Θ, ξ and μ print as escapes (\\u0398), six characters
    for one, and the header no longer sat over its columns."""
    import os
    import subprocess
    import sys

    trial = tmp_path / "a.mcap"
    write_synthetic_trial(trial, SyntheticSpec(gait="body60", cycles=3.0))
    robotctl = str(Path(sys.executable).with_name("robotctl"))
    done = subprocess.run(
        [robotctl, "analyze", str(trial), "--table"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONIOENCODING": "ascii"},
    )
    assert done.returncode == 0, done.stderr
    header, row = done.stdout.splitlines()[:2]
    assert "\\u0398b\\xb0" in header
    import re

    def starts(line: str) -> list[int]:  # columns are two spaces apart at least
        return [m.start() for m in re.finditer(r"(?:^|(?<=  ))\S", line)]

    assert starts(header) == starts(row), (header, row)  # each cell starts under its header
