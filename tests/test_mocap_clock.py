"""Clock alignment: offset and skew from echo round trips, mid-exposure on the controller clock."""

from __future__ import annotations

import itertools
import random
import statistics

import pytest
from natnet_fixtures import NATNET_FIXTURES
from pcapng_reader import read_udp_datagrams

from robot_ctl.mocap.clock import ClockSync
from robot_ctl.mocap.decoder import decode_packet
from robot_ctl.mocap.packets import EchoRequest, EchoResponse, FrameOfData, NatNetVersion

FIXTURES = NATNET_FIXTURES
FREQUENCY = 3_312_787  # Hz, as Motive 2.1 reported it
START_NS = 5_000_000_000_000  # controller monotonic time of the first simulated echo


def server_ticks(controller_ns: float, offset_s: float, skew: float) -> int:
    return round(((1 + skew) * controller_ns / 1e9 + offset_s) * FREQUENCY)


def simulate_echoes(
    sync: ClockSync, offset_s: float, skew: float, n: int, seed: int, spacing_ns: int = 20_000_000
) -> None:
    """Round trips with asymmetric, heavy-tailed one-way delays (as on a busy network)."""
    rng = random.Random(seed)
    t = START_NS
    for _ in range(n):
        t += spacing_ns
        out = 40_000 + rng.expovariate(1 / 200_000)  # ns
        back = 40_000 + rng.expovariate(1 / 800_000)
        stamp = server_ticks(t + out, offset_s, skew)
        sync.add_echo(t, stamp, round(t + out + back))


def test_offset_and_skew_are_recovered_from_noisy_round_trips() -> None:
    sync = ClockSync(FREQUENCY)
    offset_s, skew = 123_456.789, 150e-6
    simulate_echoes(sync, offset_s, skew, n=600, seed=1)  # 12 s of echoes
    estimate = sync.estimate
    assert estimate is not None
    assert estimate.skew == pytest.approx(skew, abs=5e-6)
    # Mapping back: a server reading at a known controller time lands within the best RTT.
    for seconds in (1, 6, 11):
        truth_ns = START_NS + seconds * 10**9
        error_ns = sync.controller_ns(server_ticks(truth_ns, offset_s, skew)) - truth_ns
        assert abs(error_ns) < 150_000
    # offset_s is the server time at controller time 0, START_NS / 1e9 s before the window.
    assert estimate.offset_s == pytest.approx(offset_s, abs=START_NS / 1e9 * 5e-6)


def test_lowest_rtt_samples_beat_the_average() -> None:
    """The naive mean over all round trips is biased by the slow return path; the fit is not."""
    sync = ClockSync(FREQUENCY)
    offset_s, skew = 10.0, 0.0
    simulate_echoes(sync, offset_s, skew, n=400, seed=2)
    naive = statistics.mean(
        s.midpoint_ns - ((s.server_ticks / FREQUENCY - offset_s) * 1e9) for s in sync.samples
    )
    middle_ns = START_NS + 4 * 10**9
    fitted_error_ns = sync.controller_ns(server_ticks(middle_ns, offset_s, skew)) - middle_ns
    assert abs(naive) > 200_000  # the asymmetric delays bias the mean by ~300 µs
    assert abs(fitted_error_ns) < abs(naive) / 3


def test_every_echo_is_recorded_even_the_unusable_ones() -> None:
    sync = ClockSync(FREQUENCY, max_rtt_s=0.001)
    sync.add_echo(1_000_000_000, 5_000_000, 1_000_100_000)  # 100 µs: used
    sync.add_echo(2_000_000_000, 8_000_000, 2_050_000_000)  # 50 ms: recorded, not used
    sync.add_echo(3_000_000_000, 9_000_000, 2_999_000_000)  # negative RTT: recorded, not used
    assert len(sync.samples) == 3
    assert sync.samples_rejected == 2
    assert sync.estimate is not None and sync.estimate.samples_used == 1
    assert sync.samples[1].to_message()["rtt_ns"] == 50_000_000


