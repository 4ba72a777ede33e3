"""Numbers a builder writes with leading zeros (to line up columns) are read by YAML 1.1 as
octal: `zero_offset_ticks: 0500` is 320, `body_deg: 030` is 24. robotctl accepted both
silently, so the servo was calibrated 180 ticks (53 deg) off, or the gait ran at another
amplitude than the file says (review24d). Each is refused (exit 3, naming file, line, key and
the value as written)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.config import default_robot_path
from robot_ctl.config.robot import load_robot
from robot_ctl.errors import ConfigError
from robot_ctl.gait.names import load_gait_file

BODY7 = "servo_id:  7, zero_offset_ticks: 512,"


def test_zero_offset_with_a_leading_zero_is_refused_naming_its_line(tmp_path: Path) -> None:
    text = default_robot_path(4).read_text(encoding="utf-8")
    assert BODY7 in text
    path = tmp_path / "robot.yaml"
    path.write_text(text.replace(BODY7, "servo_id:  7, zero_offset_ticks: 0500,"), "utf-8")
    line = 1 + text[: text.index(BODY7)].count("\n")
    with pytest.raises(ConfigError) as caught:
        load_robot(path)
    assert caught.value.message == (
        f"{path}:{line}: modules[2].body.zero_offset_ticks = 0500: YAML reads a number with a "
        "leading 0 as octal (320, not 500)"
    )
    assert caught.value.fix == (
        "write 500 (without the leading zero), or quote it if it is not a number"
    )


def test_a_zero_padded_name_is_told_to_quote_it_and_quoted_loads(tmp_path: Path) -> None:
    """`name: 0500` used to be told only "write 500", which the name check then refused as
    not a string; quoting is the fix, and the message says so."""
    text = default_robot_path(4).read_text(encoding="utf-8")
    path = tmp_path / "robot.yaml"
    path.write_text(text.replace("name: centipede-n4", "name: 0500"), "utf-8")
    with pytest.raises(ConfigError) as caught:
        load_robot(path)
    assert "quote it" in caught.value.fix
    path.write_text(text.replace("name: centipede-n4", 'name: "0500"'), "utf-8")
    assert load_robot(path).name == "0500"


@pytest.mark.parametrize(
    ("written", "told"),
    [
        ("body_deg: 030", "key 'body_deg': 030: YAML reads a number with a leading 0 as octal"),
        ("leg_deg: 1:30", "key 'leg_deg': 1:30: YAML reads a number with a colon in base 60"),
    ],
)
def test_a_gait_amplitude_yaml_would_misread_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], written: str, told: str
) -> None:
    gait = tmp_path / "g.yaml"
    gait.write_text(f"name: g\n{written}\n", encoding="utf-8")
    assert main(["gait", "show", str(gait), "--modules", "6", "--samples", "1"]) == 3
    assert f"{gait}:2: {told}" in capsys.readouterr().err


def test_numbers_that_read_the_same_either_way_are_taken(tmp_path: Path) -> None:
    gait = tmp_path / "g.yaml"
    gait.write_text("body_deg: 007\nleg_deg: 0\nxi: 0.5\n", encoding="utf-8")
    params = load_gait_file(gait)
    assert math.isclose(params.body_amp, math.radians(7)) and params.leg_amp == 0.0


def test_a_misread_number_merged_in_by_a_merge_key_is_refused(tmp_path: Path) -> None:
    """review24g: `<<: {body_deg: 030}` loaded as 24 deg (only the file's own keys were read)."""
    gait = tmp_path / "wide.yaml"
    gait.write_text("name: wide\n<<: {body_deg: 030, leg_deg: 20}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"wide.yaml:2: key 'body_deg': 030: .* octal"):
        load_gait_file(gait)
    gait.write_text("name: wide\n<<: {body_deg: 030}\nbody_deg: 30\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="octal"):  # anywhere in the file, as in a robot's
        load_gait_file(gait)
