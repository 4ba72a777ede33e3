"""`model step --mass` below the robot's own servos is refused with the fix
"pass --mass between LOW and 50", LOW printed with 3 significant digits (`{low:.3g}`). For
n = 5, 6 (the default robot) and 7 the floor (3n − 1) × 54.6 g = 0.7644, 0.9282, 1.092 kg rounds
*down* (0.764, 0.928, 1.09), so the value the fix suggests is refused again with the same
message. Expected: the suggested lower bound is one the command takes."""

from __future__ import annotations

import re

import pytest

from robot_ctl.cli import main


@pytest.mark.parametrize("modules", [5, 6, 7])
def test_the_lower_mass_the_fix_suggests_is_accepted(
    modules: int, capsys: pytest.CaptureFixture
) -> None:
    base = ["model", "step", "--gait", "body30", "--modules", str(modules)]
    assert main([*base, "--mass", "0.1"]) == 2
    err = capsys.readouterr().err
    found = re.search(r"pass --mass between (\S+) and (\S+)", err)
    assert found, err
    low = found.group(1)
    code = main([*base, "--mass", low])
    err = capsys.readouterr().err
    assert code == 0, f"the fix said 'between {low} and …', but --mass {low} is refused:\n{err}"
