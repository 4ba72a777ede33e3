"""Real-time settings for the control loop: SCHED_FIFO, CPU affinity, a CPU wake-up latency hold.

Linux applies scheduling policy and affinity per thread, and new threads inherit them from the
thread that creates them. So: start helper threads (telemetry, recorder, zenoh sessions) first,
then call `enable_realtime()` from the loop thread; helper threads that might be created later
call `reset_to_normal()` when they start. When the OS refuses (no CAP_SYS_NICE / rtprio limit,
not Linux), `RealtimeResult.message` says what was not applied: print it once.

`CpuWakeLatencyHold` is process-wide: while it is open, idle CPUs poll instead of entering a sleep
state, so the loop's wake-ups do not wait for a CPU (or, in a VM, the hypervisor) to wake.
"""

from __future__ import annotations

import contextlib
import os
import struct
import sys
from collections.abc import Iterable
from dataclasses import dataclass

DEFAULT_PRIORITY = 40  # below the IRQ threads of PREEMPT_RT kernels (50), above everything else
# The GIL switch interval is left at CPython's 5 ms by default. With tools/bench/loop.py at 1 kHz
# (full tick, telemetry and recorder threads running; one 3 s run each on a loaded 2-CPU VM) the
# interval-error p99 was 23 µs at 5 ms, 108 µs at 0.5 ms and 226 µs at 0.1 ms: a short interval
# lets helper threads take the GIL away mid-tick and during the final spin, while the loop gets
# the GIL back soon enough at 5 ms because the helpers release it whenever they block.
DEFAULT_SWITCH_INTERVAL_S: float | None = None

# The CPUs the process could use before any pinning, restored by reset_to_normal().
_ORIGINAL_CPUS: frozenset[int] | None = (
    frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
)


@dataclass(frozen=True)
class RealtimeResult:
    """What `enable_realtime` achieved.

    fifo: SCHED_FIFO is in force for the calling thread. cpus: the CPUs the thread is pinned to,
    or None when affinity was not set. switch_interval_s: the GIL switch interval now in force.
    message: one line for the user when something was not applied (None when all was).
    """

    fifo: bool
    priority: int
    cpus: frozenset[int] | None
    switch_interval_s: float
    message: str | None


