"""A bad value in a gait file names its line, as robot configs' errors and YAML syntax errors
do (`file:line`, key, value and a fix); it named only the file and the key (review24d)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_ctl.cli import main

GAIT = "name: long_stance\nbody_deg: 45\nleg_deg: 15\nxi: 1.3\nduty: 1.2\n"


@pytest.mark.parametrize(
    ("text", "line"),
    [
        (GAIT, 5),  # duty out of range
        (GAIT.replace("leg_deg: 15", "leg_deg: fifteen"), 3),  # not a number
        (GAIT.replace("duty: 1.2", "duty: 0.6").replace("xi: 1.3", "xj: 1.3"), 4),  # unknown key
        (GAIT.replace("duty: 1.2", "duty: 0.6\ndirection: Direct"), 6),  # unknown direction
    ],
)
def test_gait_file_value_errors_name_the_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, line: int
) -> None:
    gait = tmp_path / "long_stance.yaml"
    gait.write_text(text, encoding="utf-8")
    rc = main(["gait", "show", str(gait), "--modules", "6", "--samples", "2"])
    err = capsys.readouterr().err
    assert rc == 3
    assert f"{gait}:{line}" in err, err


@pytest.mark.parametrize(
    ("file_name", "text", "where"),
    [
        ("mine.yaml", "name: body60\nbody_deg: 30\n", ":1: its `name:` 'body60'"),
        ("body60.yaml", "body_deg: 60\nduty: 0.6\n", ": its file name 'body60'"),
    ],
)
def test_a_gait_file_may_not_take_a_built_in_name_with_other_parameters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], file_name: str, text: str, where: str
) -> None:
    """review24d: `name: body60` with body_deg 30 ran as 'body60' (trial file …_body60_n6)."""
    gait = tmp_path / file_name
    gait.write_text(text, encoding="utf-8")
    assert main(["gait", "show", str(gait), "--modules", "6", "--samples", "2"]) == 3
    err = capsys.readouterr().err
    assert f"{gait}{where} is a built-in gait's" in err, err


def test_a_gait_file_may_repeat_a_built_in_gait_under_its_name(tmp_path: Path) -> None:
    gait = tmp_path / "body60.yaml"
    gait.write_text("name: body60\nbody_deg: 60\n", encoding="utf-8")
    assert main(["gait", "show", str(gait), "--modules", "6", "--samples", "2"]) == 0


def test_a_gait_file_with_a_latin_1_byte_names_its_line_and_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """review29 4: a non-UTF-8 gait file printed the codec's byte offset, exit 2."""
    gait = tmp_path / "long_stance.yaml"
    gait.write_bytes(GAIT.replace("duty: 1.2", "duty: 0.6  # 45° body").encode("latin-1"))
    rc = main(["gait", "show", str(gait), "--modules", "6", "--samples", "2"])
    err = capsys.readouterr().err
    assert rc == 3, err
    assert f"{gait}:5:16: gait file is not UTF-8 text (byte 0xb0)" in err, err
    assert f"save {gait} as UTF-8 (line 5, column 16 holds byte 0xb0" in err, err


@pytest.mark.parametrize(
    ("text", "line", "argv"),
    [
        ("name: xi\nbody_deg: 30\nleg_deg: 15\nxi: 3\n", 4, ["config", "check"]),
        ("name: xi\nbody_deg: 30\nleg_deg: 15\nxi: 3\n", 4, ["run", "--sim", "--no-telemetry"]),
        ("name: d4\nbody_deg: 30\nduty: 0.4\n", 3, ["config", "check"]),
    ],
)
def test_a_gait_files_value_refused_against_the_robot_names_the_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, line: int, argv: list[str]
) -> None:
    """review29 5: xi 3 on 6 modules (or duty 0.4 on the robot) said "gait 'xi': ..." with
    neither the file nor the line, where key errors in the same file give FILE:LINE."""
    gait = tmp_path / "g.yaml"
    gait.write_text(text, encoding="utf-8")
    assert main([*argv, "--gait", str(gait)]) == 3
    err = capsys.readouterr().err
    assert f"error: {gait}:{line}: gait " in err and "fix:" in err, err


def test_a_gait_file_refused_as_unsafe_names_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A collision or limit refusal (exit 4) had named the gait by its file's stem alone."""
    gait = tmp_path / "fast.yaml"
    gait.write_text("body_deg: 75\n", encoding="utf-8")
    assert main(["config", "check", "--gait", str(gait)]) == 4
    err = capsys.readouterr().err
    assert f"error: gait fast ({gait}) on robot centipede-n6: the left legs" in err, err
    assert "(body_deg, leg_deg in its file)" in err
