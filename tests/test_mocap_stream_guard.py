"""Who may talk to the NatNet client, and which frames it believes (real UDP on 127.0.0.1 only).

A stray NAT_SERVERINFO, a foreign sender, a bit-flipped or replayed frame must be counted and
ignored, never change the session's version and clock or end up in a recording.
"""

from __future__ import annotations

import gc
import itertools
import os
import socket
import struct
import time
from collections.abc import Callable

import pytest
from natnet_fixtures import NATNET_FIXTURES, offline_client
from ports import free_udp_port

from robot_ctl.mocap.client import MocapError, NatNetClient
from robot_ctl.mocap.packets import FrameOfData, NatNetVersion
from sim_backend.natnet_server import LineMarkerSource, SimNatNetServer, encode_server_info

FIXTURES = NATNET_FIXTURES
SERVER_INFO_V3 = (FIXTURES / "python_natnet__serverinfo_packet_v3.bin").read_bytes()
FRAME_V3 = (FIXTURES / "python_natnet__mocapframe_packet_v3.bin").read_bytes()
# NatNet 4.1 frame tail: timecode, subframe, float64 timestamp, 3 × uint64 stamps, precision
# seconds and fraction, int16 params, int32 end tag = 54 bytes from the end of the datagram.
TIMESTAMP_FROM_END = 54 - 8
MID_EXPOSURE_FROM_END = 54 - 16


class ScriptedServer(SimNatNetServer):
    """The simulated Motive, with a server info that may lie and frames that may be altered.

    `claim`: the NatNet version its server info reports (default: the one it streams; the
    clock frequency it reports is SimNatNetServer's `reported_clock_hz`);
    `alter(k, packet)`: edits the datagram of the k-th frame sent (k from 0) in place.
    """

    def __init__(
        self,
        *,
        claim: tuple[int, int, int, int] | None = None,
        alter: Callable[[int, bytearray], None] | None = None,
        **options,
    ) -> None:
        super().__init__(LineMarkerSource(4), **options)
        self.claim = claim
        self.alter = alter

    def server_info_packet(self) -> bytes:
        return encode_server_info(
            self.app_name,
            (3, 1, 0, 0),
            self.claim or (*self.version, 0, 0),
            self.reported_clock_hz or self.clock.frequency_hz,
            self.data_port,
        )

    def frame_packet(self, frame_number: int, exposure_ns: int, transmit_ns: int) -> bytes:
        packet = bytearray(super().frame_packet(frame_number, exposure_ns, transmit_ns))
        if self.alter is not None:
            self.alter(frame_number - self.first_frame_number, packet)
        return bytes(packet)

    def send_from_server(self, packet: bytes) -> None:
        """Send `packet` to the client's data port from the server's own data socket."""
        sock = self._data_socket
        assert sock is not None
        sock.sendto(packet, (self.client_host, self.data_port))


class Frames:
    """Collects frames from the client's callback."""

    def __init__(self) -> None:
        self.frames: list[FrameOfData] = []
        self.received_ns: list[int] = []

    def __call__(self, frame: FrameOfData, raw: bytes, receive_ns: int, source) -> None:
        self.frames.append(frame)
        self.received_ns.append(receive_ns)

    @property
    def numbers(self) -> list[int]:
        return [f.frame_number for f in self.frames]


def run(server: ScriptedServer, seconds: float, during=None, **options):
    """Run `server` and a client for `seconds`; `during(client, server)` runs after connecting."""
    gc.collect()
    frames = Frames()
    with server:
        client = NatNetClient(
            "127.0.0.1", server.command_port, server.data_port, on_frame=frames, **options
        )
        with client:
            client.wait_for_server_info(2.0)
            if during is not None:
                during(client, server)
            time.sleep(seconds)
        stats = client.stats
    return client, stats, frames


# ---------------------------------------------------------------------------- finding 1


