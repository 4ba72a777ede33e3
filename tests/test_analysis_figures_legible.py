"""What `analyze`'s figures showed a researcher that they should not have (review27V).

- A transient-only trial titled panel (d) "nan cm/cycle (nan BL/cycle)" and left panel (ii)
  and the measured (iii) panels empty without a word (and (ii) on a −0.04…0.04 s axis).
- The legends and the model-timing notes of (d) and (ii) were drawn over the curves and dots.
- Panel (ii) and the Ψ colour bars did not say which Ψ is medial, lateral, forward, backward.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from robot_ctl.analysis import analyze_trial
from robot_ctl.analysis.plots import motion_figure, slip_figure
from sim_backend.synthetic_trial import SyntheticSpec, write_synthetic_trial


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("review27V")
    write_synthetic_trial(root / "one_cycle.mcap", SyntheticSpec(gait="body60", cycles=1.0))
    write_synthetic_trial(
        root / "n8.mcap", SyntheticSpec(gait="hybrid45_15", n_modules=8, cycles=3.0)
    )
    return root


@pytest.fixture(scope="module")
def one_cycle(trials: Path):
    return analyze_trial(trials / "one_cycle.mcap")


@pytest.fixture(scope="module")
def n8(trials: Path):
    return analyze_trial(trials / "n8.mcap")


def _by_title(fig, start: str):
    (ax,) = [ax for ax in fig.axes if ax.get_title().startswith(start)]
    return ax


def _data_points(ax) -> np.ndarray:
    """Display coordinates of every line vertex drawn in `ax`."""
    points = [np.zeros((0, 2))]
    for line in ax.get_lines():
        xy = np.column_stack((line.get_xdata(), line.get_ydata())).astype(float)
        xy = xy[np.isfinite(xy).all(axis=1)]
        if xy.size:
            points.append(ax.transData.transform(xy))
    return np.concatenate(points)


def _inside(points: np.ndarray, box) -> int:
    x, y = points[:, 0], points[:, 1]
    return int(((x > box.x0) & (x < box.x1) & (y > box.y0) & (y < box.y1)).sum())


def test_a_transient_only_trial_says_so_instead_of_nan(one_cycle) -> None:
    assert math.isnan(one_cycle.step_length_m)
    fig = motion_figure(one_cycle)
    try:
        title = _by_title(fig, "(d) displacement").get_title()
        assert "nan" not in title and "transient only" in title, title
    finally:
        plt.close(fig)


def test_empty_slip_panels_say_there_is_no_included_stance(one_cycle) -> None:
    fig = slip_figure(one_cycle)
    try:
        for start in ("(ii)", "(iii) Ψ measured", "(iii) slip magnitude measured"):
            ax = _by_title(fig, start)
            notes = [t.get_text() for t in ax.texts]
            assert any(n.startswith("no included stance") for n in notes), (start, notes)
            assert any("transient only" in n for n in notes), (start, notes)
        left, right = _by_title(fig, "(ii)").get_xlim()
        assert right - left > 1.0  # the gait's time, not matplotlib's −0.04…0.04 s
    finally:
        plt.close(fig)


def test_legends_and_notes_leave_the_curves_and_dots_visible(n8) -> None:
    """n = 8 (and a tail-first trial's displacement): the (d) legends hid the velocity's peaks,
    the timing notes the end of the curves and the Ψ dots near −π/2."""
    for make in (motion_figure, slip_figure):
        fig = make(n8)
        try:
            fig.canvas.draw()
            renderer = fig.canvas.get_renderer()
            for start in ("(d) displacement", "(d) velocity", "(ii)"):
                matches = [ax for ax in fig.axes if ax.get_title().startswith(start)]
                for ax in matches:
                    points = _data_points(ax)
                    assert points.size
                    boxes = [ax.get_legend().get_window_extent(renderer)]
                    boxes += [t.get_window_extent(renderer) for t in ax.texts]
                    for box in boxes:
                        assert _inside(points, box) == 0, (start, box)
        finally:
            plt.close(fig)


def test_the_psi_panels_name_the_directions(n8) -> None:
    fig = slip_figure(n8)
    try:
        fig.canvas.draw()
        psi = _by_title(fig, "(ii)")
        words = {t.get_text() for child in psi.child_axes for t in child.get_yticklabels()}
        assert {"medial", "lateral", "forward", "backward"} <= words, words
        bars = [ax for ax in fig.axes if ax.get_ylabel() == "Ψ (rad)"]
        assert len(bars) == 2
        for bar in bars:
            labels = " ".join(t.get_text() for t in bar.get_yticklabels())
            assert "0\nmedial" in labels and "π/2\nforward" in labels, labels
    finally:
        plt.close(fig)
