"""One trial on the robot: connect → verify → torque on → ramp in → run the gait → ramp out → off.

The hot path of every tick is gait → slew limit → joint map → one SYNC_WRITE; the command message
is then handed to the sinks (telemetry thread, recorder queue: neither blocks), and what is left
of the tick budget reads back a round-robin subset of servos. A trial ends on its own (cycles or
duration reached), on request (Ctrl-C, SIGTERM), or on a fault: K consecutive bus failures (over
at least 0.1 s), one servo failing K reads in a row (over at least 0.1 s), a
port that is gone, a servo alarm, sustained scheduler overruns. Every end goes through the same
safe stop: ramp to the rest pose (unless the bus is gone) and torque off, then a `stop` event.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import numpy.typing as npt

from robot_ctl import messages
from robot_ctl.config import RobotConfig
from robot_ctl.config.firmware import MIN_MAX_TORQUE
from robot_ctl.control.cycle_table import build_cycle_table, period_ticks
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.ramps import ramp_between
from robot_ctl.control.safety import (
    SafetyReport,
    SlewLimiter,
    check_gait,
    check_servo_settings,
    check_start_positions,
    check_ticks,
)
from robot_ctl.control.scheduler import FixedRateScheduler
from robot_ctl.control.stats import SchedulerStats
from robot_ctl.errors import ConfigError, ExitCode, Interrupted, RobotCtlError
from robot_ctl.gait import GaitGenerator, GaitParams
from robot_ctl.hal.bus import ReadResult, ServoBus, despite_standing_alarm, retrying
from robot_ctl.hal.control_table import AX12A_MODEL_NUMBER
from robot_ctl.hal.errors import (
    SHUTDOWN_RECOVERY,
    AlarmBits,
    BusError,
    BusTimeout,
    CorruptPacket,
    LateReply,
    PingOnly,
    PortGone,
    ServoAlarm,
    ServoShutDown,
    TorqueFailed,
)
from robot_ctl.hal.units import RAD_PER_TICK
from robot_ctl.provisioning import LATE_REPLIES_HINT, no_servo_answers

Sink = Callable[[str, bytes, int], None]
"""Receives (kind, encoded payload, t_ns) for every message of the trial; must not block.

A sink that can no longer deliver (the recording process died) raises a RobotCtlError once: the
trial then stops safely with that error's exit code."""

LOOP_MESSAGE_PERIOD_S = 0.2  # `loop` statistics at 5 Hz
READBACK_MARGIN_NS = 1_000_000  # start no servo read later than this before the next deadline
READBACK_MAX_GAP_NS = 100_000_000
"""Read one servo at least this often (ns), even when the tick leaves no time for it (at 1 kHz
the margin is the whole period): without reads no alarm, overheating or lost servo is seen.
Such a forced read may make the next tick late (a skipped tick, counted)."""
MIN_FAILING_NS = 100_000_000
"""A stop on failed reads also needs them to have gone on this long (ns): K failures are 25 ms
at 200 Hz, which a loaded machine's stall can cut; a servo or bus that is gone stays gone."""
TWO_PI = 2.0 * math.pi
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrialPlan:
    """What to run: gait on robot at `hz` set points/s and `freq_hz` gait cycles/s.

    The trial ends after `cycles` gait cycles or `duration_s` seconds (whichever is given; neither
    means until stopped). `ramp_speed_rad_s` bounds joint speed in the ramps in and out.
    """

    robot: RobotConfig
    gait: GaitParams
    hz: float = 200.0
    freq_hz: float = 0.5
    cycles: float | None = None
    duration_s: float | None = None
    torque_off_at_end: bool = True
    force: bool = False
    max_bus_failures: int = 5
    ramp_speed_rad_s: float = 1.0
    # Set points late or skipped in 1 s that stop the trial; None: 10 % of hz.
    overrun_limit: int | None = None

    @property
    def run_ticks(self) -> int | None:
        """Number of gait ticks (after the ramp in), or None to run until stopped. `cycles` is
        rounded up to a whole tick, so that the gait completes every cycle asked for."""
        if self.cycles is not None:
            return ticks_for_cycles(self.cycles, self.hz, self.freq_hz)
        if self.duration_s is not None:
            return round(self.duration_s * self.hz)
        return None


def ticks_for_cycles(cycles: float, hz: float, freq_hz: float) -> int:
    """Gait ticks at `hz` set points per second for `cycles` gait cycles at `freq_hz`, rounded
    up to a whole tick so that the gait completes every cycle asked for."""
    return math.ceil(cycles * hz / freq_hz - 1e-9)


@dataclass
class TrialResult:
    """How a trial ended: exit code, reason, and the figures for the summary."""

    exit_code: ExitCode
    reason: str
    gait_ticks: int = 0
    cycles: float = 0.0
    elapsed_s: float = 0.0
    bus_failures: int = 0
    late_replies: int = 0  # of bus_failures: reads the tick's budget cut short (LateReply)
    forced_reads: int = 0  # reads made although the tick left no time (READBACK_MAX_GAP_NS)
    readback_ticks: int = 0  # ticks whose readback was tried (ramps and gait)
    unread_ticks: int = 0  # of those, ticks that read no servo's position back
    alarms: list[str] = field(default_factory=list)
    stats: SchedulerStats | None = None
    safety: SafetyReport | None = None
    torque_warning: str | None = None  # set when torque may still be on against the plan
    fix: str | None = None  # what to do about a stop that was not asked for

    def summary_lines(self) -> list[str]:
        """Human-readable end-of-trial summary."""
        lines = [
            f"stopped: {self.reason} (exit {int(self.exit_code)})",
            *([f"  fix: {self.fix}"] if self.fix else []),
            f"gait reached slot {self.gait_ticks} (cycle {self.cycles:.2f}), "
            f"elapsed {self.elapsed_s:.1f} s with checks and ramps, "
            f"bus failures {self.bus_failures}"
            + (
                f" ({self.late_replies} of them replies later than the tick's read budget)"
                if self.late_replies
                else ""
            ),
        ]
        if self.unread_ticks:
            lines.append(
                f"readback: {self.unread_ticks} of {self.readback_ticks} ticks read no servo back "
                "(too little of the tick was left, or the reads failed): the trial file has no "
                "position of theirs"
            )
        if self.forced_reads:
            lines.append(
                f"readback: the ticks left no time to read the servos back, so one servo was read "
                f"every {READBACK_MAX_GAP_NS / 1e6:.0f} ms anyway ({self.forced_reads} reads, "
                "each may have delayed a tick); a lower --hz leaves time for the readback"
            )
        if self.torque_warning is not None:
            lines.append(f"WARNING: {self.torque_warning}")
        if self.stats is not None:
            lines.extend(self.stats.summary_lines())
        lines.extend(f"alarm: {a}" for a in self.alarms if a != self.reason)
        return lines


