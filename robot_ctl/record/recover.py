"""Rebuild a valid, indexed trial file from a broken one (killed recorder, power loss).

`mcap.stream_reader.StreamReader` reads records front to back without needing the footer. Every
complete record is copied into a new file: schemas, channels, messages (same log/publish times and
sequence numbers), metadata and attachments. Reading stops at the first incomplete or unreadable
record (the truncated tail), unless the file's summary lists a later record to go on from (a
damaged record inside a complete file). A chunk whose record header is damaged is read by the
length its chunk index gives; a chunk whose CRC does not match is skipped and counted.
A `recovery` metadata record says what was done.
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from robot_ctl.errors import DataError, UsageError
from robot_ctl.record.reader import check_mcap_magic, recovered_path
from robot_ctl.record.recording_lock import being_recorded
from robot_ctl.record.writer import LIBRARY, RECOVERY_METADATA, metadata_strings


@dataclass
class RecoveryReport:
    """What `recover_trial` copied: counts, the recovered time span (ns) and why reading stopped."""

    source: str
    output: str
    source_bytes: int
    bytes_used: int = 0
    messages: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0
    corrupt_chunks: int = 0
    reheaded_chunks: int = 0  # chunks read by the summary's index past a damaged length field
    orphan_messages: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    source_was_complete: bool = False
    earlier_recovery_lost_data: bool = False
    earlier_recovery_cut_end: bool = False  # an earlier recovery rebuilt it from a cut file
    stop_reason: str = ""

    @property
    def end_intact(self) -> bool:
        """True when the recording's end is there: the source was complete and no earlier
        recovery rebuilt it from a cut file (chunks skipped inside it are holes, not an end)."""
        return self.source_was_complete and not self.earlier_recovery_cut_end

    @property
    def recording_complete(self) -> bool:
        """True when nothing of the recording is missing: the source was complete, no chunk of it
        was skipped as corrupt or message dropped with its channel, and it was not itself
        rebuilt from a cut file by an earlier recovery."""
        return (
            self.source_was_complete
            and not self.earlier_recovery_lost_data
            and self.corrupt_chunks == 0
            and self.orphan_messages == 0
        )

    @property
    def duration_s(self) -> float:
        """Seconds between the first and last recovered message (0 when fewer than two)."""
        if self.first_log_time_ns is None or self.last_log_time_ns is None:
            return 0.0
        return (self.last_log_time_ns - self.first_log_time_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the report, with `duration_s` and `recording_complete`."""
        return {
            **asdict(self),
            "duration_s": self.duration_s,
            "recording_complete": self.recording_complete,
        }


def source_end_intact(recovery: Mapping[str, str] | None) -> bool:
    """True when a `recovery` record says the recording's end is there (`end_intact`; records
    written before it: the source file was complete): whatever was lost, no crash cut it."""
    if recovery is None:
        return False
    return recovery.get("end_intact", recovery.get("source_was_complete")) == "true"


def recovery_losses(recovery: Mapping[str, str]) -> str:
    """What a `recovery` record says the rebuilt file lost, in words: nothing, chunks skipped
    inside a complete file (holes; its end is intact), or the end a crash cut."""
    if recording_was_complete(recovery):
        return "nothing was lost"
    skipped = int(recovery.get("corrupt_chunks", "0") or 0)
    orphans = int(recovery.get("orphan_messages", "0") or 0)
    holes = (
        f"{_count(skipped, 'corrupt chunk')} skipped"
        + (f", {orphans} messages without a channel" if orphans else "")
        if skipped or orphans
        else ""
    )
    if source_end_intact(recovery):
        return f"{holes or 'records lost'}: holes inside the recording; its end is intact"
    cut = "the recording did not finish: it ends where it was cut"
    return f"{cut}; also {holes}" if holes else cut


def recording_was_complete(recovery: Mapping[str, str] | None) -> bool:
    """True when a `recovery` metadata record says the recovered file lost nothing: it was
    copied from a complete file (`robotctl recover` run on a finished trial). False for a file
    rebuilt from a cut recording, and for records written before this was stated."""
    if recovery is None or recovery.get("recording_complete") != "true":
        return False
    # Files recovered before skipped chunks counted as a loss said "true" for them too.
    return all(recovery.get(key, "0") == "0" for key in ("corrupt_chunks", "orphan_messages"))


