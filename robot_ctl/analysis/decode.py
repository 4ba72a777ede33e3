"""Decoding `/cmd` and `/mocap` payloads into numpy arrays, fast.

`json.loads` costs 15 µs per `/cmd` and 30–100 µs per `/mocap` payload here (the NatNet frame
carries far more than the analysis reads), i.e. 10–20 s for a 10-minute trial. Our payloads are
compact JSON written by `robot_ctl.messages` (separators `,` and `:`), so the few fields needed
are cut out of the bytes in bulk instead: one regular-expression pass per field over all
payloads joined, numbers parsed by `np.fromstring`. Every fast decode is checked — the number of
values must match the number of messages, and a sample of messages (first, last and a spread in
between) is decoded again with `json.loads` and compared — and falls back to plain `json.loads`
per message when anything disagrees (`CmdArrays.decoder` / `MocapFrames.decoder` say which ran).

`CmdDecoder`, `StateDecoder` and `MocapDecoder` do this a batch of messages at a time (each batch
checked and, on a mismatch, decoded by JSON on its own) and join the batches into the same arrays
as decoding the whole topic at once, so a long trial is decoded without holding all its payloads
(`robot_ctl.analysis.stream`); `decode_cmd`, `decode_state` and `decode_mocap` decode one batch.

Fields used: `/cmd` mode, phase, tick, goal_rad, contact_l, contact_r (log time = `t_ns`);
`/mocap` frame_number and labeled_markers[].id, .pos, .occluded (log time = mid-exposure `t_ns`;
positions from `/markers` when it matches, see `decode_mocap`);
`/state` servos[].id and .position_ticks, timed by `read_spread_ns` from read_from_ns and the log
time (files before read_from_ns: the log time, when the readback finished).
"""

from __future__ import annotations

import binascii
import gc
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from robot_ctl.analysis.mcapscan import TopicPayloads

MODES = ("ramp_in", "gait", "ramp_out")
MODE_CODE = {name: code for code, name in enumerate(MODES)}
GAIT_MODE = MODE_CODE["gait"]
UNKNOWN_MODE = -1
NO_CONTACT = -1  # contact value of a message that carries none (ramps)
SPOT_CHECKS = 12

_NUMBER = rb"-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
_MODE_RE = re.compile(rb'"mode":"([a-z_]+)"')
_PHASE_RE = re.compile(rb'"phase":(' + _NUMBER + rb")")
_TICK_RE = re.compile(rb'"tick":(-?\d+)')
_GOAL_RE = re.compile(rb'"goal_rad":\[([^\]]*)\]')
_CONTACT_RE = {side: re.compile(rb'"contact_' + side + rb'":\[([^\]]*)\]') for side in (b"l", b"r")}
_LM_KEY = b'"labeled_markers":['
_ID_RE = re.compile(rb'"id":(-?\d+)')
_POS_RE = re.compile(rb'"pos":\[([^\]]*)\]')
_OCC_RE = re.compile(rb'"occluded":(true|false)')
_TICKS_KEY = b'"position_ticks":'
_STATE_ID_RE = re.compile(rb'\{"id":(\d+),"position_rad":')
_STATE_TICKS_RE = re.compile(rb'"position_ticks":(-?\d+)')
_STATE_READ_FROM_RE = re.compile(rb'"read_from_ns":(\d+)')


class _Mismatch(Exception):
    """The fast decode disagrees with the data: use the JSON path."""


# What the fast paths can raise on payloads they were not written for (another producer, a
# corrupt file): every one of them sends the topic to the message-by-message JSON path.
_FAST_PATH_ERRORS = (
    _Mismatch,
    ValueError,
    TypeError,
    AttributeError,
    KeyError,
    IndexError,
    OverflowError,
)


class _BadMessage(Exception):
    """One payload is not a message of the expected kind; the text says why."""


# What a robotctl trial's fields can hold; a value beyond (NaN, an infinity, 1e308, 2**70: a
# foreign producer or a damaged digit) makes its message bad, as a missing field does.
MAX_PHASE_RAD = 2 * np.pi * 1e9  # a billion gait cycles
MAX_SERVO_ID = 253
MAX_POSITION_TICKS = 1023
MAX_TIME_NS = 2**63 - 1


