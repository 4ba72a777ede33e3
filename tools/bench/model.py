"""Benchmark: the performance-space sweep (batched Newton) against a naive per-point solver.

The sweep is the issue's: n = 4 and 8, Θ_body 0:90:5 × Θ_leg 0:60:5 (2 × 247 gaits), 256 phase
steps per cycle (`DEFAULT_PHASES_PER_CYCLE`, as `robotctl model sweep`) plus the contact
switches. `sweep_s` is its wall time through `run_sweep` (solver, kinematics, slip and clearance
statistics included).

The baseline solves the same quasi-static problems one phase point at a time: the same safeguarded
Newton method with ε continuation, called with a batch of one, in a Python loop. It runs on a
subset of the gaits (`--naive-gaits` per n, spread over the grid) and is scaled by the number of
gaits to the full grid (`naive_sweep_s`). Both are checked to give the same twists first.

    python tools/bench/model.py --json
"""

from __future__ import annotations

import argparse
import json
import math
import time

import bench_args
import numpy as np

from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.model.friction import TwistProblem, solve_twists
from robot_ctl.model.geometry import RobotGeometry
from robot_ctl.model.kinematics import sample_shapes
from robot_ctl.model.performance import run_sweep
from robot_ctl.model.quasistatic import (
    DEFAULT_PHASES_PER_CYCLE,
    cycle_nodes,
    solve_phase_twists,
    stance_weights,
)

MODULES = (4, 8)
BODY_DEG = np.arange(0.0, 90.1, 5.0)
LEG_DEG = np.arange(0.0, 60.1, 5.0)
PHASES = DEFAULT_PHASES_PER_CYCLE  # as `robotctl model sweep` runs by default
TARGET_S = 30.0


def grid_gaits() -> list[GaitParams]:
    """The 19 × 13 gaits of the sweep."""
    return [
        GaitParams(f"b{b:g}_l{lg:g}", math.radians(b), math.radians(lg))
        for b in BODY_DEG
        for lg in LEG_DEG
    ]


def naive_twists(gait: GaitParams, geometry: RobotGeometry, phases: int) -> tuple[np.ndarray, int]:
    """Twists at every interval midpoint of one gait, solving one phase point per call."""
    gen = GaitGenerator(gait, geometry.n_modules)
    nodes = cycle_nodes(gen, phases)
    mid = 0.5 * (nodes[:-1] + nodes[1:])
    samples = sample_shapes([gen], mid[None, :], geometry)
    feet = samples.shape.feet.reshape(mid.size, -1, 2)
    vel = samples.feet_vel.reshape(mid.size, -1, 2)
    weights = stance_weights(samples.stance, geometry, 0.5).reshape(mid.size, -1)
    out = np.empty((mid.size, 3))
    for k in range(mid.size):
        problem = TwistProblem(feet[k : k + 1], vel[k : k + 1], weights[k : k + 1])
        out[k] = solve_twists(problem).twist[0]
    batched = solve_phase_twists(samples, geometry, 0.5)[0]
    return np.abs(out - batched).max(), mid.size


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--naive-gaits",
        type=bench_args.positive_int,
        default=8,
        help="gaits per n for the baseline",
    )
    args = parser.parse_args(argv)

    gaits = grid_gaits()
    start = time.perf_counter()
    result = run_sweep(MODULES, BODY_DEG, LEG_DEG, phases_per_cycle=PHASES)
    sweep_s = time.perf_counter() - start

    subset = np.linspace(0, len(gaits) - 1, args.naive_gaits).round().astype(int)
    naive_s = 0.0
    worst = 0.0
    points = 0
    for n in MODULES:
        geo = RobotGeometry(n)
        for g in subset:
            t0 = time.perf_counter()
            diff, count = naive_twists(gaits[g], geo, PHASES)
            naive_s += time.perf_counter() - t0
            worst = max(worst, float(diff))
            points += count
    naive_sweep_s = naive_s * len(gaits) / len(subset)

    out = {
        "sweep_s": round(sweep_s, 3),
        "naive_sweep_s": round(naive_sweep_s, 3),
        "speedup": round(naive_sweep_s / sweep_s, 1),
        "target_s": TARGET_S,
        "meets_target": sweep_s < TARGET_S,
        "gaits": len(MODULES) * len(gaits),
        "modules": list(MODULES),
        "phases_per_cycle": PHASES,
        "naive_subset_gaits_per_n": len(subset),
        "naive_subset_phase_points": points,
        "naive_vs_batched_max_twist_diff": worst,
        "best_step_length_m": {
            str(n): float(result.step_length_m[i].max()) for i, n in enumerate(MODULES)
        },
        **bench_args.host_facts(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for key, value in out.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    bench_args.run(main)
