"""Fixed-rate tick scheduler on absolute deadlines: no cumulative drift, skip-and-count overruns.

Deadline k is `start + k * period`, computed exactly in integer nanoseconds from a rational
period (no float error builds up however long the run). Each tick sleeps until a spin margin
before its deadline, then busy-spins to it (OS sleeps overshoot; the spin removes that). The default
margin is 2 ms, at most half a period: on a shared VM a wake-up can come a millisecond late.
Measured on this 2-CPU VM with tools/bench/loop.py's full tick at 200 Hz, the four loops taking
turns in 2 s segments for 20 s each: interval-error p99 146 µs with a 0.5 ms margin, 62 µs with
a margin adapted to the recent overshoots, 25 µs with 2 ms; the pypot-style baseline 303 µs
(before `robot_ctl.control.realtime.CpuWakeLatencyHold`, which `robotctl run` takes: with it the
VM's sleeps overshoot by about 110 µs at p99 instead of 400-500 µs).
Spinning 2 ms of every 5 ms costs 40 % of one core at 200 Hz (at most half of it at any rate, so
a SCHED_FIFO loop always sleeps and never meets the kernel's real-time throttling).
When the loop finds itself past one or more deadlines (the caller's work or a late wake-up ate a
whole period), it serves only the most recent one at once and counts the others as skipped.
The caller computes the gait phase from `Tick.deadline_ns`, so a late tick commands the pose that
belongs to its slot in the schedule.

    sched = FixedRateScheduler(200.0)
    for tick in sched.ticks():
        with sched.stage("gait"):
            targets = gait.at(2 * math.pi * freq * (tick.deadline_ns - t0) / 1e9)
        ...
        if sched.sustained_overrun():
            break
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from fractions import Fraction
from types import TracebackType
from typing import NamedTuple

from robot_ctl.control.stats import RollingWindow, SchedulerStats, Series, StageStats

MIN_HZ = 1.0
MAX_HZ = 1000.0
DEFAULT_SPIN_S = 0.002
_MAX_SLEEP_CHUNK_NS = 50_000_000  # sleep at most 50 ms at a time so stop() is seen promptly
TICK_STAGE = "tick"  # built-in stage: time from wake-up to the caller asking for the next tick


SUSTAINED_MIN_OVERRUNS = 3
"""Overruns a sustained overrun needs at least: a single stall (a host hiccup) is not one."""


class Tick(NamedTuple):
    """One scheduled tick.

    index: position in the ideal schedule (0, 1, 2, ...; jumps by skipped + 1 after an overrun).
    deadline_ns: the absolute deadline of this tick on the scheduler's clock (ns).
    t_ns: when the scheduler actually handed the tick out (ns, same clock).
    lateness_ns: t_ns - deadline_ns (>= 0; always < one period).
    skipped: deadlines skipped just before this tick because the loop was past them.
    """

    index: int  # type: ignore[assignment]  # shadows tuple.index on purpose
    deadline_ns: int
    t_ns: int
    lateness_ns: int
    skipped: int


class _StageTimer:
    """Reusable context manager timing one stage on the scheduler's clock."""

    __slots__ = ("_clock", "_scheduler", "_series", "_t0")

    def __init__(
        self, series: Series, clock_ns: Callable[[], int], scheduler: FixedRateScheduler
    ) -> None:
        self._series = series
        self._clock = clock_ns
        self._scheduler = scheduler
        self._t0 = 0

    def __enter__(self) -> _StageTimer:
        self._t0 = self._clock()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._series.record(self._clock() - self._t0, self._scheduler.tick_count)


def _rational_hz(hz: float) -> Fraction:
    """The rate as an exact fraction (a float's value, limited to a sane denominator)."""
    return Fraction(hz).limit_denominator(1_000_000)


