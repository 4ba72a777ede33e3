"""Inject host stalls, as a noisy shared VM does, to find tests and loops that assume a quiet host.

On each CPU a child process at SCHED_FIFO priority 99 sleeps a random 50-250 ms, then spins a
random 2-25 ms, pre-empting everything else on that CPU, `robotctl run`'s real-time loop
included. With the defaults, `tools/bench/host_noise.py` reads about 7-8 stalls over 0.5 ms a
second and a sleep-overshoot p99 of about 14 ms: what the noisiest CI hosts showed.

    sudo python tools/stall_injector.py --seconds 600 &
    python -m pytest -q -m "not slow" -n 2

Needs CAP_SYS_NICE (root). The kernel's real-time throttling (sched_rt_runtime_us) still leaves
5 % of each second to other tasks whatever the settings.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import signal
import sys
import time


def stall_forever(cpu: int, pause_ms: tuple[float, float], spin_ms: tuple[float, float]) -> None:
    """Pin to `cpu`, take SCHED_FIFO 99, then alternate a random pause and a random busy spin
    (both ranges in ms) until killed."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
    rng = random.Random(cpu)
    while True:
        time.sleep(rng.uniform(*pause_ms) / 1000.0)
        end = time.perf_counter() + rng.uniform(*spin_ms) / 1000.0
        while time.perf_counter() < end:
            pass


def parse_range(text: str) -> tuple[float, float]:
    """'LOW:HIGH' in ms, 0 <= LOW <= HIGH (argparse type)."""
    try:
        low, high = (float(part) for part in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LOW:HIGH in ms, e.g. 2:25") from None
    if not 0 <= low <= high:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= LOW <= HIGH")
    return low, high


def main(argv: list[str] | None = None) -> int:
    """Run the stall children for `--seconds` (or until SIGINT/SIGTERM); 0, or 2 on a refusal."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="how long (default 600)")
    parser.add_argument("--pause", type=parse_range, default=(50.0, 250.0), help="ms, LOW:HIGH")
    parser.add_argument("--spin", type=parse_range, default=(2.0, 25.0), help="ms, LOW:HIGH")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        parser.error(f"--seconds {args.seconds}: give a finite number of seconds > 0")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        print(
            "stall_injector: SCHED_FIFO refused; fix: run as root (needs CAP_SYS_NICE)",
            file=sys.stderr,
        )
        return 2
    children = []
    for cpu in sorted(os.sched_getaffinity(0)):
        pid = os.fork()
        if pid == 0:
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            stall_forever(cpu, args.pause, args.spin)
        children.append(pid)
    print(f"stall_injector: stalling CPUs {sorted(os.sched_getaffinity(0))} for {args.seconds} s")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        time.sleep(args.seconds)
    except KeyboardInterrupt:
        pass
    finally:
        for pid in children:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
