"""Benchmark `robotctl analyze` on a long trial: target under 10 s for 10 minutes.

Generates a trial with the real `TrialRecorder` (`sim_backend.synthetic_trial`): `--minutes` of
gait at 200 Hz `/cmd` (+ `/state`, `--state-servos` read back per tick), 360 FPS `/mocap` with one
marker per module (+ `/markers` and `/mocap/raw`, as a live recording has), 0.2 mm marker noise.
Then times, in this process:

- `seconds`: the whole `robotctl analyze TRIAL --out DIR --json` (load, analysis, model, both
  figures as PNG + SVG, the JSON report) — the figure the issue's target is about; the fastest
  of `--repeats` runs (`runs_s`: all of them), since other work on the machine slows single runs;
- `load_s`, `analyze_s`, `plots_s`: its parts, measured separately;
- `naive_load_s`: the baseline, the plain way of reading the same two topics
  (`TrialReader.iter_messages` + `json.loads` per message), run on the first `--naive-minutes`
  of the same file and scaled to the whole;
- `peak_rss_mb`: peak resident memory of the same `robotctl analyze` run in a child process
  (its VmHWM; the largest of `--repeats` runs), `rss_mb_per_trial_s` that per
  second of trial (target ≤ 0.6, so an hour-long trial stays under 2.5 GB), `import_rss_mb` what
  such a child holds before it reads the trial (interpreter, numpy, robotctl), `child_cpu_s` its
  CPU time (user + system; the least of the runs), steadier than `seconds` on a busy machine.

`--trial FILE` analyses an existing trial instead of generating one (its minutes are read from
the file), e.g. to measure another checkout's code on the same file with the same bench:
`PYTHONPATH=OTHER python tools/bench/analyze.py --trial FILE --json`.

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
from robot_ctl.record import open_trial
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

TARGET_S = 10.0
TARGET_RSS_MB_PER_S = 0.6

# Run in a child: robotctl analyze with the given argv, then report the child's own peak RSS
# (VmHWM), its RSS after the imports and its CPU time (user + system, s, which other work on a
# shared machine disturbs less than wall time), as JSON on stderr's last line. Not getrusage's
# ru_maxrss: Linux carries the parent's peak into a child started with vfork + exec (as
# subprocess does), so it reported this process's peak from generating the trial (892 MB where
# the analysis took 368).
_CHILD = """
import json, resource, sys
def status_mb(field):
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith(field)) / 1024
import robot_ctl.analysis, robot_ctl.cli
imported = status_mb("VmRSS")
code = robot_ctl.cli.main(sys.argv[1:])
usage = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"code": code, "peak_rss_mb": status_mb("VmHWM"), "import_rss_mb": imported,
                  "cpu_s": usage.ru_utime + usage.ru_stime}), file=sys.stderr)
"""


def naive_load_s(path: Path, minutes: float) -> tuple[float, float]:
    """Seconds the plain reader + json.loads takes for the first `minutes` of /cmd and /mocap,
    and the gait time that covered (s)."""
    start = time.perf_counter()
    first = None
    with open_trial(path) as reader:
        for message in reader.iter_messages(["/cmd", "/mocap"]):
            json.loads(message.payload)
            first = message.log_time_ns if first is None else first
            if message.log_time_ns - first > minutes * 60e9:
                break
    return time.perf_counter() - start, minutes * 60.0


def analyze_rss(argv: list[str]) -> dict[str, float]:
    """Peak RSS (MB) of `robotctl analyze argv` in a fresh child process, its RSS after the
    imports (MB) and CPU time (s); SystemExit if it fails."""
    # -P: no working directory on sys.path, so the child imports the robotctl this process did
    # (from the checkout root, a PYTHONPATH overlay of other code was ignored for the memory).
    proc = subprocess.run(
        [sys.executable, "-P", "-c", _CHILD, *argv], capture_output=True, text=True, check=False
    )
    lines = proc.stderr.strip().splitlines()
    try:
        result = json.loads(lines[-1])
    except (IndexError, ValueError):
        raise SystemExit(f"robotctl analyze (child) failed: {proc.stderr[-2000:]}") from None
    if result["code"] != 0:
        raise SystemExit(f"robotctl analyze (child) failed with exit code {result['code']}")
    return {key: result[key] for key in ("peak_rss_mb", "import_rss_mb", "cpu_s")}


def trial_seconds(path: Path) -> float:
    """The trial's length (s): its first to its last message."""
    with open_trial(path) as reader:
        stats = reader.summary.statistics
        return (stats.message_end_time - stats.message_start_time) / 1e9 if stats else 0.0


