"""Plausibility of a frame's number and stamps against the stream it arrives in.

A datagram can decode cleanly and still be nonsense: a bit flip in the frame number or in a
stamp, a stray packet, an old capture replayed into the data port. `FrameSanity.check` compares
each frame with the last accepted one that came on time (its number, Motive timestamp in s,
mid-exposure stamp in server ticks, and the controller receive time in ns), and when that fails
with the newest accepted one:

- a number already accepted within the last `REORDER_WINDOW` frames is a duplicate; a number a
  little lower (within `REORDER_WINDOW`) that was not seen yet is a late, reordered frame and
  accepted; far lower is refused;
- a higher number must fit the time that passed: at most `MAX_FPS` frames per second of the
  frame's own timestamp (or, without one, of receive time plus `STALL_TOLERANCE_S`);
- a timestamp or mid-exposure stamp must advance like the receive clock, within
  `STALL_TOLERANCE_S` (the longest receive stall that is still taken as normal), unless it
  advanced less, by just the frames its number says at the stream's frame period
  (`FrameSanity.period_s`, learnt from the accepted frames): a backlog that a stalled receiver
  or network delivered late is the same stream, not a new one; and a frame that fits the last
  frame that came on time fits too (the live frames after a backlog that lost its newest
  frames to a full receive buffer: a gap, not a restart).

A refused frame is not lost for good when the stream really restarted (Motive restarted, a take
looped in playback): once `RESYNC_FRAMES` refused frames in a row are plausible successors of each
other, with no accepted frame in between, the newest becomes the new reference (a "resync");
`run_length` says how many refused frames the current run holds, so that a caller can keep them
and hand them on when the run resyncs (nothing of a restarted stream is lost). A lone corrupt
frame, or a replay interleaved with the live stream, never builds such a run.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, replace

from robot_ctl.mocap.packets import FrameOfData

MAX_FPS = 2000.0  # above any OptiTrack camera rate (high-speed modes included)
SLACK_FRAMES = 8  # allowed on top of MAX_FPS × elapsed (float32 timestamps are coarse)
REORDER_WINDOW = 16  # frames a reordered datagram may lag behind the newest one
STALL_TOLERANCE_S = 2.0  # stamp advance vs receive-time advance may differ by this much
RESYNC_FRAMES = 8  # consistent refused frames in a row that start a new reference
MAX_PERIOD_S = 1.0  # a longer "frame period" is an outage between two frames, not a rate


@dataclass(frozen=True, slots=True)
class FramePoint:
    """What the checks use of one frame: number, timestamp (s), mid-exposure (s), receive ns."""

    number: int
    timestamp_s: float | None
    mid_exposure_s: float | None
    receive_ns: int


def frame_point(
    frame: FrameOfData, receive_ns: int, clock_frequency_hz: float | None
) -> FramePoint:
    """The frame's number, timestamp (s) and mid-exposure stamp (s, when the frequency is known)."""
    mid = frame.stamp_camera_mid_exposure
    mid_s = mid / clock_frequency_hz if mid is not None and clock_frequency_hz else None
    return FramePoint(frame.frame_number, frame.timestamp, mid_s, receive_ns)


def implausible(
    point: FramePoint, reference: FramePoint, period_s: float | None = None
) -> str | None:
    """Why `point` cannot follow `reference` in one stream (a reason key), or None if it can.

    `period_s`: the stream's frame period (s), when known: a frame whose stamps advanced less
    than the receive clock, by its frame numbers at that period, came late and is plausible.
    """
    dn = point.number - reference.number
    if dn == 0:
        return "duplicate_frame"
    if dn < -REORDER_WINDOW:
        return "frame_number_backwards"
    elapsed_s = max(0.0, (point.receive_ns - reference.receive_ns) / 1e9)
    for now, before, reason in (
        (point.timestamp_s, reference.timestamp_s, "timestamp_jump"),
        (point.mid_exposure_s, reference.mid_exposure_s, "exposure_stamp_jump"),
    ):
        if now is None or before is None:
            continue
        advance_s = now - before
        late = advance_s < elapsed_s and _on_frame_line(advance_s, dn, period_s)
        if not abs(advance_s - elapsed_s) <= STALL_TOLERANCE_S and not late:  # refuses NaN too
            return reason
        if dn > 0 and dn > MAX_FPS * max(advance_s, 0.0) + SLACK_FRAMES:
            return "frame_number_jump"
    if dn > MAX_FPS * (elapsed_s + STALL_TOLERANCE_S) + SLACK_FRAMES:
        return "frame_number_jump"
    return None


