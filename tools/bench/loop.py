"""Benchmark: our fixed-rate scheduler against a pypot-style `sleep(period − elapsed)` loop.

For each rate (200 Hz and 1000 Hz by default) it runs, in the same process and one after the
other, our `FixedRateScheduler` and the baseline loop for `--seconds` each, both doing the same
work per tick (the full n = 8 control tick below, or a fixed busy-wait with `--work spin`), both
under the same real-time settings (`robot_ctl.control.realtime`; `--no-realtime` to compare).
For both it reports:

- interval error |t_k − t_(k−1) − period| between consecutive tick starts: p50/p99/max in µs;
- lateness against the absolute schedule start + k·period (k = the tick's slot: ours skips missed
  slots, the baseline has no notion of them, so its k is the count of ticks done);
- drift after the run: `drift_periods` = ideal ticks in the run (deadlines before its end) minus
  ticks done (for ours that is the ticks skipped by the overrun policy); `schedule_lag_periods` =
  how many periods behind the ideal schedule the last tick was (the ideal slot at its time minus
  the slot it served). The baseline falls behind by its sleep overshoot every tick, so both
  grow; ours stays on its slots (lag 0) and only loses the ticks it skipped.

Then `tick_cpu_us`: the CPU time (thread CPU clock) of one full tick for n = 8 (gait → joint map →
slew limit and limit check → SYNC_WRITE on the loopback bus → encode `cmd` → hand-off to the
telemetry thread and the MCAP recorder queue), paced at 1 kHz by our scheduler, median over
`--cpu-ticks` ticks. The parts come from other packages; whatever is missing is listed under
`tick_cpu.missing` and left out.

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

from robot_ctl.control.realtime import enable_realtime
from robot_ctl.control.scheduler import FixedRateScheduler

TWO_PI = 2.0 * math.pi
N_MODULES = 8
GAIT = "body60"
GAIT_FREQ_HZ = 0.5
TARGET_RATIO = {200.0: 5.0, 1000.0: 2.0}
TARGET_TICK_CPU_US = 150.0


# -- the work of one tick ------------------------------------------------------------------------


class FullTick:
    """One control tick for n = 8 built from whatever parts exist (see module docstring).

    `run(index, deadline_ns, start_ns)` does one tick; `stage_cpu_ns` accumulates per-stage
    thread CPU time when `timed` is true. `included` / `missing` name the parts.
    """

    def __init__(self, stack: ExitStack, workdir: Path) -> None:
        self.included: list[str] = []
        self.missing: list[str] = []
        self.stage_cpu_ns: dict[str, list[int]] = {}
        self.timed = False
        self._tick_fns: list[tuple[str, Callable[[dict[str, Any]], None]]] = []
        self._build(stack, workdir)

    def _missing(self, part: str, err: BaseException) -> None:
        self.missing.append(f"{part}: {type(err).__name__}: {err}")

    def _build(self, stack: ExitStack, workdir: Path) -> None:
        generator = jointmap = slew = bus = None
        ids: list[int] = list(range(1, 3 * N_MODULES))
        try:
            from robot_ctl.gait import GaitGenerator, parse_gait

            generator = GaitGenerator(parse_gait(GAIT), N_MODULES)
            self.included.append(f"gait: GaitGenerator(parse_gait({GAIT!r}), {N_MODULES}).at")
        except Exception as err:
            self._missing("robot_ctl.gait.GaitGenerator", err)
        try:
            from robot_ctl.config.robot import default_robot_path, load_robot
            from robot_ctl.control.jointmap import JointMap

            jointmap = JointMap(load_robot(default_robot_path(N_MODULES)))
            ids = [int(i) for i in jointmap.servo_ids]
            self.included.append("mapping: JointMap.to_radians / to_ticks")
        except Exception as err:
            self._missing("robot_ctl.control.jointmap.JointMap", err)
        check_ticks: Callable[..., None] | None = None
        try:
            from robot_ctl.control.safety import SlewLimiter
            from robot_ctl.control.safety import check_ticks as _check

            slew = SlewLimiter(jointmap.robot.safety.max_joint_speed_rad_s if jointmap else 6.0)
            check_ticks = _check
            self.included.append("safety: SlewLimiter.limit + check_ticks")
        except Exception as err:
            self._missing("robot_ctl.control.safety.SlewLimiter", err)
        try:
            from sim_backend.loopback import LoopbackBus

            bus = LoopbackBus(ids=ids)
            bus.open()
            stack.callback(bus.close)
            self.included.append(
                "write: LoopbackBus.write_goals (SYNC_WRITE packet built and parsed by the "
                "emulated servos)"
            )
        except Exception as err:
            self._missing("sim_backend.loopback.LoopbackBus", err)
        encode: Callable[..., bytes] | None = None
        try:
            from robot_ctl import messages

            encode = messages.encode
            self.included.append("encode: messages.encode('cmd', ...)")
        except Exception as err:
            self._missing("robot_ctl.messages.encode", err)
        publish: Callable[[str, bytes], bool] | None = None
        try:
            from robot_ctl.telemetry.publisher import TelemetryPublisher
            from robot_ctl.telemetry.session import make_config, open_session

            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                port = sock.getsockname()[1]
            session = stack.enter_context(open_session(make_config([f"tcp/127.0.0.1:{port}"])))
            telemetry = stack.enter_context(TelemetryPublisher(session, "bench", b"{}"))
            self.telemetry = telemetry
            publish = telemetry.publish
            self.included.append("hand-off: TelemetryPublisher.publish (zenoh on its thread)")
        except Exception as err:
            self._missing("robot_ctl.telemetry.publisher.TelemetryPublisher", err)
        log: Callable[[str, bytes, int], bool] | None = None
        try:
            from robot_ctl.record import TrialRecorder

            recorder = TrialRecorder(workdir / "bench.mcap", {"bench": "tools/bench/loop.py"})
            recorder.start()
            stack.callback(recorder.close)
            self.recorder = recorder
            log = recorder.log
            self.included.append("hand-off: TrialRecorder.log (MCAP on its thread)")
        except Exception as err:
            self._missing("robot_ctl.record.TrialRecorder", err)

        size = len(ids)
        state: dict[str, Any] = {"previous": None}
        omega = TWO_PI * GAIT_FREQ_HZ

        def gait(ctx: dict[str, Any]) -> None:
            tau = omega * (ctx["deadline_ns"] - ctx["start_ns"]) / 1e9
            ctx["tau"] = tau
            ctx["targets"] = generator.at(tau) if generator is not None else None

        def mapping(ctx: dict[str, Any]) -> None:
            if jointmap is not None and ctx["targets"] is not None:
                ctx["pose"] = jointmap.to_radians(ctx["targets"])
            else:
                ctx["pose"] = np.zeros(size)

        def safety(ctx: dict[str, Any]) -> None:
            pose = ctx["pose"]
            if slew is not None:
                previous = state["previous"] if state["previous"] is not None else pose
                pose = slew.limit(previous, pose, ctx["dt_s"])
            state["previous"] = pose
            if jointmap is not None:
                ctx["ticks"] = jointmap.to_ticks(pose)
                if check_ticks is not None:
                    check_ticks(jointmap, ctx["ticks"])
            else:
                ctx["ticks"] = np.full(size, 512, dtype=np.int64)
            ctx["pose"] = pose

        def write(ctx: dict[str, Any]) -> None:
            if bus is not None:
                bus.write_goals(ids, ctx["ticks"].tolist())

        def encode_cmd(ctx: dict[str, Any]) -> None:
            targets = ctx["targets"]
            body: dict[str, Any] = {
                "tick": ctx["index"],
                "phase": ctx["tau"],
                "cycle": ctx["tau"] / TWO_PI,
                "ids": ids,
                "goal_rad": [round(v, 6) for v in ctx["pose"].tolist()],
                "goal_ticks": ctx["ticks"].tolist(),
            }
            if targets is not None:
                body["contact_l"] = targets.contact_l.astype(int).tolist()
                body["contact_r"] = targets.contact_r.astype(int).tolist()
            ctx["payload"] = (
                encode("cmd", body, ctx["deadline_ns"]) if encode is not None else b"{}"
            )

        def handoff(ctx: dict[str, Any]) -> None:
            if publish is not None:
                publish("cmd", ctx["payload"])
            if log is not None:
                log("cmd", ctx["payload"], ctx["deadline_ns"])

        self._tick_fns = [
            ("gait", gait),
            ("mapping", mapping),
            ("safety", safety),
            ("write", write),
            ("encode", encode_cmd),
            ("handoff", handoff),
        ]
        self.stage_cpu_ns = {name: [] for name, _ in self._tick_fns}

    def run(self, index: int, deadline_ns: int, start_ns: int, dt_s: float) -> None:
        """One full tick at schedule slot `index` (deadline and schedule start in ns)."""
        ctx: dict[str, Any] = {
            "index": index,
            "deadline_ns": deadline_ns,
            "start_ns": start_ns,
            "dt_s": dt_s,
        }
        if not self.timed:
            for _, fn in self._tick_fns:
                fn(ctx)
            return
        cpu = time.thread_time_ns
        for name, fn in self._tick_fns:
            t0 = cpu()
            fn(ctx)
            self.stage_cpu_ns[name].append(cpu() - t0)


def spin_work(work_ns: int) -> Callable[[int, int, int, float], None]:
    """A fixed busy-wait of `work_ns` per tick (the `--work spin` workload)."""

    def run(_index: int, _deadline_ns: int, _start_ns: int, _dt_s: float) -> None:
        end = time.perf_counter_ns() + work_ns
        while time.perf_counter_ns() < end:
            pass

    return run


# -- the two loops -------------------------------------------------------------------------------


def _summary_us(values_ns: np.ndarray) -> dict[str, float]:
    if values_ns.size == 0:
        return {"p50_us": 0.0, "p99_us": 0.0, "max_us": 0.0}
    p50, p99 = np.percentile(values_ns, (50.0, 99.0))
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


def run_ours(hz: float, seconds: float, work: Callable[[int, int, int, float], None]) -> dict:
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
            end_ns = sched.start_ns + duration_ns
        if tick.t_ns >= end_ns or n >= capacity:
            break
        t[n] = tick.t_ns
        late[n] = tick.lateness_ns
        last_index = tick.index
        n += 1
        work(tick.index, tick.deadline_ns, sched.start_ns, 1.0 / hz)
    t, late = t[:n], late[:n]
    intervals = np.abs(np.diff(t) - period)
    ideal = _ideal_ticks(duration_ns, period)
    return {
        "interval": _summary_us(intervals),
        "lateness": _summary_us(late),
        "ticks": n,
        "ideal_ticks": ideal,
        "drift_periods": ideal - n,
        "schedule_lag_periods": _slot_at(int(t[-1]) - sched.start_ns, period) - last_index,
        "overruns": sched.overrun_count,
        "skipped": sched.skipped_count,
    }


def run_baseline(hz: float, seconds: float, work: Callable[[int, int, int, float], None]) -> dict:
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
        work(n, ideal_deadline, start, period_s)
        n += 1
        elapsed = (time.monotonic_ns() - t0) / 1e9
        remaining = period_s - elapsed
        if remaining > 0:
            time.sleep(remaining)
    t, late = t[:n], late[:n]
    intervals = np.abs(np.diff(t) - period)
    ideal = _ideal_ticks(duration_ns, period)
    return {
        "interval": _summary_us(intervals),
        "lateness": _summary_us(late),
        "ticks": n,
        "ideal_ticks": ideal,
        "drift_periods": ideal - n,
        "schedule_lag_periods": _slot_at(int(t[-1]) - start, period) - (n - 1),
    }


def measure_tick_cpu(full: FullTick, ticks: int) -> dict[str, Any]:
    """Thread CPU time of the full tick, paced at 1 kHz by our scheduler.

    Even ticks measure the whole tick (one pair of clock reads); odd ticks measure the stages
    (their own clock reads would inflate the total, so they are kept apart).
    """
    sched = FixedRateScheduler(1000.0)
    cpu = time.thread_time_ns
    totals: list[int] = []
    wall: list[int] = []
    for name in full.stage_cpu_ns:
        full.stage_cpu_ns[name].clear()
    for tick in sched.ticks():
        full.timed = tick.index % 2 == 1
        if full.timed:
            full.run(tick.index, tick.deadline_ns, sched.start_ns, 1e-3)
            continue
        c0, w0 = cpu(), time.perf_counter_ns()
        full.run(tick.index, tick.deadline_ns, sched.start_ns, 1e-3)
        totals.append(cpu() - c0)
        wall.append(time.perf_counter_ns() - w0)
        if len(totals) >= ticks:
            break
    full.timed = False
    arr = np.array(totals)
    stages = {
        name: round(float(np.median(v)) / 1e3, 1) for name, v in full.stage_cpu_ns.items() if v
    }
    return {
        "p50_us": round(float(np.median(arr)) / 1e3, 1),
        "mean_us": round(float(arr.mean()) / 1e3, 1),
        "p99_us": round(float(np.percentile(arr, 99)) / 1e3, 1),
        "wall_p50_us": round(float(np.median(wall)) / 1e3, 1),
        "stage_p50_us": stages,
        "ticks": len(totals),
    }


def packet_build_cpu_us(n_servos: int, repeats: int = 2000) -> float | None:
    """Thread CPU time (µs) of building the SYNC_WRITE goal packet alone (ids, ticks → bytes),
    the controller's share of `LoopbackBus.write_goals` (the rest is the emulated servos)."""
    try:
        from sim_backend.protocol1 import build_sync_write
    except Exception:
        return None
    ticks = [512 + k for k in range(n_servos)]
    cpu = time.thread_time_ns
    t0 = cpu()
    for _ in range(repeats):
        entries = [(i + 1, bytes((g & 0xFF, g >> 8))) for i, g in enumerate(ticks)]
        build_sync_write(30, 2, entries)
    return round((cpu() - t0) / repeats / 1e3, 1)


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
    parser.add_argument("--seconds", type=float, default=20.0, help="per loop and rate (s)")
    parser.add_argument("--rates", default="200,1000", help="comma-separated rates in Hz")
    parser.add_argument(
        "--work",
        choices=("tick", "spin"),
        default="tick",
        help="per-tick work in both loops: the full n=8 tick, or a busy-wait of --work-us",
    )
    parser.add_argument("--work-us", type=float, default=100.0, help="busy-wait for --work spin")
    parser.add_argument("--cpu-ticks", type=int, default=3000, help="ticks for tick_cpu_us")
    parser.add_argument("--no-realtime", action="store_true", help="skip SCHED_FIFO/affinity")
    parser.add_argument(
        "--switch-interval",
        type=float,
        default=None,
        help="GIL switch interval in s (default: robot_ctl.control.realtime's)",
    )
    args = parser.parse_args(argv)
    if not args.seconds > 0 or args.cpu_ticks < 1:
        parser.error("--seconds must be > 0 and --cpu-ticks >= 1")
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    cpus = _cpu_count()  # before the loop thread is pinned

    with ExitStack() as stack, tempfile.TemporaryDirectory(prefix="robotctl-bench-") as tmp:
        # Helper threads (zenoh, telemetry, recorder) start before the loop thread goes real-time,
        # so they do not inherit SCHED_FIFO or the loop's CPU.
        full = FullTick(stack, Path(tmp))
        realtime: dict[str, Any] = {"applied": False}
        if not args.no_realtime:
            rt = (
                enable_realtime()
                if args.switch_interval is None
                else enable_realtime(switch_interval_s=args.switch_interval)
            )
            realtime = {
                "applied": rt.message is None,
                "fifo": rt.fifo,
                "cpus": sorted(rt.cpus) if rt.cpus else None,
                "switch_interval_s": rt.switch_interval_s,
                "message": rt.message,
            }
        work = full.run if args.work == "tick" else spin_work(int(args.work_us * 1e3))
        for _ in range(200):  # warm up caches, numpy dispatch, zenoh publishers
            full.run(0, time.monotonic_ns(), time.monotonic_ns(), 0.005)
        gc.collect()  # as `robotctl run` does: no full collection pauses during the loops
        gc.freeze()

        results = []
        for hz in rates:
            ours = run_ours(hz, args.seconds, work)
            base = run_baseline(hz, args.seconds, work)
            ratio = base["interval"]["p99_us"] / max(ours["interval"]["p99_us"], 1e-3)
            results.append(
                {
                    "hz": hz,
                    **ours["interval"],
                    "lateness_p99_us": ours["lateness"]["p99_us"],
                    "drift_periods": ours["drift_periods"],
                    "baseline_p99_us": base["interval"]["p99_us"],
                    "baseline_drift_periods": base["drift_periods"],
                    "schedule_lag_periods": ours["schedule_lag_periods"],
                    "baseline_schedule_lag_periods": base["schedule_lag_periods"],
                    "baseline_p50_us": base["interval"]["p50_us"],
                    "baseline_max_us": base["interval"]["max_us"],
                    "baseline_lateness_p99_us": base["lateness"]["p99_us"],
                    "ticks": ours["ticks"],
                    "baseline_ticks": base["ticks"],
                    "ideal_ticks": ours["ideal_ticks"],
                    "overruns": ours["overruns"],
                    "skipped": ours["skipped"],
                    "p99_ratio": round(ratio, 1),
                    "target_ratio": TARGET_RATIO.get(hz),
                    # Drift target on the schedule position at the end (ticks skipped by the
                    # overrun policy are reported in drift_periods and skipped, not as drift).
                    "target_met": (
                        ratio >= TARGET_RATIO.get(hz, 1.0) and ours["schedule_lag_periods"] < 1
                    ),
                }
            )
        tick_cpu = measure_tick_cpu(full, args.cpu_ticks)
        packet_us = packet_build_cpu_us(3 * N_MODULES - 1)
        tick_cpu["sync_write_packet_build_us"] = packet_us
        write_us = tick_cpu["stage_p50_us"].get("write")
        if packet_us is not None and write_us is not None:
            # The same tick with the bus write replaced by building its packet only: what the
            # controller itself spends (the emulated servos' parsing is not controller work).
            tick_cpu["controller_only_p50_us"] = round(tick_cpu["p50_us"] - write_us + packet_us, 1)
        tick_cpu["included"] = full.included
        tick_cpu["missing"] = full.missing
        tick_cpu["target_us"] = TARGET_TICK_CPU_US
        tick_cpu["target_met"] = tick_cpu["p50_us"] <= TARGET_TICK_CPU_US
        telemetry = getattr(full, "telemetry", None)
        recorder = getattr(full, "recorder", None)
        handoff = {
            "telemetry_published": telemetry.published if telemetry else None,
            "telemetry_dropped": telemetry.dropped if telemetry else None,
        }
        if recorder is not None:
            handoff["recorder_dropped"] = sum(getattr(recorder, "dropped", {}).values())

    report = {
        "bench": "loop",
        "seconds": args.seconds,
        "work": args.work if args.work == "tick" else f"spin {args.work_us:g} us",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": cpus,
        "realtime": realtime,
        "rates": results,
        "tick_cpu_us": tick_cpu["p50_us"],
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
                f"(baseline {r['baseline_drift_periods']})"
            )
        print(f"tick CPU n={N_MODULES}: {tick_cpu['p50_us']} µs (p99 {tick_cpu['p99_us']} µs)")
        if full.missing:
            print("missing parts: " + "; ".join(full.missing))
    return 0


def _cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


if __name__ == "__main__":
    sys.exit(main())
