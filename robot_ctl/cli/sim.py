"""`robotctl sim`: simulators. `sim bus` serves emulated AX-12A servos on a virtual U2D2 (pty);
`sim mocap` runs the simulated world and streams it as a simulated OptiTrack (NatNet, unicast).

The world flags (`add_world_flags`) are shared with `robotctl run --sim`, which builds its
simulator with `SimRun`. Nothing here imports `sim_backend` until a simulator is asked for.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import importlib
import ipaddress
import json
import math
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from robot_ctl.cli.servo_ids import parse_id_ranges
from robot_ctl.errors import ExitCode, UsageError
from robot_ctl.gait import MAX_FREQ_HZ, MIN_FREQ_HZ
from robot_ctl.hal.units import RATED_NO_LOAD_RPM
from robot_ctl.interrupts import stop_signals
from robot_ctl.model.friction import MAX_MU, MIN_MU, require_mu

DEFAULT_IDS = "1-18"
DEFAULT_GAIT_FREQ_HZ = 0.5  # `sim mocap --gait` without --freq, as `run`
# `sim mocap` says when more of the world's servo samples were late: a quiet 0.5 s run has ~2 %
# from its start-up, a starved sampler (a gait and a recorder on 2 busy CPUs) had 18 %.
SAMPLER_LATE_WARN_SHARE = 0.05


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `sim` with its nested sub-commands (`sim bus`; others add theirs to `sim_commands`)."""
    sim = subparsers.add_parser("sim", help="run simulators (virtual servo bus, ...)")
    sim.set_defaults(func=lambda args: _print_help(sim))
    sim_commands = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    register_bus(sim_commands)
    register_mocap(sim_commands)


def _print_help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return ExitCode.USAGE


def register_bus(sim_commands: argparse._SubParsersAction) -> None:
    """Add `sim bus` to the `sim` sub-parsers."""
    bus = sim_commands.add_parser(
        "bus",
        help="emulate AX-12A servos behind a virtual U2D2 (prints the pty path first)",
        description=(
            "Open a pseudo-terminal with emulated AX-12A servos (Protocol 1.0) and print its path "
            "as the first line of stdout; serve until SIGINT or SIGTERM. Use the path as --port."
        ),
    )
    which = bus.add_mutually_exclusive_group()
    which.add_argument(
        "--ids",
        default=None,
        help=f"servo ids, ranges and lists like 1-18 or 1,2,5-7 (default {DEFAULT_IDS})",
    )
    which.add_argument(
        "--robot", metavar="FILE", help="take the servo ids from a robot config YAML"
    )
    bus.add_argument(
        "--wire-timing",
        action="store_true",
        help="delay replies by the real wire time at --baud plus each servo's return delay",
    )
    bus.add_argument("--baud", default="1000000", help="bus baud rate (default 1000000)")
    bus.add_argument(
        "--usb-latency-ms",
        default="0",
        help="hold each reply until a latency timer of this period (ms) expires, as the U2D2's "
        "FTDI chip does (Linux default 16; default 0: none)",
    )
    bus.add_argument("--drop-rate", default="0", help="probability 0..1 of dropping each reply")
    bus.add_argument(
        "--corrupt-rate", default="0", help="probability 0..1 of corrupting each reply"
    )
    bus.add_argument("--seed", default=None, help="random seed for --drop-rate/--corrupt-rate")
    bus.set_defaults(func=run_bus, command="sim bus")  # errors say `robotctl sim bus: error:`


def _parse_rate(text: str, flag: str) -> float:
    try:
        rate = float(text)
    except ValueError:
        rate = -1.0
    if not 0.0 <= rate <= 1.0:
        raise UsageError(f"{flag}: {text!r} is not a probability", f"give {flag} a number 0..1")
    return rate


def _ids_from_robot(path: str) -> list[int]:
    config = importlib.import_module("robot_ctl.config")
    load_robot = getattr(config, "load_robot", None)
    if load_robot is None:
        raise UsageError(
            "--robot needs robot_ctl.config, not yet available",
            "use --ids for now, e.g. --ids 1-18",
        )
    return sorted(load_robot(path).all_servo_ids())


