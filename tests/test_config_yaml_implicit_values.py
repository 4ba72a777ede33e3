"""ConfigLoader turns every ValueError of a YAML constructor into "'X' cannot be
read as !!TAG" with the fix "write the value without its `!!` tag". An untagged value YAML
resolves implicitly, e.g. a date that is not one (`description: 2024-13-45`, which PyYAML reads
as a !!timestamp), gets that fix although the file has no tag to remove (at f49cb69 it was a
ValueError traceback; now it is exit 3, but with a fix that does not apply)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from robot_ctl.config import load_robot
from robot_ctl.errors import ConfigError

ROBOT = Path(__file__).resolve().parents[1] / "firmware_config" / "robot_n4.yaml"


def test_an_untagged_impossible_date_is_not_told_to_remove_a_tag(tmp_path: Path) -> None:
    text = ROBOT.read_text(encoding="utf-8").replace(
        "name: centipede-n4", "name: centipede-n4\ndescription: 2024-13-45", 1
    )
    assert "!!" not in text
    path = tmp_path / "robot.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_robot(path)
    message = f"{caught.value} {getattr(caught.value, 'fix', '')}"
    assert "robot.yaml:" in message
    # The fix may mention tags in general, but must not tell the user to remove "its" tag.
    assert not re.search(r"(drop|without|remove) (the|its) `!!` tag", message), message
