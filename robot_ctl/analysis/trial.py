"""Loading a trial file into numpy arrays: commands, mocap markers, gait, robot and metadata.

`load_trial(path)` reads a finished (or recovered) trial written by `robot_ctl.record`: the
`trial` metadata (gait and its parameters, robot, gait frequency, surface and μ), the robot YAML
attachment (the robot config of the run; `robot=` overrides, the shipped `robot_n<n>.yaml` is
the last resort), `/cmd` (commanded joint angles, phase, contacts) and `/mocap` (one labeled
marker per module, mapped to modules by `robot_ctl.analysis.markers`).

Time base: `t0_ns`, the log time of the first `/cmd` in gait mode (phase τ_b = 0), is time zero;
`t_cmd_s` and `t_mocap_s` are seconds from it on the controller's monotonic clock (mocap frames at
mid-exposure, as `robot_ctl.mocap` aligns them).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from robot_ctl.analysis.decode import (
    GAIT_MODE,
    CmdArrays,
    MocapFrames,
    MocapTimes,
    StateReadings,
)
from robot_ctl.analysis.markers import (
    DenseMarkers,
    MarkerMap,
    dense_markers,
    resolve_marker_map,
)
from robot_ctl.analysis.memory import release_free_memory
from robot_ctl.analysis.stream import BATCH_MESSAGES, decode_topics
from robot_ctl.config import RobotConfig, default_robot_path, load_robot
from robot_ctl.config.robot import mass_below_servos
from robot_ctl.control.jointmap import JointMap
from robot_ctl.errors import ConfigError, DataError, UsageError
from robot_ctl.gait import GaitParams, parse_gait
from robot_ctl.gait.params import same_phase
from robot_ctl.mocap.packets import SIMULATED_APP_NAME
from robot_ctl.record.reader import open_trial
from robot_ctl.record.recover import recording_was_complete, recovery_losses, source_end_intact
from robot_ctl.record.writer import (
    FIRMWARE_ATTACHMENT,
    RECOVERY_METADATA,
    TELEMETRY_INFO_ATTACHMENT,
    TRIAL_ABORT_METADATA,
    TRIAL_END_METADATA,
    TRIAL_METADATA,
)

_STRING_KEYS = (
    *("gait", "robot", "surface", "host", "bus", "software_version", "direction"),
    "robot_attachment",
)


@dataclass
class Trial:
    """One trial as arrays (see the module docstring for the time base).

    cmd / state: the decoded topics (`robot_ctl.analysis.decode`); mocap: the mocap frames'
    times, whose markers are `markers`: module (and foot) marker positions per mocap frame, NaN
    where missing, metres in Motive's frame. gait:
    the gait that ran; robot: its robot config; jointmap: the servo order of `cmd.goal_rad`.
    notes: what loading had to assume or leave out, for the report. gait_override: the warning
    when a given gait replaced the one the trial recorded (None otherwise). mocap_simulated:
    the mocap came from robotctl's simulated OptiTrack (its server info says so).
    """

    path: Path
    metadata: dict[str, Any]
    trial_end: dict[str, Any] | None
    recovery: dict[str, Any] | None
    robot: RobotConfig
    robot_source: str
    gait: GaitParams
    freq_hz: float
    cmd: CmdArrays
    mocap: MocapTimes
    state: StateReadings
    markers: DenseMarkers
    marker_map: MarkerMap
    jointmap: JointMap
    t0_ns: int
    events: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    gait_override: str | None = None
    mocap_simulated: bool = False

    @property
    def name(self) -> str:
        """The trial's file name without `.mcap`."""
        return self.path.name.removesuffix(".mcap")

    @property
    def n_modules(self) -> int:
        """Number of modules n."""
        return self.robot.n_modules

    @property
    def body_length_m(self) -> float:
        """Body length BL (m): n module pitches."""
        return self.robot.body_length_m

    @cached_property
    def t_cmd_s(self) -> np.ndarray:
        """(K,) command times, s from the gait start."""
        return (self.cmd.t_ns - self.t0_ns) / 1e9

    @cached_property
    def t_mocap_s(self) -> np.ndarray:
        """(F,) mocap mid-exposure times, s from the gait start."""
        return (self.mocap.t_ns - self.t0_ns) / 1e9

    @cached_property
    def gait_mask(self) -> np.ndarray:
        """(K,) True for commands in gait mode (not the ramps)."""
        return self.cmd.mode == GAIT_MODE

    @property
    def surface(self) -> str | None:
        """Surface label of the recording, if given."""
        value = self.metadata.get("surface")
        return None if value is None else str(value)

    @property
    def mu(self) -> float | None:
        """Friction coefficient of the recording, if given."""
        value = self.metadata.get("mu")
        return float(value) if isinstance(value, int | float) else None

    @property
    def recovered(self) -> bool:
        """True when the file was rebuilt by `robotctl recover` (the recording was killed)."""
        return self.recovery is not None

    @property
    def cut_by_crash(self) -> bool:
        """True when the file was rebuilt from a cut recording, so its end is where the crash
        cut it; False for a finished file, or one `robotctl recover` copied from a complete
        file."""
        return self.recovery is not None and not source_end_intact(self.recovery)


