"""A start that fails after the goal hold and then cannot switch a servo off says so (review23a 1).

The goal hold's SYNC_WRITE switches every AX-12A's torque on (the emulator does the same). When
the start then fails, `TrialRunner._limp_again` writes torque off to every servo, but swallows
the TorqueFailed of a servo that did not take it: the user is told only the bus fault (or "nothing
was switched on"), never that this servo may still hold torque, while the normal safe stop says
"torque may still be ON on servo(s) [...]" in exactly this situation.
"""

from __future__ import annotations

import json

import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import StartInterrupted, TrialPlan, TrialRunner
from robot_ctl.errors import RobotCtlError
from robot_ctl.gait import parse_gait
from sim_backend.loopback import LoopbackBus
from sim_backend.servo_model import AX12AServo

ROBOT = load_robot(default_robot_path(4))
BAD = ROBOT.all_servo_ids()[-1]  # the tail servo: its cable connector works loose
WRITE = 0x03  # Protocol 1.0 WRITE instruction


class LooseAfterHold(LoopbackBus):
    """Servo BAD takes the hold's SYNC_WRITE, then every instruction to it (or each WRITE, with
    `damaged`) arrives damaged (a connector working loose), so it does not take torque off.
    With `stop_runner`, the user's Ctrl-C also arrives as the hold is written; with `unplug`,
    the U2D2's USB cable comes out right after the hold's SYNC_WRITE instead."""

    stop_runner: TrialRunner | None = None
    damaged: int | None = None  # only instructions of this code (None: every one)
    unplug = False  # the U2D2's USB cable comes out instead

    def write_goals(self, ids, ticks, speeds=None):  # type: ignore[no-untyped-def]
        result = super().write_goals(ids, ticks, speeds)
        if self.stop_runner is not None:
            self.stop_runner.request_stop("SIGINT")
        if self.unplug:
            self.faults.unplug()
        else:
            self.faults.damage_instructions(count=1000, servo_id=BAD, instruction=self.damaged)
        return result


def _plan() -> TrialPlan:
    return TrialPlan(robot=ROBOT, gait=parse_gait("body30"), hz=100.0, freq_hz=1.0, cycles=1.0)


def _sink(kind: str, payload: bytes, t_ns: int) -> None:
    json.loads(payload)


@pytest.mark.parametrize("how", ["bus fault in the hold", "ctrl-c in the hold", "port gone"])
def test_a_servo_left_energised_by_a_failed_start_is_named(how: str) -> None:
    servos = {i: AX12AServo(i) for i in ROBOT.all_servo_ids()}
    bus = LooseAfterHold(servos=servos)
    runner = TrialRunner(bus, _plan(), _sink)
    if how == "ctrl-c in the hold":
        bus.stop_runner = runner
        bus.damaged = WRITE  # its goal reads back fine; the torque-off write never takes
    bus.unplug = how == "port gone"
    with bus, pytest.raises(RobotCtlError) as caught:
        runner.run()
    err = caught.value
    if how == "ctrl-c in the hold":
        assert isinstance(err, StartInterrupted)
    energised = [i for i, s in servos.items() if s.memory[24]]
    told = str(err) + " " + " ".join(getattr(err, "__notes__", []))
    # What the user reads must not claim the robot is limp, and must say torque may be on.
    assert "nothing was switched on" not in told, told
    if how == "port gone":  # the SYNC_WRITE reached every servo, then nothing more could be sent
        assert energised == ROBOT.all_servo_ids()
        assert "torque" in told.lower() and "power" in told.lower(), told
    else:  # the goal write switched BAD on; torque off never reached it
        assert energised == [BAD]
        assert "torque" in told.lower() and str(BAD) in told, told
