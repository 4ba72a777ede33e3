"""`robotctl analyze`: slip analysis of recorded trials, with the plots and the model beside them.

- `robotctl analyze TRIAL.mcap [--out DIR] [--json]`: one trial's report (step length per cycle
  and over the limit cycle, slip per foot, the model's prediction, what was excluded), its JSON
  file and figures (PNG + SVG) in DIR (default: `<TRIAL>.analysis/` beside the trial).
- `robotctl analyze trials/*.mcap --table [--csv FILE]`: one row per trial.
- `robotctl analyze trials/*.mcap --heatmap [--out DIR]`: measured performance space beside the
  model's (`heatmap.png`/`.svg`).

Every trial given is analysed; one that cannot be (unreadable, shorter than a gait cycle, no step
length) is reported on stderr and the exit code is 8 at the end. Trials sharing a file name are
labelled by their directories (`day1/fixed`), and with `--out` written to `DIR/day1/`.
"""

from __future__ import annotations

import argparse
import errno
import glob
import json
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from robot_ctl.atomic import Outputs, failed_output, replaced_together
from robot_ctl.cli.terminal import narrow_encoding
from robot_ctl.errors import DataError, ExitCode, UsageError

if TYPE_CHECKING:  # imported lazily at run time: `robotctl --help` stays quick
    from robot_ctl.analysis.analyze import AnalysisOptions, TrialAnalysis
    from robot_ctl.analysis.markers import MarkerMap
    from robot_ctl.analysis.trial import Trial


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
    p.add_argument(
        "--out",
        metavar="DIR",
        help="where figures and reports go (default: TRIAL.analysis/ beside each trial; "
        "analysis/ for --heatmap)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--no-plots", action="store_true", help="do not draw the figures")
    p.add_argument("--table", action="store_true", help="one row per trial")
    p.add_argument("--csv", metavar="FILE", help="with --table: also write the rows as CSV")
    p.add_argument(
        "--heatmap", action="store_true", help="measured performance space beside the model's"
    )
    p.add_argument("--robot", metavar="FILE", help="robot YAML, instead of the one in the trial")
    p.add_argument(
        "--gait",
        help="the gait that ran, when the trial's metadata lacks it (on a trial that recorded "
        "another gait it is used with a warning)",
    )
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
        default=None,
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


def _options(args: argparse.Namespace) -> AnalysisOptions:
    from robot_ctl.analysis import AnalysisOptions

    if not (math.isfinite(args.max_gap_ms) and args.max_gap_ms > 0):
        raise UsageError(
            f"--max-gap-ms {args.max_gap_ms:g} must be a finite number > 0",
            "e.g. --max-gap-ms 50",
        )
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


def _markers(args: argparse.Namespace, n_hint: int | None) -> MarkerMap | str | None:
    if not args.markers:
        return None
    from robot_ctl.analysis.markers import parse_markers

    return parse_markers(args.markers, n_hint)


def _unique_paths(paths: list[Path]) -> list[Path]:
    """`paths` without repeats of the same file (a file named twice is analysed once)."""
    seen: set[str] = set()
    out: list[Path] = []
    for path in paths:
        key = os.path.realpath(path)  # Path.resolve raises on a symlink loop (Python < 3.13)
        if key not in seen:
            seen.add(key)
            out.append(path)
    return out


def trial_labels(paths: list[Path]) -> dict[Path, str]:
    """A distinct display name per trial: its file name without `.mcap`, or, for trials that
    share a name, as many of the directories above it as tell them apart (`day1/fixed`)."""
    names = {path: path.name.removesuffix(".mcap") for path in paths}
    labels = dict(names)
    for name in set(names.values()):
        group = [path for path in paths if names[path] == name]
        if len(group) < 2:
            continue
        # The directory as given, not resolved: reports go beside the path given (a symlink's
        # too), so that is where two trials clash (review18 4).
        parts = {path: path.absolute().parent.parts for path in group}
        if len(set(parts.values())) < len(group):  # `x.mcap` and `x` in one directory
            clash = [str(p) for p in group if list(parts.values()).count(parts[p]) > 1]
            raise UsageError(
                f"{' and '.join(clash)} would write the same report and figures "
                f"({name}.analysis, {name}_motion.png, ...) and share one name in a table",
                "rename one of them, or analyse them in separate runs with --out",
            )
        depth = 1
        while depth < max(len(p) for p in parts.values()):
            suffixes = {path: parts[path][-depth:] for path in group}
            if len(set(suffixes.values())) == len(group):
                break
            depth += 1
        for path in group:
            labels[path] = "/".join((*parts[path][-depth:], name)).lstrip("/")
    return labels


