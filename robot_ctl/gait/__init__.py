"""robot_ctl.gait: the paper's gait equations, gait parameters, names, presets and YAML gaits.

Angles are radians everywhere except in user-facing names and YAML files (degrees).
"""

from __future__ import annotations

from robot_ctl.gait.generator import GaitGenerator, GaitSamples, JointTargets
from robot_ctl.gait.names import (
    DEFAULT_FREQ_HZ,
    GRAMMAR,
    MAX_AMPLITUDE_DEG,
    MAX_FREQ_HZ,
    MIN_FREQ_HZ,
    YAML_KEYS,
    GaitInfo,
    format_degrees,
    gait_from_degrees,
    list_gaits,
    load_gait_file,
    parse_gait,
)
from robot_ctl.gait.params import (
    DIRECT,
    DIRECTIONS,
    RETROGRADE,
    GaitParams,
    require_resolved_wave,
)

__all__ = [
    "DEFAULT_FREQ_HZ",
    "DIRECT",
    "DIRECTIONS",
    "GRAMMAR",
    "MAX_AMPLITUDE_DEG",
    "MAX_FREQ_HZ",
    "MIN_FREQ_HZ",
    "RETROGRADE",
    "YAML_KEYS",
    "GaitGenerator",
    "GaitInfo",
    "GaitParams",
    "GaitSamples",
    "JointTargets",
    "format_degrees",
    "gait_from_degrees",
    "list_gaits",
    "load_gait_file",
    "parse_gait",
    "require_resolved_wave",
]
