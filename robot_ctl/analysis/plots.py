"""Figures of one analysed trial, like the paper's Fig. 1c–d and Fig. 3 (matplotlib, Agg).

- `motion_figure`: (c) the backbone (module markers) at snapshots coloured by time, with the CoG
  path and the model's; (d) CoG displacement and velocity along the direction of travel over
  time, with the quasi-static model's curves, the transient cycles shaded. A long trial shows
  its first 6 cycles (the per-cycle step lengths of all are in the report).
- `slip_figure`: for one foot (default the paper's "second foot from the left", module 2 left):
  (i) its stance trajectories relative to touchdown in the travel frame, coloured by stance
  progress, with the model's (at most 60); (ii) Ψ over time, measured (dots) and model (red), for
  its first 12 stances in the limit cycle (a long trial would be unreadable); (iii) the slip
  direction Ψ and magnitude profiles of every foot over the commanded gait phase, measured and
  model.

The servos follow their commands late (the body ~30 ms, the feet land and lift ~65 ms after
their commanded contact changes), so the model's curves are drawn delayed by the measured lag,
as each panel says: in (d) by the servos' lag (`MotionProfile.model_delay_s`), in
(ii) and (iii) by the feet's (`TrialAnalysis.feet_lag`, the stance windows behind the commanded
contacts). Undelayed, the overlay showed the servos' lag as a phase error of the model.
Every figure is titled with the gait, n and the trial name. `save_figure` writes PNG and SVG.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from robot_ctl.analysis.analyze import TrialAnalysis
from robot_ctl.analysis.stance import SIDES
from robot_ctl.atomic import Outputs, replaced_together
from robot_ctl.figures import plt

DPI = 110
SNAPSHOTS_PER_CYCLE = 8
MAX_SNAPSHOT_CYCLES = 6
MAX_PATH_POINTS = 20_000
MAX_STANCE_LINES = 60
MAX_PSI_STANCES = 12
MAX_PROFILE_POINTS = 6_000
MEASURED = "black"
MODEL = "tab:red"
MODEL_MOTION = "tab:blue"
FEET_LAG = "the feet's lag"
LEGEND_ROOM = 0.2  # of a profile's y range, above the data, for its legend
NOTE_ROOM = 0.09  # below the data, for the model-timing note
# Ψ's directions (the paper's: from the medial direction; + along travel), beside panel (ii)
PSI_WORDS = ["backward", "medial", "forward", "lateral", "backward"]
PI_WORDS_BAR = ["−π\nlateral", "−π/2\nbackward", "0\nmedial", "π/2\nforward", "π\nlateral"]
PI_TICKS = ([-math.pi, -math.pi / 2, 0.0, math.pi / 2, math.pi], ["−π", "−π/2", "0", "π/2", "π"])
PSI_TICKS = (
    [-math.pi / 2, 0.0, math.pi / 2, math.pi, 3 * math.pi / 2],
    ["−π/2", "0", "π/2", "π", "3π/2"],
)


def psi_shown(psi: np.ndarray) -> np.ndarray:
    """Ψ (rad) in [−π/2, 3π/2) for the time plot: sideways slip (0 and π) away from its edges,
    where (−π, π] split slip near π between the top and the bottom (review25E)."""
    return np.mod(psi + math.pi / 2, 2 * math.pi) - math.pi / 2


def title(analysis: TrialAnalysis) -> str:
    """`<gait> · n = <n> · <trial name>`."""
    trial = analysis.trial
    return f"{trial.gait.name} · n = {trial.n_modules} · {trial.name}"


def motion_figure(analysis: TrialAnalysis) -> Figure:
    """Fig. 1c–d: backbone trajectory; displacement and velocity with the model (see above)."""
    fig = plt.figure(figsize=(13.5, 4.4))
    # Fixed margins: `tight_layout` would cost a full extra draw (a second on a long trial).
    grid = fig.add_gridspec(
        1, 3, width_ratios=(1.25, 1, 1), left=0.065, right=0.985, bottom=0.12, top=0.84, wspace=0.32
    )
    ax_traj = fig.add_subplot(grid[0, 0])
    ax_disp = fig.add_subplot(grid[0, 1])
    ax_vel = fig.add_subplot(grid[0, 2])
    _trajectory(ax_traj, analysis)
    _profiles(ax_disp, ax_vel, analysis)
    fig.suptitle(title(analysis))
    return fig


def _window_end(a: TrialAnalysis) -> float:
    """End (s) of what Fig. 1c–d show: the gait, or its first MAX_SNAPSHOT_CYCLES cycles."""
    t_end = float(a.motion.t[-1]) if a.motion.t.size else 0.0
    return min(t_end, MAX_SNAPSHOT_CYCLES / a.trial.freq_hz)


def _trajectory(ax: plt.Axes, a: TrialAnalysis) -> None:
    track, cycles = a.track, a.cycles
    period = 1.0 / a.trial.freq_hz
    snap_end = _window_end(a)
    t_end = snap_end
    snaps = np.arange(0.0, snap_end + 1e-9, period / SNAPSHOTS_PER_CYCLE)
    rows = np.searchsorted(track.t, snaps).clip(0, track.t.size - 1)
    rows = rows[track.valid[rows]]
    cmap = plt.get_cmap("viridis")
    norm = plt.Normalize(0.0, max(t_end, 1e-9))
    segments = [track.centres[r] for r in rows]
    backbone = LineCollection(segments, cmap=cmap, norm=norm, linewidths=1.2, alpha=0.8)
    backbone.set_array(track.t[rows])
    ax.add_collection(backbone)
    ax.scatter(
        track.centres[rows, :, 0].ravel(),
        track.centres[rows, :, 1].ravel(),
        c=np.repeat(track.t[rows], a.trial.n_modules),
        cmap=cmap,
        norm=norm,
        s=6,
    )
    in_gait = (track.t >= 0) & (track.t <= t_end) & track.valid
    path = track.cog[in_gait]
    step = max(1, path.shape[0] // MAX_PATH_POINTS)
    ax.plot(path[::step, 0], path[::step, 1], color=MEASURED, lw=1.0, label="CoG (measured)")
    shown_tau = a.motion.tau[a.motion.t <= t_end]
    if a.prediction is not None and shown_tau.size:
        model_xy = a.prediction.pose_at(shown_tau)[:, :2]
        ax.plot(
            model_xy[:, 0],
            model_xy[:, 1],
            color=MODEL_MOTION,
            lw=1.0,
            ls="--",
            label="CoG (quasi-static model)",
        )
    fig = ax.figure
    fig.colorbar(backbone, ax=ax, label="time (s)", fraction=0.046, pad=0.02)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    shown = min(len(cycles), MAX_SNAPSHOT_CYCLES)
    of = f" of {len(cycles)}" if len(cycles) > shown else ""
    ax.set_title(f"(c) backbone, {shown}{of} cycle(s), every 1/{SNAPSHOTS_PER_CYCLE} cycle")
    ax.legend(loc="best", fontsize=7)


def _shade_transient(ax: plt.Axes, a: TrialAnalysis, t_end: float) -> None:
    c = a.cycles
    for k in range(len(c)):
        if c.t_start[k] > t_end:
            break
        if c.transient[k]:
            ax.axvspan(c.t_start[k], c.t_end[k], color="0.9", zorder=0)
        ax.axvline(c.t_start[k], color="0.8", lw=0.5, zorder=0)
    if len(c) and c.t_end[-1] <= t_end:
        ax.axvline(c.t_end[-1], color="0.8", lw=0.5, zorder=0)


def _profiles(ax_disp: plt.Axes, ax_vel: plt.Axes, a: TrialAnalysis) -> None:
    m = a.motion
    t_end = _window_end(a)
    for ax in (ax_disp, ax_vel):
        _shade_transient(ax, a, t_end)
    shown = m.t <= t_end + 1e-9
    every = max(1, int(shown.sum()) // MAX_PROFILE_POINTS)
    pick = np.flatnonzero(shown)[::every]
    t = m.t[pick]
    ax_disp.plot(t, 100 * m.displacement[pick], color=MEASURED, lw=1.2, label="measured")
    ax_vel.plot(t, 100 * m.velocity[pick], color=MEASURED, lw=1.0, label="measured")
    if m.model_displacement is not None and m.model_velocity is not None:
        ax_disp.plot(
            t,
            100 * m.model_displacement[pick],
            color=MODEL_MOTION,
            lw=1.0,
            ls="--",
            label="quasi-static model",
        )
        ax_vel.plot(
            t,
            100 * m.model_velocity[pick],
            color=MODEL_MOTION,
            lw=1.0,
            ls="--",
            label="quasi-static model",
        )
    ax_disp.set_xlabel("time (s)")
    ax_disp.set_ylabel("CoG displacement along travel (cm)")
    ax_disp.set_title(f"(d) displacement: {_step_words(a)}")
    ax_vel.set_xlabel("time (s)")
    ax_vel.set_ylabel("CoG velocity along travel (cm/s)")
    ax_vel.set_title("(d) velocity (shaded: transient)")
    if m.model_velocity is not None:
        for ax in (ax_disp, ax_vel):
            _model_timing(ax, f"model {_delayed(m.model_delay_s)}")
    for ax in (ax_disp, ax_vel):
        _make_room(ax, top=LEGEND_ROOM, bottom=NOTE_ROOM)
        ax.legend(loc="upper left", fontsize=7)


def _step_words(a: TrialAnalysis) -> str:
    """The step length for panel (d)'s title, or why there is none (never "nan cm/cycle")."""
    if math.isfinite(a.step_length_m):
        return f"{100 * a.step_length_m:.1f} cm/cycle ({a.step_length_bl:.3f} BL/cycle)"
    if a.transient_steps_m.size:
        return "transient only (no step length)"
    return "no step length (no cycle measured)"


