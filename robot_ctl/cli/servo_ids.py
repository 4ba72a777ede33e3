"""Servo id lists as the command line writes them: `1-18`, `1,2,5-9` (scan, sim bus)."""

from __future__ import annotations

from robot_ctl.errors import UsageError
from robot_ctl.hal.control_table import MAX_ID


def parse_id_ranges(text: str, flag: str = "--ids") -> list[int]:
    """Servo ids from `0-253` / `1,2,5-9` text, sorted and unique; UsageError naming `flag`.

    Every comma-separated part must be an id or a `low-high` range within 0..MAX_ID: an empty
    part (`1,,2`, a trailing comma) or a half range (`5-`) is refused, not skipped, since it is
    most often an id the user meant to type.
    """
    fix = f"write ids 0..{MAX_ID} as a list and/or ranges, e.g. {flag} 1-18 or {flag} 1,2,5-9"
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise UsageError(f"{flag} {text!r} has an empty entry (a doubled or end comma)", fix)
        low_text, dash, high_text = part.partition("-")
        try:
            low = int(low_text)
            high = int(high_text) if dash else low
        except ValueError:
            raise UsageError(f"{flag} {text!r}: {part!r} is not an id or a range", fix) from None
        if not 0 <= low <= high <= MAX_ID:
            raise UsageError(
                f"{flag} {text!r}: {part!r} is outside 0..{MAX_ID} or runs high to low", fix
            )
        ids.update(range(low, high + 1))
    return sorted(ids)
