"""Reading trial files: messages in time order, metadata records and attachments.

Every failure to open a file is a DataError naming the file and the fix; a file without a footer
(a recording that was killed) points at `robotctl recover`.
"""

from __future__ import annotations

import errno
import io
import shlex
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.exceptions import InvalidMagic, McapError, UnsupportedCompressionError
from mcap.reader import SeekingReader
from mcap.records import Channel
from mcap.summary import Summary

from robot_ctl.errors import DataError
from robot_ctl.input_files import special_file_kind
from robot_ctl.record.recording_lock import being_recorded

_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class TrialMessage:
    """One recorded message: topic, times (ns, controller monotonic), sequence and raw payload."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    payload: bytes


@dataclass(frozen=True)
class AttachmentInfo:
    """An attachment's name, media type and bytes."""

    name: str
    media_type: str
    data: bytes


def recovered_path(path: Path) -> Path:
    """Where `robotctl recover` output for the trial file `path` is suggested: beside it."""
    return path.with_name(f"{path.stem}.recovered.mcap")


def recover_hint(path: Path) -> str:
    """The fix text for a trial file without a valid footer."""
    return f"run `{recover_command(path)}` and use the recovered file"


def recover_command(path: Path) -> str:
    """The `robotctl recover` command (shell-quoted) that rebuilds `path` beside it."""
    return f"robotctl recover {shlex.quote(str(path))} {shlex.quote(str(recovered_path(path)))}"


def write_failed_fix(path: Path) -> str:
    """The fix text when writing the trial file `path` failed (a full disk, say) mid-recording:
    what was written before is in it, but it has no footer until `robotctl recover` rebuilds it."""
    return (
        "free disk space, or record to another disk; everything written before the failure is "
        f"in the file: rebuild it with `{recover_command(path)}` once there is space "
        "(or give recover an output on another disk)"
    )


def check_mcap_magic(path: Path) -> None:
    """Raise DataError unless `path` is a readable file that starts with the MCAP magic."""
    kind = special_file_kind(path)
    if kind is not None:
        raise DataError(f"{path} is {kind}, not a trial file", "pass a .mcap file")
    try:
        with open(path, "rb") as stream:
            head = stream.read(len(_MAGIC))
    except FileNotFoundError as err:
        raise DataError(f"trial file {path} does not exist", "check the path") from err
    except IsADirectoryError as err:
        raise DataError(f"{path} is a directory, not a trial file", "pass a .mcap file") from err
    except OSError as err:
        fix = (
            "its symbolic links lead back to themselves: give the trial file itself"
            if err.errno == errno.ELOOP
            else "check permissions"
        )
        raise DataError(f"cannot read {path}: {err.strerror or err}", fix) from err
    if not head:
        raise DataError(
            f"{path} is an empty file (0 bytes): the recording never started",
            "record the trial again; an empty file holds nothing to analyse or recover",
        )
    if head != _MAGIC:
        raise DataError(
            f"{path} is not an MCAP file (no MCAP magic at the start)",
            "pass a .mcap trial file recorded by robotctl",
        )


# What mcap's reader lets out on damaged bytes besides McapError and ValueError: a message on a
# channel no record defines (KeyError), an index pointing past the end (struct.error), a length
# past any size (OverflowError). Not MemoryError: a length the reader would allocate is bounded
# by RECORD_SIZE_LIMIT, and a machine out of memory is no damage of the file's.
DAMAGED_RECORD_ERRORS = (KeyError, IndexError, struct.error, OverflowError)
# No record robotctl writes comes near this (chunks are flushed twice a second); a damaged length
# beyond it is refused by the reader instead of allocated.
RECORD_SIZE_LIMIT = 1 << 30


