"""`robotctl model step` and `robotctl model sweep` through the real entry point."""

from __future__ import annotations

import csv
import json
import math

import matplotlib.pyplot as plt
import pytest

from robot_ctl.cli import main
from robot_ctl.cli.model import parse_range
from robot_ctl.errors import ExitCode


def run_json(capsys, *argv: str) -> dict:
    code = main(["model", *argv])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def test_step_json_has_signed_step_length_speed_and_slip(capsys):
    out = run_json(capsys, "step", "--gait", "body60", "--modules", "6", "--freq", "0.5", "--json")
    assert out["step_length_m"] > 0  # head first
    assert out["step_length_bl"] == pytest.approx(
        out["step_length_m"] / out["geometry"]["body_length_m"]
    )
    assert out["geometry"]["body_length_m"] == pytest.approx(6 * out["geometry"]["module_length_m"])
    assert out["velocity_m_s"] == pytest.approx(0.5 * out["step_length_m"])
    assert out["phase_lag_deg"] == pytest.approx((1 / 6 + 0.5) * 180)
    slip = out["slip"]
    assert 0 <= slip["fore_aft_index"] <= 1
    assert len(slip["feet"]) == 12
    foot = slip["feet"][0]
    assert foot["module"] == 1 and foot["side"] == "left"
    assert {"psi_mean_deg", "fore_aft_index", "mean_speed_bl_per_cycle", "path_bl"} <= foot.keys()


def test_step_length_does_not_depend_on_mu_and_frequency_on_the_cli(capsys):
    a = run_json(capsys, "step", "--gait", "leg30", "--modules", "4", "--mu", "0.1", "--json")
    b = run_json(
        capsys, "step", "--gait", "leg30", "--modules", "4", "--mu", "0.6", "--freq", "2", "--json"
    )
    assert a["step_length_m"] == pytest.approx(b["step_length_m"], rel=1e-6)
    assert b["velocity_m_s"] == pytest.approx(2 * a["velocity_m_s"], rel=1e-6)


def test_phase_lag_overrides_the_default(capsys):
    default = run_json(capsys, "step", "--gait", "body60", "--modules", "4", "--json")
    flipped = run_json(
        capsys, "step", "--gait", "body60", "--modules", "4", "--phase-lag", "315", "--json"
    )
    assert flipped["phase_lag_deg"] == pytest.approx(315)
    assert flipped["gait"]["phase_lag"] == pytest.approx(math.radians(315))
    # the other side's feet down: the body wave now drives the robot tail first
    assert flipped["step_length_m"] < 0 < default["step_length_m"]