class StartInterrupted(Interrupted):
    """A stop was asked for (Ctrl-C, SIGTERM, SIGHUP) during the checks before the start:
    nothing moved, and every servo is limp (its message says so, or which may not be)."""


def _tell_torque_left_on(err: BaseException, left_on: str) -> None:
    """Add to the failure `err` of a start that the servos may still hold torque (`left_on`),
    so its message does not leave the user thinking the robot is limp."""
    if isinstance(err, RobotCtlError):
        err.message = f"{err.message}; then {left_on}"
        power_off = "switch the robot's servo power off before touching it"
        err.fix = f"{power_off}; then {err.fix}" if err.fix else power_off
    else:
        err.add_note(f"{left_on}: switch the robot's servo power off before touching it")


class _Stop(Exception):
    """Ends the gait loop: carries the exit code and reason of the safe stop."""

    def __init__(self, code: ExitCode, reason: str, detail: dict[str, object] | None = None):
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.detail = detail or {}


class _RampAgain(Exception):
    """Raised by the readback in the safe stop when a servo is found reset: the ramp to rest
    starts again, that servo's part from where it stands (`TrialRunner._ramp_start`)."""


def prepare(plan: TrialPlan) -> tuple[GaitGenerator, JointMap, SafetyReport]:
    """Build the generator and joint map and run the safety checks; touches no bus.

    Raises UnsafeGaitError (limits, self-collision, speed at `plan.freq_hz`) or ConfigError.
    """
    generator = GaitGenerator(plan.gait, plan.robot.n_modules)
    report = check_gait(plan.robot, generator, freq_hz=plan.freq_hz)
    return generator, JointMap(plan.robot), report


PING_ATTEMPTS = 3  # a servo is missing only if it misses this many pings in a row


@dataclass(frozen=True)
class BusCheck:
    """What `verify_bus` found: one line per problem, the ids that did not answer properly, and
    those of them that gave no reply at all (`silent`)."""

    problems: list[str]
    missing: list[int]
    silent: list[int]


PING_ONLY_WHY = " PING but not READ (Status Return Level 0): `robotctl firmware apply` sets it to 2"


def verify_bus(
    bus: ServoBus, robot: RobotConfig, stopped: Callable[[], bool] = lambda: False
) -> BusCheck:
    """Ping every servo of `robot`: the problems (missing id, wrong model) and the missing ids.

    `stopped()` is asked before each ping; once it is true the check ends there, with what it
    found so far (the caller refuses to start): with the servo power off every ping waits out
    its reply timeout, seconds in all, and a Ctrl-C must not wait for them.
    """
    problems: list[str] = []
    missing: list[int] = []
    silent: list[int] = []
    for servo_id in robot.all_servo_ids():
        info = None
        why = ""
        for _ in range(PING_ATTEMPTS):
            if stopped():
                return BusCheck(problems, missing, silent)
            try:
                info = bus.ping(servo_id)
                break
            except PingOnly:
                why = PING_ONLY_WHY
            except BusTimeout:
                continue
            except CorruptPacket:  # a garbled or cut reply: noise on the line, or a slow bus
                why = why or " properly (corrupt replies: noise, or two servos sharing the id)"
        if info is None:
            module, kind, _ = robot.joint_by_id(servo_id)
            answer = "answers" if why == PING_ONLY_WHY else "does not answer"
            problems.append(f"servo {servo_id} (module {module} {kind}) {answer}{why}")
            missing.append(servo_id)
            if not why:
                silent.append(servo_id)
            continue
        if info.model != AX12A_MODEL_NUMBER:
            problems.append(
                f"servo {servo_id} is model {info.model}, expected {AX12A_MODEL_NUMBER} (AX-12A)"
            )
    return BusCheck(problems, missing, silent)