class TrialReader:
    """An open, finished (indexed) trial file. Use as a context manager or call close()."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        check_mcap_magic(self.path)
        self._stream: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self._reader = SeekingReader(
                self._stream, validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT
            )
            summary = self._reader.get_summary()
        except (InvalidMagic, McapError, ValueError, OSError) as err:
            self._stream.close()
            if being_recorded(self.path):
                raise DataError(
                    f"trial file {self.path} is still being recorded (a running robotctl is "
                    "writing it)",
                    "wait for that run to finish, then read it; do not recover it",
                ) from err
            from robot_ctl.record.recover import nothing_recoverable  # it imports this module

            verdict = nothing_recoverable(self.path)
            if verdict is not None:  # recover would end so: say it here, not "run recover"
                raise DataError(
                    f"trial file {self.path} has no valid footer (the recording was killed or "
                    f"the file cut), and {verdict.message.removeprefix(f'{self.path}: ')}",
                    verdict.fix,
                ) from err
            raise DataError(
                f"trial file {self.path} has no valid footer: the recording was killed before "
                "it finished, or the file is truncated",
                recover_hint(self.path),
            ) from err
        except Exception as err:
            self._stream.close()
            raise DataError(
                f"trial file {self.path} has a corrupt summary section: {err}",
                recover_hint(self.path),
            ) from err
        if summary is None:
            self._stream.close()
            raise DataError(
                f"trial file {self.path} has no summary section (not written by robotctl?)",
                recover_hint(self.path),
            )
        self.summary: Summary = summary

    def close(self) -> None:
        """Close the file."""
        self._stream.close()

    def __enter__(self) -> TrialReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def channels(self) -> dict[int, Channel]:
        """Channels by id."""
        return dict(self.summary.channels)

    def topics(self) -> dict[str, int]:
        """Message count per topic (from the summary statistics), in channel order."""
        stats = self.summary.statistics
        counts = stats.channel_message_counts if stats else {}
        return {ch.topic: int(counts.get(ch.id, 0)) for ch in self.summary.channels.values()}

    def schema_name(self, topic: str) -> str:
        """The schema name of a topic's channel ('' when it has none)."""
        for channel in self.summary.channels.values():
            if channel.topic == topic and channel.schema_id in self.summary.schemas:
                return self.summary.schemas[channel.schema_id].name
        return ""

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (a later record of the same name wins)."""
        try:
            return {record.name: dict(record.metadata) for record in self._reader.iter_metadata()}
        except (McapError, ValueError, OSError, *DAMAGED_RECORD_ERRORS) as err:
            raise DataError(
                f"cannot read metadata of {self.path}: {err}", recover_hint(self.path)
            ) from err

    def attachments(self) -> list[AttachmentInfo]:
        """Every attachment, in file order."""
        try:
            return [
                AttachmentInfo(a.name, a.media_type, bytes(a.data))
                for a in self._reader.iter_attachments()
            ]
        except (McapError, ValueError, OSError, *DAMAGED_RECORD_ERRORS) as err:
            raise DataError(
                f"cannot read attachments of {self.path}: {err}", recover_hint(self.path)
            ) from err

    def iter_messages(self, topics: Iterable[str] | None = None) -> Iterator[TrialMessage]:
        """Messages of `topics` (all when None) in log-time order (file order among equal times)."""
        wanted = None if topics is None else list(topics)
        try:
            for _schema, channel, message in self._reader.iter_messages(
                topics=wanted, log_time_order=True
            ):
                yield TrialMessage(
                    channel.topic,
                    message.log_time,
                    message.publish_time,
                    message.sequence,
                    bytes(message.data),
                )
        except UnsupportedCompressionError as err:
            raise DataError(
                f"{self.path} uses a chunk compression this install cannot read: {err}",
                "install the missing package (zstandard or lz4) into robotctl's environment",
            ) from err
        except (McapError, ValueError, RuntimeError, OSError, io.UnsupportedOperation) as err:
            raise DataError(
                f"{self.path} has a corrupt chunk: {err}", recover_hint(self.path)
            ) from err
        except DAMAGED_RECORD_ERRORS as err:  # the mcap reader's own, on damaged bytes
            raise DataError(
                f"{self.path} has a corrupt chunk or chunk index ({type(err).__name__}: {err})",
                recover_hint(self.path),
            ) from err


def open_trial(path: Path | str) -> TrialReader:
    """Open a finished trial file for reading; DataError (with a fix) if it cannot be read."""
    return TrialReader(Path(path))