def run(args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-analyze-") as tmp:
        generate_s = 0.0
        if args.trial:
            path = Path(args.trial)
        else:
            path = Path(args.keep) if args.keep else Path(tmp) / "long_body60_n6.mcap"
            path.unlink(missing_ok=True)
            freq = 0.5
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

        runs = []
        for repeat in range(args.repeats):
            out = Path(tmp) / f"out{repeat}"
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()) as captured:
                code = robotctl(["analyze", str(path), "--out", str(out), "--json"])
            runs.append(time.perf_counter() - t0)
            if code != 0:
                raise SystemExit(f"robotctl analyze failed with exit code {code}")
        report = json.loads(captured.getvalue())
        seconds = min(runs)
        memory = [
            analyze_rss(["analyze", str(path), "--out", str(Path(tmp) / f"rss{repeat}"), "--json"])
            for repeat in range(args.repeats)
        ]
        peak_rss_mb = max(m["peak_rss_mb"] for m in memory)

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

        naive_s, covered_s = naive_load_s(path, args.naive_minutes)
        return {
            "seconds": seconds,
            "target_s": TARGET_S,
            "runs_s": runs,
            "peak_rss_mb": peak_rss_mb,
            "rss_mb_per_trial_s": peak_rss_mb / total_s,
            "target_rss_mb_per_trial_s": TARGET_RSS_MB_PER_S,
            "seconds_target_met": seconds < TARGET_S,
            "rss_target_met": peak_rss_mb / total_s <= TARGET_RSS_MB_PER_S,
            "peak_rss_runs_mb": [m["peak_rss_mb"] for m in memory],
            "import_rss_mb": max(m["import_rss_mb"] for m in memory),
            "child_cpu_s": min(m["cpu_s"] for m in memory),
            "trial_s": total_s,
            "load_s": load_s,
            "analyze_s": analyze_s,
            "plots_s": plots_s,
            "naive_load_s": naive_s * total_s / covered_s,
            "naive_measured_s": naive_s,
            "naive_measured_minutes": args.naive_minutes,
            "load_speedup": naive_s * total_s / covered_s / load_s,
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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--minutes", type=bench_args.positive_float, default=10.0, help="trial length (default 10)"
    )
    parser.add_argument(
        "--modules", type=bench_args.int_in(4, 8), default=6, help="modules n, 4..8 (default 6)"
    )
    parser.add_argument("--gait", default="body60", help="gait (default body60)")
    parser.add_argument(
        "--naive-minutes",
        type=bench_args.positive_float,
        default=1.0,
        help="baseline measured on this much",
    )
    parser.add_argument(
        "--state-servos",
        type=bench_args.positive_int,
        default=4,
        help="servos read back per 200 Hz tick (default 4: what a real 1 Mbps bus with a 1 ms "
        "FTDI latency fits in a tick; the simulated bus reads all 17)",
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
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    result = run(args)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"analyze {result['minutes']:.3g} min: {result['seconds']:.2f} s (target < "
            f"{TARGET_S:g} s): load {result['load_s']:.2f} s (plain reader + json: "
            f"{result['naive_load_s']:.1f} s), analysis {result['analyze_s']:.2f} s, figures "
            f"{result['plots_s']:.2f} s; peak RSS {result['peak_rss_mb']:.0f} MB = "
            f"{result['rss_mb_per_trial_s']:.2f} MB per trial-second (target ≤ "
            f"{TARGET_RSS_MB_PER_S:g})"
        )
    return 0 if result["seconds_target_met"] and result["rss_target_met"] else 1


if __name__ == "__main__":
    bench_args.run(main)
