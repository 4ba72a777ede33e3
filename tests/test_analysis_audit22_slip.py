"""audit22 M3, W2 (path) and M1: a trial with only its from-rest transient measured reports no
step length nor slip, marked "transient only" everywhere; the slip path with foot markers keeps
its trimmed edges (extrapolated, not spread uniformly); the figures draw the model as late as
the servos and feet follow their commands."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from robot_ctl.analysis import AnalysisOptions, analyze_trial
from robot_ctl.analysis.analyze import TrialAnalysis, motion_profile, no_step_error
from robot_ctl.analysis.plots import motion_figure, slip_figure
from robot_ctl.analysis.slip import edge_path
from robot_ctl.analysis.table import format_table, heatmap_figure, trial_row
from robot_ctl.cli import main
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial

# At 0.5 Hz the cycles end at 2, 4 and 6 s: a gap over 4 s takes away the end of cycle 2 and the
# start of cycle 3, leaving only cycle 1, the transient from rest.
ONLY_TRANSIENT = {"gait": "body60", "cycles": 3.0, "gaps": ((3.9, 4.2),)}


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("audit22-slip")
    write_synthetic_trial(root / "transient_only.mcap", SyntheticSpec(**ONLY_TRANSIENT))  # type: ignore[arg-type]
    # body20: the heatmap's smallest model grid (30° × 30°), 1.5 s instead of 4.4 for body60.
    write_synthetic_trial(root / "whole.mcap", SyntheticSpec(gait="body20", cycles=3.0))
    write_synthetic_trial(root / "one_cycle.mcap", SyntheticSpec(gait="body60", cycles=1.0))
    return root


@pytest.fixture(scope="module")
def transient_only(trials: Path) -> TrialAnalysis:
    return analyze_trial(trials / "transient_only.mcap")


def test_only_the_transient_measured_gives_no_step_length_and_no_slip(transient_only) -> None:
    """M3: the from-rest cycle 1 (47.70 cm where the limit cycle made 48.49) was reported as the
    trial's step length and slip, as "(no limit cycle: mean over all cycles)"."""
    a = transient_only
    assert a.cycles.valid.tolist() == [True, False, False]
    assert a.cycles.transient[0] and not a.cycles.limit.any()
    assert math.isnan(a.step_length_m) and a.limit_steps_m.size == 0
    report = a.to_dict()
    assert report["step_length_m"] is None and report["cycles"]["used_for_mean"] == 0
    assert report["cycles"]["step_from"] == "transient only"
    cycle_1 = report["per_cycle"][0]["step_length_m"]
    assert report["cycles"]["transient_step_length_m"] == pytest.approx(cycle_1)
    reason = report["cycles"]["no_limit_cycle_reason"]
    assert "transient only" in reason and "cycle 1 (from rest" in reason, reason
    assert reason in report["notes"]
    # Cycle 1 has whole stances with the feet known; none is taken for the gait's slip.
    stance = a.slip.stance
    in_cycle_1 = stance.complete & a.slip.valid & (stance.cycle == 0)
    assert in_cycle_1.sum() >= 4
    assert not a.slip.included.any() and report["slip"]["stance_intervals"] == 0
    problem = no_step_error(a)
    assert problem is not None
    assert "no limit-cycle step length (transient only)" in problem.message, problem.message
    assert "cycle 1 (from rest)" in problem.message and "2 × no CoG" in problem.message


def test_the_command_exits_8_and_the_table_and_csv_mark_the_trial(trials: Path, capsys) -> None:
    only = trials / "transient_only.mcap"
    out = trials / "out"
    assert main(["analyze", str(only), "--no-plots", "--json", "--out", str(out)]) == 8
    report = json.loads((out / "transient_only.analysis.json").read_text())
    assert report["step_length_m"] is None and "transient only" in report["error"]
    capsys.readouterr()
    table = trials / "table.csv"
    argv = ["analyze", str(trials / "whole.mcap"), str(only), "--table", "--csv", str(table)]
    assert main(argv) == 8
    captured = capsys.readouterr()
    assert "transient_only: not analysed: " in captured.out
    assert "(transient only)" in captured.out.split("transient_only: not analysed: ")[1]
    rows = {r["trial"]: r for r in csv.DictReader(table.open(encoding="utf-8"))}
    assert rows["whole"]["step_from"] == "limit cycle" and rows["whole"]["step_cm_mean"]
    assert rows["transient_only"]["step_cm_mean"] == ""
    assert "transient only" in rows["transient_only"]["error"]


