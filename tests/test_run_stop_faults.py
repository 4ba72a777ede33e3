"""What the end of a trial says when the safe stop itself met trouble (review23c 3, 4).

README: "A trial that had ended normally but met a fault on the way to rest ... exits with that
fault's code, not 0". An alarm on the ramp to rest was only an event and an `alarm:` line, the
trial "completed (exit 0)", though the servo had shut itself down and the next run refuses it.
And where the ramp to rest was given up (a bug firing again in it, a bus that went) or skipped
(a second Ctrl-C), torque went off where the robot stood, while the traceback's note said "the
robot was ramped to rest" and the summary said nothing of where it was left.
"""

from __future__ import annotations

import json

import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from sim_backend.loopback import LoopbackBus
from sim_backend.servo_model import AX12AServo

ROBOT = load_robot(default_robot_path(4))
VICTIM = ROBOT.all_servo_ids()[3]
LEFT_WHERE_IT_STOOD = "torque was switched off where the robot stood"


def _plan(gait: str = "body30", cycles: float = 0.3) -> TrialPlan:
    return TrialPlan(
        robot=ROBOT,
        gait=parse_gait(gait),
        hz=100.0,
        freq_hz=1.0,
        cycles=cycles,
        ramp_speed_rad_s=3.0,
        overrun_limit=1000,
    )


def _servos() -> dict[int, AX12AServo]:
    return {i: AX12AServo(i) for i in ROBOT.all_servo_ids()}


def _off_rest(servos: dict[int, AX12AServo]) -> int:
    """Ticks of the servo farthest from its joint's rest (zero) position, by its last goal."""
    return max(
        abs(s.goal_position - ROBOT.joint_by_id(i)[2].zero_offset_ticks) for i, s in servos.items()
    )


def test_an_overload_on_the_ramp_to_rest_of_a_completed_trial_is_its_exit_code() -> None:
    servos = _servos()
    events: list[dict] = []

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        if kind == "event":
            events.append(json.loads(payload))
        elif kind == "cmd" and b'"mode":"ramp_out"' in payload and not servos[VICTIM].error_byte:
            servos[VICTIM].inject_overload()  # the joint jams on the way to rest

    with LoopbackBus(servos=servos) as bus:
        result = TrialRunner(bus, _plan(), sink).run()
    alarms = [e for e in events if e["kind"] == "alarm"]
    assert alarms and f"servo {VICTIM}" in alarms[0]["reason"], events  # it was seen
    summary = "\n".join(result.summary_lines())
    assert result.exit_code is ExitCode.ALARM, summary
    assert result.reason.startswith(f"completed, then during ramp to rest: servo {VICTIM}"), summary
    assert "power-cycle" in summary, summary
    assert events[-1]["kind"] == "stop" and events[-1]["detail"]["exit_code"] == ExitCode.ALARM


class CmdSinkBreaksFor:
    """A sink with a bug from the 60th `cmd` on (a broken encoder or display would do this)."""

    def __init__(self) -> None:
        self.cmds = 0

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        json.loads(payload)
        if kind == "cmd":
            self.cmds += 1
            if self.cmds >= 60:
                raise TypeError("a bug that fires on every command")


def test_the_note_of_a_bug_that_also_broke_the_ramp_says_where_the_robot_was_left() -> None:
    servos = _servos()
    with LoopbackBus(servos=servos) as bus, pytest.raises(TypeError) as caught:
        TrialRunner(bus, _plan("body60", cycles=2.0), CmdSinkBreaksFor()).run()
    assert not any(s.memory[24] for s in servos.values()), "torque must be off"
    worst = _off_rest(servos)
    assert worst > 10, f"the scenario needs the ramp given up away from rest ({worst} ticks)"
    notes = getattr(caught.value, "__notes__", [])
    assert notes == [f"robotctl: the ramp to rest failed too: {LEFT_WHERE_IT_STOOD}"], notes


def test_a_fault_stop_whose_ramp_to_rest_also_fails_says_where_the_robot_was_left() -> None:
    """A servo alarm stops the gait; the U2D2 is unplugged as the ramp to rest starts."""
    servos = _servos()
    bus = LoopbackBus(servos=servos)

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        message = json.loads(payload)
        if kind == "cmd" and message["mode"] == "gait" and message["tick"] == 20:
            servos[VICTIM].inject_overload()
        if kind == "cmd" and message["mode"] == "ramp_out":
            bus.faults.unplug()

    with bus:
        result = TrialRunner(bus, _plan(cycles=1.0), sink).run()
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    assert result.reason.startswith(f"servo {VICTIM} reports alarm: overload"), result.reason
    assert result.reason.endswith(
        "; the ramp to rest failed too: the robot was left where it stood"
    ), result.reason
    assert result.torque_warning is not None and "switch the robot's servo power off" in (
        result.torque_warning
    )


def test_a_ramp_to_rest_skipped_by_a_second_ctrl_c_says_where_the_robot_was_left() -> None:
    """Two Ctrl-C in the gait: the first stops it, the second skips the ramp to rest."""
    servos = _servos()
    runner: TrialRunner

    def sink(kind: str, payload: bytes, t_ns: int) -> None:
        message = json.loads(payload)
        if kind == "cmd" and message["mode"] == "gait" and message["tick"] == 25:
            runner.request_stop("SIGINT")
            runner.request_stop("SIGINT")

    with LoopbackBus(servos=servos) as bus:
        runner = TrialRunner(bus, _plan("body60", cycles=1.0), sink)
        result = runner.run()
    assert not any(s.memory[24] for s in servos.values()), "torque must be off"
    assert _off_rest(servos) > 10, "the scenario needs the robot away from rest"
    assert result.exit_code is ExitCode.OK, result.summary_lines()
    assert result.summary_lines()[0] == (
        "stopped: SIGINT; the ramp to rest was skipped at the second SIGINT: "
        f"{LEFT_WHERE_IT_STOOD} (exit 0)"
    )
