"""The benchmarks under tools/bench run and print the JSON their issues name (short settings).

Slow: CI skips them (`-m "not slow"`); `python -m pytest -q -m slow` runs them. The figures
themselves are only meaningful from full runs on a quiet machine, so nothing here bounds them;
what is checked is that every target a bench judges is in its JSON (with the value it is judged
against), that its exit code says the same as its `meets_target`, and that a bench that broke
says so (exit 3 and its error) instead of leaving a JSON parse error here.

Unmarked (fast): bad flag values are one line and exit 2 before any work, and the exit codes of
`bench_args.run` (1 target missed, 3 the bench failed).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

BENCH = Path(__file__).resolve().parents[1] / "tools" / "bench"
TARGET_MISSED, BAD_FLAG, BENCH_FAILED = 1, 2, 3

QUICK = {
    "loop": ["--seconds", "1", "--cpu-ticks", "200"],
    "bus": ["--iterations", "50"],
    "gait": ["--batches", "2", "--reps", "500"],
    "model": ["--naive-gaits", "4"],
    "record": ["--duration", "1", "--messages", "2000", "--repeats", "1"],
    "analyze": ["--minutes", "0.2", "--naive-minutes", "0.1", "--repeats", "1"],
    "host_noise": ["--seconds", "0.5"],
    "world_field": ["--gaits", "leg30", "--hz", "50", "--cycles", "0.5", "--repeats", "1"],
}
# Per bench: its figures, each target's verdict and the value it is judged against.
KEYS = {
    "bus": (
        "read_us",
        "read_wire_us",
        "sync_write_us",
        "sync_write_wire_us",
        "tick_ratio",
        "failed_reads",
        "failed_reads_total",
        "read_target_ratio",
        "read_target_us",
        "read_target_met",
        "sync_write_target_ratio",
        "sync_write_target_us",
        "sync_write_target_met",
    ),
    "gait": (
        "tick_us",
        "loop_tick_us",
        "loop_to_arrays_tick_us",
        "speedup_vs_loop",
        "speedup_vs_loop_to_arrays",
        "faster_than_loop",
        "faster_than_loop_to_arrays",
        "max_abs_diff_rad",
        "target_tick_us",
        "meets_target",
    ),
    "analyze": (
        "seconds",
        "in_process_s",
        "target_s",
        "seconds_target_met",
        "peak_rss_mib",
        "rss_mib_per_trial_s",
        "target_rss_mib_per_trial_s",
        "rss_target_met",
        "naive_load_s",
        "naive_covered_s",
    ),
    "loop": ("rates", "tick_cpu_us", "tick_cpu"),
    "model": ("sweep_s", "naive_sweep_s", "target_s", "meets_target"),
    "record": (
        "msgs_per_s",
        "plain_msgs_per_s",
        "ratio",
        "target_ratio",
        "ratio_target_met",
        "mocap_frames",
        "loop_ticks",
        "done_fraction",
        "min_done_fraction",
        "mocap_dropped",
        "dropped_total",
        "writer_lag_max_s",
        "max_writer_lag_s",
        "close_s",
        "max_close_s",
        "rates_target_met",
        "meets_target",
    ),
    "host_noise": (
        "sleep_overshoot_p99_us",
        "stalls_per_s",
        "long_stalls_per_s",
        "stolen_fraction",
        "latency_hold",
        "quiet",
    ),
    "world_field": (
        "cases",
        "min_rtf_field",
        "min_rtf_field_cpu",
        "target_rtf",
        "min_batches",
        "meets_target",
    ),
}
VERDICTS = {
    "bus": ("read_target_met", "sync_write_target_met"),
    "gait": ("meets_target",),
    "analyze": ("seconds_target_met", "rss_target_met"),
    "model": ("meets_target",),
    "record": ("ratio_target_met", "rates_target_met", "meets_target"),
    "host_noise": ("quiet",),
    "world_field": ("meets_target",),
}
# Benchmarks whose exit code is 1 when a target is missed (the others report, exit 0).
JUDGED = {
    "record": ("meets_target",),
    "analyze": ("seconds_target_met", "rss_target_met"),
    "world_field": ("meets_target",),
}
RATE_KEYS = (
    "hz",
    "p50_us",
    "p99_us",
    "max_us",
    "lateness_p99_us",
    "drift_periods",
    "intervals",
    "baseline_p99_us",
    "baseline_drift_periods",
    "rt_baseline_p99_us",
    "rt_baseline_p99_ratio",
    "p99_ratio",
    "target_ratio",
    "target_met",
)
TICK_CPU_KEYS = (
    "ticks",
    "table_ticks",
    "table_p50_us",
    "computed_ticks",
    "computed_p50_us",
    "mean_us",
    "p50_us",
    "p99_us",
    "target_us",
    "target_met",
)


def run_bench(name: str) -> dict[str, Any]:
    """Run bench `name` briefly; its JSON. Fails with its stderr when it broke (exit 3, or an
    exit code it has no business giving) or printed no JSON object."""
    proc = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), "--json", *QUICK[name]],
        capture_output=True,
        text=True,
        timeout=300,
    )
    said = f"\nstdout: {proc.stdout[-2000:]}\nstderr: {proc.stderr[-3000:]}"
    if proc.returncode == BENCH_FAILED:
        pytest.fail(f"{name}.py failed (exit 3), nothing measured:{said}")
    # record.py exits 1 when a target is missed (its throughput ratio, at this size, may),
    # analyze.py when its memory per trial-second is (import memory over a 12 s trial),
    # world_field.py when the world with bricks is slower than 1.5 × real time: runs this short
    # (or busy hosts) may.
    allowed = (0, TARGET_MISSED) if name in JUDGED else (0,)
    if proc.returncode not in allowed:
        pytest.fail(f"{name}.py exited {proc.returncode}, not one of {allowed}:{said}")
    try:
        report = json.loads(proc.stdout)
    except ValueError as err:
        pytest.fail(f"{name}.py printed no JSON object ({err}):{said}")
    assert isinstance(report, dict), said
    if name in JUDGED:
        met = all(report[key] for key in JUDGED[name])
        assert proc.returncode == (0 if met else TARGET_MISSED), f"exit code vs targets:{said}"
    return report


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(QUICK))
def test_bench_prints_one_json_object(name: str) -> None:
    report = run_bench(name)
    for key in KEYS[name]:
        assert key in report, f"{name}: {key} missing from {sorted(report)}"
    for key in VERDICTS.get(name, ()):
        assert isinstance(report[key], bool), f"{name}: {key} is {report[key]!r}, not a verdict"
    if name == "loop":
        assert [r["hz"] for r in report["rates"]] == [200.0, 1000.0]
        for rate in report["rates"]:
            missing = [k for k in RATE_KEYS if k not in rate]
            assert not missing, f"loop rate {rate['hz']}: {missing} missing"
            assert rate["drift_periods"] == 0, "our scheduler stays on its slots"
            assert isinstance(rate["target_met"], bool)
            assert rate["intervals"] >= 100 and rate["p99_us"] is not None, rate
        tick = report["tick_cpu"]
        missing = [k for k in TICK_CPU_KEYS if k not in tick]
        assert not missing, f"loop tick_cpu: {missing} missing"
        assert tick["table_ticks"] + tick["computed_ticks"] == tick["ticks"] == 200, tick
        assert tick["computed_ticks"] >= 1, "slot 0 is computed (the ramp in ends off the table)"
        assert tick["table_ticks"] >= 1, "then the cycle table serves"
        assert report["tick_cpu_us"] == tick["mean_us"], "the target is judged on the mean"
        assert isinstance(tick["target_met"], bool)
    if name == "record":
        assert report["mocap_dropped"] == 0 and report["throughput_dropped"] == 0, report
        assert report["mocap_frames"] > 0 and report["loop_ticks"] > 0, report
    if name == "bus" and report["failed_reads_total"]:
        assert not report["read_target_met"] and not report["sync_write_target_met"]
    if name == "gait":
        assert report["max_abs_diff_rad"] < 1e-9, "the vectorised tick and the loop agree"
        assert report["faster_than_loop"] == (report["speedup_vs_loop"] > 1), report
    if name == "analyze":
        assert report["seconds"] > report["in_process_s"] * 0.5, "the whole includes start-up"
    if name == "world_field":
        assert [(c["gait"], c["hz"]) for c in report["cases"]] == [("leg30", 50.0)]
        assert report["cases"][0]["contact_steps"] > 0, "the feet met bricks"
        assert report["cases"][0]["batches"] >= report["min_batches"]


@pytest.mark.parametrize(
    ("name", "flags", "says"),
    [
        ("gait", ["--batches", "0"], "argument --batches: expected a whole number >= 1"),
        ("gait", ["--duty", "1"], "argument --duty: 1 must be strictly between 0 and 1"),
        ("gait", ["--gait", "nosuch"], "error: unknown gait 'nosuch'"),
        ("bus", ["--baud", "0"], "argument --baud: invalid choice: 0"),
        ("loop", ["--rates", ","], "--rates: give at least one rate in Hz"),
        ("loop", ["--rates", "1e9"], "--rates: 1e+09 Hz is outside 1..1000 Hz"),
        ("loop", ["--rates", "0.5"], "--rates: 0.5 Hz is outside 1..1000 Hz"),
        ("loop", ["--segment-s", "0.004", "--rates", "200"], "argument --segment-s: 0.004 s is"),
        ("loop", ["--seconds", "0.011"], "argument --seconds: 0.011 s is too short"),
        ("loop", ["--rates", "10", "--seconds", "5"], "--seconds: 5 s gives under 100 tick"),
        ("loop", ["--cpu-ticks", "5"], "argument --cpu-ticks: 5 is outside 100.."),
        ("record", ["--duration", "inf"], "argument --duration: expected a finite number > 0"),
        (
            "record",
            ["--duration", "1e-9", "--messages", "20000"],
            "argument --duration: 1e-9 s is too short: give at least 1 s",
        ),
        ("record", ["--messages", "5"], "argument --messages: 5 is outside 1000.."),
        ("analyze", ["--modules", "3"], "argument --modules: 3 is outside 4..8"),
        ("analyze", ["--keep", str(BENCH)], "argument --keep: "),
        ("analyze", ["--state-servos", "100"], "argument --state-servos: 100 is more than the 17"),
        ("analyze", ["--minutes", "0.05"], "argument --minutes: 0.05 min is outside 0.1.."),
        ("analyze", ["--naive-minutes", "0.001"], "argument --naive-minutes: 0.001 min is too"),
        ("model", ["--naive-gaits", "0"], "argument --naive-gaits: expected a whole number >= 1"),
        ("host_noise", ["--seconds", "0.001"], "--seconds must be at least 0.1"),
        ("world_field", ["--repeats", "0"], "argument --repeats: expected a whole number >= 1"),
        ("world_field", ["--hz", "0"], "argument --hz: expected a finite number > 0"),
        ("world_field", ["--gaits", "nosuch"], "error: unknown gait 'nosuch'"),
        ("world_field", ["--seed", "-5"], "argument --seed: -5 is outside 0.."),
        ("world_field", ["--hz", "1e6"], "argument --hz: 1e+06 is outside 1..1000"),
        ("world_field", ["--hz", "0.01"], "argument --hz: 0.01 is outside 1..1000"),
        ("world_field", ["--freq", "1000"], "argument --freq: 1000 Hz is outside 0.001..5 Hz"),
        (
            "world_field",
            ["--cycles", "0.0001", "--gait-only"],
            "argument --cycles: 0.0001 cycles at --freq 1 Hz is 0.0001 s of gait, outside 0.5..",
        ),
    ],
)
def test_a_bad_benchmark_flag_is_one_line_and_exit_2(
    name: str, flags: list[str], says: str
) -> None:
    """audit19_tools 4: each was a traceback (exit 1), some after minutes of setup; the others
    measured nothing and said a target was met, or hung (world_field --hz 1e6)."""
    proc = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), *flags],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == BAD_FLAG, proc.stderr
    assert says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(
    ("body", "code", "last_line"),
    [
        ("return 0", 0, None),
        ("return bench_args.TARGET_MISSED", TARGET_MISSED, None),
        ("raise RuntimeError('boom')", BENCH_FAILED, "error: the benchmark failed, nothing "),
        ("raise bench_args.BenchFailed('child died')", BENCH_FAILED, "error: the benchmark fa"),
    ],
)
def test_bench_exit_codes_tell_a_missed_target_from_a_broken_bench(
    body: str, code: int, last_line: str | None
) -> None:
    """1 is a missed target only; a benchmark that broke exits 3 and says so on its last line."""
    script = (
        f"import sys; sys.path.insert(0, {str(BENCH)!r}); import bench_args\n"
        f"def main():\n    {body}\n"
        "bench_args.run(main)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == code, proc.stderr
    if last_line is not None:
        assert proc.stderr.strip().splitlines()[-1].startswith(last_line), proc.stderr
