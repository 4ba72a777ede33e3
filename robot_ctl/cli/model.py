"""`robotctl model`: the locomotion model from the command line.

- `robotctl model step --gait NAME --modules N [--freq F] [--mu M] [--phase-lag DEG] [--json]`:
  one gait's quasi-static step length, speed and foot slip (optionally the dynamic model too).
- `robotctl model sweep --modules 4,8 --body 0:90:5 --leg 0:60:5 [--out DIR]`: the performance
  space as CSV, heat-map PNG and optimum-per-n PNG/JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TextIO

import numpy as np

from robot_ctl.atomic import Write, failed_output, write_all_replacing
from robot_ctl.cli.outdir import make_output_dir
from robot_ctl.cli.terminal import rewritten_line
from robot_ctl.config.robot import MAX_LENGTH_M
from robot_ctl.errors import UsageError
from robot_ctl.gait import (
    MAX_AMPLITUDE_DEG,
    MAX_FREQ_HZ,
    MIN_FREQ_HZ,
    GaitParams,
    parse_gait,
    require_resolved_wave,
)
from robot_ctl.hal.units import AX12A_MASS_KG
from robot_ctl.model.friction import require_mu
from robot_ctl.model.geometry import (
    DEFAULT_LEG_LENGTH_M,
    DEFAULT_MODULE_LENGTH_M,
    RobotGeometry,
)
from robot_ctl.model.quasistatic import DEFAULT_PHASES_PER_CYCLE

DEFAULT_SWEEP_DIR = "model-sweep"
MIN_MODULES = 3  # fewer cannot show one spatial wave (xi = 1 needs n > 2)
MAX_MODULES = 64
MAX_GRID_POINTS = 20000
MAX_CYCLES = 200
DEFAULT_CYCLES = 8
MAX_PHASE_LAG_DEG = 1e6  # beyond this, wrapping modulo 360° keeps too few significant digits


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `model step` and `model sweep` to `subparsers`."""
    model = subparsers.add_parser(
        "model",
        help="locomotion model: one gait's step length and slip, or the performance space",
        description="Quasi-static Coulomb model of the robot (and its dynamic version).",
    )
    sub = model.add_subparsers(dest="model_command", metavar="SUBCOMMAND")

    step = sub.add_parser("step", help="step length, speed and foot slip of one gait")
    step.add_argument(
        "--gait", required=True, help="gait name (body60, leg30, hybrid45_15) or YAML"
    )
    step.add_argument("--modules", default=None, help="number of modules n (>= 3)")
    step.add_argument(
        "--robot",
        default=None,
        help="robot config YAML: its modules, geometry and mass (instead of --modules, "
        "--pitch, --leg-length and --mass)",
    )
    step.add_argument("--freq", default="1.0", help="gait frequency in Hz (default 1.0)")
    step.add_argument("--mu", default="0.5", help="friction coefficient μ (default 0.5)")
    step.add_argument(
        "--phase-lag",
        default=None,
        help="body–leg lag in deg, τ_c = τ_b − lag (default (ξ/n + 1/2)·180°)",
    )
    step.add_argument(
        "--phases",
        default=str(DEFAULT_PHASES_PER_CYCLE),
        help=f"phase steps per cycle (default {DEFAULT_PHASES_PER_CYCLE})",
    )
    _add_geometry_flags(step)
    step.add_argument(
        "--mass",
        default=None,
        help="whole robot's mass in kg, for the servo torques (default 0.25 per module)",
    )
    step.add_argument("--dynamic", action="store_true", help="also run the dynamic model from rest")
    step.add_argument(
        "--cycles",
        default=None,
        help=f"cycles of the dynamic run (default {DEFAULT_CYCLES}, at most {MAX_CYCLES})",
    )
    step.add_argument("--json", action="store_true", help="print one JSON object")
    step.set_defaults(func=run_step)

    sweep = sub.add_parser("sweep", help="performance space over Θ_body × Θ_leg (CSV + PNG)")
    sweep.add_argument("--modules", default="4,8", help="comma-separated n values (default 4,8)")
    sweep.add_argument("--body", default="0:90:5", help="Θ_body START:STOP:STEP deg (inclusive)")
    sweep.add_argument("--leg", default="0:60:5", help="Θ_leg START:STOP:STEP deg (inclusive)")
    sweep.add_argument("--out", default=DEFAULT_SWEEP_DIR, help="output directory")
    sweep.add_argument(
        "--phases",
        default=str(DEFAULT_PHASES_PER_CYCLE),
        help=f"phase steps per cycle (default {DEFAULT_PHASES_PER_CYCLE}, as model step)",
    )
    sweep.add_argument(
        "--freq", default="1.0", help="gait frequency in Hz for velocity_m_s (default 1.0)"
    )
    sweep.add_argument(
        "--mu", default="0.5", help="friction coefficient μ for the servo torques (default 0.5)"
    )
    _add_geometry_flags(sweep)
    sweep.add_argument(
        "--module-mass",
        default=None,
        help="mass per module in kg, for the servo torques (default 0.25)",
    )
    sweep.add_argument("--json", action="store_true", help="print the summary as JSON")
    sweep.set_defaults(func=run_sweep_command)
    model.set_defaults(func=lambda args: _help(model))