def _bounded_int(value: Any, low: int, high: int, what: str) -> int:
    """`value` (a JSON number) as an int within [low, high]; _BadMessage naming `what` for a
    non-number, a fraction, a NaN or infinity, or a number out of the range."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _BadMessage(f"{what} is not a number")
    if isinstance(value, float) and not (np.isfinite(value) and value.is_integer()):
        raise _BadMessage(f"{what} {value!r} is not an integer")
    number = int(value)
    if not low <= number <= high:
        raise _BadMessage(f"{what} {number} is outside {low}..{high}")
    return number


_JSON_TYPE = {list: "an array", str: "a string", int: "a number", float: "a number"}


def _json_object(payload: bytes) -> dict:
    """The payload as a JSON object; _BadMessage (saying why) when it is not one."""
    try:
        message = json.loads(payload)
    except UnicodeDecodeError:
        raise _BadMessage("not UTF-8 text") from None
    except ValueError:
        raise _BadMessage("not JSON") from None
    if not isinstance(message, dict):
        kind = "null" if message is None else _JSON_TYPE.get(type(message), "not an object")
        raise _BadMessage(f"a JSON value that is {kind}, not an object")
    return message


@dataclass(frozen=True)
class CmdArrays:
    """`/cmd` messages as arrays (K messages, S servos, n modules), in log-time order.

    t_ns: log time (controller monotonic ns). mode: code into `MODES` (−1 unknown). phase: τ_b
    (rad). tick: loop tick. goal_rad (K, S): commanded joint angles in the servo order of the
    first message's `ids`. contact_l/contact_r (K, n): 0/1, −1 where a message has none.
    bad: messages that could not be decoded (left out). decoder: "fast" or "json".
    bad_reason: why the first of them could not be decoded ('' when none was bad).
    """

    t_ns: np.ndarray
    mode: np.ndarray
    phase: np.ndarray
    tick: np.ndarray
    goal_rad: np.ndarray
    ids: tuple[int, ...]
    contact_l: np.ndarray
    contact_r: np.ndarray
    bad: int
    decoder: str
    bad_reason: str = ""

    def __len__(self) -> int:
        return int(self.t_ns.size)


@dataclass(frozen=True)
class MocapFrames:
    """`/mocap` frames (F) with their labeled markers flattened (M markers in all).

    t_ns (F,): mid-exposure time (controller monotonic ns). frame_number (F,): NatNet frame
    number (−1 if absent). counts (F,): markers per frame; ids (M,), pos (M, 3) (m, Motive's
    frame), occluded (M,) bool: the markers of frame f are rows counts[:f].sum() onward.
    bad: frames that could not be decoded (left out). decoder: "fast" or "json".
    """

    t_ns: np.ndarray
    frame_number: np.ndarray
    counts: np.ndarray
    ids: np.ndarray
    pos: np.ndarray
    occluded: np.ndarray
    bad: int
    decoder: str

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def times(self) -> MocapTimes:
        """These frames without their markers: what the analysis keeps once the markers are
        scattered into dense arrays (`robot_ctl.analysis.markers.dense_markers`)."""
        return MocapTimes(self.t_ns, self.frame_number, self.bad, self.decoder)


@dataclass(frozen=True)
class MocapTimes:
    """The `/mocap` frames' times (F): t_ns mid-exposure (controller monotonic ns),
    frame_number (−1 if absent), bad frames left out, decoder "fast" or "json"."""

    t_ns: np.ndarray
    frame_number: np.ndarray
    bad: int
    decoder: str

    def __len__(self) -> int:
        return int(self.t_ns.size)


def _floats(chunks: Sequence[bytes], expected: int) -> np.ndarray:
    """Comma-separated numbers of all `chunks` as one float array; _Mismatch unless `expected`."""
    if expected == 0:
        return np.empty(0)
    values = np.fromstring(b",".join(chunks), dtype=float, sep=",")
    if values.size != expected:
        raise _Mismatch(f"parsed {values.size} numbers, expected {expected}")
    return values


def _ints(chunks: Sequence[bytes], expected: int) -> np.ndarray:
    """Integers matched as `chunks` (one number each) as an int64 array; _Mismatch unless
    `expected` of them. Twice as fast as `_floats` for them (numpy parses a bytes array)."""
    if len(chunks) != expected:
        raise _Mismatch(f"parsed {len(chunks)} numbers, expected {expected}")
    if expected == 0:
        return np.empty(0, dtype=np.int64)
    try:
        return np.array(chunks).astype(np.int64)
    except (ValueError, OverflowError) as err:  # not an integer after all, or past int64
        raise _Mismatch(str(err)) from None


def _spot_indices(count: int) -> list[int]:
    if count == 0:
        return []
    return sorted({0, count - 1, *np.linspace(0, count - 1, SPOT_CHECKS).astype(int).tolist()})


def _without_gc(function: Callable[[], object]) -> object:
    """Run `function` with the cyclic GC paused (json.loads of many small dicts triggers it)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        return function()
    finally:
        if enabled:
            gc.enable()


# ----------------------------------------------------------------------------------- /cmd


def decode_cmd(messages: TopicPayloads) -> CmdArrays:
    """Decode `/cmd` payloads (see `CmdArrays`); the fast path with a JSON fallback."""
    decoder = CmdDecoder()
    decoder.add(messages)
    return decoder.result()


class _LogOrder:
    """Whether the log times of the messages added so far never go backwards (file order)."""

    def __init__(self) -> None:
        self.in_order = True
        self._last: int | None = None

    def see(self, t_ns: np.ndarray) -> None:
        """Take the log times (ns) of the next messages in file order."""
        if not t_ns.size:
            return
        if (self._last is not None and t_ns[0] < self._last) or (np.diff(t_ns) < 0).any():
            self.in_order = False
        self._last = int(t_ns[-1])


class _Columns:
    """The arrays of some fields of decoded batches, by field, joined one field at a time: the
    batches' arrays of a field are freed once it is joined, so joining holds the batches and
    one joined field, not the batches and all of them joined. Empties the list of batches."""

    def __init__(self, parts: list[Any], names: tuple[str, ...]) -> None:
        self._arrays = {name: [getattr(part, name) for part in parts] for name in names}
        parts.clear()

    def join(self, name: str) -> np.ndarray:
        """The batches' arrays of field `name` concatenated (in batch order)."""
        return np.concatenate(self._arrays.pop(name))


