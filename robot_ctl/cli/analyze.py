"""`robotctl analyze`: slip analysis of recorded trials, with the plots and the model beside them.

- `robotctl analyze TRIAL.mcap [--out DIR] [--json]`: one trial's report (step length per cycle
  and over the limit cycle, slip per foot, the model's prediction, what was excluded), its JSON
  file and figures (PNG + SVG) in DIR (default: `<TRIAL>.analysis/` beside the trial).
- `robotctl analyze trials/*.mcap --table [--csv FILE]`: one row per trial.
- `robotctl analyze trials/*.mcap --heatmap [--out DIR]`: measured performance space beside the
  model's (`heatmap.png`/`.svg`).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import sys
from pathlib import Path

from robot_ctl.errors import DataError, ExitCode, RobotCtlError, UsageError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `robotctl analyze`."""
    p = subparsers.add_parser(
        "analyze",
        help="step length, cycles and foot slip of recorded trials, with plots and the model",
        description="Analyse trial files recorded with `robotctl run --record`: CoG trajectory, "
        "cycles (transient and limit cycle), step length per cycle, stance intervals, each foot's "
        "slip angle Ψ and magnitude, and the quasi-static model's prediction for the same gait "
        "and robot. Writes a JSON report and figures per trial.",
    )
    p.add_argument("trials", nargs="+", metavar="TRIAL.mcap", help="trial file(s) or glob(s)")
    p.add_argument("--out", metavar="DIR", help="where figures and reports go")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--table", action="store_true", help="one row per trial")
    p.add_argument("--csv", metavar="FILE", help="with --table: also write the rows as CSV")
    p.add_argument(
        "--heatmap", action="store_true", help="measured performance space beside the model's"
    )
    p.add_argument("--robot", metavar="FILE", help="robot YAML, instead of the one in the trial")
    p.add_argument("--gait", help="the gait that ran, when the trial's metadata lacks it")
    p.add_argument(
        "--markers",
        metavar="IDS",
        help="marker id of each module from the head (ID1,...,IDn), or 'plain' / 'rigid' "
        "(default: trial metadata, else detected)",
    )
    p.add_argument(
        "--up-axis", choices=("auto", "x", "y", "z"), default="auto", help="Motive's vertical"
    )
    p.add_argument(
        "--joints",
        choices=("auto", "commanded", "measured"),
        default="auto",
        help="joint angles and stance from the /state readback (measured) or /cmd (commanded); "
        "auto: measured when every servo was read back",
    )
    p.add_argument(
        "--feet",
        choices=("auto", "markers", "kinematic"),
        default="auto",
        help="foot tips from foot markers, or from module markers + joint angles + geometry "
        "(auto: foot markers when the trial has them)",
    )
    p.add_argument(
        "--transient",
        type=int,
        metavar="N",
        help="treat the first N cycles as the transient (default: convergence rule)",
    )
    p.add_argument(
        "--max-gap-ms",
        type=float,
        default=50.0,
        help="bridge mocap gaps up to this long (default 50 ms)",
    )
    p.add_argument(
        "--foot",
        default="2L",
        help="foot of the stance-trajectory plot: module and L/R (default 2L, the paper's)",
    )
    p.add_argument("--no-model", action="store_true", help="skip the model prediction")
    p.set_defaults(func=run_analyze)


def _trial_paths(patterns: list[str]) -> list[Path]:
    paths: list[Path] = []
    for pattern in patterns:
        if any(ch in pattern for ch in "*?["):
            found = sorted(glob.glob(pattern))
            if not found:
                raise UsageError(f"no trial file matches {pattern!r}", "check the pattern")
            paths.extend(Path(f) for f in found)
        else:
            paths.append(Path(pattern))
    return paths


def _foot(text: str) -> tuple[int, int]:
    word = text.strip().upper()
    if len(word) >= 2 and word[-1] in "LR" and word[:-1].isdigit():
        return int(word[:-1]), 0 if word[-1] == "L" else 1
    raise UsageError(f"--foot {text!r}: expected a module number and L or R", "e.g. --foot 2L")


def _options(args: argparse.Namespace):  # -> AnalysisOptions
    from robot_ctl.analysis import AnalysisOptions

    if not (math.isfinite(args.max_gap_ms) and args.max_gap_ms >= 0):
        raise UsageError(f"--max-gap-ms {args.max_gap_ms:g} must be >= 0", "e.g. --max-gap-ms 50")
    if args.transient is not None and args.transient < 0:
        raise UsageError(f"--transient {args.transient} must be >= 0", "e.g. --transient 1")
    return AnalysisOptions(
        up_axis=args.up_axis,
        joints=args.joints,
        feet=args.feet,
        max_gap_s=args.max_gap_ms / 1000.0,
        transient_cycles=args.transient,
        model=not args.no_model,
    )


def _markers(args: argparse.Namespace, n_hint: int | None):  # -> MarkerMap | str | None
    if not args.markers:
        return None
    word = args.markers.strip().lower()
    if word in ("plain", "rigid"):
        return word
    from robot_ctl.analysis.markers import MarkerMap

    try:
        ids = tuple(int(part) for part in word.split(",") if part.strip())
    except ValueError:
        raise UsageError(
            f"--markers {args.markers!r}: not a list of marker ids",
            "e.g. --markers 65537,131073,196609 or --markers plain",
        ) from None
    if len(set(ids)) != len(ids) or (n_hint is not None and len(ids) != n_hint):
        raise UsageError(f"--markers {args.markers!r}: need one distinct id per module")
    return MarkerMap(ids, None, "--markers")


