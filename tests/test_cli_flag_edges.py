"""Flag values that pass the CLI's checks and then crash (exit 1, a traceback).

1. A tiny positive `--servo-rpm` (1e-320, which argparse's float takes and the range
check (0, 59] lets through) crashes the joint-speed warning's formatting of "at most F Hz keeps
up" (`three_digits`: `10.0**digits` -> OverflowError), exit 1 with a traceback, in `run --sim`
and `sim mocap` alike, before anything starts. README, exit-code table: 2 = "a bad flag or
value (the message names the flag and the fix)"; or, if the value is taken, no traceback.

Reproduction: `robotctl run --sim --gait body15 --hz 100 --cycles 1 --no-telemetry
--servo-rpm 1e-320` -> `OverflowError: (34, 'Numerical result out of range')`, exit 1 in 0.5 s.
(1e-300 runs, exit 0.)

2. `analyze --markers` with an id past int64 (see the test's docstring).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from ports import free_udp_port

from robot_ctl.cli import main
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


def test_sim_mocap_with_a_subnormal_servo_rpm_is_no_traceback(
    capsys: pytest.CaptureFixture,
) -> None:
    command_port = free_udp_port()
    data_port = command_port
    while data_port == command_port:
        data_port = free_udp_port()
    argv = ["sim", "mocap", "--gait", "body15", "--servo-rpm", "1e-320", "--duration", "0.5",
            "--command-port", str(command_port), "--data-port", str(data_port)]  # fmt: skip
    code = main(argv)
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code in (0, 2), err
    if code == 2:
        assert "--servo-rpm" in err


def test_analyze_markers_with_an_id_past_int64_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """`robotctl analyze T.mcap --markers 9223372036854775808,2,3,4` (an id one past int64; any
    larger one too) -> `OverflowError: Python int too large to convert to C long` in
    analysis/markers.py dense_markers, exit 1. NatNet marker ids are int32: such an id is a bad
    value of the flag (exit 2 naming --markers), as `--markers 1,1,1,1` already is."""
    trial = tmp_path / "t.mcap"
    write_synthetic_trial(
        trial, SyntheticSpec(gait="body15", n_modules=4, cycles=2.0, fps=120.0, hz=50.0)
    )
    code = main(
        ["analyze", str(trial), "--no-plots", "--out", str(tmp_path / "out"),
         "--markers", "9223372036854775808,2,3,4"]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert code == 2, err
    assert "--markers" in err
