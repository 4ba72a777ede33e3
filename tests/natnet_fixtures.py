"""Where the real NatNet captures are: `tests/fixtures/natnet`, copied byte for byte with their
README (origins, SHA-256 sums, licence notices), so that a clone's tests need nothing outside it."""

from __future__ import annotations

from pathlib import Path

NATNET_FIXTURES = Path(__file__).resolve().parent / "fixtures" / "natnet"
