"""Free ports on 127.0.0.1 for the tests' servers and sessions."""

from __future__ import annotations

import socket

_HANDED_OUT: set[tuple[int, int]] = set()


def _free(kind: int) -> int:
    """A port of socket type `kind` free on 127.0.0.1 now and not handed out before in this
    process: the kernel may give a just-probed port again before its first taker binds it (a
    monitor meant to find nothing once connected to the router that had its port)."""
    while True:
        with socket.socket(socket.AF_INET, kind) as probe:
            probe.bind(("127.0.0.1", 0))
            port = int(probe.getsockname()[1])
        if (kind, port) not in _HANDED_OUT:
            _HANDED_OUT.add((kind, port))
            return port


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    return _free(socket.SOCK_STREAM)


def free_udp_port() -> int:
    """A free UDP port on 127.0.0.1."""
    return _free(socket.SOCK_DGRAM)
