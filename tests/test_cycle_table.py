"""The cycle table: looked-up commands are the ones the loop would compute, slew rules intact."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.control.cycle_table import MAX_ROWS, build_cycle_table, period_ticks
from robot_ctl.control.jointmap import JointMap
from robot_ctl.control.safety import SlewLimiter
from robot_ctl.control.scheduler import FixedRateScheduler
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.errors import ExitCode
from robot_ctl.gait import GaitGenerator, parse_gait
from sim_backend.loopback import LoopbackBus

ROBOT = load_robot(default_robot_path(6))


@pytest.mark.parametrize(
    ("hz", "freq", "rows"),
    [(200.0, 0.5, 400), (1000.0, 0.3, 10_000), (200.0, 0.7, 2000), (33.0, 0.25, 132)],
)
def test_commands_repeat_after_p_ticks_of_hz_over_freq(hz, freq, rows) -> None:
    assert period_ticks(hz, freq) == rows


def test_no_table_when_the_commands_do_not_repeat_soon() -> None:
    assert period_ticks(1000.0, 0.123457) is None  # 1000/0.123457 needs > MAX_ROWS ticks
    assert period_ticks(997.0, 0.1) == 9970 <= MAX_ROWS


@pytest.mark.parametrize("gait", ["body60", "leg30", "hybrid45_15"])
def test_rows_equal_the_per_tick_computation_over_several_cycles(gait) -> None:
    """From the table's steady state, the loop's own computation (gait → joint map → slew
    limit) reproduces every row over three periods; the lift joints are ramped at each step."""
    generator = GaitGenerator(parse_gait(gait), ROBOT.n_modules)
    jointmap = JointMap(ROBOT)
    slew = SlewLimiter.for_robot(ROBOT)
    hz, freq = 200.0, 0.7
    table = build_cycle_table(generator, jointmap, slew, hz, freq)
    assert table is not None and table.period_ticks == 2000
    previous = table.pose_rad[-1]
    limited = 0
    for index in range(3 * 2000):
        targets = generator.at(2 * math.pi * freq * (index % 2000) / hz)  # as TrialRunner
        wanted = jointmap.to_radians(targets)
        before = slew.limited_ticks
        previous = slew.limit(previous, wanted, 1.0 / hz)
        limited += slew.limited_ticks - before
        row = table.row(index)
        np.testing.assert_allclose(table.pose_rad[row], previous, rtol=0, atol=1e-12)
        assert table.goal_ticks[row] == jointmap.to_ticks(previous).tolist()
        if index % 97 == 0:
            arrays = json.loads("{" + table.arrays_text[row] + "}")
            assert arrays["contact_l"] == targets.contact_l.astype(int).tolist()
            assert arrays["goal_rad"] == pytest.approx(previous.tolist(), abs=5e-7)
    assert limited > 0  # the table is not just the raw targets: the limiter acts in it


def trial(**kw: object) -> TrialPlan:
    base: dict[str, object] = {"hz": 100.0, "freq_hz": 1.0, "ramp_speed_rad_s": 3.0}
    base |= {"max_bus_failures": 50, "overrun_limit": 1000}
    base.update(kw)
    return TrialPlan(robot=ROBOT, gait=parse_gait("hybrid45_15"), **base)  # type: ignore[arg-type]


def test_a_trial_serves_its_gait_from_the_table_with_the_computed_commands() -> None:
    messages: list[dict] = []
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    with bus:
        runner = TrialRunner(bus, trial(cycles=2.0), lambda k, p, t: messages.append(json.loads(p)))
        result = runner.run()
    assert result.exit_code is ExitCode.OK
    gait = [m for m in messages if m["schema"].startswith("robotctl.cmd") and m["mode"] == "gait"]
    assert runner.table_ticks >= len(gait) // 2, (runner.table_ticks, len(gait))
    assert gait[-1]["tick"] == 200


def test_table_and_computed_commands_are_the_same_tick_by_tick() -> None:
    """Two runners from the same start pose, one with the table and one without, command the
    same goal ticks at every slot over three cycles, including a skip of 7 slots."""
    out: dict[str, list[dict]] = {"table": [], "computed": []}
    slots = [*range(150), *range(157, 300)]
    for name in out:
        bus = LoopbackBus(ids=ROBOT.all_servo_ids())
        with bus:
            runner = TrialRunner(bus, trial(), lambda k, p, t, n=name: out[n].append(json.loads(p)))
            if name == "computed":
                runner._table = None
            runner._commanded = runner.jointmap.to_radians(runner.generator.at(0.0))
            sched = FixedRateScheduler(100.0)
            for slot in slots:
                runner.gait_tick(slot, 0, sched)
            if name == "table":
                assert runner.table_ticks > 0.8 * len(slots)
    for fast, slow in zip(out["table"], out["computed"], strict=True):
        assert fast["tick"] == slow["tick"]
        assert fast["goal_ticks"] == slow["goal_ticks"]
        assert fast["goal_rad"] == pytest.approx(slow["goal_rad"], abs=2e-6)
        assert fast["contact_l"] == slow["contact_l"]


def test_after_a_skipped_tick_the_slew_limit_applies_again() -> None:
    bus = LoopbackBus(ids=ROBOT.all_servo_ids())
    sent: list[dict] = []
    with bus:
        runner = TrialRunner(bus, trial(), lambda k, p, t: sent.append(json.loads(p)))
        sched = FixedRateScheduler(100.0)
        runner._commanded = runner.jointmap.to_radians(runner.generator.at(0.0))
        for slot in range(200):
            runner.gait_tick(slot, 0, sched)
        served = runner.table_ticks
        assert served > 100
        runner.gait_tick(230, 0, sched)  # 29 slots skipped: a jump no joint may make in 10 ms
        assert runner.table_ticks == served
    before, after = np.array(sent[-2]["goal_rad"]), np.array(sent[-1]["goal_rad"])
    bound = ROBOT.safety.max_joint_speed_rad_s / 100.0
    assert np.abs(after - before).max() <= bound + 1e-6
    wanted = runner.jointmap.to_radians(runner.generator.at(2 * math.pi * 230 / 100.0))
    assert np.abs(after - wanted).max() > 0.05


@pytest.mark.parametrize(
    ("cycles", "hz", "freq", "ticks"), [(4, 50, 1.5, 134), (2, 100, 1.0, 200), (3, 200, 0.3, 2000)]
)
def test_cycles_are_rounded_up_so_that_every_cycle_is_run(cycles, hz, freq, ticks) -> None:
    """4 cycles at 1.5 Hz and 50 Hz is 133.3 ticks: once 133, which stopped at cycle 3.99 and
    left analyze one cycle short."""
    plan = trial(cycles=float(cycles), hz=float(hz), freq_hz=freq)
    assert plan.run_ticks == ticks and plan.run_ticks * freq / hz >= cycles - 1e-12
