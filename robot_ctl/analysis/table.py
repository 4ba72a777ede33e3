"""Many trials at once: one table row per trial, CSV, and the measured performance space.

`trial_row(analysis)` gives the row (gait, n, Θ_body, Θ_leg, ξ, surface, μ, cycles used, step
length mean ± std in cm and BL, the model's step length, slip statistics measured and predicted);
`error_row(path, error)` stands in for a trial that could not be analysed. `format_table` prints
them aligned, `write_csv` writes them. `heatmap_figure(rows)` draws, per n, the step length of the
trials over Θ_leg × Θ_body (gaits run several times are averaged) beside the model's performance
space on a grid covering them (`robot_ctl.model.performance.run_sweep`), on one colour scale, like
the paper's Fig. 4a.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO, cast

import numpy as np
from matplotlib.figure import Figure

from robot_ctl.analysis.analyze import TrialAnalysis, model_slip_of_feet, step_from
from robot_ctl.analysis.slip import stance_counts
from robot_ctl.atomic import Outputs, write_replacing
from robot_ctl.errors import DataError
from robot_ctl.figures import plt
from robot_ctl.gait.names import format_degrees

COLUMNS = (
    "trial",
    "gait",
    "n_modules",
    "body_deg",
    "leg_deg",
    "xi",
    "duty",
    "direction",
    "phase_lag_deg",
    "surface",
    "mu",
    "freq_hz",
    "cycles_used",
    "step_from",
    "step_cm_mean",
    "step_cm_std",
    "step_bl_mean",
    "step_bl_std",
    "model_step_bl",
    "step_ratio",
    "fore_aft_index",
    "model_fore_aft_index",
    "lateral_fraction",
    "model_lateral_fraction",
    "slip_path_bl_per_cycle",
    "model_slip_path_bl_per_cycle",
    "slip_feet_measured",
    "excluded_cycles",
    "excluded_stance_intervals",
    "excluded_mocap_frames",
    "recording",
    "notes",
    "error",
)
"""The CSV's columns (README, "Analysis of trials"): amplitudes in deg, step in cm and BL per
cycle, slip as in the single-trial report; `step_from` what the step is over ("limit cycle";
"transient only" for a trial whose only measured cycles are the from-rest transient: no step
and no slip, `robot_ctl.analysis.analyze.step_from`); `excluded_*` count cycles (partial and
invalid, not the transient), stance intervals and mocap frames left out; `recording` is
"complete", or "recovered" / "recovered, cut" for a file `robotctl recover` rebuilt (whole, or
from a recording a crash cut); `notes` joins the report's notes."""
TRANSIENT_ONLY = "transient only"
"""`step_from` of a trial whose only measured cycles are the from-rest transient (no step)."""
MODEL_GRID_STEP_DEG = 5.0
DEG_DIGITS = 6  # gait amplitudes in the rows: 60, not 59.99999999999999 from rad → deg
CSV_SIGNIFICANT = 10  # significant digits of the numbers in the CSV


def trial_row(analysis: TrialAnalysis, label: str | None = None) -> dict[str, object]:
    """The table row of one analysed trial (SI units except cm and deg where the name says);
    `label`: the trial's name in the table (default its file name without `.mcap`)."""
    trial = analysis.trial
    bl = trial.body_length_m
    model: dict[str, Any] | None = (
        analysis.prediction.summary if analysis.prediction is not None else None
    )
    model_slip: dict[str, Any] | None = model["slip"] if model else None
    # The model's slip kind over the same feet as the measured one (`model_slip_of_feet`).
    same_feet = (
        model_slip_of_feet(analysis.prediction, stance_counts(analysis.slip))
        if analysis.prediction is not None
        else None
    )
    slip: dict[str, Any] = analysis.robot_slip
    step, std = analysis.step_length_m, analysis.step_length_std_m
    return {
        "trial": label or trial.name,
        "gait": trial.gait.name,
        "n_modules": trial.n_modules,
        "body_deg": round(math.degrees(trial.gait.body_amp), DEG_DIGITS),
        "leg_deg": round(math.degrees(trial.gait.leg_amp), DEG_DIGITS),
        "xi": trial.gait.xi,
        "duty": trial.gait.duty,
        "direction": trial.gait.direction,
        "phase_lag_deg": round(math.degrees(trial.gait.contact_lag(trial.n_modules)), DEG_DIGITS),
        "surface": trial.surface or "",
        "mu": trial.mu,
        "freq_hz": trial.freq_hz,
        "cycles_used": int(analysis.limit_steps_m.size),
        "step_from": step_from(analysis),
        "step_cm_mean": 100 * step,
        "step_cm_std": 100 * std,
        "step_bl_mean": step / bl,
        "step_bl_std": std / bl,
        "model_step_bl": model["step_length_bl"] if model else None,
        "step_ratio": step / model["step_length_m"] if model and model["step_length_m"] else None,
        "fore_aft_index": slip["fore_aft_index"],
        "model_fore_aft_index": same_feet["fore_aft_index"] if same_feet else None,
        "lateral_fraction": slip["lateral_fraction"],
        "model_lateral_fraction": same_feet["lateral_fraction"] if same_feet else None,
        "slip_path_bl_per_cycle": slip["path_bl_per_cycle"],
        "model_slip_path_bl_per_cycle": model_slip["path_bl_per_cycle"] if model_slip else None,
        "slip_feet_measured": slip["feet_measured"],
        "excluded_cycles": _excluded(analysis, ("partial cycle", "cycle")),
        "excluded_stance_intervals": _excluded(analysis, ("stance intervals",)),
        "excluded_mocap_frames": sum(
            int(e.get("count", 0))
            for e in analysis.excluded
            if str(e["what"]).startswith("mocap frames")
        ),
        "recording": _recording(analysis),
        "notes": " | ".join(analysis.notes),
        "error": "",
    }