def _add_geometry_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--pitch",
        default=None,
        help="module pitch in m (default 0.17, as the shipped robot configs)",
    )
    parser.add_argument("--leg-length", default=None, help="leg length in m (default 0.12)")


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 2


# ----------------------------------------------------------------------------- flag parsing


def parse_int(flag: str, text: str, low: int, high: int) -> int:
    """An integer flag value in [low, high]; UsageError naming the flag otherwise."""
    try:
        value = int(text)
    except (TypeError, ValueError):
        raise UsageError(
            f"{flag}: expected an integer, got {text!r}", f"e.g. {flag} {low}"
        ) from None
    if not low <= value <= high:
        raise UsageError(
            f"{flag}: must be between {low} and {high}, got {value}",
            f"pass {flag} an integer {low}..{high}",
        )
    return value


def parse_float(
    flag: str, text: str, positive: bool = True, at_most: float | None = None, unit: str = ""
) -> float:
    """A finite float flag value (> 0 when `positive`, ≤ `at_most` when given, in `unit`);
    UsageError naming the flag and the range otherwise."""
    limit = f" up to {at_most:g}{unit}" if at_most is not None else ""
    fix = f"pass {flag} a {'positive ' if positive else ''}number{limit}"
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UsageError(f"{flag}: expected a number, got {text!r}", fix) from None
    if not math.isfinite(value) or (positive and value <= 0):
        raise UsageError(
            f"{flag}: must be a {'positive ' if positive else ''}finite number, got {text}", fix
        )
    if at_most is not None and value > at_most:
        raise UsageError(f"{flag} {text}{unit} is above {at_most:g}{unit}", fix)
    return value


def parse_freq(text: str) -> float:
    """--freq in Hz, within what `robotctl run` and `config check` take; UsageError otherwise."""
    freq = parse_float("--freq", text, at_most=MAX_FREQ_HZ, unit=" Hz")
    if freq < MIN_FREQ_HZ:
        raise UsageError(
            f"--freq {text} Hz is below {MIN_FREQ_HZ:g} Hz",
            f"pass --freq {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} Hz (the range `robotctl run` takes)",
        )
    return freq


def parse_module_list(flag: str, text: str) -> list[int]:
    """Comma-separated module counts, e.g. "4,8"."""
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise UsageError(f"{flag}: give at least one module count", f"e.g. {flag} 4,8")
    if not all(parts):
        raise UsageError(
            f"{flag}: empty entry in {text!r}", f"separate counts by single commas, e.g. {flag} 4,8"
        )
    counts = [parse_int(flag, p, MIN_MODULES, MAX_MODULES) for p in parts]
    repeated = sorted({n for n in counts if counts.count(n) > 1})
    if repeated:
        raise UsageError(
            f"{flag}: {', '.join(map(str, repeated))} given more than once in {text!r}",
            f"give each module count once, e.g. {flag} {','.join(map(str, dict.fromkeys(counts)))}",
        )
    return counts