class _Copier:
    """Copies records into a new Writer, renumbering schema and channel ids as they appear."""

    def __init__(self, writer: Writer, report: RecoveryReport) -> None:
        self.writer = writer
        self.report = report
        self.schema_ids: dict[int, int] = {0: 0}
        self.channel_ids: dict[int, int] = {}
        self.topics: dict[int, str] = {}

    def record(self, record: object) -> None:
        if isinstance(record, Schema):
            if record.id not in self.schema_ids:
                self.schema_ids[record.id] = self.writer.register_schema(
                    record.name, record.encoding, record.data
                )
                self.report.schemas += 1
        elif isinstance(record, Channel):
            if record.id not in self.channel_ids:
                self.channel_ids[record.id] = self.writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    self.schema_ids.get(record.schema_id, 0),
                    dict(record.metadata),
                )
                self.topics[record.id] = record.topic
                self.report.channels += 1
        elif isinstance(record, Message):
            self.message(record)
        elif isinstance(record, Metadata):
            if record.name == RECOVERY_METADATA and not recording_was_complete(record.metadata):
                self.report.earlier_recovery_lost_data = True
            if record.name == RECOVERY_METADATA and not source_end_intact(record.metadata):
                self.report.earlier_recovery_cut_end = True
            self.writer.add_metadata(record.name, dict(record.metadata))
            self.report.metadata += 1
        elif isinstance(record, Attachment):
            self.writer.add_attachment(
                record.create_time, record.log_time, record.name, record.media_type, record.data
            )
            self.report.attachments += 1

    def message(self, message: Message) -> None:
        channel = self.channel_ids.get(message.channel_id)
        if channel is None:
            self.report.orphan_messages += 1
            return
        self.writer.add_message(
            channel, message.log_time, message.data, message.publish_time, message.sequence
        )
        report = self.report
        report.messages += 1
        topic = self.topics[message.channel_id]
        report.messages_by_topic[topic] = report.messages_by_topic.get(topic, 0) + 1
        t = message.log_time
        if report.first_log_time_ns is None or t < report.first_log_time_ns:
            report.first_log_time_ns = t
        if report.last_log_time_ns is None or t > report.last_log_time_ns:
            report.last_log_time_ns = t


def recover_trial(
    broken: Path | str, fixed: Path | str, *, overwrite: bool = False
) -> RecoveryReport:
    """Copy every complete record of `broken` into a new, finished MCAP file `fixed`.

    Refuses (UsageError) to write over `broken`, over an existing `fixed` unless `overwrite`, onto
    a directory, or where the output cannot be created. Raises DataError if `broken` is missing,
    empty or not MCAP, or holds no complete message (then nothing is written). The output is
    written beside `fixed` under a temporary name and renamed when complete.
    """
    source, target = Path(broken), Path(fixed)
    check_mcap_magic(source)
    if being_recorded(source):
        raise UsageError(
            f"{source} is still being recorded (a running robotctl is writing it): it is not "
            "broken",
            "wait for that run to finish; its file is then complete, with nothing to recover",
        )
    _check_target(source, target, overwrite)
    report = RecoveryReport(str(source), str(target), source.stat().st_size)
    partial = target.with_name(f".{target.name}.partial-{os.getpid()}")
    try:
        with open(source, "rb") as stream:
            try:
                out = open(partial, "wb")  # noqa: SIM115 - closed by the with below
            except OSError as err:
                raise _cannot_write(target, err) from None
            with out:
                _write_recovered(stream, out, source, report)
        if report.messages == 0:
            raise _nothing_recovered(source, target, report)
        if target.exists() and not overwrite:
            raise UsageError(f"output file {target} appeared meanwhile", "choose another name")
        os.replace(partial, target)
    except OSError as err:
        raise _cannot_write(target, err) from None
    finally:
        partial.unlink(missing_ok=True)
    return report


