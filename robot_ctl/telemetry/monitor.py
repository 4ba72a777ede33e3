"""What `robotctl monitor` shows: per-robot state built from telemetry messages, and its rendering.

`MonitorModel` is fed decoded-or-not samples (key, payload bytes, receive time) and liveliness
changes; `render()` turns it into text lines (degrees on screen, SI inside). `json_line()` is the
`--json` output: one line per message holding the key and the payload bytes verbatim. Nothing here
touches zenoh, so it is tested with plain bytes.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import yaml

from robot_ctl.config.robot import JOINT_KEYS, JointConfig
from robot_ctl.config.validate import ConfigLoader
from robot_ctl.hal.control_table import MAX_ID
from robot_ctl.hal.units import TICKS_PER_REV_RANGE, ticks_to_rad
from robot_ctl.messages import kind_of
from robot_ctl.telemetry import keys

RATE_WINDOW_NS = 1_000_000_000  # receive-rate window for cmd messages
STALE_AFTER_NS = 2_000_000_000  # "no data for N s" after this silence
FAULT_EVENT_KINDS = frozenset({"fault", "alarm"})
_MAX_EVENTS = 6
_VALUES_PER_LINE = 12  # servo values per line where no robot config names the joints
_MAX_ROBOT_YAML_BYTES = 256 * 1024  # a robot config is a few kB; anything larger is not parsed
_JOINT_KINDS = ("body", "lift", "retract")
_MAX_MODULES_SHOWN = 12  # columns of the joint table (robots have 3..8 modules)
_LABEL_WIDTH = 17
_CELL_WIDTH = 7
# Shown as escapes (`printable`): C0 and C1 controls, DEL, and the bidirectional overrides.
_CONTROL = [*range(0x00, 0x20), *range(0x7F, 0xA0), *range(0x202A, 0x202F), *range(0x2066, 0x206A)]
_ESCAPED = {c: f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}" for c in _CONTROL}


def json_line(key: str, payload: bytes) -> str:
    """One `--json` output line: `{"key":K,"payload":<the payload JSON, byte for byte>}`.

    A payload that is not a JSON object is reported as `{"key":K,"error":...}` instead, so every
    line stays valid JSON. A payload with NaN / Infinity / -Infinity (not JSON, but Python's
    json writes them) or a number beyond a double is re-encoded with null in their place, so
    every line is strict JSON.
    A payload spread over several lines is re-encoded on one line.
    """
    key_json = json.dumps(str(key))
    non_finite: list[str] = []

    def _null(constant: str) -> None:
        non_finite.append(constant)

    def _float(literal: str) -> float | None:
        number = float(literal)
        if math.isfinite(number):
            return number
        non_finite.append(literal)  # e.g. 1e999: beyond a double
        return None

    try:
        text = payload.decode("utf-8")
        message = json.loads(text, parse_constant=_null, parse_float=_float)
        if not isinstance(message, dict):
            raise ValueError("not a JSON object")
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        reason = json.dumps(f"payload is not a JSON object ({err.__class__.__name__})")
        return f'{{"key":{key_json},"error":{reason},"bytes":{len(payload)}}}'
    if non_finite or "\n" in text or "\r" in text:
        # ASCII escapes: a lone surrogate ("\ud800", valid JSON) cannot be written as UTF-8.
        text = json.dumps(message, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return f'{{"key":{key_json},"payload":{text}}}'


def alive_json_line(key: str, alive: bool) -> str:
    """One `--json` output line for a liveliness change: `{"key":K,"alive":true|false}`."""
    return json.dumps({"key": str(key), "alive": bool(alive)}, separators=(",", ":"))


def robot_joints(robot_yaml: Any) -> list[dict[str, JointConfig]] | None:
    """The joints of each module (by kind: body, lift, retract) from a robot config's YAML text,
    as `robotctl run` puts it in its info; None when the text does not give them (another
    publisher, a damaged config). Not validated beyond what the monitor needs to show them."""
    if not isinstance(robot_yaml, str) or len(robot_yaml) > _MAX_ROBOT_YAML_BYTES:
        return None
    try:
        top = yaml.load(robot_yaml, Loader=ConfigLoader)
    except (yaml.YAMLError, RecursionError):
        return None
    modules = top.get("modules") if isinstance(top, dict) else None
    if not isinstance(modules, list) or not modules:
        return None
    found: list[dict[str, JointConfig]] = []
    for module in modules:
        if not isinstance(module, dict):
            return None
        joints: dict[str, JointConfig] = {}
        for kind in _JOINT_KINDS:
            node = module.get(kind)
            if node is None:
                continue
            values = [node.get(k) if isinstance(node, dict) else None for k in JOINT_KEYS]
            numbers = [  # as the robot config takes them: `direction: -1.0` too
                int(v)
                for v in values
                if isinstance(v, int | float)
                and not isinstance(v, bool)
                and abs(v) < 2**31  # before float(): a JSON integer may exceed a double
                and float(v).is_integer()
            ]
            if len(numbers) != len(JOINT_KEYS):
                return None
            joints[kind] = JointConfig(*numbers)
        found.append(joints)
    return found


@dataclass
class RobotView:
    """Everything the monitor knows about one robot."""

    name: str
    alive: bool | None = None  # None: no liveliness information yet
    last_rx_ns: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    cmd_rx_ns: deque[int] = field(default_factory=deque)
    last_cmd: dict[str, Any] | None = None
    last_state: dict[str, Any] | None = None
    positions: dict[int, int] = field(default_factory=dict)  # servo id → last read position, ticks
    last_loop: dict[str, Any] | None = None
    last_mocap: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=_MAX_EVENTS))
    faults: int = 0
    info: dict[str, Any] | None = None
    # Per module, by kind (body, lift, retract): from the info's robot_yaml.
    joints: list[dict[str, JointConfig]] | None = None
    bad_messages: int = 0

    def cmd_rate_hz(self, now_ns: int) -> float:
        """Receive rate of `cmd` messages over the last second (Hz)."""
        horizon = now_ns - RATE_WINDOW_NS
        times = self.cmd_rx_ns
        while times and times[0] <= horizon:
            times.popleft()
        return len(times) * 1e9 / RATE_WINDOW_NS


class MonitorModel:
    """Per-robot views built from telemetry; `robot` restricts it to one robot name."""

    def __init__(self, robot: str | None = None) -> None:
        self.robot = robot
        self.robots: dict[str, RobotView] = {}
        self.link_lost = False  # the monitor's link to the router is lost: liveliness unknown
        self._unsettled: set[str] = set()

    def _view(self, name: str) -> RobotView:
        view = self.robots.get(name)
        if view is None:
            view = self.robots[name] = RobotView(name)
        return view

    def _accepts(self, key: str) -> tuple[str, str] | None:
        parsed = keys.parse_key(key)
        if parsed is None or (self.robot is not None and parsed[0] != self.robot):
            return None
        return parsed

    def on_sample(self, key: str, payload: bytes, now_ns: int) -> str | None:
        """Take one data message; returns the robot's name, or None when the key is not ours."""
        parsed = self._accepts(key)
        if parsed is None:
            return None
        name, leaf = parsed
        view = self._view(name)
        view.last_rx_ns = now_ns
        view.counts[leaf] = view.counts.get(leaf, 0) + 1
        try:
            message = json.loads(payload)
            if not isinstance(message, dict):
                raise ValueError("not an object")
        except (UnicodeDecodeError, ValueError, RecursionError):
            view.bad_messages += 1
            return name
        kind = kind_of(message) or leaf
        if kind == "cmd":
            view.last_cmd = message
            view.cmd_rx_ns.append(now_ns)
        elif kind == "state":
            view.last_state = message
            for servo in message.get("servos") or []:
                if isinstance(servo, dict):
                    servo_id, ticks = servo.get("id"), servo.get("position_ticks")
                    if (
                        isinstance(servo_id, int)
                        and isinstance(ticks, int)
                        and 0 <= servo_id <= MAX_ID
                        and 0 <= ticks <= TICKS_PER_REV_RANGE
                    ):
                        view.positions[servo_id] = ticks
        elif kind == "loop":
            view.last_loop = message
        elif kind == "mocap":
            view.last_mocap = message
        elif kind == "event":
            view.events.append(message)
            kind_of_event = message.get("kind")
            if isinstance(kind_of_event, str) and kind_of_event in FAULT_EVENT_KINDS:
                view.faults += 1
        return name

    def on_alive(self, key: str, alive: bool) -> str | None:
        """Take one liveliness change of `robotctl/<robot>/alive`; returns the robot's name."""
        parsed = self._accepts(key)
        if parsed is None or parsed[1] != keys.ALIVE:
            return None
        self._view(parsed[0]).alive = alive
        return parsed[0]

    def forget_liveliness(self) -> None:
        """Take every robot shown alive as unknown (the link to the router is lost: once it is
        back, the liveliness history says again which are alive)."""
        for view in self.robots.values():
            if view.alive:
                view.alive = None
                self._unsettled.add(view.name)

    def unknown_liveliness(self) -> list[str]:
        """The robots forgotten by forget_liveliness that no liveliness news came for since."""
        names = sorted(n for n in self._unsettled if self.robots[n].alive is None)
        self._unsettled.clear()
        return names

    def on_info(self, key: str, payload: bytes) -> str | None:
        """Take the reply of a robot's `info` queryable (a JSON object)."""
        parsed = self._accepts(key)
        if parsed is None:
            return None
        try:
            info = json.loads(payload)
        except (UnicodeDecodeError, ValueError, RecursionError):
            return None
        if isinstance(info, dict):
            view = self._view(parsed[0])
            view.info = info
            view.joints = robot_joints(info.get("robot_yaml"))
        return parsed[0]

    def render(self, now_ns: int | None = None) -> list[str]:
        """The full view as text lines (one block per robot)."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        if not self.robots:
            who = f"robot {self.robot!r}" if self.robot else "any robot"
            return [f"waiting for {who} on robotctl/... (Ctrl-C to quit)"]
        lines: list[str] = []
        for name in sorted(self.robots):
            try:
                lines.extend(_render_robot(self.robots[name], now, self.link_lost))
            except (TypeError, ValueError, KeyError, AttributeError, OverflowError):
                lines.append(f"{name}: (unreadable message fields)")
            lines.append("")
        return [printable(line) for line in lines[:-1]]

    def status_line(self, now_ns: int | None = None) -> str:
        """One line per robot joined with ` | ` (for a non-terminal stdout)."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        if not self.robots:
            return "waiting for telemetry"
        parts = []
        for name in sorted(self.robots):
            view = self.robots[name]
            loop = view.last_loop or {}
            try:
                parts.append(
                    f"{name} {_alive_word(view.alive, self.link_lost)} "
                    f"cmd {view.cmd_rate_hz(now):.0f} Hz "
                    f"lateness p99 {_num(loop.get('lateness_p99_us'), '.0f')} µs "
                    f"overruns {_num(loop.get('overruns'), 'd')} faults {view.faults}"
                )
            except (TypeError, ValueError, KeyError, AttributeError, OverflowError):
                parts.append(f"{name} (unreadable message fields)")
        return printable(" | ".join(parts))


