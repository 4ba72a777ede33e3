"""Output directories named by a flag (`run --record`, `model sweep --out`), made up front."""

from __future__ import annotations

from pathlib import Path

from robot_ctl.errors import UsageError


def make_output_dir(directory: Path, flag: str) -> list[Path]:
    """Create `directory` (and its parents) for the output of `flag`, or raise a UsageError that
    names the flag and the directory: when it is an existing file or cannot be created. Returns
    the directories it created, deepest first (for a command cut short to remove)."""
    if directory.exists() and not directory.is_dir():
        raise UsageError(
            f"{flag} {directory} is a file, not a directory",
            f"pass {flag} a directory (it is created if missing)",
        )
    created: list[Path] = []
    missing = directory
    while not missing.exists() and missing != missing.parent:
        created.append(missing)
        missing = missing.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(
            f"{flag} {directory}: cannot create the directory ({err.strerror or err})",
            f"pass {flag} a writable directory (it is created if missing)",
        ) from None
    return created