def test_step_with_the_dynamic_model(capsys):
    out = run_json(
        capsys,
        "step",
        "--gait",
        "body60",
        "--modules",
        "6",
        "--freq",
        "0.25",
        "--mu",
        "0.6",
        "--dynamic",
        "--cycles",
        "3",
        "--json",
    )
    dyn = out["dynamic"]
    assert len(dyn["cycle_step_m"]) == 3
    assert dyn["steady_over_quasi_static"] == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize(
    ("value", "example"),
    [
        ("90:0:5", "e.g. --body 0:90:5 (START:STOP:STEP in degrees)"),
        ("0:90:0", "e.g. --body 0:90:5 (START:STOP:STEP in degrees)"),
        ("0:90:-10", "e.g. --body 0:90:10 (START:STOP:STEP in degrees)"),
        ("nan", "e.g. --body 0:90:5 (START:STOP:STEP in degrees)"),
        ("0:inf:5", "e.g. --body 0:90:5 (START:STOP:STEP in degrees)"),
    ],
)
def test_a_sweep_range_backwards_or_not_finite_gets_a_fix_with_an_example(
    capsys: pytest.CaptureFixture[str], value: str, example: str
) -> None:
    """review29 6: `--body 90:0:5` and `--body nan` were exit 2 with no fix line."""
    assert main(["model", "sweep", "--body", value]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "error: --body: " in err, err
    assert "  fix: " in err and example in err.split("  fix: ", 1)[1], err


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["step", "--gait", "body60", "--modules", "six"], "--modules"),
        (["step", "--gait", "body60", "--modules", "1"], "--modules"),
        (["step", "--gait", "body60", "--modules", "2"], "between 3 and"),  # one wave needs n > 2
        (["sweep", "--modules", "2,4"], "--modules"),
        (["step", "--gait", "body60", "--modules", "4", "--freq", "-1"], "--freq"),
        (["step", "--gait", "body60", "--modules", "4", "--mu", "0"], "--mu"),
        (["step", "--gait", "body60", "--modules", "4", "--mass", "-1"], "--mass"),
        (["step", "--gait", "body60", "--modules", "4", "--mass", "heavy"], "--mass"),
        (["sweep", "--mu", "-0.1"], "--mu"),
        (["sweep", "--module-mass", "0"], "--module-mass"),
        # Audit 16: huge or subnormal masses and frictions gave NaN, wrong figures or a traceback.
        (["step", "--gait", "body60", "--modules", "6", "--mass", "1e308"], "at most 50 kg"),
        (["step", "--gait", "body60", "--modules", "6", "--mass", "1e-320"], "--mass"),
        (["sweep", "--modules", "4,8", "--module-mass", "7"], "x 4..8 modules: 28..56 kg"),
        (["sweep", "--modules", "8,4", "--module-mass", "0.002"], "between 0.157 and 6.25"),
        # A robot lighter than its own servos (0.93 kg of AX-12A at n = 6; at n = 8 per module
        # 23/8 × 54.6 g) made the torques a fraction of the load.
        (["step", "--gait", "body60", "--modules", "6", "--mass", "0.5"], "own 17 AX-12A"),
        (["sweep", "--modules", "4,8", "--module-mass", "0.15"], "between 0.157 and 6.25"),
        (["sweep", "--module-mass", "1e308"], "--module-mass"),
        (["step", "--gait", "leg30", "--modules", "6", "--mu", "5e-324"], "[0.001, 10]"),
        (["sweep", "--mu", "1e-320"], "--mu"),
        (["step", "--gait", "body60"], "--modules N or --robot FILE"),
        (["step", "--gait", "body60", "--robot", "r.yaml", "--modules", "6"], "--robot and"),
        (["step", "--gait", "body60", "--modules", "4", "--phase-lag", "north"], "--phase-lag"),
        (["step", "--gait", "swim99", "--modules", "4"], "--gait"),
        (["sweep", "--modules", "4,x"], "--modules"),
        (["sweep", "--body", "0:90"], "--body"),
        (["sweep", "--leg", "10:0:5"], "--leg"),
        (["sweep", "--phases", "2"], "--phases"),
    ],
)
def test_bad_flags_are_usage_errors_naming_the_flag(capsys, argv, flag):
    code = main(["model", *argv])
    err = capsys.readouterr().err
    assert code == ExitCode.USAGE
    assert flag in err, err


