"""Benchmark `robotctl analyze` on a long trial: target under 10 s for 10 minutes.

Generates a trial with the real `TrialRecorder` (`sim_backend.synthetic_trial`): `--minutes` of
gait at 0.5 cycles/s (at least `MIN_MINUTES`: the analysis needs two cycles after the one from
rest) at 200 Hz `/cmd` (+ `/state`, `--state-servos` of the robot's 3n − 1 read back per tick),
360 FPS `/mocap` with one marker per module (+ `/markers` and `/mocap/raw`, as a live recording
has), 0.2 mm marker noise. Then measures:

- `seconds`: the whole `robotctl analyze TRIAL --out DIR --json` as a user runs it, in a fresh
  child process, from its start to its exit (wall clock, s): interpreter start-up, the imports,
  load, analysis, model, both figures as PNG + SVG, the JSON report — the figure the issue's
  target is about; the fastest of `--repeats` runs (`runs_s`: all of them), since other work on
  the machine slows single runs;
- `in_process_s`: the same command run inside this process, whose interpreter and imports are
  already up (start-up and imports left out; fastest of `--repeats`, `in_process_runs_s`);
- `load_s`, `analyze_s`, `plots_s`: its parts, measured separately in this process (s);
- `naive_load_s`: the baseline, the plain way of reading the same two topics
  (`TrialReader.iter_messages` + `json.loads` per message), run on the first `--naive-minutes`
  of the same file and scaled to the whole trial by the log time it really covered
  (`naive_covered_s`; no scaling when it read the whole file), s;
- `peak_rss_mib`: peak resident memory of the child's `robotctl analyze` (its VmHWM, MiB = 2²⁰
  bytes; the largest of `--repeats` runs), `rss_mib_per_trial_s` that per second of trial
  (target ≤ 0.6 MiB/s, so an hour-long trial stays under 2.5 GB), `import_rss_mib` what such a
  child holds before it reads the trial (interpreter, numpy, robotctl), `child_cpu_s` its CPU
  time (user + system, s; the least of the runs), steadier than `seconds` on a busy machine.

`--trial FILE` analyses an existing trial instead of generating one (its minutes are read from
the file), e.g. to measure another checkout's code on the same file with the same bench:
`PYTHONPATH=OTHER python tools/bench/analyze.py --trial FILE --json`.

Exit 0 when both targets are met (`seconds_target_met`, `rss_target_met`), 1 when one is missed,
2 for a bad flag (also a `--trial` file that is no trial, or one the analysis refuses), 3 when
the benchmark broke (the analysis of the generated trial failed, a child process crashed).

    python tools/bench/analyze.py --json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import bench_args

from robot_ctl.analysis import analyze_trial, load_trial
from robot_ctl.analysis.plots import write_trial_figures
from robot_ctl.cli import main as robotctl
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.record import open_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

TARGET_S = 10.0
TARGET_RSS_MIB_PER_S = 0.6
GAIT_FREQ_HZ = 0.5  # of the generated trial
MIN_MINUTES = 0.1  # 3 cycles at 0.5 Hz: the one from rest and two limit cycles
MIN_NAIVE_MINUTES = 0.05  # the baseline reads at least 3 s of the trial
MAX_MINUTES = 600.0  # 10 hours: the generated trial must fit the disk
_BAD_TRIAL = (ExitCode.USAGE, ExitCode.CONFIG, ExitCode.DATA)  # a --trial the analysis refuses

# Run in a child: robotctl analyze with the given argv, then report the child's own peak RSS
# (VmHWM, MiB), its RSS after the imports (MiB) and its CPU time (user + system, s, which other
# work on a shared machine disturbs less than wall time), as JSON on stderr's last line. Not
# getrusage's ru_maxrss: Linux carries the parent's peak into a child started with vfork + exec
# (as subprocess does), so it reported this process's peak from generating the trial (892 MiB where
# the analysis took 368).
_CHILD = """
import json, resource, sys
def status_mib(field):  # /proc/self/status gives kB = KiB
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith(field)) / 1024
import robot_ctl.analysis, robot_ctl.cli
imported = status_mib("VmRSS")
code = robot_ctl.cli.main(sys.argv[1:])
usage = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"code": code, "peak_rss_mib": status_mib("VmHWM"), "import_rss_mib": imported,
                  "cpu_s": usage.ru_utime + usage.ru_stime}), file=sys.stderr)
