"""AX-12A unit conversions, used only at the driver edge: ticks and raw units ↔ SI."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

TICKS_PER_REV_RANGE = 1023
"""Position ticks span 0..1023 over 300 degrees."""
RANGE_RAD = math.radians(300.0)
CENTER_TICK = 512
RAD_PER_TICK = RANGE_RAD / TICKS_PER_REV_RANGE
SPEED_RPM_PER_UNIT = 0.111


def rpm_to_rad_s(rpm: float) -> float:
    """Revolutions per minute (the e-manual's speed unit) in rad/s."""
    return rpm * 2.0 * math.pi / 60.0


RAD_S_PER_SPEED_UNIT = rpm_to_rad_s(SPEED_RPM_PER_UNIT)
DIRECTION_BIT = 1 << 10
RATED_NO_LOAD_RPM = 59.0
"""AX-12A no-load speed at 12 V in the ROBOTIS e-manual's specification table (354 °/s)."""
STALL_TORQUE_NM = 1.5
"""AX-12A stall torque at 12 V, 1.5 A (e-manual specification table), N·m."""
AX12A_MASS_KG = 0.0546
"""AX-12A weight (e-manual specification table), kg."""


def ticks_to_rad(ticks: int | npt.NDArray[np.integer]) -> float | npt.NDArray[np.float64]:
    """Joint angle in radians (0 at tick 512, positive counter-clockwise) for position ticks."""
    if isinstance(ticks, np.ndarray):
        return (ticks.astype(np.float64) - CENTER_TICK) * RAD_PER_TICK
    return (ticks - CENTER_TICK) * RAD_PER_TICK


def signed_from_direction_bit(raw: int) -> int:
    """Signed magnitude for present speed/load: bits 0-9 magnitude, bit 10 set means clockwise."""
    magnitude = raw & 0x3FF
    return -magnitude if raw & DIRECTION_BIT else magnitude


def speed_raw_to_rad_s(raw: int) -> float:
    """Present speed in rad/s (positive counter-clockwise) from its raw register value."""
    return signed_from_direction_bit(raw) * RAD_S_PER_SPEED_UNIT


def load_raw_to_fraction(raw: int) -> float:
    """Present load as a signed fraction of maximum torque (-1..1, positive counter-clockwise)."""
    return signed_from_direction_bit(raw) / 1023.0


def voltage_raw_to_v(raw: int) -> float:
    """Present voltage in volts (register unit 0.1 V)."""
    return raw / 10.0  # register unit 0.1 V; dividing keeps 112 -> 11.2 exact