def _make_room(ax: plt.Axes, top: float = 0.0, bottom: float = 0.0) -> None:
    """Widen the y range by `top` and `bottom` (fractions of it): bands without data for the
    legend (upper corner) and the model-timing note (lower right), which hid curves."""
    lo, hi = ax.get_ylim()
    span = hi - lo
    ax.set_ylim(lo - bottom * span, hi + top * span)


def _delayed(delay_s: float, lag: str = "the servos' lag") -> str:
    """Title words for a model drawn `delay_s` (s) behind the commands, by `lag`."""
    if delay_s == 0.0:
        return "at the commanded phase (lag not measured)"
    return f"{1e3 * delay_s:.0f} ms late ({lag})"


def _model_timing(ax: plt.Axes, text: str) -> None:
    """Say in the panel's lower right corner how the model curves are timed."""
    ax.text(0.99, 0.01, text, transform=ax.transAxes, ha="right", va="bottom", fontsize=7)


def _feet_delay_s(a: TrialAnalysis) -> float:
    """The delay (s) of the feet behind their commanded contacts (0 when unknown)."""
    return a.feet_lag.delay_s if a.feet_lag is not None else 0.0


def slip_figure(analysis: TrialAnalysis, module: int = 2, side: int = 0) -> Figure:
    """Fig. 3 for foot (`module` 1..n, `side` 0 left / 1 right) and the slip profiles of all."""
    n = analysis.trial.n_modules
    if not 1 <= module <= n or side not in (0, 1):
        raise ValueError(f"no foot module {module} side {side} on a {n}-module robot")
    fig = plt.figure(figsize=(12.5, 10.5))
    grid = fig.add_gridspec(
        3,
        2,
        height_ratios=(1.2, 1, 1),
        left=0.07,
        right=0.93,  # room for the right column's colourbar labels (BL/cycle was cut)
        bottom=0.05,
        top=0.93,
        hspace=0.32,
        wspace=0.25,
    )
    ax_foot = fig.add_subplot(grid[0, 0])
    ax_psi = fig.add_subplot(grid[0, 1])
    profile_axes = [fig.add_subplot(grid[r, c]) for r in (1, 2) for c in (0, 1)]
    _foot_paths(ax_foot, analysis, module, side)
    _psi_series(ax_psi, analysis, module, side)
    _slip_profiles(fig, profile_axes, analysis)
    fig.suptitle(f"{title(analysis)} — foot slip ({_foot_name(module, side)} in (i), (ii))")
    return fig