def parse_range(flag: str, text: str) -> np.ndarray:
    """START:STOP:STEP in deg, STOP included when on the grid; a single number is one value."""
    fields = text.split(":")
    try:
        numbers = [float(f) for f in fields]
    except ValueError:
        raise UsageError(
            f"{flag}: expected START:STOP:STEP in degrees, got {text!r}", f"e.g. {flag} 0:90:5"
        ) from None
    if not all(math.isfinite(x) for x in numbers):
        raise UsageError(
            f"{flag}: values must be finite, got {text!r}",
            f"give finite degrees, e.g. {flag} 0:90:5 (START:STOP:STEP in degrees)",
        )
    if len(numbers) == 1:
        values = np.array(numbers)
    elif len(numbers) == 3:
        start, stop, step = numbers
        if step <= 0 or stop < start:
            low, high = sorted((start, stop))
            raise UsageError(
                f"{flag}: need STEP > 0 and STOP >= START, got {text!r}",
                f"e.g. {flag} {low:g}:{high:g}:{abs(step) or 5:g} (START:STOP:STEP in degrees)",
            )
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > MAX_GRID_POINTS:  # before the array: a tiny STEP would not fit in memory
            raise UsageError(
                f"{flag} {text}: {count} values, more than the {MAX_GRID_POINTS} a sweep takes",
                f"use a coarser STEP, e.g. {flag} {start:g}:{stop:g}:5",
            )
        values = start + step * np.arange(count)
    else:
        raise UsageError(
            f"{flag}: expected START:STOP:STEP in degrees, got {text!r}", f"e.g. {flag} 0:90:5"
        )
    if (values < 0).any() or (values > MAX_AMPLITUDE_DEG + 1e-9).any():
        raise UsageError(
            f"{flag}: amplitudes must lie in [0, {MAX_AMPLITUDE_DEG:g}] deg (the gait range, as "
            f"`model step --gait`), got {text!r}",
            f"e.g. {flag} 0:{MAX_AMPLITUDE_DEG:g}:5",
        )
    return values


def _step_geometry(args: argparse.Namespace) -> RobotGeometry:
    """`model step`'s robot: a robot config (--robot) or --modules with the geometry flags."""
    if args.robot is None:
        if args.modules is None:
            raise UsageError(
                "model step needs the robot: --modules N or --robot FILE",
                "e.g. --modules 6, or --robot firmware_config/robot_n6.yaml",
            )
        return _geometry(args, parse_int("--modules", args.modules, MIN_MODULES, MAX_MODULES))
    given = [
        flag
        for flag, value in (
            ("--modules", args.modules),
            ("--pitch", args.pitch),
            ("--leg-length", args.leg_length),
            ("--mass", args.mass),
        )
        if value is not None
    ]
    if given:
        raise UsageError(
            f"--robot and {', '.join(given)} both given: the robot config sets them",
            f"drop {' and '.join(given)}, or drop --robot",
        )
    from robot_ctl.config.robot import load_robot

    return RobotGeometry.from_config(load_robot(args.robot))  # ConfigError (exit 3) names it


def _geometry(args: argparse.Namespace, n: int) -> RobotGeometry:
    """The robot geometry of n modules from --pitch and --leg-length (defaults otherwise)."""
    pitch = (
        DEFAULT_MODULE_LENGTH_M
        if args.pitch is None
        else parse_float("--pitch", args.pitch, at_most=MAX_LENGTH_M, unit=" m")
    )
    leg = (
        DEFAULT_LEG_LENGTH_M
        if args.leg_length is None
        else parse_float("--leg-length", args.leg_length, at_most=MAX_LENGTH_M, unit=" m")
    )
    mass_text = getattr(args, "mass", None)  # `model step`: the whole robot
    module_text = getattr(args, "module_mass", None)  # `model sweep`: over several n, per module
    if mass_text is not None:
        mass = parse_mass("--mass", mass_text, (n, n), per_module=False)
        return RobotGeometry(n, pitch, leg, mass)
    if module_text is not None:
        module_mass = parse_mass("--module-mass", module_text, (n, n), per_module=True)
        return RobotGeometry(n, pitch, leg, n * module_mass)
    return RobotGeometry(n, pitch, leg)


