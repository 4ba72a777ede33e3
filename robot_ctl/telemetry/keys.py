"""zenoh key expressions of robotctl: `robotctl/<robot>/<kind>`, liveliness and info.

- `robotctl/<robot>/cmd|state|loop|event|mocap`: data (JSON payloads of robot_ctl.messages)
- `robotctl/<robot>/alive`: liveliness token while a run is up
- `robotctl/<robot>/info`: queryable answering robot config, gait, software version
"""

from __future__ import annotations

import re

from robot_ctl.errors import UsageError
from robot_ctl.messages import KINDS

ROOT = "robotctl"
ALIVE = "alive"
INFO = "info"
_ROBOT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")
ROBOT_NAME_RULE = "1-64 letters, digits, '_', '-' or '.', starting with a letter or digit"


def is_valid_robot_name(name: str) -> bool:
    """True when `name` is usable as one key-expression chunk: 1–64 of [A-Za-z0-9_.-], not
    starting with a punctuation character (no `/`, `*`, `$`, `?`, `#`, spaces)."""
    return isinstance(name, str) and _ROBOT_NAME.fullmatch(name) is not None


def validate_robot_name(name: str, what: str = "robot name") -> str:
    """Return `name` if it is a valid robot name, else raise UsageError naming `what`."""
    if not is_valid_robot_name(name):
        raise UsageError(
            f"{what} {name!r} cannot be used in a zenoh key",
            fix=f"use {ROBOT_NAME_RULE} (e.g. centipede_n8)",
        )
    return name


def data_key(robot: str, kind: str) -> str:
    """The key of one data stream, e.g. `robotctl/n8/cmd` (kind in robot_ctl.messages.KINDS)."""
    if kind not in KINDS:
        raise ValueError(f"unknown message kind {kind!r}; expected one of {', '.join(KINDS)}")
    return f"{ROOT}/{validate_robot_name(robot)}/{kind}"


def alive_key(robot: str) -> str:
    """The liveliness token key of a robot, `robotctl/<robot>/alive`."""
    return f"{ROOT}/{validate_robot_name(robot)}/{ALIVE}"


def info_key(robot: str) -> str:
    """The info queryable key of a robot, `robotctl/<robot>/info`."""
    return f"{ROOT}/{validate_robot_name(robot)}/{INFO}"


def _robot_chunk(robot: str | None) -> str:
    return "*" if robot is None else validate_robot_name(robot)


def data_pattern(robot: str | None = None) -> str:
    """Subscription pattern for every stream of one robot, or of all robots when None."""
    return f"{ROOT}/{_robot_chunk(robot)}/**"


def alive_pattern(robot: str | None = None) -> str:
    """Liveliness pattern for one robot, or all robots when None."""
    return f"{ROOT}/{_robot_chunk(robot)}/{ALIVE}"


def info_pattern(robot: str | None = None) -> str:
    """Query selector for the info of one robot, or all robots when None."""
    return f"{ROOT}/{_robot_chunk(robot)}/{INFO}"


def parse_key(key: str) -> tuple[str, str] | None:
    """Split `robotctl/<robot>/<leaf>` into (robot, leaf); the leaf may have one level more (a
    replayed `robotctl/<robot>/mocap/raw`: leaf `mocap/raw`). None for any other key."""
    parts = str(key).split("/")
    if not 3 <= len(parts) <= 4 or parts[0] != ROOT or not is_valid_robot_name(parts[1]):
        return None
    if not all(parts[2:]):
        return None
    return parts[1], "/".join(parts[2:])
