"""The simulated world and OptiTrack for `robotctl sim mocap` and `robotctl run --sim`.

`SimProcess` keeps the servos where they are (in this process: the loopback bus of `run --sim`,
or the virtual U2D2 of `sim mocap --serve-bus`) and runs the world and the NatNet server in a
child process (spawned, so it shares neither the control loop's GIL nor zenoh's threads). A
sampler thread here reads the servos' present positions every `WorldConfig.step_s` (under the
bus's lock, about 0.2 ms for 17 servos) and sends them in small batches over a pipe; the child
integrates them (`sim_backend.world.SimWorld`) and serves frames from the world's state at each
frame's exposure time (`sim_backend.markers`), which trails the frame's send time by
`exposure_latency_s`. A frame whose exposure time the world has not reached yet waits for it (up
to `WORLD_WAIT_MAX_S` past its due time: sent late, but right); one the world has not reached even
then is stale: it goes out (that late) with every marker left out, as Motive sends a frame whose
markers it lost (a made-up pose would be measured as motion), and is counted (`WorldWatch`); the
summary warns when there were many. A world that fell behind integrates
its backlog in larger batches, which cost less per sample (`SimWorld.feed_many`).

At the end (`stop`) the child returns the world's history; `RunSummary` turns it into the lines
`run --sim` prints: distance travelled and the step length of each gait cycle next to the
quasi-static model's prediction for the same gait, robot and μ.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_ctl.config.robot import RobotConfig, id_ranges
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.realtime import (
    default_loop_cpus,
    keep_off_loop_cpu,
    keep_process_off_loop_cpu,
)
from robot_ctl.errors import DataError
from robot_ctl.gait import GaitParams
from robot_ctl.interrupts import stop_signals
from sim_backend.markers import MarkerConfig, MarkerSynth
from sim_backend.servo_model import AX12AServo
from sim_backend.world import (
    LONG_GAP_S,
    QUASISTATIC,
    ServoJoints,
    SimWorld,
    WorldConfig,
    WorldHistory,
    field_cycles,
    gait_motion,
    model_step_length,
)

SEND_EVERY_S = 0.005
"""The sampler wakes the sender once this much simulated time (s) of samples waits."""
SEND_MOST = 400
"""Most samples in one pipe message: a sender that fell behind sends its backlog in pieces, so
that building and pickling a message never holds the interpreter lock (shared with the control
loop) for long: 1000 samples take 1.3 ms, 50000 took 73 ms in one piece."""
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 60.0
GAIT_MODE = b'"mode":"gait"'
CHILD_SWITCH_INTERVAL_S = 0.0005
CHILD_NICE = 10  # only where the world must share the control loop's CPU
WORLD_WAIT_MAX_S = 0.5
"""A frame waits for the world at most this long (s) past its due time, then goes out stale
(without markers)."""
CATCH_UP_SAMPLES = 400
"""Most samples a quasi-static world on a flat floor integrates in one batch when behind."""
STALE_WARN_SHARE = 0.01
"""The summary warns when more than this share of the served frames was stale."""
MAX_CYCLES_SHOWN = 12  # step lengths listed one by one in the summary; longer runs are cut
MODEL_STEP_FOR_PERCENT_M = 5e-5
"""Below this model step length (m/cycle; it prints as 0.00 cm) no percentage is given."""


@dataclass(frozen=True)
class MocapOptions:
    """The simulated OptiTrack: NatNet version, frame rate, where it listens, whom it serves,
    markers.

    command_port 0 picks a free port; each client on client_host gets its frames unicast at the
    address its NAT_CONNECT came from (as Motive's unicast); data_port is the data port its
    server info reports (robotctl's recorders bind it by default).
    """

    fps: float = 360.0
    natnet: str = "4.1"
    host: str = "127.0.0.1"
    command_port: int = 1510
    client_host: str = "127.0.0.1"
    data_port: int = 1511
    markers: MarkerConfig = field(default_factory=MarkerConfig)
    # Each frame goes out this long after its mid-exposure (Motive's own is ~5 ms). The world
    # integrates servo samples in batches and trails real time by up to ~80 ms; with a shorter
    # latency frames would show a pose extrapolated past what the world has reached (half the
    # frames were stale copies at 4 ms). The NatNet stamps carry the latency, so the recorded
    # mid-exposure times are right.
    exposure_latency_s: float = 0.1

    def __post_init__(self) -> None:
        from robot_ctl.errors import UsageError
        from sim_backend.natnet_server import unicast_problem

        problem = unicast_problem(self.client_host)
        if problem is not None:
            raise UsageError(
                f"--client {problem}", "pass the receiving host's address, e.g. --client 127.0.0.1"
            )


class WorldGone(DataError):
    """The world's child process ended mid-run (exit 8, as a dead recorder: the trial's
    simulated motion and mocap end there)."""


@dataclass
class SimResult:
    """What the child process returns: the world's history and the NatNet server's counters."""

    history: WorldHistory
    server_stats: dict[str, int] = field(default_factory=dict)
    marker_frames: int = 0
    occluded_marker_frames: int = 0
    solve_s: float = 0.0
    contact_steps: int = 0
    samples_late: int = 0
    long_gap_s: float = 0.0
    frames_served: int = 0
    frames_waited: int = 0
    frames_stale: int = 0
    max_stale_s: float = 0.0


class SimProcess:
    """The world (and optional simulated OptiTrack) in a child process, fed from `servos`.

    `lock`: the lock that guards the servo models (LoopbackBus._lock, VirtualU2D2.lock).
    `yield_to_servos`: the child runs at nice 10 (see `child_main`).
    After `start()`, `command_port`/`data_port` tell where the NatNet server is.
    """

    def __init__(
        self,
        robot: RobotConfig,
        servos: Mapping[int, AX12AServo],
        lock: threading.Lock | None,
        world: WorldConfig,
        mocap: MocapOptions | None = None,
        yield_to_servos: bool = False,
    ) -> None:
        self.robot = robot
        self.yield_to_servos = yield_to_servos
        self.world_config = world
        self.mocap = mocap
        self.joints = ServoJoints(JointMap(robot), servos, lock)
        self.command_port: int | None = None
        self.data_port: int | None = mocap.data_port if mocap else None
        self.result: SimResult | None = None
        self._conn: Any = None
        self._process: Any = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._late = 0
        self._queue: deque[tuple[float, np.ndarray]] = deque()
        self._queued = threading.Event()
        self._last_queued = threading.Event()
        self.sampler_error: str | None = None
        self.failure: str | None = None  # why the child stopped taking samples mid-run
        self._failure_told = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> SimProcess:
        """Spawn the child and wait until its world (and NatNet server) are up; the first servo
        sample is the world's start. RuntimeError with the child's message if it fails."""
        context = multiprocessing.get_context("spawn")
        parent, child = context.Pipe(duplex=True)
        self._process = context.Process(
            target=child_main,
            args=(child, self.robot, self.world_config, self.mocap, self.yield_to_servos),
            name="robotctl-sim-world",
            daemon=True,
        )
        try:
            with _stop_signals_held():
                self._process.start()
            child.close()
            self._conn = parent
            return self._wait_ready(parent)
        except BaseException:  # Ctrl-C or SIGTERM mid-start: end the child before it speaks
            self._kill()
            raise

    def _wait_ready(self, parent: Any) -> SimProcess:
        if not parent.poll(START_TIMEOUT_S):
            self._kill()
            raise RuntimeError("the simulated world did not start within 30 s")
        try:
            kind, payload = parent.recv()
        except EOFError:
            kind, payload = "error", f"it exited with code {self._process.exitcode}"
        if kind != "ready":
            self._kill()
            raise RuntimeError(f"the simulated world failed to start: {payload}")
        self.command_port = payload.get("command_port")
        self._queue.append(self.joints.read())
        self._stop.clear()
        self._last_queued.clear()
        self._threads = [
            threading.Thread(target=self._sample_loop, name="sim-sampler", daemon=True),
            threading.Thread(target=self._send_loop, name="sim-sender", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        return self

    def stop(self) -> SimResult:
        """Stop sampling, let the child integrate the last samples, and collect its result."""
        if self.result is not None:
            return self.result
        self._stop.set()
        sampler, sender = self._threads or (None, None)
        if sampler is not None:
            sampler.join(5.0)
        self._queue.append(self.joints.read())
        self._last_queued.set()
        self._queued.set()
        behind = False
        if sender is not None:
            sender.join(STOP_TIMEOUT_S)
            behind = sender.is_alive()  # still inside a send: the pipe is not ours to write
        self._threads = []
        try:
            if self.sampler_error is not None:
                raise RuntimeError(f"the servo sampler failed: {self.sampler_error}")
            if self.failure is not None:
                raise RuntimeError(self.failure)
            if behind:
                raise RuntimeError(
                    f"the simulated world had not taken the trial's samples {STOP_TIMEOUT_S:.0f} "
                    "s after its end (it fell far behind real time), so it was stopped"
                )
            self._conn.send(("stop", None))
            if not self._conn.poll(STOP_TIMEOUT_S):
                raise RuntimeError("the simulated world did not finish within 60 s")
            kind, payload = self._conn.recv()
            if kind != "done":
                raise RuntimeError(f"the simulated world failed: {payload}")
            payload.samples_late = self._late
            self.result = payload
        finally:
            self._conn.close()
            self._process.join(5.0)
            if self._process.is_alive():
                self._kill()
        return self.result

    @property
    def world_pid(self) -> int | None:
        """The child process's pid once started, else None."""
        return self._process.pid if self._process is not None else None

    def __enter__(self) -> SimProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _kill(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.kill()  # SIGTERM is ignored there (see child_main)
            self._process.join(2.0)

    # ------------------------------------------------------------------ sampling

    def _sample_loop(self) -> None:
        """Read the servos every step on absolute deadlines; never blocks on the pipe."""
        keep_off_loop_cpu()
        period = self.world_config.step_s
        send_every = max(1, round(SEND_EVERY_S / period))
        next_due = time.monotonic() + period
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now < next_due:
                    self._stop.wait(next_due - now)
                    continue
                self._queue.append(self.joints.read())
                if len(self._queue) >= send_every:
                    self._queued.set()
                next_due += period
                if time.monotonic() > next_due:
                    self._late += 1
                    next_due = time.monotonic() + period
        except Exception as err:  # reported by stop(); the trial itself goes on
            self.sampler_error = f"{type(err).__name__}: {err}"
        finally:
            self._queued.set()

    def _send_loop(self) -> None:
        """Forward queued samples to the child in messages of at most SEND_MOST (blocks here,
        not in the sampler, when the child falls behind). A child that died ends it, with the
        cause in `failure`."""
        keep_off_loop_cpu()
        while True:
            self._queued.wait(0.05)
            self._queued.clear()
            sent = False
            while self._queue:
                batch = [self._queue.popleft() for _ in range(min(SEND_MOST, len(self._queue)))]
                t = np.array([b[0] for b in batch])
                q = np.vstack([b[1] for b in batch])
                try:
                    self._conn.send(("samples", (t, q)))
                except OSError:  # BrokenPipeError: the child is gone
                    self.failure = self._why_child_ended()
                    return
                sent = True
            if not sent and self._last_queued.is_set():
                return

    def _why_child_ended(self) -> str:
        """What the child said before it ended (its traceback), else how it ended."""
        with suppress(EOFError, OSError):
            while self._conn.poll(0):
                kind, payload = self._conn.recv()
                if kind == "error":
                    return f"the simulated world failed: {str(payload).strip()}"
        self._process.join(1.0)
        code = self._process.exitcode
        if code is None:
            how = "it closed its end of the pipe"
        elif code < 0:
            how = f"killed by {signal.Signals(-code).name}" + (
                ", perhaps for lack of memory" if code == -signal.SIGKILL else ""
            )
        else:
            how = f"exit code {code}"
        return f"the simulated world (pid {self._process.pid}) ended mid-run ({how})"

    @property
    def failure_told(self) -> bool:
        """`check` has raised the child's failure (the trial's stop reason carries it)."""
        return self._failure_told

    def check(self) -> None:
        """Raise, once, WorldGone when the child ended mid-run (for the trial's sinks: the trial
        then stops safely, as for a dead recorder)."""
        if self.failure is not None and not self._failure_told:
            self._failure_told = True
            raise WorldGone(
                f"{self.failure}: the simulated robot no longer moves and the simulated "
                "OptiTrack sends nothing",
                "run it again; if it ends the same way, report this message (and the world's "
                "traceback, if one is above) with the command line you ran",
            )


@contextmanager
def _stop_signals_held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back while the child is spawned, then raise them again
    for their own handlers: cut off half way through its start-up data, the child prints a
    traceback of its own. (A thread's signal mask would not do: numpy's BLAS threads would
    take the signal, and Python runs its handler in the main thread all the same.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def note(signum: int, frame: object) -> None:
        caught.append(signum)

    previous = {s: signal.signal(s, note) for s in stop_signals()}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)


def child_main(
    conn: Any,
    robot: RobotConfig,
    config: WorldConfig,
    mocap: MocapOptions | None,
    yield_to_servos: bool = False,
) -> None:
    """The child process: integrate samples from `conn`, serve NatNet frames, return the result.

    SIGINT, SIGTERM and SIGHUP are ignored (the parent decides when the world stops: a Ctrl-C
    or a closed terminal, or `kill -TERM -PGID` from a service manager, reaches the whole group; the
    child ends by itself when the parent's end of the pipe closes), the GIL switch interval is
    0.5 ms, so the NatNet thread gets to send each frame on time while the main thread
    integrates, and the process runs off the CPU the parent's control loop pins itself to, so
    that the loop keeps its CPU; only where it cannot (one CPU) it runs at nice 10 as well
    (`_nice_if_sharing_the_loop_cpu`).
    `yield_to_servos` (`sim mocap --serve-bus`): nice 10 always, because the world then shares
    its CPU with the virtual U2D2, whose replies a `robotctl run` times out on (2 CPUs, body60
    at 200 Hz, 2 cycles: 45-109 failed reads at nice 0, 36-38 at nice 10, 12 with the world
    stopped, 5-6 against `robotctl sim bus`).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    sys.setswitchinterval(CHILD_SWITCH_INTERVAL_S)
    loop_cpus = default_loop_cpus()  # before keep_off_loop_cpu narrows what this may use
    keep_process_off_loop_cpu()
    if yield_to_servos and hasattr(os, "nice"):
        os.nice(CHILD_NICE)
    else:
        _nice_if_sharing_the_loop_cpu(loop_cpus)
    try:
        world = SimWorld(robot, config)
        watch = WorldWatch(world)
        server = None
        synth = None
        if mocap is not None:
            server, synth = _start_server(world, watch, robot, mocap)
        conn.send(("ready", {"command_port": server.command_port if server else None}))
    except Exception as err:  # report any start-up failure to the parent, then end
        with suppress(EOFError, OSError):  # the parent may be gone already
            conn.send(("error", f"{type(err).__name__}: {err}"))
        return
    flat = config.model == QUASISTATIC and config.field is None
    most = max(config.batch_samples, CATCH_UP_SAMPLES) if flat else config.batch_samples
    world.on_advance = watch.advanced  # a frame waiting for the world wakes at each batch
    try:
        while _integrate_next(conn, world, most):
            pass
        world.flush()
        watch.finish()
        stats: dict[str, int] = {}
        if server is not None:
            server.stop()
            s = server.stats
            stats = {
                "frames_sent": s.frames_sent,
                "late_frames": s.late_frames,
                "max_lateness_us": s.max_lateness_ns // 1000,
                "send_errors": s.send_errors,
                "connects": s.connects,
            }
        conn.send(
            (
                "done",
                SimResult(
                    world.history(),
                    stats,
                    synth.frames if synth else 0,
                    synth.occluded_frames if synth else 0,
                    world.solve_s,
                    world.contact_steps,
                    long_gap_s=world.long_gap_s,
                    frames_served=watch.frames,
                    frames_waited=watch.waited,
                    frames_stale=watch.stale,
                    max_stale_s=watch.max_behind_s,
                ),
            )
        )
    except (EOFError, BrokenPipeError):  # the parent went away: nothing left to report to
        return
    except Exception:
        with suppress(EOFError, OSError):  # the parent may be gone as well
            conn.send(("error", traceback.format_exc()))


def _nice_if_sharing_the_loop_cpu(loop_cpus: frozenset[int]) -> None:
    """Lower this process's priority (nice CHILD_NICE) when it may run on the loop's CPUs.

    Off that CPU, nice would only starve the world behind other work: with two busy loops on a
    2-CPU VM (body60 0.5 Hz, 3 cycles, recorded), at nice 10 40-52 % of the frames were served
    before the world reached them and the stream fell up to 7 s behind; at nice 0 under 1 %
    and at most 0.2 s, with the loop's lateness p99 the same (7-17 µs).
    """
    if not hasattr(os, "nice"):
        return
    cpus = frozenset(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    if cpus is None or cpus & loop_cpus:
        os.nice(CHILD_NICE)  # the control loop in the parent comes first


def _integrate_next(conn: Any, world: SimWorld, most: int) -> bool:
    """Feed the world the next batch of samples from `conn`: the next message and, when more
    wait (the world fell behind), those too, up to `most` samples. False once "stop" came."""
    kind, payload = conn.recv()
    if kind == "stop":
        return False
    if kind != "samples":
        return True
    times, joints = [payload[0]], [payload[1]]
    count = len(payload[0])
    going = True
    while count < most and conn.poll(0):
        kind, payload = conn.recv()
        if kind == "stop":
            going = False
            break
        if kind == "samples":
            times.append(payload[0])
            joints.append(payload[1])
            count += len(payload[0])
    world.feed_many(np.concatenate(times), np.vstack(joints))
    return going


class WorldWatch:
    """Lets the NatNet thread wait until the world (integrated by the child's main thread) has
    reached a frame's exposure time, and counts the frames served before it had: stale ones,
    which go out without markers.

    A frame waits at most `max_wait_s` past its due time (it goes out that much late, and the
    ingest still dates it by its mid-exposure stamp); after `finish` (no samples will come)
    frames neither wait nor count.
    """

    def __init__(self, world: SimWorld, max_wait_s: float = WORLD_WAIT_MAX_S) -> None:
        self.world = world
        self.max_wait_s = max_wait_s
        self.frames = 0
        self.waited = 0
        self.stale = 0
        self.max_behind_s = 0.0
        self._finished = False
        self._changed = threading.Condition()

    def advanced(self) -> None:
        """The world may have integrated further: wake the waiting frame."""
        with self._changed:
            self._changed.notify_all()

    def finish(self) -> None:
        """The world has integrated its last sample: stop waiting and counting."""
        with self._changed:
            self._finished = True
            self._changed.notify_all()

    def wait_for(self, exposure_s: float, due_s: float) -> bool:
        """Wait until the world reached `exposure_s` (monotonic s), at most until `due_s` +
        `max_wait_s`; False (and counted stale) when it had not by then."""
        with self._changed:
            if self._finished:
                return True
            self.frames += 1
            latest = self.world.latest_time
            if latest is not None and latest >= exposure_s:
                return True
            self.waited += 1
            give_up = due_s + self.max_wait_s
            while not self._finished:
                left = give_up - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)
                latest = self.world.latest_time
                if latest is not None and latest >= exposure_s:
                    return True
            if self._finished:
                return True
            self.stale += 1
            if latest is not None:
                self.max_behind_s = max(self.max_behind_s, exposure_s - latest)
            return False


def _start_server(
    world: SimWorld, watch: WorldWatch, robot: RobotConfig, mocap: MocapOptions
) -> tuple[Any, Any]:
    """A started SimNatNetServer whose markers come from `world` at each frame's exposure time
    (waiting for the world through `watch`)."""
    from sim_backend.natnet_server import SimNatNetServer

    synth = MarkerSynth(world.bodies_at, robot.n_modules, mocap.markers)
    holder: dict[str, Any] = {}

    def exposure_s(t_s: float) -> float:
        server = holder.get("server")
        start = server.stream_start_ns if server is not None else None
        if start is None:
            return time.monotonic()
        return start / 1e9 + t_s - mocap.exposure_latency_s

    def markers(t_s: float) -> np.ndarray:
        exposure = exposure_s(t_s)
        server = holder.get("server")
        streaming = server is not None and server.stream_start_ns is not None
        if streaming and not watch.wait_for(exposure, exposure + mocap.exposure_latency_s):
            return synth.unseen()  # the world is not there yet: no pose to show
        return synth.positions(exposure)

    def orientations(t_s: float) -> np.ndarray:
        return synth.orientations(exposure_s(t_s))

    server = SimNatNetServer(
        markers,
        fps=mocap.fps,
        natnet_version=mocap.natnet,
        host=mocap.host,
        command_port=mocap.command_port,
        client_host=mocap.client_host,
        data_port=mocap.data_port,
        exposure_latency_s=mocap.exposure_latency_s,
        orientation_source=orientations,
    )
    holder["server"] = server
    server.start()
    return server, synth


# ---------------------------------------------------------------------------- run --sim summary


class GaitWindow:
    """A trial sink that notes when the gait set points start (t_ns of the first `cmd` in mode
    "gait", tick 0) and which tick was the last; cheap enough for the control loop (one bytes
    search per message, the last payload decoded only when asked)."""

    def __init__(self) -> None:
        self.first_ns: int | None = None
        self._last_payload: bytes | None = None

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        if kind == "cmd" and GAIT_MODE in payload:
            if self.first_ns is None:
                self.first_ns = t_ns
            self._last_payload = payload

    @property
    def last_tick(self) -> int | None:
        """Index of the last gait set point (0 = the first), or None before any."""
        if self._last_payload is None:
            return None
        return int(json.loads(self._last_payload)["tick"])


@dataclass(frozen=True)
class RunSummary:
    """The world's motion in a `run --sim` next to the model's prediction."""

    lines: tuple[str, ...]
    figures: dict[str, Any]


def _first_and_last(per_cycle: list[str]) -> list[str]:
    """A summary's per-cycle figures; of a long run (over MAX_CYCLES_SHOWN cycles) the first
    six and the last five only, not 2 KB."""
    if len(per_cycle) <= MAX_CYCLES_SHOWN:
        return per_cycle
    return [*per_cycle[:6], "…", *per_cycle[-5:]]


def _field_lines(
    world: SimWorld,
    result: SimResult,
    t0: float,
    freq_hz: float,
    model: float,
    figures: dict[str, Any],
) -> list[str]:
    """The summary's account of the Lego field per cycle (`field_cycles`: feet over the board,
    brick contacts), and a warning when cycles ran off the board: their steps are flat floor's,
    yet the mean above counts them (it did, unsaid: body60 at 1 Hz leaves the 1.5 m board in
    its third cycle)."""
    steps = figures["cycle_steps_m"]
    cycles = field_cycles(world, result.history, t0, freq_hz, len(steps))
    figures["field_on_board"] = list(cycles.on_board)
    figures["field_contact_s"] = list(cycles.contact_s)
    shares = _first_and_last([f"{share * 100:.0f}%" for share in cycles.on_board])
    contacts = _first_and_last([f"{seconds:.2f}" for seconds in cycles.contact_s])
    lines = [
        f"  Lego field, per cycle: feet over the board {' '.join(shares)}; a brick pushing a "
        f"leg {' '.join(contacts)} s"
    ]
    off = [c + 1 for c, share in enumerate(cycles.on_board) if share < 1.0]
    assert world.config.field is not None
    if off:
        on = [step for step, share in zip(steps, cycles.on_board, strict=True) if share >= 1.0]
        mean_on = sum(on) / len(on) if on else math.nan
        figures["field_mean_step_m"] = mean_on
        if on:
            versus = (
                f" ({(mean_on / model - 1.0) * 100:+.1f} % vs model)"
                if abs(model) >= MODEL_STEP_FOR_PERCENT_M
                else ""
            )
            kept = (
                f"over the {len(on)} cycle(s) wholly on it: mean {mean_on * 100:+.2f} "
                f"cm/cycle{versus}"
            )
        else:
            kept = "no cycle was wholly on it"
        lines.append(
            f"  warning: cycle(s) {id_ranges(off)} ran partly or wholly off the board, so the "
            f"mean above mixes the Lego field with the flat floor; {kept}. The board is "
            f"{world.config.field.size_m[0]:.2f} m long: run fewer cycles, "
            "or place the board with --field-origin X,Y"
        )
    return lines


def run_summary(
    result: SimResult,
    window: GaitWindow,
    robot: RobotConfig,
    gait: GaitParams,
    freq_hz: float,
    hz: float,
    config: WorldConfig,
) -> RunSummary:
    """Distance travelled, per-cycle step length and the model's step length (same gait, robot,
    μ) as printable lines and a dict of the figures (m, rad, %)."""
    history = result.history
    model = model_step_length(robot, gait, config.mu)
    head = (
        f"sim world ({config.model}, mu {config.mu:g}"
        + (", Lego field" if config.field is not None else "")
        + f"): {'' if config.model == QUASISTATIC else 'quasi-static '}model step length "
        f"{model * 100:+.2f} cm/cycle "
        f"({model / robot.body_length_m:+.3f} BL)"
    )
    figures: dict[str, Any] = {"model_step_m": model}
    if history.t.size < 2 or window.first_ns is None:
        return RunSummary((head, "  no gait motion was simulated"), figures)
    t0 = window.first_ns / 1e9
    # Tick k commands phase k·freq/hz cycles, the last one the end of the gait; --cycles is
    # rounded to whole ticks, so a count within half a tick of a whole number is that number.
    cycles = (window.last_tick or 0) * freq_hz / hz
    if abs(cycles - round(cycles)) <= 0.5 * freq_hz / hz:
        cycles = float(round(cycles))
    motion = gait_motion(history, t0, freq_hz, cycles)
    steps = motion.cycle_steps_m
    mean = motion.mean_step_m
    figures.update(
        {
            "distance_m": motion.total_distance_m,
            "gait_distance_m": motion.distance_m,
            "gait_cycles": cycles,
            "cycle_steps_m": list(steps),
            "mean_step_m": mean,
            "step_vs_model_pct": (
                (mean / model - 1.0) * 100
                if steps and abs(model) >= MODEL_STEP_FOR_PERCENT_M
                else math.nan
            ),
            "heading_change_deg": math.degrees(motion.heading_change_rad),
            "end_pose": list(motion.end_pose),
        }
    )
    lines = [
        head,
        f"  travelled {motion.total_distance_m:.3f} m in all (start to end pose), "
        f"{motion.distance_m:.3f} m over {cycles:.2f} gait cycles, heading change "
        f"{math.degrees(motion.heading_change_rad):+.1f} deg",
    ]
    if steps:
        shown = _first_and_last([f"{s * 100:+.2f}" for s in steps])
        if len(steps) > MAX_CYCLES_SHOWN:
            shown.append(f"({len(steps)} cycles)")
        per_cycle = " ".join(shown)
        versus = (
            f"({(mean / model - 1.0) * 100:+.1f} %)"
            if abs(model) >= MODEL_STEP_FOR_PERCENT_M
            else "(the model does not move: no percentage)"
        )
        lines.append(
            f"  step length per cycle: {per_cycle} cm; mean {mean * 100:+.2f} cm/cycle "
            f"({mean / robot.body_length_m:+.3f} BL) vs model {model * 100:+.2f} {versus}"
        )
    else:
        lines.append("  no whole gait cycle was run: no step length")
    if config.field is not None and steps:
        lines += _field_lines(SimWorld(robot, config), result, t0, freq_hz, model, figures)
    span = float(history.t[-1] - history.t[0])
    if result.long_gap_s > 0.005 * span:
        lines.append(
            f"  warning: {result.long_gap_s:.2f} s of {span:.1f} s fell in gaps over "
            f"{LONG_GAP_S * 1000:.0f} ms between servo samples (a busy machine); the world "
            "interpolated them: motion is approximate"
        )
    stats = result.server_stats
    if stats:
        waited = (
            f"; {result.frames_waited} waited for the world to reach their exposure time"
            if result.frames_waited
            else ""
        )
        lines.append(
            f"  simulated OptiTrack: {stats.get('frames_sent', 0)} frames sent, "
            f"{stats.get('late_frames', 0)} sent over a frame period late (max "
            f"{stats.get('max_lateness_us', 0) / 1000:.1f} ms), none skipped{waited}"
        )
        figures["mocap_frames_stale"] = result.frames_stale
        figures["mocap_frames_served"] = result.frames_served
        stale_line = stale_frames_warning(result)
        if stale_line:
            lines.append(stale_line)
    return RunSummary(tuple(lines), figures)


def stale_frames_warning(result: SimResult, *, in_run: bool = True) -> str | None:
    """The summary's warning when more than STALE_WARN_SHARE of the simulated OptiTrack's frames
    were served before the world had reached their exposure time; None otherwise. `in_run`:
    the summary of `run --sim` (whose step lengths come from the world's history), else that
    of `sim mocap`."""
    served, stale = result.frames_served, result.frames_stale
    if not served or stale <= STALE_WARN_SHARE * served:
        return None
    return (
        f"  warning: {stale} of {served} simulated OptiTrack frames ({stale / served:.0%}) were "
        "stale: the world had not reached their exposure time (up to "
        f"{result.max_stale_s * 1000:.0f} ms short), so they went out without markers. The "
        "simulated world fell behind on this machine; a recording of these frames has gaps "
        "there, which analyze leaves out: "
        + (
            "rerun on a quieter machine or with a lower --hz. (The step lengths printed above "
            "come from the world's own history, which it completed after the fact.)"
            if in_run
            else "rerun on a quieter machine or with a lower --fps."
        )
    )


# ---------------------------------------------------------------------------- a plain gait driver


class GaitDriver:
    """Drives the servos of `bus` with a gait at `hz` set points/s on a thread (`sim mocap --gait`).

    No lifecycle beyond torque on and the robot's slew limit (which also brings the joints from
    where they are into the gait): a moving robot for the simulated OptiTrack, not a trial. The
    gait is checked (`check_gait` at `freq_hz`) before anything moves.
    """

    def __init__(
        self,
        bus: Any,
        robot: RobotConfig,
        gait: GaitParams,
        freq_hz: float,
        hz: float = 200.0,
    ) -> None:
        from robot_ctl.control.safety import SlewLimiter, check_gait
        from robot_ctl.gait import GaitGenerator

        self.bus = bus
        self.generator = GaitGenerator(gait, robot.n_modules)
        check_gait(robot, self.generator, freq_hz=freq_hz)
        self.jointmap = JointMap(robot)
        self.slew = SlewLimiter.for_robot(robot)
        self.freq_hz = freq_hz
        self.hz = hz
        self.ids = [int(i) for i in self.jointmap.servo_ids]
        self.ticks = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> GaitDriver:
        """Torque on and start writing set points."""
        self.bus.set_torque(self.ids, True)
        self._thread = threading.Thread(target=self._run, name="sim-gait-driver", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop writing set points (the servos hold their last goals)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def _run(self) -> None:
        period = 1.0 / self.hz
        result = self.bus.read_states(self.ids)
        present = np.array([result.states[i].position_ticks for i in self.ids], dtype=float)
        commanded = self.jointmap.from_ticks(present)
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            due = start + k * period
            now = time.monotonic()
            if now < due:
                self._stop.wait(due - now)
                continue
            tau = 2.0 * math.pi * self.freq_hz * k * period
            target = self.jointmap.to_radians(self.generator.at(tau))
            commanded = self.slew.limit(commanded, target, period)
            self.bus.write_goals(self.ids, self.jointmap.to_ticks(commanded).tolist())
            self.ticks = k
            k = max(k + 1, int((time.monotonic() - start) / period))
