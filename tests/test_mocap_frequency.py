"""The server's clock frequency checked against its frames' stamps (real UDP on 127.0.0.1 only).

A NAT_SERVERINFO whose HighResClockFrequency is wrong once went unnoticed: the echo fit never
settled, frames were refused as stamp jumps and taken back as "stream restarts", and their times
were off by the same factor. The frames' own timestamps measure the rate (on Motive's capture
to 13 ppm), so the client times frames with the frequency they confirm or measure.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import struct
import subprocess
import sys
import threading
import time
from dataclasses import replace

import pytest
from mcap.reader import make_reader
from natnet_fixtures import NATNET_FIXTURES, offline_client
from pcapng_reader import read_udp_datagrams
from ports import free_udp_port

from robot_ctl.errors import ExitCode
from robot_ctl.mocap.client import NatNetClient
from robot_ctl.mocap.decoder import decode_packet
from robot_ctl.mocap.frequency import MIN_SPAN_S, TOLERANCE, FrequencyCheck
from robot_ctl.mocap.packets import FrameOfData, NatNetVersion
from sim_backend.natnet_server import SimFrame, SimNatNetServer, encode_frame, encode_server_info

MOTIVE_HZ = 3312787  # the capture's NAT_SERVERINFO
SIM_HZ = 10_000_000  # the simulated server's clock


def motive_frames() -> list[tuple[FrameOfData, int]]:
    """The capture's frames and the times (ns) the capturing client received them."""
    frames = []
    for datagram in read_udp_datagrams(NATNET_FIXTURES / "python_natnet__traffic.pcapng"):
        message = decode_packet(datagram.payload, NatNetVersion(3, 0))
        if isinstance(message, FrameOfData):
            frames.append((message, datagram.timestamp_ns))
    return frames


def verdict_of(check: FrequencyCheck, frames: list[tuple[FrameOfData, int]]):
    for frame, receive_ns in frames:
        verdict = check.add(frame.timestamp, frame.stamp_camera_mid_exposure, receive_ns)
        if verdict is not None:
            return verdict, frame
    raise AssertionError("no verdict from the frames")


def test_motive_frames_confirm_the_frequency_motive_reports() -> None:
    frames = motive_frames()
    verdict, last = verdict_of(FrequencyCheck(MOTIVE_HZ), frames)
    ppm = (verdict.measured_hz / MOTIVE_HZ - 1) * 1e6
    assert verdict.confirmed and abs(ppm) < 100, f"measured {verdict.measured_hz:.0f} Hz, {ppm} ppm"
    assert not verdict.refuted and verdict.used_hz == MOTIVE_HZ  # exact when confirmed
    took_s = last.timestamp - frames[0][0].timestamp
    assert MIN_SPAN_S <= took_s < MIN_SPAN_S + 0.02, took_s


@pytest.mark.parametrize("reported_hz", [1_000_000, round(MOTIVE_HZ * (1 + 3 * TOLERANCE))])
def test_a_misreported_frequency_is_refuted_and_measured(reported_hz: int) -> None:
    verdict, _ = verdict_of(FrequencyCheck(reported_hz), motive_frames())
    assert verdict.refuted and not verdict.confirmed
    assert abs(verdict.used_hz / MOTIVE_HZ - 1) < 1e-4, verdict
    # The capturing client's receive times (over a LAN) give the rate to well under 1 %.
    assert verdict.receive_hz is not None and abs(verdict.receive_hz / MOTIVE_HZ - 1) < 0.01


def test_a_server_clock_step_in_the_window_does_not_refute_a_right_frequency() -> None:
    """Audit 16: ticks that jump 50 ms 0.1 s into the window (timestamps do not) once gave
    14 MHz for a right 10 MHz, since every half-span pair straddled the step."""
    frames = motive_frames()
    start = frames[0][0].timestamp
    step = round(0.05 * MOTIVE_HZ)
    stepped = []
    for frame, receive_ns in frames:
        late = frame.timestamp - start > 0.1
        mid = frame.stamp_camera_mid_exposure + (step if late else 0)
        stepped.append((replace(frame, stamp_camera_mid_exposure=mid), receive_ns))
    verdict, _ = verdict_of(FrequencyCheck(MOTIVE_HZ), stepped)
    assert verdict.confirmed and verdict.used_hz == MOTIVE_HZ, verdict


