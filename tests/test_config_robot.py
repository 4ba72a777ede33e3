"""Robot configs: the shipped robots load; every kind of bad file gives a precise ConfigError."""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from robot_ctl.config import (
    RobotConfig,
    default_robot_path,
    firmware_config_dir,
    load_robot,
)
from robot_ctl.errors import ConfigError, ExitCode
from robot_ctl.hal.units import RAD_PER_TICK


@pytest.fixture(scope="module")
def n6_data() -> dict[str, Any]:
    return yaml.safe_load(default_robot_path(6).read_text())


def write(tmp_path: Path, data: dict[str, Any], name: str = "robot.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8])
def test_shipped_robots_load_with_the_documented_layout(n: int) -> None:
    robot = load_robot(default_robot_path(n))
    assert isinstance(robot, RobotConfig)
    assert robot.n_modules == n == len(robot.modules)
    assert [m.index for m in robot.modules] == list(range(1, n + 1))
    assert robot.modules[0].body is None
    assert all(m.body is not None for m in robot.modules[1:])
    # module i: body 3i-2, lift 3i-1, retract 3i; id 1 stays free for a new servo
    assert robot.all_servo_ids() == [i for i in range(2, 3 * n + 1)]
    for m in robot.modules:
        assert (m.lift.servo_id, m.retract.servo_id) == (3 * m.index - 1, 3 * m.index)
    assert robot.geometry.leg_length_m == pytest.approx(0.12)
    assert robot.lift_angle_rad == pytest.approx(math.radians(20))
    assert robot.source == default_robot_path(n)


def test_default_robot_is_six_modules_and_found_via_package_data() -> None:
    assert default_robot_path() == default_robot_path(6)
    assert default_robot_path().parent == firmware_config_dir()
    assert (firmware_config_dir() / "ax12a.yaml").is_file()


def test_default_robot_path_for_a_size_not_shipped_says_what_exists() -> None:
    with pytest.raises(ConfigError) as err:
        default_robot_path(3)
    assert "robot_n3.yaml" in err.value.message
    assert "robot_n4.yaml" in err.value.fix


def test_joint_limits_in_radians_follow_direction_sign() -> None:
    robot = load_robot(default_robot_path(6))
    body = robot.modules[1].body
    assert body is not None
    assert body.min_rad == pytest.approx((188 - 512) * RAD_PER_TICK)
    assert body.max_rad == pytest.approx((836 - 512) * RAD_PER_TICK)
    flipped = type(body)(body.servo_id, 600, -1, 400, 900)
    assert flipped.min_rad == pytest.approx(-300 * RAD_PER_TICK)
    assert flipped.max_rad == pytest.approx(200 * RAD_PER_TICK)
    assert flipped.angle_to_ticks(flipped.ticks_to_angle(777)) == pytest.approx(777)


def test_robot_config_is_frozen() -> None:
    robot = load_robot(default_robot_path(6))
    with pytest.raises(AttributeError):
        robot.n_modules = 5  # type: ignore[misc]


def _set(path: tuple[Any, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        target = data
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value

    return mutate


def _delete(path: tuple[Any, ...]) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        target = data
        for part in path[:-1]:
            target = target[part]
        del target[path[-1]]

    return mutate


def _rename(path: tuple[Any, ...], new: str) -> Callable[[dict[str, Any]], None]:
    def mutate(data: dict[str, Any]) -> None:
        target = data
        for part in path[:-1]:
            target = target[part]
        target[new] = target.pop(path[-1])

    return mutate


def _add_head_body(data: dict[str, Any]) -> None:
    data["modules"][0] = {
        "body": dict(data["modules"][1]["body"], servo_id=1),
        **data["modules"][0],
    }


def _drop_module(data: dict[str, Any]) -> None:
    data["modules"].pop()


# (case id, mutation, substrings the message must contain, substring of the fix)
BAD_ROBOTS: list[tuple[str, Callable[[dict[str, Any]], None], list[str], str]] = [
    ("unknown top key", _rename(("n_modules",), "n_modulez"), ["n_modulez", "unknown key"],
     "did you mean `n_modules`"),
    ("unknown joint key", _rename(("modules", 3, "lift", "servo_id"), "servo_idd"),
     ["modules[3].lift.servo_idd", "unknown key"], "did you mean `servo_id`"),
    ("missing joint", _delete(("modules", 3, "lift")), ["modules[3]", "module 4", "lift joint"],
     "add `lift:"),
    ("head has a body joint", _add_head_body, ["modules[0].body", "head module"], "remove `body`"),
    ("duplicate ids", _set(("modules", 2, "lift", "servo_id"), 4),
     ["modules[2].lift.servo_id = 4", "duplicate", "modules[1].body.servo_id"], "own id"),
    ("id above 253", _set(("modules", 3, "lift", "servo_id"), 254),
     ["modules[3].lift.servo_id = 254", "0..253"], "0..253"),
    ("negative id", _set(("modules", 1, "retract", "servo_id"), -1),
     ["modules[1].retract.servo_id = -1", "0..253"], "bus id"),
    ("limit above 1023", _set(("modules", 2, "body", "max_ticks"), 1024),
     ["modules[2].body.max_ticks = 1024", "0..1023"], "0..1023"),
    ("limit below 0", _set(("modules", 2, "body", "min_ticks"), -5),
     ["modules[2].body.min_ticks = -5", "0..1023"], "0..1023"),
    ("min not below max", _set(("modules", 4, "retract", "min_ticks"), 751),
     ["modules[4].retract.max_ticks = 751", "greater than min_ticks (751)"], "swap"),
    ("zero outside limits", _set(("modules", 1, "lift", "zero_offset_ticks"), 300),
     ["modules[1].lift.zero_offset_ticks = 300", "outside the joint limits 393..631"],
     "recalibrate"),
    ("n does not match modules", _drop_module, ["n_modules = 6", "5 entries"], "n_modules: 5"),
    ("no modules", _set(("modules",), []), ["n_modules = 6", "0 entries"], "robots have 3..8"),
    ("n above 8", _set(("n_modules",), 9), ["n_modules = 9", "3..8"], "3..8"),
    ("n below 3", _set(("n_modules",), 2), ["n_modules = 2", "3..8"], "3..8"),
    ("non-numeric ticks", _set(("modules", 5, "body", "zero_offset_ticks"), "512a"),
     ["modules[5].body.zero_offset_ticks = '512a'", "integer", "string"], "ticks"),
    ("fractional id", _set(("modules", 5, "lift", "servo_id"), 17.5),
     ["modules[5].lift.servo_id = 17.5", "integer"], "bus id"),
    ("bad direction sign", _set(("modules", 2, "retract", "direction"), 0),
     ["modules[2].retract.direction = 0", "1 or -1"], "-1"),
    ("boolean direction", _set(("modules", 2, "retract", "direction"), True),
     ["modules[2].retract.direction = True", "1 or -1"], "-1"),
    ("non-numeric geometry", _set(("geometry", "leg_length_m"), "12cm"),
     ["geometry.leg_length_m = '12cm'", "number"], "0.12"),
    ("missing geometry key", _delete(("geometry", "mass_kg")),
     ["geometry", "missing key `mass_kg`"], "mass_kg"),
    ("negative mass", _set(("geometry", "mass_kg"), -1.0), ["geometry.mass_kg = -1.0"], "kg"),
    # review26R: one module's mass taken for the robot's ran the torque check on a sixth of it.
    ("a module's mass", _set(("geometry", "mass_kg"), 0.25),
     ["geometry.mass_kg = 0.25", "lighter than the robot's own 17 AX-12A (0.93 kg"],
     "the whole robot's mass"),
    # review24d: 20 deg written in radians passed, and the lift servo turned by 2 ticks.
    ("lift angle in radians", _set(("lift_angle_deg",), 0.35),
     ["lift_angle_deg = 0.35", "no foot leaves the floor", "looks like radians, 20.1 deg"],
     "in degrees"),
    ("lift angle beyond lift limits", _set(("lift_angle_deg",), 40),
     ["modules[0].lift", "lift_angle_deg 40", "393..631"], "lower lift_angle_deg"),
    ("name not a zenoh key", _set(("name",), "lab/robot"), ["name = 'lab/robot'", "zenoh"],
     "rename"),
    ("name starting with a dash", _set(("name",), "-n6"),
     ["name = '-n6'", "starting with a letter or digit"], "rename"),
    ("name longer than a key chunk", _set(("name",), "n" * 65), ["1-64 letters"], "rename"),
    ("modules not a list", _set(("modules",), {"a": 1}), ["modules", "expected a list"], "list"),
    ("unknown safety key", _set(("safety", "clearance"), 0.01),
     ["safety.clearance", "unknown key"], "collision_clearance_m"),
    ("joint speed beyond the servo", _set(("safety", "max_joint_speed_deg_s"), 1000),
     ["safety.max_joint_speed_deg_s = 1000"], "684"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("mutate", "expected", "fix"),
    [case[1:] for case in BAD_ROBOTS],
    ids=[case[0] for case in BAD_ROBOTS],
)
def test_bad_robot_config_names_file_key_value_and_fix(
    tmp_path: Path,
    n6_data: dict[str, Any],
    mutate: Callable[[dict[str, Any]], None],
    expected: list[str],
    fix: str,
) -> None:
    data = copy.deepcopy(n6_data)
    mutate(data)
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert err.value.exit_code == ExitCode.CONFIG
    assert err.value.message.startswith(str(path))
    for text in expected:
        assert text in err.value.message
    assert fix in err.value.fix


def test_error_points_at_the_line_of_the_bad_key(tmp_path: Path) -> None:
    text = default_robot_path(6).read_text()
    bad = text.replace("{servo_id: 11,", "{servo_id: 300,")
    path = tmp_path / "robot.yaml"
    path.write_text(bad)
    line = next(i for i, row in enumerate(bad.splitlines(), 1) if "servo_id: 300" in row)
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert err.value.message.startswith(f"{path}:{line}: modules[3].lift.servo_id = 300:")


def test_a_robot_file_damaged_by_zero_bytes_or_deep_nesting_is_a_config_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Zero padding is what a file can look like after a crash; YAML's reader refuses it (and
    other control characters) before parsing, and nesting can run out of stack."""
    from robot_ctl.cli import main

    text = default_robot_path(6).read_text()
    padded = tmp_path / "padded.yaml"
    padded.write_bytes(text.encode() + bytes(4096))
    with pytest.raises(ConfigError) as err:
        load_robot(padded)
    line = text.count("\n") + 1
    assert err.value.message.startswith(f"{padded}:{line}: character #x0000 is not allowed")
    assert "damaged" in err.value.fix
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * 5000 + "\n")
    bell = tmp_path / "bell.yaml"
    bell.write_bytes(b"name: a\x07b\n")
    for path, needle in ((padded, "#x0000"), (deep, "nested too deeply"), (bell, "#x0007")):
        assert main(["config", "check", str(path)]) == ExitCode.CONFIG
        err_text = capsys.readouterr().err
        assert needle in err_text and "fix:" in err_text and "Traceback" not in err_text


@pytest.mark.parametrize("kind", ["robot", "firmware"])
def test_a_latin_1_byte_is_told_by_line_and_column_with_the_fix_to_save_as_utf_8(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    """review29 4: a Latin-1 ° (byte 0xb0) in a comment gave "'utf-8' codec can't decode byte
    0xb0 in position 2373" and "check the file's permissions and encoding"."""
    from robot_ctl.cli import main
    from robot_ctl.config import default_firmware_path

    shipped = default_robot_path(6) if kind == "robot" else default_firmware_path()
    lines = shipped.read_text().splitlines(keepends=True)
    lines.insert(3, "# µ fine here, then 20 °C in Latin-1\n")
    path = tmp_path / f"{kind}.yaml"
    path.write_bytes("".join(lines).encode().replace("°".encode(), "°".encode("latin-1")))
    assert main(["config", "check", str(path)]) == ExitCode.CONFIG
    err = capsys.readouterr().err
    assert f"{path}:4:24: {kind} config is not UTF-8 text (byte 0xb0)" in err, err
    fix = err.split("  fix: ", 1)[1]  # the column counts characters: µ is one
    assert f"save {path} as UTF-8 (line 4, column 24 holds byte 0xb0" in fix, err
    assert "° typed in Latin-1" in fix and "codec" not in err and "Traceback" not in err


def test_an_integer_beyond_a_double_is_a_config_error(tmp_path: Path) -> None:
    text = default_robot_path(6).read_text()
    huge = "1" + "0" * 400
    path = tmp_path / "robot.yaml"
    path.write_text(re.sub(r"module_length_m: \S+", f"module_length_m: {huge}", text))
    with pytest.raises(ConfigError, match=r"module_length_m .*must be a finite number"):
        load_robot(path)


def test_yaml_syntax_error_gives_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "robot.yaml"
    path.write_text("name: x\nn_modules: 6\nmodules:\n  - lift: {servo_id: 2\n")
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert err.value.message.startswith(f"{path}:5:")
    assert "YAML syntax error" in err.value.message


def test_duplicate_yaml_key_is_refused_with_both_lines(tmp_path: Path) -> None:
    path = tmp_path / "robot.yaml"
    path.write_text(default_robot_path(6).read_text() + "n_modules: 5\n")
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert "n_modules: duplicate key (first given at line" in err.value.message


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="robot config not found"):
        load_robot(tmp_path / "nope.yaml")
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    with pytest.raises(ConfigError, match="is empty") as empty:
        load_robot(tmp_path / "empty.yaml")
    # The fix names a file to start from (the README lists no keys: audit20_gaits 3).
    assert "start from a copy of a shipped robot" in empty.value.fix
    assert "robot_n6.yaml" in empty.value.fix
    with pytest.raises(ConfigError, match="is a directory"):
        load_robot(tmp_path)


def test_optional_sections_take_documented_defaults(
    tmp_path: Path, n6_data: dict[str, Any]
) -> None:
    data = copy.deepcopy(n6_data)
    del data["safety"]
    del data["geometry"]["leg_width_m"]
    robot = load_robot(write(tmp_path, data))
    assert robot.safety.collision_clearance_m == pytest.approx(0.005)
    assert robot.safety.max_joint_speed_rad_s == pytest.approx(math.radians(600))
    assert robot.geometry.leg_width_m == pytest.approx(0.012)


def test_summary_lists_every_servo(n6_data: dict[str, Any]) -> None:
    robot = load_robot(default_robot_path(6))
    text = robot.summary()
    assert "17 servos (ids 2-18)" in text
    assert robot.joint_by_id(7)[:2] == (3, "body")
    with pytest.raises(KeyError):
        robot.joint_by_id(1)


def test_to_dict_is_plain_json() -> None:
    import json

    robot = load_robot(default_robot_path(4))
    data = json.loads(json.dumps(robot.to_dict()))
    assert data["n_modules"] == 4 and len(data["modules"]) == 4
    assert "body" not in data["modules"][0]
    assert data["modules"][1]["body"]["servo_id"] == 4
    assert data["geometry"]["leg_length_m"] == 0.12


def test_an_alias_bomb_is_refused_quickly(tmp_path: Path) -> None:
    """Nested YAML aliases ("billion laughs") must not make loading exponential."""
    text = default_robot_path(4).read_text() + 'a0: &a0 ["x", "x", "x", "x", "x", "x", "x"]\n'
    for k in range(1, 12):
        text += f"a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 7)}]\n"
    path = tmp_path / "bomb.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    message = str(err.value)
    assert "unknown key" in message and len(message) < 600, message


def test_a_number_yaml_reads_as_text_is_explained(tmp_path: Path, n6_data) -> None:
    path = tmp_path / "robot.yaml"
    text = yaml.safe_dump(n6_data, sort_keys=False)
    path.write_text(text.replace("lift_angle_deg: 20", "lift_angle_deg: 2e1"))
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    assert "'2e1'" in str(err.value) and "write it as 2.0e+1" in str(err.value)