def run_bus(args: argparse.Namespace) -> int:
    """Serve the virtual U2D2 until SIGINT/SIGTERM; the pty path is the first stdout line."""
    from robot_ctl.hal.control_table import BAUD_RATES
    from sim_backend.faults import FaultInjector
    from sim_backend.virtual_u2d2 import VirtualU2D2, baud_register_for

    ids = (
        _ids_from_robot(args.robot)
        if args.robot
        else parse_id_ranges(DEFAULT_IDS if args.ids is None else args.ids)
    )
    try:
        baud = int(args.baud)
        baud_register_for(baud)
        rates = sorted(BAUD_RATES.values(), reverse=True)  # those scan, run and firmware take
        if baud not in rates:
            raise ValueError(f"robotctl takes {', '.join(map(str, rates))}")
    except ValueError as err:
        raise UsageError(
            f"--baud: {args.baud!r} is not an AX-12A baud rate ({err})",
            "use 1000000 (the AX-12A default), 500000, 115200, 57600, ...",
        ) from None
    drop = _parse_rate(args.drop_rate, "--drop-rate")
    corrupt = _parse_rate(args.corrupt_rate, "--corrupt-rate")
    try:
        usb_latency_ms = float(args.usb_latency_ms)
    except ValueError:
        usb_latency_ms = math.nan
    if not 0.0 <= usb_latency_ms <= 255.0:
        raise UsageError(
            f"--usb-latency-ms: {args.usb_latency_ms!r} is not a latency in 0..255 ms",
            "e.g. --usb-latency-ms 16 (the FTDI default on Linux)",
        )
    try:
        seed = int(args.seed) if args.seed is not None else None
    except ValueError:
        raise UsageError(f"--seed: {args.seed!r} is not an integer", "e.g. --seed 1") from None
    faults = FaultInjector()
    if drop or corrupt:
        faults.set_rates(drop=drop, corrupt=corrupt, seed=seed)

    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in stop_signals()}  # SIGHUP too
    try:
        with VirtualU2D2(
            ids=ids,
            baud=baud,
            wire_timing=args.wire_timing,
            faults=faults,
            off_loop_cpu=True,
            usb_latency_ms=usb_latency_ms,
        ) as u2d2:
            print(u2d2.port_path, flush=True)
            latency = f", USB latency {usb_latency_ms:g} ms" if usb_latency_ms else ""
            print(
                f"robotctl sim bus: serving {len(ids)} AX-12A servo(s) (ids {_ranges(ids)}) at "
                f"{baud} baud{', wire timing' if args.wire_timing else ''}{latency}; "
                "Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            while not stop.wait(0.2):
                if not u2d2.running:
                    break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return ExitCode.OK


def _ranges(ids: list[int]) -> str:
    """`1-18` style text for sorted ids."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{lo}-{hi}" if hi > lo else f"{lo}" for lo, hi in runs) or "none"


# ---------------------------------------------------------------------------- the world's flags

WORLD_MODELS = ("quasistatic", "dynamic")
WORLD_KEYS = (
    "mu",
    "model",
    "start",
    "lift_threshold_deg",
    "servo_rpm",
    "step_ms",
    "field",
    "markers",
)
MARKER_KEYS = (
    "height_m",
    "foot_markers",
    "noise_mm",
    "dropout_rate",
    "dropout_frames",
    "seed",
)
MIN_WORLD_STEP_MS = 0.1  # finer steps cost more than real time: the world never catches up
FIELD_FROM_EDGE_M = 0.55  # default placement: the robot's CoG this far in from the near edge


def add_world_flags(parser: argparse.ArgumentParser, *, for_run: bool) -> None:
    """Add the simulated world's flags (shared by `sim mocap` and `run --sim`)."""
    group = parser.add_argument_group(
        "simulated world" + (" (with --sim; --mu sets the floor's friction)" if for_run else "")
    )
    group.add_argument(
        "--world",
        metavar="FILE",
        help="world YAML (mu, model, start, lift_threshold_deg, servo_rpm, step_ms, field, "
        "markers); the flags below override it",
    )
    group.add_argument(
        "--world-model",
        choices=WORLD_MODELS,
        help="body motion: quasistatic Coulomb balance (default) or the dynamic full model",
    )
    if not for_run:
        group.add_argument("--mu", type=float, help="floor friction coefficient (default 0.5)")
    group.add_argument(
        "--start", metavar="X,Y,HEADING_DEG", help="start pose of the body centre (m, m, deg)"
    )
    group.add_argument(
        "--field", metavar="CSV", help="Lego obstacle field (CSV from tools/lego_field.py)"
    )
    group.add_argument(
        "--field-origin",
        metavar="X,Y",
        help="world position (m) of the field's corner, its rows along world +x (default: its "
        "length along the start heading, turned by the nearest quarter turn, the start "
        f"{FIELD_FROM_EDGE_M} m in from its near edge, centred across)",
    )
    group.add_argument(
        "--servo-rpm",
        type=float,
        help="cap the simulated servos below the AX-12A's no-load speed (59 rpm at 12 V, the "
        "e-manual's; the default), e.g. 45",
    )
    if for_run:
        group.add_argument(
            "--mocap-sim",
            nargs="?",
            const="0:0",
            metavar="CMD_PORT:DATA_PORT",
            help="stream the simulated OptiTrack on 127.0.0.1 and ingest it (always on with "
            "--record unless --mocap is given); ports default to free ones",
        )
    else:
        group.add_argument("--marker-noise-mm", type=float, help="Gaussian marker noise σ (mm)")
        group.add_argument(
            "--marker-dropout",
            type=float,
            help="chance per frame that a visible marker becomes occluded (for "
            "--marker-gap-frames frames on average)",
        )
        group.add_argument(
            "--marker-gap-frames", type=float, help="mean length of an occlusion (frames)"
        )
        group.add_argument("--foot-markers", action="store_true", help="add a marker per foot")
        group.add_argument("--marker-seed", type=int, help="seed for marker noise and occlusions")


MAX_START = 1e3  # |x|, |y| (m) and |heading| (deg) of a start pose
MAX_FIELD_ORIGIN_M = 1e3  # |x|, |y| of a Lego field's corner (--field-origin, origin_m)
# What a world file's `markers:` and the --marker-* flags take (one rule for both).
MARKER_RANGES = {
    "height_m": (0, 1),
    "noise_mm": (0, 100),
    "dropout_rate": (0, 0.99),
    "dropout_frames": (1, 1_000_000),
}
MAX_MARKER_SEED = 2**63 - 1


def _numbers(text: str, count: int, flag: str, example: str) -> list[float]:
    fix = f"pass {count} comma-separated numbers, e.g. {flag} {example}"
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{flag} {text!r} is not {count} numbers", fix) from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{flag} {text!r} is not {count} finite numbers", fix)
    return values


