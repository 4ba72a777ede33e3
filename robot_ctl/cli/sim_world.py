"""The simulated world's flags and files (`add_world_flags`, `sim_setup`), shared by `robotctl run
--sim` and `robotctl sim mocap`, and `SimRun`, the simulator `run --sim` builds: the world process
with its servos and, when asked, its simulated OptiTrack. Nothing here imports `sim_backend`
until a simulator is asked for.
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robot_ctl.errors import UsageError
from robot_ctl.hal.units import RATED_NO_LOAD_RPM
from robot_ctl.model.friction import MAX_MU, MIN_MU, require_mu

SAMPLER_LATE_WARN_SHARE = 0.05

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
MIN_SERVO_RPM = 1.0  # 6 °/s: slower, the simulated servo is a typo, not a study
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
        ("servo_rpm", MIN_SERVO_RPM, RATED_NO_LOAD_RPM, "e.g. servo_rpm: 45"),
        ("step_ms", MIN_WORLD_STEP_MS, 50, "e.g. step_ms: 1"),
    ):
        if top.has(key):
            out[key] = top.child(key).number_in(lo, hi, fix, lo_open=key == "step_ms")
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
    if servo_rpm is not None and not MIN_SERVO_RPM <= servo_rpm <= RATED_NO_LOAD_RPM:
        raise UsageError(
            f"--servo-rpm {servo_rpm:g} is outside [{MIN_SERVO_RPM:g}, {RATED_NO_LOAD_RPM:g}]",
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
        from sim_backend.world import robot_servos

        self.plan = plan
        self.setup = sim_setup(args, plan.robot.n_modules)
        servos = robot_servos(plan.robot, no_load_rpm=self.setup.servo_rpm)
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
            marker_dropout=self.setup.markers.dropout_rate,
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
