"""The trial lifecycle on real buses: the loopback driver, and DynamixelBus on the virtual U2D2.

Faults are injected into the emulated servos while a trial runs; each must end in a safe stop
with the right exit code and an `event` message saying why.
"""

from __future__ import annotations

import bisect
import contextlib
import itertools
import json
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control import trial as trial_module
from robot_ctl.control.trial import StartInterrupted, TrialPlan, TrialRunner
from robot_ctl.errors import ConfigError, ExitCode, UnsafeGaitError
from robot_ctl.gait import parse_gait
from robot_ctl.hal.bus import ReadResult
from robot_ctl.hal.control_table import CONTROL_TABLE
from robot_ctl.hal.dynamixel_bus import DynamixelBus
from robot_ctl.hal.errors import BusError, BusTimeout, ServoAlarm, ServoShutDown
from robot_ctl.hal.units import ticks_to_rad
from robot_ctl.sidecar.link import SidecarGone
from sim_backend.faults import FaultInjector
from sim_backend.loopback import LoopbackBus
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

ROBOT = load_robot(default_robot_path(4))
# The emulator is a thread of this process on a shared 2-core machine: a 10 ms latency timer
# (22 ms reply timeout) keeps load spikes from looking like bus faults.
LATENCY_MS = 10.0


class Collector:
    """A trial sink that keeps every message, decoded, by kind."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, dict]] = []
        self.lock = threading.Lock()

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        with self.lock:
            self.messages.append((kind, json.loads(payload)))

    def of(self, kind: str) -> list[dict]:
        with self.lock:
            return [m for k, m in self.messages if k == kind]

    def events(self, kind: str) -> list[dict]:
        return [e for e in self.of("event") if e["kind"] == kind]


def plan(gait: str = "body30", **kw: object) -> TrialPlan:
    # On a loaded 2-core machine the emulator thread (in this process) can miss a reply timeout
    # a few times in a row, and each miss costs whole ticks; tests that do not inject those
    # faults tolerate them.
    defaults: dict[str, object] = {
        "hz": 100.0,
        "freq_hz": 1.0,
        "ramp_speed_rad_s": 3.0,
        "max_bus_failures": 50,
        "overrun_limit": 1000,
    }
    defaults.update(kw)
    return TrialPlan(robot=ROBOT, gait=parse_gait(gait), **defaults)  # type: ignore[arg-type]


@pytest.fixture
def u2d2() -> Iterator[VirtualU2D2]:
    with VirtualU2D2(ids=ROBOT.all_servo_ids()) as dev:
        yield dev


def run_in_thread(runner: TrialRunner) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def target() -> None:
        try:
            out["result"] = runner.run()
        except BaseException as err:  # surfaced by wait_gait
            out["error"] = err

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, out


def wait_gait(sink: Collector, out: dict, ticks: int, timeout_s: float = 10.0) -> None:
    """Wait until the trial has commanded `ticks` gait ticks; fail at once if it ended."""
    deadline = time.monotonic() + timeout_s
    while len([c for c in sink.of("cmd") if c["mode"] == "gait"]) < ticks:
        assert "error" not in out, f"trial raised {out['error']!r}"
        assert "result" not in out, f"trial ended early: {out['result'].summary_lines()}"
        assert time.monotonic() < deadline, "timed out waiting for gait ticks"
        time.sleep(0.01)


def torque_states(bus: DynamixelBus | LoopbackBus) -> dict[int, int]:
    return {i: bus.read(i, "torque_enable") for i in ROBOT.all_servo_ids()}


def test_completed_trial_runs_the_gait_then_rests_with_torque_off() -> None:
    sink = Collector()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        result = TrialRunner(bus, plan(cycles=1.0), sink).run()
        torque = [bus.read(i, "torque_enable") for i in ROBOT.all_servo_ids()]
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    assert result.gait_ticks == 100 and result.cycles == pytest.approx(1.0)
    cmds = sink.of("cmd")
    gait = [c for c in cmds if c["mode"] == "gait"]
    # Ticks 0..100 inclusive (the cycle ends where it started); a loaded machine may skip some.
    assert gait[-1]["tick"] == 100
    assert len(gait) + result.stats.skipped == 101
    assert [c["mode"] for c in cmds[:1]] == ["ramp_in"] and cmds[-1]["mode"] == "ramp_out"
    assert gait[-1]["cycle"] == pytest.approx(1.0)
    # The gait's own targets at each deadline: phase follows the schedule, not the wake-up.
    phases = np.array([c["phase"] for c in gait])
    ticks = np.array([c["tick"] for c in gait])
    np.testing.assert_allclose(phases, 2 * np.pi * ticks / 100, rtol=1e-9, atol=1e-12)
    # The last command of the ramp out is the rest pose.
    np.testing.assert_allclose(cmds[-1]["goal_rad"], 0.0, atol=1e-9)
    assert torque == [0] * len(torque)
    assert sink.of("event")[0]["kind"] == "start"
    stop = sink.events("stop")[-1]
    assert stop["reason"] == "completed" and stop["detail"]["exit_code"] == 0
    assert sink.of("loop") and sink.of("state")


def test_loop_statistics_come_every_fifth_of_a_second_of_ticks() -> None:
    """Timed off the clock, a tick a little early after a late one missed the 0.2 s mark:
    at 50 Hz the messages came every 10 or 11 ticks (4.7 Hz, not 5)."""
    sink = Collector()
    with LoopbackBus(ids=ROBOT.all_servo_ids()) as bus:
        result = TrialRunner(bus, plan(hz=50.0, cycles=3.0), sink).run()
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    loops = sink.of("loop")[:-1]  # the last one comes at the end of the gait, whenever it is
    steps = [
        (b["ticks"] - a["ticks"]) + (b["skipped_ticks"] - a["skipped_ticks"])
        for a, b in itertools.pairwise(loops)
    ]
    assert len(steps) >= 13 and set(steps) == {10}, steps
    counts = [m["ticks"] for m in sink.of("loop")]
    assert len(set(counts)) == len(counts), "the end's statistics were sent twice"


def test_a_stop_asked_during_the_ramp_to_rest_lets_it_finish_and_a_second_skips_it() -> None:
    """One Ctrl-C after the gait completed cut the ramp out: the robot went limp in the gait's
    last pose (a servo at -48 degrees) instead of at rest."""
    for requests in (1, 2):
        sink = Collector()
        with LoopbackBus(ids=ROBOT.all_servo_ids()) as bus:
            # Half a cycle: the gait ends in the pose of phase pi, as far from rest as phase 0's.
            runner = TrialRunner(bus, plan(cycles=0.5, ramp_speed_rad_s=1.0), sink)
            thread, out = run_in_thread(runner)
            deadline = time.monotonic() + 20
            while not any(c["mode"] == "ramp_out" for c in sink.of("cmd")):
                assert "result" not in out and time.monotonic() < deadline, out
                time.sleep(0.005)
            for _ in range(requests):
                runner.request_stop("SIGINT")
                time.sleep(0.05)
            thread.join(20)
        result = out["result"]
        assert result.exit_code is ExitCode.OK, result.summary_lines()
        last = np.asarray(sink.of("cmd")[-1]["goal_rad"])
        if requests == 1:
            np.testing.assert_allclose(last, 0.0, atol=1e-9)  # at rest
            assert "completed (SIGINT during the ramp to rest: the ramp finished)" in (
                result.reason
            )
        else:
            assert np.abs(last).max() > 0.05, "the second request skips the rest of the ramp"
            assert "the rest of the ramp was skipped at the second" in result.reason


def test_ramp_in_starts_from_the_present_pose_and_is_speed_limited() -> None:
    sink = Collector()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        for servo_id in ROBOT.all_servo_ids():  # park every joint 40 ticks off its zero
            bus.write(
                servo_id, "goal_position", ROBOT.joint_by_id(servo_id)[2].zero_offset_ticks + 40
            )
            bus.write(servo_id, "torque_enable", 1)
        time.sleep(0.3)
        TrialRunner(bus, plan(cycles=0.25), sink).run()
    ramp = [c for c in sink.of("cmd") if c["mode"] == "ramp_in"]
    first = np.array(ramp[0]["goal_ticks"])
    zero = np.array([ROBOT.joint_by_id(i)[2].zero_offset_ticks for i in ramp[0]["ids"]])
    assert np.all(np.abs(first - zero - 40) <= 2), "the ramp must start where the servos are"
    goals = np.array([c["goal_rad"] for c in ramp])
    step = np.abs(np.diff(goals, axis=0)).max()
    assert step <= 3.0 / 100 + 1e-9, f"ramp step {step} rad exceeds 3 rad/s at 100 Hz"


def test_unsafe_gait_is_refused_before_any_servo_moves() -> None:
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        before = [bus.read(i, "goal_position") for i in ROBOT.all_servo_ids()]
        with pytest.raises(UnsafeGaitError):
            TrialRunner(bus, plan("hybrid90_60"), Collector())
        after = [bus.read(i, "goal_position") for i in ROBOT.all_servo_ids()]
        torque = [bus.read(i, "torque_enable") for i in ROBOT.all_servo_ids()]
    assert before == after and not any(torque)


def test_bus_not_matching_the_config_is_refused_with_a_diff_unless_forced() -> None:
    present = ROBOT.all_servo_ids()[:-1]
    bus = LoopbackBus(ids=present)
    with bus:
        with pytest.raises(ConfigError) as err:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        assert f"servo {ROBOT.all_servo_ids()[-1]}" in str(err.value) and "--force" in str(
            err.value
        )
        assert not any(bus.read(i, "torque_enable") for i in present)


def test_force_says_what_it_runs_past_before_anything_moves() -> None:
    """audit18_servos 5: `run --force` ran a model-18 servo as an AX-12A without a word."""
    odd = ROBOT.all_servo_ids()[5]
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    bus.servos[odd].memory[0:2] = (18).to_bytes(2, "little")  # model number 18 (read-only)
    warnings: list[str] = []
    with bus:
        result = TrialRunner(
            bus, plan(cycles=0.1, force=True), Collector(), on_warning=warnings.append
        ).run()
    assert result.exit_code is ExitCode.OK
    assert len(warnings) == 1 and warnings[0].startswith("--force runs past: ")
    assert f"servo {odd}" in warnings[0] and "18" in warnings[0], warnings


def test_replies_held_back_by_a_usb_latency_timer_are_named_as_a_possible_cause() -> None:
    """A 16 ms latency timer the bus does not know of (a pseudo-terminal has none to read) made
    servos look silent or garbled, and the fix only spoke of cabling and Status Return Level."""
    with (
        VirtualU2D2(ids=ROBOT.all_servo_ids(), usb_latency_ms=16.0) as u2d2,
        DynamixelBus(u2d2.port_path) as bus,
    ):
        with pytest.raises((ConfigError, BusError)) as err:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        assert not any(s.memory[24] for s in u2d2.servos.values()), "no torque came on"
    assert "USB latency timer above --latency-ms" in err.value.fix, err.value
    assert "--latency-ms 16" in err.value.fix


def test_ctrl_c_ramps_to_rest_and_exits_zero() -> None:
    sink = Collector()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        runner = TrialRunner(bus, plan(), sink)  # no end: runs until stopped
        thread, out = run_in_thread(runner)
        wait_gait(sink, out, 30)
        runner.request_stop("SIGINT")
        thread.join(10)
    result = out["result"]
    assert result.exit_code is ExitCode.OK and result.reason == "SIGINT"
    assert sink.of("cmd")[-1]["mode"] == "ramp_out"
    np.testing.assert_allclose(sink.of("cmd")[-1]["goal_rad"], 0.0, atol=1e-9)


def test_unplug_mid_run_stops_with_bus_exit_code_and_event(u2d2: VirtualU2D2) -> None:
    sink = Collector()
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        runner = TrialRunner(bus, plan(), sink)
        thread, out = run_in_thread(runner)
        wait_gait(sink, out, 20)
        u2d2.faults.unplug()
        thread.join(10)
        assert not thread.is_alive(), "the trial must end within a bounded time after unplug"
    result = out["result"]
    assert result.exit_code is ExitCode.BUS
    fault = sink.events("fault")[0]
    assert "gone" in fault["reason"]
    assert sink.events("stop")[-1]["detail"]["exit_code"] == int(ExitCode.BUS)


def overload_mid_trial(
    bus, faults: FaultInjector, trial_plan: TrialPlan, victim: int, after_ticks: int
) -> tuple[Collector, dict]:
    """Run `trial_plan` on `bus`; after `after_ticks` gait ticks every reply of servo `victim`
    says overload; wait for the trial's end. Returns the messages and the runner's outcome."""
    sink = Collector()
    thread, out = run_in_thread(TrialRunner(bus, trial_plan, sink))
    wait_gait(sink, out, after_ticks)
    faults.set_error_bits(victim, 0x20)
    thread.join(20)
    assert not thread.is_alive()
    faults.clear()
    return sink, out


def test_at_1000_hz_the_servos_are_still_read_back_and_an_alarm_stops_the_trial() -> None:
    """At 1 kHz the read margin (1 ms) was the whole period: nothing was ever read back, so a
    servo alarm, overheating or a lost servo could not stop the trial. One servo is now read
    every READBACK_MAX_GAP_NS whatever the tick's budget."""
    victim = ROBOT.all_servo_ids()[3]
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        sink, out = overload_mid_trial(bus, bus.faults, plan(hz=1000.0, cycles=6.0), victim, 200)
    result = out["result"]
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    assert f"servo {victim}" in sink.events("alarm")[0]["reason"]
    assert result.forced_reads > 0 and sink.of("state"), "no readback at 1 kHz"
    assert any("one servo was read every 100 ms" in line for line in result.summary_lines())