def test_the_echo_record_is_bounded_and_counts_what_it_dropped() -> None:
    sync = ClockSync(FREQUENCY, max_recorded=5)
    for i in range(8):
        sync.add_echo(i * 10**9, i * FREQUENCY, i * 10**9 + 1000)
    assert len(sync.samples) == 5 and sync.samples_dropped == 3
    assert sync.samples[0].client_send_ns == 3 * 10**9


def test_one_echo_gives_an_offset_at_the_nominal_rate() -> None:
    sync = ClockSync(FREQUENCY)
    sync.add_echo(10**9, server_ticks(10**9 + 50_000, 7.0, 0.0), 10**9 + 100_000)
    estimate = sync.estimate
    assert estimate is not None and estimate.skew == 0.0
    assert estimate.offset_s == pytest.approx(7.0, abs=1e-6)


def test_without_frequency_there_is_no_estimate_until_serverinfo() -> None:
    sync = ClockSync()
    sync.add_echo(10**9, 33_000_000, 10**9 + 100_000)
    assert sync.estimate is None and sync.ticks_to_seconds(1000) is None
    sync.set_frequency(FREQUENCY)
    assert sync.estimate is not None
    with pytest.raises(ValueError):
        sync.set_frequency(0)


def test_a_better_echo_moves_the_frame_times_gradually_not_in_a_step() -> None:
    """Echoes of 8 ms RTT on a loaded host put the fit 4 ms off; when a fast echo came the
    frame times stepped by 4 ms, and `info` counted a mocap time gap that was not there."""
    sync = ClockSync(FREQUENCY)
    offset_s = 42.0  # server time = controller time + 42 s
    period_ns = 10**9 / 360
    t = START_NS
    for k in range(4):  # slow echoes: out 7.9 ms, back 0.1 ms: midpoint 3.9 ms late
        send = t + k * 250_000_000
        sync.add_echo(send, server_ticks(send + 7_900_000, offset_s, 0.0), send + 8_000_000)
    fast_at = START_NS + 1_100_000_000
    times = []
    for i in range(1080):  # 3 s of frames, each mapped as it arrives
        exposed = START_NS + 1_000_000_000 + i * period_ns
        echo_at = fast_at + round((exposed - fast_at) / 250e6) * 250_000_000
        if exposed >= fast_at - period_ns / 2 and abs(exposed - echo_at) < period_ns / 2:
            # 50 µs echoes from here on, every 0.25 s: the truth
            sync.add_echo(echo_at, server_ticks(echo_at + 25_000, offset_s, 0.0), echo_at + 50_000)
        times.append(sync.controller_ns(server_ticks(exposed, offset_s, 0.0)) - exposed)
    errors_ms = [e / 1e6 for e in times]
    assert errors_ms[0] < -3.5, "the slow echoes put the fit about 4 ms early"
    steps = [abs(b - a) for a, b in itertools.pairwise(errors_ms)]
    # 1 % slew, plus the new fit's own skew while its echoes span only a second.
    assert max(steps) < 0.02 * period_ns / 1e6, max(steps)
    assert abs(errors_ms[-1]) < 0.05, errors_ms[-1]  # slewed in (4 ms at 1 % take 0.4 s)
    # A server clock that jumped is no slow error: it is followed at once (two echoes agree).
    jump_at = fast_at + 2_600_000_000
    for k in range(2):
        send = jump_at + k * 100_000_000
        sync.add_echo(send, server_ticks(send + 25_000, offset_s + 60.0, 0.0), send + 50_000)
    later = jump_at + 200_000_000
    error_ns = sync.controller_ns(server_ticks(later, offset_s + 60.0, 0.0)) - later
    assert abs(error_ns) < 100_000 and sync.clock_jumps == 1


