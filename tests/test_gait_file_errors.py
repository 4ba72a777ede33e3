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