class NoTimeForOneRead(LoopbackBus):
    """A bus whose every tick leaves some budget, but less than one servo read takes (the real
    driver then reads none: `--hz 500` behind a 1 ms FTDI timer)."""

    def read_states(self, ids, budget_s=None):  # type: ignore[no-untyped-def]
        if budget_s is not None:
            return ReadResult(skipped=list(ids))
        return super().read_states(ids)


def test_ticks_too_short_for_one_read_still_read_a_servo_every_100_ms() -> None:
    """The 100 ms forced read once counted from the last attempt, not the last servo reached:
    with a positive budget too short for any read, no servo was read and an alarm went unseen."""
    victim = ROBOT.all_servo_ids()[3]
    bus = NoTimeForOneRead(ids=ROBOT.all_servo_ids())
    with bus:
        sink, out = overload_mid_trial(bus, bus.faults, plan(cycles=6.0), victim, 20)
    result = out["result"]
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    assert f"servo {victim}" in sink.events("alarm")[0]["reason"]
    assert result.forced_reads > 0


def test_overload_alarm_stops_with_alarm_exit_code(u2d2: VirtualU2D2) -> None:
    """It still ramps to rest and turns every servo off, though the alarm stays latched."""
    victim = ROBOT.all_servo_ids()[3]
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        sink, out = overload_mid_trial(bus, u2d2.faults, plan(), victim, 20)
        torque = torque_states(bus)
    result = out["result"]
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    alarm = sink.events("alarm")[0]
    assert f"servo {victim}" in alarm["reason"] and "overload" in alarm["detail"]["bits"]
    # The summary names the joint and says what to do (audit20 bus 3: only the event had it).
    module, kind, _ = ROBOT.joint_by_id(victim)
    assert result.reason.endswith(f"at module {module} {kind}"), result.reason
    assert result.summary_lines()[1] == f"  fix: {alarm['detail']['fix']}"
    assert sink.events("stop")[-1]["detail"]["exit_code"] == int(ExitCode.ALARM)
    assert torque == dict.fromkeys(ROBOT.all_servo_ids(), 0), f"torque left on: {torque}"
    assert result.torque_warning is None and sink.events("stop")[-1]["detail"]["torque_off"]
    ramp_out = [c for c in sink.of("cmd") if c["mode"] == "ramp_out"]
    assert ramp_out, "the ramp to rest must run although the alarm is still latched"
    np.testing.assert_allclose(ramp_out[-1]["goal_rad"], 0.0, atol=1e-9)
    summary = "\n".join(result.summary_lines())
    assert summary.count(f"servo {victim} reports alarm") == 1, summary