def _named(err: DataError, path: Path) -> DataError:
    """`err` with the trial's path in front of its message when the message does not name it."""
    if str(path) in err.message:
        return err
    return DataError(f"{path}: {err.message}", err.fix)


def _load(path: Path, args: argparse.Namespace, module: int | None) -> Trial:
    """Load one trial; checks --foot (`module`, None: no foot figure) against its modules and
    warns when --gait overrides."""
    from robot_ctl.analysis import load_trial

    try:
        trial = load_trial(path, robot=args.robot, gait=args.gait, markers=_markers(args, None))
    except DataError as err:
        raise _named(err, path) from None
    if module is not None and not 1 <= module <= trial.n_modules:
        raise UsageError(
            f"--foot {args.foot}: {path} has modules 1..{trial.n_modules}",
            "e.g. --foot 2L",
        )
    if trial.gait_override:
        print(f"robotctl analyze: warning: {path}: {trial.gait_override}", file=sys.stderr)
    return trial


def _analyze(
    path: Path, args: argparse.Namespace, options: AnalysisOptions, module: int | None
) -> TrialAnalysis:
    from robot_ctl.analysis import analyze_trial

    trial = _load(path, args, module)
    try:
        return analyze_trial(trial, options)
    except DataError as err:
        raise _named(err, path) from None


def run_analyze(args: argparse.Namespace) -> int:
    """Analyse the trials as the flags say; returns the exit code. Each trial is analysed even
    when another one fails; a trial that cannot be analysed (unreadable, or no step length could
    be measured) is reported on stderr and makes the exit code 8 at the end."""
    from robot_ctl.analysis.analyze import no_step_error

    paths = _unique_paths(_trial_paths(args.trials))
    options = _options(args)
    if args.foot is not None and (args.table or args.heatmap):
        raise UsageError(
            f"--foot {args.foot}: only a single trial's slip figure shows a foot; --table and "
            "--heatmap draw none",
            "drop --foot, or analyse the trials without --table for their figures",
        )
    module, side = _foot("2L" if args.foot is None else args.foot)
    if args.csv and not args.table:
        raise UsageError("--csv needs --table", "add --table")
    if args.out and args.table and not args.heatmap:
        raise UsageError(
            "--out with --table: the table writes no files there (only --csv FILE and "
            "--heatmap do)",
            "drop --out, or add --heatmap, or analyse the trials one by one for their reports",
        )
    if args.csv:
        _check_csv_target(Path(args.csv), paths)  # before minutes of analysis, not after
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise UsageError(
            f"--out {args.out} is a file, not a directory",
            "pass a directory (it is created if missing) with --out",
        )
    labels = trial_labels(paths)
    if args.table or args.heatmap:
        return _many(paths, labels, options, args)
    outputs: list[dict] = []
    errors: list[DataError | UsageError] = []
    for path in paths:
        try:
            analysis = _analyze(path, args, options, module)
        except (DataError, UsageError) as err:
            # In a batch a flag that does not fit one trial (--foot 5L on a 4-module robot) is
            # that trial's error, reported as the others' are; the rest is still analysed.
            if len(paths) == 1:
                raise
            errors.append(err)
            outputs.append({"path": str(path), "error": err.message, "fix": err.fix})
            print(f"robotctl analyze: error: {err}", file=sys.stderr)
            continue
        problem = no_step_error(analysis)
        outputs.append(_single(analysis, args, module, side, labels[path], problem))
        if problem is not None:
            errors.append(problem)
            if len(paths) > 1:
                print(f"robotctl analyze: error: {problem}", file=sys.stderr)
    if args.json:
        print(json.dumps(outputs[0] if len(outputs) == 1 else outputs, indent=2))
    if not errors:
        return int(ExitCode.OK)
    if len(paths) == 1:
        raise errors[0]
    print(f"robotctl analyze: {len(errors)} of {len(paths)} trials not analysed", file=sys.stderr)
    flag_errors = any(isinstance(err, UsageError) for err in errors)
    return int(ExitCode.USAGE if flag_errors else ExitCode.DATA)


def _out_dir(args: argparse.Namespace, trial: Trial, label: str) -> Path:
    """Where a trial's report and figures go: --out (in a sub-directory named after the
    directories that tell apart trials of the same name), else `<trial>.analysis/` beside it."""
    if not args.out:
        return trial.path.with_name(f"{trial.name}.analysis")
    out = Path(args.out)
    parent = label.rpartition("/")[0]
    return out / parent if parent else out