def test_timestamps_of_a_take_played_at_half_speed_do_not_refute_the_frequency() -> None:
    """Motive playing a take back at 0.5x: the frame timestamps (take time) advance half as
    fast as the clock behind the stamps, which the receive times follow. The frequency is
    right; only the timestamps are not real time."""
    slow = [
        (replace(frame, timestamp=0.5 * frame.timestamp), receive_ns)
        for frame, receive_ns in motive_frames()
    ]
    verdict, _ = verdict_of(FrequencyCheck(MOTIVE_HZ), slow)
    assert not verdict.confirmed and not verdict.refuted
    assert verdict.measured_hz == pytest.approx(2 * MOTIVE_HZ, rel=1e-3)
    assert verdict.used_hz == MOTIVE_HZ


def test_frames_that_all_came_at_once_give_no_verdict_on_a_disagreement() -> None:
    """Receive times that back neither rate (a burst) cannot tell a wrong frequency from
    timestamps that are not real time: no verdict; the frames are collected anew."""
    check = FrequencyCheck(1_000_000)
    for frame, _ in motive_frames():
        assert check.add(frame.timestamp, frame.stamp_camera_mid_exposure, 0) is None
    assert check.verdict is None


def test_a_few_corrupt_stamps_do_not_move_the_measure() -> None:
    check = FrequencyCheck(MOTIVE_HZ)
    for k, (frame, receive_ns) in enumerate(motive_frames()):
        mid = frame.stamp_camera_mid_exposure
        assert mid is not None
        if k % 7 == 3:
            mid += 10**12 if k % 2 else -(10**9)  # bit flips high and low
        verdict = check.add(frame.timestamp, mid, receive_ns)
        if verdict is not None:
            break
    assert verdict is not None and verdict.confirmed, verdict


