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

from robot_ctl.messages import kind_of
from robot_ctl.telemetry import keys

RATE_WINDOW_NS = 1_000_000_000  # receive-rate window for cmd messages
STALE_AFTER_NS = 2_000_000_000  # "no data for N s" after this silence
FAULT_EVENT_KINDS = frozenset({"fault", "alarm"})
_MAX_EVENTS = 6
_MAX_GOALS_SHOWN = 12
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
    last_loop: dict[str, Any] | None = None
    last_mocap: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=_MAX_EVENTS))
    faults: int = 0
    info: dict[str, Any] | None = None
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
            self._view(parsed[0]).info = info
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


def _deg(values: Any, limit: int = _MAX_GOALS_SHOWN) -> str:
    if not isinstance(values, list):
        return "-"
    shown = [
        f"{math.degrees(v):+.1f}" if isinstance(v, int | float) else "?" for v in values[:limit]
    ]
    more = f" … (+{len(values) - limit})" if len(values) > limit else ""
    return " ".join(shown) + more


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
        lines.append(f"  goal  [deg] {_deg(cmd.get('goal_rad'))}")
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
        positions = " ".join(
            f"{s.get('id')}:{math.degrees(s['position_rad']):+.1f}"
            for s in servos[:_MAX_GOALS_SHOWN]
            if isinstance(s.get("position_rad"), int | float)
        )
        volts = [s["voltage_v"] for s in servos if isinstance(s.get("voltage_v"), int | float)]
        temps = [
            s["temperature_c"] for s in servos if isinstance(s.get("temperature_c"), int | float)
        ]
        failed = [f.get("id") for f in state.get("failed") or [] if isinstance(f, dict)]
        lines.append(
            f"  state [deg] {positions or '-'}  V {_range(volts, ' V')}  T {_range(temps, ' °C')}"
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