def _check_target(source: Path, target: Path, overwrite: bool) -> None:
    """UsageError unless `target` is a new file (or, with `overwrite`, a file) in a directory."""
    if target.is_dir():
        raise UsageError(
            f"output {target} is a directory, not a file",
            f"give the output file name, e.g. {target / (source.stem + '.recovered.mcap')}",
        )
    if target.exists() and not target.is_file():
        raise UsageError(
            f"output {target} is not a regular file (a device, FIFO or socket): recover writes "
            "a trial file, never over one of those, even with --force",
            f"give a file name, e.g. {recovered_path(source)}",
        )
    if target.exists() and os.path.realpath(target) == os.path.realpath(source):
        raise UsageError(
            f"recover would write over its input {source}",
            f"give a different output file, e.g. {recovered_path(source)}",
        )
    if target.exists() and not overwrite:
        raise UsageError(f"output file {target} already exists", "choose another name or --force")
    parent = target.parent
    if not parent.is_dir():
        what = "is not a directory" if parent.exists() else "does not exist"
        raise UsageError(
            f"cannot write {target}: {parent} {what}",
            "create the directory first or choose another output path",
        )


def _cannot_write(target: Path, err: OSError) -> UsageError:
    return UsageError(
        f"cannot write the output file {target}: {err.strerror or err}",
        "choose an output path in a writable directory with free space",
    )


def nothing_recoverable(broken: Path | str) -> DataError | None:
    """The DataError `robotctl recover` would end with for `broken` because no complete message
    can be recovered from it (its verdict and fix, worded for a reader of the file), or None
    when recover would rebuild something. Reads as recover does, writing nothing, and stops at
    the first message recover would copy."""
    source = Path(broken)
    try:
        report = RecoveryReport(str(source), "", source.stat().st_size)
        with open(source, "rb") as stream:
            copier = _Probe(Writer(io.BytesIO(), compression=CompressionType.NONE), report)
            summary = _register_summary_channels(stream, copier)
            _copy_records(stream, copier, report, _record_offsets(summary), _chunk_lengths(summary))
    except _FirstMessage:
        return None
    except MemoryError:
        raise
    except Exception:  # a probe only: whatever recover would meet, the caller's hint stands
        return None
    return None if report.messages else _nothing_recovered(source, None, report)


class _FirstMessage(Exception):
    """The dry run of `nothing_recoverable` reached a message recover would copy."""


class _Probe(_Copier):
    """A copier that stops at the first message it would copy (orphans are counted)."""

    def message(self, message: Message) -> None:
        if message.channel_id in self.channel_ids:
            raise _FirstMessage
        super().message(message)


def _nothing_recovered(source: Path, target: Path | None, report: RecoveryReport) -> DataError:
    """Recover's verdict on a file it can copy no message from; `target` None: said to a reader
    of `source` (`info`), not of an output recover did not write."""
    unwritten = (
        "`robotctl recover` would write nothing" if target is None else f"{target} was not written"
    )
    if report.corrupt_chunks or report.orphan_messages:
        return DataError(
            f"{source}: no message could be recovered: {report.corrupt_chunks} of its "
            f"{report.corrupt_chunks + report.chunks} chunks are corrupt and "
            f"{report.orphan_messages} messages lost their channel ({unwritten})",
            "the file is damaged beyond what recover can mend; keep it (a later tool may read "
            "more), and record the trial again",
        )
    if report.source_was_complete:
        return DataError(
            f"{source} is a complete trial file that holds no messages: nothing to recover "
            f"({unwritten})",
            "the recording stopped before its first command; record the trial again",
        )
    return DataError(
        f"{source}: no complete message could be recovered from its {report.source_bytes} "
        f"bytes ({report.stop_reason}); {unwritten}",
        "the recorder died before it wrote its first chunk (it flushes twice a second): "
        "record the trial again",
    )


def _write_recovered(stream: Any, out: Any, source: Path, report: RecoveryReport) -> None:
    """Copy the records of `stream` into the MCAP writer on `out`, add the recovery record."""
    writer = Writer(out, compression=CompressionType.LZ4)
    writer.start(profile="", library=LIBRARY)
    copier = _Copier(writer, report)
    summary = _register_summary_channels(stream, copier)
    _copy_records(stream, copier, report, _record_offsets(summary), _chunk_lengths(summary))
    writer.add_metadata(
        RECOVERY_METADATA,
        metadata_strings(
            {
                "source": source.name,
                "source_bytes": str(report.source_bytes),
                "bytes_used": str(report.bytes_used),
                "messages": str(report.messages),
                "corrupt_chunks": str(report.corrupt_chunks),
                "orphan_messages": str(report.orphan_messages),
                "source_was_complete": str(report.source_was_complete).lower(),
                "end_intact": str(report.end_intact).lower(),
                "recording_complete": str(report.recording_complete).lower(),
                "stop_reason": report.stop_reason,
                "recovered_wall_ns": str(time.time_ns()),
            }
        ),
    )
    writer.finish()
    out.flush()
    os.fsync(out.fileno())


