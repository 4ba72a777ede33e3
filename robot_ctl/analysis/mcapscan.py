"""Fast bulk reading of a few topics of a finished trial file.

`TrialReader.iter_messages` builds several Python objects per message (~25 µs each here), which
is 8 s for the 336,000 `/cmd` and `/mocap` messages of a 10-minute trial. The analysis needs only
the log times and payload bytes of two topics, so this module walks the chunk index of the file's
summary itself: each chunk is read once with its message index records and decompressed (lz4,
zstd or none); the message index of each wanted channel gives the log times and record offsets
as arrays, and the payloads are sliced out (record layout of the MCAP specification: opcode u8,
length u64, then for a Message channel_id u16, sequence u32, log_time u64, publish_time u64,
data; a Message Index is channel_id u16 and an array of (log_time u64, offset u64)). A chunk
without message indexes is walked record by record; a file without a chunk index falls back to
the reader.

`iter_chunks` gives the messages a chunk at a time, so a caller that decodes as it goes holds one
chunk's payloads, not the whole file's (`robot_ctl.analysis.stream`); `read_topics` collects them.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from robot_ctl.errors import DataError
from robot_ctl.record.reader import TrialReader, recover_hint

_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
# Chunk body: message_start_time, message_end_time, uncompressed_size (u64), uncompressed_crc (u32)
_CHUNK_HEAD = struct.Struct("<QQQI")
_Sink = tuple[list[int], list[bytes]]  # log times and payloads of one topic


@dataclass(frozen=True)
class TopicPayloads:
    """All messages of one topic in log-time order: times (ns, int64) and payload bytes."""

    topic: str
    log_time_ns: np.ndarray
    payloads: list[bytes]

    def __len__(self) -> int:
        return len(self.payloads)


def read_topics(reader: TrialReader, topics: Iterable[str]) -> dict[str, TopicPayloads]:
    """Log times and payloads of every message on `topics` (missing topics give empty entries).

    Messages of each topic are sorted by log time (stable, so file order among equal times).
    Raises DataError (with the recover fix) for a chunk that cannot be decompressed or parsed.
    Holds every payload at once: `iter_chunks` gives them a chunk at a time.
    """
    wanted = list(topics)
    times: dict[str, list[np.ndarray]] = {topic: [] for topic in wanted}
    payloads: dict[str, list[bytes]] = {topic: [] for topic in wanted}
    for chunk in iter_chunks(reader, wanted):
        for topic, messages in chunk.items():
            times[topic].append(messages.log_time_ns)
            payloads[topic].extend(messages.payloads)
    out: dict[str, TopicPayloads] = {}
    for topic in wanted:
        t = np.concatenate(times[topic]) if times[topic] else np.empty(0, dtype=np.int64)
        items = payloads[topic]
        if t.size > 1 and (np.diff(t) < 0).any():
            order = np.argsort(t, kind="stable")
            t = t[order]
            items = [items[i] for i in order.tolist()]
        out[topic] = TopicPayloads(topic, t, items)
    return out


def iter_chunks(
    reader: TrialReader, topics: Iterable[str], batch: int = 4096
) -> Iterator[dict[str, TopicPayloads]]:
    """The messages of `topics` a chunk at a time, in file order: per chunk, the topics it holds
    (each in the order of its message index). A file without a chunk index is read through the
    reader (log-time order), `batch` messages at a time.

    Memory: one chunk (about 1 MiB, or what half a second of recording wrote) plus its payloads.
    Raises DataError (with the recover fix) for a chunk that cannot be decompressed or parsed,
    or a log time past 2^63 ns.
    """
    wanted = list(topics)
    channel_topic = {
        channel.id: channel.topic
        for channel in reader.summary.channels.values()
        if channel.topic in wanted
    }
    if reader.summary.chunk_indexes:
        for chunk in _scan_chunks(reader, channel_topic):
            yield _chunk_payloads(reader, chunk)
        return
    sinks: dict[str, _Sink] = {}
    count = 0
    for message in reader.iter_messages(wanted):
        sink = sinks.setdefault(message.topic, ([], []))
        sink[0].append(message.log_time_ns)
        sink[1].append(message.payload)
        count += 1
        if count == batch:
            yield _chunk_payloads(reader, sinks)
            sinks, count = {}, 0
    if sinks:
        yield _chunk_payloads(reader, sinks)


def _chunk_payloads(reader: TrialReader, sinks: dict[str, _Sink]) -> dict[str, TopicPayloads]:
    """The collected (times, payloads) per topic as `TopicPayloads` (times as int64 ns)."""
    out: dict[str, TopicPayloads] = {}
    for topic, (times, payloads) in sinks.items():
        if not payloads:
            continue
        try:
            t = np.asarray(times, dtype=np.int64)
        except OverflowError:  # MCAP log times are unsigned; ours are monotonic ns, far below
            raise DataError(
                f"{reader.path}: a {topic} message has a log time past 2^63 ns: the file is "
                "corrupt or not a robotctl trial",
                "analyse a trial recorded with `robotctl run --record DIR`",
            ) from None
        out[topic] = TopicPayloads(topic, t, payloads)
    return out


def _scan_chunks(reader: TrialReader, channel_topic: dict[int, str]) -> Iterator[dict[str, _Sink]]:
    """Per chunk that holds a wanted channel, in file order: (log times, payloads) per topic."""
    if not channel_topic:
        return
    indexes = sorted(reader.summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with open(reader.path, "rb") as stream:
        size = os.fstat(stream.fileno()).st_size
        for index in indexes:
            if index.chunk_start_offset + index.chunk_length + index.message_index_length > size:
                raise DataError(
                    f"{reader.path}: the chunk index of the chunk at byte "
                    f"{index.chunk_start_offset} gives it a length past the file's end (a "
                    "damaged chunk index)",
                    recover_hint(reader.path),
                )
            offsets = index.message_index_offsets
            present = [cid for cid in channel_topic if cid in offsets]
            if offsets and not present:
                continue  # the chunk holds none of the wanted channels
            stream.seek(index.chunk_start_offset)
            data = stream.read(index.chunk_length + index.message_index_length)
            records = _chunk_records(reader, data[: index.chunk_length])
            sinks: dict[str, _Sink] = {}
            wanted = {
                cid: sinks.setdefault(topic, ([], [])) for cid, topic in channel_topic.items()
            }
            try:
                if offsets:
                    for cid in present:
                        at = offsets[cid] - index.chunk_start_offset
                        _take_indexed(records, data, at, wanted[cid])
                else:
                    _take_scanned(records, wanted)
            except (struct.error, ValueError, IndexError) as err:
                raise DataError(
                    f"{reader.path}: a chunk at byte {index.chunk_start_offset} has a truncated "
                    f"record or index ({err})",
                    recover_hint(reader.path),
                ) from err
            yield sinks


def _take_indexed(records: bytes, data: bytes, at: int, sink: _Sink) -> None:
    """Messages of one channel in a chunk via its Message Index record at `data[at:]`."""
    if data[at] != _OP_MESSAGE_INDEX:
        raise ValueError(f"expected a message index record (opcode 7), found {data[at]}")
    # opcode u8, record length u64, channel_id u16, array byte length u32, (log_time, offset)*
    array_length = _U32.unpack_from(data, at + 11)[0]
    pairs = np.frombuffer(data, dtype="<u8", count=array_length // 8, offset=at + 15)
    pairs = pairs.reshape(-1, 2)
    if pairs.size == 0:
        return
    starts = pairs[:, 1].astype(np.int64)
    raw = np.frombuffer(records, dtype=np.uint8)
    if int(starts.max()) + 31 > raw.size:
        raise ValueError("message index points past the chunk's records")
    length = raw[(starts + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
    begin = (starts + 9 + 22).tolist()
    end = (starts + 9 + length).tolist()
    sink[0].extend(pairs[:, 0].tolist())
    sink[1].extend([records[a:b] for a, b in zip(begin, end, strict=True)])


def _take_scanned(records: bytes, wanted: dict[int, _Sink]) -> None:
    """Messages of the wanted channels found by walking every record of a chunk."""
    unpack_q, unpack_h = _U64.unpack_from, _U16.unpack_from
    offset, end = 0, len(records)
    while offset < end:
        opcode = records[offset]
        length = unpack_q(records, offset + 1)[0]
        start = offset + 9
        if opcode == _OP_MESSAGE:
            sink = wanted.get(unpack_h(records, start)[0])
            if sink is not None:
                sink[0].append(unpack_q(records, start + 6)[0])
                sink[1].append(records[start + 22 : start + length])
        offset = start + length


def _chunk_records(reader: TrialReader, data: bytes) -> bytes:
    """The decompressed records of one Chunk record (`data` starts at its opcode)."""
    try:
        if data[0] != _OP_CHUNK:
            raise ValueError(f"expected a chunk record (opcode 6), found opcode {data[0]}")
        offset = 9
        _start, _end, size, crc = _CHUNK_HEAD.unpack_from(data, offset)
        offset += _CHUNK_HEAD.size
        name_length = _U32.unpack_from(data, offset)[0]
        compression = data[offset + 4 : offset + 4 + name_length].decode()
        offset += 4 + name_length
        records_length = _U64.unpack_from(data, offset)[0]
        offset += 8
        raw = data[offset : offset + records_length]
        if compression == "":
            records = raw
        elif compression == "lz4":
            import lz4.frame

            records = lz4.frame.decompress(raw)
        elif compression == "zstd":
            import zstandard

            records = zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
        else:
            raise ValueError(f"unknown chunk compression {compression!r}")
        # The recorder writes each chunk's CRC: a flipped bit in a payload digit would otherwise
        # enter the figures unsaid (recover leaves such a chunk out).
        if crc and zlib.crc32(records) != crc:
            raise ValueError("its CRC does not match its data (damaged bytes)")
        return records
    except ImportError as err:
        raise DataError(
            f"{reader.path} uses a chunk compression this install cannot read: {err}",
            "install the missing package (lz4 or zstandard) into robotctl's environment",
        ) from err
    except MemoryError:
        raise  # the machine's, not the file's
    except Exception as err:  # lz4/zstd raise their own error types for corrupt data
        raise DataError(
            f"{reader.path} has a corrupt chunk: {err}", recover_hint(reader.path)
        ) from err
