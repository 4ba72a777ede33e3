"""Where the real NatNet captures are: `tests/fixtures/natnet`, copied byte for byte with their
README (origins, SHA-256 sums, licence notices), so that a clone's tests need nothing outside it."""

from __future__ import annotations

from pathlib import Path

NATNET_FIXTURES = Path(__file__).resolve().parent / "fixtures" / "natnet"


def offline_client(on_frame, frequency_hz: int = 10_000_000):
    """A NatNetClient fed by hand through `process_datagram` (no sockets, no thread), with a
    NatNet 4.1 server info of `frequency_hz` taken; returns it and the server's (ip, command
    port), the source to give each datagram."""
    from robot_ctl.mocap.client import NatNetClient
    from sim_backend.natnet_server import encode_server_info

    client = NatNetClient("127.0.0.1", 1510, 1511, on_frame=on_frame)
    server = ("127.0.0.1", 1510)
    info = encode_server_info("Motive", (3, 1, 0, 0), (4, 1, 0, 0), frequency_hz, 1511)
    client.process_datagram(info, server, 0, on_command_socket=True)
    return client, server
