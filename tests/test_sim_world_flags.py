"""The simulated world's flags and world file on bad input: a clear error and exit code before
anything starts (found by the session-11 audit: tracebacks, and a world that never caught up)."""

from __future__ import annotations

from pathlib import Path

import pytest

from robot_ctl.cli import main
from robot_ctl.errors import ExitCode

RUN = ["run", "--sim", "--gait", "body60", "--hz", "50", "--cycles", "0.2", "--no-telemetry"]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "ramp" not in captured.out  # refused before anything moved
    return code, captured.err


def test_a_binary_file_as_the_obstacle_field_is_a_config_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    field = tmp_path / "field.csv"
    field.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    code, err = _run([*RUN, "--field", str(field)], capsys)
    assert code == ExitCode.CONFIG and f"obstacle field {field}: not a text (CSV) file" in err


def test_a_world_step_finer_than_the_world_can_integrate_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """0.1 µs steps once made the world fall ~80 s behind a 4 s trial, then fail."""
    world = tmp_path / "world.yaml"
    world.write_text("step_ms: 0.0001\n")
    code, err = _run([*RUN, "--world", str(world)], capsys)
    assert code == ExitCode.CONFIG and "step_ms" in err and "fix:" in err, err


@pytest.mark.parametrize("command", ["run", "sim"])
def test_a_friction_coefficient_no_floor_has_is_a_usage_error(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = RUN if command == "run" else ["sim", "mocap", "--duration", "0.1"]
    code, err = _run([*argv, "--mu", "1e300"], capsys)
    assert code == ExitCode.USAGE and "--mu 1e+300 is outside [0.001, 10]" in err, err
