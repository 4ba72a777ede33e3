"""Child Python processes that run this very `robot_ctl`, whatever their working directory.

`python -m MODULE` puts the working directory first on `sys.path`: started from another checkout
(or any directory holding a `robot_ctl/`), a child would import that code while its parent runs
this one. Children are started with `-P` (no such entry) and this package's root first on
PYTHONPATH instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import robot_ctl


def python_command(*args: str) -> list[str]:
    """The command line of a child interpreter (`args` as after `python`, e.g. "-m", "x")."""
    return [sys.executable, "-P", *args]


def same_code_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """`env` (default: this process's environment) with this `robot_ctl`'s root first on
    PYTHONPATH, for a child started with `python_command`."""
    out = dict(os.environ if env is None else env)
    root = str(Path(robot_ctl.__file__).resolve().parent.parent)
    rest = [p for p in out.get("PYTHONPATH", "").split(os.pathsep) if p and p != root]
    out["PYTHONPATH"] = os.pathsep.join([root, *rest])
    return out