class TrialRunner:
    """Runs one `TrialPlan` on an open `ServoBus`, sending every message to `sink`."""

    def __init__(
        self,
        bus: ServoBus,
        plan: TrialPlan,
        sink: Sink,
        on_status: Callable[[str], None] | None = None,
        on_warning: Callable[[str], None] | None = None,
        prepared: tuple[GaitGenerator, JointMap, SafetyReport] | None = None,
    ) -> None:
        self.bus = bus
        self.plan = plan
        self.sink = sink
        self.on_status = on_status
        self.on_warning = on_warning  # a line for the user, before anything moves
        # `prepare(plan)` already run by the caller (checks before any port is opened), or now.
        self.generator, self.jointmap, self.safety = prepared or prepare(plan)
        self.ids = [int(i) for i in self.jointmap.servo_ids]
        # Per servo id: (zero offset ticks, direction), for `state` in the frame of `cmd`.
        self._joint_frame = {
            servo: (float(zero), float(sign))
            for servo, zero, sign in zip(
                self.ids, self.jointmap.zero_ticks, self.jointmap.direction, strict=True
            )
        }
        self.slew = SlewLimiter.for_robot(plan.robot)
        self._cmd = messages.CmdEncoder(self.ids)
        self._period = period_ticks(plan.hz, plan.freq_hz)
        self._table = build_cycle_table(
            self.generator, self.jointmap, self.slew, plan.hz, plan.freq_hz
        )
        self._table_slot: int | None = None  # the slot whose table row was commanded last
        self.table_ticks = 0  # gait ticks served from the cycle table
        self._omega = TWO_PI * plan.freq_hz
        self._stop_request: str | None = None
        self._abort_ramp = False  # a second stop asked to skip the ramp out (a plain store:
        # request_stop runs in signal handlers, where an Event's lock could deadlock)
        self._commanded: npt.NDArray[np.float64] | None = None
        self._readback_next = 0
        self._consecutive_failures = 0  # reads in a row that failed, over all servos
        self._failing_since_ns = 0  # monotonic ns of the first of those
        self._servo_failures: dict[int, int] = {}  # reads in a row that failed, per servo
        self._servo_failing_since_ns: dict[int, int] = {}  # ... and when the first of them was
        self._stopping = False  # in the safe stop: faults are recorded, no longer raised
        # The first fault the readback met in the safe stop (an alarm, a servo that reset): a
        # trial that had ended normally takes its exit code.
        self._stop_fault: _Stop | None = None
        self._faulted = False  # a fault or alarm stopped the trial or met its safe stop
        self._max_torque: dict[int, int] = {}  # Max Torque (EEPROM) per servo, read before start
        self._torque_limit_at_start: dict[int, int] = {}  # Torque Limit per servo, before start
        # Servos found reset or shut down mid-trial -> where they stood (ticks): the ramp to rest
        # starts there for them, not at their last goal, which they never reached.
        self._stood_ticks: dict[int, int] = {}
        # How the safe stop's ramp ended: rest, unmoved (nothing had moved), skipped (a second
        # stop request), failed, or gone (the bus was gone: no safe stop).
        self._ramp_end = "unmoved"
        self._second_request: str | None = None  # the stop request that skipped the ramp
        self._ramp_out_ticks = 0  # set points the ramp to rest commanded
        self._moved = False  # a goal other than where the servos stood was sent
        self.started = False  # the checks passed and the start event went out
        self.bus_failures = 0
        self.late_replies = 0
        self.forced_reads = 0
        self.readback_ticks = 0  # ticks whose readback was tried, in every mode
        self.unread_ticks = 0  # of those, ticks that read no servo's position back
        self._last_read_ns = 0  # monotonic ns of the last readback that reached a servo (0: none)
        self._budget_reached_nothing = False  # the last budgeted read reached no servo
        self.alarms: list[str] = []
        self._sched: FixedRateScheduler | None = None  # the one running now (ramp or gait)
        self._gait_sched: FixedRateScheduler | None = None
        self._gait_ticks = 0  # gait ticks commanded so far (index of the last one)

    # -- control from other threads / signal handlers ---------------------------------

    def request_stop(self, reason: str = "interrupted") -> None:
        """Ask for a safe stop (signal-safe). A second request skips the ramp out; a first one
        that comes while the robot already ramps to rest (the gait completed, or a fault) lets
        that ramp finish."""
        if self._stopping:
            if self._stop_request is not None:  # the second: skip what is left of the ramp
                self._second_request = self._second_request or reason
                self._abort_ramp = True
                if self._sched is not None:
                    self._sched.stop()
            else:
                self._stop_request = reason
            return
        if self._stop_request is not None:
            self._second_request = self._second_request or reason
            self._abort_ramp = True
        self._stop_request = reason
        if self._sched is not None:
            self._sched.stop()

    # -- the lifecycle ----------------------------------------------------------------

    def run(self) -> TrialResult:
        """Run the whole lifecycle; always ends torque-safe. Returns how it ended."""
        robot = self.plan.robot
        t_start = time.monotonic()  # the summary's elapsed time includes the checks
        check = verify_bus(self.bus, robot, stopped=lambda: self._stop_request is not None)
        self._refuse_if_stopped(held=False)  # before the check's verdict: it may be cut short
        problems, missing = check.problems, check.missing
        if len(check.silent) == len(robot.all_servo_ids()):
            raise no_servo_answers(self.bus, robot, robot.all_servo_ids())
        if missing or (problems and not self.plan.force):
            raise ConfigError(
                f"the servos on the bus do not match robot {robot.name} ({robot.source}):\n    "
                + "\n    ".join(problems),
                "check power and cabling, fit or re-number the servos (robotctl scan, "
                "robotctl firmware set-id); a servo set to another baud rate answers only there "
                "(robotctl scan --baud RATE)"
                + ("" if missing else ", or pass --force to run anyway")
                + (" (--force runs past a wrong model, never without a servo)" if missing else "")
                + (f"; {LATE_REPLIES_HINT}" if len(problems) > 1 else ""),
            )
        if problems and self.on_warning is not None:  # --force: say what it ran past
            self.on_warning("--force runs past: " + "; ".join(problems))
        present = self._preflight()
        self._mark_power_on()
        self._refuse_if_stopped(held=False)  # asked during the checks: switch nothing on
        try:
            self._hold_where_they_are(present)
            self._commanded = present
            self._refuse_if_stopped(held=True)
            self.started = True
            self._event("start", "trial start", self._start_detail(problems))
        except BaseException as err:
            left_on = self._limp_again(err)
            if left_on is not None:
                _tell_torque_left_on(err, left_on)
            elif isinstance(err, StartInterrupted):
                err.message += ", and every servo was switched off again"
            raise
        code, reason, detail = ExitCode.OK, "completed", {}
        bus_alive = True
        unexpected: Exception | None = None
        try:
            self.bus.set_torque(self.ids, True)
            start_pose = self.jointmap.to_radians(self.generator.at(0.0))
            self._ramp(present, start_pose, "ramp_in")
            self._gait_loop()
            if self._stop_request is not None:
                reason = self._stop_request
        except _Stop as stop:
            code, reason, detail = stop.code, stop.reason, stop.detail
        except PortGone as err:
            code, reason, detail = ExitCode.BUS, f"bus gone: {err.message}", {"fix": err.fix}
            bus_alive = False
        except ServoAlarm as err:
            named = self._alarm_at_joint(err)
            code, reason, detail = ExitCode.ALARM, named, {"bits": err.bits, "fix": err.fix}
            self.alarms.append(named)
        except BusError as err:  # TorqueFailed of alarmed servos carries the alarm exit code
            code, reason, detail = err.exit_code, f"bus fault: {err.message}", {"fix": err.fix}
        except RobotCtlError as err:  # a sink that can no longer deliver
            code, reason, detail = err.exit_code, err.message, {"fix": err.fix}
        except Exception as err:  # a bug of ours: still ramp to rest and switch off, then raise
            unexpected = err
            code, reason = ExitCode.INTERNAL, f"internal error: {type(err).__name__}: {err}"
            detail = {"fix": "report this with the trial file; the robot was stopped safely"}
        if code is not ExitCode.OK:
            kind = "fault" if code is not ExitCode.ALARM else "alarm"
            self._event_best_effort(kind, reason, detail)
            self._faulted = True
        asked_before = self._stop_request
        stop_fault: _Stop | None = None
        if bus_alive:
            torque_warning, stop_fault = self._safe_stop()
        else:
            torque_warning = self._torque_unknown()
            self._ramp_end = "gone"
        ended_ok = code is ExitCode.OK
        if ended_ok and stop_fault is not None:  # ended well, stopped badly
            code, reason = stop_fault.code, f"{reason}, then {stop_fault.reason}"
            detail = stop_fault.detail
        fix = detail.get("fix")
        # Where the robot was left, unless at rest: the summary's first line must say so.
        where = self._short_of_rest(torque_warning, after_fault=not ended_ok)
        if asked_before is None and self._stop_request is not None:  # first asked in the ramp
            reason += f" ({self._stop_request} during the ramp to rest" + (
                f"); {where}" if where else ": the ramp finished)"
            )
        elif where:
            reason += f"; {where}"
        if not self.plan.torque_off_at_end and self._faulted and torque_warning is None:
            reason += "; torque switched off although --keep-torque: a fault stop always does"
        stats = self._gait_sched.stats if self._gait_sched is not None else None
        gait_ticks = self._gait_ticks
        result = TrialResult(
            exit_code=code,
            reason=reason,
            gait_ticks=gait_ticks,
            cycles=gait_ticks * self.plan.freq_hz / self.plan.hz,
            elapsed_s=time.monotonic() - t_start,
            bus_failures=self.bus_failures,
            late_replies=self.late_replies,
            forced_reads=self.forced_reads,
            readback_ticks=self.readback_ticks,
            unread_ticks=self.unread_ticks,
            alarms=self.alarms,
            stats=stats,
            safety=self.safety,
            torque_warning=torque_warning,
            fix=(
                fix
                if isinstance(fix, str)
                and code is not ExitCode.OK
                and (torque_warning is None or fix not in torque_warning)  # said there already
                else None
            ),
        )
        self._event_best_effort(  # the robot is stopped: a dead sink must not lose the result
            "stop",
            reason,
            {
                "exit_code": int(code),
                "gait_ticks": gait_ticks,
                "cycles": round(result.cycles, 4),
                "bus_failures": self.bus_failures,
                "readback_ticks": self.readback_ticks,
                "unread_ticks": self.unread_ticks,
                "torque_off": self._switches_torque_off() and torque_warning is None,
            },
        )
        if unexpected is not None:
            unexpected.add_note(f"robotctl: {self._how_left(torque_warning)}")
            raise unexpected
        return result

    def _ramp_cut_short(self, after_fault: bool) -> str | None:
        """How the ramp to rest fell short, in words: skipped by a second stop request, or
        failed ("too" `after_fault`: the trial had already stopped on a fault). None when it
        reached rest, nothing had moved or the bus was gone."""
        if self._ramp_end == "skipped":
            second = self._second_request or "stop request"
            cut = "the rest of the ramp was" if self._ramp_out_ticks else "the ramp to rest was"
            return f"{cut} skipped at the second {second}"
        if self._ramp_end == "failed":
            return "the ramp to rest failed" + (" too" if after_fault else "")
        return None

    def _switches_torque_off(self) -> bool:
        """Whether the safe stop switches torque off: unless --keep-torque, and after a fault
        always (a servo in alarm, or one that failed, must not go on holding its joint)."""
        return self.plan.torque_off_at_end or self._faulted

    def _left_where_it_stood(self, torque_warning: str | None) -> str:
        """What became of the robot's torque where the safe stop left it short of rest."""
        if not self._switches_torque_off():
            return "the robot was left where it stood, torque on (--keep-torque)"
        if torque_warning is not None:  # the warning says which servos may hold torque
            return "the robot was left where it stood"
        return "torque was switched off where the robot stood"

    def _short_of_rest(self, torque_warning: str | None, after_fault: bool) -> str | None:
        """For the stop's reason: where the robot was left when the ramp to rest fell short
        (None when it reached rest, nothing had moved, or the bus was gone, which the torque
        warning tells). A ramp that failed after a normal end is already in the reason
        ("completed, then during ramp to rest: ..."), so only the torque part is added."""
        if self._ramp_end not in ("skipped", "failed"):
            return None
        left = self._left_where_it_stood(torque_warning)
        cut = self._ramp_cut_short(after_fault)
        return f"{cut}: {left}" if cut else left

    def _how_left(self, torque_warning: str | None) -> str:
        """Where and how the safe stop left the robot, in words, for the note on a bug of ours
        (with the torque warning, if any)."""
        cut = self._ramp_cut_short(after_fault=True)
        if cut is not None:
            if torque_warning is not None:
                return f"{cut}; {torque_warning}"
            return f"{cut}: {self._left_where_it_stood(None)}"
        if self._ramp_end == "gone":
            return torque_warning or "the bus is gone: the robot was left where it stood"
        what = "the robot was ramped to rest" if self._ramp_end == "rest" else "nothing had moved"
        if torque_warning is not None:
            return f"{what}; {torque_warning}"
        if not self._switches_torque_off():
            return f"{what}; its torque was left on (--keep-torque)"
        if self._ramp_end == "rest":
            return f"{what} and its torque switched off"
        return f"{what}: torque was switched off where the robot stood"

    # -- stages -----------------------------------------------------------------------

    def _start_detail(self, problems: list[str]) -> dict[str, object]:
        p = self.plan
        return {
            "robot": p.robot.name,
            "gait": p.gait.name,
            "body_amp_rad": p.gait.body_amp,
            "leg_amp_rad": p.gait.leg_amp,
            "xi": p.gait.xi,
            "duty": p.gait.duty,
            "direction": p.gait.direction,
            "contact_lag_rad": p.gait.contact_lag(p.robot.n_modules),
            "hz": p.hz,
            "freq_hz": p.freq_hz,
            "cycles": p.cycles,
            "duration_s": p.duration_s,
            "n_modules": p.robot.n_modules,
            "forced_past": problems,
        }

    def _refuse_if_stopped(self, held: bool) -> None:
        """Raise StartInterrupted when a stop was asked before the trial started; `held`: the
        goal hold was written (`run` then says whether the servos were switched off again)."""
        if self._stop_request is not None:
            done = "nothing moved" if held else "nothing was switched on and nothing moved"
            raise StartInterrupted(
                f"{self._stop_request} during the checks before the start: {done}",
                "run the command again when you are ready",
            )

    def _limp_again(self, failure: BaseException) -> str | None:
        """When the start failed after the goal hold: torque off on every servo. An AX-12A
        switches its torque on when Goal Position is written (ROBOTIS forum and driver reports;
        `sim_backend.servo_model` does the same), so the hold itself may have left them stiff.
        Returns None when every servo took it, else which may still hold torque, in words
        (with why, unless it is the start's own `failure`)."""
        try:
            self.bus.set_torque(self.ids, False)
        except TorqueFailed as err:
            return (
                f"torque may still be ON on servo(s) {sorted(err.failed)} (the goal hold "
                "switched it on; every other servo is off)"
            )
        except RobotCtlError as err:
            why = "" if err.message in str(failure) else f" ({err.message})"
            return (
                f"torque could not be turned off again after the goal hold{why}: the servos may "
                "hold torque"
            )
        return None

    def _hold_where_they_are(self, present: npt.NDArray[np.float64]) -> None:
        """Goal := present angle (rad, servo order) on every servo, confirmed, before torque on.

        An AX-12A keeps its last goal, so a joint moved by hand while limp would otherwise snap
        back at full speed when torque comes on. The SYNC_WRITE gets no reply and a damaged one
        is dropped unseen, so each goal is read back, and written again with a reply where it
        did not take. Torque Enable was off; the goal write itself may switch it on (see
        `_limp_again`), each servo then holding the angle it stands at. Raises BusError.
        """
        goals = [int(goal) for goal in self.jointmap.to_ticks(present)]
        self.bus.write_goals(self.ids, goals)
        for servo_id, goal in zip(self.ids, goals, strict=True):
            if retrying(partial(self.bus.read, servo_id, "goal_position")) != goal:
                retrying(partial(self.bus.write, servo_id, "goal_position", goal))

    def _preflight(self) -> npt.NDArray[np.float64]:
        """Before anything is energised: every servo's present angle (rad, servo order), each
        inside its joint limits, none in alarm and none shut down. Raises ServoAlarm,
        ServoShutDown, BusError or ConfigError."""
        result = self.bus.read_states(self.ids)
        for _ in range(PING_ATTEMPTS - 1):  # a lost reply is not yet a fault: ask again
            if not result.failed:
                break
            again = self.bus.read_states(sorted(result.failed))
            result.states.update(again.states)
            result.failed = again.failed
        if result.failed:
            servo_id, err = next(iter(result.failed.items()))
            if isinstance(err, ServoAlarm):
                raise self._explained_alarm(err)
            raise err if isinstance(err, BusError) else BusError(str(err), servo_id=servo_id)
        for servo_id, state in result.states.items():
            if state.error_byte:
                raise self._explained_alarm(ServoAlarm(servo_id, state.error_byte))
        # An alarm shutdown leaves Torque Limit 0, whether or not its alarm bit still shows.
        torque_limits = {i: state.torque_limit for i, state in result.states.items()}
        shut_down = [i for i, limit in torque_limits.items() if limit == 0]
        if shut_down:
            raise ServoShutDown(shut_down)
        self._max_torque = {i: retrying(partial(self.bus.read, i, "max_torque")) for i in self.ids}
        # One below Max Torque is the power-on marker an earlier run left (`_mark_power_on`): it
        # stands for Max Torque.
        weak = {
            i: limit
            for i, limit in torque_limits.items()
            if limit + (limit == self._max_torque[i] - 1) < MIN_MAX_TORQUE
        }
        if weak:  # Torque Limit starts from Max Torque at power-up (audit18_servos 6)
            listed = ", ".join(f"servo {i} at {limit}" for i, limit in sorted(weak.items()))
            raise ConfigError(
                f"Torque Limit {listed} of 1023 is too weak to move a joint of the robot; "
                "nothing was switched on",
                f"`robotctl firmware apply` sets Max Torque {MIN_MAX_TORQUE}..1023 (power-cycle "
                "the robot afterwards: Torque Limit takes Max Torque at power-up)",
            )
        # Settings only the EEPROM holds, which no status reply to a SYNC_WRITE would reveal
        # (audit18_servos 1, 2: a servo in wheel mode spun 2.4 turns through a run that exited 0).
        check_servo_settings(
            self.jointmap,
            *(
                [retrying(partial(self.bus.read, i, item)) for i in self.ids]
                for item in ("cw_angle_limit", "ccw_angle_limit", "status_return_level", "shutdown")
            ),
        )
        ticks = np.array([result.states[i].position_ticks for i in self.ids], dtype=np.int64)
        check_start_positions(self.jointmap, ticks)
        self._torque_limit_at_start = torque_limits
        return self.jointmap.from_ticks(ticks.astype(np.float64))

    def _mark_power_on(self) -> None:
        """Set every servo's Torque Limit (RAM) apart from its power-on value, so that a servo
        that resets mid-trial (a moment without power: torque off, RAM back to its power-on
        values) shows it in the readback (`_check_torque_limits`): the AX-12A reloads Torque
        Limit from Max Torque at power-on, and an alarm shutdown sets it to 0 (e-manual, Torque
        Limit (34)). A servo at Max Torque gets Max Torque − 1: 1/1023 of the stall torque less,
        which no joint notices. One already below or above it (a marker an earlier run left, a
        value set by hand) keeps its value. The preflight refused Torque Limit 0 and a Max Torque
        under MIN_MAX_TORQUE, so the marker is never 0. Raises BusError."""
        for servo_id in self.ids:
            max_torque = self._max_torque[servo_id]
            if self._torque_limit_at_start[servo_id] == max_torque:
                write = partial(self.bus.write, servo_id, "torque_limit", max_torque - 1)
                retrying(write)  # the reply confirms it; the same value is safe to send again

    def _explained_alarm(self, alarm: ServoAlarm) -> ServoAlarm:
        """`alarm` of a servo found in alarm before the start, its fix naming the servo's own
        limit beside the measured value (the limit may be what is wrong: audit18_servos 3)."""
        servo_id = alarm.servo_id
        assert servo_id is not None

        def read(item: str) -> int:
            return despite_standing_alarm(partial(self.bus.read, servo_id, item))

        facts = []
        with contextlib.suppress(BusError):  # the plain alarm is still the answer
            if alarm.error_byte & AlarmBits.INPUT_VOLTAGE:
                volts, low, high = (
                    read(item) / 10
                    for item in ("present_voltage", "min_voltage_limit", "max_voltage_limit")
                )
                facts.append(f"it reads {volts:.1f} V against its limits {low:.1f}..{high:.1f} V")
            if alarm.error_byte & AlarmBits.OVERHEATING:
                celsius, limit = read("present_temperature"), read("temperature_limit")
                facts.append(f"it reads {celsius} °C against its limit {limit} °C")
        if facts:
            alarm.fix = (
                "; ".join(facts)
                + f"; {alarm.fix}; if the limit is wrong, `robotctl firmware apply` writes it"
            )
        return alarm

    def _ramp(self, start: np.ndarray, end: np.ndarray, mode: str) -> bool:
        """Minimum-jerk ramp from `start` to `end` (rad, servo order) at the plan's rate; True
        when it commanded `end`, False when a stop request (ramp_in) or a second one (ramp_out)
        cut it short."""
        poses = ramp_between(start, end, self.plan.ramp_speed_rad_s, self.plan.hz)
        sched = FixedRateScheduler(self.plan.hz)
        self._sched = sched
        if self._stop_request is not None and mode == "ramp_in":
            return False
        pose = next(poses, None)
        for tick in sched.ticks():
            if pose is None:
                return True
            if mode == "ramp_in" and self._stop_request is not None:
                return False
            if mode == "ramp_out" and self._abort_ramp:
                return False
            self._command(pose, tick.index, tick.deadline_ns, 0.0, None, mode, sched)
            if mode == "ramp_out":
                self._ramp_out_ticks += 1
            self._readback(sched, tick.index, mode)
            pose = next(poses, None)
        return pose is None

    def _gait_loop(self) -> None:
        plan = self.plan
        total = plan.run_ticks
        sched = FixedRateScheduler(plan.hz, overrun_limit=plan.overrun_limit)
        self._sched = self._gait_sched = sched
        # Counted in ticks, not read off the clock: a tick a little early after a late one
        # missed the 0.2 s mark and the message came a tick later (4.7 Hz at 50 Hz).
        loop_every = max(1, round(plan.hz * LOOP_MESSAGE_PERIOD_S))
        next_loop_msg = 0
        published_loop = False
        if self._stop_request is not None:
            return
        for tick in sched.ticks():
            if self._stop_request is not None:
                break
            # Phase from the tick's slot in the schedule, so a late tick commands the right pose;
            # a tick skipped past the end commands the end pose.
            index = tick.index if total is None else min(tick.index, total)
            self.gait_tick(index, tick.deadline_ns, sched)
            self._gait_ticks = index
            self._readback(sched, tick.index, "gait", cmd_tick=index)
            published_loop = tick.index >= next_loop_msg
            if published_loop:
                next_loop_msg = tick.index + loop_every
                self._publish_loop(sched)
            if sched.sustained_overrun():
                raise _Stop(
                    ExitCode.OVERRUN,
                    f"sustained overruns: {sched.missed_recent()} set points late or skipped "
                    f"({sched.overruns_recent()} overruns) in the last "
                    f"{sched.overrun_window_s:g} s at {plan.hz:g} Hz",
                    {
                        "fix": "lower --hz, or stop other load on this machine"
                        + (
                            f"; {self.bus_failures} servo reads failed so far: check the bus "
                            "cabling and power too"
                            if self.bus_failures
                            else ""
                        )
                    },
                )
            if total is not None and index >= total:
                break
        if not published_loop:  # the last tick's statistics, unless just sent
            self._publish_loop(sched)

    def gait_tick(self, index: int, deadline_ns: int, sched: FixedRateScheduler) -> None:
        """One gait tick for schedule slot `index` (deadline in ns): the gait's targets at
        τ = 2π·freq·index/hz → joint angles → slew limit → ticks and limit check → one
        SYNC_WRITE → the `cmd` message to the sink. Stage times go to `sched`.

        When the tick before commanded the previous row of the cycle table, this tick's command
        is that table's next row, already limited and checked (`robot_ctl.control.cycle_table`).
        """
        tau = self._omega * index / self.plan.hz
        table = self._table
        # The targets' phase from the slot within the repeat period: the same value modulo 2π,
        # and the same float as the table's row, so contacts agree exactly at phase boundaries.
        gait_tau = (
            tau if self._period is None else self._omega * (index % self._period) / self.plan.hz
        )
        if table is not None and self._table_slot == index - 1:
            row = table.row(index)
            with sched.stage("write"):
                self.bus.write_goals(self.ids, table.goal_ticks[row])
            self._commanded = table.pose_rad[row]
            self._table_slot = index
            self.table_ticks += 1
            self.sink(
                "cmd",
                self._cmd.encode_text(deadline_ns, index, "gait", tau, table.arrays_text[row]),
                deadline_ns,
            )
            return
        with sched.stage("gait"):
            targets = self.generator.at(gait_tau)
            pose = self.jointmap.to_radians(targets)
        self._command(pose, index, deadline_ns, tau, targets, "gait", sched)
        # Once the computed command is the table's (after the ramp in, or a skip), use the table.
        assert self._commanded is not None
        self._table_slot = (
            index if table is not None and table.matches(index, self._commanded) else None
        )

    def _command(
        self,
        pose: np.ndarray,
        index: int,
        deadline_ns: int,
        tau: float,
        targets: object | None,
        mode: str,
        sched: FixedRateScheduler,
    ) -> None:
        with sched.stage("safety"):
            previous = self._commanded if self._commanded is not None else pose
            pose = self.slew.limit(previous, pose, 1.0 / self.plan.hz)
            goal_ticks = self.jointmap.to_ticks(pose)
            check_ticks(self.jointmap, goal_ticks)
        with sched.stage("write"):
            ticks = goal_ticks.tolist()
            self._moved = True  # from the first goal after torque-on, the safe stop ramps to rest
            self.bus.write_goals(self.ids, ticks)
        self._commanded = pose
        contact_l = contact_r = None
        if targets is not None:
            contact_l = targets.contact_l.astype(int).tolist()  # type: ignore[attr-defined]
            contact_r = targets.contact_r.astype(int).tolist()  # type: ignore[attr-defined]
        payload = self._cmd.encode(
            deadline_ns,
            index,
            mode,
            tau,
            np.round(pose, 6).tolist(),
            ticks,
            contact_l,
            contact_r,
        )
        self.sink("cmd", payload, deadline_ns)

    def _readback(
        self, sched: FixedRateScheduler, index: int, mode: str, cmd_tick: int | None = None
    ) -> None:
        """Read a round-robin subset of servos within what is left of slot `index`; the state
        carries `mode` and `cmd_tick` (default `index`), the slot's cmd. A tick that reads no
        servo back (too little time left, a budget that fit no read, reads that failed) is
        counted in `unread_ticks`; it sends a state only to list the failures."""
        self.readback_ticks += 1
        next_deadline = sched.deadline_ns(index + 1)
        now_ns = time.monotonic_ns()
        budget_ns = next_deadline - now_ns - READBACK_MARGIN_NS
        n = len(self.ids)
        order = self.ids[self._readback_next :] + self.ids[: self._readback_next]
        if not self._last_read_ns:
            self._last_read_ns = now_ns  # the gap counts from the first tick
        budget_s: float | None
        starved = budget_ns <= 0 or self._budget_reached_nothing
        if starved and now_ns - self._last_read_ns >= READBACK_MAX_GAP_NS:
            # No servo reached for that long, because the ticks leave no time at all or too
            # little for one read: one servo, whatever the tick's budget. (A gap from a host
            # stall, after reads that reached servos, takes the normal budgeted read.)
            self.forced_reads += 1
            order, budget_s = order[:1], None
        elif budget_ns <= 0:
            self.unread_ticks += 1
            return
        else:
            budget_s = budget_ns / 1e9
        with sched.stage("read"):
            result = self.bus.read_states(order, budget_s=budget_s)
        reached = len(result.states) + len(result.failed)
        if reached:
            self._last_read_ns = now_ns
        if not result.states:  # nothing read (a cut or failed read is in `failed`: no position)
            self.unread_ticks += 1
        if budget_s is not None:
            self._budget_reached_nothing = not reached
        self._readback_next = (self._readback_next + max(reached, 1)) % n
        if result.failed:
            self.bus_failures += len(result.failed)
            self.late_replies += sum(isinstance(e, LateReply) for e in result.failed.values())
            gone = [e for e in result.failed.values() if isinstance(e, PortGone)]
            if gone:
                raise gone[0]
        done_ns = time.monotonic_ns()
        if result.states:  # a servo answered: only failures after it can still be consecutive
            self._consecutive_failures = len(result.failed)
            self._failing_since_ns = done_ns
        else:
            if not self._consecutive_failures:
                self._failing_since_ns = done_ns
            self._consecutive_failures += len(result.failed)
        for servo_id in result.states:
            self._servo_failures[servo_id] = 0
        for servo_id in result.failed:
            if not self._servo_failures.get(servo_id):
                self._servo_failing_since_ns[servo_id] = done_ns
            self._servo_failures[servo_id] = self._servo_failures.get(servo_id, 0) + 1
        self._publish_state(result, index if cmd_tick is None else cmd_tick, mode, now_ns)
        self._check_torque_limits(result)
        self._check_alarms(result)
        if self._stopping:
            return
        limit = self.plan.max_bus_failures
        # A count alone would also stop on a stall of a few ticks (reads cut at the tick's end,
        # e.g. a loaded machine's emulator); a bus or servo that is really gone stays gone.
        silent_ns = done_ns - self._failing_since_ns
        if self._consecutive_failures >= limit and silent_ns >= MIN_FAILING_NS:
            ids = sorted(result.failed)
            raise _Stop(
                ExitCode.BUS,
                f"{self._consecutive_failures} consecutive bus failures (last: servos {ids})",
                {"fix": "check cabling, power and the U2D2; robotctl scan lists what answers"},
            )
        for servo_id, err in result.failed.items():
            failing_ns = done_ns - self._servo_failing_since_ns[servo_id]
            if self._servo_failures[servo_id] >= limit and failing_ns >= MIN_FAILING_NS:
                module, kind, _ = self.plan.robot.joint_by_id(servo_id)
                raise _Stop(
                    ExitCode.BUS,
                    f"servo {servo_id} (module {module} {kind}) failed {limit} reads in a row "
                    f"(last: {err.message})",
                    {
                        "fix": "check that servo's cable, connector and power; robotctl scan lists "
                        "what answers"
                    },
                )

    def _alarm_at_joint(self, alarm: ServoAlarm) -> str:
        """The alarm's message with the joint of its servo ("... at module 3 lift")."""
        if alarm.servo_id is None:
            return alarm.message
        module, kind, _ = self.plan.robot.joint_by_id(alarm.servo_id)
        return f"{alarm.message} at module {module} {kind}"

    def _check_alarms(self, result: ReadResult) -> None:
        """Stop on a servo alarm; in the safe stop, record each new alarm and carry on (the
        first is kept as the stop's fault: the servo may have shut itself down)."""
        for servo_id, state in result.states.items():
            if state.error_byte:
                alarm = ServoAlarm(servo_id, state.error_byte)
                message = self._alarm_at_joint(alarm)
                if message in self.alarms and self._stopping:
                    continue
                self.alarms.append(message)
                detail: dict[str, object] = {"bits": alarm.bits, "fix": alarm.fix}
                if self._stopping:
                    self._event("alarm", f"during the safe stop: {message}", detail)
                    if self._stop_fault is None:
                        reason = f"during ramp to rest: {message}"
                        self._stop_fault = _Stop(ExitCode.ALARM, reason, detail)
                    continue
                raise _Stop(ExitCode.ALARM, message, detail)

    def _check_torque_limits(self, result: ReadResult) -> None:
        """Stop on a servo whose Torque Limit (raw) left the value set before the start
        (`_mark_power_on`): back at Max Torque, it reset (lost power for a moment: it went limp
        and its RAM is at its power-on values, and the next goal switches it on and sends it
        there at full speed); at 0 with no alarm bit showing, an alarm shut it down. Its
        position is kept for the ramp to rest. In the safe stop the first is kept as the stop's
        fault, and a reset servo has the ramp start again from where it stands (`_RampAgain`)."""
        for servo_id, state in result.states.items():
            limit, max_torque = state.torque_limit, self._max_torque[servo_id]  # read at start
            if servo_id in self._stood_ticks:
                continue
            reset = limit == max_torque
            if not reset and (limit != 0 or state.error_byte):  # an alarm bit: _check_alarms'
                continue
            self._stood_ticks[servo_id] = state.position_ticks
            module, kind, _ = self.plan.robot.joint_by_id(servo_id)
            joint = f"servo {servo_id} (module {module} {kind})"
            detail: dict[str, object] = {
                "servo_id": servo_id,
                "torque_limit": limit,
                "max_torque": max_torque,
                "position_ticks": state.position_ticks,
            }
            if reset:
                code = ExitCode.BUS
                message = (
                    f"{joint} reset mid-trial: its Torque Limit is back at its power-on value "
                    f"(Max Torque {max_torque}), so it lost power for a moment, went limp and "
                    "forgot its RAM settings"
                )
                detail["fix"] = (
                    "check that servo's power and cabling (its connectors and the daisy chain "
                    "to it, the supply under load); RAM settings such as compliance are back at "
                    "their power-on values: `robotctl firmware apply --area ram` writes others"
                )
            else:
                code = ExitCode.ALARM
                message = (
                    f"{joint} shut down: its Torque Limit is 0 (an alarm in its Shutdown mask), "
                    "so it went limp"
                )
                detail["fix"] = f"check that servo's power and cabling; {SHUTDOWN_RECOVERY}"
                self.alarms.append(message)
            if not self._stopping:
                raise _Stop(code, message, detail)
            self._event("fault" if reset else "alarm", f"during the safe stop: {message}", detail)
            if self._stop_fault is None:
                self._stop_fault = _Stop(code, f"during ramp to rest: {message}", detail)
            if reset:
                raise _RampAgain

    # -- the safe stop ----------------------------------------------------------------

    def _safe_stop(self) -> tuple[str | None, _Stop | None]:
        """Ramp to rest and torque off every servo, past servos that fail or are in alarm.

        Returns the warning for the user (None when all is as planned: which servos may still
        hold torque, and what to do) and the first fault met on the way (None if none: a ramp or
        torque-off failure, else an alarm or reset the readback met), whose exit code a trial
        that had ended normally takes. How the ramp ended is left in `_ramp_end`: rest, unmoved
        (nothing had moved), skipped (a second stop request) or failed.
        """
        self._stopping = True
        fault: _Stop | None = None

        def met(code: ExitCode, what: str, detail: dict[str, object]) -> None:
            nonlocal fault
            self._faulted = True
            self._event_best_effort("fault", what, detail)
            if fault is None:
                fault = _Stop(code, what, detail)

        # Nothing moved yet (a stop as torque came on): switch off where it stands, no ramp.
        self._ramp_end = "unmoved" if not self._moved else "failed"
        sink_failures = 0
        while self._moved:
            if self._abort_ramp:
                self._ramp_end = "skipped"
                break
            start = self._ramp_start()  # where the last try left off
            try:
                self._commanded = start  # the slew limit goes on from here
                reached = self._ramp(start, self.jointmap.rest_pose(), "ramp_out")
                self._ramp_end = "rest" if reached else "skipped"
                break
            except _RampAgain:  # a servo reset on the way: ramp again from where it stands
                continue
            except _Stop as stop:
                met(stop.code, f"during ramp to rest: {stop.reason}", stop.detail)
                break
            except BusError as err:
                met(err.exit_code, f"during ramp to rest: {err.message}", {"fix": err.fix})
                break
            except RobotCtlError as err:
                met(err.exit_code, f"during ramp to rest: {err.message}", {"fix": err.fix})
                sink_failures += 1  # a sink failing mid-ramp stops delivering: ramp on without it
                if sink_failures == 2:
                    break
            except Exception as err:  # a bug that fires again: give up the ramp, not torque off
                reason = f"during ramp to rest: internal error: {type(err).__name__}: {err}"
                met(ExitCode.INTERNAL, reason, {})
                break
        warning = None
        self._faulted = self._faulted or self._stop_fault is not None
        if self._switches_torque_off():
            try:
                self.bus.set_torque(self.ids, False)
            except TorqueFailed as err:
                met(err.exit_code, f"torque off failed: {err.message}", {"fix": err.fix})
                warning = (
                    f"torque may still be ON on servo(s) {sorted(err.failed)}: {err.fix} "
                    "(every other servo is off)"
                )
            except BusError as err:
                met(err.exit_code, f"torque off failed: {err.message}", {"fix": err.fix})
                warning = self._torque_unknown()
        return warning, fault or self._stop_fault

    def _ramp_start(self) -> npt.NDArray[np.float64]:
        """Where the ramp to rest starts (rad, servo order): the last command, except for servos
        found reset or shut down, which start from where they were read standing."""
        assert self._commanded is not None
        start = np.array(self._commanded, dtype=np.float64)
        if self._stood_ticks:
            stood = [self._stood_ticks.get(int(i), 0) for i in self.jointmap.servo_ids]
            # A limp joint may have been pushed past its limits: the goals must stay inside.
            jm = self.jointmap
            stood_rad = jm.from_ticks(np.clip(stood, jm.min_ticks, jm.max_ticks))
            for servo_id in self._stood_ticks:
                index = self.jointmap.index_of(servo_id)
                start[index] = stood_rad[index]
        return start

    def _torque_unknown(self) -> str | None:
        """The warning when the bus is gone before torque could be turned off."""
        if not self._switches_torque_off():
            return None
        return (
            "the bus is gone, so torque could not be turned off: servos keep their last goal "
            "and torque; switch the robot's servo power off before touching it"
        )

    # -- messages ---------------------------------------------------------------------

    def _event_best_effort(self, kind: str, reason: str, detail: dict[str, object]) -> None:
        """`_event` on the way to a safe stop: a sink that fails now must not keep the robot
        from being switched off (that failure is the sink's to report)."""
        try:
            self._event(kind, reason, detail)
        except Exception as err:
            log.warning("event %r not delivered on the way to the safe stop: %s", reason, err)

    def _event(self, kind: str, reason: str, detail: dict[str, object]) -> None:
        t_ns = time.monotonic_ns()
        body = {"kind": kind, "reason": reason, "detail": detail}
        self.sink("event", messages.encode("event", body, t_ns), t_ns)

    def _publish_state(self, result: ReadResult, tick: int, mode: str, read_from_ns: int) -> None:
        """The `state` message of one readback: its servos in read order, which began at
        `read_from_ns` (monotonic ns) and ended about when the message is stamped. Angle, speed
        and load are the joint's, in the frame of `cmd`'s goal_rad (the robot config's zero
        offset and direction); position_ticks is the servo's own reading."""
        if not result.states and not result.failed:
            return
        frame = self._joint_frame
        servos = [
            {
                "id": s.id,
                "position_rad": round(
                    (s.position_ticks - frame[s.id][0]) * RAD_PER_TICK * frame[s.id][1], 6
                ),
                "position_ticks": s.position_ticks,
                "speed_rad_s": round(s.speed_rad_s * frame[s.id][1], 5),
                "load": round(s.load * frame[s.id][1], 5),
                "voltage_v": round(s.voltage_v, 2),
                "temperature_c": s.temperature_c,
                "moving": s.moving,
                "error_byte": s.error_byte,
            }
            for s in result.states.values()
        ]
        failed = [{"id": i, "error": type(e).__name__} for i, e in result.failed.items()]
        t_ns = time.monotonic_ns()
        # The slot's own tick, as its cmd: a count of ticks run would fall behind at a skip.
        body = {
            "tick": tick,
            "mode": mode,
            "read_from_ns": read_from_ns,
            "servos": servos,
            "failed": failed,
        }
        self.sink("state", messages.encode("state", body, t_ns), t_ns)

    def _publish_loop(self, sched: FixedRateScheduler) -> None:
        stats = sched.stats
        body = stats.loop_body()
        body["bus_failures"] = self.bus_failures
        body["unread_ticks"] = self.unread_ticks
        t_ns = time.monotonic_ns()
        self.sink("loop", messages.encode("loop", body, t_ns), t_ns)
        if self.on_status is not None:
            self.on_status(
                f"{stats.elapsed_s:6.1f} s  cycle "
                f"{max(stats.ticks - 1, 0) * self.plan.freq_hz / self.plan.hz:6.2f}  "
                f"{stats.rate_hz:6.1f} Hz  p99 late {stats.lateness_window.p99_us:6.0f} µs  "
                f"overruns {stats.overruns}  bus failures {self.bus_failures}"
            )
