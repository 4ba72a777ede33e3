"""The monitor's view logic: JSON lines, per-robot state, rendering."""

from __future__ import annotations

import json
import math

from robot_ctl import messages
from robot_ctl.telemetry.monitor import MonitorModel, alive_json_line, json_line

S = 1_000_000_000


def test_json_line_keeps_the_payload_byte_for_byte() -> None:
    payload = messages.encode("cmd", {"tick": 3, "phase": 0.25, "goal_rad": [0.1, -0.2]})
    line = json_line("robotctl/n8/cmd", payload)
    assert payload.decode() in line
    assert json.loads(line) == {"key": "robotctl/n8/cmd", "payload": json.loads(payload)}
    assert "\n" not in line


def test_json_line_reports_non_json_payloads_as_valid_json() -> None:
    for bad in (b"\xff\xfe", b"not json", b"[1,2]"):
        line = json.loads(json_line("robotctl/n8/cmd", bad))
        assert line["key"] == "robotctl/n8/cmd" and "not a JSON object" in line["error"]
    assert json.loads(alive_json_line("robotctl/n8/alive", False)) == {
        "key": "robotctl/n8/alive",
        "alive": False,
    }


def feed_run(model: MonitorModel, robot: str = "n8", hz: int = 200) -> int:
    """One second of a robot's telemetry; returns the receive time of the last message."""
    t = 10 * S
    model.on_alive(f"robotctl/{robot}/alive", True)
    model.on_info(f"robotctl/{robot}/info", b'{"gait":"body60","robot":"n8","version":"0.1.0"}')
    model.on_sample(
        f"robotctl/{robot}/event", messages.encode("event", {"kind": "start", "reason": "run"}), t
    )
    for tick in range(hz):
        t += S // hz
        body = {
            "mode": "gait",
            "tick": tick,
            "phase": 0.5,
            "cycle": 1.25,
            "goal_rad": [math.radians(10.0), 0.0],
        }
        model.on_sample(f"robotctl/{robot}/cmd", messages.encode("cmd", body), t)
    loop = {
        "ticks": hz,
        "hz": float(hz),
        "rate_hz": 199.9,
        "lateness_p50_us": 4.0,
        "lateness_p99_us": 42.0,
        "lateness_max_us": 90.0,
        "overruns": 3,
        "skipped_ticks": 5,
        "bus_failures": 1,
    }
    model.on_sample(f"robotctl/{robot}/loop", messages.encode("loop", loop), t)
    state = {
        "tick": hz,
        "servos": [
            {"id": 1, "position_ticks": 495, "voltage_v": 11.8, "temperature_c": 38},  # -4.99°
            {"id": 2, "position_ticks": 512, "voltage_v": 12.1, "temperature_c": 41},
        ],
        "failed": [{"id": 7, "error": "timeout"}],
    }
    model.on_sample(f"robotctl/{robot}/state", messages.encode("state", state), t)
    alarm = {"kind": "alarm", "reason": "servo 4 overload", "detail": {"id": 4}}
    model.on_sample(f"robotctl/{robot}/event", messages.encode("event", alarm), t)
    return t


def test_view_shows_rate_lateness_overruns_commands_state_and_faults() -> None:
    model = MonitorModel()
    t = feed_run(model)
    view = model.robots["n8"]
    assert view.cmd_rate_hz(t) == 200.0
    assert view.faults == 1
    text = "\n".join(model.render(t))
    assert "robot n8  ALIVE" in text and "gait body60" in text
    assert "cmd   gait  rx  200.0 Hz" in text and "tick 199" in text  # ramps show their mode
    assert "+10.0 +0.0" in text  # goal in degrees
    assert "p99 42" in text and "overruns 3" in text and "skipped 5" in text
    assert "bus failures 1" in text
    assert "1:-5.0" in text and "11.8–12.1 V" in text and "failed ids [7]" in text
    assert "alarm: servo 4 overload" in text and "faults 1" in text
    assert "ALIVE cmd 200 Hz lateness p99 42 µs overruns 3 faults 1" in model.status_line(t)


def test_robot_going_away_and_stale_data_are_shown() -> None:
    model = MonitorModel()
    t = feed_run(model)
    model.on_alive("robotctl/n8/alive", False)
    later = t + 5 * S
    text = "\n".join(model.render(later))
    assert "GONE" in text and "no data for 5 s" in text
    assert model.robots["n8"].cmd_rate_hz(later) == 0.0


