"""The monitor's joint table reads the robot config from the info's robot_yaml with
its own checks (robot_joints), which are stricter than the robot config's: `direction: -1.0`
is a valid robot config (`load_robot` takes it: `direction not in (1, -1)` is False for -1.0,
and `run` uses it), but robot_joints wants an int and returns None, so the monitor of that run
falls back to raw servo angles by id (no body/lift/retract table, no zero offsets or
directions applied) without saying why."""

from __future__ import annotations

from pathlib import Path

from robot_ctl.config import load_robot
from robot_ctl.telemetry.monitor import robot_joints

ROBOT = Path(__file__).resolve().parents[1] / "firmware_config" / "robot_n4.yaml"


def test_a_robot_config_run_accepts_gives_the_monitor_its_joints(tmp_path: Path) -> None:
    text = ROBOT.read_text(encoding="utf-8")
    old = "{servo_id:  4, zero_offset_ticks: 512, direction: 1,"
    assert old in text
    text = text.replace(old, "{servo_id:  4, zero_offset_ticks: 512, direction: -1.0,")
    path = tmp_path / "robot.yaml"
    path.write_text(text, encoding="utf-8")
    robot = load_robot(path)  # valid for run
    assert robot.modules[1].body is not None and robot.modules[1].body.direction == -1
    joints = robot_joints(text)
    assert joints is not None, "the monitor drops the joint table of a valid robot config"
    assert joints[1]["body"].direction == -1
    assert "body" not in joints[0]  # the head module has no body joint


def test_anchors_and_merge_keys_still_give_the_joint_table() -> None:
    text = ROBOT.read_text(encoding="utf-8")
    old = "  - lift:    {servo_id:  2,"
    assert old in text
    text = text.replace(old, "  - lift:    &lift {servo_id:  2,")
    lift5 = (
        "    lift:    {servo_id:  5, zero_offset_ticks: 512, direction: 1, min_ticks: 393, "
        "max_ticks: 631}"
    )
    assert lift5 in text
    text = text.replace(lift5, "    lift:    {<<: *lift, servo_id: 5}")
    joints = robot_joints(text)
    assert joints is not None
    assert joints[1]["lift"].servo_id == 5 and joints[1]["lift"].zero_offset_ticks == 512


def test_a_huge_zero_offset_in_the_info_does_not_blank_the_whole_view() -> None:
    """A damaged or foreign info whose robot_yaml has `zero_offset_ticks: 1000…0` (400 digits):
    robot_joints takes the int, the tick-to-angle conversion overflows (int too large to
    convert to float) in render, and the whole robot's view becomes "(unreadable message
    fields)": goals, loop, state and events all hidden by one joint's cell."""
    import json

    from robot_ctl import messages
    from robot_ctl.telemetry.monitor import MonitorModel

    s = 1_000_000_000
    text = ROBOT.read_text(encoding="utf-8")
    old = "{servo_id:  2, zero_offset_ticks: 512,"
    assert old in text
    text = text.replace(old, "{servo_id:  2, zero_offset_ticks: 1" + "0" * 400 + ",")
    model = MonitorModel()
    info = {"gait": "body60", "robot": "n4", "version": "x", "robot_yaml": text}
    model.on_info("robotctl/n4/info", json.dumps(info).encode())
    cmd = {"mode": "gait", "tick": 1, "phase": 0.1, "cycle": 0.0, "ids": list(range(2, 13)),
           "goal_rad": [0.1] * 11}  # fmt: skip
    model.on_sample("robotctl/n4/cmd", messages.encode("cmd", cmd), 10 * s)
    state = {"tick": 1, "servos": [{"id": 2, "position_ticks": 500}]}
    model.on_sample("robotctl/n4/state", messages.encode("state", state), 10 * s)
    lines = "\n".join(model.render(10 * s))
    assert "unreadable message fields" not in lines, lines
    assert "tick 1" in lines, lines