def _decode_metadata(values: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, text in values.items():
        if key in _STRING_KEYS:
            out[key] = text
            continue
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


def _arrival_timed_note(arrival: int, frames: int) -> str | None:
    """A note when `arrival` of the `frames` `/mocap` frames were timed by their arrival
    (`time_method` "receive": the ingest had no server-clock mapping for them), or None."""
    if not arrival:
        return None
    return (
        f"{arrival} of {frames} mocap frames are timed by their arrival, not their exposure "
        "(no server-clock mapping for them): their times are late by the network and Motive's "
        "latency, more if they were sent late, and cycle cuts near them may be off"
    )


def load_trial(
    path: Path | str,
    *,
    robot: Path | str | RobotConfig | None = None,
    gait: str | GaitParams | None = None,
    markers: MarkerMap | str | None = None,
    batch_messages: int | None = BATCH_MESSAGES,
) -> Trial:
    """Read a trial file into a `Trial` (numpy arrays; see the module docstring).

    `robot`: a robot YAML (or config) to use instead of the one attached to the trial. `gait`:
    the gait, when the trial metadata lacks it. `markers`: the marker map (see
    `robot_ctl.analysis.markers`). Raises DataError (message and fix) for a file that is not a
    readable trial: missing, not MCAP, unfinished (fix: `robotctl recover`), no `/cmd` in gait
    mode, `/cmd` servo ids that do not match the robot, no mocap markers.

    `batch_messages`: messages of a topic decoded at a time while the file is read, which bounds
    the memory (`robot_ctl.analysis.stream`); None decodes each topic at once from all its
    payloads (the same arrays, for comparison).
    """
    path = Path(path)
    notes: list[str] = []
    with open_trial(path) as reader:
        meta_records = reader.metadata()
        attachments = reader.attachments()
        counts = reader.topics()
        topics = decode_topics(reader, batch_messages)
    release_free_memory()  # the joined batches' heap pages
    metadata = _decode_metadata(meta_records.get(TRIAL_METADATA, {}))
    trial_end = meta_records.get(TRIAL_END_METADATA)
    recovery = meta_records.get(RECOVERY_METADATA)
    abort = meta_records.get(TRIAL_ABORT_METADATA)
    if abort is not None:
        notes.append(f"the trial did not end normally: {abort.get('reason', '?')}")
    if recovery is not None and recording_was_complete(recovery):
        notes.append("file copied by robotctl recover from a complete file: nothing was lost")
    elif recovery is not None:
        notes.append(
            f"file rebuilt by robotctl recover ({recovery_losses(recovery)}; stop reason: "
            f"{recovery.get('stop_reason', '?')})"
        )
    cmd, state, mocap = topics.cmd, topics.state, topics.mocap
    for label, decoded in (("/cmd", cmd), ("/mocap", mocap), ("/state", state)):
        if decoded.bad:
            reason = getattr(decoded, "bad_reason", "")
            why = f" ({reason})" if reason else ""
            notes.append(f"{decoded.bad} undecodable {label} messages left out{why}")
        if decoded.decoder != "fast" and len(decoded):
            notes.append(f"{label} decoded message by message (payloads not in compact form)")
    arrival_note = _arrival_timed_note(topics.arrival_timed, topics.messages["/mocap"])
    if arrival_note:
        notes.append(arrival_note)
    if len(cmd) == 0:
        raise _no_commands(path, counts, topics.messages, cmd)
    gait_rows = np.flatnonzero(cmd.mode == GAIT_MODE)
    if gait_rows.size == 0:
        raise DataError(
            f"{path} has no /cmd message in gait mode: the trial stopped during the ramp-in",
            "record a trial that runs at least one gait cycle",
        )
    steps = np.diff(cmd.phase[gait_rows])
    if (steps < -1e-9).any():
        tick = int(cmd.tick[gait_rows[1:][steps < -1e-9][0]])
        raise DataError(
            f"{path}: the commanded gait phase goes backwards at tick {tick}",
            "the file mixes two runs or is corrupt; analyse one run per file",
        )
    robot_config, robot_source = _robot(path, robot, attachments, metadata, cmd, notes)
    jointmap = JointMap(robot_config)
    cmd = _in_servo_order(path, cmd, jointmap, robot, metadata.get("robot_attachment"))
    gait_params, gait_override = _chosen_gait(path, gait, metadata, robot_config.n_modules)
    if gait_override:
        notes.append(gait_override)
    freq = _frequency(cmd, gait_rows, metadata, notes)
    _check_mocap(path, counts, mocap)
    try:
        marker_map = resolve_marker_map(
            mocap, robot_config.n_modules, meta_records.get(TRIAL_METADATA, {}), markers
        )
    except DataError as err:
        raise DataError(f"{path}: {err.message}", err.fix) from None
    dense = dense_markers(mocap, marker_map)
    events = topics.events
    mocap_times = mocap.times()
    del topics, mocap  # the flat markers (33 B each): `dense` holds them now
    release_free_memory()
    if dense.occluded:
        notes.append(
            f"{dense.occluded} marker samples flagged occluded by Motive treated as missing"
        )
    if dense.duplicates:
        notes.append(f"{dense.duplicates} duplicate marker ids within a frame (last one kept)")
    return Trial(
        path=path,
        metadata=metadata,
        trial_end=trial_end,
        recovery=recovery,
        robot=robot_config,
        robot_source=robot_source,
        gait=gait_params,
        freq_hz=freq,
        cmd=cmd,
        mocap=mocap_times,
        state=state,
        markers=dense,
        marker_map=marker_map,
        jointmap=jointmap,
        t0_ns=int(cmd.t_ns[gait_rows[0]]),
        events=events,
        notes=notes,
        gait_override=gait_override,
        mocap_simulated=meta_records.get("natnet_server", {}).get("app_name") == SIMULATED_APP_NAME,
    )


def _no_commands(
    path: Path, counts: dict[str, int], read: dict[str, int], cmd: CmdArrays
) -> DataError:
    """The DataError for a trial without one decodable `/cmd` message, saying which case
    (`counts`: messages per topic in the summary; `read`: messages read per topic)."""
    fix = "analyse a trial recorded with `robotctl run --record DIR`"
    if not read["/cmd"]:
        if not any(counts.values()) and not any(read.values()):
            return DataError(
                f"{path} holds no messages at all: the recording stopped before its first command",
                "record the trial again (`robotctl run --record DIR`)",
            )
        return DataError(
            f"{path} has no /cmd messages: nothing says what the robot was commanded "
            "(not a trial recorded by `robotctl run`?)",
            fix,
        )
    return DataError(
        f"{path}: none of its {cmd.bad} /cmd messages is a robotctl command message "
        f"({cmd.bad_reason}); the file was not written by `robotctl run` or is corrupt",
        fix,
    )


def _check_mocap(path: Path, counts: dict[str, int], mocap: MocapFrames) -> None:
    """DataError when the trial has no mocap to measure the motion from, saying which case."""
    if "/mocap" not in counts:
        raise DataError(
            f"{path} has no /mocap topic: the trial was recorded without motion capture, so "
            "there is no body motion to measure",
            "record with the mocap on: `robotctl run --mocap HOST --record DIR` "
            "(the simulator records its simulated OptiTrack)",
        )
    if len(mocap) == 0 and mocap.bad:
        raise DataError(
            f"{path}: none of its {mocap.bad} /mocap messages could be decoded: the file was "
            "not written by `robotctl run` or is corrupt",
            "analyse a trial recorded with `robotctl run --record DIR`",
        )
    if len(mocap) == 0:
        raise DataError(
            f"{path}: its /mocap topic holds no frames: no mocap frame arrived during the "
            "recording",
            "check that Motive streams to this host (robotctl mocap) and record again",
        )
    if mocap.ids.size == 0:
        raise DataError(
            f"{path}: none of its {len(mocap)} mocap frames carries a labeled marker",
            "check that Motive streamed labeled markers (one per module) during the recording",
        )


def _robot(
    path: Path,
    given: Path | str | RobotConfig | None,
    attachments: list[Any],
    metadata: dict[str, Any],
    cmd: CmdArrays,
    notes: list[str],
) -> tuple[RobotConfig, str]:
    if isinstance(given, RobotConfig):
        return given, f"given ({given.source})"
    if given is not None:
        try:
            return load_robot(given), f"--robot {given}"
        except ConfigError as err:
            raise ConfigError(f"--robot {given}: {err.message}", err.fix) from None
    named = metadata.get("robot_attachment")
    if isinstance(named, str):  # the run names it (whatever the user's file was called)
        candidates = [a for a in attachments if a.name == named]
    else:  # older trials: any attachment but the firmware, telemetry info and sim world files
        others = {FIRMWARE_ATTACHMENT, TELEMETRY_INFO_ATTACHMENT}
        world = metadata.get("sim_world")
        if isinstance(world, dict) and isinstance(world.get("attachments"), dict):
            others |= {str(v) for v in world["attachments"].values()}
        candidates = [a for a in attachments if a.name not in others]
    for attachment in candidates:
        name = attachment.name
        with tempfile.TemporaryDirectory(prefix="robotctl-analyze-") as tmp:
            file = Path(tmp) / (Path(name).name or "robot.yaml")
            file.write_bytes(attachment.data)
            try:
                config = load_robot(file, check_mass=False)  # as it was recorded
            except ConfigError as err:
                if isinstance(named, str) or name.lower().endswith((".yaml", ".yml")):
                    raise DataError(
                        f"{path}: the attached robot config {name} is invalid: {err.message}",
                        "pass the robot YAML of the run with --robot FILE",
                    ) from None
                continue  # an attachment of another kind
        light = mass_below_servos(config)
        if light is not None:
            notes.append(
                f"the recorded robot config {name} gives mass_kg {config.geometry.mass_kg:g}, "
                f"{light}: taken as it is (the model's step and slip do not depend on the "
                "mass; run and config check now refuse it)"
            )
        return config, f"attachment {name}"
    n = metadata.get("n_modules")
    if not isinstance(n, int):
        n = cmd.contact_l.shape[1] if cmd.contact_l.size else None
    if not isinstance(n, int) or n < 1:
        raise DataError(
            f"{path} names no robot: no robot YAML attached and no n_modules in its metadata",
            "pass the robot YAML of the run with --robot FILE",
        )
    try:
        config = load_robot(default_robot_path(n))
    except (ConfigError, ValueError) as err:
        raise DataError(
            f"{path} has no robot YAML attached and no shipped robot for n = {n}: {err}",
            "pass the robot YAML of the run with --robot FILE",
        ) from None
    notes.append(f"no robot YAML in the trial: used the shipped {config.source.name}")
    return config, f"shipped {config.source.name}"


def _in_servo_order(
    path: Path,
    cmd: CmdArrays,
    jointmap: JointMap,
    given: str | Path | RobotConfig | None,
    recorded: object,
) -> CmdArrays:
    """`cmd` with goal_rad columns in the joint map's servo order; if the ids differ, DataError
    or, for a robot the caller gave (`given`; `recorded`: the name of the robot YAML the trial
    holds, if any), UsageError."""
    expected = tuple(int(i) for i in jointmap.servo_ids)
    if cmd.ids == expected:
        return cmd
    if sorted(cmd.ids) != sorted(expected):
        what = (
            f"{path}: /cmd drives servos {list(cmd.ids)} but robot {jointmap.robot.name!r} has "
            f"{list(expected)}"
        )
        if given is not None and isinstance(recorded, str):
            source = given.source if isinstance(given, RobotConfig) else given
            raise UsageError(
                f"--robot {source}: {what}",
                f"drop --robot: the trial holds the robot YAML of its run ({recorded})",
            )
        raise DataError(what, "pass the robot YAML of the run with --robot FILE")
    column = {servo: k for k, servo in enumerate(cmd.ids)}
    order = [column[servo] for servo in expected]
    return CmdArrays(
        cmd.t_ns,
        cmd.mode,
        cmd.phase,
        cmd.tick,
        cmd.goal_rad[:, order],
        expected,
        cmd.contact_l,
        cmd.contact_r,
        cmd.bad,
        cmd.decoder,
    )


def _chosen_gait(
    path: Path, given: str | GaitParams | None, metadata: dict[str, Any], n: int
) -> tuple[GaitParams, str | None]:
    """The gait to analyse with and, when a given gait differs from the one the trial recorded,
    the warning that says so (the given one is used: e.g. for a trial whose metadata is wrong,
    or to compare with another gait's model)."""
    if given is None:
        return _gait(path, None, metadata, n), None
    chosen = _gait(path, given, metadata, n)
    try:
        recorded = _gait(path, None, metadata, n)
    except DataError:
        return chosen, None  # the trial lacks a gait: what --gait is for
    if _same_gait(chosen, recorded, n):
        return chosen, None
    return chosen, (
        f"--gait {chosen.name} overrides the gait {recorded.name} recorded in the trial: the "
        f"model prediction is for {chosen.name}, not for the gait the metadata names"
    )


def _same_gait(a: GaitParams, b: GaitParams, n: int) -> bool:
    """True when two gaits prescribe the same motion for n modules (names may differ)."""
    return (
        math.isclose(a.body_amp, b.body_amp, abs_tol=1e-9)
        and math.isclose(a.leg_amp, b.leg_amp, abs_tol=1e-9)
        and math.isclose(a.xi, b.xi, abs_tol=1e-9)
        and math.isclose(a.duty, b.duty, abs_tol=1e-9)
        and a.direction == b.direction
        and same_phase(a.contact_lag(n), b.contact_lag(n))
    )


def _gait(
    path: Path, given: str | GaitParams | None, metadata: dict[str, Any], n: int
) -> GaitParams:
    if isinstance(given, GaitParams):
        return given
    if isinstance(given, str):
        return parse_gait(given)
    name = metadata.get("gait")
    body, leg = metadata.get("body_amp_rad"), metadata.get("leg_amp_rad")
    if isinstance(name, str) and isinstance(body, int | float) and isinstance(leg, int | float):
        lag = metadata.get("contact_lag_rad")
        try:
            gait = GaitParams(
                name=name,
                body_amp=float(body),
                leg_amp=float(leg),
                xi=float(metadata.get("xi", 1.0)),
                duty=float(metadata.get("duty", 0.5)),
                direction=str(metadata.get("direction", "retrograde")),
            )
            # The recorded lag is the one used; the paper's default stays implicit, as given.
            if isinstance(lag, int | float) and not same_phase(float(lag), gait.contact_lag(n)):
                gait = dataclasses.replace(gait, phase_lag=float(lag))
            return gait
        except ValueError as err:
            raise DataError(
                f"{path}: the gait in the trial metadata is invalid: {err}",
                "pass the gait that ran with --gait NAME",
            ) from None
    if isinstance(name, str):
        try:
            return parse_gait(name)
        except UsageError:
            pass
    raise DataError(
        f"{path}: the trial metadata does not say which gait ran",
        "pass the gait that ran with --gait NAME (e.g. body60)",
    )


def _frequency(
    cmd: CmdArrays, gait_rows: np.ndarray, metadata: dict[str, Any], notes: list[str]
) -> float:
    """Gait frequency (Hz): the slope of the commanded phase; the metadata's when too short."""
    t = cmd.t_ns[gait_rows] / 1e9
    phase = cmd.phase[gait_rows]
    given = metadata.get("freq_hz")
    measured = math.nan
    if t.size >= 2 and t[-1] > t[0]:
        measured = float(np.polyfit(t - t[0], phase, 1)[0] / (2 * math.pi))
    if isinstance(given, int | float) and given > 0:
        if math.isfinite(measured) and abs(measured - given) > 0.02 * given:
            notes.append(
                f"the commanded phase advances at {measured:.4f} Hz, not the {given:g} Hz of the "
                "metadata: the measured rate is used"
            )
            return measured
        return float(given)
    if not math.isfinite(measured) or measured <= 0:
        raise DataError(
            "cannot tell the gait frequency: no freq_hz in the metadata and too few commands",
            "record a trial that runs at least one gait cycle",
        )
    return measured