def printable(text: str) -> str:
    """`text` with every control character (C0, DEL, C1) and bidirectional override shown as
    an escape: anyone may publish on the robot's keys, and a raw ESC or OSC sequence in an
    event reason would reach the user's terminal (clear it, retitle it, fake an alarm)."""
    return text.translate(_ESCAPED)


def _alive_word(alive: bool | None, link_lost: bool = False) -> str:
    if link_lost and alive is not False:
        return "UNKNOWN (connection lost)"
    if alive is None:
        return "?"
    return "ALIVE" if alive else "GONE"


def _num(value: Any, fmt: str) -> str:
    """Format a number from a message, or '-' when missing, not a number or not finite."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    if fmt.endswith("d"):
        return format(int(value), fmt)
    try:
        return format(float(value), fmt)
    except OverflowError:  # a JSON integer beyond a double
        return "-"


def _deg_cell(value: Any) -> str:
    """An angle (rad) from a message in degrees, or '-' when missing or not a finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    try:
        return f"{math.degrees(value):+.1f}" if math.isfinite(value) else "-"
    except OverflowError:  # a JSON integer beyond a double
        return "-"


def _goals_by_id(cmd: dict[str, Any]) -> dict[int, Any]:
    ids, goals = cmd.get("ids"), cmd.get("goal_rad")
    if not isinstance(ids, list) or not isinstance(goals, list) or len(ids) != len(goals):
        return {}
    return {i: g for i, g in zip(ids, goals, strict=True) if isinstance(i, int)}