class _BatchDecoder:
    """What the batch decoders of the three topics share: the decoded batches, whether log times
    went backwards, the messages added, how many were bad and whether any batch needed JSON."""

    def __init__(self) -> None:
        self._parts: list[Any] = []
        self._order = _LogOrder()
        self.messages = 0  # messages added (decodable or not)
        self._bad = 0
        self._json = False

    def _fast_or_json(
        self, fast_paths: Sequence[Callable[[], Any]], json_path: Callable[[], Any]
    ) -> Any:
        """The batch decoded by the first fast path that checks out, else by `json_path` (with
        the cyclic GC paused; its bad messages counted)."""
        for fast in fast_paths:
            try:
                return fast()
            except _FAST_PATH_ERRORS:
                continue
        part: Any = _without_gc(json_path)
        self._json = True
        self._bad += part.bad
        return part


class CmdDecoder(_BatchDecoder):
    """Decodes `/cmd` a batch at a time (`add`, in file order) into one `CmdArrays` (`result`).

    Each batch takes the fast path (checked) or the JSON path on its own; what a message means
    for later ones is carried over as when the whole topic is decoded at once: the servo ids of
    the first decodable message, the contact width (the widest; rows of another width are −1),
    the first bad message's number. `in_order` is False when log times went backwards: the rows
    are then not in log-time order (the caller decodes the topic at once instead).
    """

    def __init__(self) -> None:
        super().__init__()
        self._ids: tuple[int, ...] | None = None
        self._width: int | None = None  # widest contact list so far (hint for the fast path)
        self._bad_reason = ""

    @property
    def in_order(self) -> bool:
        """True while the log times of the messages added never went backwards."""
        return self._order.in_order

    def add(self, messages: TopicPayloads) -> None:
        """Decode the next batch of `/cmd` messages (file order)."""
        self._order.see(messages.log_time_ns)
        try:
            part = _decode_cmd_fast(messages, self._ids, self._width)
            ids: tuple[int, ...] | None = part.ids
        except _FAST_PATH_ERRORS:
            part, ids = _without_gc(  # type: ignore[misc]
                lambda: _cmd_json_batch(messages, self._ids, self.messages)
            )
            self._json = True
            self._bad += part.bad
            self._bad_reason = self._bad_reason or part.bad_reason
        self._ids = ids
        if part.contact_l.shape[1]:
            self._width = max(self._width or 0, part.contact_l.shape[1])
        self.messages += len(messages)
        if len(part):
            self._parts.append(part)

    def result(self) -> CmdArrays:
        """All batches added, as one `CmdArrays` (decoder "json" if any batch needed JSON)."""
        decoder = "json" if self._json else "fast"
        parts = self._parts
        if not parts:
            empty = _empty_cmd(decoder)
            return replace(
                empty,
                goal_rad=np.empty((0, len(self._ids or ()))),
                bad=self._bad,
                bad_reason=self._bad_reason,
            )
        n = max(part.contact_l.shape[1] for part in parts)

        def contacts(part: CmdArrays, array: np.ndarray) -> np.ndarray:
            # A narrower batch holds no list of the topic's width: all −1 (as the JSON path).
            if array.shape[1] == n:
                return array
            return np.full((len(part), n), NO_CONTACT, dtype=np.int8)

        widened = [
            replace(
                part,
                contact_l=contacts(part, part.contact_l),
                contact_r=contacts(part, part.contact_r),
            )
            for part in parts
        ]
        parts.clear()  # the batches' arrays are held by `widened` alone, freed field by field
        column = _Columns(
            widened, ("t_ns", "mode", "phase", "tick", "goal_rad", "contact_l", "contact_r")
        )
        out = CmdArrays(
            column.join("t_ns"),
            column.join("mode"),
            column.join("phase"),
            column.join("tick"),
            column.join("goal_rad"),
            self._ids or (),
            column.join("contact_l"),
            column.join("contact_r"),
            self._bad,
            decoder,
            self._bad_reason,
        )
        self._parts = [out]  # joined: a second call gives the same
        return out


def _objects(buffer: bytes, k: int) -> None:
    """_Mismatch unless `buffer` (k payloads joined by newlines) is k JSON object texts."""
    if buffer[:1] != b"{" or buffer[-1:] != b"}" or buffer.count(b"}\n{") != k - 1:
        raise _Mismatch("a payload is not a JSON object")