def _single(
    analysis: TrialAnalysis,
    args: argparse.Namespace,
    module: int,
    side: int,
    label: str,
    problem: DataError | None,
) -> dict:
    """Write one trial's figures and `<trial>.analysis.json` (with `error` and `fix` when no
    step length could be measured: `problem`), print its summary, return the report."""
    trial = analysis.trial
    out_dir = _out_dir(args, trial, label)
    report = analysis.to_dict()
    report["trial"]["label"] = label
    if problem is not None:
        report["error"], report["fix"] = problem.message, problem.fix
    files: list[str] = []
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        # The figures and the report replace an earlier analysis's together, or not at all.
        with replaced_together() as outputs:
            if not args.no_plots:  # matplotlib (~35 MB) imported only to plot
                from robot_ctl.analysis.plots import write_trial_figures

                written = write_trial_figures(analysis, out_dir, module, side, outputs)
                files = [str(p) for p in written]
            report_path = out_dir / f"{trial.name}.analysis.json"
            report["files"] = [*files, str(report_path)]
            text = json.dumps(report, indent=2) + "\n"
            outputs.write(report_path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    except OSError as err:
        fix = "pass a writable directory with --out"
        if err.errno == errno.ENAMETOOLONG:  # the files are named after the trial
            fix = f"copy or rename the trial to a shorter name (its {len(trial.name)} characters)"
        raise UsageError(
            f"--out {out_dir}: cannot write the report ({err.strerror or err})", fix
        ) from None
    if not args.json:
        print(format_summary(report))
    return report


def format_summary(report: dict) -> str:
    """Human-readable lines of a trial report."""
    t = report["trial"]
    lines = [
        f"{t.get('label') or t['name']}: {t['gait']['name']} on {t['n_modules']} modules "
        f"({t['robot']}), "
        f"{t['freq_hz']:g} Hz, surface {t['surface'] or '-'}"
        + (f", μ {t['mu']:g}" if t["mu"] is not None else ""),
    ]
    c = report["cycles"]
    step = report["step_length_m"]
    if step is None:
        why = c.get("no_limit_cycle_reason") or "no complete cycle has mocap poses at both ends"
        lines.append(f"  no step length: {why}")
    else:
        spread = (
            f" ± {100 * (report['step_length_std_m'] or 0):.2f}"
            if c["used_for_mean"] > 1
            else ""  # one cycle has no spread to show ("± 0.00" read as a perfect repeat)
        )
        lines.append(
            f"  step length {100 * step:+.2f}{spread} "
            f"cm/cycle ({report['step_length_bl']:+.3f} BL/cycle) over limit-cycle cycles "
            f"{c['limit'] or '-'}; transient {c['transient'] or '-'}"
            + ("" if c["limit_cycle_reached"] else " (no limit cycle: the steady cycles' mean)")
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
    comparison = report.get("comparison") or {}
    measured, total = s.get("feet_measured", 0), s.get("feet_total", 0)
    # Both models over the feet that were measured, like for like when some lack a stance:
    # said once for the two (it had been said of the first only).
    subset = f" (both models for the same {measured} feet)" if 0 < measured < total else ""

    def pair(key: str) -> str:
        got = s.get(key)
        shown = f"{got:.2f}" if got is not None else "-"
        model = comparison.get(f"model_{key}_measured_feet", ms.get(key) if ms else None)
        return shown + (f" (model {model:.2f})" if model is not None else "")

    lines.append(f"  feet from: {_feet_text(t)}")
    lines.append(
        f"  slip{_slip_caveat(report)}: fore-aft index {pair('fore_aft_index')}, lateral "
        f"fraction {pair('lateral_fraction')}{subset}, "
        f"{_path_text(s, ms, report.get('comparison'))}"
    )
    for item in report["excluded"]:
        if str(item["what"]).startswith("transient"):
            continue
        count = f"{item['count']} {item['what']}"
        what = f"cycle {item['cycle']}" if item["what"] == "cycle" else count
        lines.append(f"  excluded: {what}" + (f": {item['reason']}" if item.get("reason") else ""))
    for note in report["notes"]:
        lines.append(f"  note: {note}")
    for path in report.get("files", []):
        lines.append(f"  wrote {path}")
    return "\n".join(lines)


def _feet_text(trial: dict) -> str:
    """Where the report's feet and stance come from, in a few words (markers or kinematic)."""
    joints = trial.get("joints") or "commanded"
    if str(trial.get("feet_from", "")).startswith("foot markers"):
        feet = "foot markers"
    else:
        feet = f"kinematic (module markers + {joints} joint angles + geometry)"
    return f"{feet}; stance from the {trial.get('stance_from', 'commanded contacts')}"


def _slip_caveat(report: dict) -> str:
    """A word after "slip" when its figures rest on an assumed servo lag (see the notes)."""
    from robot_ctl.analysis.joints import ASSUMED_LAG_NOTE

    if any(str(note).startswith(ASSUMED_LAG_NOTE) for note in report.get("notes", [])):
        return " (estimates: servo lag assumed, not measured; see the notes)"
    return ""


def _path_text(s: dict, ms: dict | None, comparison: dict | None) -> str:
    """The slip-path part of the summary: over all feet when every foot was measured, else over
    the measured feet beside the model's path of the same feet."""
    measured, total = s.get("feet_measured", 0), s.get("feet_total", 0)
    intervals = f"over {s['stance_intervals']} stance intervals"
    model_all = ms.get("path_bl_per_cycle") if ms else None
    if measured == total and s.get("path_bl_per_cycle") is not None:
        model = f" (model {model_all:.2f})" if model_all is not None else ""
        return f"path {s['path_bl_per_cycle']:.2f}{model} BL/cycle, {intervals} of all {total} feet"
    if not measured:
        model = f" (model {model_all:.2f})" if model_all is not None else ""
        return f"path -{model} BL/cycle, {intervals}"
    same = (comparison or {}).get("model_path_bl_per_cycle_measured_feet")
    model = f" (model {same:.2f} for the same feet)" if same is not None else ""
    return (
        f"path over all {total} feet unknown: only {measured} of {total} feet have a whole "
        f"stance in the cycles used; those {measured} feet: "
        f"{s['path_bl_per_cycle_measured_feet']:.2f}{model} BL/cycle, {intervals}"
    )


def _many(
    paths: list[Path], labels: dict[Path, str], options: AnalysisOptions, args: argparse.Namespace
) -> int:
    from robot_ctl.analysis.analyze import no_step_error
    from robot_ctl.analysis.plots import save_figure
    from robot_ctl.analysis.table import (
        error_row,
        format_table,
        heatmap_figure,
        on_the_model_map,
        trial_row,
    )

    rows, failed, flag_errors = [], 0, 0
    # The heat map takes each n's robot geometry from its first analysis; keeping every one
    # held ~32 MB per 2-minute trial to the end of a batch.
    first_of_n: dict[int, TrialAnalysis] = {}
    for path in paths:
        analysis = None
        try:
            analysis = _analyze(path, args, options, None)  # a table draws no foot figure
            problem = no_step_error(analysis)
            if problem is not None:
                raise problem
        except (DataError, UsageError) as err:
            # A flag that does not fit one trial (--feet markers on one without foot markers)
            # is that trial's error: the other rows are still made, and the exit code is 2.
            failed += 1
            flag_errors += isinstance(err, UsageError)
            row = error_row(labels[path], err)
            if analysis is not None:  # analysed, with no step length: its gait, n, μ, ... stay
                row = {**trial_row(analysis, labels[path]), "error": row["error"]}
            rows.append(row)
            print(f"robotctl analyze: error: {err}", file=sys.stderr)
            continue
        if args.heatmap:
            first_of_n.setdefault(analysis.trial.n_modules, analysis)
        rows.append(trial_row(analysis, labels[path]))
        del analysis  # before the next trial is loaded
    written: list[str] = []
    figure = None
    out_dir = Path(args.out or "analysis")
    if args.heatmap:  # drawn before any file is written: the table and the map go together
        off_map = [str(r["trial"]) for r in rows if not r.get("error") and not on_the_model_map(r)]
        if off_map:
            print(
                f"robotctl analyze: --heatmap leaves out {len(off_map)} trial(s) whose gait is "
                "not on the model's map (xi 1, duty 0.5, head-to-tail waves, the default "
                f"body-leg lag): {', '.join(off_map)}; compare them with `robotctl model step`",
                file=sys.stderr,
            )
        try:
            figure = heatmap_figure(rows, list(first_of_n.values()))
        except DataError as err:
            raise DataError(f"--heatmap: {err.message}", err.fix) from None
    try:
        with replaced_together() as outputs:
            if args.csv and _is_own_stdout(Path(args.csv)):
                from robot_ctl.analysis.table import write_csv_rows

                write_csv_rows(rows, sys.stdout)  # a reopened /dev/stdout would truncate it
                written.append(args.csv)
            elif args.csv:
                written.append(str(_write_csv(rows, Path(args.csv), outputs)))
            if figure is not None:
                written += [str(p) for p in save_figure(figure, out_dir / "heatmap", outputs)]
    except OSError as err:  # writing the heat map, or moving either into place
        csv = Path(args.csv) if args.csv else None
        if csv is not None and failed_output(err, [csv]) is not None:
            raise UsageError(
                f"--csv {csv}: cannot write the table ({err.strerror or err})",
                "pass a writable file path with --csv",
            ) from None
        raise UsageError(
            f"--out {out_dir}: cannot write the heatmap ({err.strerror or err})",
            "pass a writable directory with --out",
        ) from None
    if args.json:
        from robot_ctl.analysis.analyze import json_safe

        print(json.dumps({"rows": json_safe(rows), "files": written}, indent=2))
    else:
        if args.table:
            print(format_table(rows, narrow_encoding(sys.stdout)))
        for name in written:
            print(f"wrote {name}")
    if failed:
        print(f"robotctl analyze: {failed} of {len(paths)} trials not analysed", file=sys.stderr)
    if flag_errors:
        return int(ExitCode.USAGE)
    return int(ExitCode.DATA if failed else ExitCode.OK)


def _is_mcap(path: Path) -> bool:
    """True when `path` is an existing file that starts with the MCAP magic (a trial file)."""
    from robot_ctl.record.reader import check_mcap_magic

    if not path.is_file():
        return False
    try:
        check_mcap_magic(path)
    except DataError:
        return False
    return True


def _check_csv_target(path: Path, trials: list[Path]) -> None:
    """UsageError when `--csv` names a directory, one of the trials given, or any MCAP file: the
    table must never be written over a recording; nor a file named "-", meant as stdout.
    This command's own stdout (/dev/stdout, also redirected to a file) is written to as it is."""
    if _is_own_stdout(path):
        return
    if str(path) == "-":
        raise UsageError(
            "--csv -: analyze takes no '-' for stdout (it would write a file named '-')",
            "give a file name, e.g. --csv table.csv; --csv /dev/stdout prints the CSV",
        )
    if path.is_dir():
        raise UsageError(
            f"--csv {path} is a directory, not a file",
            f"give a file name, e.g. {path / 'table.csv'}",
        )
    target = os.path.realpath(path)
    named_mcap = path.suffix.lower() == ".mcap"  # the next `analyze DIR/*.mcap` would read it
    if any(target == os.path.realpath(trial) for trial in trials) or _is_mcap(path) or named_mcap:
        raise UsageError(
            f"--csv {path} is (or is named as) a trial file: the table must not be written there",
            f"give a new file name, e.g. {path.with_name('table.csv')}",
        )
    first = _first_line(path)
    if first is not None and first and not first.startswith(TABLE_CSV_START):
        raise UsageError(
            f"--csv {path} exists and is not a table analyze wrote (it begins "
            f"{first[:60]!r}): writing the table would replace it",
            f"give a new file name, e.g. {path.with_name('table.csv')}, or delete {path} first",
        )


TABLE_CSV_START = "trial,gait,"  # the first columns of `robot_ctl.analysis.table.COLUMNS`


def _first_line(path: Path) -> str | None:
    """The first line of the plain file `path` that is not blank (in its first 4 KiB,
    undecodable bytes replaced), "" for a file of nothing but white space, None where there
    is no plain file to read."""
    if not path.is_file():
        return None
    try:
        with path.open("rb") as stream:
            head = stream.read(4096)
    except OSError:
        return None  # written later, or refused with the reason then
    lines = head.decode("utf-8", "replace").lstrip("\ufeff").splitlines()
    return next((line for line in lines if line.strip()), "")


def _is_own_stdout(path: Path) -> bool:
    """Whether `path` is the file this process's stdout writes to (/dev/stdout, a pipe, or
    the file a `> out.txt` made): reopening it would truncate what was printed already."""
    try:
        mine = os.fstat(sys.stdout.fileno())
        theirs = os.stat(path)
    except (OSError, ValueError, AttributeError):
        return False  # no stdout with a descriptor (captured in-process), or no such file
    return (mine.st_dev, mine.st_ino) == (theirs.st_dev, theirs.st_ino)


def _write_csv(rows: list[dict], path: Path, outputs: Outputs) -> Path:
    """`write_csv` into `outputs`, with a file that cannot be written reported as a UsageError
    naming it (the target was checked by `_check_csv_target` before the analysis)."""
    from robot_ctl.analysis.table import write_csv

    try:
        return write_csv(rows, path, outputs)
    except OSError as err:
        raise UsageError(
            f"--csv {path}: cannot write the table ({err.strerror or err})",
            "pass a writable file path with --csv",
        ) from None
