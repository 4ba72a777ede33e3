"""Benchmark: the simulated world's real-time factor with a Lego field and without (target ≥ 1.5).

`robotctl run --sim` integrates the world in a child process next to the control loop, 1 ms
samples of the servos in batches of `WorldConfig.batch_samples` (40); the simulated OptiTrack can
only serve frames the world has reached, so a world slower than real time makes the recording stale.
This measures that world alone: for each gait and control rate (`--gaits`, `--hz`) the servo
samples of one offline run (`simulate_trial` on a flat floor, `--freq`, `--cycles`, the shipped
robot of `--modules`, ramped from the rest pose as `robotctl run` starts; `--gait-only` starts
in the gait) are fed, a batch at a time as the child feeds them, to a fresh world with
the field and to one without; `rtf_field` and `rtf_flat` are simulated seconds per wall second
of that, `rtf_field_cpu` and `rtf_flat_cpu` per CPU second of this process (each the best of
`--repeats` runs; other work on a shared machine slows the wall clock, less the CPU time).
`rtf_field_backlog_cpu`: the same with all the samples fed at once, as a world that fell behind
gets its backlog (once 0.37 against 2.7 a batch at a time: it could not catch up; the world now
integrates a field in batches of the same size however the samples come).
The field is the paper's board (`--bricks` on 100 × 60 cells of 1.5 cm, `--seed`) placed as
`robotctl run --sim --field` places it; `--leg-reach-mm` and `--swing-stall` are the world's
options of the same names (`tools/lego_field.py --study`).

`meets_target`: the slowest case with the field reaches `TARGET_RTF` in CPU time (the world's
own cost; `run --sim` gives it a CPU of its own), every case over at least `MIN_BATCHES` batches.
Flags are checked before anything runs: `--hz` within 1..1000 and `--freq` within 0.001..5 (what
`robotctl run` takes, with at least 4 set points per cycle), `--seed` 0..2³²−1, and at least
`MIN_GAIT_S` (at most `MAX_GAIT_S`) of gait (`--cycles` / `--freq`). Exit 0 when the target is
met, 1 when not, 2 for a bad flag, 3 when the benchmark broke.

    python tools/bench/world_field.py --json
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time

import bench_args

from robot_ctl.cli.sim_world import FIELD_FROM_EDGE_M
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.config.robot import RobotConfig
from robot_ctl.control.scheduler import MAX_HZ, MIN_HZ
from robot_ctl.gait.names import MAX_FREQ_HZ, MIN_FREQ_HZ, parse_gait
from sim_backend.obstacles import PAPER_BRICKS, ObstacleField
from sim_backend.world import SimWorld, WorldConfig, WorldHistory, simulate_trial

TARGET_RTF = 1.5
MIN_GAIT_S = 0.5  # simulated seconds of gait per case (12 batches of 40 ms at least)
MAX_GAIT_S = 600.0  # ... and at most (the samples of one case are held in memory)
MIN_BATCHES = 10  # batches a case must span for its real-time factor to count
SEED_MAX = 2**32 - 1


def servo_samples(
    robot: RobotConfig, gait: str, hz: float, freq_hz: float, cycles: float, from_rest: bool
) -> WorldHistory:
    """The 1 ms servo samples (times s, joints rad) an offline run of `gait` feeds its world;
    `from_rest`: ramped from the rest pose into the gait first, as `robotctl run` does."""
    trial = simulate_trial(
        robot,
        parse_gait(gait),
        freq_hz,
        cycles,
        hz=hz,
        config=WorldConfig(),
        check_safety=False,
        from_rest=from_rest,
    )
    return trial.world.history()


def realtime_factor(
    robot: RobotConfig,
    config: WorldConfig,
    samples: WorldHistory,
    repeats: int,
    backlog: bool = False,
) -> tuple[float, float, SimWorld]:
    """Simulated seconds per wall second and per CPU second of this process of a world
    integrating `samples` a batch at a time (each the best of `repeats`), and the last world;
    `backlog`: all of them fed at once instead, as a world that fell behind gets them."""
    t, q = samples.t, samples.joints
    size = t.size if backlog else config.batch_samples
    edges = [0, *range(1 + size, t.size, size), t.size]
    wall = cpu = math.inf
    world = SimWorld(robot, config)
    for _ in range(repeats):
        world = SimWorld(robot, config)
        start, start_cpu = time.perf_counter(), time.process_time()
        for a, b in itertools.pairwise(edges):
            world.feed_many(t[a:b], q[a:b])
        world.flush()
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    sim_s = float(t[-1] - t[0])
    return sim_s / wall, sim_s / max(cpu, 1e-9), world


def main(argv: list[str] | None = None) -> int:
    """Check the flags, measure every case, print the figures (one JSON object with --json);
    the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--gaits", default="body60,leg30", help="gaits, comma separated")
    parser.add_argument(
        "--hz",
        default="200,50",
        help=f"control rates (set points per s, {MIN_HZ:g}..{MAX_HZ:g}), comma separated",
    )
    parser.add_argument(
        "--freq",
        type=bench_args.in_range(MIN_FREQ_HZ, MAX_FREQ_HZ, " Hz"),
        default=1.0,
        help=f"gait cycles/s, {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} (default 1)",
    )
    parser.add_argument(
        "--cycles",
        type=bench_args.positive_float,
        default=2.0,
        help=f"gait cycles per case (at least {MIN_GAIT_S:g} s of gait; default 2)",
    )
    parser.add_argument("--modules", type=bench_args.int_in(4, 8), default=6, help="robot n")
    parser.add_argument("--bricks", type=bench_args.int_in(1, 6000), default=PAPER_BRICKS)
    parser.add_argument(
        "--seed",
        type=bench_args.int_in(0, SEED_MAX),
        default=1,
        help=f"random seed of the board, 0..{SEED_MAX} (default 1)",
    )
    parser.add_argument(
        "--leg-reach-mm", type=float, default=0.0, help="world leg reach (mm; 0: tips only)"
    )
    parser.add_argument("--swing-stall", action="store_true", help="world swing stall on")
    parser.add_argument(
        "--gait-only",
        action="store_true",
        help="start in the gait's first pose (default: ramp from the rest pose, as robotctl run)",
    )
    parser.add_argument("--repeats", type=bench_args.positive_int, default=3, help="runs each")
    args = parser.parse_args(argv)
    gaits = [g.strip() for g in args.gaits.split(",") if g.strip()]
    try:
        rates = [bench_args.positive_float(r) for r in args.hz.split(",") if r.strip()]
    except argparse.ArgumentTypeError as err:
        parser.error(f"argument --hz: {err}")
    if not gaits or not rates:
        parser.error("give at least one gait (--gaits) and one rate (--hz)")
    for hz in rates:
        if not MIN_HZ <= hz <= MAX_HZ:
            parser.error(
                f"argument --hz: {hz:g} is outside {MIN_HZ:g}..{MAX_HZ:g} (as robotctl run)"
            )
        if args.freq * 4 > hz:
            parser.error(
                f"argument --hz: {hz:g} gives under 4 set points per gait cycle at --freq "
                f"{args.freq:g}: raise --hz or lower --freq"
            )
    gait_s = args.cycles / args.freq
    if not MIN_GAIT_S <= gait_s <= MAX_GAIT_S:
        parser.error(
            f"argument --cycles: {args.cycles:g} cycles at --freq {args.freq:g} Hz is {gait_s:g} s "
            f"of gait, outside {MIN_GAIT_S:g}..{MAX_GAIT_S:g} s: pass --cycles "
            f"{MIN_GAIT_S * args.freq:g}..{MAX_GAIT_S * args.freq:g}"
        )
    if not 0 <= args.leg_reach_mm < 120:
        parser.error(f"argument --leg-reach-mm: {args.leg_reach_mm:g} is outside 0..120")
    for gait in gaits:
        parse_gait(gait)  # an unknown gait fails here, before any run

    robot = load_robot(default_robot_path(args.modules))
    board = ObstacleField.generate(seed=args.seed, bricks=args.bricks)
    field = board.placed((-FIELD_FROM_EDGE_M, -0.5 * board.size_m[1]))
    with_field = WorldConfig(
        field=field, leg_reach_m=args.leg_reach_mm / 1000, swing_stall=args.swing_stall
    )
    cases = []
    for gait in gaits:
        for hz in rates:
            samples = servo_samples(robot, gait, hz, args.freq, args.cycles, not args.gait_only)
            rtf_field, cpu_field, world = realtime_factor(robot, with_field, samples, args.repeats)
            rtf_flat, cpu_flat, _ = realtime_factor(robot, WorldConfig(), samples, args.repeats)
            _, cpu_backlog, _ = realtime_factor(robot, with_field, samples, 1, backlog=True)
            cases.append(
                {
                    "gait": gait,
                    "hz": hz,
                    "sim_s": round(float(samples.t[-1] - samples.t[0]), 3),
                    "rtf_field": round(rtf_field, 3),
                    "rtf_flat": round(rtf_flat, 3),
                    "rtf_field_cpu": round(cpu_field, 3),
                    "rtf_flat_cpu": round(cpu_flat, 3),
                    "rtf_field_backlog_cpu": round(cpu_backlog, 3),
                    "contact_steps": world.contact_steps,
                    "batches": math.ceil(samples.t.size / with_field.batch_samples),
                }
            )
    slowest = min(c["rtf_field_cpu"] for c in cases)
    long_enough = all(c["batches"] >= MIN_BATCHES for c in cases)
    out = {
        "cases": cases,
        "min_rtf_field": min(c["rtf_field"] for c in cases),
        "min_rtf_flat": min(c["rtf_flat"] for c in cases),
        "min_rtf_field_cpu": slowest,
        "target_rtf": TARGET_RTF,
        "meets_target": slowest >= TARGET_RTF and long_enough,
        "min_batches": MIN_BATCHES,
        "modules": args.modules,
        "freq_hz": args.freq,
        "cycles": args.cycles,
        "bricks": args.bricks,
        "seed": args.seed,
        "leg_reach_mm": args.leg_reach_mm,
        "swing_stall": args.swing_stall,
        "from_rest": not args.gait_only,
        "batch": with_field.batch_samples,
        "repeats": args.repeats,
        **bench_args.host_facts(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for case in cases:
            print(
                f"{case['gait']} {case['hz']:g} Hz: real-time factor {case['rtf_field']:.2f} "
                f"(CPU {case['rtf_field_cpu']:.2f}) with the field ({case['contact_steps']} "
                f"contact steps), {case['rtf_flat']:.2f} (CPU {case['rtf_flat_cpu']:.2f}) without"
            )
        verdict = "meets" if out["meets_target"] else "misses"
        print(f"slowest with the field, CPU: {slowest:.2f} ({verdict} the target {TARGET_RTF})")
    return 0 if out["meets_target"] else bench_args.TARGET_MISSED


if __name__ == "__main__":
    bench_args.run(main)
