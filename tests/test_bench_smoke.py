"""The benchmarks under tools/bench run and print the JSON their issues name (short settings).

Slow: CI skips them (`-m "not slow"`); `python -m pytest -q -m slow` runs them. The figures
themselves are only meaningful from full runs on a quiet machine, so nothing here bounds them.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "tools" / "bench"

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
KEYS = {
    "bus": ("read_us", "read_wire_us", "sync_write_us", "sync_write_wire_us", "tick_ratio"),
    "gait": ("tick_us", "loop_tick_us", "speedup_vs_loop", "max_abs_diff_rad"),
    "analyze": ("seconds", "seconds_target_met", "rss_mb_per_trial_s", "rss_target_met"),
    "loop": ("rates", "tick_cpu_us"),
    "model": ("sweep_s", "naive_sweep_s"),
    "record": ("msgs_per_s", "plain_msgs_per_s", "ratio", "meets_target"),
    "host_noise": (
        "sleep_overshoot_p99_us",
        "stalls_per_s",
        "long_stalls_per_s",
        "stolen_fraction",
        "latency_hold",
        "quiet",
    ),
    "world_field": ("cases", "min_rtf_field", "min_rtf_field_cpu", "target_rtf", "meets_target"),
}
RATE_KEYS = (
    "hz",
    "p50_us",
    "p99_us",
    "max_us",
    "lateness_p99_us",
    "drift_periods",
    "baseline_p99_us",
    "baseline_drift_periods",
    "rt_baseline_p99_us",
    "rt_baseline_p99_ratio",
)


def run_bench(name: str) -> dict:
    proc = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), "--json", *QUICK[name]],
        capture_output=True,
        text=True,
        timeout=300,
    )
    # record.py exits 1 when its throughput ratio misses 0.7, analyze.py when its memory per
    # trial-second misses its target (import memory over a 12 s trial), world_field.py when the
    # world with bricks is slower than 1.5 × real time: runs this short (or busy hosts) may.
    allowed = (0, 1) if name in ("record", "analyze", "world_field") else (0,)
    assert proc.returncode in allowed, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(proc.stdout)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(QUICK))
def test_bench_prints_one_json_object(name: str) -> None:
    report = run_bench(name)
    for key in KEYS[name]:
        assert key in report, f"{name}: {key} missing from {sorted(report)}"
    if name == "loop":
        assert [r["hz"] for r in report["rates"]] == [200.0, 1000.0]
        for rate in report["rates"]:
            missing = [k for k in RATE_KEYS if k not in rate]
            assert not missing, f"loop rate {rate['hz']}: {missing} missing"
            assert rate["drift_periods"] == 0, "our scheduler stays on its slots"
    if name == "record":
        assert report["mocap_dropped"] == 0 and report["throughput_dropped"] == 0, report
    if name == "gait":
        assert report["max_abs_diff_rad"] < 1e-9, "the vectorised tick and the loop agree"
    if name == "world_field":
        assert [(c["gait"], c["hz"]) for c in report["cases"]] == [("leg30", 50.0)]
        assert report["cases"][0]["contact_steps"] > 0, "the feet met bricks"


@pytest.mark.parametrize(
    ("name", "flags", "says"),
    [
        ("gait", ["--batches", "0"], "argument --batches: expected a whole number >= 1"),
        ("gait", ["--duty", "1"], "argument --duty: 1 must be strictly between 0 and 1"),
        ("gait", ["--gait", "nosuch"], "error: unknown gait 'nosuch'"),
        ("bus", ["--baud", "0"], "argument --baud: invalid choice: 0"),
        ("loop", ["--rates", ","], "--rates: give at least one rate in Hz"),
        ("record", ["--duration", "inf"], "argument --duration: expected a finite number > 0"),
        ("analyze", ["--modules", "3"], "argument --modules: 3 is outside 4..8"),
        ("model", ["--naive-gaits", "0"], "argument --naive-gaits: expected a whole number >= 1"),
        ("host_noise", ["--seconds", "0.001"], "--seconds must be at least 0.1"),
        ("world_field", ["--repeats", "0"], "argument --repeats: expected a whole number >= 1"),
        ("world_field", ["--hz", "0"], "argument --hz: expected a finite number > 0"),
        ("world_field", ["--gaits", "nosuch"], "error: unknown gait 'nosuch'"),
    ],
)
def test_a_bad_benchmark_flag_is_one_line_and_exit_2(
    name: str, flags: list[str], says: str
) -> None:
    """audit19_tools 4: each was a traceback (exit 1), some after minutes of setup."""
    proc = subprocess.run(
        [sys.executable, str(BENCH / f"{name}.py"), *flags],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout == ""