def parse_mass(flag: str, text: str, modules: tuple[int, int], *, per_module: bool) -> float:
    """A mass flag (kg): the whole robot's, or with `per_module` each module's, for robots of
    (fewest, most) `modules`. Each robot's mass must lie within a robot config's bounds: at
    least its own 3n − 1 AX-12A (and MIN_ROBOT_MASS_KG), at most MAX_ROBOT_MASS_KG; UsageError
    naming the flag and the one range that fits them all."""
    from robot_ctl.config.robot import MAX_ROBOT_MASS_KG, MIN_ROBOT_MASS_KG

    mass = parse_float(flag, text)
    fewest, most = modules
    if per_module:  # the lightest robot per module is the one with most modules: 3 − 1/n servos
        low = max(MIN_ROBOT_MASS_KG / fewest, (3 - 1 / most) * AX12A_MASS_KG)
        high = MAX_ROBOT_MASS_KG / most
        robots = f" (x {fewest}..{most} modules: {mass * fewest:g}..{mass * most:g} kg)"
    else:
        low = max(MIN_ROBOT_MASS_KG, (3 * most - 1) * AX12A_MASS_KG)
        high = MAX_ROBOT_MASS_KG
        robots = ""
    if not low <= mass <= high:
        servos = f"{3 * fewest - 1}" if fewest == most else f"{3 * fewest - 1}..{3 * most - 1}"
        raise UsageError(
            f"{flag} {mass:g}{robots} is outside the robot masses the model takes: at least "
            f"the robot's own {servos} AX-12A (54.6 g each), at most {MAX_ROBOT_MASS_KG:g} kg, "
            "as for a robot config's mass_kg",
            f"pass {flag} between {_round_to_3(low, math.ceil)} and "
            f"{_round_to_3(high, math.floor)}",
        )
    return mass


def _round_to_3(value: float, direction: Callable[[float], int]) -> str:
    """`value` to 3 significant digits, rounded by `direction` (math.ceil for a lower bound,
    math.floor for an upper one), so that the number printed lies inside the range."""
    scale = 10.0 ** (math.floor(math.log10(abs(value))) - 2) if value else 1.0
    return f"{direction(value / scale) * scale:.3g}"


def _gait(args: argparse.Namespace) -> GaitParams:
    """The --gait value (a name or a YAML file) with --phase-lag applied."""
    try:
        gait = parse_gait(args.gait)
    except UsageError as err:
        raise UsageError(f"--gait: {err.message}", err.fix) from None
    if args.phase_lag is not None:
        lag = bounded_lag_deg(
            "--phase-lag", parse_float("--phase-lag", args.phase_lag, positive=False)
        )
        gait = dataclasses.replace(gait, phase_lag=math.radians(lag))
    return gait  # a gait file's phase_lag_deg is bounded when it is read


def bounded_lag_deg(source: str, lag_deg: float) -> float:
    """`lag_deg` (a body–leg lag, deg; GaitParams wraps it into [0, 360)); UsageError naming
    `source` when |lag| is so large (> MAX_PHASE_LAG_DEG) that wrapping it loses the digits that
    matter."""
    if abs(lag_deg) > MAX_PHASE_LAG_DEG:
        raise UsageError(
            f"{source}: {lag_deg:.10g} deg is too large to wrap modulo 360 deg precisely "
            f"(|lag| must be at most {MAX_PHASE_LAG_DEG:g} deg)",
            "give the lag as an angle in [0, 360) deg, e.g. 120",
        )
    return lag_deg


# ----------------------------------------------------------------------------- step


def _body_crossing(gait: GaitParams, geometry: RobotGeometry) -> str | None:
    """A warning when `gait` bends the body of `geometry` through itself, else None."""
    from robot_ctl.gait import GaitGenerator
    from robot_ctl.model.kinematics import body_self_crossing

    samples = 360
    tau = 2.0 * math.pi * np.arange(samples) / samples
    body = GaitGenerator(gait, geometry.n_modules).sample(tau).body
    found = body_self_crossing(body, geometry.module_length_m)
    if found is None:
        return None
    k, i, j = found
    return (
        f"{gait.name} bends {geometry.n_modules} modules through themselves (modules {i} and "
        f"{j} cross at phase {360.0 * k / samples:.0f} deg): no robot can take that shape, so "
        "these figures are the model's alone; fewer modules, a lower body amplitude or a "
        "higher xi avoid it"
    )


