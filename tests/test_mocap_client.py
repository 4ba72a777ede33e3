"""The NatNet client against the simulated Motive on 127.0.0.1 (unicast only)."""

from __future__ import annotations

import gc
import itertools
import socket
import struct
import threading
import time

import pytest
from ports import free_udp_port
from waiting import wait_for

from robot_ctl.errors import UsageError
from robot_ctl.mocap import client as client_module
from robot_ctl.mocap.client import MocapError, NatNetClient
from robot_ctl.mocap.packets import FrameOfData, NatNetVersion
from sim_backend.natnet_server import LineMarkerSource, ServerClock, SimNatNetServer


class Recorder:
    """Collects (frame number, receive ns, frame) from the client's callback."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, int, FrameOfData]] = []
        self.sources: set[tuple[str, int]] = set()
        self.raw_ok = True

    def __call__(
        self, frame: FrameOfData, raw: bytes, receive_ns: int, source: tuple[str, int]
    ) -> None:
        self.frames.append((frame.frame_number, receive_ns, frame))
        self.sources.add(source)
        self.raw_ok &= struct.unpack_from("<i", raw, 4)[0] == frame.frame_number


def run_pair(
    seconds: float,
    *,
    version: str = "4.1",
    fps: float = 360.0,
    clock: ServerClock | None = None,
    on_frame=None,
    between=None,
    **client_options,
):
    gc.collect()  # garbage of earlier tests would make a mid-run full collection stall the stream
    data_port = free_udp_port()
    server = SimNatNetServer(
        LineMarkerSource(8),
        fps=fps,
        natnet_version=version,
        command_port=0,
        data_port=data_port,
        clock=clock,
    )
    recorder = on_frame or Recorder()
    with server:
        client = NatNetClient(
            "127.0.0.1", server.command_port, data_port, on_frame=recorder, **client_options
        )
        with client:
            client.wait_for_server_info(2.0)
            if between is not None:
                between(client, server)
            time.sleep(seconds)
        stats = client.stats
    return server, client, stats, recorder


def test_connect_gives_server_info_and_model_definitions() -> None:
    def check(client: NatNetClient, server: SimNatNetServer) -> None:
        info = client.server_info
        assert info is not None
        assert info.app_name == "robotctl-sim" and info.natnet_version == (4, 1, 0, 0)
        assert info.high_res_clock_frequency == server.clock.frequency_hz
        assert wait_for(lambda: client.model_definitions is not None, 2.0)
        defs = client.model_definitions
        assert [b.name for b in defs.rigid_bodies] == [f"module_{i}" for i in range(1, 9)]

    server, client, stats, recorder = run_pair(0.3, between=check)
    assert client.natnet_version == NatNetVersion(4, 1)
    assert stats.connects_sent == 1 and stats.modeldef_requests == 1
    assert server.stats.connects == 1
    assert recorder.frames and recorder.raw_ok
    frame = recorder.frames[-1][2]
    assert len(frame.labeled_markers) == 8 and len(frame.rigid_bodies) == 8
    (source,) = recorder.sources
    assert source[0] == "127.0.0.1"


def assert_no_gaps(stats, recorder: Recorder, seconds: float, fps: float) -> None:
    numbers = [n for n, _, _ in recorder.frames]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    assert stats.frame_gaps == 0 and stats.out_of_order == 0 and stats.rejected_total == 0
    # A frame that beats NAT_SERVERINFO is counted, not decoded (Motive streams before we connect).
    assert stats.frames_without_version <= 3
    assert len(numbers) == pytest.approx(seconds * fps, rel=0.05)


def test_360_fps_for_3_seconds_without_a_gap() -> None:
    """Numbering and count only: how many frames went out late is a matter of the host (a CI
    host once stalled a quarter of them by up to 24 ms); the slow 10 s test below bounds it."""
    _, _, stats, recorder = run_pair(3.0)
    assert_no_gaps(stats, recorder, 3.0, 360.0)


def test_natnet_3_0_mode_streams_without_a_gap() -> None:
    _, client, stats, recorder = run_pair(1.0, version="3.0")
    assert client.natnet_version == NatNetVersion(3, 0)
    assert_no_gaps(stats, recorder, 1.0, 360.0)
    frame = recorder.frames[-1][2]
    assert frame.precision_timestamp_secs is None and frame.stamp_transmit is not None


@pytest.mark.slow
def test_360_fps_for_10_seconds_without_a_gap() -> None:
    server, _, stats, recorder = run_pair(10.0)
    assert_no_gaps(stats, recorder, 10.0, 360.0)
    # Late frames catch up (none skipped, checked above): a stall of the shared machine makes a
    # burst of them late (288 ms once under load), a server that cannot keep up makes all late.
    late, sent = server.stats.late_frames, server.stats.frames_sent
    assert late < 0.1 * sent, (
        f"{late} of {sent} frames sent over a period late "
        f"(max {server.stats.max_lateness_ns / 1e6:.0f} ms)"
    )


def test_echoes_recover_a_known_clock_offset_and_skew() -> None:
    clock = ServerClock(frequency_hz=10_000_000, offset_s=4321.5, skew=400e-6)
    server, client, stats, recorder = run_pair(
        2.5, clock=clock, echo_interval_s=0.01, echo_burst=0, fps=120.0
    )
    estimate = client.clock.estimate
    assert estimate is not None
    # The fit's skew leans to the crystal prior (SKEW_PRIOR) as far as the echoes' bands allow:
    # over 2.5 s with loopback RTTs that is tens of ppm (358 ppm once on a CI host). The truth
    # must lie within what the fit says it knows, and that must tell 400 ppm from none.
    error = abs(estimate.skew - 400e-6)
    assert error <= estimate.skew_uncertainty, (
        f"skew {estimate.skew * 1e6:.1f} ppm, ±{estimate.skew_uncertainty * 1e6:.1f} ppm stated"
    )
    assert estimate.skew - estimate.skew_uncertainty > 0, (
        f"skew {estimate.skew * 1e6:.1f} ±{estimate.skew_uncertainty * 1e6:.1f} ppm"
    )
    assert stats.echoes_received >= 100 and stats.echoes_unmatched == 0
    now_ns = time.monotonic_ns()  # the offset, checked where it matters: now
    assert abs(estimate.server_ticks(now_ns) - clock.ticks(now_ns)) < 500e-6 * clock.frequency_hz
    assert len(client.clock.samples) == stats.echoes_received
    # Mid-exposure of each frame on the controller clock against the server's truth.
    errors_us = []
    for number, receive_ns, frame in recorder.frames[-60:]:
        mid_ns, method = client.clock.mid_exposure_ns(frame, receive_ns)
        assert method == "echo"
        errors_us.append((mid_ns - server.exposure_ns(number)) / 1e3)
    assert max(abs(e) for e in errors_us) < 500


def test_echoes_come_every_quarter_second_after_the_burst_then_every_second(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The skew is told over a lever arm of seconds: after the burst (20 ms apart) echoes come
    every 0.25 s for ECHO_EARLY_S (shortened here), then every `echo_interval_s` (1 s)."""
    monkeypatch.setattr(client_module, "ECHO_EARLY_S", 0.9, raising=False)
    _, client, stats, _ = run_pair(2.6)
    sends = [s.client_send_ns for s in client.clock.samples]
    gaps_s = [(b - a) / 1e9 for a, b in itertools.pairwise(sends)]
    assert stats.echoes_unmatched == 0 and len(gaps_s) >= 15, gaps_s
    assert gaps_s[:10] == pytest.approx([0.02] * 10, abs=0.015), gaps_s  # the burst: 11 echoes
    assert gaps_s[10:14] == pytest.approx([0.25] * 4, abs=0.1), gaps_s  # 0.9 s at 0.25 s
    assert gaps_s[14:] == pytest.approx([1.0] * len(gaps_s[14:]), abs=0.1), gaps_s


