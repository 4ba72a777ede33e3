"""The NatNet ingest against a unicast server that behaves as Motive does (real UDP, 127.0.0.1).

Motive sends a unicast client's frames to the address its NAT_CONNECT came from, from Motive's
own data port, and holds the client by the NAT_KEEPALIVEs from that address (NatNet SDK 4.x
PythonSample: the unicast data socket is never written to and frames arrive on the command
socket; libNatNet 4.4: one client socket for commands and frames; Motive drops a client without
keepalives after about 10 s with NAT_DISCONNECTBYTIMEOUT). The stub here does only that, so the
tests do not lean on the simulated server's own choices.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

from ports import free_udp_port
from waiting import wait_for

from robot_ctl.mocap.client import NatNetClient
from sim_backend.natnet_server import SimNatNetServer, encode_server_info

NAT_CONNECT, NAT_KEEPALIVE, NAT_DISCONNECTBYTIMEOUT = 0, 10, 11
FPS = 120.0


class MotiveStub:
    """A unicast NatNet server as Motive: commands on one socket, frames from another (its
    data port) to where each CONNECT came from, paced at FPS. Notes who sent what."""

    def __init__(self, frames_from_command_port: bool = False) -> None:
        self.frames_from_command_port = frames_from_command_port
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.bind(("127.0.0.1", 0))
        self.command.settimeout(0.05)
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.bind(("127.0.0.1", 0))
        self.encoder = SimNatNetServer(fps=FPS)  # its frame and server-info bytes only
        self.connects: list[tuple[tuple[str, int], int]] = []  # (source, receive ns)
        self.keepalive_sources: set[tuple[str, int]] = set()
        self.frames_sent = 0
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._commands, daemon=True),
            threading.Thread(target=self._frames, daemon=True),
        ]

    @property
    def command_port(self) -> int:
        return int(self.command.getsockname()[1])

    def __enter__(self) -> MotiveStub:
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self.command.close()
        self.data.close()

    def tell_timeout(self) -> int:
        """Send NAT_DISCONNECTBYTIMEOUT to the client, as Motive drops one; returns when (ns)."""
        client = self.connects[-1][0]
        self.command.sendto(struct.pack("<HH", NAT_DISCONNECTBYTIMEOUT, 0), client)
        return time.monotonic_ns()

    def _commands(self) -> None:
        info = encode_server_info(
            "Motive", (3, 1, 0, 0), (4, 1, 0, 0), 10_000_000, self.data.getsockname()[1]
        )
        while not self._stop.is_set():
            try:
                packet, source = self.command.recvfrom(65536)
            except TimeoutError:
                continue
            message_id = struct.unpack_from("<H", packet)[0]
            if message_id == NAT_CONNECT:
                self.connects.append((source, time.monotonic_ns()))
                self.command.sendto(info, source)
            elif message_id == NAT_KEEPALIVE:
                self.keepalive_sources.add(source)

    def _frames(self) -> None:
        period_ns = round(1e9 / FPS)
        start = time.monotonic_ns()
        k = 0
        while not self._stop.is_set():
            deadline = start + k * period_ns
            time.sleep(max(0.0, deadline - time.monotonic_ns()) / 1e9)
            if self.connects:
                now = time.monotonic_ns()
                packet = self.encoder.frame_packet(k + 1, deadline - 4_000_000, now)
                sender = self.command if self.frames_from_command_port else self.data
                sender.sendto(packet, self.connects[-1][0])
                self.frames_sent += 1
            k += 1


def test_the_ingest_takes_the_frames_motive_sends_where_its_connect_came_from() -> None:
    """Before: the CONNECT and keepalives went from a socket of their own, so Motive streamed
    there, and those frames (from Motive's data port, not its command port) were dropped as
    foreign: no frame at all, and the data port waited in vain."""
    frames: list[int] = []
    with MotiveStub() as motive:
        client = NatNetClient(
            "127.0.0.1",
            motive.command_port,
            free_udp_port(),
            on_frame=lambda frame, *_: frames.append(frame.frame_number),
            keepalive_interval_s=0.1,
        )
        with client:
            client.wait_for_server_info(2.0)
            assert wait_for(lambda: len(frames) >= 60, 3.0), client.stats
            data_address = client.data_address
            stats = client.stats
    connect_source = motive.connects[0][0]
    assert connect_source == data_address  # the socket the frames are taken on
    assert motive.keepalive_sources == {data_address}  # what holds the session with Motive
    assert stats.rejected == {} and stats.frame_gaps == 0
    assert frames == list(range(frames[0], frames[0] + len(frames)))


def test_frames_from_the_servers_command_port_are_kept_raw_too() -> None:
    """Which port Motive sends unicast frames from is not documented; frames from its command
    port were decoded but, taken for command traffic, never reached `/mocap/raw` (review23a)."""
    frames: list[int] = []
    raw: list[bytes] = []
    with MotiveStub(frames_from_command_port=True) as motive:
        client = NatNetClient(
            "127.0.0.1",
            motive.command_port,
            free_udp_port(),
            on_frame=lambda frame, *_: frames.append(frame.frame_number),
            on_datagram=lambda data, *_: raw.append(data),
        )
        with client:
            client.wait_for_server_info(2.0)
            assert wait_for(lambda: len(frames) >= 30, 3.0), client.stats
            stats = client.stats
    assert stats.rejected == {} and stats.frame_gaps == 0
    assert len(raw) >= len(frames) >= 30  # every frame kept as it came


def test_a_client_motive_dropped_connects_again_at_once() -> None:
    """NAT_DISCONNECTBYTIMEOUT (Motive dropped us: no keepalive for ~10 s, a stalled host)
    sends CONNECT again at once. Before: it was ignored; frames stopped until the 2 s silence
    rule connected again."""
    with MotiveStub() as motive:
        client = NatNetClient("127.0.0.1", motive.command_port, free_udp_port())
        with client:
            client.wait_for_server_info(2.0)
            time.sleep(0.2)
            told_ns = motive.tell_timeout()
            assert wait_for(lambda: len(motive.connects) == 2, 0.5), "no CONNECT within 0.5 s"
            stats = client.stats
    again_ns = motive.connects[1][1]
    assert again_ns - told_ns < 300_000_000
    assert motive.connects[1][0] == motive.connects[0][0]  # from the same socket
    assert stats.server_timeouts == 1