class FixedRateScheduler:
    """Hands out ticks at `hz` (1..1000) on absolute deadlines of one monotonic clock.

    clock_ns: the clock (ns); time.monotonic_ns by default. sleep: sleeps for seconds
    (time.sleep by default); inject both to test deterministically. spin_s: how long before each
    deadline to stop sleeping and busy-spin (s; 0 disables spinning); None (the default) is
    DEFAULT_SPIN_S, at most half a period.
    window_s: length of the rolling statistics window (s). overrun_window_s / overrun_limit:
    `sustained_overrun()` is true when at least `overrun_limit` set points were late or skipped
    in the last `overrun_window_s` seconds (default limit: 10 % of the ticks in that window, at
    least 1), over at least SUSTAINED_MIN_OVERRUNS overruns (or `overrun_limit`, if fewer): an
    overrun counts the deadlines it skipped, at least 1.
    """

    def __init__(
        self,
        hz: float,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        spin_s: float | None = None,
        *,
        sleep: Callable[[float], None] = time.sleep,
        window_s: float = 1.0,
        overrun_window_s: float = 1.0,
        overrun_limit: int | None = None,
    ) -> None:
        if not isinstance(hz, int | float) or not math.isfinite(hz) or not MIN_HZ <= hz <= MAX_HZ:
            raise ValueError(f"loop rate must be {MIN_HZ:g}..{MAX_HZ:g} Hz, got {hz!r}")
        if spin_s is not None and (not math.isfinite(spin_s) or spin_s < 0):
            raise ValueError(f"spin_s must be >= 0 s, got {spin_s!r}")
        if not window_s > 0 or not overrun_window_s > 0:
            raise ValueError("window_s and overrun_window_s must be > 0 s")
        self.hz = float(hz)
        self._rate = _rational_hz(float(hz))
        self._clock = clock_ns
        self._sleep = sleep
        if spin_s is None:
            spin_s = min(DEFAULT_SPIN_S, 0.5 / float(self._rate))
        self._spin_ns = int(spin_s * 1e9)
        self._window = max(1, math.ceil(window_s * self.hz))
        self._overrun_window_ns = int(overrun_window_s * 1e9)
        self.overrun_window_s = overrun_window_s
        if overrun_limit is None:
            overrun_limit = max(1, math.ceil(0.1 * self.hz * overrun_window_s))
        if overrun_limit < 1:
            raise ValueError(f"overrun_limit must be >= 1, got {overrun_limit}")
        self.overrun_limit = overrun_limit
        self._stopped = False
        self._started = False
        self.start_ns: int | None = None
        self._ticks = 0
        self._overruns = 0
        self._skipped = 0
        self._last_t_ns = 0
        self._recent_overruns: deque[tuple[int, int]] = deque()  # (t_ns, set points missed)
        self._recent_missed = 0
        self._lateness = Series(self._window)
        self._wake_times = RollingWindow(self._window)
        self._stages: dict[str, Series] = {}
        self._timers: dict[str, _StageTimer] = {}

    # -- schedule arithmetic -------------------------------------------------------------------

    @property
    def period_ns(self) -> float:
        """The tick period in ns (exact value as a float; deadlines use exact integer math)."""
        return 1e9 / float(self._rate)

    def deadline_ns(self, index: int) -> int:
        """Absolute deadline (ns) of tick `index`: start + floor(index * 1e9 / hz)."""
        if self.start_ns is None:
            raise RuntimeError("the schedule has not started: iterate ticks() first")
        return self.start_ns + (index * 1_000_000_000 * self._rate.denominator) // (
            self._rate.numerator
        )

    def index_at(self, t_ns: int) -> int:
        """Index of the latest deadline at or before `t_ns` (ns); -1 before the start."""
        if self.start_ns is None:
            raise RuntimeError("the schedule has not started: iterate ticks() first")
        if t_ns < self.start_ns:
            return -1
        index = ((t_ns - self.start_ns) * self._rate.numerator) // (
            1_000_000_000 * self._rate.denominator
        )
        while self.deadline_ns(index + 1) <= t_ns:  # floor rounding of deadlines
            index += 1
        return index

    # -- running -------------------------------------------------------------------------------

    def ticks(self, start_ns: int | None = None) -> Iterator[Tick]:
        """Yield ticks until stop() or the caller breaks; the first deadline is `start_ns` (now).

        A scheduler runs once; make a new one for another run.
        """
        if self._started:
            raise RuntimeError("this scheduler already ran; make a new FixedRateScheduler")
        self._started = True
        self.start_ns = self._clock() if start_ns is None else int(start_ns)
        target = 0
        late_after_work = False
        while not self._stopped:
            deadline = self.deadline_ns(target)
            now = self._wait_until(deadline)
            if self._stopped:
                return
            latest = self.index_at(now)
            skipped = latest - target if latest > target else 0
            if skipped:
                target = latest
                deadline = self.deadline_ns(target)
                self._skipped += skipped
            if skipped or late_after_work:
                self._overruns += 1
                self._note_recent_overrun(now, max(1, skipped))
            lateness = now - deadline
            self._ticks += 1
            self._last_t_ns = now
            self._lateness.record(lateness)
            self._wake_times.record(now)
            try:
                yield Tick(target, deadline, now, lateness, skipped)
            finally:  # also for the last tick, whose caller breaks out of the loop
                end = self._clock()
                self._stage_series(TICK_STAGE).record(end - now, self._ticks)
            target += 1
            late_after_work = end >= self.deadline_ns(target)

    def stop(self) -> None:
        """Ask the tick generator to end (safe from another thread or a signal handler)."""
        self._stopped = True

    @property
    def stopped(self) -> bool:
        """True once stop() was called."""
        return self._stopped

    def _wait_until(self, deadline: int) -> int:
        """Sleep, then spin, until `deadline` (ns); return the clock reading at wake-up."""
        clock = self._clock
        spin_ns = self._spin_ns
        now = clock()
        while now < deadline and not self._stopped:
            remaining = deadline - now
            if remaining > spin_ns:
                self._sleep(min(remaining - spin_ns, _MAX_SLEEP_CHUNK_NS) / 1e9)
                now = clock()
            else:
                while now < deadline:
                    now = clock()
        return now

    @property
    def spin_margin_s(self) -> float:
        """How long before each deadline the scheduler stops sleeping and spins (s)."""
        return self._spin_ns / 1e9

    # -- overruns ------------------------------------------------------------------------------

    def _note_recent_overrun(self, t_ns: int, missed: int) -> None:
        self._recent_overruns.append((t_ns, missed))
        self._recent_missed += missed
        self._prune_recent(t_ns)

    def _prune_recent(self, now_ns: int) -> None:
        horizon = now_ns - self._overrun_window_ns
        recent = self._recent_overruns
        while recent and recent[0][0] <= horizon:
            self._recent_missed -= recent.popleft()[1]

    def overruns_recent(self, now_ns: int | None = None) -> int:
        """Overruns in the last `overrun_window_s` seconds before `now_ns` (the last tick)."""
        self._prune_recent(self._last_t_ns if now_ns is None else now_ns)
        return len(self._recent_overruns)

    def missed_recent(self, now_ns: int | None = None) -> int:
        """Set points late or skipped in the last `overrun_window_s` seconds before `now_ns`:
        each overrun counts the deadlines it skipped, at least 1."""
        self._prune_recent(self._last_t_ns if now_ns is None else now_ns)
        return self._recent_missed

    def sustained_overrun(self, now_ns: int | None = None) -> bool:
        """True when the set points missed in the last window reached `overrun_limit`, over at
        least SUSTAINED_MIN_OVERRUNS overruns (or `overrun_limit`, if fewer): time for a safe
        stop. One host stall, however long, is counted, not stopped on; a stall that recurs is
        stopped on, however few deadlines each one skips."""
        return self.missed_recent(now_ns) >= self.overrun_limit and self.overruns_recent(
            now_ns
        ) >= min(self.overrun_limit, SUSTAINED_MIN_OVERRUNS)

    # -- stages --------------------------------------------------------------------------------

    def _stage_series(self, name: str) -> Series:
        series = self._stages.get(name)
        if series is None:
            series = self._stages[name] = Series(self._window, tagged=True)
        return series

    def stage(self, name: str) -> _StageTimer:
        """Context manager timing one stage of the tick on the scheduler's clock (ns)."""
        timer = self._timers.get(name)
        if timer is None:
            timer = self._timers[name] = _StageTimer(self._stage_series(name), self._clock, self)
        return timer

    def record_stage(self, name: str, duration_ns: int) -> None:
        """Record a stage's compute time measured by the caller (ns)."""
        self._stage_series(name).record(int(duration_ns), self._ticks)

    # -- statistics ----------------------------------------------------------------------------

    @property
    def tick_count(self) -> int:
        """Ticks handed out so far (cheap; `stats` computes percentiles, ~100 µs)."""
        return self._ticks

    @property
    def overrun_count(self) -> int:
        """Overruns so far (cheap counter)."""
        return self._overruns

    @property
    def skipped_count(self) -> int:
        """Deadlines skipped so far (cheap counter)."""
        return self._skipped

    @property
    def stats(self) -> SchedulerStats:
        """A snapshot of the statistics so far (rolling window and whole run).

        Computes percentiles over every series: call it at the telemetry rate (~5 Hz), not per
        tick; use tick_count / overrun_count / skipped_count for per-tick needs.
        """
        wake = self._wake_times.values()
        rate = 0.0
        if len(wake) >= 2 and wake[-1] > wake[0]:
            rate = (len(wake) - 1) * 1e9 / float(wake[-1] - wake[0])
        elapsed = 0.0
        if self.start_ns is not None and self._ticks:
            elapsed = (self._last_t_ns - self.start_ns) / 1e9
        return SchedulerStats(
            hz=self.hz,
            ticks=self._ticks,
            overruns=self._overruns,
            skipped=self._skipped,
            overruns_recent=self.overruns_recent(),
            overrun_window_s=self.overrun_window_s,
            elapsed_s=elapsed,
            rate_hz=rate,
            lateness_window=self._lateness.window_summary(),
            lateness_run=self._lateness.run_summary(),
            stages={  # the rolling view: the stages' samples of the window's last ticks
                name: StageStats(
                    series.window_summary(self._ticks - self._window + 1), series.run_summary()
                )
                for name, series in self._stages.items()
            },
        )