def _foot_paths(ax: plt.Axes, a: TrialAnalysis, module: int, side: int) -> None:
    slip = a.slip
    rows = slip.stance.of_foot(module, side)
    rows = rows[slip.included[rows]][:MAX_STANCE_LINES]
    cmap = plt.get_cmap("plasma")
    if rows.size:
        rel = slip.path[rows] - slip.path[rows, :1]  # (R, M + 1, 2) from touchdown
        travel = slip.travel[rows]
        left = np.stack((-travel[:, 1], travel[:, 0]), axis=-1)
        points = 100 * np.stack(
            (np.einsum("rmk,rk->rm", rel, travel), np.einsum("rmk,rk->rm", rel, left)), axis=-1
        )
        segments = np.stack((points[:, :-1], points[:, 1:]), axis=2).reshape(-1, 2, 2)
        progress = np.tile(np.linspace(0.0, 1.0, points.shape[1] - 1), rows.size)
        lines = LineCollection(list(segments), cmap=cmap, norm=plt.Normalize(0, 1), linewidths=1.2)
        lines.set_array(progress)
        ax.add_collection(lines)
        ax.plot(points[:, 0, 0], points[:, 0, 1], "o", color="k", ms=2)
    handles = []
    if rows.size:
        handles.append(Line2D([], [], color=cmap(0.6), lw=1.2, label="measured (colour: progress)"))
    if a.prediction is not None:
        model = 100 * a.prediction.foot_stance_path(module, side)
        if model.size:
            (line,) = ax.plot(
                model[:, 0], model[:, 1], color=MODEL, lw=1.5, ls="--", label="model", zorder=3
            )
            handles.append(line)
    if handles:
        ax.legend(handles=handles, loc="best", fontsize=7)
    if not rows.size:
        others = _feet_with_stances(a)
        ax.text(
            0.5,
            0.5,
            "no included stance of this foot\n"
            + (
                f"feet with some: {', '.join(others[:8])}\n(pass e.g. --foot {others[0]})"
                if others
                else ""
            ),
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=9,
            bbox={"facecolor": "w", "edgecolor": "0.7", "alpha": 0.85},
        )
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, 1))
    ax.figure.colorbar(sm, ax=ax, label="stance progress", fraction=0.046, pad=0.02)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("along travel (cm)")
    ax.set_ylabel("across travel, + left (cm)")
    ax.set_title(f"(i) foot {_foot_name(module, side)}: {rows.size} stance(s), from touchdown")