def test_robot_filter_ignores_other_robots_and_foreign_keys() -> None:
    model = MonitorModel("n8")
    assert model.on_sample("robotctl/n4/cmd", b"{}", 0) is None
    assert model.on_sample("elsewhere/n8/cmd", b"{}", 0) is None
    assert model.on_alive("robotctl/n4/alive", True) is None
    assert model.robots == {}
    assert "waiting for robot 'n8'" in model.render(0)[0]


def test_garbage_messages_are_counted_not_fatal() -> None:
    model = MonitorModel()
    assert model.on_sample("robotctl/n8/cmd", b"\x00garbage", S) == "n8"
    weird = b'{"schema":"robotctl.loop/1","overruns":"many","hz":null}'
    model.on_sample("robotctl/n8/loop", weird, S)
    text = "\n".join(model.render(S))
    assert "1 message(s) were not JSON objects" in text
    assert "overruns -" in text


def strict_json(line: str) -> object:
    def refuse(constant: str) -> None:
        raise AssertionError(f"{constant} is not JSON")

    return json.loads(line, parse_constant=refuse)


def test_json_line_is_strict_json_for_nan_and_infinity() -> None:
    foreign = b'{"x": NaN, "y": [Infinity, -Infinity], "z": 1e999, "w": 1.5, "s": "NaN"}'
    line = json_line("robotctl/n8/state", foreign)
    assert strict_json(line) == {
        "key": "robotctl/n8/state",
        "payload": {"x": None, "y": [None, None], "z": None, "w": 1.5, "s": "NaN"},
    }
    multi_line = json_line("robotctl/n8/state", b'{"a":\n  1}')
    assert "\n" not in multi_line and strict_json(multi_line)["payload"] == {"a": 1}


def test_deeply_nested_payload_is_counted_not_fatal() -> None:
    bomb = b"[" * 100_000
    assert "not a JSON object" in json.loads(json_line("robotctl/n8/cmd", bomb))["error"]
    model = MonitorModel()
    assert model.on_sample("robotctl/n8/cmd", bomb, S) == "n8"
    assert model.robots["n8"].bad_messages == 1
    assert model.on_info("robotctl/n8/info", bomb) is None  # ignored, not raised


def test_foreign_events_with_odd_kinds_or_lone_surrogates_are_not_fatal() -> None:
    """An event `kind` that is a list or an object, and a string holding a lone surrogate
    (valid JSON escapes, but not writable as UTF-8), once ended the monitor with a traceback."""
    model = MonitorModel()
    for body in (b'{"kind":{"a":1},"reason":"x"}', b'{"kind":["event"],"reason":"x"}'):
        assert model.on_sample("robotctl/n8/event", body, S) == "n8"
    model.on_sample("robotctl/n8/event", b'{"kind":"fault","reason":"\\ud800"}', S)
    "\n".join(model.render(S)).encode("utf-8", errors="backslashreplace")
    for payload in (b'{"a":"\\ud800","b":NaN}', b'{"a":"\\ud800",\n"b":1}'):
        line = json_line("robotctl/x/cmd", payload)
        line.encode("utf-8")  # printable as UTF-8
        assert strict_json(line)["payload"]["a"] == "\ud800"  # type: ignore[index]


def test_infinite_and_nan_numbers_show_as_a_dash_and_keep_the_robot_shown() -> None:
    """`{"tick":1e400}` from any publisher once ended the monitor with an OverflowError, and a
    NaN tick blanked the real robot's whole block."""
    model = MonitorModel()
    t = feed_run(model)
    model.on_sample("robotctl/n8/cmd", b'{"tick":1e400,"cycle":NaN,"phase":0.5}', t)
    model.on_sample("robotctl/n8/loop", b'{"overruns":NaN,"rate_hz":Infinity,"hz":200}', t)
    text = "\n".join(model.render(t))
    assert "tick -" in text and "overruns -" in text and "unreadable" not in text, text
    assert "overruns -" in model.status_line(t)
    # A JSON integer beyond a double (valid JSON) ended a logging monitor's status line.
    huge = "1" + "0" * 400
    model.on_sample("robotctl/n8/loop", f'{{"lateness_p99_us":{huge},"hz":200}}'.encode(), t)
    assert "lateness p99 - µs" in model.status_line(t)
    assert "unreadable" not in "\n".join(model.render(t))


