"""Robot and servo-provisioning configs: YAML loaded into validated, frozen dataclasses.

`load_robot(path)` → `RobotConfig`; `default_robot_path(n)` → the shipped `robot_n<n>.yaml`;
`load_firmware(path)` → `FirmwareConfig`. Every invalid file raises `robot_ctl.errors.ConfigError`
naming the file, the key path, the bad value and the fix.
"""

from __future__ import annotations

from robot_ctl.config.firmware import FirmwareConfig, default_firmware_path, load_firmware
from robot_ctl.config.robot import (
    DEFAULT_MODULES,
    MAX_MODULES,
    MIN_MODULES,
    Geometry,
    JointConfig,
    ModuleConfig,
    RobotConfig,
    SafetyConfig,
    default_robot_path,
    firmware_config_dir,
    load_robot,
)

__all__ = [
    "DEFAULT_MODULES",
    "MAX_MODULES",
    "MIN_MODULES",
    "FirmwareConfig",
    "Geometry",
    "JointConfig",
    "ModuleConfig",
    "RobotConfig",
    "SafetyConfig",
    "default_firmware_path",
    "default_robot_path",
    "firmware_config_dir",
    "load_firmware",
    "load_robot",
]