def test_the_python_table_row_and_heatmap_mark_a_transient_only_trial(
    trials: Path, transient_only
) -> None:
    whole = analyze_trial(trials / "whole.mcap")
    rows = [trial_row(whole), trial_row(transient_only)]
    assert rows[1]["step_from"] == "transient only" and rows[1]["cycles_used"] == 0
    assert math.isnan(rows[1]["step_cm_mean"])  # type: ignore[arg-type]
    (line,) = [x for x in format_table(rows).splitlines() if x.startswith("transient_only")]
    assert line.count("transient only") == 2, line  # step cm and step BL
    fig = heatmap_figure(rows, [whole, transient_only])
    try:
        notes = [t.get_text() for t in fig.texts]
        assert any("transient_only (transient only)" in t for t in notes), notes
    finally:
        plt.close(fig)
    # As `analyze --table --heatmap` passes it: the row with its error (review29R 2) is still
    # named under the map, not left out unsaid.
    rows[1] = {**rows[1], "error": "no limit-cycle step length (transient only)"}
    fig = heatmap_figure(rows, [whole])
    try:
        notes = [t.get_text() for t in fig.texts]
        assert any("transient_only (transient only)" in t for t in notes), notes
    finally:
        plt.close(fig)


def test_a_one_cycle_trial_has_no_step_unless_its_first_cycle_is_taken(trials: Path) -> None:
    path = trials / "one_cycle.mcap"
    a = analyze_trial(path)
    assert math.isnan(a.step_length_m)
    problem = no_step_error(a)
    assert problem is not None and "no later complete cycle (1 in all)" in problem.message
    assert "--transient 0" in problem.fix and "--cycles 4" in problem.fix
    taken = analyze_trial(path, AnalysisOptions(transient_cycles=0))
    assert taken.step_length_m == pytest.approx(taken.cycles.step_length_m[0])
    assert taken.to_dict()["cycles"]["step_from"] == "limit cycle"
    assert taken.slip.included.any()
    forced = analyze_trial(trials / "whole.mcap", AnalysisOptions(transient_cycles=99))
    assert math.isnan(forced.step_length_m)
    assert any("--transient 99 leaves 0 limit cycle(s) of the trial's 3" in n for n in forced.notes)
    problem = no_step_error(forced)
    assert problem is not None and "pass --transient 1 or less" in problem.fix


def test_edge_path_extrapolates_each_edge_at_its_neighbour_speed() -> None:
    weight = np.array([[4.0, 1.0, 1.0, 1.0, 2.0]])  # slip peaks at the edges
    assert edge_path(weight, 0.0).tolist() == [0.0]
    trim = 0.05
    sub = (1 - 2 * trim) / 5
    assert edge_path(weight, trim)[0] == pytest.approx((4.0 + 2.0) * trim / sub)
    # Uniform slip: the same as scaling the trimmed path up.
    flat = np.ones((1, 5))
    total = flat.sum() + edge_path(flat, trim)[0]
    assert total == pytest.approx(flat.sum() / (1 - 2 * trim))