def run_step(args: argparse.Namespace) -> int:
    """`robotctl model step`: print one gait's quasi-static figures (and optionally dynamic)."""
    from robot_ctl.model.quasistatic import simulate_cycles
    from robot_ctl.model.slip import foot_slips, gait_slip_summary
    from robot_ctl.model.torques import torque_summary

    freq = parse_freq(args.freq)
    mu = parse_float("--mu", args.mu)
    require_mu(mu)
    phases = parse_int("--phases", args.phases, 8, 8192)
    if args.cycles is not None and not args.dynamic:
        raise UsageError(
            f"--cycles {args.cycles}: the quasi-static step needs no cycles (it is one cycle's)",
            "add --dynamic to run the inertial model for that many cycles, or drop --cycles",
        )
    cycles = parse_int(
        "--cycles", str(DEFAULT_CYCLES) if args.cycles is None else args.cycles, 1, MAX_CYCLES
    )
    geometry = _step_geometry(args)
    n = geometry.n_modules
    gait = _gait(args)
    require_resolved_wave(gait, n)
    batch = simulate_cycles([gait], geometry, phases, mu=mu)
    summary = gait_slip_summary(batch)
    disp = batch.displacement_m[0]
    heading = batch.heading_dir[0]
    drift = math.degrees(
        math.atan2(heading[0] * disp[1] - heading[1] * disp[0], float(heading @ disp))
    )
    out: dict[str, object] = {
        "schema": "robotctl.model.step/1",
        "model": "quasi-static Coulomb",
        "gait": gait.to_dict(n),
        "modules": n,
        "geometry": dataclasses.asdict(geometry) | {"body_length_m": geometry.body_length_m},
        "freq_hz": freq,
        "mu": mu,
        "phases_per_cycle": phases,
        "phase_lag_deg": math.degrees(gait.contact_lag(n)),
        "step_length_m": float(batch.step_length_m[0]),
        "step_length_bl": float(batch.step_length_bl[0]),
        "velocity_m_s": float(batch.velocity_m_s(freq)[0]),
        "velocity_bl_s": float(batch.step_length_bl[0] * freq),
        "displacement_m": [float(disp[0]), float(disp[1])],
        "heading_change_deg": float(math.degrees(batch.heading_change_rad[0])),
        "drift_deg": drift,
        "slip": {
            "fore_aft_index": float(summary["fore_aft_index"][0]),
            "lateral_fraction": float(summary["lateral_fraction"][0]),
            "fore_aft_index_module": float(summary["fore_aft_index_module"][0]),
            "lateral_fraction_module": float(summary["lateral_fraction_module"][0]),
            "path_bl_per_cycle": float(summary["slip_path_bl"][0]),
            "feet": [f.to_dict() for f in foot_slips(batch, 0)],
        },
        "servo_torque_nm": torque_summary(batch, mu),
    }
    crossing = _body_crossing(gait, geometry)
    out["body_crosses_itself"] = crossing is not None
    if crossing is not None:
        print(f"robotctl model: warning: {crossing}", file=sys.stderr)
    if args.dynamic:
        out["dynamic"] = _dynamic_summary(gait, geometry, freq, mu, cycles, batch.step_length_m[0])
    if args.json:
        print(json.dumps(_json_safe(out), indent=2))
    else:
        _print_step(out)
    return 0


