"""A poll run on a thread of its own beside the caller's work."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def polled(poll: Callable[[], object], period_s: float, name: str) -> Iterator[None]:
    """Call `poll()` every `period_s` seconds on a thread named `name` while the block runs
    (a poll may wait, e.g. a LinkWatch's on a TCP connect, which must not delay the caller)."""
    done = threading.Event()

    def loop() -> None:
        while not done.wait(period_s):
            poll()

    thread = threading.Thread(target=loop, name=name, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