def _world_file(path: str) -> dict[str, Any]:
    """The world YAML as plain values, validated (ConfigError naming file, key and fix)."""
    from robot_ctl.config.validate import load_yaml_document

    top = load_yaml_document(path, "world file", "check the --world path")
    top.mapping(optional=WORLD_KEYS)
    out: dict[str, Any] = {}
    if top.has("mu"):
        out["mu"] = top.child("mu").number_in(MIN_MU, MAX_MU, "e.g. mu: 0.3")
    if top.has("model"):
        model = top.child("model").string("model: quasistatic or model: dynamic")
        if model not in WORLD_MODELS:
            raise top.child("model").error("unknown model", "use quasistatic or dynamic")
        out["model"] = model
    if top.has("start"):
        start = top.child("start").mapping(optional=("x_m", "y_m", "heading_deg"))
        out["start"] = [
            start.child(k).number_in(-MAX_START, MAX_START, f"e.g. {k}: 0") if start.has(k) else 0.0
            for k in ("x_m", "y_m", "heading_deg")
        ]
    for key, lo, hi, fix in (
        ("lift_threshold_deg", 0, 45, "e.g. lift_threshold_deg: 1"),
        ("servo_rpm", 0, RATED_NO_LOAD_RPM, "e.g. servo_rpm: 45"),
        ("step_ms", MIN_WORLD_STEP_MS, 50, "e.g. step_ms: 1"),
    ):
        if top.has(key):
            out[key] = top.child(key).number_in(lo, hi, fix, lo_open=key != "lift_threshold_deg")
    if top.has("field"):
        node = top.child("field").mapping(required=("csv",), optional=("origin_m",))
        csv_path = Path(node.child("csv").string("csv: path/to/lego_field.csv"))
        out["field_csv"] = str(csv_path if csv_path.is_absolute() else Path(path).parent / csv_path)
        if node.has("origin_m"):
            origin = node.child("origin_m").sequence("origin_m: [x, y] in m")
            if len(origin.value) != 2:
                raise origin.error("expected two numbers", "origin_m: [x, y] in m")
            out["field_origin"] = [
                o.number_in(-MAX_FIELD_ORIGIN_M, MAX_FIELD_ORIGIN_M, "a number in m")
                for o in origin.items()
            ]
    if top.has("markers"):
        node = top.child("markers").mapping(optional=MARKER_KEYS)
        markers: dict[str, Any] = {}
        for key, (low, high) in MARKER_RANGES.items():
            if node.has(key):
                markers[key] = node.child(key).number_in(low, high, f"a number in {low}..{high}")
        if node.has("foot_markers"):
            markers["foot_markers"] = node.child("foot_markers").boolean("true or false")
        if node.has("seed"):
            markers["seed"] = node.child("seed").int_in(0, MAX_MARKER_SEED, "e.g. seed: 1")
        out["markers"] = markers
    return out


