"""Joint angles over time: commanded (`/cmd`) or measured (the `/state` readback), and the lag
between them.

The servos do not follow the commands instantly: an AX-12A turns at most ~350–680 °/s, so the lift
servo needs 60–110 ms to tilt the leg pair from one foot to the other, and a loaded body servo
lags. Feet computed from commanded angles are then where the legs should be, not where they are,
and stance intervals taken from the commanded contacts start before the foot is down: both show
up as slip that is not there. When `/state` holds readbacks of every servo over the whole gait
(gaps under `MAX_READBACK_GAP_S`), the analysis uses the measured angles (`source` "measured"):
calibrated with the robot's joint map, interpolated linearly in time; stance from the measured
lift angle: the left foot is down while lift ≥ −threshold, the right while lift ≤ +threshold
(|lift| ≤ threshold: both; `robot_ctl.control.jointmap` signs), threshold 1° by default (the
raised foot of a 12 cm leg is then ~4 mm up). Otherwise the commanded angles and contacts are
used (`source` "commanded"), and the report says why.

Commanded angles are made as late as the servos follow them (`ServoLag`, per joint kind,
`command_lag`), so that feet, body shape and stance follow where the joints are, not where they
were sent (audit22 W1: unshifted, a 1000 Hz body60 trial read lateral fraction 0.78 against a
true 0.915). The body joints' lag is the delay that best fits the module markers; the lift's
and the retraction's come from the sparse `/state` readback where it holds samples taken while
they move (`readback_delay`, against the AX-12A servo model: compliance slope and no-load speed,
`model_lag`), the retraction's else from the foot markers in swing, and otherwise the model's,
scaled by what the markers measured, or alone. A kind whose commands do not move needs no lag
("still").

A servo's lag is no single delay: the AX-12A turns at most at its no-load speed, so it lags a
step the more the further into it, and falls short of a fast sweep. A lift at duty factor 0.7
steps ±20° → 0° → ∓20°: a foot lifts 1° into a 20° step (the model ~9 ms behind the commands)
but lands 19° into one (~68 ms); shifted by one delay every stance window took in 30 ms of swing
at each end (review23b). So each kind's commands are passed through the servo model
(`servo_model_track`) and that response is moved by the lag beyond the model's own
(`ServoLag.extra_s`), unless the measured lag is under `MODEL_MIN_SHARE` of the model's: joints
that follow faster than an AX-12A can are no AX-12A's (a synthetic trial that moves its markers
with the commands has no servo at all), and their commands are shifted by the lag alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from robot_ctl.analysis.trial import Trial
from robot_ctl.hal.units import RAD_PER_TICK, RATED_NO_LOAD_RPM, rpm_to_rad_s

MAX_READBACK_GAP_S = 0.1
DEFAULT_LIFT_THRESHOLD_RAD = math.radians(1.0)
SOURCES = ("auto", "commanded", "measured")
LAG_SEARCH_S = 0.25
LAG_STEP_S = 0.0025
TRACKING_SAMPLES = 4000  # gait ticks used for the tracking figures (evenly spread)
KINDS = ("body", "lift", "retract")
KIND_NAMES = {"body": "body", "lift": "lift", "retract": "retraction"}
MOVING_RAD = 3 * RAD_PER_TICK
"""A joint whose commands span less than this (rad, 3 ticks) does not move: no lag to find."""
MIN_LAG_SAMPLES = 3
"""Readback samples taken while the commands move that a kind's lag needs from `/state`."""
LAG_AMBIGUITY_S = 0.02
"""Readback lags fitting within a tick² per sample of the best spanning more than this (s) are
not told apart by the samples (they fell where the joint barely moves): the model is used."""
COMPLIANCE_SLOPE_RAD = 32 * RAD_PER_TICK
"""The AX-12A's compliance slope (factory and `firmware_config/ax12a.yaml`: 32 ticks): within it
the servo's output, hence its speed, falls linearly with the position error."""
NO_LOAD_RAD_S = rpm_to_rad_s(RATED_NO_LOAD_RPM)
MODEL_SPAN_S = 4.0  # gait commands (s) the servo model is run over for its lag
MODEL_MIN_SHARE = 0.5
"""A kind whose measured lag is under this share of the AX-12A model's own follows faster than
the modelled servo can: its commands are shifted by the lag, not passed through the model."""
MODEL_CHUNK_S = 2.0
"""Commands (s) per window that `servo_model_track` runs the servo model over side by side."""
MODEL_WARMUP_S = 0.5
"""Commands (s) the servo model runs over before the angles it gives are used (at a readback
sample, `readback_delay`; in a window of `servo_model_track`): its memory is ~0.14 s."""
LAG_FROM = {
    "readback": "/state readback",
    "markers": "module-marker fit",
    "feet": "fit of the foot markers in swing",
    "scaled": "AX-12A model, scaled",
    "model": "AX-12A model: compliance slope 32 ticks at the no-load 59 rpm",
    "still": "does not move",
    "unknown": "unknown",
}
"""How a lag was found (`ServoLag.source`) → the words the report uses."""
ASSUMED_LAG_NOTE = "servo lag not measured"
"""The start of the note that says the slip figures rest on an assumed (model) servo lag."""


