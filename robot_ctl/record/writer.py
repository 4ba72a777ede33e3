"""MCAP trial writer: one file per trial, fed through a bounded queue by a writer thread.

`TrialRecorder.log()` never blocks the control loop: it appends to a bounded queue and returns
False (counting a drop) when the queue is full. One writer thread owns the `mcap` Writer: it writes
messages into lz4-compressed chunks and closes a chunk (`Writer.flush()` plus fsync) at least every
`flush_interval_s`, so a SIGKILL or power loss loses at most about that much
(`robotctl recover` rebuilds the file).

Time base: MCAP `log_time` and `publish_time` are both the message's `t_ns`, the controller's
`time.monotonic_ns()` (mocap frames: mid-exposure on that clock). The metadata record `trial`
holds the pair `start_mono_ns` / `start_wall_ns` taken together at start, to map to wall time;
every payload also carries its own `wall_ns`.

File layout: header, metadata `trial`, attachments (robot/firmware YAML), chunks of messages
(schemas and channels inside the first chunk), metadata `trial_end` (written, dropped, stop
time), summary and footer.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import re
import socket
import threading
import time
from collections import deque
from collections.abc import Mapping
from contextlib import suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from robot_ctl import __version__, messages
from robot_ctl.errors import DataError
from robot_ctl.record.foxglove import POINT_CLOUD_SCHEMA, foxglove_markers_payload
from robot_ctl.record.recording_lock import hold_while_recording

log = logging.getLogger(__name__)

TRIAL_METADATA = "trial"
FIRMWARE_ATTACHMENT = "ax12a.yaml"  # the firmware settings a run provisioned with
TELEMETRY_INFO_ATTACHMENT = "telemetry_info.json"
"""Attachment holding the live run's `robotctl/<robot>/info` answer, which replay gives back."""
TRIAL_END_METADATA = "trial_end"
RECOVERY_METADATA = "recovery"
TRIAL_ABORT_METADATA = "trial_abort"  # the trial ended without its stop event (sidecar)
PROFILE = ""  # no MCAP profile: plain JSON channels
LIBRARY = f"robotctl/{__version__}"

RAW_MOCAP_KIND = "mocap/raw"
MARKERS_KIND = "markers"
RAW_MOCAP_SCHEMA_NAME = f"robotctl.mocap_raw/{messages.SCHEMA_VERSION}"

