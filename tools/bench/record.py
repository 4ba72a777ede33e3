"""Benchmark the trial recorder: real rates without drops, and throughput next to plain mcap.

Two parts, in one run:

1. Real rates: a mocap thread at 360 FPS with 24 markers (`/mocap` + `/markers` + `/mocap/raw`,
   encoded per frame as the ingest does) concurrent with a 200 Hz loop thread (`/cmd` + `/state`),
   both on absolute deadlines, for `--duration` s. Reports drops (`mocap_dropped` must be 0) and
   the time spent inside `log()`.
2. Throughput: the same mix of messages, pre-encoded, written as fast as possible through
   `TrialRecorder` (a producer thread logging, the writer thread draining) and through a plain
   `mcap` Writer (same compression and chunk size), alternated `--repeats` times (each first in
   turn); the medians are `msgs_per_s` and `plain_msgs_per_s` (target ratio ≥ 0.7).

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
from mcap.writer import CompressionType, Writer

from robot_ctl import messages
from robot_ctl.record import TrialRecorder, foxglove_markers_payload
from robot_ctl.record.writer import TOPICS, encode_raw_mocap

N_MARKERS = 24
N_SERVOS = 24
MOCAP_PERIOD_NS = 1_000_000_000 // 360
LOOP_PERIOD_NS = 5_000_000
RAW_BYTES = 730  # a NatNet 3.x frame with 24 labeled markers
TARGET_RATIO = 0.7  # our recorder against the plain mcap writer, same messages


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
    """Part 1: 360 FPS mocap + 200 Hz loop through one TrialRecorder; drops and log() cost."""
    rec = TrialRecorder(directory / "rates.mcap", {"gait": "bench", "robot": "bench"})
    rec.start()
    stop_at = time.monotonic_ns() + int(duration_s * 1e9)
    log_ns: dict[str, list[int]] = {"mocap": [], "loop": []}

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

    threads = [threading.Thread(target=mocap_thread), threading.Thread(target=loop_thread)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    rec.close()
    loop_log = sorted(log_ns["loop"])
    return {
        "rates_duration_s": duration_s,
        "rates_written": rec.written,
        "mocap_frames": len(log_ns["mocap"]),
        "loop_ticks": len(loop_log),
        "mocap_dropped": rec.dropped["mocap"],
        "dropped_total": sum(rec.dropped.values()),
        "loop_log_p50_us": statistics.median(loop_log) / 1e3 if loop_log else None,
        "loop_log_p99_us": loop_log[int(0.99 * (len(loop_log) - 1))] / 1e3 if loop_log else None,
        "loop_log_max_us": loop_log[-1] / 1e3 if loop_log else None,
        "writer_error": None if rec.error is None else repr(rec.error),
    }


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
    """Run both parts and print the results (one JSON object with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--duration", type=bench_args.positive_float, default=5.0, help="real-rate part, s"
    )
    parser.add_argument(
        "--messages", type=bench_args.positive_int, default=100_000, help="throughput part size"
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
    result["meets_target"] = result["mocap_dropped"] == 0 and result["ratio"] >= TARGET_RATIO
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>22}: {value}")
    return 0 if result["meets_target"] else 1


if __name__ == "__main__":
    bench_args.run(main)
