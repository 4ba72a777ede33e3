"""Probe: is this machine quiet enough for tools/bench/loop.py's figures to mean anything?

A loop on one CPU at 200 Hz that sleeps until 2 ms before each deadline and then spins (the
scheduler's own pattern), under SCHED_FIFO and the 0 µs CPU wake-up latency hold where the OS
permits (as `robotctl run` and loop.py's own loop run; `latency_hold` says whether it was held).
It reports how late the sleeps wake (`sleep_overshoot_*_us`: the host's wake-up latency) and the
stalls seen while spinning (`stalls_per_s`, `stolen_fraction`: time the thread was not running
although it was runnable; `long_stalls_per_s`: stalls of half a 1 kHz period or more). A quiet
host (`quiet`) keeps the overshoot p99 well under the 2 ms spin margin and has fewer than 2 long
stalls a second; else the loop benchmark measures the host's stalls, not the scheduler (its p99
ratio tends to 1: at 1 kHz a long stall makes a tick skip its slot).

    python tools/bench/host_noise.py --json [--seconds 5]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import bench_args
import numpy as np

from robot_ctl.control.realtime import CpuWakeLatencyHold, enable_realtime

PERIOD_NS = 5_000_000  # 200 Hz
SPIN_NS = 2_000_000  # the scheduler's default spin margin at 200 Hz
STALL_NS = 50_000  # a clock step this long while spinning is a stall
QUIET_OVERSHOOT_P99_US = 1000.0  # half the spin margin: a quiet host by this probe's measure
LONG_STALL_NS = 500_000  # half a 1 kHz period: a stall this long makes a 1 kHz tick late
QUIET_LONG_STALLS_PER_S = 2.0
"""At 1 kHz each long stall spoils about two tick intervals: more than 2 per second puts the
scheduler's interval-error p99 (10 intervals per second) into the host's stalls."""


def probe(seconds: float) -> dict[str, Any]:
    """Run the probe for `seconds` s; figures in µs, counts per second of spinning."""
    refused = enable_realtime(switch_interval_s=None).message  # as `robotctl run` pins its loop
    with CpuWakeLatencyHold() as hold:
        return _probe(seconds, refused, hold.held)


def _probe(seconds: float, refused: str | None, latency_hold: bool) -> dict[str, object]:
    clock = time.perf_counter_ns
    overshoot: list[int] = []
    stalls: list[int] = []
    spun_ns = 0
    deadline = clock() + PERIOD_NS
    end = clock() + int(seconds * 1e9)
    while deadline < end:
        wake_at = deadline - SPIN_NS
        remaining = wake_at - clock()
        if remaining > 0:
            time.sleep(remaining / 1e9)
        last = clock()
        overshoot.append(max(0, last - wake_at))
        start = last
        while last < deadline:
            now = clock()
            if now - last > STALL_NS:
                stalls.append(now - last)
            last = now
        spun_ns += last - start
        deadline += PERIOD_NS
    over = np.array(overshoot, dtype=float) / 1e3
    stall = np.array(stalls or [0], dtype=float) / 1e3
    p99 = float(np.percentile(over, 99))
    spun_s = max(spun_ns / 1e9, 1e-9)
    long_per_s = sum(1 for ns in stalls if ns >= LONG_STALL_NS) / spun_s
    return {
        "bench": "host_noise",
        "seconds": seconds,
        "realtime": refused or "SCHED_FIFO on one CPU",
        "latency_hold": latency_hold,
        "sleep_overshoot_p50_us": round(float(np.percentile(over, 50)), 1),
        "sleep_overshoot_p99_us": round(p99, 1),
        "sleep_overshoot_max_us": round(float(over.max()), 1),
        "stalls_per_s": round(len(stalls) / spun_s, 1),
        "long_stalls_per_s": round(long_per_s, 2),
        "stall_max_us": round(float(stall.max()), 1),
        "stolen_fraction": round(sum(stalls) / max(spun_ns, 1), 4),
        "quiet": p99 < QUIET_OVERSHOOT_P99_US and long_per_s < QUIET_LONG_STALLS_PER_S,
    }


MIN_SECONDS = 0.1


def main(argv: list[str] | None = None) -> int:
    """Print the probe's figures (one JSON object with --json). Returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--seconds", type=bench_args.positive_float, default=5.0, help="how long to probe (s)"
    )
    args = parser.parse_args(argv)
    if args.seconds < MIN_SECONDS:
        parser.error(f"--seconds must be at least {MIN_SECONDS:g} (enough 200 Hz sleeps to rank)")
    report = probe(args.seconds)
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"sleep overshoot p50/p99/max {report['sleep_overshoot_p50_us']}/"
            f"{report['sleep_overshoot_p99_us']}/{report['sleep_overshoot_max_us']} µs; "
            f"{report['stalls_per_s']} stalls/s while spinning (max {report['stall_max_us']} µs, "
            f"{report['long_stalls_per_s']}/s over {LONG_STALL_NS // 1000} µs, "
            f"{100 * report['stolen_fraction']:.1f} % stolen); "
            f"{'quiet' if report['quiet'] else 'NOT quiet: loop.py figures measure the host'}"
        )
    return 0


if __name__ == "__main__":
    bench_args.run(main)
