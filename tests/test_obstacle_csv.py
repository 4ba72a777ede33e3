"""Lego field CSVs that are damaged, empty or saved by Excel (audit21_sim U1, U2): refused with
the file, line and fix before anything moves, or accepted when they are the board."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robot_ctl.cli import main
from robot_ctl.errors import ConfigError, ExitCode
from sim_backend.obstacles import ObstacleField

HEADER = "row,col,x_m,y_m\n"
BRICK_1_2 = "1,2,0.0225,0.0375\n"  # the centre of cell (1, 2) of 1.5 cm


@pytest.fixture()
def board_csv(tmp_path: Path) -> tuple[ObstacleField, Path]:
    board = ObstacleField.generate(seed=7, bricks=40)
    path = tmp_path / "board.csv"
    board.save_csv(path)
    return board, path


def test_a_board_saved_by_excel_with_a_byte_order_mark_loads(
    board_csv: tuple[ObstacleField, Path],
) -> None:
    """Excel's "CSV UTF-8" starts the file with a BOM and ends lines with CRLF; the first line
    then read '\\ufeffrow,col,x_m,y_m' and was refused as not 'row,col,x_m,y_m'."""
    board, path = board_csv
    excel = path.with_name("excel.csv")
    excel.write_bytes(b"\xef\xbb\xbf" + path.read_text().replace("\n", "\r\n").encode())
    loaded = ObstacleField.load_csv(excel)
    assert np.array_equal(loaded.bricks, board.bricks)


def test_blank_and_all_empty_lines_are_skipped(tmp_path: Path) -> None:
    path = tmp_path / "f.csv"
    path.write_text(HEADER + BRICK_1_2 + "\n,,,\n")
    assert ObstacleField.load_csv(path).bricks.tolist() == [[1, 2]]


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        # A wrong header shows the line found (here Excel's ';' list separator).
        ("row;col;x_m;y_m\n1;2;0.0225;0.0375\n", ["first line must be", "found 'row;col;x_m;y_m'"]),
        ("", ["is empty"]),
        # NaN passed the centre check (abs(nan - c) > 1e-3 is False); inf did not parse as off.
        (HEADER + "1,2,nan,nan\n", ["line 2", "centre (nan, nan) is not a finite number"]),
        (HEADER + BRICK_1_2 + "0,0,inf,0.0075\n", ["line 3", "(inf, 0.0075) is not a finite"]),
        # A repeated cell doubled the board's density.
        (
            HEADER + BRICK_1_2 + "3,4,0.0525,0.0675\n" + BRICK_1_2,
            ["line 4", "already a brick on line 2"],
        ),
        # Extra (and missing) columns were ignored (or a generic error).
        (
            HEADER + "1,2,0.0225,0.0375,9\n",
            ["line 2", "has 5 columns, not the 4 of row,col,x_m,y_m"],
        ),
        (HEADER + "1,2,0.0225\n", ["line 2", "has 3 columns"]),
        (HEADER + "100,0,1.5075,0.0075\n", ["line 2", "cell (100, 0) is off the 100 × 60 board"]),
        # No bricks: the flat floor, announced as a "Lego field".
        (HEADER, ["has no bricks: that is the flat floor", "drop --field"]),
        (HEADER + "\n,,,\n", ["has no bricks"]),
    ],
)
def test_a_damaged_or_empty_board_is_refused_naming_the_line_and_the_fix(
    tmp_path: Path, text: str, needles: list[str]
) -> None:
    path = tmp_path / "f.csv"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        ObstacleField.load_csv(path)
    message = str(caught.value)
    assert f"obstacle field {path}" in message and "fix:" in message
    for needle in needles:
        assert needle in message, message


@pytest.mark.parametrize("text", [HEADER, HEADER + "1,2,nan,nan\n", HEADER + BRICK_1_2 * 2])
def test_run_sim_refuses_a_bad_board_before_anything_moves_or_is_recorded(
    tmp_path: Path, text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    field = tmp_path / "f.csv"
    field.write_text(text)
    trials = tmp_path / "trials"
    argv = ["run", "--sim", "--gait", "body60", "--hz", "50", "--cycles", "0.2"]
    code = main([*argv, "--no-telemetry", "--field", str(field), "--record", str(trials)])
    captured = capsys.readouterr()
    assert code == ExitCode.CONFIG, captured.err
    assert f"obstacle field {field}" in captured.err and "fix:" in captured.err
    assert "Traceback" not in captured.err and "ramp" not in captured.out
    assert not trials.exists() or not any(trials.iterdir()), "no trial file"


def test_a_board_that_is_not_there_says_where_its_path_came_from(tmp_path: Path) -> None:
    """A mistyped path had been told to make a new board, not to check the path it gave."""
    with pytest.raises(ConfigError) as caught:
        ObstacleField.load_csv(tmp_path / "borad.csv")
    message = str(caught.value)
    assert f"obstacle field {tmp_path / 'borad.csv'}: no such file" in message, message
    assert "check the path given to --field (or field: csv: in the --world file)" in message