@dataclass(frozen=True)
class ServoLag:
    """How late the servos follow their commands, per joint kind ("body", "lift", "retract").

    lag_s: delay (s; NaN when unknown or still). source: how each was found, a key of
    `LAG_FROM`: "readback" (the servo model corrected by the `/state` samples), "markers" (the
    module-marker fit, body), "feet" (the foot-marker fit, retraction), "scaled" (the servo
    model scaled by the ratio of a kind measured from the markers to its model lag), "model"
    (the servo model alone), "still", "unknown". detail: the words of each estimate (samples
    used, the scale) for the report. model_s: the AX-12A model's own lag (s, `model_lag`; NaN
    or absent when unknown: then the commands are shifted, not modelled).
    """

    lag_s: Mapping[str, float]
    source: Mapping[str, str]
    detail: Mapping[str, str] = field(default_factory=dict)
    model_s: Mapping[str, float] = field(default_factory=dict)

    def shift_s(self, kind: str) -> float:
        """The whole lag (s) of the `kind` joints behind their commands: 0 when unknown or
        still."""
        lag = float(self.lag_s.get(kind, math.nan))
        return lag if math.isfinite(lag) else 0.0

    def through_model(self, kind: str) -> bool:
        """True when the commands of `kind` are passed through the AX-12A servo model: its lag
        is known and at least `MODEL_MIN_SHARE` of the model's own."""
        lag = float(self.lag_s.get(kind, math.nan))
        model = float(self.model_s.get(kind, math.nan))
        return math.isfinite(lag) and model > 0.0 and lag >= MODEL_MIN_SHARE * model

    def extra_s(self, kind: str) -> float:
        """The delay (s) the `kind` joint angles are moved by: through the model, the lag beyond
        the model's own (lag − model lag, < 0 for servos faster than the model); else the whole
        lag (`shift_s`)."""
        if self.through_model(kind):
            return float(self.lag_s[kind]) - float(self.model_s[kind])
        return self.shift_s(kind)

    @property
    def assumed(self) -> tuple[str, ...]:
        """Kinds whose joints move but whose lag was not measured (the model's, or unknown)."""
        return tuple(k for k in KINDS if self.source.get(k) in ("model", "unknown"))

    def describe(self) -> str:
        """One line: each kind's lag in ms, where it came from, and how the commands were made
        that late (the model's own lag and the extra delay, or a shift)."""
        parts = []
        for kind in KINDS:
            source = self.source.get(kind, "unknown")
            words = LAG_FROM[source] + (f", {self.detail[kind]}" if self.detail.get(kind) else "")
            if source in ("still", "unknown"):
                parts.append(f"{KIND_NAMES[kind]} {words}")
                continue
            model = 1e3 * float(self.model_s.get(kind, math.nan))
            if self.through_model(kind) and source != "model":
                extra = 1e3 * self.extra_s(kind)
                words += f"; the model's {model:.1f} ms {'+-'[extra < 0]} {abs(extra):.1f} ms"
            elif not self.through_model(kind):
                words += (
                    f"; shifted: under {MODEL_MIN_SHARE:.0%} of the model's {model:.1f} ms"
                    if math.isfinite(model)
                    else "; shifted"
                )
            parts.append(f"{KIND_NAMES[kind]} {1e3 * self.lag_s[kind]:.1f} ms ({words})")
        return ", ".join(parts)

    def to_dict(self) -> dict[str, object]:
        """Plain-JSON view: `<kind>_lag_ms` (None when unknown or still), `<kind>_lag_from`,
        `<kind>_model_lag_ms` (the AX-12A model's own; None when unknown) and
        `<kind>_through_model` (the commands passed through the model, else shifted)."""
        out: dict[str, object] = {}
        for kind in KINDS:
            lag = float(self.lag_s.get(kind, math.nan))
            model = float(self.model_s.get(kind, math.nan))
            out[f"{kind}_lag_ms"] = 1e3 * lag if math.isfinite(lag) else None
            out[f"{kind}_lag_from"] = self.source.get(kind, "unknown")
            out[f"{kind}_model_lag_ms"] = 1e3 * model if math.isfinite(model) else None
            out[f"{kind}_through_model"] = self.through_model(kind)
        return out