def _joint_lines(view: RobotView) -> list[str]:
    """The goal and read-back angle of every joint (degrees): a table by module and kind when
    the info's robot config names the joints, else the servos' values by id."""
    cmd = view.last_cmd or {}
    if view.joints:
        return _joint_table(view.joints, _goals_by_id(cmd), view.positions)
    lines: list[str] = []
    goals = cmd.get("goal_rad")
    if isinstance(goals, list):
        ids = cmd.get("ids")
        if isinstance(ids, list) and len(ids) == len(goals):
            cells = [f"{i}:{_deg_cell(g)}" for i, g in zip(ids, goals, strict=True)]
        else:
            cells = [_deg_cell(g) for g in goals]
        lines += _wrapped("  goal  [deg]", cells)
    if view.positions:
        cells = [f"{i}:{_deg_cell(ticks_to_rad(t))}" for i, t in sorted(view.positions.items())]
        lines += _wrapped("  read  [deg, servo angle]", cells)
    return lines


def _joint_table(
    joints: list[dict[str, JointConfig]], goals: dict[int, Any], positions: dict[int, int]
) -> list[str]:
    modules = joints[:_MAX_MODULES_SHOWN]
    more = f"  … (+{len(joints) - len(modules)} modules)" if len(joints) > len(modules) else ""
    header = "  joints [deg]".ljust(_LABEL_WIDTH)
    lines = [header + "".join(f"m{i}".rjust(_CELL_WIDTH) for i in range(1, len(modules) + 1))]
    lines[0] += more
    for kind in _JOINT_KINDS:
        if not any(kind in module for module in modules):
            continue
        goal_cells, read_cells = [], []
        for module in modules:
            joint = module.get(kind)
            ticks = None if joint is None else positions.get(joint.servo_id)
            goal_cells.append("-" if joint is None else _deg_cell(goals.get(joint.servo_id)))
            read_cells.append(
                "-" if joint is None or ticks is None else _deg_cell(joint.ticks_to_angle(ticks))
            )
        for label, cells in ((f"    {kind:<8}goal", goal_cells), (f"    {'':<8}read", read_cells)):
            lines.append(label.ljust(_LABEL_WIDTH) + "".join(c.rjust(_CELL_WIDTH) for c in cells))
    return lines