def test_sweep_writes_csv_heat_maps_and_optimum(tmp_path, capsys):
    out_dir = tmp_path / "sweep"
    code = main(
        [
            "model",
            "sweep",
            "--modules",
            "4,5",
            "--body",
            "0:60:30",
            "--leg",
            "0:30:15",
            "--phases",
            "32",
            "--out",
            str(out_dir),
            "--json",
        ]
    )
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    rows = list(csv.DictReader((out_dir / "sweep.csv").open()))
    assert len(rows) == 2 * 3 * 3
    assert {r["n_modules"] for r in rows} == {"4", "5"}
    for name in ("heatmap.png", "optimum.png"):
        data = (out_dir / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert [o["n_modules"] for o in summary["optimum"]] == [4, 5]
    assert json.loads((out_dir / "optimum.json").read_text())["modules"] == [4, 5]
    best = max(float(r["step_length_m"]) for r in rows if r["n_modules"] == "4")
    assert summary["optimum"][0]["best_step_length_m"] == pytest.approx(best, abs=1e-6)


def test_the_sweep_text_names_the_optimum_whose_legs_do_not_cross(tmp_path, capsys):
    """audit20_newcomer 5: at n = 4 the whole P90 set lies past the legs-crossing line, and the
    walkable optimum was only in optimum.json."""
    argv = ["model", "sweep", "--modules", "4", "--body", "0:90:10", "--leg", "0:60:10",
            "--phases", "64", "--out", str(tmp_path / "s")]  # fmt: skip
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    summary = json.loads((tmp_path / "s" / "optimum.json").read_text())
    walkable = summary["optimum_legs_not_crossing"][0]
    assert walkable["best_body_deg"] < summary["optimum"][0]["best_body_deg"]  # 70° against 90°
    (note,) = [line for line in lines if "with neighbouring legs not crossing" in line]
    assert f"best {walkable['best_body_deg']:g}°/{walkable['best_leg_deg']:g}°" in note, note
    # A grid whose optimum has no crossing gait prints no such line (review20 4).
    argv = ["model", "sweep", "--modules", "6", "--body", "0:20:10", "--leg", "0:10:10",
            "--phases", "64", "--out", str(tmp_path / "t")]  # fmt: skip
    assert main(argv) == 0
    assert "legs not crossing" not in capsys.readouterr().out


def test_sigterm_ends_a_finite_job_as_ctrl_c_does(tmp_path) -> None:
    """SIGTERM (a service manager, `kill`) or SIGHUP (a closed terminal) cut a finite job short
    with its Ctrl-C message and exit 130, as `run` and `mocap record` treat them too."""
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "robot_ctl.cli", "model", "sweep", "--modules", "4,8",
         "--body", "0:90:1", "--leg", "0:60:1", "--out", str(tmp_path / "out" / "sweep")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        # The job is under way once it has made its --out (the sweep starts right after).
        made = tmp_path / "out" / "sweep"
        deadline = time.monotonic() + 30
        while not made.is_dir() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert made.is_dir(), "the sweep never made its --out"
        time.sleep(0.3)  # into the sweep
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert "interrupted (SIGTERM) before it finished" in err, err  # it said "Ctrl-C"
    assert not (tmp_path / "out").exists(), "the --out it made (and its parent) is removed"


def test_the_sweep_progress_bar_shows_the_time_left_and_ends_its_line() -> None:
    import io

    from robot_ctl.cli.model import _ProgressBar

    stream = io.StringIO()
    bar = _ProgressBar(stream)
    bar.started -= 4.0  # four seconds in
    bar(100, 400)
    assert "] 100/400 gaits, 4 s, ~12 s left" in stream.getvalue()
    bar(400, 400)
    assert stream.getvalue().endswith("] 400/400 gaits, 4 s")
    bar.finish()
    assert stream.getvalue().endswith("\n")


def test_step_reports_the_servo_torques_in_proportion_to_weight_and_friction(capsys):
    """Quasi-static friction forces scale with μ m g, and so do the torques and the work; the step
    length does not change. body60 on the shipped 6-module robot (1.5 kg, μ 0.5) asks the middle
    body joint for about 0.47 N·m, 31 % of the AX-12A's stall torque."""
    base = run_json(capsys, "step", "--gait", "body60", "--modules", "6", "--json")
    heavy = run_json(
        capsys, "step", "--gait", "body60", "--modules", "6", "--mass", "3", "--mu", "0.25",
        "--json",
    )  # fmt: skip
    torque, heavy_torque = base["servo_torque_nm"], heavy["servo_torque_nm"]
    assert len(torque["body"]["peak"]) == 5 and len(torque["retract"]["rms"]) == 6
    assert 0.4 < max(torque["body"]["peak"]) < 0.55
    assert torque["peak_fraction_of_stall"] == pytest.approx(max(torque["body"]["peak"]) / 1.5)
    # Twice the mass on half the friction: the same forces, torques and work.
    assert heavy_torque["body"]["peak"] == pytest.approx(torque["body"]["peak"], rel=1e-6)
    assert heavy_torque["work_per_cycle_j"] == pytest.approx(torque["work_per_cycle_j"], rel=1e-6)
    assert heavy["step_length_m"] == pytest.approx(base["step_length_m"], rel=1e-9)
    light = run_json(
        capsys, "step", "--gait", "body60", "--modules", "6", "--mass", "1.0", "--json"
    )
    assert light["servo_torque_nm"]["work_per_cycle_j"] == pytest.approx(
        torque["work_per_cycle_j"] / 1.5, rel=1e-6
    )


def test_step_warns_when_a_gait_loads_the_servos_beyond_a_fifth_of_stall(capsys):
    assert main(["model", "step", "--gait", "body60", "--modules", "6"]) == 0
    out = capsys.readouterr().out
    assert (
        "servo torque: body peak 0.469 N·m" in out
        and "(the body's is 31% of the AX-12A's 1.5 N·m stall)" in out
    )
    assert "above the e-manual's 1/5 of stall" in out
    assert main(["model", "step", "--gait", "leg30", "--modules", "6", "--mass", "1"]) == 0
    out = capsys.readouterr().out
    assert "servo torque:" in out and "1/5 of stall" not in out


def test_sweep_takes_a_module_mass_not_a_robot_mass(capsys):
    """Over several n a whole robot's mass is ambiguous: the sweep takes --module-mass."""
    with pytest.raises(SystemExit) as exit_info:
        main(["model", "sweep", "--mass", "2"])
    assert exit_info.value.code == ExitCode.USAGE
    assert "unrecognized arguments: --mass 2" in capsys.readouterr().err


def test_sweep_reports_each_gaits_peak_servo_torque_in_proportion_to_weight(tmp_path, capsys):
    """The CSV's peak servo torque is `model step`'s (body60 at n = 6: 0.469 N·m, 31 % of
    stall); every torque scales with the module mass, the friction's with μ too, the lift's
    (0.294 N·m: a module's weight 0.12 m off its axis) not; the step length with neither."""

    def sweep(out: str, *flags: str) -> dict[tuple[str, str], dict[str, str]]:
        argv = ["model", "sweep", "--modules", "6", "--body", "0:60:30", "--leg", "0:30:30"]
        assert main([*argv, "--phases", "256", "--out", str(tmp_path / out), *flags]) == 0
        capsys.readouterr()
        rows = csv.DictReader((tmp_path / out / "sweep.csv").open())
        return {(r["body_deg"], r["leg_deg"]): r for r in rows}

    def peak(rows: dict, key: tuple[str, str]) -> float:
        return float(rows[key]["peak_torque_nm"])

    base = sweep("base")
    heavy = sweep("heavy", "--module-mass", "0.5")
    slick = sweep("slick", "--mu", "0.25")
    assert peak(base, ("60", "0")) == pytest.approx(0.469, abs=0.001)
    assert float(base[("60", "0")]["peak_torque_of_stall"]) == pytest.approx(0.469 / 1.5, abs=1e-3)
    for key in base:
        assert peak(heavy, key) == pytest.approx(2 * peak(base, key), abs=2e-4)  # 4 decimals
        assert (
            heavy[key]["step_length_m"] == slick[key]["step_length_m"] == base[key]["step_length_m"]
        )
    # On half the friction body60's body joints need 0.234 N·m: the lift's 0.294 is the peak.
    assert peak(slick, ("60", "0")) == pytest.approx(0.294, abs=0.001)
    # Standing still the feet do not slip, but the lift servos still carry the weight.
    assert peak(base, ("0", "0")) == pytest.approx(0.294, abs=0.001)


@pytest.mark.parametrize(
    ("body", "leg"), [("60", "0:60:30"), ("5", "0"), ("0:5:5", "20:25:5"), ("0:90:45", "0:60:30")]
)
def test_the_heat_map_hatches_exactly_the_cells_above_a_fifth_of_stall(body, leg) -> None:
    """Before, only 2-D grids were hatched, and between cell centres: a row or a single gait
    over the limit had no hatch, an edge cell half of one, a lone cell a corner triangle."""
    from matplotlib.patches import Rectangle

    from robot_ctl.model.performance import run_sweep
    from robot_ctl.model.plots import HATCH, _extent, heatmap_figure

    result = run_sweep([4, 8], parse_range("--body", body), parse_range("--leg", leg))
    fig = heatmap_figure(result)
    try:
        for i, ax in enumerate(fig.axes[: len(result.n_modules)]):
            over = result.peak_torque_nm[i] > 0.2 * 1.5
            hatched = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_hatch() == HATCH]
            assert len(hatched) == over.sum() > 0
            left, right, bottom, top = _extent(result)
            width = (right - left) / result.leg_deg.size
            height = (top - bottom) / result.body_deg.size
            cells = sorted(
                (round((p.get_x() - left) / width), round((p.get_y() - bottom) / height))
                for p in hatched
            )
            assert cells == sorted((int(c), int(r)) for r, c in zip(*over.nonzero(), strict=True))
            assert all(
                p.get_width() == pytest.approx(width) and p.get_height() == pytest.approx(height)
                for p in hatched
            )
    finally:
        plt.close(fig)


def test_step_warns_when_the_gait_bends_the_body_through_itself(capsys):
    """body60 on 16 modules curls through itself; the model moved it without a word."""
    assert main(["model", "step", "--gait", "body60", "--modules", "16", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["body_crosses_itself"] is True
    assert "body60 bends 16 modules through themselves (modules " in captured.err
    assert "no robot can take that shape" in captured.err
    assert main(["model", "step", "--gait", "body60", "--modules", "8", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["body_crosses_itself"] is False
    assert "through themselves" not in captured.err
