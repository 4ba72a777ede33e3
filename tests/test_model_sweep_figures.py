"""What `model sweep`'s figures showed a researcher that they should not have (review27V).

- The heat map: each n its own colour scale, sequential although step length is signed; the
  legend over the cells; one n's suptitle cut at both edges of the figure; six n in one row
  28 inches wide; a single Θ_body drawn with ticks 59.6 … 60.4.
- `optimum.png`: two n with the same centroid drew one marker over the other, same shape, size.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from robot_ctl.model import plots as model_plots
from robot_ctl.model.performance import run_sweep


def _sweep(ns: list[int], body: list[float], leg: list[float]):
    return run_sweep(ns, np.array(body, dtype=float), np.array(leg, dtype=float))


@pytest.fixture(scope="module")
def sweep_4_8():
    return _sweep([4, 8], [0.0, 45.0, 90.0], [0.0, 30.0, 60.0])


def test_heat_map_panels_share_one_scale_diverging_about_zero(sweep_4_8) -> None:
    steps = 100 * sweep_4_8.step_length_m
    assert steps.min() < 0 < steps.max()  # n = 8 at 90/60 walks tail first
    fig = model_plots.heatmap_figure(sweep_4_8)
    try:
        images = [ax.get_images()[0] for ax in fig.axes[:2]]
        limits = {im.get_clim() for im in images}
        assert len(limits) == 1, limits
        ((lo, hi),) = limits
        assert lo == pytest.approx(-hi) and hi == pytest.approx(np.abs(steps).max())
        centre = np.array(images[0].cmap(images[0].norm(0.0))[:3])
        assert centre.min() > 0.9  # 0 is (near) white: the middle of a diverging scale
    finally:
        plt.close(fig)


def test_heat_map_legend_sits_off_the_cells(sweep_4_8) -> None:
    fig = model_plots.heatmap_figure(sweep_4_8)
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        heat = fig.axes[:2]
        assert all(ax.get_legend() is None for ax in heat)
        (legend,) = fig.legends
        labels = [t.get_text() for t in legend.get_texts()]
        assert labels[:2] == ["≥ P90", "P90 centroid"] and "servo > 1/5 stall" in labels
        box = legend.get_window_extent(renderer)
        for ax in heat:
            assert not box.overlaps(ax.get_window_extent(renderer))
    finally:
        plt.close(fig)


def _texts_inside(fig) -> list[str]:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    texts = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
    for legend in fig.legends:
        texts += list(legend.get_texts())
    outside = []
    for text in texts:
        box = text.get_window_extent(renderer)
        if text.get_text() and (box.x0 < 0 or box.y0 < 0 or box.x1 > width or box.y1 > height):
            outside.append(text.get_text())
    return outside


def test_one_n_keeps_its_title_inside_the_figure() -> None:
    fig = model_plots.heatmap_figure(_sweep([6], [0.0, 45.0], [0.0, 30.0]))
    try:
        assert _texts_inside(fig) == []
    finally:
        plt.close(fig)


def test_six_n_wrap_into_rows() -> None:
    fig = model_plots.heatmap_figure(_sweep([3, 4, 5, 6, 7, 8], [0.0, 60.0], [0.0, 30.0]))
    try:
        assert fig.get_size_inches()[0] < 16
        rows = {round(ax.get_position().y0, 3) for ax in fig.axes[:6]}
        assert len(rows) == 2
        assert _texts_inside(fig) == []
    finally:
        plt.close(fig)


def test_a_single_amplitude_gets_its_value_as_the_only_tick() -> None:
    result = _sweep([4], [60.0], [0.0, 30.0])
    for make in (model_plots.heatmap_figure, model_plots.optimum_figure):
        fig = make(result)
        try:
            assert list(fig.axes[0].get_yticks()) == [60.0]
        finally:
            plt.close(fig)


def test_coinciding_optima_stay_visible() -> None:
    fig = model_plots.optimum_figure(_sweep([4, 8], [60.0], [15.0]))
    try:
        ax = fig.axes[0]
        centroids = [c for c in ax.collections if c.get_label().startswith("n = ")]
        assert len(centroids) == 2
        first, second = centroids
        assert second.get_sizes()[0] < 0.5 * first.get_sizes()[0]  # the later one inside
        shapes = [c.get_paths()[0].vertices for c in centroids]
        assert not np.array_equal(*shapes)  # and of another shape
    finally:
        plt.close(fig)
