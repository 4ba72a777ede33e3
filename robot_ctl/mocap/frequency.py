"""Does the server's HighResClockFrequency match the stamps of its own frames?

NAT_SERVERINFO gives the rate (ticks/s) of the clock behind every frame's mid-exposure stamp
and every echo. A frame also carries Motive's timestamp (s, from the camera frame count), so the
frames themselves measure that rate: on Motive's own capture in ../shared/fixtures the two agree
to 13 ppm. A frequency that does not match (corrupt server info, a second server answering the
commands) would make the echo fit, the frame times and the stamp checks all wrong, so the
client times frames only with a frequency the frames confirmed (`FrequencyCheck`).

The rate is the median of the slopes (ticks per timestamp second) between frames half the
collected span apart: long baselines make the stamps' jitter negligible, and the median ignores
a few corrupt stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import median

MIN_SPAN_S = 0.25  # timestamp span of the frames the rate is measured over
MIN_FRAMES = 8
MAX_POINTS = 4096  # above MIN_SPAN_S at any camera rate up to 10000 FPS
TOLERANCE = 2e-3  # relative; real clocks agree to ~1e-4, and 2e-3 drifts 2 s in 1000 s


@dataclass(frozen=True, slots=True)
class FrequencyVerdict:
    """The server's reported clock frequency and the one its frames show (Hz)."""

    reported_hz: float
    measured_hz: float

    @property
    def matches(self) -> bool:
        """True when the two agree within TOLERANCE."""
        return abs(self.measured_hz / self.reported_hz - 1.0) <= TOLERANCE

    @property
    def used_hz(self) -> float:
        """The frequency to time frames with: the reported one when the frames confirm it
        (it is exact), else the measured one."""
        return self.reported_hz if self.matches else self.measured_hz

    def to_message(self) -> dict[str, float | bool]:
        """The verdict as a JSON-ready dict."""
        return {
            "reported_hz": self.reported_hz,
            "measured_hz": round(self.measured_hz, 1),
            "used_hz": round(self.used_hz, 1),
            "matches": self.matches,
        }


class FrequencyCheck:
    """Collects (timestamp s, mid-exposure ticks) of one stream's frames until they measure
    the clock rate; `verdict` is None until then. `restart()` forgets the frames (a restarted
    stream numbers and stamps anew)."""

    def __init__(self, reported_hz: float) -> None:
        if not reported_hz > 0:
            raise ValueError(f"the reported frequency must be > 0 Hz, got {reported_hz}")
        self.reported_hz = float(reported_hz)
        self.verdict: FrequencyVerdict | None = None
        self._points: list[tuple[float, int]] = []
        self._first_s = self._last_s = 0.0  # earliest and latest timestamp in _points

    def restart(self) -> None:
        """Forget the frames collected so far (not a verdict already reached)."""
        self._points = []

    def add(self, timestamp_s: float | None, mid_ticks: int | None) -> FrequencyVerdict | None:
        """Take one accepted frame's stamps; returns the verdict when this frame completes it
        (None before, and after: it is given once)."""
        if self.verdict is not None or timestamp_s is None or mid_ticks is None:
            return None
        if not math.isfinite(timestamp_s):
            return None
        points = self._points
        if len(points) >= MAX_POINTS:  # stamps that never spanned MIN_SPAN_S: start over
            points.clear()
        points.append((timestamp_s, mid_ticks))
        self._first_s = timestamp_s if len(points) == 1 else min(self._first_s, timestamp_s)
        self._last_s = timestamp_s if len(points) == 1 else max(self._last_s, timestamp_s)
        if len(points) < MIN_FRAMES or self._last_s - self._first_s < MIN_SPAN_S:
            return None
        ordered = sorted(points)
        half = len(ordered) // 2
        slopes = [
            (late_ticks - early_ticks) / (late_s - early_s)
            for (early_s, early_ticks), (late_s, late_ticks) in zip(
                ordered, ordered[half:], strict=False
            )
            if late_s > early_s
        ]
        measured = median(slopes)
        if not measured > 0:  # stamps that do not advance with the timestamps: start over
            points.clear()
            return None
        self.verdict = FrequencyVerdict(self.reported_hz, measured)
        self._points = []
        return self.verdict
