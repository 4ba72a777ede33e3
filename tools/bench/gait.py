"""Benchmark: one gait tick (`GaitGenerator.at`, all modules) against a plain per-module loop.

Both evaluate the same gait at the same phases in the same run, in alternating batches; the
figures are the median over batches of (batch time / calls), in µs per tick. The loop baseline is
the paper's equations in scalar Python (`math`), module by module, returning lists
(`loop_tick_us`); `loop_to_arrays_tick_us` adds turning those lists into the numpy arrays of a
`JointTargets`, which is what the contract returns: the like-for-like baseline. Before timing,
generator and loop are checked to agree.

Ratios (> 1: the vectorised tick is faster, < 1: slower): `speedup_vs_loop` = loop_tick_us /
tick_us (against the bare lists), `speedup_vs_loop_to_arrays` = loop_to_arrays_tick_us / tick_us
(like for like); `faster_than_loop` and `faster_than_loop_to_arrays` say it in words. At small n
numpy's per-call overhead outweighs the per-module work, so the vectorised tick can be slower
than the plain loop (n = 8: about 0.7×) and only the like-for-like ratio is near or above 1; the
target is the absolute `target_tick_us` (`meets_target`). Exit 0 (the target is reported, not
judged by the exit code), 2 for a bad flag, 3 when the benchmark broke.

    python tools/bench/gait.py --json            # n = 8, hybrid60_15 at D = 0.6, ξ = 1.3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time
from collections.abc import Callable

import bench_args
import numpy as np

from robot_ctl.gait import GaitGenerator, GaitParams, JointTargets, parse_gait

TWO_PI = 2.0 * math.pi
TARGET_TICK_US = 20.0


def loop_tick(params: GaitParams, n: int, lag: float, tau_b: float) -> tuple[list, ...]:
    """One tick computed module by module with scalar math: body, leg_l, leg_r, c_l, c_r."""
    sign = params.wave_sign
    d, leg_amp, body_amp = params.duty, params.leg_amp, params.body_amp
    stance_end = TWO_PI * d
    tau_c = tau_b - lag
    body: list[float] = []
    leg_l: list[float] = []
    leg_r: list[float] = []
    c_l: list[float] = []
    c_r: list[float] = []
    for i in range(1, n + 1):
        offset = sign * TWO_PI * params.xi * (i - 1) / n
        if i >= 2:
            body.append(body_amp * math.cos(tau_b - offset))
        for phase, angles, contacts in (
            (tau_c - offset, leg_l, c_l),
            (tau_c - offset + math.pi, leg_r, c_r),
        ):
            u = phase % TWO_PI
            if u < stance_end:
                angles.append(leg_amp * math.cos(u / (2.0 * d)))
                contacts.append(True)
            else:
                angles.append(-leg_amp * math.cos((u - stance_end) / (2.0 * (1.0 - d))))
                contacts.append(False)
    return body, leg_l, leg_r, c_l, c_r


def time_batch(tick: Callable[[float], object], phases: list[float]) -> float:
    """µs per call of `tick` over `phases`."""
    start = time.perf_counter_ns()
    for tau in phases:
        tick(tau)
    return (time.perf_counter_ns() - start) / len(phases) / 1000.0


def max_difference(gen: GaitGenerator, phases: list[float]) -> float:
    """Largest |vectorised − loop| angle over `phases` (rad); raises if contacts differ."""
    worst = 0.0
    for tau in phases:
        fast = gen.at(tau)
        body, leg_l, leg_r, c_l, c_r = loop_tick(gen.params, gen.n_modules, gen.lag, tau)
        for got, want in ((fast.body, body), (fast.leg_l, leg_l), (fast.leg_r, leg_r)):
            worst = max(worst, float(np.max(np.abs(got - np.array(want)))))
        if list(fast.contact_l) != c_l or list(fast.contact_r) != c_r:
            raise bench_args.BenchFailed(
                f"contacts differ between generator and loop at phase {tau}"
            )
    return worst


def run(gait: str, n: int, batches: int, reps: int, xi: float, duty: float) -> dict[str, object]:
    """Measure and return the figures as a JSON-ready dict."""
    params = dataclasses.replace(parse_gait(gait), xi=xi, duty=duty)
    gen = GaitGenerator(params, n)
    phases = [0.0123 + 0.0071 * k for k in range(reps)]  # many different phases, all branches
    diff = max_difference(gen, phases[:2000])

    def loop(tau: float) -> object:
        return loop_tick(params, n, gen.lag, tau)

    def loop_as_arrays(tau: float) -> object:  # what a loop-based `at` returning arrays costs
        body, leg_l, leg_r, c_l, c_r = loop_tick(params, n, gen.lag, tau)
        return JointTargets(
            tau, np.array(body), np.array(leg_l), np.array(leg_r), np.array(c_l), np.array(c_r)
        )

    time_batch(gen.at, phases[:2000])  # warm-up
    time_batch(loop, phases[:2000])
    tick_us, loop_us, loop_arrays_us = [], [], []
    for _ in range(batches):
        tick_us.append(time_batch(gen.at, phases))
        loop_us.append(time_batch(loop, phases))
        loop_arrays_us.append(time_batch(loop_as_arrays, phases))
    sample_phases = np.linspace(0.0, TWO_PI, 1000, endpoint=False)
    sample_us = statistics.median(
        time_batch(lambda _tau: gen.sample(sample_phases), [0.0] * 200) for _ in range(batches)
    )
    tick = statistics.median(tick_us)
    loop_tick_us = statistics.median(loop_us)
    loop_arrays_tick_us = statistics.median(loop_arrays_us)
    return {
        "bench": "gait",
        "gait": params.to_dict(n),
        "n_modules": n,
        "batches": batches,
        "reps_per_batch": reps,
        "tick_us": round(tick, 3),
        "loop_tick_us": round(loop_tick_us, 3),
        "loop_to_arrays_tick_us": round(loop_arrays_tick_us, 3),
        "speedup_vs_loop": round(loop_tick_us / tick, 2),
        "speedup_vs_loop_to_arrays": round(loop_arrays_tick_us / tick, 2),
        "faster_than_loop": tick < loop_tick_us,
        "faster_than_loop_to_arrays": tick < loop_arrays_tick_us,
        "target_tick_us": TARGET_TICK_US,
        "meets_target": tick <= TARGET_TICK_US,
        "tick_us_batches": [round(x, 3) for x in tick_us],
        "loop_tick_us_batches": [round(x, 3) for x in loop_us],
        "loop_to_arrays_tick_us_batches": [round(x, 3) for x in loop_arrays_us],
        "sample_1000_phases_us": round(sample_us, 1),
        "max_abs_diff_rad": diff,
        **bench_args.host_facts(),
    }


def _versus(ratio: object) -> str:
    """`ratio` (baseline time / our time) in words for the text report."""
    assert isinstance(ratio, float)
    verdict = "faster" if ratio > 1 else "slower" if ratio < 1 else "as fast"
    return f"speed-up ×{ratio:g}: the vectorised tick is {verdict}"


def main(argv: list[str] | None = None) -> int:
    """Parse flags, run the benchmark, print the figures (one JSON object with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--gait", default="hybrid60_15", help="gait name (default hybrid60_15)")
    parser.add_argument(
        "--modules", type=bench_args.int_in(3, 64), default=8, help="number of modules (default 8)"
    )
    parser.add_argument(
        "--xi", type=bench_args.positive_float, default=1.3, help="spatial waves (default 1.3)"
    )
    parser.add_argument(
        "--duty", type=bench_args.open_fraction, default=0.6, help="duty factor (default 0.6)"
    )
    parser.add_argument(
        "--batches", type=bench_args.positive_int, default=7, help="timed batches (default 7)"
    )
    parser.add_argument(
        "--reps",
        type=bench_args.positive_int,
        default=20000,
        help="ticks per batch (default 20000)",
    )
    args = parser.parse_args(argv)
    result = run(args.gait, args.modules, args.batches, args.reps, args.xi, args.duty)
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"gait tick, n = {args.modules}: {result['tick_us']} µs (target ≤ {TARGET_TICK_US}), "
            f"plain Python loop {result['loop_tick_us']} µs "
            f"({_versus(result['speedup_vs_loop'])}), "
            f"loop turned into arrays {result['loop_to_arrays_tick_us']} µs "
            f"({_versus(result['speedup_vs_loop_to_arrays'])}), "
            f"sample(1000 phases) {result['sample_1000_phases_us']} µs"
        )
    return 0


if __name__ == "__main__":
    bench_args.run(main)