def _on_frame_line(advance_s: float, frames: int, period_s: float | None) -> bool:
    """Whether a stamp advance of `advance_s` is `frames` frame periods, within half a period."""
    if period_s is None:
        return False
    return abs(advance_s - frames * period_s) <= 0.5 * period_s


class FrameSanity:
    """Accepts or refuses frames one by one (see the module docstring); not thread-safe."""

    def __init__(self) -> None:
        self.reference: FramePoint | None = None
        self.period_s: float | None = None  # the stream's frame period, from accepted frames
        self._on_time: FramePoint | None = None  # the newest frame accepted without lateness
        self.resyncs = 0
        self._candidate: FramePoint | None = None
        self._run = 0
        self._recent: deque[int] = deque(maxlen=2 * REORDER_WINDOW + 1)
        self._run_numbers: list[int] = []

    @property
    def run_length(self) -> int:
        """Refused frames in the current run of plausible successors (0 when there is none).

        After a refused frame, 1 means it starts a new run (an earlier run was broken off).
        """
        return self._run

    def check(self, point: FramePoint) -> tuple[str | None, bool]:
        """(reason the frame is refused or None, True when it starts a new reference).

        An accepted frame with a higher number becomes the reference; a reordered one does not.
        """
        reference = self.reference
        if reference is None:
            self._accept(point)
            return None, True
        on_time = self._on_time or reference
        reason = implausible(point, on_time)
        if reason is None:
            if point.number > on_time.number:
                self._on_time = point
        elif on_time is not reference:
            reason = implausible(point, reference)  # fits the newest frame, itself late
        if reason is not None:
            reason = implausible(point, reference, self.period_s)  # late, on the frame line
        if reason is None and point.number in self._recent:
            reason = "duplicate_frame"  # an older frame again (a duplicated datagram)
        if reason is None:
            self._recent.append(point.number)
            if point.number > reference.number:
                self._learn_period(point, reference)
                self.reference = point
            self._candidate, self._run = None, 0
            self._run_numbers = []
            return None, False
        candidate = self._candidate
        if candidate is not None and point.number > candidate.number:
            follows = implausible(point, candidate) is None
        else:
            follows = False
        self._run = self._run + 1 if follows else 1
        self._candidate = point
        if self._run >= RESYNC_FRAMES:
            self.resyncs += 1
            earlier = self._run_numbers  # the run's refused frames, all numbered below point
            self._accept(point)
            self._recent.extendleft(reversed(earlier))
            self._candidate, self._run = None, 0
            self._run_numbers = []
            return None, True
        self._run_numbers = [*self._run_numbers, point.number] if follows else [point.number]
        return reason, False

    def forget_exposure_stamps(self) -> None:
        """Compare mid-exposure stamps afresh from the next frame on: the clock frequency that
        converts them to seconds changed (the ones kept were converted with the old one)."""
        self.reference, self._on_time, self._candidate = (
            None if p is None else replace(p, mid_exposure_s=None)
            for p in (self.reference, self._on_time, self._candidate)
        )

    def _learn_period(self, point: FramePoint, reference: FramePoint) -> None:
        """The frame period (s) from the timestamps of two accepted frames of one stream."""
        if point.timestamp_s is None or reference.timestamp_s is None:
            return
        period = (point.timestamp_s - reference.timestamp_s) / (point.number - reference.number)
        if 1.0 / MAX_FPS <= period <= MAX_PERIOD_S:
            self.period_s = period

    def _accept(self, point: FramePoint) -> None:
        """Make `point` the reference of a new (or the first) stream."""
        self.period_s = None
        self.reference = self._on_time = point
        self._recent.clear()
        self._recent.append(point.number)