def _foot_name(module: int, side: int) -> str:
    """A foot as `--foot` takes it: "2L" for module 2's left (side 0) foot."""
    return f"{module}{SIDES[side][0].upper()}"


def _feet_with_stances(a: TrialAnalysis) -> list[str]:
    """The feet (e.g. "3L") with at least one included stance, in module order."""
    slip = a.slip
    feet = []
    for module in range(1, a.trial.n_modules + 1):
        for side in (0, 1):
            rows = slip.stance.of_foot(module, side)
            if slip.included[rows].any():
                feet.append(_foot_name(module, side))
    return feet


def _psi_series(ax: plt.Axes, a: TrialAnalysis, module: int, side: int) -> None:
    slip = a.slip
    rows = slip.stance.of_foot(module, side)
    rows = rows[slip.included[rows]][:MAX_PSI_STANCES]
    t = slip.t_mid[rows].ravel()
    psi = psi_shown(slip.psi[rows].ravel())
    ax.plot(t, psi, ".", color=MEASURED, ms=2.5, label="measured")
    if a.prediction is not None and rows.size:
        p = a.prediction
        gait = a.trial.gait_mask
        t_grid = np.linspace(float(slip.t[rows].min()), float(slip.t[rows].max()), 2000)
        delay = _feet_delay_s(a)
        tau = np.mod(
            np.interp(t_grid - delay, a.trial.t_cmd_s[gait], a.trial.cmd.phase[gait]), 2 * np.pi
        )
        # Piecewise constant on the model's phase intervals: no interpolation across ±π.
        cell = np.clip(np.searchsorted(p.tau_nodes, tau, side="right") - 1, 0, p.tau_mid.size - 1)
        model_psi = psi_shown(p.psi[cell, module - 1, side])
        jumps = np.abs(np.diff(model_psi, prepend=model_psi[:1])) > np.pi
        model_psi[jumps] = np.nan
        ax.plot(t_grid, model_psi, color=MODEL, lw=1.2, label="model", zorder=1)
    ax.set_yticks(*PSI_TICKS)
    # Room above the data for the legend, below for the model-timing note (they hid dots).
    ax.set_ylim(-math.pi / 2 - 0.75, 3 * math.pi / 2 + 1.3)
    words = ax.secondary_yaxis("right")
    words.set_yticks(PSI_TICKS[0], labels=PSI_WORDS, fontsize=7)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("slip angle Ψ (rad)")
    if not rows.size:
        _no_stance(ax, a, "of this foot")
        t_gait = a.trial.t_cmd_s[a.trial.gait_mask]
        if t_gait.size:
            ax.set_xlim(float(t_gait[0]), float(t_gait[-1]))
    elif a.prediction is not None:
        _model_timing(ax, f"model {_delayed(_feet_delay_s(a), FEET_LAG)}")
    ax.set_title(
        f"(ii) Ψ over time, {rows.size} stance(s) (0, π sideways; π/2, 3π/2 = −π/2 fore–aft)"
    )
    ax.legend(loc="upper right", fontsize=7)