def default_loop_cpus() -> frozenset[int]:
    """The CPU to pin the loop to: the highest-numbered CPU this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        allowed = os.sched_getaffinity(0)
        if allowed:
            return frozenset({max(allowed)})
    return frozenset()


def enable_realtime(
    priority: int = DEFAULT_PRIORITY,
    cpus: Iterable[int] | None = None,
    switch_interval_s: float | None = DEFAULT_SWITCH_INTERVAL_S,
) -> RealtimeResult:
    """Put the calling thread on SCHED_FIFO at `priority` (1..99) and pin it to `cpus`.

    cpus None pins to `default_loop_cpus()`; an empty iterable leaves affinity alone.
    switch_interval_s: sets the interpreter's GIL switch interval (s); None (the default) leaves
    it alone (see DEFAULT_SWITCH_INTERVAL_S for why). Never raises for a refusal by the OS: the
    result's `message` says what was not applied.
    """
    if not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be 1..99, got {priority}")
    problems: list[str] = []
    fifo = False
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except (PermissionError, OSError) as err:
            problems.append(f"SCHED_FIFO refused ({err.strerror or err})")
    else:
        problems.append("SCHED_FIFO is not available on this OS")

    pinned: frozenset[int] | None = None
    wanted = default_loop_cpus() if cpus is None else frozenset(cpus)
    if wanted:
        if hasattr(os, "sched_setaffinity"):
            global _ORIGINAL_CPUS
            if _ORIGINAL_CPUS is None:
                _ORIGINAL_CPUS = frozenset(os.sched_getaffinity(0))
            try:
                os.sched_setaffinity(0, wanted)
                pinned = wanted
            except (PermissionError, OSError, ValueError) as err:
                problems.append(f"CPU affinity {sorted(wanted)} refused ({err})")
        else:
            problems.append("CPU affinity is not available on this OS")

    if switch_interval_s is not None:
        sys.setswitchinterval(switch_interval_s)

    message = None
    if problems:
        message = (
            "real-time scheduling not fully applied: "
            + "; ".join(problems)
            + " (the loop still runs; for lower jitter run as root or grant CAP_SYS_NICE, "
            "e.g. `sudo setcap cap_sys_nice+ep $(readlink -f $(which python3))`, or raise "
            "`rtprio` in /etc/security/limits.conf)"
        )
    return RealtimeResult(fifo, priority, pinned, sys.getswitchinterval(), message)


def keep_off_loop_cpu(pid: int = 0) -> None:
    """Keep a helper off the CPU the control loop pins itself to (`default_loop_cpus`), when
    there is another: the calling thread (pid 0; from a fresh process, the whole process, as
    threads inherit it) or the main thread of process `pid` (call it right after starting it).

    Helpers that share the loop's CPU are woken onto it and then moved away by the kernel's load
    balancer, which interrupts the spinning loop (interval-error p99 at 200 Hz: 88 µs with the
    sidecar and emulator free, 48 µs with them pinned off, same run). Never raises.
    """
    if not hasattr(os, "sched_setaffinity"):
        return
    with contextlib.suppress(OSError):
        others = frozenset(os.sched_getaffinity(pid)) - default_loop_cpus()
        if others:
            os.sched_setaffinity(pid, others)


def keep_process_off_loop_cpu() -> None:
    """`keep_off_loop_cpu` for every thread of this process (a helper process of its own: the
    sidecar, the world): imports start threads before it can run (numpy's BLAS pool), and
    those would stay free to run on the loop's CPU. Threads started later inherit it, and
    `reset_to_normal` keeps them off it. Never raises."""
    if not hasattr(os, "sched_setaffinity"):
        return
    global _ORIGINAL_CPUS
    with contextlib.suppress(OSError):
        # From the caller's CPUs: a BLAS thread may have pinned itself to the loop's one.
        others = frozenset(os.sched_getaffinity(0)) - default_loop_cpus()
        if not others:
            return
        _ORIGINAL_CPUS = others  # what reset_to_normal gives back (the publisher's thread)
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setaffinity(int(tid), others)


def reset_to_normal() -> None:
    """Put the calling thread back on normal time-sharing and on the process's original CPUs.

    For helper threads that may have inherited the loop thread's settings. Does nothing where the
    OS lacks the calls; never raises.
    """
    if hasattr(os, "sched_getscheduler"):
        try:
            if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    if _ORIGINAL_CPUS and hasattr(os, "sched_setaffinity"):
        try:
            if frozenset(os.sched_getaffinity(0)) != _ORIGINAL_CPUS:
                os.sched_setaffinity(0, _ORIGINAL_CPUS)
        except OSError:
            pass


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


def cpu_latency_request_us(device: str = CPU_LATENCY_DEVICE) -> int | None:
    """The kernel's CPU wake-up latency target now (µs; 0 while some process holds it there), or
    None when `device` cannot be read (not root, not Linux)."""
    try:
        fd = os.open(device, os.O_RDONLY)
    except OSError:
        return None
    try:
        data = os.read(fd, 4)
    except OSError:
        return None
    finally:
        os.close(fd)
    return int(struct.unpack("=i", data)[0]) if len(data) == 4 else None


class CpuWakeLatencyHold:
    """Asks the kernel for 0 µs CPU wake-up latency while open (Linux PM QoS, as cyclictest does).

    Writing a 32-bit 0 to /dev/cpu_dma_latency and keeping the file open keeps every idle CPU in
    its polling state; closing the file (or the process ending, however it ends) lifts the
    request. On this project's 2-CPU VM (a KVM guest whose idle state is a halt) the hold cut
    tools/bench/host_noise.py's sleep-overshoot p99 from 410-530 µs to 100-120 µs, stalls of a
    spinning thread from ~250 to ~65 per second, and stolen time from 2 % to 0.4 %; under
    tools/bench/loop.py's load the VM's steal fell from 5-13 % to 0.1 %. The cost is power: idle
    CPUs spin for the length of the trial.

    device: path of the PM QoS device. When it cannot be opened or written (not root, no such
    device), `held` is False and `message` says what to do; nothing raises.
    """

    def __init__(self, device: str = CPU_LATENCY_DEVICE) -> None:
        self.device = device
        self._fd: int | None = None
        self.message: str | None = None

    @property
    def held(self) -> bool:
        """True while the 0 µs request is in force."""
        return self._fd is not None

    def acquire(self) -> bool:
        """Make the request (idempotent); return `held`. A refusal sets `message`."""
        if self._fd is not None:
            return True
        try:
            fd = os.open(self.device, os.O_WRONLY | getattr(os, "O_CLOEXEC", 0))
        except OSError as err:
            self.message = self._refused(err)
            return False
        try:
            os.write(fd, struct.pack("=i", 0))
        except OSError as err:
            os.close(fd)
            self.message = self._refused(err)
            return False
        self._fd = fd
        self.message = None
        return True

    def release(self) -> None:
        """Lift the request (idempotent)."""
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.close(fd)

    def _refused(self, err: OSError) -> str:
        return (
            f"CPU wake-up latency not held at 0 µs: cannot write {self.device} "
            f"({err.strerror or err}); idle CPUs may sleep and wake the loop late (run as root, or "
            f'let the user write it with a udev rule: KERNEL=="cpu_dma_latency", '
            f'GROUP="<group>", MODE="0660")'
        )

    def __enter__(self) -> CpuWakeLatencyHold:
        self.acquire()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()