def _wrapped(label: str, cells: list[str]) -> list[str]:
    """`label` then `cells`, _VALUES_PER_LINE to a line (continuation lines indented under it)."""
    rows = [cells[k : k + _VALUES_PER_LINE] for k in range(0, len(cells), _VALUES_PER_LINE)] or [[]]
    indent = " " * (len(label) + 1)
    return [
        f"{label if k == 0 else indent[:-1]} {' '.join(row) or '-'}" for k, row in enumerate(rows)
    ]


def _info_text(info: dict[str, Any] | None) -> str:
    if not info:
        return ""
    shown = ("gait", "hz", "freq_hz", "n_modules", "software_version")
    items = [f"{k} {info[k]}" for k in shown if isinstance(info.get(k), str | int | float)]
    return "  (" + ", ".join(items[:5]) + ")" if items else ""


def _range(values: list[float], unit: str) -> str:
    if not values:
        return "-"
    low, high = min(values), max(values)
    return f"{low:.1f}{unit}" if low == high else f"{low:.1f}–{high:.1f}{unit}"


def _render_robot(view: RobotView, now: int, link_lost: bool = False) -> list[str]:
    lines = [f"robot {view.name}  {_alive_word(view.alive, link_lost)}{_info_text(view.info)}"]
    if view.last_rx_ns and now - view.last_rx_ns > STALE_AFTER_NS:
        lines.append(f"  no data for {(now - view.last_rx_ns) / 1e9:.0f} s")
    cmd = view.last_cmd
    if cmd is not None:
        mode = cmd.get("mode")
        lines.append(
            f"  cmd   {mode + '  ' if isinstance(mode, str) else ''}"
            f"rx {view.cmd_rate_hz(now):6.1f} Hz  tick {_num(cmd.get('tick'), 'd')}  "
            f"cycle {_num(cmd.get('cycle'), '.2f')}  phase {_num(cmd.get('phase'), '.2f')} rad"
        )
    lines.extend(_joint_lines(view))
    loop = view.last_loop
    if loop is not None:
        lines.append(
            f"  loop  rate {_num(loop.get('rate_hz'), '.1f')}/{_num(loop.get('hz'), 'g')} Hz  "
            f"lateness p50 {_num(loop.get('lateness_p50_us'), '.0f')} "
            f"p99 {_num(loop.get('lateness_p99_us'), '.0f')} "
            f"max {_num(loop.get('lateness_max_us'), '.0f')} µs  "
            f"overruns {_num(loop.get('overruns'), 'd')}  "
            f"skipped {_num(loop.get('skipped_ticks'), 'd')}  "
            f"bus failures {_num(loop.get('bus_failures'), 'd')}"
        )
    state = view.last_state
    if state is not None:
        servos = [s for s in state.get("servos") or [] if isinstance(s, dict)]
        volts = [s["voltage_v"] for s in servos if isinstance(s.get("voltage_v"), int | float)]
        temps = [
            s["temperature_c"] for s in servos if isinstance(s.get("temperature_c"), int | float)
        ]
        failed = [f.get("id") for f in state.get("failed") or [] if isinstance(f, dict)]
        lines.append(
            f"  state V {_range(volts, ' V')}  T {_range(temps, ' °C')}"
            + (f"  failed ids {failed}" if failed else "")
        )
    if view.last_mocap is not None:
        markers = view.last_mocap.get("labeled_markers") or []
        lines.append(
            f"  mocap frame {_num(view.last_mocap.get('frame_number'), 'd')}  "
            f"markers {len(markers) if isinstance(markers, list) else '-'}"
        )
    if view.events or view.faults:
        lines.append(f"  events (faults {view.faults}):")
        for event in view.events:
            detail = event.get("detail")
            extra = f" {json.dumps(detail, separators=(',', ':'))[:80]}" if detail else ""
            lines.append(f"    {event.get('kind', '?')}: {event.get('reason', '')}{extra}")
    if view.bad_messages:
        lines.append(f"  {view.bad_messages} message(s) were not JSON objects")
    if len(lines) == 1:
        lines.append("  no data yet")
    return lines