def _register_summary_channels(stream: Any, copier: _Copier) -> Any:
    """Register the schemas and channels that the file's summary section lists, when it has a
    readable one: each is defined once, in the chunk where its topic is first used, so a
    corrupt chunk would otherwise orphan that topic's messages in every later, intact chunk.
    Returns the summary (None without one); leaves `stream` at its start."""
    try:
        summary = make_reader(stream).get_summary()
    except Exception:  # a cut or damaged file: the chunks' own definitions are all there is
        summary = None
    finally:
        stream.seek(0)
    if summary is None:
        return None
    for schema in summary.schemas.values():
        copier.record(schema)
    for channel in summary.channels.values():
        copier.record(channel)
    return summary


MAGIC_BYTES = 8  # an MCAP file starts with 8 magic bytes, then its header record
RECORD_PREFIX_BYTES = 9  # each record: a 1-byte opcode, then its 8-byte length


def _record_offsets(summary: Any) -> list[int]:
    """Where the summary says chunks, metadata and attachments start (file offsets), sorted:
    the places reading can go on from after a damaged record."""
    if summary is None:
        return []
    offsets = {index.chunk_start_offset for index in summary.chunk_indexes}
    offsets |= {index.offset for index in summary.metadata_indexes}
    offsets |= {index.offset for index in summary.attachment_indexes}
    return sorted(offsets)


def _chunk_lengths(summary: Any) -> dict[int, int]:
    """The chunk records' lengths (bytes, opcode and length field included) by file offset, as
    the summary's chunk indexes give them."""
    if summary is None:
        return {}
    return {index.chunk_start_offset: index.chunk_length for index in summary.chunk_indexes}


def _indexed_chunk(stream: Any, offset: int, length: int) -> Chunk | None:
    """The chunk at `offset` read by the `length` its chunk index gives, with its opcode and
    length field written from the index (they may be what was damaged); None if the bytes there
    do not make a chunk record. Its CRC is still to be checked."""
    if length < RECORD_PREFIX_BYTES or offset + length > os.fstat(stream.fileno()).st_size:
        return None  # a damaged index length (reading 10^15 bytes would not even be tried)
    stream.seek(offset)
    data = bytearray(stream.read(length))
    if len(data) != length:
        return None
    data[0] = Opcode.CHUNK
    data[1:RECORD_PREFIX_BYTES] = (length - RECORD_PREFIX_BYTES).to_bytes(8, "little")
    try:
        record = next(
            StreamReader(io.BytesIO(bytes(data)), skip_magic=True, emit_chunks=True).records
        )
    except Exception:
        return None
    return record if isinstance(record, Chunk) else None


def _copy_chunk(
    chunk: Chunk, copier: _Copier, report: RecoveryReport, *, count_corrupt: bool = True
) -> bool:
    """Copy the records of `chunk` if its CRC matches (True), else count it corrupt unless told
    not to (False)."""
    try:
        inner = breakup_chunk(chunk, validate_crc=True)
    except Exception:
        report.corrupt_chunks += int(count_corrupt)
        return False
    report.chunks += 1
    for item in inner:
        copier.record(item)
    return True


