"""Frames on the loop → sidecar pipe: a 13-byte header (kind code, t_ns, length) and the payload.

Payloads are the encoded messages themselves (`robot_ctl.messages`), so the sidecar publishes and
records the very bytes the loop encoded once. Code 255 carries the sidecar's spec (JSON), the
first frame; code 254 is the last frame of a stream the loop closed on purpose, so the sidecar
can tell a controller that closed the stream from one that vanished (SIGKILL); its payload is
the count of the trial's messages the loop dropped (u32; none in older streams).
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

from robot_ctl import messages

HEADER = struct.Struct("<BqI")  # kind code (u8), t_ns (i64, monotonic ns), payload length (u32)
SPEC_CODE = 255
END_CODE = 254
KIND_CODES: dict[str, int] = {kind: code for code, kind in enumerate(messages.KINDS)}
CODE_KINDS: dict[int, str] = {code: kind for kind, code in KIND_CODES.items()}
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024


_LOST = struct.Struct("<I")


def end_frame(t_ns: int, lost: int = 0) -> bytes:
    """The last frame of a stream the loop closes on purpose (`t_ns`: its monotonic ns), with
    the count of messages it dropped once the sidecar was gone or too far behind."""
    return HEADER.pack(END_CODE, t_ns, _LOST.size) + _LOST.pack(min(lost, 2**32 - 1))


def lost_in_end_frame(payload: bytes) -> int:
    """The dropped-message count an end frame's payload carries (0 for an empty one)."""
    return _LOST.unpack(payload)[0] if len(payload) == _LOST.size else 0


class FrameError(ValueError):
    """The byte stream is not a sequence of frames (unknown kind code or absurd length)."""


def frame(kind: str, payload: bytes, t_ns: int) -> bytes:
    """One frame for message `kind` with time `t_ns` (ns). KeyError for an unknown kind."""
    return HEADER.pack(KIND_CODES[kind], t_ns, len(payload)) + payload


def spec_frame(spec_json: bytes) -> bytes:
    """The first frame on the pipe: the sidecar's spec as JSON bytes."""
    return HEADER.pack(SPEC_CODE, 0, len(spec_json)) + spec_json


class FrameReader:
    """Reassembles frames from chunks of the stream, however the chunks are cut."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> Iterator[tuple[int, int, bytes]]:
        """Append `data`; yield each complete frame as (kind code, t_ns, payload)."""
        buffer = self._buffer
        buffer += data
        start = 0
        size = HEADER.size
        try:  # a caller that stops at a frame (the end frame) leaves nothing counted pending
            while len(buffer) - start >= size:
                code, t_ns, length = HEADER.unpack_from(buffer, start)
                if code not in CODE_KINDS and code not in (SPEC_CODE, END_CODE):
                    raise FrameError(f"unknown frame kind code {code} at stream offset {start}")
                if length > MAX_PAYLOAD_BYTES:
                    raise FrameError(f"frame of {length} bytes is larger than {MAX_PAYLOAD_BYTES}")
                end = start + size + length
                if end > len(buffer):
                    break
                payload = bytes(buffer[start + size : end])
                start = end
                yield code, t_ns, payload
        finally:
            del buffer[:start]

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete frame held back (0 at a frame boundary)."""
        return len(self._buffer)