def _rebuilt(row: dict[str, object]) -> bool:
    """True for the row of a trial file `robotctl recover` rebuilt."""
    return row.get("recording") not in (None, "", "complete")


def _recording(analysis: TrialAnalysis) -> str:
    """How much of the recording the trial file holds (the `recording` column)."""
    trial = analysis.trial
    if not trial.recovered:
        return "complete"
    return "recovered, cut" if trial.cut_by_crash else "recovered"


def _excluded(analysis: TrialAnalysis, kinds: tuple[str, ...]) -> int:
    return sum(int(e.get("count", 0)) for e in analysis.excluded if e["what"] in kinds)


def on_the_model_map(row: dict[str, object]) -> bool:
    """Whether a row's gait is one of the model map's (`run_sweep`): ξ = 1, D = 0.5,
    head-to-tail waves and the paper's default body–leg lag; only those share its cells."""
    n = row.get("n_modules")
    if not isinstance(n, int) or not _finite(row.get("phase_lag_deg")):
        return False
    default_lag = (1.0 / n + 0.5) * 180.0
    return (
        row.get("xi") == 1.0
        and row.get("duty") == 0.5
        and row.get("direction") == "retrograde"
        and abs(float(row["phase_lag_deg"]) - default_lag) < 1e-6  # type: ignore[arg-type]
    )


def error_row(trial: Path | str, error: Exception) -> dict[str, object]:
    """A row for a trial that could not be analysed: its name (a path: the file name without
    `.mcap`; a string: used as it is) and the error's first line."""
    row: dict[str, object] = dict.fromkeys(COLUMNS)
    row["trial"] = trial.name.removesuffix(".mcap") if isinstance(trial, Path) else trial
    row["error"] = str(error).splitlines()[0]
    return row