def test_a_refit_does_not_step_frames_that_arrive_after_it_but_were_exposed_before() -> None:
    """The simulated Motive (and a loaded one) sends each frame ~100 ms after its exposure, so
    the frames mapped right after a refit were exposed before the refit's join: the slew,
    shrinking backwards in time too, gave them almost all of the step (0.5-1.2 ms intervals
    off at every echo, once a false time gap; audit18_mocap 1)."""
    sync = ClockSync(FREQUENCY)
    offset_s = 42.0
    period_ns = 10**9 / 360
    latency_ns = 100_000_000
    for k in range(4):  # slow echoes: the fit ends up about 3.9 ms early
        send = START_NS + k * 250_000_000
        sync.add_echo(send, server_ticks(send + 7_900_000, offset_s, 0.0), send + 8_000_000)
    fast_echoes = [START_NS + 1_500_000_000 + k * 250_000_000 for k in range(8)]
    errors_ns = []
    for i in range(900):  # 2.5 s of frames, mapped in arrival order among the echoes
        exposed = START_NS + 1_000_000_000 + i * period_ns
        arrival = exposed + latency_ns
        while fast_echoes and fast_echoes[0] <= arrival:
            at = fast_echoes.pop(0)
            sync.add_echo(at, server_ticks(at + 25_000, offset_s, 0.0), at + 50_000)
        stamp = server_ticks(round(exposed), offset_s, 0.0)
        frame = FrameOfData(NatNetVersion(3, 0), i, stamp_camera_mid_exposure=stamp)
        mapped, method = sync.mid_exposure_ns(frame, round(arrival))
        assert method == "echo"
        errors_ns.append(mapped - exposed)
    steps = [abs(b - a) for a, b in itertools.pairwise(errors_ns)]
    assert max(steps) < 0.02 * period_ns, f"largest step {max(steps) / 1e3:.0f} µs"
    assert abs(errors_ns[-1]) < 1_000_000, "and the slew is under way"


def frame_with_stamps(mid: int | None, transmit: int | None) -> FrameOfData:
    return FrameOfData(
        NatNetVersion(3, 0), 1, stamp_camera_mid_exposure=mid, stamp_transmit=transmit
    )