def test_model_changed_bit_triggers_a_new_model_definition_request() -> None:
    def change(client: NatNetClient, server: SimNatNetServer) -> None:
        assert wait_for(lambda: client.model_definitions is not None, 2.0)
        time.sleep(0.1)
        server.set_models_changed()

    server, _, stats, _ = run_pair(0.4, between=change, modeldef_retry_s=0.05)
    assert stats.modeldef_requests == 2
    assert server.stats.modeldef_requests == 2


def test_keepalives_are_sent_in_unicast() -> None:
    server, _, stats, _ = run_pair(0.35, keepalive_interval_s=0.1)
    assert stats.keepalives_sent >= 3
    assert server.stats.keepalives >= stats.keepalives_sent - 1  # the last may be in flight


def test_garbage_and_failing_callbacks_never_stop_the_receive_loop() -> None:
    calls = []

    def failing(frame, raw, receive_ns, source) -> None:
        calls.append(frame.frame_number)
        if len(calls) % 2:
            raise RuntimeError("callback bug")

    def inject(client: NatNetClient, server: SimNatNetServer) -> None:
        # From the server's own data socket: the client takes data only from the source of the
        # frames once one came, and the stream may have begun (a CI run counted these as
        # foreign_sender when the first frame beat them).
        bad = server._data_socket
        assert bad is not None
        target = client.data_address
        bad.sendto(b"\x07", target)  # short header
        bad.sendto(struct.pack("<HH", 7, 100) + b"\0" * 10, target)  # truncated
        bad.sendto(struct.pack("<HH", 7, 2) + b"\0" * 10, target)  # oversized
        bad.sendto(struct.pack("<HHiii", 7, 12, 1, 0x7FFFFFFF, 0), target)  # huge count
        bad.sendto(struct.pack("<HH", 999, 0), target)  # unknown message
        bad.sendto(b"\xff" * 65000, target)  # declares 65535 bytes: truncated

    _, _, stats, _ = run_pair(0.5, on_frame=failing, between=inject)
    assert stats.rejected == {
        "short_header": 1,
        "truncated": 2,
        "oversized": 1,
        "malformed": 1,
        "unknown_message": 1,
    }
    assert stats.callback_errors == (len(calls) + 1) // 2
    assert stats.frames == len(calls) > 100