"""


def naive_load_s(path: Path, minutes: float) -> tuple[float, float, bool]:
    """Seconds the plain reader + json.loads takes for the first `minutes` of /cmd and /mocap,
    the log time those messages span (s), and whether that was the whole file."""
    start = time.perf_counter()
    first = last = None
    whole = True
    with open_trial(path) as reader:
        for message in reader.iter_messages(["/cmd", "/mocap"]):
            json.loads(message.payload)
            first = message.log_time_ns if first is None else first
            last = message.log_time_ns
            if last - first > minutes * 60e9:
                whole = False
                break
    elapsed = time.perf_counter() - start
    if first is None or last is None or last <= first:
        raise bench_args.BenchFailed(f"{path}: no /cmd or /mocap messages over any time to read")
    return elapsed, (last - first) / 1e9, whole


def analyze_child(argv: list[str]) -> dict[str, float]:
    """`robotctl analyze argv` in a fresh child process: its wall time from start to exit
    (`wall_s`, s), peak RSS (`peak_rss_mib`), RSS after the imports (`import_rss_mib`, MiB) and
    CPU time (`cpu_s`, s). BenchFailed if it fails."""
    # -P: no working directory on sys.path, so the child imports the robotctl this process did
    # (from the checkout root, a PYTHONPATH overlay of other code was ignored for the memory).
    began = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-P", "-c", _CHILD, *argv], capture_output=True, text=True, check=False
    )
    wall_s = time.perf_counter() - began
    lines = proc.stderr.strip().splitlines()
    try:
        result = json.loads(lines[-1])
    except (IndexError, ValueError):
        raise bench_args.BenchFailed(
            f"robotctl analyze (child) failed with exit code {proc.returncode}: "
            f"{proc.stderr[-2000:]}"
        ) from None
    if result["code"] != 0:
        raise bench_args.BenchFailed(
            f"robotctl analyze (child) failed with exit code {result['code']}: "
            f"{proc.stderr[-2000:]}"
        )
    return {"wall_s": wall_s} | {
        key: result[key] for key in ("peak_rss_mib", "import_rss_mib", "cpu_s")
    }


def trial_seconds(path: Path) -> float:
    """The trial's length (s): its first to its last message."""
    with open_trial(path) as reader:
        stats = reader.summary.statistics
        return (stats.message_end_time - stats.message_start_time) / 1e9 if stats else 0.0


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Generate (or take) the trial and measure it; the figures as a JSON-ready dict."""
    with tempfile.TemporaryDirectory(prefix="bench-analyze-") as tmp:
        generate_s = 0.0
        if args.trial:
            path = Path(args.trial)
        else:
            path = Path(args.keep) if args.keep else Path(tmp) / "long_body60_n6.mcap"
            path.unlink(missing_ok=True)
            freq = GAIT_FREQ_HZ
            t0 = time.perf_counter()
            write_synthetic_trial(
                path,
                SyntheticSpec(
                    gait=args.gait,
                    n_modules=args.modules,
                    freq_hz=freq,
                    cycles=args.minutes * 60.0 * freq,
                    noise_m=0.0002,
                    raw_mocap=True,
                    state=True,
                    state_servos=args.state_servos,
                ),
            )
            generate_s = time.perf_counter() - t0
        total_s = trial_seconds(path)

        if total_s <= 0:
            raise bench_args.BenchFailed(f"{path}: the trial spans no time")

        in_process = []
        for repeat in range(args.repeats):
            out = Path(tmp) / f"out{repeat}"
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()) as captured:
                code = robotctl(["analyze", str(path), "--out", str(out), "--json"])
            in_process.append(time.perf_counter() - t0)
            if code != 0 and args.trial and code in _BAD_TRIAL:  # it said why on stderr
                raise UsageError(
                    f"argument --trial: robotctl analyze refused {path} (exit code {code})",
                    "pass a trial that `robotctl analyze` analyses",
                )
            if code != 0:
                raise bench_args.BenchFailed(f"robotctl analyze failed with exit code {code}")
        report = json.loads(captured.getvalue())
        children = [
            analyze_child(
                ["analyze", str(path), "--out", str(Path(tmp) / f"child{repeat}"), "--json"]
            )
            for repeat in range(args.repeats)
        ]
        runs = [c["wall_s"] for c in children]
        seconds = min(runs)
        peak_rss_mib = max(c["peak_rss_mib"] for c in children)

        t0 = time.perf_counter()
        trial = load_trial(path)
        load_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        analysis = analyze_trial(trial)
        analysis.to_dict()
        analyze_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_trial_figures(analysis, Path(tmp) / "figures")
        plots_s = time.perf_counter() - t0

        naive_s, covered_s, whole = naive_load_s(path, args.naive_minutes)
        naive_total_s = naive_s if whole else naive_s * total_s / covered_s
        return {
            "seconds": seconds,
            "seconds_what": "whole robotctl analyze in a child process, start-up to exit",
            "target_s": TARGET_S,
            "runs_s": runs,
            "in_process_s": min(in_process),
            "in_process_runs_s": in_process,
            "peak_rss_mib": peak_rss_mib,
            "rss_mib_per_trial_s": peak_rss_mib / total_s,
            "target_rss_mib_per_trial_s": TARGET_RSS_MIB_PER_S,
            "seconds_target_met": seconds < TARGET_S,
            "rss_target_met": peak_rss_mib / total_s <= TARGET_RSS_MIB_PER_S,
            "peak_rss_runs_mib": [c["peak_rss_mib"] for c in children],
            "import_rss_mib": max(c["import_rss_mib"] for c in children),
            "child_cpu_s": min(c["cpu_s"] for c in children),
            "trial_s": total_s,
            "load_s": load_s,
            "analyze_s": analyze_s,
            "plots_s": plots_s,
            "naive_load_s": naive_total_s,
            "naive_measured_s": naive_s,
            "naive_measured_minutes": args.naive_minutes,
            "naive_covered_s": covered_s,
            "naive_read_whole_trial": whole,
            "load_speedup": naive_total_s / load_s,
            "generate_s": generate_s,
            "file_mb": path.stat().st_size / 1e6,
            "minutes": total_s / 60.0,
            "cmd_messages": len(trial.cmd),
            "mocap_frames": len(trial.mocap),
            "state_readings": len(trial.state),
            "cycles_used": report["cycles"]["used_for_mean"],
            "step_length_m": report["step_length_m"],
            "model_step_length_m": report["model"]["step_length_m"],
        }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The flags, each checked before anything runs (argparse's one line and exit 2 if bad)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--minutes",
        type=bench_args.in_range(MIN_MINUTES, MAX_MINUTES, " min"),
        default=10.0,
        help=f"trial length, {MIN_MINUTES:g}..{MAX_MINUTES:g} min (default 10)",
    )
    parser.add_argument(
        "--modules", type=bench_args.int_in(4, 8), default=6, help="modules n, 4..8 (default 6)"
    )
    parser.add_argument("--gait", default="body60", help="gait (default body60)")
    parser.add_argument(
        "--naive-minutes",
        type=bench_args.at_least(MIN_NAIVE_MINUTES, " min"),
        default=1.0,
        help=f"baseline measured on this much, min (at least {MIN_NAIVE_MINUTES:g}; default 1)",
    )
    parser.add_argument(
        "--state-servos",
        type=bench_args.positive_int,
        default=4,
        help="servos read back per 200 Hz tick, at most the robot's 3n - 1 (default 4: what a "
        "real 1 Mbps bus with a 1 ms FTDI latency fits in a tick; the simulated bus reads all)",
    )
    parser.add_argument(
        "--repeats",
        type=bench_args.positive_int,
        default=2,
        help="time the analysis this many times, report the fastest (the machine is shared)",
    )
    parser.add_argument("--keep", metavar="FILE", help="write the generated trial here")
    parser.add_argument("--trial", metavar="FILE", help="analyse this trial, generate none")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    servos = len(load_robot(default_robot_path(args.modules)).all_servo_ids())
    if args.state_servos > servos:
        parser.error(
            f"argument --state-servos: {args.state_servos} is more than the {servos} servos of "
            f"the n = {args.modules} robot: pass 1..{servos}"
        )
    if args.keep and args.trial:
        parser.error("argument --keep: --trial FILE generates no trial to keep: drop --keep")
    if args.keep:
        keep = Path(args.keep)
        if keep.is_dir():
            example = keep / "trial.mcap"
            parser.error(f"argument --keep: {keep} is a directory: give a file, e.g. {example}")
        if not keep.parent.is_dir():
            parser.error(f"argument --keep: {keep.parent} is no directory: create it first")
    if args.trial and not Path(args.trial).is_file():
        parser.error(f"argument --trial: {args.trial} is no file")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the figures (one JSON object with --json); the exit code."""
    args = parse_args(argv)
    result = run(args)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"analyze {result['minutes']:.3g} min: {result['seconds']:.2f} s (target < "
            f"{TARGET_S:g} s): load {result['load_s']:.2f} s (plain reader + json: "
            f"{result['naive_load_s']:.1f} s), analysis {result['analyze_s']:.2f} s, figures "
            f"{result['plots_s']:.2f} s (in this process: {result['in_process_s']:.2f} s); peak "
            f"RSS {result['peak_rss_mib']:.0f} MiB = {result['rss_mib_per_trial_s']:.2f} MiB per "
            f"trial-second (target ≤ {TARGET_RSS_MIB_PER_S:g})"
        )
    met = result["seconds_target_met"] and result["rss_target_met"]
    return 0 if met else bench_args.TARGET_MISSED


if __name__ == "__main__":
    bench_args.run(main)
