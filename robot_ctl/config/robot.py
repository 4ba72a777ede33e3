"""Robot configs: servo ids, calibration, joint limits and geometry of one centipede robot.

A robot YAML (see `firmware_config/robot_n6.yaml`, fully commented) is loaded by `load_robot` into
a frozen `RobotConfig`. Layout decisions (also in the YAML comments):

- Modules are listed head first; module i (1-based) is `modules[i-1]` in the file.
- Every module has a `lift` and a `retract` joint. Body joint i sits at the front of module i,
  between module i-1 and module i, so the head (module 1) has none: a robot of n modules has
  3n - 1 servos on its bus. `all_servo_ids()` lists exactly those.
- The shipped robots number module i's servos body 3i-2, lift 3i-1, retract 3i, which leaves id 1
  free: a new AX-12A ships with id 1, so a spare plugged in never collides with a robot servo
  (give it its id with `robotctl firmware set-id --from 1 --to ID`).
- A joint maps its angle q (rad, sign convention of `robot_ctl.control.jointmap`) to ticks as
  ticks = zero_offset_ticks + direction * q / RAD_PER_TICK, within [min_ticks, max_ticks].

Units inside are SI (m, kg, rad, rad/s); the YAML uses degrees only in keys ending in `_deg`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from robot_ctl.config.validate import Node, load_yaml_document
from robot_ctl.errors import ConfigError
from robot_ctl.hal.control_table import MAX_ID
from robot_ctl.hal.units import AX12A_MASS_KG, RAD_PER_TICK, TICKS_PER_REV_RANGE
from robot_ctl.telemetry import keys

MIN_MODULES = 3
MAX_MODULES = 8
DEFAULT_MODULES = 6
JOINT_KINDS = ("body", "lift", "retract")
MAX_SERVO_SPEED_DEG_S = 684.0
"""Moving Speed's ceiling, 114 rpm, in degrees per second: the most a joint's speed limit may
allow (the motor itself turns at most 59 rpm, `robot_ctl.hal.units.RATED_NO_LOAD_RPM`: a gait
asking more runs with a warning that the joints will lag)."""

JOINT_KEYS = ("servo_id", "zero_offset_ticks", "direction", "min_ticks", "max_ticks")
MIN_ROBOT_MASS_KG = 0.01  # the whole robot; lighter, the model's torques lose their digits
MAX_ROBOT_MASS_KG = 50.0
_GEOMETRY_REQUIRED = ("module_length_m", "leg_length_m", "mass_kg", "body_width_m")
_GEOMETRY_OPTIONAL = ("leg_width_m", "leg_mount_x_m")
_SAFETY_KEYS = ("collision_clearance_m", "max_joint_speed_deg_s")
MIN_LIFT_DEG = 3.0  # lift_angle_deg: 10 ticks of the lift servo, a foot a few mm up
MAX_LIFT_DEG = 60.0
_TOP_REQUIRED = ("name", "n_modules", "lift_angle_deg", "geometry", "modules")
_TOP_OPTIONAL = ("safety", "description")


@dataclass(frozen=True)
class JointConfig:
    """One servo joint: bus id, calibration (zero offset, direction sign) and limits in ticks."""

    servo_id: int
    zero_offset_ticks: int
    direction: int  # +1 or -1: sign between the joint angle and the servo's tick direction
    min_ticks: int
    max_ticks: int

    @property
    def min_rad(self) -> float:
        """Smallest joint angle (rad, relative to the zero offset) the limits allow."""
        return min(self.ticks_to_angle(self.min_ticks), self.ticks_to_angle(self.max_ticks))

    @property
    def max_rad(self) -> float:
        """Largest joint angle (rad, relative to the zero offset) the limits allow."""
        return max(self.ticks_to_angle(self.min_ticks), self.ticks_to_angle(self.max_ticks))

    def angle_to_ticks(self, angle_rad: float) -> float:
        """Unrounded, unclipped ticks for a joint angle in rad."""
        return self.zero_offset_ticks + self.direction * angle_rad / RAD_PER_TICK

    def ticks_to_angle(self, ticks: float) -> float:
        """Joint angle in rad for a tick value."""
        return (ticks - self.zero_offset_ticks) * self.direction * RAD_PER_TICK


@dataclass(frozen=True)
class ModuleConfig:
    """Module `index` (1 = head): its body joint (None on the head), lift and retract joints."""

    index: int
    body: JointConfig | None
    lift: JointConfig
    retract: JointConfig

    def joints(self) -> list[tuple[str, JointConfig]]:
        """(kind, joint) for each joint this module has, in the order body, lift, retract."""
        out = [("body", self.body)] if self.body is not None else []
        return [*out, ("lift", self.lift), ("retract", self.retract)]


@dataclass(frozen=True)
class Geometry:
    """Dimensions for the model and the self-collision envelope (m, kg).

    module_length_m: pitch, body joint to body joint (module i spans ±pitch/2 about its centre,
    its body joint at +pitch/2). leg_length_m: retraction axis to foot tip, each side (the paper's
    12 cm legs). body_width_m: width of the module body. leg_width_m: thickness of a leg (its
    collision capsule diameter). leg_mount_x_m: retraction axis along the module axis from the
    module centre, + toward the head. mass_kg: the whole robot.
    """

    module_length_m: float
    leg_length_m: float
    mass_kg: float
    body_width_m: float
    leg_width_m: float = 0.012
    leg_mount_x_m: float = 0.0


@dataclass(frozen=True)
class SafetyConfig:
    """Safety margins: minimum clearance of the collision envelope (m), max joint speed (rad/s)."""

    collision_clearance_m: float = 0.005
    max_joint_speed_rad_s: float = math.radians(600.0)


@dataclass(frozen=True)
class RobotConfig:
    """A validated robot: modules head first, geometry, lift angle (rad), safety margins."""

    name: str
    n_modules: int
    modules: tuple[ModuleConfig, ...]
    geometry: Geometry
    lift_angle_rad: float
    source: Path
    safety: SafetyConfig = SafetyConfig()

    def all_servo_ids(self) -> list[int]:
        """Every servo id on the robot's bus (3n - 1 of them), sorted."""
        return sorted(joint.servo_id for module in self.modules for _, joint in module.joints())

    def joints(self) -> list[tuple[int, str, JointConfig]]:
        """(module index, kind, joint) for every joint, head first, body/lift/retract order."""
        return [(m.index, kind, joint) for m in self.modules for kind, joint in m.joints()]

    def joint_by_id(self, servo_id: int) -> tuple[int, str, JointConfig]:
        """(module index, kind, joint) of the joint driven by `servo_id`; KeyError if none."""
        for entry in self.joints():
            if entry[2].servo_id == servo_id:
                return entry
        raise KeyError(f"servo {servo_id} is not part of robot {self.name!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON view (SI units: m, kg, rad, rad/s; ticks for joints), e.g. for telemetry."""
        return {
            "name": self.name,
            "n_modules": self.n_modules,
            "source": str(self.source),
            "lift_angle_rad": self.lift_angle_rad,
            "geometry": asdict(self.geometry),
            "safety": asdict(self.safety),
            "modules": [
                {
                    "index": m.index,
                    **{kind: asdict(joint) for kind, joint in m.joints()},
                }
                for m in self.modules
            ],
        }

    @property
    def body_length_m(self) -> float:
        """Length of the robot along its backbone: n × module pitch."""
        return self.n_modules * self.geometry.module_length_m

    def summary(self) -> str:
        """A few human-readable lines: name, modules, servo ids, geometry, limits in degrees."""
        g = self.geometry
        lines = [
            f"robot {self.name}: {self.n_modules} modules, {len(self.all_servo_ids())} servos "
            f"(ids {id_ranges(self.all_servo_ids())})",
            f"  geometry: pitch {g.module_length_m:.3f} m, legs {g.leg_length_m:.3f} m, "
            f"body width {g.body_width_m:.3f} m, mass {g.mass_kg:.2f} kg, "
            f"body length {self.body_length_m:.3f} m",
            f"  lift angle {math.degrees(self.lift_angle_rad):.1f} deg; collision clearance "
            f"{self.safety.collision_clearance_m * 1000:.1f} mm; max joint speed "
            f"{math.degrees(self.safety.max_joint_speed_rad_s):.0f} deg/s",
            "  module  joint    id  zero  dir  limits (ticks)   limits (deg)",
        ]
        for index, kind, joint in self.joints():
            lines.append(
                f"  {index:>6}  {kind:<7} {joint.servo_id:>3}  {joint.zero_offset_ticks:>4}  "
                f"{joint.direction:+d}   {joint.min_ticks:>4}..{joint.max_ticks:<4}      "
                f"{math.degrees(joint.min_rad):+6.1f}..{math.degrees(joint.max_rad):+.1f}"
            )
        return "\n".join(lines)


def id_ranges(ids: list[int]) -> str:
    """`[2, 3, 4, 5, 9]` → `2-5, 9`."""
    parts: list[str] = []
    start = prev = None
    for servo_id in [*ids, None]:
        if start is None or prev is None:
            start = prev = servo_id
        elif servo_id is not None and servo_id == prev + 1:
            prev = servo_id
        else:
            parts.append(f"{start}-{prev}" if prev != start else f"{start}")
            start = prev = servo_id
    return ", ".join(parts)


def firmware_config_dir() -> Path:
    """The installed `firmware_config` data directory (robot and servo-provisioning YAML).

    Found with importlib.resources; under an editable install setuptools gives the namespace
    package a placeholder path entry that importlib.resources rejects, so the first real
    directory on the package path is used then.
    """
    import importlib.resources

    try:
        return Path(str(importlib.resources.files("firmware_config")))
    except (NotADirectoryError, TypeError):
        import firmware_config

        for entry in firmware_config.__path__:
            if Path(entry).is_dir():
                return Path(entry)
        raise


def default_robot_path(n_modules: int = DEFAULT_MODULES) -> Path:
    """Path of the shipped robot config for `n_modules` modules (3 ≤ n ≤ 8, files for 4..8)."""
    path = firmware_config_dir() / f"robot_n{n_modules}.yaml"
    if not path.is_file():
        shipped = sorted(p.name for p in firmware_config_dir().glob("robot_n*.yaml"))
        raise ConfigError(
            f"no shipped robot config for {n_modules} modules ({path} does not exist)",
            f"pass --robot FILE with your own robot, or use one of: {', '.join(shipped)}",
        )
    return path


def template_calibration_warning(robot: RobotConfig) -> str | None:
    """The warning for a robot whose zero offsets and directions are those of the shipped
    config for its module count (the template itself, or a copy whose calibration was never
    done), None otherwise: a real joint then stands elsewhere than the gait and the collision
    check assume, and a wrong sign lifts the stance foot."""
    try:
        shipped = load_robot(default_robot_path(robot.n_modules), check_mass=False)
    except ConfigError:
        return None
    calibration = [(j.servo_id, j.zero_offset_ticks, j.direction) for _, _, j in robot.joints()]
    template = [(j.servo_id, j.zero_offset_ticks, j.direction) for _, _, j in shipped.joints()]
    if calibration != template:
        return None
    return (
        f"robot {robot.name} ({robot.source}) has the zero offsets and directions of the shipped "
        f"template {shipped.source.name}, not a calibration of your robot: each joint's zero pose "
        "and sign decide where it goes\n  fix: calibrate a copy (README, 'First day with a new "
        "robot': `robotctl scan` reads each joint's position) and pass --robot FILE"
    )


def load_robot(path: str | Path, *, check_mass: bool = True) -> RobotConfig:
    """Load and validate a robot YAML; raises ConfigError naming file, key path, value and fix.
    `check_mass=False` takes a `mass_kg` lighter than the robot's servos (a trial recorded
    before that was refused keeps its robot: `mass_below_servos` tells)."""
    top = load_yaml_document(
        path,
        "robot config",
        f"check the path; the shipped robots are {firmware_config_dir()}/robot_n4.yaml .. "
        "robot_n8.yaml",
        f"start from a copy of a shipped robot, e.g. {firmware_config_dir()}/robot_n6.yaml",
    )
    top.mapping(_TOP_REQUIRED, _TOP_OPTIONAL)
    name_node = top.child("name")
    name = name_node.string("give the robot a short name, e.g. `name: centipede-n6`")
    if not keys.is_valid_robot_name(name):
        raise name_node.error(
            f"robot names become zenoh keys (robotctl/<name>/cmd): {keys.ROBOT_NAME_RULE}",
            "rename it, e.g. `name: centipede-n6`",
        )
    n_node = top.child("n_modules")
    n_modules = n_node.int_in(
        MIN_MODULES, MAX_MODULES, f"robots have {MIN_MODULES}..{MAX_MODULES} modules"
    )
    lift_node = top.child("lift_angle_deg")
    lift_fix = "the lift tilt is a few tens of degrees, e.g. `lift_angle_deg: 20`"
    lift_deg = lift_node.number_in(0.0, MAX_LIFT_DEG, lift_fix, lo_open=True)
    if lift_deg < MIN_LIFT_DEG:
        radians = (
            f" ({lift_deg:g} looks like radians, {math.degrees(lift_deg):.3g} deg)"
            if lift_deg <= math.pi / 2
            else ""
        )
        raise lift_node.error(
            f"under {MIN_LIFT_DEG:g} deg the lift servo turns by a few ticks and no foot leaves "
            f"the floor{radians}",
            f"write the tilt in degrees: {lift_fix}",
        )
    geometry = _load_geometry(top.child("geometry"))
    safety = _load_safety(top.child("safety")) if top.has("safety") else SafetyConfig()
    modules = _load_modules(top.child("modules"), n_modules, n_node)
    robot = RobotConfig(
        name=name,
        n_modules=n_modules,
        modules=modules,
        geometry=geometry,
        lift_angle_rad=math.radians(lift_deg),
        source=Path(path),
        safety=safety,
    )
    _check_lift_fits(top, robot)
    if check_mass:
        _check_mass(top, robot)
    return robot


MAX_LENGTH_M = 1.0  # a module pitch or leg length beyond this is a typo (cm for m), not a robot


def _load_geometry(node: Node) -> Geometry:
    node.mapping(_GEOMETRY_REQUIRED, _GEOMETRY_OPTIONAL)
    pitch = node.child("module_length_m").number_in(
        0.0, MAX_LENGTH_M, "the module pitch in metres, e.g. `module_length_m: 0.17`", lo_open=True
    )
    leg = node.child("leg_length_m").number_in(
        0.0, MAX_LENGTH_M, "axis-to-foot leg length in metres (the paper: 0.12)", lo_open=True
    )
    mass = node.child("mass_kg").number_in(
        MIN_ROBOT_MASS_KG, MAX_ROBOT_MASS_KG, "the whole robot's mass in kg, e.g. `mass_kg: 1.5`"
    )
    width = node.child("body_width_m").number_in(
        0.0, pitch, "the module body width in metres, less than the pitch", lo_open=True
    )
    leg_width = 0.012
    if node.has("leg_width_m"):
        leg_width = node.child("leg_width_m").number_in(
            0.0, 0.1, "the leg thickness in metres, e.g. 0.012", lo_open=True
        )
    mount = 0.0
    if node.has("leg_mount_x_m"):
        mount = node.child("leg_mount_x_m").number_in(
            -pitch / 2, pitch / 2, "the leg axis offset from the module centre, within ±pitch/2"
        )
    return Geometry(pitch, leg, mass, width, leg_width, mount)


def _load_safety(node: Node) -> SafetyConfig:
    node.mapping((), _SAFETY_KEYS)
    clearance = SafetyConfig.collision_clearance_m
    if node.has("collision_clearance_m"):
        clearance = node.child("collision_clearance_m").number_in(
            0.0, 0.1, "a clearance margin in metres, e.g. 0.005"
        )
    speed = SafetyConfig.max_joint_speed_rad_s
    if node.has("max_joint_speed_deg_s"):
        speed = math.radians(
            node.child("max_joint_speed_deg_s").number_in(
                0.0,
                MAX_SERVO_SPEED_DEG_S,
                f"an AX-12A turns at most {MAX_SERVO_SPEED_DEG_S:.0f} deg/s; e.g. 600",
                lo_open=True,
            )
        )
    return SafetyConfig(clearance, speed)


def _load_modules(node: Node, n_modules: int, n_node: Node) -> tuple[ModuleConfig, ...]:
    node.sequence("list the modules head first, one `- lift: ...` entry per module")
    if len(node.value) != n_modules:
        listed = len(node.value)
        raise n_node.error(
            f"does not match the {listed} entries of `modules`",
            f"set n_modules: {listed}, or list exactly {n_modules} modules"
            if MIN_MODULES <= listed <= MAX_MODULES
            else f"list exactly {n_modules} modules (robots have {MIN_MODULES}..{MAX_MODULES})",
        )
    modules: list[ModuleConfig] = []
    seen_ids: dict[int, str] = {}
    for position, entry in enumerate(node.items()):
        index = position + 1
        if index == 1 and entry.has("body"):
            raise entry.child("body").error(
                "the head module (module 1) has no body joint: body joint i sits at the front "
                "of module i, between modules i-1 and i",
                "remove `body` from the first module; its servo must not be on the bus",
                show_value=False,
            )
        kinds = JOINT_KINDS[1:] if index == 1 else JOINT_KINDS
        entry.mapping((), kinds)
        missing = [kind for kind in kinds if kind not in entry.value]
        if missing:
            raise entry.error(
                f"module {index} is missing its {' and '.join(missing)} joint",
                f"add `{missing[0]}: {{servo_id: ..., zero_offset_ticks: ..., direction: ..., "
                f"min_ticks: ..., max_ticks: ...}}` (the head has lift and retract; every other "
                "module also has body)",
                show_value=False,
            )
        joints: dict[str, JointConfig] = {}
        for kind in JOINT_KINDS:
            if not entry.has(kind):
                continue
            joint_node = entry.child(kind)
            joint = _load_joint(joint_node, index, kind)
            id_path = f"{joint_node.path}.servo_id"
            if joint.servo_id in seen_ids:
                raise joint_node.child("servo_id").error(
                    f"duplicate servo id: {seen_ids[joint.servo_id]} already uses it",
                    "every servo on the bus needs its own id; renumber one of them "
                    "(robotctl firmware set-id) and update the file",
                )
            seen_ids[joint.servo_id] = id_path
            joints[kind] = joint
        modules.append(ModuleConfig(index, joints.get("body"), joints["lift"], joints["retract"]))
    return tuple(modules)


def _load_joint(node: Node, module_index: int, kind: str) -> JointConfig:
    node.mapping(JOINT_KEYS)
    label = f"module {module_index} {kind}"
    servo_id = node.child("servo_id").int_in(
        0, MAX_ID, f"give the {label} servo its bus id, 0..{MAX_ID} (254 is broadcast)"
    )
    tick_fix = f"AX-12A positions are ticks 0..{TICKS_PER_REV_RANGE} (512 = centre)"
    zero = node.child("zero_offset_ticks").int_in(0, TICKS_PER_REV_RANGE, tick_fix)
    direction_node = node.child("direction")
    direction = direction_node.value
    if isinstance(direction, bool) or direction not in (1, -1):
        raise direction_node.error(
            "direction must be 1 or -1",
            "use 1 if the servo's ticks grow with the joint angle, -1 if they shrink",
        )
    lo = node.child("min_ticks").int_in(0, TICKS_PER_REV_RANGE, tick_fix)
    max_node = node.child("max_ticks")
    hi = max_node.int_in(0, TICKS_PER_REV_RANGE, tick_fix)
    if lo >= hi:
        raise max_node.error(
            f"max_ticks must be greater than min_ticks ({lo})",
            "swap them or widen the range; ticks grow counter-clockwise on the servo",
        )
    if not lo <= zero <= hi:
        raise node.child("zero_offset_ticks").error(
            f"the zero offset lies outside the joint limits {lo}..{hi}",
            "recalibrate the zero (the tick at the joint's neutral pose) or widen the limits",
        )
    return JointConfig(servo_id, zero, int(direction), lo, hi)


def mass_below_servos(robot: RobotConfig) -> str | None:
    """What is wrong with `robot`'s `mass_kg` when it is lighter than its own 3n − 1 AX-12A
    (54.6 g each), else None: the mass is the whole robot's."""
    servos = len(robot.all_servo_ids())
    least = servos * AX12A_MASS_KG
    if robot.geometry.mass_kg >= least:
        return None
    return f"lighter than the robot's own {servos} AX-12A ({least:.2f} kg at 54.6 g each)"


def _check_mass(top: Node, robot: RobotConfig) -> None:
    """`mass_kg` is the whole robot's: it cannot weigh less than its own servos (a module's mass
    written there made the torque check run on a fraction of the load)."""
    problem = mass_below_servos(robot)
    if problem is not None:
        node = top.child("geometry").child("mass_kg")
        raise node.error(
            problem,
            "give the whole robot's mass in kg, servos, frames and cables included (not one "
            f"module's), e.g. `mass_kg: {0.25 * robot.n_modules:.2f}` for 0.25 kg a module",
        )


def _check_lift_fits(top: Node, robot: RobotConfig) -> None:
    """Each lift joint must reach ±lift_angle inside its limits (the gait always uses both),
    compared in the whole ticks the goal is sent as, as the gait's own limit check does."""
    for module in robot.modules:
        joint = module.lift
        need = sorted(round(joint.angle_to_ticks(s * robot.lift_angle_rad)) for s in (-1.0, 1.0))
        if need[0] < joint.min_ticks or need[1] > joint.max_ticks:
            node = top.child("modules").child(module.index - 1).child("lift")
            raise node.error(
                f"module {module.index}: lift_angle_deg {math.degrees(robot.lift_angle_rad):g} "
                f"needs ticks {need[0]}..{need[1]} but the limits are "
                f"{joint.min_ticks}..{joint.max_ticks}",
                "lower lift_angle_deg or widen this lift joint's limits",
                show_value=False,
            )