def test_a_fault_stop_switches_torque_off_also_with_keep_torque(u2d2: VirtualU2D2) -> None:
    """review29B 1: with --keep-torque an overload alarm left every servo energised, the one in
    alarm too, and nothing said so; --keep-torque is for a trial that ends as planned."""
    victim = ROBOT.all_servo_ids()[3]
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        kept = plan(torque_off_at_end=False)
        sink, out = overload_mid_trial(bus, u2d2.faults, kept, victim, 20)
        torque = torque_states(bus)
    result = out["result"]
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    assert torque == dict.fromkeys(ROBOT.all_servo_ids(), 0), f"torque left on: {torque}"
    assert sink.events("stop")[-1]["detail"]["torque_off"]
    assert result.reason.endswith(
        "; torque switched off although --keep-torque: a fault stop always does"
    ), result.reason


def test_repeated_timeouts_stop_with_bus_exit_code(u2d2: VirtualU2D2) -> None:
    sink = Collector()
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        runner = TrialRunner(bus, plan(max_bus_failures=5), sink)
        thread, out = run_in_thread(runner)
        wait_gait(sink, out, 20)
        u2d2.faults.drop_replies(count=1000)
        thread.join(15)
        assert not thread.is_alive()
        u2d2.faults.clear()
    result = out["result"]
    assert result.exit_code is ExitCode.BUS, result.summary_lines()
    assert "consecutive bus failures" in sink.events("fault")[0]["reason"]
    assert result.bus_failures >= 5