def test_no_server_gives_a_clear_error() -> None:
    client = NatNetClient("127.0.0.1", free_udp_port(), free_udp_port(), connect_retry_s=0.05)
    with client, pytest.raises(MocapError) as err:
        client.wait_for_server_info(0.3)
    assert "no NAT_SERVERINFO from 127.0.0.1" in err.value.message
    assert err.value.fix
    assert client.stats.connects_sent >= 3


def test_a_busy_data_port_gives_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        client = NatNetClient("127.0.0.1", 1510, taken.getsockname()[1])
        with pytest.raises(MocapError) as err:
            client.start()
    assert "data port" in err.value.message


def test_frames_before_server_info_are_counted_not_decoded() -> None:
    data_port = free_udp_port()
    server = SimNatNetServer(command_port=0, data_port=data_port, stream_on_connect=False)
    server.add_client("127.0.0.1", data_port)  # a listener: it cannot CONNECT
    done = threading.Event()
    with server:
        # No command channel and no version: frames cannot be decoded, and are counted.
        client = NatNetClient(
            "127.0.0.1", server.command_port, data_port, use_command_channel=False
        )
        with client:
            deadline = time.monotonic() + 2.0
            while client.stats.frames_without_version < 20 and time.monotonic() < deadline:
                done.wait(0.02)
            stats = client.stats
    assert stats.frames_without_version >= 20 and stats.frames == 0 and stats.rejected_total == 0


class SlowToAnswer(SimNatNetServer):
    """A server already streaming (multicast, or Motive before our CONNECT) whose server info
    takes 0.3 s to come."""

    def server_info_packet(self) -> bytes:
        time.sleep(0.3)
        return super().server_info_packet()


def test_frames_before_server_info_are_read_once_it_comes() -> None:
    """Frames that beat NAT_SERVERINFO reached only /mocap/raw (1-5 at every start, and every
    frame of the first moments when the stream was already running)."""
    data_port = free_udp_port()
    server = SlowToAnswer(command_port=0, data_port=data_port, stream_on_connect=False)
    recorder = Recorder()
    with server:
        client = NatNetClient("127.0.0.1", server.command_port, data_port, on_frame=recorder)
        with client:
            client.wait_for_server_info(2.0)
            time.sleep(0.3)
            stats = client.stats
    numbers = [n for n, _, _ in recorder.frames]
    assert len(numbers) > 150 and numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    before = [n for n, t, _ in recorder.frames if t < client._server_info_ns]
    assert len(before) > 50, "the frames of the first 0.3 s were not read again"
    assert stats.frames_without_version == 0 and stats.rejected_total == 0


@pytest.mark.parametrize(
    ("options", "text"),
    [
        ({"command_port": 0}, "command port 0"),
        ({"data_port": 70000}, "data port 70000"),
        ({"multicast_group": "10.0.0.1"}, "not an IPv4 multicast address"),
        ({"local_ip": "eth0"}, "local IP 'eth0'"),
    ],
)
def test_bad_arguments_name_the_value_and_the_fix(options: dict, text: str) -> None:
    with pytest.raises(UsageError) as err:
        NatNetClient("127.0.0.1", **options)
    assert text in err.value.message and err.value.fix


class UnreadableModels(SimNatNetServer):
    """A server whose NAT_MODELDEF does not decode (a layout robotctl does not know)."""

    def model_definitions_packet(self) -> bytes:
        return struct.pack("<HHi", 5, 4, 1 << 30)  # a count of a billion definitions


def test_model_definitions_that_do_not_decode_are_asked_for_three_times_not_forever(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """review25G: a MODELDEF in a layout we cannot read was asked for again every retry for the
    whole session, its rejections climbing as if the network were corrupt; review25H: once
    given up on, frames saying the models changed asked (and warned) again."""
    server = UnreadableModels(LineMarkerSource(4), command_port=0, data_port=free_udp_port())
    with server, caplog.at_level("WARNING"):
        client = NatNetClient(
            "127.0.0.1", server.command_port, free_udp_port(), modeldef_retry_s=0.05
        )
        with client:
            client.wait_for_server_info(2.0)
            time.sleep(0.4)  # the three tries, then the give-up
            assert client.stats.modeldef_requests == client_module.MODELDEF_UNREADABLE_TRIES
            for _ in range(3):  # Motive flags a frame after an asset was edited, say
                server.set_models_changed()
                time.sleep(0.15)
    assert client.stats.modeldef_requests == client_module.MODELDEF_UNREADABLE_TRIES
    assert client.model_definitions is None
    warnings = [r for r in caplog.records if "model definitions do not decode" in r.getMessage()]
    assert len(warnings) == 1, [r.getMessage()[:120] for r in warnings]
