"""Servo provisioning config: the control-table settings flashed onto every servo of a robot.

`firmware_config/ax12a.yaml` lists AX-12A control-table items by name (see
`robot_ctl.hal.control_table`) with the raw register value wanted on every servo. The angle limits
are per joint and come from the robot config (cw_angle_limit = min_ticks,
ccw_angle_limit = max_ticks) when `angle_limits_from_robot` is true. `robot_ctl.provisioning`
reads, diffs, writes and verifies these values.

EEPROM items keep their value over a power cycle but wear (limited write cycles); RAM items
(compliance, punch) are reset to the factory values at power-up (the shipped file's values);
`robotctl run` does not write them, so other values need `firmware apply --area ram` after each
power-up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from robot_ctl.config.robot import JointConfig, firmware_config_dir
from robot_ctl.config.validate import Node, load_yaml_document
from robot_ctl.hal.control_table import AX12A_MODEL_NUMBER, BAUD_RATES, CONTROL_TABLE

FROM_ROBOT_ITEMS = ("cw_angle_limit", "ccw_angle_limit")
"""Items set per joint from the robot config, not from the firmware file."""
NOT_PROVISIONED = frozenset(
    {"id", "torque_enable", "led", "goal_position", "moving_speed", "torque_limit", "lock"}
)
"""Writable items that are run-time state (or the id), never provisioned."""
_NOT_PROVISIONED_FIX = {
    "id": "remove it; use `robotctl firmware set-id` to change an id",
    "lock": "remove it: Lock = 1 freezes the EEPROM until power-off, so robotctl never sets it",
}
PROVISIONABLE_ITEMS = tuple(
    name
    for name, entry in CONTROL_TABLE.items()
    if entry.access == "RW" and name not in NOT_PROVISIONED and name not in FROM_ROBOT_ITEMS
)
REQUIRED_STATUS_RETURN_LEVEL = 2
"""robotctl confirms every write by its status packet: the servo must answer all instructions."""
MIN_MAX_TORQUE = 100
"""Lowest max_torque accepted (~10 % of stall torque): below it a joint cannot carry the robot."""
MAX_TEMPERATURE_LIMIT_C = 70
"""The AX-12A's factory Temperature Limit; the e-manual advises against raising it."""
MIN_TEMPERATURE_LIMIT_C = 50
"""Below this a servo warming up in normal use would raise its overheating alarm and stop."""
SUPPLY_RANGE_TENTHS_V = (111, 120)
"""The voltage window must contain 11.1 V (the AX-12A's recommended supply) to 12 V (ours)."""
MAX_COMPLIANCE_MARGIN = 32
"""Widest dead band accepted (ticks, ~9.4 deg): wider, a joint stops far from its goal."""
SHUTDOWN_REQUIRED_BITS = 4
"""Shutdown must include overheating (bit 2, value 4): otherwise a stalled servo burns."""


@dataclass(frozen=True)
class FirmwareConfig:
    """Settings to flash: item name → raw value, in write order (baud rate always last)."""

    settings: tuple[tuple[str, int], ...]
    angle_limits_from_robot: bool
    source: Path
    model_number: int = AX12A_MODEL_NUMBER

    def wanted_for(self, joint: JointConfig) -> dict[str, int]:
        """Item → value wanted on the servo of `joint`, in write order (baud rate last)."""
        wanted: dict[str, int] = {}
        if self.angle_limits_from_robot:
            wanted["cw_angle_limit"] = joint.min_ticks
            wanted["ccw_angle_limit"] = joint.max_ticks
        wanted.update(self.settings)
        if "baud_rate" in wanted:
            wanted["baud_rate"] = wanted.pop("baud_rate")
        return wanted

    @property
    def baud_rate_bps(self) -> int | None:
        """The bus speed (bit/s) the settings put the servos on, or None if not set."""
        value = dict(self.settings).get("baud_rate")
        return None if value is None else BAUD_RATES[value]


def default_firmware_path() -> Path:
    """Path of the shipped AX-12A provisioning file `firmware_config/ax12a.yaml`."""
    return firmware_config_dir() / "ax12a.yaml"


