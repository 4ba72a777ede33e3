"""`robotctl run`: run a gait on the robot (or the simulator) at a fixed rate, with telemetry."""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from robot_ctl import __version__, messages
from robot_ctl.cli.outdir import make_output_dir
from robot_ctl.cli.sim_world import SimRun, add_world_flags
from robot_ctl.cli.terminal import rewritten_line
from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.config.firmware import default_firmware_path
from robot_ctl.config.robot import template_calibration_warning
from robot_ctl.control.realtime import CpuWakeLatencyHold, enable_realtime, reset_to_normal
from robot_ctl.control.safety import (
    double_stance_warning,
    servo_load_warning,
    servo_speed_warning,
    three_digits,
)
from robot_ctl.control.trial import READBACK_MARGIN_NS, TrialPlan, TrialResult, TrialRunner, prepare
from robot_ctl.errors import ConfigError, ExitCode, Interrupted, UsageError
from robot_ctl.gait import DEFAULT_FREQ_HZ, MAX_FREQ_HZ, MIN_FREQ_HZ, parse_gait
from robot_ctl.hal.bus import ServoBus
from robot_ctl.interrupts import interrupt_cause, stop_signals
from robot_ctl.mocap.ingest import parse_mocap_target
from robot_ctl.model.friction import require_mu
from robot_ctl.sidecar import RecordSpec, SidecarLink, SidecarSpec, TelemetrySpec
from robot_ctl.telemetry.session import add_zenoh_flags