@dataclass(frozen=True)
class SimSetup:
    """The world, markers and servo speed cap (rpm, None: the AX-12A's) the flags and --world
    file ask for; the world file and field CSV as given, and the quarter turns (deg) by which
    the default placement turned the field (0 when its corner was given)."""

    world: Any  # sim_backend.world.WorldConfig
    markers: Any  # sim_backend.markers.MarkerConfig
    servo_rpm: float | None
    world_file: str | None = None
    field_csv: str | None = None
    field_turn_deg: float = 0.0

    def metadata(self) -> dict[str, Any]:
        """The resolved world as a JSON-ready dict for a trial's metadata, in SI units (m, s,
        rad, rad/s; names say which): every scalar of the WorldConfig, the start pose, the
        Lego field (CSV as given, corner, turn, board, bricks, κ) or None, the markers, the
        servos' no-load speed, and the world file as given (None without one)."""
        from robot_ctl.hal.units import rpm_to_rad_s

        world = self.world
        out: dict[str, Any] = {}
        for item in dataclasses.fields(world):
            value = getattr(world, item.name)
            if item.name == "start_pose":
                x, y, heading = (float(v) for v in value)
                out["start_pose"] = {"x_m": x, "y_m": y, "heading_rad": heading}
            elif value is None or isinstance(value, bool | int | float | str):
                out[item.name] = value
        board = world.field
        out["field"] = (
            None
            if board is None
            else {
                "csv": self.field_csv,
                "origin_m": [float(v) for v in board.origin],
                "turn_deg": self.field_turn_deg,
                "rows": int(board.rows),
                "cols": int(board.cols),
                "cell_m": float(board.cell_m),
                "bricks": int(board.bricks.shape[0]),
                "climb_ratio": float(board.climb_ratio),
            }
        )
        out["markers"] = {
            item.name: getattr(self.markers, item.name) for item in dataclasses.fields(self.markers)
        }
        rpm = RATED_NO_LOAD_RPM if self.servo_rpm is None else self.servo_rpm
        out["servo_no_load_rad_s"] = rpm_to_rad_s(rpm)
        out["world_file"] = self.world_file
        return out


def sim_setup(args: argparse.Namespace, n_modules: int) -> SimSetup:
    """Build the world's configuration from --world and the flags (flags win)."""
    from sim_backend.markers import MarkerConfig
    from sim_backend.obstacles import ObstacleField
    from sim_backend.world import DEFAULT_LIFT_THRESHOLD_RAD, DEFAULT_STEP_S, WorldConfig

    spec = _world_file(args.world) if getattr(args, "world", None) else {}
    mu = args.mu if args.mu is not None else spec.get("mu", 0.5)
    require_mu(mu)
    model = args.world_model or spec.get("model", "quasistatic")
    start = spec.get("start", [0.0, 0.0, 0.0])
    if args.start:
        start = _numbers(args.start, 3, "--start", "0,0,0")
        if not all(-MAX_START <= v <= MAX_START for v in start):
            raise UsageError(
                f"--start {args.start} is outside ±{MAX_START:g} (m, m, deg), the range a world "
                "file's start takes",
                "e.g. --start 0,0,0 or --start 1.5,-0.2,90",
            )
    pose = (start[0], start[1], math.radians(start[2]))
    servo_rpm = args.servo_rpm if args.servo_rpm is not None else spec.get("servo_rpm")
    if servo_rpm is not None and not 0 < servo_rpm <= RATED_NO_LOAD_RPM:
        raise UsageError(
            f"--servo-rpm {servo_rpm:g} is outside (0, {RATED_NO_LOAD_RPM:g}]",
            f"an AX-12A turns at most {RATED_NO_LOAD_RPM:g} rpm (the e-manual's no-load speed at "
            "12 V, the simulated servos' default): pass less, e.g. --servo-rpm 45",
        )
    field = None
    field_csv = args.field or spec.get("field_csv")
    origin = spec.get("field_origin")
    if args.field_origin:
        origin = _numbers(args.field_origin, 2, "--field-origin", "-0.55,-0.45")
        if not field_csv:
            raise UsageError(
                "--field-origin without a field: neither --field nor the world file gives one",
                "add --field CSV (or field: {csv: ...} to the --world file), or drop "
                "--field-origin",
            )
        if not all(abs(v) <= MAX_FIELD_ORIGIN_M for v in origin):
            raise UsageError(
                f"--field-origin {args.field_origin} is outside ±{MAX_FIELD_ORIGIN_M:g} m, the "
                "range a world file's origin_m takes",
                "e.g. --field-origin -0.55,-0.45",
            )
    turn_deg = 0.0
    if field_csv:
        board = ObstacleField.load_csv(field_csv)
        if origin is None:
            board, turn_deg, origin = _field_ahead(board, pose)
        field = board.placed((origin[0], origin[1]))
    step_s = spec.get("step_ms", DEFAULT_STEP_S * 1000) / 1000
    threshold = math.radians(spec["lift_threshold_deg"]) if "lift_threshold_deg" in spec else None
    world = WorldConfig(
        mu=mu,
        model=model,
        start_pose=pose,
        step_s=step_s,
        lift_threshold_rad=DEFAULT_LIFT_THRESHOLD_RAD if threshold is None else threshold,
        field=field,
    )
    m = dict(spec.get("markers", {}))
    for flag, key in (
        ("marker_noise_mm", "noise_mm"),
        ("marker_dropout", "dropout_rate"),
        ("marker_gap_frames", "dropout_frames"),
        ("marker_seed", "seed"),
    ):
        value = getattr(args, flag, None)
        if value is None:
            continue
        name = "--" + flag.replace("_", "-")
        low, high = MARKER_RANGES.get(key, (0, MAX_MARKER_SEED))
        if not low <= value <= high:  # NaN fails too
            example = 1 if key == "seed" else low
            raise UsageError(f"{name} {value} is outside {low}..{high}", f"e.g. {name} {example}")
        m[key] = value
    if getattr(args, "foot_markers", False):
        m["foot_markers"] = True
    try:
        markers = MarkerConfig(
            height_m=m.get("height_m", 0.05),
            foot_markers=m.get("foot_markers", False),
            noise_m=m.get("noise_mm", 0.0) / 1000,
            dropout_rate=m.get("dropout_rate", 0.0),
            dropout_frames=m.get("dropout_frames", 10.0),
            seed=m.get("seed"),
        )
    except ValueError as err:
        raise UsageError(
            f"markers: {err}", "noise in mm, dropout rate in [0, 1), gaps >= 1"
        ) from None
    return SimSetup(
        world,
        markers,
        servo_rpm,
        world_file=getattr(args, "world", None),
        field_csv=field_csv or None,
        field_turn_deg=turn_deg,
    )


