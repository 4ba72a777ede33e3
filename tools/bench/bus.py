"""Bus timing benchmark: DynamixelBus (dynamixel_sdk) on the virtual U2D2 with wire timing.

24 AX-12A servos at 1 Mbps, Return Delay Time written to 0 first. Each figure is printed next to
its wire-time lower bound (packet bytes × 10 bits / baud) and the ratio:

- read: one READ of the 13-byte state block of one servo (`read_states([id])`), instruction
  8 bytes + status 6 + 13 = 19 bytes = 270 µs at 1 Mbps, plus the return delay (0).
- sync write: `write_goals` for 24 servos, ONE SYNC_WRITE of 8 + 24 × 3 = 80 bytes = 800 µs.
  A sync write gets no reply and a pty has no wire: `write_goals` returns (after tcdrain) long
  before a real bus could have carried the bytes, so its return time (`sync_write_call_us`)
  says only what the caller pays. The honest cycle time is how long the write keeps the bus
  busy as seen by the caller: the emulator models the line as half-duplex, so a read sent right
  after a sync write is answered only after the sync write's wire time. `sync_write_us` =
  median(write_goals + one read) − median(one read alone).
- tick: `write_goals` for 24 + `read_states` of all 24, a full control tick (extra keys).

The emulator runs by default in its own process (`robotctl sim bus --wire-timing`), as a U2D2
is separate hardware; it then competes with this process for the machine's cores (2 here),
and its timed replies are spun, not slept, for their last 0.3 ms. `--server thread` runs it on a
thread of this process instead (GIL shared). The baseline for the driver's blocking receive is
the SDK's own busy-wait receive, measured in the same run (`read_us_sdk_busy_wait`).

A read that fails (no reply in time, a corrupt reply) is counted in `failed_reads` (per kind of
sample, the 200 warm-up reads included: servos that failed) and its sample is left out of the
timings (a timed-out read would
time the timeout). Targets (`read_target_met`: median read ≤ `READ_TARGET_RATIO` × its wire
time; `sync_write_target_met`: `sync_write_us` ≤ `SYNC_WRITE_TARGET_RATIO` × its wire time; both
given in the JSON in µs as well) are not met when any read failed. Percentiles: p50 the median,
p99 the nearest rank (the ⌈0.99·N⌉-th smallest sample). Exit 0 (the targets are reported, not
judged by the exit code), 2 for a bad flag, 3 when the benchmark broke.

    python tools/bench/bus.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial

import bench_args
import numpy as np

from robot_ctl.childproc import python_command, same_code_env
from robot_ctl.control.realtime import keep_off_loop_cpu
from robot_ctl.control.stats import nearest_rank_percentiles
from robot_ctl.hal.bus import ReadResult, retrying
from robot_ctl.hal.control_table import BAUD_RATES
from robot_ctl.hal.dynamixel_bus import (
    STATE_BLOCK_SIZE,
    DynamixelBus,
    read_exchange_bytes,
    sync_write_packet_bytes,
)

BITS_PER_BYTE = 10
SERVER_START_TIMEOUT_S = 20.0
READ_TARGET_RATIO = 2.0  # median read ≤ this × its wire time
SYNC_WRITE_TARGET_RATIO = 1.5  # sync_write_us ≤ this × its wire time


def wire_us(n_bytes: int, baud: int) -> float:
    """Microseconds `n_bytes` take on the wire at `baud` (8N1: 10 bits a byte)."""
    return n_bytes * BITS_PER_BYTE / baud * 1e6


@contextmanager
def emulator_process(
    n_servos: int, baud: int, wire_timing: bool, first_id: int = 1
) -> Iterator[str]:
    """`robotctl sim bus` (ids first_id, first_id + 1, ...) in a subprocess; yields its pty."""
    code = "import sys; from robot_ctl.cli import main; sys.exit(main(sys.argv[1:]))"
    ids = f"--ids={first_id}-{first_id + n_servos - 1}"
    command = python_command("-c", code, "sim", "bus", ids, f"--baud={baud}")
    command += ["--wire-timing"] if wire_timing else []
    server = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=same_code_env())
    keep_off_loop_cpu(server.pid)  # the servos are other hardware: not on the loop's CPU
    try:
        assert server.stdout is not None
        ready, _, _ = select.select([server.stdout], [], [], SERVER_START_TIMEOUT_S)
        path = server.stdout.readline().strip() if ready else ""
        if not path.startswith("/dev/"):
            raise RuntimeError(f"`robotctl sim bus` did not print a pty path (got {path!r})")
        yield path
    finally:
        server.terminate()
        server.wait(timeout=10)


@contextmanager
def emulator_thread(n_servos: int, baud: int, wire_timing: bool) -> Iterator[str]:
    """A VirtualU2D2 on a thread of this process; yields its pty path."""
    from sim_backend.virtual_u2d2 import VirtualU2D2

    with VirtualU2D2(ids=range(1, n_servos + 1), baud=baud, wire_timing=wire_timing) as u2d2:
        yield u2d2.port_path


def sample_us(call: Callable[[int], bool], n: int) -> list[float]:
    """Durations (µs) of `call(k)` for k = 0..n-1, leaving out the calls that return False
    (a failed read: its time is that of the timeout)."""
    out = []
    for k in range(n):
        start = time.perf_counter_ns()
        ok = call(k)
        elapsed = (time.perf_counter_ns() - start) / 1000.0
        if ok:
            out.append(elapsed)
    return out


def summary(samples: list[float]) -> dict[str, float | int | None]:
    """Count, mean, median and nearest-rank 99th percentile of `samples` (µs), rounded; None
    figures when there is no sample."""
    if not samples:
        return {"count": 0, "mean": None, "median": None, "p99": None}
    (p99,) = nearest_rank_percentiles(np.asarray(samples, dtype=np.float64), (99.0,))
    return {
        "count": len(samples),
        "mean": round(statistics.fmean(samples), 1),
        "median": round(statistics.median(samples), 1),
        "p99": round(p99, 1),
    }


def _median(samples: list[float]) -> float | None:
    return statistics.median(samples) if samples else None


def _round(value: float | None, digits: int = 1) -> float | None:
    return None if value is None else round(value, digits)


def _ratio(value: float | None, wire: float) -> float | None:
    return None if value is None else round(value / wire, 3)


def measure(port: str, n_servos: int, baud: int, iterations: int) -> dict[str, object]:
    """Every figure of the benchmark on the emulator behind `port` (µs unless named)."""
    ids = list(range(1, n_servos + 1))
    goals_a = [500 + (i % 5) for i in ids]
    goals_b = [520 - (i % 5) for i in ids]
    result: dict[str, object] = {}
    failures: dict[str, int] = {}

    def succeeded(what: str, got: ReadResult) -> bool:
        """True when every servo of `got` answered; else count the failures under `what`."""
        if got.failed:
            failures[what] = failures.get(what, 0) + len(got.failed)
        return not got.failed

    with DynamixelBus(port, baud=baud) as bus:
        # Set-up exchanges retry a lost reply (an emulator the host stalled), as provisioning does.
        for servo_id in ids:
            retrying(partial(bus.write, servo_id, "return_delay_time", 0))
        assert all(retrying(partial(bus.read, i, "return_delay_time")) == 0 for i in ids)
        bus.set_torque(ids, True)

        def read_one(k: int, what: str) -> bool:
            return succeeded(what, bus.read_states([ids[k % n_servos]]))

        def interleaved(speeds: list[int] | None, tag: str) -> dict[str, list[float]]:
            """Per iteration: one read alone, then write_goals followed by one read (a sample
            whose read failed is left out).

            Interleaving lets both see the same machine load. Never two sync writes back to
            back: alone they would outrun the emulated 1 Mbps line and fill the pty buffer.
            """
            out: dict[str, list[float]] = {"read": [], "call": [], "pair": []}
            for k in range(iterations):
                t0 = time.perf_counter_ns()
                alone = read_one(k, f"read{tag}")
                t1 = time.perf_counter_ns()
                bus.write_goals(ids, goals_a if k % 2 else goals_b, speeds)
                t2 = time.perf_counter_ns()
                after = read_one(k + 1, f"read_after_sync_write{tag}")
                t3 = time.perf_counter_ns()
                if alone:
                    out["read"].append((t1 - t0) / 1000.0)
                out["call"].append((t2 - t1) / 1000.0)
                if after:
                    out["pair"].append((t3 - t1) / 1000.0)
            return out

        def tick(k: int) -> bool:
            bus.write_goals(ids, goals_a if k % 2 else goals_b)
            return succeeded("tick", bus.read_states(ids))

        sample_us(lambda k: read_one(k, "warm_up"), 200)  # warm up: counted, not timed
        cpu_start = time.process_time()
        plain = interleaved(None, "")
        cpu_per_iteration = (time.process_time() - cpu_start) / iterations * 1e6
        with_speeds = interleaved([300] * n_servos, "_with_speeds")
        ticks = sample_us(tick, max(50, iterations // 20))
        bus.set_torque(ids, False)

    with DynamixelBus(port, baud=baud, wait_in_select=False) as sdk_bus:
        sdk_bus.read_states([1])
        cpu_start = time.process_time()
        busy = sample_us(
            lambda k: succeeded("read_sdk_busy_wait", sdk_bus.read_states([ids[k % n_servos]])),
            iterations,
        )
        cpu_per_busy = (time.process_time() - cpu_start) / iterations * 1e6

    read_wire = wire_us(sum(read_exchange_bytes(STATE_BLOCK_SIZE)), baud)  # + return delay 0
    sync_bytes = sync_write_packet_bytes(n_servos, 2)
    sync_wire = wire_us(sync_bytes, baud)
    read_stats, pair_stats, call_stats = (summary(plain[k]) for k in ("read", "pair", "call"))
    read_median = _median(plain["read"])
    pair_median = _median(plain["pair"])
    sync_cycle = None if read_median is None or pair_median is None else pair_median - read_median
    speeds_read, speeds_pair = _median(with_speeds["read"]), _median(with_speeds["pair"])
    speeds_cycle = None if speeds_read is None or speeds_pair is None else speeds_pair - speeds_read
    tick_median = _median(ticks)
    tick_wire = sync_wire + n_servos * read_wire
    call_median = _median(plain["call"])
    failed_total = sum(failures.values())
    read_target_us = READ_TARGET_RATIO * read_wire
    sync_target_us = SYNC_WRITE_TARGET_RATIO * sync_wire
    result.update(
        sync_write_us=_round(sync_cycle),
        sync_write_wire_us=round(sync_wire, 1),
        sync_write_ratio=_ratio(sync_cycle, sync_wire),
        read_us=_round(read_median),
        read_wire_us=round(read_wire, 1),
        read_ratio=_ratio(read_median, read_wire),
        read_block_bytes=STATE_BLOCK_SIZE,
        read_stats_us=read_stats,
        read_us_sdk_busy_wait=_round(_median(busy)),
        cpu_us_per_read_sdk_busy_wait=round(cpu_per_busy, 1),
        cpu_us_per_iteration_select_wait=round(cpu_per_iteration, 1),  # 2 reads + 1 sync write
        sync_write_bytes=sync_bytes,
        sync_write_call_us=_round(call_median),
        sync_write_call_stats_us=call_stats,
        sync_write_call_ratio=_ratio(call_median, sync_wire),
        sync_write_then_read_us=pair_stats,
        sync_write_with_speeds_us=_round(speeds_cycle),
        sync_write_with_speeds_wire_us=round(wire_us(sync_write_packet_bytes(n_servos, 4), baud)),
        sync_write_with_speeds_call_us=_round(_median(with_speeds["call"])),
        tick_us=_round(tick_median),
        tick_wire_us=round(tick_wire, 1),
        tick_ratio=_ratio(tick_median, tick_wire),
        timed_ticks=len(ticks),
        failed_reads=failures,
        failed_reads_total=failed_total,
        read_target_ratio=READ_TARGET_RATIO,
        read_target_us=round(read_target_us, 1),
        sync_write_target_ratio=SYNC_WRITE_TARGET_RATIO,
        sync_write_target_us=round(sync_target_us, 1),
        sync_write_target_met=failed_total == 0
        and sync_cycle is not None
        and sync_cycle <= sync_target_us,
        read_target_met=failed_total == 0
        and read_median is not None
        and read_median <= read_target_us,
    )
    return result


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its figures (one JSON object with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--servos", type=bench_args.int_in(1, 253), default=24, help="servo count (default 24)"
    )
    parser.add_argument(
        "--baud",
        type=int,
        choices=sorted(BAUD_RATES.values()),
        default=1_000_000,
        help="bits/s (default 1000000)",
    )
    parser.add_argument(
        "--iterations", type=bench_args.positive_int, default=2000, help="samples per figure"
    )
    parser.add_argument(
        "--server",
        choices=("process", "thread"),
        default="process",
        help="run the emulator in a subprocess (default) or on a thread of this process",
    )
    parser.add_argument(
        "--no-wire-timing",
        action="store_true",
        help="profiling: replies as fast as the emulator can (the software overhead alone)",
    )
    args = parser.parse_args(argv)
    start = emulator_process if args.server == "process" else emulator_thread
    with start(args.servos, args.baud, not args.no_wire_timing) as port:
        result = measure(port, args.servos, args.baud, args.iterations)
    result.update(
        servos=args.servos,
        baud=args.baud,
        iterations=args.iterations,
        server=args.server,
        wire_timing=not args.no_wire_timing,
        cpus=os.cpu_count(),
        load_average_1min=round(os.getloadavg()[0], 2),
    )
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:34} {value}")
    return 0


if __name__ == "__main__":
    bench_args.run(main)