def test_restarted_streams_keep_the_verdict_and_the_user_is_told_once() -> None:
    """Review 16: each restarted stream (a take looping in playback) got a new check whose
    verdict was None until its frames measured the clock again: a recording that ended then
    said "unchecked", and each loop's refutation was told again."""
    from robot_ctl.mocap.ingest import MocapIngest, MocapTarget
    from robot_ctl.mocap.watch import StreamWatch

    ingest = MocapIngest(MocapTarget("127.0.0.1"))
    client, server = ingest.client, ("127.0.0.1", 1510)
    info = encode_server_info("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 1_000_000, 1511)
    client.process_datagram(info, server, 0, on_command_socket=True)
    said: list[str] = []
    watch = StreamWatch(ingest, said.append)
    received_ns = 0
    for loop, frames in enumerate((360, 360, 360, 29)):  # the take loops; the last is cut short
        for k in range(frames):
            received_ns += round(1e9 / 360)
            datagram = frame_datagram(k, k / 360)  # numbers and stamps start over each loop
            client.process_datagram(datagram, server, received_ns)
        watch.poll()
        verdict = client.frequency_verdict
        assert verdict is not None and verdict.refuted and not client.frequency_pending, loop
    assert client.stats.resyncs == 3
    assert sum("reports a clock frequency of 1000000 Hz" in text for text in said) == 1, said
    assert abs(client.clock.frequency_hz / SIM_HZ - 1) < 1e-4


def test_frames_without_stamps_give_no_verdict() -> None:
    check = FrequencyCheck(MOTIVE_HZ)
    for k in range(2000):
        assert check.add(k / 360, None, k) is None
        assert check.add(None, k * 9202, k) is None
    assert check.verdict is None


class Timed:
    """Each frame's mid-exposure time as the ingest takes it (on the receive thread)."""

    def __init__(self) -> None:
        self.client: NatNetClient | None = None
        self.items: list[tuple[int, int, str, bool]] = []  # number, t_ns, method, verdict yet
        self.lock = threading.Lock()

    def __call__(self, frame: FrameOfData, raw: bytes, receive_ns: int, source) -> None:
        assert self.client is not None
        t_ns, method = self.client.clock.mid_exposure_ns(frame, receive_ns)
        checked = self.client.frequency_verdict is not None
        with self.lock:
            self.items.append((frame.frame_number, t_ns, method, checked))


@pytest.mark.parametrize("reported_hz", [1_000_000, 100_000_000, SIM_HZ])
def test_the_client_times_frames_right_whatever_frequency_the_server_reports(
    reported_hz: int,
) -> None:
    """Before: 1 MHz reported for a 10 MHz clock gave echo fits of one sample, frames refused
    as exposure stamp jumps and taken back as restarts, and times 36 ms off; 100 MHz gave
    times compressed tenfold."""
    timed = Timed()
    with SimNatNetServer(
        fps=360, command_port=0, data_port=free_udp_port(), reported_clock_hz=reported_hz
    ) as server:
        client = NatNetClient(
            "127.0.0.1", server.command_port, server.data_port, on_frame=timed,
            echo_interval_s=0.1,
        )  # fmt: skip
        timed.client = client
        with client:
            client.wait_for_server_info(2.0)
            time.sleep(1.5)
            stats, verdict = client.stats, client.frequency_verdict
        with timed.lock:
            items = list(timed.items)
        errors_ms = [
            abs(t_ns - server.exposure_ns(number)) / 1e6
            for number, t_ns, _, checked in items
            if checked
        ]
    assert verdict is not None and verdict.reported_hz == reported_hz
    assert verdict.refuted == (reported_hz != SIM_HZ)
    assert (verdict.receive_hz is not None) == verdict.refuted  # only asked when needed
    assert abs(verdict.used_hz / SIM_HZ - 1) < 1e-4, verdict
    assert stats.rejected == {} and stats.resyncs == 0 and stats.frame_gaps == 0, stats
    assert client.clock.frequency_hz == verdict.used_hz
    assert len(errors_ms) > 300
    assert statistics.median(errors_ms) < 2 and max(errors_ms) < 20, (
        f"median {statistics.median(errors_ms):.2f} ms, max {max(errors_ms):.2f} ms"
    )
    methods = {method for _, _, method, checked in items if checked}
    assert methods == {"echo"}, methods


def test_mocap_record_says_the_server_misreports_its_clock_and_times_frames_right(
    tmp_path,
) -> None:
    out = tmp_path / "misreported.mcap"
    data_port = free_udp_port()
    with SimNatNetServer(
        fps=360, command_port=0, data_port=data_port, reported_clock_hz=1_000_000
    ) as server:
        proc = subprocess.run(
            [
                sys.executable, "-m", "robot_ctl.cli", "mocap", "record", "--server",
                "127.0.0.1", "--command-port", str(server.command_port), "--data-port",
                str(data_port), "--out", str(out), "--duration", "2",
            ],
            capture_output=True, text=True, timeout=30,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        with open(out, "rb") as f:
            reader = make_reader(f)
            times = [
                (json.loads(m.data)["frame_number"], m.log_time)
                for _, channel, m in reader.iter_messages()
                if channel.topic == "/mocap"
            ]
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
        errors_ms = [abs(t - server.exposure_ns(n)) / 1e6 for n, t in times]
    assert proc.returncode == ExitCode.OK, proc.stderr
    assert proc.stderr.count("reports a clock frequency of 1000000 Hz") == 1, proc.stderr
    advance = re.search(r"stamps advance (\d+) ticks per second", proc.stderr)
    assert advance and abs(int(advance[1]) / SIM_HZ - 1) < 1e-4, proc.stderr
    assert "measured from the frames (the server said 1000000)" in proc.stdout, proc.stdout
    assert "stream restarts" not in proc.stdout and "rejected packets 0" in proc.stdout
    stats = json.loads(meta["natnet_clock"]["stats"])
    assert stats["clock_frequency"]["refuted"] is True
    assert abs(stats["clock_frequency"]["used_hz"] / SIM_HZ - 1) < 1e-4
    estimate = json.loads(meta["natnet_clock"]["estimate"])
    assert abs(estimate["skew"]) < 1e-3, estimate
    # Every frame from the first on: the stream's first frames were held back until the
    # frames had measured the frequency, then timed with it.
    assert len(times) > 600
    assert statistics.median(errors_ms) < 2 and max(errors_ms) < 20, max(errors_ms)


def frame_datagram(k: int, timestamp_s: float, hz: int = SIM_HZ) -> bytes:
    """Frame 100 + k of a 360 FPS stream, exposed at k/360 s, with the given timestamp."""
    mid = round((1000.0 + k / 360) * hz)
    return encode_frame(
        SimFrame(100 + k, timestamp_s=timestamp_s, stamp_mid_exposure=mid,
                 stamp_data_received=mid + 10_000, stamp_transmit=mid + 40_000)
    )  # fmt: skip


def test_frames_wait_for_the_check_at_most_a_second_and_none_is_lost() -> None:
    """Timestamps that never advance give no verdict: the held frames go on after 1 s."""
    delivered: list[int] = []
    client, server = offline_client(lambda f, *_: delivered.append(f.frame_number), SIM_HZ)
    for k in range(540):
        client.process_datagram(frame_datagram(k, 5.0), server, round(k / 360 * 1e9))
        if k == 350:
            assert delivered == [] and client.frequency_pending
    assert delivered == list(range(100, 640)) and client.frequency_pending


class HandServer(SimNatNetServer):
    """The simulated Motive answering commands, sending only the frames the test sends."""

    def _start_stream(self) -> None:
        pass

    def send(self, datagram: bytes) -> None:
        assert self._data_socket is not None
        self._data_socket.sendto(datagram, (self.client_host, self.data_port))


def hand_client(server: HandServer, delivered: list[int]) -> NatNetClient:
    """A client of `server` that appends each frame number handed on to `delivered`."""
    return NatNetClient(
        "127.0.0.1", server.command_port, server.data_port, echo_interval_s=0,
        on_frame=lambda f, *_: delivered.append(f.frame_number),
    )  # fmt: skip


def test_frames_held_for_the_check_are_handed_on_when_the_client_stops() -> None:
    delivered: list[int] = []
    with HandServer(command_port=0, data_port=free_udp_port()) as server:
        client = hand_client(server, delivered)
        client.start()
        try:
            client.wait_for_server_info(2.0)
            for k in range(20):  # 55 ms of a stream: too short for a verdict
                server.send(frame_datagram(k, k / 360))
            deadline = time.monotonic() + 2.0
            while client.stats.frames < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert client.stats.frames == 20 and delivered == []
        finally:
            client.stop()
    assert delivered == list(range(100, 120))


def test_held_frames_go_on_after_a_second_when_the_stream_stops_in_its_first_frames() -> None:
    """Audit 16: held frames once waited for the next frame. A stream that stopped in its
    first 0.25 s kept them until the end: no silence warning, a false "none was usable"."""
    delivered: list[int] = []
    with HandServer(command_port=0, data_port=free_udp_port()) as server:
        client = hand_client(server, delivered)
        with client:
            client.wait_for_server_info(2.0)
            for k in range(20):
                server.send(frame_datagram(k, k / 360))
            time.sleep(0.5)
            assert delivered == []
            deadline = time.monotonic() + 2.0
            while not delivered and time.monotonic() < deadline:
                time.sleep(0.01)
            waited_s = time.monotonic() - deadline + 2.0 + 0.5
            assert delivered == list(range(100, 120)), delivered
    assert waited_s < 1.5, waited_s


class FrozenTimestampServer(SimNatNetServer):
    """The simulated Motive with a frame timestamp that never advances (NatNet 4.1 layout:
    the float64 timestamp sits 46 bytes from the end of a frame)."""

    def frame_packet(self, frame_number: int, exposure_ns: int, transmit_ns: int) -> bytes:
        packet = bytearray(super().frame_packet(frame_number, exposure_ns, transmit_ns))
        struct.pack_into("<d", packet, len(packet) - 46, 5.0)
        return bytes(packet)


def test_mocap_record_says_when_the_frames_never_checked_the_clock_frequency(tmp_path) -> None:
    """Audit 16: with timestamps that never advance there is no verdict, so the stamp checks
    leave the mid-exposure stamp out for the whole recording: the last line says so."""
    data_port = free_udp_port()
    with FrozenTimestampServer(fps=360, command_port=0, data_port=data_port) as server:
        proc = subprocess.run(
            [
                sys.executable, "-m", "robot_ctl.cli", "mocap", "record", "--server",
                "127.0.0.1", "--command-port", str(server.command_port), "--data-port",
                str(data_port), "--out", str(tmp_path / "frozen.mcap"), "--duration", "1.5",
            ],
            capture_output=True, text=True, timeout=30,
        )  # fmt: skip
    assert proc.returncode == ExitCode.OK, proc.stderr
    assert "clock frequency unchecked (the frames' timestamps never measured it)" in proc.stdout
    assert "rejected packets 0" in proc.stdout, proc.stdout


def test_a_restarted_stream_that_confirms_the_reported_frequency_brings_the_clock_back() -> None:
    """The server's first stream ran its stamps at 10 MHz against the 1 MHz it reports, the
    next one (restarted) at the 1 MHz: the clock must follow the frames back to it."""
    client, server = offline_client(lambda *_: None, 1_000_000)
    received_ns = 0
    for hz in (SIM_HZ, 1_000_000):
        for k in range(200):
            received_ns += round(1e9 / 360)
            client.process_datagram(frame_datagram(k, k / 360, hz), server, received_ns)
        verdict = client.frequency_verdict
        assert verdict is not None and verdict.refuted == (hz == SIM_HZ), verdict
        assert client.clock.frequency_hz == pytest.approx(hz, rel=1e-4)
    assert client.stats.resyncs == 1
