"""Frame plausibility rules (`robot_ctl.mocap.sanity`) on fixture frames and made-up streams."""

from __future__ import annotations

from natnet_fixtures import NATNET_FIXTURES

from robot_ctl.mocap.decoder import decode_packet
from robot_ctl.mocap.packets import NatNetVersion
from robot_ctl.mocap.sanity import (
    REORDER_WINDOW,
    FramePoint,
    FrameSanity,
    frame_point,
    implausible,
)

FIXTURES = NATNET_FIXTURES
MS = 1_000_000


def point(number: int, t_s: float | None, receive_ms: float, mid_s: float | None = None):
    return FramePoint(number, t_s, mid_s, round(receive_ms * MS))


def test_a_real_outage_is_a_gap_not_an_implausible_jump() -> None:
    # 60 s without frames at 360 FPS: numbers, timestamp and receive time all moved 60 s.
    assert implausible(point(21_601, 60.0, 60_000), point(1, 0.0, 0)) is None
    # The same number jump after 3 ms is a corrupt frame number.
    assert implausible(point(21_601, 0.003, 3), point(1, 0.0, 0)) == "frame_number_jump"


def test_a_receive_stall_within_the_tolerance_is_accepted() -> None:
    # The frame after a 1.5 s stall of the receiver was queued: its stamp is 1/360 s later.
    assert implausible(point(2, 1 / 360, 1500, 1 / 360), point(1, 0.0, 0, 0.0)) is None


def test_nan_and_backwards_stamps_are_refused_small_reordering_is_not() -> None:
    ref = point(100, 1.0, 1000)
    assert implausible(point(101, float("nan"), 1003), ref) == "timestamp_jump"
    assert implausible(point(101, -50.0, 1003), ref) == "timestamp_jump"
    assert implausible(point(101, 1.003, 1003, 1e12), point(100, 1.0, 1000, 1.0)) == (
        "exposure_stamp_jump"
    )
    assert implausible(point(100 - REORDER_WINDOW, 0.96, 1003), ref) is None
    assert implausible(point(99 - REORDER_WINDOW, 0.96, 1003), ref) == "frame_number_backwards"


def test_frames_without_timestamps_use_receive_time_natnet_2_5() -> None:
    raw = (FIXTURES / "optirx__frame-motive-1.5.0-001.bin").read_bytes()
    frame = decode_packet(raw, NatNetVersion(2, 5))
    first = frame_point(frame, 0, None)
    assert first.timestamp_s is None and first.mid_exposure_s is None
    sanity = FrameSanity()
    assert sanity.check(first) == (None, True)
    later = FramePoint(frame.frame_number + 4, None, None, 10 * MS)
    assert sanity.check(later) == (None, False)
    absurd = FramePoint(frame.frame_number + 1_000_000, None, None, 13 * MS)
    assert sanity.check(absurd) == ("frame_number_jump", False)
    assert sanity.reference == later


def test_real_v3_frame_stamps_are_read_in_seconds() -> None:
    raw = (FIXTURES / "python_natnet__mocapframe_packet_v3.bin").read_bytes()
    frame = decode_packet(raw, NatNetVersion(3, 0))
    p = frame_point(frame, 0, 3_312_787)  # the clock of the matching server-info fixture
    assert p.number == 162734
    assert abs(p.timestamp_s - 1356.1167) < 1e-3
    assert abs(p.mid_exposure_s - 1416497730518 / 3_312_787) < 1e-9


def test_a_late_frame_on_the_streams_frame_line_is_plausible_one_off_it_is_not() -> None:
    """A backlog: the receiver stalled 2.5 s, then read the held frames. Before, their stamps
    (1/360 s on) against 2.5 s of receive time were refused, and 8 in a row taken as a
    "stream restart"."""
    period = 1 / 360
    reference = point(1000, 1000 * period, 2778, 1000 * period)
    late = point(1001, 1001 * period, 2778 + 2500, 1001 * period)
    assert implausible(late, reference) == "timestamp_jump"  # without the period
    assert implausible(late, reference, period) is None
    # Off the line by a whole period, or stamps ahead of the receive clock: still refused.
    off = point(1001, 1002.2 * period, 2778 + 2500, 1002.2 * period)
    assert implausible(off, reference, period) == "timestamp_jump"
    mid_off = point(1001, 1001 * period, 2778 + 2500, 1003 * period)
    assert implausible(mid_off, reference, period) == "exposure_stamp_jump"
    ahead = point(1000 + 3600, 1000 * period + 10.0, 2778 + 3, 1000 * period + 10.0)
    assert implausible(ahead, reference, period) == "timestamp_jump"


def test_the_frame_period_is_learnt_from_accepted_frames_and_forgotten_at_a_restart() -> None:
    sanity = FrameSanity()
    for k in range(5):
        assert sanity.check(point(10 + k, k / 120, k * 8.3)) == (None, k == 0)
    assert sanity.period_s is not None and abs(sanity.period_s - 1 / 120) < 1e-12
    # The receiver stalls 3 s; the held frames come all at once: the same stream.
    for k in range(5, 400):
        assert sanity.check(point(10 + k, k / 120, 3000 + k * 0.01)) == (None, False), k
    assert sanity.resyncs == 0
    # A looped take (numbers and stamps start over) still resyncs, and its period is new.
    for k in range(8):
        _, new = sanity.check(point(1 + k, k / 240, 3010 + k * 4.2))
    assert new and sanity.resyncs == 1 and sanity.period_s is None


def test_live_frames_after_a_backlog_cut_short_by_a_full_buffer_fit_the_last_on_time_frame():
    """Audit 16: the receive buffer kept only the 8.3 s stall's first 500 frames; the live
    frames after them are 2500 numbers on. Against the newest (late) frame their stamps run ahead of
    the receive clock, and they once resynced as a "restart" (its jump no gap)."""
    period = 1 / 360
    sanity = FrameSanity()
    for k in range(1000):
        assert sanity.check(point(k, k * period, k * period * 1000 + 5, k * period)) == (
            None,
            k == 0,
        )
    released_ms = 4000 * period * 1000  # the stall lasted 3000 frames; 500 were kept
    for k in range(1000, 1500):
        late = point(k, k * period, released_ms + (k - 1000) * 0.01, k * period)
        assert sanity.check(late) == (None, False), k
    for k in range(4000, 4100):  # live again, 2500 frames after the last one kept
        live = point(k, k * period, k * period * 1000 + 5, k * period)
        assert sanity.check(live) == (None, False), k
    assert sanity.resyncs == 0


def test_forgetting_the_exposure_stamps_lets_a_new_clock_frequency_start_afresh() -> None:
    sanity = FrameSanity()  # a server clock 1000 s on
    assert sanity.check(point(1, 0.0, 0, 1000.0)) == (None, True)
    assert sanity.check(point(2, 1 / 360, 2.8, 1000 + 1 / 360)) == (None, False)
    # The same stamps read with a frequency 10x lower: 10x the seconds, a jump...
    assert sanity.check(point(3, 2 / 360, 5.6, 10_000 + 20 / 360)) == ("exposure_stamp_jump", False)
    sanity.forget_exposure_stamps()  # ...unless the stamps kept are forgotten
    assert sanity.check(point(3, 2 / 360, 5.6, 10_000 + 20 / 360)) == (None, False)
    assert sanity.check(point(4, 3 / 360, 8.3, 10_000 + 30 / 360)) == (None, False)
