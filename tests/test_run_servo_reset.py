"""A servo that resets mid-trial (a moment without power) is seen and stops the trial (review23c 2).

An intermittent power pin or a supply dip resets an AX-12A: it goes limp and boots with Torque
Enable 0 and its RAM at the power-on values, Torque Limit reloaded from Max Torque. Its reads
fail for a moment, fewer than the 5 over 0.1 s that stop a trial; the next SYNC_WRITE sets a goal
far from where it stands and switches its torque on (an AX-12A's goal write does, `AX12AServo`
too), and it jumps there at full speed. The start therefore sets every Torque Limit one below Max
Torque, and the readback (which reads Torque Limit with the state block) stops on a servo whose
Torque Limit is back at Max Torque (a reset) or 0 with no alarm bit (an alarm shutdown), and the
ramp to rest starts that servo from where it stands.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from robot_ctl.config import default_robot_path, load_robot
from robot_ctl.config.firmware import load_firmware
from robot_ctl.control.trial import TrialPlan, TrialRunner
from robot_ctl.errors import ExitCode
from robot_ctl.gait import parse_gait
from robot_ctl.hal.control_table import CONTROL_TABLE
from robot_ctl.hal.dynamixel_bus import DynamixelBus
from robot_ctl.provisioning import diff
from sim_backend.loopback import LoopbackBus
from sim_backend.servo_model import AX12AServo
from sim_backend.virtual_u2d2 import VirtualU2D2

ROBOT = load_robot(default_robot_path(4))
VICTIM = ROBOT.modules[1].body.servo_id  # type: ignore[union-attr]
TORQUE_LIMIT = CONTROL_TABLE["torque_limit"].address


class Messages:
    """A trial sink that keeps every message, decoded; `on_cmd` sees each command first."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, dict]] = []

    def __call__(self, kind: str, payload: bytes, t_ns: int) -> None:
        message = json.loads(payload)
        self.messages.append((kind, message))
        if kind == "cmd":
            self.on_cmd(message)

    def on_cmd(self, cmd: dict) -> None:
        """Called with each decoded `cmd` message (nothing by default)."""

    def of(self, kind: str) -> list[dict]:
        return [m for k, m in self.messages if k == kind]

    def victim_goals(self, mode: str) -> list[int]:
        cmds = [c for c in self.of("cmd") if c["mode"] == mode]
        return [c["goal_ticks"][c["ids"].index(VICTIM)] for c in cmds]


class BrownOut(LoopbackBus):
    """Servo VICTIM loses power at SYNC_WRITE `off_at` (counted from the first write once `armed`)
    and is back at `on_at` (60 ms later at 100 Hz) as a freshly booted AX-12A with the same
    EEPROM, standing where it stopped."""

    armed = True
    off_at, on_at = 150, 156
    writes = 0
    stood_at: int | None = None
    goal_at_return: int | None = None

    def write_goals(
        self, ids: Sequence[int], ticks: Sequence[int], speeds: Sequence[int] | None = None
    ) -> None:
        self.writes += self.armed
        old = self.servos[VICTIM]
        if self.writes == self.off_at:
            self.server.servos.remove(old)
            self.server.refresh_ids()
        if self.writes == self.on_at:
            eeprom = {
                name: int.from_bytes(old.memory[it.address : it.address + it.size], "little")
                for name, it in CONTROL_TABLE.items()
                if it.address < 24 and it.access == "RW"
            }
            fresh = AX12AServo(VICTIM, present_position=old.present_position, **eeprom)
            self.servos[VICTIM] = fresh
            self.server.servos.append(fresh)
            self.server.refresh_ids()
            self.stood_at = fresh.present_position
            self.goal_at_return = int(ticks[list(ids).index(VICTIM)])
        super().write_goals(ids, ticks, speeds)


def _plan(cycles: float, gait: str = "body60") -> TrialPlan:
    return TrialPlan(
        robot=ROBOT,
        gait=parse_gait(gait),
        hz=100.0,
        freq_hz=1.0,
        cycles=cycles,
        ramp_speed_rad_s=3.0,
        overrun_limit=1000,
    )


def _servos(**settings: int) -> dict[int, AX12AServo]:
    return {i: AX12AServo(i, **settings) for i in ROBOT.all_servo_ids()}


def test_a_servo_that_reset_mid_gait_stops_the_trial_naming_it_and_ramps_from_where_it_stands() -> (
    None
):
    sink = Messages()
    bus = BrownOut(servos=_servos())
    with bus:
        result = TrialRunner(bus, _plan(cycles=1.3), sink).run()
    assert bus.stood_at is not None and bus.goal_at_return is not None
    jump = abs(bus.goal_at_return - bus.stood_at)
    assert jump > 20, f"the scenario needs a goal away from where the servo stands ({jump} ticks)"
    faults = [e for e in sink.of("event") if e["kind"] == "fault"]
    assert result.exit_code is ExitCode.BUS, result.summary_lines()
    assert faults and f"servo {VICTIM} (module 2 body) reset mid-trial" in faults[0]["reason"]
    assert result.fix is not None and "power and cabling" in result.fix, result.fix
    # The ramp to rest takes that servo on from where it was read standing, not from its last
    # goal, which it never reached (the goal write switched it on: it would jump there).
    read_at = faults[0]["detail"]["position_ticks"]
    gait_goal = sink.victim_goals("gait")[-1]
    first = sink.victim_goals("ramp_out")[0]
    assert abs(first - read_at) <= 2 and abs(gait_goal - read_at) > 10, (first, read_at, gait_goal)
    assert sink.victim_goals("ramp_out")[-1] == ROBOT.joint_by_id(VICTIM)[2].zero_offset_ticks
    assert not any(s.memory[24] for s in bus.servos.values()), "torque must be off"


