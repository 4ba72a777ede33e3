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
own cost; `run --sim` gives it a CPU of its own); exit 1 when it does not.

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
from robot_ctl.gait.names import parse_gait
from sim_backend.obstacles import PAPER_BRICKS, ObstacleField
from sim_backend.world import SimWorld, WorldConfig, WorldHistory, simulate_trial

TARGET_RTF = 1.5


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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--gaits", default="body60,leg30", help="gaits, comma separated")
    parser.add_argument(
        "--hz", default="200,50", help="control rates (set points per s), comma separated"
    )
    parser.add_argument("--freq", type=bench_args.positive_float, default=1.0, help="gait Hz")
    parser.add_argument("--cycles", type=bench_args.positive_float, default=2.0, help="cycles")
    parser.add_argument("--modules", type=bench_args.int_in(4, 8), default=6, help="robot n")
    parser.add_argument("--bricks", type=bench_args.int_in(1, 6000), default=PAPER_BRICKS)
    parser.add_argument("--seed", type=int, default=1, help="random seed of the board")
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
                }
            )
    slowest = min(c["rtf_field_cpu"] for c in cases)
    out = {
        "cases": cases,
        "min_rtf_field": min(c["rtf_field"] for c in cases),
        "min_rtf_flat": min(c["rtf_flat"] for c in cases),
        "min_rtf_field_cpu": slowest,
        "target_rtf": TARGET_RTF,
        "meets_target": slowest >= TARGET_RTF,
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
    return 0 if out["meets_target"] else 1


if __name__ == "__main__":
    bench_args.run(main)