RAW_MOCAP_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "robotctl.mocap_raw",
    "description": "One NatNet UDP datagram as received, to re-parse later.",
    "type": "object",
    "properties": {
        "schema": {"type": "string"},
        "t_ns": {"type": "integer", "description": "receive time, controller monotonic ns"},
        "wall_ns": {"type": "integer"},
        "source": {
            "type": "object",
            "properties": {"host": {"type": "string"}, "port": {"type": "integer"}},
        },
        "size": {"type": "integer", "description": "datagram length in bytes"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
    "required": ["schema", "t_ns", "wall_ns", "source", "size", "data"],
}


@dataclass(frozen=True)
class TopicSpec:
    """One channel of a trial file: the `kind` callers log under, its topic and JSON Schema."""

    kind: str
    topic: str
    schema_name: str
    schema: Mapping[str, Any]


def _topic_specs() -> tuple[TopicSpec, ...]:
    specs = [
        TopicSpec(kind, f"/{kind}", str(messages.SCHEMAS[kind]["title"]), messages.SCHEMAS[kind])
        for kind in messages.KINDS
    ]
    specs.append(TopicSpec(RAW_MOCAP_KIND, "/mocap/raw", "robotctl.mocap_raw", RAW_MOCAP_SCHEMA))
    specs.append(
        TopicSpec(MARKERS_KIND, "/markers", str(POINT_CLOUD_SCHEMA["title"]), POINT_CLOUD_SCHEMA)
    )
    return tuple(specs)


TOPICS: tuple[TopicSpec, ...] = _topic_specs()
KIND_BY_TOPIC: dict[str, str] = {spec.topic: spec.kind for spec in TOPICS}
RECORDER_KINDS: tuple[str, ...] = tuple(spec.kind for spec in TOPICS)

_SAFE_NAME = re.compile(r"[^A-Za-z0-9._+-]+")


MAX_GAIT_NAME_CHARS = 80  # of the gait name in a trial's file name


def default_trial_path(
    directory: Path, gait_name: str, n_modules: int, when: datetime | None = None
) -> Path:
    """`<directory>/<UTC %Y%m%dT%H%M%SZ>_<gait>_n<modules>.mcap`, never an existing file.

    `when` defaults to now (naive datetimes are taken as UTC). Characters of the gait name other
    than letters, digits and `._+-` become `-`, and it is cut to MAX_GAIT_NAME_CHARS. When the
    name is taken, `_2`, `_3`, ... is added before `.mcap`; `TrialRecorder` still refuses to
    overwrite if the file appears meanwhile.
    """
    moment = when or datetime.now(UTC)
    if moment.tzinfo is not None:
        moment = moment.astimezone(UTC)
    # File names have a 255-byte limit; a gait file's long `name:` is cut to keep clear of it.
    gait = _SAFE_NAME.sub("-", gait_name).strip("-")[:MAX_GAIT_NAME_CHARS].strip("-") or "gait"
    stem = f"{moment:%Y%m%dT%H%M%SZ}_{gait}_n{int(n_modules)}"
    return free_trial_name(Path(directory) / f"{stem}.mcap")


def free_trial_name(path: Path) -> Path:
    """`path` when no file has it, else the first name with `_2`, `_3`, ... before `.mcap`
    that no file has (a dangling symlink counts: the exclusive create would refuse it)."""
    candidate, suffix = path, 2
    while os.path.lexists(candidate):
        candidate = path.with_name(f"{path.stem}_{suffix}.mcap")
        suffix += 1
    return candidate


def encode_raw_mocap(
    datagram: bytes, receive_ns: int, source: tuple[str, int], wall_ns: int | None = None
) -> bytes:
    """The `/mocap/raw` payload: the datagram base64-encoded, its receive time and source.

    `receive_ns` is the controller's monotonic ns at reception; `wall_ns` defaults to now.
    """
    host, port = source[0], int(source[1])
    data = base64.b64encode(datagram).decode("ascii")
    wall = time.time_ns() if wall_ns is None else int(wall_ns)
    return (
        f'{{"schema":"{RAW_MOCAP_SCHEMA_NAME}","t_ns":{int(receive_ns)},"wall_ns":{wall},'
        f'"source":{{"host":{json.dumps(str(host))},"port":{port}}},'
        f'"size":{len(datagram)},"data":"{data}"}}'
    ).encode()


def decode_raw_mocap(payload: bytes) -> tuple[bytes, int, tuple[str, int]]:
    """Datagram bytes, receive time (monotonic ns) and (host, port) of a `/mocap/raw` payload."""
    message = json.loads(payload)
    source = message["source"]
    return base64.b64decode(message["data"]), int(message["t_ns"]), (source["host"], source["port"])


def metadata_strings(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is string → string: strings stay, None is left out, the rest becomes JSON."""
    out: dict[str, str] = {}
    for key, value in values.items():
        if value is None:
            continue
        out[str(key)] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return out


def _media_type(name: str) -> str:
    suffix = Path(name).suffix.lower()
    return {
        ".yaml": "application/yaml",
        ".yml": "application/yaml",
        ".json": "application/json",
        ".json5": "application/json5",
        ".txt": "text/plain",
    }.get(suffix, "application/octet-stream")


# Control items share the message queue (so they are ordered with messages) but bypass its bound.
_METADATA = -1
_ATTACHMENT = -2


class TrialRecorder:
    """Writes one trial to an MCAP file from a writer thread behind a bounded, non-blocking queue.

    Usage: `rec = TrialRecorder(path, metadata, attachments)`, `rec.start()`, then from any thread
    `rec.log(kind, payload, t_ns)`, and `rec.close()` on every stop path (also a context manager,
    which starts on entry). `kind` is one of `RECORDER_KINDS`: the `messages.KINDS`, `"mocap/raw"`
    and `"markers"` (`foxglove.PointCloud`). No atexit hook: a process that exits without close()
    leaves a file that `robotctl recover` repairs.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any],
        attachments: Mapping[str, bytes] | None = None,
        queue_size: int = 65536,
        flush_interval_s: float = 0.5,
        *,
        chunk_size: int = 1 << 20,
        fsync: bool = True,
    ) -> None:
        if queue_size < 1:
            raise ValueError(f"queue_size must be ≥ 1, got {queue_size}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._metadata = dict(metadata)
        self._attachments = dict(attachments or {})
        self._queue_size = int(queue_size)
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._chunk_size = int(chunk_size)
        self._fsync = fsync
        self._queue: deque[tuple[int, Any, int]] = deque()
        self._channel_of = {spec.kind: index + 1 for index, spec in enumerate(TOPICS)}
        self._dropped = dict.fromkeys(RECORDER_KINDS, 0)
        # Producers only (reentrant: a signal handler may log while its thread holds it); the
        # writer thread never takes it, so close() from a handler cannot deadlock.
        self._drop_lock = threading.RLock()
        self._dropped_at_close = dict.fromkeys(RECORDER_KINDS, 0)  # owned by the writer thread
        self._written = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._accepting = True
        self._started = False
        self._thread: threading.Thread | None = None
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._start_mono_ns = 0
        self._start_wall_ns = 0
        self.error: BaseException | None = None

    # -- producer side (any thread, never blocks) ------------------------------------------

    def log(self, kind: str, payload: bytes, t_ns: int) -> bool:
        """Queue one encoded message (`t_ns`: controller monotonic ns) for `/<kind>`.

        Never blocks. Returns False and counts a drop in `dropped[kind]` when the queue is full,
        the recorder is closed or its writer failed. Raises ValueError for an unknown kind, a
        payload that is not bytes or a time outside uint64 (programming errors, caught in tests).
        """
        channel = self._channel_of.get(kind)
        if channel is None:
            raise ValueError(f"unknown recorder kind {kind!r}; expected one of {RECORDER_KINDS}")
        if type(payload) is not bytes:
            raise ValueError(f"payload for {kind!r} must be bytes, got {type(payload).__name__}")
        if not 0 <= t_ns < 1 << 64:
            raise ValueError(f"t_ns must be a uint64 nanosecond time, got {t_ns!r}")
        if not self._accepting or len(self._queue) >= self._queue_size:
            self._count_drop(kind)
            return False
        self._queue.append((channel, payload, t_ns))
        return True

    def log_raw_mocap(self, datagram: bytes, receive_ns: int, source: tuple[str, int]) -> bool:
        """Queue a NatNet datagram for `/mocap/raw` (base64, receive time in monotonic ns, source).

        Never blocks; False when dropped (see `log`).
        """
        return self.log(RAW_MOCAP_KIND, encode_raw_mocap(datagram, receive_ns, source), receive_ns)

    def log_mocap(self, payload: bytes, message: Mapping[str, Any], t_ns: int) -> bool:
        """Queue a `/mocap` frame and its `/markers` point cloud built from `message` (its dict).

        Returns False if the `/mocap` message itself was dropped.
        """
        accepted = self.log("mocap", payload, t_ns)
        # The cloud's header stamp is the frame's time (it was 0: the dict has no t_ns).
        self.log(MARKERS_KIND, foxglove_markers_payload({**message, "t_ns": t_ns}), t_ns)
        return accepted

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Queue an extra metadata record (e.g. `natnet` server info known after start).

        Values that are not strings are stored as JSON. Never dropped, never blocks.
        """
        if self._accepting:
            self._queue.append((_METADATA, (name, metadata_strings(values)), 0))
            self._wake.set()

    def add_attachment(self, name: str, data: bytes) -> None:
        """Queue an extra attachment (media type from the name's extension). Never blocks."""
        if self._accepting:
            self._queue.append((_ATTACHMENT, (name, bytes(data)), 0))
            self._wake.set()

    @property
    def dropped(self) -> dict[str, int]:
        """Messages refused per kind (queue full, closed, or writer failed), zeros included."""
        late = self._dropped_at_close
        return {kind: count + late[kind] for kind, count in self._dropped.items()}

    @property
    def written(self) -> int:
        """Messages handed to the MCAP writer so far (in the file after the next flush)."""
        return self._written

    @property
    def queued(self) -> int:
        """Items waiting in the queue now."""
        return len(self._queue)

    def _count_drop(self, kind: str) -> None:
        with self._drop_lock:
            self._dropped[kind] += 1

    # -- lifecycle --------------------------------------------------------------------------

    def start(self) -> None:
        """Create the file (refusing to overwrite), write header, `trial` metadata, attachments,
        schemas and channels, then start the writer thread.

        Raises DataError if the file exists or cannot be created. Calling it twice is an error.
        """
        if self._started:
            raise RuntimeError("TrialRecorder.start() called twice")
        self._started = True
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            self._accepting = False
            raise DataError(
                f"cannot create trial file {self.path}: its directory cannot be made "
                f"({err.strerror or err})",
                "choose a directory that is writable (and not a file)",
            ) from err
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed by the writer thread
        except FileExistsError as err:
            self._accepting = False
            raise DataError(
                f"trial file {self.path} already exists; robotctl never overwrites a trial",
                "choose another file name or directory (the default name adds a suffix)",
            ) from err
        except OSError as err:
            self._accepting = False
            raise DataError(
                f"cannot create trial file {self.path}: {err.strerror or err}",
                "check that the directory is writable and the disk has space",
            ) from err
        hold_while_recording(self._file)  # `info`/`analyze` can tell "still recording" from cut
        self._start_mono_ns = time.monotonic_ns()
        self._start_wall_ns = time.time_ns()
        try:
            self._writer = self._write_head()
        except OSError as err:  # e.g. a full disk: nothing of the trial is in the file yet
            self._accepting = False
            with suppress(OSError):  # closing flushes what the disk had no room for
                self._file.close()
            with suppress(OSError):
                self.path.unlink()
            raise DataError(
                f"cannot write trial file {self.path}: {err.strerror or err}",
                "free disk space, or record to another disk",
            ) from err
        self._thread = threading.Thread(
            target=self._run, name=f"trial-writer:{self.path.name}", daemon=True
        )
        self._thread.start()

    def _write_head(self) -> Writer:
        """Header, `trial` metadata, attachments, schemas and channels, flushed to the disk."""
        assert self._file is not None  # opened by start()
        writer = Writer(
            self._file,
            chunk_size=self._chunk_size,
            compression=CompressionType.LZ4,
            enable_crcs=True,
        )
        writer.start(profile=PROFILE, library=LIBRARY)
        writer.add_metadata(TRIAL_METADATA, self._trial_metadata())
        for name, data in self._attachments.items():
            writer.add_attachment(
                create_time=self._start_wall_ns,
                log_time=self._start_mono_ns,
                name=name,
                media_type=_media_type(name),
                data=bytes(data),
            )
        for index, spec in enumerate(TOPICS):
            schema_id = writer.register_schema(
                spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
            )
            channel_id = writer.register_channel(spec.topic, "json", schema_id)
            assert channel_id == index + 1, "channel ids follow TOPICS order"
        # Header, metadata and attachments reach the disk before the first message.
        writer.flush()
        return writer

    def close(self, timeout_s: float | None = None) -> None:
        """Stop accepting messages, let the writer thread drain the queue, write `trial_end`,
        the summary and footer, and close the file.

        Idempotent and safe from a signal handler: it only sets flags and joins the writer thread
        (which needs no lock the caller may hold). Never raises for write errors: those are in
        `error` and logged.
        """
        self._accepting = False
        self._stop.set()
        self._wake.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)

    def __enter__(self) -> TrialRecorder:
        if not self._started:
            self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _trial_metadata(self) -> dict[str, str]:
        auto = {
            "software": "robotctl",
            "software_version": __version__,
            "host": socket.gethostname(),
            "start_wall_ns": str(self._start_wall_ns),
            "start_wall_utc": datetime.fromtimestamp(self._start_wall_ns / 1e9, UTC).isoformat(),
            "start_mono_ns": str(self._start_mono_ns),
            "time_base": "log_time = publish_time = controller time.monotonic_ns()",
            "message_schema_version": str(messages.SCHEMA_VERSION),
        }
        given = metadata_strings(self._metadata)
        return {**auto, **given}

    # -- writer thread ------------------------------------------------------------------------

    def _run(self) -> None:
        writer = self._writer
        assert writer is not None and self._file is not None
        try:
            self._write_loop(writer)
            self._finish(writer)
        except BaseException as err:
            self.error = err
            self._accepting = False
            log.error("trial writer for %s failed: %s", self.path, err)
        finally:
            try:
                self._file.close()
            except OSError as err:
                self.error = self.error or err

    def _write_loop(self, writer: Writer) -> None:
        queue = self._queue
        add_message = writer.add_message
        sequences = [0] * (len(TOPICS) + 1)
        last_flush = time.monotonic_ns()
        dirty = False
        while True:
            stopping = self._stop.is_set()
            count = 0
            while True:
                try:
                    channel, payload, t_ns = queue.popleft()
                except IndexError:
                    break
                if channel > 0:
                    sequences[channel] += 1
                    add_message(channel, t_ns, payload, t_ns, sequences[channel])
                    count += 1
                    if count & 1023 == 0:
                        self._written += 1024
                        if time.monotonic_ns() - last_flush >= self._flush_interval_ns:
                            self._flush(writer)
                            last_flush = time.monotonic_ns()
                else:
                    self._write_control(writer, channel, payload)
            self._written += count & 1023
            dirty = dirty or count > 0
            now = time.monotonic_ns()
            if dirty and now - last_flush >= self._flush_interval_ns:
                self._flush(writer)
                last_flush = now
                dirty = False
            if stopping:
                return
            if count == 0:
                self._wake.wait(0.005)
                self._wake.clear()

    def _write_control(self, writer: Writer, kind: int, item: tuple[str, Any]) -> None:
        name, value = item
        if kind == _METADATA:
            writer.add_metadata(name, value)
        elif kind == _ATTACHMENT:
            writer.add_attachment(
                create_time=time.time_ns(),
                log_time=time.monotonic_ns(),
                name=name,
                media_type=_media_type(name),
                data=value,
            )

    def _flush(self, writer: Writer) -> None:
        writer.flush()
        if self._fsync and self._file is not None:
            os.fsync(self._file.fileno())

    def _finish(self, writer: Writer) -> None:
        # Messages logged during the last drain race are counted as dropped, not lost silently.
        while self._queue:
            channel, payload, _t_ns = self._queue.popleft()
            if channel > 0:
                self._dropped_at_close[TOPICS[channel - 1].kind] += 1
            else:
                self._write_control(writer, channel, payload)
        writer.flush()  # the last chunk goes before trial_end, so trial_end marks a complete file
        stop_wall_ns = time.time_ns()
        writer.add_metadata(
            TRIAL_END_METADATA,
            metadata_strings(
                {
                    "stop_wall_ns": str(stop_wall_ns),
                    "stop_wall_utc": datetime.fromtimestamp(stop_wall_ns / 1e9, UTC).isoformat(),
                    "stop_mono_ns": str(time.monotonic_ns()),
                    "written": str(self._written),
                    "dropped": self.dropped,
                    "dropped_total": str(sum(self.dropped.values())),
                }
            ),
        )
        writer.finish()
        self._file.flush()  # type: ignore[union-attr]
        if self._fsync:
            os.fsync(self._file.fileno())  # type: ignore[union-attr]