def _no_stance(ax: plt.Axes, a: TrialAnalysis, which: str) -> None:
    """Say in an empty panel that it has no included stance, and why when the trial is
    transient only (the report's `excluded` lists the rest)."""
    why = (
        "the trial is transient only: no limit cycle"
        if a.transient_steps_m.size and not math.isfinite(a.step_length_m)
        else 'the report\'s "excluded" says why'
    )
    ax.text(
        0.5,
        0.5,
        f"no included stance {which}\n({why})",
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=9,
        bbox={"facecolor": "w", "edgecolor": "0.7", "alpha": 0.85},
    )


def _slip_profiles(fig: Figure, axes: list[plt.Axes], a: TrialAnalysis) -> None:
    n = a.trial.n_modules
    bins = a.profile.phase.size
    labels = [f"{i + 1}{s[0].upper()}" for i in range(n) for s in SIDES]
    measured_psi = a.profile.psi.reshape(2 * n, bins)
    measured_speed = a.profile.speed_bl.reshape(2 * n, bins)
    model_psi = model_speed = None
    delay = _feet_delay_s(a)
    if a.prediction is not None:
        mp, ms = a.prediction.profile(bins, 2 * math.pi * a.trial.freq_hz * delay)
        model_psi, model_speed = mp.reshape(2 * n, bins), ms.reshape(2 * n, bins)
    model_name = "model" if a.prediction is None else f"model, {_delayed(delay, FEET_LAG)}"
    speeds = [x for x in (measured_speed, model_speed) if x is not None and np.isfinite(x).any()]
    vmax = max((float(np.nanpercentile(x, 99)) for x in speeds), default=1.0) or 1.0
    panels = (
        (axes[0], measured_psi, "twilight", (-math.pi, math.pi), "(iii) Ψ measured", "Ψ (rad)"),
        (axes[1], model_psi, "twilight", (-math.pi, math.pi), f"(iii) Ψ {model_name}", "Ψ (rad)"),
        (
            axes[2],
            measured_speed,
            "magma",
            (0.0, vmax),
            "(iii) slip magnitude measured",
            "BL/cycle",
        ),
        (
            axes[3],
            model_speed,
            "magma",
            (0.0, vmax),
            f"(iii) slip magnitude {model_name}",
            "BL/cycle",
        ),
    )
    for ax, values, cmap, (lo, hi), name, unit in panels:
        data = np.full((2 * n, bins), np.nan) if values is None else values
        image = ax.imshow(
            np.ma.masked_invalid(data),
            aspect="auto",
            origin="upper",
            cmap=cmap,
            vmin=lo,
            vmax=hi,
            extent=(0.0, 1.0, 2 * n - 0.5, -0.5),
            interpolation="nearest",
        )
        ax.set_yticks(range(2 * n), labels, fontsize=7)
        ax.set_xlabel("gait phase τ_b / 2π")
        ax.set_ylabel("foot (module, side)")
        ax.set_title(name if values is not None else f"{name} (no model)")
        if values is not None and not np.isfinite(values).any():
            _no_stance(ax, a, "of any foot")
        bar = fig.colorbar(image, ax=ax, label=unit, fraction=0.046, pad=0.02)
        if cmap == "twilight":
            bar.set_ticks(PI_TICKS[0], labels=PI_WORDS_BAR)
            bar.ax.tick_params(labelsize=7)


def save_figure(fig: Figure, base: Path, outputs: Outputs | None = None) -> list[Path]:
    """Write `fig` as `<base>.png` and `<base>.svg`, close it, return the two paths. The files
    are replaced whole, together with the rest of `outputs` (`robot_ctl.atomic`) when given,
    else with each other: an interrupted write leaves the earlier files."""
    base.parent.mkdir(parents=True, exist_ok=True)
    paths = [base.parent / f"{base.name}.png", base.parent / f"{base.name}.svg"]
    try:
        with contextlib.nullcontext(outputs) if outputs else replaced_together() as into:
            for path in paths:
                into.write(path, lambda tmp: fig.savefig(tmp, dpi=DPI))
    finally:
        plt.close(fig)
    return paths


def write_trial_figures(
    analysis: TrialAnalysis,
    out_dir: Path,
    module: int = 2,
    side: int = 0,
    outputs: Outputs | None = None,
) -> list[Path]:
    """Write the motion and slip figures of a trial to `out_dir` (PNG + SVG), replaced together
    (with the rest of `outputs` when given); returns the paths."""
    stem = analysis.trial.name
    with contextlib.nullcontext(outputs) if outputs else replaced_together() as into:
        paths = save_figure(motion_figure(analysis), out_dir / f"{stem}_motion", into)
        paths += save_figure(slip_figure(analysis, module, side), out_dir / f"{stem}_slip", into)
    return paths