def _field_ahead(board: Any, pose: tuple[float, float, float]) -> tuple[Any, float, list[float]]:
    """The default placement of a Lego field for a robot starting at `pose` (x m, y m, heading
    rad): the board turned by the quarter turn nearest the heading, so that its length (its
    rows) lies along the way the robot walks, head first, and its corner (m) such that the
    start is FIELD_FROM_EDGE_M in from its near edge along the heading and centred across it.
    Returns the turned board, the turn (deg) and the corner."""
    quarter = round(pose[2] / (0.5 * math.pi))
    turned = board.turned(quarter)
    length = board.size_m[0]  # the length it had along x, now along the heading
    ahead = 0.5 * length - FIELD_FROM_EDGE_M
    centre = (pose[0] + ahead * math.cos(pose[2]), pose[1] + ahead * math.sin(pose[2]))
    size_x, size_y = turned.size_m
    return turned, 90.0 * (quarter % 4), [centre[0] - 0.5 * size_x, centre[1] - 0.5 * size_y]


REPORTED_DATA_PORT = 1511  # what the simulated OptiTrack's server info says, as Motive's


def _port_pair(text: str) -> tuple[int, int]:
    fix = "pass CMD_PORT:DATA_PORT, e.g. --mocap-sim 1510:1511 (0 = a free port)"
    cmd, _, data = text.partition(":")
    try:
        ports = int(cmd), int(data or "0")
    except ValueError:
        raise UsageError(f"--mocap-sim {text!r} is not CMD_PORT:DATA_PORT", fix) from None
    if not all(0 <= p < 65536 for p in ports):
        raise UsageError(f"--mocap-sim {text!r}: ports must be 0..65535", fix)
    if ports[0] == ports[1] != 0:
        raise UsageError(f"--mocap-sim {text!r}: the command and data ports are one port", fix)
    return ports