def load_firmware(path: str | Path | None = None) -> FirmwareConfig:
    """Load and validate a provisioning YAML (default: the shipped ax12a.yaml).

    Raises ConfigError naming file, key path, value and fix for unknown items, values outside an
    item's range, a baud-rate register value the AX-12A does not support, a status return level
    other than 2, or a model other than the AX-12A (12).
    """
    file = Path(path) if path is not None else default_firmware_path()
    top = load_yaml_document(
        file,
        "firmware config",
        f"check the path; the shipped one is {default_firmware_path()}",
        f"start from a copy of the shipped {default_firmware_path()}",
    )
    top.mapping(("settings",), ("model_number", "angle_limits_from_robot", "description"))
    model = AX12A_MODEL_NUMBER
    if top.has("model_number"):
        model = top.child("model_number").int_in(
            AX12A_MODEL_NUMBER, AX12A_MODEL_NUMBER, "robotctl provisions AX-12A servos (model 12)"
        )
    from_robot = True
    if top.has("angle_limits_from_robot"):
        from_robot = top.child("angle_limits_from_robot").boolean(
            "true: write each joint's min/max ticks from the robot as its CW/CCW angle limits"
        )
    settings_node = top.child("settings")
    if isinstance(settings_node.value, dict):
        for name in settings_node.value:
            if name in FROM_ROBOT_ITEMS:
                raise settings_node.child(name).error(
                    "angle limits are per joint and come from the robot config",
                    "remove it; set min_ticks/max_ticks of each joint in the robot YAML instead",
                )
            if name in NOT_PROVISIONED:
                raise settings_node.child(name).error(
                    "this item is run-time state (or the id), not a provisioned setting",
                    _NOT_PROVISIONED_FIX.get(
                        name, "remove it: provisioning leaves run-time state alone"
                    ),
                )
    settings_node.mapping((), PROVISIONABLE_ITEMS)
    settings: list[tuple[str, int]] = []
    for name in settings_node.value:
        entry = CONTROL_TABLE[name]
        node = settings_node.child(name)
        _refuse_human_units(name, node)
        value = node.int_in(
            entry.min,
            entry.max,
            f"{name} is a raw register value ({entry.area}, address {entry.address}) "
            f"in {entry.min}..{entry.max}; see the AX-12A e-manual",
        )
        if name == "baud_rate" and value not in BAUD_RATES:
            rates = ", ".join(f"{reg} ({bps} bit/s)" for reg, bps in BAUD_RATES.items())
            raise node.error(
                "not a baud-rate register value an AX-12A supports",
                f"use one of: {rates}; robotctl runs at 1 (1 Mbps)",
            )
        if name == "status_return_level" and value != REQUIRED_STATUS_RETURN_LEVEL:
            raise node.error(
                "robotctl confirms every write by the servo's status packet",
                f"use status_return_level: {REQUIRED_STATUS_RETURN_LEVEL} (reply to all)",
            )
        _check_usable(name, value, node)
        settings.append((name, value))
    values = dict(settings)
    low, high = values.get("min_voltage_limit", 60), values.get("max_voltage_limit", 140)
    if not (low <= SUPPLY_RANGE_TENTHS_V[0] and high >= SUPPLY_RANGE_TENTHS_V[1]):
        name = "min_voltage_limit" if low > SUPPLY_RANGE_TENTHS_V[0] else "max_voltage_limit"
        raise settings_node.child(name).error(
            f"the voltage window {low / 10:.1f}..{high / 10:.1f} V leaves out the supply "
            f"({SUPPLY_RANGE_TENTHS_V[0] / 10:.1f}..{SUPPLY_RANGE_TENTHS_V[1] / 10:.1f} V): every "
            "servo would raise its input-voltage alarm",
            "keep min_voltage_limit <= 111 and max_voltage_limit >= 120 (0.1 V units; factory "
            "60 and 140)",
        )
    return FirmwareConfig(tuple(settings), from_robot, file, model)


VOLTAGE_ITEMS = ("min_voltage_limit", "max_voltage_limit")
"""Items whose register unit is 0.1 V (60 = 6.0 V)."""


def _refuse_human_units(name: str, node: Node) -> None:
    """Refuse a value that is out of the register's range but reads as the quantity itself, saying
    the register value that means it: a baud rate in bit/s, a voltage limit in volts (only where
    the register's unit is certain: BAUD_RATES, 0.1 V)."""
    value = node.value
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return
    if name == "baud_rate" and value > CONTROL_TABLE[name].max and value == int(value):
        bps = int(value)
        register = {rate: reg for reg, rate in BAUD_RATES.items()}.get(bps)
        rates = ", ".join(f"{reg} ({rate} bit/s)" for reg, rate in BAUD_RATES.items())
        raise node.error(
            "looks like bit/s, but the register holds a divisor: 2000000/(value+1) bit/s",
            f"so {bps} bit/s is baud_rate: {register}"
            if register is not None
            else f"the AX-12A has no {bps} bit/s; use one of: {rates}",
        )
    entry = CONTROL_TABLE[name]
    if name in VOLTAGE_ITEMS and entry.min / 10 <= value <= entry.max / 10:
        tenths = round(value * 10)
        near = "" if math.isclose(value * 10, tenths) else "nearest 0.1 V; "
        raise node.error(
            "looks like volts, but the register is in 0.1 V",
            f"so {value} V is {name}: {tenths} ({near}factory {entry.default})",
        )


def _check_usable(name: str, value: int, node: Node) -> None:
    """Refuse values that are in the register's range but leave a servo unusable or unsafe."""
    error = node.error
    if name == "max_torque" and value < MIN_MAX_TORQUE:
        raise error(
            f"max_torque {value} of 1023 is too weak to move a joint of the robot",
            f"use {MIN_MAX_TORQUE}..1023 (1023 = full torque, the factory value)",
        )
    if name == "temperature_limit" and not (
        MIN_TEMPERATURE_LIMIT_C <= value <= MAX_TEMPERATURE_LIMIT_C
    ):
        raise error(
            f"temperature_limit {value} deg C would "
            + (
                "let a servo overheat"
                if value > MAX_TEMPERATURE_LIMIT_C
                else "stop servos in normal use with an overheating alarm"
            ),
            f"use {MIN_TEMPERATURE_LIMIT_C}..{MAX_TEMPERATURE_LIMIT_C} (factory "
            f"{MAX_TEMPERATURE_LIMIT_C}), or leave it out",
        )
    if name in ("cw_compliance_margin", "ccw_compliance_margin") and value > MAX_COMPLIANCE_MARGIN:
        raise error(
            f"a dead band of {value} ticks ({value * 300 / 1023:.1f} deg) around the goal: the "
            "joint would stop that far from where the gait sends it",
            f"use 0..{MAX_COMPLIANCE_MARGIN} (factory 1)",
        )
    if name == "shutdown" and not value & SHUTDOWN_REQUIRED_BITS:
        raise error(
            "without the overheating bit (4) a servo keeps its torque on while it overheats",
            f"add 4 to the mask, e.g. shutdown: {value | SHUTDOWN_REQUIRED_BITS} (factory 36 = "
            "overheating + overload)",
        )