def _decode_cmd_fast(
    messages: TopicPayloads, ids: tuple[int, ...] | None = None, width: int | None = None
) -> CmdArrays:
    """The fast path for one batch. `ids`: the servo order of earlier batches (None: from this
    batch's first message); `width`: their contact width (None: from this batch)."""
    k = len(messages)
    if k == 0:
        return _empty_cmd("fast")
    first = json.loads(messages.payloads[0])
    first_ids = tuple(int(i) for i in first.get("ids", ()))
    ids = first_ids if ids is None else ids
    n = width or len(first.get("contact_l", ())) or None
    buffer = b"\n".join(messages.payloads)
    if buffer.count(b"\n") != k - 1:
        raise _Mismatch("a payload contains a raw newline")
    _objects(buffer, k)
    modes = _MODE_RE.findall(buffer)
    phases = _PHASE_RE.findall(buffer)
    ticks = _TICK_RE.findall(buffer)
    goals = _GOAL_RE.findall(buffer)
    if not len(modes) == len(phases) == len(ticks) == len(goals) == k:
        raise _Mismatch("a /cmd field is missing from some messages")
    mode = _mode_codes(modes)
    phase = _floats(phases, k)
    tick = _ints(ticks, k)
    goal = _floats(goals, k * len(ids)).reshape(k, len(ids))
    if not (np.abs(phase) <= MAX_PHASE_RAD).all() or not np.isfinite(goal).all():
        raise _Mismatch("a phase or goal beyond what a trial holds")
    if any(not 0 <= i <= MAX_SERVO_ID for i in ids) or (tick < 0).any():
        raise _Mismatch("a servo id or tick out of range")
    starts = np.concatenate(
        ([0], np.cumsum(np.fromiter(map(len, messages.payloads), np.int64, k) + 1)[:-1])
    )
    gait_rows = np.flatnonzero(mode == GAIT_MODE)
    contacts = []
    for side in (b"l", b"r"):
        values_text = _CONTACT_RE[side].findall(buffer)
        if n is None and values_text:
            n = values_text[0].count(b",") + 1
        width = n or 0
        array = np.full((k, width), NO_CONTACT, dtype=np.int8)
        if len(values_text) == gait_rows.size:
            rows = gait_rows  # contacts ride on gait-mode messages only (checked below)
        else:
            found = [m.start() for m in _CONTACT_RE[side].finditer(buffer)]
            rows = np.searchsorted(starts, found, side="right") - 1
        if values_text:
            values = _floats(values_text, len(values_text) * width)
            if not ((values >= -128) & (values <= 127) & (values == np.round(values))).all():
                raise _Mismatch("a contact value that is no int8")  # the JSON path's bound
            array[rows] = values.reshape(len(values_text), width).astype(np.int8)
        contacts.append(array)
    out = CmdArrays(
        messages.log_time_ns, mode, phase, tick, goal, ids, contacts[0], contacts[1], 0, "fast"
    )
    _check_cmd_sample(messages, out)
    return out


def _mode_codes(modes: list[bytes]) -> np.ndarray:
    """Mode names (bytes) → codes into MODES (−1 for others), vectorised."""
    names = np.array(modes)
    codes = np.full(names.size, UNKNOWN_MODE, dtype=np.int8)
    for name, code in MODE_CODE.items():
        codes[names == name.encode()] = code
    return codes