@pytest.mark.parametrize("state", [True, False], ids=["measured_lift", "commanded_contacts"])
def test_the_path_with_foot_markers_matches_the_feet_they_sit_on(
    tmp_path: Path, state: bool
) -> None:
    """W2: foot markers on the leg tips (the feet the kinematic analysis computes) read a path
    5.6–6 % short of those same feet's, since a command tick and a frame were trimmed off each
    end and the rest scaled up as if slip were uniform, while it peaks at touchdown and
    lift-off. With the stance from the measured lift, one mocap frame is trimmed."""
    path = tmp_path / "feet.mcap"
    spec = SyntheticSpec(gait="body60", freq_hz=1.0, foot_markers="kinematic", state=state)
    write_synthetic_trial(path, spec)
    markers = analyze_trial(path)
    kinematic = analyze_trial(path, AnalysisOptions(feet="kinematic"))
    assert markers.track.feet_from_markers and not kinematic.track.feet_from_markers
    assert (markers.joints.source == "measured") is state  # type: ignore[union-attr]
    duration = float(np.median(markers.slip.stance.t_off - markers.slip.stance.t_on))
    frame, tick = 1 / spec.fps, 1 / spec.hz
    assert markers.slip.trim == pytest.approx((frame if state else frame + tick) / duration)
    assert kinematic.slip.trim == 0.0
    got = markers.robot_slip["path_bl_per_cycle"]
    want = kinematic.robot_slip["path_bl_per_cycle"]
    assert got == pytest.approx(want, rel=0.01), (got, want)
    for foot_m, foot_k in zip(markers.feet, kinematic.feet, strict=True):
        assert foot_m["path_bl"] == pytest.approx(foot_k["path_bl"], rel=0.02)


def test_the_figures_draw_the_model_as_late_as_the_servos_and_feet(tmp_path: Path) -> None:
    """M1: the model was drawn at the commanded phase while the servos lag, so the feet's
    stances started 4 bins (22°) after the model's at 1 Hz: a phase error of the servos, shown as
    the model's."""
    path = tmp_path / "late.mcap"
    write_synthetic_trial(
        path, SyntheticSpec(gait="body60", freq_hz=1.0, state=True, servo_lag_s=0.06)
    )
    a = analyze_trial(path)
    report = a.to_dict()
    lag_ms = report["trial"]["servo_tracking"]["lag_ms"]
    assert lag_ms == pytest.approx(60.0, abs=5.0)
    figures = report["figures"]
    assert figures["motion_model_delay_ms"] == pytest.approx(a.motion.model_delay_s * 1e3)
    assert figures["motion_model_delay_ms"] == pytest.approx(lag_ms, abs=5.0)
    assert figures["feet_touchdown_lag_ms"] > 55.0 and figures["feet_liftoff_lag_ms"] > 55.0
    assert a.feet_lag is not None
    assert figures["slip_model_delay_ms"] == pytest.approx(1e3 * a.feet_lag.delay_s)
    # The model's motion curve is the commanded-phase one, that much later.
    assert a.prediction is not None
    prompt = motion_profile(a.trial, a.track, a.cycles, a.prediction, a.options)
    t, delay = a.motion.t, a.motion.model_delay_s
    late, now = a.motion.model_displacement, prompt.model_displacement
    assert late is not None and now is not None
    np.testing.assert_allclose(late[100:280], np.interp(t[100:280] - delay, t, now), atol=2e-4)
    fig = motion_figure(a)
    try:
        texts = [t.get_text() for ax in fig.axes for t in ax.texts]
        assert f"model {1e3 * a.motion.model_delay_s:.0f} ms late (the servos' lag)" in texts
    finally:
        plt.close(fig)
    # Slip profiles: the model's stances now start and end in the bins the measured ones do.
    fig = slip_figure(a)
    try:
        stances = {}
        for ax in fig.axes:
            if ax.get_title().startswith("(iii) slip magnitude"):
                stances[ax.get_title().split(" ")[3].rstrip(",")] = np.isfinite(
                    np.ma.filled(ax.get_images()[0].get_array(), np.nan)
                )
        measured, model = stances["measured"], stances["model"]
        assert (measured != model).mean() < 0.02, (measured != model).mean()
        titles = [ax.get_title() for ax in fig.axes]
        assert any(
            t.startswith("(iii) slip magnitude model, ") and "feet's lag" in t for t in titles
        )
    finally:
        plt.close(fig)
