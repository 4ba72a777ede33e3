"""Fast bulk reading of a few topics of a finished trial file.

`TrialReader.iter_messages` builds several Python objects per message (~25 µs each here), which
is 8 s for the 336,000 `/cmd` and `/mocap` messages of a 10-minute trial. The analysis needs only
the log times and payload bytes of two topics, so this module walks the chunk index of the file's
summary itself: each chunk is read once, decompressed (lz4, zstd or none), and its records are
scanned with `struct`, keeping the messages of the wanted channels (MCAP record layout of the
MCAP specification: opcode u8, length u64, then for a Message channel_id u16, sequence u32,
log_time u64, publish_time u64, data). A file without a chunk index falls back to the reader.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from robot_ctl.errors import DataError
from robot_ctl.record.reader import TrialReader, recover_hint

_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
# Chunk body: message_start_time, message_end_time, uncompressed_size (u64), uncompressed_crc (u32)
_CHUNK_HEAD = struct.Struct("<QQQI")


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
    """
    wanted = list(topics)
    channel_topic = {
        channel.id: channel.topic
        for channel in reader.summary.channels.values()
        if channel.topic in wanted
    }
    times: dict[str, list[int]] = {topic: [] for topic in wanted}
    payloads: dict[str, list[bytes]] = {topic: [] for topic in wanted}
    if reader.summary.chunk_indexes:
        _scan_chunks(reader, channel_topic, times, payloads)
    else:
        for message in reader.iter_messages(wanted):
            times[message.topic].append(message.log_time_ns)
            payloads[message.topic].append(message.payload)
    out: dict[str, TopicPayloads] = {}
    for topic in wanted:
        t = np.asarray(times[topic], dtype=np.int64)
        items = payloads[topic]
        if t.size > 1 and (np.diff(t) < 0).any():
            order = np.argsort(t, kind="stable")
            t = t[order]
            items = [items[i] for i in order.tolist()]
        out[topic] = TopicPayloads(topic, t, items)
    return out


def _scan_chunks(
    reader: TrialReader,
    channel_topic: dict[int, str],
    times: dict[str, list[int]],
    payloads: dict[str, list[bytes]],
) -> None:
    wanted = {cid: (times[topic], payloads[topic]) for cid, topic in channel_topic.items()}
    if not wanted:
        return
    indexes = sorted(reader.summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    unpack_q, unpack_h = _U64.unpack_from, _U16.unpack_from
    with open(reader.path, "rb") as stream:
        for index in indexes:
            if not set(index.message_index_offsets) & wanted.keys() and index.message_index_offsets:
                continue  # the chunk holds none of the wanted channels
            stream.seek(index.chunk_start_offset)
            records = _chunk_records(reader, stream.read(index.chunk_length))
            offset, end = 0, len(records)
            try:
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
            except struct.error as err:
                raise DataError(
                    f"{reader.path}: a chunk at byte {index.chunk_start_offset} has a truncated "
                    f"record ({err})",
                    recover_hint(reader.path),
                ) from err


def _chunk_records(reader: TrialReader, data: bytes) -> bytes:
    """The decompressed records of one Chunk record (`data` starts at its opcode)."""
    try:
        if data[0] != _OP_CHUNK:
            raise ValueError(f"expected a chunk record (opcode 6), found opcode {data[0]}")
        offset = 9
        _start, _end, size, _crc = _CHUNK_HEAD.unpack_from(data, offset)
        offset += _CHUNK_HEAD.size
        name_length = _U32.unpack_from(data, offset)[0]
        compression = data[offset + 4 : offset + 4 + name_length].decode()
        offset += 4 + name_length
        records_length = _U64.unpack_from(data, offset)[0]
        offset += 8
        raw = data[offset : offset + records_length]
        if compression == "":
            return raw
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.decompress(raw)
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(raw, max_output_size=size)
        raise ValueError(f"unknown chunk compression {compression!r}")
    except ImportError as err:
        raise DataError(
            f"{reader.path} uses a chunk compression this install cannot read: {err}",
            "install the missing package (lz4 or zstandard) into robotctl's environment",
        ) from err
    except Exception as err:  # lz4/zstd raise their own error types for corrupt data
        raise DataError(
            f"{reader.path} has a corrupt chunk: {err}", recover_hint(reader.path)
        ) from err