class BrownOutInRampOut(BrownOut):
    """`BrownOut` counted from the first SYNC_WRITE of the ramp to rest."""

    armed = False
    off_at, on_at = 20, 26


def test_a_servo_that_resets_on_the_way_to_rest_is_the_trials_exit_code_and_ramps_again() -> None:
    bus = BrownOutInRampOut(servos=_servos())

    class Arming(Messages):
        def on_cmd(self, cmd: dict) -> None:
            bus.armed = bus.armed or cmd["mode"] == "ramp_out"

    sink = Arming()
    with bus:
        result = TrialRunner(bus, _plan(cycles=0.25), sink).run()
    assert bus.stood_at is not None and bus.goal_at_return is not None
    assert abs(bus.goal_at_return - bus.stood_at) > 10, "the scenario needs the ramp to move on"
    summary = "\n".join(result.summary_lines())
    assert result.exit_code is ExitCode.BUS, summary
    assert "completed, then during ramp to rest: servo" in result.reason, summary
    assert "reset mid-trial" in result.reason and "power and cabling" in summary, summary
    fault = next(e for e in sink.of("event") if e["kind"] == "fault")
    read_at = fault["detail"]["position_ticks"]
    ramp = sink.victim_goals("ramp_out")
    # Once it is seen, the ramp starts again: its next goal is where it stands.
    back = bus.on_at  # ramp[0] went out before the sink armed the count
    after = next(k for k, goal in enumerate(ramp) if k > back and abs(goal - read_at) <= 2)
    assert after == back + 1, (after, ramp[back - 1 : after + 2], read_at)
    assert all(abs(b - a) <= 12 for a, b in zip(ramp[after:], ramp[after + 1 :], strict=False))
    assert ramp[-1] == ROBOT.joint_by_id(VICTIM)[2].zero_offset_ticks


def test_a_torque_limit_of_0_without_an_alarm_bit_stops_the_trial_as_an_alarm() -> None:
    """An alarm shutdown leaves Torque Limit 0: the servo stays limp, whether or not its alarm
    bit still shows when it is read."""
    servos = _servos()

    class ShutsDown(Messages):
        def on_cmd(self, cmd: dict) -> None:
            if cmd["mode"] == "gait" and cmd["tick"] == 40:
                servos[VICTIM].write_memory(TORQUE_LIMIT, bytes(2))

    sink = ShutsDown()
    with LoopbackBus(servos=servos) as bus:
        result = TrialRunner(bus, _plan(cycles=1.0), sink).run()
    assert servos[VICTIM].error_byte == 0, "the scenario needs no alarm bit"
    assert result.exit_code is ExitCode.ALARM, result.summary_lines()
    assert f"servo {VICTIM} (module 2 body) shut down" in result.reason, result.reason
    assert result.fix is not None and "power-cycle" in result.fix
    alarms = [e for e in sink.of("event") if e["kind"] == "alarm"]
    assert alarms and f"servo {VICTIM}" in alarms[0]["reason"]


def test_the_start_sets_torque_limit_one_below_max_torque_and_a_second_run_accepts_it() -> None:
    """Max Torque 100 (the lowest `firmware apply` accepts): the marker is 99, which the next
    run's check for a Torque Limit too weak to move a joint must take for the 100 it stands for,
    and which `firmware diff` must not take for a setting that differs."""
    servos = _servos(max_torque=100)
    with LoopbackBus(servos=servos) as bus:
        first = TrialRunner(bus, _plan(cycles=0.1, gait="body20"), Messages()).run()
        limits = {i: bus.read(i, "torque_limit") for i in servos}
        second = TrialRunner(bus, _plan(cycles=0.1, gait="body20"), Messages()).run()
        again = {i: bus.read(i, "torque_limit") for i in servos}
        differences = diff(bus, ROBOT, load_firmware())
    assert first.exit_code is ExitCode.OK, first.summary_lines()
    assert set(limits.values()) == {99}, limits
    assert second.exit_code is ExitCode.OK, second.summary_lines()
    assert again == limits
    # Torque Limit is run-time state, not a setting: `robotctl firmware diff` never lists it.
    assert {d.item for d in differences} >= {"max_torque"}
    assert "torque_limit" not in {d.item for d in differences}


def test_the_real_driver_reads_torque_limit_with_the_state_block() -> None:
    servos = {2: AX12AServo(2, present_position=300), 3: AX12AServo(3, present_position=700)}
    servos[3].write_memory(TORQUE_LIMIT, (611).to_bytes(2, "little"))
    with (
        VirtualU2D2(servos=servos) as dev,
        DynamixelBus(dev.port_path, latency_timer_ms=10.0) as bus,
    ):
        states = bus.read_states([2, 3]).states
    assert states[2].torque_limit == 1023 and states[3].torque_limit == 611
    assert states[2].position_ticks == 300 and states[3].position_ticks == 700
    assert states[2].voltage_v == states[3].voltage_v == 11.2 and not states[3].moving
