"""PNG figures of the performance space (paper Fig. 4a heat maps, Fig. 4b optima), Agg backend."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from robot_ctl.figures import plt
from robot_ctl.hal.units import STALL_TORQUE_NM
from robot_ctl.model.performance import SweepResult
from robot_ctl.model.torques import STABLE_LOAD_FRACTION

DPI = 110
HATCH = "////"  # over the gaits whose servos need more than 1/5 of stall
# Diverging, as step length is signed: brown tail first, white 0, teal head first. Its darkest
# eighths are cut off, so that the black hatching and the iso-lines show on every cell.
STEP_CMAP = ListedColormap(plt.get_cmap("BrBG")(np.linspace(0.12, 0.88, 256)), name="BrBG_mid")
ISO = "0.25"
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "h")
MAX_COLUMNS = 3


def step_norm(*values: np.ndarray) -> Normalize:
    """The colour scale of step lengths (any unit) drawn with STEP_CMAP: symmetric about 0 up
    to the largest finite magnitude in `values` (1 when there is none), so + and − read alike."""
    magnitudes = np.abs(np.concatenate([np.ravel(np.asarray(v, dtype=float)) for v in values]))
    finite = magnitudes[np.isfinite(magnitudes)]
    limit = float(finite.max()) if finite.size else 0.0
    return Normalize(-(limit or 1.0), limit or 1.0)


def heatmap_figure(result: SweepResult, min_clearance_m: float | None = 0.0) -> Figure:
    """Step length (cm/cycle) over Θ_body × Θ_leg, one panel per n (at most three a row), with
    iso-lines, the gaits above the 90th percentile (white dots), their centroid (star), a red
    dashed line around the gaits whose neighbouring legs never cross in the plane (clearance >
    `min_clearance_m`), and hatching over those whose servos need more than 1/5 of the AX-12A's
    stall torque (the e-manual's limit for stable motion). The panels share one colour scale,
    diverging about 0 (step length is signed: + head first), so that colours compare across n;
    the legend sits under the panels, off the cells. A grid with a single Θ_body or Θ_leg value
    (or a flat step length) gets no iso-lines."""
    count = len(result.n_modules)
    cols = _columns(count)
    rows = math.ceil(count / cols)
    fig, grid = plt.subplots(
        rows,
        cols,
        figsize=(4.2 * cols + 1.2, 3.9 * rows + 1.3),
        squeeze=False,
        layout="constrained",
    )
    axes = list(grid.ravel())
    for spare in axes[count:]:
        fig.delaxes(spare)
    axes = axes[:count]
    values_cm = 100.0 * np.asarray(result.step_length_m, dtype=float)
    norm = step_norm(values_cm)
    extent = _extent(result)
    contourable = result.body_deg.size > 1 and result.leg_deg.size > 1
    any_over = any_line = False
    image = None
    for i, ax in enumerate(axes):
        values = values_cm[i]
        image = ax.imshow(
            values,
            origin="lower",
            aspect="auto",
            extent=extent,
            cmap=STEP_CMAP,
            norm=norm,
            interpolation="nearest",
        )
        if contourable and np.ptp(values) > 0:
            ax.contour(
                result.leg_deg, result.body_deg, values, levels=8, colors=ISO, linewidths=0.6
            )
        opt = result.optimum(i)
        ax.scatter(
            opt.members[:, 1],
            opt.members[:, 0],
            s=10,
            c="w",
            edgecolors="k",
            linewidths=0.4,
            label="≥ P90",
            zorder=3,
        )
        ax.scatter(
            [opt.leg_deg],
            [opt.body_deg],
            marker="*",
            s=170,
            c="r",
            edgecolors="k",
            linewidths=0.6,
            label="P90 centroid",
            zorder=4,
        )
        if min_clearance_m is not None:
            clear = result.leg_clearance_m[i]
            crossing = (clear <= min_clearance_m).any() and (clear > min_clearance_m).any()
            if contourable and crossing:
                any_line = True
                ax.contour(
                    result.leg_deg,
                    result.body_deg,
                    (clear > min_clearance_m).astype(float),
                    levels=[0.5],
                    colors="r",
                    linewidths=1.5,
                    linestyles="--",
                )
        over = result.peak_torque_nm[i] > STABLE_LOAD_FRACTION * STALL_TORQUE_NM
        any_over = any_over or bool(over.any())
        _hatch_cells(ax, result, over)

        geo = result.geometries[i]
        ax.set_title(f"n = {result.n_modules[i]} (BL {100 * geo.body_length_m:.0f} cm)")
        ax.set_xlabel("Θ_leg (deg)")
        ax.set_ylabel("Θ_body (deg)")
        _single_value_ticks(ax, result)
    assert image is not None
    fig.colorbar(image, ax=axes, label="step length (cm/cycle), + head first", shrink=0.9)
    handles, _ = axes[0].get_legend_handles_labels()
    if any_line:
        handles.append(
            Line2D([], [], color="r", lw=1.5, ls="--", label="legs never cross below/left")
        )
    if any_over:
        handles.append(Patch(facecolor="none", hatch=HATCH, label="servo > 1/5 stall"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8)
    lines = (
        "Quasi-static step length (red dashed: below/left of it neighbouring legs never cross)",
        "hatched: a servo needs more than 1/5 of the AX-12A's stall torque "
        f"(μ\u00a0{result.mu:g}, {result.geometries[0].module_mass_kg:g}\u00a0kg per module)",
    )
    width = max(40, int(float(fig.get_size_inches()[0]) * 13))  # characters of 9 pt a line
    fig.suptitle("\n".join(textwrap.fill(line, width) for line in lines), fontsize=9)
    return fig


def optimum_figure(result: SweepResult, min_clearance_m: float | None = None) -> Figure:
    """The optimum per n in the (Θ_leg, Θ_body) plane, coloured by n (paper Fig. 4b): the P90
    sets as small dots, their centroids as large markers; optionally among collision-free gaits."""
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    cmap = plt.get_cmap("viridis")
    ns = result.n_modules
    for i, n in enumerate(ns):
        color = cmap(0.85 * i / max(len(ns) - 1, 1))
        opt = result.optimum(i, min_clearance_m=min_clearance_m)
        ax.scatter(opt.members[:, 1], opt.members[:, 0], s=10, color=color, alpha=0.35)
        # Shrinking markers of their own shape: centroids that coincide stay visible.
        ax.scatter(
            [opt.leg_deg],
            [opt.body_deg],
            s=200.0 - 140.0 * i / max(len(ns) - 1, 1),
            marker=MARKERS[i % len(MARKERS)],
            color=color,
            edgecolor="k",
            label=f"n = {n}",
            zorder=3 + i,
        )
    ax.set_xlim(result.leg_deg.min() - 2, result.leg_deg.max() + 2)
    ax.set_ylim(result.body_deg.min() - 2, result.body_deg.max() + 2)
    ax.set_xlabel("Θ_leg (deg)")
    ax.set_ylabel("Θ_body (deg)")
    where = "" if min_clearance_m is None else " (legs not crossing)"
    _single_value_ticks(ax, result)
    ax.set_title(f"Optimum per n: gaits ≥ 90th percentile{where}")
    ax.legend(fontsize=8, loc="best", title="centroid (small: ≥ P90)", title_fontsize=7)
    fig.tight_layout()
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Write `fig` as PNG to `path` (whatever its suffix) and close it, also when writing fails."""
    try:
        fig.savefig(path, dpi=DPI, format="png")
    finally:
        plt.close(fig)
    return path


def _hatch_cells(ax: Axes, result: SweepResult, cells: np.ndarray) -> None:
    """Hatch each heat-map cell where `cells` (Θ_body × Θ_leg) is True, edge to edge as
    imshow draws it, on any grid shape."""
    lb, bb = _half_cell(result.leg_deg), _half_cell(result.body_deg)
    for row, col in zip(*np.nonzero(cells), strict=True):
        leg, body = float(result.leg_deg[col]), float(result.body_deg[row])
        ax.add_patch(
            Rectangle((leg - lb, body - bb), 2 * lb, 2 * bb, fill=False, hatch=HATCH, linewidth=0)
        )


def _columns(count: int) -> int:
    """Panels a row: all of them up to MAX_COLUMNS, else as even rows as fit (4 → 2 × 2)."""
    if count <= MAX_COLUMNS:
        return count
    rows = math.ceil(count / MAX_COLUMNS)
    return math.ceil(count / rows)


def _single_value_ticks(ax: Axes, result: SweepResult) -> None:
    """An axis of a single grid value gets that value as its only tick (not 59.6 … 60.4)."""
    if result.leg_deg.size == 1:
        ax.set_xticks([float(result.leg_deg[0])])
    if result.body_deg.size == 1:
        ax.set_yticks([float(result.body_deg[0])])


def _half_cell(values: np.ndarray) -> float:
    """Half a heat-map cell along one axis (deg): half the grid step, 0.5 for one value."""
    return 0.5 * float(values[1] - values[0]) if values.size > 1 else 0.5


def _extent(result: SweepResult) -> tuple[float, float, float, float]:
    """imshow extent so that cell centres sit on the grid values (deg)."""
    lb, bb = _half_cell(result.leg_deg), _half_cell(result.body_deg)
    return (
        float(result.leg_deg[0]) - lb,
        float(result.leg_deg[-1]) + lb,
        float(result.body_deg[0]) - bb,
        float(result.body_deg[-1]) + bb,
    )