MAX_RUN_TICKS = 10**11  # over three years at 1 kHz: longer is a typo, not a trial
DEFAULT_MOCAP_DATA_PORT = 1511
DEFAULT_BAUD = 1_000_000  # the AX-12A factory rate, and what robotctl provisions
_WORLD_FLAGS = ("--world", "--world-model", "--start", "--field", "--field-origin", "--servo-rpm",
                "--mocap-sim", "--marker-noise-mm", "--marker-dropout", "--marker-gap-frames",
                "--foot-markers", "--marker-seed")  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl run`."""
    p = subparsers.add_parser(
        "run",
        help="run a gait on the robot or the simulator",
        description="Run a gait at a fixed set-point rate: connect, check the servos against the "
        "robot config, torque on, ramp into the gait, run, ramp to rest, torque off. Ctrl-C or "
        "SIGTERM stops safely (press Ctrl-C twice to skip the ramp to rest).",
    )
    p.add_argument("--gait", required=True, help="body60, leg30, hybrid45_15, or a gait YAML file")
    p.add_argument(
        "--hz", type=float, default=200.0, help="set points per second (1-1000, default 200)"
    )
    p.add_argument(
        "--freq",
        type=float,
        default=DEFAULT_FREQ_HZ,
        help=f"gait cycles per second (0.001-5, default {DEFAULT_FREQ_HZ:g})",
    )
    p.add_argument("--robot", help="robot config YAML (default: the shipped robot_n6.yaml)")
    p.add_argument("--modules", type=int, help="use the shipped robot_n<N>.yaml (4..8)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--port", help="serial port of the U2D2, or 'auto'")
    where.add_argument("--sim", action="store_true", help="run on the simulated servos")
    p.add_argument("--baud", type=int, help=f"bus baud rate (default {DEFAULT_BAUD})")
    p.add_argument(
        "--latency-ms",
        type=float,
        default=1.0,
        help="USB latency the reply timeout allows for (default 1; use 16 if the FTDI latency "
        "timer cannot be lowered)",
    )
    end = p.add_mutually_exclusive_group()
    end.add_argument("--cycles", type=float, help="stop after this many gait cycles")
    end.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--force", action="store_true", help="run even if the bus differs from config")
    p.add_argument(
        "--keep-torque", action="store_true", help="leave torque on at the end (default: off)"
    )
    p.add_argument("--record", metavar="DIR", help="record the trial to an MCAP file in DIR")
    p.add_argument(
        "--mocap",
        metavar="HOST[:PORT]",
        help="record and publish the OptiTrack stream of Motive at HOST (command port, "
        "default 1510; data arrives unicast on --mocap-data-port)",
    )
    p.add_argument(
        "--mocap-data-port",
        type=int,
        help=f"local NatNet data port (with --mocap; default {DEFAULT_MOCAP_DATA_PORT})",
    )
    p.add_argument("--surface", help="surface label stored with the recording")
    p.add_argument("--mu", type=float, help="friction coefficient stored with the recording")
    p.add_argument("--no-telemetry", action="store_true", help="do not open a zenoh session")
    add_world_flags(p, for_run=True)
    add_zenoh_flags(p)
    p.set_defaults(func=run_command)


def _validate(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.hz) and 1.0 <= args.hz <= 1000.0):
        raise UsageError(f"--hz {args.hz:g} is outside 1..1000", "pass e.g. --hz 200")
    if not (math.isfinite(args.freq) and MIN_FREQ_HZ <= args.freq <= MAX_FREQ_HZ):
        raise UsageError(
            f"--freq {args.freq:g} is outside {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} gait cycles/s",
            "pass e.g. --freq 0.5",
        )
    if args.freq * 4 > args.hz:
        raise UsageError(
            f"--hz {args.hz:g} gives under 4 set points per gait cycle at --freq {args.freq:g}",
            "raise --hz or lower --freq",
        )
    for flag in ("cycles", "duration"):
        value = getattr(args, flag)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UsageError(
                f"--{flag} {value:g} must be a finite number > 0", f"pass a positive --{flag}"
            )
        ticks = None if value is None else value * args.hz / (args.freq if flag == "cycles" else 1)
        if ticks is not None and ticks < 1:
            shortest = 1 / args.hz * (args.freq if flag == "cycles" else 1)
            raise UsageError(
                f"--{flag} {value:g} is shorter than one set point at --hz {args.hz:g}",
                f"pass --{flag} {three_digits(shortest, up=True)[0]:g} or more",
            )
        if ticks is not None and ticks > MAX_RUN_TICKS:
            raise UsageError(
                f"--{flag} {value:g} is more than {MAX_RUN_TICKS:.0e} set points "
                f"at --hz {args.hz:g}",
                f"pass a shorter --{flag}, or leave it out to run until Ctrl-C",
            )
    if args.mu is not None:
        require_mu(args.mu)
    if not args.sim and args.port is None:
        raise UsageError(
            "no bus given", "pass --port /dev/ttyUSB0 (or --port auto) for the robot, or --sim"
        )
    if not args.sim:
        values = {flag: getattr(args, flag[2:].replace("-", "_"), None) for flag in _WORLD_FLAGS}
        given = [flag for flag, v in values.items() if v is not None and v is not False]
        if given:
            raise UsageError(
                f"{', '.join(given)} "
                + ("only applies" if len(given) == 1 else "only apply")
                + " to the simulator",
                "add --sim, or drop " + ("it" if len(given) == 1 else "them"),
            )
    if args.sim and args.baud is not None:  # the simulated servos have no line to set
        raise UsageError(
            "--baud only applies to the real bus", "drop it, or use --port instead of --sim"
        )
    if not (math.isfinite(args.latency_ms) and 0 < args.latency_ms <= 255):
        raise UsageError(
            f"--latency-ms {args.latency_ms:g} must be above 0 and at most 255",
            "give the FTDI latency timer in ms (1 after the fix; 16 is the Linux default)",
        )
    if args.no_telemetry:
        zenoh_flags = [
            flag
            for flag, value in (
                ("--zenoh-listen", args.zenoh_listen),
                ("--zenoh-connect", args.zenoh_connect),
                ("--zenoh-config", args.zenoh_config),
            )
            if value is not None
        ]
        if zenoh_flags:
            raise UsageError(
                f"--no-telemetry with {', '.join(zenoh_flags)}: no zenoh session is opened",
                "drop --no-telemetry to publish there, or drop the zenoh flags",
            )
    if args.robot and args.modules is not None:
        raise UsageError("--robot and --modules both given", "pass only one of them")
    if args.mocap_data_port is not None:
        if not args.mocap:
            raise UsageError(
                "--mocap-data-port without --mocap",
                "add --mocap HOST (Motive's address), or drop --mocap-data-port",
            )
        if not 1 <= args.mocap_data_port <= 65535:
            raise UsageError(
                f"--mocap-data-port {args.mocap_data_port} is not a UDP port",
                "pass the local port Motive sends frames to, in 1..65535 (Motive's default 1511)",
            )


def _robot_path(args: argparse.Namespace) -> Path:
    if args.robot:
        return Path(args.robot)
    if args.modules is not None:
        if not 4 <= args.modules <= 8:
            raise UsageError(
                f"--modules {args.modules}: robots ship for 4..8 modules",
                "pass --modules 4..8 or --robot FILE",
            )
        return default_robot_path(args.modules)
    return default_robot_path()


def _open_real_bus(args: argparse.Namespace, n_servos: int) -> ServoBus:
    """The U2D2's bus for `args` (not opened yet), once the goal writes of `n_servos` servos fit
    in a tick at its baud rate; UsageError (exit 2) naming --hz and --baud otherwise."""
    from robot_ctl.hal.dynamixel_bus import (
        SUPPORTED_BAUD_RATES,
        DynamixelBus,
        goal_write_s,
        state_read_s,
    )
    from robot_ctl.hal.port_discovery import bus_latency_ms, resolve_port

    baud = args.baud if args.baud is not None else DEFAULT_BAUD
    if baud not in SUPPORTED_BAUD_RATES:
        raise UsageError(
            f"--baud {baud} is not a baud rate an AX-12A supports",
            "pass one of " + ", ".join(str(rate) for rate in SUPPORTED_BAUD_RATES),
        )
    write_s = goal_write_s(n_servos, baud)
    # A tick must hold the goal write, one servo's state read and the read margin.
    tick_s = write_s + state_read_s(baud) + READBACK_MARGIN_NS / 1e9
    if tick_s > 1.0 / args.hz:
        fitting_hz = 1.0 / tick_s
        raise UsageError(
            f"--hz {args.hz:g}: one goal write to the {n_servos} servos takes "
            f"{write_s * 1e3:.1f} ms on the wire at --baud {baud}, and with one servo read back "
            f"{tick_s * 1e3:.1f} ms, longer than a {1e3 / args.hz:.1f} ms tick: set points would "
            "be skipped and the servos not read back",
            f"lower --hz to at most {math.floor(fitting_hz)}, or run the bus at a higher --baud "
            "(robotctl firmware apply sets the servos' rate)",
        )
    port = resolve_port(args.port)
    latency = bus_latency_ms(port, args.latency_ms, loop_hz=args.hz)
    return DynamixelBus(port, baud=baud, latency_timer_ms=latency)


class StatusLine:
    """One status line refreshed in place on a terminal; silent when `stream` is not a TTY.

    A thread of its own writes it: a terminal that stops reading (Ctrl-S, a stalled ssh
    session) blocks that thread, never the control loop that calls `update`. `start` it before
    the loop goes real-time, so that the thread keeps normal scheduling, and `finish` it.
    """

    FINISH_WAIT_S = 1.0  # how long `finish` waits for a blocked terminal before going on

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.enabled = stream.isatty()
        self._shown = False
        self._latest: str | None = None
        self._wake = threading.Condition()
        self._closing = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the writer (on a terminal only)."""
        if self.enabled and self._thread is None:
            self._thread = threading.Thread(target=self._write_loop, name="status", daemon=True)
            self._thread.start()

    def update(self, text: str) -> None:
        """Replace the status line with `text` (never blocks); off for good once the terminal
        is gone."""
        if self.enabled:
            with self._wake:
                self._latest = text
                self._wake.notify()

    def finish(self) -> None:
        """Write the last status, end the line so what follows starts on a new one, and stop
        the writer (waiting at most FINISH_WAIT_S for a terminal that does not read)."""
        if self._thread is None:
            return
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(self.FINISH_WAIT_S)
        if self._thread.is_alive():  # the terminal does not read: drop what is still to write
            with self._wake:
                self.enabled = False
        self._thread = None

    def _write_loop(self) -> None:
        while True:
            with self._wake:
                while self._latest is None and not self._closing:
                    self._wake.wait()
                text, self._latest = self._latest, None
                closing = self._closing
            if text is not None and self.enabled:
                self._write(rewritten_line(text))
                self._shown = self.enabled
            if closing:
                if self._shown:
                    self._write("\n")
                    self._shown = False
                return

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except OSError:  # the terminal was closed (SIGHUP, EIO): the trial goes on without it
            self.enabled = self._shown = False


class _TrialSignals:
    """SIGINT, SIGTERM and SIGHUP (the terminal or ssh session closed) while `run` owns the
    robot; under `nohup` (SIGHUP ignored) a hang-up stays ignored. Until `trial` they keep the
    command's start-up handlers (Ctrl-C ends it: nothing moved). During the trial they ask the
    runner for a safe stop; only a further Ctrl-C asks again (which skips the ramp to rest): a
    closed terminal sends SIGHUP twice (the shell's, then the kernel's as the shell exits), and
    that second one dropped the robot mid-stride (review23c). Once the robot is stopped
    (`closing`) they are noted and ignored: the trial file, telemetry and world are still
    closing (bounded waits), and a second Ctrl-C there cut that short and lost the summary; a
    further Ctrl-C there stops the waiting (`KeyboardInterrupt`, which `_run_trial` turns into
    the summary with a note). Used as a context: the handlers of before come back at its end."""

    def __init__(self, runner: TrialRunner) -> None:
        self._runner = runner
        self._signals = stop_signals()
        self._previous: dict[signal.Signals, Any] = {}
        self._asked = False  # a stop was asked of the runner
        self._told = False  # the closing message was printed

    def __enter__(self) -> _TrialSignals:
        self._previous = {s: signal.getsignal(s) for s in self._signals}
        return self

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)

    def trial(self) -> None:
        """From here a signal asks the runner for the safe stop."""
        for s in self._signals:
            signal.signal(s, self._stop)

    def closing(self) -> None:
        """From here (the robot is stopped) a signal is noted and waited out."""
        for s in self._signals:
            signal.signal(s, self._wait)

    def _stop(self, signum: int, frame: FrameType | None) -> None:
        if self._asked and signum != signal.SIGINT:
            return  # already stopping: the ramp to rest goes on
        self._asked = True
        self._runner.request_stop(signal.Signals(signum).name)

    def _wait(self, signum: int, frame: FrameType | None) -> None:
        if self._told and signum == signal.SIGINT:
            raise KeyboardInterrupt  # Ctrl-C again: stop waiting for the close
        if self._told:
            return
        self._told = True
        with suppress(OSError):  # the terminal may be gone (SIGHUP)
            print(
                f"\nrobotctl run: {signal.Signals(signum).name}: the trial is over; "
                "finishing the trial file and telemetry (seconds; up to 2 minutes when the "
                "recording is behind): wait, or press Ctrl-C again to stop waiting",
                file=sys.stderr,
            )


def _info_payload(plan: TrialPlan, robot_yaml: str) -> bytes:
    return messages.encode(
        "info",
        {
            "robot": plan.robot.name,
            "n_modules": plan.robot.n_modules,
            "gait": plan.gait.name,
            "gait_params": _gait_fields(plan),
            "hz": plan.hz,
            "freq_hz": plan.freq_hz,
            "software_version": __version__,
            "robot_yaml": robot_yaml,
        },
    )


def _gait_fields(plan: TrialPlan) -> dict[str, Any]:
    g = plan.gait
    return {
        "body_amp_rad": g.body_amp,
        "leg_amp_rad": g.leg_amp,
        "xi": g.xi,
        "duty": g.duty,
        "direction": g.direction,
        "contact_lag_rad": g.contact_lag(plan.robot.n_modules),
    }


def _trial_metadata(
    args: argparse.Namespace,
    plan: TrialPlan,
    sim: SimRun | None = None,
    attached: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The `trial` metadata record's values: gait and its parameters, robot, rates (Hz),
    version, host, bus, the surface and μ labels; with `sim` the floor's μ (the world's, also
    when --mu was not given) and `sim_world`, the resolved simulated world (SimSetup.metadata,
    SI units) with the names of the attachments that hold its files (`attached`)."""
    meta: dict[str, Any] = {
        "gait": plan.gait.name,
        **_gait_fields(plan),
        "robot": plan.robot.name,
        "n_modules": plan.robot.n_modules,
        "hz": plan.hz,
        "freq_hz": plan.freq_hz,
        "software_version": __version__,
        "host": socket.gethostname(),
        "bus": "sim" if args.sim else str(args.port),
    }
    if args.surface:
        meta["surface"] = args.surface
    if args.mu is not None:
        meta["mu"] = args.mu
    if sim is not None:
        meta["mu"] = sim.setup.world.mu
        meta["sim_world"] = {**sim.setup.metadata(), "attachments": dict(attached or {})}
    return meta


def run_command(args: argparse.Namespace) -> int:
    """Run one trial as the flags say; returns the exit code of how it ended. Until the trial's
    own handlers take over, SIGTERM and SIGHUP end the start-up as Ctrl-C does (`cli.main`):
    exit 130, nothing moved, no trial file."""
    runners: list[TrialRunner] = []
    try:
        return _run_command(args, runners)
    except KeyboardInterrupt:
        if runners and runners[0].started:
            raise
        raise Interrupted(
            f"interrupted ({interrupt_cause()}) before the trial started: nothing moved",
            "run the command again when you are ready",
        ) from None


def _run_command(args: argparse.Namespace, runners: list[TrialRunner]) -> int:
    """run_command's work; `runners` receives the trial's runner once it exists."""
    _validate(args)
    robot_path = _robot_path(args)
    robot = load_robot(robot_path)
    gait = parse_gait(args.gait)
    plan = TrialPlan(
        robot=robot,
        gait=gait,
        hz=args.hz,
        freq_hz=args.freq,
        cycles=args.cycles,
        duration_s=args.duration,
        torque_off_at_end=not args.keep_torque,
        force=args.force,
    )
    robot_yaml = robot_path.read_text(encoding="utf-8")
    status = StatusLine(sys.stdout)
    sinks: list[Callable[[str, bytes, int], None]] = []

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        for s in sinks:
            s(kind, payload, t_ns)

    # The safety checks first: an unsafe gait is refused before any port is looked for.
    prepared = prepare(plan)
    sim = SimRun(args, plan) if args.sim else None  # loopback servos and the world around them
    bus = sim.bus if sim is not None else _open_real_bus(args, len(robot.all_servo_ids()))
    runner = TrialRunner(
        bus,
        plan,
        sink,
        on_status=status.update,
        on_warning=lambda text: print(f"robotctl run: warning: {text}", file=sys.stderr),
        prepared=prepared,
    )
    runners.append(runner)
    lag = servo_speed_warning(
        runner.safety, plan.freq_hz, sim.setup.servo_rpm if sim is not None else None
    )
    if lag:
        print(f"robotctl run: warning: {lag}", file=sys.stderr)
    double = double_stance_warning(
        robot, gait, plan.freq_hz, sim.setup.servo_rpm if sim is not None else None
    )
    if double:
        print(f"robotctl run: warning: {double}", file=sys.stderr)
    mu = sim.setup.world.mu if sim is not None else args.mu  # the floor, when it is known
    load = (
        servo_load_warning(robot, gait, mu, gait_arg=args.gait, simulated=sim is not None)
        if mu
        else None
    )
    if load:
        print(f"robotctl run: warning: {load}", file=sys.stderr)
    template = template_calibration_warning(robot) if sim is None else None
    if template:
        print(f"robotctl run: warning: {template}", file=sys.stderr)
    record = _record_spec(args, plan, robot_yaml, sim) if args.record is not None else None
    status.start()  # no earlier: a refusal above leaves no thread behind
    recorded_to: list[Path] = []  # the trial file, once the sidecar has made it
    try:
        result, link, cut_short = _run_trial(
            args, plan, runner, sim, bus, sinks, record, robot_yaml, recorded_to
        )
    except BaseException:
        status.finish()
        # Refused or interrupted before the trial started: nothing moved and nothing of a
        # trial was recorded, so leave no empty trial file behind to be mistaken for one. Only
        # our own: a name another run took first is that run's trial (review23e).
        if recorded_to and not runner.started:
            with suppress(OSError):
                recorded_to[0].unlink(missing_ok=True)
        raise
    status.finish()
    summary = (link.summary or {}) if link is not None else {}
    # Closed whole: the sidecar's summary has the record, and its writer met no error at the end.
    closed = "record" in summary and not summary["record"].get("error")
    result = unfinished_recording_fails(result, recording=record is not None, closed=closed)
    trial_path = recorded_to[0] if recorded_to else None
    with suppress(OSError):  # the terminal may be gone (SIGHUP): the trial file holds it all
        _print_summary(result, trial_path, closed, cut_short)
        if link is not None:
            own_world = sim is not None and not args.mocap  # the world serves the mocap
            _print_sidecar_problems(
                link,
                recording=record is not None,
                simulated=own_world,
                cut_short=cut_short,
                stop_reason=result.reason,
            )
        if sim is not None:
            print("\n".join(sim.summary_lines()))
    return int(result.exit_code)


def unfinished_recording_fails(
    result: TrialResult, *, recording: bool, closed: bool
) -> TrialResult:
    """`result`, made exit 8 (bad data file) when the robot stopped as asked but the trial file
    being recorded was not closed (`closed`: the recorder said so): its summary then says exit 8
    from the stop line on, not 'completed (exit 0)'."""
    if recording and not closed and result.exit_code is ExitCode.OK:
        return dataclasses.replace(result, exit_code=ExitCode.DATA)
    return result


def _run_trial(
    args: argparse.Namespace,
    plan: TrialPlan,
    runner: TrialRunner,
    sim: SimRun | None,
    bus: ServoBus,
    sinks: list[Callable[[str, bytes, int], None]],
    record: RecordSpec | None,
    robot_yaml: str,
    recorded_to: list[Path],
) -> tuple[TrialResult, SidecarLink | None, bool]:
    """Start the world and the sidecar, open the bus and run the trial; all closed on return.
    A second signal while they close (`_TrialSignals`) stops the waiting: the result is still
    returned, with True for a close cut short (else False). `recorded_to` gets the trial file
    the sidecar made (its name may have moved on to a free suffix)."""
    link = None
    result: TrialResult | None = None
    try:
        with _TrialSignals(runner) as signals, ExitStack() as stack:
            mocap = None
            if sim is not None:
                # The world; the simulated OptiTrack unless --mocap is given.
                stack.enter_context(sim)
                sinks.append(sim.sink)
                mocap = sim.mocap_target
            if args.mocap:
                mocap = replace(
                    parse_mocap_target(args.mocap),
                    data_port=args.mocap_data_port or DEFAULT_MOCAP_DATA_PORT,
                    data_port_flag="--mocap-data-port",
                    multicast_flag=None,  # run receives unicast only
                )
            spec = SidecarSpec(
                telemetry=None if args.no_telemetry else _telemetry_spec(args, plan, robot_yaml),
                record=record,
                mocap=mocap,
                bus="sim" if args.sim else str(args.port),
            )
            if spec.telemetry or spec.record or spec.mocap:
                # Telemetry, recording and the NatNet ingest run in their own process: no thread of
                # theirs can hold the interpreter lock when the loop wakes for a deadline.
                link = stack.enter_context(SidecarLink(spec))
                if record is not None:
                    ready = link.ready.get("ready") or {}
                    recorded_to.append(Path(ready.get("record_path", record.path)))
                sinks.insert(0, link.send)
            stack.enter_context(_opened(bus))
            # Everything allocated so far lives for the whole trial: keep the collector off it, so
            # a full collection cannot pause the loop for tens of milliseconds.
            gc.collect()
            gc.freeze()
            stack.callback(gc.unfreeze)
            # Back to normal scheduling afterwards: run_command may be called in a longer-lived
            # process (tests, scripts), whose later threads would inherit SCHED_FIFO and the CPU.
            stack.callback(sys.setswitchinterval, sys.getswitchinterval())
            stack.callback(reset_to_normal)
            latency = stack.enter_context(CpuWakeLatencyHold())
            rt = enable_realtime()
            for message in (rt.message, latency.message):
                if message:
                    print(f"robotctl run: {message}", file=sys.stderr)
            signals.trial()
            try:
                result = runner.run()
            finally:
                signals.closing()  # the stack's closes run with these handlers, then the old
    except KeyboardInterrupt:
        if result is None:  # before or during the trial: run_command says so
            raise
        return result, link, True
    return result, link, False


@contextmanager
def _opened(bus: ServoBus) -> Iterator[ServoBus]:
    bus.open()
    try:
        yield bus
    finally:
        bus.close()


def _telemetry_spec(args: argparse.Namespace, plan: TrialPlan, robot_yaml: str) -> TelemetrySpec:
    return TelemetrySpec(
        robot=plan.robot.name,
        info=_info_payload(plan, robot_yaml).decode(),
        listen=args.zenoh_listen,
        connect=args.zenoh_connect,
        config_file=None if args.zenoh_config is None else str(args.zenoh_config),
    )


def _record_spec(
    args: argparse.Namespace, plan: TrialPlan, robot_yaml: str, sim: SimRun | None = None
) -> RecordSpec:
    from robot_ctl.record.writer import (
        FIRMWARE_ATTACHMENT,
        TELEMETRY_INFO_ATTACHMENT,
        default_trial_path,
    )

    directory = Path(args.record)
    make_output_dir(directory, "--record")
    path = default_trial_path(directory, plan.gait.name, plan.robot.n_modules)
    robot_name = plan.robot.source.name
    # The robot's file under its own name, unless it is one the run writes (a robot config
    # saved as ax12a.yaml or telemetry_info.json): the metadata names it either way.
    if robot_name in (FIRMWARE_ATTACHMENT, TELEMETRY_INFO_ATTACHMENT):
        robot_name = f"robot_{robot_name}"
    attachments = {
        robot_name: robot_yaml.encode(),
        FIRMWARE_ATTACHMENT: default_firmware_path().read_bytes(),
        TELEMETRY_INFO_ATTACHMENT: _info_payload(plan, robot_yaml),
    }
    attached = _attach_sim_files(sim, attachments) if sim is not None else {}
    metadata = _trial_metadata(args, plan, sim, attached)
    metadata["robot_attachment"] = robot_name
    return RecordSpec(str(path), metadata, attachments, auto_named=True)


def _attach_sim_files(sim: SimRun, attachments: dict[str, bytes]) -> dict[str, str]:
    """Add the --world file and the field CSV (when given) to `attachments`, each under its
    file name (with `sim_` before it while that name is taken); returns {"world_file" |
    "field_csv": attachment name}. ConfigError when a file cannot be read again."""
    attached: dict[str, str] = {}
    for key, given in (("world_file", sim.setup.world_file), ("field_csv", sim.setup.field_csv)):
        if not given:
            continue
        source = Path(given)
        try:
            data = source.read_bytes()
        except OSError as err:
            raise ConfigError(
                f"{source}: cannot read it again to attach it to the trial file "
                f"({err.strerror or err})",
                "keep the world file and field CSV in place while the run starts",
            ) from None
        name = source.name
        while name in attachments:
            name = "sim_" + name
        attachments[name] = data
        attached[key] = name
    return attached


def _print_sidecar_problems(
    link: SidecarLink,
    *,
    recording: bool,
    simulated: bool = False,
    cut_short: bool = False,
    stop_reason: str = "",
) -> None:
    """Say on stderr when telemetry or the recording did not get everything (`recording`: a
    trial file was being written, whose state the summary has already told; `simulated`: the
    mocap stream was the simulated world's, not Motive's; `cut_short`: the user stopped the
    wait for the close, so a missing summary says nothing of the process; `stop_reason`: the
    summary's, which already holds the sidecar's end when that stopped the trial)."""
    if link.gone is not None and link.gone.message not in stop_reason:
        print(f"robotctl run: {link.gone}", file=sys.stderr)
    if link.lost:
        print(
            f"robotctl run: {link.lost} messages of the trial reached neither the trial file "
            "nor telemetry",
            file=sys.stderr,
        )
    summary = link.summary
    if summary is None:
        if link.gone is not None or cut_short:
            return  # said above, with its fix; or the user did not wait for it
        print(
            "robotctl run: the telemetry/recording process ended without its summary (killed?)"
            + ("" if recording else "; live telemetry may have missed the trial's end"),
            file=sys.stderr,
        )
        return
    dropped = sum((summary.get("record") or {}).get("dropped", {}).values())
    if dropped:
        print(f"robotctl run: the recorder dropped {dropped} messages", file=sys.stderr)
    telemetry = summary.get("telemetry") or {}
    kept = "the trial file has it all" if "record" in summary else "it was not recorded"
    if telemetry.get("unlinked_s"):
        via = telemetry.get("unlinked_via", "its --zenoh-connect endpoint")
        who = f"monitors through {via}" if telemetry.get("listening") else "monitors"
        print(
            f"robotctl run: warning: live telemetry had no zenoh connection to {via} for "
            f"{telemetry['unlinked_s']:.1f} s of the trial (counted from when the loss was "
            f"seen): {who} missed that time ({kept})",
            file=sys.stderr,
        )
    if telemetry.get("dropped"):
        print(
            f"robotctl run: warning: live telemetry dropped {telemetry['dropped']} messages "
            f"(its queue was full: a slow network or subscriber; {kept})",
            file=sys.stderr,
        )
    if telemetry.get("put_errors"):
        print(
            f"robotctl run: warning: zenoh refused to send {telemetry['put_errors']} live "
            f"telemetry messages (its session was failing or closing; {kept})",
            file=sys.stderr,
        )
    mocap = summary.get("mocap") or {}
    silent_s = mocap.get("silent_at_end_s")
    if silent_s:
        if simulated:
            check = "the simulated world stopped sending (the lines above say why)"
        elif mocap.get("simulated_server"):
            check = (
                "the server is the simulated OptiTrack, not Motive: check that its `robotctl "
                "sim mocap` still ran (--duration and Ctrl-C end it)"
            )
        else:
            check = "check that Motive kept streaming (and the network to it)"
        print(
            f"robotctl run: warning: the mocap stream stopped {silent_s:.1f} s before the end "
            f"of the trial: the trial's end has no mocap frames\n  fix: {check}; `robotctl "
            "info TRIAL.mcap` shows the frames recorded",
            file=sys.stderr,
        )
    short_s = mocap.get("recorded_short_s")
    if short_s:
        late = (
            "the simulated world fell behind this busy machine (the lines above say how far)"
            if simulated or mocap.get("simulated_server")
            else "frames came that late (check the network to Motive and this machine's load)"
        )
        print(
            f"robotctl run: warning: the trial file's mocap ends {short_s:.1f} s before the "
            f"trial: its last frames were still on their way when it closed; {late}\n  "
            "fix: rerun on a quieter machine (or with a lower --hz); `robotctl info "
            "TRIAL.mcap` shows the frames recorded",
            file=sys.stderr,
        )
    problem = mocap.get("problem")
    if problem:
        print(
            f"robotctl run: warning: no mocap frame was recorded: {problem['message']}\n"
            f"  fix: {problem['fix']}",
            file=sys.stderr,
        )


def _print_summary(
    result: TrialResult, trial_path: Path | None, closed: bool, cut_short: bool = False
) -> None:
    """Print the trial's summary; `closed`: the recorder reported the trial file finished;
    `cut_short`: the user stopped the wait for the close (Ctrl-C again), so whether it finished
    is not known here."""
    stream = sys.stdout if result.exit_code is ExitCode.OK else sys.stderr
    for line in result.summary_lines():
        print(line, file=stream)
    if cut_short:
        print(
            "robotctl run: the close was cut short: the trial file may lack its end "
            "(`robotctl info FILE` says; `robotctl recover` rebuilds it)",
            file=sys.stderr,
        )
    if trial_path is None:
        return
    if closed:
        print(f"trial recorded to {trial_path}", file=stream)
    elif cut_short:
        print(f"trial file: {trial_path}", file=stream)
    else:
        from robot_ctl.record.reader import recover_command

        print(
            f"trial file {trial_path} was left unfinished (the recorder did not close it): "
            f"rebuild it with `{recover_command(trial_path)}`",
            file=stream,
        )