def test_a_short_bus_stall_is_counted_but_does_not_stop_the_trial(
    u2d2: VirtualU2D2, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Five replies lost in a row (about five 100 Hz ticks, ~50 ms: a stall of a loaded machine)
    pass K = 5 failures but not MIN_FAILING_NS: the trial goes on and ends normally. The window
    is 1 s here: on a loaded host ticks whose read budget is gone read nothing, so the five
    failures can spread over more than the real 0.1 s (one CI run: 19 ticks)."""
    monkeypatch.setattr(trial_module, "MIN_FAILING_NS", 1_000_000_000)
    sink = Collector()
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        runner = TrialRunner(bus, plan(max_bus_failures=5), sink)
        thread, out = run_in_thread(runner)
        wait_gait(sink, out, 20)
        u2d2.faults.drop_replies(count=5)
        wait_gait(sink, out, 100)
        runner.request_stop("SIGINT")
        thread.join(15)
        assert not thread.is_alive()
    result = out["result"]
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    assert result.bus_failures >= 5
    assert not sink.events("fault"), sink.events("fault")
    # The lost replies were waited for until the tick's budget ran out, not their 22 ms timeout.
    assert result.late_replies >= 5, result.summary_lines()
    assert "of them replies later than the tick's read budget" in result.summary_lines()[1]


def test_trial_on_virtual_u2d2_moves_the_servos_along_the_gait(u2d2: VirtualU2D2) -> None:
    sink = Collector()
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        result = TrialRunner(bus, plan(cycles=1.0, torque_off_at_end=False), sink).run()
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    # Each readback of a body joint against the goal of the tick before it: the servos follow
    # the ±30° swing. (The extremes of sparse readback alone under-read the swing on a slow host,
    # where fewer reads fit in a tick.)
    body_ids = {m.body.servo_id for m in ROBOT.modules if m.body is not None}
    gait_cmds = [c for c in sink.of("cmd") if c["mode"] == "gait"]
    cmd_times = [c["t_ns"] for c in gait_cmds]
    errors_deg, goals = [], []
    for state in sink.of("state"):
        at = bisect.bisect_right(cmd_times, state["t_ns"]) - 1
        if at < 1 or state["t_ns"] > cmd_times[-1]:
            continue  # the ramps, not the gait
        cmd = gait_cmds[at]
        for servo in state["servos"]:
            if servo["id"] in body_ids:
                goal = cmd["goal_ticks"][cmd["ids"].index(servo["id"])]
                goals.append(goal)
                error = ticks_to_rad(servo["position_ticks"]) - ticks_to_rad(goal)
                errors_deg.append(abs(np.degrees(error)))
    assert len(errors_deg) >= 20, f"only {len(errors_deg)} body-joint readbacks in the gait"
    span = np.degrees(ticks_to_rad(max(goals)) - ticks_to_rad(min(goals)))
    assert span > 40, f"readback covered only {span:.0f}° of the 60° swing"
    within = np.mean(np.array(errors_deg) < 10)
    assert np.median(errors_deg) < 5 and within >= 0.8, (
        f"joints off their goals: median {np.median(errors_deg):.1f}°, "
        f"{within:.0%} within 10° ({len(errors_deg)} readbacks)"
    )


def test_sustained_overruns_stop_the_trial_with_overrun_exit_code() -> None:
    sink = Collector()
    late = {"gait": 0}

    def slow_sink(kind: str, payload: bytes, t_ns: int) -> None:
        sink(kind, payload, t_ns)
        if kind == "cmd" and b'"mode":"gait"' in payload:
            late["gait"] += 1
            time.sleep(0.015)  # a stage that eats 1.5 periods at 100 Hz, every tick

    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        result = TrialRunner(bus, plan(overrun_limit=None), slow_sink).run()
        torque = [bus.read(i, "torque_enable") for i in ROBOT.all_servo_ids()]
    assert result.exit_code is ExitCode.OVERRUN, result.summary_lines()
    assert "sustained overruns" in sink.events("fault")[0]["reason"]
    assert sink.of("cmd")[-1]["mode"] == "ramp_out" and not any(torque)
    assert late["gait"] < 100, "the stop must come within about a second"


# --- the safe stop reaches every servo; nothing is energised before the checks ----------------


def test_one_silent_servo_stops_the_trial_naming_it(u2d2: VirtualU2D2) -> None:
    sink = Collector()
    victim = ROBOT.all_servo_ids()[4]
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        runner = TrialRunner(bus, plan(max_bus_failures=5), sink)
        thread, out = run_in_thread(runner)
        wait_gait(sink, out, 20)
        u2d2.faults.drop_replies(count=100_000, servo_id=victim)
        thread.join(20)
        assert not thread.is_alive()
        u2d2.faults.clear()
        torque = torque_states(bus)
    result = out["result"]
    assert result.exit_code is ExitCode.BUS, result.summary_lines()
    module, kind, _ = ROBOT.joint_by_id(victim)
    assert f"servo {victim} (module {module} {kind}) failed 5 reads in a row" in result.reason
    # The others were turned off; the silent one could not confirm, and the user is told.
    assert all(torque[i] == 0 for i in ROBOT.all_servo_ids() if i != victim), torque
    assert result.torque_warning is not None and f"[{victim}]" in result.torque_warning
    assert any("WARNING: torque may still be ON" in line for line in result.summary_lines())
    assert sink.events("stop")[-1]["detail"]["torque_off"] is False


def test_a_trial_that_ended_well_but_could_not_switch_a_servo_off_exits_with_the_fault(
    u2d2: VirtualU2D2,
) -> None:
    """Exit 0 means the robot is at rest and off: a servo that stops answering during the ramp
    to rest of a completed trial makes it a bus fault (5), named with the torque warning."""
    victim = ROBOT.all_servo_ids()[2]
    collected = Collector()

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        collected(kind, payload, t_ns)
        if kind == "cmd" and b'"mode":"ramp_out"' in payload:
            u2d2.faults.drop_replies(count=100_000, servo_id=victim)

    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        result = TrialRunner(bus, plan(cycles=0.3), sink).run()
        u2d2.faults.clear()
        torque = torque_states(bus)
    assert result.exit_code is ExitCode.BUS, result.summary_lines()
    assert result.reason.startswith("completed, then "), result.reason
    assert result.torque_warning is not None and f"[{victim}]" in result.torque_warning
    summary = "\n".join(result.summary_lines())  # the fix once, in the warning (review20 12)
    assert summary.count("switch the robot's servo power off before touching it") == 1, summary
    assert all(torque[i] == 0 for i in ROBOT.all_servo_ids() if i != victim), torque
    stop = collected.events("stop")[-1]
    assert stop["detail"]["exit_code"] == int(ExitCode.BUS), stop
    assert stop["detail"]["torque_off"] is False


def test_a_joint_outside_its_limits_is_refused_before_torque_on() -> None:
    ids = ROBOT.all_servo_ids()
    retract = ROBOT.modules[1].retract
    servos = {i: AX12AServo(i) for i in ids}
    servos[retract.servo_id] = AX12AServo(retract.servo_id, present_position=retract.min_ticks - 50)
    bus = LoopbackBus(servos=servos)
    sink = Collector()
    with bus:
        with pytest.raises(ConfigError) as caught:
            TrialRunner(bus, plan(cycles=0.1), sink).run()
        torque = torque_states(bus)
    message = str(caught.value)
    assert f"servo {retract.servo_id}" in message and f"{retract.min_ticks - 50} ticks" in message
    assert "move the joint into its range by hand" in message
    assert not any(torque.values()) and not sink.of("cmd") and not sink.events("start")


def test_a_servo_in_alarm_before_the_start_is_refused_before_torque_on() -> None:
    faults = FaultInjector()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids(), faults=faults)
    victim = ROBOT.all_servo_ids()[2]
    with bus:
        faults.set_error_bits(victim, 0x04)
        with pytest.raises(ServoAlarm) as caught:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        faults.clear()
        torque = torque_states(bus)
    assert caught.value.servo_id == victim and "overheating" in caught.value.bits
    assert not any(torque.values())


def test_a_servo_shut_down_before_the_start_is_refused_before_torque_on(u2d2: VirtualU2D2) -> None:
    """An alarm shutdown leaves Torque Limit 0, so the servo stays limp with torque on; its
    alarm bit need not show any more (the state block does not hold Torque Limit)."""
    victim = ROBOT.all_servo_ids()[4]
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        bus.write(victim, "torque_limit", 0)
        with pytest.raises(ServoShutDown) as caught:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        torque = torque_states(bus)
    assert caught.value.servo_ids == [victim] and caught.value.exit_code is ExitCode.ALARM
    assert "power-cycle" in caught.value.fix
    assert not any(torque.values())


@pytest.mark.parametrize(
    ("settings", "named"),
    [
        ({"cw_angle_limit": 0, "ccw_angle_limit": 0}, "is in wheel mode"),
        ({"cw_angle_limit": 400}, "has angle limits 400..1023 ticks, narrower than its joint's"),
        ({"status_return_level": 1}, "is at Status Return Level 1 (it does not answer writes)"),
        # review29W 7: a servo that would not shut down when overheating ran without a word.
        ({"shutdown": 32}, "has Shutdown mask 32 without overheating (4)"),
    ],
)
def test_servo_eeprom_settings_that_would_disobey_the_gait_are_refused_before_torque_on(
    u2d2: VirtualU2D2, settings: dict[str, int], named: str
) -> None:
    """audit18_servos 1, 2: a servo in wheel mode spun 2.4 turns through a trial that exited 0;
    limits narrower than the joint's clamped the gait without a word; Status Return Level 1 let
    torque on happen, then stopped as a bus fault with torque maybe still on."""
    victim = ROBOT.all_servo_ids()[4]
    for item, value in settings.items():  # in the servo's own EEPROM, as another tool left it
        spec = CONTROL_TABLE[item]
        u2d2.servos[victim].write_memory(spec.address, value.to_bytes(spec.size, "little"))
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        with pytest.raises(ConfigError) as caught:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        torque = torque_states(bus)
    assert f"(servo {victim}) {named}" in caught.value.message, caught.value.message
    assert "nothing was switched on" in caught.value.message
    assert "firmware apply" in caught.value.fix
    assert not any(torque.values())


def test_a_torque_limit_too_weak_to_move_a_joint_is_refused_before_torque_on(
    u2d2: VirtualU2D2,
) -> None:
    """audit18_servos 6: Max Torque 50 (so Torque Limit 50 from power-up) ran with exit 0 and
    no word, where `config check` refuses that value as too weak to move a joint."""
    victim = ROBOT.all_servo_ids()[2]
    u2d2.servos[victim].write_memory(
        CONTROL_TABLE["torque_limit"].address, (50).to_bytes(2, "little")
    )
    with DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus:
        with pytest.raises(ConfigError, match=f"servo {victim} at 50 of 1023 is too weak"):
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
        assert not any(torque_states(bus).values())


def test_a_voltage_alarm_before_the_start_names_the_servos_own_limits(u2d2: VirtualU2D2) -> None:
    """audit18_servos 3: a min_voltage_limit above the supply raised the alarm, and the fix
    said "check the supply ... and the voltage limits" without giving either."""
    victim = ROBOT.all_servo_ids()[1]
    u2d2.servos[victim].write_memory(CONTROL_TABLE["min_voltage_limit"].address, bytes([130]))
    with (
        DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus,
        pytest.raises(ServoAlarm) as caught,
    ):
        TrialRunner(bus, plan(cycles=0.1), Collector()).run()
    assert not any(s.memory[CONTROL_TABLE["torque_enable"].address] for s in u2d2.servos.values())
    fix = caught.value.fix
    assert "against its limits 13.0..14.0 V" in fix and "firmware apply" in fix, fix


def test_servos_that_all_answer_ping_only_are_named_as_such_not_as_silent() -> None:
    """Status Return Level 0 on every servo: each answers PING, so 'no servo answers' (power,
    cable, baud) would send the user the wrong way; the refusal names firmware apply."""
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        for servo_id in ROBOT.all_servo_ids():
            with contextlib.suppress(BusTimeout):  # the reply to this write is already gone
                bus.write(servo_id, "status_return_level", 0)
        with pytest.raises(ConfigError) as caught:
            TrialRunner(bus, plan(cycles=0.1), Collector()).run()
    assert "Status Return Level 0" in caught.value.message
    assert "firmware apply" in caught.value.message


class GoalAtTorqueOn(AX12AServo):
    """An emulated AX-12A that remembers its goal register when torque is switched on."""

    goal_at_torque_on: int | None = None

    def write_memory(self, address: int, data: bytes) -> int:
        if address == CONTROL_TABLE["torque_enable"].address and data[:1] == b"\x01":
            self.goal_at_torque_on = self.goal_position
        return super().write_memory(address, data)


def test_a_joint_moved_by_hand_does_not_snap_back_when_torque_comes_on() -> None:
    """An AX-12A keeps its last goal: one moved while limp would jump back to it at full speed
    when torque is enabled, unless the goal is set to where it stands first."""
    servos = {
        i: GoalAtTorqueOn(i, present_position=480, goal_position=600) for i in ROBOT.all_servo_ids()
    }
    with LoopbackBus(servos=servos) as bus:
        TrialRunner(bus, plan(cycles=0.1), Collector()).run()
    goals = {i: s.goal_at_torque_on for i, s in servos.items()}
    assert all(g is not None and abs(g - 480) <= 1 for g in goals.values()), goals


def test_a_damaged_goal_write_before_torque_on_is_caught_and_sent_again() -> None:
    """The goal := present SYNC_WRITE gets no reply: damaged on the cable, every servo drops it
    unseen. Each goal is read back before torque on, so no joint snaps back."""
    from dynamixel_sdk.robotis_def import INST_SYNC_WRITE

    servos = {
        i: GoalAtTorqueOn(i, present_position=480, goal_position=600) for i in ROBOT.all_servo_ids()
    }
    faults = FaultInjector()
    with (
        VirtualU2D2(servos=servos, faults=faults) as u2d2,
        DynamixelBus(u2d2.port_path, latency_timer_ms=LATENCY_MS) as bus,
    ):
        faults.damage_instructions(count=1, instruction=INST_SYNC_WRITE)
        result = TrialRunner(bus, plan(cycles=0.1), Collector()).run()
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    goals = {i: s.goal_at_torque_on for i, s in servos.items()}
    assert all(g is not None and abs(g - 480) <= 1 for g in goals.values()), goals


def test_force_never_runs_without_a_servo() -> None:
    present = ROBOT.all_servo_ids()[:-1]
    with LoopbackBus(ids=present) as bus:
        with pytest.raises(ConfigError) as caught:
            TrialRunner(bus, plan(cycles=0.1, force=True), Collector()).run()
        assert not any(bus.read(i, "torque_enable") for i in present)
    assert "never without a servo" in str(caught.value)


class StopDuringPing(LoopbackBus):
    """A loopback bus whose first PING is answered while Ctrl-C arrives (the handler's call)."""

    runner: TrialRunner | None = None

    def ping(self, servo_id: int):  # type: ignore[no-untyped-def]
        if self.runner is not None:
            self.runner.request_stop("SIGINT")
            self.runner = None
        return super().ping(servo_id)


def test_a_stop_asked_during_the_checks_never_switches_torque_on() -> None:
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids()}
    moved = ROBOT.modules[1].retract.servo_id
    servos[moved] = AX12AServo(moved, present_position=600)  # the ramp in would move it
    bus = StopDuringPing(servos=servos)
    sink = Collector()
    torque_writes: list[int] = []
    real_set_torque = bus.set_torque
    bus.set_torque = lambda ids, on: (torque_writes.append(on), real_set_torque(ids, on))[1]  # type: ignore[method-assign]
    runner = TrialRunner(bus, plan(cycles=1.0), sink)
    bus.runner = runner
    with bus:
        with pytest.raises(StartInterrupted) as caught:
            runner.run()
        torque = torque_states(bus)
    assert caught.value.exit_code is ExitCode.INTERRUPTED
    assert "SIGINT during the checks" in str(caught.value) and "nothing moved" in str(caught.value)
    assert not runner.started and not sink.events("start") and not sink.of("cmd")
    assert torque_writes == [] and not any(torque.values())
    assert servos[moved].present_position == 600


class StopDuringHold(LoopbackBus):
    """A loopback bus on which the user's Ctrl-C arrives as the start's goal hold is written."""

    runner: TrialRunner | None = None

    def write_goals(self, ids, ticks, speeds=None):  # type: ignore[no-untyped-def]
        result = super().write_goals(ids, ticks, speeds)
        if self.runner is not None:
            self.runner.request_stop("SIGINT")
            self.runner = None
        return result


class FailsAtStart(Collector):
    """A trial sink that can no longer deliver when the trial's start event comes."""

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        if kind == "event" and json.loads(payload)["kind"] == "start":
            raise SidecarGone("the recording process died", "see its message")
        super().__call__(kind, payload, t_ns)


@pytest.mark.parametrize("fault", ["ctrl-c in the hold", "sink gone at start"])
def test_a_start_that_fails_after_the_goal_hold_leaves_every_servo_limp(fault: str) -> None:
    """The hold writes each servo's present angle as its goal, and a goal write switches an
    AX-12A's torque on: a Ctrl-C then, or a sink failing at the start event, left all 12
    servos stiff while the message said nothing was switched on (audit22_torque 3)."""
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids()}
    bus = StopDuringHold(servos=servos)
    sink = FailsAtStart() if fault == "sink gone at start" else Collector()
    runner = TrialRunner(bus, plan(cycles=1.0), sink)
    if fault == "ctrl-c in the hold":
        bus.runner = runner
    with bus:
        with pytest.raises((StartInterrupted, SidecarGone)) as caught:
            runner.run()
        torque = torque_states(bus)
    assert not any(torque.values()), torque
    assert not sink.of("cmd")
    if fault == "ctrl-c in the hold":  # not "nothing was switched on": the hold switched them
        assert caught.value.message.endswith(
            "nothing moved, and every servo was switched off again"
        )