def run_analyze(args: argparse.Namespace) -> int:
    """Analyse the trials as the flags say; returns the exit code."""
    from robot_ctl.analysis import analyze_trial

    paths = _trial_paths(args.trials)
    options = _options(args)
    module, side = _foot(args.foot)
    if args.csv and not args.table:
        raise UsageError("--csv needs --table", "add --table")
    many = args.table or args.heatmap
    if not many:
        outputs = []
        for path in paths:
            analysis = analyze_trial(
                path, options, robot=args.robot, gait=args.gait, markers=_markers(args, None)
            )
            outputs.append(_single(analysis, args, module, side))
        if args.json:
            print(json.dumps(outputs[0] if len(outputs) == 1 else outputs, indent=2))
        return int(ExitCode.OK)
    return _many(paths, options, args)


def _single(analysis, args: argparse.Namespace, module: int, side: int) -> dict:
    from robot_ctl.analysis.plots import write_trial_figures

    trial = analysis.trial
    out_dir = Path(args.out) if args.out else trial.path.with_name(f"{trial.name}.analysis")
    report = analysis.to_dict()
    files: list[str] = []
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        if not args.no_plots:
            if not 1 <= module <= trial.n_modules:
                raise UsageError(
                    f"--foot {args.foot}: the robot has modules 1..{trial.n_modules}",
                    "e.g. --foot 2L",
                )
            files = [str(p) for p in write_trial_figures(analysis, out_dir, module, side)]
        report_path = out_dir / f"{trial.name}.analysis.json"
        report["files"] = [*files, str(report_path)]
        report_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise UsageError(
            f"--out {out_dir}: cannot write the report ({err.strerror or err})",
            "pass a writable directory with --out",
        ) from None
    if not args.json:
        print(format_summary(report))
    return report


def format_summary(report: dict) -> str:
    """Human-readable lines of a trial report."""
    t = report["trial"]
    lines = [
        f"{t['name']}: {t['gait']['name']} on {t['n_modules']} modules ({t['robot']}), "
        f"{t['freq_hz']:g} Hz, surface {t['surface'] or '-'}"
        + (f", μ {t['mu']:g}" if t["mu"] is not None else ""),
    ]
    c = report["cycles"]
    step = report["step_length_m"]
    if step is None:
        lines.append("  no complete cycle with mocap: no step length")
    else:
        lines.append(
            f"  step length {100 * step:+.2f} ± {100 * (report['step_length_std_m'] or 0):.2f} "
            f"cm/cycle ({report['step_length_bl']:+.3f} BL/cycle) over limit-cycle cycles "
            f"{c['limit'] or '-'}; transient {c['transient'] or '-'}"
            + ("" if c["limit_cycle_reached"] else " (no limit cycle: mean over all cycles)")
        )
    for row in report["per_cycle"]:
        value = row["step_length_m"]
        shown = f"{100 * value:+.2f} cm" if value is not None else "excluded"
        lines.append(
            f"    cycle {row['cycle']}: {shown} [{row['phase']}]"
            + (f" {row['excluded_reason']}" if row["excluded_reason"] else "")
        )
    m = report["model"]
    if m is not None:
        ratio = report["comparison"]["step_length_ratio"]
        lines.append(
            f"  model: {100 * m['step_length_m']:+.2f} cm/cycle ({m['step_length_bl']:+.3f} "
            f"BL/cycle)" + (f", measured/model {ratio:.3f}" if ratio is not None else "")
        )
    s = report["slip"]
    ms = m["slip"] if m is not None else None

    def pair(key: str) -> str:
        got = s.get(key)
        shown = f"{got:.2f}" if got is not None else "-"
        return shown + (f" (model {ms[key]:.2f})" if ms and ms.get(key) is not None else "")

    lines.append(
        f"  slip: fore-aft index {pair('fore_aft_index')}, lateral fraction "
        f"{pair('lateral_fraction')}, path {pair('path_bl_per_cycle')} BL/cycle, over "
        f"{s['stance_intervals']} stance intervals"
    )
    for item in report["excluded"]:
        if str(item["what"]).startswith("transient"):
            continue
        lines.append(
            f"  excluded: {item['count']} {item['what']}"
            + (f": {item['reason']}" if item.get("reason") else "")
        )
    for note in report["notes"]:
        lines.append(f"  note: {note}")
    for path in report.get("files", []):
        lines.append(f"  wrote {path}")
    return "\n".join(lines)


def _many(paths: list[Path], options, args: argparse.Namespace) -> int:
    from robot_ctl.analysis import analyze_trial
    from robot_ctl.analysis.plots import save_figure
    from robot_ctl.analysis.table import (
        error_row,
        format_table,
        heatmap_figure,
        trial_row,
        write_csv,
    )

    rows, analyses, failed = [], [], 0
    for path in paths:
        try:
            analysis = analyze_trial(
                path, options, robot=args.robot, gait=args.gait, markers=_markers(args, None)
            )
        except RobotCtlError as err:
            failed += 1
            rows.append(error_row(path, err))
            print(f"robotctl analyze: {path}: {err}", file=sys.stderr)
            continue
        analyses.append(analysis)
        rows.append(trial_row(analysis))
    written: list[str] = []
    if args.csv:
        written.append(str(write_csv(rows, Path(args.csv))))
    if args.heatmap:
        out_dir = Path(args.out or "analysis")
        try:
            figure = heatmap_figure(rows, analyses)
        except ValueError as err:
            raise DataError(f"--heatmap: {err}", "analyse trials that have mocap data") from None
        written += [str(p) for p in save_figure(figure, out_dir / "heatmap")]
    if args.json:
        from robot_ctl.analysis.analyze import json_safe

        print(json.dumps({"rows": json_safe(rows), "files": written}, indent=2))
    else:
        if args.table:
            print(format_table(rows))
        for path in written:
            print(f"wrote {path}")
    return int(ExitCode.DATA if failed else ExitCode.OK)
