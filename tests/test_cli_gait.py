"""`robotctl gait list` and `robotctl gait show`: output format, values, exit codes."""

from __future__ import annotations

import csv
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robot_ctl.cli import main
from robot_ctl.gait import GaitGenerator, parse_gait

N4_HEADER = (
    "phase,body_2,body_3,body_4,leg_l_1,leg_l_2,leg_l_3,leg_l_4,leg_r_1,leg_r_2,leg_r_3,leg_r_4,"
    "contact_l_1,contact_l_2,contact_l_3,contact_l_4,contact_r_1,contact_r_2,contact_r_3,"
    "contact_r_4"
)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_show_csv_has_exactly_the_documented_columns_and_k_rows(capsys) -> None:
    code, out, err = run(capsys, "gait", "show", "hybrid45_15", "--modules", "4", "--samples", "7")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == N4_HEADER
    assert len(lines) == 1 + 7
    rows = list(csv.DictReader(io.StringIO(out)))
    assert [float(r["phase"]) for r in rows] == [2 * math.pi * k / 7 for k in range(7)]


@pytest.mark.parametrize("n", [3, 4, 8])
def test_show_csv_values_are_the_generator_in_radians(capsys, n: int) -> None:
    code, out, _ = run(capsys, "gait", "show", "hybrid60_15", "--modules", str(n), "-k", "12")
    assert code == 0
    table = np.array([[float(x) for x in line.split(",")] for line in out.splitlines()[1:]])
    assert table.shape == (12, 1 + (n - 1) + 4 * n)
    expected = GaitGenerator(parse_gait("hybrid60_15"), n).sample(table[:, 0])
    cols = np.cumsum([1, n - 1, n, n, n])
    np.testing.assert_array_equal(table[:, 1 : cols[1]], expected.body)
    np.testing.assert_array_equal(table[:, cols[1] : cols[2]], expected.leg_l)
    np.testing.assert_array_equal(table[:, cols[2] : cols[3]], expected.leg_r)
    np.testing.assert_array_equal(table[:, cols[3] : cols[4]], expected.contact_l)
    np.testing.assert_array_equal(table[:, cols[4] :], expected.contact_r)
    assert set(np.unique(table[:, cols[3] :])) <= {0.0, 1.0}


def test_show_defaults_to_100_csv_rows(capsys) -> None:
    code, out, _ = run(capsys, "gait", "show", "body60", "--modules", "6")
    assert code == 0
    assert len(out.splitlines()) == 101
    assert "-0.0" not in out.split(",")  # zero leg amplitude prints as 0.0


def test_show_json_has_params_and_per_sample_arrays(capsys) -> None:
    code, out, _ = run(capsys, "gait", "show", "leg30", "-n", "3", "-k", "5", "--format", "json")
    assert code == 0
    doc = json.loads(out)
    assert doc["gait"]["name"] == "leg30"
    assert doc["gait"]["leg_amp"] == pytest.approx(math.radians(30))
    assert doc["gait"]["contact_lag"] == pytest.approx((1 / 3 + 0.5) * math.pi)
    assert doc["modules"] == 3 and doc["samples"] == 5
    assert len(doc["phase"]) == 5
    assert np.array(doc["body"]).shape == (5, 2)
    for key in ("leg_l", "leg_r", "contact_l", "contact_r"):
        assert np.array(doc[key]).shape == (5, 3)
    expected = GaitGenerator(parse_gait("leg30"), 3).sample(np.array(doc["phase"]))
    np.testing.assert_allclose(doc["leg_l"], expected.leg_l, atol=0)
    np.testing.assert_array_equal(doc["contact_r"], expected.contact_r.astype(int))


def test_show_reads_a_yaml_gait(capsys, tmp_path: Path) -> None:
    path = tmp_path / "long_stance.yaml"
    path.write_text("leg_deg: 20\nduty: 0.75\n", encoding="utf-8")
    code, out, _ = run(capsys, "gait", "show", str(path), "-n", "4", "-k", "400")
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert np.mean([int(r["contact_l_1"]) for r in rows]) == pytest.approx(0.75, abs=0.01)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["gait", "show", "body60", "--modules", "1"], "--modules 1"),
        (["gait", "show", "body60", "--modules", "2"], "--modules 2"),  # one wave needs n > 2
        (["gait", "show", "body60", "--modules", "9"], "--modules 9"),
        (["gait", "show", "body60", "--modules", "4", "--samples", "0"], "--samples 0"),
        (["gait", "show", "walk", "--modules", "4"], "body<deg>"),
        (["gait", "show", "body120", "--modules", "4"], "above 90"),
        (["gait", "show", "missing.yaml", "--modules", "4"], "does not exist"),
    ],
)
def test_show_usage_errors_exit_2_without_output(capsys, argv: list[str], words: str) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert out == ""
    assert words in err and "fix:" in err


@pytest.mark.parametrize(
    ("xi", "n", "seen"),
    [(5, 6, "xi -1, a wave running the other way"), (3, 6, "a standing wave"), (2, 3, "xi -1")],
)
def test_show_refuses_more_spatial_waves_than_the_modules_can_show(
    capsys, tmp_path: Path, xi: float, n: int, seen: str
) -> None:
    """Sampled at n modules, xi >= n/2 aliases: xi 5 on 6 modules once showed a xi = -1 wave
    (running tail to head) under the name of a head-to-tail one."""
    path = tmp_path / "many.yaml"
    path.write_text(f"body_deg: 30\nxi: {xi}\n", encoding="utf-8")
    code, out, err = run(capsys, "gait", "show", str(path), "--modules", str(n))
    assert code == 3 and out == ""
    assert f"xi {xi} spatial waves on {n} modules" in err and seen in err, err
    assert f"use xi below {n / 2:g}" in err


def test_show_bad_yaml_gait_exits_3(capsys, tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("body_deg: 30\nspeed: 3\n", encoding="utf-8")
    code, out, err = run(capsys, "gait", "show", str(path), "--modules", "4")
    assert code == 3 and out == ""
    assert "'speed'" in err and str(path) in err


def test_show_without_modules_is_an_argparse_usage_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["gait", "show", "body60"])
    assert exc.value.code == 2
    assert "--modules" in capsys.readouterr().err


def test_list_shows_presets_and_grammar(capsys) -> None:
    code, out, _ = run(capsys, "gait", "list")
    assert code == 0
    for text in ("body60", "leg30", "hybrid60_15", "body<deg>", "leg<deg>", "FILE.yaml"):
        assert text in out
    assert "60°" in out


def test_installed_command_runs_in_a_subprocess() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "robot_ctl.cli", "gait", "show", "leg30", "-n", "4", "-k", "3"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == N4_HEADER and len(lines) == 4