class FailsMidGait(LoopbackBus):
    """A loopback bus on which one gait tick's SYNC_WRITE meets a bug of ours (not a bus fault)."""

    writes = 0

    def write_goals(self, ids, ticks, speeds=None):  # type: ignore[no-untyped-def]
        self.writes += 1
        if self.writes == 60:
            raise ZeroDivisionError("a bug in the loop")
        return super().write_goals(ids, ticks, speeds)


def test_an_unexpected_error_mid_gait_still_ramps_to_rest_and_switches_torque_off() -> None:
    sink = Collector()
    bus = FailsMidGait(ids=ROBOT.all_servo_ids())
    with bus:
        with pytest.raises(ZeroDivisionError) as caught:
            TrialRunner(bus, plan(cycles=2.0), sink).run()
        torque = torque_states(bus)
    assert not any(torque.values())
    # The traceback the user sees ends with the state of the robot.
    assert caught.value.__notes__ == [
        "robotctl: the robot was ramped to rest and its torque switched off"
    ]
    modes = [c["mode"] for c in sink.of("cmd")]
    assert "gait" in modes and modes[-1] == "ramp_out"
    np.testing.assert_allclose(sink.of("cmd")[-1]["goal_rad"], 0.0, atol=1e-9)
    stop = sink.events("stop")[-1]
    assert stop["detail"]["exit_code"] == int(ExitCode.INTERNAL)
    assert "ZeroDivisionError" in stop["reason"] and stop["detail"]["torque_off"]


