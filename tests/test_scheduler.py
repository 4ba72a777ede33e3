"""Scheduler behaviour: absolute deadlines, skip-and-count overruns, statistics, real-time hooks."""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.control import realtime
from robot_ctl.control.scheduler import TICK_STAGE, FixedRateScheduler
from robot_ctl.control.stats import LogHistogram, RollingWindow

MS = 1_000_000


class FakeClock:
    """A monotonic clock that only moves when read (by `read_step_ns`) or slept on."""

    def __init__(self, start_ns: int = 5_000 * MS, read_step_ns: int = 100) -> None:
        self.now = start_ns
        self.read_step_ns = read_step_ns
        self.oversleep_ns = 0
        self.sleeps: list[float] = []

    def clock_ns(self) -> int:
        self.now += self.read_step_ns
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += round(seconds * 1e9) + self.oversleep_ns

    def work(self, ns: int) -> None:
        """The caller's work taking `ns` of (fake) time."""
        self.now += ns


def fake_scheduler(hz: float, clock: FakeClock, **kwargs: object) -> FixedRateScheduler:
    return FixedRateScheduler(hz, clock.clock_ns, sleep=clock.sleep, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("hz", [0, 0.5, 1000.5, 5000, float("nan"), float("inf"), -10])
def test_rate_outside_1_to_1000_hz_is_refused(hz: float) -> None:
    with pytest.raises(ValueError, match=r"1\.\.1000 Hz"):
        FixedRateScheduler(hz)


def test_rate_limits_are_accepted() -> None:
    assert FixedRateScheduler(1).period_ns == pytest.approx(1e9)
    assert FixedRateScheduler(1000).period_ns == pytest.approx(1e6)


def test_deadlines_are_exact_integer_multiples_without_drift() -> None:
    clock = FakeClock()
    sched = fake_scheduler(3.0, clock)  # period 333 333 333.3 ns: floats would drift
    ticks = sched.ticks()
    first = next(ticks)
    start = first.deadline_ns
    # After 3 million ticks (~11.6 days) the deadline is exactly start + 1e15 ns.
    assert sched.deadline_ns(3_000_000) == start + 1_000_000_000_000_000
    assert sched.deadline_ns(1) == start + 333_333_333
    assert sched.deadline_ns(2) == start + 666_666_666
    assert sched.index_at(start + 1_000_000_000_000_000) == 3_000_000
    assert sched.index_at(start + 1_000_000_000_000_000 - 1) == 2_999_999
    assert sched.index_at(start - 1) == -1


def test_work_and_late_wakeups_do_not_shift_the_schedule() -> None:
    clock = FakeClock()
    clock.oversleep_ns = 70_000  # every OS sleep overshoots by 70 µs
    sched = fake_scheduler(200.0, clock, spin_s=0.0005)
    rng = np.random.default_rng(1)
    seen = []
    for tick in sched.ticks():
        seen.append(tick)
        clock.work(int(rng.uniform(0, 4.0) * MS))  # up to 80 % of the 5 ms period
        if tick.index == 1999:
            break
    start = seen[0].deadline_ns
    assert [t.index for t in seen] == list(range(2000))
    assert all(t.deadline_ns == start + t.index * 5 * MS for t in seen)
    # The spin absorbs the oversleep: every tick is handed out at its deadline (within a read).
    assert max(t.lateness_ns for t in seen) <= 1_000
    assert sched.stats.overruns == 0 and sched.stats.skipped == 0


def test_sleep_stops_spin_margin_before_deadline() -> None:
    clock = FakeClock(read_step_ns=0)
    sched = fake_scheduler(100.0, clock, spin_s=0.002)
    ticks = sched.ticks()
    next(ticks)
    clock.read_step_ns = 1_000  # let the spin loop advance
    tick = next(ticks)
    # One sleep of period - spin (8 ms), then a busy spin up to the 10 ms deadline.
    assert clock.sleeps == [pytest.approx(0.008, abs=1e-5)]
    assert 0 <= tick.lateness_ns <= 1_000


@pytest.mark.parametrize(("hz", "margin_s"), [(1000.0, 0.0005), (200.0, 0.002), (10.0, 0.002)])
def test_default_spin_margin_is_2_ms_at_most_half_a_period(hz: float, margin_s: float) -> None:
    assert FixedRateScheduler(hz).spin_margin_s == pytest.approx(margin_s)


def test_a_late_wakeup_within_the_spin_margin_leaves_the_tick_on_time() -> None:
    clock = FakeClock()
    clock.oversleep_ns = 1_500_000  # a VM that wakes the loop 1.5 ms late
    sched = fake_scheduler(100.0, clock)
    ticks = sched.ticks()
    seen = [next(ticks) for _ in range(50)]
    assert max(t.lateness_ns for t in seen) <= 1_000


def test_long_work_skips_missed_ticks_and_counts_them() -> None:
    clock = FakeClock()
    sched = fake_scheduler(100.0, clock)  # 10 ms period
    out = []
    for tick in sched.ticks():
        out.append(tick)
        if tick.index == 5:
            clock.work(35 * MS)  # from deadline 5 (50 ms) to 85 ms: deadlines 6 and 7 missed
        if len(out) == 8:
            break
    indices = [t.index for t in out]
    assert indices == [0, 1, 2, 3, 4, 5, 8, 9]
    late = out[6]
    assert late.skipped == 2
    assert late.lateness_ns == pytest.approx(5 * MS, abs=10_000)  # served at once, 5 ms late
    assert late.deadline_ns == out[0].deadline_ns + 80 * MS  # the pose of its own slot
    assert out[7].lateness_ns < 10_000  # back on schedule
    stats = sched.stats
    assert (stats.overruns, stats.skipped, stats.ticks) == (1, 2, 8)


def test_work_just_over_one_period_runs_next_tick_late_without_skipping() -> None:
    clock = FakeClock()
    sched = fake_scheduler(100.0, clock)
    out = []
    for tick in sched.ticks():
        out.append(tick)
        if tick.index == 2:
            clock.work(15 * MS)  # ends 5 ms past deadline 3
        if len(out) == 5:
            break
    assert [t.index for t in out] == [0, 1, 2, 3, 4]
    assert out[3].skipped == 0
    assert out[3].lateness_ns == pytest.approx(5 * MS, abs=10_000)
    assert sched.stats.overruns == 1 and sched.stats.skipped == 0


def test_oversleeping_past_the_next_deadline_skips_and_counts() -> None:
    clock = FakeClock()
    sched = fake_scheduler(1000.0, clock, spin_s=0.0)
    ticks = sched.ticks()
    next(ticks)
    clock.oversleep_ns = 2_500_000  # the OS wakes us 2.5 ms late (2.5 periods)
    tick = next(ticks)
    assert tick.index == 3 and tick.skipped == 2
    assert sched.stats.overruns == 1 and sched.stats.skipped == 2


def test_sustained_overrun_trips_on_many_recent_overruns_only() -> None:
    clock = FakeClock()
    sched = fake_scheduler(100.0, clock)  # default limit: 10 overruns in 1 s
    assert sched.overrun_limit == 10
    flags = []
    for tick in sched.ticks():
        if tick.index % 20 == 0:
            clock.work(12 * MS)  # one isolated overrun every 200 ms: 5 per second
        flags.append(sched.sustained_overrun())
        if tick.index >= 300:
            break
    assert not any(flags)
    assert sched.stats.overruns >= 14

    clock2 = FakeClock()
    sched2 = fake_scheduler(100.0, clock2)
    for n, _tick in enumerate(sched2.ticks()):
        clock2.work(11 * MS)  # every tick overruns
        if sched2.sustained_overrun():
            break
        assert n < 50
    assert sched2.stats.overruns_recent >= 10
    # Overruns older than the window (1 s) no longer count.
    assert sched2.overruns_recent(clock2.now + 1_100 * MS) == 0
    assert not sched2.sustained_overrun(clock2.now + 1_100 * MS)


def test_recurring_stalls_that_skip_many_deadlines_are_sustained() -> None:
    """Audit20 bus 2: read stages of up to 116 ms at 200 Hz skipped 230 of 400 deadlines over
    20 overruns: a run that served under half its set points exited 0, since each stall
    counted once. The limit counts the set points missed, over at least three overruns; one
    stall alone (a host hiccup) is still only counted."""
    clock = FakeClock()
    sched = fake_scheduler(100.0, clock)  # limit: 10 set points in 1 s
    flags = []
    for tick in sched.ticks():
        if tick.index == 50:
            clock.work(150 * MS)  # one stall of 15 periods: deadlines 51..64 skipped, 65 served
        flags.append(sched.sustained_overrun())
        if tick.index >= 80:
            break
    assert sched.stats.overruns == 1 and sched.stats.skipped == 14
    assert sched.missed_recent() == 14 and not any(flags)

    clock2 = FakeClock()
    sched2 = fake_scheduler(100.0, clock2)
    stalls = 0
    for tick in sched2.ticks():
        if tick.index % 10 == 0:
            clock2.work(40 * MS)  # every 10th tick stalls 4 periods: 3 deadlines skipped
            stalls += 1
        if sched2.sustained_overrun():
            break
        assert tick.index < 100
    assert stalls == 4, stalls  # 4 overruns, 12 set points: more than 3 overruns and 10 points
    assert sched2.missed_recent() == 12 and sched2.overruns_recent() == 4


def test_stop_ends_the_generator() -> None:
    clock = FakeClock()
    sched = fake_scheduler(50.0, clock)
    count = 0
    for tick in sched.ticks():
        count += 1
        if tick.index == 9:
            sched.stop()
    assert count == 10 and sched.stopped


def test_stop_from_another_thread_interrupts_a_long_wait() -> None:
    sched = FixedRateScheduler(1.0)  # real clock: 1 s between ticks
    timer = threading.Timer(0.15, sched.stop)
    started = time.monotonic()
    timer.start()
    indices = [tick.index for tick in sched.ticks()]
    elapsed = time.monotonic() - started
    timer.cancel()
    assert indices == [0]
    assert elapsed < 0.6  # woke from its 1 s wait within a sleep chunk (50 ms)


def test_a_scheduler_runs_once() -> None:
    clock = FakeClock()
    sched = fake_scheduler(10.0, clock)
    next(sched.ticks())
    with pytest.raises(RuntimeError, match="already ran"):
        next(sched.ticks())


def test_statistics_report_lateness_stages_and_loop_body() -> None:
    clock = FakeClock(read_step_ns=0)
    sched = fake_scheduler(100.0, clock, spin_s=0.0)
    clock.oversleep_ns = 200_000  # every tick 200 µs late
    for tick in sched.ticks():
        with sched.stage("gait"):
            clock.work(300_000)
        sched.record_stage("write", 1_000_000)
        if tick.index == 99:
            break
    stats = sched.stats
    assert stats.ticks == 100
    # Tick 0 starts on time; every later one is 200 µs late.
    assert stats.lateness_window.p50_us == pytest.approx(200.0)
    assert stats.lateness_run.p99_us == pytest.approx(200.0, rel=0.04)
    assert stats.lateness_run.max_us == pytest.approx(200.0)
    assert stats.stages["gait"].window.p50_us == pytest.approx(300.0)
    assert stats.stages["write"].run.mean_us == pytest.approx(1000.0)
    assert stats.stages[TICK_STAGE].window.p99_us == pytest.approx(300.0)
    assert stats.rate_hz == pytest.approx(100.0, rel=1e-3)
    body = stats.loop_body()
    assert body["ticks"] == 100 and body["hz"] == 100.0 and body["overruns"] == 0
    assert body["lateness_p50_us"] == pytest.approx(200.0)
    assert body["stage_us"]["gait"] == pytest.approx(300.0)
    assert any("lateness p50" in line for line in stats.summary_lines())
    # 100 ticks span 99 periods: the summary said 101.0 ticks/s for an exact 100 Hz
    assert "ticks 100 in 1.0 s at 100 Hz (100.0 ticks/s over the run)" in stats.summary_lines()[0]


def test_a_stage_that_ran_minutes_ago_is_not_in_the_window() -> None:
    """review24f: with a cycle table the gait stage runs on the first gait tick only, and its
    3.8 ms stayed in every loop message for minutes (the window counted samples, not ticks:
    200 of them, which at one a trial take forever to leave)."""
    clock = FakeClock()
    sched = fake_scheduler(200.0, clock, spin_s=0.0)  # no spin: 1000 ticks in a blink
    for tick in sched.ticks():
        if tick.index == 0:
            with sched.stage("gait"):  # the one computed tick, cold
                clock.work(3_775_000)
        with sched.stage("write"):
            clock.work(200_000)
        if tick.index == 200 * 60:  # a minute of table ticks (write only): 60 windows
            break
    stats = sched.stats
    assert "gait" not in stats.loop_body()["stage_us"]  # type: ignore[operator]
    assert stats.stages["write"].window.count == 200  # the window: the last second's ticks
    gait = next(line for line in stats.summary_lines() if line.startswith("stage gait"))
    assert gait.endswith("(on 1 of 12001 ticks)") and "mean 3775 µs" in gait, gait


def test_a_stage_that_ran_on_every_tick_says_no_count() -> None:
    """review24g: the loop breaks out after its last tick, whose built-in tick stage was not
    timed, so every run's summary read 'stage tick: ... (on N-1 of N ticks)'."""
    clock = FakeClock()
    sched = fake_scheduler(1000.0, clock, spin_s=0.0)
    for tick in sched.ticks():
        with sched.stage("write"):
            clock.work(100_000)
        if tick.index == 49:
            break
    lines = sched.stats.summary_lines()
    assert [line for line in lines if "(on " in line] == [], lines
    assert sched.stats.stages[TICK_STAGE].run.count == 50


def test_real_clock_short_run_holds_rate() -> None:
    sched = FixedRateScheduler(200.0)
    ticks = []
    for tick in sched.ticks():
        ticks.append(tick)
        if tick.t_ns - ticks[0].t_ns >= 300 * MS:
            break
    # Wake-to-wake intervals of consecutive slots: each is the period plus the change in
    # lateness, so their median is the period however late a loaded host wakes us (a CI run
    # beside a CPU-bound test saw a median of 6.6 ms over all intervals, skips included).
    intervals = [
        (b.t_ns - a.t_ns) / 1e6 for a, b in itertools.pairwise(ticks)
        if b.index == a.index + 1
    ]  # fmt: skip
    # Loose bounds: a shared CI machine can stall, but the schedule itself must not drift.
    assert 55 <= len(ticks) + sum(t.skipped for t in ticks) <= 63
    assert len(intervals) >= 20 and np.median(intervals) == pytest.approx(5.0, abs=0.5)
    assert all(t.deadline_ns == ticks[0].deadline_ns + t.index * 5 * MS for t in ticks)


def test_log_histogram_percentiles_within_resolution() -> None:
    rng = np.random.default_rng(7)
    values = rng.lognormal(mean=11.0, sigma=1.0, size=20_000).astype(np.int64)
    hist = LogHistogram()
    for v in values:
        hist.record(int(v))
    for q in (50.0, 90.0, 99.0):
        assert hist.percentile_ns(q) == pytest.approx(float(np.percentile(values, q)), rel=0.035)
    assert hist.percentile_ns(100.0) == values.max()
    hist.record(-5)  # clamped, counted
    assert hist.count == 20_001 and hist.min_ns == 0


def test_rolling_window_keeps_only_the_last_samples() -> None:
    window = RollingWindow(4)
    for v in range(10):
        window.record(v)
    assert list(window.values()) == [6, 7, 8, 9]
    assert window.max_ns() == 9.0 and window.percentile_ns(50) == 7.0  # nearest rank
    assert window.percentile_ns(100) == 9.0 and window.percentile_ns(0) == 6.0


def _in_thread(fn):  # type: ignore[no-untyped-def]
    """Run fn in a new thread (policy and affinity are per thread on Linux); return its result."""
    box: list[object] = []
    thread = threading.Thread(target=lambda: box.append(fn()))
    thread.start()
    thread.join()
    return box[0]


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")
def test_enable_realtime_applies_or_explains_and_reset_undoes_it() -> None:
    def apply_and_reset() -> tuple[realtime.RealtimeResult, int, int, frozenset[int]]:
        result = realtime.enable_realtime(priority=10, cpus=[0], switch_interval_s=None)
        policy = os.sched_getscheduler(0)
        realtime.reset_to_normal()
        return result, policy, os.sched_getscheduler(0), frozenset(os.sched_getaffinity(0))

    result, policy, after, cpus = _in_thread(apply_and_reset)
    if result.fifo:
        assert policy == os.SCHED_FIFO and result.message is None and result.cpus == {0}
    else:
        assert result.message and "SCHED_FIFO" in result.message
    assert after == os.SCHED_OTHER
    assert cpus == frozenset(os.sched_getaffinity(0))  # back on the process's CPUs
    with pytest.raises(ValueError, match=r"1\.\.99"):
        realtime.enable_realtime(priority=0)


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs util-linux setpriv")
def test_enable_realtime_says_what_was_refused_without_privilege() -> None:
    code = (
        "from robot_ctl.control.realtime import enable_realtime; "
        "r = enable_realtime(switch_interval_s=None); print(r.fifo); print(r.message)"
    )
    # Without CAP_SYS_NICE (and rtprio 0, the default limit) the kernel refuses SCHED_FIFO.
    proc = subprocess.run(
        ["setpriv", "--bounding-set", "-sys_nice", sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if proc.returncode != 0:
        pytest.skip(f"setpriv cannot drop CAP_SYS_NICE here: {proc.stderr[-200:]}")
    fifo, message = proc.stdout.splitlines()[:2]
    if fifo == "True":
        pytest.skip("this user may use SCHED_FIFO without CAP_SYS_NICE (rtprio limit set)")
    assert fifo == "False"
    assert "SCHED_FIFO refused" in message and "CAP_SYS_NICE" in message


@pytest.mark.skipif(
    not os.access(realtime.CPU_LATENCY_DEVICE, os.R_OK | os.W_OK),
    reason="needs read and write access to /dev/cpu_dma_latency (root here)",
)
def test_the_latency_hold_sets_the_kernels_target_to_zero_while_open_and_lifts_it(
    latency_requests_open: Callable[[int], int],
) -> None:
    # The kernel's target is the least of all open requests, and other processes (a parallel
    # test's `run`) may hold one too: our own request is the open file in this process.
    assert realtime.cpu_latency_request_us() is not None
    assert latency_requests_open(os.getpid()) == 0
    with realtime.CpuWakeLatencyHold() as hold:
        assert hold.held and hold.message is None
        assert realtime.cpu_latency_request_us() == 0
        hold.acquire()  # idempotent: still one request
        assert hold.held and latency_requests_open(os.getpid()) == 1
    assert not hold.held
    assert latency_requests_open(os.getpid()) == 0


def test_the_latency_hold_explains_a_refusal_and_never_raises(tmp_path: Path) -> None:
    missing = tmp_path / "cpu_dma_latency"
    hold = realtime.CpuWakeLatencyHold(str(missing))
    assert hold.acquire() is False
    assert not hold.held
    assert hold.message is not None
    assert str(missing) in hold.message and "udev" in hold.message and "root" in hold.message
    hold.release()  # harmless when nothing is held
    # Refused even for root: a directory cannot be opened for writing.
    with realtime.CpuWakeLatencyHold(str(tmp_path)) as refused:
        assert not refused.held and "Is a directory" in (refused.message or "")