def test_stray_server_info_and_garbage_never_change_a_running_session() -> None:
    """The fixture's real NatNet 3.0 server info, sent mid-session from another socket to the
    data port and to the command socket, and random bytes: all dropped and counted."""

    def inject(client: NatNetClient, server: ScriptedServer) -> None:
        time.sleep(0.3)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stray:
            stray.sendto(SERVER_INFO_V3, client.data_address)
            stray.sendto(SERVER_INFO_V3, client.command_address)
            stray.sendto(os.urandom(279), client.data_address)
            stray.sendto(b"\x01\x00" + os.urandom(300), client.command_address)

    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port())
    client, stats, frames = run(server, 1.0, inject)
    assert client.natnet_version == NatNetVersion(4, 1)
    info = client.server_info
    assert info is not None and info.app_name == "robotctl-sim"
    assert info.natnet_version == (4, 1, 0, 0) and info.high_res_clock_frequency == 10_000_000
    assert client.clock.frequency_hz == 10_000_000
    assert stats.rejected == {"foreign_sender": 4}
    numbers = frames.numbers
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))) and len(numbers) > 300


def test_server_info_from_the_server_itself_mid_session_changes_nothing() -> None:
    """Server info on the data socket is refused; a different one on the command socket after
    connecting is refused; an identical repeat is harmless. Frames keep decoding."""
    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port())

    def inject(client: NatNetClient, server: ScriptedServer) -> None:
        time.sleep(0.2)
        server.send_from_server(SERVER_INFO_V3)  # from the data socket, to the data port
        # A different and an identical server info from the server's own command port:
        sock = server._command_socket
        assert sock is not None
        command = client.command_address
        assert command is not None
        sock.sendto(SERVER_INFO_V3, command)
        sock.sendto(server.server_info_packet(), command)

    client, stats, frames = run(server, 0.8, inject)
    assert client.natnet_version == NatNetVersion(4, 1)
    assert client.server_info is not None and client.server_info.data_port == server.data_port
    assert stats.rejected == {"server_info_on_data_socket": 1, "server_info_changed": 1}
    assert stats.server_info_repeats >= 1
    assert stats.frame_gaps == 0 and len(frames.frames) > 250


def test_a_server_that_switches_natnet_version_mid_session_is_followed() -> None:
    """Motive restarted with another bitstream version: its new server info was refused and
    every later frame too, as malformed (8.6 s of a session in /mocap/raw only, exit 0). Now a
    frame that does not decode makes the client ask for the server info at once; the frames
    decode in the new version only, which proves the new info: it is taken, and the frames
    held meanwhile are read again, so none is lost."""
    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port())

    def inject(client: NatNetClient, server: ScriptedServer) -> None:
        time.sleep(0.3)
        server.version = (3, 0)  # frames and server info from now on in NatNet 3.0

    client, stats, frames = run(server, 0.8, inject)
    versions = [f.version[:2] for f in frames.frames]
    assert versions[0] == (4, 1) and versions[-1] == (3, 0), versions
    switch = versions.index((3, 0))
    assert set(versions[switch:]) == {(3, 0)} and len(versions) - switch > 200
    assert client.natnet_version == NatNetVersion(3, 0)
    assert stats.server_info_changes == 1
    assert [info.natnet_version[:2] for _, info in client.server_info_history] == [(4, 1), (3, 0)]
    # The history's time splits /mocap/raw: the first datagram in the new version, held or not.
    assert client.server_info_history[1][0] == frames.received_ns[switch]
    numbers = frames.numbers
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), "a frame was lost"
    assert "malformed" not in stats.rejected, stats.rejected