class StopEventUndeliverable(Collector):
    """A recording process that died after the ramp to rest: the stop event cannot go out."""

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        if kind == "event" and b'"kind":"stop"' in payload:
            raise SidecarGone("the telemetry/recording process ended", "see its error above")
        super().__call__(kind, payload, t_ns)


def test_a_stop_event_that_cannot_be_delivered_still_returns_the_result() -> None:
    """The summary (with any torque warning) reaches the user though the last event did not;
    that the recording is unfinished is the recording process's to report."""
    sink = StopEventUndeliverable()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        result = TrialRunner(bus, plan(cycles=0.3), sink).run()
        torque = torque_states(bus)
    assert result.exit_code is ExitCode.OK and result.reason == "completed", result.reason
    assert not any(torque.values()) and sink.of("cmd")[-1]["mode"] == "ramp_out"
    assert not sink.events("stop")


class CmdSinkBreaksFor(Collector):
    """A sink with a bug from the 60th `cmd` on: every later command fails (as a broken
    encoder or display would), the ramp out's too."""

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        if kind == "cmd" and len(self.of("cmd")) >= 60:
            raise TypeError("a bug that fires on every command")
        super().__call__(kind, payload, t_ns)


def test_an_error_that_fires_again_in_the_ramp_out_still_switches_torque_off() -> None:
    sink = CmdSinkBreaksFor()
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        with pytest.raises(TypeError):
            TrialRunner(bus, plan(cycles=2.0), sink).run()
        torque = torque_states(bus)
    assert not any(torque.values()), torque
    faults = [e["reason"] for e in sink.events("fault")]
    assert any("during ramp to rest: internal error: TypeError" in r for r in faults), faults
    assert sink.events("stop")[-1]["detail"]["torque_off"]