def _print_step(out: dict[str, object]) -> None:
    slip = out["slip"]
    assert isinstance(slip, dict)
    print(
        f"{out['gait']['name']} on {out['modules']} modules: "  # type: ignore[index]
        f"step {out['step_length_m']:+.4f} m/cycle ({out['step_length_bl']:+.3f} BL/cycle), "
        f"{out['velocity_m_s']:+.4f} m/s at {out['freq_hz']} Hz"
    )
    print(
        f"  lag {out['phase_lag_deg']:.1f} deg, turn {out['heading_change_deg']:+.3f} deg/cycle, "
        f"slip fore-aft index {_index_text(slip['fore_aft_index'])} (0 sideways, 1 fore-aft), "
        f"slip path of all {2 * out['modules']} feet {slip['path_bl_per_cycle']:.3f} BL/cycle"  # type: ignore[operator]
    )
    print(_torque_line(out["servo_torque_nm"]))  # type: ignore[arg-type]
    if "dynamic" in out:
        dyn = out["dynamic"]
        assert isinstance(dyn, dict)
        print(_dynamic_line(dyn))


def _torque_line(torque: dict) -> str:
    """The servos' demand in one line, against the e-manual's advice of at most 1/5 of stall."""
    from robot_ctl.model.torques import STABLE_LOAD_FRACTION, load_remedy, percent_of_stall

    peaks = {kind: max(torque[kind]["peak"], default=0.0) for kind in ("body", "retract", "lift")}
    fraction = torque["peak_fraction_of_stall"]
    largest = max(peaks, key=peaks.__getitem__)
    line = (
        f"  servo torque: body peak {peaks['body']:.3f} N·m, retraction {peaks['retract']:.3f}, "
        f"lift {peaks['lift']:.3f} (the {'retraction' if largest == 'retract' else largest}'s is "
        f"{percent_of_stall(fraction)} of the AX-12A's {torque['stall_nm']:g} N·m stall), "
        f"{torque['work_per_cycle_j']:.3f} J per cycle"
    )
    if fraction >= 1.0:
        line += "; more than stall: the servo cannot hold that joint (an overload alarm)"
    elif fraction > STABLE_LOAD_FRACTION:
        amplitude = (
            "" if largest == "lift" else "; with Coulomb friction a smaller amplitude does not"
        )
        line += (
            "; above the e-manual's 1/5 of stall for stable motion: expect the joints to sag and "
            f"slow ({load_remedy(largest)} lowers it{amplitude})"
        )
    return line


def _index_text(value: float) -> str:
    """The slip fore-aft index to 2 decimals, or "n/a (no slip)" when no foot slips (NaN)."""
    return f"{value:.2f}" if math.isfinite(value) else "n/a (no slip)"


def _dynamic_summary(
    gait: GaitParams, geometry: RobotGeometry, freq: float, mu: float, cycles: int, qs: float
) -> dict[str, object]:
    """The dynamic run from rest: per-cycle steps (m) and whether they settled (see `settling`);
    the steady_* figures are None when the run has not settled."""
    from robot_ctl.model.dynamic import simulate_dynamic

    run = simulate_dynamic(gait, geometry, [freq], [mu], cycles=cycles)
    verdict = run.settling(0)
    last = float(run.cycle_step_m[0, -1])
    steady = last if verdict.settled else None
    return {
        "cycles": cycles,
        "cycle_step_m": [float(x) for x in run.cycle_step_m[0]],
        "last_cycle_step_m": last,
        "settled": verdict.settled,
        "settle_rel_tol": verdict.rel_tol,
        "last_change_rel": verdict.last_change_rel,
        "extrapolated_step_m": verdict.limit_m,
        "cycles_needed_estimate": verdict.cycles_needed,
        "steady_step_m": steady,
        "steady_over_quasi_static": steady / qs if steady is not None and qs else None,
        "first_settled_cycle": (
            int(run.cycles_to_converge(run.steady_step_m)[0]) if verdict.settled else None
        ),
        "inertia_number": (2 * math.pi * freq) ** 2 * geometry.module_length_m / (mu * 9.81),
    }