@dataclass(frozen=True)
class Joints:
    """Joint angles (rad, servo order of the trial's joint map) at any time, from one source.

    source: "commanded" or "measured". times / angles: per servo, the samples (s from the gait
    start, rad). reason: why this source was chosen. lag: for commanded angles, the servo lag
    they were made late by (`commanded_joints`); None: the commands as sent.
    """

    source: str
    times: tuple[np.ndarray, ...]
    angles: tuple[np.ndarray, ...]
    reason: str
    lag: ServoLag | None = None

    def at(self, t_query: np.ndarray, columns: np.ndarray | None = None) -> np.ndarray:
        """(Q, S) angles (rad) at times `t_query` (s): linear between samples, held outside them.

        `columns`: only these servos (indices into the servo order), (Q, len(columns)); the
        same values as selecting them from all S, without the (Q, S) array.
        """
        t_query = np.asarray(t_query, dtype=float)
        wanted = range(len(self.times)) if columns is None else [int(k) for k in columns]
        out = np.empty((t_query.size, len(wanted)))
        for j, k in enumerate(wanted):
            out[:, j] = np.interp(t_query, self.times[k], self.angles[k])
        return out


def kind_index(trial: Trial, kind: str) -> np.ndarray:
    """Servo-order indices of the joints of `kind` ("body", "lift", "retract")."""
    jm = trial.jointmap
    return {"body": jm.body_index, "lift": jm.lift_index, "retract": jm.retract_index}[kind]


def commanded_joints(trial: Trial, reason: str = "", lag: ServoLag | None = None) -> Joints:
    """The joint angles (rad) the commands of `/cmd` (all modes: ramps and gait) give, as late
    as `lag` says the servos follow them (None: the commands at their times, s). A kind
    `lag.through_model` is the AX-12A servo model's response to its commands
    (`servo_model_track`: late, and at speed short, as the servos), moved by the lag beyond the
    model's own (`ServoLag.extra_s`, s); any other kind is its commands shifted by its lag."""
    t = trial.t_cmd_s
    goal = trial.cmd.goal_rad
    times = [t] * goal.shape[1]
    modelled: dict[int, np.ndarray] = {}
    if lag is not None:
        for kind in KINDS:
            index = kind_index(trial, kind).tolist()
            if not index:
                continue
            if lag.through_model(kind):
                response = servo_model_track(t, goal[:, index].T)
                modelled.update((k, response[j]) for j, k in enumerate(index))
            delay = lag.extra_s(kind)
            for k in index:
                times[k] = t + delay if delay else t
    return Joints(
        "commanded",
        tuple(times),
        tuple(modelled[k] if k in modelled else goal[:, k].copy() for k in range(goal.shape[1])),
        reason,
        lag,
    )