def test_mid_exposure_falls_back_to_motive_latency_then_to_receive_time() -> None:
    sync = ClockSync()
    frame = frame_with_stamps(1_000_000, 1_000_000 + FREQUENCY // 200)  # 5 ms inside Motive
    assert sync.mid_exposure_ns(frame, 10**12) == (10**12, "receive")
    sync.set_frequency(FREQUENCY)
    assert sync.ticks_to_seconds(FREQUENCY * 3) == 3.0
    t, method = sync.mid_exposure_ns(frame, 10**12)
    assert method == "latency" and 10**12 - t == pytest.approx(5_000_000, abs=1000)
    assert sync.mid_exposure_ns(frame_with_stamps(None, None), 10**12) == (10**12, "receive")


def test_a_frame_sent_late_keeps_the_echo_mapping_and_a_jumped_clock_does_not() -> None:
    """A starved sender sent frames 2.3 s after their exposure: they were once timed by their
    arrival (2.3 s late), which cut the trial's cycles at the wrong places."""
    sync = ClockSync(FREQUENCY)
    for k in range(4):  # server clock = controller clock + 5 s
        t = 10**9 * (k + 1)
        sync.add_echo(t, (t + 5 * 10**9) * FREQUENCY // 10**9, t + 100_000)
    estimate = sync.estimate
    assert estimate is not None
    received = 20 * 10**9
    exposed = received - 2_300_000_000
    ticks = (exposed + 5 * 10**9) * FREQUENCY // 10**9
    sent_ticks = (received - 1_000_000 + 5 * 10**9) * FREQUENCY // 10**9
    t, method = sync.mid_exposure_ns(frame_with_stamps(ticks, sent_ticks), received)
    assert method == "echo" and t == pytest.approx(exposed, abs=100_000)  # the echo RTT
    # The same exposure stamp with a transmit stamp as old: the fit is of another clock.
    t, method = sync.mid_exposure_ns(frame_with_stamps(ticks, ticks + FREQUENCY // 200), received)
    assert method == "latency" and received - t == pytest.approx(5_000_000, abs=1000)


def test_a_backlog_that_arrived_late_keeps_the_echo_mapping_a_restarted_server_does_not() -> None:
    """A receiver or network that stalls 2.5 s then delivers the held frames: their exposure and
    transmit stamps are both 2.5 s old, so they were timed by their arrival, up to 2.5 s late,
    and `info` counted tens of thousands of false drops from the shuffled numbering."""
    sync = ClockSync(FREQUENCY)
    offset_ns = 5 * 10**9  # server clock = controller clock + 5 s
    for k in range(4):
        t = 10**9 * (k + 1)
        sync.add_echo(t, (t + offset_ns) * FREQUENCY // 10**9, t + 100_000)

    def frame(number: int, exposed_ns: int) -> FrameOfData:
        mid = (exposed_ns + offset_ns) * FREQUENCY // 10**9
        return FrameOfData(
            NatNetVersion(4, 1),
            number,
            stamp_camera_mid_exposure=mid,
            stamp_transmit=mid + FREQUENCY // 200,
        )

    period = 10**9 / 360
    start = 20 * 10**9
    for k in range(-10, 1):  # on time up to frame 1000
        exposed = start + round(k * period)
        assert sync.mid_exposure_ns(frame(1000 + k, exposed), exposed + 6_000_000)[1] == "echo"
    # The stall ends 2.5 s later: first a live frame, then the 899 held ones, oldest first.
    released = start + 2_500_000_000
    live = start + round(900 * period)
    assert sync.mid_exposure_ns(frame(1900, live), released)[1] == "echo"
    for k in range(1, 900):
        exposed = start + round(k * period)
        t, method = sync.mid_exposure_ns(frame(1000 + k, exposed), released + k * 10_000)
        assert method == "echo" and t == pytest.approx(exposed, abs=100_000), k
    # Motive restarted: new numbering, a new clock near zero. Not the old fit's frames.
    restarted = FrameOfData(
        NatNetVersion(4, 1), 3, stamp_camera_mid_exposure=FREQUENCY, stamp_transmit=FREQUENCY + 5
    )
    assert sync.mid_exposure_ns(restarted, released + 10**10)[1] == "latency"
    # A higher number whose stamps do not advance at a frame period: another clock as well.
    odd = frame(5000, start - 60 * 10**9)
    assert sync.mid_exposure_ns(odd, released + 10**10)[1] == "latency"


def test_real_capture_echoes_align_the_frames_causally() -> None:
    """In the Motive capture, every frame must reach the client after Motive transmitted it."""
    version = NatNetVersion(3, 0)
    sync = ClockSync(FREQUENCY)
    sent: dict[int, int] = {}
    frames: list[tuple[FrameOfData, int]] = []
    for datagram in read_udp_datagrams(FIXTURES / "python_natnet__traffic.pcapng"):
        message = decode_packet(datagram.payload, version)
        if isinstance(message, EchoRequest):
            sent[message.client_stamp] = datagram.timestamp_ns
        elif isinstance(message, EchoResponse):
            sync.add_echo(sent[message.client_stamp], message.server_ticks, datagram.timestamp_ns)
        elif isinstance(message, FrameOfData):
            frames.append((message, datagram.timestamp_ns))
    estimate = sync.estimate
    assert estimate is not None and estimate.samples_used == 9
    assert abs(estimate.skew) < 200e-6  # two PC clocks: tens of ppm
    transit_ms = []
    for frame, received_ns in frames:
        mid_ns, method = sync.mid_exposure_ns(frame, received_ns)
        assert method == "echo"
        transmit_ns = estimate.controller_ns(frame.stamp_transmit)
        slack_ns = estimate.uncertainty_ns
        assert mid_ns < transmit_ns <= received_ns + slack_ns
        transit_ms.append((received_ns - transmit_ns) / 1e6)
    assert 0 < statistics.median(transit_ms) < 3  # a LAN hop, not seconds
