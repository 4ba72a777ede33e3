"""PNG figures of the performance space (paper Fig. 4a heat maps, Fig. 4b optima), Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Rectangle

from robot_ctl.hal.units import STALL_TORQUE_NM
from robot_ctl.model.performance import SweepResult
from robot_ctl.model.torques import STABLE_LOAD_FRACTION

DPI = 110
HATCH = "////"  # over the gaits whose servos need more than 1/5 of stall


def heatmap_figure(result: SweepResult, min_clearance_m: float | None = 0.0) -> Figure:
    """Step length (cm/cycle) over Θ_body × Θ_leg, one panel per n, with iso-lines, the gaits
    above the 90th percentile (white dots), their centroid (star), a red dashed line around
    the gaits whose neighbouring legs never cross in the plane (clearance > `min_clearance_m`),
    and hatching over those whose servos need more than 1/5 of the AX-12A's stall torque (the
    e-manual's limit for stable motion). A grid with a single Θ_body or Θ_leg value
    (or a flat step length) gets no iso-lines."""
    count = len(result.n_modules)
    fig, axes = plt.subplots(1, count, figsize=(4.6 * count, 4.2), squeeze=False)
    for i, ax in enumerate(axes[0]):
        values = 100.0 * result.step_length_m[i]
        extent = _extent(result)
        image = ax.imshow(
            values,
            origin="lower",
            aspect="auto",
            extent=extent,
            cmap="viridis",
            interpolation="nearest",
        )
        contourable = result.body_deg.size > 1 and result.leg_deg.size > 1
        if contourable and np.ptp(values) > 0:
            ax.contour(
                result.leg_deg, result.body_deg, values, levels=8, colors="w", linewidths=0.5
            )
        fig.colorbar(image, ax=ax, label="step length (cm/cycle)")
        opt = result.optimum(i)
        ax.scatter(opt.members[:, 1], opt.members[:, 0], s=8, c="w", label="≥ P90")
        ax.scatter([opt.leg_deg], [opt.body_deg], marker="*", s=160, c="r", label="P90 centroid")
        if min_clearance_m is not None:
            clear = result.leg_clearance_m[i]
            crossing = (clear <= min_clearance_m).any() and (clear > min_clearance_m).any()
            if contourable and crossing:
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
        _hatch_cells(ax, result, over)

        geo = result.geometries[i]
        ax.set_title(f"n = {result.n_modules[i]} (BL {100 * geo.body_length_m:.0f} cm)")
        ax.set_xlabel("Θ_leg (deg)")
        ax.set_ylabel("Θ_body (deg)")
        handles, _ = ax.get_legend_handles_labels()
        if over.any():
            handles.append(Patch(facecolor="none", hatch=HATCH, label="servo > 1/5 stall"))
        ax.legend(handles=handles, loc="upper right", fontsize=7)
    fig.suptitle(
        "Quasi-static step length (red dashed: below/left of it neighbouring legs never cross)\n"
        f"hatched: a servo needs more than 1/5 of the AX-12A's stall torque (μ {result.mu:g}, "
        f"{result.geometries[0].module_mass_kg:g} kg per module)",
        fontsize=9,
    )
    fig.tight_layout()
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
        ax.scatter(
            [opt.leg_deg], [opt.body_deg], s=120, color=color, edgecolor="k", label=f"n = {n}"
        )
    ax.set_xlim(result.leg_deg.min() - 2, result.leg_deg.max() + 2)
    ax.set_ylim(result.body_deg.min() - 2, result.body_deg.max() + 2)
    ax.set_xlabel("Θ_leg (deg)")
    ax.set_ylabel("Θ_body (deg)")
    where = "" if min_clearance_m is None else " (legs not crossing)"
    ax.set_title(f"Optimum per n: gaits ≥ 90th percentile{where}")
    ax.legend(fontsize=8)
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