def test_a_server_that_comes_back_in_a_version_robotctl_cannot_read_is_said_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Such a server info was held back silently; the frames then refused as malformed were
    the only sign, in the end-of-run counts."""
    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port())

    def inject(client: NatNetClient, server: ScriptedServer) -> None:
        time.sleep(0.2)
        server.claim = (9, 9, 0, 0)
        sock = server._command_socket
        assert sock is not None and client.command_address is not None
        for _ in range(3):  # as every re-CONNECT would bring it
            sock.sendto(server.server_info_packet(), client.command_address)

    with caplog.at_level("WARNING", logger="robot_ctl.mocap.client"):
        client, stats, _ = run(server, 0.5, inject)
    told = [r.getMessage() for r in caplog.records if "cannot use" in r.getMessage()]
    assert len(told) == 1 and "NatNet 9.9.0.0" in told[0], told
    assert client.natnet_version == NatNetVersion(4, 1) and stats.server_info_changes == 0


def test_an_unreadable_server_info_is_named_not_reported_as_missing() -> None:
    """A short NAT_SERVERINFO reply was reported as 'no NAT_SERVERINFO within 3 s' with a
    firewall hint, though the server had answered."""
    import threading

    fake = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake.bind(("127.0.0.1", 0))
    fake.settimeout(0.1)
    done = threading.Event()

    def answer() -> None:
        while not done.is_set():
            try:
                data, client = fake.recvfrom(2048)
            except TimeoutError:
                continue
            if data[:2] == b"\x00\x00":  # NAT_CONNECT
                fake.sendto(struct.pack("<HH", 1, 20) + b"Motive\0" + bytes(13), client)

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    try:
        client = NatNetClient("127.0.0.1", fake.getsockname()[1], free_udp_port())
        with client, pytest.raises(MocapError) as err:
            client.wait_for_server_info(1.0)
    finally:
        done.set()
        thread.join()
        fake.close()
    assert "answered with a NAT_SERVERINFO robotctl cannot read" in err.value.message
    assert "firewall" not in err.value.fix and "only Motive" in err.value.fix


def test_a_corrupt_clock_frequency_refuses_the_server() -> None:
    server = ScriptedServer(reported_clock_hz=4372271979617858085, command_port=0, data_port=0)
    with server:
        client = NatNetClient("127.0.0.1", server.command_port, free_udp_port())
        with client, pytest.raises(MocapError) as err:
            client.wait_for_server_info(2.0)
    assert "4372271979617858085 Hz" in err.value.message and err.value.fix
    assert client.server_info is None and client.natnet_version is None


# ---------------------------------------------------------------------------- finding 3


def _set_number(packet: bytearray, number: int) -> None:
    struct.pack_into("<i", packet, 4, number)


def _add_to_timestamp(packet: bytearray, seconds: float) -> None:
    at = len(packet) - TIMESTAMP_FROM_END
    (value,) = struct.unpack_from("<d", packet, at)
    struct.pack_into("<d", packet, at, value + seconds)


def _number(packet: bytearray) -> int:
    return struct.unpack_from("<i", packet, 4)[0]


def _flip_mid_exposure_high_byte(packet: bytearray) -> None:
    packet[len(packet) - MID_EXPOSURE_FROM_END + 7] = 0x40  # + 4.6e18 ticks


def _increasing(values: list) -> bool:
    return all(b > a for a, b in itertools.pairwise(values))


def _consecutive(numbers: list[int]) -> bool:
    return numbers == list(range(numbers[0], numbers[0] + len(numbers)))


def test_implausible_frame_numbers_and_stamps_are_refused_and_gaps_stay_meaningful() -> None:
    bad = {
        100: ("frame_number_jump", lambda p: _set_number(p, 1_000_000_000)),
        130: ("frame_number_jump", lambda p: _set_number(p, _number(p) + 4096)),
        160: ("timestamp_jump", lambda p: _add_to_timestamp(p, 1_998_446_027.0)),
        190: ("exposure_stamp_jump", _flip_mid_exposure_high_byte),
        220: ("frame_number_backwards", lambda p: _set_number(p, 3)),
        250: ("duplicate_frame", lambda p: _set_number(p, _number(p) - 1)),
    }

    def alter(k: int, packet: bytearray) -> None:
        if k in bad:
            bad[k][1](packet)

    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port(), alter=alter)
    _, stats, frames = run(server, 1.2)
    numbers = frames.numbers
    assert len(numbers) > 300
    assert max(numbers) < 1000, "a bit-flipped frame number was recorded"
    assert _increasing(numbers)
    expected: dict[str, int] = {}
    for reason, _ in bad.values():
        expected[reason] = expected.get(reason, 0) + 1
    assert stats.rejected == expected
    # The six altered frames are missing: 6 gaps of one frame each, nothing absurd.
    assert stats.frame_gaps == 6 and stats.gap_events == 6 and stats.resyncs == 0
    stamps = [f.timestamp for f in frames.frames]
    assert max(b - a for a, b in itertools.pairwise(stamps)) < 0.01
    mids = [f.stamp_camera_mid_exposure for f in frames.frames]
    assert max(b - a for a, b in itertools.pairwise(mids)) < 0.01 * 10_000_000


def test_old_frames_replayed_into_the_data_port_are_not_recorded() -> None:
    """Real NatNet 3.0 frames of another session (frame 162734, 1356 s), from a foreign socket
    and from the server's own source port, while the live NatNet 3.0 stream goes on."""

    def replay(client: NatNetClient, server: ScriptedServer) -> None:
        time.sleep(0.2)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stray:
            for _ in range(20):
                stray.sendto(FRAME_V3, client.data_address)
        for _ in range(20):
            server.send_from_server(FRAME_V3)
            time.sleep(0.001)

    server = ScriptedServer(
        fps=360, natnet_version="3.0", command_port=0, data_port=free_udp_port()
    )
    _, stats, frames = run(server, 0.6, replay)
    assert 162734 not in frames.numbers
    assert stats.rejected.pop("foreign_sender") == 20
    assert sum(stats.rejected.values()) == 20 and stats.resyncs == 0
    assert set(stats.rejected) <= {"timestamp_jump", "frame_number_jump", "duplicate_frame"}
    assert _consecutive(frames.numbers)