def _readback(trial: Trial, k: int) -> tuple[np.ndarray, np.ndarray]:
    """One servo's readback (index `k` in servo order): times (s from the gait start, sorted) and
    calibrated angles (rad)."""
    state, jm = trial.state, trial.jointmap
    rows = np.flatnonzero(state.ids == jm.servo_ids[k])
    t = (state.t_ns[rows] - trial.t0_ns) / 1e9
    order = np.argsort(t, kind="stable")
    return t[order], jm.servo_from_ticks(k, state.ticks[rows][order])


def lag_grid() -> np.ndarray:
    """The delays (s) lag searches try: 0 to `LAG_SEARCH_S` by `LAG_STEP_S`."""
    return np.arange(0.0, LAG_SEARCH_S + 1e-9, LAG_STEP_S)


def _shifted(
    t_query: np.ndarray, lags: np.ndarray, t_cmd: np.ndarray, cmd: np.ndarray
) -> np.ndarray:
    """(L, Q) commands `cmd` (at `t_cmd`, s) `lags` (L,) late, at `t_query` (Q,) s."""
    queries = (t_query[None, :] - lags[:, None]).ravel()
    return np.interp(queries, t_cmd, cmd).reshape(lags.size, -1)


def best_lag(lags: np.ndarray, cost: np.ndarray, first_ok: bool = True) -> float:
    """The lag (s) of least `cost` over the grid `lags`, refined between grid points by a
    parabola; NaN when the least cost is at the top of the grid (the lag may be longer), at its
    bottom unless `first_ok` (a grid starting at 0: no lag), or the cost is flat (nothing moves)."""
    if cost.size < 3 or not np.isfinite(cost).all() or float(np.ptp(cost)) <= 0.0:
        return math.nan
    i = int(np.argmin(cost))
    if i == cost.size - 1 or (i == 0 and not first_ok):
        return math.nan
    if i == 0:
        return float(lags[0])
    a, b, c = cost[i - 1], cost[i], cost[i + 1]
    curvature = a - 2 * b + c
    offset = 0.5 * (a - c) / curvature if curvature > 0 else 0.0
    return float(lags[i] + np.clip(offset, -0.5, 0.5) * (lags[1] - lags[0]))


