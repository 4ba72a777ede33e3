"""Ctrl-C during the bus check ends the command there (review23c 5).

README: a stop "asked for during the bus checks before the start ... ends the command there (exit
130): nothing is switched on". With the servo power off, `verify_bus` pings every servo 3 times,
each waiting out a reply timeout (4.8 s on the shipped 6-module robot at `--latency-ms 16`), and
the stop request was looked at only after it: the Ctrl-C waited for the whole scan, and the
command then ended with "no servo ... answers" (exit 5) instead of the interruption (exit 130).
"""

from __future__ import annotations

import threading
import time

import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.trial import StartInterrupted, TrialPlan, TrialRunner, verify_bus
from robot_ctl.errors import ExitCode, RobotCtlError
from robot_ctl.gait import parse_gait
from robot_ctl.hal.dynamixel_bus import DynamixelBus
from sim_backend.virtual_u2d2 import VirtualU2D2

ROBOT = load_robot(default_robot_path(4))


def test_ctrl_c_during_the_bus_check_ends_the_command_there() -> None:
    plan = TrialPlan(robot=ROBOT, gait=parse_gait("body30"), hz=50.0, freq_hz=0.5, cycles=1.0)
    with (
        VirtualU2D2(ids=[]) as dev,  # the servo power is off: no servo answers
        DynamixelBus(dev.port_path, latency_timer_ms=10.0) as bus,
    ):
        runner = TrialRunner(bus, plan, lambda kind, payload, t_ns: None)
        timer = threading.Timer(0.1, runner.request_stop, args=("SIGINT",))
        t0 = time.monotonic()
        timer.start()
        with pytest.raises(RobotCtlError) as caught:
            runner.run()
        took = time.monotonic() - t0
        timer.cancel()
    err = caught.value
    assert isinstance(err, StartInterrupted) and took < 0.6, (
        f"Ctrl-C 0.1 s into the bus check: the command went on for {took:.1f} s and ended with "
        f"{type(err).__name__} (exit {int(err.exit_code)}): {err.message[:80]}"
    )
    assert err.exit_code is ExitCode.INTERRUPTED
    assert "nothing was switched on and nothing moved" in err.message, err.message


def test_verify_bus_pings_no_servo_once_stopped() -> None:
    asked: list[int] = []

    class Counting(DynamixelBus):
        def ping(self, servo_id: int):  # type: ignore[no-untyped-def]
            asked.append(servo_id)
            return super().ping(servo_id)

    with (
        VirtualU2D2(ids=ROBOT.all_servo_ids()) as dev,
        Counting(dev.port_path, latency_timer_ms=10.0) as bus,
    ):
        check = verify_bus(bus, ROBOT, stopped=lambda: len(asked) >= 2)
    assert asked == ROBOT.all_servo_ids()[:2] and not check.missing
