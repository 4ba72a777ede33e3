"""Polling for the tests: wait until a condition holds or a timeout passes."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(condition: Callable[[], object], timeout_s: float = 5.0) -> bool:
    """True as soon as `condition()` is truthy (polled every 10 ms), else its value once more
    at the timeout (s)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return bool(condition())
