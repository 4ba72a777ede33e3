"""`robotctl gait list` and `robotctl gait show`: the presets, the name grammar, sampled gaits."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import TextIO

import numpy as np

from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.gait import (
    GRAMMAR,
    GaitGenerator,
    GaitParams,
    GaitSamples,
    format_degrees,
    list_gaits,
    parse_gait,
    require_resolved_wave,
)

MIN_MODULES, MAX_MODULES = 3, 8  # the robots'; fewer cannot show one spatial wave
DEFAULT_SAMPLES = 100
MAX_SAMPLES = 1_000_000


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `gait list` and `gait show` to the `robotctl` sub-commands."""
    gait = subparsers.add_parser("gait", help="list gaits, or print one sampled over a cycle")
    actions = gait.add_subparsers(dest="gait_command", metavar="ACTION")
    gait.set_defaults(func=lambda _args: _print_help(gait))

    listing = actions.add_parser("list", help="the preset gaits and the gait name grammar")
    listing.set_defaults(func=run_list)

    show = actions.add_parser(
        "show",
        help="joint targets (rad) and contacts of one gait cycle, as CSV or JSON",
        description=(
            "Sample a gait at phases 2πk/K, k = 0..K-1, on a robot of N modules. CSV columns: "
            "phase, body_2..body_N, leg_l_1..leg_l_N, leg_r_1..leg_r_N, contact_l_1..contact_l_N, "
            "contact_r_1..contact_r_N (angles in rad, contacts 0/1)."
        ),
    )
    show.add_argument(
        "gait", metavar="NAME", help="body<deg>, leg<deg>, hybrid<b>_<l> or FILE.yaml"
    )
    show.add_argument(
        "--modules",
        "-n",
        type=int,
        required=True,
        metavar="N",
        help=f"number of modules, {MIN_MODULES}..{MAX_MODULES}",
    )
    show.add_argument(
        "--samples",
        "-k",
        type=int,
        default=DEFAULT_SAMPLES,
        metavar="K",
        help=f"samples per cycle (default {DEFAULT_SAMPLES})",
    )
    show.add_argument("--format", choices=("csv", "json"), default="csv", help="default csv")
    show.set_defaults(func=run_show)


def run_list(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Print the presets (amplitudes in degrees) and the name grammar."""
    out = out or sys.stdout
    out.write("Preset gaits (ξ = 1, D = 0.5, retrograde, default body–leg lag):\n")
    presets = list_gaits()
    width = max(len(p.name) for p in presets)
    for preset in presets:
        body = format_degrees(math.degrees(preset.params.body_amp))
        leg = format_degrees(math.degrees(preset.params.leg_amp))
        out.write(
            f"  {preset.name:<{width}}  Θ_body {body:>3}°  Θ_leg {leg:>3}°  {preset.description}\n"
        )
    out.write("\nGait names (degrees 0..90, integers or decimals):\n")
    width = max(len(pattern) for pattern, _ in GRAMMAR)
    for pattern, meaning in GRAMMAR:
        out.write(f"  {pattern:<{width}}  {meaning}\n")
    return ExitCode.OK


def run_show(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Print the gait sampled over one cycle as CSV (header + K rows) or one JSON object."""
    out = out or sys.stdout
    if not MIN_MODULES <= args.modules <= MAX_MODULES:
        raise UsageError(
            f"--modules {args.modules} is out of range",
            fix=f"give a number of modules from {MIN_MODULES} to {MAX_MODULES}",
        )
    if not 1 <= args.samples <= MAX_SAMPLES:
        raise UsageError(
            f"--samples {args.samples} is out of range",
            fix=f"give at least 1 and at most {MAX_SAMPLES} samples per cycle",
        )
    params = parse_gait(args.gait)
    require_resolved_wave(params, args.modules)
    generator = GaitGenerator(params, args.modules)
    phases = 2.0 * math.pi * np.arange(args.samples) / args.samples
    samples = generator.sample(phases)
    if args.format == "json":
        json.dump(samples_to_json(params, args.modules, samples), out)
        out.write("\n")
    else:
        write_csv(samples, args.modules, out)
    return ExitCode.OK


def csv_columns(n_modules: int) -> list[str]:
    """The CSV header of `gait show` for n modules."""
    modules = range(1, n_modules + 1)
    return [
        "phase",
        *(f"body_{i}" for i in range(2, n_modules + 1)),
        *(f"leg_l_{i}" for i in modules),
        *(f"leg_r_{i}" for i in modules),
        *(f"contact_l_{i}" for i in modules),
        *(f"contact_r_{i}" for i in modules),
    ]


def write_csv(samples: GaitSamples, n_modules: int, out: TextIO) -> None:
    """Write the header and one row per sample: rad (shortest exact repr), contacts 0/1."""
    out.write(",".join(csv_columns(n_modules)) + "\n")
    angles = np.column_stack((samples.phase, samples.body, samples.leg_l, samples.leg_r))
    angles = (angles + 0.0).tolist()  # + 0.0 turns −0.0 (zero amplitude × negative cos) into 0.0
    contacts = np.column_stack((samples.contact_l, samples.contact_r)).astype(int).tolist()
    for angle_row, contact_row in zip(angles, contacts, strict=True):
        out.write(",".join([*map(repr, angle_row), *map(str, contact_row)]) + "\n")


def samples_to_json(params: GaitParams, n_modules: int, samples: GaitSamples) -> dict[str, object]:
    """The JSON of `gait show`: the gait (rad, with the lag used), and per-sample arrays.

    body[k][j] is the joint at the front of module j + 2; leg/contact [k][j] is module j + 1.
    """
    return {
        "gait": params.to_dict(n_modules),
        "modules": n_modules,
        "samples": int(samples.phase.size),
        "phase": samples.phase.tolist(),
        "body": (samples.body + 0.0).tolist(),
        "leg_l": (samples.leg_l + 0.0).tolist(),
        "leg_r": (samples.leg_r + 0.0).tolist(),
        "contact_l": samples.contact_l.astype(int).tolist(),
        "contact_r": samples.contact_r.astype(int).tolist(),
    }


def _print_help(parser: argparse.ArgumentParser) -> int:
    """`robotctl gait` without an action: show its help, usage exit code."""
    parser.print_help()
    return ExitCode.USAGE