def test_a_restarted_frame_numbering_is_taken_after_a_short_run() -> None:
    """Motive looping a take in playback: numbers and timestamps start over. After
    RESYNC_FRAMES consistent frames the new numbering is the reference; no gap is counted, and
    the run's first RESYNC_FRAMES - 1 frames, held back meanwhile, are handed on too."""
    loop_at, back = 150, 140

    def alter(k: int, packet: bytearray) -> None:
        if k >= loop_at:
            _set_number(packet, struct.unpack_from("<i", packet, 4)[0] - back)
            _add_to_timestamp(packet, -back / 360)

    server = ScriptedServer(fps=360, command_port=0, data_port=free_udp_port(), alter=alter)
    _, stats, frames = run(server, 1.0)
    numbers = frames.numbers
    restart = numbers.index(loop_at) + 1  # frame k = loop_at - 1 has number loop_at
    assert _consecutive(numbers[:restart])
    assert numbers[restart] == loop_at + 1 - back  # the first frame after the loop: none lost
    assert _consecutive(numbers[restart:]) and len(numbers) - restart > 100
    assert stats.resyncs == 1 and stats.frame_gaps == 0
    assert stats.rejected == {}


@pytest.mark.parametrize("kept", [1500, 300])
def test_a_backlog_after_a_receive_stall_is_the_same_stream_not_a_restart(kept: int) -> None:
    """The receiver (or the network) stalls 4.2 s, then hands over the 1500 frames it held, in
    order. Before: the first eight failed the stamps-against-receive-time check and were taken
    back as a "stream restart" (`stream restarts 1` for a stream that never restarted). With a
    receive buffer that kept only the first 300, the live frames after them are a gap of 1200
    (audit 16: they resynced, and `frame gaps 0` hid the loss)."""
    from sim_backend.natnet_server import SimFrame, encode_frame

    hz, period_s, offset_s = 10_000_000, 1 / 360, 1000.0
    frames: list[int] = []
    client, server = offline_client(lambda f, *_: frames.append(f.frame_number), hz)

    def datagram(k: int) -> bytes:
        mid = round((offset_s + k * period_s) * hz)
        frame = SimFrame(
            frame_number=100 + k, timestamp_s=k * period_s, stamp_mid_exposure=mid,
            stamp_data_received=mid + 10_000, stamp_transmit=mid + 40_000,
        )  # fmt: skip
        return encode_frame(frame)

    def on_time_ns(k: int) -> int:
        return round((k * period_s + 0.005) * 1e9)

    held = range(1000, 1000 + 1500)  # 4.2 s of frames
    released_ns = on_time_ns(held.stop)
    for k in range(3500):
        if k in held and k >= held.start + kept:
            continue  # dropped: the receive buffer was full
        if k in held:
            receive_ns = released_ns + (k - held.start) * 10_000  # read as fast as it can
        else:
            receive_ns = on_time_ns(k) + (len(held) * 10_000 if k == held.stop else 0)
        client.process_datagram(datagram(k), server, receive_ns)
    stats = client.stats
    lost = range(100 + held.start + kept, 100 + held.stop)
    assert frames == [n for n in range(100, 3600) if n not in lost]
    assert stats.resyncs == 0 and stats.rejected == {} and stats.frame_gaps == len(lost), stats