def _spot_rows(mode: np.ndarray) -> list[int]:
    """Spot-check rows: the spread of all rows plus the first and last gait-mode rows."""
    rows = set(_spot_indices(mode.size))
    gait = np.flatnonzero(mode == GAIT_MODE)
    if gait.size:
        rows |= {int(gait[0]), int(gait[-1]), int(gait[gait.size // 2])}
    return sorted(rows)


def _check_cmd_sample(messages: TopicPayloads, out: CmdArrays) -> None:
    for i in _spot_rows(out.mode):
        message = json.loads(messages.payloads[i])
        if MODE_CODE.get(message.get("mode"), UNKNOWN_MODE) != out.mode[i]:
            raise _Mismatch(f"mode of message {i}")
        if float(message["phase"]) != out.phase[i]:
            raise _Mismatch(f"phase of message {i}")
        if not np.array_equal(np.asarray(message["goal_rad"], dtype=float), out.goal_rad[i]):
            raise _Mismatch(f"goal_rad of message {i}")
        for key, array in (("contact_l", out.contact_l), ("contact_r", out.contact_r)):
            expected = message.get(key)
            got = array[i] if array.shape[1] else np.empty(0)
            if expected is None:
                if (got != NO_CONTACT).any():
                    raise _Mismatch(f"{key} of message {i}")
            elif not np.array_equal(np.asarray(expected), got):
                raise _Mismatch(f"{key} of message {i}")


def _empty_cmd(decoder: str) -> CmdArrays:
    empty_i = np.empty(0, dtype=np.int64)
    return CmdArrays(
        empty_i,
        np.empty(0, dtype=np.int8),
        np.empty(0),
        empty_i,
        np.empty((0, 0)),
        (),
        np.empty((0, 0), dtype=np.int8),
        np.empty((0, 0), dtype=np.int8),
        0,
        decoder,
    )


def _number(message: dict, key: str, limit: float = MAX_PHASE_RAD) -> float:
    value = message.get(key)
    if value is None:
        raise _BadMessage(f"no {key!r} field")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _BadMessage(f"field {key!r} is not a number")
    try:
        number = float(value)
    except OverflowError:  # a JSON integer beyond a double
        raise _BadMessage(f"field {key!r} is beyond a double") from None
    if not abs(number) <= limit:  # NaN too
        raise _BadMessage(f"field {key!r} = {number!r} is not a number within ±{limit:.3g}")
    return number


def _numbers(message: dict, key: str, required: bool) -> list[float] | None:
    value = message.get(key)
    if value is None:
        if required:
            raise _BadMessage(f"no {key!r} field")
        return None
    if not isinstance(value, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        raise _BadMessage(f"field {key!r} is not a list of numbers")
    try:
        numbers = [float(v) for v in value]
    except OverflowError:  # a JSON integer beyond a double
        raise _BadMessage(f"field {key!r} holds a number beyond a double") from None
    if not np.isfinite(numbers).all():
        raise _BadMessage(f"field {key!r} holds a NaN or an infinity")
    return numbers


def _cmd_fields(
    payload: bytes,
) -> tuple[int, float, int, list[float], tuple[int, ...], dict[str, list[int]]]:
    """(mode code, phase, tick, goal_rad, ids, contacts) of one `/cmd` payload; _BadMessage
    saying which field is missing or of the wrong type."""
    message = _json_object(payload)
    goal = _numbers(message, "goal_rad", required=True)
    phase = _number(message, "phase")
    ids = tuple(
        _bounded_int(v, 0, MAX_SERVO_ID, "a servo id")
        for v in _numbers(message, "ids", required=False) or ()
    )
    mode = message.get("mode")
    tick = message.get("tick")
    contacts = {}
    for key in ("contact_l", "contact_r"):
        values = _numbers(message, key, required=False)
        if values is not None:
            contacts[key] = [_bounded_int(v, -128, 127, f"a {key} value") for v in values]
    tick_or_none = -1
    if isinstance(tick, int) and not isinstance(tick, bool) and 0 <= tick <= MAX_TIME_NS:
        tick_or_none = tick
    return (
        MODE_CODE.get(mode, UNKNOWN_MODE) if isinstance(mode, str) else UNKNOWN_MODE,
        phase,
        tick_or_none,
        goal or [],
        ids,
        contacts,
    )


def _decode_cmd_json(messages: TopicPayloads) -> CmdArrays:
    """`/cmd` decoded message by message with `json.loads` (the reference for the fast path)."""
    return _cmd_json_batch(messages, None, 0)[0]


def _cmd_json_batch(
    messages: TopicPayloads, ids: tuple[int, ...] | None, offset: int
) -> tuple[CmdArrays, tuple[int, ...] | None]:
    """One batch by JSON, and the servo ids after it. `ids`: those of earlier batches (None: the
    first decodable message's); `offset`: messages before this batch (for the bad message's
    number). Contacts are as wide as the batch's widest list (other widths: −1)."""
    rows: list[int] = []
    modes: list[int] = []
    phases: list[float] = []
    ticks: list[int] = []
    goals: list[list[float]] = []
    contact_rows: dict[str, list[tuple[int, list[int]]]] = {"contact_l": [], "contact_r": []}
    bad = 0
    bad_reason = ""
    for i, payload in enumerate(messages.payloads, start=offset):
        try:
            mode, phase, tick, goal, message_ids, contacts = _cmd_fields(payload)
            if ids is None:
                ids = message_ids
            if len(goal) != len(ids):
                raise _BadMessage(f"goal_rad has {len(goal)} values for {len(ids)} servo ids")
        except _BadMessage as err:
            bad += 1
            bad_reason = bad_reason or f"message {i + 1}: {err}"
            continue
        row = len(rows)
        rows.append(i)
        modes.append(mode)
        phases.append(phase)
        ticks.append(tick)
        goals.append(goal)
        for key, found in contact_rows.items():
            if key in contacts:
                found.append((row, contacts[key]))
    k = len(rows)
    n = max((len(v) for found in contact_rows.values() for _, v in found), default=0)
    contacts_out = []
    for found in contact_rows.values():
        array = np.full((k, n), NO_CONTACT, dtype=np.int8)
        for row, value in found:
            if len(value) == n:
                array[row] = value
        contacts_out.append(array)
    out = CmdArrays(
        messages.log_time_ns[np.asarray(rows, dtype=np.int64) - offset],
        np.asarray(modes, dtype=np.int8),
        np.asarray(phases, dtype=float),
        np.asarray(ticks, dtype=np.int64),
        np.asarray(goals, dtype=float).reshape(k, len(ids or ())),
        ids or (),
        contacts_out[0],
        contacts_out[1],
        bad,
        "json",
        bad_reason,
    )
    return out, ids


# ----------------------------------------------------------------------------------- /mocap


def decode_mocap(messages: TopicPayloads, points: TopicPayloads | None = None) -> MocapFrames:
    """Decode `/mocap` payloads (see `MocapFrames`); the fast path with a JSON fallback.

    `points`: the trial's `/markers` (foxglove.PointCloud of the same frames, written by
    `TrialRecorder.log_mocap`). When it has exactly one cloud per frame at the same log times with
    as many points as the frame has labeled markers, the positions are taken from its packed
    float32 data (NatNet sends float32: nothing is lost) instead of parsing the JSON numbers.
    """
    decoder = MocapDecoder()
    decoder.add(messages, points)
    return decoder.result()


class MocapDecoder(_BatchDecoder):
    """Decodes `/mocap` a batch at a time (`add`, in file order, each batch with its `/markers`
    clouds) into one `MocapFrames` (`result`): each batch takes the fastest path that checks
    out, and frames whose log times went backwards are put in log-time order at the end."""

    def add(self, messages: TopicPayloads, points: TopicPayloads | None = None) -> None:
        """Decode the next batch of `/mocap` frames (file order); `points`: the `/markers`
        clouds of the same frames, if any (see `decode_mocap`)."""
        self._order.see(messages.log_time_ns)
        self.messages += len(messages)
        part = self._fast_or_json(
            (
                lambda: _decode_mocap_with_clouds(messages, points),
                lambda: _decode_mocap_fast(messages),
            ),
            lambda: _decode_mocap_json(messages),
        )
        if len(part):
            self._parts.append(part)

    def result(self) -> MocapFrames:
        """All batches added, as one `MocapFrames` in log-time order (decoder "json" if any batch
        needed JSON)."""
        parts = self._parts or [_decode_mocap_fast(TopicPayloads("/mocap", _NO_TIMES, []))]
        column = _Columns(parts, ("t_ns", "frame_number", "counts", "ids", "pos", "occluded"))
        out = MocapFrames(
            column.join("t_ns"),
            column.join("frame_number"),
            column.join("counts"),
            column.join("ids"),
            column.join("pos"),
            column.join("occluded"),
            self._bad,
            "json" if self._json else "fast",
        )
        self._parts = [out]  # joined: a second call gives the same
        if self._order.in_order:
            return out
        # As sorting the messages before decoding: stable, markers move with their frame.
        order = np.argsort(out.t_ns, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        rows = np.argsort(np.repeat(rank, out.counts), kind="stable")
        return replace(
            out,
            t_ns=out.t_ns[order],
            frame_number=out.frame_number[order],
            counts=out.counts[order],
            ids=out.ids[rows],
            pos=out.pos[rows],
            occluded=out.occluded[rows],
        )


_NO_TIMES = np.empty(0, dtype=np.int64)


_DATA_RE = re.compile(rb'"data":"([^"]*)"')
_HEAD_BYTES = 160
_FRAME_RE = re.compile(rb'"frame_number":(-?\d+)')


def _decode_mocap_with_clouds(messages: TopicPayloads, points: TopicPayloads | None) -> MocapFrames:
    """Fastest path: positions from the `/markers` clouds (one per frame at the same log time,
    its points in labeled-marker order: `TrialRecorder.log_mocap`; the JSON encoder refuses NaN,
    so no marker is missing from a cloud), ids from the labeled-marker sections. Only the
    sections and the head of each payload are searched, so the cost does not grow with what else
    a frame carries (rigid bodies, marker sets). The ids must match the clouds' point counts, and
    a sample of frames is checked with `json.loads`."""
    f = len(messages)
    if (
        points is None
        or len(points) != f
        or not np.array_equal(points.log_time_ns, messages.log_time_ns)
    ):
        raise _Mismatch("no /markers cloud per frame")
    clouds = b"\n".join(points.payloads)
    data = _DATA_RE.findall(clouds)
    if len(data) != f or clouds.count(b'"point_stride":12') != f:
        raise _Mismatch("unexpected /markers layout")
    sizes = np.fromiter(map(len, data), np.int64, count=f)
    if (sizes % 16).any():  # 12 bytes per point = 16 base64 characters, no padding
        raise _Mismatch("cloud data is not whole points")
    counts = sizes // 16
    total = int(counts.sum())
    pos = np.frombuffer(binascii.a2b_base64(b"".join(data)), dtype="<f4").reshape(-1, 3)
    sections = _sections(messages)
    blob = b",".join(sections)
    ids_text = _ID_RE.findall(blob)
    # frame_number comes first in the body, right after schema, t_ns and wall_ns.
    frames_text = _FRAME_RE.findall(b"\n".join(p[:_HEAD_BYTES] for p in messages.payloads))
    if len(ids_text) != total or len(frames_text) != f:
        raise _Mismatch("ids or frame numbers not where expected")
    ids = _ints(ids_text, total)
    frame_numbers = _ints(frames_text, f)
    occluded = _occluded(blob, total)
    out = MocapFrames(messages.log_time_ns, frame_numbers, counts, ids, pos, occluded, 0, "fast")
    _check_mocap_sample(messages, out)
    return out


def _sections(messages: TopicPayloads) -> list[bytes]:
    """The inside of every frame's `labeled_markers` array (b"" when empty or absent)."""
    key, length = _LM_KEY, len(_LM_KEY)
    out: list[bytes] = []
    append = out.append
    for i, payload in enumerate(messages.payloads):
        if payload[:1] != b"{" or payload[-1:] != b"}":
            raise _Mismatch(f"frame {i} is not a JSON object")
        start = payload.find(key)
        if start < 0:
            if b'"labeled_markers"' in payload:
                raise _Mismatch(f"frame {i} is not compact JSON")
            append(b"")
            continue
        start += length
        end = payload.find(b"}]", start)
        if payload[start : start + 1] == b"]":
            append(b"")
        elif end < 0:
            raise _Mismatch(f"frame {i}: labeled_markers not closed")
        else:
            append(payload[start : end + 1])
    return out


def _occluded(blob: bytes, total: int) -> np.ndarray:
    """The occluded flags of the markers in the sections `blob` (all False when none is set)."""
    if b'"occluded":true' not in blob:
        return np.zeros(total, dtype=bool)
    text = _OCC_RE.findall(blob)
    if len(text) != total:
        raise _Mismatch("occluded flag on some markers only")
    return np.fromiter((v == b"true" for v in text), dtype=bool, count=total)


def _decode_mocap_fast(messages: TopicPayloads) -> MocapFrames:
    """Positions parsed from the JSON text of the labeled-marker sections (no usable clouds)."""
    f = len(messages)
    sections = _sections(messages)
    counts = np.fromiter((s.count(b"{") for s in sections), dtype=np.int64, count=f)
    total = int(counts.sum())
    blob = b",".join(s for s in sections if s)
    ids_text = _ID_RE.findall(blob)
    pos_text = _POS_RE.findall(blob)
    if len(ids_text) != total or len(pos_text) != total:
        raise _Mismatch("id/pos count differs from the number of markers")
    ids = _ints(ids_text, total)
    pos = _floats(pos_text, 3 * total).reshape(total, 3)
    frame_numbers = np.full(f, -1, dtype=np.int64)
    frames_text = [
        _FRAME_RE.search(p[:_HEAD_BYTES]) or _FRAME_RE.search(p) for p in messages.payloads
    ]
    for i, match in enumerate(frames_text):
        if match is not None:
            frame_numbers[i] = int(match.group(1))
    out = MocapFrames(
        messages.log_time_ns, frame_numbers, counts, ids, pos, _occluded(blob, total), 0, "fast"
    )
    _check_mocap_sample(messages, out)
    return out


def _check_mocap_sample(messages: TopicPayloads, out: MocapFrames) -> None:
    offsets = np.concatenate(([0], np.cumsum(out.counts)))
    for i in _spot_indices(len(messages)):
        message = json.loads(messages.payloads[i])
        markers = message.get("labeled_markers") or []
        a, b = offsets[i], offsets[i + 1]
        if len(markers) != b - a or message.get("frame_number", -1) != out.frame_number[i]:
            raise _Mismatch(f"frame {i}")
        for j, marker in enumerate(markers):
            if int(marker["id"]) != out.ids[a + j]:
                raise _Mismatch(f"marker id in frame {i}")
            want = np.asarray(marker["pos"], dtype=float)
            if not (
                np.array_equal(want, out.pos[a + j])
                or np.array_equal(want.astype(np.float32), out.pos[a + j].astype(np.float32))
            ):
                raise _Mismatch(f"marker pos in frame {i}")
            if bool(marker.get("occluded", False)) != out.occluded[a + j]:
                raise _Mismatch(f"occluded flag in frame {i}")


def _decode_mocap_json(messages: TopicPayloads) -> MocapFrames:
    keep: list[int] = []
    frame_numbers: list[int] = []
    counts: list[int] = []
    ids: list[int] = []
    pos: list[list[float]] = []
    occluded: list[bool] = []
    bad = 0
    for i, payload in enumerate(messages.payloads):
        try:
            message = json.loads(payload)
            markers = message.get("labeled_markers") or []
            frame_ids = [int(m["id"]) for m in markers]
            frame_pos = [[float(v) for v in m["pos"]] for m in markers]
            if any(len(p) != 3 for p in frame_pos):
                raise ValueError("marker position is not [x, y, z]")
            frame_occ = [bool(m.get("occluded", False)) for m in markers]
        except (ValueError, KeyError, TypeError, AttributeError):
            bad += 1
            continue
        keep.append(i)
        number = message.get("frame_number", -1)
        frame_numbers.append(int(number) if isinstance(number, int) else -1)
        counts.append(len(frame_ids))
        ids.extend(frame_ids)
        pos.extend(frame_pos)
        occluded.extend(frame_occ)
    return MocapFrames(
        messages.log_time_ns[np.asarray(keep, dtype=np.int64)],
        np.asarray(frame_numbers, dtype=np.int64),
        np.asarray(counts, dtype=np.int64),
        np.asarray(ids, dtype=np.int64),
        np.asarray(pos, dtype=float).reshape(-1, 3),
        np.asarray(occluded, dtype=bool),
        bad,
        "json",
    )


# ----------------------------------------------------------------------------------- /state


@dataclass(frozen=True)
class StateReadings:
    """`/state` servo readbacks flattened: R readings of (time, servo id, present position).

    t_ns (R,): when the servo was read (`read_spread_ns`; for files before `read_from_ns`, the
    log time of the message), controller monotonic ns; ids (R,); ticks (R,): present position
    in servo ticks (calibrate with `JointMap.from_ticks`); ids and ticks int16 where they fit
    (`StateDecoder`). bad: messages left out.
    """

    t_ns: np.ndarray
    ids: np.ndarray
    ticks: np.ndarray
    bad: int
    decoder: str

    def __len__(self) -> int:
        return int(self.t_ns.size)


def decode_state(messages: TopicPayloads) -> StateReadings:
    """Decode `/state` payloads (see `StateReadings`); the fast path with a JSON fallback."""
    decoder = StateDecoder()
    decoder.add(messages)
    return decoder.result()


class StateDecoder(_BatchDecoder):
    """Decodes `/state` a batch at a time (`add`, in file order) into one `StateReadings`
    (`result`, in log-time order); each batch takes the fast path or, on a mismatch, JSON."""

    def add(self, messages: TopicPayloads) -> None:
        """Decode the next batch of `/state` messages (file order)."""
        self._order.see(messages.log_time_ns)
        self.messages += len(messages)
        part = self._fast_or_json(
            (lambda: _decode_state_fast(messages),), lambda: _decode_state_json(messages)
        )
        if len(part):
            self._parts.append(
                replace(part, ids=_compact_ints(part.ids), ticks=_compact_ints(part.ticks))
            )

    def result(self) -> StateReadings:
        """All batches added, as one `StateReadings` in log-time order (decoder "json" if any
        batch needed JSON)."""
        parts = self._parts or [_decode_state_fast(TopicPayloads("/state", _NO_TIMES, []))]
        column = _Columns(parts, ("t_ns", "ids", "ticks"))
        t_ns, ids, ticks = column.join("t_ns"), column.join("ids"), column.join("ticks")
        self._parts = [StateReadings(t_ns, ids, ticks, 0, "fast")]  # a second call: the same
        if not self._order.in_order:  # as sorting the messages first: stable
            order = np.argsort(t_ns, kind="stable")
            t_ns, ids, ticks = t_ns[order], ids[order], ticks[order]
        return StateReadings(t_ns, ids, ticks, self._bad, "json" if self._json else "fast")


def _compact_ints(values: np.ndarray) -> np.ndarray:
    """Integers (servo ids, ticks) as int16, else int32, when all of them fit: the same numbers
    in a quarter or half of int64's memory (a long trial's `/state` holds 800 a second)."""
    for dtype in (np.int16, np.int32):
        limits = np.iinfo(dtype)
        if not values.size or (limits.min <= values.min() and values.max() <= limits.max):
            return values.astype(dtype)
    return values


def read_spread_ns(read_from_ns: np.ndarray, end_ns: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """When each servo of a readback was read (int64 ns, flattened in message order): the c
    servos of a message, read one after the other from `read_from_ns` to `end_ns` (its log
    time), are spread evenly, the k-th (1-based) at from + k/c of the way (a read's duration is
    about the same for each; the message of a 50 Hz tick reading 17 servos spans 15 ms)."""
    counts = np.asarray(counts, dtype=np.int64)
    start = np.minimum(np.asarray(read_from_ns, dtype=np.int64), end_ns)
    span = np.asarray(end_ns, dtype=np.int64) - start
    first = np.repeat(np.cumsum(counts) - counts, counts)
    k = np.arange(int(counts.sum()), dtype=np.int64) - first + 1
    c = np.repeat(counts, counts)
    return np.repeat(start, counts) + (np.repeat(span, counts) * k) // np.maximum(c, 1)


def _decode_state_fast(messages: TopicPayloads) -> StateReadings:
    k = len(messages)
    counts = np.fromiter((p.count(_TICKS_KEY) for p in messages.payloads), np.int64, count=k)
    total = int(counts.sum())
    buffer = b"\n".join(messages.payloads)
    if k:
        _objects(buffer, k)
    # Each servo entry starts {"id":N,"position_rad":…; failed entries ({"id":N,"error":…}) and
    # any other layout make the counts differ and send the topic to the JSON path.
    ids_text = _STATE_ID_RE.findall(buffer)
    ticks_text = _STATE_TICKS_RE.findall(buffer)
    if len(ids_text) != total or len(ticks_text) != total:
        raise _Mismatch("servo entries not in the expected form")
    ids = _ints(ids_text, total)
    ticks = _ints(ticks_text, total)
    if (ids > MAX_SERVO_ID).any() or (ticks < 0).any() or (ticks > MAX_POSITION_TICKS).any():
        raise _Mismatch("a servo id or position out of range")
    from_text = _STATE_READ_FROM_RE.findall(buffer)
    if from_text and len(from_text) != k:
        raise _Mismatch("read_from_ns in some messages only")
    log_ns = np.asarray(messages.log_time_ns, dtype=np.int64)
    times = read_spread_ns(_ints(from_text, k) if from_text else log_ns, log_ns, counts)
    out = StateReadings(times, ids, ticks, 0, "fast")
    offsets = np.concatenate(([0], np.cumsum(counts)))
    for i in _spot_indices(k):
        servos = json.loads(messages.payloads[i]).get("servos") or []
        a, b = offsets[i], offsets[i + 1]
        if [int(s["id"]) for s in servos] != ids[a:b].tolist():
            raise _Mismatch(f"state message {i}")
        if [int(s["position_ticks"]) for s in servos] != ticks[a:b].tolist():
            raise _Mismatch(f"state message {i}")
        if bool(from_text) != (b'"read_from_ns"' in messages.payloads[i]):
            raise _Mismatch(f"state message {i}")
    return out


def _decode_state_json(messages: TopicPayloads) -> StateReadings:
    times: list[int] = []
    ids: list[int] = []
    ticks: list[int] = []
    bad = 0
    for t_ns, payload in zip(messages.log_time_ns.tolist(), messages.payloads, strict=True):
        try:
            body = json.loads(payload)
            servos = body.get("servos") or []
            pairs = [
                (
                    _bounded_int(s["id"], 0, MAX_SERVO_ID, "a servo id"),
                    _bounded_int(s["position_ticks"], 0, MAX_POSITION_TICKS, "a position"),
                )
                for s in servos
            ]
            read_from = _bounded_int(body.get("read_from_ns") or t_ns, 0, MAX_TIME_NS, "read")
        except (_BadMessage, ValueError, KeyError, TypeError, AttributeError):
            bad += 1
            continue
        spread = read_spread_ns(
            np.array([read_from]), np.array([t_ns]), np.array([len(pairs)])
        ).tolist()
        for at, (servo, position) in zip(spread, pairs, strict=True):
            times.append(at)
            ids.append(servo)
            ticks.append(position)
    return StateReadings(
        np.asarray(times, dtype=np.int64),
        np.asarray(ids, dtype=np.int64),
        np.asarray(ticks, dtype=np.int64),
        bad,
        "json",
    )
