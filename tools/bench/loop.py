"""Benchmark: our fixed-rate scheduler against a pypot-style `sleep(period − elapsed)` loop.

For each rate (200 Hz and 1000 Hz by default) it runs, in the same process, our
`FixedRateScheduler` and the baseline loop for `--seconds` each, taking turns in segments of
`--segment-s` (so that bursts of load on a shared machine hit both alike), both doing the same
work per tick (the full n = 8 control tick below, or a fixed busy-wait with `--work spin`).
Ours runs as `robotctl run` runs it, under `robot_ctl.control.realtime` (SCHED_FIFO, a pinned
CPU and the 0 µs CPU wake-up latency hold where the OS permits). The baseline runs as pypot runs
it, on normal time-sharing on any CPU with no hold (`baseline_*`), and a third time under all our
real-time settings (`rt_baseline_*`: what the sleep and spin and the absolute deadlines add on
their own). `--no-realtime` runs all on normal time-sharing without the hold (and the
`rt_baseline_*` keys are null: there is no third loop). For each it reports:

- interval error |t_k − t_(k−1) − period| between consecutive tick starts: p50/p99/max in µs
  (nearest rank, as `robot_ctl.control.stats`; null, and the target not met, without intervals);
- lateness against the absolute schedule start + k·period (k = the tick's slot: ours skips missed
  slots, the baseline has no notion of them, so its k is the count of ticks done);
- drift after the run: `drift_periods` = how many periods behind the ideal schedule the last tick
  was (the ideal slot at its time minus the slot it served). The baseline falls behind by its
  sleep overshoot every tick; ours stays on its slots (0). `missed_ticks` = ideal ticks in the
  run (deadlines before its end) minus ticks done: for the baseline its drift again, for ours
  the ticks skipped by the overrun policy (the host stalling the loop for over a period).

Both loops call the same `TrialRunner` per rate, its slots continuing from segment to segment
(the slot numbers of each segment's loop are shifted on from the last slot served), so no
segment starts with a slew ramp back to slot 0 that `robotctl run` never commands.

Then `tick_cpu`: the CPU time (thread CPU clock, µs) of one full tick for n = 8, paced at 1 kHz
by our scheduler, over `--cpu-ticks` ticks of a fresh `TrialRunner` from slot 0, as `robotctl run`
starts its gait after the ramp in (which ends at the gait's first pose): `TrialRunner.gait_tick`
(SYNC_WRITE through dynamixel-sdk to a virtual U2D2 in another process → encode `cmd` → hand-off
to the sidecar process that publishes over zenoh and records to MCAP; with gait → joint map →
slew limit and limit check on the ticks the cycle table does not serve). The two kinds of tick
cost very differently, so each is reported on its own (`table_ticks`, `table_p50_us`: rows of
the cycle table; `computed_ticks`, `computed_p50_us`: computed, the first ticks until the
command settles into the table's and each tick after a skipped slot), with the p50 and p99 of
all. `tick_cpu_us` is the mean over all those ticks — the CPU per tick `robotctl run` spends with
this mix — and the target (`TARGET_TICK_CPU_US`) is judged on it.

Flags are checked before the emulator and sidecar start: rates within 1..1000 Hz (what the
scheduler and `robotctl run` take), `--seconds` ≥ `MIN_SECONDS`, `--segment-s` ≥ `MIN_SEGMENT_S`
with at least `MIN_SEGMENT_TICKS` ticks per segment and `MIN_INTERVALS` intervals per loop at every
rate, `--cpu-ticks` ≥ `MIN_CPU_TICKS`. Exit 0 (the targets are reported, not judged by the exit
code), 2 for a bad flag, 3 when the benchmark broke.

    python tools/bench/loop.py --json                 # 2 rates × (ours + baseline) × 20 s
    python tools/bench/loop.py --json --seconds 2     # quick run
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_args
from bus import emulator_process

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.realtime import CpuWakeLatencyHold, enable_realtime, reset_to_normal
from robot_ctl.control.scheduler import MAX_HZ, MIN_HZ, FixedRateScheduler
from robot_ctl.control.stats import nearest_rank_percentiles
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.gait import parse_gait
from robot_ctl.hal.dynamixel_bus import DynamixelBus
from robot_ctl.sidecar import RecordSpec, SidecarLink, SidecarSpec, TelemetrySpec

TWO_PI = 2.0 * math.pi
N_MODULES = 8
GAIT = "body60"
GAIT_FREQ_HZ = 0.5
TARGET_RATIO = {200.0: 5.0, 1000.0: 2.0}
TARGET_TICK_CPU_US = 150.0  # mean CPU per tick as `robotctl run` ticks (µs)
MIN_SECONDS = 1.0  # per loop and rate
MIN_SEGMENT_S = 0.25
MIN_SEGMENT_TICKS = 10  # ticks per segment at each rate
MIN_INTERVALS = 100  # tick intervals per loop and rate: a p99 of fewer is one of the few largest
MIN_CPU_TICKS = 100


# -- the work of one tick ------------------------------------------------------------------------


class FullTick:
    """One gait tick of `robotctl run` for n = 8 on the real path, per loop rate.

    `TrialRunner.gait_tick` (gait → joint map → slew limit and limit check → one SYNC_WRITE →
    encode `cmd` → hand-off), with `DynamixelBus` on a virtual U2D2 in another process
    (`robotctl sim bus`, so its emulation is not the controller's CPU time) and the sidecar of
    `robotctl run` (zenoh telemetry on loopback and an MCAP recording) taking the messages.
    """

    def __init__(self, stack: ExitStack, workdir: Path) -> None:
        self.robot = load_robot(default_robot_path(N_MODULES))
        ids = self.robot.all_servo_ids()
        port = stack.enter_context(emulator_process(len(ids), 1_000_000, False, first_id=ids[0]))
        self.bus = stack.enter_context(DynamixelBus(port))
        self.bus.set_torque(ids, True)
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
        spec = SidecarSpec(
            telemetry=TelemetrySpec(self.robot.name, "{}", listen=[endpoint]),
            record=RecordSpec(str(workdir / "bench.mcap"), {"bench": "tools/bench/loop.py"}),
        )
        self.link = stack.enter_context(SidecarLink(spec))
        self.stages = FixedRateScheduler(1000.0)  # collects the stage timers only
        self._ticks: dict[float, RunnerTick] = {}

    def runner(self, hz: float) -> TrialRunner:
        """A fresh `TrialRunner` at `hz` set points/s on this bus and sidecar (slot 0 next)."""
        plan = TrialPlan(self.robot, parse_gait(GAIT), hz=hz, freq_hz=GAIT_FREQ_HZ)
        return TrialRunner(self.bus, plan, self.link.send)

    def for_rate(self, hz: float) -> RunnerTick:
        """The tick at `hz` set points/s: a function of (schedule slot, deadline ns), one
        runner per rate whose slots continue across the loops' segments."""
        tick = self._ticks.get(hz)
        if tick is None:
            tick = self._ticks[hz] = RunnerTick(self.runner(hz), self)
        return tick


class RunnerTick:
    """`TrialRunner.gait_tick` for a loop's (slot, deadline ns), its slots continuing.

    Each segment's loop counts its slots from 0; a runner given slot 0 again after slot k would
    compute a slew ramp from slot k's pose back to slot 0's, which `robotctl run` never does. So a
    slot that is not past the last one given starts a new segment, shifted on to follow the last
    slot served; within a segment the loop's own slots (and the skips between them) are kept.
    """

    def __init__(self, runner: TrialRunner, full: FullTick) -> None:
        self.runner = runner
        self._full = full
        self._offset = 0
        self._last_given = -1
        self._last_slot = -1

    def __call__(self, index: int, deadline_ns: int) -> None:
        if index <= self._last_given:  # a new segment: continue after the last slot served
            self._offset = self._last_slot + 1 - index
        self._last_given = index
        self._last_slot = index + self._offset
        self.runner.gait_tick(self._last_slot, deadline_ns, self._full.stages)


def spin_work(work_ns: int) -> Callable[[int, int], None]:
    """A fixed busy-wait of `work_ns` per tick (the `--work spin` workload)."""

    def run(_index: int, _deadline_ns: int) -> None:
        end = time.perf_counter_ns() + work_ns
        while time.perf_counter_ns() < end:
            pass

    return run


# -- the two loops -------------------------------------------------------------------------------


def _summary_us(values_ns: np.ndarray) -> dict[str, float | None]:
    """Nearest-rank p50 and p99 and the max of `values_ns` in µs; None for each when empty
    (nothing measured is no figure)."""
    if values_ns.size == 0:
        return {"p50_us": None, "p99_us": None, "max_us": None}
    p50, p99 = nearest_rank_percentiles(values_ns, (50.0, 99.0))
    return {
        "p50_us": round(float(p50) / 1e3, 2),
        "p99_us": round(float(p99) / 1e3, 2),
        "max_us": round(float(values_ns.max()) / 1e3, 2),
    }


def _ideal_ticks(duration_ns: int, period_ns: float) -> int:
    """Deadlines start + k·period strictly before start + duration."""
    return math.floor((duration_ns - 1) / period_ns) + 1


def _slot_at(elapsed_ns: int, period_ns: float) -> int:
    """The ideal schedule's slot (latest deadline) at `elapsed_ns` after the start."""
    return math.floor(elapsed_ns / period_ns)


def run_ours(hz: float, seconds: float, work: Callable[[int, int], None]) -> dict:
    """Our scheduler for `seconds`: tick times, lateness, drift, overruns."""
    sched = FixedRateScheduler(hz)
    period = sched.period_ns
    capacity = int(seconds * hz) + 16
    t = np.zeros(capacity, dtype=np.int64)
    late = np.zeros(capacity, dtype=np.int64)
    n = 0
    duration_ns = int(seconds * 1e9)
    end_ns = 0
    last_index = -1
    for tick in sched.ticks():
        if n == 0:
            assert sched.start_ns is not None  # set when the first tick is handed out
            end_ns = sched.start_ns + duration_ns
        if tick.t_ns >= end_ns or n >= capacity:
            break
        t[n] = tick.t_ns
        late[n] = tick.lateness_ns
        last_index = tick.index
        n += 1
        work(tick.index, tick.deadline_ns)
    assert sched.start_ns is not None  # set by the first tick
    return _segment(t[:n], late[:n], duration_ns, period, sched.start_ns, last_index) | {
        "overruns": sched.overrun_count,
        "skipped": sched.skipped_count,
    }


def run_baseline(hz: float, seconds: float, work: Callable[[int, int], None]) -> dict:
    """pypot-style loop: work, then time.sleep(period − elapsed); no notion of deadlines."""
    period_s = 1.0 / hz
    period = 1e9 / hz
    capacity = int(seconds * hz) + 16
    t = np.zeros(capacity, dtype=np.int64)
    late = np.zeros(capacity, dtype=np.int64)
    duration_ns = int(seconds * 1e9)
    start = time.monotonic_ns()
    end_ns = start + duration_ns
    n = 0
    while n < capacity:
        t0 = time.monotonic_ns()
        if t0 >= end_ns:
            break
        t[n] = t0
        ideal_deadline = start + round(n * period)
        late[n] = t0 - ideal_deadline
        work(n, ideal_deadline)
        n += 1
        elapsed = (time.monotonic_ns() - t0) / 1e9
        remaining = period_s - elapsed
        if remaining > 0:
            time.sleep(remaining)
    return _segment(t[:n], late[:n], duration_ns, period, start, n - 1) | {
        "overruns": 0,
        "skipped": 0,
    }


def _segment(
    t: np.ndarray, late: np.ndarray, duration_ns: int, period: float, start: int, last_slot: int
) -> dict:
    """One loop's segment from its tick times and lateness (ns): intervals, ticks, drift."""
    ideal = _ideal_ticks(duration_ns, period)
    return {
        "intervals_ns": np.abs(np.diff(t) - period),
        "late_ns": late,
        "ticks": t.size,
        "ideal_ticks": ideal,
        "missed_ticks": ideal - t.size,
        "drift_periods": _slot_at(int(t[-1]) - start, period) - last_slot,
    }


def _p99_ratio(baseline_p99_us: float | None, ours_p99_us: float | None) -> float | None:
    """baseline p99 / ours (floored at 1 ns), rounded; None when either is not measured."""
    if baseline_p99_us is None or ours_p99_us is None:
        return None
    return round(baseline_p99_us / max(ours_p99_us, 1e-3), 1)


def merge_segments(parts: list[dict], drift_adds_up: bool) -> dict:
    """One result from segments run in turn: intervals and lateness pooled, counts summed; the
    drift summed (`drift_adds_up`: a loop that falls behind keeps falling) or its max."""
    drifts = [p["drift_periods"] for p in parts]
    return {
        "interval": _summary_us(np.concatenate([p["intervals_ns"] for p in parts])),
        "lateness": _summary_us(np.concatenate([p["late_ns"] for p in parts])),
        "drift_periods": sum(drifts) if drift_adds_up else max(drifts),
        "intervals": sum(p["intervals_ns"].size for p in parts),
        **{
            key: sum(p[key] for p in parts)
            for key in ("ticks", "ideal_ticks", "missed_ticks", "overruns", "skipped")
        },
    }


def measure_tick_cpu(full: FullTick, ticks: int) -> dict[str, Any]:
    """Thread CPU time (µs) of the full tick over `ticks` ticks of a fresh runner from slot 0,
    paced at 1 kHz by our scheduler (as `robotctl run` runs its gait after the ramp in): table
    and computed ticks on their own (count, p50), the mean and p50/p99 of all (nearest rank).

    The stage times (wall clock, as `robotctl run` reports them) come from the same ticks.
    """
    runner = full.runner(1000.0)
    sched = FixedRateScheduler(1000.0)
    stages = FixedRateScheduler(1000.0)
    cpu = time.thread_time_ns
    totals: list[int] = []
    wall: list[int] = []
    from_table: list[bool] = []
    for tick in sched.ticks():
        served = runner.table_ticks
        c0, w0 = cpu(), time.perf_counter_ns()
        runner.gait_tick(tick.index, tick.deadline_ns, stages)
        totals.append(cpu() - c0)
        wall.append(time.perf_counter_ns() - w0)
        from_table.append(runner.table_ticks > served)
        if len(totals) >= ticks:
            break
    arr = np.array(totals, dtype=np.int64)
    table = np.array(from_table, dtype=bool)

    def p50_us(values: np.ndarray) -> float | None:
        return round(nearest_rank_percentiles(values, (50.0,))[0] / 1e3, 1) if values.size else None

    p50, p99 = nearest_rank_percentiles(arr, (50.0, 99.0))
    names = stages.stats.stages.items()
    return {
        "ticks": len(totals),
        "table_ticks": int(table.sum()),
        "table_p50_us": p50_us(arr[table]),
        "computed_ticks": int((~table).sum()),
        "computed_p50_us": p50_us(arr[~table]),
        "skipped": sched.skipped_count,
        "mean_us": round(float(arr.mean()) / 1e3, 1),
        "p50_us": round(p50 / 1e3, 1),
        "p99_us": round(p99 / 1e3, 1),
        "wall_p50_us": round(float(np.median(wall)) / 1e3, 1),
        "stage_wall_p50_us": {name: round(stage.run.p50_us, 1) for name, stage in names},
    }


def stats_snapshot_cost_us(repeats: int = 20) -> float:
    """Wall time of one `FixedRateScheduler.stats` snapshot with six full series (µs)."""
    sched = FixedRateScheduler(1000.0, spin_s=0.0)
    for n, _tick in enumerate(sched.ticks()):
        for stage in ("gait", "safety", "write", "read"):
            sched.record_stage(stage, 10_000 + n)
        if n >= 1200:
            break
    t0 = time.perf_counter_ns()
    for _ in range(repeats):
        _ = sched.stats
    return round((time.perf_counter_ns() - t0) / repeats / 1e3, 1)


# -- main ----------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print a report (or one JSON object with --json). Returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--seconds",
        type=bench_args.at_least(MIN_SECONDS, " s"),
        default=20.0,
        help=f"per loop and rate (s, at least {MIN_SECONDS:g}; default 20)",
    )
    parser.add_argument(
        "--segment-s",
        type=bench_args.at_least(MIN_SEGMENT_S, " s"),
        default=2.0,
        help=f"the loops take turns in segments this long (s, at least {MIN_SEGMENT_S:g})",
    )
    parser.add_argument(
        "--rates", default="200,1000", help=f"comma-separated rates in Hz ({MIN_HZ:g}..{MAX_HZ:g})"
    )
    parser.add_argument(
        "--work",
        choices=("tick", "spin"),
        default="tick",
        help="per-tick work in both loops: the full n=8 tick, or a busy-wait of --work-us",
    )
    parser.add_argument(
        "--work-us", type=bench_args.positive_float, default=100.0, help="busy-wait for --work spin"
    )
    parser.add_argument(
        "--cpu-ticks",
        type=bench_args.int_in(MIN_CPU_TICKS, 10**7),
        default=3000,
        help=f"ticks for tick_cpu_us (at least {MIN_CPU_TICKS}; default 3000)",
    )
    parser.add_argument("--no-realtime", action="store_true", help="skip SCHED_FIFO/affinity")
    parser.add_argument(
        "--switch-interval",
        type=bench_args.positive_float,
        default=None,
        help="GIL switch interval in s (default: robot_ctl.control.realtime's)",
    )
    args = parser.parse_args(argv)
    try:
        rates = [bench_args.positive_float(r) for r in args.rates.split(",") if r.strip()]
    except argparse.ArgumentTypeError as err:
        parser.error(f"--rates: {err}")
    if not rates:
        parser.error("--rates: give at least one rate in Hz, e.g. 200,1000")
    segments = max(1, round(args.seconds / args.segment_s))
    seg_s = args.seconds / segments
    for hz in rates:
        if not MIN_HZ <= hz <= MAX_HZ:
            parser.error(f"--rates: {hz:g} Hz is outside {MIN_HZ:g}..{MAX_HZ:g} Hz, e.g. 200,1000")
        if seg_s * hz < MIN_SEGMENT_TICKS:
            parser.error(
                f"--segment-s: {seg_s:g} s segments hold under {MIN_SEGMENT_TICKS} ticks at "
                f"{hz:g} Hz: pass --segment-s {MIN_SEGMENT_TICKS / hz:g} or more"
            )
        if segments * (math.floor(seg_s * hz) - 1) < MIN_INTERVALS:
            parser.error(
                f"--seconds: {args.seconds:g} s gives under {MIN_INTERVALS} tick intervals per "
                f"loop at {hz:g} Hz: pass --seconds {(MIN_INTERVALS + 2 * segments) / hz:g} or more"
            )
    cpus = _cpu_count()  # before the loop thread is pinned

    with ExitStack() as stack, tempfile.TemporaryDirectory(prefix="robotctl-bench-") as tmp:
        # As in `robotctl run`: the emulator and the sidecar are other processes, started first.
        full = FullTick(stack, Path(tmp))
        realtime: dict[str, Any] = {"applied": False}
        if args.switch_interval is not None:
            sys.setswitchinterval(args.switch_interval)  # for every loop alike
        latency = CpuWakeLatencyHold()  # held only while a loop runs under our settings
        stack.callback(latency.release)

        def realtime_on() -> None:
            if not args.no_realtime:
                rt = enable_realtime(switch_interval_s=None)
                latency.acquire()
                messages = [m for m in (rt.message, latency.message) if m]
                realtime.update(
                    applied=not messages,
                    fifo=rt.fifo,
                    cpus=sorted(rt.cpus) if rt.cpus else None,
                    latency_hold=latency.held,
                    switch_interval_s=rt.switch_interval_s,
                    message="; ".join(messages) or None,
                )

        def realtime_off() -> None:
            reset_to_normal()
            latency.release()

        realtime_on()
        for _ in range(200):  # warm up caches, numpy dispatch, the bus and the sidecar
            full.for_rate(1000.0)(0, time.monotonic_ns())
            time.sleep(0.001)
        gc.collect()  # as `robotctl run` does: no full collection pauses during the loops
        gc.freeze()

        results = []
        for hz in rates:
            work: Callable[[int, int], None] = (
                full.for_rate(hz) if args.work == "tick" else spin_work(int(args.work_us * 1e3))
            )
            # Alternate the two loops in short segments so that both meet the same bursts of
            # load on a shared machine.
            loops: dict[str, tuple[Callable[[], None], Callable[..., dict]]] = {
                "ours": (realtime_on, run_ours),
                "baseline": (realtime_off, run_baseline),
            }
            if not args.no_realtime:
                loops["rt_baseline"] = (realtime_on, run_baseline)
            parts: dict[str, list[dict]] = {name: [] for name in loops}
            names = list(loops)
            for k in range(segments):
                for name in names[k % len(names) :] + names[: k % len(names)]:  # rotate the order
                    settings, run = loops[name]
                    settings()
                    parts[name].append(run(hz, seg_s, work))
            realtime_on()
            ours = merge_segments(parts["ours"], drift_adds_up=False)
            base = merge_segments(parts["baseline"], drift_adds_up=True)
            ours_p99 = ours["interval"]["p99_us"]
            ratio = _p99_ratio(base["interval"]["p99_us"], ours_p99)
            # The third loop runs only under our real-time settings: none with --no-realtime.
            rt: dict[str, Any] = dict.fromkeys(
                ("rt_baseline_p50_us", "rt_baseline_p99_us", "rt_baseline_drift_periods")
            )
            if "rt_baseline" in parts:
                rt_base = merge_segments(parts["rt_baseline"], drift_adds_up=True)
                rt.update(
                    rt_baseline_p50_us=rt_base["interval"]["p50_us"],
                    rt_baseline_p99_us=rt_base["interval"]["p99_us"],
                    rt_baseline_drift_periods=rt_base["drift_periods"],
                )
            rt["rt_baseline_p99_ratio"] = _p99_ratio(rt["rt_baseline_p99_us"], ours_p99)
            results.append(
                {
                    "hz": hz,
                    **ours["interval"],
                    "lateness_p99_us": ours["lateness"]["p99_us"],
                    "drift_periods": ours["drift_periods"],
                    "baseline_p99_us": base["interval"]["p99_us"],
                    "baseline_drift_periods": base["drift_periods"],
                    "missed_ticks": ours["missed_ticks"],
                    "baseline_missed_ticks": base["missed_ticks"],
                    "baseline_p50_us": base["interval"]["p50_us"],
                    "baseline_max_us": base["interval"]["max_us"],
                    "baseline_lateness_p99_us": base["lateness"]["p99_us"],
                    **rt,
                    "ticks": ours["ticks"],
                    "baseline_ticks": base["ticks"],
                    "ideal_ticks": ours["ideal_ticks"],
                    "intervals": ours["intervals"],
                    "baseline_intervals": base["intervals"],
                    "overruns": ours["overruns"],
                    "skipped": ours["skipped"],
                    "segments": segments,
                    "spin_margin_us": round(FixedRateScheduler(hz).spin_margin_s * 1e6, 1),
                    "p99_ratio": ratio,
                    "target_ratio": TARGET_RATIO.get(hz),
                    "target_met": ratio is not None
                    and min(ours["intervals"], base["intervals"]) >= MIN_INTERVALS
                    and ratio >= TARGET_RATIO.get(hz, 1.0)
                    and ours["drift_periods"] < 1,
                }
            )
        tick_cpu = measure_tick_cpu(full, args.cpu_ticks)
        tick_cpu["target_us"] = TARGET_TICK_CPU_US
        tick_cpu["target_on"] = "mean_us"
        tick_cpu["target_met"] = tick_cpu["mean_us"] <= TARGET_TICK_CPU_US
        sidecar = full.link.close()
        handoff = {"sent": full.link.sent, "lost": full.link.lost, "sidecar": sidecar}

    report = {
        "bench": "loop",
        "seconds": args.seconds,
        "work": args.work if args.work == "tick" else f"spin {args.work_us:g} us",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": cpus,
        "realtime": realtime,
        "rates": results,
        "tick_cpu_us": tick_cpu["mean_us"],
        "tick_cpu": tick_cpu,
        "handoff": handoff,
        "stats_snapshot_us": stats_snapshot_cost_us(),
    }
    if args.json:
        print(json.dumps(report))
    else:
        for r in results:
            print(
                f"{r['hz']:6g} Hz  interval error p50/p99/max {r['p50_us']}/{r['p99_us']}/"
                f"{r['max_us']} µs (baseline p99 {r['baseline_p99_us']} µs, ×{r['p99_ratio']}); "
                f"lateness p99 {r['lateness_p99_us']} µs; drift {r['drift_periods']} periods "
                f"(baseline {r['baseline_drift_periods']}); {r['skipped']} ticks skipped; "
                f"baseline under our real-time settings p99 {r['rt_baseline_p99_us']} µs "
                f"(×{r['rt_baseline_p99_ratio']}); target met: {r['target_met']}"
            )
        print(
            f"tick CPU n={N_MODULES}: mean {tick_cpu['mean_us']} µs (target ≤ "
            f"{TARGET_TICK_CPU_US:g}: {tick_cpu['target_met']}); {tick_cpu['table_ticks']} "
            f"table ticks p50 {tick_cpu['table_p50_us']} µs, {tick_cpu['computed_ticks']} "
            f"computed p50 {tick_cpu['computed_p50_us']} µs"
        )
    return 0


def _cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


if __name__ == "__main__":
    bench_args.run(main)
