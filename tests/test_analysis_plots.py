"""The figures (paper Fig. 1c–d, Fig. 3, the performance space) have the expected axes and series,
and `robotctl analyze` writes them as PNG and SVG."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.image import AxesImage

from robot_ctl.analysis import AnalysisOptions, analyze_trial
from robot_ctl.analysis.plots import motion_figure, psi_shown, slip_figure
from robot_ctl.analysis.table import heatmap_figure, on_the_model_map, trial_row
from robot_ctl.cli import main
from robot_ctl.errors import DataError
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


@pytest.fixture(scope="module")
def trial_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("analysis-plots") / "plot_body60.mcap"
    write_synthetic_trial(path, SyntheticSpec(gait="body60", cycles=3.0, transient=0.2))
    return path


@pytest.fixture(scope="module")
def analysis(trial_path: Path):
    return analyze_trial(trial_path)


def _by_title(fig, start: str):
    matches = [ax for ax in fig.axes if ax.get_title().startswith(start)]
    assert len(matches) == 1, [ax.get_title() for ax in fig.axes]
    return matches[0]


def _labels(ax) -> list[str]:
    return ax.get_legend_handles_labels()[1]


def test_a_tail_first_walk_shows_negative_displacement_and_velocity(tmp_path: Path) -> None:
    """+ is head first in the motion figure as in every step figure: a tail-first trial read
    +77 cm of displacement under a title of -25.8 cm/cycle (audit18_analysis 4)."""
    path = tmp_path / "backwards.mcap"
    write_synthetic_trial(path, SyntheticSpec(motion="prescribed", step_length_m=-0.10))
    result = analyze_trial(path)
    assert result.step_length_m == pytest.approx(-0.10, abs=0.005)
    disp = result.motion.displacement
    finite = disp[np.isfinite(disp)]
    assert finite[-1] == pytest.approx(-0.30, abs=0.02), finite[-1]
    assert np.nanmedian(result.motion.velocity) < 0


def test_motion_figure_has_trajectory_displacement_and_velocity_with_the_model(analysis) -> None:
    fig = motion_figure(analysis)
    try:
        assert fig._suptitle.get_text() == "body60 · n = 6 · plot_body60"
        traj = _by_title(fig, "(c) backbone")
        assert (traj.get_xlabel(), traj.get_ylabel()) == ("x (m)", "y (m)")
        backbones = [c for c in traj.collections if isinstance(c, LineCollection)]
        assert len(backbones) == 1
        # 3 cycles, a snapshot every 1/8 cycle, plus the one at the end.
        assert len(backbones[0].get_segments()) == 3 * 8 + 1
        assert all(len(seg) == 6 for seg in backbones[0].get_segments())
        assert _labels(traj) == ["CoG (measured)", "CoG (quasi-static model)"]
        disp = _by_title(fig, "(d) displacement")
        vel = _by_title(fig, "(d) velocity")
        for ax, unit in ((disp, "displacement"), (vel, "velocity")):
            assert ax.get_xlabel() == "time (s)"
            assert unit in ax.get_ylabel()
            assert _labels(ax) == ["measured", "quasi-static model"]
            measured, model = ax.get_lines()[-2:]
            assert len(measured.get_xdata()) == len(analysis.motion.t) == len(model.get_xdata())
        # The transient cycle is shaded on both profiles.
        assert len([p for p in disp.patches]) == 1 and len(vel.patches) == 1
    finally:
        plt.close(fig)


def test_slip_figure_has_stance_paths_psi_series_and_four_profiles(analysis) -> None:
    fig = slip_figure(analysis, module=2, side=0)
    try:
        foot = _by_title(fig, "(i) foot 2L")
        assert (foot.get_xlabel(), foot.get_ylabel()) == (
            "along travel (cm)",
            "across travel, + left (cm)",
        )
        slip = analysis.slip
        rows = slip.stance.of_foot(2, 0)
        included = int(slip.included[rows].sum())
        assert included >= 1
        paths = [c for c in foot.collections if isinstance(c, LineCollection)]
        assert len(paths) == 1  # every stance in one collection, a segment per sub-interval
        assert len(paths[0].get_segments()) == included * slip.psi.shape[1]
        assert _labels(foot) == ["model"]
        psi = _by_title(fig, "(ii)")
        assert psi.get_ylabel() == "slip angle Ψ (rad)"
        assert _labels(psi) == ["measured", "model"]
        dots = psi.get_lines()[0]
        assert len(dots.get_xdata()) == min(included, 12) * slip.psi.shape[1]
        titles = [
            "(iii) Ψ measured",
            "(iii) Ψ model",
            "(iii) slip magnitude measured",
            "(iii) slip magnitude model",
        ]
        for title in titles:
            ax = _by_title(fig, title)
            images = [im for im in ax.get_images() if isinstance(im, AxesImage)]
            assert len(images) == 1
            assert images[0].get_array().shape == (12, analysis.profile.phase.size)
            assert ax.get_xlabel() == "gait phase τ_b / 2π"
            assert len(ax.get_yticklabels()) == 12
    finally:
        plt.close(fig)


def test_a_foot_without_included_stances_points_to_the_feet_that_have_some(analysis) -> None:
    """audit20_newcomer 6: foot 2L with no included stance drew two empty panels and no hint."""
    import dataclasses

    slip = analysis.slip
    included = slip.included.copy()
    included[slip.stance.of_foot(2, 0)] = False
    missing = dataclasses.replace(analysis, slip=dataclasses.replace(slip, included=included))
    fig = slip_figure(missing, module=2, side=0)
    try:
        foot = _by_title(fig, "(i) foot 2L: 0 stance(s)")
        (note,) = [t.get_text() for t in foot.texts]
        assert note.startswith("no included stance of this foot") and "1L, 1R, 2R" in note, note
        assert "--foot 1L" in note
    finally:
        plt.close(fig)


def test_without_the_model_the_figures_say_so(trial_path: Path) -> None:
    result = analyze_trial(trial_path, AnalysisOptions(model=False))
    assert result.prediction is None and result.to_dict()["model"] is None
    fig = slip_figure(result)
    try:
        assert _by_title(fig, "(iii) Ψ model").get_title().endswith("(no model)")
        assert _labels(_by_title(fig, "(ii)")) == ["measured"]
    finally:
        plt.close(fig)
    fig = motion_figure(result)
    try:
        assert _labels(_by_title(fig, "(d) velocity")) == ["measured"]
    finally:
        plt.close(fig)


def test_heatmap_keeps_gaits_off_the_model_map_out_of_its_cells(analysis) -> None:
    """A ξ 1.3, D 0.6 gait at Θ 45/15 was averaged with hybrid45_15 into one cell and drawn on
    the ξ 1, D 0.5 model map; so was a direct-wave body60 with body60."""
    row = trial_row(analysis)
    assert on_the_model_map(row)
    for change in ({"xi": 1.3}, {"duty": 0.6}, {"direction": "direct"}, {"phase_lag_deg": 90.0}):
        assert not on_the_model_map({**row, **change}), change
    odd = {**row, "trial": "odd", "duty": 0.6, "step_cm_mean": 1.0}
    fig = heatmap_figure([row, odd], [analysis])
    try:
        measured = _by_title(fig, "n = 6: measured (1 trial)")
        (points,) = measured.collections
        assert len(points.get_offsets()) == 1
    finally:
        plt.close(fig)
    with pytest.raises(DataError, match="model's map"):
        heatmap_figure([odd], [analysis])


def test_heatmap_has_measured_and_model_panels_per_n(analysis) -> None:
    fig = heatmap_figure([trial_row(analysis)], [analysis])
    try:
        titles = sorted(ax.get_title() for ax in fig.axes if ax.get_title())
        assert titles == [
            "n = 6: measured (1 trial)",
            "n = 6: quasi-static model (rings: the trials' gaits)",
        ]
        model_ax = _by_title(fig, "n = 6: quasi-static model")
        assert len(model_ax.get_images()) == 1
        # One colour scale, diverging about 0 (step length is signed), measured and model alike:
        # it was viridis from the smallest to the largest step of each n.
        (image,) = model_ax.get_images()
        (points,) = _by_title(fig, "n = 6: measured").collections
        assert image.norm.vmax > 0 and image.norm.vmin == -image.norm.vmax
        assert (points.norm.vmin, points.norm.vmax) == (image.norm.vmin, image.norm.vmax)
        assert image.get_cmap()(0.5)[:3] == pytest.approx((0.96, 0.96, 0.96), abs=0.03)
        for ax in fig.axes:
            if ax.get_title():
                assert (ax.get_xlabel(), ax.get_ylabel()) == ("Θ_leg (deg)", "Θ_body (deg)")
    finally:
        plt.close(fig)


def test_cli_writes_png_svg_and_the_json_report(trial_path: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    assert main(["analyze", str(trial_path), "--out", str(out), "--json", "--foot", "3R"]) == 0
    report = json.loads(capsys.readouterr().out)
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "plot_body60.analysis.json",
        "plot_body60_motion.png",
        "plot_body60_motion.svg",
        "plot_body60_slip.png",
        "plot_body60_slip.svg",
    ]
    assert sorted(Path(f).name for f in report["files"]) == names
    for name in names:
        data = (out / name).read_bytes()
        if name.endswith(".png"):
            assert data.startswith(b"\x89PNG")
        elif name.endswith(".svg"):
            assert b"<svg" in data[:400]
    assert (
        json.loads((out / "plot_body60.analysis.json").read_text())["step_length_m"]
        == (report["step_length_m"])
    )


def test_the_time_plot_keeps_sideways_slip_away_from_its_edges() -> None:
    """review25E: Ψ in (−π, π] put slip near π at both the top and the bottom of panel (ii)."""
    psi = np.array([math.pi - 0.01, -math.pi + 0.01, 0.0, math.pi / 2, -math.pi / 2])
    shown = psi_shown(psi)
    assert shown[:2] == pytest.approx([math.pi - 0.01, math.pi + 0.01])
    assert shown[2:] == pytest.approx([0.0, math.pi / 2, -math.pi / 2])