def _copy_records(
    stream: Any,
    copier: _Copier,
    report: RecoveryReport,
    resync_offsets: list[int],
    chunk_lengths: dict[int, int],
) -> None:
    """Copy every readable record. A record that cannot be read (a damaged length or opcode)
    ends a cut file. In a file whose summary lists where records start (`resync_offsets`), and
    how long its chunks are (`chunk_lengths`), reading goes on past damage:

    - a listed chunk that does not read as a chunk (a damaged opcode, which the stream reader
      would skip without a word or read as another record, or a length it cannot read) is read
      by its indexed length, and taken if its CRC matches (else what was read stands: the
      index may be what is damaged);
    - a listed chunk whose own length carried the reader elsewhere than the next record (a
      damaged length that still read) is copied, and reading goes on where the index says;
    - any other unreadable record, or a chunk the index cannot give back either, is passed
      over to the next listed record, counting as a corrupt chunk (the MCAP header, rewritten
      anyway, costs nothing).

    Reading never jumps past the next listed record, whatever a length says."""
    limit = max(report.source_bytes, 1)

    def reader(skip_magic: bool) -> Any:
        return StreamReader(
            stream, skip_magic=skip_magic, emit_chunks=True, record_size_limit=limit
        ).records

    def next_listed(after: int) -> int | None:
        later = [o for o in resync_offsets if o > after]
        return later[0] if later else None

    records = reader(False)
    while True:
        start = report.bytes_used  # where the next record begins (0: the file's magic)
        failure = ""
        try:
            record: object = next(records)
        except StopIteration:
            report.stop_reason = "end of file"
            return
        except Exception as err:
            record = None
            failure = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
        end = stream.tell()
        indexed = chunk_lengths.get(start)
        following = next_listed(start)
        resume: int | None
        chunk = None
        if indexed is not None and not isinstance(record, Chunk):
            chunk = _indexed_chunk(stream, start, indexed)
            stream.seek(end)
        if chunk is not None and _copy_chunk(chunk, copier, report, count_corrupt=False):
            report.reheaded_chunks += 1  # its opcode or length was damaged; its CRC matches
            resume = start + indexed if indexed is not None else following
        elif failure:
            if following is None:  # nothing listed further on: the file ends here (cut)
                report.stop_reason = f"incomplete record at the end ({failure})"
                return
            if start > MAGIC_BYTES:  # the header (first record) is rewritten anyway
                report.corrupt_chunks += 1
            resume = following
        elif isinstance(record, DataEnd | Footer):
            report.source_was_complete = True
            report.bytes_used = end
            report.stop_reason = "data end record: the file was complete"
            return
        elif isinstance(record, Chunk):
            copied = _copy_chunk(record, copier, report)
            if indexed is None or end == start + indexed:
                report.bytes_used = end
                continue
            # Its length disagrees with the index: go on where a record really starts.
            resume = _record_start(stream, (end, start + indexed), following)
            if copied and resume != end:
                report.reheaded_chunks += 1
        else:
            copier.record(record)
            if following is None or end <= following:
                report.bytes_used = end
                continue
            resume = following  # a damaged length carried it past a listed record
        if resume is None:
            report.stop_reason = f"incomplete record at the end ({failure or 'a damaged length'})"
            return
        if following is not None:
            resume = min(resume, following)
        stream.seek(resume)
        report.bytes_used = resume
        records = reader(True)


def _record_start(stream: Any, candidates: tuple[int, ...], limit: int | None) -> int | None:
    """The first of `candidates` (file offsets, not past `limit`) where a known record type's
    opcode starts; else `limit`."""
    for offset in candidates:
        if (limit is None or offset <= limit) and os.pread(stream.fileno(), 1, offset)[
            :1
        ] in _KNOWN_OPCODES:
            return offset
    return limit


_KNOWN_OPCODES = {bytes([int(op)]) for op in Opcode}


def format_report(report: RecoveryReport) -> str:
    """Human-readable summary of a recovery."""
    lines = [
        f"recovered {report.messages} messages spanning {report.duration_s:.3f} s "
        f"from {report.source} into {report.output}",
        f"  used {report.bytes_used} of {report.source_bytes} bytes; {report.stop_reason}",
        f"  {report.schemas} schemas, {report.channels} channels, {report.metadata} metadata, "
        f"{report.attachments} attachments, {report.chunks} chunks",
    ]
    for topic, count in sorted(report.messages_by_topic.items()):
        lines.append(f"  {topic}: {count}")
    if report.reheaded_chunks:
        lines.append(
            f"  read {_count(report.reheaded_chunks, 'chunk')} whose record header was damaged "
            "by the length the file's chunk index gives (its CRC matches: nothing lost)"
        )
    if report.corrupt_chunks:
        lines.append(
            f"  skipped {_count(report.corrupt_chunks, 'damaged chunk')} (a bad CRC, or a "
            "record that could not be read)"
        )
    if report.orphan_messages:
        lines.append(f"  skipped {report.orphan_messages} messages whose channel was lost")
    return "\n".join(lines)


def _count(number: int, noun: str) -> str:
    """'1 chunk', '3 chunks'."""
    return f"{number} {noun}" if number == 1 else f"{number} {noun}s"
