"""Provisioning config: the shipped ax12a.yaml, and bad files refused with precise errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.config import default_firmware_path, default_robot_path, load_firmware, load_robot
from robot_ctl.errors import ConfigError, ExitCode


def test_shipped_firmware_config_has_the_required_settings() -> None:
    firmware = load_firmware()
    settings = dict(firmware.settings)
    assert firmware.source == default_firmware_path()
    assert settings["return_delay_time"] == 0
    assert settings["status_return_level"] == 2
    assert settings["baud_rate"] == 1 and firmware.baud_rate_bps == 1_000_000
    for name in ("max_torque", "alarm_led", "shutdown", "punch"):
        assert name in settings
    for name in ("cw_compliance_margin", "ccw_compliance_slope"):
        assert name in settings
    assert firmware.angle_limits_from_robot


def test_wanted_settings_take_angle_limits_from_the_joint_and_baud_last() -> None:
    firmware = load_firmware()
    robot = load_robot(default_robot_path(4))
    joint = robot.modules[2].retract
    wanted = firmware.wanted_for(joint)
    assert wanted["cw_angle_limit"] == joint.min_ticks
    assert wanted["ccw_angle_limit"] == joint.max_ticks
    assert list(wanted)[-1] == "baud_rate"


BAD_FIRMWARE = [
    ("settings:\n  retrun_delay_time: 0\n", "settings.retrun_delay_time", "return_delay_time"),
    ("settings:\n  punch: 2000\n", "settings.punch = 2000", "32..1023"),
    ("settings:\n  punch: 16\n", "settings.punch = 16", "32..1023"),  # e-manual: 0x20..0x3FF
    ("settings:\n  baud_rate: 2\n", "settings.baud_rate = 2", "1 (1000000 bit/s)"),
    ("settings:\n  status_return_level: 1\n", "settings.status_return_level = 1", "level: 2"),
    ("settings:\n  cw_angle_limit: 0\n", "settings.cw_angle_limit = 0", "robot YAML"),
    ("settings:\n  id: 5\n", "settings.id = 5", "set-id"),
    ("settings:\n  lock: 1\n", "settings.lock = 1", "freezes the EEPROM"),
    ("settings:\n  torque_enable: 1\n", "settings.torque_enable = 1", "run-time state alone"),
    ("settings:\n  max_torque: high\n", "settings.max_torque = 'high'", "register value"),
    ("model_number: 29\nsettings: {}\n", "model_number = 29", "AX-12A"),
    ("settings:\n  punch: 1\n  punch: 2\n", "duplicate key", "keep one"),
    ("setting:\n  punch: 1\n", "unknown key", "settings"),
]


@pytest.mark.parametrize(("text", "expected", "fix"), BAD_FIRMWARE)
def test_bad_firmware_config_is_refused(tmp_path: Path, text: str, expected: str, fix: str) -> None:
    path = tmp_path / "fw.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_firmware(path)
    assert str(path) in err.value.message
    assert expected in err.value.message
    assert fix in err.value.fix


@pytest.mark.parametrize(
    ("line", "written", "fix"),
    [
        ("baud_rate: 1 ", "baud_rate: 1000000 ", "so 1000000 bit/s is baud_rate: 1"),
        ("baud_rate: 1 ", "baud_rate: 57600 ", "so 57600 bit/s is baud_rate: 34"),
        ("min_voltage_limit: 60 ", "min_voltage_limit: 6.0 ", "so 6.0 V is min_voltage_limit: 60"),
        ("max_voltage_limit: 140 ", "max_voltage_limit: 14 ", "so 14 V is max_voltage_limit: 140"),
    ],
)
def test_a_setting_written_in_bit_s_or_volts_is_told_its_register_value(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str, written: str, fix: str
) -> None:
    """review29 3: `baud_rate: 1000000` and `min_voltage_limit: 6.0` were told the register's
    range and "see the AX-12A e-manual", not the value that means what was written."""
    path = tmp_path / "fw.yaml"
    text = default_firmware_path().read_text()
    assert line in text
    path.write_text(text.replace(line, written))
    assert main(["config", "check", str(path)]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert f"{path}:" in err and "looks like" in err, err
    assert fix in err.split("  fix: ", 1)[1], err
