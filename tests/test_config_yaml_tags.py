"""An explicit YAML tag whose value does not convert (`!!int 1.5`, `!!float abc`,
`!!bool maybe`, `!!timestamp x`) escapes every config loader as a bare Python exception: a
traceback (exit 1) naming neither the file nor the key, instead of exit 3 with file:line, the key
path and a fix, as any other unreadable value gets (README, "Robots, safety and servo
provisioning": "3 = invalid config (the message gives file:line, key path, value and a fix").

Reproduction: `robotctl config check r.yaml` with `mass_kg: !!int 1.5` in a copy of
firmware_config/robot_n6.yaml -> `ValueError: invalid literal for int() with base 10: '1.5'`.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from ports import free_udp_port

from robot_ctl.cli import main

ROOT = Path(__file__).resolve().parents[1]
ROBOT = (ROOT / "firmware_config" / "robot_n6.yaml").read_text(encoding="utf-8")
FIRMWARE = (ROOT / "firmware_config" / "ax12a.yaml").read_text(encoding="utf-8")

BAD_TAGS = ["!!int 1.5", "!!float abc", "!!bool maybe", "!!timestamp x", "!!int ''"]


def _assert_config_error(code: int, err: str, path: Path) -> None:
    assert "Traceback" not in err
    assert code == 3, err
    assert str(path) in err or path.name in err, err


@pytest.mark.parametrize("tag", BAD_TAGS)
def test_a_robot_config_with_a_bad_explicit_tag_is_an_invalid_config(
    tmp_path: Path, capsys: pytest.CaptureFixture, tag: str
) -> None:
    path = tmp_path / "robot.yaml"
    path.write_text(ROBOT.replace("mass_kg: 1.50", f"mass_kg: {tag}"), encoding="utf-8")
    code = main(["config", "check", str(path)])
    _assert_config_error(code, capsys.readouterr().err, path)


@pytest.mark.parametrize("tag", BAD_TAGS[:2])
def test_a_firmware_config_with_a_bad_explicit_tag_is_an_invalid_config(
    tmp_path: Path, capsys: pytest.CaptureFixture, tag: str
) -> None:
    path = tmp_path / "fw.yaml"
    path.write_text(FIRMWARE.replace("punch: 32", f"punch: {tag}"), encoding="utf-8")
    code = main(["config", "check", str(path)])
    _assert_config_error(code, capsys.readouterr().err, path)


def test_a_gait_file_with_a_bad_explicit_tag_is_an_invalid_gait(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "g.yaml"
    path.write_text("body_deg: !!int 1.5\n", encoding="utf-8")
    code = main(["gait", "show", str(path), "--modules", "6", "--samples", "4"])
    _assert_config_error(code, capsys.readouterr().err, path)


def test_a_world_file_with_a_bad_explicit_tag_is_an_invalid_config(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "world.yaml"
    path.write_text("mu: !!float abc\n", encoding="utf-8")
    code = main(
        ["sim", "mocap", "--world", str(path), "--duration", "1",
         "--command-port", str(free_udp_port()), "--data-port", str(free_udp_port())]
    )  # fmt: skip
    _assert_config_error(code, capsys.readouterr().err, path)