def _cell(value: object, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def _spread(mean: object, std: object, digits: int) -> str:
    """The cell "mean ± std", or the mean alone where the spread was not measured (one cycle)."""
    if isinstance(std, float) and math.isfinite(std):
        return f"{_cell(mean, digits)} ± {_cell(std, digits)}"
    return _cell(mean, digits)


def _degrees(value: object) -> str:
    """An amplitude in degrees as the gait names it: 37.5 stays 37.5 (rounding had shown leg37.5
    and leg38 alike, and 22.5 as 22), whole degrees without decimals."""
    if isinstance(value, float) and math.isfinite(value):
        return format_degrees(round(value, 2))
    return _cell(value)


def format_table(rows: Sequence[dict[str, object]], encoding: str | None = None) -> str:
    """Aligned text table: trial, gait, n, Θ_body, Θ_leg, ξ, surface, μ, step ± std (cm, BL),
    model step (BL), fore–aft index and lateral fraction measured / model (over the measured
    feet); a recovered file's trial marked `*` and named below; a trial with only its from-rest
    transient measured shows "transient only" for its step; errors at the end. `encoding`:
    the stream's, where it cannot show every character (the columns are aligned as its
    backslash escapes print)."""
    header = (
        "trial",
        "gait",
        "n",
        "Θb°",
        "Θl°",
        "ξ",
        "surface",
        "μ",
        "cyc",
        "step cm",
        "step BL",
        "model BL",
        "ratio",
        "fore-aft meas/model",
        "lateral meas/model",
    )
    lines = [header]
    for r in rows:
        if r.get("error"):
            continue
        mark = " *" if _rebuilt(r) else ""
        only = r.get("step_from") == TRANSIENT_ONLY
        lines.append(
            (
                str(r["trial"]) + mark,
                str(r["gait"]),
                str(r["n_modules"]),
                _degrees(r["body_deg"]),
                _degrees(r["leg_deg"]),
                _cell(r["xi"], 2),
                str(r["surface"] or "-"),
                _cell(r["mu"], 2),
                str(r["cycles_used"]),
                TRANSIENT_ONLY if only else _spread(r["step_cm_mean"], r["step_cm_std"], 1),
                TRANSIENT_ONLY if only else _spread(r["step_bl_mean"], r["step_bl_std"], 3),
                _cell(r["model_step_bl"]),
                _cell(r["step_ratio"]),
                f"{_cell(r['fore_aft_index'], 2)}/{_cell(r['model_fore_aft_index'], 2)}",
                f"{_cell(r['lateral_fraction'], 2)}/{_cell(r['model_lateral_fraction'], 2)}",
            )
        )
    if encoding is not None:  # as the stream will print them: Θ as \u0398 on an ASCII one
        shown = [[c.encode(encoding, "backslashreplace").decode(encoding) for c in line]
                 for line in lines]  # fmt: skip
    else:
        shown = [list(line) for line in lines]
    widths = [max(len(line[i]) for line in shown) for i in range(len(header))]
    text = [
        "  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip()
        for line in shown
    ]
    marked = [
        r for r in rows if not r.get("error") and r.get("recording") not in (None, "complete")
    ]
    if marked:
        text.append(
            "* file rebuilt by robotctl recover: "
            + ", ".join(f"{r['trial']} ({r['recording']})" for r in marked)
        )
    for r in rows:
        if r.get("error"):
            text.append(f"{r['trial']}: not analysed: {r['error']}")
    return "\n".join(text)


def write_csv(
    rows: Sequence[dict[str, object]], path: Path, outputs: Outputs | None = None
) -> Path:
    """Write the rows with the columns of `COLUMNS` (empty cells for None/NaN, floats to 10
    significant digits), replaced whole (together with the rest of `outputs` when given,
    `robot_ctl.atomic`); OSError when the file cannot be written."""
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="", encoding="utf-8") as stream:
            write_csv_rows(rows, stream)

    if outputs is not None:
        outputs.write(path, write)
    else:
        write_replacing(path, write)
    return path


def write_csv_rows(rows: Sequence[dict[str, object]], stream: TextIO) -> None:
    """The rows as CSV with the columns of `COLUMNS` onto an open text `stream`."""
    writer = csv.DictWriter(stream, fieldnames=list(COLUMNS), extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: _csv_value(v) for k, v in r.items()})


def _csv_value(value: object) -> object:
    """A CSV cell: empty for None/NaN, floats to `CSV_SIGNIFICANT` significant digits."""
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.{CSV_SIGNIFICANT}g}" if math.isfinite(value) else ""
    return value


def _grid(maximum: float) -> np.ndarray:
    top = max(MODEL_GRID_STEP_DEG * math.ceil(maximum / MODEL_GRID_STEP_DEG), 30.0)
    return np.arange(0.0, top + 1e-9, MODEL_GRID_STEP_DEG)