class SimRun:
    """`robotctl run --sim`: the loopback servos, the world around them (child process), the
    simulated OptiTrack when recording or with --mocap-sim (not with --mocap), and the summary."""

    def __init__(self, args: argparse.Namespace, plan: Any) -> None:
        from sim_backend.loopback import LoopbackBus
        from sim_backend.sim_mocap import GaitWindow, MocapOptions, SimProcess
        from sim_backend.world import make_servos

        self.plan = plan
        self.setup = sim_setup(args, plan.robot.n_modules)
        servos = make_servos(plan.robot.all_servo_ids(), no_load_rpm=self.setup.servo_rpm)
        self.bus = LoopbackBus(servos=servos)
        mocap = None
        self._ingest_data_port = 0
        if args.mocap_sim is not None and args.mocap:
            raise UsageError(
                "--mocap-sim with --mocap: the trial records the real OptiTrack, not the sim",
                "drop --mocap-sim, or drop --mocap to record the simulated OptiTrack",
            )
        wants = args.mocap_sim is not None or bool(args.record)
        if wants and not args.mocap:
            command, data = _port_pair(args.mocap_sim or "0:0")
            # The server reports a data port (Motive its own) but streams to the address the
            # ingest's CONNECT comes from: without one given, the ingest binds a free port
            # itself (a port picked here and bound later could be taken in between).
            self._ingest_data_port = data
            mocap = MocapOptions(
                command_port=command,
                data_port=data or REPORTED_DATA_PORT,
                markers=self.setup.markers,
            )
        lock = getattr(self.bus, "lock", None) or self.bus._lock
        self.process = SimProcess(plan.robot, servos, lock, self.setup.world, mocap)
        self.window = GaitWindow()
        self.result: Any = None

    @property
    def mocap_target(self) -> Any:
        """Where the ingest finds the simulated OptiTrack (a MocapTarget), or None."""
        from robot_ctl.mocap.ingest import MocapTarget

        if self.process.mocap is None or self.process.command_port is None:
            return None
        return MocapTarget(
            "127.0.0.1",
            self.process.command_port,
            self._ingest_data_port,
            data_port_flag="data port in --mocap-sim CMD_PORT:DATA_PORT (0:0 picks free ports)",
            simulated=True,
        )

    def __enter__(self) -> SimRun:
        try:
            self.process.start()
        except RuntimeError as err:
            port = self.process.mocap.command_port if self.process.mocap is not None else 0
            # The child reports its error as text: "OSError: [Errno 98] Address already in use".
            if port and f"[Errno {errno.EADDRINUSE}]" in str(err):
                raise UsageError(
                    f"the simulated OptiTrack cannot take command port {port} on 127.0.0.1: it "
                    "is in use (another robotctl run --sim, sim mocap or NatNet server?)",
                    "stop the other one, or give --mocap-sim other ports (--mocap-sim 0:0 "
                    "picks free ones)",
                ) from None
            raise UsageError(
                f"the simulated world did not start: {err}",
                "check --world/--field, and that the command port is free (--mocap-sim 0:0)",
            ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.result = self.process.stop()
        except RuntimeError as err:
            if not self.process.failure_told:  # else the trial's stop reason said it
                print(f"robotctl run: {err}; no world summary", file=sys.stderr)
        except (EOFError, OSError) as err:
            print(f"robotctl run: the simulated world failed: {err}", file=sys.stderr)

    def sink(self, kind: str, payload: bytes, t_ns: int) -> None:
        """The trial's sink: notes the gait window, and raises (once) `WorldGone` when the
        world's process ended mid-run, which stops the trial safely (exit 8)."""
        self.window(kind, payload, t_ns)
        self.process.check()

    def summary_lines(self) -> list[str]:
        """The world's motion next to the model's prediction (empty if the world failed)."""
        from sim_backend.sim_mocap import run_summary

        if self.result is None:
            return []
        summary = run_summary(
            self.result,
            self.window,
            self.plan.robot,
            self.plan.gait,
            self.plan.freq_hz,
            self.plan.hz,
            self.setup.world,
        )
        return list(summary.lines)


# ---------------------------------------------------------------------------- sim mocap


def register_mocap(sim_commands: argparse._SubParsersAction) -> None:
    """Add `sim mocap` to the `sim` sub-parsers."""
    m = sim_commands.add_parser(
        "mocap",
        help="simulated OptiTrack streaming the simulated world (NatNet over UDP unicast)",
        description=(
            "Run the simulated world (servo models moving a body over a floor with friction mu, "
            "optionally a Lego field) and stream it as OptiTrack Motive does: NatNet frames with "
            "one labeled marker and one rigid body per module, SERVERINFO, MODELDEF and echo "
            "replies on the command port, frames unicast to each client that connects, at the "
            "address its CONNECT came from, as Motive's unicast. The first stdout line says "
            "where; with --serve-bus the second is the pty of the world's servos (drive them "
            "with `robotctl run --port PTY`); --gait drives them itself. Runs until "
            "Ctrl-C/SIGTERM or --duration, then prints a JSON summary."
        ),
    )
    robot = m.add_mutually_exclusive_group()
    robot.add_argument("--robot", metavar="FILE", help="robot config YAML (default robot_n6)")
    robot.add_argument("--modules", type=int, help="use the shipped robot_n<N>.yaml (4..8)")
    m.add_argument("--fps", type=float, default=360.0, help="frames per second (360)")
    m.add_argument(
        "--natnet",
        default="4.1",
        choices=("4.1", "4.2", "4.0", "3.1", "3.0"),
        help="NatNet version",
    )
    m.add_argument("--command-port", type=int, default=1510, help="command port (1510; 0 free)")
    m.add_argument(
        "--data-port",
        type=int,
        default=1511,
        help="the data port its server info reports (1511); frames go to each client's address",
    )
    m.add_argument(
        "--client",
        default="127.0.0.1",
        help="loopback host served (127.0.0.1): its clients connect on this computer",
    )
    drive = m.add_mutually_exclusive_group()
    drive.add_argument(
        "--serve-bus", action="store_true", help="serve the world's servos on a virtual U2D2"
    )
    drive.add_argument("--gait", help="drive the world's servos with this gait (e.g. body60)")
    m.add_argument(
        "--freq",
        type=float,
        help=f"gait cycles per second for --gait (default {DEFAULT_GAIT_FREQ_HZ:g})",
    )
    m.add_argument("--duration", type=float, help="stop after this many seconds")
    add_world_flags(m, for_run=False)
    m.set_defaults(func=run_mocap, command="sim mocap")  # `robotctl sim mocap: error:`


def _mocap_robot(args: argparse.Namespace) -> Any:
    from robot_ctl.config import default_robot_path, load_robot

    if args.robot:
        return load_robot(args.robot)
    if args.modules is not None:
        if not 4 <= args.modules <= 8:
            raise UsageError(
                f"--modules {args.modules}: robots ship for 4..8 modules",
                "pass --modules 4..8 or --robot FILE",
            )
        return load_robot(default_robot_path(args.modules))
    return load_robot(default_robot_path())


def _check_mocap_flags(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise UsageError(f"--fps {args.fps:g} is outside (0, 1000]", "e.g. --fps 360")
    for flag in ("command_port", "data_port"):
        port = getattr(args, flag)
        lowest = 0 if flag == "command_port" else 1
        if not lowest <= port < 65536:
            raise UsageError(
                f"--{flag.replace('_', '-')} {port} is not a UDP port",
                f"pass {lowest}..65535",
            )
    if args.command_port == args.data_port:  # a server info no NatNet client can follow
        raise UsageError(
            f"--command-port and --data-port are both {args.data_port}",
            "give two ports, e.g. --command-port 1510 --data-port 1511",
        )
    _check_client(args.client)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(
            f"--duration {args.duration:g} must be a finite number > 0", "e.g. --duration 10"
        )
    if args.freq is not None and args.gait is None:
        raise UsageError(
            "--freq without --gait: nothing here drives the servos at a gait frequency",
            "add --gait NAME (e.g. --gait body60 --freq 1), or drop --freq (with --serve-bus "
            "the `robotctl run --freq` that drives the servos sets it)",
        )
    if args.freq is not None and not (
        math.isfinite(args.freq) and MIN_FREQ_HZ <= args.freq <= MAX_FREQ_HZ
    ):
        raise UsageError(
            f"--freq {args.freq:g} is outside {MIN_FREQ_HZ:g}..{MAX_FREQ_HZ:g} Hz (as run takes)",
            "e.g. --freq 0.5",
        )


def _check_client(client: str) -> None:
    """Refuse a `sim mocap --client` frames cannot reach: not unicast (a broadcast address as
    far as this computer's kernel knows them, `natnet_server.broadcast_addresses`), or not this
    computer. The command port is on 127.0.0.1 only and the stream starts at a client's
    CONNECT there, so the client is on this computer, and robotctl's recorders connected to
    127.0.0.1 take frames on 127.0.0.1."""
    from sim_backend.natnet_server import is_unicast, unicast_problem

    try:
        address = ipaddress.IPv4Address(client)
    except ValueError:
        raise UsageError(
            f"--client {client!r} is not an IPv4 address", "e.g. --client 127.0.0.1"
        ) from None
    broadcast = is_unicast(address) and unicast_problem(client) is not None
    if not is_unicast(address) or broadcast:
        note = " (a broadcast address of one of this computer's networks)" if broadcast else ""
        raise UsageError(
            f"--client {client}: the simulated OptiTrack sends unicast only{note}",
            "pass the receiving host's address, e.g. --client 127.0.0.1",
        )
    if not address.is_loopback:
        raise UsageError(
            f"--client {client} is not a loopback address: the simulated OptiTrack takes "
            "commands on 127.0.0.1 only and starts streaming when a client connects there, so "
            "its client is on this computer, and robotctl's recorders there take frames on "
            "127.0.0.1 (a client elsewhere would never get a frame)",
            "drop --client (frames go to 127.0.0.1) and record on this computer, e.g. "
            "`robotctl mocap record --server 127.0.0.1 --data-port PORT`",
        )


def run_mocap(args: argparse.Namespace) -> int:
    """Serve the simulated OptiTrack until SIGINT/SIGTERM or --duration; JSON summary at the end."""
    _check_mocap_flags(args)
    robot = _mocap_robot(args)
    setup = sim_setup(args, robot.n_modules)
    from robot_ctl.gait import parse_gait, require_resolved_wave
    from sim_backend.loopback import LoopbackBus
    from sim_backend.sim_mocap import GaitDriver, MocapOptions, SimProcess
    from sim_backend.virtual_u2d2 import VirtualU2D2
    from sim_backend.world import make_servos

    gait = parse_gait(args.gait) if args.gait else None
    freq = DEFAULT_GAIT_FREQ_HZ if args.freq is None else args.freq
    if gait is not None:
        require_resolved_wave(gait, robot.n_modules)
        lag = _gait_speed_warning(robot, gait, freq, setup.servo_rpm)
        if lag:
            print(f"robotctl sim mocap: warning: {lag}", file=sys.stderr, flush=True)
    servos = make_servos(robot.all_servo_ids(), no_load_rpm=setup.servo_rpm)
    mocap = MocapOptions(
        fps=args.fps,
        natnet=args.natnet,
        command_port=args.command_port,
        client_host=args.client,
        data_port=args.data_port,
        markers=setup.markers,
    )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    u2d2 = VirtualU2D2(servos=servos, off_loop_cpu=True) if args.serve_bus else None
    bus = LoopbackBus(servos=servos)
    driver = GaitDriver(bus, robot, gait, freq) if gait is not None else None
    lock = u2d2.lock if u2d2 is not None else (getattr(bus, "lock", None) or bus._lock)
    # With --serve-bus the servos stand in for hardware that answers at once: the world yields.
    process = SimProcess(robot, servos, lock, setup.world, mocap, yield_to_servos=u2d2 is not None)
    previous = {sig: signal.signal(sig, on_signal) for sig in stop_signals()}  # SIGHUP too
    try:
        try:
            process.start()
        except RuntimeError as err:
            raise UsageError(
                f"the simulated OptiTrack did not start: {err}",
                f"check that command port {args.command_port} is free (--command-port 0 picks one)",
            ) from None
        try:
            print(
                f"NatNet {args.natnet} server on 127.0.0.1:{process.command_port}, "
                f"{args.fps:g} FPS to each client that connects from {args.client}",
                flush=True,
            )
            if u2d2 is not None:
                u2d2.start()
                print(u2d2.port_path, flush=True)
            bus.open()
            if driver is not None:
                driver.start()
            print(
                f"robotctl sim mocap: {robot.name}, {setup.world.model} world, mu "
                f"{setup.world.mu:g}"
                + (", Lego field" if setup.world.field else "")
                + (f", gait {gait.name} at {freq:g} Hz" if gait else "")
                + "; Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            stop.wait(args.duration)
        finally:
            if driver is not None:
                driver.stop()
            if u2d2 is not None:
                u2d2.stop()
            result = process.stop()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    import numpy as np

    history = result.history
    pose = history.pose[-1] if history.t.size else np.zeros(3)
    print(
        json.dumps(
            {
                **result.server_stats,
                "marker_frames": result.marker_frames,
                "occluded_marker_frames": result.occluded_marker_frames,
                "world_samples": int(history.t.size),
                "distance_m": float(np.linalg.norm(history.pose[-1, :2] - history.pose[0, :2]))
                if history.t.size
                else 0.0,
                # as --start gives it: x, y (m), heading (deg)
                "end_pose_m_m_deg": [
                    round(float(pose[0]), 6),
                    round(float(pose[1]), 6),
                    round(math.degrees(float(pose[2])), 4),
                ],
                "sampler_late": result.samples_late,
                "long_gap_s": round(result.long_gap_s, 4),
                "frames_stale": result.frames_stale,
                "frames_waited": result.frames_waited,
                "max_stale_s": round(result.max_stale_s, 4),
            }
        ),
        flush=True,
    )
    from sim_backend.sim_mocap import stale_frames_warning

    stale = stale_frames_warning(result, in_run=False)
    if stale is not None:
        print(f"robotctl sim mocap: {stale}", file=sys.stderr, flush=True)
    starved = sampler_warning(result, setup.world.step_s)
    if starved is not None:
        print(f"robotctl sim mocap: warning: {starved}", file=sys.stderr, flush=True)
    return ExitCode.OK


def _gait_speed_warning(
    robot: Any, gait: Any, freq_hz: float, servo_rpm: float | None
) -> str | None:
    """`run`'s joint-speed warning for `gait` at `freq_hz` (cycles/s) on the simulated servos
    (`servo_rpm`, None: the AX-12A's no-load speed), or None when every joint keeps up; an
    unsafe gait raises here, before anything starts, as `run` refuses it."""
    from robot_ctl.control.safety import check_gait, servo_speed_warning
    from robot_ctl.gait import GaitGenerator

    report = check_gait(robot, GaitGenerator(gait, robot.n_modules), freq_hz=freq_hz)
    return servo_speed_warning(report, freq_hz, servo_rpm)


def sampler_warning(result: Any, step_s: float) -> str | None:
    """In words, when the servo sampler that feeds the world (every `step_s` s) was starved:
    more than SAMPLER_LATE_WARN_SHARE of its samples late (it woke over a step late and skipped
    what it missed), or more than 0.5 % of the time (as `run --sim` warns) in gaps over
    LONG_GAP_S between samples, which the world interpolated. None otherwise. `result`: the
    world's SimResult."""
    from sim_backend.world import LONG_GAP_S

    t = result.history.t
    span = float(t[-1] - t[0]) if t.size > 1 else 0.0
    samples = round(span / step_s) + 1 if t.size else 0  # the history keeps fewer past 20 s
    late = int(result.samples_late)
    gaps = float(result.long_gap_s) > 0.005 * span > 0
    if not samples or (late <= SAMPLER_LATE_WARN_SHARE * samples and not gaps):
        return None
    text = (
        f"the servo sampler that feeds the world woke over a {step_s * 1000:g} ms step late "
        f"{late} times in {samples} samples ({late / samples:.0%}) and skipped the steps it "
        "missed"
    )
    if gaps:
        text += (
            f"; {result.long_gap_s:.2f} s of {span:.1f} s fell in gaps over "
            f"{LONG_GAP_S * 1000:.0f} ms between samples, which the world interpolated"
        )
    return (
        text + ": this computer was too busy for it, so the world's motion (and the markers "
        "streamed) only approximate the servos' there; rerun on a quieter machine"
    )