def _dynamic_line(dyn: dict) -> str:
    """The human line of the dynamic run: steady figures, or why it has not settled."""
    tol = 100 * dyn["settle_rel_tol"]
    if dyn["settled"]:
        ratio = dyn["steady_over_quasi_static"]
        ratio_text = f"{ratio:.4f} × quasi-static" if ratio is not None else "quasi-static step 0"
        return (
            f"  dynamic: steady {dyn['steady_step_m']:+.4f} m/cycle ({ratio_text}), "
            f"every cycle from cycle {dyn['first_settled_cycle']} on within {tol:g} % of the last"
        )
    cycles = dyn["cycles"]
    text = (
        f"  dynamic: NOT settled within {cycles} cycle{'s' if cycles != 1 else ''}: "
        f"last cycle {dyn['last_cycle_step_m']:+.4f} m/cycle"
    )
    if dyn["last_change_rel"] is not None:
        text += f", {100 * dyn['last_change_rel']:.2g} % change from the cycle before"
    needed = dyn["cycles_needed_estimate"]
    # No extrapolated limit here: far from settled it was off by 40 % (Ω = 137: +0.61 against
    # a settled +0.44; audit18_model 6); the JSON keeps it as `extrapolated_step_m`.
    if needed is not None and needed <= MAX_CYCLES:
        text += f"\n    fix: pass --cycles {needed} (estimated to settle within {tol:g} %)"
    elif needed is not None:
        text += (
            f"\n    fix: it needs about {needed} cycles, more than --cycles allows "
            f"({MAX_CYCLES}); it settles faster at a lower --freq or a higher --mu"
        )
    elif cycles < 3:
        text += f"\n    fix: pass --cycles {max(DEFAULT_CYCLES, 3)} or more (3 cycles at least)"
    else:
        text += f"\n    fix: the steps do not converge; pass a larger --cycles than {cycles}"
    return text


