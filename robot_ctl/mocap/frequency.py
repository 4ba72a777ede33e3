"""Does the server's HighResClockFrequency match the stamps of its own frames?

NAT_SERVERINFO gives the rate (ticks/s) of the clock behind every frame's mid-exposure stamp
and every echo. A frame also carries Motive's timestamp (s, from the camera frame count), so the
frames themselves measure that rate: on Motive's own capture in ../shared/fixtures the two agree
to 13 ppm. A frequency that does not match (corrupt server info, a second server answering the
commands) would make the echo fit, the frame times and the stamp checks all wrong, so the
client times frames only with a frequency the frames confirmed (`FrequencyCheck`).

Timestamps that do not run in real time (a take played back at another speed) would also
disagree with the frequency, while the frequency is right: so a disagreement refutes the
frequency only when the frames' receive times side with the timestamps (the ticks advance at
the timestamps' rate on the controller's clock too). Receive times are noisier (network, host
scheduling), which is why they only arbitrate.

Each rate is the median of the slopes between frames an eighth of the collected frames apart
(in timestamp order): long enough baselines make the jitter small, and a step of the server
clock, or a few corrupt stamps, touch too few of the pairs to move the median. When the receive
times back neither rate (a stall or a burst in the window), there is no verdict yet: the frames
are collected anew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import median

MIN_SPAN_S = 0.25  # timestamp span of the frames the rate is measured over
MIN_FRAMES = 8
MAX_POINTS = 4096  # above MIN_SPAN_S at any camera rate up to 10000 FPS
TOLERANCE = 2e-3  # relative; real clocks agree to ~1e-4 (the fixture: 1.3e-5)
RECEIVE_TOLERANCE = 0.05  # relative; how near the receive rate must be to the rate it backs
PAIR_GAP_FRACTION = 8  # pairs are len(frames) // 8 frames apart


@dataclass(frozen=True, slots=True)
class FrequencyVerdict:
    """The server's reported clock frequency and the rates its frames show (Hz): ticks per
    second of their timestamps, and ticks per second of their receive times (None when not
    needed: the timestamps confirmed the reported frequency)."""

    reported_hz: float
    measured_hz: float
    receive_hz: float | None

    @property
    def confirmed(self) -> bool:
        """True when the timestamps' rate agrees with the reported one within TOLERANCE."""
        return abs(self.measured_hz / self.reported_hz - 1.0) <= TOLERANCE

    @property
    def refuted(self) -> bool:
        """True when the reported frequency is wrong: the timestamps disagree with it and the
        receive times side with the timestamps."""
        if self.confirmed or self.receive_hz is None:
            return False
        return abs(math.log(self.receive_hz / self.measured_hz)) < abs(
            math.log(self.receive_hz / self.reported_hz)
        )

    @property
    def used_hz(self) -> float:
        """The frequency to time frames with: the measured one when the reported one is
        refuted, else the reported one (exact when confirmed; when neither, the timestamps do
        not run in real time and the receive times back the reported frequency)."""
        return self.measured_hz if self.refuted else self.reported_hz

    def to_message(self) -> dict[str, float | bool | None]:
        """The verdict as a JSON-ready dict."""
        receive = round(self.receive_hz, 1) if self.receive_hz is not None else None
        return {
            "reported_hz": self.reported_hz,
            "measured_hz": round(self.measured_hz, 1),
            "receive_hz": receive,
            "used_hz": round(self.used_hz, 1),
            "confirmed": self.confirmed,
            "refuted": self.refuted,
        }


class FrequencyCheck:
    """Collects (timestamp s, mid-exposure ticks, receive ns) of one stream's frames until they
    measure the clock rate; `verdict` is None until then (a restarted stream, which numbers and
    stamps anew, gets a new check)."""

    def __init__(self, reported_hz: float) -> None:
        if not reported_hz > 0:
            raise ValueError(f"the reported frequency must be > 0 Hz, got {reported_hz}")
        self.reported_hz = float(reported_hz)
        self.verdict: FrequencyVerdict | None = None
        self._points: list[tuple[float, int, int]] = []
        self._first_s = self._last_s = 0.0  # earliest and latest timestamp in _points

    def add(
        self, timestamp_s: float | None, mid_ticks: int | None, receive_ns: int
    ) -> FrequencyVerdict | None:
        """Take one accepted frame's stamps and receive time (monotonic ns); returns the verdict
        when this frame completes it (None before, and after: it is given once)."""
        if self.verdict is not None or timestamp_s is None or mid_ticks is None:
            return None
        if not math.isfinite(timestamp_s):
            return None
        points = self._points
        if len(points) >= MAX_POINTS:  # stamps that never spanned MIN_SPAN_S: start over
            points.clear()
        points.append((timestamp_s, mid_ticks, receive_ns))
        self._first_s = timestamp_s if len(points) == 1 else min(self._first_s, timestamp_s)
        self._last_s = timestamp_s if len(points) == 1 else max(self._last_s, timestamp_s)
        if len(points) < MIN_FRAMES or self._last_s - self._first_s < MIN_SPAN_S:
            return None
        ordered = sorted(points)
        gap = max(1, len(ordered) // PAIR_GAP_FRACTION)
        pairs = list(zip(ordered, ordered[gap:], strict=False))
        by_timestamp = [
            (late[1] - early[1]) / (late[0] - early[0])
            for early, late in pairs
            if late[0] > early[0]
        ]
        measured = median(by_timestamp) if by_timestamp else 0.0
        verdict = FrequencyVerdict(self.reported_hz, measured, None) if measured > 0 else None
        if verdict is not None and not verdict.confirmed:
            by_receive = [
                (late[1] - early[1]) * 1e9 / (late[2] - early[2])
                for early, late in pairs
                if late[2] > early[2]
            ]
            receive = median(by_receive) if by_receive else 0.0
            backs = [
                rate for rate in (measured, self.reported_hz)
                if receive > 0 and abs(receive / rate - 1.0) <= RECEIVE_TOLERANCE
            ]  # fmt: skip
            verdict = FrequencyVerdict(self.reported_hz, measured, receive) if backs else None
        points.clear()  # a verdict is given once; without one the frames are collected anew
        self.verdict = verdict
        return verdict