class StopsAtTheStartEvent(Collector):
    """Ctrl-C landing after the pre-start check, as the start event goes out."""

    runner: TrialRunner | None = None

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        super().__call__(kind, payload, t_ns)
        if self.runner is not None and self.events("start"):
            self.runner.request_stop("SIGINT")
            self.runner = None


def test_a_stop_as_torque_comes_on_switches_it_off_where_the_robot_stands() -> None:
    """Past the check a stop can still land before torque is on (signal handlers run between
    any two bytecodes): nothing has moved, so the safe stop switches off without a ramp."""
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids()}
    moved = ROBOT.modules[1].retract.servo_id
    servos[moved] = AX12AServo(moved, present_position=600)
    sink = StopsAtTheStartEvent()
    with LoopbackBus(servos=servos) as bus:
        runner = TrialRunner(bus, plan(cycles=1.0), sink)
        sink.runner = runner
        result = runner.run()
        torque = torque_states(bus)
    assert result.reason == "SIGINT" and not any(torque.values())
    assert not sink.of("cmd"), [c["mode"] for c in sink.of("cmd")]
    assert abs(servos[moved].present_position - 600) <= 1


class StallsOneWrite(LoopbackBus):
    """A loopback bus whose 40th SYNC_WRITE takes 45 ms, as a host stall would: at 100 Hz the
    scheduler skips the slots it overran."""

    writes = 0

    def write_goals(self, ids, ticks, speeds=None):  # type: ignore[no-untyped-def]
        self.writes += 1
        if self.writes == 40:
            time.sleep(0.045)
        return super().write_goals(ids, ticks, speeds)


def test_a_state_after_skipped_slots_carries_its_slots_tick() -> None:
    """Each state is the readback of the slot whose cmd went just before it, and says that
    slot's tick. It said the count of ticks run, which falls behind at every skipped slot: after
    a stall every state was one or more ticks behind its cmd (CI, session 18)."""
    sink = Collector()
    bus = StallsOneWrite(ids=ROBOT.all_servo_ids())
    with bus:
        result = TrialRunner(bus, plan(cycles=1.0), sink).run()
    assert result.stats.skipped > 0, "the stall should have skipped slots"
    last_cmd: dict = {}
    pairs = []
    for kind, message in sink.messages:
        if kind == "cmd":
            last_cmd = message
        elif kind == "state" and last_cmd:
            pairs.append((last_cmd["tick"], message["tick"]))
    assert pairs and all(cmd == state for cmd, state in pairs), [p for p in pairs if p[0] != p[1]]
