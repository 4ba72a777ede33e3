"""Key expressions and robot-name validation."""

from __future__ import annotations

import pytest
import zenoh

from robot_ctl.errors import UsageError
from robot_ctl.messages import KINDS
from robot_ctl.telemetry import keys


@pytest.mark.parametrize("name", ["n8", "centipede_n8", "lab-robot.2", "A", "x" * 64])
def test_valid_robot_names(name: str) -> None:
    assert keys.validate_robot_name(name) == name
    zenoh.KeyExpr(keys.data_key(name, "cmd"))  # zenoh accepts the key


@pytest.mark.parametrize(
    "name", ["", "a/b", "r*", "r$x", "r?", "r#", "with space", "_lead", "-x", "x" * 65, "ü"]
)
def test_invalid_robot_names_are_refused_with_a_fix(name: str) -> None:
    assert not keys.is_valid_robot_name(name)
    with pytest.raises(UsageError, match="--robot") as err:
        keys.validate_robot_name(name, "--robot")
    assert "letters, digits" in err.value.fix


def test_key_layout() -> None:
    assert [keys.data_key("n8", k) for k in KINDS] == [f"robotctl/n8/{k}" for k in KINDS]
    assert keys.alive_key("n8") == "robotctl/n8/alive"
    assert keys.info_key("n8") == "robotctl/n8/info"
    with pytest.raises(ValueError, match="unknown message kind"):
        keys.data_key("n8", "bogus")


def test_patterns_match_what_they_should() -> None:
    every = zenoh.KeyExpr(keys.data_pattern())
    one = zenoh.KeyExpr(keys.data_pattern("n8"))
    assert every.intersects(zenoh.KeyExpr("robotctl/n4/cmd"))
    assert one.intersects(zenoh.KeyExpr("robotctl/n8/loop"))
    assert not one.intersects(zenoh.KeyExpr("robotctl/n4/loop"))
    assert zenoh.KeyExpr(keys.alive_pattern()).intersects(zenoh.KeyExpr("robotctl/x/alive"))
    assert keys.info_pattern("n8") == "robotctl/n8/info"


def test_parse_key() -> None:
    assert keys.parse_key("robotctl/n8/cmd") == ("n8", "cmd")
    assert keys.parse_key("robotctl/n8/alive") == ("n8", "alive")
    assert keys.parse_key("other/n8/cmd") is None
    # A replayed /mocap/raw has a leaf of two levels (review24c: monitor --json dropped it).
    assert keys.parse_key("robotctl/n8/mocap/raw") == ("n8", "mocap/raw")
    assert keys.parse_key("robotctl/n8/mocap/raw/extra") is None
    assert keys.parse_key("robotctl/n8/mocap/") is None
    assert keys.parse_key("robotctl/*/cmd") is None
