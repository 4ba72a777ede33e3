"""Timing statistics for the control loop: lateness, tick rate and per-stage compute time.

Two views of every series: a rolling window (the last N samples, exact nearest-rank percentiles)
for the live `loop` telemetry, and the whole run (a log-bucketed histogram, ~3 % resolution,
constant memory) for the end-of-run summary. Recording a sample is O(1) and allocation-free, so
the loop thread can call it every tick. Values are recorded in integer nanoseconds and reported
in microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Log-linear histogram layout: values below 2**_SUB_BITS ns are exact; above, each power of two
# is split into 2**(_SUB_BITS-1) buckets (relative bucket width <= 1/32).
_SUB_BITS = 6
_SUB_HALF = 1 << (_SUB_BITS - 1)
_MAX_SHIFT = 58  # values up to ~2**64 ns (centuries): nothing is ever out of range


def _bucket_index(value_ns: int) -> int:
    """The histogram bucket of a non-negative value in ns."""
    if value_ns < (1 << _SUB_BITS):
        return value_ns
    shift = value_ns.bit_length() - _SUB_BITS
    return (1 << _SUB_BITS) + (shift - 1) * _SUB_HALF + ((value_ns >> shift) - _SUB_HALF)


def _bucket_mid(index: int) -> float:
    """The midpoint (ns) of the values that fall in bucket `index`."""
    if index < (1 << _SUB_BITS):
        return float(index)
    shift = (index - (1 << _SUB_BITS)) // _SUB_HALF + 1
    mantissa = (index - (1 << _SUB_BITS)) % _SUB_HALF + _SUB_HALF
    low = mantissa << shift
    return low + ((1 << shift) - 1) / 2.0


_N_BUCKETS = (1 << _SUB_BITS) + _MAX_SHIFT * _SUB_HALF


class LogHistogram:
    """Whole-run distribution of non-negative ns values in constant memory (~3 % resolution).

    Negative values are clamped to 0 (they are counted, not dropped). `max_ns` and `min_ns` are
    exact; percentiles are bucket midpoints.
    """

    __slots__ = ("_counts", "count", "max_ns", "min_ns", "sum_ns")

    def __init__(self) -> None:
        self._counts = np.zeros(_N_BUCKETS, dtype=np.int64)
        self.count = 0
        self.sum_ns = 0
        self.max_ns = 0
        self.min_ns = 0

    def record(self, value_ns: int) -> None:
        """Add one value (ns)."""
        value = value_ns if value_ns > 0 else 0
        self._counts[_bucket_index(value)] += 1
        if self.count == 0 or value < self.min_ns:
            self.min_ns = value
        if value > self.max_ns:
            self.max_ns = value
        self.count += 1
        self.sum_ns += value

    def percentile_ns(self, q: float) -> float:
        """The q-th percentile (0..100) in ns; 0.0 when empty. q = 100 returns the exact max."""
        return self.percentiles_ns((q,))[0]

    def percentiles_ns(self, qs: tuple[float, ...]) -> list[float]:
        """Several percentiles (0..100) in ns with one pass over the buckets."""
        if self.count == 0:
            return [0.0 for _ in qs]
        cumulative = np.cumsum(self._counts)
        ranks = [max(1, math.ceil(q / 100.0 * self.count)) for q in qs]
        indices = np.searchsorted(cumulative, ranks, side="left")
        top = float(self.max_ns)
        return [
            top if q >= 100.0 else min(_bucket_mid(int(i)), top)
            for q, i in zip(qs, indices, strict=True)
        ]

    def mean_ns(self) -> float:
        """Arithmetic mean in ns; 0.0 when empty."""
        return self.sum_ns / self.count if self.count else 0.0


class RollingWindow:
    """The last `size` samples (ns) in a ring buffer, for exact recent percentiles."""

    __slots__ = ("_buf", "_filled", "_next", "size")

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError(f"window size must be >= 1, got {size}")
        self.size = size
        self._buf = np.zeros(size, dtype=np.int64)
        self._next = 0
        self._filled = 0

    def record(self, value_ns: int) -> None:
        """Add one sample (ns), overwriting the oldest when full."""
        self._buf[self._next] = value_ns
        self._next = (self._next + 1) % self.size
        if self._filled < self.size:
            self._filled += 1

    def __len__(self) -> int:
        return self._filled

    def filled(self) -> np.ndarray:
        """The samples in the window in storage order (a view: do not keep it)."""
        return self._buf[: self._filled]

    def values(self) -> np.ndarray:
        """A copy of the samples in the window, oldest first."""
        if self._filled < self.size:
            return self._buf[: self._filled].copy()
        return np.concatenate((self._buf[self._next :], self._buf[: self._next]))

    def percentile_ns(self, q: float) -> float:
        """The q-th percentile (0..100, nearest rank: an actual sample) in ns; 0.0 when empty."""
        return self.percentiles_ns((q,))[0]

    def percentiles_ns(self, qs: tuple[float, ...]) -> list[float]:
        """Several nearest-rank percentiles (0..100) in ns with one partial sort."""
        return nearest_rank_percentiles(self._buf[: self._filled], qs)

    def max_ns(self) -> float:
        """The largest sample in the window (ns); 0.0 when empty."""
        return float(self._buf[: self._filled].max()) if self._filled else 0.0

    def mean_ns(self) -> float:
        """Mean of the window (ns); 0.0 when empty."""
        return float(self._buf[: self._filled].mean()) if self._filled else 0.0


def nearest_rank_percentiles(values: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """Nearest-rank percentiles `qs` (0..100) of `values` (an actual sample each; 0.0 when
    empty), with one partial sort of a copy."""
    n = int(values.size)
    if n == 0:
        return [0.0 for _ in qs]
    ks = [min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1)) for q in qs]
    part = np.partition(values, ks)
    return [float(part[k]) for k in ks]


@dataclass(frozen=True)
class Summary:
    """Percentiles of one series in microseconds."""

    count: int
    p50_us: float
    p99_us: float
    max_us: float
    mean_us: float


_EMPTY = Summary(0, 0.0, 0.0, 0.0, 0.0)


class Series:
    """One timed quantity (lateness, a stage's compute time) with a rolling and a whole-run view.

    With `tagged`, each sample also keeps the number of the tick it was taken at, so that the
    rolling view can be limited to recent ticks (`window_summary(since_tick)`): a stage that
    runs on few ticks (the gait, computed only where no cycle table row serves) would otherwise
    show samples from minutes before.
    """

    __slots__ = ("run", "ticks", "window")

    def __init__(self, window_size: int, *, tagged: bool = False) -> None:
        self.window = RollingWindow(window_size)
        self.ticks = RollingWindow(window_size) if tagged else None
        self.run = LogHistogram()

    def record(self, value_ns: int, tick: int = 0) -> None:
        """Add one sample in ns to both views (taken at tick number `tick`, if tagged)."""
        self.window.record(value_ns)
        if self.ticks is not None:
            self.ticks.record(tick)
        self.run.record(value_ns)

    def window_summary(self, since_tick: int | None = None) -> Summary:
        """Exact percentiles over the rolling window, in µs; of a tagged series only the
        samples taken at tick `since_tick` or later."""
        values = self.window.filled()
        if since_tick is not None and self.ticks is not None:
            values = values[self.ticks.filled() >= since_tick]
        n = int(values.size)
        if n == 0:
            return _EMPTY
        p50, p99 = nearest_rank_percentiles(values, (50.0, 99.0))
        return Summary(n, p50 / 1e3, p99 / 1e3, float(values.max()) / 1e3, values.mean() / 1e3)

    def run_summary(self) -> Summary:
        """Whole-run percentiles (histogram resolution ~3 %; max exact), in µs."""
        h = self.run
        if h.count == 0:
            return _EMPTY
        p50, p99 = h.percentiles_ns((50.0, 99.0))
        return Summary(h.count, p50 / 1e3, p99 / 1e3, h.max_ns / 1e3, h.mean_ns() / 1e3)


@dataclass(frozen=True)
class StageStats:
    """Compute time of one named stage of the tick (gait, safety, write, ...), in µs."""

    window: Summary
    run: Summary


@dataclass(frozen=True)
class SchedulerStats:
    """A snapshot of the scheduler's statistics (immutable; take a new one to refresh).

    `overruns` counts ticks after which the loop was already at or past the next deadline (the
    work, or a late wake-up, ate the whole period); `skipped` counts deadlines that were never
    served because of that (overrun policy: skip and count). `overruns_recent` is the number of
    overruns in the last `overrun_window_s` seconds. Lateness is wake time minus deadline.
    """

    hz: float
    ticks: int
    overruns: int
    skipped: int
    overruns_recent: int
    overrun_window_s: float
    elapsed_s: float
    rate_hz: float
    lateness_window: Summary
    lateness_run: Summary
    stages: dict[str, StageStats] = field(default_factory=dict)

    def loop_body(self) -> dict[str, object]:
        """The body of a `loop` telemetry message (see robot_ctl.messages.SCHEMAS["loop"]).

        Lateness and stage times are over the rolling window; counts are whole-run. The caller
        adds fields it owns (e.g. `bus_failures`) before `messages.encode("loop", body)`.
        """
        return {
            "ticks": self.ticks,
            "hz": self.hz,
            "rate_hz": round(self.rate_hz, 3),
            "lateness_p50_us": round(self.lateness_window.p50_us, 1),
            "lateness_p99_us": round(self.lateness_window.p99_us, 1),
            "lateness_max_us": round(self.lateness_window.max_us, 1),
            "overruns": self.overruns,
            "skipped_ticks": self.skipped,
            # Only stages that ran in the window: a cycle table's ticks skip gait and safety.
            "stage_us": {
                name: round(s.window.p99_us, 1) for name, s in self.stages.items() if s.window.count
            },
        }

    def summary_lines(self) -> list[str]:
        """Human-readable end-of-run summary (whole-run figures), one string per line."""
        lat = self.lateness_run
        lines = [
            f"ticks {self.ticks} in {self.elapsed_s:.1f} s at {self.hz:g} Hz "
            # elapsed runs from the first tick to the last: ticks - 1 periods
            + (
                f"({(self.ticks - 1) / self.elapsed_s:.1f} ticks/s over the run), "
                if self.ticks > 1 and self.elapsed_s > 0
                else "(too few for a rate), "
            )
            + f"overruns {self.overruns}, skipped ticks {self.skipped}",
            f"lateness p50 {lat.p50_us:.0f} µs, p99 {lat.p99_us:.0f} µs, max {lat.max_us:.0f} µs",
        ]
        # A stage that ran on fewer ticks than the most-run one says on how many (the last
        # tick's own stage is not timed when the loop breaks out after it).
        most = max((stage.run.count for stage in self.stages.values()), default=0)
        for name, stage in self.stages.items():
            s = stage.run
            lines.append(
                f"stage {name}: mean {s.mean_us:.0f} µs, p99 {s.p99_us:.0f} µs, "
                f"max {s.max_us:.0f} µs"
                + (f" (on {s.count} of {self.ticks} ticks)" if s.count < most else "")
            )
        return lines
