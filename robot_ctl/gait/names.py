"""Gait names (`body60`, `leg30`, `hybrid45_15`), the paper's presets, and YAML gait files.

Grammar (degrees, integers or decimals, 0..90):
- `body<deg>`: Θ_body = deg, Θ_leg = 0 (body-dominated)
- `leg<deg>`: Θ_body = 0, Θ_leg = deg (leg-dominated)
- `hybrid<body_deg>_<leg_deg>`: both
Every named gait uses ξ = 1, D = 0.5, retrograde waves and the paper's default body–leg lag.

A YAML gait file is a mapping with any subset of the keys in `YAML_KEYS`:
name (default: the file stem), body_deg, leg_deg (default 0), xi (1), duty (0.5),
direction (retrograde | direct), phase_lag_deg (default: the paper's lag for the robot's n).
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import overload

import numpy as np
import yaml

from robot_ctl.config.validate import (
    DAMAGED_FILE_FIX,
    TAGGED_VALUE_FIX,
    ConfigLoader,
    UnreadableTaggedValue,
    closest_key,
    misread_number,
    yaml_character_message,
    yaml_number_hint,
    yaml_syntax_message,
)
from robot_ctl.errors import ConfigError, UsageError
from robot_ctl.gait.params import DIRECTIONS, RETROGRADE, GaitParams, GaitSource
from robot_ctl.input_files import not_utf8_error, read_input_text, unreadable_kind

MAX_AMPLITUDE_DEG = 90.0
MIN_FREQ_HZ = 0.001  # gait cycles/s a trial may run at: one cycle in under 17 minutes ...
MAX_FREQ_HZ = 5.0  # ... up to five a second
DEFAULT_FREQ_HZ = 0.5  # `run --freq` unless given
YAML_SUFFIXES = (".yaml", ".yml")
YAML_KEYS = ("name", "body_deg", "leg_deg", "xi", "duty", "direction", "phase_lag_deg")

_NUMBER = r"([0-9]+(?:\.[0-9]+)?)"  # ASCII digits only: "body٦٠" is no name
_BODY = re.compile(rf"body{_NUMBER}")
_LEG = re.compile(rf"leg{_NUMBER}")
_HYBRID = re.compile(rf"hybrid{_NUMBER}_{_NUMBER}")

GRAMMAR: tuple[tuple[str, str], ...] = (
    ("body<deg>", "body wave only: Θ_body = deg, Θ_leg = 0"),
    ("leg<deg>", "leg wave only: Θ_body = 0, Θ_leg = deg"),
    ("hybrid<body_deg>_<leg_deg>", "both waves: Θ_body = body_deg, Θ_leg = leg_deg"),
    ("FILE.yaml", f"a YAML gait with any of the keys {', '.join(YAML_KEYS)}"),
)
GRAMMAR_FIX = (
    "use body<deg>, leg<deg> or hybrid<body_deg>_<leg_deg> with degrees 0..90, integers or "
    "decimals (e.g. body60, leg37.5, hybrid45_15), or the path of a YAML gait file (.yaml); "
    "`robotctl gait list` shows the presets"
)


@dataclass(frozen=True)
class GaitInfo:
    """One preset for `robotctl gait list`: its name, where it comes from, and its parameters."""

    name: str
    description: str
    params: GaitParams


_PRESETS: tuple[tuple[str, str], ...] = (
    ("body60", "body-dominated 'terrestrial swimming' (paper Figs. 1-3: Θ_body = π/3, n = 6, 8)"),
    ("leg30", "leg-dominated stepping (paper Fig. 3b: Θ_leg = π/6, n = 6)"),
    ("leg45", "leg-dominated stepping (paper Fig. 4a(ii): n = 4)"),
    (
        "hybrid60_15",
        "hybrid, the speed optimum for n = 4 (paper Fig. 4a(i)); the shipped robots (12 cm legs "
        "on a 17 cm pitch) refuse it: neighbouring legs cross",
    ),
)


def list_gaits() -> list[GaitInfo]:
    """The preset gaits (from the paper's experiments), in display order."""
    return [GaitInfo(name, text, parse_gait(name)) for name, text in _PRESETS]


def format_degrees(value: float) -> str:
    """Degrees for names and displays, to 9 decimals: 60.0 → "60", 59.99999999999999 → "60"."""
    return str(np.format_float_positional(round(float(value), 9), trim="-"))


def gait_from_degrees(
    name: str,
    body_deg: float,
    leg_deg: float,
    *,
    xi: float = 1.0,
    duty: float = 0.5,
    direction: str = RETROGRADE,
    phase_lag_deg: float | None = None,
) -> GaitParams:
    """GaitParams from user-facing degrees (amplitudes and lag in degrees → radians inside).

    Raises ValueError for values outside GaitParams' rules; callers turn it into a user error.
    """
    return GaitParams(
        name=name,
        body_amp=math.radians(body_deg),
        leg_amp=math.radians(leg_deg),
        xi=xi,
        duty=duty,
        direction=direction,
        phase_lag=None if phase_lag_deg is None else math.radians(phase_lag_deg),
    )


def parse_gait(name_or_path: str) -> GaitParams:
    """The gait a user named: a grammar name (see module docstring) or a YAML gait file path.

    Raises UsageError for a name outside the grammar, an amplitude outside 0..90° or a missing
    file; ConfigError for an invalid YAML gait file.
    """
    text = name_or_path.strip()
    if _looks_like_path(text):
        return load_gait_file(Path(text))
    parsed = _parse_name(text.lower())
    if parsed is None:
        raise UsageError(f"unknown gait {name_or_path!r}", fix=GRAMMAR_FIX)
    kind, body_deg, leg_deg = parsed
    for label, value in (("body", body_deg), ("leg", leg_deg)):
        if value > MAX_AMPLITUDE_DEG:
            raise UsageError(
                f"gait {name_or_path!r}: {label} amplitude {format_degrees(value)}° is above "
                f"{format_degrees(MAX_AMPLITUDE_DEG)}°",
                fix=GRAMMAR_FIX,
            )
    if kind == "hybrid":
        canonical = f"hybrid{format_degrees(body_deg)}_{format_degrees(leg_deg)}"
    else:
        canonical = f"{kind}{format_degrees(body_deg if kind == 'body' else leg_deg)}"
    return gait_from_degrees(canonical, body_deg, leg_deg)


def load_gait_file(path: Path) -> GaitParams:
    """Read a YAML gait file (keys in `YAML_KEYS`, degrees) into GaitParams.

    Raises UsageError if the file cannot be read; ConfigError naming the file, the key and the
    bad value for unknown or duplicate keys, wrong types or out-of-range values.
    """
    kind = unreadable_kind(path)
    if kind is not None:
        raise ConfigError(f"{path}: is {kind}, not a gait file", fix=GRAMMAR_FIX)
    try:
        source = read_input_text(path)
    except FileNotFoundError:
        raise UsageError(
            f"gait file {str(path)!r} does not exist",
            fix=f"give an existing file, or {GRAMMAR_FIX}",
        ) from None
    except UnicodeDecodeError as err:
        raise not_utf8_error(path, "gait file", err) from None
    except OSError as err:
        raise UsageError(
            f"gait file {str(path)!r} cannot be read: {err}", fix="give a readable UTF-8 YAML file"
        ) from None
    try:
        doc, lines = _load_with_lines(path, source)
    except UnreadableTaggedValue as err:
        raise ConfigError(yaml_syntax_message(path, err), fix=TAGGED_VALUE_FIX) from None
    except yaml.MarkedYAMLError as err:  # one line with file:line:column, as a robot config's
        raise ConfigError(
            yaml_syntax_message(path, err),
            fix="fix the YAML at that line (indentation, a tab, a missing `:`, a repeated key)",
        ) from None
    except yaml.reader.ReaderError as err:
        raise ConfigError(yaml_character_message(path, source, err), DAMAGED_FILE_FIX) from None
    except yaml.YAMLError as err:
        raise ConfigError(
            f"{path}: not valid YAML: {' '.join(str(err).split())}", fix="fix the YAML syntax"
        ) from None
    except RecursionError:
        raise ConfigError(
            f"{path}: the gait file is nested too deeply to read", fix=_keys_fix()
        ) from None
    if doc is None:
        raise ConfigError(f"{path}: the gait file is empty", fix=_keys_fix())
    if not isinstance(doc, dict):
        raise ConfigError(
            f"{path}: a gait file must be a mapping of keys to values, got {type(doc).__name__}",
            fix=_keys_fix(),
        )
    for key in doc:
        if key not in YAML_KEYS:
            guess = closest_key(str(key), YAML_KEYS)
            hint = f"did you mean `{guess}`? " if guess else ""
            raise ConfigError(
                f"{_at(path, lines, key)}: unknown key {key!r}", fix=hint + _keys_fix()
            )
    name = doc.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(
            f"{_at(path, lines, 'name')}: key 'name': {name!r} is not a non-empty string",
            fix=_keys_fix(),
        )
    where = {key: _at(path, lines, key) for key in doc}
    body_deg = _number(where, doc, "body_deg", 0.0, low=0.0, high=MAX_AMPLITUDE_DEG)
    leg_deg = _number(where, doc, "leg_deg", 0.0, low=0.0, high=MAX_AMPLITUDE_DEG)
    xi = _number(where, doc, "xi", 1.0, low=0.0, low_open=True)
    duty = _number(where, doc, "duty", 0.5, low=0.0, high=1.0, low_open=True, high_open=True)
    phase_lag_deg = _number(where, doc, "phase_lag_deg", None, low=-1e6, high=1e6)
    direction = doc.get("direction", RETROGRADE)
    if direction not in DIRECTIONS:
        raise ConfigError(
            f"{_at(path, lines, 'direction')}: key 'direction': {direction!r} is not a known "
            "direction",
            fix=f"use one of: {', '.join(DIRECTIONS)}",
        )
    try:
        params = gait_from_degrees(
            name.strip(),
            body_deg,
            leg_deg,
            xi=xi,
            duty=duty,
            direction=direction,
            phase_lag_deg=phase_lag_deg,
        )
    except ValueError as err:  # every field is checked above; kept as a guard
        raise ConfigError(f"{path}: {err}", fix=_keys_fix()) from None
    _refuse_a_preset_name(path, lines, params)
    return dataclasses.replace(params, source=GaitSource(str(path), tuple(lines.items())))


def _refuse_a_preset_name(path: Path, lines: dict[str, int], params: GaitParams) -> None:
    """ConfigError when a gait file's gait is named as a built-in one (`body60`, from `name:`
    or the file name) with other parameters: its trial files and listings would pass for it."""
    if _parse_name(params.name.lower()) is None:
        return
    try:
        preset = parse_gait(params.name)
    except UsageError:  # beyond the grammar's amplitudes: no built-in gait of that name
        return
    if dataclasses.replace(preset, name=params.name) == params:
        return
    given = "its `name:`" if "name" in lines else "its file name"
    raise ConfigError(
        f"{_at(path, lines, 'name')}: {given} {params.name!r} is a built-in gait's (body "
        f"{format_degrees(math.degrees(preset.body_amp))} deg, leg "
        f"{format_degrees(math.degrees(preset.leg_amp))} deg, xi 1, duty 0.5, the paper's "
        "lag), but this file sets other parameters: its trials would be named as that gait's",
        "give the gait its own name (`name: long_stance`), or use the built-in name without a file",
    )


def _load_with_lines(path: Path, source: str) -> tuple[object, dict[str, int]]:
    """The gait file's document and the line of each top-level key. ConfigError for a number
    YAML would read otherwise than written (`0500`: octal); YAML errors propagate."""
    loader = _UniqueKeyLoader(source)
    try:
        root = loader.get_single_node()
        if root is None:
            return None, {}
        lines: dict[str, int] = {}
        if isinstance(root, yaml.MappingNode):
            for key_node, value_node in _pairs(root):
                lines.setdefault(str(key_node.value), key_node.start_mark.line + 1)
                misread = misread_number(value_node)
                if misread is not None:
                    why, fix = misread
                    raise ConfigError(
                        f"{path}:{value_node.start_mark.line + 1}: key "
                        f"{str(key_node.value)!r}: {value_node.value}: {why}",
                        fix,
                    )
        return loader.construct_document(root), lines
    finally:
        loader.dispose()


_MERGE_TAG = "tag:yaml.org,2002:merge"


def _pairs(node: yaml.MappingNode) -> list[tuple[yaml.Node, yaml.Node]]:
    """The (key, value) nodes of a mapping: its own, then those a `<<:` merges in (which its
    own override, as YAML merges them)."""
    own = [(k, v) for k, v in node.value if k.tag != _MERGE_TAG]
    merged: list[tuple[yaml.Node, yaml.Node]] = []
    for key_node, value_node in node.value:
        if key_node.tag == _MERGE_TAG:
            subs = value_node.value if isinstance(value_node, yaml.SequenceNode) else [value_node]
            for sub in subs:
                if isinstance(sub, yaml.MappingNode):
                    merged += _pairs(sub)
    return own + merged


def _at(path: Path, lines: dict[str, int], key: object) -> str:
    """`FILE:LINE` of top-level `key` (`FILE` when its line is not known)."""
    line = lines.get(str(key))
    return f"{path}:{line}" if line else str(path)


def _looks_like_path(text: str) -> bool:
    """True if `text` names a file: a YAML suffix, a directory part, or an existing file."""
    return (
        text.lower().endswith(YAML_SUFFIXES) or "/" in text or "\\" in text or Path(text).is_file()
    )


def is_gait_name(text: str) -> bool:
    """Whether `text` is a name of the gait grammar (`body60`, `leg37.5`, `hybrid45_15`)."""
    return _parse_name(text.lower()) is not None


def _parse_name(text: str) -> tuple[str, float, float] | None:
    """(kind, body_deg, leg_deg) for a grammar name, or None if it does not match."""
    if m := _BODY.fullmatch(text):
        return "body", float(m.group(1)), 0.0
    if m := _LEG.fullmatch(text):
        return "leg", 0.0, float(m.group(1))
    if m := _HYBRID.fullmatch(text):
        return "hybrid", float(m.group(1)), float(m.group(2))
    return None


@overload
def _number(
    where: dict[str, str],
    doc: dict[str, object],
    key: str,
    default: float,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float: ...


@overload
def _number(
    where: dict[str, str],
    doc: dict[str, object],
    key: str,
    default: None,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float | None: ...


def _number(
    where: dict[str, str],
    doc: dict[str, object],
    key: str,
    default: float | None,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float | None:
    """doc[key] as a finite float within [low, high] (open ends as flagged), or `default`;
    `where`: each key's `file:line` for the messages."""
    if key not in doc:
        return default
    value = doc[key]
    if (
        not isinstance(value, (int, float))
        or isinstance(value, bool)
        or abs(value) > sys.float_info.max
        or not math.isfinite(value)
    ):
        shown = f"{value!r}" if len(repr(value)) < 40 else f"{repr(value)[:20]}..."
        hint = yaml_number_hint(value, low, high) if isinstance(value, str) else None
        shown += hint or ""  # YAML 1.1 reads 1e1 as text
        raise ConfigError(
            f"{where[key]}: key {key!r}: {shown} is not a finite number", fix=_range_fix(key)
        )
    too_low = low is not None and (value <= low if low_open else value < low)
    too_high = high is not None and (value >= high if high_open else value > high)
    if too_low or too_high:
        raise ConfigError(
            f"{where[key]}: key {key!r}: {value!r} is out of range", fix=_range_fix(key)
        )
    return float(value)


_RANGES = {
    "body_deg": "a number of degrees from 0 to 90",
    "leg_deg": "a number of degrees from 0 to 90",
    "xi": "a number of spatial waves greater than 0 (the paper uses 1)",
    "duty": "a duty factor strictly between 0 and 1 (the paper uses 0.5)",
    "phase_lag_deg": "degrees within ±1e6, taken modulo 360 (omit it for the paper's optimal lag)",
}


def _range_fix(key: str) -> str:
    """The fix text for a bad value of `key`."""
    return f"set {key} to {_RANGES[key]}"


def _keys_fix() -> str:
    """The fix text listing the keys a gait file may hold."""
    return f"a gait file is a YAML mapping with any of the keys: {', '.join(YAML_KEYS)}"


class _UniqueKeyLoader(ConfigLoader):
    """SafeLoader that refuses duplicate mapping keys instead of keeping the last one."""


def _construct_unique_mapping(loader: ConfigLoader, node: yaml.MappingNode) -> dict:
    """Build a mapping, raising a YAML error that marks a repeated key."""
    seen: set[object] = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue  # `<<: *defaults`: construct_mapping merges it, explicit keys winning
        key = loader.construct_object(key_node)
        if not isinstance(key, Hashable):
            break  # construct_mapping reports the unhashable key
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_unique_mapping
)