def test_control_characters_from_a_publisher_never_reach_the_terminal() -> None:
    """An event reason with OSC/CSI sequences retitled, cleared and repainted the terminal."""
    model = MonitorModel()
    t = feed_run(model)
    attack = "\x1b]0;OWNED\x07\x1b[2J\x1b[41mFAKE ALARM\u202e"
    body = {"kind": "alarm", "reason": attack, "detail": {"x": "\x1b[31m"}}
    model.on_sample("robotctl/n8/event", messages.encode("event", body), t)
    model.on_info("robotctl/n8/info", json.dumps({"gait": "\x1b[2J", "hz": 200}).encode())
    lines = [*model.render(t), model.status_line(t)]
    assert not any(ch in line for line in lines for ch in "\x1b\x07\u202e"), lines
    assert any("\\x1b]0;OWNED\\x07" in line for line in lines)


def _robot_info(robot_yaml: str) -> bytes:
    return json.dumps({"gait": "body60", "robot_yaml": robot_yaml}).encode()


def test_every_joint_of_an_eight_module_robot_is_shown_with_its_goal_and_read_back_angle() -> None:
    """The goal line showed the first 12 of the 23 servos of an 8-module robot, without ids,
    and the read-back line raw servo angles: a calibrated joint (zero offset 300, direction
    −1) read 62° off its goal while it followed it."""
    from robot_ctl.config.robot import default_robot_path

    text = default_robot_path(8).read_text(encoding="utf-8")
    text = text.replace(
        "retract: {servo_id: 24, zero_offset_ticks: 512, direction: 1,",
        "retract: {servo_id: 24, zero_offset_ticks: 300, direction: -1,",
    )
    assert "zero_offset_ticks: 300, direction: -1" in text
    model = MonitorModel()
    model.on_info("robotctl/n8/info", _robot_info(text))
    ids = [i for i in range(2, 25)]  # module 1: lift 2, retract 3; module k: body, lift, retract
    goals = [math.radians(0.5 * i) for i in ids]
    cmd = {"mode": "gait", "tick": 1, "phase": 0.1, "cycle": 0.0, "ids": ids, "goal_rad": goals}
    model.on_sample("robotctl/n8/cmd", messages.encode("cmd", cmd), 1 * S)
    follows = round(300 - math.radians(12.0) / (math.radians(300) / 1023))  # servo 24 at +12°
    servos = [{"id": 24, "position_ticks": follows}, {"id": 22, "position_ticks": 512}]
    model.on_sample("robotctl/n8/state", messages.encode("state", {"servos": servos}), 1 * S)
    lines = model.render(1 * S)
    header = next(line for line in lines if line.startswith("  joints [deg]"))
    assert header.split()[2:] == [f"m{i}" for i in range(1, 9)], lines
    rows = {
        tuple(line.split()[:2]): line.split()[2:]
        for line in lines
        if line.startswith("    ") and line.split()[0] in ("body", "lift", "retract")
    }
    assert rows[("retract", "goal")] == [f"{0.5 * i:+.1f}" for i in (3, 6, 9, 12, 15, 18, 21, 24)]
    assert rows[("body", "goal")] == ["-"] + [f"{0.5 * i:+.1f}" for i in range(4, 23, 3)]
    read = [line.split() for line in lines if line.split()[:1] == ["read"]]
    assert read[2][1:] == ["-"] * 7 + ["+12.0"], lines  # the retract row: joint angle, not servo
    assert read[0][1:] == ["-"] * 7 + ["+0.0"], lines  # servo 22: module 8's body at 512
    assert all(len(line) <= 80 for line in lines), lines


def test_a_robot_without_a_config_in_its_info_shows_every_servo_by_id() -> None:
    model = MonitorModel()
    model.on_info("robotctl/x/info", _robot_info("modules: not a list"))
    ids = list(range(1, 24))
    cmd = {"tick": 1, "ids": ids, "goal_rad": [math.radians(1.0)] * 23}
    model.on_sample("robotctl/x/cmd", messages.encode("cmd", cmd), 1 * S)
    servos = [{"id": i, "position_ticks": 512} for i in ids]
    model.on_sample("robotctl/x/state", messages.encode("state", {"servos": servos}), 1 * S)
    text = "\n".join(model.render(1 * S))
    assert "23:+1.0" in text and "23:+0.0" in text and "servo angle" in text, text
