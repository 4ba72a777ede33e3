"""Payloads shared by zenoh telemetry and MCAP recording: built once, encoded once.

Each message is a JSON object with a `schema` field `robotctl.<kind>/<version>`. The same bytes go
to zenoh (`robotctl/<robot>/<kind>`) and into the trial file (topic `/<kind>`), so a replay is
byte-identical to the live stream. `SCHEMAS` gives the JSON Schema of each kind for MCAP channels.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

SCHEMA_VERSION = 1
KIND_VERSIONS = {"state": 2}
"""Kinds whose payload changed meaning since version 1: `state` 2 gives position_rad, speed_rad_s
and load's sign in the joint's frame (that of cmd's goal_rad), 1 in the servo's (tick 512 = 0)."""
TWO_PI = 2.0 * math.pi
KINDS = ("cmd", "state", "loop", "event", "mocap")

_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def schema_name(kind: str) -> str:
    """The `schema` field value for a message kind, e.g. `robotctl.cmd/1`, `robotctl.state/2`."""
    return f"robotctl.{kind}/{KIND_VERSIONS.get(kind, SCHEMA_VERSION)}"


def encode(kind: str, body: dict[str, Any], t_ns: int | None = None) -> bytes:
    """Encode one message as compact UTF-8 JSON with `schema`, `t_ns` (monotonic) and `wall_ns`.

    `t_ns` is the controller's time.monotonic_ns() of the event (taken now when None); `wall_ns`
    is always time.time_ns() at encoding. Values must be JSON-native (no NaN: it is not JSON).
    """
    head = {
        "schema": schema_name(kind),
        "t_ns": time.monotonic_ns() if t_ns is None else int(t_ns),
        "wall_ns": time.time_ns(),
    }
    head.update(body)
    return _ENCODER.encode(head).encode()


class CmdEncoder:
    """Encodes the `cmd` messages of one trial: the very bytes `encode("cmd", body)` gives for
    the body {tick, mode, phase, cycle, ids, goal_rad, goal_ticks[, contact_l, contact_r]}.

    The control loop sends one every tick; formatting the fixed parts (schema, ids) once and
    joining the numbers directly takes about a third of the time of building the dict and
    running the JSON encoder.
    """

    def __init__(self, ids: list[int]) -> None:
        self._head = '{"schema":"' + schema_name("cmd") + '","t_ns":'
        self._ids = _ENCODER.encode([int(i) for i in ids])

    def encode(
        self,
        t_ns: int,
        tick: int,
        mode: str,
        phase: float,
        goal_rad: list[float],
        goal_ticks: list[int],
        contact_l: list[int] | None = None,
        contact_r: list[int] | None = None,
    ) -> bytes:
        """One `cmd` message: phase (rad), goal_rad (rad, servo order), goal_ticks, contacts.

        Raises ValueError for a non-finite phase or goal (JSON has no NaN or infinity).
        """
        if not all(map(math.isfinite, goal_rad)):
            raise ValueError("cmd values must be finite")
        arrays = cmd_arrays_text(goal_rad, goal_ticks, contact_l, contact_r)
        return self.encode_text(t_ns, tick, mode, phase, arrays)

    def encode_text(self, t_ns: int, tick: int, mode: str, phase: float, arrays: str) -> bytes:
        """One `cmd` message whose arrays come already formatted by `cmd_arrays_text`."""
        if not math.isfinite(phase):
            raise ValueError("cmd values must be finite")
        return (
            f'{self._head}{int(t_ns)},"wall_ns":{time.time_ns()},"tick":{int(tick)},'
            f'"mode":{_ENCODER.encode(mode)},"phase":{float(phase)!r},'
            f'"cycle":{phase / TWO_PI!r},"ids":{self._ids},{arrays}}}'
        ).encode()


def cmd_arrays_text(
    goal_rad: list[float],
    goal_ticks: list[int],
    contact_l: list[int] | None = None,
    contact_r: list[int] | None = None,
) -> str:
    """The `goal_rad`, `goal_ticks` (and contact) members of a `cmd` message as JSON text."""
    text = (
        f'"goal_rad":[{",".join(map(repr, goal_rad))}],'
        f'"goal_ticks":[{",".join(map(str, goal_ticks))}]'
    )
    if contact_l is not None and contact_r is not None:
        text += (
            f',"contact_l":[{",".join(map(str, contact_l))}],'
            f'"contact_r":[{",".join(map(str, contact_r))}]'
        )
    return text


def decode(payload: bytes) -> dict[str, Any]:
    """Decode one message payload back to a dict (no validation beyond JSON)."""
    return json.loads(payload)


def kind_of(message: dict[str, Any]) -> str:
    """The kind (`cmd`, `state`, ...) named by a decoded message's `schema` field."""
    schema = str(message.get("schema", ""))
    return schema.removeprefix("robotctl.").split("/", 1)[0]


_NUM = {"type": "number"}
_INT = {"type": "integer"}
_NUMS = {"type": "array", "items": _NUM}
_INTS = {"type": "array", "items": _INT}
_HEAD = {"schema": {"type": "string"}, "t_ns": _INT, "wall_ns": _INT}
_BOOL = {"type": "boolean"}
_NUM_OR_NULL = {"type": ["number", "null"]}  # NaN and infinities travel as null (JSON has none)
_POINT = {"type": "array", "items": _NUM_OR_NULL}
_POINTS = {"type": "array", "items": _POINT}
_RIGID_BODY = {
    "type": "object",
    "properties": {
        "id": _INT,
        "pos": _POINT,
        "quat": _POINT,
        "error": _NUM_OR_NULL,
        "params": _INT,
        "tracking_valid": _BOOL,
    },
}


_RIGID_BODIES = {"type": "array", "items": _RIGID_BODY}


def _array(props: dict[str, Any]) -> dict[str, Any]:
    """The schema of an array of objects with the properties `props`."""
    return {"type": "array", "items": {"type": "object", "properties": props}}


def _obj(title: str, props: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {**_HEAD, **props},
        "required": ["schema", "t_ns", "wall_ns", *required],
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    # Every tick: the commanded pose. phase = τ_b in rad (unwrapped, 2π f t); cycle = τ_b / 2π.
    "cmd": _obj(
        "robotctl.cmd",
        {
            "tick": _INT,
            "mode": {"type": "string", "enum": ["ramp_in", "gait", "ramp_out"]},
            "phase": _NUM,
            "cycle": _NUM,
            "ids": _INTS,
            "goal_rad": _NUMS,
            "goal_ticks": _INTS,
            "contact_l": _INTS,
            "contact_r": _INTS,
        },
        ["tick", "phase", "cycle", "ids", "goal_rad", "goal_ticks"],
    ),
    # Readback of a round-robin subset of servos, in the slot of the cmd of that tick and mode;
    # read_from_ns: when the readback began (controller monotonic ns; servos in read order, one
    # after the other, until t_ns). position_rad, speed_rad_s and load's sign are the joint's,
    # in the frame of cmd's goal_rad (zero offset, direction); position_ticks the servo's own.
    "state": _obj(
        "robotctl.state",
        {
            "tick": _INT,
            "mode": {"type": "string", "enum": ["ramp_in", "gait", "ramp_out"]},
            "read_from_ns": _INT,
            "servos": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "id": _INT,
                        "position_rad": _NUM,
                        "position_ticks": _INT,
                        "speed_rad_s": _NUM,
                        "load": _NUM,
                        "voltage_v": _NUM,
                        "temperature_c": _NUM,
                        "moving": {"type": "boolean"},
                        "error_byte": _INT,
                    },
                },
            },
            "failed": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {"id": _INT, "error": {"type": "string"}},
                },
            },
        },
        ["tick", "servos"],
    ),
    # Scheduler statistics at ~5 Hz.
    "loop": _obj(
        "robotctl.loop",
        {
            "ticks": _INT,
            "hz": _NUM,
            "rate_hz": _NUM,
            "lateness_p50_us": _NUM,
            "lateness_p99_us": _NUM,
            "lateness_max_us": _NUM,
            "overruns": _INT,
            "skipped_ticks": _INT,
            "bus_failures": _INT,
            "unread_ticks": _INT,
            "stage_us": {"type": "object", "additionalProperties": _NUM},
        },
        ["ticks", "hz", "overruns"],
    ),
    # Lifecycle and faults: kind is start | stop | fault | alarm | warning | info.
    "event": _obj(
        "robotctl.event",
        {
            "kind": {"type": "string"},
            "reason": {"type": "string"},
            "detail": {"type": "object"},
        },
        ["kind", "reason"],
    ),
    # One decoded NatNet frame; t_ns is mid-exposure on the controller's clock when known.
    "mocap": _obj(
        "robotctl.mocap",
        {
            "frame_number": _INT,
            "natnet_version": {"type": "string"},
            "timestamp": _NUM_OR_NULL,
            "stamp_camera_mid_exposure": _INT,
            "stamp_data_received": _INT,
            "stamp_transmit": _INT,
            "precision_timestamp_secs": _INT,
            "precision_timestamp_frac_secs": _INT,
            "software_latency": _NUM_OR_NULL,
            "timecode": _INT,
            "timecode_subframe": _INT,
            "params": _INT,
            "is_recording": _BOOL,
            "tracked_models_changed": _BOOL,
            "labeled_markers": _array(
                {
                    "id": _INT,
                    "model_id": _INT,
                    "marker_id": _INT,
                    "pos": _POINT,
                    "size": _NUM_OR_NULL,
                    "params": _INT,
                    "occluded": _BOOL,
                    "residual": _NUM_OR_NULL,
                }
            ),
            "rigid_bodies": _RIGID_BODIES,
            "marker_sets": _array({"name": {"type": "string"}, "positions": _POINTS}),
            "legacy_markers": _POINTS,
            "skeletons": _array({"id": _INT, "rigid_bodies": _RIGID_BODIES}),
            "assets": _array(
                {
                    "id": _INT,
                    "rigid_bodies": _RIGID_BODIES,
                    "markers": _array(
                        {
                            "id": _INT,
                            "pos": _POINT,
                            "size": _NUM_OR_NULL,
                            "params": _INT,
                            "residual": _NUM_OR_NULL,
                        }
                    ),
                }
            ),
            "force_plates": _array({"id": _INT, "channels": _POINTS}),
            "devices": _array({"id": _INT, "channels": _POINTS}),
            # How t_ns was found (echo: the server clock through the echo fit; receive: the
            # arrival time), and when the datagram arrived (controller monotonic ns).
            "time_method": {"type": "string"},
            "receive_ns": _INT,
        },
        ["frame_number", "labeled_markers"],
    ),
}