def _json_safe(value: object) -> object:
    """Replace NaN/inf by None (JSON has no NaN) recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


# ----------------------------------------------------------------------------- sweep


def run_sweep_command(args: argparse.Namespace) -> int:
    """`robotctl model sweep`: write sweep.csv, heatmap.png, optimum.png, optimum.json to --out."""
    from robot_ctl.model import plots
    from robot_ctl.model.performance import run_sweep, write_csv

    ns = parse_module_list("--modules", args.modules)
    body = parse_range("--body", args.body)
    leg = parse_range("--leg", args.leg)
    phases = parse_int("--phases", args.phases, 8, 4096)
    freq = parse_freq(args.freq)
    mu = parse_float("--mu", args.mu)
    require_mu(mu)
    if args.module_mass is not None:  # every robot of the sweep, before any is built
        parse_mass("--module-mass", args.module_mass, (min(ns), max(ns)), per_module=True)
    if len(ns) * body.size * leg.size > MAX_GRID_POINTS:
        raise UsageError(
            f"--body/--leg/--modules: {len(ns) * body.size * leg.size} gaits is more than "
            f"{MAX_GRID_POINTS}",
            "use a coarser STEP",
        )
    out_dir = Path(args.out)
    files = {
        "csv": out_dir / "sweep.csv",
        "heatmap": out_dir / "heatmap.png",
        "optimum": out_dir / "optimum.png",
        "summary": out_dir / "optimum.json",
    }
    geometry = _geometry(args, ns[0])
    made = _prepare_out_dir(out_dir, files.values())
    bar = _ProgressBar(sys.stderr) if sys.stderr.isatty() else None
    start = time.perf_counter()
    try:
        result = run_sweep(ns, body, leg, geometry, phases, freq, progress=bar, mu=mu)
    except BaseException:  # Ctrl-C: leave no empty --out (nor its new parents) behind
        for directory in made:
            with contextlib.suppress(OSError):
                directory.rmdir()
        raise
    finally:
        if bar is not None:
            bar.finish()  # the next line (a result or the Ctrl-C message) starts on its own
    elapsed = time.perf_counter() - start
    best = [result.optimum(i) for i in range(len(ns))]
    optima = [opt.to_dict() for opt in best]
    feasible: list[dict[str, object] | None] = []
    for i in range(len(ns)):
        try:
            feasible.append(result.optimum(i, min_clearance_m=0.0).to_dict())
        except ValueError:
            feasible.append(None)
    summary = {
        "schema": "robotctl.model.sweep/1",
        "modules": ns,
        "body_deg": [float(x) for x in body],
        "leg_deg": [float(x) for x in leg],
        "phases_per_cycle": phases,
        "seconds": elapsed,
        "files": {key: str(path) for key, path in files.items()},
        "optimum": optima,
        "optimum_legs_not_crossing": feasible,
    }
    text = json.dumps(_json_safe(summary), indent=2) + "\n"
    _write_outputs(
        [
            (files["csv"], lambda path: write_csv(result, path)),
            (files["heatmap"], lambda path: plots.save(plots.heatmap_figure(result), path)),
            (files["optimum"], lambda path: plots.save(plots.optimum_figure(result), path)),
            (files["summary"], lambda path: path.write_text(text)),
        ]
    )
    csv_path, heat, optimum = files["csv"], files["heatmap"], files["optimum"]
    if args.json:
        print(json.dumps(_json_safe(summary), indent=2))
    else:
        print(
            f"{len(ns) * body.size * leg.size} gaits in {elapsed:.1f} s; wrote {csv_path}, "
            f"{heat}, {optimum}, {files['summary']}"
        )
        for i, (opt, walkable) in enumerate(zip(best, feasible, strict=True)):
            print(
                f"  n = {opt.n_modules}: optimum (≥ P90) centroid Θ_body {opt.body_deg:.1f}°, "
                f"Θ_leg {opt.leg_deg:.1f}°; best {opt.best_body_deg:g}°/"
                f"{opt.best_leg_deg:g}° at {100 * opt.best_step_length_m:.1f} cm/cycle"
            )
            members = result.step_length_m[i] >= opt.threshold_m
            crossing = bool((members & (result.leg_clearance_m[i] <= 0.0)).any())
            if walkable is not None and crossing:
                print(
                    "    with neighbouring legs not crossing (the red line of the heat map): "
                    f"centroid {walkable['centroid_body_deg']:.1f}°/"
                    f"{walkable['centroid_leg_deg']:.1f}°; best {walkable['best_body_deg']:g}°/"
                    f"{walkable['best_leg_deg']:g}° at "
                    f"{100 * float(walkable['best_step_length_m']):.1f} cm/cycle"  # type: ignore[arg-type]
                )
            elif walkable is None and crossing:
                print("    every gait of the grid has neighbouring legs crossing")
    return 0


def _prepare_out_dir(out_dir: Path, targets: Iterable[Path]) -> list[Path]:
    """Create --out and refuse, before the sweep runs, targets that cannot be files; returns the
    directories it created, deepest first."""
    made = make_output_dir(out_dir, "--out")
    for target in targets:
        if target.is_dir():
            raise UsageError(
                f"--out: cannot write {target}: it is a directory",
                f"remove or rename {target}, or pass another --out directory",
            )
    return made


def _write_outputs(writes: list[tuple[Path, Write]]) -> None:
    """Write the sweep's files (path, write(tmp)) each to a temporary sibling, then move them
    all onto their paths, so a failed write (disk full, permission, a directory in the way) or
    a Ctrl-C leaves no half file and no mix with an earlier sweep; OSError becomes a UsageError
    naming the file."""
    try:
        write_all_replacing(writes)
    except OSError as err:
        paths = [p for p, _ in writes]
        path = failed_output(err, paths) or (Path(err.filename) if err.filename else paths[0])
        raise UsageError(
            f"--out: cannot write {path}: {err.strerror or err}",
            f"free disk space or fix the permissions of {path.parent}, remove anything in the "
            "way, or pass another --out directory",
        ) from None


class _ProgressBar:
    """A one-line progress bar on a TTY stream: `[#####-----] done/total gaits, 4 s, ~9 s left`."""

    WIDTH = 30

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.started = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        filled = int(self.WIDTH * done / max(total, 1))
        bar = "#" * filled + "-" * (self.WIDTH - filled)
        spent = time.perf_counter() - self.started
        left = f", ~{spent * (total - done) / done:.0f} s left" if 0 < done < total else ""
        self.stream.write(rewritten_line(f"[{bar}] {done}/{total} gaits, {spent:.0f} s{left}"))
        self.stream.flush()

    def finish(self) -> None:
        self.stream.write("\n")
        self.stream.flush()