def servo_model_response(t: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The angle (rad) an AX-12A holds at each command time `t` (s; (..., W)) driven by the
    goals `goal` (rad, (..., W), each held until the next), starting at the first goal: speed =
    the no-load speed × min(1, |error| / compliance slope), a first-order lag of slope / speed
    (27 ms) that saturates at the no-load speed for a far goal (`sim_backend.servo_model` without
    its margin and punch)."""
    tau = COMPLIANCE_SLOPE_RAD / NO_LOAD_RAD_S
    t = np.asarray(t, dtype=float)
    goal = np.asarray(goal, dtype=float)
    out = np.empty(goal.shape)
    x = goal[..., 0].copy()
    for j in range(goal.shape[-1]):
        out[..., j] = x
        if j + 1 == goal.shape[-1]:
            break
        dt = t[..., j + 1] - t[..., j]
        error = goal[..., j] - x
        size = np.abs(error)
        flat = (size - COMPLIANCE_SLOPE_RAD) / NO_LOAD_RAD_S  # time at full speed
        size = np.where(
            flat >= dt,
            size - NO_LOAD_RAD_S * dt,
            np.minimum(size, COMPLIANCE_SLOPE_RAD) * np.exp(-(dt - np.maximum(flat, 0.0)) / tau),
        )
        x = goal[..., j] - np.copysign(size, error)
    return out


def servo_model_track(t: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """`servo_model_response` (rad, (J, W)) of J joints driven by the goals `goal` (rad, (J, W))
    at the command times `t` (s, (W,)), run over windows of `MODEL_CHUNK_S` side by side, each
    from its goal `MODEL_WARMUP_S` earlier (the first from the first goal, as the whole run).
    The model forgets where it started within ~0.14 s (slewing to the goal, then 27 ms time
    constants), so the windows join the whole run's response to far under a tick, in a few
    thousand steps instead of one per command (six joints, 10 minutes at 1000 Hz: 0.3 s, not 9)."""
    t = np.asarray(t, dtype=float)
    goal = np.asarray(goal, dtype=float)
    size = t.size
    step = float(np.median(np.diff(t))) if size > 1 else 0.0
    chunk = math.ceil(MODEL_CHUNK_S / step) if step > 0 else size
    if size <= chunk:
        return servo_model_response(t, goal)
    starts = np.arange(0, size, chunk)
    warm = int((starts - np.searchsorted(t, t[starts] - MODEL_WARMUP_S)).max())
    # Rows before the first command repeat it (no time passes): the first window starts there.
    rows = np.clip(starts[:, None] - warm + np.arange(warm + chunk)[None, :], 0, size - 1)
    held = servo_model_response(t[rows], goal[:, rows])
    return held[:, :, warm:].reshape(goal.shape[0], -1)[:, :size]


def _crossings(t: np.ndarray, x: np.ndarray, level: float) -> np.ndarray:
    """Times (s) where the linear interpolation of `x` at `t` crosses `level`, either way."""
    above = x >= level
    at = np.flatnonzero(above[1:] != above[:-1])
    w = (level - x[at]) / (x[at + 1] - x[at])
    return t[at] + w * (t[at + 1] - t[at])


def model_lag(trial: Trial, kind: str, threshold_rad: float = DEFAULT_LIFT_THRESHOLD_RAD) -> float:
    """The lag (s) of the AX-12A servo model (`servo_model_response`) behind the commands of the
    `kind` joint that moves most, over the first `MODEL_SPAN_S` of the gait; NaN if none moves.
    For the body and retraction joints the delay that best aligns the two; for the lift, where
    the stance windows need it, the median delay of the lift's ±`threshold_rad` crossings (the
    lift steps at the slew limit, faster than the servo turns, so its lag grows along the step,
    and at a duty factor over 0.5 differs between touchdown and lift-off: `commanded_joints`
    uses the model's response itself, and this lag as the reference for the lag beyond it)."""
    index = kind_index(trial, kind)
    gait = np.flatnonzero(trial.gait_mask)
    if index.size == 0 or gait.size < 3:
        return math.nan
    t_all = trial.t_cmd_s[gait]
    rows = gait[t_all <= t_all[0] + MODEL_SPAN_S]
    t, goal = trial.t_cmd_s[rows], trial.cmd.goal_rad[rows][:, index]
    k = int(np.argmax(np.ptp(goal, axis=0)))
    command = goal[:, k]
    if float(np.ptp(command)) <= MOVING_RAD:
        return math.nan
    held = servo_model_response(t, command)
    if kind == "lift":
        delays = []
        for level in (-threshold_rad, threshold_rad):
            sent, followed = _crossings(t, command, level), _crossings(t, held, level)
            if sent.size and followed.size:
                after = np.searchsorted(followed, sent)
                ok = after < followed.size
                delays.extend((followed[after[ok]] - sent[ok]).tolist())
        return float(np.median(delays)) if delays else math.nan
    lags = lag_grid()
    cost = ((held[None, :] - _shifted(t, lags, t, command)) ** 2).sum(axis=1)
    return best_lag(lags, cost)


READBACK_DELAYS_S = np.arange(-0.05, 0.15 + 1e-9, LAG_STEP_S)
"""Delays (s) of the readback behind the servo model that `readback_delay` tries."""
MAX_LAG_SAMPLES = 400  # readback samples per kind `readback_delay` uses at most (evenly spread)


def readback_delay(trial: Trial, kind: str) -> tuple[float, int]:
    """How much later (s, + later) the `kind` joints' readback follows than the servo model
    driven by their commands does, from the `/state` samples taken while the model moves
    (however sparse: at 1000 Hz `run` reads one servo per 100 ms), and how many such samples
    there were. NaN when fewer than `MIN_LAG_SAMPLES`, or when they do not tell delays
    `LAG_AMBIGUITY_S` apart. Against the model, not the commands: the lift's lag grows along its
    step, so a pure shift fitted to a few samples would depend on where in the step they fell."""
    if len(trial.state) == 0:
        return math.nan, 0
    t_cmd, goal = trial.t_cmd_s, trial.cmd.goal_rad
    if t_cmd.size < 3:
        return math.nan, 0
    delays = READBACK_DELAYS_S
    step = float(np.median(np.diff(t_cmd)))
    width = math.ceil((MODEL_WARMUP_S + delays[-1] - delays[0]) / max(step, 1e-4)) + 2
    index = kind_index(trial, kind)
    each = max(MAX_LAG_SAMPLES // max(index.size, 1), 1)
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for k in index.tolist():
        t, angle = _readback(trial, k)
        inside = np.flatnonzero((t >= t_cmd[0] + MODEL_WARMUP_S + delays[-1]) & (t <= t_cmd[-1]))
        inside = inside[:: max(1, math.ceil(inside.size / each))]
        parts.append((np.full(inside.size, k), t[inside], angle[inside]))
    servo = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, dtype=int)
    if servo.size == 0:
        return math.nan, 0
    when = np.concatenate([p[1] for p in parts])
    got = np.concatenate([p[2] for p in parts])
    last = np.searchsorted(t_cmd, when - delays[0], side="right")
    rows = np.clip(last[:, None] - width + 1 + np.arange(width)[None, :], 0, t_cmd.size - 1)
    t_win = t_cmd[rows]
    held = servo_model_response(t_win, goal[rows, servo[:, None]])
    predicted = np.empty((delays.size, when.size))
    for j in range(when.size):
        predicted[:, j] = np.interp(when[j] - delays, t_win[j], held[j])
    # A sample where the model stood still over every delay says nothing of the delay.
    telling = np.ptp(predicted, axis=0) > MOVING_RAD
    used = int(telling.sum())
    if used < MIN_LAG_SAMPLES:
        return math.nan, used
    cost = ((got[telling][None, :] - predicted[:, telling]) ** 2).sum(axis=1)
    near = delays[cost <= cost.min() + used * RAD_PER_TICK**2]
    if float(near.max() - near.min()) > LAG_AMBIGUITY_S:
        return math.nan, used
    return best_lag(delays, cost, first_ok=False), used


def moves(trial: Trial, kind: str) -> bool:
    """True when some joint of `kind` is commanded through more than `MOVING_RAD` in the gait."""
    index = kind_index(trial, kind)
    goal = trial.cmd.goal_rad[trial.gait_mask][:, index]
    return bool(index.size and goal.shape[0] and float(np.ptp(goal, axis=0).max()) > MOVING_RAD)


def command_lag(trial: Trial) -> ServoLag:
    """Each joint kind's lag behind its commands, from the best evidence the trial holds.

    - body: the module-marker fit (`robot_ctl.analysis.track.marker_lag`);
    - retraction: the readback (the servo model corrected by how much later the `/state`
      samples follow it, `readback_delay`), else the foot-marker fit in swing
      (`robot_ctl.analysis.track.foot_marker_lag`);
    - lift (and the others where those fail): the readback; else the servo model (`model_lag`)
      scaled by the ratio of a kind measured from the markers to that kind's model lag (the
      servos are alike: a trial whose body follows its commands at once has no lag to model);
      else the servo model's alone, an assumption the report says its slip figures rest on.

    "still" for a kind that does not move (no lag to apply).
    """
    from robot_ctl.analysis import track  # it imports this module

    moving = {kind: moves(trial, kind) for kind in KINDS}
    model = {kind: model_lag(trial, kind) if moving[kind] else math.nan for kind in KINDS}
    lag_s: dict[str, float] = {}
    source: dict[str, str] = {}
    detail: dict[str, str] = {}
    for kind in KINDS:
        if not moving[kind]:
            lag_s[kind], source[kind] = math.nan, "still"

    tried: set[str] = set()

    def from_readback(kind: str) -> bool:
        if kind in tried:
            return False
        tried.add(kind)
        extra, used = readback_delay(trial, kind)
        if not (math.isfinite(extra) and math.isfinite(model[kind])):
            return False
        lag_s[kind], source[kind] = max(model[kind] + extra, 0.0), "readback"
        detail[kind] = f"{used} samples"
        return True

    up_axis = None
    if moving["body"]:
        lag, frames, up_axis = track.marker_lag(trial)
        if math.isfinite(lag):
            lag_s["body"], source["body"], detail["body"] = lag, "markers", f"{frames} frames"
        else:
            from_readback("body")
    if moving["retract"] and not from_readback("retract"):
        body = lag_s.get("body", math.nan)
        lag, frames = track.foot_marker_lag(trial, body if math.isfinite(body) else 0.0, up_axis)
        if math.isfinite(lag):
            lag_s["retract"], source["retract"] = lag, "feet"
            detail["retract"] = f"{frames} foot samples"
    scale, scaled_by = math.nan, ""
    for kind in ("retract", "body"):  # measured from the markers
        if source.get(kind) in ("feet", "markers") and model[kind] > 1e-3:
            scale, scaled_by = lag_s[kind] / model[kind], KIND_NAMES[kind]
            break
    for kind in KINDS:
        if kind in source or from_readback(kind):
            continue
        if not math.isfinite(model[kind]):
            lag_s[kind], source[kind] = math.nan, "unknown"
        elif math.isfinite(scale):
            lag_s[kind], source[kind] = model[kind] * scale, "scaled"
            detail[kind] = f"× {scale:.2f}, the {scaled_by} joints' measured lag over their model's"
        else:
            lag_s[kind], source[kind] = model[kind], "model"
    return ServoLag(lag_s, source, detail, model)


def measured_joints(trial: Trial) -> tuple[Joints | None, str]:
    """The readback angles of `/state`, or None and why they cannot serve."""
    state = trial.state
    if len(state) == 0:
        return None, "the trial has no /state readback"
    jm = trial.jointmap
    gait = trial.gait_mask
    start, end = float(trial.t_cmd_s[gait][0]), float(trial.t_cmd_s[gait][-1])
    times, angles = [], []
    for k, servo in enumerate(jm.servo_ids.tolist()):
        rows = np.flatnonzero(state.ids == servo)
        if rows.size < 2:
            return None, f"servo {servo} has no readback"
        # Times per servo (s from the gait start): no (R,) float copy of all the readings.
        t = (state.t_ns[rows] - trial.t0_ns) / 1e9
        order = np.argsort(t, kind="stable")
        t = t[order]
        inside = t[(t >= start) & (t <= end)]
        edges = np.concatenate(([start], inside, [end]))
        gap = float(np.diff(edges).max()) if t[0] <= start + MAX_READBACK_GAP_S else math.inf
        if gap > MAX_READBACK_GAP_S or t[-1] < end - MAX_READBACK_GAP_S:
            return None, (
                f"the readback of servo {servo} has gaps of up to {gap * 1000:.0f} ms during the "
                f"gait (more than {MAX_READBACK_GAP_S * 1000:.0f} ms)"
            )
        angle = jm.servo_from_ticks(k, state.ticks[rows][order])
        times.append(t)
        angles.append(angle)
    return Joints("measured", tuple(times), tuple(angles), "every servo read back"), ""


def choose_joints(trial: Trial, source: str = "auto") -> Joints:
    """The joints the analysis uses: `source` "commanded", "measured" (ValueError if the trial
    has no usable readback) or "auto" (measured when usable, else commanded). Commanded angles
    come shifted by `command_lag`."""
    if source not in SOURCES:
        raise ValueError(f"joint source must be one of {SOURCES}, got {source!r}")
    if source == "commanded":
        return commanded_joints(trial, "chosen", command_lag(trial))
    measured, why = measured_joints(trial)
    if measured is not None:
        return measured
    if source == "measured":
        raise ValueError(f"cannot use the measured joint angles: {why}")
    return commanded_joints(trial, why, command_lag(trial))


def lift_contacts(
    joints: Joints, trial: Trial, t_query: np.ndarray, threshold_rad: float
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right foot contacts (Q, n) int8 from the lift angles at `t_query` (s)."""
    lift = joints.at(t_query, trial.jointmap.lift_index)
    return (lift >= -threshold_rad).astype(np.int8), (lift <= threshold_rad).astype(np.int8)


@dataclass(frozen=True)
class Tracking:
    """How the measured joints follow the commands: RMS error (rad) per kind over the gait, and
    the delay (s) that best aligns the measured angles with the commanded ones: `lag_s` over
    every joint that moves (each weighted by its commanded variance), and per kind; NaN where
    nothing moves (a leg gait's body joints; audit22 M2: it read 0.0)."""

    body_rms_rad: float
    lift_rms_rad: float
    retract_rms_rad: float
    lag_s: float
    body_lag_s: float = math.nan
    lift_lag_s: float = math.nan
    retract_lag_s: float = math.nan

    def to_dict(self) -> dict[str, float]:
        """Plain-JSON view in degrees and milliseconds (NaN: nothing moves; the report's
        `json_safe` writes it as null)."""
        return {
            "body_rms_deg": math.degrees(self.body_rms_rad),
            "lift_rms_deg": math.degrees(self.lift_rms_rad),
            "retract_rms_deg": math.degrees(self.retract_rms_rad),
            "lag_ms": 1000.0 * self.lag_s,
            "body_lag_ms": 1000.0 * self.body_lag_s,
            "lift_lag_ms": 1000.0 * self.lift_lag_s,
            "retract_lag_ms": 1000.0 * self.retract_lag_s,
        }


def tracking(trial: Trial, measured: Joints) -> Tracking:
    """Commanded vs measured angles over the gait (see `Tracking`)."""
    jm = trial.jointmap
    rows = np.flatnonzero(trial.gait_mask)
    rows = rows[:: max(1, rows.size // TRACKING_SAMPLES)]
    t = trial.t_cmd_s[rows]
    commanded = trial.cmd.goal_rad[rows]
    got = measured.at(t)
    err = got - commanded

    def rms(index: np.ndarray) -> float:
        return float(np.sqrt(np.mean(err[:, index] ** 2))) if index.size else math.nan

    lags = lag_grid()
    cost = {kind: np.zeros(lags.size) for kind in KINDS}
    moving = dict.fromkeys(KINDS, False)
    if t.size > 10:
        for kind in KINDS:
            for k in kind_index(trial, kind).tolist():
                spread = float(np.ptp(commanded[:, k]))
                if spread <= MOVING_RAD:
                    continue
                shifted = _shifted(t, lags, trial.t_cmd_s, trial.cmd.goal_rad[:, k])
                # Each joint weighs alike: a lift's 40° steps would drown a 15° retraction.
                scale = float(np.var(commanded[:, k]))
                cost[kind] += ((got[:, k][None, :] - shifted) ** 2).mean(axis=1) / scale
                moving[kind] = True

    def lag_of(kinds: tuple[str, ...]) -> float:
        if not any(moving[k] for k in kinds):
            return math.nan
        return best_lag(lags, sum((cost[k] for k in kinds), np.zeros(lags.size)))

    return Tracking(
        rms(jm.body_index),
        rms(jm.lift_index),
        rms(jm.retract_index),
        lag_of(KINDS),
        lag_of(("body",)),
        lag_of(("lift",)),
        lag_of(("retract",)),
    )