def heatmap_figure(
    rows: Sequence[dict[str, object]], analyses: Sequence[TrialAnalysis] = ()
) -> Figure:
    """Measured (left) and model (right) step length (cm/cycle) over Θ_leg × Θ_body per n.

    Only gaits on the model's map (`on_the_model_map`) are drawn: one of another ξ, duty,
    direction or lag would share a cell with a different gait. The model panels use the
    geometry of the first analysed trial of each n; analysed rows without a limit-cycle step
    length (e.g. "transient only") are named in a note under the figure. Raises DataError
    (with the fix) when no such row has a step length.
    """
    from robot_ctl.model import RobotGeometry, run_sweep
    from robot_ctl.model.plots import STEP_CMAP, step_norm

    good = [r for r in rows if not r.get("error") and _finite(r.get("step_cm_mean"))]
    unmeasured = [  # analysed (they have a gait), with no step: `analyze` gives them an error
        f"{r['trial']} ({TRANSIENT_ONLY if r.get('step_from') == TRANSIENT_ONLY else 'no step'})"
        for r in rows
        if r.get("gait") is not None and not _finite(r.get("step_cm_mean"))
    ]
    if not good:
        raise DataError(
            "no analysed trial has a step length to draw",
            "analyse trials with mocap data over at least one whole gait cycle",
        )
    good = [r for r in good if on_the_model_map(r)]
    if not good:
        raise DataError(
            "no analysed trial has a gait of the model's map (xi 1, duty 0.5, head-to-tail "
            "waves, the default body-leg lag)",
            "include trials of named gaits (bodyX, legY, hybridX_Y), or compare these trials "
            "with `robotctl model step --gait FILE` one by one",
        )
    ns = sorted({int(cast(int, r["n_modules"])) for r in good})
    geometry_of: dict[int, RobotGeometry] = {}
    for a in analyses:
        geometry_of.setdefault(a.trial.n_modules, RobotGeometry.from_config(a.trial.robot))
    panels = []
    for n in ns:
        mine = [r for r in good if r["n_modules"] == n]
        gaits: dict[tuple[float, float], list[float]] = {}
        for r in mine:
            key = (round(cast(float, r["body_deg"]), 6), round(cast(float, r["leg_deg"]), 6))
            gaits.setdefault(key, []).append(cast(float, r["step_cm_mean"]))
        body = np.array([k[0] for k in gaits])
        leg = np.array([k[1] for k in gaits])
        body_grid, leg_grid = _grid(body.max()), _grid(leg.max())
        sweep = run_sweep([n], body_grid, leg_grid, geometry_of.get(n))
        panels.append(
            (n, mine, gaits, body, leg, body_grid, leg_grid, 100 * sweep.step_length_m[0])
        )
    # One scale for every panel, diverging about 0 (step length is signed: + head first), as
    # `model sweep`'s heat map: colours compare across n and between measured and model.
    norm = step_norm(
        *(model_cm for *_, model_cm in panels),
        *(np.array([v for g in gaits.values() for v in g]) for _, _, gaits, *_ in panels),
    )
    fig, axes = plt.subplots(len(ns), 2, figsize=(10.5, 4.2 * len(ns)), squeeze=False)
    for row_axes, (n, mine, gaits, body, leg, body_grid, leg_grid, model_cm) in zip(
        axes, panels, strict=True
    ):
        mean = np.array([np.mean(v) for v in gaits.values()])
        ax_m, ax_q = row_axes
        points = ax_m.scatter(leg, body, c=mean, s=180, cmap=STEP_CMAP, norm=norm, edgecolors="k")
        for x, y, v, key in zip(leg, body, mean, gaits, strict=True):
            ax_m.annotate(
                f"{v:.1f} (×{len(gaits[key])})",
                (x, y),
                textcoords="offset points",
                xytext=(0, 11),
                ha="center",
                fontsize=7,
            )
        ax_m.set_xlim(-2.5, leg_grid[-1] + 2.5)
        ax_m.set_ylim(-2.5, body_grid[-1] + 8.0)
        ax_m.set_title(f"n = {n}: measured ({len(mine)} trial{'s' if len(mine) != 1 else ''})")
        image = ax_q.imshow(
            model_cm,
            origin="lower",
            aspect="auto",
            cmap=STEP_CMAP,
            norm=norm,
            extent=(leg_grid[0] - 2.5, leg_grid[-1] + 2.5, body_grid[0] - 2.5, body_grid[-1] + 2.5),
            interpolation="nearest",
        )
        ax_q.scatter(leg, body, s=36, facecolors="none", edgecolors="k", linewidths=1.2)
        ax_q.set_title(f"n = {n}: quasi-static model (rings: the trials' gaits)")
        for ax in row_axes:
            ax.set_xlabel("Θ_leg (deg)")
            ax.set_ylabel("Θ_body (deg)")
        label = "step length (cm/cycle), + head first"
        fig.colorbar(points, ax=ax_m, label=label)
        fig.colorbar(image, ax=ax_q, label=label)
    fig.suptitle("Performance space: measured trials beside the model")
    fig.tight_layout()
    if unmeasured:
        fig.text(
            0.01,
            0.002,
            "not drawn, no limit-cycle step length: " + ", ".join(unmeasured),
            fontsize=7,
            va="bottom",
        )
    return fig


def _finite(value: object) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)
