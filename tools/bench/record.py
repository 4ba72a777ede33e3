"""Benchmark the trial recorder: real rates without drops or lag, and throughput next to plain mcap.

Two parts, in one run:

1. Real rates: a mocap thread at 360 FPS with 24 markers (`/mocap` + `/markers` + `/mocap/raw`,
   encoded per frame as the ingest does) concurrent with a 200 Hz loop thread (`/cmd` + `/state`),
   both on absolute deadlines, for `--duration` s (at least `MIN_DURATION_S`), about 1,480
   messages/s. The recorder's queue holds 65,536 messages, so a writer that falls behind drops
   nothing for ~44 s: drops alone say nothing in a 5 s run. So a third thread samples the queue's
   depth every `QUEUE_SAMPLE_S` (messages waiting for the writer thread); `writer_lag_max_s` is
   its peak in seconds of offered messages (peak depth / offered messages per second), and must
   stay ≤ `MAX_WRITER_LAG_S` (a writer slower than the offered rate builds a backlog that grows
   by the second and fails this within the run). `close_s`, the time `close()` takes to drain
   what is left and write the summary (s), must stay ≤ `MAX_CLOSE_S`. Also reported: drops
   (`mocap_dropped`, `dropped_total`, both must be 0), the time spent inside `log()` by the
   loop thread (µs: p50, nearest-rank p99, max), and the frames and ticks done, which must be at
   least `MIN_DONE_FRACTION` of the expected ones (else nothing was measured).
2. Throughput: the same mix of messages, pre-encoded, written as fast as possible through
   `TrialRecorder` (a producer thread logging, the writer thread draining) and through a plain
   `mcap` Writer (same compression and chunk size), alternated `--repeats` times (each first in
   turn); the medians are `msgs_per_s` and `plain_msgs_per_s` (target ratio ≥ 0.7).

`meets_target` is all of these (`rates_target_met`: part 1; `ratio_target_met`: part 2). Exit 0
when met, 1 when not, 2 for a bad flag, 3 when the benchmark broke (the writer raised, close hung).

    python tools/bench/record.py --json
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import bench_args
import numpy as np
from mcap.writer import CompressionType, Writer

from robot_ctl import messages
from robot_ctl.control.stats import nearest_rank_percentiles
from robot_ctl.record import TrialRecorder, foxglove_markers_payload
from robot_ctl.record.writer import TOPICS, encode_raw_mocap

N_MARKERS = 24
N_SERVOS = 24
MOCAP_PERIOD_NS = 1_000_000_000 // 360
LOOP_PERIOD_NS = 5_000_000
RAW_BYTES = 730  # a NatNet 3.x frame with 24 labeled markers
TARGET_RATIO = 0.7  # our recorder against the plain mcap writer, same messages
MIN_DURATION_S = 1.0  # the real-rate part: 360 frames and 200 ticks at least
MIN_DONE_FRACTION = 0.9  # frames and ticks done against duration × rate, else not measured
QUEUE_SAMPLE_S = 0.002  # how often the queue depth is sampled (s)
MAX_WRITER_LAG_S = 0.5  # peak queue depth in seconds of offered messages: one flush interval
MAX_CLOSE_S = 2.0  # close(): drain the rest, write summary and footer (s)
MIN_MESSAGES = 1000  # the throughput part: fewer time start-up, not writing
CLOSE_TIMEOUT_S = 60.0  # a close that takes this long is a hung writer: the bench failed


def mocap_body(frame: int, rng: random.Random) -> dict[str, Any]:
    """A decoded NatNet frame like the ingest builds: 24 labeled markers with position in m."""
    return {
        "frame_number": frame,
        "timestamp": frame / 360.0,
        "stamp_camera_mid_exposure": 1416497730518 + frame * 9202,
        "stamp_data_received": 1416497745808 + frame * 9202,
        "stamp_transmit": 1416497748722 + frame * 9202,
        "labeled_markers": [
            {
                "id": (1 << 16) | (i + 1),
                "pos": [rng.uniform(-1, 1), rng.uniform(0, 0.1), rng.uniform(-1, 1)],
                "size": 0.0142,
                "params": 10,
            }
            for i in range(N_MARKERS)
        ],
        "rigid_bodies": [],
    }


def cmd_body(tick: int) -> dict[str, Any]:
    """A 200 Hz command for 24 servos."""
    return {
        "tick": tick,
        "phase": tick * 0.0157,
        "cycle": tick * 0.0025,
        "ids": list(range(1, N_SERVOS + 1)),
        "goal_rad": [0.1234567 * ((tick + i) % 7 - 3) for i in range(N_SERVOS)],
        "goal_ticks": [512 + (tick + i) % 40 for i in range(N_SERVOS)],
        "contact_l": [1, 0] * (N_SERVOS // 6),
        "contact_r": [0, 1] * (N_SERVOS // 6),
    }


def state_body(tick: int) -> dict[str, Any]:
    """A readback of 4 servos (round-robin subset)."""
    servos = [
        {
            "id": 1 + (tick * 4 + i) % N_SERVOS,
            "position_rad": 0.1,
            "position_ticks": 530,
            "speed_rad_s": 0.2,
            "load": 0.05,
            "voltage_v": 11.9,
            "temperature_c": 38.0,
            "moving": True,
            "error_byte": 0,
        }
        for i in range(4)
    ]
    return {"tick": tick, "servos": servos, "failed": []}


def run_real_rates(directory: Path, duration_s: float) -> dict[str, Any]:
    """Part 1: 360 FPS mocap + 200 Hz loop through one TrialRecorder for `duration_s` s: drops,
    the writer's lag (queue depth sampled every `QUEUE_SAMPLE_S`), close() time and log() cost.
    BenchFailed when the writer raised or close() hung."""
    rec = TrialRecorder(directory / "rates.mcap", {"gait": "bench", "robot": "bench"})
    rec.start()
    stop_at = time.monotonic_ns() + int(duration_s * 1e9)
    log_ns: dict[str, list[int]] = {"mocap": [], "loop": []}
    depths: list[int] = []

    def mocap_thread() -> None:
        rng = random.Random(1)
        datagram = rng.randbytes(RAW_BYTES)
        due, frame = time.monotonic_ns(), 0
        while due < stop_at:
            delay = due - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            body = mocap_body(frame, rng)
            payload = messages.encode("mocap", body, due)
            body["t_ns"] = due
            began = time.perf_counter_ns()
            rec.log_mocap(payload, body, due)
            rec.log_raw_mocap(datagram, due, ("127.0.0.1", 1511))
            log_ns["mocap"].append(time.perf_counter_ns() - began)
            frame += 1
            due += MOCAP_PERIOD_NS

    def loop_thread() -> None:
        due, tick = time.monotonic_ns(), 0
        while due < stop_at:
            delay = due - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            cmd = messages.encode("cmd", cmd_body(tick), due)
            state = messages.encode("state", state_body(tick), due)
            began = time.perf_counter_ns()
            rec.log("cmd", cmd, due)
            rec.log("state", state, due)
            log_ns["loop"].append(time.perf_counter_ns() - began)
            tick += 1
            due += LOOP_PERIOD_NS

    def queue_thread() -> None:
        while time.monotonic_ns() < stop_at:
            depths.append(rec.queued)
            time.sleep(QUEUE_SAMPLE_S)

    threads = [threading.Thread(target=f) for f in (mocap_thread, loop_thread, queue_thread)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    left = rec.queued
    began = time.perf_counter()
    rec.close(timeout_s=CLOSE_TIMEOUT_S)
    close_s = time.perf_counter() - began
    if rec.error is not None:
        raise bench_args.BenchFailed(f"the trial writer failed: {rec.error!r}")
    if close_s >= CLOSE_TIMEOUT_S:
        raise bench_args.BenchFailed(f"close() did not finish within {CLOSE_TIMEOUT_S:g} s")
    frames, ticks = len(log_ns["mocap"]), len(log_ns["loop"])
    offered_per_s = (3 * frames + 2 * ticks) / duration_s
    lag_max_s = max(depths, default=0) / offered_per_s if offered_per_s > 0 else None
    done = min(frames / (duration_s * 360.0), ticks / (duration_s * 200.0))
    loop_log = np.array(log_ns["loop"], dtype=np.int64)
    p50, p99 = nearest_rank_percentiles(loop_log, (50.0, 99.0)) if ticks else (0.0, 0.0)
    result: dict[str, Any] = {
        "rates_duration_s": duration_s,
        "rates_written": rec.written,
        "mocap_frames": frames,
        "loop_ticks": ticks,
        "done_fraction": round(done, 3),
        "min_done_fraction": MIN_DONE_FRACTION,
        "offered_msgs_per_s": round(offered_per_s),
        "mocap_dropped": rec.dropped["mocap"],
        "dropped_total": sum(rec.dropped.values()),
        "queue_samples": len(depths),
        "writer_queue_max": max(depths, default=None),
        "writer_queue_left": left,
        "writer_lag_max_s": None if lag_max_s is None else round(lag_max_s, 4),
        "max_writer_lag_s": MAX_WRITER_LAG_S,
        "close_s": round(close_s, 4),
        "max_close_s": MAX_CLOSE_S,
        "loop_log_p50_us": p50 / 1e3 if ticks else None,
        "loop_log_p99_us": p99 / 1e3 if ticks else None,
        "loop_log_max_us": float(loop_log.max()) / 1e3 if ticks else None,
        "writer_error": None,
    }
    result["rates_target_met"] = bool(
        done >= MIN_DONE_FRACTION
        and len(depths) > 0
        and result["dropped_total"] == 0
        and lag_max_s is not None
        and lag_max_s <= MAX_WRITER_LAG_S
        and close_s <= MAX_CLOSE_S
    )
    return result


def pre_encoded_mix(n_messages: int) -> list[tuple[str, bytes, int]]:
    """`n_messages` (kind, payload, t_ns) in trial order: per 1/360 s a mocap frame (3 messages),
    per 5 ms a cmd and a state; payloads are 1 s worth of distinct messages, reused."""
    rng = random.Random(2)
    one_second: list[tuple[int, str, bytes]] = []
    datagram = rng.randbytes(RAW_BYTES)
    for frame in range(360):
        t = frame * MOCAP_PERIOD_NS
        body = mocap_body(frame, rng)
        body["t_ns"] = t
        one_second.append((t, "mocap", messages.encode("mocap", body, t)))
        one_second.append((t, "markers", foxglove_markers_payload(body)))
        one_second.append((t, "mocap/raw", encode_raw_mocap(datagram, t, ("127.0.0.1", 1511))))
    for tick in range(200):
        t = tick * LOOP_PERIOD_NS
        one_second.append((t, "cmd", messages.encode("cmd", cmd_body(tick), t)))
        one_second.append((t, "state", messages.encode("state", state_body(tick), t)))
    one_second.sort(key=lambda item: item[0])
    out: list[tuple[str, bytes, int]] = []
    second = 0
    while len(out) < n_messages:
        base = 10**12 + second * 1_000_000_000
        out.extend((kind, payload, base + t) for t, kind, payload in one_second)
        second += 1
    return out[:n_messages]


def plain_writer_rate(path: Path, mix: list[tuple[str, bytes, int]]) -> float:
    """Messages per second of a bare mcap Writer (same schemas, lz4, 1 MiB chunks) on `mix`."""
    began = time.perf_counter()
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.LZ4)
        writer.start()
        channel_of = {}
        for spec in TOPICS:
            schema = writer.register_schema(
                spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
            )
            channel_of[spec.kind] = writer.register_channel(spec.topic, "json", schema)
        for kind, payload, t in mix:
            writer.add_message(channel_of[kind], t, payload, t)
        writer.finish()
    return len(mix) / (time.perf_counter() - began)


def recorder_rate(path: Path, mix: list[tuple[str, bytes, int]]) -> tuple[float, int]:
    """Messages per second through TrialRecorder (producer thread + writer thread, start to
    close), and the number dropped (0: the queue holds the whole mix)."""
    rec = TrialRecorder(path, {"gait": "bench"}, queue_size=len(mix) + 1)
    began = time.perf_counter()
    rec.start()

    def produce() -> None:
        log = rec.log
        for kind, payload, t in mix:
            log(kind, payload, t)

    producer = threading.Thread(target=produce)
    producer.start()
    producer.join()
    rec.close()
    elapsed = time.perf_counter() - began
    return rec.written / elapsed, sum(rec.dropped.values())


def main(argv: list[str] | None = None) -> int:
    """Run both parts and print the results (one JSON object with --json); the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--duration",
        type=bench_args.at_least(MIN_DURATION_S, " s"),
        default=5.0,
        help=f"real-rate part, s (at least {MIN_DURATION_S:g}; default 5)",
    )
    parser.add_argument(
        "--messages",
        type=bench_args.int_in(MIN_MESSAGES, 10**8),
        default=100_000,
        help=f"throughput part size (at least {MIN_MESSAGES}; default 100000)",
    )
    parser.add_argument(
        "--repeats", type=bench_args.positive_int, default=6, help="throughput runs of each writer"
    )
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="robotctl-bench-record-") as tmp:
        directory = Path(tmp)
        result = run_real_rates(directory, args.duration)
        mix = pre_encoded_mix(args.messages)
        plain, ours, dropped = [], [], 0
        for run in range(args.repeats):
            # Alternate which writer goes first so page-cache writeback hits both alike.
            if run % 2:
                plain.append(plain_writer_rate(directory / f"plain{run}.mcap", mix))
            rate, lost = recorder_rate(directory / f"rec{run}.mcap", mix)
            ours.append(rate)
            dropped += lost
            if not run % 2:
                plain.append(plain_writer_rate(directory / f"plain{run}.mcap", mix))
            for old in directory.glob(f"*{run}.mcap"):
                old.unlink()
    result.update(
        msgs_per_s=round(statistics.median(ours)),
        plain_msgs_per_s=round(statistics.median(plain)),
        ratio=round(statistics.median(ours) / statistics.median(plain), 3),
        throughput_messages=len(mix),
        throughput_dropped=dropped,
        mean_payload_bytes=round(sum(len(p) for _, p, _ in mix) / len(mix)),
    )
    result["target_ratio"] = TARGET_RATIO
    result["ratio_target_met"] = result["ratio"] >= TARGET_RATIO and dropped == 0
    result["meets_target"] = result["rates_target_met"] and result["ratio_target_met"]
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}: {value}")
    return 0 if result["meets_target"] else bench_args.TARGET_MISSED


if __name__ == "__main__":
    bench_args.run(main)
